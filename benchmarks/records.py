"""Records throughput: end-to-end prep grasps/s, bytes per record at S=512 and S=128, read+decode/s.

Run:  .venv/bin/python benchmarks/records.py [--views 4] [--grasps 40] [--workers 1] [--reps 5]
Prints one JSON line. Source: the synthetic stand-in views (``configs/prep.py:synthetic``; an
analytic tilted plane with a box, 2 mm gaussian noise, 2% holes) at 640x360 (S=128, P=512, the
quick preset's sizes) and 1280x720 (S=512, P=1000, the paper's), so the figures measure the
records engine (crops, Beam, TFDS ArrayRecord writing, grain reading) without the estimator and
ground truth, which have their own benchmarks.

figures:
  prep_grasps_per_s_S128 / _S512   records written per second of the whole `gsj prep` (Beam
                                   DirectRunner start-up included, wall clock; _cpu_s: per CPU
                                   second of the process, fairer on a loaded machine)
  bytes_per_record_S128 / _S512    ArrayRecord shard bytes / records (depth crop zlib-encoded)
  read_records_per_s_S128 / _S512  make_supervisor_loader (grain, decode, batch 8) records/s
baseline (same run):
  crop_grasps_per_s_S128 / _S512   crops.view_crops alone on the same views (no Beam, no writing)
  raw_bytes_per_record_*           the record's arrays uncompressed
  decode_records_per_s_*           the TFDS data source's own decode, no grain
ratio: figure / baseline (prep overhead, compression, grain overhead).
Timing: one warm-up prep, then --reps (5) timed preps, each followed by the crops baseline;
grain read and TFDS decode: one warm-up each, then --reps rounds alternately; medians.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from _common import REPS, emit, interleaved, median  # noqa: E402

from gsj import configlib  # noqa: E402
from gsj.records import crops, make_supervisor_loader, synthetic  # noqa: E402
from gsj.records.loader import open_records  # noqa: E402
from gsj.records.prep import run_prep  # noqa: E402


def _cfg(P, S, H, W, views, grasps, workers):
    cfg = configlib.load_config(f"{HERE.parent / 'configs' / 'prep.py'}:synthetic")
    over = {"num_points": P, "crop_size": S, "synthetic.height": H, "synthetic.width": W,
            "synthetic.num_scenes": views, "synthetic.num_views": 1, "synthetic.num_grasps": grasps,
            "synthetic.noise_m": 0.002, "test_fraction": 0.25,
            "beam.direct_num_workers": workers,
            "beam.direct_running_mode": "in_memory" if workers == 1 else "multi_processing"}
    return configlib.apply_overrides(cfg, {k: str(v) for k, v in over.items()}, source="bench")


def _crop_rate(cfg) -> float:
    c = cfg.to_dict()
    s = c["synthetic"]
    n, t = 0, 0.0
    for scene in range(s["num_scenes"]):
        v = synthetic.synthetic_view(scene, c["camera"], 0, height=s["height"], width=s["width"],
                                     seed=c["seed"], noise_m=s["noise_m"])
        res = synthetic.synthetic_results(v, np.random.default_rng(synthetic.view_seed(c["seed"], scene, c["camera"], 0)),
                                          num_grasps=s["num_grasps"])
        t0 = time.perf_counter()
        ctx = crops.view_context(v.depth_m, v.K)
        g = res["grasps"]
        for i in range(0, len(g), c["crop_chunk"]):
            crops.view_crops(ctx, g[i:i + c["crop_chunk"]], radius_m=c["radius_m"], num_points=c["num_points"],
                             crop_size=c["crop_size"], seed=c["seed"], grasp_keys=np.arange(i, min(len(g), i + c["crop_chunk"])))
        t += time.perf_counter() - t0
        n += len(g)
    return n / t


def _raw_bytes(P, S) -> int:
    return P * 3 * 4 + P + P * 4 + S * S * 2 + 17 * 4 + 4 * 4 + 2 + 5 * 4 + len("kinect")


def _measure(tag, P, S, H, W, args, tmp):
    cfg = _cfg(P, S, H, W, args.views, args.grasps, args.workers)
    # prep: one warm-up run, then --reps timed runs (each a whole `gsj prep`, Beam start-up
    # included), each followed by the crops-alone baseline on the same views; medians.
    prep_s, prep_cpu_s, crop_rates = [], [], []
    for r in range(1 + args.reps):
        out = Path(tmp) / tag / f"run{r}"
        t0, c0 = time.perf_counter(), time.process_time()
        rep = run_prep(cfg, out, progress=False)
        if r:
            prep_s.append(time.perf_counter() - t0)
            prep_cpu_s.append(time.process_time() - c0)
        crop_rates.append(_crop_rate(cfg))
    n = sum(s["records"] for s in rep["splits"].values())
    rec = open_records(out)
    meta = json.loads((out / "prep.json").read_text())
    nbytes = sum(meta["shards"].values())
    n_train = rec.num_examples("train")

    def read():   # read + decode through grain (every record of the train split, eligible or not)
        ld = make_supervisor_loader(out, "train", eligible_only=False, batch_size=8, shuffle=True, seed=0)
        return sum(int(b["valid"].sum()) for b in ld)

    src = rec.builder.as_data_source("train")

    def decode():
        for i in range(n_train):
            src[i]

    t = interleaved({"read": read, "decode": decode}, reps=args.reps)
    return dict(prep=n / median(prep_s), bytes=nbytes / n, read=n_train / median(t["read"]),
                crop=median(crop_rates[1:]), raw=_raw_bytes(P, S), decode=n_train / median(t["decode"]),
                records=n, prep_s=median(prep_s), prep_cpu=n / median(prep_cpu_s))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--views", type=int, default=4)
    p.add_argument("--grasps", type=int, default=40, help="grasps per view")
    p.add_argument("--workers", type=int, default=1, help="Beam workers (1: in-process)")
    p.add_argument("--reps", type=int, default=REPS, help="timed preps / reads after one warm-up (medians)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="gsj_bench_records_") as tmp:
        small = _measure("s128", 512, 128, 360, 640, args, tmp)
        big = _measure("s512", 1000, 512, 720, 1280, args, tmp)
    figures, baseline, ratio = {}, {}, {}
    for tag, m in (("S128", small), ("S512", big)):
        figures[f"prep_grasps_per_s_{tag}"] = round(m["prep"], 1)
        figures[f"prep_grasps_per_cpu_s_{tag}"] = round(m["prep_cpu"], 1)
        figures[f"bytes_per_record_{tag}"] = round(m["bytes"])
        figures[f"read_records_per_s_{tag}"] = round(m["read"], 1)
        figures[f"records_{tag}"] = m["records"]
        figures[f"prep_seconds_{tag}"] = round(m["prep_s"], 2)
        baseline[f"crop_grasps_per_s_{tag}"] = round(m["crop"], 1)
        baseline[f"raw_bytes_per_record_{tag}"] = m["raw"]
        baseline[f"decode_records_per_s_{tag}"] = round(m["decode"], 1)
        ratio[f"prep_over_crop_{tag}"] = round(m["prep"] / m["crop"], 4)
        ratio[f"compression_{tag}"] = round(m["bytes"] / m["raw"], 4)
        ratio[f"grain_over_decode_{tag}"] = round(m["read"] / m["decode"], 4)
    figures["views"], figures["grasps_per_view"], figures["beam_workers"] = args.views, args.grasps, args.workers
    figures["reps"] = args.reps
    emit("records", figures, baseline, ratio)


if __name__ == "__main__":
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    main()
