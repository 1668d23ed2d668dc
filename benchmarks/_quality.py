"""The held-out quality table of a grasp estimator against gsj's ground truth, shared by
benchmarks/g6d_quality.py and benchmarks/cgn_train_quality.py: per (estimator, camera, depth) the
top-50 good per view, AP (graspnetAPI's protocol), the overconfident fraction of est score > 0.4
and the collision share of those, views/s; and each view's top-50 good and AP with its scene
(``top50_per_view``, ``ap_per_view``, ``scene_per_view``) for a paired comparison (gsj.eval.paired,
experiments/cgn-world/paired.py).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from gsj import graspnet
from gsj.eval.ap import ap_summary, precision_at_k
from gsj.labels import good_grasps
from gsj.labels.evaluate import evaluate_view_grasps

TOP = 50
# --collision-check of the quality benchmarks: the estimator's observed-cloud collision check off,
# on, or both (one row each; a checked row's name ends in CHECKED_SUFFIX)
COLLISION_CHECKS = {"off": (False,), "on": (True,), "both": (False, True)}
CHECKED_SUFFIX = "+cc"
HEAD = ("| estimator | camera | depth | views | top-50 good | AP | overconfident (> 0.4) | of which collide "
        "| views/s |\n|---|---|---|---|---|---|---|---|---|")


def good_mask(r: dict) -> np.ndarray:
    """Good grasps of an ``evaluate_view_grasps`` result: force closure at mu <= 0.4, no collision."""
    return good_grasps(r, 0.4)


def row_line(name, cam, kind, r) -> str:
    fmt = lambda x, f: "n/a" if x is None else format(x, f)  # noqa: E731
    return (f"| {name} | {cam} | {kind} | {r['views']} | {r['top50_good']:.3f} | {r['ap']:.1f} | "
            f"{fmt(r['overconfident'], '.3f')} | {fmt(r['collision_share'], '.3f')} | {r['views_per_s']:.2f} |")


def quality(ests: dict, data_root, scenes, cameras=("kinect", "realsense"), depths=("clean", "noisy"),
            out=print) -> dict:
    """{(estimator name, camera, depth): figures} of every estimator ``est(view, rng)`` on every view
    of ``scenes`` (the module docstring); each estimator gets the rng (scene, view, 7). ``out``
    prints the table's lines as each (depth, camera) block finishes (None: silent)."""
    rows = {}
    if out:
        out(HEAD)
    for kind in depths:
        for cam in cameras:
            per = {k: dict(top=[], score=[], lad=[], view=[], obj=[], over=0, over_coll=0, n_hi=0, secs=0.0)
                   for k in ests}
            vi, view_scene = 0, []
            for s in scenes:
                for v in graspnet.view_ids(data_root, s, cam):
                    view = graspnet.load_view(data_root, s, cam, v)
                    if kind == "clean":
                        view = dataclasses.replace(view, depth_m=view.depth_clean_m)
                    meshes = graspnet.load_meshes(data_root, view.object_ids)
                    for name, est in ests.items():
                        t0 = time.perf_counter()
                        g = est(view, np.random.default_rng([s, v, 7]))
                        per[name]["secs"] += time.perf_counter() - t0
                        r = evaluate_view_grasps(g, view, meshes)
                        lad = np.asarray(r["min_friction_ladder"], np.float32)
                        good = good_mask(r)
                        order = np.argsort(-g[:, 0], kind="stable")[:TOP]
                        p = per[name]
                        p["top"].append(float(good[order].mean()) if len(order) else 0.0)
                        lad_ap = np.where(np.asarray(r["collision"], bool) | (lad <= 0), -1.0, lad)
                        p["score"].append(g[:, 0]); p["lad"].append(lad_ap)
                        p["view"].append(np.full(len(g), vi)); p["obj"].append(g[:, 16].astype(np.int64))
                        hi = g[:, 0] > 0.4
                        p["n_hi"] += int(hi.sum()); p["over"] += int((hi & ~good).sum())
                        p["over_coll"] += int((hi & ~good & np.asarray(r["collision"], bool)).sum())
                    vi += 1
                    view_scene.append(int(s))
            for name, p in per.items():
                prec = precision_at_k(np.concatenate(p["score"]), np.concatenate(p["lad"]),
                                      np.concatenate(p["view"]), np.concatenate(p["obj"]), num_views=vi)
                apd = ap_summary(prec)
                rows[(name, cam, kind)] = dict(
                    views=vi, top50_good=float(np.mean(p["top"])), ap=100.0 * float(apd["ap"]),
                    overconfident=(p["over"] / p["n_hi"]) if p["n_hi"] else None,
                    collision_share=(p["over_coll"] / p["over"]) if p["over"] else None,
                    views_per_s=vi / max(p["secs"], 1e-9),
                    top50_per_view=[round(x, 4) for x in p["top"]],
                    ap_per_view=[round(100.0 * float(x), 3) for x in prec.mean(axis=(1, 2))],
                    scene_per_view=list(view_scene))
                if out:
                    out(row_line(name, cam, kind, rows[(name, cam, kind)]))
    return rows
