"""``gsj world-labels --root ROOT --config configs/world_labels.py:quick [--resume]``: dense grasp
labels (grasp_label/), scene collision labels (collision_label/) and per-view planar rectangle
labels (scenes/.../<camera>/rect/) of a generated world."""

from __future__ import annotations

import argparse

from gsj.cli.common import add_config_argument, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", required=True, help="a world written by 'gsj world' (GraspNet-1Billion layout)")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted run: finished objects and scenes are kept")
    parser.add_argument("--beam-option", action="append", default=[], metavar="OPT",
                        help="a Beam pipeline option, e.g. --beam-option=--direct_num_workers=2 (repeatable)")
    parser.add_argument("--only-scene-models", action="store_true",
                        help="grasp labels only for the models some scene uses (default: every model under "
                             "models/, as graspnet-baseline's loader opens them all)")
    add_config_argument(parser, default="configs/world_labels.py:quick")


def run(args: argparse.Namespace) -> int:
    from gsj.labelling.world_labels import label_world

    s = label_world(args.root, config_from_args(args), resume=args.resume, beam_options=args.beam_option,
                    source=f"--config {args.config}", only_scene_models=args.only_scene_models)
    rate = s["grasps"] / s["object_seconds"] if s["object_seconds"] > 0 else float("nan")
    crate = s["collision_grasps"] / s["scene_seconds"] if s["scene_seconds"] > 0 else float("nan")
    print(f"world labels: {s['objects']} objects ({s['points']:,} grasp points, {s['grasps'] / 1e6:.1f} M grasps, "
          f"{rate:,.0f} grasps/s), {s['scenes']} scenes (collision {crate:,.0f} grasps/s) -> {s['root']} "
          f"({s['labelled_objects']} objects and {s['labelled_scenes']} scenes labelled now, {s['seconds']:.1f} s); "
          f"rect labels: {s['rects']:,} rectangles in {s['rect_views']} views ({s['rect_scenes']} scenes now)")
    return 0
