"""Several pose hypotheses per centre (model.hypotheses, loss.coverage): the network's rows and the
coverage term, against hand answers and a brute-force NumPy recomputation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gsj import configlib
from gsj.errors import GsjError
from gsj.estimators.contact_graspnet import losses as cl
from gsj.models.cgn import build_6d_grasps
from gsj.train import cgn
from test_cgn_recipe import DEPTH, _candidates
from world_fixtures import REPO


def _np_control_points(R, t, sym=False):
    cp = np.asarray(cl.PANDA_CONTROL_POINTS_SYM if sym else cl.PANDA_CONTROL_POINTS, np.float64)
    return np.einsum("...ij,kj->...ki", R, cp) + t[..., None, :]


def _np_candidate_points(contacts, b, a, w):
    """Control points (M, K, 5, 3) of the candidates rebuilt at the points, and of their symmetric grippers."""
    x, z = b.astype(np.float64), a.astype(np.float64)
    R = np.stack([x, np.cross(z, x), z], -1)
    t = contacts[:, None, :].astype(np.float64) + w[..., None] / 2 * x - DEPTH * z
    return _np_control_points(R, t), _np_control_points(R, t, sym=True)


def _poses(contacts, b, a, w):
    return np.asarray(build_6d_grasps(jnp.asarray(contacts), jnp.asarray(b), jnp.asarray(a), jnp.asarray(w), DEPTH))


def _coverage(pose, contacts, b, a, w, valid, h):
    rep = lambda x: jnp.asarray(np.repeat(x, h, axis=0))   # noqa: E731  (every row of a centre holds its candidates)
    d, v = cl.coverage_adds(jnp.asarray(pose), jnp.asarray(np.repeat(contacts, h, axis=0)), rep(b), rep(a), rep(w),
                            rep(valid), DEPTH, h)
    return np.asarray(d), np.asarray(v)


def test_coverage_is_zero_when_each_candidate_has_a_hypothesis_and_the_spread_when_they_collapse():
    """4 hypotheses = a centre's 4 candidates in another order: every candidate is covered (0). All 4
    hypotheses on candidate 0 (what the ADD-S term alone allows: its distance is 0 for every row):
    candidate j's coverage is its own control-point distance to candidate 0, either gripper."""
    contacts, b, a, w, valid = _candidates()
    m, k = valid.shape
    order = np.array([2, 0, 3, 1])
    rows = np.repeat(np.arange(m), k)
    spread = _poses(np.repeat(contacts, k, 0), b[rows, np.tile(order, m)], a[rows, np.tile(order, m)],
                    w[rows, np.tile(order, m)])
    d, v = _coverage(spread, contacts, b, a, w, valid, k)
    np.testing.assert_array_equal(v, valid)
    assert np.all(d == 0.0)

    collapsed = _poses(np.repeat(contacts, k, 0), b[rows, 0], a[rows, 0], w[rows, 0])
    add, _, _ = cl.candidate_adds(jnp.asarray(collapsed), jnp.asarray(np.repeat(contacts, k, 0)),
                                  *(jnp.asarray(np.repeat(x, k, 0)) for x in (b, a, w, valid)), DEPTH)
    assert np.all(np.asarray(add)[: 5 * k] == 0.0)           # the ADD-S term sees nothing wrong
    d, _ = _coverage(collapsed, contacts, b, a, w, valid, k)
    P, S = _np_candidate_points(contacts, b, a, w)
    want = np.minimum(np.sqrt(np.sum((P - P[:, :1]) ** 2, axis=(-1, -2))),
                      np.sqrt(np.sum((S - P[:, :1]) ** 2, axis=(-1, -2))))
    want = np.where(valid, want, 0.0)
    np.testing.assert_allclose(d, want, rtol=2e-4, atol=2e-6)
    assert d[1:5].max() > 0.01                                # the other three candidates are not covered


def test_coverage_is_the_brute_force_minimum_over_the_centres_hypotheses():
    """Random hypotheses (3 a centre): per candidate the minimum over ITS centre's hypotheses and
    both grippers of the control-point distance, recomputed in NumPy; never another centre's."""
    contacts, b, a, w, valid = _candidates(seed=4)
    m, k = valid.shape
    h = 3
    rng = np.random.default_rng(7)
    hb = rng.normal(size=(m * h, 3))
    hb /= np.linalg.norm(hb, axis=1, keepdims=True)
    ha = rng.normal(size=(m * h, 3))
    ha -= np.sum(ha * hb, 1, keepdims=True) * hb
    ha /= np.linalg.norm(ha, axis=1, keepdims=True)
    hc = np.repeat(contacts, h, 0) + rng.normal(0, 0.01, (m * h, 3))
    pose = _poses(hc.astype(np.float32), hb.astype(np.float32), ha.astype(np.float32),
                  rng.uniform(0.01, 0.07, m * h).astype(np.float32))
    d, _ = _coverage(pose, contacts, b, a, w, valid, h)
    P, S = _np_candidate_points(contacts, b, a, w)                       # (M, K, 5, 3)
    H = _np_control_points(pose[:, :3, :3].astype(np.float64), pose[:, :3, 3].astype(np.float64)).reshape(m, h, 5, 3)
    dist = np.minimum(np.sqrt(np.sum((H[:, :, None] - P[:, None]) ** 2, axis=(-1, -2))),
                      np.sqrt(np.sum((H[:, :, None] - S[:, None]) ** 2, axis=(-1, -2))))   # (M, H, K)
    want = np.where(valid, dist.min(axis=1), 0.0)
    np.testing.assert_allclose(d, want, rtol=2e-4, atol=2e-6)
    # the term of cgn_losses: mean over a centre's candidates, over the centres that have any
    tgt = {"contact": np.repeat(valid.any(1), h).astype(np.float32),
           "baseline": np.repeat(b[:, 0], h, 0), "approach": np.repeat(a[:, 0], h, 0), "width": np.repeat(w[:, 0], h),
           "cand_baseline": np.repeat(b, h, 0), "cand_approach": np.repeat(a, h, 0), "cand_width": np.repeat(w, h, 0),
           "cand_valid": np.repeat(valid, h, 0)}
    pred = {"logits": jnp.zeros(m * h), "pose": jnp.asarray(pose), "contacts": jnp.asarray(np.repeat(contacts, h, 0)),
            "baseline": jnp.asarray(pose[:, :3, 0]), "approach": jnp.asarray(pose[:, :3, 2]),
            "width_raw": jnp.zeros(m * h)}
    _, terms = cl.cgn_losses(pred, {kk: jnp.asarray(v) for kk, v in tgt.items()}, adds_gt="candidates",
                             gripper_depth=DEPTH, topk=8, hypotheses=h,
                             weights={"coverage": 1.0})
    has = valid.any(1)
    np.testing.assert_allclose(float(terms["coverage"]), np.mean((want.sum(1) / valid.sum(1).clip(1))[has]),
                               rtol=2e-4)


def test_hypothesis_rows_are_the_one_hypothesis_network_with_its_head_repeated():
    """A tiny network with 2 hypotheses whose last head layers hold the 1-hypothesis network's
    weights for hypothesis 0 (and others for hypothesis 1): its rows 0, 2, 4, ... are the
    1-hypothesis network's outputs exactly, rows 2m and 2m+1 share centre m's contact, and
    hypothesis 1 differs (its own head)."""
    cfg = configlib.load_config(str(REPO / "configs" / "cgn_train.py") + ":tiny")
    model1 = cgn.make_model(cfg)
    params1, stats = cgn.init_variables(cfg, model1, log=lambda s: None)
    cfg.model.hypotheses = 2
    cgn.check_config(cfg)
    model2 = cgn.make_model(cfg)
    params2, _ = cgn.init_variables(cfg, model2, log=lambda s: None)
    params = jax.tree_util.tree_map(lambda x: x, params1)
    for i in range(4):
        name = f"head_{i}_conv_1"
        k1, b1 = params1[name]["kernel"], params1[name]["bias"]
        d = k1.shape[1]
        k2, b2 = params2[name]["kernel"], params2[name]["bias"]
        params[name] = {"kernel": jnp.concatenate([k1, k2[:, d:]], 1), "bias": jnp.concatenate([b1, b2[d:]])}
    pts = jnp.asarray(np.random.default_rng(0).uniform(-0.1, 0.1, (int(cfg.data.num_points), 3)).astype(np.float32))
    groups = cgn.group_points(pts, model1.cfg, 0)
    out1 = model1.apply({"params": params1, "batch_stats": stats}, pts, groups)
    out2 = model2.apply({"params": params, "batch_stats": stats}, pts, groups)
    m = out1["logits"].shape[0]
    assert out2["logits"].shape == (2 * m,) and out2["pose"].shape == (2 * m, 4, 4)
    np.testing.assert_array_equal(np.asarray(out2["fps_index"])[0::2], np.asarray(out1["fps_index"]))
    for key in ("logits", "pose", "contacts", "width_logits"):   # a wider matmul rounds in the last bit
        np.testing.assert_allclose(np.asarray(out2[key])[0::2], np.asarray(out1[key]), rtol=1e-5, atol=1e-6,
                                   err_msg=key)
    np.testing.assert_array_equal(np.asarray(out2["contacts"])[1::2], np.asarray(out1["contacts"]))
    assert np.abs(np.asarray(out2["pose"])[1::2] - np.asarray(out1["pose"])).max() > 1e-3


def test_bad_hypotheses_settings_are_one_line_errors():
    cfg = configlib.load_config(str(REPO / "configs" / "cgn_train.py") + ":tiny")
    cfg.model.hypotheses = 0
    with pytest.raises(GsjError, match="model.hypotheses=0"):
        cgn.check_config(cfg)
    cfg.model.hypotheses = 2
    cfg.loss.coverage = 1.0
    cfg.loss.adds_gt = "points"
    with pytest.raises(GsjError, match="coverage term needs --config.loss.adds_gt=candidates"):
        cgn.check_config(cfg)
