"""A ZF rectangle detector's inference, where training, evaluation and the CLI find it.

The network and its reference rectangles from a config (``make_model``, ``anchor_set``,
``all_anchors``: py-faster-rcnn's Python recipe, gsj.models.anchors); the jitted forward
(decoded, clipped boxes and the graspable score map: ``make_forward``, ``Detector``); greedy NMS
per image (``nms_top``, vectorised over images); each prediction's best IoU with the ground truth
(``best_iou``) and the seed's top-N accuracy (``top_n_accuracy``, a hit: IoU > threshold).
Boxes are inclusive pixel boxes (x1, y1, x2, y2). Loading a trained workdir is
``gsj.train.detector.load_detector`` (checkpoints are the trainer's).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gsj.errors import require
from gsj.models import anchors as an
from gsj.models.zf import INPUT_CHANNELS, ZFDetector, prepare_input


def anchor_set(cfg) -> np.ndarray:
    """The reference rectangles at one location (n, 4), py-faster-rcnn's Python recipe (0-based)."""
    return an.generate_anchors(int(cfg.anchors.base_size), tuple(cfg.anchors.ratios), tuple(cfg.anchors.scales))


def all_anchors(cfg, image_size: int) -> np.ndarray:
    """Every reference rectangle of a square image (A = h * w * n, 4), (y, x, anchor) order."""
    f = an.feature_size(image_size)
    return an.shifted_anchors(anchor_set(cfg), f, f, int(cfg.anchors.stride))


def make_model(cfg):
    return ZFDetector(num_anchors=len(anchor_set(cfg)), width=float(cfg.model.width),
                      head_channels=int(cfg.model.head_channels))


def in_channels(cfg) -> int:
    require(cfg.data.input_mode in INPUT_CHANNELS,
            f"--config.data.input_mode={cfg.data.input_mode!r}: use one of {sorted(INPUT_CHANNELS)}")
    return INPUT_CHANNELS[cfg.data.input_mode]


def make_forward(model, cfg, image_size: int):
    """jit fn(params, rgb (B,S,S,3) uint8, depth_m (B,S,S)) -> (scores (B, A), boxes (B, A, 4), map (B, h, w)).

    scores: softmax probability of 'graspable'; boxes: decoded and clipped to the image;
    map: the graspable score map (max over the n reference rectangles of a location).
    """
    anchors = jnp.asarray(all_anchors(cfg, image_size))
    mode = cfg.data.input_mode

    @jax.jit
    def forward(params, rgb, depth_m):
        out = model.apply({"params": params}, prepare_input(rgb, depth_m, mode))
        b = out["logits"].shape[0]
        prob = jax.nn.softmax(out["logits"], axis=-1)[..., 1]              # (B, h, w, n)
        deltas = out["deltas"].reshape(b, -1, 4)
        boxes = an.clip_boxes(an.decode_boxes(anchors[None], deltas, xp=jnp), image_size, image_size, xp=jnp)
        return prob.reshape(b, -1), boxes, prob.max(axis=-1)
    return forward


def nms_top(scores: np.ndarray, boxes: np.ndarray, top_n: int, nms_iou: float, pre_nms_top: int):
    """Greedy NMS per image, keeping the best ``top_n``.

    scores (B, A), boxes (B, A, 4) -> (boxes (B, top_n, 4), scores (B, top_n)); missing slots
    (fewer survivors than top_n) have score -inf and box -1. Vectorised over images; the loop
    runs over the top_n picks only.
    """
    scores = np.asarray(scores, np.float64)
    boxes = np.asarray(boxes, np.float64)
    bsz = scores.shape[0]
    k = min(pre_nms_top, scores.shape[1])
    order = np.argsort(-scores, axis=1)[:, :k]
    s = np.take_along_axis(scores, order, 1)
    b = np.take_along_axis(boxes, order[..., None], 1)
    alive = np.ones((bsz, k), bool)
    out_b = np.full((bsz, top_n, 4), -1.0, np.float32)
    out_s = np.full((bsz, top_n), -np.inf, np.float32)
    rows = np.arange(bsz)
    for j in range(top_n):
        cand = np.where(alive, s, -np.inf)
        i = np.argmax(cand, axis=1)
        ok = np.isfinite(cand[rows, i])
        pick = b[rows, i]                                                    # (B, 4)
        out_b[ok, j] = pick[ok]
        out_s[ok, j] = s[rows, i][ok]
        iw = np.minimum(b[..., 2], pick[:, None, 2]) - np.maximum(b[..., 0], pick[:, None, 0]) + 1
        ih = np.minimum(b[..., 3], pick[:, None, 3]) - np.maximum(b[..., 1], pick[:, None, 1]) + 1
        inter = np.maximum(iw, 0) * np.maximum(ih, 0)
        area = (b[..., 2] - b[..., 0] + 1) * (b[..., 3] - b[..., 1] + 1)
        pa = ((pick[:, 2] - pick[:, 0] + 1) * (pick[:, 3] - pick[:, 1] + 1))[:, None]
        alive &= ~(inter / np.maximum(area + pa - inter, 1e-9) > nms_iou)
        alive[rows, i] = False
    return out_b, out_s


def best_iou(pred_boxes: np.ndarray, gt_boxes: np.ndarray, num_gt: np.ndarray) -> np.ndarray:
    """IoU of each prediction with its best ground truth: pred (B, N, 4), gt (B, G, 4) padded,
    num_gt (B,) -> (B, N); 0 for missing predictions (box -1)."""
    p = np.asarray(pred_boxes, np.float64)[:, :, None, :]
    g = np.asarray(gt_boxes, np.float64)[:, None, :, :]
    iw = np.minimum(p[..., 2], g[..., 2]) - np.maximum(p[..., 0], g[..., 0]) + 1
    ih = np.minimum(p[..., 3], g[..., 3]) - np.maximum(p[..., 1], g[..., 1]) + 1
    inter = np.maximum(iw, 0) * np.maximum(ih, 0)
    ua = (p[..., 2] - p[..., 0] + 1) * (p[..., 3] - p[..., 1] + 1) + (g[..., 2] - g[..., 0] + 1) * (g[..., 3] - g[..., 1] + 1)
    iou = inter / np.maximum(ua - inter, 1e-9)
    valid_g = np.arange(g.shape[2])[None, None, :] < np.asarray(num_gt)[:, None, None]
    valid_p = (p[..., 0, 2] >= 0)
    return np.where(valid_p, np.where(valid_g, iou, 0.0).max(axis=-1), 0.0)


def top_n_accuracy(best: np.ndarray, threshold: float) -> np.ndarray:
    """Fraction of images with a hit (best IoU > threshold) among the first n predictions,
    n = 1..N: best (B, N) -> (N,)."""
    hit = np.maximum.accumulate(np.asarray(best) > threshold, axis=1)
    return hit.mean(axis=0)


class Detector:
    """A trained detector: its config, parameters and the jitted forward pass."""

    def __init__(self, cfg, params, image_size: int):
        self.cfg = cfg
        self.params = params
        self.image_size = int(image_size)
        self.model = make_model(cfg)
        self.forward = make_forward(self.model, cfg, self.image_size)

    def raw(self, rgb, depth_m):
        """(scores (B, A), boxes (B, A, 4), score map (B, h, w)) as numpy."""
        s, b, m = self.forward(self.params, np.asarray(rgb), np.asarray(depth_m, np.float32))
        return np.asarray(s), np.asarray(b), np.asarray(m)

    def detect(self, rgb, depth_m, top_n: int | None = None, batch_size: int | None = None):
        """Top-N boxes per image after NMS: dict boxes (B, N, 4), scores (B, N), score_map (B, h, w)."""
        ec = self.cfg.eval
        top_n = int(top_n or ec.max_top_n)
        bs = int(batch_size or ec.batch_size)
        outs = []
        for i in range(0, len(rgb), bs):
            r, d = rgb[i:i + bs], depth_m[i:i + bs]
            n = len(r)
            if n < bs:   # pad the last batch: one compiled shape
                r = np.concatenate([r, np.zeros((bs - n,) + r.shape[1:], r.dtype)])
                d = np.concatenate([d, np.zeros((bs - n,) + d.shape[1:], d.dtype)])
            s, b, m = self.raw(r, d)
            tb, ts = nms_top(s[:n], b[:n], top_n, float(ec.nms_iou), int(ec.pre_nms_top))
            outs.append((tb, ts, m[:n]))
        return dict(boxes=np.concatenate([o[0] for o in outs]), scores=np.concatenate([o[1] for o in outs]),
                    score_map=np.concatenate([o[2] for o in outs]))


def evaluate_split(detector: Detector, data: dict, threshold: float) -> dict:
    """Top-N accuracy (IoU > threshold, N = 1..max_top_n) of a loaded split."""
    det = detector.detect(data["rgb"], data["depth_m"])
    best = best_iou(det["boxes"], data["boxes"], data["num_boxes"])
    return dict(top_n=top_n_accuracy(best, threshold), best_iou=best, detections=det)
