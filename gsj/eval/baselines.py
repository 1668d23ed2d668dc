"""Simpler filters than the supervisor, each keeping the supervisor's own number of grasps (issue 30, item 3).

Does the supervisor earn its cost? At an operating point (tau_score, tau_mu, tau_p) the
supervisor keeps k of the n labelled (eligible) test grasps: those it predicts confident
(p_overconfident <= tau_p, float32, as ``gsj.eval.sweep`` compares). Every baseline ranks the
same n grasps by its own risk of "overconfident" and keeps ITS k lowest-risk ones; ties in the
risk are broken by the grasp's position in the test predictions file (the earlier one is kept),
so the kept set is deterministic. Per filter: confident rate after filtering, lift (after /
before), kept confident (confident grasps kept / confident grasps = recall) and the ROC AUC
of the risk for "overconfident" over the same n grasps (``roc_auc``: rank-based, ties averaged).

The filters:
  (a) "est score": the estimator's own score, a higher threshold (risk = -est_score);
  (b) logistic regression and gradient-boosted trees (scikit-learn) on the grasp's own numbers
      (``grasp_features``): est score, width, depth, distance to the camera, cos of the angle
      between the approach axis and the view ray, and -- when the camera's pose in the table
      frame is known (GraspNet-1Billion's camera_poses.npy / cam0_wrt_table.npy: a calibration,
      not a label) -- the grasp point's height above the table. Standardised; fitted on the
      labelled grasps of the TRAIN split; the hyper-parameters of a small grid chosen by ROC AUC
      on the VAL split (the first of equal AUCs, in grid order); seeded. No grasp of the reported
      split may be in the fit or choice split (``require_disjoint``);
  (c) other supervisors' p_overconfident on the same test grasps (e.g. ``model.mode=points`` /
      ``depth`` runs), when given.

How sure is a difference on so few test grasps? Per operating point and other filter, the
supervisor's confident-after minus that filter's, with a 95% interval from resampling the test
VIEWS with replacement (``view_bootstrap_gain``: the kept sets stay as chosen on the whole test
split; a view's grasps are resampled together, as neighbouring grasps of one view are not
independent) and the share of resamples in which the supervisor does not come out ahead.

Pure and numeric: arrays in, dicts of Python numbers out (``baseline_summary``); files are read
at the edges (``gsj.eval.reports``).
"""

from __future__ import annotations

import math

import numpy as np
from threadpoolctl import threadpool_limits

from gsj.errors import require
from gsj.eval import sweep
from gsj.grasps.array import DEPTH, WIDTH, grasp_rotations, grasp_translations

FEATURES = ("est_score", "width", "depth", "camera_distance", "approach_cos_view_ray", "height_above_table")
SUPERVISOR = "supervisor"
EST_SCORE = "est score (higher threshold)"
LOGISTIC = "logistic regression"
TREES = "gradient-boosted trees"
CLASSIFIERS = (LOGISTIC, TREES)
DEFAULT_GRID = {LOGISTIC: [dict(C=c) for c in (0.01, 0.1, 1.0, 10.0)],
                TREES: [dict(max_depth=d, max_iter=m, learning_rate=0.1) for d in (2, 3, 5) for m in (50, 200)]}


def grasp_features(grasp, est_score, T_table_cam=None) -> np.ndarray:
    """(N, 5) or (N, 6) float64 features of graspnetAPI rows in the camera frame (order: ``FEATURES``).

    grasp: (N, 17) rows [score, width, height, depth, R (row-major), t, object_id]; est_score:
    (N,) the estimator's score; T_table_cam: (N, 4, 4) each grasp's camera pose in the table frame
    (table z up, surface z = 0) or None (no height column). camera_distance = |t| (m);
    approach_cos_view_ray = R[:, :, 0] . t / |t| (R's first column is graspnetAPI's approach axis;
    1 = approaching along the view ray, away from the camera); height_above_table = z of t in the
    table frame.
    """
    g = np.asarray(grasp)
    require(g.ndim == 2 and g.shape[1] == 17, f"grasp rows must have shape (N, 17), got {g.shape}")
    n = g.shape[0]
    s = np.asarray(est_score, np.float64).reshape(-1)
    require(s.shape[0] == n, f"est_score has {s.shape[0]} values for {n} grasp rows")
    t = grasp_translations(g)
    dist = np.linalg.norm(t, axis=1)
    require(bool(np.all(dist > 0)), "a grasp point sits at the camera centre (|t| = 0): not a camera-frame grasp")
    approach = grasp_rotations(g)[:, :, 0]
    cos = np.einsum("ij,ij->i", approach, t) / (dist * np.linalg.norm(approach, axis=1))
    cols = [s, g[:, WIDTH].astype(np.float64), g[:, DEPTH].astype(np.float64), dist, cos]
    if T_table_cam is not None:
        T = np.asarray(T_table_cam, np.float64)
        require(T.shape == (n, 4, 4), f"T_table_cam must have shape ({n}, 4, 4), got {T.shape}")
        cols.append(np.einsum("ij,ij->i", T[:, 2, :3], t) + T[:, 2, 3])
    return np.stack(cols, 1)


def roc_auc(is_positive, score) -> float:
    """ROC AUC of ``score`` for the positive class: P(score of a positive > of a negative), ties 1/2.

    Rank-based (Mann-Whitney U with average ranks of tied scores); NaN when a class is absent.
    """
    y = np.asarray(is_positive, bool).reshape(-1)
    s = np.asarray(score, np.float64).reshape(-1)
    require(y.shape == s.shape, f"roc_auc: {y.shape[0]} labels but {s.shape[0]} scores")
    require(bool(np.all(np.isfinite(s))), "roc_auc: scores must be finite")
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    _, inv, counts = np.unique(s, return_inverse=True, return_counts=True)
    ends = np.cumsum(counts)
    ranks = ((ends - counts + 1 + ends) / 2.0)[inv.reshape(-1)]
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def keep_lowest(risk, k: int) -> np.ndarray:
    """(n,) bool: the k grasps of lowest risk; equal risks: the earlier position first."""
    r = np.asarray(risk, np.float64).reshape(-1)
    require(0 <= int(k) <= r.size, f"keep_lowest: cannot keep {k} of {r.size} grasps")
    require(bool(np.all(np.isfinite(r))), "keep_lowest: risks must be finite")
    order = np.lexsort((np.arange(r.size), r))
    kept = np.zeros(r.size, bool)
    kept[order[:int(k)]] = True
    return kept


def kept_figures(overconfident, kept) -> dict:
    """Figures of one kept set over the labelled grasps: kept, confident after, lift, kept confident."""
    over = np.asarray(overconfident, bool)
    kept = np.asarray(kept, bool)
    n, k = over.size, int(kept.sum())
    n_conf = int((~over).sum())
    k_conf = int((kept & ~over).sum())
    before = n_conf / n if n else math.nan
    after = k_conf / k if k else math.nan
    return dict(n_labelled=n, n_confident=n_conf, kept=k, kept_confident_count=k_conf, confident_before=before,
                confident_after=after, lift=after / before if k and n_conf else math.nan,
                kept_confident=k_conf / n_conf if n_conf else math.nan)


BOOT_RESAMPLES = 2000


def view_resamples(n_views: int, n_boot: int = BOOT_RESAMPLES, seed: int = 0) -> np.ndarray:
    """(n_boot, n_views) how often each view is drawn: n_boot seeded multinomial draws of n_views of n_views."""
    return np.random.default_rng(seed).multinomial(n_views, np.full(n_views, 1.0 / max(n_views, 1)), size=int(n_boot))


def view_bootstrap_gain(view_index, overconfident, kept_a, kept_b, *, n_boot: int = BOOT_RESAMPLES,
                        seed: int = 0, weights=None) -> dict:
    """Confident-after of kept set a minus that of kept set b, over resamples of the views.

    view_index: (n,) int, the view (0..V-1) of each labelled grasp; overconfident, kept_a, kept_b:
    (n,) bool. weights: (B, V) how often each view is drawn in each resample (None: ``n_boot``
    multinomial draws of V views out of V, seeded). A resample's confident-after of a set is the
    weighted confident kept count over the weighted kept count (resamples where a set keeps nothing
    are left out). Returns dict(gain (on the views as they are), lo, hi (2.5 / 97.5 percentiles),
    share_not_ahead (the share of resamples with gain <= 0), n_boot (resamples used), n_views).
    """
    v = np.asarray(view_index, np.int64).reshape(-1)
    over = np.asarray(overconfident, bool).reshape(-1)
    ka, kb = np.asarray(kept_a, bool).reshape(-1), np.asarray(kept_b, bool).reshape(-1)
    require(v.size == over.size == ka.size == kb.size, "view_bootstrap_gain: arrays of different lengths")
    n_views = int(v.max()) + 1 if v.size else 0
    conf = ~over
    per = np.stack([np.bincount(v, w, minlength=n_views) for w in (ka & conf, ka, kb & conf, kb)]).astype(np.float64)
    W = view_resamples(n_views, n_boot, seed) if weights is None else np.asarray(weights, np.float64)
    require(W.ndim == 2 and W.shape[1] == n_views, f"view_bootstrap_gain: weights must be (B, {n_views})")
    ca, na, cb, nb = (W @ per.T).T
    with np.errstate(invalid="ignore", divide="ignore"):
        g = ca / na - cb / nb
    g = g[np.isfinite(g)]
    gain = (per[0].sum() / per[1].sum() - per[2].sum() / per[3].sum()) if per[1].sum() and per[3].sum() else math.nan
    if g.size == 0:
        return dict(gain=gain, lo=math.nan, hi=math.nan, share_not_ahead=math.nan, n_boot=0, n_views=n_views)
    lo, hi = np.percentile(g, [2.5, 97.5])
    return dict(gain=float(gain), lo=float(lo), hi=float(hi), share_not_ahead=float(np.mean(g <= 0)),
                n_boot=int(g.size), n_views=n_views)


def labelled(preds: dict, tau_score: float, tau_mu: float, friction: str) -> tuple[np.ndarray, np.ndarray]:
    """(eligible mask (N,), overconfident (n,) of the eligible) as training labels them (``sweep.labels_at``)."""
    lab = sweep.labels_at(preds["est_score"], sweep.friction_of(preds, friction), preds["collision"], preds["empty"],
                          tau_score, tau_mu, friction)
    return lab >= 0, lab[lab >= 0] == 1


def _row_keys(preds: dict) -> np.ndarray:
    """(N, 19) float64 identity of each grasp: scene, view, its 17 numbers."""
    return np.column_stack([np.asarray(preds["scene"], np.float64), np.asarray(preds["view"], np.float64),
                            np.asarray(preds["grasp"], np.float64)])


def require_disjoint(reported: dict, other: dict, reported_name: str, other_name: str) -> None:
    """GsjError when a grasp (same scene, view and 17 numbers) is in both splits: a baseline fitted or
    chosen on the reported split's grasps would be measured on what it was fitted to."""
    a, b = np.unique(_row_keys(reported), axis=0), np.unique(_row_keys(other), axis=0)
    _, counts = np.unique(np.concatenate([a, b]), axis=0, return_counts=True)
    shared = int((counts > 1).sum())
    require(shared == 0, f"{shared} grasps of the {reported_name} split are also in the {other_name} split: the "
                         f"baselines are fitted on {other_name} and reported on {reported_name}, which must not "
                         "share grasps (pass each split's own predictions file)")


def require_same_grasps(ref: dict, other: dict, what: str) -> None:
    """GsjError unless ``other`` holds the same grasps as ``ref`` in the same order (a supervisor variant)."""
    n = ref["est_score"].shape[0]
    require(other["est_score"].shape[0] == n, f"{what}: {other['est_score'].shape[0]} grasps, the reported "
                                              f"predictions {n}: predict the same split of the same records")
    for k in ("scene", "view", "object_id", "est_score", "collision", "empty") + (
            ("grasp",) if "grasp" in ref and "grasp" in other else ()):
        require(np.array_equal(np.asarray(ref[k]), np.asarray(other[k])),
                f"{what}: its {k} differs from the reported predictions' (other grasps or another order): "
                "predict the same split of the same records")


def _model(kind: str, params: dict, seed: int):
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    if kind == LOGISTIC:
        clf = LogisticRegression(C=float(params["C"]), max_iter=2000, random_state=seed)
    else:  # no early stopping: it would carve its own random validation set out of train
        clf = HistGradientBoostingClassifier(max_depth=int(params["max_depth"]), max_iter=int(params["max_iter"]),
                                             learning_rate=float(params["learning_rate"]), early_stopping=False,
                                             random_state=seed)
    return make_pipeline(StandardScaler(), clf)


def fit_classifier(kind: str, X_train, y_train, X_val, y_val, *, grid=None, seed: int = 0):
    """(fitted pipeline, info) of ``kind`` (LOGISTIC or TREES): every grid point fitted on train, the
    best val ROC AUC kept (first in grid order among equals). info: params, val_auc, grid [{params, val_auc}]."""
    y_train, y_val = np.asarray(y_train, bool), np.asarray(y_val, bool)
    require(0 < int(y_train.sum()) < y_train.size,
            f"{kind}: the train split's labelled grasps are all of one class ({int(y_train.sum())} overconfident "
            f"of {y_train.size}): nothing to fit")
    require(0 < int(y_val.sum()) < y_val.size,
            f"{kind}: the val split's labelled grasps are all of one class: no AUC to choose on")
    best, tried = None, []
    for params in (grid or DEFAULT_GRID[kind]):
        # one thread: these fits take a second; OpenMP's threads on a busy machine take minutes
        with threadpool_limits(1):
            model = _model(kind, params, seed).fit(X_train, y_train)
            auc = roc_auc(y_val, model.predict_proba(X_val)[:, 1])
        tried.append(dict(params=dict(params), val_auc=auc))
        if best is None or auc > best[1]:
            best = (model, auc, dict(params))
    return best[0], dict(params=best[2], val_auc=best[1], grid=tried)


def baseline_summary(test: dict, tau_p: dict[str, float], *, tau_score: float, tau_mu: float,
                     friction: str = "ladder", train: dict | None = None, val: dict | None = None,
                     compare: dict[str, dict] | None = None, poses: dict[str, np.ndarray] | None = None,
                     grid: dict | None = None, seed: int = 0, notes=()) -> dict:
    """Every filter at each operating point, at the supervisor's kept count, on the test grasps.

    test/train/val: predictions dicts (``gsj.eval.predict``; train/val need "grasp" rows for (b));
    tau_p: operating point name -> the supervisor's tau_p ("paper point": 0.5, "chosen point": ...);
    compare: name -> predictions of another supervisor on the same test grasps (row "supervisor
    (NAME)"); poses: split -> (N, 4, 4) T_table_cam per grasp (all three splits, or None: no
    height feature); grid: classifier -> list of params (default ``DEFAULT_GRID``); notes: why
    rows are missing, carried into the result. Returns dict(tau_score, tau_mu, n_labelled, features,
    fits, auc, auc_by_failure ({"collision or empty" | "friction only": {filter: the AUC over the
    confident grasps and the overconfident ones of that kind}}), share_by_failure (each kind's share
    of the labelled grasps), points: {name: dict(tau_p, k, n_labelled, n_confident, confident_before, rows:
    {filter: kept_figures + auc})}, notes).
    """
    notes = list(notes)
    elig, over = labelled(test, tau_score, tau_mu, friction)
    risks = {SUPERVISOR: np.asarray(test["p_overconfident"], np.float64)[elig],
             EST_SCORE: -np.asarray(test["est_score"], np.float64)[elig]}
    for name, other in (compare or {}).items():
        require_same_grasps(test, other, f"--compare {name}")
        risks[f"{SUPERVISOR} ({name})"] = np.asarray(other["p_overconfident"], np.float64)[elig]
    fits, features = {}, []
    have_rows = train is not None and val is not None and all("grasp" in d for d in (test, train, val))
    if train is None or val is None:
        notes.append(f"no {'train' if train is None else 'val'} predictions: the classifiers (b) are not fitted")
    elif not have_rows:
        notes.append("the predictions hold no grasp rows (17 numbers): the classifiers (b) are not fitted "
                     "(rerun gsj eval)")
    if have_rows:
        require_disjoint(test, train, "test", "train")
        require_disjoint(test, val, "test", "val")
        use_poses = poses is not None and all(poses.get(s) is not None for s in ("train", "val", "test"))
        features = list(FEATURES if use_poses else FEATURES[:-1])
        X = {}
        for split, d in (("train", train), ("val", val), ("test", test)):
            e, _ = labelled(d, tau_score, tau_mu, friction)
            X[split] = grasp_features(np.asarray(d["grasp"])[e], np.asarray(d["est_score"])[e],
                                      np.asarray(poses[split])[e] if use_poses else None)
        _, y_tr = labelled(train, tau_score, tau_mu, friction)
        _, y_va = labelled(val, tau_score, tau_mu, friction)
        one_class = [f"{s} ({int(y.sum())} overconfident of {y.size} labelled)" for s, y in
                     (("train", y_tr), ("val", y_va)) if not 0 < int(y.sum()) < y.size]
        if one_class:
            notes.append("the classifiers (b) are not fitted: one class only in " + ", ".join(one_class))
        for kind in CLASSIFIERS if not one_class else ():
            model, info = fit_classifier(kind, X["train"], y_tr, X["val"], y_va, grid=(grid or {}).get(kind),
                                         seed=seed)
            info.update(n_train=int(y_tr.size), n_val=int(y_va.size))
            fits[kind] = info
            with threadpool_limits(1):
                risks[f"{kind} ({len(features)} numbers)"] = model.predict_proba(X["test"])[:, 1].astype(np.float64)
    auc = {name: roc_auc(over, r) for name, r in risks.items()}
    # which failures each filter sees: AUC of its risk over the confident grasps and one kind of overconfident
    col = np.asarray(test["collision"], bool)[elig] | np.asarray(test["empty"], bool)[elig]
    kinds = {"collision or empty": over & col, "friction only": over & ~col}
    auc_by_failure = {kind: {name: roc_auc(m[m | ~over], r[m | ~over]) for name, r in risks.items()}
                      for kind, m in kinds.items()}
    share_by_failure = {kind: float(m.mean()) if m.size else math.nan for kind, m in kinds.items()}
    p = np.asarray(test["p_overconfident"], np.float32)[elig]
    _, view_index = np.unique(np.column_stack([np.asarray(test["scene"], np.int64)[elig],
                                               np.asarray(test["view"], np.int64)[elig]]), axis=0, return_inverse=True)
    view_index = view_index.reshape(-1)
    resamples = view_resamples(int(view_index.max()) + 1 if view_index.size else 0, seed=seed)  # one draw for all
    points = {}
    for name, t in tau_p.items():
        k = int((p <= np.float32(t)).sum())   # the supervisor keeps what it predicts confident
        rows, kept_sets = {}, {}
        for fname, r in risks.items():
            kept = kept_sets[fname] = (p <= np.float32(t)) if fname == SUPERVISOR else keep_lowest(r, k)
            rows[fname] = dict(kept_figures(over, kept), auc=auc[fname])
        for fname in rows:
            if fname != SUPERVISOR:
                rows[fname]["supervisor_gain"] = view_bootstrap_gain(view_index, over, kept_sets[SUPERVISOR],
                                                                     kept_sets[fname], weights=resamples)
        base = rows[SUPERVISOR]
        points[name] = dict(tau_p=float(t), k=k, n_labelled=base["n_labelled"], n_confident=base["n_confident"],
                            confident_before=base["confident_before"], rows=rows, versus=versus(rows))
    return dict(tau_score=float(tau_score), tau_mu=float(tau_mu), n_labelled=int(elig.sum()), features=features,
                fits=fits, auc=auc, auc_by_failure=auc_by_failure, share_by_failure=share_by_failure, points=points,
                notes=notes, seed=int(seed),
                tie_break="equal risks: the grasp earlier in the test predictions file is kept first")


def versus(rows: dict[str, dict]) -> dict:
    """The supervisor against the best other filter of one point (the highest confident rate after; then AUC).

    Returns dict(best, lift_gain (supervisor lift - best's), after_gain (confident-after difference),
    auc_gain, beats_classifiers (higher confident-after AND AUC than every classifier row; None when
    no classifier row), losing_to ([classifier rows it does not beat]))."""
    sup = rows[SUPERVISOR]
    others = {k: v for k, v in rows.items() if k != SUPERVISOR}
    if not others:
        return dict(best=None, lift_gain=math.nan, after_gain=math.nan, auc_gain=math.nan, beats_classifiers=None,
                    losing_to=[])

    def key(name):
        r = others[name]
        return (-_finite(r["confident_after"]), -_finite(r["auc"]), name)

    best = sorted(others, key=key)[0]
    clf = [k for k in others if k.startswith(CLASSIFIERS)]
    losing = [k for k in clf if not (_finite(sup["confident_after"]) > _finite(others[k]["confident_after"])
                                     and _finite(sup["auc"]) > _finite(others[k]["auc"]))]
    b = others[best]
    return dict(best=best, lift_gain=sup["lift"] - b["lift"], after_gain=sup["confident_after"] - b["confident_after"],
                auc_gain=sup["auc"] - b["auc"], beats_classifiers=(not losing) if clf else None, losing_to=losing)


def _finite(x) -> float:
    return -math.inf if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)
