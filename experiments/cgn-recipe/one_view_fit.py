"""One-view fit (issue 27, "Must show"): Contact-GraspNet trained on ONE view of a world with the
issue-27 recipe (configs/cgn_train.py), then run by the estimator on that view (its exported
checkpoint, the trained placement, the estimator's NMS and best 100) and judged by gsj's ground
truth: its top-50 good against the oracle's (a network predicting its targets exactly, through the
same post-processing: recipe_oracle.py), both on the depth it trained on.

    PYTHONPATH=. .venv/bin/python experiments/cgn-recipe/one_view_fit.py W --workdir runs/fit \\
        [--view kinect:0] [--depth clean] [--steps 300] [--preset quick] [--set key=value ...] [--passes 1 4] \\
        [--collision-check off on]

Re-running resumes the workdir (--steps more than it has: trains on; equal: evaluates only).
Prints one JSON line per --passes value: steps, training seconds, top-50 good of the trained
network (mean over 3 estimator seeds), the oracle's, their ratio. With k passes the estimator
runs with forward_passes = k (k clouds of the view, grasps pooled before the pose NMS) and the
oracle pools its perfect grasps of k draws the same way. With --collision-check on the estimator
runs with contact_graspnet.collision_check = true and the oracle's post-processing drops the
same colliding grasps (recipe_oracle.py --collision-check); one line per pass count and setting.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import recipe_oracle  # noqa: E402

from gsj import configlib, graspnet  # noqa: E402
from gsj.estimators.contact_graspnet import targets  # noqa: E402
from gsj.estimators.contact_graspnet.estimator import ContactGraspNetEstimator, default_settings  # noqa: E402
from gsj.train import cgn  # noqa: E402


def top50_of_estimator(workdir, view, seeds=(0, 1, 2), passes=1, collision_check=False):
    s = default_settings()
    s.checkpoint = str(workdir)
    s.forward_passes = int(passes)
    s.collision_check = bool(collision_check)
    est = ContactGraspNetEstimator(s)
    out = []
    for seed in seeds:
        g = est(view, np.random.default_rng(seed))
        g = g[np.argsort(-g[:, 0], kind="stable")[:50]]
        good, _ = targets.judge_grasps(view, g)
        out.append(float(good.mean()) if len(g) else 0.0)
    return float(np.mean(out)), out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--view", default="kinect:0")
    ap.add_argument("--scene", type=int, default=0)
    ap.add_argument("--depth", default="clean")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--passes", type=int, nargs="+", default=[1],
                    help="forward passes of the estimator (and draws pooled by the oracle) to evaluate at")
    ap.add_argument("--collision-check", nargs="+", choices=("off", "on"), default=["off"],
                    help="evaluate without / with the estimator's collision check (the oracle's alike)")
    a = ap.parse_args(argv)
    cam, v = a.view.split(":")
    key = (a.scene, cam, int(v))
    over = {"data.data_root": a.root, "init": "scratch", "max_steps": a.steps, "progress": "false",
            "num_devices": 1, "data.depth": a.depth, "log_every_steps": 25, "checkpoint_every_steps": 50}
    over.update(dict(kv.split("=", 1) for kv in a.set))
    cfg = configlib.apply_overrides(configlib.load_config(f"configs/cgn_train.py:{a.preset}"),
                                    {k: str(x) for k, x in over.items()})
    t0 = time.time()
    summary = cgn.train(cfg, a.workdir, sources=(cgn.WorldViews(cfg, [key]), None), log=print)
    train_s = time.time() - t0
    view = graspnet.load_view(a.root, *key)
    if a.depth == "clean":
        view = dataclasses.replace(view, depth_m=view.depth_clean_m)
    for check in (c == "on" for c in a.collision_check):
        for passes in a.passes:
            fit_line(a, cfg, key, view, summary, train_s, over, passes, check)


def fit_line(a, cfg, key, view, summary, train_s, over, passes, check):
    """Print the JSON line of one (pass count, collision check) evaluation."""
    trained, per_seed = top50_of_estimator(a.workdir, view, passes=passes, collision_check=check)
    # the oracle's draws for seed k: k, k + 3, k + 6, ... (one pass: the draw k, as before)
    orc = [recipe_oracle.pooled_top50(cfg, a.root, key, a.depth, [seed + 3 * j for j in range(passes)], check)
           if passes > 1 else recipe_oracle.oracle(cfg, a.root, key, a.depth, seed, check)["oracle_top50"]
           for seed in (0, 1, 2)]
    o = float(np.mean(orc))
    print(json.dumps(dict(view=list(key), depth=a.depth, preset=a.preset, steps=int(summary["step"]),
                          forward_passes=passes, collision_check=check, train_seconds_this_call=round(train_s, 1),
                          trained_top50=round(trained, 3), trained_top50_per_seed=per_seed,
                          oracle_top50=round(o, 3), oracle_per_seed=orc,
                          ratio=round(trained / o, 3) if o > 0 else None, overrides=over)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
