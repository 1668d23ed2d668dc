"""``gsj cgn-train``: train or fine-tune Contact-GraspNet on GraspNet-format labels (resumes in a workdir).

    gsj cgn-train --config configs/cgn_train.py:quick --workdir DIR --config.data.data_root=WORLD [--config.key=value ...]
"""

from __future__ import annotations

import argparse

from gsj.cli.common import add_config_argument, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser, "configs/cgn_train.py:quick")
    parser.add_argument("--workdir", required=True,
                        help="run directory: config.json, metrics.jsonl, tb/, checkpoints/, weights/ + cgn.json "
                             "(the estimator's checkpoint); resumes if present")


def run(args) -> int:
    from gsj.train.cgn import train
    from gsj.errors import memory_advice
    from gsj.train.budget import CGN_KNOBS
    with memory_advice(CGN_KNOBS):  # out of memory anyway: this command's own sizes
        s = train(config_from_args(args), args.workdir, log=lambda line: print(line, flush=True))
    loss = s.get("loss")
    shown = "n/a" if loss is None else f"{loss:.4f}"
    print(f"cgn-train: step {s['step']} loss {shown} in {s['seconds']:.0f} s -> {args.workdir}")
    return 0
