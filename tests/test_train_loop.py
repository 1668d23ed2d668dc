"""The trainer: jit vs pmap, one compile, kill + resume, class weights, errors, inference."""

import json
import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import chex
import jax
import numpy as np
import pytest
from _jax_util import persistent_compilation_cache

from gsj import configlib
from gsj.errors import GsjError
from gsj.models import supervisor as sup
from gsj.train import checkpoints as ck
from gsj.train import data as tdata
from gsj.train import losses, loop
from gsj.train import metrics as tmetrics

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("train_loop")  # shares one compilation cache


@pytest.fixture(scope="module", autouse=True)
def compilation_cache(tmp_path_factory):
    """A persistent XLA cache for this module (and its subprocess): identical steps compile once."""
    yield from persistent_compilation_cache(tmp_path_factory, "jax_cache")


def tiny_cfg(**overrides):
    cfg = configlib.load_config(str(ROOT / "configs/supervisor.py:tiny"))
    base = {"data.source": "synthetic"}
    base.update({k: str(v) for k, v in overrides.items()})
    return configlib.apply_overrides(cfg, base)


def _batches(cfg, n, split="train"):
    it = tdata.make_loader(cfg, split, batch_size=cfg.batch_size, shuffle=True, seed=0, num_epochs=1,
                           drop_remainder=True)
    return [tdata.device_batch(next(it), cfg.data.num_points, cfg.data.crop_size) for _ in range(n)]


def _fresh(cfg):
    model = sup.from_config(cfg.model)
    tx, sched = loop.make_optimizer(cfg.optim, 8)
    return model, tx, loop.init_state(model, tx, sched, 0, cfg.data.num_points, cfg.data.crop_size, (0.6, 0.4))


# ----------------------------------------------------------------------------- parallel steps

@pytest.mark.slow
def test_pmap_and_jit_steps_agree_on_4_devices():
    """With dropout and a padded last batch: the same masks per example, padded rows ignored.
    Slow (two compiles of the supervisor's step, ~25 s on 2 cores): make test-slow / test-all;
    make test keeps the trainer skeleton's own jit = pmap test (tests/test_trainer.py)."""
    assert jax.device_count() == 4
    cfg = tiny_cfg(**{"model.dropout": 0.5})
    model, tx, state0 = _fresh(cfg)
    batches = _batches(cfg, 3)
    # A ragged last batch of 5 rows padded to 8: under pmap device 2 holds 1 valid row, device 3 none.
    batches[2] = loop._prepare(cfg, {k: v[:5] for k, v in batches[2].items()}, cfg.batch_size)
    assert batches[2]["valid"].tolist() == [True] * 5 + [False] * 3
    # The same batch with other contents in the padded rows (real rows, still valid=False).
    junk = {k: np.concatenate([v[:5], v[:3]]) for k, v in batches[2].items() if k != "valid"}
    junk["valid"] = batches[2]["valid"]

    def run(mode, batches):
        p = loop.Parallel(mode)
        fn = p.train_step(loop.make_train_step(model, tx, log_every=2, axis_name="data" if mode == "pmap" else None))
        state = p.put_state(state0)
        losses_ = []
        for b in batches:
            state, m = fn(state, p.put_batch(b))
            losses_.append(float(p.scalars(m)["loss"]))
        return jax.device_get(p.host_state(state)), losses_

    runs = {mode: run(mode, batches) for mode in ("jit", "pmap")}
    (sj, lj), (sp, lp) = runs["jit"], runs["pmap"]
    np.testing.assert_allclose(lj, lp, rtol=1e-5, atol=1e-6)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(sj), jax.tree_util.tree_leaves(sp)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5,
                                   err_msg=jax.tree_util.keystr(path))
    assert int(sj["step"]) == int(sp["step"]) == 3
    np.testing.assert_array_equal(sj["acc"]["confusion"], sp["acc"]["confusion"])
    assert sj["acc"]["confusion"].sum() == 5  # the last window (step 3 alone) counts only the valid rows
    # the step moved the weights (the comparison is not of two untouched inits)
    assert np.abs(np.asarray(sj["params"]["conv6"]["kernel"]) - np.asarray(state0["params"]["conv6"]["kernel"])).max() > 1e-4
    # Padded rows change nothing, whatever they hold.
    sq, lq = run("pmap", batches[:2] + [junk])
    assert lq == lp
    for a, b in zip(jax.tree_util.tree_leaves(sq), jax.tree_util.tree_leaves(sp)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Dropout acts: the training-mode loss of the first batch is not the deterministic one.
    b0 = jax.tree_util.tree_map(jax.numpy.asarray, batches[0])
    plain = model.apply({"params": state0["params"]}, b0, train=False)
    dropped = model.apply({"params": state0["params"]}, dict(b0, row=np.arange(8)), train=True,
                          rngs={"dropout": jax.random.PRNGKey(3)})
    assert np.abs(np.asarray(plain) - np.asarray(dropped)).max() > 1e-4


def test_step_compiles_once_including_padded_last_batch():
    cfg = tiny_cfg()
    model, tx, state = _fresh(cfg)
    p = loop.Parallel("jit")
    step = chex.assert_max_traces(loop.make_train_step(model, tx, log_every=2), n=1)
    fn = p.train_step(step)
    state = p.put_state(state)
    batches = _batches(cfg, 2)
    short = {k: v[:5] for k, v in batches[1].items()}  # a ragged last batch, padded to 8
    batches.append(loop._prepare(cfg, short, cfg.batch_size))
    assert batches[-1]["valid"].tolist() == [True] * 5 + [False] * 3
    for b in batches:
        state, _ = fn(state, p.put_batch(b))
    assert int(jax.device_get(state["step"])) == 3
    chex.clear_trace_counter()


# ----------------------------------------------------------------------------- losses

def test_class_weights_and_labels_from_a_known_split(monkeypatch, tmp_path):
    # labels [1, 1, 1, 0] (+ ineligible -1): f = (1/4, 3/4), w = (1/f) / sum(1/f) = (0.75, 0.25)
    np.testing.assert_allclose(losses.class_weights_from_labels([1, 1, -1, 1, 0]), [0.75, 0.25], rtol=1e-6)
    with pytest.raises(GsjError, match="class counts"):
        losses.class_weights_from_labels([1, 1])
    # A records split: est_score / ladder / collision / empty -> labels by the paper's rule.
    raw = {"est_score": np.array([0.9, 0.5, 0.3, 0.8, 0.6, 0.45], np.float32),
           "min_friction_ladder": np.array([0.2, 0.6, 0.2, -1, 0.4, 1.0], np.float32),
           "min_friction": np.array([0.15, 0.55, 0.1, np.inf, 0.4, 0.9], np.float32),
           "collision": np.zeros(6, bool), "empty": np.zeros(6, bool)}
    fake = types.SimpleNamespace(read_raw_arrays=lambda d, split: raw)
    monkeypatch.setattr(tdata, "_records_module", lambda: fake)
    cfg = tiny_cfg(**{"data.source": "records", "data.records_dir": str(tmp_path)})
    labels = tdata.split_labels(cfg, "train")
    # 0.9/0.2 confident; 0.5/0.6 over; 0.3 ineligible; 0.8/-1 over; 0.6/0.4 confident (float32 0.4 is
    # the ladder's 0.4, not more); 0.45/1.0 over
    np.testing.assert_array_equal(labels, [0, 1, 1, 0, 1])
    np.testing.assert_allclose(loop.class_weights_for(cfg, labels), [0.6, 0.4], rtol=1e-6)  # f = (0.4, 0.6)
    np.testing.assert_allclose(loop.class_weights_for(tiny_cfg(**{"loss.class_weights": "none"}), labels), [1, 1])
    # The loss is the weighted mean sum_i w_yi nll_i / sum_i w_yi (torch NLLLoss(weight=w)).
    lp = np.log(np.array([[0.9, 0.1], [0.3, 0.7], [0.5, 0.5], [0.2, 0.8]], np.float32))
    y = np.array([0, 1, 1, 0])
    valid = np.array([True, True, True, False])
    num, den = losses.weighted_nll_terms(lp, y, valid, np.array([0.6, 0.4], np.float32))
    want = (0.6 * -np.log(0.9) + 0.4 * -np.log(0.7) + 0.4 * -np.log(0.5)) / (0.6 + 0.4 + 0.4)
    np.testing.assert_allclose(float(num) / float(den), want, rtol=1e-6)


def test_table2_metrics_from_known_confusion():
    m = losses.table2_metrics(np.array([[5, 1], [2, 4]]))  # counts[true, pred]
    assert m["count"] == 12 and m["accuracy"] == pytest.approx(9 / 12)
    assert m["overconfident_precision"] == pytest.approx(4 / 5)
    assert m["overconfident_recall"] == pytest.approx(4 / 6)
    assert m["overconfident_accuracy"] == m["confident_accuracy"] == m["accuracy"]  # as in Table II
    assert m["overconfident_f1"] == pytest.approx(2 * 0.8 * (4 / 6) / (0.8 + 4 / 6))
    assert m["confident_precision"] == pytest.approx(5 / 7)
    assert m["confident_recall"] == pytest.approx(5 / 6)
    assert m["balanced_accuracy"] == pytest.approx((4 / 6 + 5 / 6) / 2)
    c = losses.confusion_counts(np.array([1, 0, 1, 1]), np.array([1, 1, 0, 1]), np.array([True, True, True, False]))
    np.testing.assert_array_equal(c, [[0, 1], [1, 1]])


# ----------------------------------------------------------------------------- kill and resume

@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("run_a")
    result = loop.train_and_evaluate(tiny_cfg(num_epochs=4), workdir, log=lambda s: None)
    return workdir, result


def _comparable(records):
    return [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in records]


def _run_child_until_stopped(cmd, env, marker, log_path):
    """Run ``tests/_train_child.py`` until it writes ``marker`` and blocks, then SIGKILL its group."""
    log = log_path.open("w")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 600     # a bound on a hung child, not a timing window
        while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert marker.exists(), log_path.read_text()[-3000:]
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        log.close()
    assert proc.returncode == -signal.SIGKILL


def test_killed_and_resumed_run_matches_uninterrupted(uninterrupted, tmp_path, compilation_cache):
    """The child (tests/_train_child.py) blocks for good fetching step 11's batch, 3 steps past the
    epoch-1 checkpoint (step 8), and writes a marker; the test waits for the marker, then SIGKILLs."""
    workdir_a, _ = uninterrupted
    workdir_b = tmp_path / "run_b"
    cfg = tiny_cfg(num_epochs=4)
    steps_per_epoch = len(tdata.split_labels(cfg, cfg.data.train_split)) // cfg.batch_size
    total = 4 * steps_per_epoch
    stop = steps_per_epoch + 3                # steps_per_epoch + 1 .. + 2 done after the checkpoint, then lost
    assert stop < 2 * steps_per_epoch and int(cfg.checkpoint_every_steps) == 0
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(compilation_cache), PYTHONPATH=str(ROOT),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    marker = tmp_path / "stopped"
    cmd = [sys.executable, str(ROOT / "tests" / "_train_child.py"), str(marker), str(stop), "train",
           "--config", "configs/supervisor.py:tiny", "--config.data.source=synthetic", "--config.num_epochs=4",
           "--workdir", str(workdir_b)]
    _run_child_until_stopped(cmd, env, marker, tmp_path / "child.log")
    assert f"saved checkpoint at step {steps_per_epoch}" in (tmp_path / "child.log").read_text()
    manager = ck.make_manager(workdir_b)
    assert manager.all_steps() == [steps_per_epoch]  # killed after the first checkpoint, before the second
    manager.close()
    logs = []
    loop.train_and_evaluate(cfg, workdir_b, log=logs.append)
    assert f"resuming from the checkpoint at step {steps_per_epoch}" in logs
    a, b = _comparable(tmetrics.read_metrics(workdir_a)), _comparable(tmetrics.read_metrics(workdir_b))
    assert [r["step"] for r in a] == [r["step"] for r in b] and a[-1]["step"] == total
    assert a == b  # every logged number identical (the loop below names the first differing one)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            np.testing.assert_allclose(rb[k], ra[k], rtol=1e-6, atol=1e-7, err_msg=f"step {ra['step']} {k}")
    assert {"train/loss", "val/accuracy", "val/overconfident_f1", "val/confident_recall"} <= set().union(*a)


@pytest.mark.slow
def test_sigkill_mid_epoch_on_the_records_loader_then_resume_matches_uninterrupted(tmp_path, tmp_path_factory,
                                                                                     compilation_cache):
    """Real records (gsj prep, synthetic source) through grain; killed between two mid-epoch checkpoints."""
    from _records_util import synthetic_records
    from gsj.train.inference import load_params
    rec, _, _ = synthetic_records(tmp_path_factory)
    base = tiny_cfg(**{"data.source": "records", "data.records_dir": str(rec)})
    steps_per_epoch = len(tdata.split_labels(base, base.data.train_split)) // base.batch_size
    assert steps_per_epoch >= 4
    every = steps_per_epoch // 2 + 1          # checkpoints at `every` (mid epoch 1), 2 * every, ...
    assert every % steps_per_epoch and (2 * every) % steps_per_epoch
    stop = every + 3                          # killed fetching this step's batch: 2 steps done after the checkpoint
    overrides = {"num_epochs": 2, "checkpoint_every_steps": every}
    cfg = tiny_cfg(**{"data.source": "records", "data.records_dir": str(rec), **overrides})
    workdir_a, workdir_b = tmp_path / "a", tmp_path / "b"
    loop.train_and_evaluate(cfg, workdir_a, log=lambda s: None)

    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(compilation_cache), PYTHONPATH=str(ROOT),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    marker = tmp_path / "stopped"
    cmd = [sys.executable, str(ROOT / "tests" / "_train_child.py"), str(marker), str(stop), "train",
           "--config", "configs/supervisor.py:tiny", f"--config.data.records_dir={rec}",
           *[f"--config.{k}={v}" for k, v in overrides.items()], "--workdir", str(workdir_b)]
    _run_child_until_stopped(cmd, env, marker, tmp_path / "child.log")
    manager = ck.make_manager(workdir_b)
    assert manager.all_steps() == [every]  # the only checkpoint: mid epoch 1; steps every+1, every+2 are lost
    manager.close()
    assert max(r["step"] for r in tmetrics.read_metrics(workdir_b)) > every  # logged past the checkpoint

    logs = []
    loop.train_and_evaluate(cfg, workdir_b, log=logs.append)
    assert f"resuming from the checkpoint at step {every}" in logs
    a, b = _comparable(tmetrics.read_metrics(workdir_a)), _comparable(tmetrics.read_metrics(workdir_b))
    assert [r["step"] for r in a] == [r["step"] for r in b]
    assert a == b  # every logged number (train loss windows, evaluations) identical
    (_, _, pa, sa), (_, _, pb, sb) = load_params(workdir_a), load_params(workdir_b)
    assert sa == sb == 2 * steps_per_epoch
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(pa), jax.tree_util.tree_leaves(pb)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=jax.tree_util.keystr(path))


def test_uninterrupted_run_learns_and_writes_its_workdir(uninterrupted):
    workdir, result = uninterrupted
    assert json.loads((workdir / "config.json").read_text())["data"]["source"] == "synthetic"
    assert list((workdir / "tb").glob("events.out.tfevents.*"))
    assert result["accuracy"] > result["majority_accuracy"]  # better than always saying the majority class
    assert result["count"] == 32


def test_inference_matches_the_model_and_pads(uninterrupted):
    from gsj.train.inference import load_for_inference, load_params
    workdir, _ = uninterrupted
    cfg, apply_fn = load_for_inference(workdir, batch_size=8)
    _, model, params, step = load_params(workdir)
    assert step == 32
    batch = _batches(cfg, 1, split="test")[0]
    inputs = {k: batch[k] for k in ("points", "mask", "choose", "depth", "grasp")}
    want = np.exp(np.asarray(jax.jit(model.apply)({"params": params}, inputs))[:, 1])
    np.testing.assert_allclose(apply_fn(batch), want, rtol=1e-5, atol=1e-6)
    part = {k: v[:3] for k, v in batch.items()}
    got = apply_fn(part)
    assert got.shape == (3,) and got.dtype == np.float32
    np.testing.assert_allclose(got, want[:3], rtol=1e-5, atol=1e-6)
    with pytest.raises(GsjError, match="not a training workdir"):
        load_for_inference(workdir / "nope")


# ----------------------------------------------------------------------------- errors

def test_nan_loss_is_an_error_and_keeps_the_good_checkpoint(monkeypatch, tmp_path):
    real = tdata.make_loader

    class Poisoned:
        def __init__(self, it):
            self.it, self.n = it, 0

        def __iter__(self):
            return self

        def __next__(self):
            b = dict(next(self.it))
            self.n += 1
            if self.n > 8:  # the second epoch
                b["points"] = np.full_like(np.asarray(b["points"]), np.nan)
            return b

        def get_state(self):
            return self.it.get_state()

        def set_state(self, s):
            self.it.set_state(s)

    def make_loader(cfg, split, **kw):
        it = real(cfg, split, **kw)
        return Poisoned(it) if split == "train" else it

    monkeypatch.setattr(tdata, "make_loader", make_loader)
    with pytest.raises(GsjError, match=r"NaN.*checkpoint at step 8 is kept"):
        loop.train_and_evaluate(tiny_cfg(), tmp_path, log=lambda s: None)
    manager = ck.make_manager(tmp_path)
    assert manager.all_steps() == [8]
    manager.close()
    from gsj.train.inference import load_params
    _, _, params, step = load_params(tmp_path)
    assert step == 8 and all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(params))
    # The same workdir with another config is refused, naming the key.
    with pytest.raises(GsjError, match=r"different config.*optim\.lr"):
        loop.train_and_evaluate(tiny_cfg(**{"optim.lr": 0.5}), tmp_path, log=lambda s: None)


def test_no_eligible_samples_is_an_error(monkeypatch, tmp_path):
    raw = {"est_score": np.array([0.1, 0.3], np.float32), "min_friction_ladder": np.array([0.2, 0.2], np.float32),
           "min_friction": np.array([0.2, 0.2], np.float32), "collision": np.zeros(2, bool), "empty": np.zeros(2, bool)}
    monkeypatch.setattr(tdata, "_records_module", lambda: types.SimpleNamespace(read_raw_arrays=lambda d, s: raw))
    cfg = tiny_cfg(**{"data.source": "records", "data.records_dir": str(tmp_path)})
    with pytest.raises(GsjError, match="no eligible samples"):
        loop.train_and_evaluate(cfg, tmp_path / "w", log=lambda s: None)


def test_cli_bad_config_key_and_missing_records(tmp_path, capsys):
    from gsj.cli import main
    rc = main(["train", "--config", "configs/supervisor.py:tiny", "--config.optim.lrr=3e-4", "--workdir", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "lrr" in err and "known keys" in err and "lr" in err.split("known keys")[1]
    rc = main(["train", "--config", "configs/supervisor.py:tiny", f"--config.data.records_dir={tmp_path / 'none'}",
               "--workdir", str(tmp_path / "w")])
    err = capsys.readouterr().err
    assert rc == 2 and "does not exist" in err and "data.records_dir" in err
    rc = main(["train", "--config", "configs/supervisor.py:tiny", "--config.parallel=tpu", "--workdir", str(tmp_path / "w2")])
    assert rc == 2 and "parallel" in capsys.readouterr().err


def test_fit_records_to_config_center_crop():
    # S=6 crop -> s=4: offset 1; pixel (row 2, col 4) -> (1, 3); (0, 0) falls outside.
    depth = np.arange(36, dtype=np.uint16).reshape(1, 6, 6)
    choose = np.array([[2 * 6 + 4, 0, -1, 5 * 6 + 5]], np.int32)
    d, c = tdata.center_crop(depth, choose, 4)
    np.testing.assert_array_equal(d[0], depth[0, 1:5, 1:5])
    np.testing.assert_array_equal(c, [[1 * 4 + 3, -1, -1, -1]])
    # the centre pixel stays the centre: (3, 3) of 6 -> (2, 2) of 4
    assert tdata.center_crop(depth, np.array([[3 * 6 + 3]], np.int32), 4)[1][0, 0] == 2 * 4 + 2


def test_fit_records_to_config_resize_by_integer_factor():
    # S=8 -> s=2 (f=4): output (i, j) is input (4i+2, 4j+2); (row 5, col 1) -> (1, 0) -> flat 2.
    depth = np.arange(64, dtype=np.uint16).reshape(1, 8, 8)
    choose = np.array([[5 * 8 + 1, -1, 7 * 8 + 7, 0]], np.int32)
    d, c = tdata.subsample_crop(depth, choose, 2)
    np.testing.assert_array_equal(d[0], [[depth[0, 2, 2], depth[0, 2, 6]], [depth[0, 6, 2], depth[0, 6, 6]]])
    np.testing.assert_array_equal(c, [[2, -1, 3, 0]])
    with pytest.raises(GsjError, match="integer factor"):
        tdata.subsample_crop(depth, choose, 3)


def test_train_on_prep_records_end_to_end(tmp_path, capsys):
    """gsj prep (synthetic stand-in views) -> gsj train tiny -> checkpoint -> inference on records batches."""
    from gsj.cli import main
    from gsj.records import class_counts, make_supervisor_loader
    from gsj.train.inference import load_for_inference
    rec, wd = tmp_path / "rec", tmp_path / "wd"
    assert main(["prep", "--config", "configs/prep.py:synthetic", "--out", str(rec)]) == 0
    counts = class_counts(rec, "train")
    n0, n1 = counts["confident"], counts["overconfident"]
    assert n0 > 0 and n1 > 0
    capsys.readouterr()
    args = ["train", "--config", "configs/supervisor.py:tiny", f"--config.data.records_dir={rec}", "--workdir", str(wd)]
    assert main(args) == 0
    out = capsys.readouterr().out
    # w_c = (1/f_c) / sum_k (1/f_k) = n_other / (n0 + n1) for two classes
    w = (n1 / (n0 + n1), n0 / (n0 + n1))
    assert f"class weights (confident, overconfident) = ({w[0]:.4f}, {w[1]:.4f})" in out
    steps = 3 * ((n0 + n1) // 8)
    assert f"saved checkpoint at step {steps}" in out
    from gsj.train import checkpoints as ck_
    manager = ck_.make_manager(wd)
    assert manager.latest_step() == steps
    manager.close()
    last = [r for r in tmetrics.read_metrics(wd) if "val/accuracy" in r][-1]
    assert last["step"] == steps and last["val/count"] == class_counts(rec, "val")["confident"] + \
        class_counts(rec, "val")["overconfident"]
    # records crops are 32x32 with 64 points; the tiny model takes 16x16 / 32 (centre crop, first slots)
    cfg, apply_fn = load_for_inference(wd)
    batch = next(make_supervisor_loader(rec, "test", batch_size=8, shuffle=False))
    assert batch["depth"].shape[1:] == (32, 32) and batch["points"].shape[1] == 64
    p = apply_fn(batch)
    assert p.shape == (8,) and np.all((p >= 0) & (p <= 1))
    # running the same command again resumes, finds the run finished, and re-evaluates
    assert main(args) == 0
    assert "the run had finished" in capsys.readouterr().out


def test_step_schedule_and_adam_match_optax():
    import jax.numpy as jnp
    import ml_collections
    import optax
    oc = ml_collections.ConfigDict(dict(lr=1e-4, decay_epochs=(30,), decay_factor=0.7, b1=0.9, b2=0.999, eps=1e-8,
                                        grad_clip_norm=0.0))
    tx, sched = loop.make_optimizer(oc, 10)  # 10 steps per epoch: epoch 30 starts at update 300
    assert sched(0) == sched(299) == pytest.approx(1e-4) and sched(300) == sched(319) == pytest.approx(7e-5)
    for step in (0, 299, 300, 5000):
        assert float(loop.learning_rate(sched.state(), jnp.int32(step))) == pytest.approx(sched(step), rel=1e-6)
    # The same updates as optax.adam(1e-4) (before the decay) on a few gradients.
    params = {"w": jnp.array([1.0, -2.0, 3.0])}
    ref_tx = optax.adam(1e-4, b1=0.9, b2=0.999, eps=1e-8)
    ours, ref = params, params
    s_ours, s_ref = tx.init(params), ref_tx.init(params)
    for i, g in enumerate(([0.1, -0.3, 2.0], [1.0, 0.0, -0.5], [0.02, 0.4, 0.4])):
        g = {"w": jnp.array(g)}
        u, s_ours = tx.update(g, s_ours, ours)
        ours = jax.tree_util.tree_map(lambda p, u_: p - loop.learning_rate(sched.state(), jnp.int32(i)) * u_, ours, u)
        r, s_ref = ref_tx.update(g, s_ref, ref)
        ref = optax.apply_updates(ref, r)
    np.testing.assert_allclose(ours["w"], ref["w"], rtol=1e-6)
