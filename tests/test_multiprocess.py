"""Two JAX processes on localhost (issue 17 items 1-2): training, checkpoints and `gsj eval`.

Each multi-process run is 2 child processes (tests/_mp_child.py: the `gsj` command, with the
rows every loader yields traced), each with ONE CPU device, joined by
``jax.distributed.initialize`` through a coordinator on 127.0.0.1 and a free port (gloo CPU
collectives). The reference is one process with 2 host devices
(``--xla_force_host_platform_device_count=2``) on the same global batch. Every child runs in its
own process group under a deadline; the group is killed whatever happens.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHILD = str(ROOT / "tests" / "_mp_child.py")
DEADLINE_S = 420

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("records_synthetic")]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _distributed(port: int, pid: int, n: int = 2, **extra) -> str:
    return "--config.distributed=" + json.dumps(
        {"coordinator_address": f"127.0.0.1:{port}", "num_processes": n, "process_id": pid, **extra})


def _env(devices: int) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("TRACE", None)
    return env


def run_all(jobs, tmp: Path, timeout: float = DEADLINE_S):
    """Runs ``jobs`` [(name, argv, devices)] at once, each in its own process group; returns {name: (rc, output)}.

    Every group still alive at the end (the deadline, a failure, an exception) is SIGKILLed.
    """
    procs = {}
    try:
        for name, argv, devices in jobs:
            env = _env(devices)
            env["TRACE"] = str(tmp / f"{name}.trace.jsonl")
            log = open(tmp / f"{name}.log", "wb")
            procs[name] = (subprocess.Popen([sys.executable, CHILD, *argv], cwd=ROOT, env=env, stdout=log,
                                            stderr=subprocess.STDOUT, start_new_session=True), log)
        end = time.monotonic() + timeout
        for name, (p, _) in procs.items():
            try:
                p.wait(timeout=max(end - time.monotonic(), 1))
            except subprocess.TimeoutExpired:
                pytest.fail(f"{name} ran past {timeout} s:\n{(tmp / f'{name}.log').read_text()[-3000:]}")
    finally:
        for p, log in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            log.close()
    return {name: (p.returncode, (tmp / f"{name}.log").read_text()) for name, (p, _) in procs.items()}


def ok(results, *names):
    for name in names:
        rc, out = results[name]
        assert rc == 0, f"{name} exited {rc}:\n{out[-4000:]}"


def trace(tmp: Path, name: str, split: str, shuffle: bool = True) -> list[list[int]]:
    path = tmp / f"{name}.trace.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    return [r["ids"] for r in rows if r["split"] == split and r["shuffle"] == shuffle]


def metrics(workdir) -> list[dict]:
    lines = [json.loads(line) for line in (Path(workdir) / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if not k.startswith("perf/") and k != "steps_per_s"} for r in lines]


def assert_metrics_close(a: list[dict], b: list[dict]):
    assert [sorted(r) for r in a] == [sorted(r) for r in b]
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_allclose(x[k], y[k], rtol=1e-5, atol=1e-6, err_msg=f"step {x['step']} {k}")


def checkpoint_state(workdir, step: int) -> dict:
    """The raw state pytree of orbax checkpoint ``step`` (numpy), read in this process."""
    import jax
    import orbax.checkpoint as ocp
    path = (Path(workdir) / "checkpoints" / str(step) / "state").absolute()
    dev = jax.sharding.SingleDeviceSharding(jax.devices()[0])  # not the writers' devices
    with ocp.StandardCheckpointer() as c:
        meta = c.metadata(path)
        tree = getattr(getattr(meta, "item_metadata", meta), "tree", getattr(meta, "item_metadata", meta))
        target = jax.tree_util.tree_map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=dev), tree)
        return jax.device_get(c.restore(path, target))


def assert_trees_close(a, b, tol=1e-5):
    import jax
    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb) and la
    for (path, x), y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64), rtol=tol, atol=tol,
                                   err_msg=jax.tree_util.keystr(path))


def assert_disjoint_shares(p0: list[list[int]], p1: list[list[int]], one: list[list[int]], interleave: bool):
    """Per step: the two processes' rows are disjoint and together are the one-process batch.

    interleave: the supervisor loaders give process p the stream elements p, p + 2, ... (the
    global batch in one process is their interleaving); the detector feeds contiguous blocks.
    """
    assert len(p0) == len(p1) == len(one) > 0
    for a, b, g in zip(p0, p1, one):
        joined = [x for pair in zip(a, b) for x in pair] if interleave else a + b
        assert joined == g
        if len(set(g)) == len(g):  # (a batch across an epoch boundary may repeat a record)
            assert not set(a) & set(b)


# ----------------------------------------------------------------------------- the supervisor

@pytest.fixture(scope="module")
def records(tmp_path_factory):
    from _records_util import synthetic_records
    rec, _, report = synthetic_records(tmp_path_factory)
    return rec, report


def test_supervisor_two_processes_match_one_and_share_checkpoint_and_eval(records, tmp_path):
    rec, report = records
    eligible = report["splits"]["train"]["eligible_at_0_4"]
    spe = eligible // 8                               # steps per epoch of the tiny preset's batch of 8
    assert spe >= 2
    base = ["train", "--config", "configs/supervisor.py:tiny", f"--config.data.records_dir={rec}",
            "--config.num_epochs=2", "--config.model.dropout=0.3", "--config.log_every_steps=2"]
    two, one = tmp_path / "two", tmp_path / "one"
    port = _free_port()
    # Two processes stop after one epoch (checkpoint + validation there); one process runs both epochs.
    r = run_all([(f"p{i}", base + ["--workdir", str(two), f"--config.max_steps={spe}", _distributed(port, i)], 1)
                 for i in (0, 1)] + [("one", base + ["--workdir", str(one)], 2)], tmp_path)
    ok(r, "p0", "p1", "one")
    assert "process 0 of 2" in r["p0"][1] and "process 1 of 2" in r["p1"][1]
    assert "saved checkpoint" in r["p0"][1] and "saved checkpoint" not in r["p1"][1]  # process 0 reports

    # Each process read its own half of every global batch (record indices), disjoint, and the
    # two halves are exactly the one-process batch of the same step.
    t0, t1, t1p = trace(tmp_path, "p0", "train"), trace(tmp_path, "p1", "train"), trace(tmp_path, "one", "train")
    assert len(t0) == spe and all(len(b) == 4 for b in t0 + t1)
    assert_disjoint_shares(t0, t1, t1p[:spe], interleave=True)
    assert sorted(sum(t0 + t1, [])) == sorted(sum(t1p[:spe], []))
    # Validation too: each process evaluated its share; together the whole split, once.
    v0, v1 = trace(tmp_path, "p0", "val", False), trace(tmp_path, "p1", "val", False)
    n_val = report["splits"]["val"]["eligible_at_0_4"]
    assert sorted(sum(v0 + v1, [])) == sorted(set(sum(v0 + v1, []))) and len(sum(v0 + v1, [])) == n_val

    # Metrics (train loss/accuracy windows, the validation at the epoch's end) and the weights equal.
    m_two, m_one = metrics(two), metrics(one)
    assert [r["step"] for r in m_two] == [s for s in range(2, spe + 1, 2)] + ([spe] if spe % 2 else []) + [spe]
    assert_metrics_close(m_two, [r for r in m_one if r["step"] <= spe][:len(m_two)])
    assert any("val/accuracy" in r for r in m_two)
    assert sorted(p.name for p in (two / "checkpoints").iterdir() if p.name.isdigit()) == [str(spe)]
    s_two, s_one = checkpoint_state(two, spe), checkpoint_state(one, spe)
    assert_trees_close(s_two["params"], s_one["params"])
    assert_trees_close(s_two["opt_state"], s_one["opt_state"])
    assert int(s_two["step"]) == spe
    # (training moves the weights: the comparison is not of two untouched copies)
    assert np.abs(np.asarray(s_two["params"]["conv6"]["kernel"]) -
                  np.asarray(checkpoint_state(one, 2 * spe)["params"]["conv6"]["kernel"])).max() > 1e-5

    # The ONE checkpoint both wrote: a single process restores it and resumes to the end, where it
    # equals the uninterrupted one-process run; meanwhile `gsj eval` on 2 processes vs 1.
    port = _free_port()
    ev = ["eval", "--workdir", str(one), "--no-progress", "--batch-size", "8"]
    dist = lambda i: "--distributed=" + _distributed(port, i)[len("--config.distributed="):]  # noqa: E731
    r = run_all([("resume", base + ["--workdir", str(two)], 2),
                 ("e0", ev + ["--split", "val,test", dist(0)], 1), ("e1", ev + ["--split", "val,test", dist(1)], 1),
                 ("eone", ev + ["--split", "val", "--out", str(tmp_path / "val_one.npz")], 2)], tmp_path)
    ok(r, "resume", "e0", "e1", "eone")
    assert f"resuming from the checkpoint at step {spe}" in r["resume"][1]
    assert_metrics_close(metrics(two), m_one)
    s_res, s_end = checkpoint_state(two, 2 * spe), checkpoint_state(one, 2 * spe)
    assert_trees_close(s_res["params"], s_end["params"])
    assert_trees_close(s_res["opt_state"], s_end["opt_state"])

    # gsj eval: process 0 wrote one file per split, equal to the one-process file row for row;
    # process 1 wrote and printed nothing; each process predicted its (disjoint) share.
    from gsj.eval.predict import load_predictions
    assert "wrote" in r["e0"][1] and "wrote" not in r["e1"][1]
    one_val = load_predictions(tmp_path / "val_one.npz")
    two_val = load_predictions(one / "predictions" / "val.npz")
    assert sorted(one_val) == sorted(two_val)
    for k in one_val:
        if k == "p_overconfident":
            np.testing.assert_allclose(two_val[k], one_val[k], rtol=1e-6, atol=1e-7)
        else:
            np.testing.assert_array_equal(two_val[k], one_val[k], err_msg=k)
    assert len(one_val["p_overconfident"]) == report["splits"]["val"]["records"]
    assert (one / "predictions" / "test.npz").is_file()
    e0, e1 = sum(trace(tmp_path, "e0", "val", False), []), sum(trace(tmp_path, "e1", "val", False), [])
    assert not set(e0) & set(e1) and sorted(e0 + e1) == list(range(report["splits"]["val"]["records"]))
    assert all(i % 2 == 0 for i in e0) and all(i % 2 == 1 for i in e1)


# ----------------------------------------------------------------------------- the detector

@pytest.fixture(scope="module")
def rect_records(tmp_path_factory):
    from test_rects_world import write_world

    from gsj.cli import main
    root = tmp_path_factory.mktemp("mp_det")
    write_world(root / "world", num_scenes=2)
    assert main(["rect-prep", "--config", "configs/rects.py:tiny", f"--config.data_root={root / 'world'}",
                 "--out", str(root / "rects")]) == 0
    return root / "rects"


def test_detector_two_processes_match_one_and_share_checkpoint(rect_records, tmp_path):
    base = ["detector-train", "--config", "configs/detector.py:tiny", f"--config.data.records_dir={rect_records}",
            "--config.progress=false", "--config.log_every_steps=2", "--config.checkpoint_every_steps=2"]
    two, one = tmp_path / "two", tmp_path / "one"
    port = _free_port()
    r = run_all([(f"p{i}", base + ["--workdir", str(two), "--config.num_steps=4", _distributed(port, i)], 1)
                 for i in (0, 1)] + [("one", base + ["--workdir", str(one), "--config.num_steps=4"], 2)], tmp_path)
    ok(r, "p0", "p1", "one")
    # Per step, each process fed its block of the global batch (rows of the split), disjoint.
    t0, t1, t1p = trace(tmp_path, "p0", "detector"), trace(tmp_path, "p1", "detector"), trace(tmp_path, "one", "detector")
    assert len(t0) == len(t1p) == 4 and all(len(b) == 2 for b in t0 + t1)
    assert_disjoint_shares(t0, t1, t1p, interleave=False)
    m_two, m_one = metrics(two), metrics(one)
    assert [x["step"] for x in m_two] == [2, 4, 4]   # losses at 2 and 4, the closing test figures
    assert_metrics_close(m_two, m_one)
    assert "test top-1" in r["p0"][1] and "test top-1" not in r["p1"][1]  # process 0 evaluates and writes
    s_two, s_one = checkpoint_state(two, 4), checkpoint_state(one, 4)
    assert_trees_close(s_two["params"], s_one["params"])
    assert_trees_close(s_two["opt"], s_one["opt"])
    # A single process restores the two processes' checkpoint and resumes to step 6; it equals the
    # one-process run resumed the same way (a resumption restarts the flips' random stream).
    r = run_all([("resume", base + ["--workdir", str(two), "--config.num_steps=6"], 2),
                 ("one6", base + ["--workdir", str(one), "--config.num_steps=6"], 2)], tmp_path)
    ok(r, "resume", "one6")
    assert "resuming from the checkpoint at step 4" in r["resume"][1]
    assert_trees_close(checkpoint_state(two, 6)["params"], checkpoint_state(one, 6)["params"])
    assert [x["step"] for x in metrics(two)] == [2, 4, 4, 6, 6]
    assert_metrics_close(metrics(two), metrics(one))


# ----------------------------------------------------------------------------- bad input

def test_coordinator_that_never_answers_is_one_line_and_exit_2(tmp_path):
    port = _free_port()  # nobody listens there
    args = ["train", "--config", "configs/supervisor.py:tiny", "--config.data.source=synthetic",
            "--workdir", str(tmp_path / "w"), _distributed(port, 1, initialization_timeout=3)]
    t = time.monotonic()
    r = run_all([("lonely", args, 1)], tmp_path, timeout=120)
    rc, out = r["lonely"]
    lines = [x for x in out.splitlines() if "error" in x.lower()]
    assert rc == 2 and len(lines) == 1, out[-3000:]
    assert lines[0].startswith("gsj train: error: the JAX coordinator at 127.0.0.1:") and "within 3 s" in lines[0]
    assert "initialization_timeout" in lines[0] and "Traceback" not in out and "Check failure" not in out
    assert time.monotonic() - t < 90
    assert not (tmp_path / "w" / "checkpoints").exists()


def test_process_count_that_does_not_divide_the_batch_is_one_line(tmp_path, capsys):
    from gsj.cli import main
    for cmd, cfg in (("train", "configs/supervisor.py:tiny"), ("detector-train", "configs/detector.py:tiny")):
        rc = main([cmd, "--config", cfg, "--config.batch_size=7", "--workdir", str(tmp_path / cmd),
                   _distributed(1, 0, n=2)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert "batch_size=7 does not split over 2 processes" in err[0] and "multiple of 2" in err[0]
        assert not (tmp_path / cmd).exists()
    # malformed settings: one line each, before anything starts
    for bad, msg in (('{"coordinator_address": "127.0.0.1", "num_processes": 2, "process_id": 0}', "HOST:PORT"),
                     ('{"num_processes": 2, "process_id": 2}', "process_id=2 must be < num_processes=2"),
                     ('{"num_procs": 2}', "unknown keys"), ("maybe", "expected true/false")):
        rc = main(["train", "--config", "configs/supervisor.py:tiny", "--workdir", str(tmp_path / "x"),
                   f"--config.distributed={bad}"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and msg in err[0], err


def test_distributed_settings_parse():
    from gsj.train import parallel as par
    assert par.distributed_settings(None) is None and par.distributed_settings(False) is None
    assert par.distributed_settings("false") is None and par.distributed_settings("true") == {}
    assert par.distributed_settings(True) == {}
    text = '{"coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 3}'
    want = {"coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 3}
    assert par.distributed_settings(text) == want
    assert par.distributed_settings(str(want)) == want          # a Python literal as well as JSON
    assert par.distributed_settings({**want, "local_device_ids": None}) == want
    np.testing.assert_array_equal(par.process_rows(4, 1, 2), [1, 3, 5, 7])
    np.testing.assert_array_equal(par.process_block(np.arange(10, 18), 1, 2), [14, 15, 16, 17])
