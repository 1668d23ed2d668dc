"""The trainer skeleton (gsj.train.trainer) on a family small enough to check by hand: least squares.

The family: params w (3,), batch x (B, 3), y (B,), loss = mean (x w - y)^2, plain SGD; the batch of
0-based step s is a function of s alone. Resume reproduces the uninterrupted run exactly, a NaN
loss stops the run naming its step and the checkpoint kept, jit over a 4-device Mesh equals pmap
over the 4 devices, and the metrics are the loss of the logged step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from gsj.errors import GsjError
from gsj.train import checkpoints as ck
from gsj.train import trainer
from gsj.train.metrics import read_metrics

W_TRUE = np.array([0.5, -1.0, 2.0], np.float32)
LR = 0.1


def batch_of(step: int, n: int = 8, nan_from: int | None = None) -> dict:
    x = np.random.default_rng([7, step]).normal(size=(n, 3)).astype(np.float32)
    y = (x @ W_TRUE).astype(np.float32)
    if nan_from is not None and step + 1 >= nan_from:   # batch s trains update s + 1
        y[:] = np.nan
    return {"x": x, "y": y}


def make_step(axis_name):
    def step(state, batch):
        def loss_fn(w):
            return jnp.mean((batch["x"] @ w - batch["y"]) ** 2)
        loss, g = jax.value_and_grad(loss_fn)(state["params"])
        if axis_name is not None:
            loss, g = jax.lax.pmean((loss, g), axis_name)
        return dict(state, params=state["params"] - LR * g, step=state["step"] + 1), {"loss": loss}
    return step


def family(total: int, nan_from: int | None = None, save_every: int = 2, saved=None) -> trainer.Family:
    state = {"params": jnp.zeros(3, jnp.float32), "step": jnp.zeros((), jnp.int32)}
    return trainer.Family(
        name="test", resumable=(), state=state, make_step=make_step, total_steps=total, batch_size=8,
        batches=trainer.StepBatches(lambda s: batch_of(s, nan_from=nan_from), total), log_every=1,
        save_at=lambda s: s % save_every == 0,
        on_save=None if saved is None else (lambda h, s: saved.append((s, np.asarray(h["params"]).copy()))))


CFG = ml_collections.ConfigDict({"progress": False})


def hand_run(steps: int):
    """The same SGD in NumPy: (params, [loss of each update])."""
    w, losses = np.zeros(3, np.float64), []
    for s in range(steps):
        b = batch_of(s)
        r = b["x"].astype(np.float64) @ w - b["y"]
        losses.append(float(np.mean(r ** 2)))
        w = w - LR * (2.0 / len(r)) * (b["x"].T.astype(np.float64) @ r)
    return w, losses


def _train_rows(workdir):
    return [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in read_metrics(workdir)]


def test_run_is_the_hand_computed_sgd_and_writes_each_steps_loss(tmp_path):
    saved = []
    out = trainer.run(family(6, saved=saved), CFG, tmp_path, trainer.Parallel("jit"), log=lambda s: None)
    w, losses = hand_run(6)
    np.testing.assert_allclose(out["state"]["params"], w, rtol=1e-5, atol=1e-6)
    rows = _train_rows(tmp_path)
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose([r["train/loss"] for r in rows], losses, rtol=1e-5)
    assert [s for s, _ in saved] == [2, 4, 6] and out["start"] == 0 and out["step"] == 6
    assert ck.make_manager(tmp_path).all_steps()[-1] == 6


def test_resumed_run_equals_the_uninterrupted_one(tmp_path):
    log = []
    once = trainer.run(family(6), CFG, tmp_path / "once", trainer.Parallel("jit"), log=lambda s: None)
    first = trainer.run(family(3), CFG, tmp_path / "twice", trainer.Parallel("jit"), log=lambda s: None)
    assert first["step"] == 3
    again = trainer.run(family(6), CFG, tmp_path / "twice", trainer.Parallel("jit"), log=log.append)
    assert "resuming from the checkpoint at step 3" in log and again["start"] == 3
    np.testing.assert_array_equal(again["state"]["params"], once["state"]["params"])
    assert _train_rows(tmp_path / "twice") == _train_rows(tmp_path / "once")
    # a finished run, rerun, trains nothing and says so
    log.clear()
    done = trainer.run(family(6), CFG, tmp_path / "once", trainer.Parallel("jit"), log=log.append)
    assert done["start"] == done["step"] == 6 and "the run had finished (checkpoint at step 6)" in log


def test_nan_loss_stops_naming_its_step_and_keeps_the_good_checkpoint(tmp_path):
    with pytest.raises(GsjError, match=r"NaN/inf at step 5 \(the checkpoint at step 4 is kept; logging step 5\)"):
        trainer.run(family(8, nan_from=5), CFG, tmp_path, trainer.Parallel("jit"), log=lambda s: None)
    manager = ck.make_manager(tmp_path)
    assert manager.all_steps() == [2, 4]   # keep=3: nothing after the last good step
    state, _ = ck.restore(manager, {"params": np.zeros(3, np.float32), "step": np.int32(0),
                                    "first_bad": np.int32(0)})
    np.testing.assert_allclose(state["params"], hand_run(4)[0], rtol=1e-5, atol=1e-6)
    assert int(state["first_bad"]) == -1
    # without logging in between, the check before the checkpoint stops it (nothing non-finite is saved)
    fam = family(8, nan_from=3, save_every=4)
    fam.log_every = 100
    with pytest.raises(GsjError, match=r"NaN/inf at step 3 \(no checkpoint was written.*not saving step 4"):
        trainer.run(fam, CFG, tmp_path / "b", trainer.Parallel("jit"), log=lambda s: None)


def test_jit_over_a_mesh_equals_pmap_over_the_devices(tmp_path):
    assert jax.device_count() == 4
    a = trainer.run(family(4), CFG, tmp_path / "jit", trainer.Parallel("jit"), log=lambda s: None)
    b = trainer.run(family(4), CFG, tmp_path / "pmap", trainer.Parallel("pmap"), log=lambda s: None)
    np.testing.assert_allclose(a["state"]["params"], b["state"]["params"], rtol=1e-6, atol=1e-7)
    ra, rb = _train_rows(tmp_path / "jit"), _train_rows(tmp_path / "pmap")
    np.testing.assert_allclose([r["train/loss"] for r in ra], [r["train/loss"] for r in rb], rtol=1e-6)
