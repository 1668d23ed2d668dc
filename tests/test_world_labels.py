"""Generated worlds for graspnetAPI / graspnet-baseline: format details, per-consumer check,
dense grasp labels and collision labels (GraspNet-1Billion's grasp_label / collision_label)."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from gsj.world import consumers, graspnet
from world_fixtures import tiny_world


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
