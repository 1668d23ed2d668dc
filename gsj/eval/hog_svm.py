"""The seed's baseline: HOG features + a linear SVM (scikit-learn), sliding window.

HOG is OpenCV's ``cv2.HOGDescriptor`` (opencv-contrib) with the Dalal & Triggs settings of its
default descriptor: centred [-1, 0, 1] gradients (the colour channel of largest magnitude, image
borders reflected), square-root gamma, 9 unsigned orientation bins over 0-180 degrees (centres
10, 30, ..., 170) with linear vote splitting, 8x8-pixel cells with bilinear spatial
interpolation, 16x16-pixel blocks at an 8-pixel stride with a Gaussian block window (sigma 4),
L2-Hys normalisation (clip 0.2). One pass per image computes every window's descriptor at an
8-pixel stride (OpenCV caches the blocks shared by overlapping windows).

Training: every ground-truth box of the training crops is a positive window, resized to the
HOG window (64 x 32: the shape of a grasp rectangle); random boxes of the same sizes with
IoU < 0.3 to every ground truth are the negatives. Detection: for each window size (quantiles
of the training boxes' widths, median height) the image is resized so that this size becomes
the HOG window and all windows at an 8-pixel stride (of the resized image) are scored by the
SVM's decision value; then the same NMS / top-N as the detector.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from gsj.rects.detect import nms_top

WIN = (64, 32)     # (width, height) of the HOG window, pixels
CELL = 8
BLOCK = 16
STRIDE = 8         # block stride and window stride, pixels
NBINS = 9


def hog_descriptor(win=WIN, *, win_sigma: float = -1.0, gamma_correction: bool = True) -> cv2.HOGDescriptor:
    """OpenCV's HOG for a ``win`` (w, h) window; ``win_sigma`` -1 = OpenCV's (block w + h) / 8."""
    return cv2.HOGDescriptor(tuple(int(v) for v in win), (BLOCK, BLOCK), (STRIDE, STRIDE), (CELL, CELL), NBINS,
                             1, float(win_sigma), cv2.HOGDescriptor_L2Hys, 0.2, bool(gamma_correction))


_HOG = hog_descriptor()


def _image(img: np.ndarray) -> np.ndarray:
    im = np.ascontiguousarray(img)
    if im.dtype != np.uint8 or not (im.ndim == 2 or (im.ndim == 3 and im.shape[2] in (1, 3))):
        raise ValueError(f"HOG needs an (H, W) or (H, W, 3) uint8 image, got {im.dtype} {im.shape}")
    return im[..., 0] if im.ndim == 3 and im.shape[2] == 1 else im


def window_descriptors(img: np.ndarray, hog: cv2.HOGDescriptor = _HOG):
    """Every window of ``hog`` at an 8-pixel stride of an (H, W[, 3]) uint8 image.

    Returns (descriptors (M, D) float32, top-left corners (M, 2) (x, y) pixels), windows in
    row-major order; D = 756 for the 64 x 32 window (21 blocks x 4 cells x 9 bins).
    """
    im = _image(img)
    ww, wh = hog.winSize
    d = hog.getDescriptorSize()
    h, w = im.shape[:2]
    if h < wh or w < ww:
        return np.zeros((0, d), np.float32), np.zeros((0, 2))
    desc = hog.compute(im, (STRIDE, STRIDE), (0, 0)).reshape(-1, d)
    ny, nx = (h - wh) // STRIDE + 1, (w - ww) // STRIDE + 1
    gy, gx = np.meshgrid(np.arange(ny) * STRIDE, np.arange(nx) * STRIDE, indexing="ij")
    return desc, np.stack([gx.ravel(), gy.ravel()], 1).astype(np.float64)


def patch_descriptor(patch: np.ndarray) -> np.ndarray:
    """The descriptor (D,) of one patch resized to the HOG window."""
    return _HOG.compute(_image(cv2.resize(np.ascontiguousarray(patch), WIN, interpolation=cv2.INTER_AREA))).ravel()


def window_sizes(boxes: np.ndarray, num_boxes: np.ndarray, quantiles=(0.25, 0.5, 0.75)) -> np.ndarray:
    """Sliding-window sizes (K, 2) (w, h) in pixels: width quantiles x the median height."""
    valid = np.arange(boxes.shape[1])[None] < num_boxes[:, None]
    b = boxes[valid]
    w = b[:, 2] - b[:, 0] + 1
    h = b[:, 3] - b[:, 1] + 1
    return np.array([[np.quantile(w, q), np.median(h)] for q in quantiles], np.float64)


def _crop(img, box):
    x1, y1, x2, y2 = np.round(box).astype(int)
    h, w = img.shape[:2]
    x1, y1 = max(x1, 0), max(y1, 0)
    x2, y2 = min(x2, w - 1), min(y2, h - 1)
    patch = img[y1:y2 + 1, x1:x2 + 1]
    if patch.size == 0:
        patch = np.zeros((2, 2, 3), np.uint8)
    return patch


def _iou_one(boxes, gt):
    iw = np.minimum(boxes[:, None, 2], gt[None, :, 2]) - np.maximum(boxes[:, None, 0], gt[None, :, 0]) + 1
    ih = np.minimum(boxes[:, None, 3], gt[None, :, 3]) - np.maximum(boxes[:, None, 1], gt[None, :, 1]) + 1
    inter = np.maximum(iw, 0) * np.maximum(ih, 0)
    a = (boxes[:, 2] - boxes[:, 0] + 1) * (boxes[:, 3] - boxes[:, 1] + 1)
    g = (gt[:, 2] - gt[:, 0] + 1) * (gt[:, 3] - gt[:, 1] + 1)
    return inter / (a[:, None] + g[None] - inter)


def train_hog_svm(rgb, boxes, num_boxes, *, negatives_per_image: int = 12, C: float = 0.01, seed: int = 0,
                  max_images: int = 400):
    """Fits the baseline: returns dict(svm, sizes (K, 2), seconds)."""
    from sklearn.svm import LinearSVC
    t0 = time.time()
    rng = np.random.default_rng(seed)
    sizes = window_sizes(boxes, num_boxes)
    idx = rng.permutation(len(rgb))[:max_images]
    feats, labels = [], []
    s = rgb.shape[1]
    for i in idx:
        gt = boxes[i, :num_boxes[i]]
        for b in gt:
            feats.append(patch_descriptor(_crop(rgb[i], b)))
            labels.append(1)
        wh = sizes[rng.integers(0, len(sizes), negatives_per_image * 3)]
        xy = rng.uniform(0, 1, (len(wh), 2)) * np.maximum(s - wh, 1)
        cand = np.concatenate([xy, xy + wh - 1], 1)
        cand = cand[_iou_one(cand, gt).max(axis=1) < 0.3][:negatives_per_image]
        for b in cand:
            feats.append(patch_descriptor(_crop(rgb[i], b)))
            labels.append(0)
    svm = LinearSVC(C=C, class_weight="balanced", max_iter=5000, random_state=seed)
    svm.fit(np.asarray(feats), np.asarray(labels))
    return dict(svm=svm, sizes=sizes, seconds=time.time() - t0, num_train_windows=len(labels))


def sliding_windows(img, sizes):
    """Every window of every size: (descriptors (M, D), boxes (M, 4)) in image pixels."""
    h, w = img.shape[:2]
    descs, boxes = [], []
    for bw, bh in sizes:
        rw, rh = max(int(round(w * WIN[0] / bw)), WIN[0]), max(int(round(h * WIN[1] / bh)), WIN[1])
        d, xy = window_descriptors(cv2.resize(img, (rw, rh), interpolation=cv2.INTER_AREA))
        x1, y1 = xy[:, 0] * (w / rw), xy[:, 1] * (h / rh)
        descs.append(d)
        boxes.append(np.stack([x1, y1, x1 + bw - 1, y1 + bh - 1], 1))
    return np.concatenate(descs), np.concatenate(boxes)


def detect_hog_svm(model: dict, rgb, *, top_n: int = 10, nms_iou: float = 0.7):
    """Top-N boxes per image: dict(boxes (B, N, 4), scores (B, N), seconds_per_frame)."""
    t0 = time.time()
    out_b, out_s = [], []
    for img in rgb:                      # one frame at a time, as a sliding-window detector runs
        d, b = sliding_windows(img, model["sizes"])
        s = model["svm"].decision_function(d)
        tb, ts = nms_top(s[None], b[None], top_n, nms_iou, len(s))
        out_b.append(tb[0])
        out_s.append(ts[0])
    return dict(boxes=np.stack(out_b), scores=np.stack(out_s), seconds_per_frame=(time.time() - t0) / max(len(rgb), 1))
