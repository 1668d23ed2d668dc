"""The detector at inference: model + anchors from a config, decoding, NMS, top-N, data loading.

Shared by training (its closing test figures), ``gsj detector-eval`` and the benchmark.
Boxes are inclusive pixel boxes (x1, y1, x2, y2) in the (possibly resized) crop.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gsj.errors import GsjError, require
from gsj.models import anchors as an


def anchor_set(cfg) -> np.ndarray:
    """The reference rectangles at one location (n, 4), py-faster-rcnn's Python recipe (0-based)."""
    return an.generate_anchors(int(cfg.anchors.base_size), tuple(cfg.anchors.ratios), tuple(cfg.anchors.scales))


def all_anchors(cfg, image_size: int) -> np.ndarray:
    """Every reference rectangle of a square image (A = h * w * n, 4), (y, x, anchor) order."""
    f = an.feature_size(image_size)
    return an.shifted_anchors(anchor_set(cfg), f, f, int(cfg.anchors.stride))


def make_model(cfg):
    from gsj.models.zf import ZFDetector
    return ZFDetector(num_anchors=len(anchor_set(cfg)), width=float(cfg.model.width),
                      head_channels=int(cfg.model.head_channels))


def in_channels(cfg) -> int:
    from gsj.models.zf import INPUT_CHANNELS
    require(cfg.data.input_mode in INPUT_CHANNELS,
            f"--config.data.input_mode={cfg.data.input_mode!r}: use one of {sorted(INPUT_CHANNELS)}")
    return INPUT_CHANNELS[cfg.data.input_mode]


def resize_split(data: dict, size: int) -> dict:
    """Resizes a loaded split's images (and scales its boxes) to ``size`` x ``size``."""
    import cv2
    s0 = data["rgb"].shape[1]
    if size <= 0 or size == s0:
        return data
    f = size / s0
    out = dict(data)
    out["rgb"] = np.stack([cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA) for im in data["rgb"]])
    out["depth_m"] = np.stack([cv2.resize(d, (size, size), interpolation=cv2.INTER_NEAREST) for d in data["depth_m"]])
    b = data["boxes"].copy()
    valid = b[..., 2] >= 0
    # Inclusive pixel boxes scale about pixel centres: x' = (x + 0.5) f - 0.5.
    b = np.where(valid[..., None], (b + 0.5) * f - 0.5, -1.0).astype(np.float32)
    out["boxes"] = b
    return out


def load_detector_split(cfg, split: str) -> dict:
    """A records split in memory, resized to ``cfg.data.image_size`` (see rect_records.load_rect_split)."""
    from gsj.records.rect_records import load_rect_split
    require(bool(cfg.data.records_dir), "--config.data.records_dir is empty: give a 'gsj rect-prep' output directory")
    return resize_split(load_rect_split(cfg.data.records_dir, split, int(cfg.data.max_boxes)), int(cfg.data.image_size))


def make_forward(model, cfg, image_size: int):
    """jit fn(params, rgb (B,S,S,3) uint8, depth_m (B,S,S)) -> (scores (B, A), boxes (B, A, 4), map (B, h, w)).

    scores: softmax probability of 'graspable'; boxes: decoded and clipped to the image;
    map: the graspable score map (max over the n reference rectangles of a location).
    """
    import jax
    import jax.numpy as jnp
    from gsj.models.zf import prepare_input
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


def load_detector(workdir, step: int | None = None) -> Detector:
    """The detector of a ``gsj detector-train`` workdir (latest checkpoint unless ``step``)."""
    import jax
    from gsj import configlib
    from gsj.train import checkpoints as ck
    workdir = Path(workdir)
    cfg_path = workdir / "config.json"
    require(cfg_path.exists(), f"{cfg_path}: missing; is {workdir} a 'gsj detector-train' workdir?")
    cfg = configlib.config_from_json(cfg_path.read_text())
    info = json.loads((workdir / "detector.json").read_text()) if (workdir / "detector.json").exists() else {}
    require("image_size" in info, f"{workdir}/detector.json: missing or without image_size; re-run detector-train")
    manager = ck.make_manager(workdir, max_to_keep=None)
    step = ck.latest_step(manager) if step is None else step
    if step is None:
        raise GsjError(f"{workdir}/checkpoints: no checkpoint; run gsj detector-train first")
    model = make_model(cfg)
    size = int(info["image_size"])
    from gsj.train.detector import init_state
    abstract = jax.eval_shape(lambda: init_state(cfg, model, size, jax.random.PRNGKey(0)))
    restored = ck.restore(manager, abstract, step)
    return Detector(cfg, restored[0]["params"], size)
