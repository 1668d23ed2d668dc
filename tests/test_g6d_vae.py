"""A tiny 6-DOF GraspNet VAE, trained by gsj's pure step on a box's four grasps, reconstructs them
and its samples lie near them."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from _g6d_box import TINY, box_cloud, box_grasps
from gsj.models import graspnet6dof as g6d
from gsj.train import graspnet6dof as T
from gsj.train import loop

STEPS = 400


def optim(lr):
    return ml_collections.ConfigDict(dict(lr=lr, b1=0.9, b2=0.999, eps=1e-8, grad_clip_norm=0.0,
                                          decay_epochs=(), decay_factor=1.0))


pytestmark = pytest.mark.xdist_group("g6d_vae")   # one worker builds the module fixture once


@pytest.fixture(scope="module")
def trained():
    mcfg = g6d.G6dConfig(**TINY)
    cp = mcfg.control_points()
    pts = box_cloud(128)
    R, t = box_grasps()
    gcp = T.control_points_np(R, t, cp).astype(np.float32)
    tx, sch = loop.make_optimizer(optim(3e-3), 1)
    state = T.init_state(ml_collections.ConfigDict(dict(seed=0)), "vae", mcfg, tx, sch)
    init = state["params"]
    step = jax.jit(T.make_train_step("vae", mcfg, tx, dict(kl_weight=0.01, confidence_weight=1.0)))
    rng = np.random.default_rng(0)
    for _ in range(STEPS):
        batch = dict(points=np.stack([pts[rng.permutation(128)] for _ in range(4)]), cp=np.stack([gcp] * 4))
        state, m = step(state, batch)
    return mcfg, pts, gcp, init, state["params"], {k: float(v) for k, v in m.items()}


def reconstruct(mcfg, params, pts, gcp):
    vae = g6d.GraspVAE(mcfg)
    mu, _ = jax.vmap(lambda c: vae.apply({"params": params}, jnp.asarray(pts), c, method=g6d.GraspVAE.encode))(
        jnp.asarray(gcp))
    R, t, _ = g6d.sample_grasps(vae, params, jnp.asarray(pts), mu)
    rec = g6d.transform_control_points(R, t, jnp.asarray(mcfg.control_points()))
    return np.asarray(g6d.control_point_l1(rec, jnp.asarray(gcp)))


def test_tiny_vae_reconstructs_its_training_grasps(trained):
    mcfg, pts, gcp, init, params, m = trained
    before = reconstruct(mcfg, init, pts, gcp)
    after = reconstruct(mcfg, params, pts, gcp)
    assert before.min() > 0.05, before           # untrained: 5 cm or more off (mean L1 per control point)
    assert after.max() < 0.025 and after.mean() < 0.015, after
    assert m["kl"] > 0.002, m                    # the latent carries the grasp (no posterior collapse)


def test_tiny_vae_samples_lie_near_its_training_grasps(trained):
    mcfg, pts, gcp, init, params, _ = trained
    z = jax.random.normal(jax.random.PRNGKey(1), (64, mcfg.latent_size))
    near = {}
    for name, p in (("init", init), ("trained", params)):
        R, t, _ = g6d.sample_grasps(g6d.GraspVAE(mcfg), p, jnp.asarray(pts), z)
        scp = np.asarray(g6d.transform_control_points(R, t, jnp.asarray(mcfg.control_points())))
        near[name] = T.nearest_good_distance(scp, gcp)
    assert np.mean(near["init"] < 0.02) == 0.0, near["init"]
    assert np.mean(near["trained"] < 0.02) >= 0.75 and np.median(near["trained"]) < 0.012, near["trained"]
    # and they cover more than one of the four grasps: the side grasp and a top one
    R, t, _ = g6d.sample_grasps(g6d.GraspVAE(mcfg), params, jnp.asarray(pts), z)
    approach_z = np.asarray(R)[:, 2, 0]
    assert np.sum(approach_z < -0.9) >= 8 and np.sum(np.abs(approach_z) < 0.3) >= 4, approach_z
