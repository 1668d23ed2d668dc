"""Contact-GraspNet's training losses, per point cloud, in JAX (pure functions).

Read from NVlabs/contact_graspnet ``contact_graspnet.get_losses`` / ``tf_train_ops`` and its
``config.yaml``, and cgn-pytorch 0.4.3's ``pose_loss`` / ``goal_loss`` and config ``loss``
section. All terms live at the M prediction points (the network's FPS centres):

1. **confidence**: sigmoid cross-entropy of every point's logit against its contact label,
   averaged over the ``topk`` largest (512 in both configs): hard-negative mining.
2. **ADD-S** (CGN's ``adds_loss``, prediction -> ground truth): per prediction, the distance
   ``sqrt(sum over the 5 x 3 coordinates of (P(pred) - P(gt))^2)`` of the Panda's 5 control
   points (``PANDA_CONTROL_POINTS``) to the nearest positive grasp, or to its symmetric gripper
   (fingers swapped), whichever is nearer; times the predicted confidence sigmoid(logit);
   mean over the M points; zero for a view without positives. The positives (``adds_gt``):
   ``'points'``, CGN's rule, are the label grasps of the positive prediction points (each
   point's nearest good contact's baseline, approach and width, built at the point as the
   network builds its own); ``'view'`` takes the view's good grasps themselves.
3. **width** (adapted): CGN's paper network classifies the width into 10 bins (sigmoid
   cross-entropy); the gsj network is cgn-pytorch's, whose width head is one regression
   output, so this is the squared error of the raw (unclamped) head against the label width on
   the positive points, summed and divided by max(#positives, 1) (CGN's own non-binned branch;
   cgn-pytorch uses an MSE too), the error measured in ``width_unit`` metres (1: metres, as
   cgn-pytorch; gsj cgn-train: 0.01, centimetres, else a 2 cm error costs 4e-4 beside a
   confidence loss near 1 and the widths are not learned). The clamp of the pose's width stays
   in the ADD-S term.
4. **baseline / approach**: 1 - cosine on the positives / max(#positives, 1); the approach label
   is first orthogonalised to the predicted baseline (CGN). Weight 0 in both configs (defaults).

``total = conf * w_conf + adds * w_adds + width * w_width + baseline * w_base + approach * w_appr``
with CGN's weights 1, 10, 1, 0, 0 by default.

How it scales: the nearest positive is found by one (M, 2G) matmul of the flattened 15-float
control-point vectors (|p|^2 + |g|^2 - 2 p.g), then the distance to the chosen one is recomputed
by explicit differences, so an exact match gives exactly 0 and a finite gradient.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gsj.models.cgn import PRECISION, build_6d_grasps

# cgn-pytorch 0.4.3 gripper/control_points/panda.npy (20 rows, x y z 1), read as mesh_utils'
# ``get_control_point_tensor`` does: [0, 0, 0], rows 0, 1, -2, -1 (convex-hull model). Metres,
# gripper frame: x = baseline, z = approach, origin at the hand base.
_CP = np.array([[0.052687433, -5.9955313e-05, 0.075273141],
                [-0.052687433, 5.9955313e-05, 0.075273141],
                [0.052687433, -5.9955313e-05, 0.10527314],
                [-0.052687433, 5.9955313e-05, 0.10527314]], np.float32)
PANDA_CONTROL_POINTS = np.concatenate([np.zeros((1, 3), np.float32), _CP]).astype(np.float32)
# The symmetric gripper (the fingers swapped): [0, 0, 0], rows 1, 0, -1, -2.
PANDA_CONTROL_POINTS_SYM = np.stack([np.zeros(3, np.float32), _CP[1], _CP[0], _CP[3], _CP[2]]).astype(np.float32)

DEFAULT_WEIGHTS = {"confidence": 1.0, "adds": 10.0, "width": 1.0, "baseline": 0.0, "approach": 0.0}
ADDS_GT = ("points", "view")
POSE_TARGETS = ("point", "matched")


def control_points(poses, symmetric: bool = False):
    """Gripper control points of poses (..., 4, 4) -> (..., 5, 3), metres."""
    cp = jnp.asarray(PANDA_CONTROL_POINTS_SYM if symmetric else PANDA_CONTROL_POINTS)
    return jnp.einsum("...ij,kj->...ki", poses[..., :3, :3], cp, precision=PRECISION) + poses[..., None, :3, 3]


def _safe_sqrt(x):
    """sqrt with a zero (not NaN/inf) gradient at 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _unit(v):
    """v / |v| along the last axis; zero vectors stay zero (no NaN, nor in the gradient)."""
    n = _safe_sqrt(jnp.sum(v * v, axis=-1, keepdims=True))
    return v / jnp.maximum(n, 1e-12)


def min_adds(pred_poses, gt_poses, gt_valid, return_symmetric: bool = False):
    """Per prediction, the control-point distance to the nearest valid ground truth (or its
    symmetric gripper): pred (M, 4, 4), gt (G, 4, 4), gt_valid (G,) bool -> (M,) metres
    (0 everywhere when no gt is valid) and (M,) int32 index of that gt (in 0..G-1);
    ``return_symmetric``: also (M,) bool, True where the symmetric gripper was the nearer."""
    m, g = pred_poses.shape[0], gt_poses.shape[0]
    p = control_points(pred_poses).reshape(m, 15)
    gt = jnp.concatenate([control_points(gt_poses), control_points(gt_poses, symmetric=True)]).reshape(2 * g, 15)
    valid2 = jnp.concatenate([gt_valid, gt_valid])
    gt = jnp.where(valid2[:, None], gt, 0.0)         # padded rows may hold anything (NaN)
    d2 = (jnp.sum(p * p, -1)[:, None] + jnp.sum(gt * gt, -1)[None, :]
          - 2.0 * jnp.matmul(p, gt.T, precision=PRECISION))
    j = jnp.argmin(jnp.where(valid2[None, :], d2, jnp.inf), axis=1)
    exact = jnp.sum((p - jax.lax.stop_gradient(gt)[j]) ** 2, axis=-1)
    dist = jnp.where(jnp.any(gt_valid), _safe_sqrt(exact), 0.0)
    if return_symmetric:
        return dist, (j % g).astype(jnp.int32), j >= g
    return dist, (j % g).astype(jnp.int32)


def label_poses(contacts, baseline, approach, width, gripper_depth: float):
    """CGN's label grasps built at the prediction points (``build_6d_grasp`` of the labels):
    contacts (M, 3), baseline/approach (M, 3) unit (zeros where unlabelled), width (M,) -> (M, 4, 4).
    Unlabelled rows get an arbitrary valid frame (mask them)."""
    ok = jnp.linalg.norm(baseline, axis=-1, keepdims=True) > 0
    b = jnp.where(ok, baseline, jnp.array([1.0, 0.0, 0.0], jnp.float32))
    a = jnp.where(ok, approach, jnp.array([0.0, 0.0, 1.0], jnp.float32))
    return build_6d_grasps(contacts, b, a, width, gripper_depth)


def confidence_loss(logits, labels, topk: int):
    """Mean of the ``topk`` largest sigmoid cross-entropies: logits (M,), labels (M,) in {0, 1}."""
    x = logits
    bce = jnp.maximum(x, 0) - x * labels + jnp.log1p(jnp.exp(-jnp.abs(x)))
    k = max(1, min(int(topk), int(x.shape[0])))
    return jnp.mean(jax.lax.top_k(bce, k)[0])


def cgn_losses(pred: dict, tgt: dict, *, weights=None, topk: int = 512, adds_gt: str = "points",
               gripper_depth: float = 0.1034, width_unit: float = 1.0, pose_targets: str = "point") -> tuple:
    """All terms on one cloud -> (total loss, dict of the terms and diagnostics).

    pred (network outputs at the M prediction points): logits (M,), pose (M, 4, 4), width_raw (M,),
    baseline (M, 3), approach (M, 3), contacts (M, 3).
    tgt (at the same points): contact (M,) {0, 1}, baseline (M, 3), approach (M, 3), width (M,);
    for ``adds_gt='view'`` also gt_poses (G, 4, 4) and gt_valid (G,) bool.
    ``pose_targets``: the label of the width, baseline and approach terms at a positive point:
    'point' (CGN) its own label grasp; 'matched' the label grasp its ADD-S term matched (the
    nearest positive's, baseline negated where the symmetric gripper was the nearer), so the
    three terms pull towards the grasp the ADD-S term pulls towards (``adds_gt='points'`` only).
    """
    w = dict(DEFAULT_WEIGHTS, **(weights or {}))
    if adds_gt not in ADDS_GT:
        raise ValueError(f"adds_gt={adds_gt!r}: expected one of {ADDS_GT}")
    if pose_targets not in POSE_TARGETS:
        raise ValueError(f"pose_targets={pose_targets!r}: expected one of {POSE_TARGETS}")
    if pose_targets == "matched" and adds_gt != "points":
        raise ValueError("pose_targets='matched' needs adds_gt='points' (the matched grasp is a point's label)")
    labels = tgt["contact"].astype(jnp.float32)
    n_pos = jnp.sum(labels)
    divisor = jnp.maximum(n_pos, 1.0)                # CGN's min_geom_loss_divisor 1
    conf = confidence_loss(pred["logits"], labels, topk)

    if adds_gt == "points":
        gt_poses = label_poses(pred["contacts"], tgt["baseline"], tgt["approach"], tgt["width"], gripper_depth)
        gt_valid = labels > 0
    else:
        gt_poses, gt_valid = tgt["gt_poses"], tgt["gt_valid"]
    dist, j, sym = min_adds(pred["pose"], jax.lax.stop_gradient(gt_poses), gt_valid, return_symmetric=True)
    adds = jnp.mean(jax.nn.sigmoid(pred["logits"]) * dist)

    if pose_targets == "matched":
        j = jax.lax.stop_gradient(j)
        reg = {"width": tgt["width"][j], "approach": tgt["approach"][j],
               "baseline": jnp.where(sym[:, None], -1.0, 1.0) * tgt["baseline"][j]}
    else:
        reg = tgt
    width = jnp.sum(labels * ((pred["width_raw"] - reg["width"]) / float(width_unit)) ** 2) / divisor
    baseline = jnp.sum(labels * (1.0 - jnp.sum(reg["baseline"] * pred["baseline"], -1))) / divisor
    appr_lbl = _unit(reg["approach"] - jnp.sum(pred["baseline"] * reg["approach"], -1, keepdims=True) * pred["baseline"])
    approach = jnp.sum(labels * (1.0 - jnp.sum(appr_lbl * pred["approach"], -1))) / divisor
    terms = {"confidence": conf, "adds": adds, "width": width, "baseline": baseline, "approach": approach}
    total = sum(float(w[k]) * terms[k] for k in DEFAULT_WEIGHTS)
    terms = dict(terms, positives=n_pos, adds_positives=jnp.sum(labels * dist) / divisor)
    return total, terms


def gather_targets(point_tgt: dict, index) -> dict:
    """Per-point targets of the whole cloud (N, ...) -> the rows ``index`` (M,) (the FPS centres)."""
    keys = ("contact", "baseline", "approach", "width")
    out = {k: point_tgt[k][index] for k in keys}
    for k in ("gt_poses", "gt_valid"):
        if k in point_tgt:
            out[k] = point_tgt[k]
    return out
