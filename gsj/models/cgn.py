"""Contact-GraspNet (the cgn-pytorch 0.4.3 network) in Flax linen: inference and training mode.

The network, read from cgn-pytorch's ``contact_graspnet.py`` / ``pointnet2.py`` and its
``checkpoints/config.yaml`` (``model`` section), on one point cloud (N, 3) centred by its mean:

1. Three multi-scale set-abstraction levels (centres 2048 / 512 / 128 by farthest point
   sampling; three radii each). Each scale is torch_geometric's ``PointNetConv`` as cgn calls
   it: message ``MLP([x_j, pos_j - pos_i])`` max-aggregated over the first 64 source points by
   index in the ball (``ops.ball_query``). ``PointNetConv`` adds self loops AFTER removing the
   edges j == i, with ``num_nodes = min(#sources, #centres)``: centre i therefore always
   aggregates from SOURCE POINT i (index i of the input, not the centre itself) and never from
   a ball member whose index happens to equal i twice. This quirk is copied (``self_loop='cgn'``;
   ``'centre'``, gsj cgn-train's default, aggregates the centre's own point once instead: with the
   quirk the features depend on the points' order, the per-cloud BatchNorm statistics of
   training vary 10-60% between orderings of one cloud, and the network with running statistics
   at inference no longer finds what it learned). MLP layer = Linear,
   ReLU, BatchNorm (in that order). The level's output is the scales' features concatenated.
2. The final set abstraction, an MLP 640-256-512-1024 on the 128 centre features: computed
   (its weights are in the checkpoint) but unused by the rest of the network, as in cgn.
3. Feature propagation with k = 3 inverse-distance interpolation: 128 -> 128 (onto itself),
   -> 512, -> 2048 centres, each concatenated with the skip features then an MLP.
4. Four heads on [xyz, features] (131): Conv1d-BN-Dropout-Conv1d: confidence logit, z1
   (baseline), z2 (approach), width. z1 normalised, z2 orthogonalised to z1 and normalised,
   width clamped to [width_min, gripper_width / 2] (with ``width_bins``, NVlabs' width
   classification, the width head gives one logit per bin, ``width_logits``, and the width is
   the most likely bin's value; width_min None = cgn-pytorch's
   -gripper_width; with the inference default width 0.08: at most 0.04 m); the grasp pose
   (cgn's 4x4, columns baseline, approach x baseline, approach;
   translation contact - gripper_depth * approach + width / 2 * baseline) uses the clamped
   width, without its gradient (the ADD-S loss does not train the width); the returned width
   is relu(clamped).

Training mode (``train=True``, for ``gsj cgn-train``): BatchNorm normalises with the batch
statistics of this cloud (the SA messages' statistics over the valid ball members only, as
torch_geometric's edge-wise MLP sees them) and updates the mutable ``batch_stats`` (torch's
momentum 0.1); the heads' dropout (cgn-pytorch's ``ps``: drop 0.5, 0.7, 0.7, 0 of the
confidence, z1, z2, width heads) draws from the ``dropout`` rng. The extra output
``width_raw`` is the width head before the clamp (the regression target of the width loss).
``train=False`` (the default) is the inference network above, unchanged.

Some BatchNorm channels have a running variance near 0 (down to 6e-45 in the checkpoint), so
activations can be huge on some inputs: everything runs in float32, compare with relative
tolerances.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from gsj.models import cgn_ops as ops

BN_EPS = 1e-5  # torch BatchNorm1d default
# Full float32 matmuls (no TF32 / bf16 passes on accelerators): near-zero BatchNorm variances
# amplify rounding errors by orders of magnitude. Free on CPU.
PRECISION = jax.lax.Precision.HIGHEST


@dataclass(frozen=True)
class CgnConfig:
    """The network's shape (the ``model`` section of cgn-pytorch's config.yaml)."""
    radii: tuple = ((0.02, 0.04, 0.08), (0.04, 0.08, 0.16), (0.08, 0.16, 0.32))
    centers: tuple = (2048, 512, 128)
    mlps: tuple = (((32, 32, 64), (64, 64, 128), (64, 96, 128)),
                   ((64, 64, 128), (128, 128, 256), (128, 128, 256)),
                   ((64, 64, 128), (128, 128, 256), (128, 128, 256)))
    sa_final: tuple = (640, 256, 512, 1024)
    fp_k: tuple = (3, 3, 3)
    fp_mlps: tuple = ((256, 256), (256, 128), (128, 128, 128))
    head_hidden: int = 128
    out_dims: tuple = (1, 3, 3, 1)
    max_neighbours: int = 64
    gripper_depth: float = 0.1034
    gripper_width: float = 0.08
    # The pose's width clamp floor: None = cgn-pytorch's -gripper_width. A negative width with a
    # flipped baseline gives the same pose (the symmetric gripper of the ADD-S loss), so a net
    # trained with that floor may learn either sign; gsj cgn-train trains with 0.
    width_min: float | None = None
    # Metres per unit of the width head's output (cgn-pytorch: 1, a regression in metres from
    # unit-variance features; its outputs start ~0.5 m off and Adam's steps jitter them by cm).
    # gsj cgn-train predicts in cm (0.01); the imported head is rescaled to keep its function.
    width_scale: float = 1.0
    # Each centre's self loop: 'cgn' = cgn-pytorch's quirk (centre i also aggregates SOURCE point
    # i, an arbitrary point of the cloud: features depend on the input order); 'centre' = its own
    # point, once (what PointNetConv's self loops mean when the centres are source points).
    self_loop: str = "cgn"
    # NVlabs Contact-GraspNet's width classification (config.yaml DATA.labels.offset_bins, MODEL.bin_offsets):
    # the bin EDGES in metres, increasing; the width head then outputs len - 1 logits and the width
    # is the value of the most likely bin (``width_bin_values``), which carries no gradient.
    # () = cgn-pytorch's one regression output (the imported network).
    width_bins: tuple = ()
    # Pose hypotheses per centre (gsj, not NVlabs): each head outputs this many (confidence, z1,
    # z2, width) per centre and every output row below is one (centre, hypothesis), row
    # m * hypotheses + h, so the estimator and the losses see hypotheses x centres grasps. 1 = the
    # network as NVlabs and cgn-pytorch built it. A centre's good grasps differ by ~35 degrees of
    # approach; one regressed pose per centre keeps one of them (issue 27's one-view fit).
    hypotheses: int = 1

    @staticmethod
    def from_yaml_dict(d: dict, **overrides) -> "CgnConfig":
        """From the parsed config.yaml (``{'model': {...}, ...}``)."""
        m = d["model"]

        def tup(x):
            return tuple(tup(v) for v in x) if isinstance(x, (list, tuple)) else x
        kw = dict(radii=tup(m["sa"]["radii"]), centers=tup(m["sa"]["centers"]), mlps=tup(m["sa"]["mlps"]),
                  sa_final=tup(m["sa_final"]["mlp"]), fp_k=tup(m["fp"]["klist"]),
                  fp_mlps=tup(m["fp"]["nnlist"]), head_hidden=int(m["multi"]["pointnet_out_dim"]),
                  out_dims=tup(m["multi"]["out_dims"]))
        kw.update(overrides)
        return CgnConfig(**kw)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


# NVlabs config.yaml DATA.labels.offset_bins: 10 bins of the Panda's 8 cm opening.
NVLABS_WIDTH_BINS = (0.0, 0.00794435329, 0.0158887021, 0.0238330509, 0.0317773996, 0.0397217484, 0.0476660972,
                     0.055610446, 0.0635547948, 0.0714991435, 0.08)


def width_bin_values(edges) -> np.ndarray:
    """The width each bin stands for (NVlabs ``get_bin_vals``, TEST.bin_vals 'max'): the bins'
    midpoints, the last bin its upper edge (it also holds the widths beyond the edges:
    ``width_bin_index``). edges (B + 1,) -> (B,) float32."""
    e = np.asarray(edges, np.float64)
    v = 0.5 * (e[1:] + e[:-1])
    v[-1] = e[-1]
    return v.astype(np.float32)


def width_bin_index(width, edges):
    """The bin of each width (NumPy or JAX arrays): bin b holds edges[b] <= w < edges[b + 1]
    (NVlabs ``multi_bin_labels``); widths below the first edge go to bin 0, widths at or beyond the
    last edge to the last bin (NVlabs leaves those unlabelled; gsj's grasps open to 0.1 m)."""
    xp = jnp if isinstance(width, jax.Array) else np
    e = xp.asarray(np.asarray(edges, np.float32)[1:-1])
    return xp.sum(xp.asarray(width)[..., None] >= e, axis=-1).astype(xp.int32)


BN_MOMENTUM = 0.9  # flax's decay of the running statistics = 1 - torch's momentum 0.1
HEAD_DROPOUT = (0.5, 0.7, 0.7, 0.0)  # cgn-pytorch config.yaml multi.ps: drop rates of the 4 heads


class SharedMLP(nn.Module):
    """cgn's ``MLP``: per layer Linear -> ReLU -> BatchNorm (running statistics; batch statistics
    over the entries where ``mask`` (broadcastable, ..., 1) is True when ``train``)."""
    features: Sequence[int]

    @nn.compact
    def __call__(self, x, train: bool = False, mask=None):
        for i, f in enumerate(self.features):
            x = nn.Dense(f, precision=PRECISION, name=f"lin_{i}")(x)
            x = nn.relu(x)
            bn = nn.BatchNorm(use_running_average=not train, momentum=BN_MOMENTUM, epsilon=BN_EPS, name=f"bn_{i}")
            x = bn(x, mask=mask) if train else bn(x)
        return x


def point_conv_max(mlp, x_src, pos_src, pos_centres, idx, valid, train: bool = False, centre_idx=None):
    """PointNetConv(max) as cgn calls it, with its self-loop quirk (see the module docstring).

    x_src (N, C) or None, pos_src (N, 3), pos_centres (M, 3), idx/valid (M, K) from the ball
    query -> (M, F). ``train``: BatchNorm statistics over the valid messages only.
    ``centre_idx`` (M,): the centres' own indices in the sources; given, centre i's self loop is
    its own point (CgnConfig.self_loop 'centre') instead of source point i (the quirk).
    """
    m = pos_centres.shape[0]
    self_idx = jnp.arange(m, dtype=jnp.int32) if centre_idx is None else jnp.asarray(centre_idx, jnp.int32)
    # remove_self_loops (j == i), then add_self_loops: every centre i gets source point i.
    valid = valid & (idx != self_idx[:, None])
    idx = jnp.concatenate([idx, self_idx[:, None]], axis=1)
    valid = jnp.concatenate([valid, jnp.ones((m, 1), bool)], axis=1)
    safe = jnp.where(valid, idx, 0)
    msg = pos_src[safe] - pos_centres[:, None, :]
    if x_src is not None:
        msg = jnp.concatenate([x_src[safe], msg], axis=-1)
    h = mlp(msg, train=True, mask=valid[..., None]) if train else mlp(msg)
    return jnp.max(jnp.where(valid[..., None], h, -jnp.inf), axis=1)


def group_points(points, cfg: CgnConfig, start: int = 0):
    """The geometry-only part: FPS centres and ball neighbourhoods of every level.

    points (N, 3) float32 -> list per level of dict(idx (M,) centre indices into that level's
    sources, nbrs: tuple per radius of (idx (M, K), valid (M, K))). Level 0 samples the input
    (cgn's inference calls fps with ratio centers[0] / N); the others sample the previous
    level's centres. ``start``: the FPS start index of every level.
    """
    levels = []
    src = points
    for centers, radii in zip(cfg.centers, cfg.radii):
        idx = ops.farthest_point_sampling(src, int(centers), start)
        nbrs = ops.ball_query(src, src[idx], tuple(float(r) for r in radii), cfg.max_neighbours)
        levels.append(dict(idx=idx, nbrs=nbrs))
        src = src[idx]
    return levels


class ContactGraspNet(nn.Module):
    """The network on one centred cloud; ``__call__(points, groups)`` -> dict of outputs.

    points (N, 3) float32; groups from ``group_points(points, cfg)``. Outputs (M = centers[0] x
    cfg.hypotheses rows, centre-major: row m * hypotheses + h is centre m's hypothesis h):
    contacts (M, 3), fps_index (M,) their indices in points, logits (M,), width (M,) relu(clamped), width_clamped (M,),
    width_raw (M,) the head before the clamp, baseline (M, 3),
    approach (M, 3), pose (M, 4, 4) cgn's grasp pose, sa_final (centers[-1], 1024) (unused by cgn).
    """
    cfg: CgnConfig = field(default_factory=CgnConfig)
    head_dropout: tuple = HEAD_DROPOUT

    @nn.compact
    def __call__(self, points, groups, train: bool = False):
        cfg = self.cfg
        x, pos = None, jnp.asarray(points, jnp.float32)
        skips = []
        for lvl, (g, mlps) in enumerate(zip(groups, cfg.mlps)):
            centres = pos[g["idx"]]
            own = g["idx"] if cfg.self_loop == "centre" else None
            feats = [point_conv_max(SharedMLP(tuple(f), name=f"sa_{lvl}_{s}"), x, pos, centres, *g["nbrs"][s],
                                    train=train, centre_idx=own)
                     for s, f in enumerate(mlps)]
            x, pos = jnp.concatenate(feats, axis=-1), centres
            skips.append((x, pos))
        sa_final = SharedMLP(tuple(cfg.sa_final[1:]), name="sa_final")(x, train=train)
        # Feature propagation: from the last level onto itself, then onto each earlier level.
        targets = skips[::-1]
        for i, ((x_skip, pos_skip), f, k) in enumerate(zip(targets, cfg.fp_mlps, cfg.fp_k)):
            x = ops.knn_interpolate(x, pos, pos_skip, k=int(k))
            x = jnp.concatenate([x, x_skip], axis=-1)
            x = SharedMLP(tuple(f), name=f"fp_{i}")(x, train=train)
            pos = pos_skip
        feat = jnp.concatenate([pos, x], axis=-1)
        outs = []
        dims = list(cfg.out_dims)
        if cfg.width_bins:
            dims[3] = len(cfg.width_bins) - 1
        nh = int(cfg.hypotheses)
        for h, d in enumerate(dims):
            y = nn.Dense(cfg.head_hidden, precision=PRECISION, name=f"head_{h}_conv_0")(feat)
            y = nn.BatchNorm(use_running_average=not train, momentum=BN_MOMENTUM, epsilon=BN_EPS,
                             name=f"head_{h}_bn")(y)
            if train and float(self.head_dropout[h]) > 0:   # identity at inference
                y = nn.Dropout(float(self.head_dropout[h]), deterministic=False)(y)
            y = nn.Dense(int(d) * nh, precision=PRECISION, name=f"head_{h}_conv_1")(y)
            outs.append(y.reshape(y.shape[0] * nh, int(d)))   # (M, H * d) -> (M * H, d), centre-major
        logits, z1, z2, w = outs
        fps_index = groups[0]["idx"]
        if nh > 1:
            pos, fps_index = jnp.repeat(pos, nh, axis=0), jnp.repeat(fps_index, nh, axis=0)
        extra = {}
        if cfg.width_bins:   # the value of the most likely bin: no gradient reaches the width head
            extra["width_logits"] = w
            w = jnp.asarray(width_bin_values(cfg.width_bins))[jnp.argmax(w, axis=-1)][:, None]
        else:
            w = w * cfg.width_scale
        w_raw = w[:, 0]
        if train:   # a head output of exactly 0 (dropout can drop a whole hidden layer) must not give NaN
            z1 = _unit_or(z1, jnp.array([1.0, 0.0, 0.0], jnp.float32))
            z2 = z2 - jnp.sum(z1 * z2, axis=-1, keepdims=True) * z1
            z2 = _unit_or(z2, _unit_or(jnp.cross(z1, jnp.array([0.267, 0.535, 0.802], jnp.float32)),
                                       jnp.array([0.0, 0.0, 1.0], jnp.float32)))
        else:
            z1 = z1 / jnp.linalg.norm(z1, axis=-1, keepdims=True)
            z2 = z2 - jnp.sum(z1 * z2, axis=-1, keepdims=True) * z1
            z2 = z2 / jnp.linalg.norm(z2, axis=-1, keepdims=True)
        lo = -cfg.gripper_width if cfg.width_min is None else cfg.width_min
        w = jnp.clip(w[:, 0], lo, cfg.gripper_width / 2)
        # The pose's width carries no gradient: the ADD-S loss trains the contact, baseline and
        # approach, never the width (NVlabs: the width of the argmax bin; cgn-pytorch let the ADD-S
        # gradient through its regressed width).
        pose = build_6d_grasps(pos, z1, z2, jax.lax.stop_gradient(w), cfg.gripper_depth)
        return dict(contacts=pos, fps_index=fps_index, logits=logits[:, 0], width=jax.nn.relu(w), width_clamped=w,
                    width_raw=w_raw,
                    baseline=pose[:, :3, 0], approach=pose[:, :3, 2], pose=pose, sa_final=sa_final, **extra)


def _unit_or(v, fallback):
    """v / |v| (last axis), ``fallback`` where |v| is below 1e-12; finite gradients everywhere."""
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = sq > 1e-24
    return jnp.where(ok, v / jnp.sqrt(jnp.where(ok, sq, 1.0)), fallback)


def build_6d_grasps(contacts, z1, z2, w, gripper_depth):
    """cgn's ``build_6d_grasps``, vectorised: (M, 3) x3, (M,) -> (M, 4, 4) poses."""
    base = z1 / jnp.linalg.norm(z1, axis=-1, keepdims=True)
    inner = jnp.sum(base * z2, axis=-1, keepdims=True)
    approach = (z2 - inner * base) / jnp.linalg.norm(z2, axis=-1, keepdims=True)
    x = base / jnp.linalg.norm(base, axis=-1, keepdims=True)
    z = approach / jnp.linalg.norm(approach, axis=-1, keepdims=True)
    y = jnp.cross(z, x)
    y = y / jnp.linalg.norm(y, axis=-1, keepdims=True)
    t = contacts - gripper_depth * z + (w[:, None] / 2) * x
    R = jnp.stack([x, y, z], axis=-1)
    m = contacts.shape[0]
    top = jnp.concatenate([R, t[:, :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], jnp.float32), (m, 1, 4))
    return jnp.concatenate([top, bottom], axis=1)
