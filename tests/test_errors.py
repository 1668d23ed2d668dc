"""The CLI's one error boundary: every expected failure is one line on stderr and exit 2.

Each case runs the real command (``gsj.cli.main`` in-process) and checks: status 2, exactly one
line on stderr naming the path or key, no traceback, no partial output. A full or read-only disk
is a real tmpfs mounted for the test (needs root; skipped otherwise).
"""

import errno
import re
import subprocess
import uuid
from pathlib import Path

import numpy as np
import pytest
from _records_util import PREP_CONFIG, REPO

from gsj.cli import main

WORLD_CONFIG = str(REPO / "configs" / "world.py")
SUP_CONFIG = str(REPO / "configs" / "supervisor.py")
DET_CONFIG = str(REPO / "configs" / "detector.py")
RECT_CONFIG = str(REPO / "configs" / "rects.py")


def run_cli(argv, capsys):
    """(status, stderr lines) of ``gsj argv`` in-process."""
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    # progress bars (tqdm, on stderr) are not messages
    lines = [ln for ln in err.splitlines() if ln.strip() and not re.search(r"\d+%\|", ln)]
    return rc, lines


def assert_one_line(rc, lines, *needles):
    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert "Traceback" not in lines[0]
    assert lines[0].startswith("gsj ") and ": error: " in lines[0]
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def _mount(tmp_path, *options):
    d = tmp_path / f"mnt-{uuid.uuid4().hex[:6]}"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(("size=64k",) + options), "tmpfs", str(d)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.decode().strip()}")
    return d


@pytest.fixture
def full_disk(tmp_path):
    """A mounted 64 KiB tmpfs, filled up: every write fails with ENOSPC."""
    d = _mount(tmp_path)
    try:
        f = open(d / "filler", "wb", buffering=0)
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError as e:
            assert e.errno == errno.ENOSPC
        finally:
            f.close()
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)


@pytest.fixture
def readonly_disk(tmp_path):
    d = _mount(tmp_path, "ro")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)


def _entries(d):
    return sorted(str(p.relative_to(d)) for p in Path(d).rglob("*"))


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    from world_fixtures import tiny_world
    return tiny_world(tmp_path_factory)


@pytest.fixture(scope="module")
def grasps_file(world_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("grasps") / "g.npy"
    assert main(["estimate", "--data-root", str(world_root), "--camera", "kinect", "--scene", "0", "--view", "0",
                 "--config", str(REPO / "configs" / "estimator.py") + ":fast", "--out", str(out)]) == 0
    return out


def _estimate(world_root, out, *extra):
    return ["estimate", "--data-root", world_root, "--camera", "kinect", "--scene", "0", "--view", "0",
            "--config", str(REPO / "configs" / "estimator.py") + ":fast", "--out", out, *extra]


# ----------------------------------------------------------------------------- full / read-only disk

def test_estimate_on_a_full_disk(world_root, full_disk, capsys):
    before = _entries(full_disk)
    rc, lines = run_cli(_estimate(world_root, full_disk / "g.npy"), capsys)
    assert_one_line(rc, lines, full_disk / "g.npy", "no space left on device", "free space")
    assert _entries(full_disk) == before  # no partial or temporary file


def test_evaluate_grasps_on_a_full_disk(world_root, grasps_file, full_disk, capsys):
    before = _entries(full_disk)
    rc, lines = run_cli(["evaluate-grasps", "--data-root", world_root, "--scene", 0, "--view", 0, "--camera",
                         "kinect", "--grasps", grasps_file, "--out", full_disk / "gt.npz"], capsys)
    assert_one_line(rc, lines, full_disk / "gt.npz", "no space left on device")
    assert _entries(full_disk) == before


def test_world_on_a_full_disk(full_disk, capsys):
    rc, lines = run_cli(["world", "--config", f"{WORLD_CONFIG}:tiny", "--out", full_disk / "w", "--no-progress"],
                        capsys)
    assert_one_line(rc, lines, full_disk, "no space left on device")


def test_prep_on_a_full_disk(full_disk, capsys):
    rc, lines = run_cli(["prep", "--config", f"{PREP_CONFIG}:synthetic", "--out", full_disk / "rec", "--no-progress"],
                        capsys)
    assert_one_line(rc, lines, full_disk / "rec", "no space left on device")


def test_prep_worker_write_failure_is_one_line(tmp_path, monkeypatch, capsys):
    # The disk fills up while Beam's workers write the view caches (in-process runner here).
    from gsj.records import pipeline

    def fail(path, **arrays):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))
    monkeypatch.setattr(pipeline.atomic, "save_npz", fail)
    rc, lines = run_cli(["prep", "--config", f"{PREP_CONFIG}:synthetic", "--out", tmp_path / "rec", "--no-progress"],
                        capsys)
    line = assert_one_line(rc, lines, tmp_path / "rec" / "cache", "no space left on device")
    assert "while running" not in line


def test_train_on_a_full_disk(full_disk, capsys):
    rc, lines = run_cli(["train", "--config", f"{SUP_CONFIG}:tiny", "--config.data.source=synthetic",
                         "--workdir", full_disk / "wd"], capsys)
    assert_one_line(rc, lines, full_disk / "wd", "no space left on device")


def test_rect_prep_on_a_full_disk(world_root, full_disk, capsys):
    before = _entries(full_disk)
    rc, lines = run_cli(["rect-prep", "--config", f"{RECT_CONFIG}:tiny", f"--config.data_root={world_root}",
                         "--out", full_disk / "rects"], capsys)
    assert_one_line(rc, lines, full_disk, "no space left on device")
    assert _entries(full_disk) == before  # written into a temporary directory, removed on failure


def test_estimate_and_world_on_a_read_only_disk(world_root, readonly_disk, capsys):
    rc, lines = run_cli(_estimate(world_root, readonly_disk / "g.npy"), capsys)
    assert_one_line(rc, lines, readonly_disk, "read-only")
    rc, lines = run_cli(["world", "--config", f"{WORLD_CONFIG}:tiny", "--out", readonly_disk / "w",
                         "--no-progress"], capsys)
    assert_one_line(rc, lines, readonly_disk / "w", "read-only")


def test_os_error_without_a_path_names_the_output(world_root, tmp_path, monkeypatch, capsys):
    # A write() that fails carries no file name: the boundary names the command's output.
    from gsj import atomic

    def fail(path, data):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(atomic, "write_bytes", fail)
    rc, lines = run_cli(_estimate(world_root, tmp_path / "g.npy"), capsys)
    assert_one_line(rc, lines, f"--out {tmp_path / 'g.npy'}", "no space left on device")


def test_out_naming_an_existing_directory(world_root, grasps_file, tmp_path, capsys):
    d = tmp_path / "g.npy"
    d.mkdir()
    rc, lines = run_cli(_estimate(world_root, d), capsys)
    assert_one_line(rc, lines, d, "existing directory")
    d2 = tmp_path / "gt.npz"
    d2.mkdir()
    rc, lines = run_cli(["evaluate-grasps", "--data-root", world_root, "--scene", 0, "--view", 0, "--camera",
                         "kinect", "--grasps", grasps_file, "--out", d2], capsys)
    assert_one_line(rc, lines, d2, "existing directory")
    assert not any(d.iterdir()) and not any(d2.iterdir())


def test_memory_error_is_one_line(world_root, tmp_path, monkeypatch, capsys):
    import gsj.estimators

    def make(*a, **k):
        def est(view, rng):
            raise MemoryError()
        return est
    monkeypatch.setattr(gsj.estimators, "make_estimator", make)
    rc, lines = run_cli(_estimate(world_root, tmp_path / "g.npy"), capsys)
    # generic: gsj estimate has no batch size (the advice named one); trainers name their own knobs
    line = assert_one_line(rc, lines, "out of memory", "--help")
    assert "batch" not in line
    assert not (tmp_path / "g.npy").exists()


def test_a_bug_keeps_its_traceback(world_root, tmp_path, monkeypatch):
    import gsj.estimators

    def make(*a, **k):
        def est(view, rng):
            raise ZeroDivisionError("a bug")
        return est
    monkeypatch.setattr(gsj.estimators, "make_estimator", make)
    with pytest.raises(ZeroDivisionError):
        main([str(a) for a in _estimate(world_root, tmp_path / "g.npy")])


# ----------------------------------------------------------------------------- corrupt files

def _predictions(n):
    rng = np.random.default_rng(0)
    return dict(p_overconfident=rng.random(n).astype(np.float32), est_score=rng.random(n).astype(np.float32),
                min_friction=rng.random(n).astype(np.float32), min_friction_ladder=np.full(n, 0.4, np.float32),
                collision=np.zeros(n, bool), empty=np.zeros(n, bool), object_id=np.zeros(n, np.int32),
                scene=np.zeros(n, np.int32), view=np.zeros(n, np.int32), camera=np.str_("kinect"))


@pytest.mark.parametrize("cut", [0.0, 0.1, 0.5, 0.95])
def test_sweep_refuses_a_truncated_predictions_file(tmp_path, capsys, cut):
    from gsj.eval import predict
    path = tmp_path / "wd" / "predictions" / "test.npz"
    predict.save_predictions(path, _predictions(40))
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * cut)])
    rc, lines = run_cli(["sweep", "--workdir", tmp_path / "wd"], capsys)
    assert_one_line(rc, lines, path)
    assert not (tmp_path / "wd" / "sweep").exists()


def test_sweep_refuses_zero_predictions(tmp_path, capsys):
    from gsj.eval import predict
    path = tmp_path / "wd" / "predictions" / "test.npz"
    predict.save_predictions(path, {k: (v[:0] if np.ndim(v) else v) for k, v in _predictions(5).items()})
    rc, lines = run_cli(["sweep", "--workdir", tmp_path / "wd"], capsys)
    assert_one_line(rc, lines, path, "0 predictions")
    assert not (tmp_path / "wd" / "sweep").exists()


@pytest.mark.parametrize("content", [b"", b"\x93NUMPY\x01\x00v\x00{'descr'", b"PK\x03\x04truncated"])
def test_evaluate_grasps_refuses_a_corrupt_grasp_file(world_root, tmp_path, capsys, content):
    bad = tmp_path / "bad.npy"
    bad.write_bytes(content)
    rc, lines = run_cli(["evaluate-grasps", "--data-root", world_root, "--scene", 0, "--view", 0, "--camera",
                         "kinect", "--grasps", bad, "--out", tmp_path / "gt.npz"], capsys)
    assert_one_line(rc, lines, bad)
    assert not (tmp_path / "gt.npz").exists()


# ----------------------------------------------------------------------------- invalid settings

@pytest.mark.parametrize("override,key", [
    ("--config.batch_size=0", "batch_size"), ("--config.batch_size=-4", "batch_size"),
    ("--config.optim.lr=-1", "optim.lr"), ("--config.optim.lr=0", "optim.lr"), ("--config.optim.lr=nan", "optim.lr"),
    ("--config.model.dropout=1.0", "model.dropout"), ("--config.num_epochs=0", "num_epochs"),
])
def test_train_refuses_invalid_numeric_settings(tmp_path, capsys, override, key):
    wd = tmp_path / "wd"
    rc, lines = run_cli(["train", "--config", f"{SUP_CONFIG}:tiny", "--config.data.source=synthetic", override,
                         "--workdir", wd], capsys)
    assert_one_line(rc, lines, f"--config.{key}=")
    assert not wd.exists()  # refused before anything is written


@pytest.mark.parametrize("override,key", [("--config.batch_size=0", "batch_size"), ("--config.optim.lr=-1", "optim.lr"),
                                          ("--config.eval.fps_batches=(1,0)", "eval.fps_batches")])
def test_detector_train_refuses_invalid_numeric_settings(tmp_path, capsys, override, key):
    wd = tmp_path / "wd"
    rc, lines = run_cli(["detector-train", "--config", f"{DET_CONFIG}:tiny", override, "--workdir", wd], capsys)
    assert_one_line(rc, lines, f"--config.{key}=")
    assert not wd.exists()


def test_every_shipped_preset_passes_the_settings_checks():
    from gsj import configlib
    for spec, rules in [(f"{SUP_CONFIG}:{p}", configlib.SUPERVISOR_RULES) for p in
                        ("kinect", "realsense", "paper", "quick", "tiny")] + \
                       [(f"{DET_CONFIG}:{p}", configlib.DETECTOR_RULES) for p in
                        ("1s1r", "1s3r", "3s1r", "3s3r", "quick", "tiny")]:
        configlib.check_settings(configlib.load_config(spec), rules, spec)


@pytest.mark.parametrize("flag", ["0", "-3", "x"])
def test_eval_refuses_a_non_positive_batch_size(tmp_path, capsys, flag):
    rc, lines = run_cli(["eval", "--workdir", tmp_path, "--batch-size", flag], capsys)
    assert_one_line(rc, lines, "--batch-size")


def test_os_error_message_names_path_and_fix():
    from gsj.errors import failure_message
    assert failure_message(OSError(errno.ENOSPC, "No space left on device", "/d/x.npz")) == \
        "/d/x.npz: no space left on device; free space on that disk or write somewhere else"
    assert failure_message(PermissionError(errno.EACCES, "Permission denied", "/d/x")) == \
        "/d/x: permission denied; choose a path you may read/write, or change its permissions"
    assert failure_message(OSError(errno.EROFS, "Read-only file system"), ("--out o",)) == \
        "writing --out o: read-only file system; that file system is mounted read-only; write somewhere else"
    assert failure_message(ValueError("x")) is None  # a bug: the traceback stays


@pytest.mark.parametrize("command,override,key", [
    ("prep", "--config.synthetic.num_grasps=0", "synthetic.num_grasps"),
    ("prep", "--config.test_fraction=1.5", "test_fraction"),
    ("rect-prep", "--config.pixel_size_m=0", "pixel_size_m"),
    ("rect-prep", "--config.crop_size=-8", "crop_size"),
])
def test_prep_and_rect_prep_refuse_invalid_numeric_settings(world_root, tmp_path, capsys, command, override, key):
    cfg = f"{PREP_CONFIG}:synthetic" if command == "prep" else f"{RECT_CONFIG}:tiny"
    extra = [] if command == "prep" else [f"--config.data_root={world_root}"]
    rc, lines = run_cli([command, "--config", cfg, *extra, override, "--out", tmp_path / "out"], capsys)
    assert_one_line(rc, lines, f"--config.{key}=")
    assert not (tmp_path / "out").exists()


def test_check_settings_known_cases():
    import ml_collections

    from gsj.configlib import check_settings
    from gsj.errors import GsjError
    cfg = ml_collections.ConfigDict(dict(a=1, b=0.5, c=(1, 2), d=dict(e=True)))
    check_settings(cfg, {"a": "int>0", "b": "(0,1]", "c": "int>0", "missing.key": ">0"})
    for rules in ({"a": "int>=0"}, {"b": ">0"}):
        check_settings(cfg, rules)
    for rules, msg in [({"b": "int>0"}, "--config.b=0.5"), ({"c": "[0,1]"}, "--config.c=(1, 2)"),
                       ({"d.e": ">0"}, "--config.d.e=True")]:  # a bool is not a number
        with pytest.raises(GsjError, match=re.escape(msg)):
            check_settings(cfg, rules)
