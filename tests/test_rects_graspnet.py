"""GraspNet-1Billion planar rectangle labels (``<camera>/rect/%04d.npy``) of generated worlds:
the projection by hand, the files against graspnetAPI's own derivation (its code copied
verbatim), the way back through graspnetAPI's ``RectGraspGroup.to_grasp_group``, the
per-consumer check, resume, and ``gsj rect-prep --config.source=graspnet_rect``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from gsj import graspnet
from gsj.labels import dense
from gsj.rects import graspnet as rg
from world_fixtures import REPO, tiny_world

pytestmark = pytest.mark.xdist_group("rects_graspnet")
LABELS_CONFIG = str(REPO / "configs" / "world_labels.py") + ":tiny"


# ----------------------------------------------------------- graspnetAPI 1.2.11, verbatim
# graspnetAPI/utils/utils.py get_batch_key_points, batch_rgbdxyz_2_rgbxy_depth,
# batch_key_points_2_tuple, batch_framexy_depth_2_xyz, batch_center_depth,
# batch_key_point_2_rotation and graspnetAPI/grasp.py RectGraspGroup.batch_get_key_points /
# to_grasp_group (github.com/graspnet/graspnetAPI); the only change: the intrinsics are an
# argument ``intrinsics`` instead of ``get_camera_intrinsic(camera)`` (GraspNet's fixed 1280x720
# ones), because a generated world's images have their own K.
def get_batch_key_points(centers, Rs, widths):
    depth_base = 0.02
    height = 0.02
    key_points = np.zeros((centers.shape[0], 4, 3), dtype=np.float32)
    key_points[:, :, 0] -= depth_base
    key_points[:, 1:, 1] -= widths[:, np.newaxis] / 2
    key_points[:, 2, 2] += height / 2
    key_points[:, 3, 2] -= height / 2
    key_points = np.matmul(Rs, key_points.transpose(0, 2, 1)).transpose(0, 2, 1)
    key_points = key_points + centers[:, np.newaxis, :]
    return key_points


def batch_rgbdxyz_2_rgbxy_depth(points, intrinsics):
    fx, fy = intrinsics[0, 0], intrinsics[1, 1]
    cx, cy = intrinsics[0, 2], intrinsics[1, 2]
    s = 1000.0
    depths = s * points[:, 2]
    coords_x = points[:, 0] / points[:, 2] * fx + cx
    coords_y = points[:, 1] / points[:, 2] * fy + cy
    coords = np.stack([coords_x, coords_y], axis=-1)
    return coords, depths


def batch_key_points_2_tuple(key_points, scores, object_ids, intrinsics):
    centers, _ = batch_rgbdxyz_2_rgbxy_depth(key_points[:, 0, :], intrinsics)
    opens, _ = batch_rgbdxyz_2_rgbxy_depth(key_points[:, 1, :], intrinsics)
    lefts, _ = batch_rgbdxyz_2_rgbxy_depth(key_points[:, 2, :], intrinsics)
    rights, _ = batch_rgbdxyz_2_rgbxy_depth(key_points[:, 3, :], intrinsics)
    heights = np.linalg.norm(lefts - rights, axis=-1, keepdims=True)
    tuples = np.concatenate([centers, opens, heights, scores[:, np.newaxis], object_ids[:, np.newaxis]],
                            axis=-1).astype(np.float32)
    return tuples


def to_rect_grasp_group(grasp_group_array, intrinsics):
    """GraspGroup.to_rect_grasp_group on the (N, 17) array (its properties inlined)."""
    tranlations = grasp_group_array[:, 13:16]
    rotations = grasp_group_array[:, 4:13].reshape((-1, 3, 3))
    widths = grasp_group_array[:, 1]
    scores = grasp_group_array[:, 0]
    object_ids = np.round(grasp_group_array[:, 16]).astype(np.int32)
    mask = (rotations[:, 2, 0] > 0.99)
    tranlations, widths, scores = tranlations[mask], widths[mask], scores[mask]
    rotations, object_ids = rotations[mask], object_ids[mask]
    if tranlations.shape[0] == 0:
        return None
    k_points = get_batch_key_points(tranlations, rotations, widths)
    k_points = k_points.reshape([-1, 3])
    k_points = k_points.reshape([-1, 4, 3])
    return batch_key_points_2_tuple(k_points, scores, object_ids, intrinsics)


def batch_framexy_depth_2_xyz(pixel_x, pixel_y, depth, intrinsics):
    fx, fy = intrinsics[0, 0], intrinsics[1, 1]
    cx, cy = intrinsics[0, 2], intrinsics[1, 2]
    z = depth
    x = z / fx * (pixel_x - cx)
    y = z / fy * (pixel_y - cy)
    return x, y, z


def batch_center_depth(depths, centers, open_points, upper_points):
    x = np.round(centers[:, 0]).astype(np.int32)
    y = np.round(centers[:, 1]).astype(np.int32)
    return depths[y, x]


def batch_key_point_2_rotation(centers_xyz, open_points_xyz, upper_points_xyz):
    open_points_vector = open_points_xyz - centers_xyz
    upper_points_vector = upper_points_xyz - centers_xyz
    open_point_norm = np.linalg.norm(open_points_vector, axis=1).reshape(-1, 1)
    upper_point_norm = np.linalg.norm(upper_points_vector, axis=1).reshape(-1, 1)
    unit_open_points_vector = open_points_vector / np.hstack((open_point_norm, open_point_norm, open_point_norm))
    unit_upper_points_vector = upper_points_vector / np.hstack((upper_point_norm, upper_point_norm, upper_point_norm))
    num = open_points_vector.shape[0]
    x_axis = np.hstack((np.zeros((num, 1)), np.zeros((num, 1)), np.ones((num, 1)))).astype(np.float32).reshape(-1, 3, 1)
    rotations = np.dstack((x_axis, unit_open_points_vector.reshape((-1, 3, 1)), unit_upper_points_vector.reshape((-1, 3, 1))))
    return rotations


def rect_to_grasp_group(rect_grasp_group_array, intrinsics, depths):
    """RectGraspGroup(path).batch_get_key_points + to_grasp_group -> the (N, 17) array."""
    EPS = 1e-8
    open_points = rect_grasp_group_array[:, 2:4]
    centers = rect_grasp_group_array[:, 0:2]
    heights = (rect_grasp_group_array[:, 4]).reshape((-1, 1))
    open_point_vector = open_points - centers
    norm_open_point_vector = np.linalg.norm(open_point_vector, axis=1).reshape(-1, 1)
    unit_open_point_vector = open_point_vector / np.hstack((norm_open_point_vector, norm_open_point_vector))
    counter_clock_wise_rotation_matrix = np.array([[0, -1], [1, 0]])
    upper_points = np.einsum('ij,njk->nik', counter_clock_wise_rotation_matrix,
                             unit_open_point_vector.reshape(-1, 2, 1)).reshape(-1, 2) * np.hstack([heights, heights]) / 2 + centers
    depths_2d = batch_center_depth(depths, centers, open_points, upper_points) / 1000.0
    valid_mask1 = np.abs(depths_2d) > EPS
    valid_mask2 = np.linalg.norm(centers - open_points, axis=1) > EPS
    valid_mask3 = np.linalg.norm(centers - upper_points, axis=1) > EPS
    valid_mask4 = np.linalg.norm(upper_points - open_points, axis=1) > EPS
    valid_mask = np.logical_and(np.logical_and(valid_mask1, valid_mask2), np.logical_and(valid_mask3, valid_mask4))
    centers = centers[valid_mask]
    open_points = open_points[valid_mask]
    upper_points = upper_points[valid_mask]
    depths_2d = depths_2d[valid_mask]
    valid_num = centers.shape[0]
    centers_xyz = np.array(batch_framexy_depth_2_xyz(centers[:, 0], centers[:, 1], depths_2d, intrinsics)).T
    open_points_xyz = np.array(batch_framexy_depth_2_xyz(open_points[:, 0], open_points[:, 1], depths_2d, intrinsics)).T
    upper_points_xyz = np.array(batch_framexy_depth_2_xyz(upper_points[:, 0], upper_points[:, 1], depths_2d, intrinsics)).T
    depths = 0.02 * np.ones((valid_num, 1))
    heights = (np.linalg.norm(upper_points_xyz - centers_xyz, axis=1) * 2).reshape((-1, 1))
    widths = (np.linalg.norm(open_points_xyz - centers_xyz, axis=1) * 2).reshape((-1, 1))
    scores = (rect_grasp_group_array[:, 5])[valid_mask].reshape((-1, 1))
    object_ids = np.round(rect_grasp_group_array[:, 6]).astype(np.int32)[valid_mask].reshape((-1, 1))
    translations = centers_xyz
    rotations = batch_key_point_2_rotation(centers_xyz, open_points_xyz, upper_points_xyz).reshape((-1, 9))
    return np.hstack((scores, widths, heights, depths, rotations, translations, object_ids)).astype(np.float64)


# ------------------------------------------------------------------- hand-made labels
def _one_object(points, T_cam_obj, valid, fric=0.3, width=0.04, n_views=300):
    """Dense labels of one object where only the (point, view, angle, depth) in ``valid`` are
    good (friction ``fric``, no collision) and every other grid grasp is labelled -1."""
    n = len(points)
    offsets = np.zeros((n, n_views, 12, 4, 3), np.float32)
    offsets[..., 0] = dense.grid_angles()[None, None, :, None]
    offsets[..., 1] = np.float32(dense.DEPTHS)
    offsets[..., 2] = width
    scores = np.full((n, n_views, 12, 4), -1.0, np.float32)
    for idx in valid:
        scores[idx] = fric
    return points.astype(np.float32), offsets, scores, np.zeros(scores.shape, bool), T_cam_obj


def _pose_mapping_grid_rotation_to(R_cam, view, angle, t_cam, p_model):
    """T_cam_obj that maps grid rotation (view, angle) to R_cam and model point p_model to t_cam."""
    Rg = dense.grid_rotations()[view, angle].astype(np.float64)
    T = np.eye(4)
    T[:3, :3] = R_cam @ Rg.T
    T[:3, 3] = t_cam - T[:3, :3] @ p_model
    return T


R_TOP_DOWN = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])   # columns: approach +z, closing +x, height +y
K_TEST = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


def test_a_top_down_grasp_projects_to_the_hand_computed_rectangle():
    p = np.array([[0.0, 0.0, 0.0]])
    T = _pose_mapping_grid_rotation_to(R_TOP_DOWN, 17, 5, np.array([0.01, -0.02, 0.5]), p[0])
    obj = _one_object(p, T, [(0, 17, 5, 2)], fric=0.3, width=0.04)
    rects = rg.view_rect_grasps([(7, *obj)], K_TEST)
    assert rects.dtype == np.float32 and rects.shape == (1, 7)
    # graspnetAPI's key points sit depth_base = 0.02 m behind the grasp point: z = 0.48.
    # centre (0.01, -0.02) -> (320 + 500*0.01/0.48, 240 - 500*0.02/0.48); the open point is
    # 0.02 m (half the width) along -x; the height 0.02 m along y spans 500*0.02/0.48 px.
    z = 0.48
    expect = [320 + 500 * 0.01 / z, 240 - 500 * 0.02 / z, 320 - 500 * 0.01 / z, 240 - 500 * 0.02 / z,
              500 * 0.02 / z, np.float32(1.1) - np.float32(0.3), 7]
    np.testing.assert_allclose(rects[0], expect, atol=2e-4)
    assert rects[0, 5] == np.float32(1.1) - np.float32(0.3)          # loadGrasp's score, bit for bit
    # gsj's (cx, cy, w, h, theta): w = 2 |open - centre|, theta = pi (open is at -x) -> wrapped to -pi/2..pi/2
    np.testing.assert_allclose(rg.rect_grasps_to_rects(rects)[0],
                               [expect[0], expect[1], 2 * 500 * 0.02 / z, 500 * 0.02 / z, 0.0], atol=2e-4)
    # tilted 10 degrees off the optical axis (cos 0.985 < 0.99): not a planar grasp
    c, s = np.cos(np.deg2rad(10)), np.sin(np.deg2rad(10))
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ R_TOP_DOWN
    T2 = _pose_mapping_grid_rotation_to(tilt, 17, 5, np.array([0.01, -0.02, 0.5]), p[0])
    assert rg.view_rect_grasps([(7, *_one_object(p, T2, [(0, 17, 5, 2)]))], K_TEST).shape == (0, 7)
    # friction above rect_max_friction, or colliding: not written
    assert rg.view_rect_grasps([(7, *_one_object(p, T, [(0, 17, 5, 2)], fric=1.0))], K_TEST,
                               max_friction=0.9).shape == (0, 7)
    pts, off, sc, coll, T_ = obj
    assert rg.view_rect_grasps([(7, pts, off, sc, np.ones_like(coll), T_)], K_TEST).shape == (0, 7)


def test_rects_go_back_to_the_6dof_grasps_through_graspnetapis_to_grasp_group():
    # three grasp points 6 cm apart, every grid grasp valid: the rect file holds every grasp
    # whose approach lies within 8.1 deg of the optical axis (several views, 12 angles, 4 depths)
    p = np.array([[0.0, 0.0, 0.0], [0.06, 0.0, 0.0], [0.0, 0.06, 0.0]])
    T = _pose_mapping_grid_rotation_to(R_TOP_DOWN, 17, 5, np.array([0.01, -0.02, 0.5]), p[0])
    pts, off, sc, coll, _ = _one_object(p, T, [], width=0.05)
    sc[:] = 0.4
    rects = rg.view_rect_grasps([(3, pts, off, sc, coll, T)], K_TEST)
    # the same through graspnetAPI: loadGrasp's 6-DOF array, then to_rect_grasp_group (verbatim)
    R = np.einsum("ij,vajk->vaik", T[:3, :3], dense.grid_rotations().astype(np.float64))
    t = p @ T[:3, :3].T + T[:3, 3]
    g = np.zeros((3, 300, 12, 4, 17), np.float32)
    g[..., 0] = np.float32(1.1) - sc
    g[..., 1], g[..., 2], g[..., 3] = off[..., 2], 0.02, off[..., 1]
    g[..., 4:13] = R.reshape(1, 300, 12, 1, 9)
    g[..., 13:16] = t[:, None, None, None, :]
    g[..., 16] = 3
    api = to_rect_grasp_group(g.reshape(-1, 17), K_TEST)
    assert len(rects) == len(api) and len(rects) >= 3 * 12 * 4
    np.testing.assert_allclose(rects, api, atol=1e-3)
    np.testing.assert_array_equal(rects[:, 5:], api[:, 5:])
    # back: a depth image that sees each grasp point at its own depth (the object's surface)
    keep = R[:, :, 2, 0] > 0.99                                         # (V, A)
    pi = np.nonzero(np.broadcast_to(keep[None, :, :, None], sc.shape))[0]  # point of each row
    depth = np.zeros((480, 640))
    px = np.round(rects[:, :2]).astype(int)
    depth[px[:, 1], px[:, 0]] = 1000 * t[pi, 2]
    back = rect_to_grasp_group(rects.astype(np.float64), K_TEST, depth)
    assert len(back) == len(rects)
    approach = back[:, 4:13].reshape(-1, 3, 3)[:, :, 0]
    np.testing.assert_array_equal(approach, np.tile([0.0, 0.0, 1.0], (len(back), 1)))
    orig = g.reshape(-1, 17)[np.broadcast_to(keep[None, :, :, None], sc.shape).reshape(-1)]
    assert (np.einsum("ij,ij->i", orig[:, 4:13].reshape(-1, 3, 3)[:, :, 0], approach) > 0.99).all()
    # translation: the centre key point seen at the grasp point's depth: within the 2 cm
    # depth_base times the tilt (<= 2.8 mm) and the perspective of the 2 cm offset (<= 2.2 mm)
    err = np.linalg.norm(back[:, 13:16] - orig[:, 13:16], axis=1)
    assert err.max() < 0.005, err.max()
    np.testing.assert_allclose(back[:, 13:16][:, 2], orig[:, 15], atol=1e-6)
    # width: graspnetAPI unprojects the open point at the grasp point's depth, not the palm's
    np.testing.assert_allclose(back[:, 1], orig[:, 1] * 0.5 / 0.48, rtol=0.03)
    np.testing.assert_array_equal(back[:, 16], 3)


# ---------------------------------------------------------------- a hand-labelled world
def _write_fake_labels(root, seed=0, n_points=6):
    """Random dense labels for every model of a world and collision labels for every scene, with
    the markers and labels.json of a finished 'gsj world-labels' run of configs/world_labels.py:tiny."""
    from gsj import atomic, configlib
    from gsj.labelling import world_labels as wl

    rng = np.random.default_rng(seed)
    ids = sorted({int(i) for s in graspnet.scene_ids(root)
                  for i in (graspnet.scene_dir(root, s) / "object_id_list.txt").read_text().split()})
    store = {}
    for oid in ids:
        points = rng.normal(scale=0.02, size=(n_points, 3)).astype(np.float32)
        offsets = np.zeros((n_points, 300, 12, 4, 3), np.float32)
        offsets[..., 0] = dense.grid_angles()[None, None, :, None]
        offsets[..., 1] = np.float32(dense.DEPTHS)
        offsets[..., 2] = rng.uniform(0.01, 0.1, offsets.shape[:4])
        grid = np.float32([-1, *dense.FRICTION_GRID])
        scores = grid[rng.integers(0, len(grid), offsets.shape[:4])]
        atomic.write_bytes(graspnet.grasp_label_path(root, oid), graspnet.encode_npz(dict(points=points, offsets=offsets, scores=scores)))
        atomic.write_json(wl.object_marker(root, oid), dict(points=n_points, grasps=int(scores.size), seconds=1.0))
        store[oid] = scores.shape
    for s in graspnet.scene_ids(root):
        order, _ = graspnet.scene_objects_in_table(root, s)
        arrs = {f"arr_{i}": rng.random(store[int(o)]) < 0.3 for i, o in enumerate(order.tolist())}
        atomic.write_bytes(graspnet.collision_label_path(root, s), graspnet.encode_npz(arrs))
        atomic.write_json(wl.scene_marker(root, s), dict(objects=len(order), grasps=1, seconds=1.0))
    cfg = json.loads(configlib.config_to_json(configlib.load_config(LABELS_CONFIG)))
    atomic.write_json(root / "grasp_label" / wl.LABELS_JSON, dict(config=cfg, format="GraspNet-1Billion"))


@pytest.fixture(scope="module")
def fake_world(tmp_path_factory):
    """The tiny world (2 scenes x 2 views x 2 cameras) with hand-made labels and its rect files."""
    from gsj.labelling.rect_labels import label_scene_rects

    root = tmp_path_factory.mktemp("rect_world") / "world"
    shutil.copytree(tiny_world(tmp_path_factory), root)
    _write_fake_labels(root)
    for s in graspnet.scene_ids(root):
        label_scene_rects(root, {}, s)
    return root


def test_rect_files_are_what_graspnetapis_generator_writes(fake_world):
    """exam_generate_rectangle_grasp.py: loadGrasp(6d, fric_coef_thresh=1.0) -> to_rect_grasp_group."""
    from test_world_labels import _load_grasp_like_graspnetapi

    total = 0
    for s in graspnet.scene_ids(fake_world):
        for camera in graspnet.CAMERAS:
            K = np.load(graspnet.camera_dir(fake_world, s, camera) / "camK.npy")
            for v in graspnet.view_ids(fake_world, s, camera):
                rects = np.load(graspnet.camera_dir(fake_world, s, camera) / "rect" / f"{v:04d}.npy")
                api = to_rect_grasp_group(_load_grasp_like_graspnetapi(fake_world, s, v, camera, 1.0), K)
                api = np.zeros((0, 7), np.float32) if api is None else api
                assert rects.dtype == np.float32 and rects.shape == api.shape
                np.testing.assert_allclose(rects, api, atol=2e-3)       # pixels (float32 key points there)
                np.testing.assert_array_equal(rects[:, 5:], api[:, 5:])  # scores, object ids, row order
                total += len(rects)
    assert total > 100


def test_check_for_graspnetapi_names_the_missing_rect_files(fake_world, tmp_path):
    from gsj.world import consumers

    def missing(root):
        return {kind: (n, str(first)) for kind, n, first in consumers.check_consumer(root, "graspnetapi")["missing"]}

    m = missing(fake_world)
    # the 2 views present of each scene have their files; graspnetAPI loops over 256
    assert m["kinect/rect/%04d.npy"][0] == 2 * 254 and m["realsense/rect/%04d.npy"][0] == 2 * 254
    assert m["kinect/rect/%04d.npy"][1].endswith("scene_0000/kinect/rect/0002.npy")
    root = tmp_path / "w"
    shutil.copytree(fake_world, root)
    (graspnet.camera_dir(root, 1, "realsense") / "rect" / "0000.npy").unlink()
    assert missing(root)["realsense/rect/%04d.npy"][0] == 2 * 254 + 1


def _label_cli(root, *extra, env=None):
    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "gsj.cli", "world-labels", "--root", str(root), "--config",
                           LABELS_CONFIG, *extra], capture_output=True, text=True, env=e, cwd=str(REPO))


def _rect_bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / "scenes").glob("*/*/rect/*.npy"))}


def test_world_labels_writes_rects_and_a_killed_run_resumes_to_the_same_bytes(fake_world, tmp_path):
    from gsj.labelling.rect_labels import rect_marker

    ref = _rect_bytes(fake_world)
    assert len(ref) == 2 * 2 * 2
    root = tmp_path / "w"
    shutil.copytree(fake_world, root)
    for p in (root / "scenes").glob("*/*/rect"):
        shutil.rmtree(p)
    for s in (0, 1):
        rect_marker(root, s).unlink()
    # objects and scenes are done (their markers): only the rect stage runs; killed after scene 0
    r = _label_cli(root, "--resume", env={"GSJ_TEST_KILL_AFTER_UNITS": "1"})
    assert r.returncode == -9, r.stderr
    assert rect_marker(root, 0).is_file() and not rect_marker(root, 1).is_file()
    r = _label_cli(root, "--resume")
    assert r.returncode == 0, r.stderr
    assert "0 objects and 0 scenes labelled now" in r.stdout and "(1 scenes now)" in r.stdout
    n = sum(len(np.load(root / k)) for k in ref)
    assert f"rect labels: {n:,} rectangles in 8 views" in r.stdout
    assert _rect_bytes(root) == ref


def test_rect_prep_reads_graspnet_rect_files(fake_world, tmp_path):
    from gsj import configlib
    from gsj.records import rect_records as rr
    from gsj.records.rect_prep import run_rect_prep
    from gsj.rects import readers

    samples = list(readers.read_graspnet_rects(fake_world, "realsense"))
    assert [s.name for s in samples] == [f"scene_{s:04d}/realsense/{v:04d}" for s in (0, 1) for v in (0, 1)]
    assert [s.group for s in samples] == [0, 0, 1, 1]
    for s in samples:
        rows = np.load(graspnet.camera_dir(fake_world, s.group, "realsense") / "rect" / f"{s.name[-4:]}.npy")
        assert s.rects.shape == (len(rows), 5) and s.rgb.shape[:2] == s.depth_m.shape
        np.testing.assert_array_equal(s.scores, rows[:, 5])
        # a row by hand: centre, twice the centre-to-open distance, height, angle of open - centre
        d = rows[:, 2:4].astype(np.float64) - rows[:, :2]
        np.testing.assert_allclose(s.rects[:, :4], np.c_[rows[:, :2], 2 * np.hypot(d[:, 0], d[:, 1]), rows[:, 4]],
                                   rtol=1e-6, atol=1e-4)
        back = s.rects[:, :2] + 0.5 * s.rects[:, 2:3] * np.c_[np.cos(s.rects[:, 4]), np.sin(s.rects[:, 4])]
        other = 2 * s.rects[:, :2] - back                               # theta is mod pi: either end
        ok = np.minimum(np.abs(back - rows[:, 2:4]).max(1), np.abs(other - rows[:, 2:4]).max(1))
        assert ok.max() < 1e-3
    cfg = configlib.load_config(str(REPO / "configs" / "rects.py") + ":tiny")
    cfg = configlib.apply_overrides(cfg, {"source": "graspnet_rect", "data_root": str(fake_world),
                                          "graspnet_camera": "realsense", "friction_threshold": "0.5"})
    out = tmp_path / "records"
    summary = run_rect_prep(cfg, out)
    total = sum(len(s.rects) for s in samples)
    good = sum(int((np.float32(1.1) - s.scores <= np.float32(0.5) + 1e-6).sum()) for s in samples)
    assert summary["stats"]["grasps"] == total and summary["stats"]["positive_grasps"] == good
    assert sorted(summary["groups"]["train"] + summary["groups"]["test"]) == [0, 1]  # one split per scene
    test = rr.load_rect_split(out, "test")
    assert set(test["group"].tolist()) == set(summary["groups"]["test"])


def test_rect_prep_on_a_world_without_rect_files_or_with_a_corrupt_one_says_so(fake_world, tmp_path,
                                                                               tmp_path_factory):
    def prep(root, out):
        return subprocess.run([sys.executable, "-m", "gsj.cli", "rect-prep", "--config",
                               str(REPO / "configs" / "rects.py") + ":tiny", "--config.source=graspnet_rect",
                               f"--config.data_root={root}", "--out", str(out)],
                              capture_output=True, text=True, cwd=str(REPO))

    r = prep(tiny_world(tmp_path_factory), tmp_path / "a")   # the unlabelled tiny world
    assert r.returncode == 2 and "no kinect/rect/%04d.npy files" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "a").exists()
    w = tmp_path / "w"
    shutil.copytree(fake_world, w)
    bad = graspnet.camera_dir(w, 1, "kinect") / "rect" / "0001.npy"
    np.save(bad, np.zeros((3, 5), np.float32))
    r = prep(w, tmp_path / "b")
    assert r.returncode == 2 and str(bad) in r.stderr and "(N, 7)" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "b").exists()
