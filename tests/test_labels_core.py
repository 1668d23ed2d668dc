"""Known answers for points_in_gripper, min friction, the ladder and overconfidence labels."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gsj.geometry import random_rotations, rot_z
from gsj.grasps import GripperModel, make_grasps
from gsj.labels import (label_overconfidence, ladder_from_min_friction,
                        min_friction_from_contacts, points_in_gripper)


def dense_reference(g, pts, gm):
    """graspnetAPI collision_detection's masks, dense N x M, transcribed."""
    t = g[:, 13:16].astype(np.float64)
    R = g[:, 4:13].reshape(-1, 3, 3).astype(np.float64)
    w = g[:, 1:2].astype(np.float64)
    d = g[:, 3:4].astype(np.float64)
    target = np.matmul(pts[None] - t[:, None], R)
    h, fw, db = gm.height, gm.finger_width, gm.depth_base
    m1 = (target[..., 2] > -h / 2) & (target[..., 2] < h / 2)
    m2 = (target[..., 0] > -db) & (target[..., 0] < d)
    m3 = target[..., 1] > -(w / 2 + fw)
    m4 = target[..., 1] < -w / 2
    m5 = target[..., 1] < (w / 2 + fw)
    m6 = target[..., 1] > w / 2
    m7 = (target[..., 0] > -(db + fw)) & (target[..., 0] < -db)
    coll = np.any((m1 & m2 & m3 & m4) | (m1 & m2 & m5 & m6) | (m1 & m3 & m5 & m7), axis=-1)
    inner = np.sum(m1 & m2 & ~m4 & ~m6, axis=-1)
    return coll, inner


def test_points_in_gripper_hand_placed():
    gm = GripperModel()
    g = make_grasps(np.eye(3)[None], [[0, 0, 0]], 0.04, depths=0.02)
    pts = np.array([
        [0.0, 0.0, 0.0],      # inner
        [0.01, 0.015, 0.0],   # inner
        [0.0, 0.025, 0.0],    # right finger (0.02 < y < 0.03)
        [0.05, 0.0, 0.0],     # beyond the fingertips
        [0.0, 0.0, 0.02],     # above the gripper
    ])
    r = points_in_gripper(g, pts[[0, 1, 3, 4]], gm)
    assert r["collision"].tolist() == [False] and r["inner_count"].tolist() == [2]
    r = points_in_gripper(g, pts, gm)
    assert r["collision"].tolist() == [True] and r["inner_count"].tolist() == [2]
    # the palm: x in (-0.03, -0.02)
    r = points_in_gripper(g, np.array([[-0.025, 0.0, 0.0]]), gm)
    assert r["collision"].tolist() == [True]
    assert points_in_gripper(g, np.zeros((0, 3)), gm)["inner_count"].tolist() == [0]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_points_in_gripper_matches_dense(seed):
    rng = np.random.default_rng(seed)
    gm = GripperModel()
    n, m = 30, 800
    pts = rng.uniform(-0.08, 0.08, size=(m, 3))
    g = make_grasps(random_rotations(rng, n), rng.uniform(-0.04, 0.04, (n, 3)),
                    rng.uniform(0.0, 0.1, n), depths=rng.uniform(0.0, 0.04, n))
    r = points_in_gripper(g, pts, gm)
    coll, inner = dense_reference(g, pts, gm)
    np.testing.assert_array_equal(r["collision"], coll)
    np.testing.assert_array_equal(r["inner_count"], inner)


def test_min_friction_tilted_line():
    # contacts along x; normals tilted by theta from the line -> tan(theta)
    th = np.deg2rad([0.0, 10.0, 30.0, 45.0, 60.0])
    n1 = np.stack([np.cos(th), np.sin(th), 0 * th], 1)
    n2 = np.stack([-np.cos(th), 0 * th, np.sin(th)], 1)
    p1 = np.zeros((5, 3))
    p2 = np.tile([0.05, 0, 0], (5, 1))
    mu = min_friction_from_contacts(p1, n1, p2, n2)
    np.testing.assert_allclose(mu, np.tan(th), atol=1e-12)
    # the larger of the two contacts counts; normal sign does not matter (|n . d|)
    n2b = np.tile([np.cos(0.2), np.sin(0.2), 0.0], (5, 1))
    mu = min_friction_from_contacts(p1, n1, p2, n2b)
    np.testing.assert_allclose(mu, np.maximum(np.tan(th), np.tan(0.2)), atol=1e-12)


def test_min_friction_degenerate_is_inf():
    p = np.zeros((3, 3))
    n = np.tile([1.0, 0, 0], (3, 1))
    q = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.05, 0, 0]])
    nq = np.array([[1.0, 0, 0], [0.0, 0, 0], [0.0, 1.0, 0]])
    mu = min_friction_from_contacts(p, n, q, nq)
    assert np.all(np.isinf(mu))  # same point; zero normal; normal perpendicular to the line
    assert np.isinf(min_friction_from_contacts(p[:1], [[np.nan, 0, 0]], q[1:2], n[:1]))[0]


def test_ladder_table():
    mu = [0.0, 0.19, 0.2, 0.2000001, 0.39, 0.41, 0.6, 0.95, 1.0, 1.19, 1.2, 1.21, np.inf, np.nan]
    want = [0.2, 0.2, 0.2, 0.4, 0.4, 0.6, 0.6, 1.0, 1.0, 1.2, 1.2, -1, -1, -1]
    np.testing.assert_allclose(ladder_from_min_friction(mu), want)
    assert ladder_from_min_friction(mu).dtype == np.float32
    np.testing.assert_allclose(ladder_from_min_friction([0.3, 0.7], mu_list=(0.5,)), [0.5, -1])


def test_label_overconfidence_table():
    est = np.array([0.9, 0.9, 0.9, 0.9, 0.9, 0.3, 0.41, 0.4])
    fr = np.array([0.2, 0.6, -1.0, 0.2, 0.2, 0.2, 0.4, 0.2])
    col = np.array([0, 0, 0, 1, 0, 0, 0, 0], bool)
    emp = np.array([0, 0, 0, 0, 1, 0, 0, 0], bool)
    want = [0, 1, 1, 1, 1, -1, 0, -1]  # 0.4 friction passes tau_mu 0.4; est 0.4 is not > 0.4
    out = label_overconfidence(est, fr, col, emp)
    assert out.dtype == np.int8 and out.tolist() == want
    # continuous friction: inf fails
    assert label_overconfidence([0.9], [np.inf], [False], [False]).tolist() == [1]
    # a grid in one call: tau_score (2, 1) x tau_mu (3,) -> (2, 3, N)
    ts = np.array([[0.35], [0.5]])
    tm = np.array([0.1, 0.4, 0.7])
    grid = label_overconfidence(est, fr, col, emp, tau_score=ts, tau_mu=tm)
    assert grid.shape == (2, 3, 8)
    for a in range(2):
        for b in range(3):
            expect = np.where(est > ts[a, 0],
                              np.where(col | emp | (fr == -1) | (fr > tm[b]), 1, 0), -1)
            assert grid[a, b].tolist() == expect.tolist()
    assert grid[0, 0].tolist() == [1, 1, 1, 1, 1, -1, 1, 1]


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([1, 500, 65_536]))
def test_points_in_gripper_many_groups_and_blocks(seed, block):
    # grasps spread over many 3 cm grouping cells, blocks from one pair to many: still exactly
    # the dense answer
    import gsj.labels.collision as collision
    rng = np.random.default_rng(seed)
    gm = GripperModel()
    n, m = 120, 3000
    pts = rng.uniform(-0.25, 0.25, size=(m, 3)) * [1, 1, 0.2]
    g = make_grasps(random_rotations(rng, n), rng.uniform(-0.25, 0.25, (n, 3)) * [1, 1, 0.2],
                    rng.uniform(0.0, 0.1, n), depths=rng.uniform(0.0, 0.04, n))
    old = collision._BLOCK_PAIRS
    collision._BLOCK_PAIRS = block
    try:
        r = points_in_gripper(g, pts, gm)
    finally:
        collision._BLOCK_PAIRS = old
    coll, inner = dense_reference(g, pts, gm)
    assert coll.any() and inner.max() > 0
    np.testing.assert_array_equal(r["collision"], coll)
    np.testing.assert_array_equal(r["inner_count"], inner)


def test_threshold_equality_in_float32_is_confident_and_ineligible():
    # Stored values are float32: a ladder of exactly 0.4 needs no more than tau_mu = 0.4 (confident),
    # and a score of exactly 0.4 is not above tau_score = 0.4 (ineligible), as in the JAX sweep.
    from gsj.labels import label_overconfidence
    est = np.array([0.9, 0.4, 0.9, 0.9], np.float32)
    fr = np.array([0.4, 0.2, 0.6, -1.0], np.float32)
    no = np.zeros(4, bool)
    np.testing.assert_array_equal(label_overconfidence(est, fr, no, no), [0, -1, 1, 1])
    np.testing.assert_array_equal(label_overconfidence(est.astype(np.float64), fr.astype(np.float64), no, no),
                                  [0, -1, 1, 1])


def test_good_grasps_is_force_closure_at_mu_without_collision_by_hand():
    from gsj.labels import good_grasps

    r = {"min_friction_ladder": np.array([-1.0, 0.2, 0.4, 0.6, 0.2, 0.1], np.float32),
         "collision": np.array([False, False, False, False, True, False])}
    # -1 = no force closure; float32 0.4 is good at mu 0.4 (compared as stored); a collision is never good
    np.testing.assert_array_equal(good_grasps(r), [False, True, True, False, False, True])
    np.testing.assert_array_equal(good_grasps(r, mu=0.15), [False, False, False, False, False, True])
