"""Detector speed: ZF + reference rectangles at 400x400 (the seed's crops), HOG+SVM beside it, same scope.

Both detectors are timed end to end, image in -> top-N boxes out (N = the config's
``eval.max_top_n``, 10, after NMS at ``eval.nms_iou``):
- ZF: ``Detector.detect`` (the full-width 1 scale x 3 ratios RGB detector, jitted forward +
  box decoding, then NMS / top-N on the host) at each batch of --batches; figures: images/s at
  batch 1 and at the best batch; its achieved FLOP/s (conv multiply-adds x 2 per image x
  images/s) as a fraction of the dense float32 matmul FLOP/s of the same device, timed
  interleaved with it (``_common.interleaved_with_matmul``: one warm-up, REPS (5) timed calls,
  medians; one matmul size for the run, ``_common.matmul_size``);
- HOG + linear SVM: ``gsj.eval.hog_svm.detect_hog_svm`` (3 window sizes, 8 px stride, NMS /
  top-N) on one 400x400 frame, one warm-up, REPS timed calls, median seconds per frame.
For one run the old scope is printed beside it: ``forward_only_fps_batch1`` (ZF forward +
decoding without NMS / top-N, what this benchmark used to report as FPS).
The seed reports 80 FPS on a GPU and 4 s/frame for its HOG+SVM baseline.

Run: .venv/bin/python benchmarks/detector.py [--batches 1,4,16]   (about 1-2 min on 2 CPU cores)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import REPS, emit, interleaved_with_matmul, timeit  # noqa: E402

SIZE = 400


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,4,16", help="ZF batch sizes to time (comma-separated)")
    ap.add_argument("--reps", type=int, default=REPS)
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]

    from gsj import configlib
    from gsj.eval import hog_svm as hs
    from gsj.models.zf import forward_flops
    from gsj.train.detector import init_state
    from gsj.rects.detect import Detector, anchor_set, in_channels, make_model

    cfg = configlib.load_config(str(Path(__file__).resolve().parents[1] / "configs" / "detector.py") + ":1s3r")
    model = make_model(cfg)
    det = Detector(cfg, init_state(cfg, model, SIZE)["params"], SIZE)
    top_n = int(cfg.eval.max_top_n)
    flops_img = forward_flops(SIZE, in_channels(cfg), len(anchor_set(cfg)), float(cfg.model.width),
                              int(cfg.model.head_channels))
    rng = np.random.default_rng(0)
    per_batch = {}
    for bs in batches:
        rgb = rng.integers(0, 255, (bs, SIZE, SIZE, 3)).astype(np.uint8)
        dep = np.full((bs, SIZE, SIZE), 0.6, np.float32)
        t = interleaved_with_matmul(lambda: det.detect(rgb, dep, top_n=top_n, batch_size=bs),
                                    flops_img * bs, reps=args.reps)
        per_batch[bs] = dict(fps=bs / t["s_per_call"], fraction=t["fraction_of_matmul"],
                             matmul=t["matmul_flops_per_s"], n=t["matmul_n"], achieved=t["achieved_flops_per_s"])
    best = max(per_batch, key=lambda b: per_batch[b]["fps"])
    rgb1 = rng.integers(0, 255, (1, SIZE, SIZE, 3)).astype(np.uint8)
    dep1 = np.full((1, SIZE, SIZE), 0.6, np.float32)
    fwd_s = timeit(lambda: [x.block_until_ready() for x in det.forward(det.params, rgb1, dep1)], reps=args.reps)

    # HOG + linear SVM on 400x400 frames: fit on random windows (speed does not depend on the fit).
    imgs = rng.integers(0, 255, (3, SIZE, SIZE, 3)).astype(np.uint8)
    boxes = np.array([[[100, 180, 219, 219], [150, 100, 249, 139]]] * 3, np.float32)
    model_hs = hs.train_hog_svm(imgs, boxes, np.full(3, 2), negatives_per_image=20)
    hog_s = timeit(lambda: hs.detect_hog_svm(model_hs, imgs[:1], top_n=top_n, nms_iou=float(cfg.eval.nms_iou)),
                   reps=args.reps)
    first = per_batch[batches[0]]
    figures = {"fps_batch1" if batches[0] == 1 else f"fps_batch{batches[0]}": first["fps"],
               "fps_best": per_batch[best]["fps"], "best_batch": best,
               "fps_by_batch": {str(b): v["fps"] for b, v in per_batch.items()},
               "gflop_per_image": flops_img / 1e9, "achieved_gflops_best": per_batch[best]["achieved"] / 1e9,
               "hog_svm_s_per_frame": hog_s, "image_size": SIZE, "top_n": top_n, "reps": args.reps,
               "scope": "detect(): image -> top-N boxes after NMS, both detectors",
               "forward_only_fps_batch1": 1.0 / fwd_s}
    emit("detector", figures,
         baseline={"matmul_gflops": per_batch[best]["matmul"] / 1e9, "matmul_n": per_batch[best]["n"],
                   "hog_svm_fps": 1.0 / hog_s},
         ratio={"achieved_over_matmul_best": per_batch[best]["fraction"],
                "achieved_over_matmul_by_batch": {str(b): v["fraction"] for b, v in per_batch.items()},
                "zf_batch1_over_hog_speed": first["fps"] * hog_s})


if __name__ == "__main__":
    main()
