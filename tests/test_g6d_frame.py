"""The evaluator's grasp-frame cloud (``model.frame=grasp``): the pose read off the control points
equals a hand computation and SciPy's rotations, the evaluator then scores a grasp the same wherever
the object and the grasp stand together (the paper's object frame does not), and bad settings are
one-line errors."""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _g6d_box import TINY
from test_g6d_train import tiny_cfg
from gsj import configlib
from gsj.errors import GsjError
from gsj.models import graspnet6dof as g6d
from gsj.train import graspnet6dof as T
from gsj.train import workdir as wd

CP = g6d.control_points(0.02, 0.1, 0.02)


def test_grasp_frame_of_a_hand_computed_grasp():
    # approach x -> +y, closing y -> -x (90 deg about z), grasp point t = (0.1, 0.2, 0.3)
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t = np.array([0.1, 0.2, 0.3])
    posed = CP @ R.T + t
    # a point 1 cm along the approach and 5 mm up, one 2 cm towards the +y finger (-x in the camera)
    pts = np.array([[0.1, 0.21, 0.305], [0.08, 0.2, 0.3]])
    lp, lcp = g6d.to_grasp_frame(jnp.asarray(pts, jnp.float32), jnp.asarray(posed, jnp.float32), 0.02)
    np.testing.assert_allclose(np.asarray(lp), [[0.01, 0, 0.005], [0, 0.02, 0]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(lcp), CP, atol=1e-6)


def test_grasp_frame_inverts_random_poses_and_the_swapped_fingers():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(40, 3)) * 0.03
    for seed in range(5):
        R = Rotation.random(random_state=seed).as_matrix()
        t = rng.normal(size=3) * 0.05
        posed = CP @ R.T + t
        lp, lcp = g6d.to_grasp_frame(jnp.asarray(pts), jnp.asarray(posed), 0.02)
        np.testing.assert_allclose(np.asarray(lp), (pts - t) @ R, atol=1e-6)
        np.testing.assert_allclose(np.asarray(lcp), CP, atol=1e-6)
        # the same gripper with its fingers swapped is the grasp turned half a turn about its approach
        sp, scp = g6d.to_grasp_frame(jnp.asarray(pts), g6d.symmetric_control_points(jnp.asarray(posed)), 0.02)
        np.testing.assert_allclose(np.asarray(sp), ((pts - t) @ R) * [1, -1, -1], atol=1e-6)
        np.testing.assert_allclose(np.asarray(scp), CP, atol=1e-6)


@pytest.mark.parametrize("frame", ["grasp", "object"])
def test_grasp_frame_evaluator_scores_a_grasp_the_same_wherever_it_stands(frame):
    cfg = g6d.G6dConfig(**TINY, frame=frame)
    ev = g6d.GraspEvaluator(cfg)
    params = g6d.init_params(ev, cfg, seed=3)
    rng = np.random.default_rng(1)
    pts = (rng.normal(size=(128, 3)) * 0.03).astype(np.float32)
    R0 = Rotation.random(random_state=7).as_matrix()
    cp = (cfg.control_points() @ R0.T + [0.01, 0.0, 0.02]).astype(np.float32)

    def logit(p, c):
        return float(ev.apply({"params": params}, jnp.asarray(p), jnp.asarray(c)))

    base = logit(pts, cp)
    moved = []
    for seed in range(3):     # the object and its grasp moved together
        M = Rotation.random(random_state=20 + seed).as_matrix()
        d = rng.normal(size=3) * 0.05
        moved.append(logit(pts @ M.T + d, cp @ M.T + d))
    spread = max(abs(m - base) for m in moved)
    if frame == "grasp":
        assert spread < 1e-4 * max(1.0, abs(base)), (base, moved)
    else:                     # the paper's cloud: where the pair stands is part of the input
        assert spread > 1e-3, (base, moved)


def test_frame_settings_refused_in_one_line():
    with pytest.raises(GsjError, match="model.frame='camera': choose one of object, grasp"):
        T.check_config(tiny_cfg(network="evaluator", **{"model.frame": "camera"}))
    with pytest.raises(GsjError, match="shapes the evaluator's cloud, not the VAE's"):
        T.check_config(tiny_cfg(network="vae", **{"model.frame": "grasp"}))
    T.check_config(tiny_cfg(network="evaluator", **{"model.frame": "grasp"}))
    assert T.model_config(tiny_cfg(network="evaluator", **{"model.frame": "grasp"})).frame == "grasp"


def test_a_workdir_from_before_the_frame_key_resumes_as_the_object_frame(tmp_path):
    old = tmp_path / "old"
    (old / "checkpoints" / "5").mkdir(parents=True)
    d = json.loads(configlib.config_to_json(tiny_cfg(network="evaluator")))
    d["model"].pop("frame")                       # a config.json written before the key existed
    (old / "config.json").write_text(json.dumps(d))
    assert wd.check(old, tiny_cfg(network="evaluator"), T.FAMILY, T.RESUMABLE_KEYS) == "resume"
    with pytest.raises(GsjError, match=r"model.frame: 'object' there, 'grasp' now"):
        wd.check(old, tiny_cfg(network="evaluator", **{"model.frame": "grasp"}), T.FAMILY, T.RESUMABLE_KEYS)


def test_an_export_of_an_unknown_frame_is_refused_in_one_line(tmp_path):
    cfg = g6d.G6dConfig(**TINY, frame="grasp")
    ev = g6d.GraspEvaluator(cfg)
    g6d.save_export(tmp_path, "evaluator", cfg, g6d.init_params(ev, cfg), {})
    assert g6d.load_export(tmp_path, "evaluator")[0].frame == "grasp"
    meta = json.loads((tmp_path / g6d.EXPORT_META).read_text())
    meta["model"]["frame"] = "camera"
    (tmp_path / g6d.EXPORT_META).write_text(json.dumps(meta))
    with pytest.raises(GsjError, match="model frame 'camera' is none of object, grasp"):
        g6d.load_export(tmp_path, "evaluator")
