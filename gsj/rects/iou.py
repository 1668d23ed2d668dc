"""Rotated grasp rectangles: corners, exact rotated IoU, and the Cornell rectangle metric.

A rectangle is ``(cx, cy, w, h, theta)`` in pixels and radians, image coordinates (x right,
y down): ``w`` is the gripper opening (along the closing axis), ``h`` the finger (jaw) size,
and ``theta`` the angle of the closing axis from the image +x axis, measured towards +y
(clockwise as displayed). A rectangle equals itself rotated by pi. Axis-aligned boxes
``(x1, y1, x2, y2)`` with inclusive pixel corners convert with ``w = x2 - x1 + 1``, so
``rotated_iou`` of two converted boxes equals ``gsj.models.anchors.box_iou`` of the boxes.
"""

from __future__ import annotations

import numpy as np


def rect_corners(rects: np.ndarray) -> np.ndarray:
    """Corners of rectangles, counter-clockwise in (x, y) maths orientation.

    rects: (..., 5); returns (..., 4, 2) float64 pixels.
    """
    r = np.asarray(rects, np.float64)
    c, s = np.cos(r[..., 4]), np.sin(r[..., 4])
    u = np.stack([c, s], -1) * (r[..., 2:3] / 2)      # half opening, along closing axis
    v = np.stack([-s, c], -1) * (r[..., 3:4] / 2)     # half finger size
    ctr = r[..., 0:2]
    return np.stack([ctr - u - v, ctr + u - v, ctr + u + v, ctr - u + v], axis=-2)


def boxes_to_rects(boxes: np.ndarray) -> np.ndarray:
    """(..., 4) inclusive (x1, y1, x2, y2) -> (..., 5) rectangles with theta = 0."""
    b = np.asarray(boxes, np.float64)
    return np.stack([(b[..., 0] + b[..., 2]) / 2, (b[..., 1] + b[..., 3]) / 2,
                     b[..., 2] - b[..., 0] + 1, b[..., 3] - b[..., 1] + 1, np.zeros(b.shape[:-1])], -1)


def rects_to_boxes(rects: np.ndarray) -> np.ndarray:
    """(..., 5) rectangles -> (..., 4) inclusive boxes of theta = 0 (theta is ignored)."""
    r = np.asarray(rects, np.float64)
    return np.stack([r[..., 0] - (r[..., 2] - 1) / 2, r[..., 1] - (r[..., 3] - 1) / 2,
                     r[..., 0] + (r[..., 2] - 1) / 2, r[..., 1] + (r[..., 3] - 1) / 2], -1)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inside(points, poly, eps):
    """points (N, P, 2) inside convex CCW polygons poly (N, 4, 2) -> (N, P) bool."""
    edges = np.roll(poly, -1, axis=1) - poly                                  # (N, 4, 2)
    rel = points[:, :, None, :] - poly[:, None, :, :]                         # (N, P, 4, 2)
    return np.all(_cross(edges[:, None], rel) >= -eps, axis=-1)


def _intersection_area(pa, pb):
    """Area of the intersection of convex CCW quads pa, pb (N, 4, 2) -> (N,)."""
    n = pa.shape[0]
    scale = np.maximum(np.abs(pa).max(axis=(1, 2)), 1.0)[:, None]
    eps = (1e-9 * scale ** 2)[:, :, None]
    a_in_b = _inside(pa, pb, eps)
    b_in_a = _inside(pb, pa, eps)
    # Edge-edge intersections: p + t r with q + u s, t, u in [0, 1].
    p = pa[:, :, None, :]
    r = (np.roll(pa, -1, axis=1) - pa)[:, :, None, :]
    q = pb[:, None, :, :]
    s = (np.roll(pb, -1, axis=1) - pb)[:, None, :, :]
    denom = _cross(r, s)                                                       # (N, 4, 4)
    ok = np.abs(denom) > 1e-12 * scale[:, :, None] ** 2
    safe = np.where(ok, denom, 1.0)
    t = _cross(q - p, s) / safe
    u = _cross(q - p, r) / safe
    hit = ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    cross_pts = (p + t[..., None] * r).reshape(n, 16, 2)
    pts = np.concatenate([pa, pb, cross_pts], axis=1)                          # (N, 24, 2)
    valid = np.concatenate([a_in_b, b_in_a, hit.reshape(n, 16)], axis=1)
    count = valid.sum(axis=1)
    centre = (pts * valid[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - centre[:, None, 1], pts[..., 0] - centre[:, None, 0])
    ang = np.where(valid, ang, np.inf)
    order = np.argsort(ang, axis=1)
    sorted_pts = np.take_along_axis(pts, order[..., None], axis=1)
    # Invalid slots (sorted last) repeat the last valid point: zero-length edges, zero area.
    last = np.take_along_axis(sorted_pts, np.maximum(count - 1, 0)[:, None, None].repeat(2, -1), axis=1)
    slot = np.arange(pts.shape[1])[None, :]
    sorted_pts = np.where((slot < count[:, None])[..., None], sorted_pts, last)
    nxt = np.roll(sorted_pts, -1, axis=1)
    area = 0.5 * np.abs(_cross(sorted_pts, nxt).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def rotated_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact IoU of rotated rectangles a and b, broadcast against each other.

    a, b: (..., 5) rectangles; returns (...) float64 in [0, 1].
    """
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    shape = a.shape[:-1]
    a = a.reshape(-1, 5)
    b = b.reshape(-1, 5)
    if a.shape[0] == 0:
        return np.zeros(shape)
    inter = _intersection_area(rect_corners(a), rect_corners(b))
    union = np.abs(a[:, 2] * a[:, 3]) + np.abs(b[:, 2] * b[:, 3]) - inter
    return np.clip(inter / np.maximum(union, 1e-12), 0.0, 1.0).reshape(shape)


def rotated_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every rectangle in a (N, 5) with every one in b (K, 5) -> (N, K)."""
    return rotated_iou(np.asarray(a)[:, None, :], np.asarray(b)[None, :, :])


def wrap_angle(theta):
    """Grasp angle modulo pi into [-pi/2, pi/2)."""
    return np.mod(np.asarray(theta) + np.pi / 2, np.pi) - np.pi / 2


def angle_difference(theta_a, theta_b):
    """Smallest difference of two grasp angles modulo pi (a rectangle is symmetric) in [0, pi/2]."""
    d = np.mod(np.asarray(theta_a) - np.asarray(theta_b), np.pi)
    return np.minimum(d, np.pi - d)


def rectangle_metric(pred: np.ndarray, gt: np.ndarray, *, iou_threshold: float = 0.25,
                     angle_threshold_deg: float = 30.0) -> np.ndarray:
    """The Cornell rectangle metric for every prediction against every ground truth.

    pred (N, 5), gt (K, 5); returns (N, K) bool: angle within ``angle_threshold_deg``
    (mod 180 degrees) and rotated IoU strictly above ``iou_threshold``.
    """
    pred = np.asarray(pred, np.float64).reshape(-1, 5)
    gt = np.asarray(gt, np.float64).reshape(-1, 5)
    close = angle_difference(pred[:, None, 4], gt[None, :, 4]) <= np.deg2rad(angle_threshold_deg) + 1e-12
    return close & (rotated_iou_matrix(pred, gt) > iou_threshold)
