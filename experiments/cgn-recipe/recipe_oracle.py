"""The ceiling the issue-27 recipe allows on one world: a network that predicts its targets exactly
(at the FPS centres of a training cloud: confidence = the positive label, pose = the nearest
candidate grasp rebuilt at the centre with its width's bin value, placed with the trained
placement), through the estimator's post-processing (objects only, pose NMS 3 cm / 30 deg, best
100), judged by gsj's ground truth (force closure mu <= 0.4, no collision); a memoriser (the
label of the nearest positive point of ANOTHER draw of the view) and its candidate ADD-S; the
same with the old recipe (CGN's per-step draw, contact positives, one label per point).

    PYTHONPATH=. .venv/bin/python experiments/cgn-recipe/recipe_oracle.py W [--preset quick] [--far 0.010]
        [--views kinect:0,kinect:1 | --views SCENE:CAMERA:VIEW,...] [--depths clean,noisy] [--collision-check]

--collision-check: the post-processing first drops the grasps holding a point of the observed cloud
of the depth the network saw, as the estimator's ``contact_graspnet.collision_check`` does.
Prints one JSON line per view and depth. Used by one_view_fit.py (the oracle top-50 it compares to).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from gsj import configlib, graspnet
from gsj.estimators.contact_graspnet import losses as cl
from gsj.estimators.contact_graspnet import targets
from gsj.grasps.array import SCORE
from gsj.grasps.nms import nms_grasps
from gsj.models import cgn_ops as ops
from gsj.train import cgn

from _cgn import with_depth  # this folder's shared pieces


def recipe_cfg(preset="quick", old=False, **over):
    cfg = configlib.load_config(f"configs/cgn_train.py:{preset}")
    if old:
        over = dict(over, **{"data.grasp_draw": "step", "data.positives": "contact", "data.candidates": "1"})
    return configlib.apply_overrides(cfg, {k: str(v) for k, v in over.items()})


def draw(cfg, root, key, seed, depth):
    """One training example of the view as cgn-train builds it (centred, centres checked when
    data.check_centres), its centre offset and FPS centres (the step's)."""
    data = dict(cfg.data.to_dict(), width_bins=tuple(cfg.model.width_bins), depth=depth)
    rng = np.random.default_rng(seed)
    ex = targets.view_example(root, *key, data, rng, placement=cgn.placement_of(cfg))
    centre = ex["points"].astype(np.float64).mean(axis=0)
    out = cgn.centre_example(ex, rng)
    if cfg.data.get("check_centres", False):
        out = cgn.check_centres(out, centre, graspnet.load_view(root, *key), cfg)
    fps = np.asarray(ops.farthest_point_sampling(jnp.asarray(out["points"]), int(cfg.model.centers[0]), 0))
    # the centres' object ids: the nearest raw point's (centre_example drops point_object)
    _, j = cKDTree(ex["points"]).query(out["points"][fps] + centre)
    return out, centre, fps, ex["point_object"][j]


def collision_free(g, depth_view):
    """The grasps of ``g`` the estimator's collision check keeps on ``depth_view`` (its depth_m:
    the depth the network saw), with the estimator's default voxel."""
    from gsj.estimators.antipodal import scene_collisions
    from gsj.estimators.contact_graspnet.estimator import default_settings
    from gsj.grasps.gripper import GripperModel

    voxel = float(default_settings().scene_voxel_m)
    return g[~scene_collisions(g, depth_view.depth_m, depth_view.K, GripperModel(), voxel)]


def top50(view, g, score, obj, check_view=None):
    """The estimator's post-processing of per-centre grasps -> (top-50 good, #kept); with
    ``check_view`` (the view with the depth the network saw) the collision check first."""
    keep = obj >= 0
    g = g[keep].copy()
    g[:, SCORE] = score[keep]
    if check_view is not None and len(g):
        g = collision_free(g, check_view)
    if len(g) == 0:
        return 0.0, 0
    k = nms_grasps(g, 0.03, 30.0)[:100]
    order = k[np.argsort(-g[k, SCORE], kind="stable")][:50]
    good, _ = targets.judge_grasps(view, g[order])
    return float(good.mean()), int(len(k))


def perfect(cfg, root, key, depth, seed):
    """A perfect prediction on one draw of the view: (example, centre, fps, centre object ids,
    centres in the camera frame, labels at the centres, positives, grasps, confidences)."""
    ex, centre, fps, obj = draw(cfg, root, key, seed, depth)
    c = ex["points"][fps]
    q = c.astype(np.float64) + centre
    lab = {k: ex[k][fps] for k in ("contact", "baseline", "approach", "width")}
    pos = lab["contact"] > 0
    g = targets.perfect_grasps(q, lab, cgn.placement_of(cfg), tuple(cfg.model.width_bins), obj)
    rng = np.random.default_rng(seed + 100)
    conf = np.where(pos, 0.9, 0.1) + 0.01 * rng.random(len(q))
    return ex, centre, fps, obj, q, lab, pos, g, conf


def pooled_top50(cfg, root, key, depth, seeds, collision_check=False) -> float:
    """The oracle's top-50 good with its grasps of several draws (``seeds``) pooled before the
    post-processing: what an estimator with forward_passes = len(seeds) would give."""
    parts = [perfect(cfg, root, key, depth, s) for s in seeds]
    g, conf, obj = (np.concatenate([p[i] for p in parts]) for i in (7, 8, 3))
    view = graspnet.load_view(root, *key)
    return top50(view, g, conf, obj, with_depth(view, depth) if collision_check else None)[0]


def oracle(cfg, root, key, depth, seed=0, collision_check=False):
    view = graspnet.load_view(root, *key)
    check = with_depth(view, depth) if collision_check else None
    ex, centre, fps, obj, q, lab, pos, g, conf = perfect(cfg, root, key, depth, seed)
    placement, bins = cgn.placement_of(cfg), tuple(cfg.model.width_bins)
    c = ex["points"][fps]
    good, col = targets.judge_grasps(view, g[pos])
    t50, kept = top50(view, g, conf, obj, check)
    # memoriser: at each centre the label of the nearest positive point of ANOTHER draw of the view
    ex1, centre1, fps1, _ = draw(cfg, root, key, seed + 1, depth)
    p1 = np.flatnonzero(ex1["contact"] > 0)
    _, jj = cKDTree(ex1["points"][p1] + centre1).query(q)
    mem = {k: ex1[k][p1[jj]] for k in ("baseline", "approach", "width")}
    pose = cl.label_poses(jnp.asarray(c), jnp.asarray(mem["baseline"]), jnp.asarray(mem["approach"]),
                          jnp.asarray(targets.network_widths(mem["width"], bins)), float(cfg.model.gripper_depth))
    tg = cl.gather_targets({k: jnp.asarray(v) for k, v in ex.items()}, jnp.asarray(fps))
    cand = cl.candidate_targets(tg)
    d, _, _ = cl.candidate_adds(pose, jnp.asarray(c), cand["cand_baseline"], cand["cand_approach"],
                                cand["cand_width"], cand["cand_valid"], float(cfg.model.gripper_depth))
    gm = targets.perfect_grasps(q, dict(lab, **mem), placement, bins, obj)
    mgood, _ = targets.judge_grasps(view, gm[pos])
    m50, _ = top50(view, gm, conf, obj, check)
    r3 = lambda x: round(float(x), 3)  # noqa: E731
    return dict(view=list(key), depth=depth, centres=int(len(q)), on_objects=int((obj >= 0).sum()),
                positives=int(pos.sum()), positives_rebuilt_good=r3(good.mean()) if pos.any() else None,
                positives_rebuilt_collide=r3(col.mean()) if pos.any() else None,
                oracle_top50=r3(t50), nms_kept=kept, memoriser_positives_good=r3(mgood.mean()) if pos.any() else None,
                memoriser_top50=r3(m50),
                memoriser_adds_mm=round(1000 * float(np.asarray(d)[pos].mean()), 2) if pos.any() else None)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--views", default="kinect:0,kinect:1",
                    help="CAMERA:VIEW (scene 0) or SCENE:CAMERA:VIEW, comma-separated")
    ap.add_argument("--depths", default="clean,noisy")
    ap.add_argument("--old", action="store_true", help="the old recipe (per-step draw, contact positives)")
    ap.add_argument("--set", nargs="*", default=[], help="config overrides key=value")
    ap.add_argument("--collision-check", action="store_true",
                    help="drop the grasps holding an observed point before the NMS, as the estimator's check")
    a = ap.parse_args(argv)
    over = dict(kv.split("=", 1) for kv in a.set)
    cfg = recipe_cfg(a.preset, a.old, **over)
    t0 = time.time()
    for spec in a.views.split(","):
        parts = spec.split(":")
        scene, cam, v = (0, *parts) if len(parts) == 2 else parts
        for depth in a.depths.split(","):
            r = oracle(cfg, a.root, (int(scene), cam, int(v)), depth, collision_check=a.collision_check)
            r.update(recipe="old" if a.old else "issue27", collision_check=a.collision_check, seconds=round(time.time() - t0, 1), **over)
            print(json.dumps(r), flush=True)


if __name__ == "__main__":
    sys.exit(main())
