"""6-DOF GraspNet (trained by gsj g6d-train) vs the antipodal estimator on held-out views.

Run:  .venv/bin/python benchmarks/g6d_quality.py --data-root W --vae DIR --evaluator DIR --scenes 4 5
          [--cameras kinect realsense] [--depths clean noisy] [--samples 64] [--refine-steps 10]
          [--modes sampler evaluator refined antipodal]

For every view of the given (held-out) scenes, camera and depth (the world's clean depth, or the
sensor's noisy one) each estimator runs on that depth: graspnet6dof in its three modes (the VAE
sampler alone, scored by its confidence; + evaluator, scored by its probability; + refinement)
and antipodal (configs/estimator.py defaults). Ground truth on the meshes
(gsj.labels.evaluate_view_grasps): good = force closure at mu <= 0.4 without collision. Figures
per (estimator, camera, depth): top-50 good per view (the fraction of each view's 50 best-scored
grasps that are good, averaged over views), AP (graspnetAPI's protocol: gsj.eval.ap, top-50 per
view, 10 per object, mu 0.2..1.2), the overconfident fraction of the grasps with est score > 0.4
(not good) and the collision share of those, and views/s. Prints a markdown table and one JSON line.
``--modes`` picks the estimators (default all four). ``quality(ests, ...)`` is the loop itself, for
scripts with estimators of their own (experiments/g6d-recipe/oracle.py). Without --data-root (as
``make bench`` runs every benchmarks/*.py) it prints a skipped JSON line and exits 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common  # noqa: E402

from gsj import configlib, graspnet  # noqa: E402
from gsj.estimators import make_estimator  # noqa: E402
from gsj.eval.ap import ap_summary, precision_at_k  # noqa: E402
from gsj.labels.evaluate import evaluate_view_grasps  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TOP = 50


MODES = ("sampler", "evaluator", "refined", "antipodal")
HEAD = ("| estimator | camera | depth | views | top-50 good | AP | overconfident (> 0.4) | of which collide "
        "| views/s |\n|---|---|---|---|---|---|---|---|---|")


def estimators(args):
    out = {}
    for mode in ("sampler", "evaluator", "refined"):
        if mode not in args.modes:
            continue
        c = configlib.load_config(f"{REPO / 'configs' / 'graspnet6dof.py'}:{mode}")
        s = c.graspnet6dof
        s.vae, s.evaluator = args.vae, args.evaluator
        s.num_samples, s.refine_steps = int(args.samples), int(args.refine_steps)
        out[f"g6d_{mode}"] = make_estimator(None, c)
    if "antipodal" in args.modes:
        out["antipodal"] = make_estimator("antipodal", configlib.load_config(str(REPO / "configs" / "estimator.py")))
    return out


def good_mask(r: dict) -> np.ndarray:
    """Good grasps of an ``evaluate_view_grasps`` result: force closure at mu <= 0.4, no collision."""
    lad = np.asarray(r["min_friction_ladder"], np.float32)
    return (lad > 0) & (lad <= 0.4) & ~np.asarray(r["collision"], bool)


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
            vi = 0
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
            for name, p in per.items():
                prec = precision_at_k(np.concatenate(p["score"]), np.concatenate(p["lad"]),
                                      np.concatenate(p["view"]), np.concatenate(p["obj"]), num_views=vi)
                apd = ap_summary(prec)
                rows[(name, cam, kind)] = dict(
                    views=vi, top50_good=float(np.mean(p["top"])), ap=100.0 * float(apd["ap"]),
                    overconfident=(p["over"] / p["n_hi"]) if p["n_hi"] else None,
                    collision_share=(p["over_coll"] / p["over"]) if p["over"] else None,
                    views_per_s=vi / max(p["secs"], 1e-9))
                if out:
                    out(row_line(name, cam, kind, rows[(name, cam, kind)]))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data-root", help="a generated world with dense labels (without it: skipped, as make bench runs it)")
    ap.add_argument("--vae")
    ap.add_argument("--evaluator")
    ap.add_argument("--scenes", type=int, nargs="+")
    ap.add_argument("--cameras", nargs="+", default=["kinect", "realsense"])
    ap.add_argument("--depths", nargs="+", default=["clean", "noisy"])
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES,
                    help="graspnet6dof modes and/or antipodal (default: all four)")
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--refine-steps", type=int, default=10)
    ap.add_argument("--label", default="")
    args = ap.parse_args(argv)
    if not args.data_root:   # make bench runs every benchmarks/*.py without arguments
        reason = "no world and trained networks given; run it with --data-root W --vae DIR --evaluator DIR --scenes ..."
        print(f"g6d_quality: skipped: {reason}", file=sys.stderr)
        _common.emit("g6d_quality", {"skipped": reason}, {}, {})
        return 0
    if not args.scenes or (set(args.modes) - {"antipodal"} and not args.vae) or \
            (set(args.modes) & {"evaluator", "refined"} and not args.evaluator):
        ap.error("--scenes, --vae (any g6d mode) and --evaluator (evaluator, refined) are needed with --data-root")
    rows = quality(estimators(args), args.data_root, args.scenes, args.cameras, args.depths,
                   out=lambda line: print(line, flush=True))
    print(json.dumps({"label": args.label, "rows": {"/".join(k): v for k, v in rows.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
