"""6-DOF GraspNet (Mousavian et al., ICCV 2019) in Flax linen: gripper control points, the VAE grasp
sampler, the learned grasp evaluator and the evaluator-gradient refinement, as pure functions.

Read from the paper and its two public implementations (NVlabs/6dof-graspnet, TF1;
jsll/pytorch_6dof-graspnet), rewritten for gsj's grasp frame:

- **Control points.** A grasp is represented by six points of the gripper moved by its pose
  (the paper's ``get_control_point_tensor`` / ``transform_control_points``: the hand origin twice,
  the two finger bases, the two fingertips). In graspnetAPI's grasp frame (x approach, y closing,
  z height; t the grasp point, the fingertips on the line t + depth * x) with the gripper opened to
  ``width`` (the Panda of the paper opens fully; here the gsj gripper's ``max_width``): hand origin
  ``(-depth_base - stem, 0, 0)`` (twice), finger bases ``(-depth_base, +-width/2, 0)``, fingertips
  ``(depth, +-width/2, 0)``. ``stem`` = 0.0753 m, the Panda's hand origin -> finger base distance
  in ``gripper_control_points/panda.npy``. Every grasp of one network shares one ``depth`` (the
  canonical depth; labels at other depths are shifted along x so their fingertip line stays put).
- **PointNet++ base** (the implementations' ``base_network``): set abstraction 1 (``nclusters``
  FPS centres, ball ``radius``, 64 neighbours, MLP 64-64-128), set abstraction 2 (32 centres,
  0.04 m, 128 neighbours, MLP 128-128-256), a global set abstraction (MLP 256-256-512, max over
  the 32 centres), then FC 1024-1024; every width times ``scale`` (the paper's ``model_scale``).
  Grouped messages are ``[features_j, pos_j - pos_centre]`` max-pooled over the valid ball members
  (``cgn_ops.ball_query``'s rule, the first K by index; the data pipeline shuffles the points);
  coordinates enter in units of ``INPUT_UNIT_M`` (5 cm).
  Normalisation: per-example LayerNorm in the FC layers instead of the implementations'
  BatchNorm (no batch coupling, so jit over a Mesh and pmap give the same step bit for bit-ish,
  and the estimator needs no running statistics).
- **VAE** (``GraspVAE``): the encoder sees the object cloud with the grasp's 18 control-point
  coordinates appended to every point (the PyTorch port appends the flattened 4x4 pose; the
  control points carry the same pose in the units of the loss), and once more beside the pooled
  feature before the two heads (without it the tiny test VAE collapsed its posterior: the grasp, a
  per-point constant, barely moved the pooled feature) -> mu, log-variance of a latent of
  ``latent_size`` (paper: 2; the log-variance starts at ``LOGVAR_OFFSET``); the decoder sees the cloud with z appended to every point (and z once more beside its pooled
  feature, for the same reason) -> a unit
  quaternion [w, x, y, z], a translation (the cloud's centred frame; the head's output times
  ``TRANSLATION_UNIT_M``) and a confidence logit.
- **Losses** (``vae_loss``): mean over the control points of the L1 distance (summed over xyz)
  between decoded and target control points, weighted by the confidence, minus
  ``confidence_weight`` * mean(log confidence), plus ``kl_weight`` * KL(N(mu, sigma) || N(0, I))
  (PyTorch port defaults: kl 0.01, confidence 1.0). The evaluator: binary cross entropy on its
  success logit (``evaluator_loss``).
- **Evaluator** (``GraspEvaluator``): one cloud holding the object points and the six gripper
  control points, with a fourth per-point feature 1 on object points and 0 on gripper points
  (the PyTorch port's ``merge_pc_and_gripper_pc``) -> PointNet++ -> one success logit.
  With ``frame="grasp"`` (not the paper's) the same cloud is first expressed in the grasp's frame
  (``to_grasp_frame``): the network then judges the object around a fixed gripper.
- **Refinement** (``refine``): the PyTorch port's ``improve_grasps_gradient_based``: the gradient
  of the evaluator's success probability with respect to the translation and a rotation
  increment (a rotation vector applied on the left; the port uses Euler angles), one step size
  alpha = min(max_translation / |grad_t|, 1) for both, ``steps`` times.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from gsj.models import cgn_ops

STEM_M = 0.0753          # Panda: hand origin -> finger base (panda.npy control points, z)
# The decoder's translation head is read in units of 5 cm (an object's scale): with unit-variance
# features its initial outputs are then centimetres from the cloud's centre, not metres.
TRANSLATION_UNIT_M = 0.05
# Coordinates enter the networks in the same unit (positions, offsets within a ball, control
# points): without BatchNorm to rescale them, metres (a few cm across an object) give activations
# so small that the VAE's encoder ignores the grasp (posterior collapse, measured on the box test).
INPUT_UNIT_M = 0.05
# The encoder's log-variance starts here (a bias of -4: sigma 0.14), so the decoder first sees
# latents that tell the grasps apart; from sigma 1 it learns to ignore z before the encoder learns
# to use it (posterior collapse on the box test at every KL weight tried, 1e-4 to 1e-2).
LOGVAR_OFFSET = -4.0
NUM_CONTROL_POINTS = 6
FRAMES = ("object", "grasp")     # the evaluator's cloud (G6dConfig.frame)
PRECISION = jax.lax.Precision.HIGHEST


# ----------------------------------------------------------------------------- control points

def control_points(depth: float, width: float, depth_base: float, stem: float = STEM_M) -> np.ndarray:
    """(6, 3) float32 control points in graspnetAPI's grasp frame (module docstring): hand origin
    twice, finger base +y, finger base -y, fingertip +y, fingertip -y."""
    h = 0.5 * float(width)
    o = -float(depth_base) - float(stem)
    return np.array([[o, 0, 0], [o, 0, 0], [-depth_base, h, 0], [-depth_base, -h, 0],
                     [depth, h, 0], [depth, -h, 0]], np.float32)


def symmetric_control_points(cp):
    """The same gripper turned half a turn about its approach axis (the fingers swapped)."""
    return cp[..., jnp.array([0, 1, 3, 2, 5, 4]), :]


def transform_control_points(R, t, cp):
    """R (..., 3, 3), t (..., 3), cp (6, 3) -> (..., 6, 3): R @ cp_k + t."""
    return jnp.einsum("...ij,kj->...ki", R, cp, precision=PRECISION) + t[..., None, :]


def quaternion_to_matrix(q):
    """(..., 4) [w, x, y, z] (normalised here) -> (..., 3, 3)."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def rotation_from_vector(w):
    """Rodrigues: rotation vectors (..., 3) -> (..., 3, 3); finite gradients at 0."""
    th2 = jnp.sum(w * w, axis=-1)[..., None, None]
    small = th2 < 1e-12
    th2s = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(th2s)
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / th2s)
    zero = jnp.zeros_like(w[..., 0])
    K = jnp.stack([jnp.stack([zero, -w[..., 2], w[..., 1]], -1),
                   jnp.stack([w[..., 2], zero, -w[..., 0]], -1),
                   jnp.stack([-w[..., 1], w[..., 0], zero], -1)], -2)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=w.dtype), K.shape)
    return eye + a * K + b * jnp.einsum("...ij,...jk->...ik", K, K, precision=PRECISION)


# ----------------------------------------------------------------------------- PointNet++

@dataclass(frozen=True)
class G6dConfig:
    """Network sizes (the implementations' ``base_network`` with ``model_scale``) and the gripper."""
    num_points: int = 1024          # object points per cloud (the PyTorch port's npoints)
    nclusters: int = 128            # SA1 centres (pointnet_nclusters)
    radius: float = 0.02            # SA1 ball (pointnet_radius)
    nsample: int = 64
    nclusters2: int = 32
    radius2: float = 0.04
    nsample2: int = 128
    scale: float = 1.0              # model_scale: every width below times this
    sa1: tuple = (64, 64, 128)
    sa2: tuple = (128, 128, 256)
    sa3: tuple = (256, 256, 512)
    fc: int = 1024
    latent_size: int = 2
    # the evaluator's cloud: "object" (the paper's: object points + posed control points) or "grasp"
    # (the same cloud seen from the grasp: see to_grasp_frame)
    frame: str = "object"
    # the gripper (gsj's graspnetAPI gripper; see control_points)
    depth: float = 0.02             # canonical grasp depth (metres) of every grasp of the network
    width: float = 0.1              # the opening of the control points (the gripper's max width)
    depth_base: float = 0.02
    stem: float = STEM_M

    def widths(self, layers) -> tuple:
        return tuple(max(1, int(round(f * self.scale))) for f in layers)

    def control_points(self) -> np.ndarray:
        return control_points(self.depth, self.width, self.depth_base, self.stem)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in
                ((k, getattr(self, k)) for k in self.__dataclass_fields__)}

    @staticmethod
    def from_dict(d: dict) -> "G6dConfig":
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in G6dConfig.__dataclass_fields__}
        return G6dConfig(**kw)


class PointMLP(nn.Module):
    """Shared per-point MLP: Dense -> ReLU per layer (pointnet2's 1x1 convolutions)."""
    features: Sequence[int]

    @nn.compact
    def __call__(self, x):
        for i, f in enumerate(self.features):
            x = nn.relu(nn.Dense(int(f), precision=PRECISION, name=f"lin_{i}")(x))
        return x


def group(pos, num_centres: int, radius: float, nsample: int):
    """FPS centres (M,) and the first ``nsample`` points by index within ``radius`` of each:
    (centre idx (M,), idx (M, K), valid (M, K)). Geometry only: no gradient flows through it."""
    pos = jax.lax.stop_gradient(pos)
    n = pos.shape[0]
    m = min(int(num_centres), n)
    k = min(int(nsample), n)
    idx = cgn_ops.farthest_point_sampling(pos, m, 0)
    d2 = cgn_ops.pairwise_sq_dists(pos[idx], pos)                       # (M, N)
    # cgn_ops.ball_query's rule (the first k by index with d^2 < r^2) by one top_k on the index,
    # pushed past n outside the ball: cheaper to compile for the small clouds of this network.
    j = jnp.arange(n, dtype=jnp.int32)
    key = jnp.where(d2 < float(radius) ** 2, j[None, :], n + j[None, :])
    neg, _ = jax.lax.top_k(-key, k)
    first = -neg
    valid = first < n
    return idx, jnp.where(valid, first, n), valid


def set_abstraction(mlp, pos, feats, centre_idx, nb, valid):
    """Max over the valid ball members of mlp([feats_j, pos_j - pos_c]) -> (M, F)."""
    safe = jnp.where(valid, nb, 0)
    centres = pos[centre_idx]
    msg = (pos[safe] - centres[:, None, :]) / INPUT_UNIT_M
    if feats is not None:
        msg = jnp.concatenate([feats[safe], msg], axis=-1)
    h = mlp(msg)
    return jnp.max(jnp.where(valid[..., None], h, -jnp.inf), axis=1), centres


class PointNet2(nn.Module):
    """The base network on one cloud: pos (N, 3), feats (N, C) -> (fc * scale,) feature."""
    cfg: G6dConfig = field(default_factory=G6dConfig)

    @nn.compact
    def __call__(self, pos, feats):
        c = self.cfg
        i1, nb1, v1 = group(pos, c.nclusters, c.radius, c.nsample)
        x1, p1 = set_abstraction(PointMLP(c.widths(c.sa1), name="sa1"), pos, feats, i1, nb1, v1)
        i2, nb2, v2 = group(p1, c.nclusters2, c.radius2, c.nsample2)
        x2, p2 = set_abstraction(PointMLP(c.widths(c.sa2), name="sa2"), p1, x1, i2, nb2, v2)
        x3 = jnp.max(PointMLP(c.widths(c.sa3), name="sa3")(jnp.concatenate([x2, p2 / INPUT_UNIT_M], axis=-1)), axis=0)
        f = c.widths((c.fc,))[0]
        for i in range(2):
            x3 = nn.Dense(f, precision=PRECISION, name=f"fc_{i}")(x3)
            x3 = nn.relu(nn.LayerNorm(name=f"ln_{i}")(x3))
        return x3


class GraspVAE(nn.Module):
    """The VAE grasp sampler (module docstring). ``encode(points, cp)`` -> (mu, logvar);
    ``decode(points, z)`` -> (q (4,) unit, t (3,), confidence logit ()); ``__call__`` = both with
    the reparameterisation z = mu + eps * exp(logvar / 2)."""
    cfg: G6dConfig = field(default_factory=G6dConfig)

    def setup(self):
        c = self.cfg
        self.encoder = PointNet2(c)
        self.decoder = PointNet2(c)
        self.mu = nn.Dense(c.latent_size, precision=PRECISION)
        self.logvar = nn.Dense(c.latent_size, precision=PRECISION)
        self.q = nn.Dense(4, precision=PRECISION)
        self.t = nn.Dense(3, precision=PRECISION)
        self.confidence = nn.Dense(1, precision=PRECISION)

    def encode(self, points, cp):
        feats = jnp.concatenate([points, jnp.broadcast_to(cp.reshape(-1), (points.shape[0], cp.size))],
                                axis=-1) / INPUT_UNIT_M
        h = self.encoder(points, feats)
        # the grasp once more beside the pooled cloud feature (see the module docstring)
        h = jnp.concatenate([h, cp.reshape(-1) / INPUT_UNIT_M])
        return self.mu(h), self.logvar(h) + LOGVAR_OFFSET

    def decode(self, points, z):
        feats = jnp.concatenate([points / INPUT_UNIT_M, jnp.broadcast_to(z, (points.shape[0], z.shape[-1]))], axis=-1)
        h = jnp.concatenate([self.decoder(points, feats), z])   # z once more beside the pooled feature
        q = self.q(h)
        q = q / jnp.maximum(jnp.linalg.norm(q), 1e-12)
        return q, TRANSLATION_UNIT_M * self.t(h), self.confidence(h)[0]

    def __call__(self, points, cp, eps):
        mu, logvar = self.encode(points, cp)
        z = mu + eps * jnp.exp(0.5 * logvar)
        q, t, conf = self.decode(points, z)
        return dict(q=q, t=t, confidence_logit=conf, mu=mu, logvar=logvar)


class GraspEvaluator(nn.Module):
    """The evaluator on one object cloud (N, 3) and one grasp's control points (6, 3) -> logit ()."""
    cfg: G6dConfig = field(default_factory=G6dConfig)

    @nn.compact
    def __call__(self, points, cp):
        if self.cfg.frame == "grasp":
            points, cp = to_grasp_frame(points, cp, self.cfg.depth)
        pos = jnp.concatenate([points, cp], axis=0)
        flag = jnp.concatenate([jnp.ones((points.shape[0], 1), points.dtype), jnp.zeros((cp.shape[0], 1), points.dtype)])
        h = PointNet2(self.cfg, name="base")(pos, jnp.concatenate([pos / INPUT_UNIT_M, flag], axis=-1))
        return nn.Dense(1, precision=PRECISION, name="logit")(h)[0]


def to_grasp_frame(points, cp, depth: float):
    """The cloud (N, 3) and the posed control points (6, 3) seen from the grasp they draw: the pose
    (R, t) read off the control points (x = finger bases -> fingertips, y = the -y finger base -> the
    +y one, z = x cross y; t = the fingertips' midpoint - depth * x, ``control_points``' layout),
    then R^T (p - t) for every point. The control points come back as the canonical ones, so the
    evaluator's input no longer depends on where the grasp is, only on the object around it (the
    supervisor's and PointNetGPD's grasp-frame clouds). Differentiable in cp (refinement)."""
    tips = 0.5 * (cp[4] + cp[5])
    x = tips - 0.5 * (cp[2] + cp[3])
    x = x / jnp.maximum(jnp.linalg.norm(x), 1e-12)
    y = cp[2] - cp[3]
    y = y - jnp.dot(y, x) * x
    y = y / jnp.maximum(jnp.linalg.norm(y), 1e-12)
    R = jnp.stack([x, y, jnp.cross(x, y)], axis=-1)          # columns: the grasp's axes
    t = tips - float(depth) * x
    return (points - t) @ R, (cp - t) @ R


# ----------------------------------------------------------------------------- losses

def control_point_l1(pred_cp, gt_cp):
    """Mean over the points of the L1 distance summed over xyz: (..., 6, 3) x2 -> (...)."""
    return jnp.mean(jnp.sum(jnp.abs(pred_cp - gt_cp), axis=-1), axis=-1)


def kl_divergence(mu, logvar):
    """KL(N(mu, exp(logvar)) || N(0, I)) per example: (..., L) -> (...)."""
    return -0.5 * jnp.sum(1.0 + logvar - mu * mu - jnp.exp(logvar), axis=-1)


def vae_loss(out: dict, gt_cp, cp, *, kl_weight: float, confidence_weight: float, weight=None):
    """The VAE's loss on a batch of decoded grasps (leading axes ...) against target control
    points gt_cp (..., 6, 3); cp (6, 3) the canonical control points. ``weight`` (...) masks
    padded grasps. Returns (loss, terms)."""
    R = quaternion_to_matrix(out["q"])
    pred = transform_control_points(R, out["t"], cp)
    l1 = control_point_l1(pred, gt_cp)
    conf = jax.nn.sigmoid(out["confidence_logit"])
    logc = jax.nn.log_sigmoid(out["confidence_logit"])
    kl = kl_divergence(out["mu"], out["logvar"])
    w = jnp.ones_like(l1) if weight is None else weight.astype(l1.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    rec = jnp.sum(w * conf * l1) / n
    conf_term = -confidence_weight * jnp.sum(w * jnp.maximum(logc, jnp.log(1e-10))) / n
    kl_term = kl_weight * jnp.sum(w * kl) / n
    loss = rec + conf_term + kl_term
    return loss, dict(reconstruction=rec, confidence=conf_term, kl=kl_term,
                      l1_m=jnp.sum(w * l1) / n, mean_confidence=jnp.sum(w * conf) / n)


def evaluator_loss(logits, labels, weight=None):
    """Binary cross entropy with logits (mean over the unmasked grasps) and accuracy terms."""
    labels = labels.astype(logits.dtype)
    w = jnp.ones_like(logits) if weight is None else weight.astype(logits.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    bce = -(labels * jax.nn.log_sigmoid(logits) + (1 - labels) * jax.nn.log_sigmoid(-logits))
    pred = (logits > 0).astype(logits.dtype)
    acc = jnp.sum(w * (pred == labels)) / n
    pos = jnp.maximum(jnp.sum(w * labels), 1.0)
    neg = jnp.maximum(jnp.sum(w * (1 - labels)), 1.0)
    loss = jnp.sum(w * bce) / n
    return loss, dict(bce=loss, accuracy=acc, positive_accuracy=jnp.sum(w * labels * pred) / pos,
                      negative_accuracy=jnp.sum(w * (1 - labels) * (1 - pred)) / neg)


# ----------------------------------------------------------------------------- sampling, scoring, refinement

def sample_grasps(vae: GraspVAE, params, points, z):
    """Decoded grasps of one cloud (N, 3) for latents z (S, L): (R (S, 3, 3), t (S, 3), confidence (S,))."""
    q, t, c = jax.vmap(lambda zz: vae.apply({"params": params}, points, zz, method=GraspVAE.decode))(z)
    return quaternion_to_matrix(q), t, jax.nn.sigmoid(c)


def evaluate_grasps(evaluator: GraspEvaluator, params, points, R, t, cp):
    """Success logits (S,) of grasps (R (S, 3, 3), t (S, 3)) on one cloud (N, 3)."""
    g = transform_control_points(R, t, cp)
    return jax.vmap(lambda gg: evaluator.apply({"params": params}, points, gg))(g)


def refine(evaluator: GraspEvaluator, params, points, R, t, cp, *, steps: int, max_translation: float = 0.01):
    """Gradient refinement of grasps (R (S, 3, 3), t (S, 3)) on one cloud (module docstring).

    Returns (R, t, probabilities (steps + 1, S)): the pose after ``steps`` steps and the
    evaluator's success probability before each step and after the last."""
    def prob(w, tt, R0):
        Rw = rotation_from_vector(w) @ R0
        g = transform_control_points(Rw, tt, cp)
        return jax.nn.sigmoid(evaluator.apply({"params": params}, points, g))

    grad = jax.vmap(jax.value_and_grad(prob, argnums=(0, 1)))

    def body(carry, _):
        R_, t_ = carry
        p, (gw, gt) = grad(jnp.zeros_like(t_), t_, R_)
        norm = jnp.linalg.norm(gt, axis=-1)
        alpha = jnp.minimum(max_translation / jnp.maximum(norm, 1e-12), 1.0)[:, None]
        R_ = rotation_from_vector(alpha * gw) @ R_
        t_ = t_ + alpha * gt
        return (R_, t_), p

    (R, t), hist = jax.lax.scan(body, (R, t), None, length=int(steps))
    last = jax.vmap(prob, in_axes=(0, 0, 0))(jnp.zeros_like(t), t, R)
    return R, t, jnp.concatenate([hist, last[None]], axis=0)


def init_params(module: nn.Module, cfg: G6dConfig, seed: int = 0) -> dict:
    """Fresh parameters of a GraspVAE or GraspEvaluator: Dense kernels N(0, 1/fan_in) (LeCun
    normal), biases 0, LayerNorm scale 1 / bias 0, drawn by NumPy from ``seed`` in the sorted order
    of the parameter paths (flax's jitted initialisers take 5-10x longer to compile than a
    forward pass of these networks on CPU). Shapes from ``jax.eval_shape`` (nothing runs)."""
    shapes = jax.eval_shape(lambda: init_params_shapes(module, cfg))
    rng = np.random.default_rng([int(seed), 6])
    flat = flatten_params(shapes)
    out = {}
    for path in sorted(flat):
        sh = tuple(flat[path].shape)
        leaf = path.rsplit("/", 1)[-1]
        if leaf == "kernel":
            v = rng.standard_normal(sh) / np.sqrt(max(1, sh[0]))
        elif leaf == "scale":
            v = np.ones(sh)
        else:
            v = np.zeros(sh)
        out[path] = jnp.asarray(v, jnp.float32)
    return unflatten_params(out)


def flatten_params(tree: dict, prefix: str = "") -> dict:
    """{'a/b/kernel': array} of a nested parameter dict."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict) or hasattr(v, "items"):
            out.update(flatten_params(v, f"{prefix}{k}/"))
        else:
            out[f"{prefix}{k}"] = v
    return out


def unflatten_params(flat: dict) -> dict:
    out: dict = {}
    for path, v in flat.items():
        node = out
        parts = path.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def make_network(network: str, cfg: G6dConfig) -> nn.Module:
    """'vae' -> GraspVAE, 'evaluator' -> GraspEvaluator."""
    return GraspVAE(cfg) if network == "vae" else GraspEvaluator(cfg)


__all__ = ["G6dConfig", "GraspVAE", "GraspEvaluator", "control_points", "transform_control_points",
           "quaternion_to_matrix", "rotation_from_vector", "vae_loss", "evaluator_loss", "sample_grasps",
           "evaluate_grasps", "refine", "to_grasp_frame", "init_params", "make_network"]


# ----------------------------------------------------------------------------- the inference export

EXPORT_META = "g6d.json"
EXPORT_WEIGHTS = "weights.npz"
EXPORT_SOURCE = "gsj g6d-train"
NETWORKS = ("vae", "evaluator")


def save_export(directory, network: str, cfg: G6dConfig, params, meta: dict) -> None:
    """``directory/weights.npz`` (flat parameter paths, no pickle) + ``directory/g6d.json``
    (source, network, model sizes, ``meta``), each written to a temporary name and renamed."""
    import json
    from pathlib import Path

    from gsj import atomic
    directory = Path(directory)
    flat = {k: np.asarray(v, np.float32) for k, v in flatten_params(jax.device_get(params)).items()}
    atomic.save_npz(directory / EXPORT_WEIGHTS, **flat)
    atomic.write_text(directory / EXPORT_META, json.dumps(
        dict(meta, source=EXPORT_SOURCE, network=network, model=cfg.to_dict()), indent=1, sort_keys=True))


def load_export(directory, network: str, where: str = "checkpoint"):
    """(G6dConfig, params, meta) of a ``gsj g6d-train`` workdir of ``network``; one-line GsjError
    when it is not one, holds the other network, or its weights do not fit its recorded sizes."""
    import json
    from pathlib import Path

    from gsj.errors import GsjError
    directory = Path(directory).expanduser()
    meta_path = directory / EXPORT_META
    what = "the VAE sampler" if network == "vae" else "the grasp evaluator"
    todo = f"train it with 'gsj g6d-train --config.network={network} --workdir {directory}'"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise GsjError(f"{where}={str(directory)!r}: no readable {EXPORT_META} ({type(e).__name__}); give a "
                       f"'gsj g6d-train' workdir of {what} ({todo})") from None
    if meta.get("source") != EXPORT_SOURCE:
        raise GsjError(f"{meta_path}: not a '{EXPORT_SOURCE}' export (source {meta.get('source')!r}); {todo}")
    if meta.get("network") != network:
        raise GsjError(f"{meta_path}: holds the {meta.get('network')!r} network, {where} wants the {network!r} "
                       f"one ({what}); give the workdir of a --config.network={network} run")
    cfg = G6dConfig.from_dict(meta.get("model", {}))
    if cfg.frame not in FRAMES:
        raise GsjError(f"{meta_path}: model frame {cfg.frame!r} is none of {', '.join(FRAMES)}; {todo}")
    want = flatten_params(jax.eval_shape(lambda: init_params_shapes(make_network(network, cfg), cfg)))
    try:
        with np.load(directory / EXPORT_WEIGHTS, allow_pickle=False) as f:
            flat = {k: f[k] for k in f.files}
    except Exception as e:  # noqa: BLE001 - missing, truncated or corrupt archive
        raise GsjError(f"{directory / EXPORT_WEIGHTS}: unreadable weights ({type(e).__name__}); {todo}") from None
    bad = sorted(set(want) ^ set(flat)) or [k for k in want if tuple(want[k].shape) != tuple(flat[k].shape)]
    if bad:
        raise GsjError(f"{directory / EXPORT_WEIGHTS}: weights do not fit the {network} network of {EXPORT_META} "
                       f"(first mismatch {bad[0]}); {todo}")
    return cfg, unflatten_params({k: jnp.asarray(v) for k, v in flat.items()}), meta


def init_params_shapes(module: nn.Module, cfg: G6dConfig):
    """Parameter shapes (ShapeDtypeStructs) of ``module`` for ``cfg`` (nothing is computed)."""
    pts = jnp.zeros((int(cfg.num_points), 3), jnp.float32)
    cp = jnp.zeros((NUM_CONTROL_POINTS, 3), jnp.float32)
    key = jax.random.PRNGKey(0)
    if isinstance(module, GraspVAE):
        return module.init(key, pts, cp, jnp.zeros((cfg.latent_size,)))["params"]
    return module.init(key, pts, cp)["params"]
