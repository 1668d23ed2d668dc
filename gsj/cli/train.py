"""``gsj train``: train (or resume) the overconfidence supervisor in a workdir."""

from __future__ import annotations

import argparse

from gsj.cli.common import add_config_argument, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser, "configs/supervisor.py:kinect")
    parser.add_argument("--workdir", required=True,
                        help="run directory: config.json, metrics.jsonl, tb/, checkpoints/ (resumes if present)")


def run(args) -> int:
    cfg = config_from_args(args)
    from gsj.train.loop import train_and_evaluate
    from gsj.errors import memory_advice
    from gsj.train.budget import SUPERVISOR_KNOBS
    with memory_advice(SUPERVISOR_KNOBS):  # out of memory anyway: this command's own sizes
        train_and_evaluate(cfg, args.workdir, log=lambda s: print(s, flush=True))
    return 0
