"""``gsj world --config configs/world.py:quick --out DIR [--resume]``: a synthetic GraspNet-1Billion world.

``gsj world --check ROOT`` reads every view and model of a GraspNet-1Billion root (real or
generated) and reports the first bad file.
"""

from __future__ import annotations

import argparse

from gsj.cli.common import add_config_argument, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--out", help="output directory (the dataset root; must be new or empty unless --resume)")
    what.add_argument("--check", metavar="ROOT", help="read every view and model under ROOT and report")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted run in --out: finished views are kept, the rest written")
    parser.add_argument("--camera", choices=("kinect", "realsense"), action="append",
                        help="with --check: only this camera (repeatable; default both)")
    parser.add_argument("--for", dest="consumer", choices=("graspnetapi", "baseline", "gsj"), action="append",
                        help="with --check: list what this consumer reads that ROOT lacks (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--workers", type=int, default=1, metavar="N",
                        help="write the scenes in N processes (the same files as one; default 1)")
    add_config_argument(parser, default="configs/world.py:quick")


def run(args: argparse.Namespace) -> int:
    if args.check and args.consumer:
        import sys

        from gsj.world.consumers import check_consumer, format_report
        from gsj.graspnet import CAMERAS

        lacking = False
        for consumer in args.consumer:
            report = check_consumer(args.check, consumer, tuple(args.camera or CAMERAS))
            bad = bool(report["missing"] or report["problems"])
            lacking |= bad
            for line in format_report(report):
                print(line, file=sys.stderr if bad else sys.stdout)
        return 2 if lacking else 0
    if args.check:
        from gsj.graspnet import CAMERAS, check_root

        s = check_root(args.check, tuple(args.camera or CAMERAS), progress=not args.no_progress)
        views = ", ".join(f"{n} {c} views" for c, n in s["views"].items())
        print(f"world ok: {s['root']}: {s['scenes']} scenes, {views}, {s['models']} models")
        return 0
    from gsj.world.generate import generate_world, validate_config

    from gsj.errors import require

    require(1 <= args.workers <= 64, f"--workers {args.workers}: give 1..64 processes")
    cfg = config_from_args(args)
    validate_config(cfg, source=f"--config {args.config}")  # names the file given
    s = generate_world(cfg, args.out, resume=args.resume, progress=not args.no_progress, workers=args.workers)
    print(f"world: {s['scenes']} scenes x {s['views']} views x {len(s['cameras'])} cameras "
          f"({s['width']}x{s['height']}), {s['models']} models -> {s['root']} "
          f"({s['rendered']} views rendered, {s['skipped']} kept, {s['seconds']:.1f} s)")
    fractions = [f"{c} {100 * f:.1f} %" for c, f in s["hole_fraction"].items() if f is not None]
    if fractions:
        print(f"depth holes (of the surface the noise-free depth sees, views rendered now): {', '.join(fractions)}")
    return 0
