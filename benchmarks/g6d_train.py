"""6-DOF GraspNet training throughput: clouds/s and grasps/s, FLOPs/cloud, fraction of matmul FLOP/s.

    .venv/bin/python benchmarks/g6d_train.py [--steps 5] [--presets tiny,quick] [--paper] [--networks vae,evaluator]

For each network (the VAE sampler, the evaluator) and preset of configs/graspnet6dof_train.py
(``paper`` with ``--paper``: 1024 points, model_scale 1, 1 cloud x 64 grasps a step, an
accelerator workload) it times the jitted train step of ``gsj.train.graspnet6dof`` (per cloud
and grasp: PointNet++ over the object points with the grasp's control points, the VAE's encoder,
reparameterised latent and decoder or the evaluator's logit, the loss, backward, Adam) on one
device, on a seeded synthetic batch of the preset's size (``batch_size`` clouds of
``model.num_points`` points in a 20 cm cube, each with ``data.grasps_per_object`` grasps of
random pose, labels half 1: the step's work does not depend on the values): compile, one
warm-up step, then the timed steps, each followed by one rep of the dense float32 matmul floor
(``_common.interleaved_with_matmul``). A sample is one object cloud with its G grasps (what one
row of a g6d-train batch is): clouds/s = batch_size / s per step, grasps/s = clouds/s x G (the
network runs once per grasp). FLOPs per cloud from XLA's cost analysis of the compiled step
(``jax.jit(step).lower(...).compile().cost_analysis()``; the ball query's comparisons count
little there). Prints one JSON line (last line): figures[f"{network}_{preset}"].
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _common  # noqa: E402

NETWORKS = ("vae", "evaluator")


def synthetic_batch(cfg, cp, seed: int = 0) -> dict:
    """A g6d-train host batch of cfg's sizes: points (B, N, 3), cp (B, G, 6, 3), label (B, G) float32."""
    import numpy as np

    from gsj.train import graspnet6dof as g6t

    rng = np.random.default_rng(seed)
    B, N, G = int(cfg.batch_size), int(cfg.model.num_points), int(cfg.data.grasps_per_object)
    R = g6t.random_rotations(rng, B * G, 180.0)
    t = rng.uniform(-0.1, 0.1, (B * G, 3))
    return {"points": rng.uniform(-0.1, 0.1, (B, N, 3)).astype(np.float32),
            "cp": g6t.control_points_np(R, t, cp).reshape(B, G, -1, 3).astype(np.float32),
            "label": (rng.random((B, G)) < 0.5).astype(np.float32)}


def measure(network: str, preset: str, steps: int) -> dict:
    import jax

    from gsj import configlib
    from gsj.train import graspnet6dof as g6t
    from gsj.train import loop

    root = Path(__file__).resolve().parents[1]
    cfg = configlib.load_config(str(root / f"configs/graspnet6dof_train.py:{preset}"))
    cfg = configlib.apply_overrides(cfg, {"network": network})
    B, G = int(cfg.batch_size), int(cfg.data.grasps_per_object)
    mcfg = g6t.model_config(cfg)
    tx, sched = loop.make_optimizer(cfg.optim, 1000)
    state = g6t.init_state(cfg, network, mcfg, tx, sched)
    batch = synthetic_batch(cfg, mcfg.control_points())
    par = loop.Parallel("jit", devices=jax.devices()[:1])
    step = g6t.make_train_step(network, mcfg, tx, g6t.loss_settings(cfg))
    t = _common.time_train_step(par, step, state, batch, steps)
    sec, flops_step = t["s_per_call"], t["flops_step"]
    n_params = sum(int(x.size) for x in jax.tree_util.tree_leaves(t["state"]["params"]))
    return {"network": network, "preset": preset, "batch_size": B, "grasps_per_cloud": G,
            "num_points": int(cfg.model.num_points), "centres": [int(cfg.model.nclusters), int(cfg.model.nclusters2)],
            "parameters": n_params, "steps_timed": steps, "warmup_steps": 1, "compile_s": t["compile_s"],
            "s_per_step": sec, "clouds_per_s": B / sec, "grasps_per_s": B * G / sec,
            "flops_per_cloud": flops_step / B, "flops_per_grasp": flops_step / (B * G),
            "achieved_flops_per_s": flops_step / sec, "matmul_flops_per_s": t["matmul_flops_per_s"],
            "fraction_of_matmul": t["fraction_of_matmul"], "matmul_n": t["matmul_n"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=_common.REPS, help="timed steps per network and preset after one warm-up")
    ap.add_argument("--presets", default="tiny,quick")
    ap.add_argument("--networks", default=",".join(NETWORKS))
    ap.add_argument("--paper", action="store_true", help="also the paper preset (an accelerator workload)")
    args = ap.parse_args(argv)
    presets = [p for p in args.presets.split(",") if p] + (["paper"] if args.paper else [])
    networks = [n for n in args.networks.split(",") if n]
    bad = sorted(set(networks) - set(NETWORKS))
    if bad:
        print(f"g6d_train: --networks {','.join(bad)}: choose from {','.join(NETWORKS)}", file=sys.stderr)
        return 2
    figures = {f"{n}_{p}": measure(n, p, args.steps) for p in presets for n in networks}
    _common.emit_matmul_fractions("g6d_train", figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
