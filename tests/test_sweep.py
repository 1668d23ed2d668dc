"""Threshold sweep: independent NumPy reference at grid points, hand-computed tables, one compile."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gsj.errors import GsjError
from gsj.eval import sweep, tables

LADDER = np.array([0.2, 0.4, 0.6, 0.8, 1.0, 1.2, -1.0], np.float32)


def random_preds(n, seed=0, continuous=False):
    rng = np.random.default_rng(seed)
    if continuous:
        fr = rng.gamma(2.0, 0.3, n).astype(np.float32)
        fr[rng.random(n) < 0.1] = np.inf
        fr[rng.random(n) < 0.05] = -1.0
    else:
        fr = rng.choice(LADDER, n)
    return dict(p=rng.random(n).astype(np.float32),
                # quantised scores so that some sit exactly on the thresholds
                s=np.round(rng.random(n) * 20).astype(np.float32) / np.float32(20),
                f=fr, c=rng.random(n) < 0.1, e=rng.random(n) < 0.05)


def numpy_point(d, ts, tm, tp, continuous=False):
    """Plain NumPy labels/predictions at one point: the paper's rule, grasp by grasp, comparing
    the stored float32 values with float32 thresholds (as training's labels do)."""
    s, p, f = d["s"], d["p"], d["f"]
    ts, tm, tp = np.float32(ts), np.float32(tm), np.float32(tp)
    eligible = s > ts
    failed = d["c"] | d["e"] | (f == -1) | (f > tm)
    over = eligible & failed
    conf = eligible & ~failed
    pred_over = p > tp
    tp_, fp = int((over & pred_over).sum()), int((conf & pred_over).sum())
    fn, tn = int((over & ~pred_over).sum()), int((conf & ~pred_over).sum())
    div = lambda a, b: a / b if b else math.nan  # noqa: E731
    return dict(n_eligible=int(eligible.sum()), n_overconfident=int(over.sum()), n_confident=int(conf.sum()),
                tp=tp_, fp=fp, fn=fn, tn=tn, accuracy=div(tp_ + tn, tp_ + fp + fn + tn),
                precision_overconfident=div(tp_, tp_ + fp), recall_overconfident=div(tp_, tp_ + fn),
                f1_overconfident=div(2 * tp_, 2 * tp_ + fp + fn),
                precision_confident=div(tn, tn + fn), recall_confident=div(tn, tn + fp),
                f1_confident=div(2 * tn, 2 * tn + fn + fp), n_remaining=tn + fn,
                remaining_confident_rate=div(tn, tn + fn), remaining_overconfident_rate=div(fn, tn + fn),
                confident_rate=div(int(conf.sum()), int(eligible.sum())))


def assert_point_matches(got, want):
    for k, v in want.items():
        if isinstance(v, int):
            assert got[k] == v, k
        elif math.isnan(v):
            assert math.isnan(got[k]), k
        else:
            assert got[k] == pytest.approx(v, rel=1e-5, abs=1e-6), k


@pytest.mark.parametrize("continuous", [False, True])
def test_sweep_equals_numpy_at_grid_points(continuous):
    d = random_preds(20000, seed=1, continuous=continuous)
    kind = "continuous" if continuous else "ladder"
    grid = sweep.sweep(d["p"], d["s"], d["f"], d["c"], d["e"], friction_kind=kind, chunk_size=4096)
    assert grid["tp"].shape == (21, 6, 101)
    assert int(grid["n_total"]) == 20000
    for ts, tm, tp in [(0.4, 0.4, 0.5), (0.0, 0.2, 0.0), (0.85, 1.2, 0.93), (1.0, 0.6, 0.37), (0.4, 0.4, 1.0)]:
        assert_point_matches(sweep.point(grid, ts, tm, tp), numpy_point(d, ts, tm, tp, continuous))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.integers(0, 300),
       # fixed grid sizes: one compile for every example
       ts=st.lists(st.sampled_from([0.0, 0.1, 0.25, 0.4, 0.55, 0.9]), min_size=3, max_size=3, unique=True),
       tp=st.lists(st.sampled_from([0.0, 0.2, 0.5, 0.7, 1.0]), min_size=3, max_size=3, unique=True))
def test_sweep_whole_grid_property(seed, n, ts, tp):
    d = random_preds(n, seed=seed)
    ts, tp, tm = sorted(ts), sorted(tp), [0.2, 0.4, 1.2]
    grid = sweep.sweep(d["p"], d["s"], d["f"], d["c"], d["e"], tau_score=ts, tau_mu=tm, tau_p=tp, chunk_size=64)
    for a in ts:
        for b in tm:
            for c in tp:
                assert_point_matches(sweep.point(grid, a, b, c), numpy_point(d, a, b, c))


# Hand-made predictions (p off the 0.01 grid except #9's 0.5). At (0.4, 0.4, p > 0.5):
#  #  est   ladder coll empty  p      label          predicted
#  0  0.90  0.2    -    -     0.105  confident      confident      TN
#  1  0.80  0.4    -    -     0.295  confident      confident      TN   (0.4 needs no more than 0.4)
#  2  0.70  0.6    -    -     0.905  overconfident  overconfident  TP
#  3  0.60  -1     -    -     0.805  overconfident  overconfident  TP
#  4  0.50  0.2    yes  -     0.205  overconfident  confident      FN
#  5  0.45  0.2    -    yes   0.705  overconfident  overconfident  TP
#  6  0.95  0.2    -    -     0.605  confident      overconfident  FP
#  7  0.35  0.2    -    -     0.105  ineligible (est not > 0.4)
#  8  0.10  1.2    -    -     0.905  ineligible
#  9  0.85  1.0    -    -     0.5    overconfident  confident      FN   (0.5 is not > 0.5)
# 10  0.41  0.8    -    -     0.955  overconfident  overconfident  TP
HAND = dict(
    s=np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.45, 0.95, 0.35, 0.1, 0.85, 0.41], np.float32),
    f=np.array([0.2, 0.4, 0.6, -1, 0.2, 0.2, 0.2, 0.2, 1.2, 1.0, 0.8], np.float32),
    c=np.array([0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], bool),
    e=np.array([0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0], bool),
    p=np.array([0.105, 0.295, 0.905, 0.805, 0.205, 0.705, 0.605, 0.105, 0.905, 0.5, 0.955], np.float32))


def hand_grid():
    h = HAND
    return sweep.sweep(h["p"], h["s"], h["f"], h["c"], h["e"])


def test_hand_made_tables_at_paper_point():
    pt = sweep.point(hand_grid(), 0.4, 0.4, 0.5)
    # Table I: 9 labelled, 6 overconfident, 3 confident
    assert (pt["n_total"], pt["n_eligible"], pt["n_overconfident"], pt["n_confident"]) == (11, 9, 6, 3)
    assert pt["confident_rate"] == pytest.approx(1 / 3)
    # Table II: TP 4, FP 1, FN 2, TN 2
    assert (pt["tp"], pt["fp"], pt["fn"], pt["tn"]) == (4, 1, 2, 2)
    assert pt["accuracy"] == pytest.approx(6 / 9)
    assert pt["precision_overconfident"] == pytest.approx(4 / 5)
    assert pt["recall_overconfident"] == pytest.approx(4 / 6)
    assert pt["f1_overconfident"] == pytest.approx(8 / 11)
    assert pt["precision_confident"] == pytest.approx(2 / 4)
    assert pt["recall_confident"] == pytest.approx(2 / 3)
    assert pt["f1_confident"] == pytest.approx(4 / 7)
    # Table III: 4 remain (2 TN + 2 FN): 50 % / 50 %
    assert pt["n_remaining"] == 4
    assert pt["remaining_confident_rate"] == pytest.approx(0.5)
    assert pt["remaining_overconfident_rate"] == pytest.approx(0.5)
    # headline: lift 0.5 / (1/3) = 1.5, 2 of 3 confident kept, 4 of 9 kept, majority = overconfident 6/9
    assert pt["lift"] == pytest.approx(1.5)
    assert pt["kept_confident_fraction"] == pytest.approx(2 / 3)
    assert pt["kept_fraction"] == pytest.approx(4 / 9)
    assert pt["majority_class"] == "overconfident" and pt["majority_accuracy"] == pytest.approx(6 / 9)
    md2 = tables.to_markdown(tables.table2(pt, "kinect"))
    assert "| ours (supervisor): overconfident | 0.67 | 0.80 | 0.67 | 0.73 |" in md2
    assert "| ours (supervisor): confident | 0.67 | 0.50 | 0.67 | 0.57 |" in md2
    assert "| paper kinect: confident | 0.82 | 0.57 | 0.61 | 0.59 |" in md2
    md3 = tables.to_markdown(tables.table3(pt, "kinect"))
    assert "| before filtering (kinect) | 9 | 66.67 | 33.33 |" in md3
    assert "| ours (supervisor) | 4 | 50.00 | 50.00 |" in md3
    assert "| paper kinect: after | 7,266 | 42.93 | 57.07 |" in md3
    csv3 = tables.to_csv(tables.table3(pt, "kinect")).splitlines()
    assert csv3[0] == "grasps,remaining grasps,overconfident %,confident %"
    assert csv3[2] == "ours (supervisor),4,50.0,50.0"


def test_hand_made_other_tau_p_and_choice():
    grid = hand_grid()
    pt = sweep.point(grid, 0.4, 0.4, 0.95)  # only #10 (0.955) predicted overconfident
    assert (pt["tp"], pt["fp"], pt["fn"], pt["tn"]) == (1, 0, 5, 3)
    assert pt["remaining_confident_rate"] == pytest.approx(3 / 8)
    # Remaining (p <= tau_p): tau_p in [0.30, 0.50) keeps #0, #4, #1 -> 2/3 confident, recall 2/3;
    # [0.11, 0.30) keeps fewer confident (recall 1/3); [0.61, 0.70] keeps 5 -> 3/5, recall 1.
    assert sweep.choose_tau_p(grid, 0.4, 0.4, min_recall_confident=0.5) == pytest.approx(0.3)
    assert sweep.choose_tau_p(grid, 0.4, 0.4, min_recall_confident=0.9) == pytest.approx(0.61)
    base = sweep.baselines(grid, 0.4, 0.4)
    assert base["all confident"]["n_remaining"] == 9
    assert base["all confident"]["remaining_confident_rate"] == pytest.approx(1 / 3)
    assert base["all confident"]["accuracy"] == pytest.approx(3 / 9)
    assert base["all overconfident"]["n_remaining"] == 0
    assert math.isnan(base["all overconfident"]["remaining_confident_rate"])
    assert base["all overconfident"]["recall_overconfident"] == pytest.approx(1.0)


def test_grid_compiles_once():
    """New N, more chunks, other data: the histogram and the grid functions trace once per grid shape."""
    grid = dict(tau_score=[0.1, 0.4, 0.7], tau_mu=[0.2, 0.4, 0.6, 1.2], tau_p=np.linspace(0, 1, 13))
    before = dict(sweep.TRACE_COUNTS)
    for n, seed in [(100, 0), (3000, 1), (10000, 2), (1, 3)]:
        d = random_preds(n, seed=seed)
        sweep.sweep(d["p"], d["s"], d["f"], d["c"], d["e"], chunk_size=2048, **grid)
    assert sweep.TRACE_COUNTS["hist_chunk"] - before.get("hist_chunk", 0) == 1
    assert sweep.TRACE_COUNTS["grid_from_hist"] - before.get("grid_from_hist", 0) == 1


def test_chunking_does_not_change_counts():
    d = random_preds(5000, seed=4)
    a = sweep.sweep(d["p"], d["s"], d["f"], d["c"], d["e"], chunk_size=5000)
    b = sweep.sweep(d["p"], d["s"], d["f"], d["c"], d["e"], chunk_size=333)
    for k in ("tp", "fp", "fn", "tn", "n_eligible", "n_confident"):
        np.testing.assert_array_equal(a[k], b[k])


def test_values_on_the_thresholds_agree_with_training_labels():
    """At values exactly on the thresholds the sweep says what training's derive_labels says."""
    from gsj.records.loader import derive_labels
    f32 = np.float32
    below = np.nextafter(f32(0.4), f32(0))
    raw = dict(est_score=np.array([0.9, 0.9, 0.4, below, 0.9, 0.9, 0.9], f32),
               min_friction_ladder=np.array([0.4, 0.6, 0.2, 0.2, 0.4, -1, 0.2], f32),
               min_friction=np.array([0.4, below, 0.1, 0.1, np.inf, 0.2, 0.2], f32),
               collision=np.array([0, 0, 0, 0, 0, 0, 1], bool), empty=np.zeros(7, bool))
    p = np.array([0.5, np.nextafter(f32(0.5), f32(1)), 0.1, 0.1, 0.9, 0.9, 0.2], f32)
    for kind, col in (("ladder", "min_friction_ladder"), ("continuous", "min_friction")):
        want = derive_labels(raw, tau_score=0.4, tau_mu=0.4, friction=kind)
        got = sweep.labels_at(raw["est_score"], raw[col], raw["collision"], raw["empty"], 0.4, 0.4, kind)
        np.testing.assert_array_equal(got, want)
        g = sweep.sweep(p, raw["est_score"], raw[col], raw["collision"], raw["empty"], tau_score=[0.4],
                        tau_mu=[0.4], tau_p=[0.5], friction_kind=kind)
        assert int(g["n_eligible"][0]) == int((want >= 0).sum())
        assert int(g["n_confident"][0, 0]) == int((want == 0).sum())
        pred = p > np.float32(0.5)  # p exactly 0.5 is not "> 0.5"; the next float32 is
        assert int(g["tp"][0, 0, 0]) == int(((want == 1) & pred).sum())
        assert int(g["fp"][0, 0, 0]) == int(((want == 0) & pred).sum())
    # a stored 0.4 equals 0.4: est_score 0.4 is not labelled, ladder / continuous 0.4 is confident
    assert derive_labels(raw, tau_score=0.4, tau_mu=0.4, friction="ladder").tolist() == [0, 1, -1, -1, 0, 1, 1]
    assert derive_labels(raw, tau_score=0.4, tau_mu=0.4, friction="continuous").tolist() == [0, 0, -1, -1, 1, 0, 1]


def test_bad_inputs():
    with pytest.raises(GsjError, match="strictly increasing"):
        sweep.sweep([0.1], [0.5], [0.2], [False], [False], tau_p=[0.5, 0.2])
    with pytest.raises(GsjError, match="p_overconfident must lie in"):
        sweep.sweep([1.5], [0.5], [0.2], [False], [False])
    with pytest.raises(GsjError, match="has 2 values"):
        sweep.sweep([0.1], [0.5, 0.6], [0.2], [False], [False])
    with pytest.raises(GsjError, match="not on the sweep grid"):
        sweep.point(hand_grid(), 0.4, 0.4, 0.505)
    with pytest.raises(GsjError, match="friction="):
        sweep.friction_of({}, "tan")


def test_cross_score_matrix_hand():
    h = HAND
    m = tables.cross_score_matrix(h["s"], h["f"], h["c"], h["e"], n_score_bins=10)
    assert m["counts"].shape == (8, 10) and int(m["counts"].sum()) == 11
    rows = list(m["row_labels"])
    assert rows[0] == "mu 0.2" and rows[-2] == "fails at 1.2" and rows[-1] == "empty / colliding"
    # mu 0.2 (not colliding/empty): #0 (0.9), #6 (0.95), #7 (0.35) -> bins 9, 9, 3 (edges belong to the right bin)
    assert m["counts"][0].tolist() == [0, 0, 0, 1, 0, 0, 0, 0, 0, 2]
    assert m["counts"][6, 6] == 1  # #3 ladder -1 at 0.6
    assert m["counts"][7].tolist() == [0, 0, 0, 0, 1, 1, 0, 0, 0, 0]  # #5 (0.45), #4 (0.5)
    assert m["counts"][5, 1] == 1  # #8 mu 1.2 at 0.1
    with pytest.raises(GsjError, match="neither -1 nor in mu_list"):
        tables.cross_score_matrix([0.5], [0.3], [False], [False])


def test_labels_at_matches_hand_table():
    h = HAND
    got = sweep.labels_at(h["s"], h["f"], h["c"], h["e"], 0.4, 0.4)
    assert got.tolist() == [0, 0, 1, 1, 1, 1, 0, -1, -1, 1, 1]
    assert sweep.labels_at([0.5], [np.inf], [False], [False], 0.4, 1.2).tolist() == [1]  # no contact


def _preds_dict(d, camera="kinect", seed=0):
    n = d["p"].shape[0]
    rng = np.random.default_rng(seed)
    return dict(p_overconfident=d["p"], est_score=d["s"], min_friction=d["f"], min_friction_ladder=d["f"],
                collision=d["c"], empty=d["e"], object_id=rng.integers(0, 5, n).astype(np.int32),
                scene=rng.integers(0, 3, n).astype(np.int32), view=rng.integers(0, 4, n).astype(np.int32),
                camera=np.asarray(camera))


def test_tau_p_is_chosen_on_validation_and_test_perturbations_do_not_move_it():
    from gsj import configlib
    from gsj.eval import reports
    cfg = configlib.load_config("configs/sweep.py")
    val = _preds_dict(random_preds(3000, seed=1))
    test = _preds_dict(random_preds(2000, seed=2), seed=3)
    s0 = reports.sweep_summary(test, cfg, choose_preds=val)
    # the choice is the one made on validation alone ...
    gval = sweep.sweep(val["p_overconfident"], val["est_score"], val["min_friction_ladder"], val["collision"],
                       val["empty"], tau_score=cfg.tau_score, tau_mu=cfg.tau_mu, tau_p=cfg.tau_p)
    want = sweep.choose_tau_p(gval, 0.4, 0.4, cfg.min_recall_confident)
    assert want is not None and s0["chosen_tau_p"] == want and s0["chosen"]["split"] == "val"
    # ... reported on test at that tau_p
    gtest = sweep.sweep(test["p_overconfident"], test["est_score"], test["min_friction_ladder"], test["collision"],
                        test["empty"], tau_score=cfg.tau_score, tau_mu=cfg.tau_mu, tau_p=cfg.tau_p)
    assert_point_matches(s0["points"]["chosen point"], {k: v for k, v in sweep.point(gtest, 0.4, 0.4, want).items()
                                                        if isinstance(v, (int, float)) and not isinstance(v, bool)})
    # the test split's own best tau_p differs (otherwise this test would prove nothing) ...
    assert sweep.choose_tau_p(gtest, 0.4, 0.4, cfg.min_recall_confident) != want
    # ... and perturbing the test predictions (p, labels, scores) leaves the choice where it was
    rng = np.random.default_rng(7)
    for _ in range(3):
        pert = dict(test)
        pert["p_overconfident"] = rng.random(2000).astype(np.float32)
        pert["collision"] = rng.random(2000) < 0.5
        pert["est_score"] = rng.random(2000).astype(np.float32)
        s1 = reports.sweep_summary(pert, cfg, choose_preds=val)
        assert s1["chosen_tau_p"] == want
    # without validation predictions there is no chosen point (never a choice on test)
    s2 = reports.sweep_summary(test, cfg, choose_preds=None)
    assert s2["chosen_tau_p"] is None and set(s2["points"]) == {"paper point"}


def test_sweep_dir_has_ap_calibration_and_the_chosen_key(tmp_path):
    from gsj import configlib
    from gsj.eval import ap, calibration, reports
    cfg = configlib.load_config("configs/sweep.py:coarse")
    val = _preds_dict(random_preds(500, seed=4))
    test = _preds_dict(random_preds(400, seed=5), seed=6)
    views = [(s, v) for s in range(3) for v in range(5)]   # view 4 of each scene has no grasps
    summ = reports.write_sweep_dir(test, tmp_path / "sweep", cfg, choose_preds=val, choose_source="val.npz",
                                   views=views)
    sj = __import__("json").loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert sj["chosen"]["tau_p"] == summ["chosen_tau_p"] and sj["chosen"]["split"] == "val"
    want = ap.graspnet_ap(test, reports.ap_filters(summ, cfg), views)
    assert sj["ap"]["num_views"] == 15
    for name, r in want["rankings"].items():
        assert sj["ap"]["rankings"][name]["ap"] == pytest.approx(r["ap"])
        assert sj["ap"]["rankings"][name]["ap_mu"]["0.4"] == pytest.approx(r["ap_mu"][0.4])
    assert set(sj["ap"]["rankings"]) == {"estimator", "re-ranked", f"filtered (argmax, p > 0.5)",
                                         f"filtered (val-chosen, p > {summ['chosen_tau_p']:g})"}
    rel = calibration.split_reliability(test)
    assert sj["calibration"]["ece"] == pytest.approx(rel["ece"]) and sj["calibration"]["n"] == rel["n"]
    for png in ("graspnet_precision_at_k.png", "reliability.png"):
        assert (tmp_path / "sweep" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "sweep" / "SUMMARY.md").read_text()
    assert "### GraspNet AP before / after the supervisor" in md and "ECE = " in md
