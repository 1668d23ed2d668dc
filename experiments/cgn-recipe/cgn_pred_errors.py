"""Where a trained Contact-GraspNet goes wrong: its most confident contacts against the view's good grasps.

For the ``--top`` most confident FPS centres of a checkpoint on a view (the estimator's own cloud
preparation), against the view's good label grasps (``targets.gt_grasps``: force closure at
mu <= 0.4 without collision, contact rows in the camera frame):

  contact    distance of each predicted contact to the nearest good contact (median, mm) and how
             many lie within ``--radius`` (default 10 mm) of one;
  approach / baseline
             for those within the radius, the best cosine to the approach / baseline of a good
             grasp whose contact lies within the radius (median);
  width      |predicted clamped width - that grasp's contact distance| for the grasp best matching
             in approach + baseline (median, mm).

A network that ranks its contacts right but orients them wrongly shows small distances and low
cosines; one that puts its confidence on the wrong places shows large distances.

    .venv/bin/python experiments/cgn-recipe/cgn_pred_errors.py --data-root W --checkpoint RUN [--scenes 0 6] [--camera kinect]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [_HERE, os.path.dirname(os.path.dirname(_HERE))]   # _cgn / gsj


def near_grasp_errors(c, a, b, w, tree, gt: dict, radius: float):
    """For each contact c[i] with a good contact within ``radius`` (in the order of i): the best
    approach cosine, the best baseline cosine over those good grasps, and |w[i] - width| of the
    one maximising their sum (ties: the lowest grasp row). All (centre, grasp) pairs at once."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(c).sparse_distance_matrix(tree, radius, output_type="ndarray")
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    o = np.lexsort((j, i))
    i, j = i[o], j[o]
    if i.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    ca = np.sum(gt["approach"][j] * a[i], axis=1)
    cb = np.sum(gt["baseline"][j] * b[i], axis=1)
    rows, starts = np.unique(i, return_index=True)
    s = -(ca + cb)
    first = np.lexsort((j, s, i))[starts]          # per centre, the largest sum (sorted by i first)
    werr = np.abs(gt["width"][j[first]].astype(np.float64) - w[rows].astype(np.float64))
    return np.maximum.reduceat(ca, starts), np.maximum.reduceat(cb, starts), werr


def main(argv=None) -> int:
    from scipy.spatial import cKDTree

    from gsj.errors import GsjError
    from gsj.estimators.contact_graspnet import targets
    from gsj import graspnet

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--checkpoint", required=True, help="a gsj cgn-train workdir")
    ap.add_argument("--scenes", type=int, nargs="+", default=[0, 6])
    ap.add_argument("--camera", default="kinect", choices=graspnet.CAMERAS)
    ap.add_argument("--view", type=int, default=0)
    ap.add_argument("--top", type=int, default=50)
    ap.add_argument("--radius", type=float, default=0.01)
    args = ap.parse_args(argv)

    from _cgn import centres, trained_estimator

    est = trained_estimator(args.checkpoint, "cgn_pred_errors")
    if est is None:
        return 2
    rows = []
    for scene in args.scenes:
        view = graspnet.load_view(args.data_root, scene, args.camera, args.view)
        cv = centres(est, view, 0)   # the estimator's own cloud (its crop), seed 0
        out, centre = cv["out"], cv["centre"]
        top = np.argsort(-out["logits"], kind="stable")[: args.top]
        c = out["contacts"][top].astype(np.float64) + centre
        a, b, w = out["approach"][top], out["baseline"][top], out["width_clamped"][top]
        gt = targets.gt_grasps(args.data_root, scene, args.camera, args.view, mu=0.4)
        tree = cKDTree(gt["contacts"])
        dist, _ = tree.query(c)
        best_a, best_b, werr = near_grasp_errors(c, a, b, w, tree, gt, args.radius)
        med = (lambda x: round(float(np.median(x)), 4) if len(x) else None)
        row = dict(scene=scene, top=len(top), contact_median_mm=round(1000 * float(np.median(dist)), 1),
                   within_radius=len(best_a), approach_cos_median=med(best_a), baseline_cos_median=med(best_b),
                   width_err_median_mm=None if len(werr) == 0 else round(1000 * float(np.median(werr)), 1))
        rows.append(row)
        print(f"scene {scene}: top-{len(top)} contacts {row['contact_median_mm']} mm from a good contact (median), "
              f"{row['within_radius']} within {1000 * args.radius:.0f} mm; there: approach cos {row['approach_cos_median']}, "
              f"baseline cos {row['baseline_cos_median']}, width error {row['width_err_median_mm']} mm", flush=True)
    print(json.dumps(dict(benchmark="cgn_pred_errors", checkpoint=args.checkpoint, data_root=args.data_root,
                          camera=args.camera, view=args.view, rows=rows)))
    return 0


if __name__ == "__main__":
    from gsj.errors import GsjError
    try:
        sys.exit(main())
    except GsjError as e:   # a view or its labels missing: one line
        print(f"cgn_pred_errors: {e}", file=sys.stderr)
        sys.exit(2)
