"""Unit tests of the estimator building blocks with analytic answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gsj import geometry
from gsj.estimators.antipodal import cap_per_object, extrude_contours, fit_support_plane, slab_contacts
from gsj.estimators.normals import estimate_normals, window_offsets
from gsj.estimators.plot import gripper_segments
from gsj.estimators.views import (fibonacci_views, grasp_angles, sample_views_in_cone,
                                  viewpoint_params_to_matrix)
from gsj.grasps import array as ga
from gsj.grasps.gripper import GripperModel

K = geometry.intrinsics(300.0, 300.0, 79.5, 59.5)


def test_fibonacci_views_are_unit_and_even():
    v = fibonacci_views(300)
    assert v.shape == (300, 3)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    assert abs(v[:, 2].mean()) < 1e-12 and np.allclose(v.mean(0), 0, atol=0.01)
    # Even: every view's nearest neighbour is at a similar angle (area per view 4 pi / 300).
    d = np.arccos(np.clip(v @ v.T, -1, 1)) + np.eye(300) * 9
    nn = d.min(1)
    assert nn.max() < 2.0 * nn.mean() and np.isclose(nn.mean(), np.sqrt(4 * np.pi / 300), rtol=0.2)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0, np.pi))
def test_viewpoint_matrix_columns(seed, angle):
    a = np.random.default_rng(seed).normal(size=(1, 3))
    R = viewpoint_params_to_matrix(a, np.array([angle]))[0]
    assert geometry.is_rotation(R[None]).all()
    assert np.allclose(R[:, 0], a[0] / np.linalg.norm(a))
    R0 = viewpoint_params_to_matrix(a, np.array([0.0]))[0]
    assert abs(R0[2, 1]) < 1e-9  # before the in-plane turn the closing axis is horizontal
    # The in-plane angle turns the closing axis about the approach by exactly `angle`.
    assert np.isclose(R0[:, 1] @ R[:, 1], np.cos(angle))
    assert np.allclose(R, R0 @ geometry.rot_x(angle))


def test_approach_along_z_and_angles():
    R = viewpoint_params_to_matrix(np.array([[0, 0, 1.0], [0, 0, -1.0]]), np.zeros(2))
    assert np.allclose(R[:, :, 1], [[0, 1, 0], [0, 1, 0]])
    assert geometry.is_rotation(R).all()
    assert np.allclose(grasp_angles(12), np.arange(12) * np.pi / 12)


def test_views_in_cone():
    rng = np.random.default_rng(0)
    views = fibonacci_views(300)
    normals = np.array([[0, 0, 1.0], [1.0, 0, 0]])
    idx = sample_views_in_cone(rng, views, normals, 5, 30.0)
    assert idx.shape == (2, 5) and len(set(idx[0])) == 5
    cos = np.einsum("sd,skd->sk", normals, views[idx])
    assert np.all(cos >= np.cos(np.deg2rad(30)))
    # A cone holding fewer views than asked is filled with the nearest ones.
    idx = sample_views_in_cone(rng, views, normals[:1], 10, 1.0)
    assert np.all(np.sort(views[idx[0]] @ normals[0])[::-1] >= np.sort(views @ normals[0])[::-1][9] - 1e-12)


def _plane_depth(n_cam, d0, shape=(120, 160)):
    """Depth of the plane {p: n . p = n . (0, 0, d0)} seen through K (exact per pixel)."""
    rays = geometry.pixel_rays(K, *shape)
    return (n_cam @ np.array([0, 0, d0])) / (rays @ n_cam)


def test_pca_normals_of_a_tilted_plane_are_exact():
    n = np.array([0.2, -0.3, -1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(n, 0.5)
    label = np.ones(depth.shape, np.int32)
    rows, cols = np.meshgrid(np.arange(20, 100, 7), np.arange(20, 140, 9), indexing="ij")
    out = estimate_normals(depth, K, label, rows.ravel(), cols.ravel(), radius_px=2)
    assert np.allclose(out["normals"], n, atol=1e-6)  # facing the camera (n_z < 0)
    assert not out["contour"].any() and np.all(out["support"] == 25)
    assert np.allclose(out["points"], geometry.backproject(depth, K)[rows.ravel(), cols.ravel()])
    assert len(window_offsets(2)) == 25 and len(window_offsets(3, 2)) == 16


def test_contour_normals_of_a_box_edge():
    # A fronto-parallel square at 0.4 m in front of a wall at 0.8 m: pixels on its right
    # edge get the contour normal +x (perpendicular to the ray, out of the silhouette); with a
    # support normal `up` the normal is made perpendicular to it.
    depth = np.full((120, 160), 0.8)
    label = np.zeros((120, 160), np.int32)
    depth[30:90, 40:120] = 0.4
    label[30:90, 40:120] = 1
    rows, cols = np.array([60, 60, 60]), np.array([119, 80, 40])
    out = estimate_normals(depth, K, label, rows, cols, radius_px=2)
    assert out["contour"].tolist() == [True, False, True]
    ray = geometry.backproject(depth, K)[60, 119]
    ray /= np.linalg.norm(ray)
    n = out["normals"][0]
    assert abs(n @ ray) < 1e-9 and n[0] > 0.99   # perpendicular to the ray, pointing right
    assert out["normals"][2][0] < -0.99           # left edge points left
    assert np.allclose(out["normals"][1], [0, 0, -1], atol=1e-9)  # interior faces the camera
    up = np.array([0.0, -1.0, 0.0])  # camera y points down, so up is -y
    out_up = estimate_normals(depth, K, label, rows[:1] - 29, cols[:1] - 40, radius_px=2, up=up)
    assert abs(out_up["normals"][0] @ up) < 1e-9  # the top-left corner's normal is horizontal


def test_support_plane_fit_and_extrusion():
    # Table plane 0.5 m ahead facing the camera, tilted; a 'contour' point 3 cm above it.
    n = np.array([0.0, -0.6, -0.8])
    depth = _plane_depth(n, 0.5)
    label = np.zeros(depth.shape, np.int32)
    normal, point = fit_support_plane(depth, K, label, min_points=100)
    assert np.allclose(normal, n, atol=1e-9) and abs((point - [0, 0, 0.5]) @ n) < 1e-9
    assert fit_support_plane(depth, K, np.ones_like(label), min_points=100) is None
    p = np.array([[0, 0, 0.5]]) + 0.03 * n      # 3 cm above the table (n faces the camera)
    ep, en = extrude_contours(p, np.array([[1.0, 0, 0]]), np.array([True]), n, np.array([0, 0, 0.5]),
                              0.004, 0.06)
    assert len(ep) == 7  # floor(0.03 / 0.004)
    assert np.allclose(((ep - [0, 0, 0.5]) @ n), 0.03 - 0.004 * np.arange(1, 8))
    assert np.allclose(en, [1.0, 0, 0])
    ep, _ = extrude_contours(p, np.array([[1.0, 0, 0]]), np.array([False]), n, np.array([0, 0, 0.5]),
                             0.004, 0.06)
    assert len(ep) == 0


def test_slab_contacts_ties_go_to_the_lowest_point_index():
    # Five points on the fingertip line (x = depth 0.02, z = 0) of one grasp at the origin (identity
    # rotation: closing axis y): the extremes y = -0.01 (points 2, 4) and y = +0.03 (points 1, 3)
    # are each held by two points; the contacts are the lower index of each pair, 2 and 1. A
    # second candidate, rotated about x by 180 degrees (y -> -y), swaps the jaws: i1 = 1, i2 = 2.
    pts = np.array([[0.02, 0.0, 0.0], [0.02, 0.03, 0.0], [0.02, -0.01, 0.0], [0.02, 0.03, 0.0],
                    [0.02, -0.01, 0.0]])
    nrm = np.tile([1.0, 0.0, 0.0], (5, 1))
    flip = np.diag([1.0, -1.0, -1.0])
    out = slab_contacts(pts, np.zeros((2, 3)), np.stack([np.eye(3), flip]), (0.02,), GripperModel(),
                        normals=nrm)
    assert out["i1"][0].tolist() == [2, 1] and out["i2"][0].tolist() == [1, 2]
    assert np.allclose(out["cos1"][0], 0.0) and np.allclose(out["cos2"][0], 0.0)  # normals along x


def test_slab_contacts_two_walls():
    # Two walls y = -0.02 and y = +0.03 (x from 0.001 to 0.049, z from -0.019 to 0.019, 2 mm
    # grids off the slab's bounds) with normals -y / +y; the grasp at the origin closes along y
    # and approaches along x.
    xs, zs = np.meshgrid(np.linspace(0.001, 0.049, 25), np.linspace(-0.019, 0.019, 20), indexing="ij")
    wall = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], 1)
    pts = np.concatenate([wall + [0, -0.02, 0], wall + [0, 0.03, 0]])
    nrm = np.concatenate([np.tile([0, -1.0, 0], (xs.size, 1)), np.tile([0, 1.0, 0], (xs.size, 1))])
    R = np.eye(3)[None]
    out = slab_contacts(pts, np.zeros((1, 3)), R, (0.01, 0.04), GripperModel(), normals=nrm)
    assert np.allclose(out["y_min"][:, 0], -0.02) and np.allclose(out["y_max"][:, 0], 0.03)
    # slab: |z| < 0.01 (10 of 20 z rows), x < depth (5 resp. 20 of 25 x columns)
    assert out["count"][0, 0] == 2 * 10 * 5 and out["count"][1, 0] == 2 * 10 * 20
    for k, d in enumerate((0.01, 0.04)):
        p1, p2 = pts[out["i1"][k, 0]], pts[out["i2"][k, 0]]
        assert np.isclose(p1[1], -0.02) and np.isclose(p2[1], 0.03)
        assert abs(p1[0] - d) < 0.004 and abs(p1[2]) < 0.004
    assert np.allclose(out["cos1"], 1.0) and np.allclose(out["cos2"], 1.0)
    # Turned 90 degrees about x (closing along world z, height along world -y): both walls are
    # farther than height/2 = 1 cm from the grasp plane, so the slab is empty; moved onto the
    # wall at y = 0.03, the slab holds that wall and spans its z extent (0.038 m).
    Rx = geometry.rot_x(np.pi / 2)[None]
    assert slab_contacts(pts, np.zeros((1, 3)), Rx, (0.04,), GripperModel())["count"][0, 0] == 0
    out = slab_contacts(pts, np.array([[0, 0.03, 0]]), Rx, (0.04,), GripperModel())
    assert out["count"][0, 0] == 20 * 20
    assert np.isclose(out["y_max"][0, 0] - out["y_min"][0, 0], 0.038)
    # Nothing in reach: empty slab.
    out = slab_contacts(pts, np.array([[1.0, 0, 0]]), R, (0.04,), GripperModel())
    assert out["count"][0, 0] == 0 and out["i1"][0, 0] == -1


def test_cap_per_object_matches_a_loop():
    rng = np.random.default_rng(1)
    g = ga.make_grasps(np.tile(np.eye(3), (60, 1, 1)), rng.normal(size=(60, 3)), 0.05,
                       scores=rng.random(60), object_ids=rng.integers(0, 4, 60))
    keep = cap_per_object(g, 5)
    expect = []
    for oid in range(4):
        idx = np.flatnonzero(g[:, ga.OBJECT_ID] == oid)
        expect += idx[np.argsort(-g[idx, ga.SCORE])][:5].tolist()
    assert sorted(keep.tolist()) == sorted(expect)
    assert len(cap_per_object(g[:0], 5)) == 0


def test_gripper_segments_geometry():
    R = geometry.rot_z(0.5)
    g = ga.make_grasps(R[None], np.array([[0.1, 0.2, 0.5]]), 0.06, depths=0.03)
    seg = gripper_segments(g)[0]
    x, y = R[:, 0], R[:, 1]
    t = np.array([0.1, 0.2, 0.5])
    assert np.allclose(seg[0, 1], t + 0.03 * x - 0.03 * y)   # left fingertip
    assert np.allclose(seg[1, 1], t + 0.03 * x + 0.03 * y)   # right fingertip
    assert np.isclose(np.linalg.norm(seg[2, 1] - seg[2, 0]), 0.06)  # palm spans the width
    assert np.allclose(seg[0, 0], t - 0.02 * x - 0.03 * y)


@pytest.mark.parametrize("shape", [(0, 3)])
def test_empty_inputs(shape):
    out = estimate_normals(np.zeros((10, 10)), K, np.zeros((10, 10), np.int32),
                           np.zeros(0, int), np.zeros(0, int))
    assert out["normals"].shape == shape
    out = slab_contacts(np.zeros(shape), np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)), (0.02,),
                        GripperModel())
    assert np.all(out["i1"] == -1)


def _slab_reference(points, t, R, depths, gripper, normals, tube, tol):
    """Dense float64 reference of slab_contacts: every (candidate, point) pair, one at a time
    per candidate and depth (a plain loop: the independent implementation)."""
    D, C = len(depths), len(R)
    out = {k: np.full((D, C), v) for k, v in
           dict(count=0, y_min=np.inf, y_max=-np.inf, i1=-1, i2=-1, cos1=np.inf, cos2=np.inf).items()}
    h2, db, wmax = gripper.height / 2, gripper.depth_base, gripper.max_width
    for c in range(C):
        local = (points - t[c]) @ R[c]
        ny = normals @ R[c][:, 1]
        x, y, z = local.T
        for k, d in enumerate(depths):
            slab = (np.abs(z) < h2) & (x > -db) & (x < d) & (np.abs(y) < wmax)
            out["count"][k, c] = slab.sum()
            if slab.any():
                out["y_min"][k, c], out["y_max"][k, c] = y[slab].min(), y[slab].max()
            tub = (np.abs(z) < tube) & (np.abs(x - d) < tube) & (x > -db) & (np.abs(y) < wmax)
            if not tub.any():
                continue
            idx = np.flatnonzero(tub)
            i1 = idx[np.argmin(y[idx])]   # argmin: the first (lowest index) of equal minima
            i2 = idx[np.argmax(y[idx])]
            out["i1"][k, c], out["i2"][k, c] = i1, i2
            out["cos1"][k, c] = np.min(-ny[idx][y[idx] <= y[i1] + tol])
            out["cos2"][k, c] = np.min(ny[idx][y[idx] >= y[i2] - tol])
    return out


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_slab_contacts_match_a_dense_loop(seed):
    # Coordinates on a 1/1024 m grid and signed-permutation rotations: every grasp-frame
    # coordinate is exact in float32 and no point sits on a slab bound (0.01 * 1024 is not an
    # integer), so the sparse, float32 implementation must agree exactly with the loop;
    # many equal y values exercise the tie rule (lowest point index).
    rng = np.random.default_rng(seed)
    P, C = int(rng.integers(1, 200)), int(rng.integers(1, 40))
    pts = rng.integers(-60, 61, size=(P, 3)) / 1024.0
    perms = np.array([np.eye(3)[list(p)] for p in
                      [(0, 1, 2), (1, 2, 0), (2, 0, 1), (0, 2, 1), (2, 1, 0), (1, 0, 2)]])
    R = perms[rng.integers(0, 6, C)] * rng.choice([-1.0, 1.0], size=(C, 1, 3))
    R[np.linalg.det(R) < 0, :, 2] *= -1  # proper rotations
    t = pts[rng.integers(0, P, C)] + rng.integers(-5, 6, size=(C, 3)) / 1024.0
    nrm = rng.normal(size=(P, 3))
    depths = (0.01, 0.02, 0.03, 0.04)
    got = slab_contacts(pts, t, R, depths, GripperModel(), normals=nrm, jaw_tube_m=0.004,
                        contact_tol_m=0.003)
    ref = _slab_reference(pts, t, R, depths, GripperModel(), nrm, 0.004, 0.003)
    for k in ("count", "y_min", "y_max", "i1", "i2"):
        assert np.array_equal(got[k], ref[k]), k
    for k in ("cos1", "cos2"):
        assert np.allclose(got[k], ref[k], atol=1e-5), k
