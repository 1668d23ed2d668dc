import numpy as np
import pytest

from gsj import geometry as g


def test_invert_and_compose_are_identity():
    rng = np.random.default_rng(0)
    R = g.random_rotations(rng, 5)
    T = g.make_transform(R, rng.normal(size=(5, 3)))
    np.testing.assert_allclose(T @ g.invert(T), np.broadcast_to(np.eye(4), (5, 4, 4)), atol=1e-12)


def test_axis_angle_quarter_turn_about_z():
    R = g.rot_z(np.pi / 2)
    np.testing.assert_allclose(R @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-12)


def test_random_rotations_are_rotations_and_angle_between():
    rng = np.random.default_rng(1)
    R = g.random_rotations(rng, 100)
    assert g.is_rotation(R).all()
    np.testing.assert_allclose(g.rotation_angle_between(R, R @ g.rot_x(0.3)), 0.3, atol=1e-6)
    bad = R.copy()
    bad[0, 0, 0] = np.nan
    bad[1] *= 2
    assert not g.is_rotation(bad)[0] and not g.is_rotation(bad)[1] and g.is_rotation(bad)[2]


def test_project_backproject_round_trip():
    K = g.intrinsics(631.55, 631.21, 638.43, 366.50)
    depth = np.full((720, 1280), 0.7)
    pts = g.backproject(depth, K)
    uv, z = g.project(pts, K)
    v, u = np.mgrid[0:720, 0:1280]
    np.testing.assert_allclose(uv[..., 0], u, atol=1e-9)
    np.testing.assert_allclose(uv[..., 1], v, atol=1e-9)
    np.testing.assert_allclose(z, 0.7)


def test_scale_intrinsics_keeps_pixel_centres():
    K = g.intrinsics(600.0, 600.0, 639.5, 359.5)  # principal point at the image centre
    K2 = g.scale_intrinsics(K, 0.25)
    assert K2[0, 2] == pytest.approx(159.5) and K2[1, 2] == pytest.approx(89.5)
    assert K2[0, 0] == pytest.approx(150.0)


def test_look_at_points_z_at_target():
    T = g.look_at([0.0, -0.5, 0.5], [0.0, 0.0, 0.0])
    assert g.is_rotation(T[:3, :3])
    target_cam = g.transform_points(g.invert(T), np.zeros(3))
    np.testing.assert_allclose(target_cam[:2], 0.0, atol=1e-12)
    assert target_cam[2] == pytest.approx(np.sqrt(0.5))
    # world up appears as image "up" (negative camera y)
    up_cam = g.transform_vectors(g.invert(T), np.array([0.0, 0.0, 1.0]))
    assert up_cam[1] < 0


def _voxel_means_loop(points, voxel, extra=None):
    """Independent reference: a dict from voxel index to the points in it, in sorted index order."""
    groups = {}
    for i, p in enumerate(points):
        groups.setdefault(tuple(int(np.floor(c / voxel)) for c in p), []).append(i)
    keys = sorted(groups)
    means = np.array([points[groups[k]].mean(axis=0) for k in keys])
    return means if extra is None else (means, np.array([extra[groups[k]].mean(axis=0) for k in keys]))


def test_voxel_downsample_known_case():
    # Two points in voxel (0, 0, 0), one in (-1, 0, 0) (floor, not truncation), one in (0, 0, 3).
    p = np.array([[0.001, 0.002, 0.003], [0.009, 0.004, 0.001], [-0.001, 0.005, 0.005], [0.005, 0.005, 0.031]])
    out = g.voxel_downsample(p, 0.01)
    np.testing.assert_allclose(out, [[-0.001, 0.005, 0.005], [0.005, 0.003, 0.002], [0.005, 0.005, 0.031]])
    assert g.voxel_downsample(np.zeros((0, 3)), 0.01).shape == (0, 3)
    np.testing.assert_array_equal(g.voxel_downsample(p, 0.0), p)       # voxel <= 0: no downsampling


def test_voxel_downsample_equals_a_loop_and_ignores_input_order():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(3000, 3)) * [0.05, 0.08, 0.02] + [0.3, -0.2, 0.6]
    n = rng.normal(size=(3000, 3))
    ref, ref_n = _voxel_means_loop(p, 0.01, n)
    got, got_n = g.voxel_downsample(p, 0.01, n)
    assert len(got) == len(ref) < len(p)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_n, ref_n, rtol=0, atol=1e-12)
    perm = rng.permutation(len(p))
    np.testing.assert_allclose(g.voxel_downsample(p[perm], 0.01), got, rtol=0, atol=1e-12)
    # A cloud too wide to pack the voxel index in one int64 takes the row grouping: same answer.
    far = np.concatenate([p, [[1e14, -1e14, 1e14]]])
    np.testing.assert_allclose(g.voxel_downsample(far, 0.01), _voxel_means_loop(far, 0.01), rtol=0, atol=1e-12)


def test_random_rotations_are_the_quaternion_formula():
    # Normalised Gaussian quaternions (w, x, y, z) in the rng's draw order, by the textbook formula.
    q = np.random.default_rng(7).normal(size=(4, 4))
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    expect = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)
    np.testing.assert_allclose(g.random_rotations(np.random.default_rng(7), 4), expect, atol=1e-12)


def test_voxel_downsample_empty_cloud_with_normals():
    # An empty cloud with its (0, 3) normals (the antipodal estimator's extrusion of a view whose
    # surface gives no extruded points) returns two empty (0, 3) arrays instead of raising.
    from gsj.geometry import voxel_downsample
    p, n = voxel_downsample(np.zeros((0, 3)), 0.005, np.zeros((0, 3)))
    assert p.shape == (0, 3) and n.shape == (0, 3)
    p, w = voxel_downsample(np.zeros((0, 3)), 0.005, np.zeros((0,)))
    assert p.shape == (0, 3) and w.shape == (0, 1)
