"""``make bench``: run every benchmarks/*.py once, collect their JSON lines, print one table.

    .venv/bin/python benchmarks/run_all.py [--write-docs] [--quick] [--timeout S] [NAME ...]

1. Picks the matmul floor's size once (``_common.best_matmul_size``: the best median FLOP/s of
   ``_common.MATMUL_SIZES``) and hands it to every benchmark (``GSJ_BENCH_MATMUL_N``), so the
   fractions of matmul FLOP/s of train and detector are against one floor.
2. Runs each benchmark with the arguments in ``ARGS`` (the sizes of a ``make bench`` run on 2
   shared CPU cores, chosen to finish in about 30 minutes under load; ``QUICK_ARGS`` with --quick: each
   benchmark in a small mode, to check it runs), each under --timeout seconds.
3. Writes benchmarks/results.json: ``{"run": {...}, "benchmarks": [...]}`` with every
   benchmark, a failed or timed-out one included (its exit status and stderr tail), and
   prints the table. With --write-docs (``make bench``) and no NAME, it rewrites the table
   block of benchmarks/RESULTS.md from that file (``readme_table.write_docs``; the README links there).
Exit status 1 if any benchmark failed.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import best_matmul_size, machine_info  # noqa: E402
import readme_table  # noqa: E402

# The tools of the benchmark machinery, not benchmarks: run_all.py (this), readme_table.py (the
# tables it writes) and gpu_bench.py (the accelerator benchmark, run by benchmarks/gpu.sh). One-off
# investigations (training seeds, the graspnetAPI agreement, the full-size cost, the CGN recipe
# studies) live in experiments/<topic>/, each with a README.md.
NOT_BENCHMARKS = ("run_all.py", "gpu_bench.py", "readme_table.py")

# make bench sizes (each benchmark's defaults otherwise), chosen so one run of everything fits in
# ~30 minutes on 2 CPU cores shared with other jobs (load average 15-25): train's paper preset
# times 1 step after its warm-up step (one paper-size step is 30-200 s here; its JSON line says
# so); records preps 2 views x 20 grasps (one warm-up + 5 timed preps per size, each a whole Beam
# pipeline); detector times batches 1 and 4; labels' old loop runs on 30 grasps; render 5 rounds.
ARGS = {
    "train": ["--paper-steps", "1"],
    "records": ["--views", "2", "--grasps", "20"],
    "detector": ["--batches", "1,4"],
    "labels": ["--old-loop", "30"],
    "render": ["--rounds", "5"],
    "ap_speed": ["--views", "4"],
}
QUICK_ARGS = {
    "sweep": ["--n", "100000", "--loop-points", "5"],
    "labels": ["--grasps", "500", "--loop-grasps", "50", "--old-loop", "10"],
    "train": ["--quick-steps", "5", "--skip-paper"],
    "records": ["--views", "2", "--grasps", "8"],
    "detector": ["--batches", "1"],
    "render": ["--rounds", "5"],
    "estimate": ["--views", "3"],
    "ap_speed": ["--views", "2"],
    "filter": ["--skip-paper"],
    "world_labels": ["--spacing", "0.05", "--sample", "600"],
    "world_sdf": ["--models", "2", "--baseline-points", "200"],
}


def _scripts(names: list[str]) -> list[Path]:
    scripts = sorted(p for p in HERE.glob("*.py") if not p.name.startswith("_") and p.name not in NOT_BENCHMARKS)
    if names:
        scripts = [p for p in scripts if p.stem in names]
    return scripts


def run_one(script: Path, args: list[str], timeout: float, env: dict) -> dict:
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, str(script)] + args, capture_output=True, text=True,
                              timeout=timeout, env=env)
    except subprocess.TimeoutExpired as e:
        err = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
        return {"benchmark": script.stem, "failed": f"timed out after {timeout:.0f} s", "args": args,
                "wall_s": round(time.perf_counter() - t0, 1), "stderr_tail": err[-2000:]}
    wall = round(time.perf_counter() - t0, 1)
    lines = [l for l in proc.stdout.splitlines() if l.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"benchmark": script.stem, "failed": f"exit {proc.returncode}", "args": args, "wall_s": wall,
                "stderr_tail": proc.stderr[-2000:]}
    record = json.loads(lines[-1])
    record["wall_s"], record["args"] = wall, args
    return record


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    ap.add_argument("--write-docs", action="store_true", help="rewrite the benchmarks/RESULTS.md block")
    ap.add_argument("--quick", action="store_true", help="small sizes (QUICK_ARGS), to check each benchmark")
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per benchmark")
    opts = ap.parse_args(argv)
    names, timeout = opts.names, opts.timeout
    unknown = sorted(set(names) - {p.stem for p in _scripts([])})
    if unknown:
        print(f"run_all: no benchmark named {', '.join(unknown)} in benchmarks/", file=sys.stderr)
        return 2
    table_args = QUICK_ARGS if opts.quick else ARGS
    start = datetime.datetime.now(datetime.timezone.utc)
    t_start = time.perf_counter()
    load_start = os.getloadavg()[0]
    mm = best_matmul_size()
    env = dict(os.environ, GSJ_BENCH_MATMUL_N=str(mm["best_n"]))
    print(f"matmul floor size: {mm['best_n']} "
          f"({', '.join(f'{n}: {r / 1e9:.1f}' for n, r in mm['flops_per_s'].items())} GFLOP/s)", flush=True)
    results = []
    for script in _scripts(names):
        args = table_args.get(script.stem, [])
        print(f"== {script.name} {' '.join(args)}", flush=True)
        record = run_one(script, args, timeout, env)
        if "failed" in record:
            print(f"   FAILED ({record['failed']}):\n{record['stderr_tail']}", flush=True)
        else:
            print(f"   {record['wall_s']} s", flush=True)
        results.append(record)
    run = {"start_utc": start.strftime("%Y-%m-%d %H:%M UTC"), "wall_s": round(time.perf_counter() - t_start, 1),
           "machine": machine_info(), "matmul": mm, "load_average_start": round(load_start, 2),
           "load_average_end": round(os.getloadavg()[0], 2), "mode": "quick" if opts.quick else "make bench",
           "command": " ".join(["benchmarks/run_all.py"] + argv)}
    out = {"run": run, "benchmarks": results}
    path = HERE / "results.json"
    tmp = path.with_name("results.json.tmp")
    tmp.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    print()
    print(readme_table.summary_block(out), end="")
    print(f"\nwrote {path.relative_to(HERE.parent)}")
    if opts.write_docs:
        if names or opts.quick:
            print("--write-docs: not with a subset or --quick (the tables come from one full run)", file=sys.stderr)
        else:
            readme_table.write_docs(out, HERE.parent)
            print("rewrote the benchmark block of benchmarks/RESULTS.md")
    failed = [r["benchmark"] for r in results if "failed" in r]
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
