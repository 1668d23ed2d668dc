"""Supervisor training throughput: samples/s, FLOPs/sample and the fraction of matmul FLOP/s.

    .venv/bin/python benchmarks/train.py [--quick-steps 20] [--paper-steps 5] [--paper-batch 1]

For the ``quick`` preset (global batch 8) and the ``paper`` preset (P = 1000, S = 512, full
width, at ``--paper-batch``: FLOPs/sample do not depend on the batch, and one paper-batch-4 step
is ~1 TFLOP) it times the jitted train step (forward + backward + Adam) on synthetic inputs of
the preset's shapes: compile, one warm-up step, then the timed steps (each run to completion),
each followed by one rep of the dense float32 matmul floor (``_common.interleaved_with_matmul``,
one size for the run, ``_common.matmul_size``). FLOPs per step come from XLA's cost analysis of
the compiled step (``jax.jit(step).lower(...).compile().cost_analysis()``). Figures are medians
over the timed steps; the ratio is the median over steps of achieved FLOP/s / the matmul FLOP/s
measured beside that step. If ``--paper-steps`` is below 5 (a paper step on 2 CPU cores takes
tens of seconds), the JSON line says so (``paper.steps_timed``). Prints one JSON line (last line).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _common  # noqa: E402


def measure(preset: str, batch_size: int | None, steps: int) -> dict:
    from gsj.models import supervisor as sup

    cfg, _, par, step, state, batch = _common.supervisor_step("kinect" if preset == "paper" else preset, batch_size)
    B, P, S = int(batch_size or cfg.batch_size), cfg.data.num_points, cfg.data.crop_size
    t = _common.time_train_step(par, step, state, batch, steps)
    sec_step, flops_step = t["s_per_call"], t["flops_step"]
    return {"batch_size": B, "num_points": P, "crop_size": S, "width": float(cfg.model.width),
            "parameters": sup.parameter_count(t["state"]["params"]), "steps_timed": steps, "warmup_steps": 1,
            "compile_s": t["compile_s"], "s_per_step": sec_step, "samples_per_s": B / sec_step,
            "flops_per_sample": flops_step / B, "achieved_flops_per_s": flops_step / sec_step,
            "matmul_flops_per_s": t["matmul_flops_per_s"], "fraction_of_matmul": t["fraction_of_matmul"],
            "matmul_n": t["matmul_n"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick-steps", type=int, default=20)
    ap.add_argument("--paper-steps", type=int, default=_common.REPS,
                    help="timed paper steps after the warm-up step (each is tens of seconds on 2 CPU cores)")
    ap.add_argument("--paper-batch", type=int, default=1,
                    help="batch for the paper preset (the preset trains with 4; FLOPs/sample do not depend on it)")
    ap.add_argument("--skip-paper", action="store_true")
    args = ap.parse_args(argv)
    figures = {"quick": measure("quick", None, args.quick_steps)}
    if not args.skip_paper:
        figures["paper"] = measure("paper", args.paper_batch, args.paper_steps)
        if args.paper_steps < _common.REPS:
            figures["paper"]["note"] = (f"{args.paper_steps} timed steps (fewer than {_common.REPS}: "
                                        "one paper step takes tens of seconds on this CPU)")
    _common.emit_matmul_fractions("train", figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
