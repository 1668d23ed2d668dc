"""gsj prep's speed with Beam's time-based data-plane flush (1000 ms, as before the fix) and without
it (gsj's runner now), interleaved in one run.

Run:  .venv/bin/python experiments/beam-flush-race/prep_speed.py [--reps 3]
Source: the synthetic stand-in views at the quick preset's sizes (P=512, S=128, 640x360), 6 views
x 60 grasps, Beam's default multi_processing mode with 2 workers. Prints one JSON line: the median
seconds of each setting, their ratio, and how many runs of each failed gsj's records check.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from gsj import configlib  # noqa: E402
from gsj.errors import GsjError  # noqa: E402
from gsj import beamlib  # noqa: E402
from gsj.records.prep import run_prep  # noqa: E402


def _cfg():
    cfg = configlib.load_config(f"{ROOT / 'configs' / 'prep.py'}:synthetic")
    over = {"num_points": 512, "crop_size": 128, "synthetic.height": 360, "synthetic.width": 640,
            "synthetic.num_scenes": 6, "synthetic.num_views": 1, "synthetic.num_grasps": 60,
            "synthetic.noise_m": 0.002, "beam.direct_num_workers": 2, "beam.direct_running_mode": "multi_processing"}
    return configlib.apply_overrides(cfg, {k: str(v) for k, v in over.items()}, source="experiment")


def one(out: Path, fix: bool) -> tuple[float, bool]:
    real = beamlib.no_time_flush
    if not fix:
        beamlib.no_time_flush = contextlib.nullcontext  # the runner as it was before the fix
    t0 = time.perf_counter()
    try:
        run_prep(_cfg(), out, progress=False)
        ok = True
    except GsjError:
        ok = False
    finally:
        beamlib.no_time_flush = real
    return time.perf_counter() - t0, ok


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    times = {"fix": [], "beam_1000ms": []}
    failed = {"fix": 0, "beam_1000ms": 0}
    with tempfile.TemporaryDirectory() as tmp:
        one(Path(tmp) / "warmup", True)
        for r in range(args.reps):
            for name in ("beam_1000ms", "fix"):
                s, ok = one(Path(tmp) / f"{name}_{r}", name == "fix")
                times[name].append(s)
                failed[name] += not ok
    med = {k: statistics.median(v) for k, v in times.items()}
    print(json.dumps(dict(prep_s_without_time_flush=round(med["fix"], 2),
                          prep_s_beam_time_flush_1000ms=round(med["beam_1000ms"], 2),
                          ratio_fix_over_beam=round(med["fix"] / med["beam_1000ms"], 3),
                          failed_checks=failed, reps=args.reps, records_per_run="6 views x 60 grasps")))


if __name__ == "__main__":
    main()
