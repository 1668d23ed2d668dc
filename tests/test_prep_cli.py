"""`gsj prep` / `gsj dataset-report` end to end: a real SIGKILL and resume, a generated world."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from _records_util import PREP_CONFIG, REPO, assert_records_equal, decoded_records, prep_config, synthetic_records

from gsj.cli import main
from gsj.records import class_counts, read_raw_arrays
from gsj.records.prep import run_prep


@pytest.mark.xdist_group("records_synthetic")
def test_prep_killed_with_sigkill_then_resumed_gives_identical_records(tmp_path_factory, tmp_path):
    """The child (tests/_prep_child.py) stops itself right after its 2nd view cache; the test
    waits for that stop (waitpid WUNTRACED) and SIGKILLs: no timing window, whatever the load."""
    ref, _, ref_report = synthetic_records(tmp_path_factory)
    out = tmp_path / "killed"
    stop_after = 2
    n_views = ref_report["num_views"]
    assert n_views > stop_after
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "tests" / "_prep_child.py"), str(stop_after), "prep",
         "--config", f"{PREP_CONFIG}:synthetic", "--config.beam.direct_running_mode=multi_threading",
         "--out", str(out), "--no-progress"],
        cwd=str(tmp_path), env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _, status = os.waitpid(proc.pid, os.WUNTRACED)
        assert os.WIFSTOPPED(status), f"prep ended before its stop point: {proc.stderr.read().decode()[-2000:]}"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    cache = out / "cache" / "kinect"
    cached = sorted(cache.glob("*.npz"))
    assert len(cached) == stop_after and not list(cache.glob(".*tmp*"))  # exactly the 2 renamed, nothing torn
    assert json.loads((out / "prep.json").read_text())["status"] == "running"
    assert not (out / "prep_report.json").exists()
    # Resume with the same config (and Beam's default multi-processing runner): only the unfinished
    # views are computed; the cached ones are read, not rewritten (same inode and mtime).
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in cached}
    rep = run_prep(prep_config(), out, progress=False)
    assert rep["views_from_cache"] == stop_after
    assert {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in cached} == before
    assert len(list(cache.glob("*.npz"))) == n_views
    for split in ("train", "test"):
        assert_records_equal(decoded_records(out, split), decoded_records(ref, split))
        a, b = read_raw_arrays(out, split), read_raw_arrays(ref, split)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert rep["splits"][split]["records"] == ref_report["splits"][split]["records"]
    meta_a = json.loads((out / "prep.json").read_text())
    meta_b = json.loads((ref / "prep.json").read_text())
    for name in meta_b["shards"]:  # byte-identical shards
        assert (out / meta_a["tfds_dir"] / name).read_bytes() == (ref / meta_b["tfds_dir"] / name).read_bytes()


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    from world_fixtures import tiny_world
    return tiny_world(tmp_path_factory)


def test_prep_on_generated_world_and_dataset_report(world_root, tmp_path, capsys):
    from gsj import geometry
    from gsj import graspnet

    out = tmp_path / "kinect"
    rc = main(["prep", "--config", f"{PREP_CONFIG}:tiny", f"--config.data_root={world_root}",
               "--config.camera=kinect", "--config.max_views_per_scene=1", "--out", str(out), "--no-progress",
               "--beam-option=--direct_num_workers=1"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "prep kinect: 2 views (0 from cache)" in printed
    rep = json.loads((out / "prep_report.json").read_text())
    assert rep["splits"]["test"]["scenes"] == [1] and rep["splits"]["train"]["scenes"] == [0]
    total = 0
    for split in ("train", "test"):
        recs = decoded_records(out, split)
        total += len(recs)
        assert len(recs) == rep["splits"][split]["records"] > 0
        # Crops of real views: every valid point, back in the camera frame, lies on the observed
        # depth of the pixel its choose index names, within 1 mm (the uint16 mm quantisation).
        for r in recs[:: max(1, len(recs) // 10)]:
            v = graspnet.load_view(world_root, int(r["scene"]), "kinect", int(r["view"]))
            g = r["grasp"].astype(np.float64)
            R, t = g[4:13].reshape(3, 3), g[13:16]
            m = r["mask"]
            p_cam = r["points"][m].astype(np.float64) @ R.T + t
            uv, z = geometry.project(p_cam, v.K)
            uv = np.rint(uv).astype(int)
            np.testing.assert_allclose(v.depth_m[uv[:, 1], uv[:, 0]], z, atol=2e-6)
            assert np.all(np.linalg.norm(p_cam - t, axis=1) <= 0.05 + 1e-6)
            ch = r["choose"][m]
            ins = ch >= 0
            np.testing.assert_allclose(r["depth"].reshape(-1)[ch[ins]] / 1000.0, z[ins], atol=5.1e-4)
            # The crop's centre pixel is the grasp centre's pixel.
            cuv, _ = geometry.project(t[None], v.K)
            c = np.floor(cuv[0] + 0.5).astype(int)
            S = r["depth"].shape[0]
            if 0 <= c[1] < v.depth_m.shape[0] and 0 <= c[0] < v.depth_m.shape[1]:
                assert abs(int(r["depth"][S // 2, S // 2]) - round(float(v.depth_m[c[1], c[0]]) * 1000)) <= 1
    assert total == sum(s["after_nms"] - s["skipped_behind_camera"] - s["skipped_no_depth"]
                        for s in rep["splits"].values())

    rc = main(["dataset-report", "--records", str(out)])
    assert rc == 0
    report_dir = out / "report"
    for name in ("table1.md", "table1.csv", "fig1_train.png", "fig1_test.png", "fig1_test.csv", "REPORT.md"):
        assert (report_dir / name).is_file(), name
    rj = json.loads((report_dir / "report.json").read_text())
    for split in ("train", "test"):
        c = class_counts(out, split)
        pt = rj["points"][split]
        assert pt["n_total"] == c["total"] and pt["n_eligible"] == c["confident"] + c["overconfident"]
        assert pt["overconfident_rate"] == pytest.approx(c["overconfident"] / max(1, pt["n_eligible"]))
    # A second report into the same dir replaces the previous one; a foreign dir is refused.
    assert main(["dataset-report", "--records", str(out)]) == 0
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x.txt").write_text("keep")
    assert main(["dataset-report", "--records", str(out), "--out", str(tmp_path / "busy")]) == 2


def test_prep_cli_bad_input_exits_2(tmp_path, capsys):
    (tmp_path / "notgraspnet").mkdir()
    rc = main(["prep", "--config", f"{PREP_CONFIG}:tiny", f"--config.data_root={tmp_path / 'notgraspnet'}",
               "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 2 and "GraspNet-1Billion" in capsys.readouterr().err
    assert main(["prep", "--config", f"{PREP_CONFIG}:tiny", "--config.num_pointz=3", "--out", str(tmp_path / "o")]) == 2
    assert main(["dataset-report", "--records", str(tmp_path / "nothing")]) == 2
    assert not (tmp_path / "o" / "tfds").exists()


def test_data_prep_entry_point_hands_unknown_flags_to_beam():
    import importlib.util
    spec = importlib.util.spec_from_file_location("dp_overconfidence", REPO / "data_prep" / "overconfidence.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    argv = ["--config", "configs/prep.py:paper", "--config.data_root=/d", "--config.camera", "realsense",
            "--out", "/o", "--runner=DirectRunner", "--direct_num_workers=4", "--no-progress"]
    assert mod.split_args(argv) == [
        "prep", "--config", "configs/prep.py:paper", "--config.data_root=/d", "--config.camera", "realsense",
        "--out", "/o", "--no-progress", "--beam-option=--runner=DirectRunner", "--beam-option=--direct_num_workers=4"]


def test_prep_corrupt_view_fails_with_the_file_named(world_root, tmp_path, capsys):
    import shutil
    root = tmp_path / "world"
    shutil.copytree(world_root, root)
    for scene in (0, 1):
        (root / "scenes" / f"scene_{scene:04d}" / "kinect" / "depth" / "0000.png").write_bytes(b"not a png")
    rc = main(["prep", "--config", f"{PREP_CONFIG}:tiny", f"--config.data_root={root}", "--config.max_views_per_scene=1",
               "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    last = err.strip().splitlines()[-1]
    assert last.startswith("gsj prep: error: ") and "depth/0000.png" in last and "while running" not in last
    assert json.loads((tmp_path / "o" / "prep.json").read_text())["status"] == "running"
