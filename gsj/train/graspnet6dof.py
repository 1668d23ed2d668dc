"""6-DOF GraspNet training: data from generated worlds, the pure steps of both networks, the loop.

- **Data.** An item is one segmented object of one view of a training scene: its cloud from the
  view's clean depth (``data.depth``: 'noisy' the sensor's, 'mixed' a fair coin per example),
  ``model.num_points`` points (a random subset, or all then repeats) centred by their mean, as
  the estimator feeds it. Its grasps come from the world's dense labels: a cell of GraspNet's grid
  (grasp point x 300 views x 12 angles x 4 depths, graspnetAPI's loadGrasp frame) is GOOD when it
  has force closure at friction <= ``data.mu`` (``0 < score <= mu``, float32) and no collision in
  that scene (``collision_labels.npz``), BAD otherwise (no force closure, friction above mu, or a
  collision: the paper's "random grasps near the object" with their exact label). Every grasp is
  moved to the network's canonical depth ``model.depth`` along its approach (the fingertip line
  t + depth * approach, where the labeller closed the jaws, stays where it was), then posed in
  the view's camera frame. An object with fewer than ``data.min_object_points`` valid pixels or
  without a good grasp is skipped and counted.
  VAE examples: ``data.grasps_per_object`` good grasps of the object (control points, the
  target). Evaluator examples: ``positive_fraction`` good grasps, the rest half bad cells and
  half hard negatives: good grasps perturbed by a uniform translation within
  +-``perturb_translation_m`` per axis and a rotation of at most ``perturb_rotation_deg`` about a
  uniform axis, kept only when their control points lie farther than ``hard_negative_margin_m``
  (mean L1 over the points, either finger order) from every good grasp of the object (4x
  oversampled; short of those, bad cells fill in). With ``data.sampler_fraction`` > 0 that share
  of the G grasps are instead the trained VAE's (``data.sampler_vae``) own samples on the
  example's cloud, built as the estimator builds them (orthonormalised, opening = the object's
  extent + ``data.sampler_width_margin_m``) and labelled by gsj's ground truth on the scene's
  meshes (good = force closure at friction <= mu, no collision): the grasps the evaluator will
  rank at test time (gsj's exact ground truth standing where the paper's simulator labelled).
  Examples are a pure function of the step:
  global row r = step * batch + i takes item perm_epoch[r % n] with the rng (seed, 1, r).
- **Steps.** Pure ``(state, batch) -> (state, metrics)``, state = {params, opt_state, step, lr,
  rng} (the trainer adds first_bad). VAE: per (cloud, grasp) the encoder, the reparameterised latent (noise keyed
  by the example's global row, so jit and pmap draw the same) and the decoder; ``vae_loss``.
  Evaluator: ``evaluator_loss`` on the logits of every (cloud, grasp). The batch loss is the
  mean over the global batch (pmap: ``pmean`` of gradients and terms).
- **Loop** (``train``): a ``gsj.train.trainer.Family`` run by ``trainer.run`` (config guard,
  orbax resume, the NaN policy, metrics.jsonl + TensorBoard, checkpoints, progress bar, jit over a
  Mesh or pmap); Adam with the lr schedule in the state (``gsj.train.loop``); ``on_save`` writes
  the inference export (``g6d.json`` + ``weights.npz``) beside each checkpoint.
"""

from __future__ import annotations

import collections
import threading
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from gsj import configlib
from gsj.errors import GsjError
from gsj.models import graspnet6dof as g6d
from gsj.train import loop, trainer
from gsj.train import parallel as par
from gsj.train import workdir as wd

# step-indexed data, the trainer's (module names: tests replace step_batch here)
step_rows, step_batch, training_scenes = trainer.step_rows, trainer.step_batch, trainer.training_scenes

FAMILY = "graspnet6dof"
NETWORKS = g6d.NETWORKS
DEPTHS = ("clean", "noisy", "mixed")
FRAMES = g6d.FRAMES
RESUMABLE_KEYS = loop.RESUMABLE_KEYS
TRAIN_RULES = {
    "batch_size": "int>0", "max_steps": "int>0", "log_every_steps": "int>0", "checkpoint_every_steps": "int>=0",
    "keep_checkpoints": "int>0", "eval_every_steps": "int>=0", "num_devices": "int>=0",
    "model.num_points": "int>0", "model.nclusters": "int>0", "model.nsample": "int>0", "model.nclusters2": "int>0",
    "model.nsample2": "int>0", "model.radius": ">0", "model.radius2": ">0", "model.scale": ">0", "model.fc": "int>0",
    "model.latent_size": "int>0", "model.depth": ">0", "data.mu": ">0", "data.min_object_points": "int>0",
    "data.grasps_per_object": "int>0", "data.positive_fraction": "[0,1]", "data.perturb_translation_m": ">=0",
    "data.perturb_rotation_deg": ">=0", "data.hard_negative_margin_m": ">=0", "data.max_cells": "int>0",
    "data.workers": "int>0", "data.sampler_fraction": "[0,1]", "data.sampler_width_margin_m": ">=0",
    "loss.kl_weight": ">=0", "loss.confidence_weight": ">=0", "optim.lr": ">0",
    "optim.decay_epochs": ">=0", "optim.decay_factor": "(0,1]", "optim.b1": "[0,1)", "optim.b2": "[0,1)",
    "optim.eps": ">0", "optim.grad_clip_norm": ">=0",
}


# ----------------------------------------------------------------------------- config

def model_config(cfg) -> g6d.G6dConfig:
    """The networks' sizes of ``cfg.model`` with gsj's gripper (graspnetAPI's: depth_base 0.02 m,
    control points opened to its max width 0.1 m)."""
    from gsj.grasps.gripper import GripperModel

    m, grip = cfg.model, GripperModel()
    return g6d.G6dConfig(num_points=int(m.num_points), nclusters=int(m.nclusters), radius=float(m.radius),
                         nsample=int(m.nsample), nclusters2=int(m.nclusters2), radius2=float(m.radius2),
                         nsample2=int(m.nsample2), scale=float(m.scale), fc=int(m.fc),
                         latent_size=int(m.latent_size), depth=float(m.depth),
                         frame=str(m.get("frame", "object")), width=float(grip.max_width),
                         depth_base=float(grip.depth_base))


def check_config(cfg) -> None:
    """Bad settings -> GsjError before anything is written."""
    wd.require_family(cfg, FAMILY)
    configlib.check_settings(cfg, TRAIN_RULES, "the g6d-train config")
    if cfg.network not in NETWORKS:
        raise GsjError(f"--config.network={cfg.network!r}: choose one of {', '.join(NETWORKS)} (one run per network)")
    if cfg.data.depth not in DEPTHS:
        raise GsjError(f"--config.data.depth={cfg.data.depth!r}: choose one of {', '.join(DEPTHS)}")
    if cfg.parallel not in ("jit", "pmap"):
        raise GsjError(f"--config.parallel={cfg.parallel!r}: choose jit or pmap")
    if cfg.model.get("frame", "object") not in FRAMES:
        raise GsjError(f"--config.model.frame={cfg.model.frame!r}: choose one of {', '.join(FRAMES)} (the "
                       "evaluator's cloud: the object's, as the paper, or seen from the grasp)")
    if cfg.model.get("frame", "object") != "object" and cfg.network != "evaluator":
        raise GsjError(f"--config.model.frame={cfg.model.frame!r} shapes the evaluator's cloud, not the VAE's; "
                       "use it with --config.network=evaluator")
    if float(cfg.data.get("sampler_fraction", 0.0)) > 0:
        if cfg.network != "evaluator":
            raise GsjError(f"--config.data.sampler_fraction={cfg.data.sampler_fraction}: the sampler's samples "
                           "train the evaluator; use it with --config.network=evaluator")
        if not cfg.data.sampler_vae:
            raise GsjError("--config.data.sampler_fraction > 0 needs --config.data.sampler_vae=DIR, a "
                           "'gsj g6d-train --config.network=vae' workdir")


def sampler_count(cfg) -> int:
    """Grasps per evaluator example that are the VAE's samples: round(G * data.sampler_fraction)."""
    if cfg.network != "evaluator":
        return 0
    return int(round(int(cfg.data.grasps_per_object) * float(cfg.data.get("sampler_fraction", 0.0))))


def load_sampler(cfg):
    """(G6dConfig, params) of ``data.sampler_vae``; one-line GsjError when it is not a VAE export
    or was trained for another cloud size or grasp depth than ``cfg.model``."""
    vcfg, vparams, _ = g6d.load_export(cfg.data.sampler_vae, "vae", where="data.sampler_vae")
    m = cfg.model
    if (vcfg.num_points, vcfg.depth) != (int(m.num_points), float(m.depth)):
        raise GsjError(f"data.sampler_vae={cfg.data.sampler_vae!r}: the VAE was trained on {vcfg.num_points} points "
                       f"at grasp depth {vcfg.depth} m, this evaluator takes {int(m.num_points)} points at "
                       f"{float(m.depth)} m; give a VAE of the same model.num_points and model.depth")
    return vcfg, vparams


# ----------------------------------------------------------------------------- labels -> grasps

_GRID: dict = {}


def grid_rotations(num_views: int, num_angles: int) -> np.ndarray:
    """(V, A, 3, 3) float64 rotations of the label grid (graspnetAPI's loadGrasp), cached."""
    from gsj.labels import dense

    key = (int(num_views), int(num_angles))
    if key not in _GRID:
        _GRID[key] = dense.grid_rotations(*key).astype(np.float64)
    return _GRID[key]


def cells_to_grasps(points, offsets_cells, pidx, vidx, aidx, grid, depth0: float):
    """Model-frame grasps of label cells at the canonical depth: (R (k, 3, 3), t (k, 3)) float64.

    points (Np, 3) grasp points; offsets_cells (k, 3) the cells' [angle, depth, width]; pidx, vidx,
    aidx (k,) the cells' point, view and angle indices; grid (V, A, 3, 3)."""
    R = grid[vidx, aidx]
    d = np.asarray(offsets_cells, np.float64)[:, 1]
    t = np.asarray(points, np.float64)[pidx] + (d - float(depth0))[:, None] * R[:, :, 0]
    return R, t


class _ObjectCells:
    """One object's good and bad cells in one scene, model frame, at the canonical depth."""

    def __init__(self, good_R, good_t, bad_R, bad_t):
        self.good_R, self.good_t, self.bad_R, self.bad_t = good_R, good_t, bad_R, bad_t


_SCENES: "collections.OrderedDict[tuple, list]" = collections.OrderedDict()
_LOCK = threading.Lock()
CACHE_SCENES = 16


def scene_cells(root, scene: int, object_ids, *, mu: float, depth0: float, max_cells: int, seed: int = 0) -> list:
    """Per object of the scene (view meta order): its good / bad cells as model-frame grasps
    (``_ObjectCells``), at most ``max_cells`` of each (a subset seeded by (seed, scene, object)).
    Cached per (root, scene, objects, mu, depth, max_cells); labels missing -> GsjError naming the
    file and 'gsj world-labels'."""
    from gsj.graspnet import collision_label_path, grasp_label_path

    root = Path(root)
    oids = tuple(int(i) for i in np.asarray(object_ids).tolist())
    key = (str(root.resolve()), int(scene), oids, float(np.float32(mu)), float(depth0), int(max_cells), int(seed))
    with _LOCK:
        if key in _SCENES:
            _SCENES.move_to_end(key)
            return _SCENES[key]
    coll_path = collision_label_path(root, scene)
    if not coll_path.is_file():
        raise GsjError(f"{coll_path}: collision labels of scene {int(scene)} are missing; run "
                       f"'gsj world-labels --root {root}' (dense labels and collision labels)")
    mu32 = np.float32(mu)
    out = []
    with np.load(coll_path, allow_pickle=False) as coll:
        for i, oid in enumerate(oids):
            path = grasp_label_path(root, oid)
            if not path.is_file():
                raise GsjError(f"{path}: dense grasp labels of object {oid} (scene {int(scene)}) are missing; "
                               f"run 'gsj world-labels --root {root}'")
            with np.load(path, allow_pickle=False) as f:
                pts, off, s = f["points"], f["offsets"], np.asarray(f["scores"], np.float32)
            c = np.asarray(coll[f"arr_{i}"], bool)
            if c.shape != s.shape or s.ndim != 4:
                raise GsjError(f"{coll_path}: arr_{i} (object {oid}) has shape {c.shape}, its labels {path.name} "
                               f"{s.shape}; relabel with 'gsj world-labels --root {root}'")
            good = (s <= mu32) & (s > 0) & ~c
            rng = np.random.default_rng([int(seed), int(scene), int(oid)])
            grid = grid_rotations(s.shape[1], s.shape[2])
            per = []
            for mask in (good, ~good):
                flat = np.flatnonzero(mask.reshape(-1))
                if flat.size > int(max_cells):
                    flat = np.sort(rng.choice(flat, size=int(max_cells), replace=False))
                p, v, a, _ = np.unravel_index(flat, s.shape)
                per.append(cells_to_grasps(pts, off.reshape(-1, 3)[flat], p, v, a, grid, depth0))
            out.append(_ObjectCells(per[0][0], per[0][1], per[1][0], per[1][1]))
    with _LOCK:
        _SCENES[key] = out
        while len(_SCENES) > CACHE_SCENES:
            _SCENES.popitem(last=False)
    return out


def posed(R, t, T):
    """Grasps (R (k, 3, 3), t (k, 3)) moved by the rigid T (4, 4)."""
    T = np.asarray(T, np.float64)
    return np.einsum("ij,kjl->kil", T[:3, :3], R), t @ T[:3, :3].T + T[:3, 3]


# ----------------------------------------------------------------------------- examples

def control_points_np(R, t, cp) -> np.ndarray:
    """NumPy transform_control_points: (k, 3, 3), (k, 3), (6, 3) -> (k, 6, 3) float64."""
    return np.einsum("kij,pj->kpi", np.asarray(R, np.float64), np.asarray(cp, np.float64)) + np.asarray(t)[:, None, :]


def random_rotations(rng: np.random.Generator, n: int, max_deg: float) -> np.ndarray:
    """(n, 3, 3) rotations about uniform axes by angles uniform in [0, max_deg]."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=(n, 3))
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    ang = np.deg2rad(float(max_deg)) * rng.random(n)
    return Rotation.from_rotvec(axis * ang[:, None]).as_matrix()


def nearest_good_distance(cp, good_cp) -> np.ndarray:
    """(k,) the mean-L1 control-point distance of each grasp cp (k, 6, 3) to its nearest good
    grasp (either finger order); inf without good grasps. One KD-tree (L1 on the 18 coordinates)."""
    from scipy.spatial import cKDTree

    if len(good_cp) == 0:
        return np.full(len(cp), np.inf)
    both = np.concatenate([good_cp, good_cp[:, [0, 1, 3, 2, 5, 4]]]).reshape(-1, 18)
    d, _ = cKDTree(both).query(np.asarray(cp).reshape(-1, 18), k=1, p=1)
    return d / g6d.NUM_CONTROL_POINTS


def sample_cloud(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Row indices (n,): a random subset in random order, or all then random repeats."""
    m = len(points)
    if m >= n:
        return rng.permutation(m)[:n]
    return np.concatenate([rng.permutation(m), rng.integers(0, m, n - m)])


def object_example(cloud, good_R, good_t, bad_R, bad_t, network: str, d, cp, num_points: int,
                   rng: np.random.Generator, grasps: int | None = None) -> dict:
    """One example of fixed shapes from an object's camera-frame cloud (M, 3) and its good / bad
    grasps (camera frame): points (num_points, 3) centred float32, cp (G, 6, 3) float32 grasp
    control points in the centred frame, label (G,) float32 (1 good, 0 bad), centre (3,).
    G = ``grasps`` (default ``d.grasps_per_object``)."""
    G = int(d.grasps_per_object) if grasps is None else int(grasps)
    pts = np.asarray(cloud, np.float64)[sample_cloud(cloud, num_points, rng)]
    centre = pts.mean(axis=0)
    ng = len(good_t)
    if ng == 0:
        raise GsjError("object_example: the object has no good grasp")
    if network == "vae":
        pick = rng.choice(ng, size=G, replace=ng < G)
        R, t, label = good_R[pick], good_t[pick], np.ones(G)
    else:
        n_pos = int(round(G * float(d.positive_fraction)))
        n_hard = (G - n_pos + 1) // 2
        n_bad = G - n_pos - n_hard
        pos = rng.choice(ng, size=n_pos, replace=ng < n_pos)
        # hard negatives: perturbed good grasps far from every good grasp
        k = 4 * n_hard
        base = rng.choice(ng, size=k, replace=True)
        dR = random_rotations(rng, k, float(d.perturb_rotation_deg))
        dt = rng.uniform(-1, 1, size=(k, 3)) * float(d.perturb_translation_m)
        pR = np.einsum("kij,kjl->kil", dR, good_R[base])
        pt = good_t[base] + dt
        good_cp = control_points_np(good_R, good_t, cp)
        far = np.flatnonzero(nearest_good_distance(control_points_np(pR, pt, cp), good_cp)
                             > float(d.hard_negative_margin_m))[:n_hard]
        n_fill = n_hard - far.size + n_bad
        nb = len(bad_t)
        if nb:
            bad = rng.choice(nb, size=n_fill, replace=nb < n_fill)
            fR, ft, fl = bad_R[bad], bad_t[bad], np.zeros(n_fill)
        else:   # no bad cell: positives fill in (the object is all good)
            fill = rng.choice(ng, size=n_fill, replace=True)
            fR, ft, fl = good_R[fill], good_t[fill], np.ones(n_fill)
        R = np.concatenate([good_R[pos], pR[far], fR])
        t = np.concatenate([good_t[pos], pt[far], ft])
        label = np.concatenate([np.ones(n_pos), np.zeros(far.size), fl])
    cps = control_points_np(R, t - centre, cp)
    return dict(points=(pts - centre).astype(np.float32), cp=cps.astype(np.float32),
                label=label.astype(np.float32), centre=centre.astype(np.float32))


class WorldObjects:
    """The (scene, camera, view, object index) items of a world's scenes with their clouds."""

    def __init__(self, cfg, items: list, skipped: dict):
        self.cfg, self.items, self.skipped = cfg, list(items), dict(skipped)
        self.cp = model_config(cfg).control_points()
        self._views: "collections.OrderedDict[tuple, object]" = collections.OrderedDict()
        self._meshes: "collections.OrderedDict[tuple, dict]" = collections.OrderedDict()
        self._lock = threading.Lock()
        self.n_sampled = sampler_count(cfg)
        self._sampler = load_sampler(cfg) if self.n_sampled else None

    def __len__(self):
        return len(self.items)

    def _cached(self, store: collections.OrderedDict, key, make: Callable, cap: int):
        """``store[key]``, made by ``make()`` on a miss; least recently used entries beyond ``cap``
        dropped (thread-safe: input workers share it)."""
        with self._lock:
            if key in store:
                store.move_to_end(key)
                return store[key]
        value = make()
        with self._lock:
            store[key] = value
            while len(store) > cap:
                store.popitem(last=False)
        return value

    def _view(self, s, c, v):
        from gsj import graspnet

        return self._cached(self._views, (s, c, v), lambda: graspnet.load_view(self.cfg.data.data_root, s, c, v), 64)

    def example(self, i: int, rng: np.random.Generator) -> dict:
        d = self.cfg.data
        s, c, v, k = self.items[i]
        view = self._view(s, c, v)
        kind = d.depth if d.depth != "mixed" else ("clean" if rng.random() < 0.5 else "noisy")
        cloud = object_cloud(view, k, kind)
        cells = scene_cells(d.data_root, s, view.object_ids, mu=float(d.mu), depth0=float(self.cfg.model.depth),
                            max_cells=int(d.max_cells), seed=int(self.cfg.seed))[k]
        gR, gt = posed(cells.good_R, cells.good_t, view.poses[k])
        bR, bt = posed(cells.bad_R, cells.bad_t, view.poses[k])
        G = int(d.grasps_per_object)
        ex = object_example(cloud, gR, gt, bR, bt, str(self.cfg.network), d, self.cp,
                            int(self.cfg.model.num_points), rng, grasps=G - self.n_sampled)
        centre = ex.pop("centre")
        if self.n_sampled:
            cps, label = self.sampled(view, k, cloud, ex["points"], centre, rng)
            ex["cp"] = np.concatenate([ex["cp"], cps])
            ex["label"] = np.concatenate([ex["label"], label])
        return ex

    def _scene_meshes(self, view) -> dict:
        from gsj import graspnet

        key = (int(view.scene), tuple(int(i) for i in view.object_ids))
        return self._cached(self._meshes, key, lambda: graspnet.load_meshes(self.cfg.data.data_root, view.object_ids), 8)

    def sampled(self, view, k: int, cloud, points, centre, rng: np.random.Generator):
        """The VAE's ``n_sampled`` samples on the example's centred cloud ``points``, as the
        estimator builds them, labelled by the ground truth of the view's scene: (cp (n, 6, 3)
        float32 centred frame, label (n,) float32)."""
        import jax.numpy as jnp

        from gsj.estimators import graspnet6dof as est
        from gsj.grasps.array import make_grasps
        from gsj.grasps.gripper import GripperModel
        from gsj.labels import evaluate_view_grasps, good_grasps

        vcfg, vparams = self._sampler
        z = rng.standard_normal((self.n_sampled, int(vcfg.latent_size))).astype(np.float32)
        fn = est.network_fn(vcfg, None, "sampler", 0, 0.01)
        R, t, _ = fn(vparams, None, jnp.asarray(points, jnp.float32), jnp.asarray(z))
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise GsjError(f"data.sampler_vae={self.cfg.data.sampler_vae!r}: the VAE decodes non-finite grasps; "
                           "retrain it")
        R = est.orthonormal(R)
        t_cam = t + np.asarray(centre, np.float64)
        grip, depth = GripperModel(), float(self.cfg.model.depth)
        w = est.object_openings(cloud, R, t_cam, depth, grip, float(self.cfg.data.sampler_width_margin_m))
        g = make_grasps(R, t_cam, w, scores=np.zeros(len(t)), heights=grip.height, depths=depth,
                        object_ids=int(view.object_ids[k]))
        good = good_grasps(evaluate_view_grasps(g, view, self._scene_meshes(view)), float(self.cfg.data.mu))
        return control_points_np(R, t, self.cp).astype(np.float32), good.astype(np.float32)


def object_cloud(view, k: int, kind: str = "clean") -> np.ndarray:
    """Camera-frame points (M, 3) of the view's k-th object (meta order): its segmented pixels
    with a valid reading in the ``kind`` depth ('clean' = the world's noise-free depth_clean)."""
    from gsj import geometry
    from gsj.graspnet import camera_dir

    depth = view.depth_clean_m if kind == "clean" else view.depth_m
    if depth is None:
        raise GsjError(f"{camera_dir(view.root, view.scene, view.camera)}: view {view.view} has no depth_clean "
                       "image; generate the world with 'gsj world' (real data has no clean depth: use "
                       "--config.data.depth=noisy)")
    mask = (view.label == int(view.object_ids[k]) + 1) & (depth > 0)
    return geometry.backproject(np.asarray(depth, np.float64), view.K)[mask]


def world_items(cfg, scenes, log=print) -> WorldObjects:
    """Every (scene, camera, view, object) of ``scenes`` with enough points and a good grasp."""
    from gsj import graspnet as gf

    d = cfg.data
    root = Path(d.data_root)
    items, skipped = [], {"few_points": 0, "no_good_grasp": 0}
    for s in scenes:
        for c in d.cameras:
            if not gf.camera_dir(root, s, c).is_dir():
                continue
            for v in [v for v in gf.view_ids(root, s, c) if not d.views or v in d.views]:
                view = gf.load_view(root, s, c, v)
                cells = scene_cells(root, s, view.object_ids, mu=float(d.mu), depth0=float(cfg.model.depth),
                                    max_cells=int(d.max_cells), seed=int(cfg.seed))
                kind = "clean" if d.depth in ("clean", "mixed") else "noisy"
                depth = view.depth_clean_m if kind == "clean" else view.depth_m
                if depth is None:
                    object_cloud(view, 0, kind)   # raises, naming the file
                counts = np.bincount(np.where(depth > 0, view.label, 0).reshape(-1),
                                     minlength=int(view.object_ids.max(initial=0)) + 2)
                for k, oid in enumerate(view.object_ids.tolist()):
                    if counts[oid + 1] < int(d.min_object_points):
                        skipped["few_points"] += 1
                    elif len(cells[k].good_t) == 0:
                        skipped["no_good_grasp"] += 1
                    else:
                        items.append((int(s), str(c), int(v), int(k)))
    return WorldObjects(cfg, items, skipped)


def world_sources(cfg, log=print):
    """(train objects, validation objects or None) of ``cfg.data`` (cgn-train's scene split)."""
    from gsj import graspnet as gf

    d = cfg.data
    if not d.data_root:
        raise GsjError("--config.data.data_root is empty: give a generated world with dense labels "
                       "('gsj world', then 'gsj world-labels')")
    root = Path(d.data_root)
    all_scenes = gf.scene_ids(root)
    train, val, test = training_scenes(d, all_scenes)
    missing = sorted(set(train + val) - set(all_scenes))
    if missing:
        raise GsjError(f"{root}: no scene(s) {missing} (config keys data.train_scenes / data.val_scenes)")
    if test:
        log(f"g6d-train: scenes by gsj prep's split rule: train {train}, val {val}, held out (test) {test}")
    tr = world_items(cfg, train, log)
    if len(tr) == 0:
        raise GsjError(f"{root}: no training object (scenes {train}; skipped {tr.skipped['few_points']} with fewer "
                       f"than {d.min_object_points} points, {tr.skipped['no_good_grasp']} without a good grasp)")
    va = world_items(cfg, val, log) if val else None
    return tr, (va if va is not None and len(va) else None)


# ----------------------------------------------------------------------------- pure steps

def init_state(cfg, network: str, mcfg: g6d.G6dConfig, tx, schedule) -> dict:
    init_from = cfg.get("init_from", "")
    if init_from:   # fine-tune: the export's weights, a fresh optimiser
        icfg, params, _ = g6d.load_export(init_from, network, where="init_from")
        if icfg != mcfg:
            raise GsjError(f"init_from={init_from!r}: its {network} has other sizes ({icfg}) than this "
                           f"config's ({mcfg}); give a workdir of the same preset")
        params = jax.tree_util.tree_map(jnp.asarray, params)
    else:
        params = g6d.init_params(g6d.make_network(network, mcfg), mcfg, int(cfg.seed))
    lr = schedule.state()
    if lr["boundaries"].size == 0:   # no decay: one boundary never reached (orbax stores no empty array)
        lr["boundaries"] = jnp.full((1,), np.iinfo(np.int32).max, jnp.int32)
    return {"params": params, "opt_state": jax.jit(tx.init)(params), "step": jnp.zeros((), jnp.int32),
            "lr": lr, "rng": jax.random.PRNGKey(int(cfg.seed) + 1)}


def make_loss(network: str, mcfg: g6d.G6dConfig, *, kl_weight: float = 0.01, confidence_weight: float = 1.0):
    """(params, batch, keys (B,)) -> (loss, terms): the network's loss on a batch (B clouds x G grasps)."""
    module = g6d.make_network(network, mcfg)
    cp = jnp.asarray(mcfg.control_points())

    if network == "vae":
        def one(params, points, cps, key):
            eps = jax.random.normal(key, (cps.shape[0], mcfg.latent_size))
            return jax.vmap(lambda c, e: module.apply({"params": params}, points, c, e))(cps, eps)

        def loss(params, batch, keys):
            out = jax.vmap(one, in_axes=(None, 0, 0, 0))(params, batch["points"], batch["cp"], keys)
            return g6d.vae_loss(out, batch["cp"], cp, kl_weight=kl_weight, confidence_weight=confidence_weight)
    else:
        def one(params, points, cps):
            return jax.vmap(lambda c: module.apply({"params": params}, points, c))(cps)

        def loss(params, batch, keys):
            logits = jax.vmap(one, in_axes=(None, 0, 0))(params, batch["points"], batch["cp"])
            return g6d.evaluator_loss(logits, batch["label"])
    return loss


def make_train_step(network: str, mcfg, tx, loss_kw: dict, *, axis_name: str | None = None) -> Callable:
    """The pure step ``(state, batch) -> (state, metrics)`` (module docstring)."""
    loss_fn = make_loss(network, mcfg, **loss_kw)

    def step(state, batch):
        rng = jax.random.fold_in(state["rng"], state["step"])
        n = batch["points"].shape[0]
        first = jax.lax.axis_index(axis_name) * n if axis_name is not None else 0
        keys = jax.vmap(lambda r: jax.random.fold_in(rng, r))(first + jnp.arange(n, dtype=jnp.int32))
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"], batch, keys)
        if axis_name is not None:
            grads, loss, terms = jax.lax.pmean((grads, loss, terms), axis_name)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        lr = loop.learning_rate(state["lr"], state["step"])
        params = jax.tree_util.tree_map(lambda p, u: p - lr * u, state["params"], updates)
        return dict(state, params=params, opt_state=opt_state, step=state["step"] + 1), dict(terms, loss=loss, lr=lr)
    return step


def loss_settings(cfg) -> dict:
    if cfg.network == "vae":
        return dict(kl_weight=float(cfg.loss.kl_weight), confidence_weight=float(cfg.loss.confidence_weight))
    return {}


def format_terms(network: str, m: dict) -> str:
    if network == "vae":
        return (f"loss {m['loss']:.4f} (reconstruction {m['reconstruction']:.4f}, kl {m['kl']:.4f}, confidence "
                f"{m['confidence']:.4f}; control-point L1 {m['l1_m']:.4f} m)")
    return (f"loss {m['loss']:.4f} (accuracy {m['accuracy']:.3f}: positives {m['positive_accuracy']:.3f}, "
            f"negatives {m['negative_accuracy']:.3f})")


# ----------------------------------------------------------------------------- the loop

def export(workdir, cfg, mcfg, params, step: int) -> None:
    g6d.save_export(workdir, str(cfg.network), mcfg, params,
                    {"step": int(step), "data": {"depth": str(cfg.data.depth), "mu": float(cfg.data.mu)}})


def train(cfg, workdir, *, log: Callable[[str], None] = print, sources=None) -> dict:
    """Trains (or resumes) one network (``cfg.network``) in ``workdir`` on ``gsj.train.trainer``;
    returns a summary dict (step, seconds, start, params, network, the last logged terms).

    sources: (train, val or None) example sources instead of ``cfg.data``'s world (tests).
    Errors (GsjError, before anything is written where possible): bad settings, a workdir of
    another config (another network or size), a non-finite loss (the last good checkpoint kept).
    """

    workdir = Path(workdir)
    check_config(cfg)
    network = str(cfg.network)
    n_dev = int(cfg.num_devices)
    par_ = trainer.Parallel(cfg.parallel, jax.local_devices()[:n_dev] if n_dev > 0 else None)
    par.check_batch_size(int(cfg.batch_size), par_.n_devices)
    log(f"devices: {par_.describe()}; global batch {cfg.batch_size} clouds x {cfg.data.grasps_per_object} grasps")
    wd.check(workdir, cfg, FAMILY, RESUMABLE_KEYS)
    train_src, val_src = sources if sources is not None else world_sources(cfg, log)
    sk = getattr(train_src, "skipped", None)
    log(f"data: {len(train_src)} training objects" + (f", {len(val_src)} validation objects" if val_src else "")
        + (f" (skipped: {sk['few_points']} with fewer than {cfg.data.min_object_points} points, "
           f"{sk['no_good_grasp']} without a good grasp)" if sk else ""))
    trainer.claim(workdir, cfg, FAMILY, RESUMABLE_KEYS, log=log)

    mcfg = model_config(cfg)
    steps_per_epoch = max(1, len(train_src) // int(cfg.batch_size))
    tx, schedule = loop.make_optimizer(cfg.optim, steps_per_epoch)
    state = init_state(cfg, network, mcfg, tx, schedule)
    n_params = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(state["params"]))
    total, seed, bsz = int(cfg.max_steps), int(cfg.seed), int(cfg.batch_size)
    log(f"model: 6-DOF GraspNet {network}, {n_params:,} parameters, {mcfg.num_points} points; {total} steps")
    loss_kw = loss_settings(cfg)
    eval_fn = jax.jit(make_loss(network, mcfg, **loss_kw)) if val_src is not None and int(cfg.eval_every_steps) > 0 \
        else None

    def evaluate(dev_state, step: int):
        params = jax.device_get(par_.host_state(dev_state))["params"]
        sums, n = None, 0
        for s0 in range(0, len(val_src), bsz):
            exs = [val_src.example(i, np.random.default_rng([seed, 2, i])) for i in range(s0, min(len(val_src), s0 + bsz))]
            b = {k: np.stack([e[k] for e in exs]) for k in exs[0]}
            keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.PRNGKey(seed + 2), r))(jnp.arange(len(exs)))
            loss, terms = eval_fn(params, b, keys)
            t = {k: float(v) * len(exs) for k, v in dict(terms, loss=loss).items()}
            sums = t if sums is None else {k: sums[k] + t[k] for k in t}
            n += len(exs)
        ev = {k: v / n for k, v in sums.items()}
        return ev, f"step {step}: validation {format_terms(network, ev)}"

    every, ev_every = int(cfg.checkpoint_every_steps), int(cfg.eval_every_steps)
    family = trainer.Family(
        name=FAMILY, resumable=RESUMABLE_KEYS, state=state,
        make_step=lambda axis: make_train_step(network, mcfg, tx, loss_kw, axis_name=axis),
        # looked up at call time: tests replace step_batch
        batches=trainer.StepBatches(lambda s: globals()["step_batch"](train_src, s, bsz, seed), total,
                                    int(cfg.data.workers)),
        total_steps=total, batch_size=bsz, log_every=int(cfg.log_every_steps), keep=int(cfg.keep_checkpoints),
        save_at=lambda s: every > 0 and s % every == 0,
        log_line=lambda step, m: f"step {step}: " + format_terms(
            network, {k.split("/", 1)[1]: v for k, v in m.items() if k.startswith("train/")}),
        evaluate=evaluate if eval_fn is not None else None,
        eval_at=lambda s: ev_every > 0 and (s % ev_every == 0 or s == total),
        on_save=lambda h, step: export(workdir, cfg, mcfg, h["params"], step),
        desc=f"g6d-train {network}")
    out = trainer.run(family, cfg, workdir, par_, log=log)
    last = {k.split("/", 1)[1]: v for k, v in out["last"].items() if k.startswith("train/")}
    return dict(step=out["step"], seconds=out["seconds"], start=out["start"], params=out["state"]["params"],
                network=network, **last, **{f"val_{k}": v for k, v in out["last_eval"].items()})
