"""Beam 2.78's time-based data-plane flush loses elements; gsj's prep runs with it off.

``TimeBasedBufferingClosableOutputStream`` is flushed by a timer thread as
``callback(self.get()); self._clear()`` while the sending thread keeps writing without a lock:
whatever is written while the callback runs is cleared unsent. The callback blocks when the
receiver drains slowly (a busy machine); here a sleep in the channel's enqueue stands in for
that, so the window is wide on every tick and the loss does not depend on the load.
(experiments/beam-flush-race/README.md has the write-up and the stand-alone reproduction.)
"""

import contextlib
import json
import threading
import time

import pytest
from _records_util import assert_records_equal, decoded_records, prep_config

from gsj.errors import GsjError

SLOW_ENQUEUE_S = 0.01  # the receiver's slowness: each enqueue of a data message takes 10 ms


def _channel_bytes(time_limit_ms: int, n_chunks: int = 150, chunk_bytes: int = 1000, gap_s: float = 0.001):
    """(bytes written, bytes enqueued) through one output stream of a runner-side data channel."""
    from apache_beam.runners.worker import data_plane

    ch = data_plane._GrpcDataChannel(data_buffer_time_limit_ms=time_limit_ms)
    got, enqueue = [], ch._enqueue_to_send

    def slow_enqueue(elem):
        time.sleep(SLOW_ENQUEUE_S)
        got.append(len(elem.data))
        enqueue(elem)

    ch._enqueue_to_send = slow_enqueue
    out = ch.output_stream("bundle", "read")
    for _ in range(n_chunks):
        out.write(b"x" * chunk_bytes)
        time.sleep(gap_s)
    out.close()
    ch.close()
    return n_chunks * chunk_bytes, sum(got)


def test_data_channel_time_flush_loses_bytes_size_flush_does_not():
    sent, got = _channel_bytes(time_limit_ms=0)  # gsj's setting: size-based flushing only
    assert got == sent
    sent, got = _channel_bytes(time_limit_ms=5)  # Beam's time-based flush (its default is 1000 ms)
    # If this fails, Beam no longer loses data here: gsj's no_time_flush may then go (say so in the README).
    assert got < sent


@contextlib.contextmanager
def _lossy_beam(monkeypatch, time_limit_ms: int = 5):
    """Beam's time-based flush at ``time_limit_ms`` (its runner-side default is 1000 ms) with a slow
    receiver; counts the time-flushed streams created inside."""
    from apache_beam.runners.portability.fn_api_runner import worker_handlers
    from apache_beam.runners.worker import data_plane

    made = []
    init = data_plane.TimeBasedBufferingClosableOutputStream.__init__
    enqueue = data_plane._GrpcDataChannel._enqueue_to_send

    def counting_init(self, *a, **k):
        made.append(threading.current_thread().name)
        init(self, *a, **k)

    def slow_enqueue(self, elem):
        time.sleep(SLOW_ENQUEUE_S)
        enqueue(self, elem)

    monkeypatch.setattr(worker_handlers, "DATA_BUFFER_TIME_LIMIT_MS", time_limit_ms)
    monkeypatch.setattr(data_plane.TimeBasedBufferingClosableOutputStream, "__init__", counting_init)
    monkeypatch.setattr(data_plane._GrpcDataChannel, "_enqueue_to_send", slow_enqueue)
    yield made


def _cfg():
    # In-process Beam workers (multi_threading) so the patches reach both the runner's and the
    # workers' streams; records large enough (P=512, S=128) that a stage input spans many ticks.
    return prep_config("synthetic", **{"beam.direct_running_mode": "multi_threading", "beam.direct_num_workers": 2,
                                       "synthetic.num_scenes": 3, "synthetic.num_views": 2,
                                       "synthetic.num_grasps": 40, "num_points": 512, "crop_size": 128})


@pytest.mark.xdist_group("beam_race")
def test_prep_loses_records_with_beams_time_flush_and_not_with_gsjs_runner(monkeypatch, tmp_path):
    from apache_beam.runners.portability.fn_api_runner import worker_handlers

    from gsj import beamlib
    from gsj.records.prep import run_prep

    ref = tmp_path / "ref"
    rep_ref = run_prep(_cfg(), ref, progress=False)  # the unpatched reference
    assert worker_handlers.DATA_BUFFER_TIME_LIMIT_MS == 1000  # restored after the run

    # 1. gsj's fix taken out (the runner as it was): records are lost, the check catches it, the
    #    bad shards are removed and prep.json says so.
    out = tmp_path / "lossy"
    with _lossy_beam(monkeypatch) as made:
        monkeypatch.setattr(beamlib, "no_time_flush", contextlib.nullcontext)
        with pytest.raises(GsjError, match=r"split \w+ holds \d+ records, the caches give \d+.*rerun the same command"):
            run_prep(_cfg(), out, progress=False)
        assert made  # time-flushed streams were in use
    meta = json.loads((out / "prep.json").read_text())
    assert meta["status"] == "records_lost"
    lost = meta["records_lost"]
    assert lost and all(v["written"] < v["cached"] for v in lost.values())
    assert not (out / meta["tfds_dir"]).exists()
    monkeypatch.undo()

    # 2. The same lossy Beam, gsj's runner: no time-flushed stream is made, nothing is lost, and the
    #    rerun rebuilds the shards from the caches left by 1 (no view recomputed), byte-identical to ref.
    with _lossy_beam(monkeypatch) as made:
        rep = run_prep(_cfg(), out, progress=False)
        assert made == []
        assert worker_handlers.DATA_BUFFER_TIME_LIMIT_MS == 5  # restored to what it was
    assert rep["views_from_cache"] == rep["num_views"]
    for split in rep_ref["splits"]:
        assert rep["splits"][split]["records"] == rep_ref["splits"][split]["records"]
        assert_records_equal(decoded_records(out, split), decoded_records(ref, split))
    m_out, m_ref = (json.loads((d / "prep.json").read_text()) for d in (out, ref))
    assert m_out["status"] == "done" and m_out["shards"] == m_ref["shards"]
    for name in m_ref["shards"]:
        assert (out / m_out["tfds_dir"] / name).read_bytes() == (ref / m_ref["tfds_dir"] / name).read_bytes()


@pytest.mark.xdist_group("beam_race")
def test_multi_processing_prep_makes_no_time_flushed_stream(monkeypatch, tmp_path):
    """Beam's default mode for gsj prep: the runner side (this process) at Beam's own 1000 ms makes
    none; the worker processes take data_buffer_time_limit_ms from --experiments (default 0, and a
    non-zero one is refused: test_time_flush_experiment_is_refused)."""
    from apache_beam.runners.worker import data_plane

    from gsj.records.prep import run_prep

    made = []
    init = data_plane.TimeBasedBufferingClosableOutputStream.__init__
    monkeypatch.setattr(data_plane.TimeBasedBufferingClosableOutputStream, "__init__",
                        lambda self, *a, **k: (made.append(1), init(self, *a, **k))[1])
    cfg = prep_config("synthetic", **{"beam.direct_running_mode": "multi_processing", "beam.direct_num_workers": 2,
                                      "synthetic.num_scenes": 2, "synthetic.num_views": 1})
    rep = run_prep(cfg, tmp_path / "mp", progress=False)
    assert rep["splits"]["train"]["records"] > 0 and made == []


def test_time_flush_experiment_is_refused(tmp_path, capsys):
    from gsj.cli import main

    rc = main(["prep", "--config", "configs/prep.py:synthetic", "--out", str(tmp_path / "o"), "--no-progress",
               "--beam-option=--experiments=data_buffer_time_limit_ms=1000"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "data_buffer_time_limit_ms=1000" in err[0]
    assert not (tmp_path / "o").exists()


def _fake_prep(statuses, calls):
    """A stand-in for gsj.cli.main: the i-th call leaves prep.json with statuses[i] (exit 0 iff 'done')."""
    def cli_main(argv):
        out = argv[argv.index("--out") + 1]
        status = statuses[len(calls)]
        calls.append(list(argv))
        from pathlib import Path
        Path(out).mkdir(parents=True, exist_ok=True)
        meta = dict(status=status)
        if status == "records_lost":
            meta["records_lost"] = {"train": dict(written=6928, cached=9214)}
        (Path(out) / "prep.json").write_text(json.dumps(meta))
        return 0 if status == "done" else 2
    return cli_main


@pytest.mark.parametrize("statuses, runs, ok", [
    (["records_lost", "done"], 2, True),            # lost once: one retry, says so, finishes
    (["records_lost", "records_lost"], 2, False),   # lost twice: fails after the one retry
    (["running", "done"], 1, False),                # another failure: no retry
])
def test_demo_retries_a_prep_stage_with_lost_records_once(monkeypatch, tmp_path, statuses, runs, ok):
    import gsj.cli
    from gsj.demo import Stage, records_lost, run_stage

    calls, logs = [], []
    monkeypatch.setattr(gsj.cli, "main", _fake_prep(statuses, calls))
    rec = tmp_path / "records" / "kinect"
    stage = Stage("prep-kinect", ["prep", "--out", str(rec)], rec, keep_partial=True, retry_if=records_lost)
    if ok:
        run_stage(tmp_path, stage, 1, 1, log=logs.append)
        assert (tmp_path / ".done" / "prep-kinect.json").is_file()
    else:
        with pytest.raises(GsjError, match="demo stage 'prep-kinect' failed"):
            run_stage(tmp_path, stage, 1, 1, log=logs.append)
        assert not (tmp_path / ".done" / "prep-kinect.json").exists()
    assert len(calls) == runs and all(c == calls[0] for c in calls)
    retried = [m for m in logs if "retrying the stage once" in m]
    assert retried == ([] if runs == 1 else
                       ["[1/1] prep-kinect: the shards lost records (train: 6928 of 9214 records); "
                        "retrying the stage once (finished work is kept)"])


def test_demo_plan_retries_exactly_the_prep_stages(tmp_path):
    from gsj import configlib
    from gsj.demo import plan, records_lost

    stages = plan(configlib.load_config("configs/demo.py"), tmp_path)
    assert {s.name for s in stages if s.retry_if is records_lost} == {s.name for s in stages if s.name.startswith("prep-")}
    assert any(s.name.startswith("prep-") for s in stages)


@pytest.mark.xdist_group("beam_race")
def test_world_labels_pipelines_run_on_gsjs_runner_without_time_flush(monkeypatch, tmp_path):
    """world-labels' units go through the same FnApiDirectRunner: every unit runs (none lost) with
    Beam's time flush at 5 ms and a slow receiver, and no time-flushed stream is made."""
    from gsj.labelling import world_labels as labels

    marks = tmp_path / "done"
    marks.mkdir()
    with _lossy_beam(monkeypatch) as made:  # the unit function is pickled to the workers: it leaves files
        labels._run_beam(lambda u: (marks / str(u)).write_text("") or u, "object", tmp_path, list(range(200)),
                         ["--direct_running_mode=multi_threading", "--direct_num_workers=2"])
        assert made == []
    assert sorted(int(p.name) for p in marks.iterdir()) == list(range(200))
