"""The seed's preprocessing: rotate each image so a grasp's fingers are vertical, crop, mirror.

After ``rotate_crop`` about a rectangle with angle theta, that rectangle is axis-aligned: its
vertical sides are the fingers and its horizontal side the opening width, so the detector
learns axis-aligned boxes. Mirroring (left-right) and the 180-degree rotation keep that.
"""

from __future__ import annotations

import cv2
import numpy as np

from gsj.rects.iou import angle_difference, rects_to_boxes, wrap_angle


def crop_matrix(centre_xy, angle_rad: float, out_centre_xy, scale: float = 1.0) -> np.ndarray:
    """(2, 3) affine source pixel -> crop pixel: rotate by -angle about centre, scale, move.

    A rectangle with theta = angle_rad becomes axis-aligned (theta 0) in the crop.
    """
    c, s = np.cos(angle_rad) * scale, np.sin(angle_rad) * scale
    cx, cy = centre_xy
    ox, oy = out_centre_xy
    return np.array([[c, s, ox - (c * cx + s * cy)], [-s, c, oy - (-s * cx + c * cy)]], np.float64)


def transform_rects(rects: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Rectangles (K, 5) through a similarity M (2, 3) (rotation, uniform scale, shift)."""
    r = np.asarray(rects, np.float64).reshape(-1, 5)
    scale = np.hypot(M[0, 0], M[1, 0])
    rot = np.arctan2(M[1, 0], M[0, 0])
    ctr = r[:, :2] @ M[:, :2].T + M[:, 2]
    return np.concatenate([ctr, r[:, 2:4] * scale, wrap_angle(r[:, 4:5] + rot)], 1).astype(np.float32)


def rotate_crop(rgb, depth_m, rects, *, centre_xy, angle_rad: float, size: int,
                out_centre_xy=None, scale: float = 1.0):
    """Rotated square crop of an image pair and its rectangles.

    rgb: (H, W, 3) uint8 or None; depth_m: (H, W) float32 or None (nearest-neighbour, so no
    blended edges); rects (K, 5). Returns (rgb (S, S, 3) | None, depth (S, S) | None,
    rects (K', 5)) keeping the rectangles whose centres land inside the crop.
    """
    if out_centre_xy is None:
        out_centre_xy = ((size - 1) / 2, (size - 1) / 2)
    M = crop_matrix(centre_xy, angle_rad, out_centre_xy, scale)
    out_rgb = None if rgb is None else cv2.warpAffine(
        rgb, M, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    out_depth = None if depth_m is None else cv2.warpAffine(
        np.asarray(depth_m, np.float32), M, (size, size), flags=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    r = transform_rects(rects, M)
    inside = (r[:, 0] >= 0) & (r[:, 0] <= size - 1) & (r[:, 1] >= 0) & (r[:, 1] <= size - 1)
    return out_rgb, out_depth, r[inside]


def flip_lr(image: np.ndarray, rects: np.ndarray):
    """Mirror (H, W, ...) left-right; rectangles (K, 5) follow (x -> W-1-x, theta -> -theta)."""
    w = image.shape[1]
    r = np.array(rects, np.float32, copy=True).reshape(-1, 5)
    r[:, 0] = w - 1 - r[:, 0]
    r[:, 4] = wrap_angle(-r[:, 4])
    return image[:, ::-1], r


def rotate_180(image: np.ndarray, rects: np.ndarray):
    """Rotate (H, W, ...) by 180 degrees; rectangles follow (theta unchanged modulo pi)."""
    h, w = image.shape[:2]
    r = np.array(rects, np.float32, copy=True).reshape(-1, 5)
    r[:, 0] = w - 1 - r[:, 0]
    r[:, 1] = h - 1 - r[:, 1]
    return image[::-1, ::-1], r


def flip_boxes_lr(boxes: np.ndarray, width: int) -> np.ndarray:
    """Inclusive boxes (K, 4) mirrored left-right in an image of ``width`` pixels."""
    b = np.array(boxes, np.float32, copy=True).reshape(-1, 4)
    b[:, [0, 2]] = width - 1 - b[:, [2, 0]]
    return b


def flip_boxes_ud(boxes: np.ndarray, height: int) -> np.ndarray:
    """Inclusive boxes (K, 4) mirrored top-bottom in an image of ``height`` pixels."""
    b = np.array(boxes, np.float32, copy=True).reshape(-1, 4)
    b[:, [1, 3]] = height - 1 - b[:, [3, 1]]
    return b


def vertical_boxes(rects: np.ndarray, tolerance_deg: float = 15.0) -> np.ndarray:
    """Axis-aligned boxes (K', 4) of the rectangles whose fingers are vertical within tolerance."""
    r = np.asarray(rects, np.float32).reshape(-1, 5)
    keep = angle_difference(r[:, 4], 0.0) <= np.deg2rad(tolerance_deg)
    return rects_to_boxes(r[keep]).astype(np.float32)
