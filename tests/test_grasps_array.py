"""Grasp array layout, conversions, validation and .npy round trip (graspnetAPI layout)."""

import numpy as np
import pytest

from gsj.errors import GsjError
from gsj.geometry import intrinsics, random_rotations, rot_y, rot_z
from gsj.grasps import (GRASP_ARRAY_LEN, GripperModel, grasp_object_ids, grasp_poses,
                        grasp_rotations, grasp_translations, grasps_from_poses, grasps_to_rects,
                        load_grasps, make_grasps, save_grasps, validate_grasps)


def test_layout_matches_graspnetapi_columns():
    R = rot_z(0.3)
    g = make_grasps(R[None], [[0.1, 0.2, 0.3]], 0.05, scores=0.7, heights=0.02, depths=0.03,
                    object_ids=4)
    assert g.shape == (1, GRASP_ARRAY_LEN) and g.dtype == np.float32
    # graspnetAPI Grasp: [score, width, height, depth, R(9) row-major, t(3), object_id]
    np.testing.assert_allclose(g[0, :4], [0.7, 0.05, 0.02, 0.03], rtol=1e-6)
    np.testing.assert_allclose(g[0, 4:13], R.reshape(9), atol=1e-7)
    np.testing.assert_allclose(g[0, 13:16], [0.1, 0.2, 0.3], rtol=1e-6)
    assert g[0, 16] == 4 and grasp_object_ids(g)[0] == 4


def test_pose_round_trip():
    rng = np.random.default_rng(0)
    R = random_rotations(rng, 5)
    t = rng.normal(size=(5, 3))
    g = make_grasps(R, t, 0.04)
    T = grasp_poses(g)
    np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-6)
    np.testing.assert_allclose(T[:, :3, 3], t, atol=1e-6)
    np.testing.assert_allclose(grasps_from_poses(T, 0.04), g)
    np.testing.assert_allclose(grasp_rotations(g), R, atol=1e-6)
    np.testing.assert_allclose(grasp_translations(g), t, atol=1e-6)


def test_save_load_round_trip_plain_npy(tmp_path):
    rng = np.random.default_rng(1)
    g = make_grasps(random_rotations(rng, 7), rng.normal(size=(7, 3)), 0.05, scores=rng.random(7))
    p = tmp_path / "g.npy"
    save_grasps(p, g)
    raw = np.load(p, allow_pickle=False)  # what GraspGroup().from_npy does
    assert raw.shape == (7, 17) and raw.dtype == np.float32
    np.testing.assert_array_equal(load_grasps(p), g)


@pytest.mark.parametrize("bad, msg", [
    (np.zeros((3, 16), np.float32), "shape"),
    (np.zeros((17,), np.float32), "shape"),
])
def test_wrong_shape(bad, msg):
    with pytest.raises(GsjError, match=msg):
        validate_grasps(bad)


def test_nan_nonorthonormal_width_empty():
    g = make_grasps(np.eye(3)[None].repeat(3, 0), np.zeros((3, 3)), 0.05)
    bad = g.copy(); bad[1, 13] = np.nan
    with pytest.raises(GsjError, match="NaN"):
        validate_grasps(bad, "x.npy")
    bad = g.copy(); bad[2, 4] = 2.0
    with pytest.raises(GsjError, match="orthonormal"):
        validate_grasps(bad)
    bad = g.copy(); bad[0, 4:13] = np.diag([1.0, 1.0, -1.0]).reshape(9)  # reflection
    with pytest.raises(GsjError, match="orthonormal"):
        validate_grasps(bad)
    bad = g.copy(); bad[0, 1] = 0.15
    with pytest.raises(GsjError, match="widths outside"):
        validate_grasps(bad)
    bad = g.copy(); bad[0, 1] = -0.01
    with pytest.raises(GsjError, match="widths outside"):
        validate_grasps(bad)
    assert validate_grasps(g[:0]).shape == (0, 17)
    with pytest.raises(GsjError, match="empty"):
        validate_grasps(g[:0], allow_empty=False)


def test_load_refuses_pickle_and_missing(tmp_path):
    with pytest.raises(GsjError, match="does not exist"):
        load_grasps(tmp_path / "nope.npy")
    p = tmp_path / "obj.npy"
    np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(GsjError):
        load_grasps(p)


def test_gripper_defaults_and_clip():
    gm = GripperModel()
    assert (gm.height, gm.finger_width, gm.depth_base, gm.max_width) == (0.02, 0.01, 0.02, 0.1)
    np.testing.assert_allclose(gm.clip_widths(np.array([-0.1, 0.05, 0.2])), [0, 0.05, 0.1])


def test_rect_conversion_top_down():
    # approach along camera z (R[:, 0] = z), closing axis along camera x
    R = np.stack([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]], axis=1)
    assert np.allclose(np.linalg.det(R), 1)
    K = intrinsics(500, 500, 320, 240)
    g = make_grasps(np.stack([R, rot_y(0.5) @ R]), [[0.0, 0.0, 0.5], [0, 0, 0.5]], 0.04,
                    scores=[0.9, 0.8], object_ids=[2, 3])
    rects, keep = grasps_to_rects(g, K)
    assert keep.tolist() == [True, False]
    # graspnetAPI's key points lie depth_base = 0.02 m behind t along the approach, at z = 0.48:
    # centre (320, 240); open point 0.02 m along -x -> u = 320 - 500*0.02/0.48; height 500*0.02/0.48
    np.testing.assert_allclose(rects[0], [320, 240, 320 - 500 * 0.02 / 0.48, 240, 500 * 0.02 / 0.48, 0.9, 2],
                               atol=1e-3)
