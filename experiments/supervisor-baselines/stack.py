"""Does the supervisor carry information that the grasp's six numbers lack? (issue 30, "find out why")

The demo's gradient-boosted trees on six numbers of the grasp (est score, width, depth, camera
distance, approach . view ray, height above the table) beat the fused supervisor at its kept count
(benchmarks/RESULTS.md, "Baselines at the supervisor's kept count"). If the supervisor saw nothing
the numbers do not, trees given its p_overconfident as a seventh number would gain nothing. Here
both trees are fitted on the VALIDATION split (the supervisor's p on its own training grasps is
fitted, not predicted: train.npz cannot be used for p), hyper-parameters by 5-fold CV on val,
then reported once on the test split, each keeping the supervisor's number of grasps at the
paper's argmax rule (p > 0.5); ROC AUC for "overconfident" on the same test grasps.

    PYTHONPATH=. .venv/bin/python experiments/supervisor-baselines/stack.py --workdir W/kinect --data-root WORLD

Prints one JSON line per camera workdir.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.model_selection import GridSearchCV
    from threadpoolctl import threadpool_limits

    from gsj.eval import baselines as bl
    from gsj.eval.predict import load_predictions
    from gsj.eval.reports import table_poses

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", nargs="+", required=True, help="supervisor workdirs with predictions/{val,test}.npz")
    ap.add_argument("--data-root", required=True, help="the world (camera poses for the height)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    for wd in a.workdir:
        val, test = (load_predictions(Path(wd) / "predictions" / f"{s}.npz") for s in ("val", "test"))
        bl.require_disjoint(test, val, "test", "val")
        cam = str(np.asarray(test["camera"]))
        rows = {}
        for name, p in (("val", val), ("test", test)):
            elig, over = bl.labelled(p, 0.4, 0.4, "ladder")
            X = bl.grasp_features(p["grasp"][elig], p["est_score"][elig], table_poses(a.data_root, cam, p)[elig])
            rows[name] = (X, np.asarray(p["p_overconfident"], np.float64)[elig], over)
        (Xv, pv, yv), (Xt, pt, yt) = rows["val"], rows["test"]
        k = int((np.asarray(pt, np.float32) <= np.float32(0.5)).sum())   # the supervisor's kept count at argmax
        out = dict(camera=cam, workdir=wd, val_labelled=int(len(yv)), test_labelled=int(len(yt)), kept=k,
                   before=round(float(1 - yt.mean()), 4))
        grid = {"max_depth": [2, 3], "max_iter": [50, 100], "learning_rate": [0.05, 0.1]}

        def fit(X):
            with threadpool_limits(1):
                gs = GridSearchCV(HistGradientBoostingClassifier(random_state=a.seed), grid, scoring="roc_auc", cv=5)
                gs.fit(X, yv)
            return gs

        for name, Xa, Xb in (("supervisor", None, None), ("trees, 6 numbers (fitted on val)", Xv, Xt),
                             ("trees, 6 numbers + supervisor p (fitted on val)", np.column_stack([Xv, pv]),
                              np.column_stack([Xt, pt]))):
            if Xa is None:
                risk = pt
            else:
                gs = fit(Xa)
                risk = gs.predict_proba(Xb)[:, 1]
            kept = bl.keep_lowest(risk, k)
            f = bl.kept_figures(yt, kept)
            out[name] = dict(confident_after=round(float(f["confident_after"]), 4), auc=round(bl.roc_auc(yt, risk), 4))
        print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
