"""GraspNet-1Billion AP (graspnetAPI's protocol) of ranked grasps whose ground truth is known.

graspnetAPI (``graspnet_eval.py`` ``eval_scene`` + ``utils/eval_utils.py`` ``eval_grasp``) scores
one view as follows: pose NMS (3 cm, 30 deg); each grasp belongs to the object of the nearest
model point; per object the 10 best-scored grasps (``sort_by_score()[:10]``); of those, every
grasp scoring >= the 50th best score of the view; sorted by score; precision@k for k = 1..50
at each mu of the ladder, a grasp counting at mu iff its ground-truth score s (the smallest mu
at which it is force closure; -1 when it collides, is empty or fails at 1.2) has 0 < s <= mu.
precision@k divides by k even when the view has fewer than k grasps (its count over all its
grasps / k), and a view without grasps scores 0. AP is the mean over views, k and mu;
AP(mu) the mean over views and k at one mu.

Here every grasp already carries that ground truth (predictions: ``min_friction_ladder``,
``object_id``, ``scene``, ``view``), so one view needs no geometry, only ranks. Pose NMS is not
re-applied: the predictions hold the records' grasps, which ``gsj prep`` passed through the same
NMS, and greedy NMS suppresses only pairs closer than its thresholds, so a set without such
pairs (and any subset of it, however re-scored) is left unchanged by a second NMS. The ">= 50th
best score" step keeps ties at the cut, but only the first 50 of the sorted list are counted,
so the result is "the first 50 of the per-object-capped grasps in score order". Ties (which
graspnetAPI orders by NumPy's unstable default sort) are broken deterministically: by object
id, then by the grasps' order in the input.

How it scales: one lexsort of all grasps of all views by (view, object, -score, input order)
gives the per-object ranks, a second (view, -score) the per-view ranks; the counted grasps are
scattered into a dense (views, 50, mu) hit array whose cumulative sum over k is the count at
every k (zeros past a view's last grasp keep the count flat, as graspnetAPI's division by k
wants). No Python loop over grasps or views; O(N log N) for N grasps.
"""

from __future__ import annotations

import numpy as np

from gsj.errors import require
from gsj.eval.sweep import MU_LADDER

TOP_K = 50       # graspnetAPI eval_scene(TOP_K=50)
PER_OBJECT = 10  # graspnetAPI eval_grasp: grasp_i[:10] after sort_by_score


def view_index(scene, view, views=None) -> tuple[np.ndarray, np.ndarray]:
    """(dense view index (N,) int64, the views (V, 2) int64 (scene, view)) of per-grasp ids.

    views: optional (V, 2) list of every (scene, view) of the split, so that views without
    grasps count (as 0, like graspnetAPI); default: the views that have grasps. Sorted.
    """
    scene = np.asarray(scene, np.int64).reshape(-1)
    view = np.asarray(view, np.int64).reshape(-1)
    require(scene.shape == view.shape, f"scene ({scene.shape[0]}) and view ({view.shape[0]}) differ in length")
    pairs = np.stack([scene, view], 1)
    if views is None:
        allv = np.unique(pairs, axis=0) if len(pairs) else np.zeros((0, 2), np.int64)
    else:
        allv = np.unique(np.asarray(views, np.int64).reshape(-1, 2), axis=0)
    key_all = allv[:, 0] * (1 << 20) + allv[:, 1]
    key = scene * (1 << 20) + view
    idx = np.searchsorted(key_all, key)
    ok = (idx < len(key_all)) & (key_all[np.minimum(idx, max(len(key_all) - 1, 0))] == key) if len(key_all) \
        else np.zeros(len(key), bool)
    require(bool(np.all(ok)), f"{int((~ok).sum())} grasps belong to views outside the given view list "
                              f"(e.g. scene {int(scene[~ok][0]) if (~ok).any() else -1}); pass the split's views")
    return idx.astype(np.int64), allv


def precision_at_k(score, ladder, view, object_id, *, num_views: int | None = None, top_k: int = TOP_K,
                   per_object: int = PER_OBJECT, mu_list=MU_LADDER) -> np.ndarray:
    """(V, top_k, M) float64 precision@k of every view at every mu, by graspnetAPI's protocol.

    score: (N,) ranking score (higher first); ladder: (N,) ground-truth score (a mu of mu_list,
    -1 = collides / empty / fails); view: (N,) int dense view index in [0, V); object_id: (N,)
    int (-1 = no object: one more group). num_views: V (default max(view) + 1). Grasps to leave
    out are simply not passed (their view still counts through num_views).
    """
    score = np.asarray(score, np.float64).reshape(-1)
    lad = np.asarray(ladder, np.float32).reshape(-1)
    view = np.asarray(view, np.int64).reshape(-1)
    obj = np.asarray(object_id, np.int64).reshape(-1)
    n = score.shape[0]
    require(lad.shape[0] == n and view.shape[0] == n and obj.shape[0] == n,
            f"precision_at_k: arrays of different lengths ({n}, {lad.shape[0]}, {view.shape[0]}, {obj.shape[0]})")
    require(not np.isnan(score).any(), "precision_at_k: the ranking score has NaN values")
    require(top_k >= 1 and per_object >= 1, f"top_k={top_k}, per_object={per_object}: must be >= 1")
    V = int(num_views if num_views is not None else (view.max() + 1 if n else 0))
    require(n == 0 or (view.min() >= 0 and view.max() < V), f"view indices must lie in [0, {V})")
    mus = np.asarray(mu_list, np.float32)
    out = np.zeros((V, top_k, mus.size), np.float64)
    if n == 0 or V == 0:
        return out
    pos = np.arange(n)
    # per (view, object): best first, ties by input order; keep the first per_object
    o1 = np.lexsort((pos, -score, obj, view))
    v1, ob1 = view[o1], obj[o1]
    start = np.ones(n, bool)
    start[1:] = (v1[1:] != v1[:-1]) | (ob1[1:] != ob1[:-1])
    group_first = np.maximum.accumulate(np.where(start, pos, 0))
    kept = o1[(pos - group_first) < per_object]          # in (view, object, rank) order
    # per view: by score, ties by (object, rank within object) = the kept order; first top_k
    o2 = kept[np.lexsort((np.arange(kept.size), -score[kept], view[kept]))]
    v2 = view[o2]
    m = o2.size
    first = np.ones(m, bool)
    first[1:] = v2[1:] != v2[:-1]
    p2 = np.arange(m)
    rank = p2 - np.maximum.accumulate(np.where(first, p2, 0))
    top = rank < top_k
    o2, v2, rank = o2[top], v2[top], rank[top]
    good = (lad[o2, None] > 0) & (lad[o2, None] <= mus[None, :])      # float32 comparisons
    out[v2, rank] = good
    return np.cumsum(out, axis=1) / np.arange(1, top_k + 1, dtype=np.float64)[None, :, None]


def ap_summary(prec: np.ndarray, mu_list=MU_LADDER) -> dict:
    """AP (mean over views, k, mu), AP per mu (M,), mean precision@k (top_k, M) of a (V, top_k, M) array."""
    mus = [round(float(m), 6) for m in mu_list]
    V = prec.shape[0]
    per_mu = prec.mean(axis=(0, 1)) if V else np.full(len(mus), np.nan)
    res = dict(ap=float(prec.mean()) if V else float("nan"), ap_mu={m: float(v) for m, v in zip(mus, per_mu)},
               precision_at_k=prec.mean(axis=0) if V else np.full((prec.shape[1], len(mus)), np.nan),
               num_views=int(V))
    return res


def ranking_inputs(preds: dict, filters: dict[str, float] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (ranking score (N,), kept (N,) bool) of the rankings compared.

    "estimator": est_score, every grasp; "re-ranked": est_score x (1 - p_overconfident), every
    grasp; one entry per filters item name -> tau_p: est_score, the grasps with
    p_overconfident <= tau_p (p > tau_p removed, float32 as the sweep compares).
    """
    est = np.asarray(preds["est_score"], np.float32)
    p = np.asarray(preds["p_overconfident"], np.float32)
    out = {"estimator": (est.astype(np.float64), np.ones(est.shape, bool)),
           "re-ranked": (est.astype(np.float64) * (1.0 - p.astype(np.float64)), np.ones(est.shape, bool))}
    for name, tau_p in (filters or {}).items():
        out[name] = (est.astype(np.float64), ~(p > np.float32(tau_p)))
    return out


def graspnet_ap(preds: dict, filters: dict[str, float] | None = None, views=None, *, top_k: int = TOP_K,
                per_object: int = PER_OBJECT, mu_list=MU_LADDER) -> dict:
    """AP of the estimator's ranking, the supervisor's re-ranking and its filters on one split's predictions.

    preds: a predictions dict (``gsj.eval.predict``); filters: name -> tau_p (the filter removes
    p > tau_p; tau_p chosen on validation); views: (V, 2) every (scene, view) of the split (views
    without grasps count 0). Returns dict(rankings={name: ap_summary + n_grasps kept + tau_p},
    views (V, 2), mu_list, top_k, per_object).
    """
    vidx, allv = view_index(preds["scene"], preds["view"], views)
    lad, obj = np.asarray(preds["min_friction_ladder"]), np.asarray(preds["object_id"])
    res = {}
    for name, (score, keep) in ranking_inputs(preds, filters).items():
        prec = precision_at_k(score[keep], lad[keep], vidx[keep], obj[keep], num_views=len(allv), top_k=top_k,
                              per_object=per_object, mu_list=mu_list)
        res[name] = dict(ap_summary(prec, mu_list), n_grasps=int(keep.sum()),
                         tau_p=(filters or {}).get(name))
    return dict(rankings=res, views=allv, mu_list=[round(float(m), 6) for m in mu_list], top_k=int(top_k),
                per_object=int(per_object))
