"""``gsj.labels.dense.scene_collision_labels`` (chunked, one product per chunk) against the
per-point loop it replaced (kept here verbatim as the reference) and a brute-force NumPy
box test of every (grasp, scene point) pair, on random scenes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gsj.grasps.gripper import GripperModel
from gsj.labels import dense


def _loop_reference(objects, scene_points, gripper):
    """The per-grasp-point loop of gsj 0.x's scene_collision_labels (commit d6e18a5), verbatim."""
    from scipy.spatial import cKDTree

    scene_points = np.asarray(scene_points, dtype=np.float64).reshape(-1, 3)
    tree = cKDTree(scene_points) if len(scene_points) else None
    h2, fw, db = 0.5 * gripper.height, gripper.finger_width, gripper.depth_base
    out = []
    for points, offsets, T in objects:
        n_pts, n_v, n_a, n_d = offsets.shape[:4]
        coll = np.zeros((n_pts, n_v * n_a, n_d), bool)
        if tree is None or n_pts == 0:
            out.append(coll.reshape(n_pts, n_v, n_a, n_d))
            continue
        T = np.asarray(T, dtype=np.float64)
        R = np.einsum("ij,gjk->gik", T[:3, :3], dense.grid_rotations(n_v, n_a).astype(np.float64).reshape(-1, 3, 3))
        X, Y, Z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
        t = np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]
        depth = offsets[0, 0, 0, :, 1].astype(np.float64)
        half = 0.5 * offsets[..., 2].astype(np.float64).reshape(n_pts, -1, n_d)
        dmax = float(depth.max())
        ymax = float(half.max()) + fw
        reach = np.sqrt(max(float(depth.max()), db + fw) ** 2 + (0.5 * gripper.max_width + fw) ** 2 + h2 ** 2)
        cands = tree.query_ball_point(t, reach + 1e-9, return_sorted=False)
        for i, cand in enumerate(cands):
            if not cand:
                continue
            q = scene_points[np.asarray(cand, np.int64)] - t[i]
            x, y, z = q @ X.T, np.abs(q @ Y.T), np.abs(q @ Z.T)
            k, g = np.nonzero((z < h2) & (x > -(db + fw)) & (x < dmax) & (y < ymax))
            if k.size == 0:
                continue
            x = x[k, g][:, None]
            ay = y[k, g][:, None]
            hw = half[i, g]
            finger = (x > -db) & (x < depth[None, :]) & (ay > hw) & (ay < hw + fw)
            palm = (x > -(db + fw)) & (x < -db) & (ay < hw + fw)
            hit = finger | palm
            m, j = np.nonzero(hit)
            coll[i].reshape(-1)[g[m] * n_d + j] = True
        out.append(coll.reshape(n_pts, n_v, n_a, n_d))
    return out


def _brute_force(points, offsets, T, scene_points, gripper):
    """Every grid grasp against every scene point in the grasp frame (graspnetAPI's boxes)."""
    n_pts, n_v, n_a, n_d = offsets.shape[:4]
    R = np.einsum("ij,gjk->gik", T[:3, :3], dense.grid_rotations(n_v, n_a).astype(np.float64).reshape(-1, 3, 3))
    t = points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    rel = scene_points[None, :, :] - t[:, None, :]                     # (Np, M, 3)
    loc = np.einsum("gji,pmj->pgmi", R, rel)                           # (Np, G, M, 3) = R^T (p - t)
    x, ay, az = loc[..., 0], np.abs(loc[..., 1]), np.abs(loc[..., 2])
    h2, fw, db = 0.5 * gripper.height, gripper.finger_width, gripper.depth_base
    out = np.zeros((n_pts, n_v * n_a, n_d), bool)
    for j in range(n_d):  # the 4 depths: not a loop over grasps
        depth = float(offsets[0, 0, 0, j, 1])
        hw = 0.5 * offsets[..., j, 2].astype(np.float64).reshape(n_pts, -1)[:, :, None]
        finger = (az < h2) & (x > -db) & (x < depth) & (ay > hw) & (ay < hw + fw)
        palm = (az < h2) & (x > -(db + fw)) & (x < -db) & (ay < hw + fw)
        out[..., j] = (finger | palm).any(-1)
    return out.reshape(n_pts, n_v, n_a, n_d)


def _random_scene(seed: int, n_views: int = 10, n_angles: int = 12):
    rng = np.random.default_rng(seed)
    objects = []
    for _ in range(2):
        n_pts = int(rng.integers(1, 5))
        points = rng.normal(scale=0.02, size=(n_pts, 3)).astype(np.float32)
        offsets = np.zeros((n_pts, n_views, n_angles, 4, 3), np.float32)
        offsets[..., 0] = dense.grid_angles(n_angles)[None, None, :, None]
        offsets[..., 1] = np.float32(dense.DEPTHS)
        offsets[..., 2] = rng.uniform(0.005, 0.1, (n_pts, n_views, n_angles, 4))
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        T = np.eye(4)
        T[:3, :3] = q * np.sign(np.linalg.det(q))
        T[:3, 3] = rng.normal(scale=0.05, size=3)
        objects.append((points, offsets, T))
    centre = objects[0][2][:3, :3] @ objects[0][0][0].astype(np.float64) + objects[0][2][:3, 3]
    scene = centre + rng.uniform(-0.08, 0.08, size=(int(rng.integers(50, 600)), 3))
    return objects, scene


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), chunk_rows=st.sampled_from([1, 7, 64, 2048]))
def test_chunked_collision_labels_equal_the_per_point_loop_and_brute_force(seed, chunk_rows):
    objects, scene = _random_scene(seed)
    gripper = GripperModel()
    new = dense.scene_collision_labels(objects, scene, gripper, chunk_rows=chunk_rows)
    ref = _loop_reference(objects, scene, gripper)
    for (points, offsets, T), a, b in zip(objects, new, ref):
        assert a.shape == b.shape == offsets.shape[:4] and a.dtype == bool
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, _brute_force(points, offsets, T, scene, gripper))
    assert 0 < sum(a.sum() for a in new) < sum(a.size for a in new)  # neither all free nor all colliding


def test_an_empty_scene_and_an_object_without_points_collide_nowhere():
    objects, _ = _random_scene(0)
    empty = (np.zeros((0, 3), np.float32), np.zeros((0, 10, 12, 4, 3), np.float32), np.eye(4))
    out = dense.scene_collision_labels(objects + [empty], np.zeros((0, 3)), GripperModel())
    assert [a.shape for a in out] == [o[1].shape[:4] for o in objects + [empty]]
    assert not any(a.any() for a in out)


@pytest.mark.parametrize("seed", [3])
def test_a_point_inside_one_finger_collides_at_exactly_the_depths_that_reach_it(seed):
    # one grasp point at the origin, identity pose; a scene point 1 mm inside the +y finger's
    # box at x = 0.025: depths 0.03 and 0.04 reach it, 0.01 and 0.02 do not
    offsets = np.zeros((1, 1, 1, 4, 3), np.float32)
    offsets[..., 1] = np.float32(dense.DEPTHS)
    offsets[..., 2] = 0.06                                              # half-opening 0.03
    R = dense.grid_rotations(1, 1)[0].astype(np.float64)               # the one grid rotation
    p = R @ np.array([0.025, 0.03 + 0.001, 0.0])                       # grasp frame -> frame
    out = dense.scene_collision_labels([(np.zeros((1, 3), np.float32), offsets, np.eye(4))], p[None],
                                       GripperModel())[0]
    assert out.reshape(-1).tolist() == [False, False, True, True]
