"""`gsj prep` on a Dask cluster (Beam's DaskRunner): a `dask scheduler` and 2 `dask worker`
processes on localhost; the records equal the DirectRunner's byte for byte; a worker that dies
mid-prep fails the run with one line, and the same command then finishes from the view cache.

Every process the tests start is in its own session and killed (SIGKILL to its group) in a
``finally``; every wait has a timeout. Needs the ``dask`` extra (dask + distributed).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from _records_util import PREP_CONFIG, REPO

pytest.importorskip("distributed")

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("dask_prep")]
DASK = str(Path(sys.executable).with_name("dask"))
PREP_TIMEOUT_S = 300


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    from world_fixtures import tiny_world
    return tiny_world(tmp_path_factory)


def _prep_args(world_root, out):
    return ["prep", "--config", f"{PREP_CONFIG}:tiny", f"--config.data_root={world_root}", "--config.camera=kinect",
            "--out", str(out), "--no-progress"]


@pytest.fixture(scope="module")
def direct_out(world_root, tmp_path_factory):
    """The reference: the same prep on Beam's DirectRunner (in this process)."""
    from gsj.cli import main

    out = tmp_path_factory.mktemp("direct") / "kinect"
    assert main(_prep_args(world_root, out) + ["--beam-option=--runner=DirectRunner"]) == 0
    return out


def _kill_group(proc) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=30)


@contextlib.contextmanager
def dask_cluster(tmp: Path, n_workers: int = 2, worker_env: dict | None = None, scheduler_env: dict | None = None,
                 nanny: bool = True):
    """`dask scheduler` + `dask worker --nworkers N --nthreads 1` on 127.0.0.1; yields the scheduler address."""
    tmp.mkdir(parents=True, exist_ok=True)
    sched_file = tmp / "scheduler.json"
    base_env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")])}
    procs = []
    try:
        procs.append(subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)],
            env={**base_env, **(scheduler_env or {})}, cwd=str(tmp), start_new_session=True,
            stdout=subprocess.DEVNULL, stderr=open(tmp / "scheduler.log", "wb")))
        deadline = time.monotonic() + 60
        while not sched_file.is_file() or not sched_file.read_text().strip():
            assert procs[0].poll() is None, (tmp / "scheduler.log").read_text()[-2000:]
            assert time.monotonic() < deadline, "dask scheduler did not start within 60 s"
            time.sleep(0.2)
        time.sleep(0.2)  # the file is written in one go; let it be complete
        address = json.loads(sched_file.read_text())["address"]
        if n_workers:
            procs.append(subprocess.Popen(
                [DASK, "worker", "--scheduler-file", str(sched_file), "--nworkers", str(n_workers), "--nthreads", "1",
                 "--no-dashboard", "--memory-limit", "0", "--local-directory", str(tmp / "workers"),
                 "--nanny" if nanny else "--no-nanny"],
                env={**base_env, **(worker_env or {})}, cwd=str(tmp), start_new_session=True,
                stdout=subprocess.DEVNULL, stderr=open(tmp / "workers.log", "wb")))
            from distributed import Client
            with Client(address, timeout=60) as client:  # all workers registered and past their imports
                client.wait_for_workers(n_workers, timeout=120)
                client.run(importlib.import_module, "apache_beam.runners.dask.transform_evaluator")
        yield address
    finally:
        for p in reversed(procs):
            _kill_group(p)


@pytest.fixture(scope="module")
def healthy_cluster(tmp_path_factory):
    """One 2-worker cluster for the tests below (its workers import gsj once)."""
    with dask_cluster(tmp_path_factory.mktemp("cluster")) as address:
        yield address


def _gsj(args, tmp: Path, timeout=PREP_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gsj.cli", *args], cwd=str(tmp), capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=timeout)


def _dask_args(address):
    return ["--beam-option=--runner=DaskRunner", f"--beam-option=--dask_client_address={address}"]


def _assert_same_dataset(out: Path, ref: Path) -> None:
    meta, meta_ref = (json.loads((d / "prep.json").read_text()) for d in (out, ref))
    assert meta["status"] == meta_ref["status"] == "done"
    assert meta["shards"] == meta_ref["shards"] and len(meta["shards"]) >= 2  # train and test shards
    names = sorted(meta_ref["shards"]) + ["dataset_info.json", "features.json"]
    for name in names:
        a, b = out / meta["tfds_dir"] / name, ref / meta_ref["tfds_dir"] / name
        assert a.read_bytes() == b.read_bytes(), name
    for split in meta_ref["splits"]:
        with np.load(out / f"raw_{split}.npz") as za, np.load(ref / f"raw_{split}.npz") as zb:
            assert za.files == zb.files
            for k in zb.files:
                np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{split} {k}")
    rep, rep_ref = (json.loads((d / "prep_report.json").read_text()) for d in (out, ref))
    assert rep["splits"] == rep_ref["splits"]


def _mark(directory: str, x: int) -> int:
    """A Beam Map body run on a Dask worker: writes the worker's address into directory/x."""
    from distributed import get_worker
    time.sleep(0.3)  # long enough that one worker cannot take every element
    Path(directory, str(x)).write_text(get_worker().address)
    return x


def test_gsj_dask_runner_runs_every_sink_and_spreads_elements_over_workers(healthy_cluster, tmp_path):
    """A pipeline with two sinks (as TFDS makes one per split). Beam's own DaskRunner computes only
    the last bag it translated (the last sink): the first branch never runs. GsjDaskRunner runs
    both, one Dask partition per element, over both workers."""
    import apache_beam as beam
    from apache_beam.options.pipeline_options import PipelineOptions
    from apache_beam.runners.dask.dask_runner import DaskRunner

    from gsj.records.dask_runner import GsjDaskRunner

    def run(runner, tag):
        dirs = [tmp_path / tag / b for b in ("a", "b")]
        with beam.Pipeline(runner=runner, options=PipelineOptions([f"--dask_client_address={healthy_cluster}"])) as p:
            for d in dirs:
                d.mkdir(parents=True)
                _ = p | f"create_{d.name}" >> beam.Create(range(6)) | f"mark_{d.name}" >> beam.Map(
                    functools.partial(_mark, str(d)))
        p.result.client.close()
        return [{f.name: f.read_text() for f in d.iterdir()} for d in dirs]

    a, b = run(DaskRunner(), "beam")
    assert len(a) == 0 and sorted(b) == [str(i) for i in range(6)]  # Beam 2.78: the first sink is dropped
    a, b = run(GsjDaskRunner(), "gsj")
    assert sorted(a) == sorted(b) == [str(i) for i in range(6)]
    assert len(set(a.values())) == len(set(b.values())) == 2  # both workers ran elements of each branch


def _record_run(directory: str, x: int) -> int:
    """A Beam Map body: leaves one file per execution (element and a fresh id) in directory."""
    Path(directory, f"{x}_{uuid.uuid4().hex}").write_text("")
    return x


def _plus_first(x: int, m) -> int:
    return x + (m[0] if isinstance(m, list) else m)


def test_gsj_dask_runner_computes_each_element_once_with_side_inputs(healthy_cluster, tmp_path):
    """TFDS's writer reads the split's count, largest key and size as side inputs of the same
    examples. Beam's DaskRunner computes a side input inside its consumer's tasks; on a graph
    renamed by dask.optimize that recomputed the upstream elements (here 18 runs for 6). With
    the graph's own keys held, every element runs once."""
    import apache_beam as beam
    from apache_beam.options.pipeline_options import PipelineOptions

    from gsj.records.dask_runner import GsjDaskRunner

    runs = tmp_path / "runs"
    runs.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    with beam.Pipeline(runner=GsjDaskRunner(), options=PipelineOptions([f"--dask_client_address={healthy_cluster}"])) as p:
        xs = p | beam.Create(range(6)) | beam.Map(functools.partial(_record_run, str(runs)))
        n = xs | beam.combiners.Count.Globally()
        top = xs | beam.combiners.Top.Largest(1)
        _ = (xs | "plus_n" >> beam.Map(_plus_first, m=beam.pvalue.AsSingleton(n))
             | "plus_top" >> beam.Map(_plus_first, m=beam.pvalue.AsSingleton(top))
             | "write" >> beam.Map(lambda y, d=str(out): Path(d, str(y)).write_text("")))
    # Each element ran, and not once per consumer: the renamed graph ran 18 times for 6. A consumer
    # task that reads a side input before its key is in the cluster's memory computes it again
    # (seen once on a loaded 2-core machine: 8 runs for 6), so the bound is below 2 per element.
    ran = sorted(int(f.name.split("_")[0]) for f in runs.iterdir())
    assert sorted(set(ran)) == list(range(6)) and len(ran) < 12, ran
    assert sorted(int(f.name) for f in out.iterdir()) == [i + 6 + 5 for i in range(6)]  # x + count + max


def test_prep_on_dask_cluster_equals_direct_runner(world_root, direct_out, healthy_cluster, tmp_path):
    out = tmp_path / "dask"
    r = _gsj(_prep_args(world_root, out) + _dask_args(healthy_cluster), tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "prep kinect: 4 views (0 from cache)" in r.stdout
    _assert_same_dataset(out, direct_out)
    rep = json.loads((out / "prep_report.json").read_text())
    assert set(rep["splits"]) == {"train", "test"} and all(s["records"] > 0 for s in rep["splits"].values())


def test_dask_worker_killed_mid_prep_fails_in_one_line_and_rerun_resumes_from_cache(world_root, direct_out,
                                                                                    healthy_cluster, tmp_path):
    out = tmp_path / "dask"
    # The worker process SIGKILLs itself right after caching its first view (its nanny restarts it,
    # and the new one may cache one more view before the run ends); the scheduler gives up on a
    # task at its first worker death (Dask's default retries it on 3 more workers).
    with dask_cluster(tmp_path / "dying", n_workers=1, worker_env={"GSJ_TEST_KILL_AFTER_VIEWS": "1"},
                      scheduler_env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}) as address:
        r = _gsj(_prep_args(world_root, out) + _dask_args(address), tmp_path)
    assert r.returncode == 2, r.stderr[-3000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("gsj prep: error: a Dask worker died while running prep"), r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    cached = sorted((out / "cache" / "kinect").glob("*.npz"))  # the cluster is gone: no more writes
    said = re.search(r"; (\d) of 4 views are cached in (\S+): rerun the same command", last)
    assert said and said.group(2) == str(out / "cache" / "kinect"), last
    assert 1 <= int(said.group(1)) <= len(cached) < 4
    assert json.loads((out / "prep.json").read_text())["status"] == "running"
    assert not (out / "prep_report.json").exists() and not list(out.glob("raw_*.npz"))
    assert not (out / "tfds" / "gsj_overconfidence" / "kinect_antipodal" / "1.0.0").exists()

    # The same command on a healthy cluster: the cached views are read, not recomputed.
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in cached}
    r = _gsj(_prep_args(world_root, out) + _dask_args(healthy_cluster), tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"prep kinect: 4 views ({len(cached)} from cache)" in r.stdout
    assert {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in cached} == before
    _assert_same_dataset(out, direct_out)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_scheduler_that_never_answers_or_has_no_workers_fails_in_one_line(world_root, tmp_path, capsys):
    from gsj.cli import main

    out = tmp_path / "o"
    t0 = time.monotonic()
    rc = main(_prep_args(world_root, out) + [f"--beam-option=--dask_client_address=tcp://127.0.0.1:{_free_port()}",
                                             "--beam-option=--runner=DaskRunner", "--beam-option=--dask_connection_timeout=3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and time.monotonic() - t0 < 60
    assert err[0].startswith("gsj prep: error: --dask_client_address=tcp://127.0.0.1:") and \
        "no Dask scheduler answered within 3 s" in err[0], err
    assert not (out / "tfds" / "gsj_overconfidence" / "kinect_antipodal" / "1.0.0").exists()

    with dask_cluster(tmp_path / "empty", n_workers=0) as address:
        rc = main(_prep_args(world_root, out) + _dask_args(address) + ["--beam-option=--dask_connection_timeout=3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0] == (f"gsj prep: error: --dask_client_address={address}: the Dask scheduler has no workers "
                      "(waited 3 s); start some (`dask worker ADDRESS`)")
