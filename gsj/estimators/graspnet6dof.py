"""The ``graspnet6dof`` estimator: 6-DOF GraspNet's VAE sampler, learned evaluator and refinement on one view.

Per segmented object of the view's observed depth (``label - 1``, pixels with depth > 0; an object
with fewer than ``min_object_points`` is skipped and counted in ``last_skipped``):

1. its cloud (camera frame), ``num_points`` points of it (the networks' size; a random subset, or
   all then repeats, drawn by the view's rng) centred by their mean, as in training;
2. ``num_samples`` latents z ~ N(0, I) (the rng) decoded by the VAE into grasps at the networks'
   canonical depth (``gsj.models.graspnet6dof``);
3. ``mode``: 'sampler' scores them with the VAE's confidence; 'evaluator' with the evaluator's
   success probability; 'refined' (default) first moves them ``refine_steps`` evaluator-gradient
   steps (``refine_max_translation_m``), then scores them with the evaluator's probability of the
   final pose (the paper's sampler + evaluator + refinement). Only the object's own points are
   seen, as in the paper: the clutter around it is not (hence its collisions in seed 000's Fig. 1);
4. graspnetAPI grasps (camera frame): the decoded rotation (orthonormalised in float64) and grasp
   point, depth = the canonical depth, opening = the object's extent between the fingers (its
   points in the closing slab at that depth, ``antipodal.slab_contacts``) about the grasp point,
   times two, + ``width_margin_m``, at most the gripper's max width (the max width where the slab
   is empty), height = the gripper's, object id = the segment's;
5. ``collision_check`` (off by default, as the paper): drop the grasps whose gripper holds a
   point of the view's observed scene cloud (every valid pixel, voxel-averaged at
   ``scene_voxel_m``: the clutter the networks do not see) in its fingers or base, antipodal's
   test (``gsj.labels.collision.points_in_gripper``; graspnet-baseline's ModelFreeCollisionDetector
   plays this part there); the count is ``last_collisions``;
6. ``min_score``, pose NMS over the view, at most ``max_per_object`` per object and
   ``max_per_view`` per view, in descending score.

The networks come from ``gsj g6d-train`` workdirs (``vae``, ``evaluator``: their g6d.json +
weights.npz); without them the estimator refuses in one line naming the command that makes them.
"""

from __future__ import annotations

import numpy as np

from gsj.errors import GsjError
from gsj.estimators.base import register_estimator

MODES = ("sampler", "evaluator", "refined")


def default_settings():
    """The ``graspnet6dof`` section of configs/graspnet6dof.py."""
    from pathlib import Path

    from gsj import configlib
    path = Path(__file__).resolve().parents[2] / "configs" / "graspnet6dof.py"
    return configlib.load_config(str(path)).graspnet6dof


_FNS: dict = {}


def network_fn(vcfg, ecfg, mode: str, steps: int, max_t: float):
    """jit(vae params, evaluator params, points (N, 3), z (S, L)) -> (R (S, 3, 3), t (S, 3), score (S,)),
    cached per (configs, mode, steps, max translation)."""
    key = (vcfg, ecfg, mode, int(steps), float(max_t))
    if key not in _FNS:
        import jax
        import jax.numpy as jnp

        from gsj.models import graspnet6dof as g6d
        vae = g6d.GraspVAE(vcfg)
        ev = g6d.GraspEvaluator(ecfg) if ecfg is not None else None
        cp = jnp.asarray(ecfg.control_points()) if ecfg is not None else None

        def fn(vp, ep, points, z):
            R, t, conf = g6d.sample_grasps(vae, vp, points, z)
            if mode == "sampler":
                return R, t, conf
            if mode == "refined" and steps > 0:
                R, t, hist = g6d.refine(ev, ep, points, R, t, cp, steps=steps, max_translation=max_t)
                return R, t, hist[-1]
            return R, t, jax.nn.sigmoid(g6d.evaluate_grasps(ev, ep, points, R, t, cp))
        _FNS[key] = jax.jit(fn)
    return _FNS[key]


def object_openings(points: np.ndarray, R: np.ndarray, t: np.ndarray, depth: float, gripper,
                    margin: float) -> np.ndarray:
    """(S,) openings: twice the object's farthest extent from the grasp point along the closing
    axis within the closing slab at ``depth``, + ``margin``, at most the gripper's max width (the
    max width where the slab is empty). The estimator's rule; gsj.train.graspnet6dof labels the
    sampler's grasps with it."""
    from gsj.estimators.antipodal import slab_contacts

    sc = slab_contacts(np.asarray(points, np.float64), t, R, [float(depth)], gripper)
    half = np.maximum(np.abs(sc["y_min"][0]), np.abs(sc["y_max"][0]))
    w = np.where(sc["count"][0] > 0, 2 * half + float(margin), gripper.max_width)
    return np.minimum(w, gripper.max_width)


def orthonormal(R: np.ndarray) -> np.ndarray:
    """The nearest rotations (k, 3, 3) float64 (SVD, determinant +1)."""
    u, _, vt = np.linalg.svd(np.asarray(R, np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return u @ vt


class GraspNet6DofEstimator:
    """``est(view, rng) -> (N, 17) float32``; holds both networks' weights."""

    def __init__(self, settings, gripper_cfg=None, *, networks=None):
        import copy

        from gsj.grasps.gripper import gripper_from_config
        from gsj.models import graspnet6dof as g6d

        s = copy.deepcopy(settings)
        if s.mode not in MODES:
            raise GsjError(f"graspnet6dof.mode={s.mode!r}: choose one of {', '.join(MODES)}")
        if int(s.num_samples) < 1 or int(s.refine_steps) < 0 or float(s.refine_max_translation_m) <= 0 \
                or int(s.min_object_points) < 1 or float(s.width_margin_m) < 0 or float(s.scene_voxel_m) <= 0:
            raise GsjError("graspnet6dof: num_samples >= 1, refine_steps >= 0, refine_max_translation_m > 0, "
                           "min_object_points >= 1, width_margin_m >= 0, scene_voxel_m > 0")
        if not isinstance(s.collision_check, bool):
            raise GsjError(f"graspnet6dof.collision_check={s.collision_check!r}: give true or false")
        self.s = s
        self.gripper = gripper_from_config(gripper_cfg)
        if networks is None:   # (vae cfg, vae params, evaluator cfg or None, evaluator params or None)
            if not s.vae:
                raise GsjError("graspnet6dof.vae is empty: give a 'gsj g6d-train --config.network=vae' workdir "
                               "(--config.graspnet6dof.vae=DIR)")
            vcfg, vparams, _ = g6d.load_export(s.vae, "vae", where="graspnet6dof.vae")
            ecfg = eparams = None
            if s.mode != "sampler":
                if not s.evaluator:
                    raise GsjError(f"graspnet6dof.evaluator is empty (mode {s.mode!r} scores with it): give a "
                                   "'gsj g6d-train --config.network=evaluator' workdir, or mode 'sampler'")
                ecfg, eparams, _ = g6d.load_export(s.evaluator, "evaluator", where="graspnet6dof.evaluator")
            networks = (vcfg, vparams, ecfg, eparams)
        self.vcfg, self.vparams, self.ecfg, self.eparams = networks
        if self.ecfg is not None and (self.ecfg.num_points, self.ecfg.depth) != (self.vcfg.num_points, self.vcfg.depth):
            raise GsjError(f"graspnet6dof: the VAE ({self.vcfg.num_points} points, depth {self.vcfg.depth} m) and the "
                           f"evaluator ({self.ecfg.num_points} points, depth {self.ecfg.depth} m) were trained for "
                           "different clouds or grasp depths; train them with the same model.num_points and model.depth")
        self.last_skipped = 0
        self.last_collisions = 0

    def object_grasps(self, points: np.ndarray, rng: np.random.Generator):
        """(R (S, 3, 3) float64, t (S, 3) camera frame, score (S,)) of one object's cloud (M, 3)."""
        import jax.numpy as jnp

        s, n = self.s, int(self.vcfg.num_points)
        m = len(points)
        idx = rng.permutation(m)[:n] if m >= n else np.concatenate([rng.permutation(m), rng.integers(0, m, n - m)])
        pts = np.asarray(points, np.float64)[idx]
        centre = pts.mean(axis=0)
        z = rng.standard_normal((int(s.num_samples), int(self.vcfg.latent_size))).astype(np.float32)
        fn = network_fn(self.vcfg, self.ecfg, str(s.mode), int(s.refine_steps), float(s.refine_max_translation_m))
        R, t, score = fn(self.vparams, self.eparams, jnp.asarray(pts - centre, jnp.float32), jnp.asarray(z))
        R, t, score = np.asarray(R, np.float64), np.asarray(t, np.float64) + centre, np.asarray(score, np.float64)
        ok = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(axis=1) & np.isfinite(score)
        return orthonormal(R[ok]), t[ok], np.clip(score[ok], 0.0, 1.0)

    def candidates(self, view, object_id: int, points: np.ndarray, rng: np.random.Generator):
        """(R, t, score) of one segmented object (id ``object_id``) of ``view``, camera frame:
        ``object_grasps``. The seam of experiments/g6d-recipe/oracle.py, whose subclass puts the
        dense labels' grasps or the ground truth's score here and keeps the rest of ``__call__``."""
        return self.object_grasps(points, rng)

    def openings(self, points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(S,) openings of the grasps on the object's points: ``object_openings``."""
        return object_openings(points, R, t, float(self.vcfg.depth), self.gripper, float(self.s.width_margin_m))

    def __call__(self, view, rng: np.random.Generator) -> np.ndarray:
        from gsj import geometry
        from gsj.estimators.antipodal import cap_per_object
        from gsj.grasps.array import SCORE, make_grasps
        from gsj.grasps.nms import nms_grasps

        s = self.s
        depth = np.asarray(view.depth_m, np.float64)
        valid = np.isfinite(depth) & (depth > 0)
        seg = np.where(valid, np.asarray(view.label).astype(np.int64), 0)
        ids, counts = np.unique(seg[seg > 0], return_counts=True)
        keep = counts >= int(s.min_object_points)
        self.last_skipped = int((~keep).sum())
        pts_all = geometry.backproject(np.where(valid, depth, 0.0), np.asarray(view.K, np.float64))
        out = []
        for lab in ids[keep].tolist():   # one object at a time; everything inside is vectorised
            points = pts_all[seg == lab]
            R, t, score = self.candidates(view, lab - 1, points, rng)
            if len(t) == 0:
                continue
            g = make_grasps(R, t, self.openings(points, R, t), scores=score, heights=self.gripper.height,
                            depths=float(self.vcfg.depth), object_ids=lab - 1)
            out.append(g[g[:, SCORE] >= float(s.min_score)])
        if not out or sum(len(g) for g in out) == 0:
            return np.zeros((0, 17), np.float32)
        g = np.concatenate(out)
        self.last_collisions = 0
        if s.collision_check:
            g = self.collision_free(g, depth, view.K)
        g = g[nms_grasps(g, translation=float(s.nms_translation_m), rotation_deg=float(s.nms_rotation_deg))]
        g = g[cap_per_object(g, int(s.max_per_object))]
        g = g[np.argsort(-g[:, SCORE].astype(np.float64), kind="stable")][:int(s.max_per_view)]
        return np.ascontiguousarray(g, dtype=np.float32)

    def collision_free(self, g: np.ndarray, depth: np.ndarray, K) -> np.ndarray:
        """The grasps of ``g`` whose fingers and base hold no point of the observed scene cloud
        (``antipodal.scene_collisions`` at ``scene_voxel_m``); sets ``last_collisions``."""
        from gsj.estimators.antipodal import scene_collisions

        hit = scene_collisions(g, depth, K, self.gripper, float(self.s.scene_voxel_m))
        self.last_collisions = int(hit.sum())
        return g[~hit]


@register_estimator("graspnet6dof")
def make_graspnet6dof(cfg):
    """Factory: cfg is the estimator config; its ``graspnet6dof`` section if present, else the
    defaults of configs/graspnet6dof.py (which name no trained networks: refused)."""
    settings = cfg.get("graspnet6dof") if cfg is not None and hasattr(cfg, "get") else None
    if settings is None:
        settings = default_settings()
    gripper = cfg.get("gripper") if cfg is not None and hasattr(cfg, "get") else None
    return GraspNet6DofEstimator(settings, gripper)
