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


def prefetch_sdfs(meshes: dict, data_root=None, workers: int | None = None) -> int:
    """Makes, in ``workers`` threads (default: up to 2 per core count), the dex-net SDFs that mode
    ``dexnet`` would make from the meshes one by one (models without ``models/%03d/textured.sdf``
    under data_root, e.g. the quick world's): ``gsj.labels.evaluate.model_sdf``, cached on each mesh,
    so the same values as made later in the labelling (~1.6x on 2 cores: NumPy releases the GIL).
    meshes: {model id: Trimesh}. Returns how many were made."""
    import os
    from concurrent.futures import ThreadPoolExecutor
    from pathlib import Path

    from gsj.labels.evaluate import model_sdf

    def made(mesh) -> bool:
        return "_gsj_dexnet_sdf" in mesh.metadata.get("_gsj_labels_cache", {})

    def on_disk(oid) -> bool:
        return data_root is not None and (Path(data_root) / "models" / f"{int(oid):03d}" / "textured.sdf").is_file()

    todo = [(int(o), m) for o, m in sorted(meshes.items()) if not on_disk(o) and not made(m)]
    n = max(1, min(len(todo), int(workers) if workers else min(2, os.cpu_count() or 1)))
    if len(todo) < 2 or n < 2:
        return 0
    with ThreadPoolExecutor(max_workers=n) as pool:
        list(pool.map(lambda om: model_sdf(om[1], om[0], None), todo))
    return len(todo)


def dexnet_labels(preds: dict, data_root) -> dict:
    """graspnetAPI's labels of every predicted grasp (mode ``dexnet``): dict(object_id (N,) int32,
    min_friction_ladder (N,) float32), one vectorised labelling per view. Needs ``preds["grasp"]``
    (N, 17) camera frame and the data root the records were made from (its views and models)."""
    from gsj import graspnet
    from gsj.errors import GsjError
    from gsj.labels.config import resolve_config
    from gsj.labels.evaluate import evaluate_view_grasps

    if "grasp" not in preds:
        raise GsjError("predictions hold no grasp arrays (N, 17): graspnetAPI's labels cannot be computed; "
                       "rerun gsj eval on records that carry them")
    cfg = resolve_config({"mode": "dexnet"})
    g = np.asarray(preds["grasp"], np.float32)
    scene, view = np.asarray(preds["scene"], np.int64), np.asarray(preds["view"], np.int64)
    camera = str(preds["camera"])
    obj = np.full(len(g), -1, np.int32)
    lad = np.full(len(g), -1.0, np.float32)
    meshes: dict = {}
    pairs = np.unique(np.stack([scene, view], 1), axis=0) if len(g) else np.zeros((0, 2), np.int64)
    views = [EvalView(data_root, s, camera, v) for s, v in pairs.tolist()]
    for ev in views:
        missing = [o for o in ev.object_ids.tolist() if o not in meshes]
        if missing:
            meshes.update(graspnet.load_meshes(data_root, missing))
    prefetch_sdfs(meshes, data_root)
    for (s, v), ev in zip(pairs.tolist(), views):     # one labelling per view
        rows = np.flatnonzero((scene == s) & (view == v))
        gv = g[rows].copy()
        gv[:, 16] = -1
        r = evaluate_view_grasps(gv, ev, meshes, cfg)
        obj[rows], lad[rows] = r["object_id"], r["min_friction_ladder"]
    return dict(object_id=obj, min_friction_ladder=lad)


def graspnet_ap(preds: dict, filters: dict[str, float] | None = None, views=None, *, top_k: int = TOP_K,
                per_object: int = PER_OBJECT, mu_list=MU_LADDER, data_root=None) -> dict:
    """AP of the estimator's ranking, the supervisor's re-ranking and its filters on one split's predictions.

    preds: a predictions dict (``gsj.eval.predict``); filters: name -> tau_p (the filter removes
    p > tau_p; tau_p chosen on validation); views: (V, 2) every (scene, view) of the split (views
    without grasps count 0). data_root: the records' data root: the AP then uses graspnetAPI's
    labels (``dexnet_labels``: the benchmark's AP), else the predictions' own (the records' labels
    mode, ``exact`` by default). Returns dict(rankings={name: ap_summary + n_grasps kept + tau_p},
    views (V, 2), mu_list, top_k, per_object, labels).
    """
    labels = "records"
    if data_root is not None:
        preds = dict(preds, **dexnet_labels(preds, data_root))
        labels = "dexnet"
    vidx, allv = view_index(preds["scene"], preds["view"], views)
    lad, obj = np.asarray(preds["min_friction_ladder"]), np.asarray(preds["object_id"])
    res = {}
    for name, (score, keep) in ranking_inputs(preds, filters).items():
        prec = precision_at_k(score[keep], lad[keep], vidx[keep], obj[keep], num_views=len(allv), top_k=top_k,
                              per_object=per_object, mu_list=mu_list)
        res[name] = dict(ap_summary(prec, mu_list), n_grasps=int(keep.sum()),
                         tau_p=(filters or {}).get(name))
    return dict(rankings=res, views=allv, mu_list=[round(float(m), 6) for m in mu_list], top_k=int(top_k),
                per_object=int(per_object), labels=labels)


# ============================================================================ dump folders (gsj ap)
#: GraspNet-1Billion's test scenes: eval_seen / eval_similar / eval_novel
SPLITS = {"seen": (100, 130), "similar": (130, 160), "novel": (160, 190)}
NMS_TRANSLATION_M, NMS_ROTATION_DEG = 0.03, 30.0   # eval_grasp: grasp_group.nms(0.03, 30 / 180 pi)
MAX_WIDTH = 0.1                                    # eval_scene(max_width=0.1): widths clipped to [0, 0.1]
#: a dump whose grasp points lie this far (median, metres) from every model point of its view, and
#: much nearer to the other camera's, is that camera's dump
WRONG_CAMERA_MEDIAN_M = 0.02


def dump_file(dump, scene: int, camera: str, view: int):
    """graspnetAPI's dump layout: DIR/scene_%04d/<camera>/%04d.npy."""
    from pathlib import Path

    return Path(dump) / f"scene_{int(scene):04d}" / camera / f"{int(view):04d}.npy"


def annotated_views(root, scene: int, camera: str) -> list[int]:
    """The views of a scene that exist: annotations/%04d.xml present with a camera pose (no 256 assumed)."""
    import re

    from gsj import graspnet
    from gsj.errors import GsjError

    sdir = graspnet.scene_dir(root, scene)
    if not sdir.is_dir():
        raise GsjError(f"{sdir}: scene {scene} is not in the data root {root} (scenes there: "
                       f"{graspnet.scene_ids(root)[:12]}); give --scenes that the data root holds")
    adir = graspnet.camera_dir(root, scene, camera) / "annotations"
    views = sorted(int(p.stem) for p in adir.glob("*.xml") if re.fullmatch(r"\d{4}", p.stem)) if adir.is_dir() else []
    if not views:
        raise GsjError(f"{adir}: scene {scene} has no {camera} annotations (annotations/%04d.xml); "
                       "is it a GraspNet-1Billion data root with that camera?")
    poses = graspnet.load_npy(graspnet.camera_dir(root, scene, camera) / "camera_poses.npy", "camera poses", (4, 4))
    return [v for v in views if v < len(poses)]


class EvalView:
    """What graspnetAPI's eval_scene reads of one view: the annotation's objects and poses (float32,
    its euler path), camera_poses[v], cam0_wrt_table; duck-types ``gsj.graspnet.View`` for the labels."""

    def __init__(self, root, scene: int, camera: str, view: int):
        from gsj import graspnet
        from gsj.labels import dexnet

        cdir = graspnet.camera_dir(root, scene, camera)
        self.root, self.scene, self.camera, self.view = root, int(scene), camera, int(view)
        poses = dexnet.annotation_poses(cdir / "annotations" / f"{int(view):04d}.xml")
        self.object_ids = np.array(list(poses), np.int64)
        self.poses = np.array([poses[o] for o in poses], np.float64).reshape(-1, 4, 4)
        self.camera_pose = graspnet.load_npy(cdir / "camera_poses.npy", "camera poses", (4, 4))[int(view)]
        self.cam0_wrt_table = graspnet.load_npy(cdir / "cam0_wrt_table.npy", "table alignment", (4, 4)).reshape(4, 4)


def read_dump_view(path, *, max_width: float = MAX_WIDTH) -> np.ndarray:
    """A dump file (N, 17) float32, widths clipped to [0, max_width] as eval_scene does; GsjError on a
    missing file, a shape other than (N, 17), NaN/inf rows or bad rotations."""
    from pathlib import Path

    from gsj.errors import GsjError
    from gsj.grasps.array import validate_grasps

    p = Path(path)
    if not p.is_file():
        raise GsjError(f"{p}: dump file missing (the dump needs one DIR/scene_%04d/<camera>/%04d.npy per view "
                       "of the data root); write it, or pass --scenes without that scene")
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise GsjError(f"{p}: not a plain .npy array ({type(e).__name__}: {e})") from None
    if a.ndim != 2 or a.shape[1] != 17:
        raise GsjError(f"{p}: grasp array has shape {a.shape}; expected (N, 17) graspnetAPI rows "
                       "[score, width, height, depth, R(9), t(3), object_id]")
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise GsjError(f"{p}: grasp array has dtype {a.dtype}; expected float (N, 17)")
    a = a.astype(np.float32)
    if len(a):
        bad = ~np.all(np.isfinite(a), axis=1)
        if bad.any():
            raise GsjError(f"{p}: {int(bad.sum())} grasp rows contain NaN or inf (first row "
                           f"{int(np.flatnonzero(bad)[0])}); drop or fix them")
        a[:, 1] = np.clip(a[:, 1], 0, max_width)
        a[:, 16] = -1          # eval_grasp assigns objects itself
        a[:, 3] = np.maximum(a[:, 3], 0)
    return validate_grasps(a, source=str(p), max_width=None)


def select_view_grasps(grasps: np.ndarray, object_index: np.ndarray, num_objects: int,
                       top_k: int = TOP_K, per_object: int = PER_OBJECT) -> np.ndarray:
    """eval_grasp's choice after NMS and assignment: per object ``sort_by_score()[:10]``, then the
    grasps scoring >= the top_k-th best of those. Returns indices into ``grasps`` (object order,
    each object's best first), the rows collision_detection and get_grasp_score see."""
    score = grasps[:, 0]
    pre = []
    for i in range(num_objects):                          # a loop over objects, as eval_grasp
        rows = np.flatnonzero(object_index == i)
        order = np.argsort(score[rows])[::-1]             # GraspGroup.sort_by_score
        pre.append(rows[order][:per_object])
    allr = np.concatenate(pre) if pre else np.zeros(0, np.int64)
    if allr.size == 0:
        return allr
    remain = np.argsort(score[allr])[::-1]
    min_score = score[allr][remain[min(top_k - 1, len(remain) - 1)]]
    return np.concatenate([r[score[r] >= min_score] for r in pre]).astype(np.int64)


def _wrong_camera(root, scene, camera, view, grasps, meshes, cfg) -> str | None:
    """A line naming the other camera when the dump's grasps fit its scene, not this one's."""
    from gsj import graspnet
    from gsj.labels.evaluate import model_points

    if len(grasps) == 0:
        return None
    t = grasps[:, 13:16].astype(np.float64)

    def median_distance(cam):
        try:
            v = EvalView(root, scene, cam, view)
        except Exception:
            return None
        pts = np.concatenate([model_points(meshes[o], cfg) @ T[:3, :3].T + T[:3, 3]
                              for o, T in zip(v.object_ids.tolist(), v.poses) if o in meshes] or [np.zeros((0, 3))])
        if not len(pts):
            return None
        from scipy.spatial import cKDTree

        return float(np.median(cKDTree(pts).query(t)[0]))

    here = median_distance(camera)
    if here is None or here <= WRONG_CAMERA_MEDIAN_M:
        return None
    other = "realsense" if camera == "kinect" else "kinect"
    there = median_distance(other) if graspnet.camera_dir(root, scene, other).is_dir() else None
    if there is not None and there < 0.5 * here:
        return (f"grasp points lie {1e3 * here:.0f} mm (median) from the scene's objects in the {camera} "
                f"frame but {1e3 * there:.0f} mm in the {other} frame: these are {other} grasps")
    return (f"grasp points lie {1e3 * here:.0f} mm (median) from every object of the view: not this "
            f"view's or camera's grasps (camera frame of {camera}, view {view})")


def eval_dump_view(grasps: np.ndarray, view, meshes: dict, cfg, *, top_k: int = TOP_K,
                   per_object: int = PER_OBJECT) -> dict:
    """graspnetAPI's eval_grasp on one view's dump: pose NMS, assignment to the nearest model point,
    the per-object and top-k choice, then the labels of those grasps in mode ``dexnet``.

    Returns dict(score (K,) est. score, ladder (K,) float32 graspnetAPI score (-1 = collides /
    empty / fails), object_id (K,), collision (K,)) of the chosen grasps (K <= top_k + ties).
    """
    from gsj.grasps.nms import nms_grasps
    from gsj.labels.assignment import assign_objects
    from gsj.labels.evaluate import evaluate_view_grasps, model_points

    g = grasps[nms_grasps(grasps, NMS_TRANSLATION_M, NMS_ROTATION_DEG)]
    ids = np.asarray(view.object_ids, np.int64)
    pts, owner = [], []
    for k, (oid, T) in enumerate(zip(ids.tolist(), view.poses)):
        p = model_points(meshes[oid], cfg)
        pts.append(p @ T[:3, :3].T + T[:3, 3])
        owner.append(np.full(len(p), k, np.int32))
    inst, _ = assign_objects(g[:, 13:16], np.concatenate(pts), np.concatenate(owner))
    sel = select_view_grasps(g, inst, len(ids), top_k, per_object)
    gs = g[sel].copy()
    gs[:, 16] = ids[inst[sel]]
    r = evaluate_view_grasps(gs, view, meshes, cfg)
    return dict(score=gs[:, 0].astype(np.float64), ladder=r["min_friction_ladder"], object_id=r["object_id"],
                collision=r["collision"] | r["empty"])


def dump_ap(root, dump, camera: str, scenes, cfg=None, *, top_k: int = TOP_K, per_object: int = PER_OBJECT,
            mu_list=MU_LADDER, progress=None, labels_mode: str = "dexnet") -> dict:
    """graspnetAPI's eval_scene / eval_all on a dump folder, per-grasp labels in mode ``dexnet``
    (``labels_mode``: another labels mode, e.g. ``exact``, to see what physics-true labels give).

    Validates every view's dump file first (nothing is labelled before all are read). Returns
    dict(ap, ap_mu {mu: AP}, scenes {id: {ap, ap_mu, views: {v: {ap, ap_mu, precision_at_k (top_k,)
    mean over mu}}, precision_at_k (top_k, M)}}, splits {seen/similar/novel: {ap, ap_mu, scenes}},
    precision_at_k (top_k, M) mean over views, num_views, mu_list, top_k, per_object); fractions.
    """

    from gsj import graspnet
    from gsj.errors import GsjError
    from gsj.labels.config import resolve_config

    c = resolve_config(cfg)
    c.mode = labels_mode
    c = resolve_config(c)
    scenes = [int(s) for s in scenes]
    if not scenes:
        raise GsjError("no scenes to evaluate: give --scenes")
    jobs, grasps = [], {}
    for s in scenes:
        for v in annotated_views(root, s, camera):
            grasps[s, v] = read_dump_view(dump_file(dump, s, camera, v))
            jobs.append((s, v))
    rows = {k: [] for k in ("score", "ladder", "object_id", "view")}
    meshes = {}
    for j, (s, v) in enumerate(jobs):
        view = EvalView(root, s, camera, v)
        missing = [o for o in view.object_ids.tolist() if o not in meshes]
        if missing:
            meshes.update(graspnet.load_meshes(root, missing))
        if j == 0 or v == jobs[0][1]:
            why = _wrong_camera(root, s, camera, v, grasps[s, v], meshes, c)
            if why:
                raise GsjError(f"{dump_file(dump, s, camera, v)}: {why}; give the dump of --camera {camera}")
        r = eval_dump_view(grasps[s, v], view, meshes, c, top_k=top_k, per_object=per_object)
        for k in ("score", "ladder", "object_id"):
            rows[k].append(r[k])
        rows["view"].append(np.full(len(r["score"]), j, np.int64))
        if progress:
            progress(j + 1, len(jobs), s, v)
    cat = {k: np.concatenate(x) if x else np.zeros(0) for k, x in rows.items()}
    prec = precision_at_k(cat["score"], cat["ladder"], cat["view"].astype(np.int64), cat["object_id"],
                          num_views=len(jobs), top_k=top_k, per_object=per_object, mu_list=mu_list)
    mus = [round(float(m), 6) for m in mu_list]
    out = dict(ap_summary(prec, mu_list), mu_list=mus, top_k=int(top_k), per_object=int(per_object),
               camera=camera, labels_mode=c.mode)
    out["precision_at_k"] = prec.mean(axis=0)
    vs = np.array([s for s, _ in jobs])
    per_scene = {}
    for s in scenes:
        m = vs == s
        ps = prec[m]
        per_scene[s] = dict(ap=float(ps.mean()), ap_mu={mu: float(x) for mu, x in zip(mus, ps.mean(axis=(0, 1)))},
                            precision_at_k=ps.mean(axis=0),
                            views={int(v): dict(ap=float(pv.mean()), ap_mu={mu: float(x) for mu, x in zip(mus, pv.mean(axis=0))},
                                                precision_at_k=pv.mean(axis=1))
                                   for (_, v), pv in zip([jb for jb in jobs if jb[0] == s], ps)})
    out["scenes"] = per_scene
    out["splits"] = {}
    for name, (lo, hi) in SPLITS.items():
        m = (vs >= lo) & (vs < hi)
        if m.any():
            out["splits"][name] = dict(ap=float(prec[m].mean()),
                                       ap_mu={mu: float(x) for mu, x in zip(mus, prec[m].mean(axis=(0, 1)))},
                                       scenes=sorted({int(s) for s in vs[m]}), num_views=int(m.sum()))
    out["per_view_precision"] = prec
    return out


def ap_json(res: dict, *, seconds: float | None = None) -> dict:
    """``dump_ap``'s result as JSON: percentages like graspnetAPI's print-out (AP 0..100), per-view
    precision@k (mean over mu) rounded to 1e-4."""
    def pct(x):
        return round(100.0 * float(x), 4)

    def mu_block(d):
        return {f"{m:g}": pct(v) for m, v in d.items()}

    return dict(
        ap=pct(res["ap"]), ap_04=pct(res["ap_mu"][0.4]), ap_08=pct(res["ap_mu"][0.8]), ap_mu=mu_block(res["ap_mu"]),
        camera=res["camera"], labels_mode=res["labels_mode"], num_views=res["num_views"], mu_list=res["mu_list"],
        top_k=res["top_k"], per_object=res["per_object"], seconds=None if seconds is None else round(seconds, 3),
        precision_at_k={f"{m:g}": [pct(x) for x in res["precision_at_k"][:, j]] for j, m in enumerate(res["mu_list"])},
        splits={k: dict(ap=pct(v["ap"]), ap_04=pct(v["ap_mu"][0.4]), ap_08=pct(v["ap_mu"][0.8]), scenes=v["scenes"],
                        num_views=v["num_views"]) for k, v in res["splits"].items()},
        scenes={str(s): dict(ap=pct(d["ap"]), ap_04=pct(d["ap_mu"][0.4]), ap_08=pct(d["ap_mu"][0.8]),
                             ap_mu=mu_block(d["ap_mu"]),
                             views={str(v): dict(ap=pct(x["ap"]), ap_mu=mu_block(x["ap_mu"]),
                                                 precision_at_k=[pct(p) for p in x["precision_at_k"]])
                                    for v, x in d["views"].items()})
                for s, d in res["scenes"].items()},
        protocol="graspnetAPI 1.2.11 eval_scene: widths clipped to [0, 0.1], pose NMS 3 cm / 30 deg, nearest-model-point "
                 "assignment, 10 per object, top 50, precision@k k=1..50 / k; labels: gsj mode dexnet",
    )


def dump_ap_figure(res: dict, title: str = ""):
    """Mean precision@k (k = 1..50) at every mu, and AP per scene (``dump_ap`` output)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4))
    ax, bx = fig.subplots(1, 2, gridspec_kw=dict(width_ratios=(3, 2)))
    prec = np.asarray(res["precision_at_k"])
    for j, m in enumerate(res["mu_list"]):
        ax.plot(np.arange(1, prec.shape[0] + 1), 100 * prec[:, j], label=f"mu {m:g} (AP {100 * res['ap_mu'][m]:.1f})")
    ax.set_xlabel("k (top-k grasps per view)")
    ax.set_ylabel("precision@k (%), mean over views")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"AP {100 * res['ap']:.2f} over {res['num_views']} views")
    ids = list(res["scenes"])
    bx.bar(range(len(ids)), [100 * res["scenes"][s]["ap"] for s in ids], color="tab:blue")
    bx.set_xticks(range(len(ids)), [str(s) for s in ids], rotation=90 if len(ids) > 12 else 0, fontsize=7)
    bx.set_xlabel("scene")
    bx.set_ylabel("AP (%)")
    bx.grid(alpha=0.3, axis="y")
    fig.suptitle(title or "GraspNet AP")
    return fig
