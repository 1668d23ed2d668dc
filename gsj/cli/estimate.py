"""``gsj estimate``: one grasp estimator on one view of a GraspNet-1Billion root.

    gsj estimate --data-root runs/world_quick --camera kinect --scene 0 --view 0 \\
        --out /tmp/g.npy --plot /tmp/g.png [--config configs/estimator.py:antipodal]

Writes the (N, 17) graspnetAPI grasp array (camera frame) and, with --plot, a PNG of the
grasps over the depth image; prints one summary line.
"""

from __future__ import annotations

import argparse

from gsj.cli.common import add_config_argument, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", required=True, help="GraspNet-1Billion root (real or `gsj world` output)")
    parser.add_argument("--camera", required=True, choices=("kinect", "realsense"))
    parser.add_argument("--scene", required=True, type=int, help="scene number (scene_%%04d)")
    parser.add_argument("--view", required=True, type=int, help="view number (0..255)")
    parser.add_argument("--out", required=True, help="output .npy grasp array (N, 17)")
    parser.add_argument("--plot", help="also write a PNG of the grasps over the depth image")
    parser.add_argument("--seed", type=int, help="rng seed (default: the config's seed)")
    add_config_argument(parser, default="configs/estimator.py:antipodal")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import numpy as np

    from gsj.errors import GsjError
    from gsj.estimators import make_estimator
    from gsj.grasps.array import grasp_object_ids, save_grasps
    from gsj.graspnet import load_view

    if not str(args.out).endswith(".npy"):
        raise GsjError(f"--out {args.out}: the grasp array is written as .npy; give a path ending in .npy")
    for flag, path in (("--out", args.out), ("--plot", args.plot)):
        if path and Path(path).is_dir():
            raise GsjError(f"{flag} {path} is an existing directory; give a file path")
    if args.plot and not str(args.plot).endswith(".png"):
        raise GsjError(f"--plot {args.plot}: the plot is a PNG; give a path ending in .png")
    cfg = config_from_args(args)
    from gsj.estimators.base import check_estimator_config, estimator_config

    ecfg = estimator_config(cfg)  # an estimator's config (not another command's), before reading the view
    check_estimator_config(ecfg, ecfg.get("name", "antipodal"), source=f"--config {args.config}")
    est = make_estimator(None, cfg)
    view = load_view(args.data_root, args.scene, args.camera, args.view)
    seed = int(cfg.get("seed", 0)) if args.seed is None else args.seed
    t0 = time.perf_counter()
    g = est(view, np.random.default_rng(seed))
    dt = time.perf_counter() - t0
    save_grasps(args.out, g)
    if args.plot:
        from gsj.estimators.plot import plot_grasps_on_depth
        from gsj.grasps.gripper import gripper_from_config
        plot_grasps_on_depth(args.plot, view.depth_m, view.K, g, gripper=gripper_from_config(cfg.gripper),
                             title=f"scene {args.scene} {args.camera} view {args.view}: {len(g)} grasps "
                                   f"({cfg.name})")
    n_obj = len(set(grasp_object_ids(g).tolist()) - {-1})
    print(f"scene {args.scene} camera {args.camera} view {args.view}: {len(g)} grasps on {n_obj} objects "
          f"(est score > 0.4: {int((g[:, 0] > 0.4).sum())}) in {dt:.2f} s -> {args.out}"
          + (f", {args.plot}" if args.plot else "")
          + (f"; {est.last_skipped} objects skipped (too few points)" if getattr(est, "last_skipped", 0) else ""))
    return 0
