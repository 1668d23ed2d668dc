"""Bad input to the training commands (train, cgn-train, detector-train, eval): one line, exit 2.

Issue 25, item 4, the training commands' classes:
- a failed run blocks its own fix: a workdir that never made a checkpoint is replaced by the
  rerun (one policy, ``gsj.train.workdir``, for the three trainers); one with a checkpoint of
  another config is still refused;
- tracebacks: a truncated checkpoint, one of another model size, another command's workdir or
  config: one line naming the workdir / checkpoint and what to do; orbax's thread noise dropped;
- no upper bounds: counts the machine cannot hold (num_points=1e8, num_processes=1e9, crop /
  image / batch sizes) refused before anything is allocated, naming the key; out of memory
  anyway names the command's own knobs.
Everything runs in-process on tiny inputs; no network is trained to the end.
"""

from __future__ import annotations

import json
import re
import shutil
import sys
import types
from pathlib import Path

import pytest

from gsj import configlib
from gsj.cli import main
from gsj.errors import GsjError

ROOT = Path(__file__).resolve().parents[1]
SUP = str(ROOT / "configs" / "supervisor.py")
CGN = str(ROOT / "configs" / "cgn_train.py")
DET = str(ROOT / "configs" / "detector.py")


def run_cli(argv, capsys):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip() and not re.search(r"\d+%\|", ln)]
    return rc, lines, cap.out


def one_line(rc, lines, *needles):
    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert ": error: " in lines[0] and "Traceback" not in lines[0]
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def files_of(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(Path(d).rglob("*")) if p.is_file()}


# ----------------------------------------------------------------------------- a failed run blocks its fix

def _sup_args(workdir, *extra):
    return ["train", "--config", f"{SUP}:tiny", "--config.data.source=synthetic", "--workdir", workdir, *extra]


def test_train_that_failed_before_a_checkpoint_does_not_block_the_corrected_command(tmp_path, monkeypatch, capsys):
    """Out of memory in the first run (config.json written, no checkpoint): the rerun with a smaller
    batch is not refused as 'another config'; it replaces config.json and reaches training."""
    from gsj.train import loop

    wd = tmp_path / "w"
    calls = []

    def oom(*a, **k):
        calls.append(1)
        raise MemoryError()
    monkeypatch.setattr(loop, "init_state", oom)   # after the workdir is claimed, before any step
    rc, lines, _ = run_cli(_sup_args(wd, "--config.batch_size=16"), capsys)
    one_line(rc, lines, "out of memory", "--config.batch_size", "--config.data.crop_size")
    assert json.loads((wd / "config.json").read_text())["batch_size"] == 16
    assert not any((wd / "checkpoints").glob("[0-9]*"))
    rc, lines, out = run_cli(_sup_args(wd, "--config.batch_size=8"), capsys)
    one_line(rc, lines, "out of memory")           # the same stand-in failure, not "different config"
    assert len(calls) == 2
    assert json.loads((wd / "config.json").read_text())["batch_size"] == 8
    assert "made no checkpoint; replacing its config.json" in out


def test_cgn_train_out_of_memory_then_the_corrected_command(tmp_path, monkeypatch, capsys):
    from _cgn_train_child import box_example

    from gsj.train import cgn

    monkeypatch.setattr(cgn, "make_sources", lambda cfg, log=print: (
        cgn.ArraySource([box_example(int(cfg.data.num_points), int(cfg.data.max_grasps), 0)]), None))

    def oom(*a, **k):
        raise MemoryError()
    monkeypatch.setattr(cgn, "init_state", oom)    # after config.json, before a checkpoint (no compile)
    wd = tmp_path / "w"
    args = ["cgn-train", "--config", f"{CGN}:tiny", "--config.progress=false", "--config.num_devices=1",
            "--workdir", wd]
    rc, lines, _ = run_cli(args + ["--config.data.num_points=512"], capsys)
    # the command's own knobs, not the supervisor's batch-size advice alone
    one_line(rc, lines, "out of memory", "--config.data.num_points", "--config.data.max_grasps")
    assert json.loads((wd / "config.json").read_text())["data"]["num_points"] == 512
    rc, lines, _ = run_cli(args + ["--config.data.num_points=256"], capsys)
    line = one_line(rc, lines, "out of memory")
    assert "different config" not in line
    assert json.loads((wd / "config.json").read_text())["data"]["num_points"] == 256


def test_detector_train_failed_run_then_fix_and_a_checkpointed_run_of_another_config_is_refused(tmp_path,
                                                                                               monkeypatch):
    from test_detector_train import few_images

    from gsj.train import detector as td

    cfg = lambda **o: configlib.apply_overrides(configlib.load_config(f"{DET}:tiny"),  # noqa: E731
                                                {"progress": "false", **{k: str(v) for k, v in o.items()}})
    real = td.init_state

    def oom(*a, **k):
        raise MemoryError()
    monkeypatch.setattr(td, "init_state", oom)
    with pytest.raises(MemoryError):
        td.train_detector(cfg(**{"model.width": 0.25}), tmp_path, train_data=few_images(), log=lambda *_: None)
    assert (tmp_path / "config.json").exists()
    with pytest.raises(MemoryError):               # the corrected config is not refused
        td.train_detector(cfg(**{"model.width": 0.125}), tmp_path, train_data=few_images(), log=lambda *_: None)
    assert json.loads((tmp_path / "config.json").read_text())["model"]["width"] == 0.125
    # A workdir with a checkpoint: another model width is refused before it is restored (it was
    # overwritten with a note, then orbax's shape error).
    monkeypatch.setattr(td, "init_state", real)
    (tmp_path / "checkpoints" / "3").mkdir(parents=True)
    before = files_of(tmp_path)
    with pytest.raises(GsjError, match=r"different config \(model\.width: 0\.125 there, 0\.25 now"):
        td.train_detector(cfg(**{"model.width": 0.25}), tmp_path, train_data=few_images(), log=lambda *_: None)
    assert files_of(tmp_path) == before


def test_one_workdir_policy_for_the_three_trainers(tmp_path):
    """gsj.train.workdir.check: fresh / replace (no checkpoint) / resume; refused: another config with a
    checkpoint, another command's run, checkpoints without config.json, a config.json not ours."""
    from gsj.train import workdir as wd

    for family, spec, key, value in (("supervisor", f"{SUP}:tiny", "optim.lr", "0.5"),
                                     ("cgn", f"{CGN}:tiny", "optim.lr", "0.5"),
                                     ("detector", f"{DET}:tiny", "model.width", "0.5")):
        d = tmp_path / family
        a = configlib.load_config(spec)
        b = configlib.apply_overrides(configlib.load_config(spec), {key: value})
        assert wd.check(d, a, family) == "fresh"
        wd.claim(d, a, family, log=lambda *_: None)
        assert wd.check(d, b, family) == "replace"      # no checkpoint: the rerun's config wins
        (d / "checkpoints" / "7.orbax-checkpoint-tmp-1").mkdir(parents=True)   # an unfinished save
        assert wd.check(d, b, family) == "replace"
        (d / "checkpoints" / "7").mkdir()
        assert wd.check(d, a, family) == "resume"
        with pytest.raises(GsjError, match=f"different config .*{re.escape(key)}"):
            wd.check(d, b, family)
        other = "cgn" if family != "cgn" else "supervisor"
        with pytest.raises(GsjError, match=f"holds a {re.escape(wd.FAMILIES[family][0])} run"):
            wd.check(d, configlib.load_config(f"{CGN}:tiny" if other == "cgn" else f"{SUP}:tiny"), other)
    (tmp_path / "bare" / "checkpoints" / "2").mkdir(parents=True)
    with pytest.raises(GsjError, match="no config.json"):
        wd.check(tmp_path / "bare", configlib.load_config(f"{SUP}:tiny"), "supervisor")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "config.json").write_text('{"my": "settings"}')
    with pytest.raises(GsjError, match="not a gsj training config"):
        wd.claim(tmp_path / "mine", configlib.load_config(f"{SUP}:tiny"), "supervisor")
    assert (tmp_path / "mine" / "config.json").read_text() == '{"my": "settings"}'


# ----------------------------------------------------------------------------- tracebacks

@pytest.fixture(scope="module")
def sup_workdir(tmp_path_factory):
    """A supervisor workdir (tiny config, synthetic source) with a real orbax checkpoint at step 1
    (the initial state: nothing trained)."""
    from gsj.models import supervisor as sup
    from gsj.train import checkpoints as ck
    from gsj.train import loop

    cfg = configlib.apply_overrides(configlib.load_config(f"{SUP}:tiny"), {"data.source": "synthetic"})
    d = tmp_path_factory.mktemp("sup") / "w"
    model = sup.from_config(cfg.model)
    tx, sched = loop.make_optimizer(cfg.optim, 8)
    state = loop.init_state(model, tx, sched, 0, cfg.data.num_points, cfg.data.crop_size)
    d.mkdir()
    (d / "config.json").write_text(configlib.config_to_json(cfg))
    m = ck.make_manager(d)
    ck.save(m, 1, state, None, force=True)
    ck.wait(m)
    m.close()
    return d


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_truncated_checkpoint_is_one_line(sup_workdir, tmp_path, capsys):
    """Truncated array data, or truncated metadata: 'truncated or damaged', the step folder named."""
    for name, victim in (("data", "state/ocdbt.process_0/d"), ("meta", "state/_METADATA")):
        wd = _copy(sup_workdir, tmp_path / name)
        target = wd / "checkpoints" / "1" / victim
        for f in ([target] if target.is_file() else sorted(target.iterdir())):
            f.write_bytes(f.read_bytes()[:10])
        before = files_of(wd)
        rc, lines, _ = run_cli(["eval", "--workdir", wd, "--split", "test", "--no-progress"], capsys)
        one_line(rc, lines, f"checkpoint {wd.absolute() / 'checkpoints' / '1'}", "truncated or damaged",
                 "remove that step folder")
        assert files_of(wd) == before and not (wd / "predictions").exists()


def test_checkpoint_of_another_width_is_one_line(sup_workdir, tmp_path, capsys):
    wd = _copy(sup_workdir, tmp_path / "w")
    cfg = json.loads((wd / "config.json").read_text())
    cfg["model"]["width"] = 0.125
    (wd / "config.json").write_text(json.dumps(cfg))
    rc, lines, _ = run_cli(["eval", "--workdir", wd, "--split", "test", "--no-progress"], capsys)
    one_line(rc, lines, "checkpoints/1", "another size", "is not compatible with the stored shape",
             "config it was trained with")


def test_orbax_thread_noise_of_a_failed_restore_is_dropped(capsys):
    """TensorStore's callbacks on orbax's closed event loop reach sys.unraisablehook (100-4000 lines
    after the error): dropped once a restore failed; other reports still pass."""
    from gsj.train import checkpoints as ck

    seen = []
    old = sys.unraisablehook
    try:
        sys.unraisablehook = seen.append
        ck.silence_orbax_thread_noise()
        ck.silence_orbax_thread_noise()            # idempotent: one filter
        sys.unraisablehook(types.SimpleNamespace(exc_value=RuntimeError("Event loop is closed"), object=None))
        # an orbax read's coroutine closed with its error ("Exception ignored in: <coroutine ...>")
        sys.unraisablehook(types.SimpleNamespace(exc_value=Exception("read"), object=types.SimpleNamespace(
            cr_code=types.SimpleNamespace(co_filename="/x/orbax/checkpoint/_src/serialization/serialization.py"))))
        other = types.SimpleNamespace(exc_value=ValueError("mine"), object=None)
        sys.unraisablehook(other)
        assert seen == [other]
    finally:
        sys.unraisablehook = old
    import logging
    rec = logging.LogRecord("asyncio", logging.ERROR, "", 0, "Task exception was never retrieved", None, None)
    assert not logging.getLogger("asyncio").filter(rec)


def test_another_command_s_workdir_or_config_is_one_line(tmp_path, capsys):
    cgn_wd = tmp_path / "cgn"
    cgn_wd.mkdir()
    (cgn_wd / "config.json").write_text(configlib.config_to_json(configlib.load_config(f"{CGN}:tiny")))
    rc, lines, _ = run_cli(["eval", "--workdir", cgn_wd, "--no-progress"], capsys)
    one_line(rc, lines, str(cgn_wd), "gsj cgn-train workdir", "gsj train")
    rc, lines, _ = run_cli(["detector-eval", "--workdir", cgn_wd], capsys)
    one_line(rc, lines, "gsj cgn-train workdir", "gsj detector-train")
    rc, lines, _ = run_cli(_sup_args(cgn_wd), capsys)
    one_line(rc, lines, "holds a gsj cgn-train run", "new --workdir")
    for cmd, spec, want in (("cgn-train", f"{SUP}:tiny", "is a supervisor config (for gsj train)"),
                            ("detector-train", f"{SUP}:tiny", "is a supervisor config (for gsj train)"),
                            ("train", f"{CGN}:tiny", "is a Contact-GraspNet training config (for gsj cgn-train)"),
                            ("train", f"{DET}:tiny", "is a rectangle-detector config (for gsj detector-train)")):
        rc, lines, _ = run_cli([cmd, "--config", spec, "--workdir", tmp_path / "new"], capsys)
        one_line(rc, lines, want, "--config configs/")
    assert not (tmp_path / "new").exists()


# ----------------------------------------------------------------------------- no upper bounds

def test_cgn_num_points_the_machine_cannot_hold_is_refused_before_allocating(tmp_path, capsys, monkeypatch):
    from gsj.train import cgn

    monkeypatch.setattr(cgn, "make_sources", lambda *a, **k: pytest.fail("data read before the bound"))
    rc, lines, _ = run_cli(["cgn-train", "--config", f"{CGN}:tiny", "--config.data.num_points=100000000",
                            "--workdir", tmp_path / "w"], capsys)
    one_line(rc, lines, "--config.data.num_points=100000000", "more than the", "of memory available",
             "lower --config.data.num_points")
    rc, lines, _ = run_cli(["cgn-train", "--config", f"{CGN}:tiny", "--config.data.workers=100000",
                            "--workdir", tmp_path / "w"], capsys)
    one_line(rc, lines, "--config.data.workers=100000", "input threads")
    assert not (tmp_path / "w").exists()


def test_supervisor_detector_and_eval_sizes_are_bounded(sup_workdir, tmp_path, capsys):
    rc, lines, _ = run_cli(_sup_args(tmp_path / "s", "--config.data.crop_size=200000"), capsys)
    one_line(rc, lines, "--config.data.crop_size=200000", "memory available")
    rc, lines, _ = run_cli(_sup_args(tmp_path / "s", "--config.data.synthetic_train=100000000000"), capsys)
    one_line(rc, lines, "--config.data.synthetic_train=100000000000", "memory available")
    rc, lines, _ = run_cli(["detector-train", "--config", f"{DET}:tiny", "--config.data.image_size=1000000",
                            "--workdir", tmp_path / "d"], capsys)
    one_line(rc, lines, "--config.data.image_size=1000000", "memory available")
    # the records' own size and counts (rects.json), before the split is padded to max_boxes and loaded
    rects = tmp_path / "rects"
    rects.mkdir()
    (rects / "rects.json").write_text(json.dumps({"crop_size": 96, "splits": {"train": 6, "test": 6}}))
    for flag, key in (("--config.data.max_boxes=1000000000", "max_boxes"), ("--config.eval.max_top_n=1000000000",
                      "max_top_n"), ("--config.eval.batch_size=1000000000", "eval.batch_size")):
        rc, lines, _ = run_cli(["detector-train", "--config", f"{DET}:tiny", f"--config.data.records_dir={rects}",
                                flag, "--workdir", tmp_path / "d"], capsys)
        one_line(rc, lines, flag, "images of 96 px", "memory available", key)
    assert not (tmp_path / "s").exists() and not (tmp_path / "d").exists()
    wd = _copy(sup_workdir, tmp_path / "e")
    rc, lines, _ = run_cli(["eval", "--workdir", wd, "--batch-size", "1000000000", "--split", "test"], capsys)
    one_line(rc, lines, "--batch-size 1000000000", "memory available", "lower --batch-size")
    assert not (wd / "predictions").exists()


def test_distributed_num_processes_is_bounded_before_jax_starts(sup_workdir, monkeypatch, capsys):
    """num_processes=1e9 grew memory 140-250 MB/s inside jax.distributed.initialize, which holds the
    interpreter lock while its coordinator registers every process, so the watchdog could not run."""
    import jax

    monkeypatch.setattr(jax.distributed, "initialize", lambda *a, **k: pytest.fail("initialize was called"))
    for n, want in ((10 ** 9, "needs about 256 GB"), (10 ** 7, "more than 1,048,576")):
        setting = json.dumps({"coordinator_address": "127.0.0.1:1", "num_processes": n, "process_id": 0})
        rc, lines, _ = run_cli(["eval", "--workdir", sup_workdir, "--split", "test", "--distributed", setting],
                               capsys)
        one_line(rc, lines, f"--distributed: num_processes={n}", want)
    from gsj.train import parallel as par
    with pytest.raises(GsjError, match="num_processes=1000000000"):
        par.distributed_settings({"num_processes": 10 ** 9}, "config key distributed")
    assert par.distributed_settings({"num_processes": 4096, "process_id": 3})["num_processes"] == 4096


def test_require_memory_and_the_generic_advice():
    from gsj import errors

    errors.require_memory(10, "x", "y", available=100)
    with pytest.raises(GsjError, match=r"^--config\.k=5: a step needs about 2 GB, more than the 1 GB of memory "
                                       r"available; lower --config\.k$"):
        errors.require_memory(2e9, "--config.k=5: a step", "lower --config.k", available=10 ** 9)
    avail = errors.available_memory_bytes()
    assert avail is None or avail > 0
    # the boundary does not know the command: no batch size where none is involved
    assert "batch" not in errors.MEMORY_ADVICE and errors.failure_message(MemoryError()) == errors.MEMORY_ADVICE
    with pytest.raises(GsjError, match=r"^out of memory; lower --batch-size, or"):
        with errors.memory_advice("--batch-size"):
            raise MemoryError()
    with pytest.raises(ZeroDivisionError):         # a bug stays a bug
        with errors.memory_advice("--batch-size"):
            raise ZeroDivisionError()


def test_a_run_that_failed_before_any_checkpoint_says_the_workdir_is_free(tmp_path):
    """Its NaN line said 'the checkpoint at step None is kept'."""
    from gsj.train import checkpoints as ck

    m = ck.make_manager(tmp_path)
    try:
        assert ck.kept(m) == "no checkpoint was written, so the same --workdir takes the corrected command"
    finally:
        m.close()


# ----------------------------------------------------------------------------- timeouts

_HOLDS_THE_GIL = r"""
import ctypes, sys
import jax
from gsj.train import parallel as par
# a C call that keeps the interpreter lock (as JAX's coordinator registering 10**9 processes did)
jax.distributed.initialize = lambda **k: ctypes.PyDLL(None).sleep(int(sys.argv[1]))
par.maybe_initialize_distributed({"coordinator_address": "127.0.0.1:1", "num_processes": 2, "process_id": 1,
                                  "initialization_timeout": 1})
print("returned", flush=True)
"""


def test_watchdog_ends_the_process_while_a_c_call_holds_the_interpreter_lock(tmp_path):
    """The in-process timer is a Python thread: starved while the call holds the GIL. The backstop
    child prints the line and kills the process BACKSTOP_GRACE_S after the deadline."""
    import os
    import subprocess
    import time

    env = dict(os.environ, JAX_PLATFORMS="cpu")
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-c", _HOLDS_THE_GIL, "120"], capture_output=True, text=True, env=env,
                       timeout=60, cwd=tmp_path)
    took = time.monotonic() - t
    assert r.returncode == -9, (r.returncode, r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines[-1].startswith("gsj: error: the JAX coordinator at 127.0.0.1:1 (process 0) did not answer "
                                "within 1 s") and lines[-1].endswith("(the process did not respond; killed)")
    assert "returned" not in r.stdout and took < 40
    # a call that gives the lock back: the in-process timer, exit 2, the backstop silent
    r = subprocess.run([sys.executable, "-c", _HOLDS_THE_GIL, "3"], capture_output=True, text=True, env=env,
                       timeout=60, cwd=tmp_path)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and "killed" not in r.stderr, r.stderr[-2000:]
    assert lines[-1].startswith("gsj: error: the JAX coordinator") and "returned" not in r.stdout
