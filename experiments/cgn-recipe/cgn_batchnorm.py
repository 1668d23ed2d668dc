"""A trained Contact-GraspNet at inference with running BatchNorm averages vs each cloud's own statistics.

gsj cgn-train normalises every cloud by its own BatchNorm statistics (per cloud, vmapped). At
inference the running averages (cgn's rule) stand in for them, and per-cloud statistics differ
from view to view (how much of the cloud is table). For each view (``--scenes``, ``--views``,
both depths) and each mode (``running`` / ``cloud``: the estimator's ``contact_graspnet.batch_norm``),
on the estimator's own cloud (``ContactGraspNetEstimator.cloud``: the checkpoint's crop, the
same seed as cgn_train_quality.py; a camera-frame checkpoint):

  auc        ROC AUC of the confidence logits of the FPS centres against their contact labels
             (``targets.point_targets`` at the centres: a good grasp's contact within 5 mm;
             good = force closure at mu <= 0.4 without collision, every good grasp of the scene);
  auc_obj    the same over the centres on objects (the estimator keeps only those);
  top50_good the estimator's top-50 grasps that are good by gsj's ground truth (as in
             cgn_train_quality.py);
  positives  the fraction of centres (and of object centres) that are labelled positive.

    .venv/bin/python experiments/cgn-recipe/cgn_batchnorm.py --data-root W --checkpoint RUN [--scenes 5] [--views 0 1 2 3 4]
Prints a line per view and mode, then one JSON line (figure: mean auc with the cloud's statistics;
baseline: with running averages).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [_HERE, os.path.dirname(os.path.dirname(_HERE))]   # _cgn / gsj

MODES = ("running", "cloud")


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Mann-Whitney ROC AUC (ties get mean ranks); NaN when one class is absent."""
    from scipy.stats import rankdata
    y = np.asarray(label) > 0
    npos, nneg = int(y.sum()), int((~y).sum())
    if npos == 0 or nneg == 0:
        return float("nan")
    r = rankdata(score)
    return float((r[y].sum() - npos * (npos + 1) / 2) / (npos * nneg))


def main(argv=None) -> int:
    from gsj.errors import GsjError
    from gsj.estimators.contact_graspnet import targets
    from gsj.labels.evaluate import evaluate_view_grasps
    from gsj import graspnet

    from _cgn import centres, trained_estimator, with_depth
    from cgn_train_quality import top_good

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--checkpoint", required=True, help="a gsj cgn-train workdir")
    ap.add_argument("--scenes", type=int, nargs="+", default=[5], help="default: 5 (the quick world's validation scene)")
    ap.add_argument("--views", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--camera", default="kinect", choices=graspnet.CAMERAS)
    args = ap.parse_args(argv)

    ests = {}
    for mode in MODES:
        ests[mode] = trained_estimator(args.checkpoint, "cgn_batchnorm", batch_norm=mode)
        if ests[mode] is None:
            return 2
    rows = []
    try:
        for scene in args.scenes:
            for v in args.views:
                view = graspnet.load_view(args.data_root, scene, args.camera, v)
                meshes = graspnet.load_meshes(args.data_root, view.object_ids)
                gt_all = targets.view_gt_grasps(view, mu=0.4, max_grasps=None)
                for depth in ("noisy", "clean"):
                    vw = with_depth(view, depth)
                    for mode, est in ests.items():
                        seed = 1000 * scene + v      # the estimator's own draw, as cgn_train_quality.py seeds it
                        c = centres(est, vw, seed, gt_all)
                        lab, on_obj, logits = c["labels"]["contact"], c["on_obj"], c["out"]["logits"]
                        g = est(vw, np.random.default_rng(seed))
                        row = dict(scene=scene, view=v, depth=depth, mode=mode,
                                   auc=round(roc_auc(logits, lab), 4),
                                   auc_obj=round(roc_auc(logits[on_obj], lab[on_obj]), 4),
                                   top50_good=round(top_good(g, evaluate_view_grasps(g, vw, meshes)), 4),
                                   positives=round(float(lab.mean()), 4), object_centres=int(on_obj.sum()),
                                   positives_obj=round(float(lab[on_obj].mean()) if on_obj.any() else 0.0, 4))
                        rows.append(row)
                        print(f"scene {scene} view {v} {depth:<5} {mode:<7}: auc {row['auc']:.3f} (objects "
                              f"{row['auc_obj']:.3f}), top-50 good {row['top50_good']:.1%}; {row['object_centres']} "
                              f"object centres, {row['positives_obj']:.1%} of them positive", flush=True)
    except GsjError as e:
        print(f"cgn_batchnorm: {e}", file=sys.stderr)
        return 2
    mean = {m: {k: round(float(np.nanmean([r[k] for r in rows if r["mode"] == m])), 4)
                for k in ("auc", "auc_obj", "top50_good")} for m in MODES}
    print(json.dumps(dict(benchmark="cgn_batchnorm", checkpoint=args.checkpoint, data_root=args.data_root,
                          camera=args.camera, scenes=args.scenes, views=args.views, figure=mean["cloud"],
                          baseline=mean["running"], rows=rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
