"""Do Contact-GraspNet's training targets survive the trip back to graspnetAPI grasps?

For sampled good grasps of a labelled world (``targets.gt_grasps``: force closure at mu <= 0.4,
no collision, in the world's GraspNet-format labels), two checks under gsj's exact ground truth
(``gsj.labels.evaluate_view_grasps``):

1. label purity: the labelled grasp itself (its 17-float graspnetAPI row) -- does it collide?
2. round trip: its CGN representation (contact, baseline, approach, width) rebuilt into a
   graspnetAPI grasp exactly as ``ContactGraspNetEstimator`` does (midpoint = contact + w/2
   baseline, translation = midpoint + (tip_offset - depth) approach, opening = w + margin:
   ``estimator.place_grasps``), for the imported network's placement (tip_offset 0.0088, depth
   0.02) and for the fingertip line through the contacts at GraspNet's four depths (tip 0;
   a trained checkpoint's placement, configs/cgn_train.py ``inference``: depth 0.04).

A network that predicted every target perfectly would score what (2) scores.

    .venv/bin/python experiments/cgn-recipe/cgn_target_roundtrip.py --data-root W [--scenes 0 2] [--n 400]
"""

from __future__ import annotations

import argparse
import json

import numpy as np


# (tip offset, depth): the imported Panda network's placement, then the fingertip line through
# the contacts at each of GraspNet's four depths (configs/cgn_train.py's inference: tip 0, 0.04).
PLACEMENTS = ((0.0088, 0.02), (0.0, 0.01), (0.0, 0.02), (0.0, 0.03), (0.0, 0.04))


def main(argv=None) -> None:
    from gsj.estimators.contact_graspnet import targets
    from gsj.estimators.contact_graspnet.estimator import place_grasps
    from gsj.grasps.array import make_grasps
    from gsj.labels import evaluate_view_grasps
    from gsj import graspnet

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--scenes", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--camera", default="kinect")
    ap.add_argument("--n", type=int, default=400, help="contact rows sampled per scene (view 0)")
    args = ap.parse_args(argv)

    def judge(g, view, meshes):
        r = evaluate_view_grasps(np.asarray(g, np.float32), view, meshes)
        col, lad = np.asarray(r["collision"]), np.asarray(r["min_friction_ladder"])
        return dict(collide=float(col.mean()), good=float(((lad > 0) & (lad <= 0.4) & ~col).mean()))

    results = []
    for scene in args.scenes:
        view = graspnet.load_view(args.data_root, scene, args.camera, 0)
        meshes = graspnet.load_meshes(args.data_root, view.object_ids)
        gt = targets.gt_grasps(args.data_root, scene, args.camera, 0, mu=0.4)
        rows = np.random.default_rng(0).choice(len(gt["contacts"]), min(args.n, len(gt["contacts"])), replace=False)
        row = dict(scene=scene, labelled=judge(np.asarray(gt["grasp"])[rows], view, meshes))
        c, b, a, w = (np.asarray(gt[k], np.float64)[rows] for k in ("contacts", "baseline", "approach", "width"))
        for tip, depth in PLACEMENTS:
            R, t, op = place_grasps(c, a, b, w, dict(depth_m=depth, tip_offset_m=tip, width_margin_m=0.01,
                                                     opening_m=0.0))
            g = make_grasps(R, t, op, depths=depth)
            row[f"tip {tip} depth {depth}"] = judge(g, view, meshes)
        results.append(row)
        print(f"scene {scene}: " + "; ".join(f"{k}: good {v['good']:.1%} collide {v['collide']:.1%}"
                                             for k, v in row.items() if k != "scene"), flush=True)
    print(json.dumps(dict(benchmark="cgn_target_roundtrip", data_root=args.data_root, results=results)))


if __name__ == "__main__":
    main()
