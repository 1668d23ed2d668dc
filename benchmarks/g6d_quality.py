"""6-DOF GraspNet (trained by gsj g6d-train) vs the antipodal estimator on held-out views.

Run:  .venv/bin/python benchmarks/g6d_quality.py --data-root W --vae DIR --evaluator DIR --scenes 4 5
          [--cameras kinect realsense] [--depths clean noisy] [--samples 64] [--refine-steps 10]
          [--modes sampler evaluator refined antipodal] [--collision-check both|on|off]

For every view of the given (held-out) scenes, camera and depth (the world's clean depth, or the
sensor's noisy one) each estimator runs on that depth: graspnet6dof in its three modes (the VAE
sampler alone, scored by its confidence; + evaluator, scored by its probability; + refinement)
and antipodal (configs/estimator.py defaults). Ground truth on the meshes
(gsj.labels.evaluate_view_grasps): good = force closure at mu <= 0.4 without collision. Figures
per (estimator, camera, depth): top-50 good per view (the fraction of each view's 50 best-scored
grasps that are good, averaged over views), AP (graspnetAPI's protocol: gsj.eval.ap, top-50 per
view, 10 per object, mu 0.2..1.2), the overconfident fraction of the grasps with est score > 0.4
(not good) and the collision share of those, and views/s. Prints a markdown table and one JSON line.
``--modes`` picks the estimators (default all four); ``--collision-check on`` runs each graspnet6dof
mode with ``graspnet6dof.collision_check`` (rows ``g6d_MODE+cc``: the grasps colliding with the
view's observed cloud dropped, as antipodal drops its own), ``both`` with and without it. ``quality(ests, ...)`` is the loop itself, for
scripts with estimators of their own (experiments/g6d-recipe/oracle.py). Without --data-root (as
``make bench`` runs every benchmarks/*.py) it prints a skipped JSON line and exits 0.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common  # noqa: E402
from _quality import CHECKED_SUFFIX, COLLISION_CHECKS, HEAD, good_mask, quality, row_line  # noqa: E402,F401  (g6d_quality.quality: the oracles')

from gsj import configlib  # noqa: E402
from gsj.estimators import make_estimator  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

MODES = ("sampler", "evaluator", "refined", "antipodal")


def estimators(args):
    out = {}
    for mode in ("sampler", "evaluator", "refined"):
        if mode not in args.modes:
            continue
        c = configlib.load_config(f"{REPO / 'configs' / 'graspnet6dof.py'}:{mode}")
        s = c.graspnet6dof
        s.vae, s.evaluator = args.vae, args.evaluator
        s.num_samples, s.refine_steps = int(args.samples), int(args.refine_steps)
        for cc in COLLISION_CHECKS[args.collision_check]:
            s.collision_check = cc
            out[f"g6d_{mode}" + (CHECKED_SUFFIX if cc else "")] = make_estimator(None, c)
    if "antipodal" in args.modes:
        out["antipodal"] = make_estimator("antipodal", configlib.load_config(str(REPO / "configs" / "estimator.py")))
    return out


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
    ap.add_argument("--collision-check", choices=tuple(COLLISION_CHECKS), default="off",
                    help="graspnet6dof.collision_check for the g6d modes (default off, the paper)")
    ap.add_argument("--label", default="")
    args = ap.parse_args(argv)
    if not args.data_root:   # make bench runs every benchmarks/*.py without arguments
        return _common.skipped("g6d_quality", "no world and trained networks given; run it with "
                               "--data-root W --vae DIR --evaluator DIR --scenes ...")
    if not args.scenes or (set(args.modes) - {"antipodal"} and not args.vae) or \
            (set(args.modes) & {"evaluator", "refined"} and not args.evaluator):
        ap.error("--scenes, --vae (any g6d mode) and --evaluator (evaluator, refined) are needed with --data-root")
    rows = quality(estimators(args), args.data_root, args.scenes, args.cameras, args.depths,
                   out=lambda line: print(line, flush=True))
    print(json.dumps({"label": args.label, "rows": {"/".join(k): v for k, v in rows.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
