"""Which part of a trained Contact-GraspNet's best grasps fails: orientation, width, or both.

For the ``--top`` most confident FPS centres on objects of a checkpoint on a view (the
estimator's own cloud: its crop, seed as cgn_train_quality.py), those that are label
positives (``targets.point_targets``: a good grasp's contact within 5 mm; good = force closure at
mu <= 0.4 without collision, every good grasp of the scene) give five grasp sets at the same
contacts, each placed by ``estimator.place_grasps`` (the checkpoint's placement) and judged by
gsj's ground truth (good / collides; in the JSON also the collisions without the table: with the
objects alone; a JSON ``means`` over the views per set):

  network                  the network's approach, baseline and width;
  label                    the label's (the nearest good contact row's): what a perfect
                           prediction of the training target gives;
  network + label width    the network's orientation with the label's width;
  label + network width    the label's orientation with the network's width;
  label approach / label baseline   one of the network's directions replaced by the label's.

Also the median cosines of the network's approach and baseline to the label's, the median width
error and the mean widths.

    .venv/bin/python experiments/cgn-recipe/cgn_grasp_parts.py --data-root W --checkpoint RUN [--scenes 5] [--views 0 1 2] [--depth clean]
Prints a line per view and one JSON line (figure: mean good of the network's grasps; baseline:
the label grasps' at the same centres).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [_HERE, os.path.dirname(os.path.dirname(_HERE))]   # _cgn / gsj

PARTS = ("network", "label", "network_label_width", "label_network_width", "label_approach", "label_baseline")


def main(argv=None) -> int:
    from gsj.errors import GsjError
    from gsj.estimators.contact_graspnet import targets
    from gsj.estimators.contact_graspnet.estimator import place_grasps
    from gsj.grasps.array import make_grasps
    from gsj.labels.evaluate import evaluate_view_grasps
    from gsj import graspnet

    from _cgn import centres, trained_estimator, with_depth

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--checkpoint", required=True, help="a gsj cgn-train workdir")
    ap.add_argument("--scenes", type=int, nargs="+", default=[5], help="default: 5 (the quick world's validation scene)")
    ap.add_argument("--views", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--camera", default="kinect", choices=graspnet.CAMERAS)
    ap.add_argument("--depth", default="clean", choices=("noisy", "clean"))
    ap.add_argument("--top", type=int, default=50)
    args = ap.parse_args(argv)

    est = trained_estimator(args.checkpoint, "cgn_grasp_parts")
    if est is None:
        return 2
    max_w = 0.1

    def judge(view, meshes, contacts, a, b, w):
        a = a / np.linalg.norm(a, axis=1, keepdims=True)
        b = b - np.sum(a * b, axis=1, keepdims=True) * a
        b = b / np.linalg.norm(b, axis=1, keepdims=True)
        R, t, opening = place_grasps(contacts, a, b, w, est.s, max_w)
        g = make_grasps(R, t, opening, scores=np.ones(len(t)), depths=float(est.s.depth_m),
                        object_ids=np.full(len(t), -1, np.int64))   # -1: the evaluator assigns (column 16 only validated)
        r = evaluate_view_grasps(g, view, meshes)
        lad, col = np.asarray(r["min_friction_ladder"]), np.asarray(r["collision"])
        on_objects = np.asarray(evaluate_view_grasps(g, view, meshes, {"with_table": False})["collision"])
        fc = (lad > 0) & (lad <= 0.4)
        return dict(good=round(float(np.mean(fc & ~col)), 4), collides=round(float(np.mean(col)), 4),
                    collides_objects=round(float(np.mean(on_objects)), 4))

    rows = []
    try:
        for scene in args.scenes:
            for v in args.views:
                view = graspnet.load_view(args.data_root, scene, args.camera, v)
                vw = with_depth(view, args.depth)
                meshes = graspnet.load_meshes(args.data_root, view.object_ids)
                gt = targets.view_gt_grasps(view, mu=0.4, max_grasps=None)
                cv = centres(est, vw, 1000 * scene + v, gt)   # the seed cgn_train_quality.py gives the view
                out, lab, on_obj, c0 = cv["out"], cv["labels"], cv["on_obj"], cv["centre"]
                top = np.argsort(-np.where(on_obj, out["logits"], -np.inf), kind="stable")[: args.top]
                pos = top[lab["contact"][top] > 0]
                if pos.size == 0:
                    print(f"scene {scene} view {v}: none of the top {args.top} centres is a label positive", flush=True)
                    continue
                c = out["contacts"].astype(np.float64)[pos] + c0
                a, b = out["approach"][pos].astype(np.float64), out["baseline"][pos].astype(np.float64)
                w = out["width_clamped"][pos].astype(np.float64)
                la, lb, lw = (lab[k][pos].astype(np.float64) for k in ("approach", "baseline", "width"))
                sets = dict(network=(a, b, w), label=(la, lb, lw), network_label_width=(a, b, lw),
                            label_network_width=(la, lb, w), label_approach=(la, b, w), label_baseline=(a, lb, w))
                row = dict(scene=scene, view=v, depth=args.depth, top=len(top), label_positives=int(pos.size),
                           **{k: judge(vw, meshes, c, *x) for k, x in sets.items()},
                           approach_cos_median=round(float(np.median(np.sum(a * la, 1))), 3),
                           baseline_cos_median=round(float(np.median(np.sum(b * lb, 1))), 3),
                           width_err_median_mm=round(1000 * float(np.median(np.abs(w - lw))), 1),
                           width_mean_m=round(float(w.mean()), 4), label_width_mean_m=round(float(lw.mean()), 4))
                rows.append(row)
                print(f"scene {scene} view {v}: {pos.size} of the top {len(top)} are label positives; good / collides: "
                      + ", ".join(f"{k} {row[k]['good']:.0%}/{row[k]['collides']:.0%}" for k in PARTS)
                      + f"; approach cos {row['approach_cos_median']}, baseline cos {row['baseline_cos_median']}, "
                      f"width error {row['width_err_median_mm']} mm", flush=True)
    except GsjError as e:
        print(f"cgn_grasp_parts: {e}", file=sys.stderr)
        return 2
    if not rows:
        print("cgn_grasp_parts: no view had a label positive among its top centres", file=sys.stderr)
        return 1
    print(json.dumps(dict(benchmark="cgn_grasp_parts", checkpoint=args.checkpoint, data_root=args.data_root,
                          figure=round(float(np.mean([r["network"]["good"] for r in rows])), 4),
                          baseline=round(float(np.mean([r["label"]["good"] for r in rows])), 4),
                          means={k: {q: round(float(np.mean([r[k][q] for r in rows])), 4) for q in rows[0][k]}
                                 for k in PARTS}, rows=rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
