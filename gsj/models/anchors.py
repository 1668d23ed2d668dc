"""Reference rectangles (Faster R-CNN anchors) and the box coding between them and grasps.

Boxes are ``(x1, y1, x2, y2)`` in pixels, inclusive corners, as py-faster-rcnn: a box's
width is ``x2 - x1 + 1``. In the detector's rotated crops the vertical sides are the
fingers and the horizontal side is the opening width, so a grasp rectangle is such a box.
The functions are written with ``xp`` = numpy or jax.numpy, so the same code serves the
data side (NumPy) and the jitted step (JAX).
"""

from __future__ import annotations

import numpy as np


def _whctrs(anchor: np.ndarray):
    w = anchor[2] - anchor[0] + 1
    h = anchor[3] - anchor[1] + 1
    return w, h, anchor[0] + 0.5 * (w - 1), anchor[1] + 0.5 * (h - 1)


def _mkanchors(ws, hs, x_ctr, y_ctr):
    ws = np.asarray(ws, np.float64)[:, None]
    hs = np.asarray(hs, np.float64)[:, None]
    return np.hstack((x_ctr - 0.5 * (ws - 1), y_ctr - 0.5 * (hs - 1),
                      x_ctr + 0.5 * (ws - 1), y_ctr + 0.5 * (hs - 1)))


def generate_anchors(base_size: int = 16, ratios=(0.5, 1, 2), scales=(8, 16, 32)) -> np.ndarray:
    """The reference rectangles at one feature-map location, py-faster-rcnn's Python recipe.

    Ratio r is height / width; the area of the base window ``(0, 0, base_size - 1,
    base_size - 1)`` is kept (widths rounded half to even, as NumPy), then each is scaled.
    Returns (len(ratios) * len(scales), 4) float64 boxes, ratio-major (all scales of ratio 0
    first); the defaults give py-faster-rcnn's ``generate_anchors()``, first (-84, -40, 99, 55).
    (Its comment quotes Shaoqing Ren's MATLAB ``anchors.mat``, first (-83, -39, 100, 56): the
    same boxes around the 1-based window (1, 1, 16, 16); the Python code, which trained the
    released models, uses the 0-based one, and so do we.)
    """
    base = np.array([0, 0, base_size - 1, base_size - 1], np.float64)
    w, h, x_ctr, y_ctr = _whctrs(base)
    size = w * h
    ws = np.round(np.sqrt(size / np.asarray(ratios, np.float64)))
    hs = np.round(ws * np.asarray(ratios, np.float64))
    ratio_anchors = _mkanchors(ws, hs, x_ctr, y_ctr)
    out = []
    for a in ratio_anchors:
        aw, ah, ax, ay = _whctrs(a)
        out.append(_mkanchors(aw * np.asarray(scales, np.float64), ah * np.asarray(scales, np.float64), ax, ay))
    return np.vstack(out)


def feature_size(image_size: int) -> int:
    """Side of the ZF conv5 map for a square input (Caffe floor convs, ceil pools)."""
    s = (image_size + 2 * 3 - 7) // 2 + 1          # conv1 7x7/2 pad 3
    s = -(-(s + 2 - 3) // 2) + 1                   # pool1 3/2 pad 1, ceil
    s = (s + 2 * 2 - 5) // 2 + 1                   # conv2 5x5/2 pad 2
    s = -(-(s + 2 - 3) // 2) + 1                   # pool2, ceil
    return s


def shifted_anchors(anchors: np.ndarray, feat_h: int, feat_w: int, stride: int = 16) -> np.ndarray:
    """All reference rectangles of a feature map, ordered (y, x, anchor) row-major.

    anchors: (A, 4); returns (feat_h * feat_w * A, 4) float32 pixel boxes.
    """
    sx, sy = np.meshgrid(np.arange(feat_w) * stride, np.arange(feat_h) * stride)
    shifts = np.stack([sx.ravel(), sy.ravel(), sx.ravel(), sy.ravel()], axis=1)
    return (anchors[None, :, :] + shifts[:, None, :]).reshape(-1, 4).astype(np.float32)


def encode_boxes(anchors, gt, xp=np):
    """Regression targets (dx, dy, dw, dh) of boxes gt relative to anchors.

    anchors, gt: (..., 4) boxes; returns (..., 4): dx = (gx - ax) / aw, dw = log(gw / aw).
    """
    aw = anchors[..., 2] - anchors[..., 0] + 1.0
    ah = anchors[..., 3] - anchors[..., 1] + 1.0
    ax = anchors[..., 0] + 0.5 * aw
    ay = anchors[..., 1] + 0.5 * ah
    gw = gt[..., 2] - gt[..., 0] + 1.0
    gh = gt[..., 3] - gt[..., 1] + 1.0
    gx = gt[..., 0] + 0.5 * gw
    gy = gt[..., 1] + 0.5 * gh
    return xp.stack([(gx - ax) / aw, (gy - ay) / ah, xp.log(gw / aw), xp.log(gh / ah)], axis=-1)


def decode_boxes(anchors, deltas, xp=np, max_log_scale: float = 4.135):
    """Inverse of encode_boxes: boxes (..., 4) from anchors (..., 4) and deltas (..., 4).

    dw, dh are clipped at log(1000/16) as Detectron does, so a wild prediction stays finite.
    """
    aw = anchors[..., 2] - anchors[..., 0] + 1.0
    ah = anchors[..., 3] - anchors[..., 1] + 1.0
    ax = anchors[..., 0] + 0.5 * aw
    ay = anchors[..., 1] + 0.5 * ah
    cx = deltas[..., 0] * aw + ax
    cy = deltas[..., 1] * ah + ay
    w = xp.exp(xp.minimum(deltas[..., 2], max_log_scale)) * aw
    h = xp.exp(xp.minimum(deltas[..., 3], max_log_scale)) * ah
    # x2 = x1 + w - 1 makes this the exact inverse of encode_boxes (py-faster-rcnn drops the -1).
    return xp.stack([cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w - 1.0, cy + 0.5 * h - 1.0], axis=-1)


def box_iou(a, b, xp=np):
    """IoU of every box in a (N, 4) with every box in b (K, 4) -> (N, K) (inclusive pixels)."""
    a = a[:, None, :]
    b = b[None, :, :]
    iw = xp.minimum(a[..., 2], b[..., 2]) - xp.maximum(a[..., 0], b[..., 0]) + 1.0
    ih = xp.minimum(a[..., 3], b[..., 3]) - xp.maximum(a[..., 1], b[..., 1]) + 1.0
    inter = xp.maximum(iw, 0.0) * xp.maximum(ih, 0.0)
    area_a = (a[..., 2] - a[..., 0] + 1.0) * (a[..., 3] - a[..., 1] + 1.0)
    area_b = (b[..., 2] - b[..., 0] + 1.0) * (b[..., 3] - b[..., 1] + 1.0)
    return inter / xp.maximum(area_a + area_b - inter, 1e-9)


def clip_boxes(boxes, height: int, width: int, xp=np):
    """Clips (..., 4) boxes to the image [0, width-1] x [0, height-1]."""
    return xp.stack([xp.clip(boxes[..., 0], 0, width - 1), xp.clip(boxes[..., 1], 0, height - 1),
                     xp.clip(boxes[..., 2], 0, width - 1), xp.clip(boxes[..., 3], 0, height - 1)], axis=-1)
