"""Shared pieces of the trained-Contact-GraspNet diagnostics (cgn_batchnorm, cgn_grasp_parts,
cgn_pred_errors): the checkpoint's estimator, and the network on the estimator's own cloud."""

from __future__ import annotations

import sys

import numpy as np


def view_arguments(ap, seeds=(0, 1)) -> None:
    """The arguments of the one-view diagnostics (one_view_nms, one_view_targets): the world, the
    cgn-train workdir, the view, its depth and the estimator seeds."""
    from gsj import graspnet

    ap.add_argument("--data-root", required=True)
    ap.add_argument("--checkpoint", required=True, help="a gsj cgn-train workdir")
    ap.add_argument("--scene", type=int, default=0)
    ap.add_argument("--camera", default="kinect", choices=graspnet.CAMERAS)
    ap.add_argument("--view", type=int, default=0)
    ap.add_argument("--depth", default="clean", choices=("noisy", "clean"))
    ap.add_argument("--seeds", type=int, nargs="+", default=list(seeds))


def trained_estimator(checkpoint: str, prog: str, batch_norm: str | None = None):
    """The estimator of a ``gsj cgn-train`` workdir (its cgn.json settings: frame, size, crop,
    BatchNorm, placement), ``batch_norm`` overriding the checkpoint's; None after one line on
    stderr when it does not load."""
    from gsj.errors import GsjError
    from gsj.estimators.contact_graspnet.estimator import ContactGraspNetEstimator, default_settings

    s = default_settings()
    s.checkpoint = checkpoint
    try:
        est = ContactGraspNetEstimator(s)
    except GsjError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return None
    if batch_norm is not None:
        est.s.batch_norm = batch_norm
    return est


def with_depth(view, depth: str):
    """The view as is ('noisy': the sensor's depth) or with its noise-free depth ('clean');
    GsjError when it has none (real GraspNet-1Billion data)."""
    import dataclasses

    from gsj.errors import GsjError
    from gsj import graspnet

    if depth == "noisy":
        return view
    if view.depth_clean_m is None:
        raise GsjError(f"{graspnet.camera_dir(view.root, view.scene, view.camera)}: view {view.view} has no "
                       "depth_clean/ image (a generated world has it); measure the noisy depth only")
    return dataclasses.replace(view, depth_m=view.depth_clean_m)


def centres(est, view, seed: int, gt: dict | None = None) -> dict:
    """The network on the estimator's own cloud of ``view`` (``ContactGraspNetEstimator.cloud``,
    drawn with ``seed``; a camera-frame checkpoint): points (n, 3) float64 camera frame, centre
    (3,) their mean, out (the network's outputs), on_obj (M,) bool centres on an object, and with
    ``gt`` (``targets.view_gt_grasps``) labels: ``targets.point_targets`` at the FPS centres."""
    from gsj.estimators.contact_graspnet import targets
    from gsj import graspnet

    pts_cam, ids = graspnet.observed_points(view, per_object=True)
    p, p_ids, _ = est.cloud(view, pts_cam, ids, np.random.default_rng(seed))
    centre = p.mean(axis=0)
    out = est.predict((p - centre).astype(np.float32))
    res = dict(points=p, centre=centre, out=out, on_obj=p_ids[out["fps_index"]] >= 0)
    if gt is not None:
        res["labels"] = targets.point_targets(p[out["fps_index"]], gt, targets.LABEL_RADIUS)
    return res
