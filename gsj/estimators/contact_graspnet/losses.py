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
   network builds its own); ``'view'`` takes the view's good grasps themselves;
   ``'candidates'`` (gsj cgn-train, issue 27) takes per prediction point ITS candidates only,
   the good grasps whose contact lies within the label radius of the point (``cand_*``, from
   ``targets.view_example``; K = 1, the point's own label, without them), rebuilt at the point,
   and the width / baseline / approach terms then use the candidate it matched. The predicted
   pose's width carries no gradient (``models.cgn``): ADD-S never trains the width head.
   ``adds_divisor``: the mean over the M points (CGN) or per positive point.
3. **width**, with ``width_bins`` (bin edges; NVlabs' ``bin_offsets``): sigmoid cross-entropy of
   each bin's logit (``pred['width_logits']``) against the one-hot bin of the label width, times
   NVlabs' ``bin_weights``, mean over the bins, summed over the positives / max(#positives, 1).
   Without bins (adapted): CGN's paper network classifies the width into 10 bins (sigmoid
   cross-entropy); the gsj network is cgn-pytorch's, whose width head is one regression
   output, so this is the squared error of the raw (unclamped) head against the label width on
   the positive points, summed and divided by max(#positives, 1) (CGN's own non-binned branch;
   cgn-pytorch uses an MSE too), the error measured in ``width_unit`` metres (1: metres, as
   cgn-pytorch; gsj cgn-train: 0.01, centimetres, else a 2 cm error costs 4e-4 beside a
   confidence loss near 1 and the widths are not learned). The clamp of the pose's width stays
   in the ADD-S term.
4. **baseline / approach**: 1 - cosine on the positives / max(#positives, 1); the approach label
   is first orthogonalised to the predicted baseline (CGN). Weight 0 in both configs (defaults).
5. **coverage** (gsj, with ``hypotheses`` > 1 pose hypotheses per centre and ``adds_gt='candidates'``;
   weight 0 by default): the ADD-S term pulls each hypothesis towards the candidate nearest to
   it, so nothing stops a centre's hypotheses from all choosing one candidate; this term runs the
   other way: each candidate pulls the nearest of its centre's hypotheses (control-point distance,
   symmetric gripper included), mean over the centre's candidates, summed over the centres with
   candidates / max(#such centres, 1): it pushes a centre's hypotheses towards different candidates.

``total = conf * w_conf + adds * w_adds + width * w_width + baseline * w_base + approach * w_appr
+ coverage * w_cov``
(NVlabs' config.yaml: score_ce 1, adds 10, offset 1; its base / approach terms are off).
with CGN's weights 1, 10, 1, 0, 0 by default.

How it scales: the nearest positive is found by one (M, 2G) matmul of the flattened 15-float
control-point vectors (|p|^2 + |g|^2 - 2 p.g), then the distance to the chosen one is recomputed
by explicit differences, so an exact match gives exactly 0 and a finite gradient.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gsj.models.cgn import PRECISION, build_6d_grasps, width_bin_index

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

DEFAULT_WEIGHTS = {"confidence": 1.0, "adds": 10.0, "width": 1.0, "baseline": 0.0, "approach": 0.0, "coverage": 0.0}
ADDS_GT = ("points", "view", "candidates")
# NVlabs config.yaml DATA.labels.bin_weights (the 10 width bins' cross-entropy weights)
NVLABS_BIN_WEIGHTS = (0.16652107, 0.21488856, 0.37031708, 0.55618503, 0.75124664, 0.93943357, 1.07824539,
                      1.19423112, 1.55731375, 3.17161779)
POSE_TARGETS = ("point", "matched")
ADDS_DIVISORS = ("points", "positives")   # the ADD-S mean: over all M points (CGN) or per positive
# adds_gt 'candidates' at a point without candidates: no ADD-S ('none'), or CGN's distance to the
# nearest positive point's label grasp ('nearest_positive': the term then also pushes confidence
# down far from good grasps, as CGN's does)
ADDS_NEGATIVES = ("none", "nearest_positive")
CANDIDATE_KEYS = ("cand_baseline", "cand_approach", "cand_width", "cand_valid")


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


def candidate_points(contacts, cand_baseline, cand_approach, cand_width, cand_valid, gripper_depth: float):
    """The control points of each point's candidates rebuilt at the point (as CGN rebuilds its
    labels) and of their symmetric grippers, constants of the loss: contacts (M, 3), cand_*
    (M, K, ...) -> (M, 2, K, 15) ([:, 0] the grippers, [:, 1] the symmetric ones; 0 at invalid)."""
    m, k = cand_valid.shape
    c = jnp.broadcast_to(contacts[:, None, :], (m, k, 3)).reshape(m * k, 3)
    gtp = label_poses(c, jnp.where(cand_valid[..., None], cand_baseline, 0.0).reshape(m * k, 3),
                      cand_approach.reshape(m * k, 3), cand_width.reshape(m * k), gripper_depth)
    g = jnp.stack([control_points(gtp).reshape(m, k, 15), control_points(gtp, symmetric=True).reshape(m, k, 15)], 1)
    return jax.lax.stop_gradient(jnp.where(cand_valid[:, None, :, None], g, 0.0))


def candidate_adds(pred_poses, contacts, cand_baseline, cand_approach, cand_width, cand_valid, gripper_depth: float):
    """Per prediction point, the control-point distance to the nearest of ITS candidate grasps
    (the good grasps whose contact lies within the label radius of the point, each rebuilt at the
    point as CGN rebuilds its labels) or their symmetric grippers: pred (M, 4, 4), contacts
    (M, 3), cand_* (M, K, ...), cand_valid (M, K) -> (dist (M,) metres, 0 without a candidate;
    k (M,) int32 the matched candidate; sym (M,) bool, True where its symmetric gripper was nearer)."""
    m, k = cand_valid.shape
    g = candidate_points(contacts, cand_baseline, cand_approach, cand_width, cand_valid,
                         gripper_depth).reshape(m, 2 * k, 15)          # (M, 2K, 15): K grippers, then K symmetric
    p = control_points(pred_poses).reshape(m, 1, 15)
    d2 = jnp.sum((p - g) ** 2, axis=-1)                               # exact differences: 0 at the truth
    valid2 = jnp.concatenate([cand_valid, cand_valid], 1)
    j = jnp.argmin(jnp.where(valid2, d2, jnp.inf), axis=1)
    dist = jnp.where(jnp.any(cand_valid, axis=1), _safe_sqrt(jnp.take_along_axis(d2, j[:, None], 1)[:, 0]), 0.0)
    return dist, (j % k).astype(jnp.int32), j >= k


def coverage_adds(pred_poses, contacts, cand_baseline, cand_approach, cand_width, cand_valid, gripper_depth: float,
                  hypotheses: int):
    """Per candidate of each centre, the control-point distance to the NEAREST of that centre's
    hypotheses (or its symmetric gripper): rows are centre-major (row m * H + h; the candidates
    of a centre's H rows are the same, its first row's are used): pred (M H, 4, 4), contacts
    (M H, 3), cand_* (M H, K, ...) -> (dist (M, K) metres, 0 at invalid candidates; valid (M, K))."""
    h = int(hypotheses)
    m = cand_valid.shape[0] // h
    first = jnp.arange(m) * h
    valid = cand_valid[first]
    g = candidate_points(contacts[first], cand_baseline[first], cand_approach[first], cand_width[first], valid,
                         gripper_depth)                                             # (M, 2, K, 15)
    p = control_points(pred_poses).reshape(m, h, 1, 1, 15)
    d2 = jnp.min(jnp.sum((p - g[:, None]) ** 2, axis=-1), axis=2)                   # (M, H, K), either gripper
    j = jax.lax.stop_gradient(jnp.argmin(d2, axis=1))                               # (M, K) nearest hypothesis
    best = jnp.take_along_axis(d2, j[:, None, :], 1)[:, 0]
    return jnp.where(valid, _safe_sqrt(best), 0.0), valid


def width_bin_loss(width_logits, width, labels, edges, bin_weights, divisor):
    """NVlabs' width loss: sigmoid cross-entropy of each bin's logit against the one-hot bin of the
    label width (``width_bin_index``), times the bin's weight, mean over the bins, summed over the
    positive points / divisor. width_logits (M, B), width (M,), labels (M,) {0, 1}."""
    nb = width_logits.shape[-1]
    onehot = jax.nn.one_hot(width_bin_index(width, edges), nb, dtype=jnp.float32)
    x = width_logits
    ce = jnp.maximum(x, 0) - x * onehot + jnp.log1p(jnp.exp(-jnp.abs(x)))
    per_point = jnp.mean(ce * jnp.asarray(bin_weights, jnp.float32)[None, :], axis=-1)
    return jnp.sum(labels * per_point) / divisor


def confidence_loss(logits, labels, topk: int):
    """Mean of the ``topk`` largest sigmoid cross-entropies: logits (M,), labels (M,) in {0, 1}."""
    x = logits
    bce = jnp.maximum(x, 0) - x * labels + jnp.log1p(jnp.exp(-jnp.abs(x)))
    k = max(1, min(int(topk), int(x.shape[0])))
    return jnp.mean(jax.lax.top_k(bce, k)[0])


def cgn_losses(pred: dict, tgt: dict, *, weights=None, topk: int = 512, adds_gt: str = "points",
               gripper_depth: float = 0.1034, width_unit: float = 1.0, pose_targets: str = "point",
               width_bins=(), bin_weights=None, adds_divisor: str = "points", adds_negatives: str = "none",
               hypotheses: int = 1) -> tuple:
    """All terms on one cloud -> (total loss, dict of the terms and diagnostics).

    pred (network outputs at the M prediction points): logits (M,), pose (M, 4, 4), width_raw (M,),
    baseline (M, 3), approach (M, 3), contacts (M, 3).
    tgt (at the same points): contact (M,) {0, 1}, baseline (M, 3), approach (M, 3), width (M,);
    for ``adds_gt='view'`` also gt_poses (G, 4, 4) and gt_valid (G,) bool.
    ``pose_targets``: the label of the width, baseline and approach terms at a positive point:
    'point' (CGN) its own label grasp; 'matched' the label grasp its ADD-S term matched (the
    nearest positive's, baseline negated where the symmetric gripper was the nearer), so the
    three terms pull towards the grasp the ADD-S term pulls towards (``adds_gt='points'`` only).
    ``hypotheses``: pose hypotheses per centre (rows centre-major); the coverage term needs
    ``adds_gt='candidates'`` (it is 0 otherwise, and with one hypothesis it is the ADD-S term's
    reverse at the positive centres).
    """
    w = dict(DEFAULT_WEIGHTS, **(weights or {}))
    if adds_gt not in ADDS_GT:
        raise ValueError(f"adds_gt={adds_gt!r}: expected one of {ADDS_GT}")
    if pose_targets not in POSE_TARGETS:
        raise ValueError(f"pose_targets={pose_targets!r}: expected one of {POSE_TARGETS}")
    if pose_targets == "matched" and adds_gt not in ("points", "candidates"):
        raise ValueError("pose_targets='matched' needs adds_gt='points' (the matched grasp is a point's label)")
    if adds_negatives not in ADDS_NEGATIVES:
        raise ValueError(f"adds_negatives={adds_negatives!r}: expected one of {ADDS_NEGATIVES}")
    if adds_divisor not in ADDS_DIVISORS:
        raise ValueError(f"adds_divisor={adds_divisor!r}: expected one of {ADDS_DIVISORS}")
    labels = tgt["contact"].astype(jnp.float32)
    n_pos = jnp.sum(labels)
    divisor = jnp.maximum(n_pos, 1.0)                # CGN's min_geom_loss_divisor 1
    conf = confidence_loss(pred["logits"], labels, topk)

    if adds_gt == "candidates":
        cand = candidate_targets(tgt)
        dist, kk, sym = candidate_adds(pred["pose"], pred["contacts"], cand["cand_baseline"], cand["cand_approach"],
                                       cand["cand_width"], cand["cand_valid"], gripper_depth)
        if adds_negatives == "nearest_positive":   # CGN's term where a point has no candidate
            gt_poses = label_poses(pred["contacts"], tgt["baseline"], tgt["approach"], tgt["width"], gripper_depth)
            far, _ = min_adds(pred["pose"], jax.lax.stop_gradient(gt_poses), labels > 0)
            dist = jnp.where(jnp.any(cand["cand_valid"], axis=1), dist, far)
    else:
        if adds_gt == "points":
            gt_poses = label_poses(pred["contacts"], tgt["baseline"], tgt["approach"], tgt["width"], gripper_depth)
            gt_valid = labels > 0
        else:
            gt_poses, gt_valid = tgt["gt_poses"], tgt["gt_valid"]
        dist, j, sym = min_adds(pred["pose"], jax.lax.stop_gradient(gt_poses), gt_valid, return_symmetric=True)
    weighted = jax.nn.sigmoid(pred["logits"]) * dist
    adds = jnp.mean(weighted) if adds_divisor == "points" else jnp.sum(weighted) / divisor

    if adds_gt == "candidates":   # width, baseline, approach of the candidate the ADD-S term matched
        kk = jax.lax.stop_gradient(kk)
        rows = jnp.arange(kk.shape[0])
        # the candidate's own baseline, never flipped: candidates are rebuilt AT the point, so the
        # point is their near contact and the baseline points from it to the other jaw (a flip
        # towards the symmetric match moves the gripper w off: measured, 4 of the box net's 10 best
        # baselines then ended flipped)
        reg = {"width": cand["cand_width"][rows, kk], "approach": cand["cand_approach"][rows, kk],
               "baseline": cand["cand_baseline"][rows, kk]}
    elif pose_targets == "matched":
        j = jax.lax.stop_gradient(j)
        reg = {"width": tgt["width"][j], "approach": tgt["approach"][j],
               "baseline": jnp.where(sym[:, None], -1.0, 1.0) * tgt["baseline"][j]}
    else:
        reg = tgt
    if width_bins:
        bw = NVLABS_BIN_WEIGHTS if bin_weights is None else bin_weights
        if len(bw) != len(width_bins) - 1:
            raise ValueError(f"{len(bw)} bin weights for {len(width_bins) - 1} width bins")
        width = width_bin_loss(pred["width_logits"], reg["width"], labels, width_bins, bw, divisor)
    else:
        width = jnp.sum(labels * ((pred["width_raw"] - reg["width"]) / float(width_unit)) ** 2) / divisor
    baseline = jnp.sum(labels * (1.0 - jnp.sum(reg["baseline"] * pred["baseline"], -1))) / divisor
    appr_lbl = _unit(reg["approach"] - jnp.sum(pred["baseline"] * reg["approach"], -1, keepdims=True) * pred["baseline"])
    approach = jnp.sum(labels * (1.0 - jnp.sum(appr_lbl * pred["approach"], -1))) / divisor
    coverage = jnp.zeros((), jnp.float32)
    if adds_gt == "candidates" and float(w["coverage"]) != 0.0:
        cd, cv = coverage_adds(pred["pose"], pred["contacts"], cand["cand_baseline"], cand["cand_approach"],
                               cand["cand_width"], cand["cand_valid"], gripper_depth, hypotheses)
        has = jnp.any(cv, axis=1)
        per_centre = jnp.sum(cd, axis=1) / jnp.maximum(jnp.sum(cv, axis=1), 1)
        coverage = jnp.sum(jnp.where(has, per_centre, 0.0)) / jnp.maximum(jnp.sum(has), 1)
    terms = {"confidence": conf, "adds": adds, "width": width, "baseline": baseline, "approach": approach,
             "coverage": coverage}
    total = sum(float(w[k]) * terms[k] for k in DEFAULT_WEIGHTS)
    terms = dict(terms, positives=n_pos, adds_positives=jnp.sum(labels * dist) / divisor)
    return total, terms


def candidate_targets(tgt: dict) -> dict:
    """The per-point candidate grasps of targets ``tgt`` (cand_baseline / cand_approach (M, K, 3),
    cand_width (M, K), cand_valid (M, K)); targets without them (one label per point) give K = 1:
    each positive point's own label grasp."""
    if "cand_valid" in tgt:
        return {k: tgt[k] for k in CANDIDATE_KEYS}
    return {"cand_baseline": tgt["baseline"][:, None], "cand_approach": tgt["approach"][:, None],
            "cand_width": tgt["width"][:, None], "cand_valid": (tgt["contact"] > 0)[:, None]}


def gather_targets(point_tgt: dict, index) -> dict:
    """Per-point targets of the whole cloud (N, ...) -> the rows ``index`` (M,) (the FPS centres)."""
    keys = ("contact", "baseline", "approach", "width") + tuple(k for k in CANDIDATE_KEYS if k in point_tgt)
    out = {k: point_tgt[k][index] for k in keys}
    for k in ("gt_poses", "gt_valid"):
        if k in point_tgt:
            out[k] = point_tgt[k]
    return out
