"""Views and grasps per second of the antipodal estimator, and how overconfident it is.

Run:  .venv/bin/python benchmarks/estimate.py [--data-root DIR] [--views 6] [--preset fast]

Without --data-root it generates a small `quick` world (2 scenes x 3 views, 640x360) in a
temporary directory. After one untimed warm-up view, for each camera it runs the estimator
(configs/estimator.py:PRESET) on the first --views views (0 = all; 12 views by default, each
timed: totals and the median per view), then labels every grasp on the meshes
(gsj.labels.evaluate_view_grasps). Prints one JSON line:
  figures: views_per_s, grasps_per_s (wall clock), views_per_cpu_s (process CPU time: fairer on
    a shared machine), grasps_per_view, and per camera the overconfidence table: of the grasps
    with estimated score > 0.4, the fraction whose ground truth needs friction > 0.4, collides,
    or is empty (the paper: 70-78% on real data), with its parts;
  baseline: the floor, timed on the same views: back-projecting the depth image and building
    a KD-tree of the valid points (the least any point-cloud estimator does per view);
  ratio: estimator time / floor time (totals; and the median over views of the per-view ratio).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from _common import emit  # noqa: E402

from gsj import configlib, geometry  # noqa: E402
from gsj.estimators import default_config, make_estimator  # noqa: E402
from gsj.labels.evaluate import evaluate_view_grasps  # noqa: E402
from gsj import graspnet  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def small_world(out: Path) -> Path:
    from gsj.world.generate import generate_world
    cfg = configlib.load_config(f"{REPO / 'configs' / 'world.py'}:quick")
    cfg = configlib.apply_overrides(cfg, {"num_scenes": "2", "num_views": "3"}, source="bench")
    generate_world(cfg, out, progress=False)
    return out


def floor(view) -> None:
    from scipy.spatial import cKDTree
    pts = geometry.backproject(view.depth_m, view.K)[view.depth_m > 0]
    cKDTree(pts)


def overconfidence(est_score, gt) -> dict:
    """Of the grasps with est > 0.4: fraction bad (GT ladder > 0.4 or -1) and its parts."""
    hi = est_score > 0.4
    lad = gt["min_friction_ladder"]
    coll, empty = gt["collision"][hi], gt["empty"][hi]
    lad_hi = lad[hi]
    n = int(hi.sum())

    def frac(m):
        return float(np.sum(m)) / max(n, 1)
    bad = (lad_hi < 0) | (lad_hi > 0.4)
    return dict(grasps=int(len(est_score)), est_gt_04=n, overconfident=frac(bad),
                collides=frac(coll), empty=frac(empty & ~coll),
                no_force_closure=frac((lad_hi < 0) & ~coll & ~empty),
                needs_mu_06_12=frac(lad_hi > 0.4), gt_good_all=float(np.mean((lad > 0) & (lad <= 0.4))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", help="a GraspNet-1Billion root (default: a small generated quick world)")
    ap.add_argument("--views", type=int, default=6, help="views per camera (0 = all)")
    ap.add_argument("--preset", default="fast", help="configs/estimator.py preset (quick prep uses 'fast')")
    ap.add_argument("--config", help="another estimator config instead, e.g. configs/cgn.py (contact_graspnet; "
                    "it is run once on the first view before timing: jit compilation excluded)")
    args = ap.parse_args()
    tmp = None
    if args.data_root:
        root = Path(args.data_root)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="gsj_bench_estimate_")
        root = small_world(Path(tmp.name) / "world")
    est = make_estimator(None, configlib.load_config(args.config) if args.config else default_config(args.preset))
    # One warm-up view (caches; jit compilation for configs/cgn.py), untimed.
    scene0, v0 = graspnet.list_views(root, graspnet.CAMERAS[0])[0]
    view0 = graspnet.load_view(root, scene0, graspnet.CAMERAS[0], v0)
    est(view0, np.random.default_rng(0))
    floor(view0)
    per_view, per_floor = [], []
    wall = cpu = floor_wall = 0.0
    n_views = n_grasps = 0
    tables = {}
    for cam in graspnet.CAMERAS:
        views = graspnet.list_views(root, cam)
        views = views[: args.views] if args.views > 0 else views
        scores, gts = [], []
        for scene, v in views:
            view = graspnet.load_view(root, scene, cam, v)
            rng = np.random.default_rng(1000 * scene + v)
            # Floor and estimator interleaved on the same view (the machine's load drifts).
            t0 = time.perf_counter()
            floor(view)
            per_floor.append(time.perf_counter() - t0)
            floor_wall += per_floor[-1]
            c0, t0 = time.process_time(), time.perf_counter()
            g = est(view, rng)
            per_view.append(time.perf_counter() - t0)
            wall += per_view[-1]
            cpu += time.process_time() - c0
            n_views += 1
            n_grasps += len(g)
            gt = evaluate_view_grasps(g, view, graspnet.load_meshes(root, view.object_ids))
            scores.append(g[:, 0])
            gts.append(gt)
        cat = {k: np.concatenate([x[k] for x in gts]) for k in ("min_friction_ladder", "collision", "empty")}
        tables[cam] = dict(views=len(views), **overconfidence(np.concatenate(scores), cat))
    figures = dict(views_per_s=n_views / wall, grasps_per_s=n_grasps / wall,
                   views_per_cpu_s=n_views / cpu, grasps_per_view=n_grasps / n_views,
                   s_per_view=wall / n_views, median_s_per_view=float(np.median(per_view)),
                   preset=args.config or args.preset, views=n_views,
                   resolution=list(view.depth_m.shape[::-1]), overconfidence=tables,
                   load_average=os.getloadavg()[0])
    baseline = dict(floor_views_per_s=n_views / floor_wall, median_floor_s_per_view=float(np.median(per_floor)),
                    floor="backproject + cKDTree of the valid depth")
    ratio = dict(estimator_over_floor=wall / floor_wall,
                 median_estimator_over_floor=float(np.median(np.array(per_view) / np.array(per_floor))))
    emit("estimate", figures, baseline, ratio)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
