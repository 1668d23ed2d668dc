"""graspnet-baseline's own loader (GraspNetDataset, load_grasp_labels, collate_fn) on a generated world.

Optional: runs in .venv-graspnet-baseline (``bash experiments/graspnet-baseline-loader/venv.sh``:
torch CPU, the torch._six shim, its files unmodified); skipped, saying so, without it. Slow
(minutes): a one-scene world at 1280x720 with all 88 models (the loader opens 87 models' labels),
``gsj world-labels`` on every model, its tolerance script, then its loader with train.py's
settings and one DataLoader batch through its collate_fn (experiments/graspnet-baseline-loader/
run_loader.py). Known answers, recomputed here in NumPy from the world's own files:

* the batch's shapes and dtypes (train.py: batch 2, 20000 points);
* each sample's cloud, after undoing its augmentation (the flip/rotation read off its object
  poses against meta's), is points of the view's depth back-projected with meta's intrinsics
  (within 1e-5 m), its colours the rgb there / 255, its objectness the label image > 0;
* the objects it keeps (valid, >= 50 sampled points) and, per object, its visible grasp points:
  the label points within 1 cm of that object's sampled points (its rule, recomputed with a
  KD-tree), all of them kept below 300; their offsets, scores and tolerance the label files'
  rows with colliding grid grasps zeroed (the collision labels' rows).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.io as scio
from PIL import Image
from scipy.spatial import cKDTree

from world_fixtures import REPO

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("graspnet_baseline_loader")]

HERE = REPO / "experiments" / "graspnet-baseline-loader"
VENV = os.environ.get("GSJ_GRASPNET_BASELINE_VENV", str(REPO / ".venv-graspnet-baseline"))
COMMIT = "280c215129f759ed8649cb4e89fc5dfee55f4f80"
SPACING = 0.025  # world-labels' tiny preset: 2,992 grasp points for the 88 models (the figures below)
NUM_POINTS = 20000


def _venv_python():
    py = os.path.join(VENV, "bin", "python")
    ok = os.path.isfile(os.path.join(VENV, f".graspnet-baseline-{COMMIT}-ok")) and os.access(py, os.X_OK)
    return py if ok else None


def _gsj(*args, cwd):
    r = subprocess.run([sys.executable, "-m", "gsj.cli", *args], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    py = _venv_python()
    if py is None:
        pytest.skip(f"graspnet-baseline venv not built ({VENV}); run: bash {HERE / 'venv.sh'}")
    tmp = tmp_path_factory.mktemp("baseline_loader")
    root = tmp / "world"
    # the graspnet preset's images and models, one scene, the two views the batch reads, kinect only
    _gsj("world", "--config", f"{REPO / 'configs' / 'world.py'}:graspnet", "--config.num_scenes=1",
         "--config.num_views=2", "--config.cameras=('kinect',)", "--config.dexnet_models=False",
         "--out", str(root), cwd=tmp)
    _gsj("world-labels", "--root", str(root), "--config", f"{REPO / 'configs' / 'world_labels.py'}:tiny",
         f"--config.grasp_point_spacing_m={SPACING}", "--config.rect_labels=False", cwd=tmp)
    out = tmp / "batch.npz"
    r = subprocess.run(["nice", "-n", "15", py, str(HERE / "run_loader.py"), "--root", str(root),
                        "--work", str(tmp / "work"), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads((tmp / "batch.json").read_text())
    return root, tmp / "work", dict(np.load(out)), info


def _view(root, b):
    """The view's own files: meta, depth back-projected (GraspNet's convention), rgb, label."""
    d = root / "scenes" / "scene_0000" / "kinect"
    meta = scio.loadmat(d / "meta" / f"{b:04d}.mat")
    depth = np.array(Image.open(d / "depth" / f"{b:04d}.png"))
    K = meta["intrinsic_matrix"]
    v, u = np.nonzero(depth > 0)
    z = depth[v, u] / float(np.asarray(meta["factor_depth"]).ravel()[0])
    pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    rgb = np.array(Image.open(d / "rgb" / f"{b:04d}.png"))[v, u] / 255.0
    label = np.array(Image.open(d / "label" / f"{b:04d}.png"))[v, u]
    return meta, pts, rgb, label


def _clean_depth(root, b, meta):
    d = root / "scenes" / "scene_0000" / "kinect" / "depth_clean" / f"{b:04d}.png"
    return np.array(Image.open(d)) / float(np.asarray(meta["factor_depth"]).ravel()[0])


def _on_surface(p, depth, K, tol=0.002):
    """Per camera-frame point: the noise-free depth at its pixel is its own z (within tol): it is the
    surface the camera sees (a pose or label-frame error puts points in the air or inside others)."""
    u = np.clip(np.rint(p[:, 0] * K[0, 0] / p[:, 2] + K[0, 2]).astype(int), 0, depth.shape[1] - 1)
    v = np.clip(np.rint(p[:, 1] * K[1, 1] / p[:, 2] + K[1, 2]).astype(int), 0, depth.shape[0] - 1)
    return np.abs(depth[v, u] - p[:, 2]) < tol


def _labels(root, work, model):
    lab = np.load(root / "grasp_label" / f"{model:03d}_labels.npz")
    tol = np.load(work / "graspnet-baseline" / "dataset" / "tolerance" / f"{model:03d}_tolerance.npy")
    return lab["points"], lab["offsets"], lab["scores"], tol


def _row_keys(a):
    return [r.tobytes() for r in np.ascontiguousarray(a, dtype=np.float32)]


def _keys(a):
    return set(_row_keys(a))


def test_batch_shapes_and_counts(loaded):
    root, work, batch, info = loaded
    assert info["len_dataset"] == 100 * 256                 # its split: scenes 0-99 x 256 views
    assert info["tolerance_files"] == 88
    assert info["valid_obj_idxs"] == [i + 1 for i in range(88) if i != 18]
    assert info["stand_in_collision_scenes"] == 99
    kinds = info["batch"]
    for key, shape, dtype in (("point_clouds", [2, NUM_POINTS, 3], "torch.float32"),
                              ("cloud_colors", [2, NUM_POINTS, 3], "torch.float32"),
                              ("objectness_label", [2, NUM_POINTS], "torch.int64")):
        assert kinds[key] == dict(type="Tensor", dtype=dtype, shape=shape), key
    per = kinds["grasp_points_list"]["per_sample"]
    for key in ("object_poses_list", "grasp_offsets_list", "grasp_labels_list", "grasp_tolerance_list"):
        assert kinds[key]["type"] == "list" and kinds[key]["per_sample"] == per and kinds[key]["types"] == ["Tensor"]
    for b, n in enumerate(per):
        for o in range(n):
            k = batch[f"b{b}_o{o}_grasp_points_list"].shape[0]
            assert batch[f"b{b}_o{o}_object_poses_list"].shape == (3, 4)
            assert batch[f"b{b}_o{o}_grasp_points_list"].shape == (k, 3)
            assert batch[f"b{b}_o{o}_grasp_offsets_list"].shape == (k, 300, 12, 4, 3)
            assert batch[f"b{b}_o{o}_grasp_labels_list"].shape == (k, 300, 12, 4)
            assert batch[f"b{b}_o{o}_grasp_tolerance_list"].shape == (k, 300, 12, 4)
    # its loader holds points + offsets + scores + tolerance: 4 * (3 + 300*12*4*5) bytes a point
    points = sum(info["label_points"].values())
    assert info["label_bytes"] == points * 4 * (3 + 300 * 12 * 4 * 5)


def test_batch_is_the_views_data(loaded):
    """Every entry of the batch recomputed from the world's files (see the module docstring)."""
    root, work, batch, info = loaded
    per = info["batch"]["grasp_points_list"]["per_sample"]
    figures = dict(label_points=0, visible=0, dists=[], on_surface=[])
    for b in range(2):
        meta, pts, rgb, label = _view(root, b)
        clean = _clean_depth(root, b, meta)
        ids = meta["cls_indexes"].ravel().astype(int)                # model id + 1, meta's order
        poses = meta["poses"]                                        # (3, 4, n) T_cam_obj
        cloud = batch["point_clouds"][b].astype(np.float64)
        # its objects, in order: rows of one model's label points each
        models = []
        for o in range(per[b]):
            gp = batch[f"b{b}_o{o}_grasp_points_list"]
            hit = [m for m in ids - 1 if len(gp) and _keys(gp) <= _keys(_labels(root, work, m)[0])]
            assert len(hit) == 1, (b, o, hit)
            models.append(hit[0])
        assert models, "no object in the batch: nothing checked"
        # the augmentation (flip about YZ, rotation about x): the same R for every object's pose
        R = None
        for o, m in enumerate(models):
            pa = batch[f"b{b}_o{o}_object_poses_list"].astype(np.float64)
            pm = poses[:, :, list(ids - 1).index(m)]
            r = pa[:, :3] @ pm[:, :3].T
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-5)
            np.testing.assert_allclose(pa[:, 3], r @ pm[:, 3], atol=1e-5)
            if R is not None:
                np.testing.assert_allclose(r, R, atol=1e-5)
            R = r
        cloud0 = cloud @ R                                            # R^T q, row-wise
        dist, idx = cKDTree(pts).query(cloud0)
        assert dist.max() < 1e-5, dist.max()
        np.testing.assert_allclose(batch["cloud_colors"][b], rgb[idx], atol=1e-6)
        seg = label[idx]
        np.testing.assert_array_equal(batch["objectness_label"][b], (seg > 0).astype(np.int64))
        # which objects it keeps: valid (not model 18) with >= 50 sampled points
        expect = [m for m in ids - 1 if m != 18 and (seg == m + 1).sum() >= 50]
        assert models == expect, (b, models, expect)
        coll = np.load(root / "collision_label" / "scene_0000" / "collision_labels.npz")
        for o, m in enumerate(models):
            i = list(ids - 1).index(m)
            P, off, sc, tol = _labels(root, work, m)
            Pc = P.astype(np.float64) @ poses[:, :3, i].T + poses[:, 3, i]
            d_obj, _ = cKDTree(pts[idx][seg == m + 1]).query(Pc)         # its float64 cloud
            visible = np.nonzero(d_obj < 0.01)[0]
            gp = batch[f"b{b}_o{o}_grasp_points_list"]
            where = {k: r for r, k in enumerate(_row_keys(P))}
            rows = np.array([where[k] for k in _row_keys(gp)], dtype=int)
            assert len(rows) == len(gp) == min(max(len(visible) // 4, 300), len(visible)), (b, m)
            assert set(rows) <= set(visible)
            c = coll[f"arr_{i}"][rows]
            np.testing.assert_array_equal(batch[f"b{b}_o{o}_grasp_offsets_list"], off[rows])
            np.testing.assert_array_equal(batch[f"b{b}_o{o}_grasp_labels_list"], np.where(c, 0, sc[rows]))
            np.testing.assert_array_equal(batch[f"b{b}_o{o}_grasp_tolerance_list"], np.where(c, 0, tol[rows]))
            figures["label_points"] += len(P)
            figures["visible"] += len(visible)
            figures["dists"].append(cKDTree(pts[idx]).query(Pc[rows])[0])
            figures["on_surface"].append(_on_surface(Pc[rows], clean, meta["intrinsic_matrix"]))
    d = np.concatenate(figures["dists"])
    frac = figures["visible"] / figures["label_points"]
    surf = np.concatenate(figures["on_surface"]).mean()
    print(f"\ngraspnet-baseline loader: {figures['visible']} of {figures['label_points']} label points visible "
          f"({100 * frac:.1f}%), grasp points {1000 * d.mean():.2f} mm (median {1000 * np.median(d):.2f}) "
          f"from the cloud, {100 * surf:.1f}% on the noise-free depth's surface; "
          f"label RSS {info['rss_after_labels'] - info['rss_before_labels']:,} B")
    assert d.max() < 0.01                                                # its visibility rule
    # gsj's label points, meta poses and rendered depth agree: measured on this world 72.1% visible,
    # median 2.72 mm, 60.3% on the noise-free surface (the issue: 73% / 2.7 mm on another world);
    # meta's poses planted 1 cm off in x: 63.6%, 3.70 mm, 26.1%
    assert 0.6 < frac < 0.85 and np.median(d) < 0.0032 and surf > 0.45, (frac, np.median(d), surf)
