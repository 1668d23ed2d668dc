"""6-DOF GraspNet networks: control points by hand, rotations vs SciPy, losses by hand, grouping vs
cgn_ops.ball_query, the export round trip."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _g6d_box import TINY
from gsj.errors import GsjError
from gsj.models import cgn_ops
from gsj.models import graspnet6dof as g6d


def test_control_points_equal_a_hand_computation():
    # gsj's gripper: depth 0.02, opening 0.1, depth_base 0.02; the Panda's 0.0753 m stem
    cp = g6d.control_points(0.02, 0.1, 0.02)
    np.testing.assert_allclose(cp, [[-0.0953, 0, 0], [-0.0953, 0, 0], [-0.02, 0.05, 0], [-0.02, -0.05, 0],
                                    [0.02, 0.05, 0], [0.02, -0.05, 0]], atol=1e-7)
    # a grasp turned 90 deg about z (approach x -> +y, closing y -> -x) at t = (0.1, 0.2, 0.3)
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t = np.array([0.1, 0.2, 0.3])
    got = np.asarray(g6d.transform_control_points(jnp.asarray(R, jnp.float32), jnp.asarray(t, jnp.float32),
                                                  jnp.asarray(cp)))
    want = [[0.1, 0.1047, 0.3], [0.1, 0.1047, 0.3], [0.05, 0.18, 0.3], [0.15, 0.18, 0.3],
            [0.05, 0.22, 0.3], [0.15, 0.22, 0.3]]
    np.testing.assert_allclose(got, want, atol=1e-6)
    # the fingertips straddle graspnetAPI's fingertip line t + depth * approach
    np.testing.assert_allclose(got[4:].mean(0), t + 0.02 * R[:, 0], atol=1e-6)
    # the symmetric gripper swaps the fingers
    np.testing.assert_allclose(np.asarray(g6d.symmetric_control_points(jnp.asarray(got)))[[2, 3, 4, 5]],
                               got[[3, 2, 5, 4]])


def test_rotations_equal_scipy():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    want = Rotation.from_quat(q, scalar_first=True).as_matrix()
    np.testing.assert_allclose(np.asarray(g6d.quaternion_to_matrix(jnp.asarray(q, jnp.float32))), want, atol=1e-6)
    w = rng.normal(size=(5, 3)) * 0.7
    np.testing.assert_allclose(np.asarray(g6d.rotation_from_vector(jnp.asarray(w, jnp.float32))),
                               Rotation.from_rotvec(w).as_matrix(), atol=1e-6)
    # at 0: the identity, with finite gradients (the refinement differentiates there)
    g = jax.grad(lambda v: jnp.sum(g6d.rotation_from_vector(v) @ jnp.ones(3)))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(g), [0.0, 0.0, 0.0], atol=1e-6)   # d(R 1)/dw = -[1]x summed: 0


def test_vae_and_evaluator_losses_by_hand():
    cp = jnp.asarray(g6d.control_points(0.02, 0.1, 0.02))
    out = dict(q=jnp.array([[1.0, 0, 0, 0]]), t=jnp.zeros((1, 3)), confidence_logit=jnp.zeros((1,)),
               mu=jnp.array([[1.0, 0.0]]), logvar=jnp.zeros((1, 2)))
    gt = cp[None] + jnp.array([0.01, 0.0, -0.02])    # every point off by |0.01| + |0.02| = 0.03 (L1)
    loss, terms = g6d.vae_loss(out, gt, cp, kl_weight=0.1, confidence_weight=2.0)
    # confidence 0.5: 0.5 * 0.03; -2 * log 0.5; KL of N((1, 0), I) = 0.5 * 1 ** 2
    np.testing.assert_allclose(float(terms["reconstruction"]), 0.015, rtol=1e-5)
    np.testing.assert_allclose(float(terms["confidence"]), 2 * np.log(2), rtol=1e-5)
    np.testing.assert_allclose(float(terms["kl"]), 0.05, rtol=1e-5)
    np.testing.assert_allclose(float(loss), 0.015 + 2 * np.log(2) + 0.05, rtol=1e-5)
    lg = jnp.array([2.0, -1.0, 0.5])
    lab = jnp.array([1.0, 0.0, 0.0])
    bce, t2 = g6d.evaluator_loss(lg, lab)
    want = np.mean([np.log1p(np.exp(-2.0)), np.log1p(np.exp(-1.0)), np.log1p(np.exp(0.5))])
    np.testing.assert_allclose(float(bce), want, rtol=1e-5)
    np.testing.assert_allclose(float(t2["accuracy"]), 2 / 3, rtol=1e-6)


def test_grouping_keeps_cgn_ops_ball_query_rule():
    pts = jax.random.uniform(jax.random.PRNGKey(3), (200, 3), jnp.float32, -0.05, 0.05)
    idx, nb, valid = g6d.group(pts, 24, 0.03, 16)
    ref_idx = cgn_ops.farthest_point_sampling(pts, 24, 0)
    (rnb, rvalid), = cgn_ops.ball_query(pts, pts[ref_idx], (0.03,), 16)
    np.testing.assert_array_equal(np.asarray(idx), np.asarray(ref_idx))
    np.testing.assert_array_equal(np.asarray(valid), np.asarray(rvalid))
    np.testing.assert_array_equal(np.asarray(nb), np.asarray(rnb))


def test_export_round_trip_and_refusals(tmp_path):
    cfg = g6d.G6dConfig(**TINY)
    params = g6d.init_params(g6d.GraspEvaluator(cfg), cfg, 3)
    g6d.save_export(tmp_path, "evaluator", cfg, params, {"step": 7})
    got_cfg, got, meta = g6d.load_export(tmp_path, "evaluator")
    assert got_cfg == cfg and meta["step"] == 7
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(got)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(GsjError, match="holds the 'evaluator' network"):
        g6d.load_export(tmp_path, "vae")
    with pytest.raises(GsjError, match="no readable g6d.json"):
        g6d.load_export(tmp_path / "nothing", "vae")
    other = g6d.G6dConfig(**dict(TINY, fc=32))   # a checkpoint of another size
    g6d.save_export(tmp_path / "b", "evaluator", cfg, g6d.init_params(g6d.GraspEvaluator(other), other, 0), {})
    with pytest.raises(GsjError, match="do not fit"):
        g6d.load_export(tmp_path / "b", "evaluator")
