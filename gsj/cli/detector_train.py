"""``gsj detector-train``: train the ZF rectangle detector on rect records."""

from __future__ import annotations

from gsj.cli.common import add_config_argument, config_from_args


def add_arguments(parser):
    add_config_argument(parser, "configs/detector.py:1s3r")
    parser.add_argument("--workdir", required=True, help="run directory (config.json, checkpoints/, metrics.jsonl, tb/)")


def run(args) -> int:
    from gsj.train.detector import train_detector
    from gsj.errors import memory_advice
    from gsj.train.budget import DETECTOR_KNOBS
    with memory_advice(DETECTOR_KNOBS):  # out of memory anyway: this command's own sizes
        s = train_detector(config_from_args(args), args.workdir)
    fmt = lambda v: "n/a" if v is None else f"{v:.4f}"
    line = (f"detector-train: step {s['step']} loss {fmt(s['loss'])} (cls {fmt(s['cls_loss'])}, box {fmt(s['box_loss'])})"
            f" in {s['seconds']:.0f} s")
    if "test_top1" in s:
        line += f" | test top-1 {s['test_top1']:.3f} top-3 {s['test_top3']:.3f} (IoU > 0.25)"
    print(line + f" -> {args.workdir}")
    return 0
