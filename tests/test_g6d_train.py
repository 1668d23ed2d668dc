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


# ------------------------------------------------------------------ the sampler's own samples (data.sampler_*)

@pytest.fixture(scope="module")
def box_world(tmp_path_factory):
    """1 scene x 2 views x 2 cameras of one generated box, labelled (dense + collision labels)."""
    from world_fixtures import labelled_box_world
    return labelled_box_world(tmp_path_factory)


def _vae_export(cfg, where, seed=3):
    mcfg = T.model_config(cfg)
    g6d.save_export(where, "vae", mcfg, g6d.init_params(g6d.make_network("vae", mcfg), mcfg, seed), {"step": 0})
    return where


def test_sampler_grasps_are_the_vaes_decoded_samples_labelled_by_the_ground_truth(box_world, tmp_path):
    """data.sampler_fraction 0.5 of 8: slots 0-3 are the paper's example (the same draws as an
    example of 4), slots 4-7 the VAE's samples on that example's cloud, replayed here from the
    example's rng through the decoder, posed back by the centre, opened as the estimator opens
    them, and labelled good exactly where gsj's ground truth says force closure at mu without
    collision."""
    import jax.numpy as jnp

    from gsj import graspnet
    from gsj.estimators.graspnet6dof import object_openings
    from gsj.grasps.array import make_grasps
    from gsj.grasps.gripper import GripperModel
    from gsj.labels import evaluate_view_grasps

    vae = _vae_export(tiny_cfg(network="vae"), tmp_path / "vae")
    over = {"network": "evaluator", "data.data_root": str(box_world), "data.grasps_per_object": 8,
            "data.sampler_vae": str(vae), "data.sampler_fraction": 0.5}
    cfg = tiny_cfg(**over)
    src = T.world_items(cfg, [0], log=lambda s: None)
    assert src.n_sampled == 4 and len(src) > 0
    s, c, v, k = src.items[0]
    ex = src.example(0, np.random.default_rng(7))
    assert ex["cp"].shape == (8, 6, 3) and ex["label"].shape == (8,)
    # replay: the paper's part (4 grasps), then 4 latents from the same rng
    view = graspnet.load_view(box_world, s, c, v)
    cloud = T.object_cloud(view, k, "clean")
    cells = T.scene_cells(box_world, s, view.object_ids, mu=0.4, depth0=float(cfg.model.depth),
                          max_cells=int(cfg.data.max_cells), seed=int(cfg.seed))[k]
    gR, gt = T.posed(cells.good_R, cells.good_t, view.poses[k])
    bR, bt = T.posed(cells.bad_R, cells.bad_t, view.poses[k])
    rng = np.random.default_rng(7)
    part = T.object_example(cloud, gR, gt, bR, bt, "evaluator", cfg.data, src.cp, 128, rng, grasps=4)
    np.testing.assert_array_equal(ex["cp"][:4], part["cp"])
    np.testing.assert_array_equal(ex["label"][:4], part["label"])
    z = rng.standard_normal((4, int(cfg.model.latent_size))).astype(np.float32)
    vcfg, vp, _ = g6d.load_export(vae, "vae")
    R, t, _ = jax.jit(lambda p, x, zz: g6d.sample_grasps(g6d.GraspVAE(vcfg), p, x, zz))(
        vp, jnp.asarray(part["points"]), jnp.asarray(z))
    u, _, vt = np.linalg.svd(np.asarray(R, np.float64))            # nearest rotation, det +1
    u[:, :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
    R = u @ vt
    t = np.asarray(t, np.float64)
    cp = np.einsum("kij,pj->kpi", R, src.cp) + t[:, None]
    np.testing.assert_allclose(ex["cp"][4:], cp, atol=2e-6)
    t_cam = t + part["centre"].astype(np.float64)
    grip = GripperModel()
    w = object_openings(cloud, R, t_cam, 0.02, grip, 0.01)
    g = make_grasps(R, t_cam, w, scores=np.zeros(4), heights=grip.height, depths=0.02,
                    object_ids=int(view.object_ids[k]))
    r = evaluate_view_grasps(g, view, graspnet.load_meshes(box_world, view.object_ids))
    lad = np.asarray(r["min_friction_ladder"], np.float32)
    np.testing.assert_array_equal(ex["label"][4:], ((lad > 0) & (lad <= 0.4) & ~r["collision"]).astype(np.float32))
    assert not ex["label"][4:].any()        # an untrained VAE's samples: none good
    # a decoder that returns 4 of the labels' good grasps (centred by the example's centre): good by
    # the ground truth too, so the labels can say 1
    from gsj.estimators import graspnet6dof as est
    pick = np.arange(0, len(gt), max(1, len(gt) // 4))[:4]
    fixed = (jnp.asarray(gR[pick], jnp.float32), jnp.asarray(gt[pick] - part["centre"], jnp.float32))
    real = est.network_fn
    est.network_fn = lambda *a: (lambda vp, ep, x, zz: (*fixed, jnp.ones(4)))
    try:
        ex2 = src.example(0, np.random.default_rng(7))
    finally:
        est.network_fn = real
    t2 = gt[pick].astype(np.float64)
    g2 = make_grasps(gR[pick], t2, object_openings(cloud, gR[pick], t2, 0.02, grip, 0.01), scores=np.zeros(4),
                     heights=grip.height, depths=0.02, object_ids=int(view.object_ids[k]))
    r2 = evaluate_view_grasps(g2, view, graspnet.load_meshes(box_world, view.object_ids))
    lad2 = np.asarray(r2["min_friction_ladder"], np.float32)
    want = ((lad2 > 0) & (lad2 <= 0.4) & ~r2["collision"]).astype(np.float32)
    np.testing.assert_array_equal(ex2["label"][4:], want)
    assert want.sum() >= 3, want


def test_sampler_and_init_from_settings_refused_in_one_line(box_world, tmp_path):
    vae = _vae_export(tiny_cfg(network="vae"), tmp_path / "vae")
    with pytest.raises(GsjError, match="use it with --config.network=evaluator"):
        T.check_config(tiny_cfg(network="vae", **{"data.sampler_fraction": 0.5, "data.sampler_vae": str(vae)}))
    with pytest.raises(GsjError, match="needs --config.data.sampler_vae"):
        T.check_config(tiny_cfg(network="evaluator", **{"data.sampler_fraction": 0.5}))
    other = _vae_export(tiny_cfg(network="vae", **{"model.num_points": 64}), tmp_path / "vae64")
    with pytest.raises(GsjError, match="trained on 64 points"):
        T.load_sampler(tiny_cfg(network="evaluator", **{"data.sampler_vae": str(other)}))
    with pytest.raises(GsjError, match="holds the 'vae' network"):   # a VAE as the evaluator's start
        _run(tiny_cfg(network="evaluator", init_from=str(vae)), tmp_path / "w")


def test_init_from_starts_from_the_exported_weights(tmp_path):
    cfg = tiny_cfg(network="evaluator", max_steps=2)
    _run(cfg, tmp_path / "a")
    _, want, _ = g6d.load_export(tmp_path / "a", "evaluator")
    fine = tiny_cfg(network="evaluator", max_steps=2, init_from=str(tmp_path / "a"), seed=5)
    mcfg = T.model_config(fine)
    tx, schedule = loop.make_optimizer(fine.optim, 10)
    got = T.init_state(fine, "evaluator", mcfg, tx, schedule)["params"]
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), got, want)
    scratch = T.init_state(tiny_cfg(network="evaluator", seed=5), "evaluator", mcfg, tx, schedule)["params"]
    assert not all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in
                   zip(jax.tree_util.tree_leaves(scratch), jax.tree_util.tree_leaves(want)))
    with pytest.raises(GsjError, match="other sizes"):
        T.init_state(tiny_cfg(network="evaluator", init_from=str(tmp_path / "a"), **{"model.fc": 32}), "evaluator",
                     T.model_config(tiny_cfg(network="evaluator", **{"model.fc": 32})), tx, schedule)


def test_paper_preset_is_the_implementations_step():
    """configs/graspnet6dof_train.py:paper against the two implementations' defaults, written out
    by hand (NVlabs/6dof-graspnet utils.make_parser, jsll/pytorch_6dof-graspnet options): one
    object a batch with 64 grasps (batch_size = num_objects_per_batch x num_grasps_per_object = 64
    network runs), 1,024 points, model_scale 1, 128 SA1 centres at 0.02 m, latent 2, kl 0.01,
    Adam 2e-4 (the port's lr). 32 clouds x 64 grasps, the preset before, needed ~160 GB a step."""
    cfg = configlib.load_config(str(Path(__file__).resolve().parents[1] / "configs/graspnet6dof_train.py:paper"))
    got = (cfg.batch_size, cfg.data.grasps_per_object, cfg.model.num_points, cfg.model.scale, cfg.model.nclusters,
           cfg.model.radius, cfg.model.latent_size, cfg.loss.kl_weight, cfg.optim.lr, cfg.optim.b1)
    assert got == (1, 64, 1024, 1.0, 128, 0.02, 2, 0.01, 2e-4, 0.9)
