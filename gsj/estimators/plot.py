"""Grasps drawn over a depth image: each gripper projected as a U of lines, coloured by score."""

from __future__ import annotations

import numpy as np

from gsj import atomic, geometry
from gsj.grasps.array import DEPTH, SCORE, WIDTH, grasp_rotations, grasp_translations
from gsj.grasps.gripper import GripperModel


def gripper_segments(grasps: np.ndarray, gripper: GripperModel | None = None) -> np.ndarray:
    """Line segments (N, 4, 2, 3) camera frame of each gripper's outline at z = 0.

    Segments (grasp frame x approach, y closing): the two fingers (-depth_base .. depth at
    y = -+w/2), the palm (y from -w/2 to w/2 at x = -depth_base) and the approach stem (a
    2 cm line behind the palm).
    """
    gripper = gripper or GripperModel()
    g = np.asarray(grasps)
    w = g[:, WIDTH].astype(np.float64)
    d = g[:, DEPTH].astype(np.float64)
    db = gripper.depth_base
    zero = np.zeros_like(w)
    # (N, 4, 2, 3) grasp-frame end points
    local = np.stack([
        np.stack([np.stack([-db + zero, -w / 2, zero], -1), np.stack([d, -w / 2, zero], -1)], 1),
        np.stack([np.stack([-db + zero, w / 2, zero], -1), np.stack([d, w / 2, zero], -1)], 1),
        np.stack([np.stack([-db + zero, -w / 2, zero], -1), np.stack([-db + zero, w / 2, zero], -1)], 1),
        np.stack([np.stack([-db + zero, zero, zero], -1), np.stack([-db - 0.02 + zero, zero, zero], -1)], 1),
    ], 1)
    R = grasp_rotations(g)
    t = grasp_translations(g)
    return np.einsum("nij,nsej->nsei", R, local) + t[:, None, None, :]


def plot_grasps_on_depth(path, depth_m: np.ndarray, K: np.ndarray, grasps: np.ndarray, *,
                         title: str = "", gripper: GripperModel | None = None,
                         max_grasps: int | None = None, values: np.ndarray | None = None,
                         values_label: str = "", values_centre: float | None = None) -> None:
    """Writes a PNG (atomic) of the depth image with the grasps drawn on it, best on top.

    depth_m (H, W) metres (0 = no reading, drawn black); K (3, 3); grasps (N, 17) camera frame.
    values (N,) in [0, 1], optional: colour by these instead of the score, green at or
    below ``values_centre`` and red above it (NaN grey), the colour bar labelled ``values_label``;
    the lowest values are drawn on top.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    g = np.asarray(grasps)
    order = np.argsort(g[:, SCORE].astype(np.float64), kind="stable")  # ascending: best drawn last
    if values is not None:  # by value, descending (NaN first): the lowest values drawn last, on top
        order = np.argsort(-np.nan_to_num(np.asarray(values, np.float64), nan=np.inf), kind="stable")
    if max_grasps is not None:
        order = order[-max_grasps:]
    g = g[order]
    colour = g[:, SCORE].astype(np.float64) if values is None else np.asarray(values, np.float64)[order]
    H, W = depth_m.shape
    # Zoom on the grasps (with a margin) and stretch the grey levels over the depths seen there.
    u0, u1, v0, v1 = 0, W - 1, 0, H - 1
    if len(g):
        seg = gripper_segments(g, gripper)                   # (N, 4, 2, 3)
        uv, z = geometry.project(seg.reshape(-1, 3), K)
        uv = uv.reshape(len(g) * 4, 2, 2)
        keep = np.all(z.reshape(len(g) * 4, 2) > 0, axis=1)
        if keep.any():
            lo, hi = uv[keep].reshape(-1, 2).min(0), uv[keep].reshape(-1, 2).max(0)
            margin = 0.15 * max(hi[0] - lo[0], hi[1] - lo[1]) + 10
            u0, v0 = np.maximum(np.floor(lo - margin), 0).astype(int)
            u1 = int(min(np.ceil(hi[0] + margin), W - 1))
            v1 = int(min(np.ceil(hi[1] + margin), H - 1))
    window = depth_m[v0:v1 + 1, u0:u1 + 1]
    seen = window[window > 0]
    vmin, vmax = (np.percentile(seen, [1, 99]) if seen.size else (None, None))
    w_in, h_in = max(u1 - u0, 1), max(v1 - v0, 1)
    fig, ax = plt.subplots(figsize=(10, float(np.clip(10 * h_in / w_in, 3, 14)) + 0.6), dpi=100)
    shown = np.where(depth_m > 0, depth_m, np.nan)
    cmap = matplotlib.colormaps["gray"].with_extremes(bad="black")
    ax.imshow(shown, cmap=cmap, vmin=vmin, vmax=vmax)
    if len(g):
        score = np.repeat(colour, 4)
        if values is None:
            lc = LineCollection(uv[keep], cmap="viridis", linewidths=1.5)
            lc.set_clim(0.0, 1.0)
        else:
            from matplotlib.colors import BoundaryNorm, ListedColormap
            centre = float(np.clip(0.5 if values_centre is None else values_centre, 1e-6, 1 - 1e-6))
            # Two colours split just above the centre (v <= centre green, v > centre red), NaN grey.
            edge = float(np.nextafter(np.float32(centre), np.float32(2.0)))
            lc = LineCollection(uv[keep], cmap=ListedColormap(["tab:green", "tab:red"]).with_extremes(bad="0.6"),
                                norm=BoundaryNorm([0.0, edge, 1.0], 2), linewidths=1.5)
        lc.set_array(np.ma.masked_invalid(score[keep]))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, fraction=0.03, pad=0.01, label=values_label or "estimated score")
    ax.set_xlim(u0 - 0.5, u1 + 0.5)
    ax.set_ylim(v1 + 0.5, v0 - 0.5)
    ax.set_axis_off()
    ax.set_title(title or f"{len(g)} grasps")
    fig.tight_layout()
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
