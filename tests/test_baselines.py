"""Baselines at the supervisor's kept count (gsj.eval.baselines): hand tables, AUC, features, split discipline."""

import json
import math

import numpy as np
import pytest

from gsj.errors import GsjError
from gsj.eval import baselines as bl
from gsj.eval import tables
from gsj.grasps.array import make_grasps

# 12 grasps: 10 labelled (est_score > 0.4) and 2 not (rows 10, 11: est 0.30 and exactly 0.40).
# over = collides (overconfident); the others have ladder 0.2 (confident at tau_mu 0.4).
#        i:    0     1     2     3     4     5     6     7     8     9    10    11
EST = [0.90, 0.85, 0.80, 0.75, 0.70, 0.70, 0.60, 0.55, 0.50, 0.45, 0.30, 0.40]
P = [0.10, 0.70, 0.20, 0.30, 0.90, 0.40, 0.60, 0.80, 0.95, 0.45, 0.05, 0.00]
OVER = [0, 1, 1, 0, 1, 0, 1, 0, 1, 1, 0, 1]


def hand_preds(est=EST, p=P, over=OVER, scene=0, camera="kinect", grasp=None):
    n = len(est)
    over = np.asarray(over, bool)
    d = dict(p_overconfident=np.asarray(p, np.float32), est_score=np.asarray(est, np.float32),
             min_friction=np.full(n, 0.2, np.float32), min_friction_ladder=np.full(n, 0.2, np.float32),
             collision=over, empty=np.zeros(n, bool), object_id=np.zeros(n, np.int32),
             scene=np.full(n, scene, np.int32), view=np.arange(n, dtype=np.int32), camera=np.asarray(camera))
    if grasp is not None:
        d["grasp"] = np.asarray(grasp, np.float32)
    return d


def test_equal_kept_count_equals_the_hand_table():
    res = bl.baseline_summary(hand_preds(), {"paper point": 0.5, "chosen point": 0.3}, tau_score=0.4, tau_mu=0.4)
    assert res["n_labelled"] == 10 and res["fits"] == {} and "no train predictions" in res["notes"][0]
    # p <= 0.5 among the labelled: rows 0 (0.10), 2 (0.20), 3 (0.30), 5 (0.40), 9 (0.45) -> k = 5, confident 0, 3, 5
    pp = res["points"]["paper point"]
    assert pp["k"] == 5 and pp["n_confident"] == 4 and pp["confident_before"] == pytest.approx(0.4)
    sup = pp["rows"]["supervisor"]
    assert (sup["kept"], sup["kept_confident_count"]) == (5, 3)
    assert sup["confident_after"] == pytest.approx(0.6) and sup["lift"] == pytest.approx(1.5)
    assert sup["kept_confident"] == pytest.approx(0.75)
    # est score keeps its 5 highest: 0, 1, 2, 3 and, of the tied 0.70s (rows 4 and 5), row 4 (the earlier one)
    # -> confident 0, 3: 2 of 5 (row 5 instead would give 3 of 5)
    est = pp["rows"][bl.EST_SCORE]
    assert (est["kept"], est["kept_confident_count"]) == (5, 2)
    assert est["confident_after"] == pytest.approx(0.4) and est["lift"] == pytest.approx(1.0)
    assert est["kept_confident"] == pytest.approx(0.5)
    # tau_p 0.3: the supervisor keeps 0, 2, 3 (2 confident of 3); est score keeps 0, 1, 2 (1 of 3)
    cp = res["points"]["chosen point"]
    assert cp["k"] == 3
    assert cp["rows"]["supervisor"]["confident_after"] == pytest.approx(2 / 3)
    assert cp["rows"][bl.EST_SCORE]["confident_after"] == pytest.approx(1 / 3)
    v = pp["versus"]
    assert v["best"] == bl.EST_SCORE and v["lift_gain"] == pytest.approx(0.5) and v["beats_classifiers"] is None
    # the AUCs of the hand count below
    assert sup["auc"] == pytest.approx(18 / 24) and est["auc"] == pytest.approx(15.5 / 24)


def test_keep_lowest_breaks_ties_by_position():
    assert np.flatnonzero(bl.keep_lowest([0.5, 0.2, 0.5, 0.5, 0.1], 3)).tolist() == [0, 1, 4]
    assert not bl.keep_lowest([1.0, 2.0], 0).any() and bl.keep_lowest([1.0, 2.0], 2).all()
    with pytest.raises(GsjError, match="cannot keep 3 of 2"):
        bl.keep_lowest([1.0, 2.0], 3)


def test_auc_equals_a_hand_count_and_sklearn():
    from sklearn.metrics import roc_auc_score
    # labelled rows of the hand table: positives (over) p 0.7, 0.2, 0.9, 0.6, 0.95, 0.45; negatives 0.1, 0.3,
    # 0.4, 0.8. Pairs positive > negative: 3 + 1 + 4 + 3 + 4 + 3 = 18 of 24.
    y, p = np.asarray(OVER[:10], bool), np.asarray(P[:10])
    assert bl.roc_auc(y, p) == pytest.approx(18 / 24)
    # risk -est: pairs with est(pos) < est(neg): 1 + 1 + (2 + a tie 0.5) + 3 + 4 + 4 = 15.5 of 24
    assert bl.roc_auc(y, -np.asarray(EST[:10])) == pytest.approx(15.5 / 24)
    rng = np.random.default_rng(0)
    for _ in range(5):
        yy = rng.random(300) < 0.3
        ss = np.round(rng.random(300) * 10) / 10   # many ties
        assert bl.roc_auc(yy, ss) == pytest.approx(roc_auc_score(yy, ss), abs=1e-12)
    assert math.isnan(bl.roc_auc([True, True], [0.1, 0.2]))


def hand_rows():
    """Two grasps: A at (0, 0, 0.5) approaching along the view ray; B at (0.3, 0, 0.4), approach x."""
    R_a = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])   # columns: approach +z, closing +y
    R_b = np.eye(3)
    return make_grasps(np.stack([R_a, R_b]), [[0, 0, 0.5], [0.3, 0, 0.4]], [0.06, 0.08], depths=[0.02, 0.03],
                       scores=[0.7, 0.6])


def test_features_equal_a_hand_computation():
    g = hand_rows()
    # camera 1 m above the table looking straight down (table z up): a point at camera depth z is 1 - z high
    T = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]])
    X = bl.grasp_features(g, [0.7, 0.6], np.stack([T, T]))
    want = [[0.7, 0.06, 0.02, 0.5, 1.0, 0.5],    # |t| = 0.5, approach . ray = 1, height 1 - 0.5
            [0.6, 0.08, 0.03, 0.5, 0.6, 0.6]]    # |t| = 0.5, ray (0.6, 0, 0.8), approach (1, 0, 0); 1 - 0.4
    np.testing.assert_allclose(X, want, atol=1e-6)
    assert bl.grasp_features(g, [0.7, 0.6]).shape == (2, 5)     # no poses: no height column
    assert len(bl.FEATURES) == 6


def _split(n, seed, scene, wide_is_over):
    """Random grasps whose width alone tells the label: wide = overconfident (or the reverse)."""
    rng = np.random.default_rng(seed)
    width = rng.uniform(0.01, 0.09, n)
    over = (width > 0.05) == wide_is_over
    flip = rng.random(n) < 0.1
    over = over ^ flip
    g = make_grasps(np.broadcast_to(np.eye(3), (n, 3, 3)), np.column_stack([rng.normal(0, .1, n),
                    rng.normal(0, .1, n), rng.uniform(0.4, 0.8, n)]), width, scores=0.8)
    return hand_preds(est=rng.uniform(0.45, 1.0, n), p=rng.random(n), over=over, scene=scene, grasp=g)


def test_fitted_on_train_chosen_on_val_never_on_test():
    train, val = _split(400, 1, 0, True), _split(200, 2, 1, True)
    test = _split(200, 3, 2, False)                   # the reverse relation on test
    res = bl.baseline_summary(test, {"paper point": 0.5}, tau_score=0.4, tau_mu=0.4, train=train, val=val,
                              grid={bl.LOGISTIC: [dict(C=0.01), dict(C=1.0)],
                                    bl.TREES: [dict(max_depth=2, max_iter=20, learning_rate=0.1)]})
    assert res["features"] == list(bl.FEATURES[:5])
    for kind in bl.CLASSIFIERS:
        # fitted on train, the relation is reversed on test: AUC far below 0.5 (fitted on test: far above)
        assert res["auc"][f"{kind} (5 numbers)"] < 0.25, kind
        info = res["fits"][kind]
        assert info["n_train"] == 400 and info["n_val"] == 200
        # the choice is the grid point of the largest val AUC
        assert info["val_auc"] == max(t["val_auc"] for t in info["grid"]) and info["val_auc"] > 0.75
    # the grasps of test in the fit or the choice split: refused
    with pytest.raises(GsjError, match="also in the train split"):
        bl.baseline_summary(test, {"paper point": 0.5}, tau_score=0.4, tau_mu=0.4, train=test, val=val)
    with pytest.raises(GsjError, match="also in the val split"):
        bl.baseline_summary(test, {"paper point": 0.5}, tau_score=0.4, tau_mu=0.4, train=train, val=test)
    # a supervisor variant must hold the same grasps
    other = dict(test, est_score=test["est_score"][::-1].copy())
    with pytest.raises(GsjError, match="est_score differs"):
        bl.baseline_summary(test, {"paper point": 0.5}, tau_score=0.4, tau_mu=0.4, compare={"points": other})


def test_view_bootstrap_gain_equals_the_hand_resamples():
    # 3 views (grasps 0-1, 2-3, 4); set a keeps 0, 2, 3 (all confident), set b keeps 0, 1, 3, 4 (2 confident)
    view, over = [0, 0, 1, 1, 2], np.array([0, 1, 0, 0, 1], bool)
    a, b = np.array([1, 0, 1, 1, 0], bool), np.array([1, 1, 0, 1, 1], bool)
    W = [[1, 1, 1], [3, 0, 0], [0, 0, 3], [0, 3, 0], [2, 1, 0]]
    # per resample a - b: 1 - 2/4; 1 - 1/2; a keeps nothing (left out); 1 - 1; (2+2)/(2+2) - (2+1)/(4+1)
    g = bl.view_bootstrap_gain(view, over, a, b, weights=W)
    assert g["gain"] == pytest.approx(0.5) and g["n_boot"] == 4 and g["n_views"] == 3
    assert g["share_not_ahead"] == pytest.approx(0.25)
    assert g["lo"] == pytest.approx(np.percentile([0.5, 0.5, 0.0, 0.4], 2.5)) == pytest.approx(0.03)
    assert g["hi"] == pytest.approx(0.5)
    # seeded draws: reproducible, V views each; one view: no spread
    g1, g2 = bl.view_bootstrap_gain(view, over, a, b, seed=3), bl.view_bootstrap_gain(view, over, a, b, seed=3)
    assert g1 == g2 and g1["n_boot"] <= bl.BOOT_RESAMPLES
    one = bl.view_bootstrap_gain([0] * 5, over, a, b, n_boot=50)
    assert one["lo"] == one["hi"] == pytest.approx(one["gain"]) == pytest.approx(0.5)
    with pytest.raises(GsjError, match="weights must be"):
        bl.view_bootstrap_gain(view, over, a, b, weights=[[1, 1]])


def test_gain_text_says_what_is_missing():
    assert tables.gain_text(None) == "" and tables.gain_text({}) == ""
    assert tables.gain_text(dict(gain=0.124, lo=0.052, hi=0.197)) == "+12.4 [+5.2, +19.7]"
    assert tables.gain_text(dict(gain=None, lo=None, hi=None)) == "n/a"       # as sweep.json stores NaN
    assert tables.gain_text(dict(gain=-0.05, lo=None, hi=None)) == "-5.0 [no resample kept a grasp of both]"


def test_summary_rows_carry_the_supervisors_gain_per_filter():
    res = bl.baseline_summary(hand_preds(), {"paper point": 0.5}, tau_score=0.4, tau_mu=0.4)
    est = res["points"]["paper point"]["rows"][bl.EST_SCORE]
    # the hand table above: the supervisor keeps 60% confident, est score 40%; one grasp per view here
    assert est["supervisor_gain"]["gain"] == pytest.approx(0.2) and est["supervisor_gain"]["n_views"] == 10
    assert est["supervisor_gain"]["lo"] <= 0.2 <= est["supervisor_gain"]["hi"]
    assert "supervisor_gain" not in res["points"]["paper point"]["rows"]["supervisor"]


def test_auc_by_failure_kind_equals_the_hand_count():
    # rows 0-1 confident, 2-3 collide, 4-5 collision-free but need friction 0.8 (> tau_mu 0.4); all labelled
    d = hand_preds(est=[0.9] * 6, p=[0.1, 0.6, 0.9, 0.3, 0.5, 0.2], over=[0, 0, 1, 1, 0, 0])
    d["min_friction"] = d["min_friction_ladder"] = np.array([0.2, 0.2, 0.2, 0.2, 0.8, 0.8], np.float32)
    res = bl.baseline_summary(d, {"paper point": 0.5}, tau_score=0.4, tau_mu=0.4)
    sup = "supervisor"
    # collision: 0.9 beats 0.1 and 0.6, 0.3 beats 0.1 -> 3 of 4 pairs; friction: 0.5 and 0.2 beat only 0.1 -> 2 of 4
    assert res["auc_by_failure"]["collision or empty"][sup] == pytest.approx(3 / 4)
    assert res["auc_by_failure"]["friction only"][sup] == pytest.approx(2 / 4)
    assert res["auc"][sup] == pytest.approx(5 / 8)
    assert res["share_by_failure"] == pytest.approx({"collision or empty": 2 / 6, "friction only": 2 / 6})
    md = tables.to_markdown(tables.failure_auc_table(res, "kinect"))
    assert "| supervisor | 0.625 | 0.750 | 0.500 |" in md and "collision or empty 33.3%" in md


def test_the_table_lists_every_row_and_says_when_the_supervisor_loses():
    train, val, test = _split(300, 4, 0, True), _split(150, 5, 1, True), _split(150, 6, 2, True)
    variant = dict(test, p_overconfident=np.random.default_rng(9).random(150).astype(np.float32))
    res = bl.baseline_summary(test, {"paper point": 0.5, "chosen point": 0.4}, tau_score=0.4, tau_mu=0.4,
                              train=train, val=val, compare={"points": variant},
                              grid={bl.LOGISTIC: [dict(C=1.0)],
                                    bl.TREES: [dict(max_depth=2, max_iter=20, learning_rate=0.1)]})
    res = json.loads(json.dumps(res, default=float))   # as sweep.json holds it
    md = tables.to_markdown(tables.baseline_table(res, "kinect"))
    names = ["supervisor", "supervisor (points)", "logistic regression (5 numbers)",
             "gradient-boosted trees (5 numbers)", bl.EST_SCORE]
    for point in ("the paper's rule (argmax), p > 0.5", "validation-chosen tau_p, p > 0.4"):
        rows = [line for line in md.splitlines() if line.startswith(f"| {point} |")]
        assert [r.split("|")[2].strip() for r in rows] == names
    # the supervisor's p here is noise, the classifiers see the width: it loses, and the verdict says so
    verdict = tables.baseline_verdict(res)
    assert len(verdict) == 2 and all("does NOT beat" in line for line in verdict)
    # the margin column: blank for the supervisor, the gain in points with its view-bootstrap interval otherwise
    pp = res["points"]["paper point"]
    for line in [r for r in md.splitlines() if r.startswith("| the paper's rule (argmax), p > 0.5 |")]:
        fname, cell = line.split("|")[2].strip(), line.split("|")[10].strip()
        g = pp["rows"][fname].get("supervisor_gain")
        assert cell == ("" if fname == "supervisor" else f"{100 * g['gain']:+.1f} [{100 * g['lo']:+.1f}, {100 * g['hi']:+.1f}]")
    best = pp["rows"][pp["versus"]["best"]]["supervisor_gain"]
    assert f"Resampling the {best['n_views']} test views" in verdict[0]
    assert verdict[0].endswith("cannot tell the two apart.") == (best["lo"] <= 0 <= best["hi"])


def test_table_poses_and_the_height_column_come_from_the_data_root(tmp_path):
    from gsj import configlib
    from gsj.eval import reports
    # scene 0: view 0 at 1 m above the table looking down; view 1 the same camera 0.2 m further from the table
    down = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]])
    back = np.eye(4)
    back[2, 3] = -0.2                          # view 1's camera in view 0's frame: 0.2 m behind (camera z)
    for scene in (0, 1, 2):
        cdir = tmp_path / "scenes" / f"scene_{scene:04d}" / "kinect"
        cdir.mkdir(parents=True)
        np.save(cdir / "camera_poses.npy", np.stack([np.eye(4), back]))
        np.save(cdir / "cam0_wrt_table.npy", down)
    g = hand_rows()
    preds = hand_preds(est=[0.7, 0.6], p=[0.1, 0.9], over=[0, 1], grasp=g)
    preds["view"] = np.array([1, 0], np.int32)
    T = reports.table_poses(tmp_path, "kinect", preds)
    # row A (z 0.5 in view 1, whose camera is 1.2 m high): 0.7 m; row B (z 0.4 in view 0): 0.6 m
    X = bl.grasp_features(g, preds["est_score"], T)
    np.testing.assert_allclose(X[:, 5], [0.7, 0.6], atol=1e-6)
    with pytest.raises(GsjError, match="camera_poses.npy has no pose for view 5"):
        reports.table_poses(tmp_path, "kinect", dict(preds, view=np.array([5, 0], np.int32)))
    # through the sweep's glue: 6 numbers with the data root, 5 and a note without it or with height=false
    train, val, test = (dict(_split(n, s, sc, True), view=np.zeros(n, np.int32)) for n, s, sc in
                        ((200, 7, 0), (100, 8, 1), (100, 9, 2)))
    cfg = configlib.load_config("configs/sweep.py")
    with cfg.unlocked():
        cfg.baselines.trees_max_depth, cfg.baselines.trees_max_iter, cfg.baselines.logistic_C = (2,), (20,), (1.0,)
    pts = {"paper point": dict(tau_p=0.5)}
    res = reports.baseline_filters(test, cfg, pts, fit_preds=train, choose_preds=val, data_root=tmp_path)
    assert res["features"] == list(bl.FEATURES) and not res["notes"]
    res = reports.baseline_filters(test, cfg, pts, fit_preds=train, choose_preds=val)
    assert len(res["features"]) == 5 and "no data root" in res["notes"][0]
    with cfg.unlocked():
        cfg.baselines.height = False
    res = reports.baseline_filters(test, cfg, pts, fit_preds=train, choose_preds=val, data_root=tmp_path)
    assert len(res["features"]) == 5 and "height=false" in res["notes"][0]
