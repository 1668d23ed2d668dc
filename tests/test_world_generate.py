"""``gsj world``: byte-identical output for one seed, --resume, refusing to overwrite, overrides."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

from gsj import graspnet
from gsj.cli import main
from gsj.world import generate

from world_fixtures import WORLD_CONFIG, tiny_world


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    return tiny_world(tmp_path_factory)


def _hashes(root) -> dict[str, str]:
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


def _world(args, capsys=None):
    rc = main(["world", "--config", f"{WORLD_CONFIG}:tiny", "--no-progress", *args])
    return rc, (capsys.readouterr() if capsys else None)


def test_same_seed_gives_identical_bytes_and_another_seed_does_not(world_root, tmp_path, capsys):
    rc, cap = _world(["--out", str(tmp_path / "again")], capsys)
    assert rc == 0
    assert "world: 2 scenes x 2 views x 2 cameras (320x180), 6 models" in cap.out
    # The printed hole fractions are those of the files: clean-depth pixels with no observed depth.
    for camera in graspnet.CAMERAS:
        h = n = 0
        for scene, view in graspnet.list_views(world_root, camera):
            v = graspnet.load_view(world_root, scene, camera, view)
            seen = v.depth_clean_m > 0
            h, n = h + int((seen & (v.depth_m == 0)).sum()), n + int(seen.sum())
        assert f"{camera} {100 * h / n:.1f} %" in cap.out
        assert (0.005, 0.02)[camera == "realsense"] < h / n < 0.2
    a, b = _hashes(world_root), _hashes(tmp_path / "again")
    assert a == b
    expected = {"world.json", "scenes/scene_0000/object_id_list.txt", "models/000/nontextured.ply",
                "scenes/scene_0001/realsense/meta/0001.mat", "scenes/scene_0001/kinect/annotations/0000.xml",
                "scenes/scene_0000/kinect/camK.npy", "scenes/scene_0000/kinect/camera_poses.npy",
                "scenes/scene_0000/kinect/cam0_wrt_table.npy", "scenes/scene_0001/realsense/depth_clean/0001.png"}
    assert expected <= set(a)
    assert not [k for k in a if ".tmp" in k]  # no temporary left behind
    # gsj reads the generated mesh (nontextured_simplified.ply); nontextured.ply is the same
    # surface with an edge every <= 4 mm, for graspnetAPI's vertex cloud
    assert a["models/003/nontextured_simplified.ply"] != a["models/003/nontextured.ply"]
    coarse, dense = (graspnet.decode_ply((world_root / "models" / "003" / n).read_bytes())
                     for n in ("nontextured_simplified.ply", "nontextured.ply"))
    assert dense.edges_unique_length.max() <= 0.004 < coarse.edges_unique_length.max()
    assert abs(dense.area - coarse.area) < 1e-9 and abs(dense.volume - coarse.volume) < 1e-9
    rc, _ = _world(["--out", str(tmp_path / "seed1"), "--config.seed=1"], capsys)
    c = _hashes(tmp_path / "seed1")
    assert rc == 0 and c["scenes/scene_0000/kinect/depth/0000.png"] != a["scenes/scene_0000/kinect/depth/0000.png"]
    manifest = json.loads((tmp_path / "seed1" / "world.json").read_text())
    assert manifest["seed"] == 1 and manifest["config"]["seed"] == 1 and "numpy" in manifest["versions"]


def test_resume_regenerates_deleted_views_identically(world_root, tmp_path, capsys):
    import shutil

    root = tmp_path / "w"
    shutil.copytree(world_root, root)
    # Simulate an interrupted run: view 1 of scene 1 (kinect) lost its files and marker,
    # realsense view 0 of scene 0 was written but its marker was not.
    for p in graspnet.view_files(root, 1, "kinect", 1):
        p.unlink()
    generate.done_marker(root, 1, "kinect", 1).unlink()
    generate.done_marker(root, 0, "realsense", 0).unlink()
    graspnet.image_path(root, 0, "realsense", "depth", 0).write_bytes(b"half")
    (graspnet.camera_dir(root, 0, "realsense") / "rgb" / ".0000.png.tmp-12345").write_bytes(b"half")
    rc, cap = _world(["--out", str(root)], capsys)
    assert rc == 2 and "--resume" in cap.err  # refuses to overwrite without --resume
    rc, cap = _world(["--out", str(root), "--resume"], capsys)
    assert rc == 0 and "(2 views rendered, 6 kept" in cap.out
    assert _hashes(root) == _hashes(world_root)
    rc, cap = _world(["--out", str(root), "--resume"], capsys)
    assert rc == 0 and "(0 views rendered, 8 kept" in cap.out


def test_worker_processes_write_the_same_bytes_and_resume(world_root, tmp_path, capsys):
    # --workers 2 on a copy with views lost in both scenes (one pool, each worker a scene that it
    # lays out, renders and writes again): the one-process files byte for byte.
    import shutil

    root = tmp_path / "w2"
    shutil.copytree(world_root, root)
    for scene, camera, view in ((0, "realsense", 1), (1, "kinect", 0), (1, "kinect", 1)):
        for p in graspnet.view_files(root, scene, camera, view):
            p.unlink()
        generate.done_marker(root, scene, camera, view).unlink()
    (graspnet.scene_dir(root, 1) / "object_id_list.txt").unlink()
    rc, cap = _world(["--out", str(root), "--resume", "--workers", "2"], capsys)
    assert rc == 0 and "(3 views rendered, 5 kept" in cap.out
    assert _hashes(root) == _hashes(world_root)
    rc, cap = _world(["--out", str(tmp_path / "w0"), "--workers", "0"], capsys)
    assert rc == 2 and "--workers 0" in cap.err and not (tmp_path / "w0").exists()


def test_resume_refuses_a_different_config_or_a_foreign_dir(world_root, tmp_path, capsys):
    import shutil

    root = tmp_path / "w"
    shutil.copytree(world_root, root)
    rc, cap = _world(["--out", str(root), "--resume", "--config.num_views=3"], capsys)
    assert rc == 2 and "different config" in cap.err and "num_views" in cap.err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    rc, cap = _world(["--out", str(foreign), "--resume"], capsys)
    assert rc == 2 and "world.json" in cap.err
    rc, cap = _world(["--out", str(tmp_path / "x"), "--config.num_scenez=3"], capsys)
    assert rc == 2 and "num_scenez" in cap.err and "num_scenes" in cap.err


def test_overrides_and_scene_independence(world_root, tmp_path, capsys):
    # Scene 1 alone (first_scene=1, num_scenes=1) is the same scene as in the 2-scene world.
    rc, _ = _world(["--out", str(tmp_path / "one"), "--config.first_scene=1", "--config.num_scenes=1",
                    "--config.cameras=('kinect',)"], capsys)
    assert rc == 0
    assert graspnet.scene_ids(tmp_path / "one") == [1]
    assert not graspnet.camera_dir(tmp_path / "one", 1, "realsense").exists()
    a = graspnet.load_view(tmp_path / "one", 1, "kinect", 1)
    b = graspnet.load_view(world_root, 1, "kinect", 1)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    np.testing.assert_array_equal(a.label, b.label)


def test_views_look_at_the_clutter_and_sensors_differ(world_root):
    for scene, view in graspnet.list_views(world_root, "kinect"):
        k = graspnet.load_view(world_root, scene, "kinect", view)
        r = graspnet.load_view(world_root, scene, "realsense", view)
        for v in (k, r):
            centre = v.label[v.label.shape[0] // 3: 2 * v.label.shape[0] // 3, v.label.shape[1] // 3: 2 * v.label.shape[1] // 3]
            assert (centre > 0).mean() > 0.05  # objects fill the middle of the image
            valid = v.depth_clean_m > 0
            holes = valid & (v.depth_m == 0)
            assert 0.002 < holes.sum() / valid.sum() < 0.25
        # Realsense error grows with depth; kinect's is a few mm. Compare on table pixels.
        for v, lo, hi in ((k, 0.0005, 0.006), (r, 0.0002, 0.01)):
            ok = (v.depth_m > 0) & (v.label == 0)
            err = v.depth_m[ok] - v.depth_clean_m[ok]
            mad = 1.4826 * np.median(np.abs(err - np.median(err)))
            assert lo < mad < hi


@pytest.mark.parametrize("override, key", [
    ("--config.min_objects=0", "min_objects"), ("--config.num_views=0", "num_views"),
    ("--config.resolution=0", "resolution"), ("--config.cameras=('zed',)", "cameras"),
    ("--config.realsense.speckle_prob=1.5", "realsense.speckle_prob"),
    ("--config.families=('teapot',)", "families")])
def test_bad_config_fails_before_writing_anything(tmp_path, capsys, override, key):
    out = tmp_path / "w"
    rc, cap = _world(["--out", str(out), override], capsys)
    assert rc == 2 and f"config key {key}=" in cap.err
    assert not out.exists()


# The child runs the real `gsj world` in its own process and stops itself (SIGSTOP) at a fixed
# point: the third kinect view's depth PNG written to its temporary name, not yet renamed. The
# test waits for that stop (waitpid WUNTRACED), then SIGKILLs: no timing window, whatever the load.
_STOP_CHILD = """
import os, signal, sys
from gsj import atomic
from gsj.cli import main
original = atomic.atomic_path

class StopBeforeRename:
    def __init__(self, path):
        self.path, self.cm = path, original(path)
    def __enter__(self):
        return self.cm.__enter__()
    def __exit__(self, *exc):
        if exc[0] is None and str(self.path).endswith(os.path.join("kinect", "depth", "0002.png")):
            os.kill(os.getpid(), signal.SIGSTOP)
        return self.cm.__exit__(*exc)

atomic.atomic_path = StopBeforeRename
sys.exit(main(sys.argv[1:]))
"""


def test_sigkill_mid_run_then_resume_gives_the_uninterrupted_bytes(tmp_path, capsys):
    import signal
    import subprocess
    import sys

    args = ["--config.num_views=6", "--config.num_scenes=1"]
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-c", _STOP_CHILD, "world", "--config", f"{WORLD_CONFIG}:tiny", "--no-progress",
           "--out", str(killed), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status = os.waitpid(proc.pid, os.WUNTRACED)
    assert os.WIFSTOPPED(status), f"the child ended before its stop point: {proc.stderr.read().decode()[-2000:]}"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    depth = graspnet.camera_dir(killed, 0, "kinect") / "depth"
    assert [p.name for p in depth.glob(".0002.png.tmp-*")]            # killed between write and rename
    assert sorted(p.name for p in depth.glob("*.png")) == ["0000.png", "0001.png"]
    markers = sorted(p.relative_to(killed).as_posix() for p in killed.glob("scenes/*/*/.gsj_done/*.json"))
    assert markers == ["scenes/scene_0000/kinect/.gsj_done/0000.json", "scenes/scene_0000/kinect/.gsj_done/0001.json"]
    rc, cap = _world(["--out", str(killed), "--resume", *args], capsys)
    assert rc == 0 and "2 kept" in cap.out
    rc, _ = _world(["--out", str(tmp_path / "whole"), *args], capsys)
    assert rc == 0
    assert _hashes(killed) == _hashes(tmp_path / "whole")  # the stale temporary removed too
