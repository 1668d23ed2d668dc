"""Contact-GraspNet training: the losses' known values, jit vs pmap, overfitting one scene,
SIGKILL + resume, a checkpoint of another network size, the estimator on a trained workdir.

The scene is hand-made (tests/_cgn_train_child.py: a box with its known pinch grasps and
CGN's per-point labels computed in NumPy), so these tests do not depend on the world labeller.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _jax_util import persistent_compilation_cache

from _cgn_train_child import DEPTH, box_example, box_grasps
from test_train_loop import _run_child_until_stopped  # the supervisor's SIGKILL harness
from gsj import configlib
from gsj.cli import main
from gsj.errors import GsjError
from gsj.estimators.contact_graspnet import losses as cl
from gsj.models.cgn import build_6d_grasps
from gsj.train import cgn, loop
from gsj.train import checkpoints as ck
from gsj.train import metrics as tmetrics

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "cgn_train.py") + ":tiny"
pytestmark = pytest.mark.xdist_group("cgn_train")   # one compilation cache


@pytest.fixture(scope="module", autouse=True)
def compilation_cache(tmp_path_factory):
    """A persistent XLA cache for this module and its child process: the tiny step compiles once."""
    yield from persistent_compilation_cache(tmp_path_factory, "jax_cache_cgn")


def tiny_cfg(**overrides):
    cfg = configlib.load_config(TINY)
    base = {"progress": "false", "num_devices": "1"}
    base.update({k: str(v) for k, v in overrides.items()})
    return configlib.apply_overrides(cfg, base)


def box_source(cfg, seeds=(0,)):
    return cgn.ArraySource([box_example(int(cfg.data.num_points), int(cfg.data.max_grasps), s) for s in seeds])


# ----------------------------------------------------------------------------- losses: known values

R_FINGER = float(np.hypot(0.052687433, 5.9955313e-05))   # a finger control point's distance from the approach axis


def one_positive(m=8, theta=0.0, dw=0.0, flip=False, logit=30.0):
    """m prediction points, point 0 the only positive (a pinch at (0, 0, 0.07) across x, from
    above); prediction = the label grasp rotated by theta about its approach, its width + dw, or
    (flip) the same pinch seen from the other jaw. The negatives predict logit -logit."""
    rng = np.random.default_rng(1)
    contacts = rng.uniform(-0.1, 0.1, (m, 3)).astype(np.float32)
    contacts[0] = (-0.02, 0.0, 0.07)
    b = np.zeros((m, 3), np.float32)
    a = np.zeros((m, 3), np.float32)
    w = np.zeros(m, np.float32)
    b[0], a[0], w[0] = (1, 0, 0), (0, 0, -1), 0.04
    tgt = dict(contact=(np.arange(m) == 0).astype(np.float32), baseline=b, approach=a, width=w)
    pb = rng.normal(size=(m, 3)).astype(np.float32)
    pa = rng.normal(size=(m, 3)).astype(np.float32)
    pw = np.full(m, 0.03, np.float32)
    pc = contacts.copy()
    c, s = np.cos(theta), np.sin(theta)
    pb[0], pa[0], pw[0] = (1, 0, 0), (0, 0, -1), 0.04 + dw
    if flip:
        pc[0], pb[0] = contacts[0] + 0.04 * np.array([1, 0, 0]), (-1, 0, 0)
    pose = np.array(build_6d_grasps(jnp.asarray(pc), jnp.asarray(pb), jnp.asarray(pa), jnp.asarray(pw), DEPTH))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)   # about the gripper's own approach axis
    pose[0, :3, :3] = pose[0, :3, :3] @ Rz
    pred = dict(contacts=pc, pose=pose, width_raw=pw, baseline=pose[:, :3, 0], approach=pose[:, :3, 2],
                logits=np.where(np.arange(m) == 0, logit, -logit).astype(np.float32))
    if flip:
        pred["contacts"] = contacts   # the label grasps are built at the prediction points
    return pred, tgt


def losses_of(pred, tgt, **kw):
    total, terms = cl.cgn_losses({k: jnp.asarray(v) for k, v in pred.items()},
                                 {k: jnp.asarray(v) for k, v in tgt.items()}, topk=4, **kw)
    return float(total), {k: float(v) for k, v in terms.items()}


def test_the_ground_truth_prediction_is_the_minimum():
    total, t = losses_of(*one_positive())
    assert t["adds_positives"] == 0.0 and t["adds"] < 1e-12 and t["width"] == 0.0 and t["baseline"] < 1e-6 and t["approach"] < 1e-6
    assert t["confidence"] < 1e-12 and total < 1e-10         # BCE of logits +-30: ~1e-13
    assert t["positives"] == 1.0


@pytest.mark.parametrize("theta", [0.1, 0.5, 1.2])
def test_adds_of_a_rotation_about_the_approach_is_the_control_points_chord(theta):
    """Rotating the gripper by theta about its approach (origin fixed) moves each of the 4 finger
    points by the chord 2 r sin(theta / 2) and the base point not at all: ADD-S = sqrt(4) * chord,
    weighted by the confidence (1) and averaged over the 8 points; baseline 1 - cos(theta)."""
    m = 8
    total, t = losses_of(*one_positive(m, theta=theta))
    chord = 2 * R_FINGER * np.sin(theta / 2)
    np.testing.assert_allclose(t["adds"], 2 * chord / m, rtol=1e-5)
    np.testing.assert_allclose(t["adds_positives"], 2 * chord, rtol=1e-5)
    np.testing.assert_allclose(t["baseline"], 1 - np.cos(theta), rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(total, t["confidence"] + 10 * t["adds"] + t["width"], rtol=1e-6)
    assert total > losses_of(*one_positive(m, theta=theta / 2))[0] > losses_of(*one_positive(m))[0]


def test_adds_of_a_width_error_and_the_width_loss():
    """Width + dw shifts the gripper origin by dw / 2 along the baseline: all 5 control points
    move by dw / 2, ADD-S = sqrt(5) dw / 2; the width term is dw^2."""
    dw = 0.01
    _, t = losses_of(*one_positive(8, dw=dw))
    np.testing.assert_allclose(t["adds_positives"], np.sqrt(5) * dw / 2, rtol=1e-4)
    np.testing.assert_allclose(t["width"], dw ** 2, rtol=1e-4)
    # in centimetres (loss.width_unit 0.01, configs/cgn_train.py): the same 1 cm error costs 1
    _, t_cm = losses_of(*one_positive(8, dw=dw), width_unit=0.01)
    np.testing.assert_allclose(t_cm["width"], (dw / 0.01) ** 2, rtol=1e-4)
    np.testing.assert_allclose(t_cm["adds_positives"], t["adds_positives"], rtol=1e-6)


def test_adds_is_symmetric_in_the_two_jaws():
    """The same pinch predicted from the other jaw (contact + w * b, baseline -b) is the same grasp:
    ADD-S 0 thanks to the symmetric gripper; against the plain control points it is far."""
    pred, tgt = one_positive(8, flip=True)
    _, t = losses_of(pred, tgt)
    assert t["adds_positives"] < 1e-6
    gt = cl.label_poses(jnp.asarray(pred["contacts"]), jnp.asarray(tgt["baseline"]), jnp.asarray(tgt["approach"]),
                        jnp.asarray(tgt["width"]), DEPTH)
    plain = np.sqrt(np.sum((np.asarray(cl.control_points(jnp.asarray(pred["pose"][:1])))
                            - np.asarray(cl.control_points(gt[:1]))) ** 2))
    np.testing.assert_allclose(plain, 2 * np.sqrt(4) * R_FINGER, rtol=1e-4)   # the fingers swapped


def two_modes(flip=False):
    """Two positive points 1 mm apart whose label grasps are two modes of one pinch: point 0's
    approach -z, width 4 cm; point 1's approach -y, width 6 cm (baseline +x for both). Both points
    predict point 1's grasp (point 0 from 1 mm beside it; with ``flip`` point 0 predicts it from
    the other jaw: contact + 6 cm x, baseline -x)."""
    c = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0]], np.float32)
    b = np.array([[1, 0, 0], [1, 0, 0]], np.float32)
    a = np.array([[0, 0, -1], [0, -1, 0]], np.float32)
    tgt = dict(contact=np.ones(2, np.float32), baseline=b, approach=a, width=np.array([0.04, 0.06], np.float32))
    pc, pb = c.copy(), b.copy()
    if flip:
        pc[0], pb[0] = c[1] + 0.06 * b[1], -b[1]
    pa, pw = np.repeat(a[1:], 2, 0), np.full(2, 0.06, np.float32)
    pose = np.array(build_6d_grasps(jnp.asarray(pc), jnp.asarray(pb), jnp.asarray(pa), jnp.asarray(pw), DEPTH))
    pred = dict(contacts=pc if not flip else c, pose=pose, width_raw=pw, baseline=pb, approach=pa,
                logits=np.full(2, 30.0, np.float32))
    return pred, tgt


def test_matched_pose_targets_take_the_grasp_the_adds_term_matched():
    """loss.pose_targets: 'point' (CGN) pulls point 0's width and approach towards its own label
    (4 cm, -z: width (2 cm)^2 / 2 positives = 2 cm^2, approach (1 - cos 90 deg) / 2 = 0.5) although
    its ADD-S matched point 1's grasp (1 mm beside it: sqrt(5) * 1 mm); 'matched' takes the matched
    grasp: 0 and 0. Predicted from the other jaw (the symmetric gripper matched) the matched
    baseline is the label's negated: baseline term 0 (point: (1 - cos 180 deg) / 2 = 1)."""
    pred, tgt = two_modes()
    _, pt = losses_of(pred, tgt, width_unit=0.01)
    _, mt = losses_of(pred, tgt, width_unit=0.01, pose_targets="matched")
    np.testing.assert_allclose(pt["adds_positives"], np.sqrt(5) * 0.001 / 2, rtol=1e-3)
    np.testing.assert_allclose(mt["adds_positives"], pt["adds_positives"], rtol=1e-6)
    np.testing.assert_allclose([pt["width"], pt["approach"], pt["baseline"]], [2.0, 0.5, 0.0], atol=1e-4)
    np.testing.assert_allclose([mt["width"], mt["approach"], mt["baseline"]], [0.0, 0.0, 0.0], atol=1e-4)
    pred, tgt = two_modes(flip=True)
    _, pt = losses_of(pred, tgt, width_unit=0.01)
    _, mt = losses_of(pred, tgt, width_unit=0.01, pose_targets="matched")
    np.testing.assert_allclose(mt["adds_positives"], pt["adds_positives"], rtol=1e-6)
    assert mt["adds_positives"] < 2e-3
    np.testing.assert_allclose([pt["baseline"], mt["baseline"], mt["width"], mt["approach"]], [1.0, 0.0, 0.0, 0.0],
                               atol=1e-4)
    with pytest.raises(ValueError, match="adds_gt='points'"):
        losses_of(pred, dict(tgt, gt_poses=np.eye(4, dtype=np.float32)[None], gt_valid=np.ones(1, bool)),
                  adds_gt="view", pose_targets="matched")


def test_confidence_loss_is_the_mean_of_the_top_k_cross_entropies():
    rng = np.random.default_rng(3)
    logits = rng.normal(0, 3, 50).astype(np.float32)
    labels = (rng.random(50) < 0.3).astype(np.float32)
    p = 1 / (1 + np.exp(-logits.astype(np.float64)))
    bce = -(labels * np.log(p) + (1 - labels) * np.log(1 - p))
    for k in (1, 7, 50, 80):
        want = np.sort(bce)[::-1][:min(k, 50)].mean()
        np.testing.assert_allclose(float(cl.confidence_loss(jnp.asarray(logits), jnp.asarray(labels), k)), want,
                                   rtol=1e-5)


def test_view_mode_adds_takes_the_nearest_of_the_views_grasps():
    """'view' ADD-S against the box's own good grasps: the label grasp of a positive point is 0 away
    from itself only if it is one of them; here the point IS a grasp contact, so 0; moved 3 mm
    2 mm along y (the grid is 5 mm), the nearest grasp is 2 mm away (all 5 control points: sqrt(5) * 2 mm)."""
    contacts, baseline, approach, width, poses = box_grasps()
    k = 7
    for shift, want in ((0.0, 0.0), (0.002, np.sqrt(5) * 0.002)):
        c = contacts[k:k + 1] + np.array([0, shift, 0])
        pose = np.asarray(build_6d_grasps(jnp.asarray(c, jnp.float32), jnp.asarray(baseline[k:k + 1], jnp.float32),
                                          jnp.asarray(approach[k:k + 1], jnp.float32),
                                          jnp.asarray(width[k:k + 1], jnp.float32), DEPTH))
        d, j = cl.min_adds(jnp.asarray(pose), jnp.asarray(poses, jnp.float32), jnp.ones(len(poses), bool))
        np.testing.assert_allclose(float(d[0]), want, atol=2e-6)
        assert int(j[0]) in (k, k + len(poses) // 2)   # that pinch, seen from either jaw


# ----------------------------------------------------------------------------- the step

def _fresh(cfg):
    model = cgn.make_model(cfg)
    tx, sched = loop.make_optimizer(cfg.optim, 1)
    return model, tx, cgn.init_state(cfg, model, tx, sched, log=lambda s: None)


def test_imported_width_head_rescaled_to_centimetres_is_the_same_network():
    """init='imported' with width_scale 0.01: the imported head (metres, width_scale 1) times 100
    gives the imported network's outputs; without the rescale the widths shrink 100x."""
    import dataclasses

    cfg = tiny_cfg()
    model, _, state = _fresh(cfg)
    ex = box_source(cfg).example(0, np.random.default_rng(0))
    metres = cgn.ContactGraspNet(dataclasses.replace(model.cfg, width_scale=1.0))
    cm = cgn.ContactGraspNet(dataclasses.replace(model.cfg, width_scale=0.01))
    groups = cgn.group_points(ex["points"], model.cfg, 0)
    v = {"params": state["params"], "batch_stats": state["batch_stats"]}
    want = jax.jit(metres.apply)(v, ex["points"], groups)
    got = jax.jit(cm.apply)(dict(v, params=cgn.rescale_width_head(v["params"], 1.0, 0.01)), ex["points"], groups)
    assert float(np.abs(np.asarray(want["width_raw"])).max()) > 0.01
    for k in ("width_raw", "width", "pose", "logits", "baseline"):
        np.testing.assert_allclose(np.asarray(got[k]), np.asarray(want[k]), rtol=1e-5, atol=1e-6, err_msg=k)


@pytest.mark.slow   # ~55 s on 2 idle cores (make test-slow; the skeleton's own jit = pmap / resume tests stay in make test)
def test_cloud_batch_norm_is_the_running_network_with_the_cloud_s_own_statistics():
    """contact_graspnet.batch_norm='cloud' (a trained checkpoint's inference) normalises with the
    cloud's own statistics: it ignores the stored running averages, and equals the 'running'
    network once those averages are replaced by the cloud's statistics, read back from the
    training-mode update (new = m * old + (1 - m) * cloud, from old = 0)."""
    from gsj.estimators.contact_graspnet.estimator import network_fn
    from gsj.models.cgn import BN_MOMENTUM

    cfg = tiny_cfg()
    model, _, state = _fresh(cfg)
    mcfg = cgn.model_config(cfg)
    pts = box_source(cfg).example(0, np.random.default_rng(0))["points"]
    v = {"params": state["params"], "batch_stats": state["batch_stats"]}
    cloud, running = network_fn(mcfg, "cloud"), network_fn(mcfg, "running")
    zero = jax.tree_util.tree_map(jnp.zeros_like, v["batch_stats"])
    no_drop = model.clone(head_dropout=(0.0,) * 4)
    _, upd = no_drop.apply(dict(v, batch_stats=zero), pts, cgn.group_points(pts, mcfg, 0), train=True,
                           mutable=["batch_stats"])
    own = jax.tree_util.tree_map(lambda x: x / (1.0 - BN_MOMENTUM), upd["batch_stats"])
    garbage = jax.tree_util.tree_map(lambda x: x * 3.0 + 1.0, v["batch_stats"])
    want = running(dict(v, batch_stats=own), pts, 0)
    for stats in (v["batch_stats"], garbage):
        got = cloud(dict(v, batch_stats=stats), pts, 0)
        for k in ("logits", "width_raw", "baseline", "approach"):
            np.testing.assert_allclose(np.asarray(got[k]), np.asarray(want[k]), rtol=0, atol=5e-3, err_msg=k)
    # the initial running averages (mean 0, var 1) are not the cloud's: the running network differs
    assert np.abs(np.asarray(running(v, pts, 0)["logits"]) - np.asarray(want["logits"])).max() > 0.1


@pytest.mark.slow   # ~115 s on 2 idle cores (make test-slow; the skeleton's own jit = pmap / resume tests stay in make test)
def test_jit_and_pmap_steps_agree_on_2_devices():
    """Two clouds, one per device under pmap, with dropout and per-cloud BatchNorm statistics:
    the same losses over 3 steps and the same state after the first (1e-4 relative)."""
    assert jax.device_count() >= 2
    cfg = tiny_cfg()
    model, tx, state0 = _fresh(cfg)
    src = box_source(cfg, seeds=(0, 1))
    batches = [cgn.step_batch(src, s, 2, 0) for s in range(3)]
    devices = jax.devices()[:2]

    def run(mode):
        p = loop.Parallel(mode, devices)
        fn = p.train_step(cgn.make_train_step(model, tx, cgn.loss_settings(cfg),
                                              axis_name="data" if mode == "pmap" else None))
        state, out, first = p.put_state(state0), [], None
        for b in batches:
            state, m = fn(state, p.put_batch(b))
            out.append(float(p.scalars(m)["loss"]))
            first = jax.device_get(p.host_state(state)) if first is None else first
        return first, out

    # The state after one step (later steps: Adam's g / sqrt(v) turns rounding-level differences of
    # near-zero gradients into lr-sized ones) at 1e-4 relative (the width term in cm^2 makes the
    # gradients up to ~10: summed in another order, one Adam moment of 64 differed by 2.4e-5
    # relative; a missing pmean would halve them); the losses of the first two steps at 1e-5, the
    # third at 1e-3 (measured: 1e-4 apart, a width head in cm has 100x smaller gradients).
    (sj, lj), (sp, lp) = run("jit"), run("pmap")
    np.testing.assert_allclose(lj[:2], lp[:2], rtol=1e-5)
    np.testing.assert_allclose(lj[2], lp[2], rtol=1e-3)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(sj), jax.tree_util.tree_leaves(sp)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5, err_msg=jax.tree_util.keystr(path))
    k0 = np.asarray(state0["params"]["head_0_conv_1"]["kernel"])
    assert np.abs(np.asarray(sj["params"]["head_0_conv_1"]["kernel"]) - k0).max() > 1e-4   # the steps moved it
    s0 = np.asarray(state0["batch_stats"]["fp_2"]["bn_0"]["mean"])
    assert np.abs(np.asarray(sj["batch_stats"]["fp_2"]["bn_0"]["mean"]) - s0).max() > 1e-6  # running stats updated


# ----------------------------------------------------------------------------- the loop

def _run(cfg, workdir, src, logs=None):
    return cgn.train(cfg, workdir, sources=(src, None), log=(logs.append if logs is not None else lambda s: None))


@pytest.mark.slow
def test_a_tiny_model_overfits_one_scene(tmp_path):
    """400 steps on the box scene (no dropout, lr 3e-3; each step sees the points in a new order):
    on a training cloud, the 10 most confident contacts lie within 5 mm of true contacts and
    predict their baselines and widths. Issue-27 recipe with two non-preset keys, each measured
    here: loss.adds_negatives 'nearest_positive' (with 'none' one of the 10 lay 7.6 cm off: no
    ADD-S term pushes a negative's confidence down) and loss.baseline 1 (NVlabs' 0, the presets':
    2 of the 10 baselines flipped, measured while the candidate branch still flipped the baseline
    target towards symmetric matches, which made 4 of 10 flip with baseline 1; not re-measured)."""
    cfg = tiny_cfg(max_steps=400, log_every_steps=100, checkpoint_every_steps=0, **{"optim.lr": 3e-3,
                                                                                    "model.head_dropout": (0, 0, 0, 0),
                                                                                    "loss.adds_negatives": "nearest_positive",
                                                                                    "loss.baseline": 1.0})
    src = box_source(cfg)
    s = _run(cfg, tmp_path, src)
    from gsj.estimators.contact_graspnet.estimator import network_fn
    ex = src.example(0, np.random.default_rng([int(cfg.seed), 1, 0]))   # step 1's cloud (the points' order)
    out = network_fn(cgn.model_config(cfg))({"params": s["params"], "batch_stats": s["batch_stats"]}, ex["points"], 0)
    top = np.argsort(-np.asarray(out["logits"]))[:10]
    centre = src.examples[0]["points"].astype(np.float64).mean(0)
    c = np.asarray(out["contacts"], np.float64)[top] + centre
    C, B, _, W, _ = box_grasps()
    d2 = ((c[:, None] - C[None]) ** 2).sum(-1)
    d, j = np.sqrt(d2.min(1)), d2.argmin(1)
    assert d.max() <= 0.005, d
    # ... with the nearest true contact's baseline (towards the other jaw) and width: a baseline
    # flipped with a width <= 0 is the same pose under the symmetric gripper (configs/cgn_train.py:
    # width_min 0, loss.baseline 1), and a head in metres learns widths slowly (width_scale 0.01).
    cos = np.sum(np.asarray(out["baseline"], np.float64)[top] * B[j], axis=1)
    assert cos.min() >= 0.9, cos
    np.testing.assert_allclose(np.asarray(out["width"], np.float64)[top], W[j], atol=0.01)


@pytest.mark.slow   # ~60 s on 2 idle cores (make test-slow; the skeleton's own jit = pmap / resume tests stay in make test)
def test_sigkill_and_resume_continues_the_same_run(tmp_path, compilation_cache):
    """The child (tests/_cgn_train_child.py) checkpoints at step 10 and blocks for good fetching the
    batch of step 14; SIGKILLed there, the resumed run logs and ends exactly as the uninterrupted one."""
    cfg = tiny_cfg(max_steps=20, log_every_steps=2, checkpoint_every_steps=10)
    src = box_source(cfg)
    a = _run(cfg, tmp_path / "a", src)
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(compilation_cache), PYTHONPATH=f"{ROOT}:{ROOT / 'tests'}",
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    marker = tmp_path / "stopped"
    cmd = [sys.executable, str(ROOT / "tests" / "_cgn_train_child.py"), str(marker), "13", "cgn-train",
           "--config", TINY, "--config.progress=false", "--config.num_devices=1", "--config.max_steps=20", "--config.log_every_steps=2",
           "--config.checkpoint_every_steps=10", "--workdir", str(tmp_path / "b")]
    _run_child_until_stopped(cmd, env, marker, tmp_path / "child.log")
    assert "saved checkpoint at step 10" in (tmp_path / "child.log").read_text()
    manager = ck.make_manager(tmp_path / "b")
    assert manager.all_steps() == [10]
    manager.close()
    logs = []
    b = _run(cfg, tmp_path / "b", src, logs)
    assert "resuming from the checkpoint at step 10" in logs
    ma = [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in tmetrics.read_metrics(tmp_path / "a")]
    mb = [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in tmetrics.read_metrics(tmp_path / "b")]
    assert [r["step"] for r in ma] == list(range(2, 21, 2)) and ma == mb
    for x, y in zip(jax.tree_util.tree_leaves((a["params"], a["batch_stats"])),
                    jax.tree_util.tree_leaves((b["params"], b["batch_stats"]))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # The export is the final state, and the estimator loads it as trained (camera frame, its size).
    from gsj.estimators.contact_graspnet.estimator import ContactGraspNetEstimator, default_settings
    s = default_settings()
    s.checkpoint = str(tmp_path / "b")
    est = ContactGraspNetEstimator(s)
    assert (est.s.frame, est.s.num_points, est.cfg.centers) == ("camera", 384, (96, 24, 8))
    # ... with the cloud's own BatchNorm statistics and the training clouds' crop (configs/cgn_train.py)
    assert (est.s.batch_norm, est.s.crop_margin_m) == ("cloud", float(cfg.data.crop_margin)) == ("cloud", 0.05)
    np.testing.assert_array_equal(np.asarray(est.variables["params"]["head_0_conv_1"]["kernel"]),
                                  np.asarray(b["params"]["head_0_conv_1"]["kernel"]))


def test_nan_loss_stops_with_one_line_and_keeps_the_good_checkpoint(tmp_path, monkeypatch):
    # the regression width head: a NaN label width is a NaN width loss at once (a NaN bin label is bin 0)
    # (one radius per level and one-layer MLPs: the policy, not the network, is under test; a
    # smaller graph compiles in 2/3 of the time)
    cfg = tiny_cfg(max_steps=6, log_every_steps=2, checkpoint_every_steps=2,
                   **{"model.width_bins": "()", "model.radii": "((0.08,), (0.12,), (0.24,))",
                      "model.mlps": "(((8, 16),), ((16,),), ((16,),))"})
    src = box_source(cfg)
    real = cgn.step_batch

    def poisoned(source, step, *a, **kw):
        b = real(source, step, *a, **kw)
        if step >= 2:   # 0-based: the 3rd step onwards
            b["width"] = np.full_like(b["width"], np.nan)
        return b
    monkeypatch.setattr(cgn, "step_batch", poisoned)
    with pytest.raises(GsjError, match=r"NaN/inf at step 3 \(the checkpoint at step 2 is kept"):
        _run(cfg, tmp_path, src)
    manager = ck.make_manager(tmp_path)
    assert manager.all_steps() == [2]
    manager.close()


def test_prefetcher_gives_every_step_in_order_at_most_workers_ahead():
    """Each step's batch once, in step order, whatever the workers' finishing order; at most
    ``workers`` steps computed ahead of the one taken; a worker's error reaches the taker."""
    import threading
    import time

    started, lock = [], threading.Lock()

    def fn(s):
        with lock:
            started.append(s)
        time.sleep(0.02 * ((7 * s) % 3))   # later steps may finish first
        if s == 9:
            raise GsjError("step 9 failed")
        return {"step": s}

    p = cgn.Prefetcher(fn, 2, 9, workers=3)
    got = []
    for _ in range(7):
        with lock:
            assert max(started) <= (got[-1] if got else 1) + 3, (started, got)
        got.append(p.take()["step"])
    assert got == list(range(2, 9)) and sorted(started) == list(range(2, 9))
    with pytest.raises(IndexError):
        p.take()
    p.close()
    p = cgn.Prefetcher(fn, 8, 10, workers=2)
    assert p.take() == {"step": 8}
    with pytest.raises(GsjError, match="step 9 failed"):
        p.take()
    p.close()


def test_input_workers_change_no_result(tmp_path, monkeypatch):
    """data.workers 3 feeds the trainer the same batches, step for step, as 1 (each batch is a
    function of its step), so it trains the same weights: the step is a pure function of (state,
    batch), which the resume tests check. The batches are taken from the family cgn-train hands the
    trainer (its threads included), from step 0 and from a resumed step 2; no step is compiled."""
    seen = {}

    def record(family, *args, **kw):
        got = []
        for start in (0, 2):
            family.batches.start(start, None)
            got.append([family.batches.take() for _ in range(4 - start)])
            family.batches.close()
        seen[family.batches.workers] = got
        return dict(state=family.state, last={}, last_eval={}, seconds=0.0, start=0)

    monkeypatch.setattr(cgn.trainer, "run", record)
    for w in (1, 3):
        cfg = tiny_cfg(max_steps=4, log_every_steps=2, checkpoint_every_steps=0, **{"data.workers": w})
        _run(cfg, tmp_path / f"w{w}", box_source(cfg, seeds=(0, 1, 2)))
    assert sorted(seen) == [1, 3]
    (one, one_resumed), (three, three_resumed) = seen[1], seen[3]
    for a, b in zip(one + one[2:], three + three_resumed):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for a, b in zip(one[2:], one_resumed):   # a resumed start gives the uninterrupted run's batches
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not np.array_equal(one[0]["points"], one[1]["points"])   # the steps' batches differ


def test_a_checkpoint_of_another_network_size_is_refused_in_one_line(tmp_path, capsys):
    """Fine-tuning (init='imported') from weights of another size: exit 2 and one line naming the key."""
    from gsj.estimators.contact_graspnet import convert
    cfg = tiny_cfg()
    model, _, state = _fresh(cfg)
    convert.save_weights(tmp_path / "cache", {"params": state["params"], "batch_stats": state["batch_stats"]},
                         {"model": model.cfg.to_dict(), "source": "test"})
    rc = main(["cgn-train", "--config", TINY, "--config.init=imported", f"--config.cache_dir={tmp_path / 'cache'}",
               "--config.model.head_hidden=24", "--workdir", str(tmp_path / "w")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "another size (head_hidden 16 there, 24 in config key model.head_hidden)" in err[0]
    assert not (tmp_path / "w" / "checkpoints").exists()
    # The same weights at the right size pass the same check and are the trainer's initial state
    # (init_state is what cgn.train starts from; no training step needed, so nothing compiles).
    ok = tiny_cfg(init="imported", cache_dir=str(tmp_path / "cache"))
    logs = []
    got = cgn.init_state(ok, cgn.make_model(ok), *loop.make_optimizer(ok.optim, 1), log=logs.append)
    assert any(line.startswith("init: imported weights from") for line in logs), logs
    # ... every saved array, but the width head's last layer: the bins' logits start afresh (init_variables)
    want = {"params": dict(state["params"], head_3_conv_1=cgn.nn_dense_init(
        int(ok.model.head_hidden), len(ok.model.width_bins) - 1, int(ok.seed))), "batch_stats": state["batch_stats"]}
    saved = jax.tree_util.tree_leaves_with_path(want)
    loaded = jax.tree_util.tree_leaves_with_path({"params": got["params"], "batch_stats": got["batch_stats"]})
    assert [p for p, _ in saved] == [p for p, _ in loaded] and len(saved) > 10
    for (path, a), (_, b) in zip(saved, loaded):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=jax.tree_util.keystr(path))


def test_fine_tuning_a_trained_workdir_starts_from_every_exported_array(tmp_path, capsys):
    """init='trained' (e.g. a lower lr after a plateau): the trainer's initial state is the export
    of init_from, every array as saved (the width bins' head too: unlike init='imported' nothing is
    re-initialised); an export of another size is one line naming the key; and a workdir written
    before the key init_from existed still resumes (the key only decides the state before step 0)."""
    from gsj.train import workdir as wd
    src = tiny_cfg(seed=7)
    model, _, state = _fresh(src)
    cgn.export_weights(tmp_path / "a", src, model.cfg, state["params"], state["batch_stats"], 5)
    ok = tiny_cfg(init="trained", init_from=str(tmp_path / "a"))      # seed 0: its own init would differ
    logs = []
    got = cgn.init_state(ok, cgn.make_model(ok), *loop.make_optimizer(ok.optim, 1), log=logs.append)
    assert any(f"init: the trained weights of {tmp_path / 'a'}" in line and "step 5" in line for line in logs), logs
    saved = jax.tree_util.tree_leaves_with_path({"params": state["params"], "batch_stats": state["batch_stats"]})
    loaded = jax.tree_util.tree_leaves_with_path({"params": got["params"], "batch_stats": got["batch_stats"]})
    assert [p for p, _ in saved] == [p for p, _ in loaded] and len(saved) > 10
    for (path, a), (_, b) in zip(saved, loaded):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=jax.tree_util.keystr(path))
    own = _fresh(tiny_cfg())[2]["params"]["head_3_conv_1"]["kernel"]
    assert not np.array_equal(np.asarray(own), np.asarray(got["params"]["head_3_conv_1"]["kernel"]))
    rc = main(["cgn-train", "--config", TINY, "--config.init=trained", f"--config.init_from={tmp_path / 'a'}",
               "--config.model.head_hidden=24", "--workdir", str(tmp_path / "w")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "another size (head_hidden 16 there, 24 in config key model.head_hidden)" in err[0] and "init_from" in err[0]
    assert not (tmp_path / "w").exists()
    # a workdir of the config before init_from existed (its config.json lacks the key) resumes
    old = tmp_path / "old"
    (old / "checkpoints" / "5").mkdir(parents=True)
    text = configlib.config_to_json(tiny_cfg(init="scratch"))
    import json
    d = json.loads(text)
    d.pop("init_from")
    d["data"].pop("mirror"), d["data"].pop("roll_deg")   # nor the augmentation keys (their 0 = no augmentation)
    d["model"].pop("hypotheses"), d["loss"].pop("coverage")   # nor the hypotheses (1 = NVlabs' network)
    (old / "config.json").write_text(json.dumps(d))
    assert wd.check(old, tiny_cfg(init="scratch"), "cgn", cgn.RESUMABLE_KEYS) == "resume"
    with pytest.raises(GsjError, match=r"data.mirror: 0.0 there, 0.5 now"):
        wd.check(old, tiny_cfg(init="scratch", **{"data.mirror": 0.5}), "cgn", cgn.RESUMABLE_KEYS)
    with pytest.raises(GsjError, match=r"model.hypotheses: 1 there, 4 now"):
        wd.check(old, tiny_cfg(init="scratch", **{"model.hypotheses": 4, "loss.coverage": 1.0}), "cgn",
                 cgn.RESUMABLE_KEYS)


def _unit(v):
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


def _candidate_example(rng, m=12, k=3):
    """m prediction points with k candidate grasps each (approach perpendicular to baseline), half positive."""
    contact = (np.arange(m) % 2 == 0).astype(np.float32)
    cb = _unit(rng.normal(size=(m, k, 3)))
    ca = _unit(np.cross(cb, rng.normal(size=(m, k, 3))))
    cw = rng.uniform(0.01, 0.07, (m, k)).astype(np.float32)
    cv = (rng.random((m, k)) < 0.7) & (contact[:, None] > 0)
    cv[:, 0] = contact > 0
    return dict(points=rng.uniform(-0.1, 0.1, (m, 3)).astype(np.float32), contact=contact, baseline=cb[:, 0],
                approach=ca[:, 0], width=cw[:, 0], cand_baseline=cb, cand_approach=ca, cand_width=cw, cand_valid=cv)


def _prediction(contacts, b, a, w, logits):
    pose = np.array(build_6d_grasps(jnp.asarray(contacts), jnp.asarray(b), jnp.asarray(a), jnp.asarray(w), DEPTH))
    return dict(contacts=contacts, pose=pose, width_raw=w, baseline=pose[:, :3, 0], approach=pose[:, :3, 2], logits=logits)


@pytest.mark.parametrize("mirror,roll", [(1.0, 0.0), (0.0, 40.0), (1.0, 170.0)])
def test_an_augmented_view_keeps_every_loss_of_the_prediction_seen_alike(mirror, roll):
    """data.mirror / roll_deg: a mirrored or rolled training view with the prediction seen through
    the same map has the original's losses (ADD-S to the nearest candidate, width, baseline,
    approach, confidence), the mirror's improper map included (the rebuilt grasp frame turns proper,
    its control points are the mirror image); points map by hand (x -> -x under the mirror, norms
    kept under the roll); no draw at all when both are 0 (earlier runs' examples bit for bit)."""
    rng = np.random.default_rng(5)
    ex = _candidate_example(rng)
    m = len(ex["contact"])
    pb = _unit(rng.normal(size=(m, 3)))
    pa = _unit(np.cross(pb, rng.normal(size=(m, 3))))
    pw = rng.uniform(0.01, 0.07, m).astype(np.float32)
    logits = rng.normal(size=m).astype(np.float32)
    ex["gt_poses"] = np.array(build_6d_grasps(jnp.asarray(ex["points"]), jnp.asarray(ex["baseline"]),
                                              jnp.asarray(ex["approach"]), jnp.asarray(ex["width"]), DEPTH))
    ex["gt_valid"] = ex["contact"] > 0
    src = cgn.Augmented(cgn.ArraySource([ex]), mirror, roll)
    draw = np.random.default_rng(9)
    aug = src.example(0, draw)
    centred = cgn.ArraySource([ex]).example(0, np.random.default_rng(9))   # the same draws before the map
    g = np.linalg.lstsq(centred["points"].astype(np.float64), aug["points"].astype(np.float64), rcond=None)[0].T
    np.testing.assert_allclose(g @ g.T, np.eye(3), atol=1e-5)
    assert abs(abs(np.linalg.det(g)) - 1) < 1e-5 and (np.linalg.det(g) < 0) == (mirror == 1.0)
    np.testing.assert_allclose(g[2], [0, 0, 1], atol=1e-5)              # the optical axis stays
    if roll == 0:
        np.testing.assert_array_equal(aug["points"], centred["points"] * np.float32([-1, 1, 1]))
    else:   # the angle the example's rng gives after centre_example's permutation (and the mirror's draw)
        replay = np.random.default_rng(9)
        replay.permutation(m)
        if mirror:
            replay.random()
        t = replay.uniform(-roll, roll)
        ang = np.degrees(np.arctan2(g[1, 0], g[0, 0] * (-1 if mirror else 1)))   # g = R(t) diag(-1, 1, 1): -t
        assert ang == pytest.approx(-t if mirror else t, abs=1e-3) and abs(t) <= roll
    # adds_gt 'view': the view's grasps map to proper poses whose control points are g's image (the
    # mirror's to 2 x 6e-5 m: the fingers' control points lie that far off the gripper's y = 0 plane)
    assert np.allclose(np.linalg.det(aug["gt_poses"][:, :3, :3]), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(cl.control_points(jnp.asarray(aug["gt_poses"]))),
                               np.asarray(cl.control_points(jnp.asarray(centred["gt_poses"]))) @ g.T,
                               atol=1.3e-4 if mirror else 2e-6)
    for k in ("contact", "width", "cand_width", "cand_valid", "gt_valid"):
        np.testing.assert_array_equal(aug[k], centred[k], err_msg=k)
    kw = dict(adds_gt="candidates", gripper_depth=DEPTH, width_unit=0.01,
              weights={"confidence": 1.0, "adds": 10.0, "width": 1.0, "baseline": 1.0, "approach": 1.0})
    mp = lambda v: (v @ g.T).astype(np.float32)   # noqa: E731
    before = losses_of(_prediction(centred["points"], pb, pa, pw, logits), centred, **kw)
    after = losses_of(_prediction(aug["points"], mp(pb), mp(pa), pw, logits), aug, **kw)
    assert before[1]["adds"] > 1e-3 and before[1]["baseline"] > 1e-3
    for k, v in before[1].items():
        assert after[1][k] == pytest.approx(v, rel=1e-4, abs=1e-7), k
    assert after[0] == pytest.approx(before[0], rel=1e-4)
    # both 0: the source is the unaugmented one and draws nothing from the example's rng
    cfg = tiny_cfg()
    plain = cgn.ArraySource([ex])
    assert cgn.augmented(plain, cfg) is plain
    on = cgn.augmented(plain, tiny_cfg(**{"data.mirror": 0.25, "data.roll_deg": 7.5}))
    assert isinstance(on, cgn.Augmented) and (on.mirror, on.roll_deg, on.source) == (0.25, 7.5, plain)
    r = np.random.default_rng(4)
    assert cgn.view_transform(r, 0.0, 0.0) is None and r.random() == np.random.default_rng(4).random()


def test_bad_settings_are_one_line(tmp_path, capsys):
    for flag, want in (("--config.init=pretrained", "--config.init='pretrained': choose one of imported, scratch, trained"),
                       ("--config.init=trained", "--config.init=trained needs --config.init_from=DIR"),
                       ("--config.data.num_points=50", "fewer than the 96 centres"),
                       ("--config.loss.adds_gt=mesh", "adds_gt='mesh'"),
                       ("--config.inference.batch_norm=batch", "--config.inference.batch_norm='batch': choose one of running, cloud"),
                       ("--config.data.crop_margin=-0.01", "data.crop_margin"),
                       ("--config.data.mirror=1.5", "data.mirror"),
                       ("--config.data.roll_deg=-5", "data.roll_deg"),
                       ("--config.data.label_choice=far", "--config.data.label_choice='far': choose one of nearest, view"),
                       ("--config.loss.pose_targets=own", "--config.loss.pose_targets='own': choose one of point, matched"),
                       (("--config.loss.adds_gt=view", "--config.loss.pose_targets=matched"),
                        "needs --config.loss.adds_gt=points")):
        flags = [flag] if isinstance(flag, str) else list(flag)
        rc = main(["cgn-train", "--config", TINY, *flags, "--workdir", str(tmp_path / "w")])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and want in err[0], err
    rc = main(["cgn-train", "--config", TINY, "--config.num_devices=1", "--workdir", str(tmp_path / "w")])   # no data_root
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "data.data_root is empty" in err[0], err
    assert not (tmp_path / "w").exists()


@pytest.mark.parametrize("trainer_config", ["cgn_train.py", "graspnet6dof_train.py"])
def test_default_training_scenes_hold_out_prep_s_test_scenes(trainer_config):
    # cgn-train / g6d-train without data.train_scenes must not train on the scenes gsj prep / the
    # quality benchmarks hold out for testing: on an 8-scene world, prep's rule gives test 6-7, val 5
    from gsj.records.prep import split_scenes
    from gsj.train.cgn import training_scenes

    d = configlib.load_config(str(ROOT / "configs" / trainer_config) + ":quick").data
    assert training_scenes(d, list(range(8))) == ([0, 1, 2, 3, 4], [5], [6, 7])
    prep_cfg = configlib.load_config(str(ROOT / "configs" / "prep.py") + ":quick")
    for n in (8, 12, 24, 200):
        prep = split_scenes(dict(prep_cfg), range(n))
        assert training_scenes(d, list(range(n))) == (prep["train"], prep["val"], prep["test"]), n
    d.val_scenes = (0,)
    assert training_scenes(d, list(range(8))) == ([1, 2, 3, 4, 5], [0], [6, 7])
    d.train_scenes = (1, 2)
    assert training_scenes(d, list(range(8))) == ([1, 2], [0], [])
