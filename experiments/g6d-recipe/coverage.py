"""Where oracle (a) loses: how many of the VAE's samples are good, and how many distinct good poses survive NMS.

    .venv/bin/python experiments/g6d-recipe/coverage.py --data-root W --vae VAE --evaluator EVAL --scenes 4 5 \
        [--samples 32 200] [--label-positives 16 100] [--cameras kinect realsense] [--depth clean]

For oracle.py's truth-scored candidates (the VAE's samples, and the dense labels' positives +
as many negatives), per view of the held-out scenes: the candidates of every object and the
fraction of them that are good (ground truth of each candidate as the estimator builds it,
before NMS: ``OracleEstimator`` with the pose NMS and the caps switched off), then, through the
estimator's own NMS and caps, the grasps kept and the good ones among them (what top-50 good
can reach: at most good kept / min(50, kept)). Means over views; one table and one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import oracle  # noqa: E402

from gsj import configlib, graspnet  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    oracle.add_arguments(ap)
    ap.add_argument("--depth", default="clean", choices=("clean", "noisy"))
    args = oracle.parse_args(ap, argv)   # one --label-positives per --samples (zip would drop the rest)
    ests = {}
    for n, lp in zip(args.samples, args.label_positives):
        s = configlib.load_config(f"{oracle.REPO / 'configs' / 'graspnet6dof.py'}:sampler").graspnet6dof
        s.vae, s.evaluator, s.num_samples = args.vae, args.evaluator, int(n)
        raw = s.copy_and_resolve_references()
        raw.nms_translation_m, raw.nms_rotation_deg, raw.max_per_object, raw.max_per_view = 0.0, 0.0, 10**6, 10**6
        for name, src, lpos in ((f"vae@{n}", "vae", 0), (f"labels@{2 * lp}", "labels", lp)):
            ests[name] = (oracle.OracleEstimator(raw, source=src, scorer="truth", label_positives=lpos or 1),
                          oracle.OracleEstimator(s, source=src, scorer="truth", label_positives=lpos or 1))
    print("| candidates | camera | views | candidates / view | good before NMS | kept / view | good kept / view |")
    print("|---|---|---|---|---|---|---|")
    out = {}
    for cam in args.cameras:
        per = {k: dict(n=[], good=[], kept=[], kept_good=[]) for k in ests}
        for sc in args.scenes:
            for v in graspnet.view_ids(args.data_root, sc, cam):
                view = graspnet.load_view(args.data_root, sc, cam, v)
                if args.depth == "clean":
                    view = dataclasses.replace(view, depth_m=view.depth_clean_m)
                for name, (e_raw, e_nms) in ests.items():
                    g_raw = e_raw(view, np.random.default_rng([sc, v, 7]))
                    g = e_nms(view, np.random.default_rng([sc, v, 7]))
                    p = per[name]
                    p["n"].append(len(g_raw)); p["good"].append(float(g_raw[:, 0].mean()) if len(g_raw) else 0.0)
                    p["kept"].append(len(g)); p["kept_good"].append(int((g[:, 0] > 0.5).sum()))
        for name, p in per.items():
            r = {k: float(np.mean(x)) for k, x in p.items()}
            r["views"] = len(p["n"])
            out[f"{name}/{cam}"] = r
            print(f"| {name} | {cam} | {r['views']} | {r['n']:.1f} | {r['good']:.3f} | {r['kept']:.1f} | "
                  f"{r['kept_good']:.1f} |", flush=True)
    print(json.dumps({"depth": args.depth, "rows": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
