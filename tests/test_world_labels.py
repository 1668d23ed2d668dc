"""Generated worlds for graspnetAPI / graspnet-baseline: format details, per-consumer check,
dense grasp labels and collision labels (GraspNet-1Billion's grasp_label / collision_label)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gsj import graspnet
from gsj.world import consumers
from world_fixtures import tiny_world

# the labelled world is built once per worker: keep its tests on one worker
pytestmark = pytest.mark.xdist_group("world_labels")


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    return tiny_world(tmp_path_factory)


def _gsj(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "gsj.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_check_for_each_consumer_names_what_is_missing(world_root, tmp_path):
    root = tmp_path / "w"
    shutil.copytree(world_root, root)
    ok = _gsj("world", "--check", str(root), "--for", "gsj")
    assert ok.returncode == 0 and ok.stdout.startswith("gsj: ok:"), ok.stderr
    api = consumers.check_consumer(root, "graspnetapi")
    missing = {kind: n for kind, n, _ in api["missing"]}
    # 2 scenes x 2 views are present of the 256 graspnetAPI loops over; no labels, sdf, obj.
    assert missing["grasp_label/%03d_labels.npz"] == 88
    assert missing["collision_label/scene_%04d/collision_labels.npz"] == 2
    assert missing["models/%03d/textured.sdf"] == 88 and missing["models/%03d/nontextured.ply"] == 82
    assert missing["kinect/rgb/%04d.png"] == 2 * 254 and missing["kinect/rect/%04d.npy"] == 2 * 256
    assert "scene_%04d/rs_wrt_kn.npy" not in missing and "kinect/camK.npy" not in missing
    base = consumers.check_consumer(root, "baseline")
    bmissing = {kind: n for kind, n, _ in base["missing"]}
    assert bmissing["grasp_label/%03d_labels.npz"] == 87  # object 18 is skipped by load_grasp_labels
    assert "kinect/annotations/%04d.xml" not in bmissing
    assert any("1280x720" in p for p in base["problems"])
    r = _gsj("world", "--check", str(root), "--for", "baseline")
    assert r.returncode == 2 and "baseline: missing 87 x grasp_label/%03d_labels.npz" in r.stderr
    assert "Traceback" not in r.stderr
    # Removing a file gsj reads is named for gsj too.
    (root / "scenes" / "scene_0001" / "realsense" / "cam0_wrt_table.npy").unlink()
    r = _gsj("world", "--check", str(root), "--for", "gsj")
    assert r.returncode == 2 and "gsj: missing 1 x realsense/cam0_wrt_table.npy" in r.stderr


def test_graspnet_preset_matches_the_tools_splits_and_image_size():
    from world_fixtures import WORLD_CONFIG
    from gsj import configlib
    from gsj.world.generate import image_size

    cfg = configlib.load_config(f"{WORLD_CONFIG}:graspnet")
    scenes = range(cfg.first_scene, cfg.first_scene + cfg.num_scenes)
    assert set(consumers.SPLITS["train"]) | set(consumers.SPLITS["test_novel"]) <= set(scenes)
    assert image_size(cfg) == consumers.IMAGE_SIZE and cfg.num_views == consumers.NUM_VIEWS
    assert cfg.num_models == consumers.NUM_MODELS


# --------------------------------------------------------------------------- dense labels
from gsj.labels import dense  # noqa: E402


def _grid_geometry(points, depths=dense.DEPTHS):
    """Fingertip centres c (Np, V, A, D, 3) and closing axes y (V, A, 3) of the grid."""
    R = dense.grid_rotations().astype(np.float64)
    x, y = R[..., 0], R[..., 1]
    d = np.asarray(depths)
    c = points[:, None, None, None, :] + d[None, None, None, :, None] * x[None, :, :, None, :]
    return c, np.broadcast_to(y[None, :, :, None, :], c.shape)


def _analytic_min_friction(s_in, n_in, s_out, n_out, yy, max_width=0.1, margin=0.005):
    """Contacts on the line c + s y at s_in (normal n_in) and s_out: min friction or inf."""
    half = 0.5 * max_width
    ok = np.isfinite(s_in) & np.isfinite(s_out) & (s_in < s_out) & (s_in >= -half) & (s_out <= half)
    ok &= 2 * np.maximum(np.abs(s_in), np.abs(s_out)) + 2 * margin <= max_width
    with np.errstate(divide="ignore", invalid="ignore"):
        cos1 = np.abs(np.einsum("...i,...i->...", n_in, yy))
        cos2 = np.abs(np.einsum("...i,...i->...", n_out, yy))
        mu = np.maximum(np.sqrt(1 - np.minimum(cos1, 1) ** 2) / cos1, np.sqrt(1 - np.minimum(cos2, 1) ** 2) / cos2)
    return np.where(ok, mu, np.inf)


def _box_contacts(c, yy, half_ext):
    """Slab intersection of the lines with an axis-aligned box: (s_in, n_in, s_out, n_out)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half_ext - c) / yy
        t2 = (half_ext - c) / yy
    inside = np.abs(c) < half_ext
    lo = np.where(yy == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(yy == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    k_in, k_out = lo.argmax(-1), hi.argmin(-1)
    s_in, s_out = lo.max(-1), hi.min(-1)
    eye = np.eye(3)
    return s_in, eye[k_in], s_out, eye[k_out]


def _box_edge_contacts(c, yy, half_ext, tol=1e-6):
    """Lines whose entry or exit point lies within tol of two faces (an edge, or a line grazing
    a face's plane): the contact normal is ambiguous there."""
    s_in, _, s_out, _ = _box_contacts(c, yy, half_ext)
    out = np.zeros(s_in.shape, bool)
    for s in (s_in, s_out):
        p = c + np.where(np.isfinite(s), s, 0)[..., None] * yy
        out |= np.isfinite(s) & (s_in < s_out) & ((np.abs(p) > half_ext - tol).sum(-1) >= 2)
    return out


def _ladder(mu, grid=dense.FRICTION_GRID):
    idx = np.searchsorted(np.asarray(grid), mu, side="left")
    return np.where(idx < len(grid), np.asarray(grid)[np.minimum(idx, len(grid) - 1)], -1.0)


def test_box_dense_labels_have_the_analytic_min_friction():
    import trimesh

    ext = np.array([0.04, 0.06, 0.09])
    mesh = trimesh.creation.box(ext)
    points = dense.sample_grasp_points(mesh, 0.03)
    assert np.abs(mesh.nearest.signed_distance(points)).max() < 1e-7  # on the surface (float32)
    lab = dense.dense_object_labels(mesh, points)
    c, yy = _grid_geometry(points.astype(np.float64))
    mu = _analytic_min_friction(*_box_contacts(c, yy, ext / 2), yy)
    edge = _box_edge_contacts(c, yy, ext / 2)
    assert edge.mean() < 0.01
    mu[edge] = lab["min_friction"][edge]  # contacts on an edge: any adjacent face's normal is right
    found = np.isfinite(mu)
    assert 0.02 < found.mean() < 0.9 and np.array_equal(found, np.isfinite(lab["min_friction"]))
    np.testing.assert_allclose(lab["min_friction"][found], mu[found], atol=1e-5)
    boundary = np.abs(mu[..., None] - np.asarray(dense.FRICTION_GRID)).min(-1) < 1e-5
    np.testing.assert_array_equal(lab["scores"][~boundary], _ladder(mu)[~boundary].astype(np.float32))
    assert lab["offsets"].shape == points.shape[:1] + (300, 12, 4, 3)
    # width: the farther contact's distance from the fingertip centre, both sides, + 5 mm each
    s_in, _, s_out, _ = _box_contacts(c, yy, ext / 2)
    w = 2 * np.maximum(np.abs(s_in), np.abs(s_out)) + 0.01
    np.testing.assert_allclose(lab["offsets"][..., 2][found & ~edge], w[found & ~edge], atol=1e-5)
    np.testing.assert_array_equal(lab["offsets"][..., 1], np.broadcast_to(np.float32(dense.DEPTHS), mu.shape))


def _cylinder_contacts(c, yy, r, h):
    """The lines against the solid cylinder x^2 + y^2 <= r^2, |z| <= h/2: (s_in, n_in, s_out, n_out)."""
    a = yy[..., 0] ** 2 + yy[..., 1] ** 2
    b = 2 * (c[..., 0] * yy[..., 0] + c[..., 1] * yy[..., 1])
    cc = c[..., 0] ** 2 + c[..., 1] ** 2 - r * r
    disc = b * b - 4 * a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0))
        s1, s2 = (-b - sq) / (2 * a), (-b + sq) / (2 * a)
        z1, z2 = (-h / 2 - c[..., 2]) / yy[..., 2], (h / 2 - c[..., 2]) / yy[..., 2]
    s1 = np.where(disc > 0, s1, np.inf)
    s2 = np.where(disc > 0, s2, -np.inf)
    zin = np.abs(c[..., 2]) < h / 2
    zlo = np.where(yy[..., 2] == 0, np.where(zin, -np.inf, np.inf), np.minimum(z1, z2))
    zhi = np.where(yy[..., 2] == 0, np.where(zin, np.inf, -np.inf), np.maximum(z1, z2))
    s_in, s_out = np.maximum(s1, zlo), np.minimum(s2, zhi)

    def normal(s, side):
        p = c + np.where(np.isfinite(s), s, 0)[..., None] * yy
        radial = np.concatenate([p[..., :2] / r, np.zeros_like(p[..., :1])], -1)
        return np.where(side[..., None], radial, np.array([0.0, 0.0, 1.0]))

    return s_in, normal(s_in, s1 >= zlo), s_out, normal(s_out, s2 <= zhi)


def test_cylinder_dense_labels_have_the_analytic_min_friction():
    import trimesh

    r, h = 0.025, 0.08
    mesh = trimesh.creation.cylinder(radius=r, height=h, sections=720)
    points = dense.sample_grasp_points(mesh, 0.03)
    lab = dense.dense_object_labels(mesh, points)
    c, yy = _grid_geometry(points.astype(np.float64))
    mu = _analytic_min_friction(*_cylinder_contacts(c, yy, r, h), yy)
    both = np.isfinite(mu) & np.isfinite(lab["min_friction"])
    assert 0.05 < both.mean() and (np.isfinite(mu) != np.isfinite(lab["min_friction"])).mean() < 0.01
    # 720 facets: a facet normal is within 0.25 deg of the radial normal
    err = np.abs(lab["min_friction"][both] - mu[both])
    assert np.quantile(err / (1 + mu[both] ** 2), 0.999) < 0.01
    clear = both & (np.abs(mu[..., None] - np.asarray(dense.FRICTION_GRID)).min(-1) > 0.02)
    np.testing.assert_array_equal(lab["scores"][clear], _ladder(mu)[clear].astype(np.float32))
    # a grasp straight through the axis needs no friction: lowest grid level
    assert (lab["scores"][clear & (mu < 1e-6)] == np.float32(0.1)).all() and (clear & (mu < 1e-6)).any()


# ------------------------------------------------------------------- a labelled tiny world
LABELS_CONFIG = "configs/world_labels.py:tiny"


def _densify_models(root, max_edge_m=0.004):
    """The models' PLYs with a vertex every <= 4 mm (gsj.world.dexnet.dense_mesh, the same surface):
    mode graspnetapi takes the PLY's vertices as the collision and assignment cloud, as graspnetAPI
    does, so GraspNet-format worlds need dense model files (a no-op where they are dense already)."""
    import trimesh

    from gsj import atomic
    from gsj.world import dexnet

    for path in sorted((root / "models").glob("*/nontextured.ply")):
        mesh = trimesh.load(path, force="mesh", process=False)
        atomic.write_bytes(path, graspnet.encode_ply(dexnet.dense_mesh(mesh, max_edge_m)))


def _labels_scene():
    """The per-view labeller settings the world's labels were made with (configs/world_labels.py
    scene: mode graspnetapi), so both sides of a comparison follow the same rules."""
    from gsj import configlib
    from world_fixtures import REPO

    return configlib.load_config(str(REPO / "configs" / "world_labels.py") + ":tiny").scene


@pytest.fixture(scope="module")
def labelled_world(tmp_path_factory):
    """1 scene x 2 views of 3 objects (box, cylinder, ellipsoid), labelled on the full 300 x 12 x 4 grid."""
    from gsj import configlib
    from world_fixtures import REPO, tiny_config
    from gsj.world.generate import generate_world
    from gsj.labelling.world_labels import label_world

    root = tmp_path_factory.mktemp("labelled") / "world"
    generate_world(tiny_config(num_scenes=1, num_models=3, min_objects=3, max_objects=3), root, progress=False)
    _densify_models(root)
    cfg = configlib.load_config(str(REPO / "configs" / "world_labels.py") + ":tiny")
    summary = label_world(root, cfg)
    return root, summary


def _load_grasp_like_graspnetapi(root, scene, ann_id, camera, fric_coef_thresh=0.4):
    """graspnetAPI 1.2's GraspNet.loadGraspLabels / loadCollisionLabels / loadGrasp(format='6d'),
    step for step (file names, dtype casts, masks, the grasp frame and the 17-float layout)."""
    import os

    from gsj.graspnet import read_annotation

    camera_poses = np.load(os.path.join(root, 'scenes', 'scene_%04d' % scene, camera, 'camera_poses.npy'))
    camera_pose = camera_poses[ann_id]
    obj_list, mats = read_annotation(os.path.join(root, 'scenes', 'scene_%04d' % scene, camera,
                                                  'annotations', '%04d.xml' % ann_id))
    pose_list = [np.dot(camera_pose, mat) for mat in mats]              # get_obj_pose_list
    grasp_labels = {}
    for i in obj_list:                                                  # loadGraspLabels
        f = np.load(os.path.join(root, 'grasp_label', '{}_labels.npz'.format(str(i).zfill(3))))
        grasp_labels[i] = (f['points'].astype(np.float32), f['offsets'].astype(np.float32),
                           f['scores'].astype(np.float32))
    labels = np.load(os.path.join(root, 'collision_label', 'scene_' + str(scene).zfill(4), 'collision_labels.npz'))
    collision_dump = [labels['arr_{}'.format(j)] for j in range(len(labels))]   # loadCollisionLabels
    num_views, num_angles, num_depths = 300, 12, 4
    template_views = dense.generate_views(num_views)[np.newaxis, :, np.newaxis, np.newaxis, :]
    template_views = np.tile(template_views, [1, 1, num_angles, num_depths, 1])
    out = []
    for i, (obj_idx, trans) in enumerate(zip(obj_list, pose_list)):
        sampled_points, offsets, fric_coefs = grasp_labels[obj_idx]
        collision = collision_dump[i]
        num_points = sampled_points.shape[0]
        target_points = np.tile(sampled_points[:, np.newaxis, np.newaxis, np.newaxis, :],
                                [1, num_views, num_angles, num_depths, 1])
        views = np.tile(template_views, [num_points, 1, 1, 1, 1])
        angles, depths, widths = offsets[..., 0], offsets[..., 1], offsets[..., 2]
        mask1 = (fric_coefs <= fric_coef_thresh) & (fric_coefs > 0) & ~collision
        target_points = target_points[mask1]
        target_points = target_points @ trans[:3, :3].T + trans[:3, 3]          # transform_points
        inv = np.linalg.inv(camera_pose)
        target_points = target_points @ inv[:3, :3].T + inv[:3, 3]
        views, angles, depths, widths = views[mask1], angles[mask1], depths[mask1], widths[mask1]
        fric = fric_coefs[mask1]
        Rs = dense.viewpoint_params_to_matrix(-views, angles)
        Rs = np.matmul(trans[np.newaxis, :3, :3], Rs)
        Rs = np.matmul(inv[np.newaxis, :3, :3], Rs)
        n = widths.shape[0]
        out.append(np.hstack([(1.1 - fric).reshape(-1, 1), widths.reshape(-1, 1), 0.02 * np.ones((n, 1)),
                              depths.reshape(-1, 1), Rs.reshape(-1, 9), target_points,
                              obj_idx * np.ones((n, 1), dtype=np.int32)]).astype(np.float32))
    return np.concatenate(out)


@pytest.mark.slow
def test_label_files_have_graspnet_keys_shapes_and_dtypes(labelled_world):
    root, summary = labelled_world
    ids = [int(x) for x in (root / "scenes" / "scene_0000" / "object_id_list.txt").read_text().split()]
    coll = np.load(root / "collision_label" / "scene_0000" / "collision_labels.npz")
    assert sorted(coll.files) == [f"arr_{i}" for i in range(len(ids))]
    for i, oid in enumerate(ids):
        f = np.load(root / "grasp_label" / f"{oid:03d}_labels.npz")
        assert sorted(f.files) == ["offsets", "points", "scores"]
        n = f["points"].shape[0]
        assert n > 0 and f["points"].shape == (n, 3) and f["points"].dtype == np.float32
        assert f["offsets"].shape == (n, 300, 12, 4, 3) and f["offsets"].dtype == np.float32
        assert f["scores"].shape == (n, 300, 12, 4) and f["scores"].dtype == np.float32
        assert set(np.unique(f["scores"])) <= {-1.0, *np.float32(dense.FRICTION_GRID)}
        np.testing.assert_allclose(f["offsets"][0, 0, :, 0, 0], np.arange(12) * np.pi / 12, atol=1e-6)
        assert coll[f"arr_{i}"].shape == (n, 300, 12, 4) and coll[f"arr_{i}"].dtype == bool
    assert summary["grasps"] == sum(np.load(root / "grasp_label" / f"{o:03d}_labels.npz")["scores"].size
                                    for o in ids)
    r = _gsj("world", "--check", str(root), "--for", "baseline")
    assert "collision_label" not in r.stderr  # the scene present has its collision labels


@pytest.mark.slow
def test_graspnetapi_loadgrasp_grasps_agree_with_gsj_evaluation(labelled_world):
    from gsj.labels.evaluate import evaluate_view_grasps

    root, _ = labelled_world
    agree, total = 0, 0
    for camera in graspnet.CAMERAS:
        g = _load_grasp_like_graspnetapi(root, 0, 1, camera)
        assert len(g) > 200
        view = graspnet.load_view(root, 0, camera, 1)
        res = evaluate_view_grasps(g, view, graspnet.load_meshes(root, view.object_ids), _labels_scene())
        good = (res["min_friction"] <= 0.4) & ~res["collision"]
        # the labels' mode (graspnetapi) assigns a grasp to the object owning the nearest point of the
        # PLY-vertex clouds, graspnetAPI's rule: a grasp point a few mm from a touching neighbour can
        # go to that neighbour (7% of this view's good grasps, measured); those are not its object's
        same = res["object_id"] == g[:, 16].astype(np.int32)
        assert same.mean() >= 0.9, same.mean()
        agree += int(good[same].sum())
        total += int(same.sum())
    assert agree / total >= 0.99, agree / total


@pytest.mark.slow
def test_collision_labels_equal_the_per_view_labellers_collision(labelled_world):
    from gsj.labels.evaluate import evaluate_view_grasps

    root, _ = labelled_world
    view = graspnet.load_view(root, 0, "realsense", 0)
    meshes = graspnet.load_meshes(root, view.object_ids)
    coll = np.load(root / "collision_label" / "scene_0000" / "collision_labels.npz")
    rng = np.random.default_rng(0)
    for i, oid in enumerate(view.object_ids.tolist()):
        f = np.load(root / "grasp_label" / f"{oid:03d}_labels.npz")
        g = dense.grid_grasp_arrays(f["points"], f["offsets"], view.poses[i])
        g[:, 16] = oid
        sel = rng.choice(len(g), 6000, replace=False)
        res = evaluate_view_grasps(g[sel], view, meshes, _labels_scene())  # the labels' own mode
        stored = coll[f"arr_{i}"].reshape(-1)[sel]
        assert 0.05 < stored.mean() < 0.995
        assert (res["collision"] == stored).mean() >= 0.999


def _label_cli(root, *extra, env=None):
    import os

    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "gsj.cli", "world-labels", "--root", str(root), "--config",
                           LABELS_CONFIG, "--config.num_views=20", *extra], capture_output=True, text=True,
                          env=e, cwd=str(Path(__file__).resolve().parents[1]))


def _label_bytes(root):
    files = sorted(list((root / "grasp_label").glob("*.npz")) + list((root / "collision_label").glob("*/*.npz")))
    return {str(p.relative_to(root)): p.read_bytes() for p in files}


@pytest.mark.slow
def test_same_seed_gives_identical_files_and_a_killed_run_resumes_to_them(world_root, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(world_root, a)
    shutil.copytree(world_root, b)
    r = _label_cli(a)
    assert r.returncode == 0, r.stderr
    ref = _label_bytes(a)
    assert len(ref) == 6 + 2  # 6 models, 2 scenes
    # b: killed (SIGKILL) right after its 4th unit's marker, then resumed
    r = _label_cli(b, env={"GSJ_TEST_KILL_AFTER_UNITS": "4"})
    assert r.returncode == -9
    done = sorted(p.name for p in (b / "grasp_label" / ".gsj_done").glob("*.json"))
    assert len(done) == 4 and not (b / "collision_label" / ".gsj_done").exists()
    (b / "grasp_label" / ".005_labels.npz.tmp-999").write_bytes(b"half a file")  # a killed write
    again = _label_cli(b)
    assert again.returncode != 0 and "--resume" in again.stderr
    r = _label_cli(b, "--resume")
    assert r.returncode == 0, r.stderr
    assert "2 objects and 2 scenes labelled now" in r.stdout
    assert _label_bytes(b) == ref
    assert not list((b / "grasp_label").glob(".*.tmp-*"))
    # a different config is refused on resume, naming the key
    r = _label_cli(b, "--resume", "--config.width_margin_m=0.004")
    assert r.returncode == 2 and "width_margin_m" in r.stderr and "Traceback" not in r.stderr


def test_a_model_without_a_watertight_mesh_is_refused_with_its_id(world_root, tmp_path):
    import trimesh

    root = tmp_path / "w"
    shutil.copytree(world_root, root)
    ply = graspnet.model_path(root, 2)
    mesh = trimesh.load(ply, force="mesh", process=False)
    open_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[:-2], process=False)
    ply.write_bytes(graspnet.encode_ply(open_mesh))
    r = _label_cli(root)
    assert r.returncode == 2 and "model 2 is not a watertight mesh" in r.stderr and "Traceback" not in r.stderr
    assert not (root / "grasp_label").exists()  # nothing written: a fixed model relabels without --resume


def test_mode_graspnetapi_refuses_a_coarse_model_ply_before_writing(world_root, tmp_path):
    # graspnetAPI's cloud is the PLY's vertices: a coarse nontextured.ply (a world from before
    # gsj world densified it) would leave the object out of the collision labels
    root = tmp_path / "w"
    shutil.copytree(world_root, root)
    mdir = root / "models" / "001"
    (mdir / "nontextured.ply").write_bytes((mdir / "nontextured_simplified.ply").read_bytes())
    r = _label_cli(root)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "models/001/nontextured.ply: too coarse for graspnetAPI's vertex cloud" in r.stderr
    assert "--config.scene.mode=exact" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (root / "grasp_label").exists()


def test_labelling_units_spread_over_the_beam_workers(tmp_path, monkeypatch):
    # --direct_num_workers=2 in multi_processing must run the units on both workers: a Create
    # fused with the labelling Map is one bundle, all on one worker (a 200-scene world took twice
    # as long as it should on 2 cores)
    from gsj.labelling import world_labels
    from _beam_pids import record_pid

    tests_dir = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", tests_dir + ":" + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("GSJ_TEST_PID_DIR", str(tmp_path))
    units = list(range(12))
    world_labels._run_beam(record_pid, "scene", tmp_path, units,
                           ["--direct_num_workers=2", "--direct_running_mode=multi_processing"])
    done = [p.name.split(".") for p in tmp_path.iterdir() if p.name[0].isdigit()]
    assert sorted(int(u) for u, _ in done) == units          # every unit once
    assert len({pid for _, pid in done}) == 2                 # on both workers
