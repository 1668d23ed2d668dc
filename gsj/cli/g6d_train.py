"""``gsj g6d-train``: train 6-DOF GraspNet's VAE sampler or its grasp evaluator (one resumable run per network).

    gsj g6d-train --config configs/graspnet6dof_train.py:quick --workdir DIR --config.network=vae|evaluator \
        --config.data.data_root=WORLD [--config.key=value ...]
"""

from __future__ import annotations

import argparse

from gsj.cli.common import add_config_argument, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser, "configs/graspnet6dof_train.py:quick")
    parser.add_argument("--workdir", required=True,
                        help="run directory of ONE network: config.json, metrics.jsonl, tb/, checkpoints/, "
                             "g6d.json + weights.npz (the estimator's input); resumes if present")


def run(args) -> int:
    from gsj.train.graspnet6dof import train

    s = train(config_from_args(args), args.workdir, log=lambda line: print(line, flush=True))
    loss = s.get("loss")
    shown = "n/a" if loss is None else f"{loss:.4f}"
    print(f"g6d-train: {s['network']} step {s['step']} loss {shown} in {s['seconds']:.0f} s -> {args.workdir}")
    return 0
