"""The ZF backbone with the reference-rectangle head (py-faster-rcnn's ZF RPN), Flax linen.

conv1 7x7/2 pad 3 96, ReLU, LRN (within channel, local 3, alpha 5e-5, beta 0.75), max-pool
3/2 pad 1 with Caffe's ceil rounding; conv2 5x5/2 pad 2 256, ReLU, LRN, pool; conv3 3x3 384,
conv4 3x3 384, conv5 3x3 256 (ReLU each; stride 16). Head: 3x3 conv 256 + ReLU, then sibling
1x1 convs with 2n scores and 4n box deltas for n reference rectangles per location. The
channel counts scale with ``width`` (1.0 is ZF exactly) so CPU tests can use a thin copy.
No ImageNet weights are available offline, so the backbone starts from He initialisation
(the seed fine-tunes a pretrained ZF); the head starts from N(0, 0.01) as the seed says.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from gsj.models.anchors import feature_size

INPUT_CHANNELS = {"rgb": 3, "depth": 1, "rgd": 3}


def caffe_max_pool(x, window: int = 3, stride: int = 2, pad: int = 1):
    """Max pooling with Caffe's output size ceil((H + 2 pad - k) / s) + 1 (NHWC)."""
    def padding(size):
        out = -(-(size + 2 * pad - window) // stride) + 1
        if (out - 1) * stride >= size + pad:   # Caffe: the last window must start inside the image
            out -= 1
        return (pad, (out - 1) * stride + window - size - pad)
    return jax.lax.reduce_window(
        x, -jnp.inf, jax.lax.max, (1, window, window, 1), (1, stride, stride, 1),
        ((0, 0), padding(x.shape[1]), padding(x.shape[2]), (0, 0)))


def lrn_within_channel(x, local_size: int = 3, alpha: float = 5e-5, beta: float = 0.75):
    """Caffe LRN, WITHIN_CHANNEL: x / (1 + alpha * mean_{k x k, zero padded}(x^2)) ** beta."""
    p = (local_size - 1) // 2
    s = jax.lax.reduce_window(x * x, 0.0, jax.lax.add, (1, local_size, local_size, 1), (1, 1, 1, 1),
                              ((0, 0), (p, p), (p, p), (0, 0)))
    return x * (1.0 + alpha * s / (local_size * local_size)) ** (-beta)


def prepare_input(rgb, depth_m, mode: str):
    """Network input (B, H, W, C) float32 from uint8 RGB (B, H, W, 3) and depth (B, H, W) metres.

    rgb: colour scaled to about [-2, 2]; depth: per-image centred on the mean valid depth, in
    units of 5 cm, clipped to [-4, 4], 0 where invalid; rgd: R, G and that depth (as the seed's
    RGD inputs). Works on numpy or jax arrays.
    """
    xp = jnp if isinstance(rgb, jax.Array) or isinstance(depth_m, jax.Array) else np
    def colour():
        return (xp.asarray(rgb, xp.float32) / 255.0 - 0.5) / 0.25
    def depth():
        d = xp.asarray(depth_m, xp.float32)
        valid = d > 0
        mean = (d * valid).sum(axis=(1, 2), keepdims=True) / xp.maximum(valid.sum(axis=(1, 2), keepdims=True), 1)
        return xp.where(valid, xp.clip((d - mean) / 0.05, -4.0, 4.0), 0.0)[..., None]
    if mode == "rgb":
        return colour()
    if mode == "depth":
        return depth()
    if mode == "rgd":
        return xp.concatenate([colour()[..., :2], depth()], axis=-1)
    raise ValueError(f"input mode {mode!r}: use rgb, depth or rgd")


class ZFDetector(nn.Module):
    """ZF conv1-conv5 + reference-rectangle head.

    Input (B, H, W, C) float32; returns dict ``logits`` (B, h, w, n, 2) (index 1 = graspable)
    and ``deltas`` (B, h, w, n, 4) (dx, dy, dw, dh) with (h, w) the stride-16 map.
    """
    num_anchors: int = 3
    width: float = 1.0
    head_channels: int = 256
    dtype: jnp.dtype = jnp.float32

    def _c(self, n):
        return max(int(round(n * self.width)), 4)

    @nn.compact
    def __call__(self, x):
        he = nn.initializers.variance_scaling(2.0, "fan_in", "normal")
        conv = lambda n, k, s, p, name: nn.Conv(self._c(n), (k, k), (s, s), [(p, p), (p, p)], name=name,
                                               kernel_init=he, dtype=self.dtype)
        x = x.astype(self.dtype)
        x = nn.relu(conv(96, 7, 2, 3, "conv1")(x))
        x = caffe_max_pool(lrn_within_channel(x))
        x = nn.relu(conv(256, 5, 2, 2, "conv2")(x))
        x = caffe_max_pool(lrn_within_channel(x))
        x = nn.relu(conv(384, 3, 1, 1, "conv3")(x))
        x = nn.relu(conv(384, 3, 1, 1, "conv4")(x))
        x = nn.relu(conv(256, 3, 1, 1, "conv5")(x))
        g = nn.initializers.normal(0.01)
        h = nn.relu(nn.Conv(self._c(self.head_channels), (3, 3), padding=[(1, 1), (1, 1)], kernel_init=g,
                            dtype=self.dtype, name="rpn_conv")(x))
        n = self.num_anchors
        scores = nn.Conv(2 * n, (1, 1), kernel_init=g, dtype=self.dtype, name="rpn_cls_score")(h)
        deltas = nn.Conv(4 * n, (1, 1), kernel_init=g, dtype=self.dtype, name="rpn_bbox_pred")(h)
        b, fh, fw, _ = scores.shape
        # Caffe layout: channels [background x n, graspable x n]; deltas anchor-major.
        logits = scores.reshape(b, fh, fw, 2, n).transpose(0, 1, 2, 4, 3)
        return {"logits": logits.astype(jnp.float32), "deltas": deltas.reshape(b, fh, fw, n, 4).astype(jnp.float32)}


def forward_flops(image_size: int, in_channels: int, num_anchors: int, width: float = 1.0,
                  head_channels: int = 256) -> float:
    """Multiply-add FLOPs (2 per MAC) of one forward pass on a square image (convs only)."""
    c = lambda n: max(int(round(n * width)), 4)
    s1 = (image_size + 6 - 7) // 2 + 1
    p1 = -(-(s1 + 2 - 3) // 2) + 1
    s2 = (p1 + 4 - 5) // 2 + 1
    f = feature_size(image_size)
    macs = s1 * s1 * c(96) * 49 * in_channels + s2 * s2 * c(256) * 25 * c(96)
    macs += f * f * 9 * (c(384) * c(256) + c(384) * c(384) + c(256) * c(384) + c(head_channels) * c(256))
    macs += f * f * c(head_channels) * 6 * num_anchors
    return 2.0 * macs
