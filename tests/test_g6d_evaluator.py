"""A tiny 6-DOF GraspNet evaluator, trained by gsj's pure step on a box, separates its grasps from
perturbed ones, and the evaluator-gradient refinement raises its score and moves a perturbed
grasp back toward its source."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from _g6d_box import TINY, box_cloud, box_grasps, labelled_batch, perturb
from gsj.models import graspnet6dof as g6d
from gsj.train import graspnet6dof as T
from gsj.train import loop

STEPS = 400


pytestmark = pytest.mark.xdist_group("g6d_evaluator")   # one worker builds the module fixture once


@pytest.fixture(scope="module")
def trained():
    mcfg = g6d.G6dConfig(**TINY)
    cp = mcfg.control_points()
    pts = box_cloud(128)
    R, t = box_grasps()
    o = ml_collections.ConfigDict(dict(lr=3e-3, b1=0.9, b2=0.999, eps=1e-8, grad_clip_norm=0.0,
                                       decay_epochs=(), decay_factor=1.0))
    tx, sch = loop.make_optimizer(o, 1)
    state = T.init_state(ml_collections.ConfigDict(dict(seed=0)), "evaluator", mcfg, tx, sch)
    step = jax.jit(T.make_train_step("evaluator", mcfg, tx, {}))
    rng = np.random.default_rng(0)
    for _ in range(STEPS):
        state, _ = step(state, labelled_batch(rng, R, t, cp, pts))
    return mcfg, cp, pts, R, t, state["params"]


def test_tiny_evaluator_separates_positives_from_perturbed_negatives_on_a_box(trained):
    mcfg, cp, pts, R, t, params = trained
    ev = g6d.GraspEvaluator(mcfg)
    b = labelled_batch(np.random.default_rng(5), R, t, cp, pts, clouds=8)   # unseen perturbations
    lg = jax.jit(jax.vmap(lambda x, c: jax.vmap(lambda cc: ev.apply({"params": params}, x, cc))(c)))(
        b["points"], b["cp"])
    p, lab = np.asarray(jax.nn.sigmoid(lg)).ravel(), b["label"].ravel()
    assert np.mean((p > 0.5) == (lab > 0.5)) >= 0.85
    assert p[lab == 1].mean() > 0.7 and p[lab == 0].mean() < 0.25
    # ranking: the probability that a positive outscores a negative (AUC)
    auc = np.mean(p[lab == 1][:, None] > p[lab == 0][None, :])
    assert auc > 0.9, auc


def test_refinement_raises_the_score_and_moves_a_perturbed_positive_back(trained):
    mcfg, cp, pts, R, t, params = trained
    # the side grasp (its nearest neighbour among the four lies 3 cm away), moved 1.5 cm in 16 directions
    k = np.full(16, 3)
    pR, pt = perturb(np.random.default_rng(9), R[k], t[k], (0.015, 0.015), (0.0, 0.0))
    Rr, tr, hist = g6d.refine(g6d.GraspEvaluator(mcfg), params, jnp.asarray(pts), jnp.asarray(pR, jnp.float32),
                              jnp.asarray(pt, jnp.float32), jnp.asarray(cp), steps=10, max_translation=0.003)
    hist = np.asarray(hist)
    assert hist.shape == (11, 16)
    assert hist[-1].mean() > hist[0].mean() + 0.1 and np.mean(hist[-1] > hist[0]) >= 0.8, hist[[0, -1]]
    d0 = np.linalg.norm(pt - t[k], axis=1)
    d1 = np.linalg.norm(np.asarray(tr) - t[k], axis=1)
    assert np.mean(d1 < d0) >= 0.7 and d1.mean() < 0.9 * d0.mean(), (d0, d1)   # measured: 0.75, 0.82
    # each step moves a grasp point at most max_translation
    assert np.all(np.linalg.norm(np.asarray(tr) - pt, axis=1) <= 10 * 0.003 + 1e-6)
    # rotations stay rotations
    Rn = np.asarray(Rr)
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", Rn, Rn), np.broadcast_to(np.eye(3), Rn.shape), atol=1e-4)
