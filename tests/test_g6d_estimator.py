"""The graspnet6dof estimator: graspnetAPI grasps through `gsj estimate`, scores = the evaluator's
probability (an independent transcription of the pipeline), pose NMS and the cap, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from _g6d_box import TINY
from gsj import configlib, graspnet
from gsj.cli import main
from gsj.grasps.array import OBJECT_ID, ROTATION, SCORE, TRANSLATION
from gsj.models import graspnet6dof as g6d
from world_fixtures import REPO, tiny_world

CONFIG = str(REPO / "configs" / "graspnet6dof.py")


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    return tiny_world(tmp_path_factory)


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """Exported (untrained, seeded) networks of the tests' size, as gsj g6d-train writes them."""
    d = tmp_path_factory.mktemp("g6d_exports")
    cfg = g6d.G6dConfig(**TINY)
    for net in g6d.NETWORKS:
        g6d.save_export(d / net, net, cfg, g6d.init_params(g6d.make_network(net, cfg), cfg, 1), {"step": 0})
    return d


def settings(exports, **kw):
    cfg = configlib.load_config(CONFIG)
    s = cfg.graspnet6dof
    s.vae, s.evaluator = str(exports / "vae"), str(exports / "evaluator")
    s.num_samples, s.refine_steps = 16, 2
    for k, v in kw.items():
        s[k] = v
    return cfg


def test_gsj_estimate_writes_graspnetapi_grasps(world_root, exports, tmp_path, capsys):
    out = tmp_path / "g.npy"
    rc = main(["estimate", "--config", CONFIG, "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
               "--view", "0", "--out", str(out), f"--config.graspnet6dof.vae={exports / 'vae'}",
               f"--config.graspnet6dof.evaluator={exports / 'evaluator'}", "--config.graspnet6dof.num_samples=16",
               "--config.graspnet6dof.refine_steps=2", "--config.graspnet6dof.max_per_object=3"])
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert rc == 0 and line.startswith("scene 0 camera kinect view 0: ") and "grasps on" in line
    g = np.load(out)
    assert g.dtype == np.float32 and g.ndim == 2 and g.shape[1] == 17 and len(g) > 0
    assert np.all((g[:, SCORE] >= 0) & (g[:, SCORE] <= 1)) and np.all(np.diff(g[:, SCORE]) <= 0)
    R = g[:, ROTATION].reshape(-1, 3, 3).astype(np.float64)
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    assert np.all((g[:, 1] > 0) & (g[:, 1] <= 0.1 + 1e-6)) and np.all(g[:, 3] == np.float32(0.02))
    view = graspnet.load_view(world_root, 0, "kinect", 0)
    assert set(g[:, OBJECT_ID].astype(int)) <= set(view.object_ids.tolist())
    ids, n = np.unique(g[:, OBJECT_ID], return_counts=True)
    assert n.max() <= 3                                           # max_per_object
    # pose NMS: no two kept grasps within 3 cm and 30 deg of each other
    t = g[:, TRANSLATION].astype(np.float64)
    d = np.linalg.norm(t[:, None] - t[None], axis=-1)
    cos = np.clip((np.einsum("aji,bji->ab", R, R) - 1) / 2, -1, 1)
    close = (d < 0.03) & (np.degrees(np.arccos(cos)) < 30.0)
    np.fill_diagonal(close, False)
    assert not close.any()
    assert "skipped" not in line
    # objects with too few segmented points are skipped and counted in the output line
    v = graspnet.load_view(world_root, 0, "kinect", 0)
    seg = np.where(np.isfinite(v.depth_m) & (v.depth_m > 0), v.label, 0)
    view_objects = len(np.unique(seg[seg > 0]))      # every object with a valid depth pixel
    rc = main(["estimate", "--config", CONFIG, "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
               "--view", "0", "--out", str(tmp_path / "none.npy"), f"--config.graspnet6dof.vae={exports / 'vae'}",
               f"--config.graspnet6dof.evaluator={exports / 'evaluator'}", "--config.graspnet6dof.min_object_points=10000000"])
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert rc == 0 and ": 0 grasps on 0 objects" in line and f"; {view_objects} objects skipped (too few points)" in line


def test_scores_are_the_evaluators_probability_and_seeded(world_root, exports):
    import jax
    import jax.numpy as jnp
    from gsj.estimators import make_estimator

    cfg = settings(exports, mode="evaluator", max_per_object=1000, max_per_view=1000, nms_translation_m=0.0,
                   nms_rotation_deg=0.0)
    est = make_estimator(None, cfg)
    view = graspnet.load_view(world_root, 0, "kinect", 0)
    g = est(view, np.random.default_rng(3))
    np.testing.assert_array_equal(g, est(view, np.random.default_rng(3)))      # the seed fixes the grasps
    # independent transcription for the first object: cloud subset, latents, decoder, evaluator
    vcfg, vp, _ = g6d.load_export(exports / "vae", "vae")
    ecfg, ep, _ = g6d.load_export(exports / "evaluator", "evaluator")
    rng = np.random.default_rng(3)
    depth = view.depth_m.astype(np.float64)
    lab = np.where(depth > 0, view.label, 0)
    first = np.unique(lab[lab > 0])[0]
    from gsj import geometry
    pts = geometry.backproject(depth, view.K)[lab == first]
    idx = rng.permutation(len(pts))[:128] if len(pts) >= 128 else None
    assert idx is not None
    sub = pts[idx]
    c = sub.mean(0)
    z = rng.standard_normal((16, 2)).astype(np.float32)

    @jax.jit   # one program, as the estimator runs it (eager op-by-op rounding can move a ball boundary)
    def transcribed(vp, ep, x, z):
        R, t, _ = g6d.sample_grasps(g6d.GraspVAE(vcfg), vp, x, z)
        return t, jax.nn.sigmoid(g6d.evaluate_grasps(g6d.GraspEvaluator(ecfg), ep, x, R, t,
                                                     jnp.asarray(ecfg.control_points())))
    t, p = transcribed(vp, ep, jnp.asarray(sub - c, jnp.float32), jnp.asarray(z))
    mine = g[g[:, OBJECT_ID] == first - 1]
    np.testing.assert_allclose(np.sort(mine[:, SCORE]), np.sort(np.asarray(p)), atol=2e-6)
    np.testing.assert_allclose(np.sort(mine[:, 13]), np.sort(np.asarray(t)[:, 0] + c[0]), atol=2e-6)


def test_refusals_are_one_line(world_root, exports, tmp_path, capsys):
    base = ["estimate", "--config", CONFIG, "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
            "--view", "0", "--out", str(tmp_path / "g.npy")]
    assert main(base) == 2                                             # no trained networks named
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "graspnet6dof.vae is empty" in err[0] and "g6d-train" in err[0]
    # the evaluator's workdir given as the VAE's: refused, naming the network
    assert main(base + [f"--config.graspnet6dof.vae={exports / 'evaluator'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds the 'evaluator' network" in err[0]
    assert not (tmp_path / "g.npy").exists()


def test_collision_check_drops_exactly_the_grasps_whose_gripper_holds_an_observed_point(world_root, exports):
    """collision_check=true keeps the grasps of the unchecked run (same seed: the check draws nothing)
    whose fingers and palm hold no point of the view's observed cloud, by graspnetAPI's boxes
    transcribed here as one dense NumPy test; off (the paper's default) keeps them all."""
    from gsj.estimators import make_estimator
    from gripper_oracle import observed_cloud_hits

    loose = dict(mode="sampler", max_per_object=1000, max_per_view=100000, nms_translation_m=0.0,
                 nms_rotation_deg=0.0, num_samples=64)
    view = graspnet.load_view(world_root, 0, "kinect", 0)
    off_est = make_estimator(None, settings(exports, **loose))
    assert off_est.s.collision_check is False                     # the paper: the clutter is not seen
    off = off_est(view, np.random.default_rng(5))
    on_est = make_estimator(None, settings(exports, collision_check=True, **loose))
    on = on_est(view, np.random.default_rng(5))
    hit = observed_cloud_hits(off, view)
    assert 0 < hit.sum() < len(off)                               # the view tests both outcomes
    assert on_est.last_collisions == int(hit.sum()) and off_est.last_collisions == 0
    np.testing.assert_array_equal(on, off[~hit])


def test_a_zero_collision_voxel_is_refused_in_one_line(world_root, exports, tmp_path, capsys):
    out = tmp_path / "g.npy"
    rc = main(["estimate", "--config", CONFIG, "--data-root", str(world_root), "--camera", "kinect", "--scene", "0",
               "--view", "0", "--out", str(out), f"--config.graspnet6dof.vae={exports / 'vae'}",
               f"--config.graspnet6dof.evaluator={exports / 'evaluator'}", "--config.graspnet6dof.collision_check=true",
               "--config.graspnet6dof.scene_voxel_m=0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "scene_voxel_m > 0" in err[0] and not out.exists()
