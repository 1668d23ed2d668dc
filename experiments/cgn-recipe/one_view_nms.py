"""Where the one-view fit loses its top-50: the network's ranking, its poses, or the pose NMS?

On one view (the one a checkpoint was fitted to, by one_view_fit.py), the trained network on the
estimator's own cloud (``_cgn.centres``: its crop and draw, seeded), at the FPS centres on objects:
- ranking: ROC AUC of its confidence for "label positive" (``targets.point_targets``: a good grasp's
  contact within 5 mm) and for "its own grasp here is good" (gsj's ground truth: force closure at
  mu <= 0.4, no collision);
- its 50 most confident grasps without NMS, and the 50 the estimator keeps after its pose NMS
  (3 cm / 30 deg): their share good, of label positives, good where positive / negative, the
  label grasps' share good at the same positive centres, and the lowest confidence taken.

    PYTHONPATH=. .venv/bin/python experiments/cgn-recipe/one_view_nms.py --data-root W --checkpoint RUN \\
        [--scene 0] [--camera kinect] [--view 0] [--depth clean] [--seeds 0 1]

Prints one JSON line per seed and selection, and one per seed with the AUCs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [_HERE, os.path.dirname(os.path.dirname(_HERE))]   # _cgn / gsj


def main(argv=None) -> int:
    from sklearn.metrics import roc_auc_score

    from gsj import graspnet
    from gsj.estimators.contact_graspnet import targets
    from gsj.estimators.contact_graspnet.estimator import place_grasps
    from gsj.grasps.array import make_grasps
    from gsj.grasps.nms import nms_grasps
    from gsj.labels.evaluate import evaluate_view_grasps

    from _cgn import centres, trained_estimator, view_arguments, with_depth

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    view_arguments(ap, (0, 1))
    args = ap.parse_args(argv)

    est = trained_estimator(args.checkpoint, "one_view_nms")
    if est is None:
        return 2
    view = graspnet.load_view(args.data_root, args.scene, args.camera, args.view)
    vw = with_depth(view, args.depth)
    meshes = graspnet.load_meshes(args.data_root, view.object_ids)
    gt = targets.view_gt_grasps(view, mu=0.4, max_grasps=None)

    def grasps(c, a, b, w, score):
        a = a / np.linalg.norm(a, axis=1, keepdims=True)
        b = b - np.sum(a * b, 1, keepdims=True) * a
        b = b / np.linalg.norm(b, axis=1, keepdims=True)
        R, t, opening = place_grasps(c, a, b, w, est.s, 0.1)
        return make_grasps(R, t, opening, scores=score, depths=float(est.s.depth_m),
                           object_ids=np.full(len(t), -1, np.int64))

    def good(g):
        r = evaluate_view_grasps(g, vw, meshes)
        lad, col = np.asarray(r["min_friction_ladder"]), np.asarray(r["collision"])
        return (lad > 0) & (lad <= 0.4) & ~col

    r3 = lambda x: round(float(x), 3)  # noqa: E731
    for seed in args.seeds:
        cv = centres(est, vw, seed, gt)
        out, lab, on, c0 = cv["out"], cv["labels"], cv["on_obj"], cv["centre"]
        idx = np.nonzero(on)[0]
        score = 1 / (1 + np.exp(-out["logits"][idx].astype(np.float64)))
        c = out["contacts"].astype(np.float64)[idx] + c0
        f64 = lambda k: out[k][idx].astype(np.float64)  # noqa: E731
        g_net = grasps(c, f64("approach"), f64("baseline"), f64("width_clamped"), score)
        ok_net = good(g_net)
        pos = lab["contact"][idx] > 0
        ok_label = np.zeros(len(idx), bool)
        if pos.any():
            pi = idx[pos]
            ok_label[pos] = good(grasps(c[pos], *(lab[k][pi].astype(np.float64) for k in ("approach", "baseline", "width")),
                                        score[pos]))
        kept = nms_grasps(g_net, 0.03, 30.0)
        for name, sel in (("top 50, no NMS", np.argsort(-score, kind="stable")[:50]),
                          ("top 50 after the pose NMS", kept[:50])):
            p = pos[sel]
            print(json.dumps(dict(seed=seed, selection=name, n=int(len(sel)), network_good=r3(ok_net[sel].mean()),
                                  label_positive=r3(p.mean()),
                                  network_good_at_positives=r3(ok_net[sel][p].mean()) if p.any() else None,
                                  network_good_at_negatives=r3(ok_net[sel][~p].mean()) if (~p).any() else None,
                                  label_grasp_good_at_positives=r3(ok_label[sel][p].mean()) if p.any() else None,
                                  lowest_confidence=r3(score[sel].min()))), flush=True)
        print(json.dumps(dict(seed=seed, centres_on_objects=int(on.sum()), label_positives=int(pos.sum()),
                              kept_by_nms=int(len(kept)), positives_kept_by_nms=int(pos[kept].sum()),
                              network_good_all=r3(ok_net.mean()),
                              auc_confidence_label_positive=r3(roc_auc_score(pos, score)) if 0 < pos.sum() < len(pos) else None,
                              auc_confidence_own_grasp_good=r3(roc_auc_score(ok_net, score)) if 0 < ok_net.sum() < len(ok_net) else None)),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
