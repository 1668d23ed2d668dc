"""Contact-GraspNet training targets per view (``targets.view_example``) next to the network's forward pass.

    .venv/bin/python benchmarks/cgn_targets.py [--root WORLD] [--camera kinect] [--views 5]
        [--num-points 20000] [--max-grasps 16000] [--reps 5]

Without --root it generates a 1-scene world (``configs/world.py:tiny``, 3 views, resolution 0.5)
and labels it (``configs/world_labels.py:tiny``); with --root it uses a labelled world
(``gsj world`` + ``gsj world-labels``), e.g. the quick one. The question it answers: should the
targets be computed in the input pipeline, or written once as records? Timed, after one
warm-up each, on the first --views views of the first scene (cgn's sizes by default: 20,000
points, 8000 grasps = 16,000 contact rows):

  cold     view_example with the scene cache cleared: decompress the scene's label files and
           find its good grid cells (once per scene per input worker), then the view's work
  warm     view_example on a cached scene: read the view (depth PNG, meta), back-project and
           draw the cloud, draw and ray-cast the grasps' jaws, one KD-tree query (per example)
  forward  the Contact-GraspNet network (paper sizes: 2048 / 512 / 128 centres, random-init
           weights; cost does not depend on their values) on the same cloud, jitted: a training
           step costs more (forward + backward), so this is a lower bound of a step

  threads  warm views through cgn-train's input ``Prefetcher`` (``data.workers``) with 1 thread and
           with min(4, cores) threads: views/s of each, the speedup (the work releases the GIL
           for most of its time; on an accelerator the paper step needs more than one thread)

  miss/hit cgn-train's own example (configs/cgn_train.py:quick's data section: rows drawn once per
           scene, positives whose rebuilt grasp is good, its crop and 4,096 points) with the
           scene and view caches cleared, and with the view's rows cached (``data.cache_views``):
           what a training example costs before and after its view is in the cache

warm and forward are interleaved (``_common.interleaved``), miss and hit too; cold is timed in its own reps.
ratio = warm / forward (< 1: the pipeline costs less than a fraction of a step, and one input
worker keeps up). Prints one JSON line (last line).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _common  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def make_world(tmp: Path) -> Path:
    from gsj.cli import main

    root = tmp / "world"
    rc = main(["world", "--config", str(ROOT / "configs/world.py:tiny"), "--out", str(root), "--config.num_scenes=1",
               "--config.num_views=3", "--config.resolution=0.5"])
    assert rc == 0, "gsj world failed"
    rc = main(["world-labels", "--root", str(root), "--config", str(ROOT / "configs/world_labels.py:tiny")])
    assert rc == 0, "gsj world-labels failed"
    return root


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="", help="a labelled world (default: generate and label a tiny one)")
    ap.add_argument("--camera", default="kinect")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--num-points", type=int, default=20000)
    ap.add_argument("--max-grasps", type=int, default=16000, help="contact rows (2 per grasp; cgn: 8000 grasps)")
    ap.add_argument("--reps", type=int, default=_common.REPS)
    args = ap.parse_args()

    import jax
    import numpy as np

    from gsj.estimators.contact_graspnet import targets
    from gsj.models.cgn import CgnConfig, ContactGraspNet, group_points
    from gsj import graspnet

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.root) if args.root else make_world(Path(tmp))
        scene = graspnet.scene_ids(root)[0]
        views = graspnet.view_ids(root, scene, args.camera)[: args.views]
        cfg = dict(num_points=args.num_points, max_grasps=args.max_grasps, radius=0.005, mu=0.4, depth="noisy")
        rng = np.random.default_rng(0)
        state = {"i": 0}

        def example():
            v = views[state["i"] % len(views)]
            state["i"] += 1
            return targets.view_example(root, scene, args.camera, v, cfg, rng)

        def cold():
            targets._CACHE.clear()
            return example()

        ex = example()
        model = ContactGraspNet(CgnConfig())
        pts = jax.numpy.asarray(ex["points"] - ex["points"].mean(0))
        variables = model.init(jax.random.PRNGKey(0), pts, group_points(pts, model.cfg))
        fwd = jax.jit(lambda var, p: model.apply(var, p, group_points(p, model.cfg))["logits"])

        def forward():
            fwd(variables, pts).block_until_ready()

        t0 = time.perf_counter()
        cold_s = _common.median(_common.time_reps(cold, reps=max(3, args.reps // 2)))
        times = _common.interleaved({"warm": example, "forward": forward}, reps=args.reps)
        warm, fw = _common.median(times["warm"]), _common.median(times["forward"])
        good = int(ex["gt_valid"].sum())
        from gsj.train.cgn import Prefetcher
        n_thr = max(1, min(4, os.cpu_count() or 1))
        n_ex = 4 * max(n_thr, 2)

        def through(workers):
            t = time.perf_counter()
            p = Prefetcher(lambda s: targets.view_example(root, scene, args.camera, views[s % len(views)], cfg,
                                                          np.random.default_rng([1, s])), 0, n_ex, workers)
            for _ in range(n_ex):
                p.take()
            p.close()
            return n_ex / (time.perf_counter() - t)
        vps = {w: _common.median([through(w) for _ in range(3)]) for w in sorted({1, n_thr})}

        from gsj import configlib
        from gsj.train import cgn as cgn_train
        tcfg = configlib.load_config(str(ROOT / "configs/cgn_train.py:quick"))
        tdata = dict(tcfg.data.to_dict(), width_bins=tuple(tcfg.model.width_bins))
        tplace = cgn_train.placement_of(tcfg)

        def train_example():
            return targets.view_example(root, scene, args.camera, views[0], tdata, rng, placement=tplace)

        def miss():
            targets._CACHE.clear()
            targets._VIEW_CACHE.clear()
            return train_example()
        train_example()
        cache_t = _common.interleaved({"miss": miss, "hit": train_example}, reps=args.reps)
        miss_s, hit_s = _common.median(cache_t["miss"]), _common.median(cache_t["hit"])
        _common.emit("cgn_targets", {
            "warm_s_per_view": round(warm, 4), "cold_s_per_view": round(cold_s, 4),
            "views_per_s_warm": round(1.0 / warm, 2), "num_points": args.num_points,
            "max_grasps_rows": args.max_grasps, "rows_drawn_first_view": good,
            "positive_points_first_view": int(ex["contact"].sum()),
            "views_per_s_1_thread": round(vps[1], 2), f"views_per_s_{n_thr}_threads": round(vps[n_thr], 2),
            "thread_speedup": round(vps[n_thr] / vps[1], 2),
            "train_example_miss_s": round(miss_s, 4), "train_example_hit_s": round(hit_s, 4),
            "world": str(args.root or "tiny (generated)"), "camera": args.camera, "views": len(views),
            "timing_wall_s": round(time.perf_counter() - t0, 1)},
            {"forward_s": round(fw, 4), "what": "Contact-GraspNet forward pass (paper sizes) on the same cloud"},
            {"warm_over_forward": round(warm / fw, 3), "cold_over_forward": round(cold_s / fw, 3),
             "train_example_hit_over_miss": round(hit_s / miss_s, 3)})


if __name__ == "__main__":
    main()
