"""The graspnetAPI grasp arrays: 6-DOF (N, 17) and rectangle (N, 7), float32.

6-DOF row: ``[score, width, height, depth, R(9, row-major), t(3), object_id]`` in the camera
frame; R's columns are the approach axis x, the closing axis y and the height axis z; t is the
grasp point (metres). A saved array loads unchanged as ``graspnetAPI.GraspGroup().from_npy``.

Rectangle row: ``[center_x, center_y, open_x, open_y, height, score, object_id]`` in pixels
(graspnetAPI's RectGraspGroup): the rectangle centre, the point where one jaw opens, and the
rectangle's height (jaw size) in pixels.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from gsj import atomic
from gsj.errors import GsjError
from gsj.geometry import is_rotation, make_transform, project
from gsj.graspnet import MAX_OBJECT_ID

GRASP_ARRAY_LEN = 17
SCORE, WIDTH, HEIGHT, DEPTH = 0, 1, 2, 3
ROTATION = slice(4, 13)
TRANSLATION = slice(13, 16)
OBJECT_ID = 16

RECT_GRASP_ARRAY_LEN = 7
RECT_CENTER = slice(0, 2)
RECT_OPEN = slice(2, 4)
RECT_HEIGHT, RECT_SCORE, RECT_OBJECT_ID = 4, 5, 6


def make_grasps(rotations, translations, widths, *, scores=1.0, heights=0.02, depths=0.02,
                object_ids=-1) -> np.ndarray:
    """Builds an (N, 17) float32 grasp array; scalars broadcast over N.

    rotations (N, 3, 3) (columns approach, closing axis, height), translations (N, 3) metres,
    widths/depths/heights metres, scores in [0, 1], object_ids int (-1 = unknown).
    """
    R = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    n = R.shape[0]
    if t.shape[0] != n:
        raise GsjError(f"make_grasps: {n} rotations but {t.shape[0]} translations")
    g = np.zeros((n, GRASP_ARRAY_LEN), dtype=np.float32)
    g[:, SCORE] = np.broadcast_to(scores, (n,))
    g[:, WIDTH] = np.broadcast_to(widths, (n,))
    g[:, HEIGHT] = np.broadcast_to(heights, (n,))
    g[:, DEPTH] = np.broadcast_to(depths, (n,))
    g[:, ROTATION] = R.reshape(n, 9)
    g[:, TRANSLATION] = t
    g[:, OBJECT_ID] = np.broadcast_to(object_ids, (n,))
    return g


def grasps_from_poses(T_cam_grasp, widths, **kwargs) -> np.ndarray:
    """(N, 4, 4) grasp poses (grasp frame -> camera) -> (N, 17); kwargs as make_grasps."""
    T = np.asarray(T_cam_grasp, dtype=np.float64).reshape(-1, 4, 4)
    return make_grasps(T[:, :3, :3], T[:, :3, 3], widths, **kwargs)


def grasp_rotations(g: np.ndarray) -> np.ndarray:
    """(N, 17) -> (N, 3, 3) float64 rotations (columns approach, closing axis, height)."""
    return np.asarray(g)[:, ROTATION].astype(np.float64).reshape(-1, 3, 3)


def grasp_translations(g: np.ndarray) -> np.ndarray:
    """(N, 17) -> (N, 3) float64 grasp points, metres, camera frame."""
    return np.asarray(g)[:, TRANSLATION].astype(np.float64)


def grasp_poses(g: np.ndarray) -> np.ndarray:
    """(N, 17) -> (N, 4, 4) float64 T_cam_grasp."""
    return make_transform(grasp_rotations(g), grasp_translations(g))


def grasp_scores(g):
    """(N, 17) -> (N,) float32 scores."""
    return np.asarray(g)[:, SCORE]


def grasp_widths(g):
    """(N, 17) -> (N,) float32 widths, metres."""
    return np.asarray(g)[:, WIDTH]


def grasp_heights(g):
    """(N, 17) -> (N,) float32 heights, metres."""
    return np.asarray(g)[:, HEIGHT]


def grasp_depths(g):
    """(N, 17) -> (N,) float32 depths, metres."""
    return np.asarray(g)[:, DEPTH]


def grasp_object_ids(g):
    """(N, 17) -> (N,) int32 object ids (-1 = unknown)."""
    return np.rint(np.asarray(g)[:, OBJECT_ID]).astype(np.int32)


def validate_grasps(g, source: str = "grasps", *, max_width: float | None = 0.1,
                    allow_empty: bool = True, atol: float = 1e-3) -> np.ndarray:
    """Checks a grasp array and returns it as (N, 17) float32; GsjError names ``source``.

    Refused: wrong rank/width, non-numeric dtype, NaN/inf anywhere, rotations that are not
    orthonormal with det +1 (within atol), widths < 0 or > max_width (None: no upper check),
    object ids (column 16) that are not integers in -1..MAX_OBJECT_ID, depths < 0,
    heights <= 0, and N = 0 unless allow_empty.
    """
    a = np.asarray(g)
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise GsjError(f"{source}: grasp array has dtype {a.dtype}; expected float32 (N, 17)")
    if a.ndim != 2 or a.shape[1] != GRASP_ARRAY_LEN:
        raise GsjError(f"{source}: grasp array has shape {a.shape}; expected (N, 17) rows "
                       "[score, width, height, depth, R(9), t(3), object_id] (graspnetAPI layout)")
    if a.shape[0] == 0:
        if not allow_empty:
            raise GsjError(f"{source}: the grasp array is empty (0 grasps); nothing to evaluate")
        return a.astype(np.float32)
    bad = ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        raise GsjError(f"{source}: {int(bad.sum())} grasp rows contain NaN or inf "
                       f"(first row {int(np.flatnonzero(bad)[0])}); drop or fix them")
    rot_ok = is_rotation(a[:, ROTATION].astype(np.float64).reshape(-1, 3, 3), atol=atol)
    if not rot_ok.all():
        raise GsjError(f"{source}: {int((~rot_ok).sum())} grasps have rotations that are not "
                       f"orthonormal with det +1 (first row {int(np.flatnonzero(~rot_ok)[0])}); "
                       "columns 4..12 must be a row-major rotation matrix")
    w = a[:, WIDTH]
    hi = np.inf if max_width is None else max_width + 1e-6
    bad_w = (w < 0) | (w > hi)
    if bad_w.any():
        i = int(np.flatnonzero(bad_w)[0])
        raise GsjError(f"{source}: {int(bad_w.sum())} grasps have widths outside the gripper "
                       f"[0, {max_width}] m (row {i}: {float(w[i]):.4f}); clip them with "
                       "GripperModel.clip_widths or fix the estimator")
    oid = a[:, OBJECT_ID].astype(np.float64)
    bad_id = (oid != np.round(oid)) | (oid < -1) | (oid > MAX_OBJECT_ID)
    if bad_id.any():
        i = int(np.flatnonzero(bad_id)[0])
        raise GsjError(f"{source}: {int(bad_id.sum())} grasps have an object id (column 16) that is not an "
                       f"integer in -1..{MAX_OBJECT_ID:,} (row {i}: {float(oid[i]):g}); column 16 is the 0-based "
                       "model id, or -1 for unknown")
    if (a[:, DEPTH] < 0).any():
        raise GsjError(f"{source}: negative grasp depths (column 3); depths are metres >= 0")
    if (a[:, HEIGHT] <= 0).any():
        raise GsjError(f"{source}: non-positive grasp heights (column 2); heights are metres > 0")
    return a.astype(np.float32)


def save_grasps(path: str | os.PathLike, g: np.ndarray) -> None:
    """Writes an (N, 17) float32 grasp array as .npy (atomic, no pickle)."""
    g = validate_grasps(g, source=str(path), max_width=None)
    atomic.save_npy(path, g)


def load_grasps(path: str | os.PathLike, *, max_width: float | None = 0.1) -> np.ndarray:
    """Reads and validates an (N, 17) .npy grasp array (graspnetAPI / graspnet-baseline dumps)."""
    p = Path(path)
    if not p.is_file():
        raise GsjError(f"grasp file {str(p)!r} does not exist")
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise GsjError(f"grasp file {str(p)!r} is not a plain .npy array ({type(e).__name__}: {e})") from e
    if isinstance(a, np.lib.npyio.NpzFile):
        raise GsjError(f"grasp file {str(p)!r} is an .npz archive; give the (N, 17) .npy array")
    return validate_grasps(a, source=str(p), max_width=max_width)


def make_rect_grasps(centers, opens, heights, *, scores=1.0, object_ids=-1) -> np.ndarray:
    """(N, 7) float32 rect grasps from centres (N, 2), open points (N, 2), heights (N,) pixels."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    n = c.shape[0]
    r = np.zeros((n, RECT_GRASP_ARRAY_LEN), dtype=np.float32)
    r[:, RECT_CENTER] = c
    r[:, RECT_OPEN] = np.asarray(opens, dtype=np.float64).reshape(-1, 2)
    r[:, RECT_HEIGHT] = np.broadcast_to(heights, (n,))
    r[:, RECT_SCORE] = np.broadcast_to(scores, (n,))
    r[:, RECT_OBJECT_ID] = np.broadcast_to(object_ids, (n,))
    return r


def validate_rect_grasps(r, source: str = "rect grasps") -> np.ndarray:
    """Checks an (N, 7) rect array (finite, heights > 0) and returns it as float32."""
    a = np.asarray(r)
    if a.dtype == object or a.ndim != 2 or a.shape[1] != RECT_GRASP_ARRAY_LEN:
        raise GsjError(f"{source}: rect grasp array has shape {a.shape} dtype {a.dtype}; expected "
                       "(N, 7) [center_x, center_y, open_x, open_y, height, score, object_id]")
    if not np.all(np.isfinite(a)):
        raise GsjError(f"{source}: rect grasp array contains NaN or inf")
    if (a[:, RECT_HEIGHT] <= 0).any():
        raise GsjError(f"{source}: rect heights (column 4) must be > 0 pixels")
    return a.astype(np.float32)


def grasps_to_rects(g: np.ndarray, K: np.ndarray, *, min_cos: float = 0.99,
                    gripper_height: float = 0.02, depth_base: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Top-down 6-DOF grasps -> rect grasps, as graspnetAPI's ``GraspGroup.to_rect_grasp_group``.

    Keeps grasps whose approach axis is within arccos(min_cos) of the camera z axis
    (R[2, 0] > min_cos). The key points are graspnetAPI's ``get_batch_key_points``: all on the
    palm plane, ``depth_base`` behind the grasp point along the approach: centre
    c = t - depth_base x, open point c - (w/2) y, and c - (w/2) y +- (h/2) z, whose pixel distance
    is the height (graspnetAPI's constants: depth_base = height = 0.02 m). Pixels by K (3, 3).
    Returns (rects (M, 7) float32, kept (N,) bool).
    """
    R = grasp_rotations(g)
    t = grasp_translations(g)
    keep = R[:, 2, 0] > min_cos
    R, t, gk = R[keep], t[keep], np.asarray(g)[keep]
    w = gk[:, WIDTH].astype(np.float64)
    centre = t - depth_base * R[:, :, 0]
    open_pt = centre - 0.5 * w[:, None] * R[:, :, 1]
    up = open_pt + 0.5 * gripper_height * R[:, :, 2]
    down = open_pt - 0.5 * gripper_height * R[:, :, 2]
    uv_c, _ = project(centre, K)
    uv_o, _ = project(open_pt, K)
    uv_u, _ = project(up, K)
    uv_d, _ = project(down, K)
    heights = np.linalg.norm(uv_u - uv_d, axis=-1)
    rects = make_rect_grasps(uv_c, uv_o, heights, scores=gk[:, SCORE], object_ids=gk[:, OBJECT_ID])
    return rects, keep
