"""``gsj estimate`` in-process on a tiny generated world."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from world_fixtures import tiny_world

from gsj import graspnet
from gsj.cli import main
from gsj.grasps.array import load_grasps, save_grasps
from gsj.labels.evaluate import evaluate_view_grasps

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "estimator.py"
FAST = ["--config", f"{CONFIG}:fast"]


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    return tiny_world(tmp_path_factory)


def test_estimate_writes_grasps_and_plot(world_root, tmp_path, capsys):
    out, png = tmp_path / "g.npy", tmp_path / "g.png"
    rc = main(["estimate", "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
               "--view", "1", "--out", str(out), "--plot", str(png), *FAST])
    assert rc == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    g = load_grasps(out)
    assert line.startswith(f"scene 0 camera kinect view 1: {len(g)} grasps on ")
    assert len(g) > 0 and np.all((g[:, 0] >= 0) & (g[:, 0] <= 1))
    view = graspnet.load_view(world_root, 0, "kinect", 1)
    assert set(np.rint(g[:, 16]).astype(int)) <= set(view.object_ids.tolist())
    # The saved grasps are ground-truth evaluable on the view (ids, frame and layout agree).
    gt = evaluate_view_grasps(g, view, graspnet.load_meshes(world_root, view.object_ids))
    assert np.mean(gt["object_id"] == np.rint(g[:, 16]).astype(int)) > 0.8
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Same command, same seed: the same file; --config overrides reach the estimator.
    out2 = tmp_path / "g2.npy"
    assert main(["estimate", "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
                 "--view", "1", "--out", str(out2), *FAST]) == 0
    assert np.array_equal(load_grasps(out2), g)
    assert main(["estimate", "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
                 "--view", "1", "--out", str(out2), *FAST, "--config.antipodal.max_per_view=3"]) == 0
    assert len(load_grasps(out2)) == 3


def test_estimate_file_estimator_via_cli(world_root, tmp_path):
    src = tmp_path / "src.npy"
    assert main(["estimate", "--data-root", str(world_root), "--camera", "realsense", "--scene", "1",
                 "--view", "0", "--out", str(src), *FAST]) == 0
    dump = tmp_path / "dump" / "scene_0001" / "realsense" / "0000.npy"
    dump.parent.mkdir(parents=True)
    save_grasps(dump, load_grasps(src))
    out = tmp_path / "copy.npy"
    assert main(["estimate", "--data-root", str(world_root), "--camera", "realsense", "--scene", "1",
                 "--view", "0", "--out", str(out), "--config", f"{CONFIG}:file",
                 f"--config.file.grasp_dir={tmp_path / 'dump'}"]) == 0
    assert np.array_equal(load_grasps(out), load_grasps(src))


def test_estimate_bad_input_exits_2(world_root, tmp_path, capsys):
    base = ["estimate", "--data-root", str(world_root), "--camera", "kinect", "--view", "0", *FAST]
    assert main(base + ["--scene", "7", "--out", str(tmp_path / "a.npy")]) == 2
    assert "scene 7" in capsys.readouterr().err
    assert main(base + ["--scene", "0", "--out", str(tmp_path / "a.txt")]) == 2
    assert main(base + ["--scene", "0", "--out", str(tmp_path / "a.npy"), "--config.antipodal.nope=1"]) == 2
    assert main(["estimate", "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
                 "--view", "0", "--out", str(tmp_path / "a.npy"), "--config", f"{CONFIG}:file"]) == 2
    assert "grasp_dir is empty" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written on failure
