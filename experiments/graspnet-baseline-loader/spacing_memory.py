"""What graspnet-baseline's loader holds in memory for a world's labels, per grasp-point spacing.

    PYTHONPATH=. .venv/bin/python experiments/graspnet-baseline-loader/spacing_memory.py \
        --root runs/world_baseline --loader-json /tmp/gb/batch.json [--spacings 0.005,0.0075,0.01]

Counts the grasp points `gsj world-labels` would make for every model of ROOT at each spacing
(`gsj.labels.dense.sample_grasp_points` with world-labels' seed rule: the same points it writes)
and multiplies by the bytes a grasp point costs in graspnet-baseline's loader, measured by
run_loader.py in its venv on ROOT's labels (--loader-json: its label arrays' bytes and RSS growth
over load_grasp_labels, divided by the points it loaded). Its loader holds, for the 87 models it
knows, points (3) + offsets (300x12x4x3) + scores (300x12x4) float32 + tolerance (300x12x4) float32
a point, once (train.py's two datasets share them); each GraspNetDataset adds the collision labels
of its scenes (300x12x4 bool per point of each object in each scene): train.py makes split='train'
(scenes 0-99) and 'test_seen' (100-129), 130 scenes, projected here from --objects-per-scene
objects of the mean model's points. Its DataLoader workers are forked and only read the arrays
(copy-on-write: not counted again; not measured here).
Prints one row per spacing; --json writes them.
"""

import argparse
import json
import os
import time

import numpy as np

from gsj.labelling import world_labels
from gsj.labels import dense

GRID = 300 * 12 * 4


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", required=True)
    ap.add_argument("--loader-json", required=True, help="run_loader.py's JSON for ROOT's labels")
    ap.add_argument("--spacings", default="0.005,0.006,0.0075,0.01,0.0125,0.015")
    ap.add_argument("--seed", type=int, default=0, help="world-labels' config seed")
    ap.add_argument("--objects-per-scene", type=float, default=7.5,
                    help="mean objects a train scene (graspnet preset: 5-10)")
    ap.add_argument("--scenes", type=int, default=130, help="scenes whose collision labels are held "
                    "(train.py: train 0-99 + test_seen 100-129)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    info = json.load(open(args.loader_json))
    pts = sum(info["label_points"].values())
    per_point_arrays = info["label_bytes"] / pts
    per_point_rss = (info["rss_after_labels"] - info["rss_before_labels"]) / pts
    ids = sorted(int(d) for d in os.listdir(os.path.join(args.root, "models")) if d.isdigit())
    known = [i for i in range(88) if i != 18 and i in ids]           # load_grasp_labels' 87
    rows = []
    print(f"measured: {per_point_arrays:,.0f} B of arrays, {per_point_rss:,.0f} B of RSS a grasp point "
          f"({pts:,} points of {len(info['label_points'])} models)")
    for s in [float(x) for x in args.spacings.split(",")]:
        t0 = time.perf_counter()
        counts = {i: len(dense.sample_grasp_points(world_labels._mesh(args.root, i), s,
                                                    seed=args.seed * 1000 + i)) for i in known}
        n = sum(counts.values())
        grasp = n * per_point_rss
        coll = args.scenes * args.objects_per_scene * (n / len(known)) * GRID      # bool, 1 B a grasp
        rows.append(dict(spacing_m=s, models=len(known), points=n, grasp_labels_gib=grasp / 2**30,
                         collision_gib=coll / 2**30, total_gib=(grasp + coll) / 2**30,
                         seconds=time.perf_counter() - t0))
        r = rows[-1]
        print(f"{s * 1000:5.1f} mm: {n:7,} points, grasp labels {r['grasp_labels_gib']:6.1f} GiB, "
              f"+ {args.scenes} scenes' collision labels {r['collision_gib']:5.1f} GiB "
              f"= {r['total_gib']:6.1f} GiB", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(scenes=args.scenes, objects_per_scene=args.objects_per_scene, per_point_arrays=per_point_arrays, per_point_rss=per_point_rss, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
