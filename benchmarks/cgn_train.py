"""Contact-GraspNet training throughput: clouds/s, FLOPs/cloud and the fraction of matmul FLOP/s.

    .venv/bin/python benchmarks/cgn_train.py [--steps 5] [--presets tiny,quick] [--paper]

For each preset of configs/cgn_train.py (``cgn_paper`` with ``--paper``: 20,000 points, 2048
centres, an accelerator workload) it times the jitted train step of ``gsj.train.cgn`` (FPS +
ball query, the network in training mode, the losses, backward, Adam) on one device, on a
seeded synthetic cloud of the preset's size (random points in a 30 cm cube, 10% positive
contacts with random unit directions: the step's work does not depend on the values): compile,
one warm-up step, then the timed steps, each followed by one rep of the dense float32 matmul
floor (``_common.interleaved_with_matmul``). FLOPs per step from XLA's cost analysis of the
compiled step (``jax.jit(step).lower(...).compile().cost_analysis()``; FPS's and the ball
query's comparisons count little there: the fraction measures how much of the machine's
matmul rate the step's arithmetic reaches). Prints one JSON line (last line).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _common  # noqa: E402


def synthetic_example(num_points: int, max_grasps: int, seed: int = 0) -> dict:
    import numpy as np
    rng = np.random.default_rng(seed)
    pos = rng.random(num_points) < 0.1

    def unit(n):
        v = rng.normal(size=(n, 3))
        return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
    z = lambda a: np.where(pos.reshape((-1,) + (1,) * (a.ndim - 1)), a, 0).astype(np.float32)  # noqa: E731
    return dict(points=rng.uniform(-0.15, 0.15, (num_points, 3)).astype(np.float32), contact=pos.astype(np.float32),
                baseline=z(unit(num_points)), approach=z(unit(num_points)), width=z(rng.uniform(0, 0.08, num_points)),
                gt_poses=np.tile(np.eye(4, dtype=np.float32), (max_grasps, 1, 1)), gt_valid=np.zeros(max_grasps, bool))


def measure(preset: str, steps: int) -> dict:
    import jax

    from gsj import configlib
    from gsj.train import cgn, loop

    root = Path(__file__).resolve().parents[1]
    cfg = configlib.load_config(str(root / f"configs/cgn_train.py:{preset}"))
    cfg = configlib.apply_overrides(cfg, {"init": "scratch"})   # the same arithmetic as fine-tuning
    B = int(cfg.batch_size)
    model = cgn.make_model(cfg)
    tx, sched = loop.make_optimizer(cfg.optim, 1000)
    state = cgn.init_state(cfg, model, tx, sched, log=lambda s: None)
    src = cgn.ArraySource([synthetic_example(int(cfg.data.num_points), int(cfg.data.max_grasps), s) for s in range(B)])
    batch = cgn.step_batch(src, 0, B, 0)
    par = loop.Parallel("jit", devices=jax.devices()[:1])
    t = _common.time_train_step(par, cgn.make_train_step(model, tx, cgn.loss_settings(cfg)), state, batch, steps)
    sec, flops_step = t["s_per_call"], t["flops_step"]
    n_params = sum(int(x.size) for x in jax.tree_util.tree_leaves(t["state"]["params"]))
    return {"batch_size": B, "num_points": int(cfg.data.num_points), "centers": list(cfg.model.centers),
            "parameters": n_params, "steps_timed": steps, "warmup_steps": 1, "compile_s": t["compile_s"],
            "s_per_step": sec, "samples_per_s": B / sec, "flops_per_sample": flops_step / B,
            "achieved_flops_per_s": flops_step / sec, "matmul_flops_per_s": t["matmul_flops_per_s"],
            "fraction_of_matmul": t["fraction_of_matmul"], "matmul_n": t["matmul_n"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=_common.REPS, help="timed steps per preset after one warm-up")
    ap.add_argument("--presets", default="tiny,quick")
    ap.add_argument("--paper", action="store_true", help="also cgn_paper (20,000 points: an accelerator workload)")
    args = ap.parse_args(argv)
    presets = [p for p in args.presets.split(",") if p] + (["cgn_paper"] if args.paper else [])
    figures = {p: measure(p, args.steps) for p in presets}
    _common.emit_matmul_fractions("cgn_train", figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
