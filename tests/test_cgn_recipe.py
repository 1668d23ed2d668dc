"""Contact-GraspNet's training recipe (issue 27) against known answers, without a world: NVlabs'
width bins (edges, values, the bin of a width, their cross-entropy), the jaw clearances of the
one placement, the per-point candidate ADD-S (0 at the truth, the nearest candidate, the
symmetric gripper), and that no ADD-S gradient reaches the width head (exactly 0)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gsj import configlib
from gsj.estimators.contact_graspnet import losses as cl
from gsj.estimators.contact_graspnet.placement import place_grasps
from gsj.models.cgn import NVLABS_WIDTH_BINS, build_6d_grasps, width_bin_index, width_bin_values
from gsj.train import cgn
from world_fixtures import REPO

DEPTH = 0.1034
EDGES = np.asarray(NVLABS_WIDTH_BINS)


def test_width_bins_round_trip_and_are_nvlabs():
    """A width's bin holds it (edges[b] <= w < edges[b + 1], brute force); each bin's value lies in
    its bin (the midpoint, the last bin its upper edge, as NVlabs' get_bin_vals 'max') and maps back
    to its bin; widths beyond the edges go to the end bins; the config's constants are NVlabs'."""
    rng = np.random.default_rng(0)
    w = rng.uniform(0.0, 0.08, 5000).astype(np.float32)
    b = width_bin_index(w, EDGES)
    brute = np.array([np.flatnonzero((x >= EDGES[:-1].astype(np.float32)) & (x < EDGES[1:].astype(np.float32)))[0]
                      for x in w])
    np.testing.assert_array_equal(b, brute)
    v = width_bin_values(EDGES)
    np.testing.assert_allclose(v[:-1], (EDGES[1:-1] + EDGES[:-2]) / 2, rtol=1e-6)
    assert v[-1] == np.float32(0.08) and len(v) == 10
    np.testing.assert_array_equal(width_bin_index(v, EDGES), np.arange(10))          # value -> its bin
    np.testing.assert_array_equal(width_bin_index(np.float32([-0.01, 0.08, 0.1]), EDGES), [0, 9, 9])
    np.testing.assert_array_equal(np.asarray(width_bin_index(jnp.asarray(w), EDGES)), b)   # JAX = NumPy
    inner = b < 9
    assert np.max(np.abs(v[b] - w)[inner]) <= 0.5 * np.max(np.diff(EDGES)[:-1]) + 1e-6  # at most half a bin off
    assert np.all(v[b][~inner] >= w[~inner])                                            # the last: never short
    c = configlib.load_config(str(REPO / "configs" / "cgn_train.py"))
    assert tuple(c.model.width_bins) == NVLABS_WIDTH_BINS and tuple(c.loss.bin_weights) == cl.NVLABS_BIN_WEIGHTS


def test_width_bin_loss_is_the_weighted_sigmoid_cross_entropy_of_the_one_hot_bin():
    """By hand: logits 0 everywhere cost log 2 in every bin: the loss is log 2 * mean(bin weights) per
    positive; a logit +30 at the true bin and -30 elsewhere costs ~0; negatives cost nothing."""
    wts = np.asarray(cl.NVLABS_BIN_WEIGHTS)
    width = np.array([0.012, 0.05, 0.07], np.float32)       # bins 1, 6, 8
    labels = np.array([1.0, 1.0, 0.0], np.float32)
    zero = cl.width_bin_loss(jnp.zeros((3, 10)), jnp.asarray(width), jnp.asarray(labels), EDGES, wts, 2.0)
    np.testing.assert_allclose(float(zero), np.log(2) * wts.mean(), rtol=1e-6)
    right = np.full((3, 10), -30.0, np.float32)
    right[[0, 1, 2], [1, 6, 8]] = 30.0
    assert float(cl.width_bin_loss(jnp.asarray(right), jnp.asarray(width), jnp.asarray(labels), EDGES, wts, 2.0)) < 1e-12
    wrong = np.roll(right, 1, axis=1)
    lw = float(cl.width_bin_loss(jnp.asarray(wrong), jnp.asarray(width), jnp.asarray(labels), EDGES, wts, 2.0))
    # two bins at 30 nats each (the true one, the wrongly predicted one), weighted, mean over 10 bins
    want = np.mean([30 * (wts[1] + wts[2]) / 10, 30 * (wts[6] + wts[7]) / 10])
    np.testing.assert_allclose(lw, want, rtol=1e-5)


def test_far_jaw_clearance_places_the_jaws_by_hand():
    """Contact at the origin, baseline +x, approach -z, width 4 cm, near 5 mm / far 10 mm: the
    near jaw 5 mm outside the contact (x = -5 mm), the far jaw 10 mm beyond the far contact
    (x = 50 mm): opening 55 mm centred at x = 22.5 mm; the fingertip line depth below t."""
    s = dict(depth_m=0.04, tip_offset_m=0.0, near_clearance_m=0.005, far_clearance_m=0.010, opening_m=0.0)
    R, t, op = place_grasps(np.zeros((1, 3)), np.array([[0.0, 0, -1]]), np.array([[1.0, 0, 0]]), np.array([0.04]), s)
    np.testing.assert_allclose(op, [0.055])
    np.testing.assert_allclose(t[0] + 0.04 * R[0][:, 0], [0.0225, 0, 0], atol=1e-12)
    np.testing.assert_allclose(t[0] + 0.04 * R[0][:, 0] - 0.5 * op[0] * R[0][:, 1], [-0.005, 0, 0], atol=1e-12)
    # capped at the gripper's opening, the near jaw stays at its clearance
    R, t, op = place_grasps(np.zeros((1, 3)), np.array([[0.0, 0, -1]]), np.array([[1.0, 0, 0]]), np.array([0.095]), s)
    np.testing.assert_allclose(op, [0.1])
    np.testing.assert_allclose(t[0] + 0.04 * R[0][:, 0] - 0.05 * R[0][:, 1], [-0.005, 0, 0], atol=1e-12)
    # without the two keys: the symmetric margin of the imported network's settings
    _, t2, op2 = place_grasps(np.zeros((1, 3)), np.array([[0.0, 0, -1]]), np.array([[1.0, 0, 0]]), np.array([0.04]),
                              dict(depth_m=0.04, tip_offset_m=0.0, width_margin_m=0.01, opening_m=0.0))
    np.testing.assert_allclose(op2, [0.05])
    np.testing.assert_allclose(t2[0] + 0.04 * np.array([0, 0, -1.0]), [0.02, 0, 0], atol=1e-12)


def _candidates(m=6, k=4, seed=0):
    """m points, k candidate grasps each (point 5 has none); random orthonormal frames."""
    rng = np.random.default_rng(seed)
    contacts = rng.uniform(-0.1, 0.1, (m, 3)).astype(np.float32)
    b = rng.normal(size=(m, k, 3))
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    a = rng.normal(size=(m, k, 3))
    a -= np.sum(a * b, -1, keepdims=True) * b
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    w = rng.uniform(0.01, 0.07, (m, k)).astype(np.float32)
    valid = np.ones((m, k), bool)
    valid[5] = False
    valid[0, 2:] = False
    return contacts, b.astype(np.float32), a.astype(np.float32), w, valid


def test_candidate_adds_is_zero_at_the_truth_and_the_nearest_candidate():
    """A prediction equal to one of its point's candidates (rebuilt at the point) has ADD-S exactly 0
    and matches that candidate; from the other jaw (the symmetric gripper) too; otherwise ADD-S is
    the minimum of the brute-force control-point distances over the valid candidates (and their
    symmetric grippers); a point without candidates costs 0."""
    contacts, b, a, w, valid = _candidates()
    pick = np.array([1, 3, 0, 2, 1, 0])
    rows = np.arange(6)
    pose = np.asarray(build_6d_grasps(jnp.asarray(contacts), jnp.asarray(b[rows, pick]), jnp.asarray(a[rows, pick]),
                                      jnp.asarray(w[rows, pick]), DEPTH))
    d, k, sym = cl.candidate_adds(jnp.asarray(pose), jnp.asarray(contacts), jnp.asarray(b), jnp.asarray(a),
                                  jnp.asarray(w), jnp.asarray(valid), DEPTH)
    assert np.all(np.asarray(d) == 0.0)
    np.testing.assert_array_equal(np.asarray(k)[:5], pick[:5])
    assert not np.asarray(sym)[:5].any()
    # the same grasps seen from the other jaw: contact + w b, baseline -b
    c2 = contacts + w[rows, pick][:, None] * b[rows, pick]
    pose2 = np.asarray(build_6d_grasps(jnp.asarray(c2), jnp.asarray(-b[rows, pick]), jnp.asarray(a[rows, pick]),
                                       jnp.asarray(w[rows, pick]), DEPTH))
    d2, _, sym2 = cl.candidate_adds(jnp.asarray(pose2), jnp.asarray(contacts), jnp.asarray(b), jnp.asarray(a),
                                    jnp.asarray(w), jnp.asarray(valid), DEPTH)
    np.testing.assert_allclose(np.asarray(d2)[:5], 0, atol=2e-6)
    assert np.asarray(sym2)[:5].all()
    # brute force for an arbitrary prediction
    rng = np.random.default_rng(3)
    pose3 = pose.copy()
    pose3[:, :3, 3] += rng.normal(0, 0.01, (6, 3)).astype(np.float32)
    d3, _, _ = cl.candidate_adds(jnp.asarray(pose3), jnp.asarray(contacts), jnp.asarray(b), jnp.asarray(a),
                                 jnp.asarray(w), jnp.asarray(valid), DEPTH)
    cp = np.asarray(cl.PANDA_CONTROL_POINTS, np.float64)
    cps = np.asarray(cl.PANDA_CONTROL_POINTS_SYM, np.float64)
    for i in range(6):
        P = pose3[i, :3, :3].astype(np.float64) @ cp.T + pose3[i, :3, 3:4]
        best = np.inf
        for j in np.flatnonzero(valid[i]):
            x, z = b[i, j].astype(np.float64), a[i, j].astype(np.float64)
            Rg = np.stack([x, np.cross(z, x), z], 1)
            tg = contacts[i] + w[i, j] / 2 * x - DEPTH * z
            for c in (cp, cps):
                best = min(best, np.sqrt(np.sum((P - (Rg @ c.T + tg[:, None])) ** 2)))
        np.testing.assert_allclose(float(d3[i]), 0.0 if not np.isfinite(best) else best, rtol=2e-4, atol=1e-6)


@pytest.mark.slow   # one jit of the tiny network's gradient: 90 s on this shared 2-core machine under load
def test_no_adds_gradient_reaches_the_width_head():
    """On the tiny network with the regression width head (cgn-pytorch's, whose width entered the
    ADD-S gripper pose), the gradient of the ADD-S term with respect to every parameter of the
    width head is exactly 0 while it reaches the baseline head: the width is learned only by its
    own loss. (With width bins the pose takes the argmax bin's value: no gradient by construction.)"""
    from _cgn_train_child import box_example

    cfg = configlib.load_config(str(REPO / "configs" / "cgn_train.py") + ":tiny")
    cfg.model.width_bins = ()
    cgn.check_config(cfg)
    model = cgn.make_model(cfg)
    params, stats = cgn.init_variables(cfg, model, log=lambda s: None)
    ex = cgn.centre_example(box_example(int(cfg.data.num_points), int(cfg.data.max_grasps), 0),
                            np.random.default_rng(0))
    kw = dict(cgn.loss_settings(cfg), weights={"confidence": 0, "adds": 1, "width": 0})
    one = cgn.make_example_loss(model, kw, train=True)
    ex = {k: jnp.asarray(v) for k, v in ex.items()}
    g = jax.jit(jax.grad(lambda p: one(p, stats, ex, jax.random.PRNGKey(0))[0]))(params)
    for name in ("head_3_conv_0", "head_3_bn", "head_3_conv_1"):
        for leaf in jax.tree_util.tree_leaves(g[name]):
            assert np.all(np.asarray(leaf) == 0.0), name
    assert float(jnp.abs(g["head_1_conv_1"]["kernel"]).max()) > 0
