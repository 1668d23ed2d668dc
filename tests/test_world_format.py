"""The GraspNet-1Billion reader/writer: conventions on a hand-written view, round trips, bad input."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
import scipy.io
import trimesh

from gsj import geometry, graspnet
from gsj.cli import main
from gsj.errors import GsjError

from world_fixtures import tiny_world

K_FULL = np.array([[631.55, 0, 638.43], [0, 631.21, 366.50], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    return tiny_world(tmp_path_factory)


def _hand_written_root(tmp_path):
    """A one-view root written with cv2 / scipy / numpy directly (not with gsj's writer)."""
    root = tmp_path / "gn"
    cdir = root / "scenes" / "scene_0003" / "kinect"
    for sub in ("rgb", "depth", "label", "meta", "annotations"):
        (cdir / sub).mkdir(parents=True)
    depth = np.zeros((6, 8), np.uint16)
    depth[1, 2] = 1234
    depth[4, 5] = 500
    depth[2, 7] = 65535
    label = np.zeros((6, 8), np.uint8)
    label[1, 2] = 3   # object id 2
    label[4, 5] = 8   # object id 7
    cv2.imwrite(str(cdir / "depth" / "0005.png"), depth)
    cv2.imwrite(str(cdir / "label" / "0005.png"), label)
    cv2.imwrite(str(cdir / "rgb" / "0005.png"), np.full((6, 8, 3), (10, 20, 30), np.uint8))  # BGR on disk
    T_a = geometry.make_transform(geometry.rot_x(0.3), [0.1, -0.2, 0.7])
    T_b = geometry.make_transform(geometry.rot_z(-1.0), [0.0, 0.05, 0.6])
    poses = np.stack([T_a[:3], T_b[:3]], axis=-1)  # (3, 4, 2)
    scipy.io.savemat(str(cdir / "meta" / "0005.mat"), {
        "cls_indexes": np.array([[3, 8]]), "poses": poses, "intrinsic_matrix": K_FULL,
        "factor_depth": np.array([[1000]])})
    cam_poses = np.stack([np.eye(4)] * 6)
    cam_poses[5] = geometry.make_transform(geometry.rot_y(0.2), [0.01, 0.02, 0.03])
    np.save(cdir / "camera_poses.npy", cam_poses)
    np.save(cdir / "cam0_wrt_table.npy", geometry.make_transform(np.eye(3), [0, 0, 0.5]))
    np.save(cdir / "camK.npy", K_FULL)
    for obj in (2, 7):
        mdir = root / "models" / f"{obj:03d}"
        mdir.mkdir(parents=True)
        trimesh.creation.box(extents=(0.01 * (obj + 1), 0.02, 0.03)).export(mdir / "nontextured.ply")
    return root, T_a, T_b, cam_poses[5]


def test_reader_follows_graspnet_conventions_on_a_hand_written_view(tmp_path):
    root, T_a, T_b, cam_pose = _hand_written_root(tmp_path)
    v = graspnet.load_view(root, 3, "kinect", 5)
    assert v.depth_m.dtype == np.float32 and v.label.dtype == np.int32
    assert v.depth_m[1, 2] == np.float32(1.234) and v.depth_m[4, 5] == np.float32(0.5)  # depth / 1000
    assert v.depth_m[2, 7] == np.float32(65.535) and v.depth_m[0, 0] == 0
    assert v.depth_clean_m is None  # real data has no clean depth
    np.testing.assert_array_equal(v.object_ids, [2, 7])  # cls_indexes - 1
    assert set(np.unique(v.label)) == {0, 3, 8}  # label stored as id + 1
    np.testing.assert_allclose(v.poses, np.stack([T_a, T_b]))
    np.testing.assert_allclose(v.K, K_FULL)
    np.testing.assert_allclose(v.camera_pose, cam_pose)
    np.testing.assert_allclose(v.T_table_cam, geometry.make_transform(np.eye(3), [0, 0, 0.5]) @ cam_pose)
    np.testing.assert_array_equal(v.read_rgb()[0, 0], [30, 20, 10])  # returned as RGB
    pts, ids = graspnet.observed_points(v, per_object=True)
    assert pts.shape == (3, 3) and pts.dtype == np.float32
    # Row-major order of valid pixels: (1,2), (2,7), (4,5); x = (u - cx) z / fx as graspnetAPI.
    np.testing.assert_array_equal(ids, [2, -1, 7])
    np.testing.assert_allclose(pts[0], [(2 - 638.43) * 1.234 / 631.55, (1 - 366.50) * 1.234 / 631.21, 1.234], rtol=1e-6)
    with pytest.raises(GsjError, match="depth_clean"):
        graspnet.observed_points(v, clean=True)
    meshes = graspnet.load_meshes(root, v.object_ids)
    np.testing.assert_allclose(meshes[7].extents, [0.08, 0.02, 0.03], atol=1e-7)
    assert graspnet.scene_ids(root) == [3]
    assert graspnet.list_views(root, "kinect") == [(3, 5)]
    assert graspnet.list_views(root, "realsense") == []


def test_generated_view_reads_back_what_was_written(world_root):
    root = world_root
    assert graspnet.scene_ids(root) == [0, 1]
    assert graspnet.list_views(root, "realsense") == [(0, 0), (0, 1), (1, 0), (1, 1)]
    for camera in graspnet.CAMERAS:
        v = graspnet.load_view(root, 1, camera, 1)
        ids = np.loadtxt(graspnet.scene_dir(root, 1) / "object_id_list.txt", dtype=np.int64, ndmin=1)
        np.testing.assert_array_equal(v.object_ids, ids)
        assert v.depth_m.shape == (180, 320) and v.depth_clean_m.shape == (180, 320)
        # Label values are exactly the scene's ids + 1 (plus 0).
        assert set(np.unique(v.label)) <= {0, *(ids + 1).tolist()}
        assert len(set(np.unique(v.label)) - {0}) >= 2
        # The meta's raw numbers: cls_indexes 1-based, poses (3,4,n).
        mat = scipy.io.loadmat(graspnet.meta_path(root, 1, camera, 1))
        np.testing.assert_array_equal(mat["cls_indexes"].reshape(-1), ids + 1)
        assert mat["poses"].shape == (3, 4, len(ids)) and float(mat["factor_depth"][0, 0]) == 1000.0
        # GraspNet-1Billion's dtypes: integer class indexes, float32 poses.
        assert mat["cls_indexes"].dtype == np.int32 and mat["poses"].dtype == np.float32
        # The stored depth PNG is uint16 mm of the observed depth.
        raw = cv2.imread(str(graspnet.image_path(root, 1, camera, "depth", 1)), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16
        np.testing.assert_array_equal(v.depth_m, raw.astype(np.float32) / np.float32(1000))
        # Annotation xml (graspnetAPI reads children by position) agrees with the meta poses.
        top = ET.parse(graspnet.annotation_path(root, 1, camera, 1)).getroot()
        assert [c.tag for c in top[0]] == ["obj_id", "obj_name", "obj_path", "pos_in_world", "ori_in_world"]
        xml_ids, xml_T = graspnet.read_annotation(graspnet.annotation_path(root, 1, camera, 1))
        np.testing.assert_array_equal(xml_ids, ids)
        np.testing.assert_allclose(xml_T, v.poses, atol=1e-6)  # meta poses are float32
        # Poses are consistent: T_cam_obj = inv(T_table_cam) @ T_table_obj is the same object
        # placement seen from every view.
        v0 = graspnet.load_view(root, 1, camera, 0)
        np.testing.assert_allclose(v.T_table_cam @ v.poses, v0.T_table_cam @ v0.poses, atol=1e-6)
        # rs_wrt_kn[v]: the realsense pose in the kinect frame of the same view.
        rs = np.load(graspnet.scene_dir(root, 1) / "rs_wrt_kn.npy")
        assert rs.shape == (2, 4, 4)
        vk, vr = graspnet.load_view(root, 1, "kinect", 1), graspnet.load_view(root, 1, "realsense", 1)
        np.testing.assert_allclose(vk.T_table_cam @ rs[1], vr.T_table_cam, atol=1e-9)
        np.testing.assert_allclose(v0.camera_pose, np.eye(4), atol=1e-12)
    # Clean depth at the object pixels equals the depth of the model surface: back-projected
    # points lie on the posed meshes (within the 1 mm quantisation).
    v = graspnet.load_view(root, 0, "kinect", 0)
    meshes = graspnet.load_meshes(root, v.object_ids)
    pts, ids = graspnet.observed_points(v, per_object=True, clean=True)
    i = int(v.object_ids[0])
    sel = pts[ids == i].astype(np.float64)
    assert len(sel) > 20
    T = v.poses[0]
    local = geometry.transform_points(geometry.invert(T), sel)
    _, dist, _ = trimesh.proximity.closest_point(meshes[i], local)
    assert np.max(dist) < 2e-3
    # The realsense rides at the configured mount offset from the kinect.
    vr = graspnet.load_view(root, 0, "realsense", 0)
    np.testing.assert_allclose(geometry.invert(v.T_table_cam) @ vr.T_table_cam,
                               geometry.make_transform(np.eye(3), [0.0, -0.06, 0.0]), atol=1e-12)


def test_writer_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    depth_mm = rng.integers(0, 3000, (7, 9)).astype(np.uint16)
    label = rng.integers(0, 5, (7, 9)).astype(np.uint8)
    for img in (rgb, depth_mm, label):
        path = tmp_path / f"{img.dtype}{img.ndim}.png"
        graspnet.write_png(path, img)
        back = graspnet.read_png(path)
        assert back.dtype == img.dtype
        np.testing.assert_array_equal(back, img)
    ids = np.array([4, 0, 11])
    poses = np.stack([geometry.make_transform(R, rng.normal(size=3)) for R in geometry.random_rotations(rng, 3)])
    (tmp_path / "m.mat").write_bytes(graspnet.encode_meta(ids, poses, K_FULL))
    meta = graspnet.read_meta(tmp_path / "m.mat")
    np.testing.assert_array_equal(meta["object_ids"], ids)
    np.testing.assert_array_equal(meta["poses"][:, :3], poses[:, :3].astype(np.float32))
    np.testing.assert_array_equal(meta["K"], K_FULL)
    assert graspnet.encode_meta(ids, poses, K_FULL) == graspnet.encode_meta(ids, poses, K_FULL)  # no timestamp
    (tmp_path / "a.xml").write_bytes(graspnet.encode_annotation(ids, poses))
    xml_ids, xml_T = graspnet.read_annotation(tmp_path / "a.xml")
    np.testing.assert_array_equal(xml_ids, ids)
    np.testing.assert_allclose(xml_T, poses, atol=1e-7)
    np.testing.assert_array_equal(graspnet.depth_to_mm(np.array([0.0, 0.0004, 0.0016, 1.2345, 70.0])),
                                  [0, 0, 2, 1234, 65535])


@pytest.mark.parametrize("angle", [0.0, 1e-4, 1.0, np.pi - 1e-6, np.pi])
def test_quaternions_match_transforms3d_convention(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = geometry.axis_angle_to_matrix(axis, angle)
    q = graspnet.matrix_to_quaternion(R)
    # [w, x, y, z] = [cos(a/2), sin(a/2) axis], w >= 0.
    expect = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
    assert np.allclose(q, expect, atol=1e-6) or (abs(q[0]) < 1e-6 and np.allclose(q, -expect, atol=1e-6))
    np.testing.assert_allclose(graspnet.quaternion_to_matrix(q), R, atol=1e-12)


def _copy(world_root, tmp_path):
    dst = tmp_path / "w"
    shutil.copytree(world_root, dst)
    return dst


def _check(root, capsys):
    rc = main(["world", "--check", str(root), "--no-progress"])
    return rc, capsys.readouterr()


def test_check_passes_on_a_good_world(world_root, capsys):
    rc, cap = _check(world_root, capsys)
    assert rc == 0
    assert "2 scenes, 4 kinect views, 4 realsense views" in cap.out


def test_bad_input_gives_exit_2_naming_the_file(world_root, tmp_path, capsys):
    root = _copy(world_root, tmp_path)
    # Corrupt PNG.
    bad = graspnet.image_path(root, 1, "kinect", "depth", 0)
    bad.write_bytes(bad.read_bytes()[:40])
    rc, cap = _check(root, capsys)
    assert rc == 2 and str(bad) in cap.err and "not a readable PNG" in cap.err
    shutil.copy(graspnet.image_path(world_root, 1, "kinect", "depth", 0), bad)
    # Depth of the wrong dtype (8-bit) and of the wrong shape.
    cv2.imwrite(str(bad), np.zeros((180, 320), np.uint8))
    rc, cap = _check(root, capsys)
    assert rc == 2 and str(bad) in cap.err and "uint16" in cap.err
    cv2.imwrite(str(bad), np.zeros((10, 10), np.uint16))
    rc, cap = _check(root, capsys)
    assert rc == 2 and str(graspnet.image_path(root, 1, "kinect", "label", 0)) in cap.err and "depth image" in cap.err
    shutil.copy(graspnet.image_path(world_root, 1, "kinect", "depth", 0), bad)
    # Meta without poses.
    meta = graspnet.meta_path(root, 0, "realsense", 1)
    m = scipy.io.loadmat(meta)
    scipy.io.savemat(meta, {"cls_indexes": m["cls_indexes"], "intrinsic_matrix": m["intrinsic_matrix"]})
    rc, cap = _check(root, capsys)
    assert rc == 2 and str(meta) in cap.err and "no 'poses'" in cap.err
    shutil.copy(graspnet.meta_path(world_root, 0, "realsense", 1), meta)
    # Object id without a model.
    obj = int(graspnet.load_view(root, 0, "kinect", 0).object_ids[0])
    model = graspnet.model_path(root, obj)
    model.unlink()
    rc, cap = _check(root, capsys)
    assert rc == 2 and str(model) in cap.err and f"object id {obj} has no model" in cap.err
    # Missing / malformed root.
    rc, cap = _check(tmp_path / "nope", capsys)
    assert rc == 2 and "does not exist" in cap.err
    rc, cap = _check(graspnet.scene_dir(root, 0), capsys)
    assert rc == 2 and "no 'scenes' directory" in cap.err


def test_missing_view_and_scene_are_clear_errors(world_root):
    with pytest.raises(GsjError, match=r"view 7 of scene 0 \(kinect\) does not exist \(views present: 0, 1\)"):
        graspnet.load_view(world_root, 0, "kinect", 7)
    with pytest.raises(GsjError, match=r"scene 9 does not exist .* \(scenes: 0, 1\)"):
        graspnet.load_view(world_root, 9, "kinect", 0)
    with pytest.raises(GsjError, match="camera 'zed'"):
        graspnet.load_view(world_root, 0, "zed", 0)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 1e-3),
       st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_annotation_pose_round_trip_property(q, t):
    R = graspnet.quaternion_to_matrix(np.array(q))
    assert geometry.is_rotation(R, atol=1e-9)
    T = geometry.make_transform(R, t)
    q2 = graspnet.matrix_to_quaternion(R)
    assert q2[0] >= 0 and abs(np.linalg.norm(q2) - 1) < 1e-12
    # Same rotation up to the quaternion's sign.
    qn = np.array(q) / np.linalg.norm(q)
    assert min(np.abs(q2 - qn).max(), np.abs(q2 + qn).max()) < 1e-7
    ids, Ts = _read_back_xml(graspnet.encode_annotation([5], T[None]))
    np.testing.assert_array_equal(ids, [5])
    np.testing.assert_allclose(Ts[0], T, atol=2e-8)


def _read_back_xml(data: bytes):
    import os
    import tempfile

    fd, name = tempfile.mkstemp(suffix=".xml")
    try:
        os.write(fd, data)
        os.close(fd)
        return graspnet.read_annotation(name)
    finally:
        os.unlink(name)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 70, allow_nan=False), min_size=1, max_size=50))
def test_depth_mm_quantisation_property(depths):
    d = np.array(depths)
    mm = graspnet.depth_to_mm(d)
    assert mm.dtype == np.uint16
    back = mm.astype(np.float64) / 1000.0
    ok = d < 65.5345
    assert np.all(np.abs(back[ok] - d[ok]) <= 0.0005 + 1e-12)  # half a millimetre
    assert np.all(mm[~ok] == 65535)


# ----------------------------------------------------------------------------- check: rigid poses, unfinished views

def test_rigid_errors_known_values():
    R = geometry.rot_z(0.7) @ geometry.rot_x(-1.2)
    T = geometry.make_transform(R, [0.1, 0.2, 0.9])
    scaled = T.copy()
    scaled[:3, :3] *= 1.01                       # R^T R = 1.0201 I, det = 1.030301
    mirrored = T.copy()
    mirrored[:3, 0] *= -1                        # orthonormal, det -1
    bottom = T.copy()
    bottom[3, 2] = 0.5
    nan = T.copy()
    nan[1, 3] = np.nan
    err = graspnet.rigid_errors(np.stack([T, scaled, mirrored, bottom, nan]))
    assert err[0] < 1e-12
    np.testing.assert_allclose(err[1:4], [1.01 ** 3 - 1, 2.0, 0.5], rtol=1e-9)
    assert err[4] == np.inf


def _set_object_pose(meta, i, fn):
    m = scipy.io.loadmat(meta)
    poses = np.array(m["poses"], np.float64)
    poses[:, :, i] = fn(poses[:, :, i])
    m = {k: v for k, v in m.items() if not k.startswith("__")}
    m["poses"] = poses
    scipy.io.savemat(meta, m)


def test_check_refuses_non_rigid_and_non_finite_poses(world_root, tmp_path, capsys):
    root = _copy(world_root, tmp_path)
    meta = graspnet.meta_path(root, 0, "kinect", 1)
    ids = graspnet.read_meta(meta)["object_ids"]
    for change, words in [(lambda P: np.concatenate([P[:, :3] * 1.01, P[:, 3:]], 1), "not a rigid transform"),
                          (lambda P: np.concatenate([-P[:, :1], P[:, 1:]], 1), "not a rigid transform"),
                          (lambda P: np.where(np.arange(4) == 3, np.nan, P), "non-finite")]:
        shutil.copy(graspnet.meta_path(world_root, 0, "kinect", 1), meta)
        _set_object_pose(meta, 1, change)
        rc, cap = _check(root, capsys)
        assert rc == 2 and len(cap.err.strip().splitlines()) == 1
        assert str(meta) in cap.err and words in cap.err and f"object {int(ids[1])}" in cap.err
        assert "world ok" not in cap.out
    # float32 rounding of a rigid pose (what real GraspNet .mat files hold) is accepted.
    shutil.copy(graspnet.meta_path(world_root, 0, "kinect", 1), meta)
    _set_object_pose(meta, 1, lambda P: P.astype(np.float32).astype(np.float64))
    rc, cap = _check(root, capsys)
    assert rc == 0, cap.err
    # Camera poses and the table alignment are checked too.
    cam = graspnet.camera_dir(root, 1, "realsense") / "camera_poses.npy"
    poses = np.load(cam)
    poses[1, :3, :3] *= 2.0
    np.save(cam, poses)
    rc, cap = _check(root, capsys)
    assert rc == 2 and str(cam) in cap.err and "camera pose 1" in cap.err and "not a rigid" in cap.err


def test_check_flags_unfinished_views(world_root, tmp_path, capsys):
    root = _copy(world_root, tmp_path)
    cdir = graspnet.camera_dir(root, 0, "kinect")
    (cdir / graspnet.DONE_DIR / "0001.json").unlink()  # gsj world was killed before the marker
    rc, cap = _check(root, capsys)
    assert rc == 2 and str(cdir) in cap.err and "view 1 is unfinished" in cap.err
    assert ".gsj_done/0001.json" in cap.err and "gsj world --resume" in cap.err
    shutil.copy(graspnet.camera_dir(world_root, 0, "kinect") / graspnet.DONE_DIR / "0001.json",
                cdir / graspnet.DONE_DIR / "0001.json")
    rgb = graspnet.image_path(root, 1, "realsense", "rgb", 0)
    rgb.unlink()  # a view with its depth, label and meta but no rgb
    rc, cap = _check(root, capsys)
    assert rc == 2 and "view 0 is unfinished" in cap.err and "rgb/0000.png" in cap.err
    shutil.copy(graspnet.image_path(world_root, 1, "realsense", "rgb", 0), rgb)
    # A copy of the real dataset has no world.json and no markers: views are judged by their files.
    (root / "world.json").unlink()
    for d in root.rglob(graspnet.DONE_DIR):
        shutil.rmtree(d)
    rc, cap = _check(root, capsys)
    assert rc == 0, cap.err
    graspnet.annotation_path(root, 0, "kinect", 0).unlink()
    rc, cap = _check(root, capsys)
    assert rc == 2 and "annotations/0000.xml" in cap.err and "complete or remove" in cap.err
