"""The overconfidence supervisor: PointNet branch + depth U-Net, fused densely as in DenseFusion.

Input is the supervisor batch of the records contract (numpy or jax arrays):
``points (B,P,3)`` float32 metres in the grasp frame, ``mask (B,P)`` bool, ``choose (B,P)`` int32
flat pixel index into the crop (-1 none), ``depth (B,S,S)`` millimetres (uint16 as stored, or any
numeric dtype; 0 invalid),
``grasp (B,17)`` float32 (camera frame). Output: ``(B,2)`` log-probabilities, class 1 =
overconfident, class 0 = confident.

Normalisation (inside the model so a checkpoint is self-contained): points are multiplied by
``point_scale`` (1/m; 20 maps the +-5 cm gripper region to +-1); the depth crop becomes two
channels, ``(depth_mm / 1000 - grasp_z_m) * depth_scale`` on valid pixels (0 elsewhere) and the
validity mask, where ``grasp_z_m`` is the grasp centre's camera-frame depth (``grasp[:, 15]``).

Layers (channel counts times ``width``; 1x1 convolutions over points are Dense layers):
- point branch (DenseFusion PoseNetFeat): conv1 3->64, conv2 64->128, ReLU;
- depth branch (RGBD2Normal-style U-Net): encoder blocks [3x3 conv, InstanceNorm, ReLU] x 2
  with 64/128/256/256 channels and 2x2 max-pooling between them, decoder with bilinear
  upsampling, skip concatenation and the same blocks (128/64/64), a final 1x1 conv -> 32
  per-pixel features;
- fusion: pixel features gathered at ``choose`` (-1 -> zeros); e_conv1 32->64 with conv1
  (pointfeat_1, 128), e_conv2 64->128 with conv2 (pointfeat_2, 256); conv5 256->512,
  conv6 512->1024; average over valid points -> global feature, repeated and concatenated
  -> 1408 per point;
- head: per-point 1x1 convs 1408->640->256->128 (ReLU), masked average over points, a linear
  layer -> 2 logits -> log-softmax.
- ``grasp_geometry`` (off in the paper presets): the gripper's opening width and depth
  (``grasp[:, 1]``, ``grasp[:, 3]``, times ``point_scale``) are appended to every point's
  1408 features (-> 1410). The points alone do not say where the fingers are; with it the
  head can tell points inside the finger volumes (collision) or no points between them.
- ``score_input`` (off in the paper presets): the estimator's own score (``grasp[:, 0]``) is
  appended to every point's features as well (-> +1). The paper's supervisor judges the crop
  alone; with the score it can also learn how far to trust the estimator's confidence.
``mode``: ``fused`` (all), ``points`` (no depth branch), ``depth`` (no point coordinates: the
depth features gathered at ``choose`` go through the same fusion and head).
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

MODES = ("fused", "points", "depth")
GRASP_Z_INDEX = 15  # grasp array [score, width, height, depth, R(9), t(3), id]: t_z


def scaled(channels: int, width: float) -> int:
    """Channel count times the width multiplier, at least 1."""
    return max(1, int(round(channels * width)))


def masked_mean(x, mask):
    """Mean over axis 1 of x (B,P,C) where mask (B,P) holds; zeros if none -> (B,C)."""
    m = mask.astype(x.dtype)[..., None]
    return jnp.sum(x * m, axis=1) / jnp.maximum(jnp.sum(m, axis=1), 1.0)


def example_dropout(x, rate: float, rng, rows):
    """Inverted dropout of x (B,C) with one key per example: ``fold_in(rng, rows[i])``.

    rows: (B,) int, each example's row in the *global* batch. A mask drawn for the whole
    (B,C) array from one key depends on the array's shape, so a data-parallel step (pmap: each
    device sees B/n rows) would drop other units than the same step on the global batch (jit);
    keyed by the global row, every example gets the same mask under either.
    """
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(rng, jnp.asarray(rows, jnp.uint32))
    keep = jax.vmap(lambda k: jax.random.bernoulli(k, 1.0 - rate, x.shape[1:]))(keys)
    return jnp.where(keep, x / (1.0 - rate), jnp.zeros_like(x))


def gather_pixels(feature_map, choose):
    """Per-point pixel features: feature_map (B,S,S,C), choose (B,P) flat index (-1 none) -> (B,P,C)."""
    b, h, w, c = feature_map.shape
    flat = feature_map.reshape(b, h * w, c)
    idx = jnp.clip(choose, 0, h * w - 1)
    out = jnp.take_along_axis(flat, idx[..., None], axis=1)
    return jnp.where((choose >= 0)[..., None], out, 0.0)


def depth_input(depth_mm, grasp, depth_scale: float):
    """(B,S,S) millimetres + (B,17) grasps -> (B,S,S,2) float32: depth relative to the grasp centre, validity."""
    depth_m = jnp.asarray(depth_mm, jnp.float32) * 1e-3
    valid = depth_m > 0
    z = grasp[:, GRASP_Z_INDEX][:, None, None]
    rel = jnp.where(valid, (depth_m - z) * depth_scale, 0.0)
    return jnp.stack([rel, valid.astype(depth_m.dtype)], axis=-1)


class ConvBlock(nn.Module):
    """[3x3 conv, InstanceNorm, ReLU] x 2.

    The convolutions have no bias: InstanceNorm subtracts the per-channel mean right after, so
    a bias would get an exactly-zero gradient, and Adam would move it by float noise alone.
    """
    features: int

    @nn.compact
    def __call__(self, x):
        for i in range(2):
            x = nn.Conv(self.features, (3, 3), padding="SAME", use_bias=False, name=f"conv{i}")(x)
            x = nn.InstanceNorm(epsilon=1e-5, name=f"norm{i}")(x)
            x = nn.relu(x)
        return x


class DepthUNet(nn.Module):
    """U-Net on the depth crop: (B,S,S,Cin) -> (B,S,S,out_features); any S (upsampling resizes to each skip)."""
    encoder: Sequence[int] = (64, 128, 256, 256)
    decoder: Sequence[int] = (128, 64, 64)
    out_features: int = 32

    @nn.compact
    def __call__(self, x):
        skips = []
        for i, c in enumerate(self.encoder):
            if i:
                x = nn.max_pool(x, (2, 2), strides=(2, 2))
            x = ConvBlock(c, name=f"enc{i}")(x)
            skips.append(x)
        for i, c in enumerate(self.decoder):
            skip = skips[-2 - i]
            b, h, w, _ = skip.shape
            x = jax.image.resize(x, (b, h, w, x.shape[-1]), method="bilinear")
            x = ConvBlock(c, name=f"dec{i}")(jnp.concatenate([x, skip], axis=-1))
        return nn.Conv(self.out_features, (1, 1), name="out")(x)


class Supervisor(nn.Module):
    """Overconfidence classifier; ``__call__(batch) -> (B,2)`` log-probabilities (see module doc)."""
    mode: str = "fused"
    width: float = 1.0
    point_scale: float = 20.0
    depth_scale: float = 20.0
    unet_encoder: Sequence[int] = (64, 128, 256, 256)
    unet_decoder: Sequence[int] = (128, 64, 64)
    pixel_features: int = 32
    head: Sequence[int] = (640, 256, 128)
    dropout: float = 0.0
    grasp_geometry: bool = False
    score_input: bool = False

    @nn.compact
    def __call__(self, batch, *, train: bool = False):
        if self.mode not in MODES:
            raise ValueError(f"Supervisor.mode={self.mode!r}: expected one of {MODES}")
        s = lambda c: scaled(c, self.width)  # noqa: E731
        dense = lambda c, name: nn.Dense(s(c), name=name)  # noqa: E731
        points = jnp.asarray(batch["points"], jnp.float32) * self.point_scale
        choose = jnp.asarray(batch["choose"], jnp.int32)
        mask = jnp.asarray(batch["mask"], bool)

        feats_1, feats_2 = [], []
        if self.mode in ("fused", "points"):
            x1 = nn.relu(dense(64, "conv1")(points))
            x2 = nn.relu(dense(128, "conv2")(x1))
            feats_1.append(x1)
            feats_2.append(x2)
        if self.mode in ("fused", "depth"):
            image = depth_input(batch["depth"],
                                jnp.asarray(batch["grasp"], jnp.float32), self.depth_scale)
            pixel = DepthUNet(tuple(s(c) for c in self.unet_encoder), tuple(s(c) for c in self.unet_decoder),
                              s(self.pixel_features), name="depth_unet")(image)
            emb = gather_pixels(pixel, choose)
            e1 = nn.relu(dense(64, "e_conv1")(emb))
            e2 = nn.relu(dense(128, "e_conv2")(e1))
            feats_1.append(e1)
            feats_2.append(e2)
            if self.mode == "depth":
                mask = mask & (choose >= 0)
        pointfeat_1 = jnp.concatenate(feats_1, axis=-1)
        pointfeat_2 = jnp.concatenate(feats_2, axis=-1)
        x = nn.relu(dense(512, "conv5")(pointfeat_2))
        x = nn.relu(dense(1024, "conv6")(x))
        global_feat = masked_mean(x, mask)
        rep = jnp.broadcast_to(global_feat[:, None, :], x.shape[:2] + global_feat.shape[-1:])
        parts = [pointfeat_1, pointfeat_2, rep]
        if self.grasp_geometry:
            g = jnp.asarray(batch["grasp"], jnp.float32)[:, (1, 3)] * self.point_scale  # width, depth
            parts.append(jnp.broadcast_to(g[:, None, :], x.shape[:2] + (2,)))
        if self.score_input:
            sc = jnp.asarray(batch["grasp"], jnp.float32)[:, :1]  # the estimator's score in [0, 1]
            parts.append(jnp.broadcast_to(sc[:, None, :], x.shape[:2] + (1,)))
        x = jnp.concatenate(parts, axis=-1)
        for i, c in enumerate(self.head):
            x = nn.relu(dense(c, f"head{i}")(x))
        x = masked_mean(x, mask)
        if self.dropout > 0 and train:
            rows = batch["row"] if "row" in batch else jnp.arange(x.shape[0])
            x = example_dropout(x, self.dropout, self.make_rng("dropout"), rows)
        logits = nn.Dense(2, name="out")(x)
        return jax.nn.log_softmax(logits, axis=-1)


def from_config(model_cfg) -> Supervisor:
    """Builds the Supervisor from ``cfg.model`` (mode, width, scales, channel lists, dropout)."""
    return Supervisor(mode=model_cfg.mode, width=float(model_cfg.width),
                      point_scale=float(model_cfg.point_scale), depth_scale=float(model_cfg.depth_scale),
                      unet_encoder=tuple(model_cfg.unet_encoder), unet_decoder=tuple(model_cfg.unet_decoder),
                      pixel_features=int(model_cfg.pixel_features), head=tuple(model_cfg.head),
                      dropout=float(model_cfg.dropout),
                      grasp_geometry=bool(model_cfg.get("grasp_geometry", False)),
                      score_input=bool(model_cfg.get("score_input", False)))


def dummy_batch(batch_size: int, num_points: int, crop_size: int) -> dict:
    """Zero inputs of the right shapes/dtypes (for init and eval_shape)."""
    return {"points": jnp.zeros((batch_size, num_points, 3), jnp.float32),
            "mask": jnp.ones((batch_size, num_points), bool),
            "choose": jnp.zeros((batch_size, num_points), jnp.int32),
            "depth": jnp.zeros((batch_size, crop_size, crop_size), jnp.uint16),
            "grasp": jnp.zeros((batch_size, 17), jnp.float32)}


def init_params(model: Supervisor, seed: int, num_points: int, crop_size: int) -> dict:
    """Initial parameters drawn with NumPy, in the distributions of flax's defaults.

    Kernels: LeCun normal (truncated to +-2 std, variance 1/fan_in, fan_in = all axes but the
    last), biases 0, InstanceNorm scales 1. Same as ``model.init`` in distribution, but XLA on
    CPU spends ~1 s compiling the random-bit generation of every few kernels, which made a
    tiny model take 20+ s to initialise; this takes milliseconds. Deterministic in ``seed``.
    """
    shapes = jax.eval_shape(model.init, jax.random.PRNGKey(0), dummy_batch(1, num_points, crop_size))["params"]
    leaves, treedef = jax.tree_util.tree_flatten_with_path(shapes)
    out = []
    for i, (path, leaf) in enumerate(leaves):
        name = getattr(path[-1], "key", str(path[-1]))
        shape = tuple(leaf.shape)
        if name == "kernel":
            rng = np.random.default_rng([int(seed), i])
            fan_in = int(np.prod(shape[:-1]))
            # truncated standard normal on [-2, 2] has std 0.87962566; rescale to variance 1/fan_in
            z = rng.standard_normal(shape)
            while np.any(bad := np.abs(z) > 2):
                z[bad] = rng.standard_normal(int(bad.sum()))
            value = z * (np.sqrt(1.0 / fan_in) / 0.87962566103423978)
        elif name == "scale":
            value = np.ones(shape)
        else:
            value = np.zeros(shape)
        out.append(jnp.asarray(value, leaf.dtype))
    return jax.tree_util.tree_unflatten(treedef, out)


def parameter_count(params) -> int:
    """Number of scalars in a params pytree."""
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(params)))


def load(model_cfg, seed: int, num_points: int, crop_size: int):
    """(model, params) freshly initialised for inputs of ``num_points`` and ``crop_size``."""
    model = from_config(model_cfg)
    return model, init_params(model, seed, num_points, crop_size)
