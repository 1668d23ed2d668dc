"""The per-view work of prep: estimate -> NMS -> ground truth -> crops -> records.

One view is one unit of work (a Beam element). Its grasps and ground-truth arrays are cached
as ``<out>/cache/<camera>/scene_%04d_%04d.npz`` (atomic), so a killed prep redoes only the
unfinished views; everything is seeded per view, so the records come out identical.

Documented skips (counted in prep_report.json, never written as records):
  * ``behind_camera``: the grasp centre is not in front of the camera (z <= 0);
  * ``no_depth``: no valid depth point lies within ``radius_m`` of the grasp centre (an empty
    point crop carries no information for the supervisor).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from gsj import atomic
from gsj.errors import GsjError, failure_message
from gsj.estimators import base as estimators
from gsj.records import crops, schema, synthetic
from gsj.testhooks import kill_after

CAMERAS = ("kinect", "realsense")
CACHE_VERSION = 1
# Arrays in a view cache file (all (N,) per grasp after NMS unless noted).
CACHE_KEYS = ("grasps", "object_id", "collision", "empty", "min_friction", "min_friction_ladder",
              "count", "in_front", "num_estimated", "fingerprint", "cache_version")


def camera_id(camera: str) -> int:
    """0 kinect, 1 realsense (the ``camera_id`` key of loader batches)."""
    if camera not in CAMERAS:
        raise GsjError(f"config key camera={camera!r}: expected one of {', '.join(CAMERAS)}")
    return CAMERAS.index(camera)


def view_seed(seed: int, scene: int, camera: str, view: int) -> list[int]:
    return synthetic.view_seed(seed, scene, camera, view)


def dataset_fingerprint(cfg_dict: dict) -> str:
    """sha256 of the config keys that change the records (not Beam / runtime settings)."""
    keep = {k: v for k, v in cfg_dict.items() if k not in ("beam", "crop_chunk")}
    return hashlib.sha256(json.dumps(keep, sort_keys=True, default=list).encode()).hexdigest()


def cache_path(out_dir, camera: str, scene: int, view: int) -> Path:
    return Path(out_dir) / "cache" / camera / f"scene_{int(scene):04d}_{int(view):04d}.npz"


# ----------------------------------------------------------------------------- one view

class _Context:
    """What a view needs beyond its cache: the observed depth and intrinsics (and the view)."""

    def __init__(self, depth_m, K, view=None):
        self.depth_m, self.K, self.view = depth_m, K, view
        self.crop_context = None  # crops.view_context, once computed


def load_context(cfg: dict, scene: int, view: int) -> _Context:
    if cfg["source"] == "synthetic":
        s = cfg["synthetic"]
        v = synthetic.synthetic_view(scene, cfg["camera"], view, height=s["height"], width=s["width"],
                                     seed=cfg["seed"], noise_m=s.get("noise_m", 0.0))
        return _Context(v.depth_m, v.K, v)
    from gsj import graspnet
    v = graspnet.load_view(cfg["data_root"], scene, cfg["camera"], view)
    return _Context(v.depth_m, v.K, v)


def _estimate_and_evaluate(cfg: dict, ctx: _Context, scene: int, view: int) -> dict:
    rng = np.random.default_rng(view_seed(cfg["seed"], scene, cfg["camera"], view))
    if cfg["source"] == "synthetic":
        s = cfg["synthetic"]
        res = synthetic.synthetic_results(ctx.view, rng, num_grasps=s["num_grasps"])
        res.pop("contact_found")
        return res
    import ml_collections

    from gsj.grasps.nms import nms_grasps
    from gsj.labels.evaluate import evaluate_view_grasps
    from gsj import graspnet
    est = estimators.make_estimator(None, ml_collections.ConfigDict(cfg["estimator"]))
    g = np.asarray(est(ctx.view, rng), dtype=np.float32).reshape(-1, 17)
    num_estimated = len(g)
    g = g[nms_grasps(g, cfg["nms_translation_m"], cfg["nms_rotation_deg"])] if len(g) else g
    if cfg["max_grasps"] > 0:
        g = g[: cfg["max_grasps"]]  # nms_grasps returns descending score order
    meshes = graspnet.load_meshes(cfg["data_root"], ctx.view.object_ids)
    gt = evaluate_view_grasps(g, ctx.view, meshes, ml_collections.ConfigDict(cfg["labels"]))
    return dict(grasps=g, object_id=gt["object_id"], collision=gt["collision"], empty=gt["empty"],
                min_friction=gt["min_friction"], min_friction_ladder=gt["min_friction_ladder"],
                num_estimated=np.int64(num_estimated))


def _read_cache(path: Path, fingerprint: str) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            res = {k: z[k] for k in z.files}
    except Exception:  # a torn or foreign file: redo the view (it is only a cache)
        return None
    if set(res) != set(CACHE_KEYS) or str(res["fingerprint"]) != fingerprint \
            or int(res["cache_version"]) != CACHE_VERSION:
        return None
    return res


def view_results(cfg: dict, out_dir, scene: int, view: int, fingerprint: str) -> tuple[dict, _Context, bool]:
    """The cached results of one view (computing and caching them if needed).

    Returns (results dict of CACHE_KEYS arrays, the view context, from_cache).
    """
    path = cache_path(out_dir, cfg["camera"], scene, view)
    ctx = load_context(cfg, scene, view)
    res = _read_cache(path, fingerprint) if path.is_file() else None
    if res is not None:
        return res, ctx, True
    res = _estimate_and_evaluate(cfg, ctx, scene, view)
    g = res["grasps"]
    schema.check_key_ranges(scene, view, len(g))
    context = ctx.crop_context = crops.view_context(ctx.depth_m, ctx.K)
    _, in_front = crops.grasp_centre_pixels(g, ctx.K)
    g_idx, _ = crops.points_within_radius(context["points_cam"], g[:, 13:16], cfg["radius_m"], context["tree"])
    res["count"] = np.bincount(g_idx, minlength=len(g)).astype(np.int32)
    res["in_front"] = in_front
    res["fingerprint"] = np.array(fingerprint)
    res["cache_version"] = np.int64(CACHE_VERSION)
    res = {k: np.asarray(res[k]) for k in CACHE_KEYS}
    atomic.save_npz(path, **res)
    kill_after("GSJ_TEST_KILL_AFTER_VIEWS")  # tests: SIGKILL after the N-th cached view (the Dask worker test)
    return res, ctx, False


def kept(res: dict) -> np.ndarray:
    """(N,) bool: grasps that become records (in front of the camera, points within the radius)."""
    return np.asarray(res["in_front"], bool) & (np.asarray(res["count"]) > 0)


def skip_counts(res: dict) -> dict:
    behind = ~np.asarray(res["in_front"], bool)
    no_depth = ~behind & (np.asarray(res["count"]) == 0)
    return dict(behind_camera=int(behind.sum()), no_depth=int(no_depth.sum()))


def view_examples(cfg_json: str, out_dir: str, fingerprint: str, scene_view):
    """All (key, example) records of one view (a Beam FlatMap function).

    A full disk or a memory error becomes a GsjError here, in the worker: Beam hands other
    exceptions to the caller as a RuntimeError holding only their text.
    """
    try:
        yield from _view_examples(cfg_json, out_dir, fingerprint, scene_view)
    except (OSError, MemoryError) as e:
        raise GsjError(failure_message(e, (f"--out {out_dir}",))) from e


def _view_examples(cfg_json: str, out_dir: str, fingerprint: str, scene_view):
    cfg = json.loads(cfg_json)
    scene, view = (int(x) for x in scene_view)
    res, ctx, _ = view_results(cfg, out_dir, scene, view, fingerprint)
    idx = np.flatnonzero(kept(res))
    if len(idx) == 0:
        return
    context = ctx.crop_context or crops.view_context(ctx.depth_m, ctx.K)
    g_all = np.asarray(res["grasps"], np.float32)
    chunk = max(1, int(cfg.get("crop_chunk", 64)))
    for start in range(0, len(idx), chunk):
        sel = idx[start:start + chunk]
        c = crops.view_crops(context, g_all[sel], radius_m=cfg["radius_m"], num_points=cfg["num_points"],
                             crop_size=cfg["crop_size"], seed=cfg["seed"], grasp_keys=sel)
        keys = schema.record_key(np.full(len(sel), scene), np.full(len(sel), view), sel)
        for j, gi in enumerate(sel):
            yield int(keys[j]), example(cfg["camera"], scene, view, int(gi), res, c, j)


def example(camera: str, scene: int, view: int, gi: int, res: dict, c: dict, j: int) -> dict:
    """One record (schema.features) from a view's results row gi and crop row j."""
    g = np.asarray(res["grasps"][gi], np.float32)
    return {
        "points": c["points"][j], "mask": c["mask"][j], "choose": c["choose"][j], "depth": c["depth"][j],
        "grasp": g, "est_score": np.float32(g[0]),
        "min_friction": np.float32(res["min_friction"][gi]),
        "min_friction_ladder": np.float32(res["min_friction_ladder"][gi]),
        "collision": bool(res["collision"][gi]), "empty": bool(res["empty"][gi]),
        "object_id": np.int32(res["object_id"][gi]), "scene": np.int32(scene), "view": np.int32(view),
        "grasp_index": np.int32(gi), "camera": camera, "schema_version": np.int32(schema.SCHEMA_VERSION),
    }


def snap_ladder(ladder) -> np.ndarray:
    """float64 ladder values rounded to 6 decimals (float32(0.4) -> exactly 0.4; see schema.RAW_DTYPES)."""
    return np.round(np.asarray(ladder, dtype=np.float64), 6)


def raw_from_results(results: dict) -> dict:
    """Raw per-record arrays (schema.RAW_KEYS) of views' results, in record (key) order.

    results: {(scene, view): cache dict}.
    """
    parts = {k: [] for k in schema.RAW_KEYS}
    for (scene, view) in sorted(results):
        res = results[(scene, view)]
        idx = np.flatnonzero(kept(res))
        g = np.asarray(res["grasps"], np.float32)
        cols = dict(est_score=g[idx, 0], min_friction=res["min_friction"][idx],
                    min_friction_ladder=res["min_friction_ladder"][idx], collision=res["collision"][idx],
                    empty=res["empty"][idx], object_id=res["object_id"][idx],
                    scene=np.full(len(idx), scene), view=np.full(len(idx), view), grasp_index=idx)
        cols["min_friction_ladder"] = snap_ladder(cols["min_friction_ladder"])
        for k in schema.RAW_KEYS:
            parts[k].append(np.asarray(cols[k]).astype(schema.RAW_DTYPES[k]))
    return {k: (np.concatenate(v) if v else np.zeros(0, schema.RAW_DTYPES[k])) for k, v in parts.items()}
