"""graspnetAPI's collision boxes transcribed as one dense NumPy test, independent of
gsj.labels.collision: the oracle of the estimators' observed-cloud collision checks."""

from __future__ import annotations

import numpy as np

from gsj.grasps.array import DEPTH, ROTATION, TRANSLATION, WIDTH


def observed_cloud_hits(g: np.ndarray, view, voxel_m: float = 0.004) -> np.ndarray:
    """(N,) bool: grasp k's fingers (height 0.02, thickness 0.01, from 0.02 behind the grasp point
    to its depth) or palm (0.01 deep behind them) hold a point of the view's observed cloud
    (valid pixels, voxel-averaged as antipodal's observed_scene_points)."""
    from gsj.estimators.antipodal import observed_scene_points

    depth = np.asarray(view.depth_m, np.float64)
    scene = observed_scene_points(np.where(np.isfinite(depth), depth, 0.0), np.asarray(view.K, np.float64), voxel_m)
    R = g[:, ROTATION].reshape(-1, 3, 3).astype(np.float64)
    local = np.einsum("kji,mj->kmi", R, scene) - np.einsum("kji,kj->ki", R, g[:, TRANSLATION].astype(np.float64))[:, None]
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    half, d = g[:, WIDTH, None].astype(np.float64) / 2, g[:, DEPTH, None].astype(np.float64)
    slab = np.abs(z) < 0.01                                       # height 0.02
    finger = slab & (x > -0.02) & (x < d) & (np.abs(y) > half) & (np.abs(y) < half + 0.01)
    palm = slab & (x > -0.03) & (x < -0.02) & (np.abs(y) < half + 0.01)
    return (finger | palm).any(axis=1)
