"""Issue 25, item 4 (filter / sweep / eval / the Python API): outputs that overlap inputs or each other
are refused; a folder is replaced only when all of it is ours; killed runs' temporaries are cleaned by
the rerun; garbage depth / K / depth scale / predictions are refused in one line.

Every command test runs ``gsj.cli.main`` in-process on a hand-made 64x48 view; ``gsj filter`` gets a
stand-in supervisor (``supervise.load`` patched: the crops are the real ones, the network a NumPy
function of the grasp score), so nothing here compiles a network.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gsj import atomic, supervise
from gsj.cli import main
from gsj.errors import GsjError

H, W = 48, 64
K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])


def _grasps(n=6):
    g = np.zeros((n, 17), np.float32)
    g[:, 0] = np.linspace(0.1, 0.9, n)         # the stand-in network's p
    g[:, 1], g[:, 2], g[:, 3] = 0.05, 0.02, 0.02
    g[:, 4:13] = np.eye(3).reshape(-1)
    g[:, 13] = np.linspace(-0.05, 0.05, n)
    g[:, 15] = 0.49
    g[:, 16] = -1
    return g


def _write_png(path: Path, img: np.ndarray) -> Path:
    import cv2
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)
    return path


def _root(tmp_path: Path, depth_mm: np.ndarray | None = None) -> Path:
    """A GraspNet layout with scene 0, kinect, view 0 and 1: depth (a 0.5 m plane) and camK.npy only."""
    root = tmp_path / "root"
    cdir = root / "scenes" / "scene_0000" / "kinect"
    d = np.full((H, W), 500, np.uint16) if depth_mm is None else depth_mm
    for v in (0, 1):
        _write_png(cdir / "depth" / f"{v:04d}.png", d)
    np.save(cdir / "camK.npy", K)
    return root


@pytest.fixture
def fake_sup(monkeypatch, tmp_path):
    """supervise.load -> a Supervisor whose network is p = the grasp's score column (no JAX)."""
    wd = tmp_path / "wd"
    wd.mkdir()
    (wd / "config.json").write_text("{}")
    sup = supervise.Supervisor(workdir=wd, cfg=None, apply_fn=lambda x: np.asarray(x["grasp"])[:, 0],
                               crop=dict(radius_m=0.03, num_points=16, crop_size=8, seed=0), prep={}, splits={},
                               camera="kinect", tau_p=0.5, tau_p_source="given", batch_size=4)
    calls = []

    def load(workdir, **kw):
        calls.append(workdir)
        return sup
    monkeypatch.setattr(supervise, "load", load)
    sup.calls = calls
    return sup


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _bad(argv, capsys, *match):
    """exit 2, one line ``gsj <cmd>: error: ...`` holding every ``match``; returns the line."""
    rc, out, err = _run(argv, capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith(f"gsj {argv[0]}: error: "), (rc, err)
    assert "Traceback" not in err
    for m in match:
        assert m in lines[0], lines[0]
    return lines[0]


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


# ----------------------------------------------------------------------------- the shared path check

def test_check_io_paths_cases(tmp_path):
    f = tmp_path / "g.npy"
    f.write_bytes(b"x")
    os.link(f, tmp_path / "hard.npy")
    (tmp_path / "sym.npy").symlink_to(f)
    d = tmp_path / "dump"
    (d / "a").mkdir(parents=True)
    ok = [("--grasps", f), ("--dump", d)]
    atomic.check_io_paths(ok, [("--out", tmp_path / "new.npy", "file"), ("--scores", tmp_path / "s", "dir")])
    cases = [
        ([("--out", f, "file")], "--out %s is the input --grasps" % f),
        ([("--out", tmp_path / "hard.npy", "file")], "is the input --grasps"),     # a hard link
        ([("--out", tmp_path / "sym.npy", "file")], "is the input --grasps"),      # a symlink
        ([("--out", tmp_path / "x" / ".." / "g.npy", "file")], "is the input --grasps"),
        ([("--out", tmp_path, "dir")], "contains the input"),
        ([("--out", d / "a" / "k.npy", "file")], "is inside the input folder --dump"),
        ([("--out", d / "a", "file")], "is an existing directory"),
        ([("--out", tmp_path / "o", "dir"), ("--scores", tmp_path / "o", "dir")], "are the same path"),
        ([("--out", tmp_path / "o", "dir"), ("--scores", tmp_path / "o" / "s", "dir")],
         "--scores %s is inside the output folder --out" % (tmp_path / "o" / "s")),
        ([("--scores", tmp_path / "o" / "s", "dir"), ("--out", tmp_path / "o", "dir")], "inside the output folder"),
    ]
    for outs, match in cases:
        with pytest.raises(GsjError) as e:
            atomic.check_io_paths(ok, outs)
        assert match in str(e.value), (outs, str(e.value))


# ----------------------------------------------------------------------------- class 1: data loss (filter)

def test_filter_out_equal_to_an_input_is_refused(fake_sup, tmp_path, capsys):
    root = _root(tmp_path)
    g = tmp_path / "mine.npy"
    np.save(g, _grasps())
    mine = g.read_bytes()
    view = ["--workdir", fake_sup.workdir, "--data-root", root, "--camera", "kinect", "--scene", 0, "--view", 0]
    # the example: --out is --grasps
    _bad(["filter", *view, "--grasps", g, "--out", g], capsys, f"--out {g} is the input --grasps {g}")
    assert g.read_bytes() == mine
    # the same file by another name (a hard link, a symlink)
    os.link(g, tmp_path / "alias.npy")
    _bad(["filter", *view, "--grasps", g, "--out", tmp_path / "alias.npy"], capsys, "is the input --grasps")
    # --plot onto the view's own depth image, --out onto the workdir's config / the data root's camK.npy
    depth = root / "scenes" / "scene_0000" / "kinect" / "depth" / "0000.png"
    before = depth.read_bytes()
    _bad(["filter", *view, "--grasps", g, "--out", tmp_path / "k.npy", "--plot", depth], capsys,
         "--plot", "is inside the input folder --data-root")
    assert depth.read_bytes() == before
    _bad(["filter", *view, "--grasps", g, "--out", root / "scenes" / "scene_0000" / "kinect" / "camK.npy"], capsys,
         "is inside the input folder --data-root")
    # a bare capture: --out is the --K file
    np.save(tmp_path / "K.npy", K)
    kbytes = (tmp_path / "K.npy").read_bytes()
    _bad(["filter", "--workdir", fake_sup.workdir, "--depth", depth, "--K", tmp_path / "K.npy", "--grasps", g,
          "--out", tmp_path / "K.npy"], capsys, "is the input --K")
    assert (tmp_path / "K.npy").read_bytes() == kbytes
    assert fake_sup.calls == [] and g.read_bytes() == mine  # refused before the model is loaded
    assert not (tmp_path / "k.npy").exists()


def _dump(tmp_path: Path, views=(0, 1)) -> Path:
    d = tmp_path / "dump"
    for v in views:
        f = d / "scene_0000" / "kinect" / f"{v:04d}.npy"
        f.parent.mkdir(parents=True, exist_ok=True)
        np.save(f, _grasps())
    return d


def _dump_argv(sup, root, dump, out, *extra):
    return ["filter", "--workdir", sup.workdir, "--data-root", root, "--camera", "kinect", "--dump", dump,
            "--out", out, "--no-progress", *extra]


def test_filter_dump_outputs_overlapping_are_refused(fake_sup, tmp_path, capsys):
    root, dump = _root(tmp_path), _dump(tmp_path)
    before = _snapshot(dump)
    out = tmp_path / "filtered"
    # the example: --scores equal to --out (the scores would replace the kept grasps)
    _bad(_dump_argv(fake_sup, root, dump, out, "--scores", out), capsys, f"--out {out} and --scores {out} are the same")
    _bad(_dump_argv(fake_sup, root, dump, out, "--scores", out / "p"), capsys, "inside the output folder --out")
    _bad(_dump_argv(fake_sup, root, dump, dump / "filtered"), capsys, "is inside the input folder --dump")
    _bad(_dump_argv(fake_sup, root, dump, tmp_path), capsys, f"--out {tmp_path} contains the input --dump")
    _bad(_dump_argv(fake_sup, root, dump, dump), capsys, f"--out {dump} is the input --dump")
    assert _snapshot(dump) == before and not out.exists() and fake_sup.calls == []
    # and the library function refuses the same, for Python callers
    with pytest.raises(GsjError, match="are the same path"):
        supervise.filter_dump(fake_sup, dump, root, "kinect", out, scores_dir=out, progress=False)


def test_filter_dump_replaces_only_a_folder_all_of_which_it_wrote(fake_sup, tmp_path, capsys):
    root, dump = _root(tmp_path), _dump(tmp_path)
    out = tmp_path / "filtered"
    rc, _, err = _run(_dump_argv(fake_sup, root, dump, out, "--scores", tmp_path / "scores"), capsys)
    assert rc == 0, err
    marker = json.loads((out / supervise.DUMP_MARKER).read_text())
    assert sorted(marker[atomic.MANIFEST_KEY]) == ["scene_0000/kinect/0000.npy", "scene_0000/kinect/0001.npy"]
    # a rerun replaces its own output
    rc, _, err = _run(_dump_argv(fake_sup, root, dump, out, "--tau-p", 0.0), capsys)
    assert rc == 0, err
    # a user's file in it (or beside a copied marker) is never deleted: refused, naming the file
    (out / "notes.txt").write_text("mine")
    own = _snapshot(out)
    line = _bad(_dump_argv(fake_sup, root, dump, out), capsys, f"holds {out / 'notes.txt'}, which gsj filter did not write")
    assert _snapshot(out) == own
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "results.npy").write_bytes(b"precious")
    (mine / supervise.DUMP_MARKER).write_bytes((out / supervise.DUMP_MARKER).read_bytes())  # copied marker
    _bad(_dump_argv(fake_sup, root, dump, mine), capsys, "results.npy, which gsj filter did not write")
    assert (mine / "results.npy").read_bytes() == b"precious"
    # a file of ours the user edited is not lost either
    (out / "notes.txt").unlink()
    np.save(out / "scene_0000" / "kinect" / "0000.npy", np.zeros((1, 17), np.float32))
    _bad(_dump_argv(fake_sup, root, dump, out), capsys, "0000.npy was changed after gsj filter wrote it")
    assert "Traceback" not in line


# ----------------------------------------------------------------------------- class 1: sweep and eval

def _preds(n=300, seed=0):
    rng = np.random.default_rng(seed)
    fr = rng.choice(np.array([0.2, 0.4, 0.6, 0.8, 1.0, 1.2, -1.0], np.float32), n)
    return dict(p_overconfident=rng.random(n).astype(np.float32),
                est_score=(np.round(rng.random(n) * 20) / 20).astype(np.float32),
                min_friction=fr, min_friction_ladder=fr, collision=rng.random(n) < 0.1, empty=rng.random(n) < 0.05,
                object_id=rng.integers(0, 5, n).astype(np.int32), scene=rng.integers(0, 3, n).astype(np.int32),
                view=rng.integers(0, 4, n).astype(np.int32), camera=np.asarray("kinect"))


def _sweep_workdir(tmp_path: Path) -> Path:
    from gsj.eval import predict
    wd = tmp_path / "wd"
    predict.save_predictions(wd / "predictions" / "test.npz", _preds(seed=1))
    return wd


def test_sweep_out_holding_a_copied_marker_and_user_files_is_refused(tmp_path, capsys):
    wd = _sweep_workdir(tmp_path)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "sweep.json").write_text(json.dumps({"chosen": None}))  # a copied sweep.json (no manifest)
    (mine / "thesis.tex").write_text("years of work")
    (mine / "SUMMARY.md").write_text("my summary")
    before = _snapshot(mine)
    _bad(["sweep", "--workdir", wd, "--out", mine], capsys, f"holds {mine / 'thesis.tex'}, which gsj sweep did not write")
    assert _snapshot(mine) == before
    # the output folder is not an input's folder: the workdir itself, or the predictions' folder
    _bad(["sweep", "--workdir", wd, "--out", wd], capsys, f"--out {wd} contains the input --predictions")
    _bad(["sweep", "--workdir", wd, "--out", wd / "predictions"], capsys, "contains the input --predictions")
    assert (wd / "predictions" / "test.npz").is_file()


def test_sweep_replaces_its_own_folder_and_cleans_a_killed_runs_temporary(tmp_path, capsys):
    wd = _sweep_workdir(tmp_path)
    out = wd / "sweep"
    argv = ["sweep", "--workdir", wd, "--config", "configs/sweep.py:coarse"]
    rc, _, err = _run(argv, capsys)
    assert rc == 0, err
    written = json.loads((out / "sweep.json").read_text())[atomic.MANIFEST_KEY]
    assert set(written) == {p.name for p in out.iterdir()} - {"sweep.json"}
    stale = wd / f".sweep.tmp-{_dead_pid()}"   # what a sweep killed mid-write leaves
    stale.mkdir()
    (stale / "SUMMARY.md").write_text("half")
    rc, _, err = _run(argv, capsys)
    assert rc == 0, err
    assert not stale.exists() and sorted(p.name for p in wd.iterdir()) == ["predictions", "sweep"]
    (out / "SUMMARY.md").write_text("edited by hand")
    _bad(argv, capsys, "SUMMARY.md was changed after gsj sweep wrote it")
    assert (out / "SUMMARY.md").read_text() == "edited by hand"


def test_eval_out_onto_an_input_is_refused(tmp_path, capsys):
    wd = tmp_path / "wd"
    (wd / "checkpoints" / "10").mkdir(parents=True)
    cfg = json.dumps({"model": {"mode": "fused"}, "data": {"tau_score": 0.4, "crop_size": 64}, "batch_size": 2})
    (wd / "config.json").write_text(cfg)   # looks like a supervisor's, so only the path check can refuse
    _bad(["eval", "--workdir", wd, "--split", "test", "--out", wd / "config.json"], capsys,
         f"--out {wd / 'config.json'} is the input --workdir")
    _bad(["eval", "--workdir", wd, "--split", "test", "--out", wd / "checkpoints" / "p.npz"], capsys,
         "is inside the input folder --workdir")
    assert (wd / "config.json").read_text() == cfg


def test_dataset_report_folder_with_a_copied_marker_is_refused(tmp_path):
    from gsj.eval import reports
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / reports.REPORT_MARKER).write_text("{}")
    (mine / "data.csv").write_text("mine")
    with pytest.raises(GsjError, match="data.csv, which gsj dataset-report did not write"):
        reports.write_dataset_report({"test": {}}, mine, camera="kinect")
    assert (mine / "data.csv").read_text() == "mine"


# ----------------------------------------------------------------------------- class 2: leftovers

def test_dump_filter_rerun_removes_a_killed_runs_temporary(fake_sup, tmp_path, capsys):
    root, dump = _root(tmp_path), _dump(tmp_path)
    out = tmp_path / "filtered"
    dead = tmp_path / f".filtered.tmp-{_dead_pid()}-k1ll3d"     # killed mid-write
    (dead / "scene_0000" / "kinect").mkdir(parents=True)
    (dead / "scene_0000" / "kinect" / "0000.npy").write_bytes(b"half")
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        busy = tmp_path / f".filtered.tmp-{live.pid}-w0rk1n"    # another run still writing: kept
        busy.mkdir()
        reused = tmp_path / f".scores.tmp-{live.pid}-r3us3d"    # that pid's process started after it: stale
        reused.mkdir()
        old = time.time() - 3600
        os.utime(reused, (old, old))
        rc, _, err = _run(_dump_argv(fake_sup, root, dump, out, "--scores", tmp_path / "scores"), capsys)
        assert rc == 0, err
        assert not dead.exists() and not reused.exists() and busy.is_dir()
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == [busy.name]
    finally:
        live.kill()
        live.wait()


def test_single_view_rerun_removes_a_killed_runs_temporary_files(fake_sup, tmp_path, capsys):
    root = _root(tmp_path)
    np.save(tmp_path / "g.npy", _grasps())
    stale = [tmp_path / f".kept.npy.tmp-{_dead_pid()}", tmp_path / f".p.npz.tmp-{_dead_pid()}"]
    for s in stale:
        s.write_bytes(b"half")
    rc, _, err = _run(["filter", "--workdir", fake_sup.workdir, "--data-root", root, "--camera", "kinect",
                       "--scene", 0, "--view", 0, "--grasps", tmp_path / "g.npy", "--out", tmp_path / "kept.npy",
                       "--scores", tmp_path / "p.npz"], capsys)
    assert rc == 0, err
    assert not any(s.exists() for s in stale) and np.load(tmp_path / "kept.npy").shape[1] == 17


# ----------------------------------------------------------------------------- class 3: garbage accepted silently

def _capture_argv(sup, tmp_path, depth, k, *extra):
    np.save(tmp_path / "g.npy", _grasps())
    return ["filter", "--workdir", sup.workdir, "--depth", depth, "--K", k, "--grasps", tmp_path / "g.npy",
            "--out", tmp_path / "kept.npy", "--scores", tmp_path / "p.npz", *extra]


def test_bare_capture_garbage_is_refused(fake_sup, tmp_path, capsys):
    good = _write_png(tmp_path / "d.png", np.full((H, W), 500, np.uint16))
    zero = _write_png(tmp_path / "zero.png", np.zeros((H, W), np.uint16))
    np.save(tmp_path / "K.npy", K)
    kpath = tmp_path / "K.npy"
    # an all-zero depth: was "0 supervised", exit 0
    _bad(_capture_argv(fake_sup, tmp_path, zero, kpath), capsys, f"{zero}: depth image has no valid pixel")
    # the depth scale: finite and > 0
    for s in ("inf", "nan", "0", "-1000"):
        _bad(_capture_argv(fake_sup, tmp_path, good, kpath, "--depth-scale", s), capsys,
             "--depth-scale", "finite number > 0")
    # a scale that leaves millimetres (median 500 "metres")
    _bad(_capture_argv(fake_sup, tmp_path, good, kpath, "--depth-scale", "1"), capsys, f"{good}: median depth 500")
    # intrinsics: the focal 1e-300 (was a traceback), huge, NaN, a wrong last row
    for name, k in (("tiny", [[1e-300, 0, 31.5], [0, 1e-300, 23.5], [0, 0, 1]]),
                    ("huge", [[1e9, 0, 31.5], [0, 1e9, 23.5], [0, 0, 1]]),
                    ("wide", [[1.1, 0, 31.5], [0, 1.1, 23.5], [0, 0, 1]]),
                    ("nan", [[60, 0, np.nan], [0, 60, 23.5], [0, 0, 1]]),
                    ("row", [[60, 0, 31.5], [0, 60, 23.5], [0, 0, 2]])):
        np.save(tmp_path / f"K_{name}.npy", np.array(k))
        _bad(_capture_argv(fake_sup, tmp_path, good, tmp_path / f"K_{name}.npy"), capsys,
             f"{tmp_path / f'K_{name}.npy'}: camera intrinsics K")
    assert not (tmp_path / "kept.npy").exists() and not (tmp_path / "p.npz").exists()
    assert fake_sup.calls == []  # all refused before the model load
    # the good capture goes through
    rc, _, err = _run(_capture_argv(fake_sup, tmp_path, good, kpath), capsys)
    assert rc == 0, err


def test_data_root_view_with_an_all_zero_depth_is_refused(fake_sup, tmp_path, capsys):
    root = _root(tmp_path, np.zeros((H, W), np.uint16))
    np.save(tmp_path / "g.npy", _grasps())
    depth = root / "scenes" / "scene_0000" / "kinect" / "depth" / "0000.png"
    _bad(["filter", "--workdir", fake_sup.workdir, "--data-root", root, "--camera", "kinect", "--scene", 0,
          "--view", 0, "--grasps", tmp_path / "g.npy", "--out", tmp_path / "kept.npy"], capsys,
         f"{depth}: depth image has no valid pixel")
    assert not (tmp_path / "kept.npy").exists()


def test_python_api_refuses_millimetres_and_takes_a_depth_scale(fake_sup):
    sup, g = fake_sup, _grasps()
    mm = np.full((H, W), 500, np.uint16)
    with pytest.raises(GsjError, match="dtype uint16: a float depth in metres is expected .*divide it by 1000"):
        sup.p_overconfident(mm, K, g)
    with pytest.raises(GsjError, match="median depth 500 .*divide the depth by 1000, or pass depth_scale"):
        sup.filter(mm.astype(np.float32), K, g)
    with pytest.raises(GsjError, match="no valid pixel"):
        sup.p_overconfident(np.zeros((H, W), np.float32), K, g)
    tiny = K.copy()
    tiny[0, 0] = tiny[1, 1] = 1e-300
    with pytest.raises(GsjError, match="camera intrinsics K's focal lengths fx = 1e-300"):
        sup.p_overconfident(np.full((H, W), 0.5, np.float32), tiny, g)
    p = sup.p_overconfident(np.full((H, W), 0.5, np.float32), K, g)
    assert not np.isnan(p).any() and np.allclose(p, g[:, 0])
    np.testing.assert_array_equal(sup.p_overconfident(mm, K, g, depth_scale=1000), p)
    np.testing.assert_array_equal(sup.filter(mm, K, g, depth_scale=1000.0), g[p <= 0.5])
    with pytest.raises(GsjError, match="depth_scale inf: must be finite and > 0"):
        sup.p_overconfident(mm, K, g, depth_scale=float("inf"))


def test_sweep_refuses_non_finite_scores_and_frictions(tmp_path, capsys):
    from gsj.eval import predict
    wd = tmp_path / "wd"
    wd.mkdir()
    for key, value, match in (("est_score", np.inf, "est_score has 2 non-finite (NaN or inf) values of 300"),
                              ("est_score", -np.inf, "est_score has 2 non-finite"),
                              ("min_friction_ladder", np.inf, "min_friction_ladder has 2 non-finite"),
                              ("min_friction", -np.inf, "min_friction has 2 NaN or -inf")):
        d = _preds()
        d[key] = d[key].copy()
        d[key][[5, 9]] = value
        path = tmp_path / f"{key}.npz"
        np.savez(path, **d)   # a hand-written file: gsj eval would refuse to write it
        _bad(["sweep", "--workdir", wd, "--predictions", path], capsys, f"{path}: {match}", "row 5")
        assert not (wd / "sweep").exists()
    # inf = no contact stays a valid continuous min friction
    d = _preds()
    d["min_friction"] = d["min_friction"].copy()
    d["min_friction"][3] = np.inf
    predict.validate_predictions(d)
    with pytest.raises(GsjError, match="est_score has 1 non-finite"):
        from gsj.eval import sweep
        sweep.validate_sweep_inputs(d["p_overconfident"], np.where(np.arange(300) == 0, np.inf, d["est_score"]),
                                    d["min_friction"], d["collision"], d["empty"])
