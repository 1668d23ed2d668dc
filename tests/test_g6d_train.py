"""gsj g6d-train: jit = pmap, SIGKILL + resume = the uninterrupted run, the export loads in the
estimator, the config guard (another network, another size), the NaN policy, the data's labels."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from _jax_util import persistent_compilation_cache

from _g6d_box import BoxSource, box_grasps
from test_train_loop import _run_child_until_stopped  # the supervisor's SIGKILL harness
from gsj import configlib
from gsj.errors import GsjError
from gsj.models import graspnet6dof as g6d
from gsj.train import checkpoints as ck
from gsj.train import graspnet6dof as T
from gsj.train import loop
from gsj.train import metrics as tmetrics
from gsj.train import trainer

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "graspnet6dof_train.py") + ":tiny"
pytestmark = pytest.mark.xdist_group("g6d_train")   # one compilation cache


@pytest.fixture(scope="module", autouse=True)
def compilation_cache(tmp_path_factory):
    yield from persistent_compilation_cache(tmp_path_factory, "jax_cache_g6d")


def tiny_cfg(**overrides):
    cfg = configlib.load_config(TINY)
    base = {"progress": "false", "num_devices": "1"}
    base.update({k: str(v) for k, v in overrides.items()})
    return configlib.apply_overrides(cfg, base)


def _run(cfg, workdir, logs=None):
    return T.train(cfg, workdir, log=(logs.append if logs is not None else (lambda s: None)),
                   sources=(BoxSource(cfg), None))


def test_evaluator_examples_hold_good_bad_and_hard_negatives():
    cfg = tiny_cfg(network="evaluator", **{"data.grasps_per_object": 8})
    src = BoxSource(cfg)
    ex = src.example(0, np.random.default_rng(0))
    assert ex["points"].shape == (128, 3) and ex["cp"].shape == (8, 6, 3)
    np.testing.assert_allclose(ex["points"].mean(0), 0, atol=1e-6)              # centred
    np.testing.assert_array_equal(ex["label"], [1, 1, 1, 1, 0, 0, 0, 0])         # 4 positives, 2 hard, 2 bad
    # positives are the box's grasps (in the centred frame); negatives lie > the margin from every one
    R, t = box_grasps()
    good = T.control_points_np(R, t, src.cp)
    centre_shift = ex["cp"][:4] - good[np.argmin(np.abs(ex["cp"][:4, None] - good[None]).sum((2, 3)), 1)]
    np.testing.assert_allclose(centre_shift - centre_shift[:, :1], 0, atol=1e-5)  # a common translation
    shift = centre_shift[0, 0]
    d = T.nearest_good_distance(ex["cp"][4:] - shift, good)
    assert np.all(d > float(cfg.data.hard_negative_margin_m)), d
    # slots 4-5 are hard negatives (perturbed positives), not the source's bad cells (6-7 are)
    bad = T.control_points_np(src.bR, src.bt, src.cp)
    db = T.nearest_good_distance(ex["cp"][4:] - shift, bad)
    assert np.all(db[:2] > 1e-3) and np.all(db[2:] < 1e-5), db


@pytest.mark.slow   # compiles both networks twice: 90 s on the loaded 2-core box
def test_jit_and_pmap_steps_agree_on_2_devices():
    assert jax.device_count() >= 2
    for network in g6d.NETWORKS:
        cfg = tiny_cfg(network=network)
        mcfg = T.model_config(cfg)
        tx, sch = loop.make_optimizer(cfg.optim, 1)
        state0 = T.init_state(cfg, network, mcfg, tx, sch)
        src = BoxSource(cfg)
        out = {}
        for mode in ("jit", "pmap"):
            par_ = trainer.Parallel(mode, jax.local_devices()[:2])
            axis = "data" if mode == "pmap" else None
            fn = par_.train_step(T.make_train_step(network, mcfg, tx, T.loss_settings(cfg), axis_name=axis))
            st = par_.put_state(state0)
            losses = []
            for s in range(3):
                st, m = fn(st, par_.put_batch(T.step_batch(src, s, 4, 0)))
                losses.append(float(par_.scalars(m)["loss"]))
            out[mode] = (losses, jax.device_get(par_.host_state(st))["params"])
        np.testing.assert_allclose(out["jit"][0], out["pmap"][0], rtol=1e-4)
        for a, b in zip(jax.tree_util.tree_leaves(out["jit"][1]), jax.tree_util.tree_leaves(out["pmap"][1])):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-5)


@pytest.mark.slow   # a child process compiles the step again: 70 s on the loaded 2-core box
def test_sigkill_and_resume_continues_the_same_run(tmp_path, compilation_cache):
    """The child checkpoints at step 4 and blocks for good fetching the batch of step 6; SIGKILLed
    there, the resumed run logs and ends exactly as the uninterrupted one; the export loads."""
    cfg = tiny_cfg(network="vae", max_steps=8, log_every_steps=1, checkpoint_every_steps=4)
    a = _run(cfg, tmp_path / "a")
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(compilation_cache), PYTHONPATH=f"{ROOT}:{ROOT / 'tests'}",
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    marker = tmp_path / "stopped"
    cmd = [sys.executable, str(ROOT / "tests" / "_g6d_train_child.py"), str(marker), "5", "g6d-train",
           "--config", TINY, "--config.network=vae", "--config.progress=false", "--config.num_devices=1",
           "--config.max_steps=8", "--config.log_every_steps=1", "--config.checkpoint_every_steps=4",
           "--workdir", str(tmp_path / "b")]
    _run_child_until_stopped(cmd, env, marker, tmp_path / "child.log")
    assert "saved checkpoint at step 4" in (tmp_path / "child.log").read_text()
    manager = ck.make_manager(tmp_path / "b")
    assert manager.all_steps() == [4]
    manager.close()
    logs = []
    b = _run(cfg, tmp_path / "b", logs)
    assert "resuming from the checkpoint at step 4" in logs
    ma = [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in tmetrics.read_metrics(tmp_path / "a")]
    mb = [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in tmetrics.read_metrics(tmp_path / "b")]
    assert [r["step"] for r in ma] == list(range(1, 9)) and ma == mb
    for x, y in zip(jax.tree_util.tree_leaves(a["params"]), jax.tree_util.tree_leaves(b["params"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    mcfg, params, meta = g6d.load_export(tmp_path / "b", "vae")
    assert meta["step"] == 8 and mcfg == T.model_config(cfg)
    for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(b["params"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_config_guard_and_nan_policy(tmp_path, monkeypatch):
    cfg = tiny_cfg(network="evaluator", max_steps=2, checkpoint_every_steps=0)
    _run(cfg, tmp_path / "w")
    # the same workdir for the other network, or another size: refused in one line, nothing written
    with pytest.raises(GsjError, match="network"):
        _run(tiny_cfg(network="vae", max_steps=2), tmp_path / "w")
    with pytest.raises(GsjError, match="model.fc"):
        _run(tiny_cfg(network="evaluator", max_steps=2, **{"model.fc": 32}), tmp_path / "w")
    with pytest.raises(GsjError, match="config.network='gan'"):
        _run(tiny_cfg(network="gan"), tmp_path / "x")
    # a NaN loss stops the run at its logging step, the good checkpoint kept
    real = T.step_batch

    def poisoned(source, step, *a, **kw):
        b = real(source, step, *a, **kw)
        if step >= 2:
            b["points"] = np.full_like(b["points"], np.nan)
        return b
    monkeypatch.setattr(T, "step_batch", poisoned)
    cfg = tiny_cfg(network="evaluator", max_steps=4, log_every_steps=1, checkpoint_every_steps=2)
    with pytest.raises(GsjError, match="NaN/inf at step 3"):
        _run(cfg, tmp_path / "n")
    manager = ck.make_manager(tmp_path / "n")
    assert manager.all_steps() == [2]
    manager.close()
