"""experiments/cgn-world/train_to_plateau.py --one-process: one training process, each of its
exports kept as it appears and scored afterwards, with the plateau rule applied to the finished
curve. A stand-in trainer writes exports the way gsj cgn-train does (weights/ then cgn.json, each
atomically), each export's weights holding its own step, so a snapshot taken late or early is
caught; the scorer reads a hand table keyed by that step."""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from world_fixtures import REPO

FAKE_TRAINER = r"""
import json, os, sys, time
from pathlib import Path
run, every, total = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
start = json.loads((run / "cgn.json").read_text())["step"] if (run / "cgn.json").is_file() else 0
for step in range(start + every, total + 1, every):
    time.sleep(0.05)
    tmp = run / ".weights.tmp"
    tmp.mkdir(exist_ok=True)
    (tmp / "step.txt").write_text(str(step))
    if (run / "weights").exists():
        os.rename(run / "weights", run / ".weights.old")
    os.rename(tmp, run / "weights")
    if (run / ".weights.old").exists():
        import shutil; shutil.rmtree(run / ".weights.old")
    (run / ".cgn.json.tmp").write_text(json.dumps({"step": step}))
    os.replace(run / ".cgn.json.tmp", run / "cgn.json")
    # real exports are minutes apart; before writing the next one, wait (<= 5 s) for the poller so
    # a loaded machine cannot make it miss one (a poller that never snapshots while the run goes on
    # still loses every export but the last, which the final poll after the exit takes)
    t = time.time()
    while step + every <= total and time.time() - t < 5 and not any((run / "at" / n).exists() for n in (f".{step}.snap", str(step))):
        time.sleep(0.01)
"""

# validation top-50 good (both cameras) of the export at each step: hand table
TABLE = {400: 0.10, 800: 0.20, 1200: 0.20, 1600: 0.203, 2000: 0.30}


@pytest.fixture
def ttp(monkeypatch, tmp_path):
    spec = importlib.util.spec_from_file_location("ttp", REPO / "experiments" / "cgn-world" / "train_to_plateau.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    fake = tmp_path / "fake_trainer.py"
    fake.write_text(FAKE_TRAINER)
    calls = []

    def train_cmd(run, root, step, every, sets):
        calls.append(step)
        return [sys.executable, str(fake), str(run), str(every), str(step)]

    def score(est, root, scenes):
        step = int((est / "weights" / "step.txt").read_text())
        v = TABLE[step]
        return {"kinect": v, "realsense": v, "mean": v, "ap": 100 * v}

    monkeypatch.setattr(mod, "train_cmd", train_cmd)
    monkeypatch.setattr(mod, "score", score)
    monkeypatch.setattr(mod, "estimators", lambda named, **kw: (named,))
    monkeypatch.setattr(mod, "held_out", lambda root, split: [7, 8])
    monkeypatch.setattr(mod, "plot", lambda *a, **k: None)
    monkeypatch.setattr(mod, "POLL_S", 0.02)
    run = tmp_path / "run"
    (run / "at").mkdir(parents=True)
    (run / "at" / "antipodal_val.json").write_text(json.dumps({"kinect": 0.5, "realsense": 0.5, "mean": 0.5}))
    return mod, run, calls


def test_one_process_scores_every_export_and_applies_the_rule_afterwards(ttp):
    mod, run, calls = ttp
    rc = mod.main(["--data-root", "W", "--workdir", str(run), "--one-process", "--every", "400",
                   "--max-steps", "2000", "--patience", "2"])
    assert rc == 0
    assert calls == [2000]                      # one process, to the last step
    curve = json.loads((run / "curve.json").read_text())
    got = {c["step"]: c["val"]["mean"] for c in curve["curve"]}
    assert got == TABLE                         # each step scored on its own export
    # 800 best; 1200 and 1600 within 0.005 of it: the rule fires at 1600; the run goes on to 2000
    assert curve["rule_fired_at"] == 1600 and curve["plateau"] is True
    assert curve["best_step"] == 2000 and curve["stopped_at"] == 2000
    assert not list((run / "at").glob(".*"))    # every snapshot scored and renamed


def test_one_process_resumes_without_retraining_scored_steps(ttp):
    mod, run, calls = ttp
    args = ["--data-root", "W", "--workdir", str(run), "--one-process", "--every", "400", "--max-steps", "800"]
    assert mod.main(args) == 0
    assert mod.main(args) == 0
    assert calls == [800]                       # the second call finds every step scored
    assert mod.main(args[:-1] + ["2000"]) == 0  # a longer run resumes from the export at 800
    assert calls == [800, 2000]
    got = {c["step"]: c["val"]["mean"] for c in json.loads((run / "curve.json").read_text())["curve"]}
    assert got == TABLE


def test_segments_mode_still_stops_at_the_plateau(ttp):
    mod, run, calls = ttp
    assert mod.main(["--data-root", "W", "--workdir", str(run), "--every", "400", "--max-steps", "2000",
                     "--patience", "2"]) == 0
    assert calls == [400, 800, 1200, 1600]      # one process a segment, stopped by the rule
    curve = json.loads((run / "curve.json").read_text())
    assert curve["rule_fired_at"] == 1600 and curve["best_step"] == 800


SLEEPER = r"""
import os, sys, time
open(sys.argv[1] + ".tmp", "w").write(str(os.getpid()))
os.replace(sys.argv[1] + ".tmp", sys.argv[1])
time.sleep(120)
"""

# the command line's entry (cli: SIGTERM handler, main, run_to_plateau, train_one_process) with a
# stand-in trainer; the signal arrives while it trains
PARENT = r"""
import importlib.util, sys
from pathlib import Path
path, sleeper, pidfile, run = sys.argv[1:5]
spec = importlib.util.spec_from_file_location("ttp", path)
mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)
mod.train_cmd = lambda *a: [sys.executable, sleeper, pidfile]
mod.held_out = lambda root, split: [7]
(Path(run) / "at").mkdir(parents=True)
(Path(run) / "at" / "antipodal_val.json").write_text('{"kinect": 0.5, "realsense": 0.5, "mean": 0.5}')
sys.exit(mod.cli(["--data-root", "W", "--workdir", run, "--one-process", "--every", "400", "--max-steps", "800"]))
"""


def test_a_disk_error_while_keeping_an_export_is_one_line_and_stops_the_trainer(ttp, monkeypatch, capsys):
    """A full disk while an export is copied (session 26 noticed this ended in a traceback): one line
    naming the path, exit 1, and the training process is not left running."""
    mod, run, calls = ttp
    started = []
    real_popen = mod.subprocess.Popen

    def popen(*a, **k):
        p = real_popen(*a, **k)
        started.append(p)
        return p

    def full(run_, dest):
        raise OSError(errno.ENOSPC, "No space left on device", str(dest))

    monkeypatch.setattr(mod.subprocess, "Popen", popen)
    monkeypatch.setattr(mod, "copy_export", full)
    rc = mod.main(["--data-root", "W", "--workdir", str(run), "--one-process", "--every", "400", "--max-steps", "2000"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "No space left on device" in err and ".400.copying" in err
    assert started and all(p.poll() is not None for p in started)   # the trainer was stopped, not orphaned


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in state      # a zombie has exited (reparented; nobody reaped it yet)


def test_sigterm_stops_the_training_process_too(tmp_path):
    """Session 25 stopped the script by hand at 3,600 steps and its cgn-train child trained on to 4,800
    unseen; now SIGTERM (and Ctrl-C) stop the child with it, in one line, exit 143."""
    (tmp_path / "sleeper.py").write_text(SLEEPER)
    (tmp_path / "parent.py").write_text(PARENT)
    pidfile = tmp_path / "child.pid"
    with (tmp_path / "stderr.txt").open("w") as err:       # a file, not a pipe: the child inherits it
        parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py"),
                                   str(REPO / "experiments" / "cgn-world" / "train_to_plateau.py"),
                                   str(tmp_path / "sleeper.py"), str(pidfile), str(tmp_path / "run")], stderr=err)
    t = time.time()
    while not pidfile.is_file():
        assert time.time() - t < 60 and parent.poll() is None, "the stand-in trainer never started"
        time.sleep(0.05)
    child = int(pidfile.read_text())
    assert _alive(child)
    parent.send_signal(signal.SIGTERM)
    parent.wait(timeout=60)
    err = (tmp_path / "stderr.txt").read_text()
    assert parent.returncode == 143
    assert "Traceback" not in err and "stopped by SIGTERM" in err and len(err.strip().splitlines()) == 1
    t = time.time()
    while _alive(child) and time.time() - t < 30:
        time.sleep(0.05)
    try:
        assert not _alive(child), "the training process outlived train_to_plateau"
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
