"""The Contact-GraspNet trainer, read top to bottom: config -> network, data, state, pure step, loop.

Its loop is the trainer skeleton's (``gsj.train.trainer``: config guard, resume, NaN policy,
metrics, checkpoints, progress; jit over a Mesh or pmap through ``gsj.train.trainer.Parallel``; Adam
with the lr schedule as state from ``gsj.train.loop``); this module supplies the family:

- **Data.** A training example is one view of a world: ``targets.view_example`` (the observed
  cloud, cropped to the points within ``data.crop_margin`` of a segmented object, of
  ``data.num_points`` points in the camera frame with per-point contact labels and the view's
  good grasps), centred by its mean as the estimator centres its input. Examples are a
  pure function of the step: global row ``r = step * batch + i`` takes view
  ``perm_epoch[r % n]`` (``perm_epoch`` = the seed's permutation of epoch ``r // n``) with the
  rng ``(seed, 1, r)``, so a resumed run draws exactly what the killed one would have drawn
  (the checkpoint's data state is the step). Training views (not validation) may be mirrored
  and rolled about the optical axis (``data.mirror``, ``data.roll_deg``; ``Augmented``) with draws
  from the same rng. The next batch is built in a thread while the device computes.
- **Step.** Pure ``(state, batch) -> (state, metrics)`` with ``state = {params, batch_stats,
  opt_state, step, rng, lr}``. Per cloud (vmapped): FPS + ball query, the network
  in training mode (BatchNorm statistics of that cloud, as the estimator normalises it at
  inference with ``inference.batch_norm='cloud'``; dropout keyed by the example's global
  row: jit and pmap draw the same masks), the losses of ``contact_graspnet.losses`` at the FPS
  centres; the batch loss is the mean over the global batch (pmap: ``pmean`` of gradients,
  losses and the clouds' updated BatchNorm statistics).
- **Loop** (the trainer's). Orbax checkpoints every ``checkpoint_every_steps`` (state + step),
  resumed on a rerun; the inference weights (``weights/`` + ``cgn.json``, the layout of ``gsj cgn-import``)
  are exported with each checkpoint, so the workdir loads in the estimator; a non-finite loss
  stops the run with one line and the last good checkpoint kept; metrics to metrics.jsonl and
  TensorBoard; a progress bar.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from gsj import configlib, geometry
from gsj.errors import GsjError
from gsj.estimators.contact_graspnet import convert, targets
from gsj.estimators.contact_graspnet import losses as cl
from gsj.estimators.contact_graspnet.estimator import BATCH_NORMS
from gsj.estimators.contact_graspnet.targets import LABEL_CHOICES
from gsj.models.cgn import CgnConfig, ContactGraspNet, group_points
from gsj.train import budget, loop, trainer
from gsj.train import parallel as par
from gsj.train import workdir as wd
from gsj.train.workdir import require_family

INITS = ("imported", "scratch", "trained")
# init_from only decides the state before step 0 (a resumed run starts from its own checkpoint), and
# workdirs written before the key existed must still resume: it may differ on resume.
RESUMABLE_KEYS = loop.RESUMABLE_KEYS + ("init_from", "data.cache_views")
SELF_LOOPS = ("cgn", "centre")
DEPTHS = targets.DEPTH_KINDS   # 'noisy', 'clean', 'mixed' (each example one of the two, by its rng)
# The fields of CgnConfig that decide the parameters' shapes (a checkpoint must agree on them).
SHAPE_FIELDS = ("mlps", "sa_final", "fp_mlps", "head_hidden", "out_dims", "hypotheses")
PER_POINT = ("points", "contact", "baseline", "approach", "width") + cl.CANDIDATE_KEYS
TRAIN_RULES = {
    "batch_size": "int>0", "max_steps": "int>0", "log_every_steps": "int>0", "checkpoint_every_steps": "int>=0",
    "keep_checkpoints": "int>0", "eval_every_steps": "int>=0", "num_devices": "int>=0", "data.num_points": "int>0", "data.max_grasps": "int>0",
    "data.workers": "int>0", "data.cache_views": "int>0", "data.mirror": "[0,1]", "data.roll_deg": ">=0",
    "data.radius": ">0", "data.crop_margin": ">=0", "data.mu": ">0", "model.centers": "int>0", "model.max_neighbours": "int>0",
    "model.gripper_depth": ">0", "model.gripper_width": ">0", "model.width_scale": ">0", "model.head_dropout": "[0,1)",
    "inference.depth_m": ">0", "inference.tip_offset_m": ">=0", "inference.near_clearance_m": ">=0",
    "inference.far_clearance_m": ">=0", "data.candidates": "int>0", "loss.confidence": ">=0",
    "loss.adds": ">=0", "loss.width": ">=0", "loss.width_unit": ">0", "loss.baseline": ">=0", "loss.approach": ">=0", "loss.topk": "int>0",
    "optim.lr": ">0", "optim.decay_epochs": ">=0", "optim.decay_factor": "(0,1]", "optim.b1": "[0,1)",
    "optim.b2": "[0,1)", "optim.eps": ">0", "optim.grad_clip_norm": ">=0",
}
INFERENCE = "inference"   # cgn.json key: how the estimator must feed a trained network


# ----------------------------------------------------------------------------- config -> network

def _tuples(x):
    return tuple(_tuples(v) for v in x) if isinstance(x, (list, tuple)) else x


def model_config(cfg) -> CgnConfig:
    """The network of ``cfg.model`` (out_dims and the rest of CgnConfig at their defaults)."""
    m = cfg.model
    kw = {f: _tuples(m[f]) for f in ("radii", "centers", "mlps", "sa_final", "fp_k", "fp_mlps")}
    return CgnConfig(**kw, head_hidden=int(m.head_hidden), max_neighbours=int(m.max_neighbours),
                     gripper_depth=float(m.gripper_depth), gripper_width=float(m.gripper_width),
                     width_min=None if m.get("width_min") is None else float(m.width_min),
                     width_scale=float(m.get("width_scale", 1.0)), self_loop=str(m.get("self_loop", "cgn")),
                     width_bins=tuple(float(e) for e in (m.get("width_bins") or ())),
                     hypotheses=int(m.get("hypotheses", 1)))


def make_model(cfg) -> ContactGraspNet:
    return ContactGraspNet(model_config(cfg), head_dropout=tuple(float(p) for p in cfg.model.head_dropout))


def check_same_size(have: CgnConfig, want: CgnConfig, where: str, what_to_do: str) -> None:
    """One-line GsjError when two networks differ in a parameter shape."""
    diff = [f for f in SHAPE_FIELDS if _tuples(getattr(have, f)) != _tuples(getattr(want, f))]
    if diff:
        f = diff[0]
        shown = [json.dumps(_tuples(getattr(c, f)), default=list) for c in (have, want)]
        raise GsjError(f"{where} holds a Contact-GraspNet of another size ({f} {shown[0]} there, "
                       f"{shown[1]} in config key model.{f}); {what_to_do}")


def check_config(cfg) -> None:
    """Bad settings -> GsjError before anything is written."""
    require_family(cfg, "cgn")
    configlib.check_settings(cfg, TRAIN_RULES, "the cgn-train config")
    if cfg.init not in INITS:
        raise GsjError(f"--config.init={cfg.init!r}: choose one of {', '.join(INITS)}")
    if cfg.init == "trained" and not str(cfg.get("init_from", "")):
        raise GsjError("--config.init=trained needs --config.init_from=DIR: a 'gsj cgn-train' workdir (or a copy "
                       "of its weights/ + cgn.json) whose network to fine-tune")
    if cfg.data.depth not in DEPTHS:
        raise GsjError(f"--config.data.depth={cfg.data.depth!r}: choose one of {', '.join(DEPTHS)}")
    if cfg.loss.adds_gt not in cl.ADDS_GT:
        raise GsjError(f"--config.loss.adds_gt={cfg.loss.adds_gt!r}: choose one of {', '.join(cl.ADDS_GT)}")

    if cfg.data.get("label_choice", "nearest") not in LABEL_CHOICES:
        raise GsjError(f"--config.data.label_choice={cfg.data.label_choice!r}: choose one of "
                       f"{', '.join(LABEL_CHOICES)}")
    pose_targets = cfg.loss.get("pose_targets", "point")
    if pose_targets not in cl.POSE_TARGETS:
        raise GsjError(f"--config.loss.pose_targets={pose_targets!r}: choose one of {', '.join(cl.POSE_TARGETS)}")
    if pose_targets == "matched" and cfg.loss.adds_gt == "view":
        raise GsjError("--config.loss.pose_targets=matched needs --config.loss.adds_gt=points (the matched grasp is a "
                       "prediction point's label grasp)")
    nh = cfg.model.get("hypotheses", 1)
    if not isinstance(nh, int) or isinstance(nh, bool) or nh < 1:
        raise GsjError(f"--config.model.hypotheses={nh!r}: a whole number >= 1 of pose hypotheses per centre")
    if float(cfg.loss.get("coverage", 0.0)) != 0.0 and cfg.loss.adds_gt != "candidates":
        raise GsjError(f"--config.loss.coverage={cfg.loss.coverage}: the coverage term needs "
                       "--config.loss.adds_gt=candidates (it runs over each centre's candidates)")
    c = model_config(cfg)
    if len(c.centers) != 3 or not int(c.centers[0]) >= int(c.centers[1]) >= int(c.centers[2]):
        raise GsjError(f"--config.model.centers={list(c.centers)}: three decreasing centre counts")
    if int(cfg.data.num_points) < int(c.centers[0]):
        raise GsjError(f"--config.data.num_points={cfg.data.num_points}: fewer than the {c.centers[0]} centres "
                       "of config key model.centers")
    if cfg.model.get("self_loop", "cgn") not in SELF_LOOPS:
        raise GsjError(f"--config.model.self_loop={cfg.model.self_loop!r}: choose one of {', '.join(SELF_LOOPS)}")
    if len(cfg.model.head_dropout) != 4:
        raise GsjError("--config.model.head_dropout: four drop rates (confidence, z1, z2, width heads)")
    bins = list(c.width_bins)
    if bins and (len(bins) < 3 or any(b <= a for a, b in zip(bins, bins[1:])) or bins[0] < 0):
        raise GsjError(f"--config.model.width_bins={bins}: increasing bin edges in metres, at least 3 (2 bins), "
                       "from >= 0 (() = one regression output)")
    bw = cfg.loss.get("bin_weights") or ()
    if bins and bw and len(bw) != len(bins) - 1:
        raise GsjError(f"--config.loss.bin_weights: {len(bw)} weights for the {len(bins) - 1} bins of "
                       "config key model.width_bins")
    for key, allowed in (("grasp_draw", targets.GRASP_DRAWS), ("positives", targets.POSITIVES)):
        if cfg.data.get(key, allowed[0]) not in allowed:
            raise GsjError(f"--config.data.{key}={cfg.data[key]!r}: choose one of {', '.join(allowed)}")
    if cfg.loss.get("adds_negatives", "none") not in cl.ADDS_NEGATIVES:
        raise GsjError(f"--config.loss.adds_negatives={cfg.loss.adds_negatives!r}: choose one of "
                       f"{', '.join(cl.ADDS_NEGATIVES)}")
    if cfg.loss.get("adds_divisor", "points") not in cl.ADDS_DIVISORS:
        raise GsjError(f"--config.loss.adds_divisor={cfg.loss.adds_divisor!r}: choose one of "
                       f"{', '.join(cl.ADDS_DIVISORS)}")
    if cfg.inference.get("batch_norm", "running") not in BATCH_NORMS:
        raise GsjError(f"--config.inference.batch_norm={cfg.inference.batch_norm!r}: choose one of "
                       f"{', '.join(BATCH_NORMS)}")


# ----------------------------------------------------------------------------- data

def centre_example(ex: dict, rng: np.random.Generator) -> dict:
    """An example centred by its cloud's mean (the estimator's preprocessing), points in a
    fresh random order (the first-64-by-index ball rule then keeps an unbiased subset)."""
    ex = {k: np.asarray(v) for k, v in ex.items()}
    n = ex["points"].shape[0]
    order = rng.permutation(n)
    out = dict(ex)
    for k in PER_POINT:
        if k in ex:
            out[k] = ex[k][order]
    centre = ex["points"].astype(np.float64).mean(axis=0)
    out["points"] = (ex["points"][order] - centre).astype(np.float32)
    if "gt_poses" in ex:
        poses = ex["gt_poses"].astype(np.float32).copy()
        poses[:, :3, 3] -= centre.astype(np.float32)
        out["gt_poses"] = poses
    return {k: out[k] for k in PER_POINT + ("gt_poses", "gt_valid") if k in out}


# Per-point 3-vectors of an example (camera frame): an augmentation maps them with the points.
VECTOR_KEYS = ("points", "baseline", "approach", "cand_baseline", "cand_approach")


def view_transform(rng: np.random.Generator, mirror: float, roll_deg: float) -> np.ndarray | None:
    """One training example's augmentation (3, 3), drawn from its rng, or None (nothing drawn, so
    the example is bit for bit the unaugmented one): with probability ``mirror`` the image's
    left-right mirror (camera x -> -x), then a roll about the optical axis uniform in
    +-``roll_deg``. Both keep the camera's view direction; the mirror also keeps its upright
    (the generated cameras have no roll), the roll does not."""
    g = None
    if mirror > 0 and rng.random() < mirror:
        g = np.diag([-1.0, 1.0, 1.0])
    if roll_deg > 0:
        r = geometry.rot_z(np.deg2rad(rng.uniform(-roll_deg, roll_deg)))
        g = r if g is None else r @ g
    return g


def augment_example(ex: dict, g: np.ndarray) -> dict:
    """A centred example seen through the orthogonal map ``g`` (3, 3) about the optical axis: points,
    baselines and approaches (labels and candidates) mapped by g, widths and labels kept. Under a
    mirror (det -1) the grasp frame [baseline, approach x baseline, approach] the loss rebuilds
    becomes g R diag(1, -1, 1), a rotation again, whose control points (all in the gripper's y = 0
    plane up to 6e-5 m) are g's image of the original's: the ADD-S to every candidate is unchanged.
    ``gt_poses`` (adds_gt 'view') map the same way. Since g fixes the optical axis and the
    example is centred, g(p - mean) = g p - mean(g p): the view of a mirrored / rolled camera."""
    g32 = np.asarray(g, np.float32)
    out = dict(ex)
    for k in VECTOR_KEYS:
        if k in ex:
            out[k] = (np.asarray(ex[k], np.float32) @ g32.T).astype(np.float32)
    if "gt_poses" in ex:
        poses = np.asarray(ex["gt_poses"], np.float32).copy()
        flip = np.diag([1.0, -1.0, 1.0]).astype(np.float32) if np.linalg.det(g) < 0 else np.eye(3, dtype=np.float32)
        poses[:, :3, :3] = g32 @ poses[:, :3, :3] @ flip
        poses[:, :3, 3] = poses[:, :3, 3] @ g32.T
        out["gt_poses"] = poses
    return out


class Augmented:
    """A training source whose examples are augmented (``view_transform``, ``augment_example``) with
    draws from the example's own rng after the example's: a function of the step as before."""

    def __init__(self, source, mirror: float, roll_deg: float):
        self.source, self.mirror, self.roll_deg = source, float(mirror), float(roll_deg)
        self.names = getattr(source, "names", None)

    def __len__(self):
        return len(self.source)

    def example(self, i: int, rng: np.random.Generator) -> dict:
        ex = self.source.example(i, rng)
        g = view_transform(rng, self.mirror, self.roll_deg)
        return ex if g is None else augment_example(ex, g)


def augmented(source, cfg):
    """``source`` augmented as ``cfg.data.mirror`` / ``roll_deg`` say (itself when both are 0)."""
    mirror, roll = float(cfg.data.get("mirror", 0.0)), float(cfg.data.get("roll_deg", 0.0))
    return source if mirror == 0 and roll == 0 else Augmented(source, mirror, roll)


class ArraySource:
    """Examples held in memory (a list of dicts with the keys of ``targets.view_example``)."""

    def __init__(self, examples: list, names=None):
        self.examples = list(examples)
        self.names = list(names) if names is not None else [f"example {i}" for i in range(len(self.examples))]

    def __len__(self):
        return len(self.examples)

    def example(self, i: int, rng: np.random.Generator) -> dict:
        return centre_example(self.examples[i], rng)


class WorldViews:
    """The views of a world (GraspNet layout with dense labels): ``targets.view_example`` each."""

    def __init__(self, cfg, keys: list):
        self.cfg, self.keys = cfg, list(keys)
        self.names = [f"scene {s} {c} view {v}" for s, c, v in self.keys]

    def __len__(self):
        return len(self.keys)

    def example(self, i: int, rng: np.random.Generator) -> dict:
        s, c, v = self.keys[i]
        data = dict(self.cfg.data.to_dict(), width_bins=tuple(self.cfg.model.get("width_bins") or ()))
        ex = targets.view_example(self.cfg.data.data_root, s, c, v, data, rng, placement=placement_of(self.cfg))
        out = centre_example(ex, rng)
        if self.cfg.data.get("check_centres", False):
            from gsj import graspnet as gf

            out = check_centres(out, ex["points"].astype(np.float64).mean(axis=0), gf.load_view(self.cfg.data.data_root, s, c, v),
                                self.cfg)
        return out


def check_centres(ex: dict, centre, view, cfg) -> dict:
    """The confidence target of issue 27 at the network's prediction points: the FPS centres the
    step will compute (the same ``farthest_point_sampling`` of the centred cloud from index 0)
    stay positive only where their label grasp, rebuilt AT the centre as the estimator rebuilds a
    prediction (``placement_of``, the width's bin value), is good under gsj's ground truth; the
    others become negatives (contact 0, no ADD-S candidates)."""
    from gsj.models import cgn_ops

    n = int(cfg.model.centers[0])
    fps = np.asarray(cgn_ops.farthest_point_sampling(jnp.asarray(ex["points"]), n, 0))
    pos = fps[ex["contact"][fps] > 0]
    if pos.size == 0:
        return ex
    lab = {k: ex[k][pos] for k in ("baseline", "approach", "width")}
    g = targets.perfect_grasps(ex["points"][pos].astype(np.float64) + centre, lab, placement_of(cfg),
                               tuple(cfg.model.get("width_bins") or ()))
    good, _ = targets.judge_grasps(view, g, float(cfg.data.mu))
    bad = pos[~good]
    out = dict(ex, contact=ex["contact"].copy())
    out["contact"][bad] = 0.0
    if "cand_valid" in out:
        out["cand_valid"] = out["cand_valid"].copy()
        out["cand_valid"][bad] = False
    return out


def placement_of(cfg) -> dict:
    """How the estimator will rebuild the trained network's grasps (config section ``inference``,
    written to cgn.json): the placement the training targets are checked with (``positives
    'rebuilt'``)."""
    inf = cfg.inference
    out = {"depth_m": float(inf.depth_m), "tip_offset_m": float(inf.tip_offset_m), "opening_m": 0.0,
           "width_margin_m": float(inf.get("width_margin_m", 0.01))}
    if inf.get("near_clearance_m") is not None and inf.get("far_clearance_m") is not None:
        out.update(near_clearance_m=float(inf.near_clearance_m), far_clearance_m=float(inf.far_clearance_m))
    return out


def world_sources(cfg, log=print) -> tuple[WorldViews, WorldViews | None]:
    """(train views, validation views or None) of ``cfg.data``; a scene whose labels are missing
    is skipped with a one-line warning (``targets.gt_grasps`` names the object and the file)."""
    from gsj import graspnet as gf

    d = cfg.data
    if not d.data_root:
        raise GsjError("--config.data.data_root is empty: give a world with dense labels "
                       "(gsj world, then gsj world-labels) or a GraspNet-1Billion copy")
    root = Path(d.data_root)
    all_scenes = gf.scene_ids(root)
    train, val, test = training_scenes(d, all_scenes)
    if test:
        log(f"cgn-train: scenes by gsj prep's split rule: train {train}, val {val}, held out (test) {test}")
    missing = sorted(set(train + val) - set(all_scenes))
    if missing:
        raise GsjError(f"{root}: no scene(s) {missing} (config keys data.train_scenes / data.val_scenes; "
                       f"the world has {all_scenes[:10]}{'...' if len(all_scenes) > 10 else ''})")
    if set(train) & set(val):
        raise GsjError(f"config keys data.train_scenes and data.val_scenes share scenes {sorted(set(train) & set(val))}")

    skipped = []

    def keys_of(scenes):
        keys = []
        for s in scenes:
            for c in d.cameras:
                views = [v for v in gf.view_ids(root, s, c) if not d.views or v in d.views]
                if not views:
                    continue
                try:
                    targets.gt_grasps(root, s, c, views[0], mu=float(d.mu), gripper_depth=float(d.gripper_depth),
                                      max_grasps=2)   # reads every object's labels; casts one grasp
                except GsjError as e:
                    log(f"cgn-train: warning: skipping scene {s} ({c}): {e}")
                    skipped.append(str(e))
                    continue
                keys.extend((s, c, v) for v in views)
        return keys

    tk = keys_of(train)
    if not tk and skipped:   # the first missing file, and the command that makes it
        raise GsjError(f"no training views with dense labels: {skipped[0]}")
    if not tk:
        raise GsjError(f"{root}: no training views with labels (scenes {train}, cameras {list(d.cameras)}); "
                       f"run 'gsj world-labels --root {root}' on it first")
    if str(d.depth) != "noisy":
        s0, c0, v0 = tk[0]
        clean = gf.image_path(root, s0, c0, "depth_clean", v0)
        if not clean.is_file():
            raise GsjError(f"{clean}: missing (the noise-free depth --config.data.depth={d.depth} trains on; "
                           "a GraspNet-1Billion copy has none); make the world with 'gsj world' (it writes "
                           "depth_clean/), or train with --config.data.depth=noisy")
    vk = keys_of(val) if val else []
    return WorldViews(cfg, tk), (WorldViews(cfg, vk) if vk else None)


# step-indexed data, the trainer's (module names: tests replace step_batch here)
step_rows, step_batch, training_scenes = trainer.step_rows, trainer.step_batch, trainer.training_scenes
Prefetcher = trainer.Prefetcher   # cgn-train's input threads (data.workers): the trainer's prefetcher


# ----------------------------------------------------------------------------- state

def load_imported(cfg, log=print):
    """The weights ``init='imported'`` (gsj cgn-import's) or ``init='trained'`` (the export of the
    gsj cgn-train workdir ``init_from``) starts from: (variables, meta), checked to have the size of
    ``cfg.model`` (GsjError in one line otherwise); None for ``init='scratch'``."""
    if cfg.init == "trained":
        from gsj.estimators.contact_graspnet.estimator import load_trained
        icfg, variables, meta = load_trained(cfg.init_from)
        where = f"{cfg.init_from} (config key init_from)"
        check_same_size(icfg, model_config(cfg), where, "fine-tune a workdir of this network's size, or change "
                        "the model keys to its cgn.json's")
        log(f"init: the trained weights of {where} at its step {meta.get('step')}")
        return variables, meta
    if cfg.init != "imported":
        return None
    icfg, variables, meta = convert.load_weights(cfg.cache_dir or None)
    where = f"{cfg.cache_dir or convert.default_cache_dir()} (config key cache_dir)"
    check_same_size(icfg, model_config(cfg), where, "train from scratch with --config.init=scratch, or use the "
                    "network's layer widths (configs/cgn_train.py's presets keep the imported ones)")
    log(f"init: imported weights from {where} ({meta.get('source', 'gsj cgn-import')}"
        + (f", sha256 {str(meta['sha256'])[:12]}" if meta.get("sha256") else "") + ")")
    return variables, meta


def init_variables(cfg, model: ContactGraspNet, log=print, imported=None) -> tuple[dict, dict]:
    """(params, batch_stats): the imported weights (``init='imported'``: ``imported`` from
    ``load_imported``, loaded here if None), the trained ones (``init='trained'``: as they were
    exported, every array) or flax's init from ``seed``."""
    if cfg.init == "trained":
        variables, _ = imported if imported is not None else load_imported(cfg, log)
        return variables["params"], variables["batch_stats"]
    if cfg.init == "imported":
        variables, meta = imported if imported is not None else load_imported(cfg, log)
        params = rescale_width_head(variables["params"], float(meta.get("model", {}).get("width_scale", 1.0)),
                                    float(model.cfg.width_scale))
        if model.cfg.width_bins:   # the imported regression output -> the bins' logits, freshly initialised
            fresh = nn_dense_init(int(model.cfg.head_hidden), len(model.cfg.width_bins) - 1, int(cfg.seed))
            params = dict(params, head_3_conv_1=fresh)
            log(f"init: width head's last layer re-initialised for {len(model.cfg.width_bins) - 1} width bins")
        return params, variables["batch_stats"]
    v = jax.tree_util.tree_map(lambda x: x, scratch_variables(model.cfg, int(cfg.seed)))  # fresh dicts, shared leaves
    log(f"init: from scratch (seed {cfg.seed})")
    return v["params"], v["batch_stats"]


@functools.lru_cache(maxsize=4)
def scratch_variables(model_cfg: CgnConfig, seed: int) -> dict:
    """flax's initial variables of the network ``model_cfg`` from ``seed`` (a pure function of its
    arguments, so one process that starts several runs of one network, e.g. the tests, compiles
    the initialisation once; the arrays are immutable, so sharing them is safe)."""
    model = ContactGraspNet(model_cfg)
    n = int(model_cfg.centers[0])
    pts = jax.random.uniform(jax.random.PRNGKey(seed), (n, 3), jnp.float32, -0.2, 0.2)

    @jax.jit
    def init(key, pts):
        return model.init(key, pts, group_points(pts, model_cfg))
    return init(jax.random.PRNGKey(seed), pts)


def nn_dense_init(fan_in: int, features: int, seed: int) -> dict:
    """Flax's default Dense initialisation (lecun normal kernel, zero bias) of one layer."""
    import flax.linen as nn

    return dict(nn.Dense(features).init(jax.random.PRNGKey(seed), jnp.zeros((1, fan_in), jnp.float32))["params"])


def rescale_width_head(params: dict, have: float, want: float) -> dict:
    """Imported params whose width head outputs units of ``have`` metres, made to output units of
    ``want`` (the last layer's kernel and bias times have / want): the same network function."""
    if have == want:
        return params
    f = have / want
    head = dict(params["head_3_conv_1"])
    head = {k: v * f for k, v in head.items()}
    return dict(params, head_3_conv_1=head)


def init_state(cfg, model, tx, schedule, log=print, imported=None) -> dict:
    params, batch_stats = init_variables(cfg, model, log, imported)
    lr = schedule.state()
    if lr["boundaries"].size == 0:   # no decay: one unreachable boundary (orbax stores no empty arrays)
        lr["boundaries"] = jnp.asarray([np.iinfo(np.int32).max], jnp.int32)
    return {"params": params, "batch_stats": batch_stats, "opt_state": jax.jit(tx.init)(params),
            "step": jnp.zeros((), jnp.int32), "rng": jax.random.PRNGKey(int(cfg.seed) + 1),
            "lr": lr}


def loss_settings(cfg) -> dict:
    lo = cfg.loss
    bins = tuple(float(e) for e in (cfg.model.get("width_bins") or ()))
    bw = lo.get("bin_weights") or None
    nh = int(cfg.model.get("hypotheses", 1))
    # topk counts rows: with H hypotheses a centre is H rows, so the mined share stays the same
    return dict(weights={k: float(lo.get(k, v)) for k, v in cl.DEFAULT_WEIGHTS.items()}, topk=int(lo.topk) * nh,
                adds_gt=str(lo.adds_gt), hypotheses=nh,
                gripper_depth=float(cfg.model.gripper_depth), width_unit=float(lo.get("width_unit", 1.0)),
                pose_targets=str(lo.get("pose_targets", "point")), width_bins=bins,
                bin_weights=None if bw is None else tuple(float(x) for x in bw),
                adds_divisor=str(lo.get("adds_divisor", "points")), adds_negatives=str(lo.get("adds_negatives", "none")))


# ----------------------------------------------------------------------------- pure steps

def make_example_loss(model: ContactGraspNet, loss_kw: dict, *, train: bool) -> Callable:
    """(params, batch_stats, example, key) -> (loss, (terms, updated batch_stats)) on one cloud."""
    def one(params, batch_stats, ex, key):
        groups = group_points(ex["points"], model.cfg, 0)
        variables = {"params": params, "batch_stats": batch_stats}
        if train:
            out, upd = model.apply(variables, ex["points"], groups, train=True, mutable=["batch_stats"],
                                   rngs={"dropout": key})
            new_stats = upd["batch_stats"]
        else:
            out, new_stats = model.apply(variables, ex["points"], groups), batch_stats
        loss, terms = cl.cgn_losses(out, cl.gather_targets(ex, out["fps_index"]), **loss_kw)
        return loss, (terms, new_stats)
    return one


def make_train_step(model: ContactGraspNet, tx, loss_kw: dict, *, axis_name: str | None = None) -> Callable:
    """The pure step ``(state, batch) -> (state, metrics)``; batch: stacked examples (B, ...)."""
    one = make_example_loss(model, loss_kw, train=True)

    def step(state, batch):
        rng = jax.random.fold_in(state["rng"], state["step"])
        n = batch["points"].shape[0]
        first = jax.lax.axis_index(axis_name) * n if axis_name is not None else 0
        keys = jax.vmap(lambda r: jax.random.fold_in(rng, r))(first + jnp.arange(n, dtype=jnp.int32))

        def loss_fn(params):
            loss, (terms, stats) = jax.vmap(one, in_axes=(None, None, 0, 0))(params, state["batch_stats"], batch, keys)
            return jnp.mean(loss), (terms, stats)

        (loss, (terms, stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        terms = jax.tree_util.tree_map(lambda x: jnp.mean(x, axis=0), terms)
        stats = jax.tree_util.tree_map(lambda x: jnp.mean(x, axis=0), stats)
        if axis_name is not None:
            grads, loss, terms, stats = jax.lax.pmean((grads, loss, terms, stats), axis_name)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        lr = loop.learning_rate(state["lr"], state["step"])
        params = jax.tree_util.tree_map(lambda p, u: p - lr * u, state["params"], updates)
        new = dict(state, params=params, batch_stats=stats, opt_state=opt_state, step=state["step"] + 1)
        return new, dict(terms, loss=loss, lr=lr)

    return step


def make_eval_fn(model: ContactGraspNet, loss_kw: dict, batch_norm: str = "running") -> Callable:
    """jit (params, batch_stats, example) -> (loss, terms) as the estimator runs the network:
    ``batch_norm`` 'running' (running statistics) or 'cloud' (the cloud's own, dropout off)."""
    if batch_norm == "cloud":
        no_drop = model.clone(head_dropout=(0.0,) * len(model.head_dropout))
        one = make_example_loss(no_drop, loss_kw, train=True)
    else:
        one = make_example_loss(model, loss_kw, train=False)

    def fn(params, batch_stats, ex):
        loss, (terms, _) = one(params, batch_stats, ex, jax.random.PRNGKey(0))
        return loss, terms
    return jax.jit(fn)


# ----------------------------------------------------------------------------- export

def export_weights(workdir: Path, cfg, mcfg: CgnConfig, params, batch_stats, step: int) -> None:
    """workdir/weights + workdir/cgn.json: the trained network as ``convert.load_weights`` reads it,
    with how the estimator must feed it (camera frame, the trained cloud size, the pose clamp)."""
    meta = {"source": "gsj cgn-train", "step": int(step), "init": str(cfg.init), "model": mcfg.to_dict(),
            **({"init_from": str(cfg.init_from)} if cfg.init == "trained" else {}),
            INFERENCE: {"frame": "camera", "num_points": int(cfg.data.num_points),
                        "gripper_depth_m": float(mcfg.gripper_depth), "gripper_width_m": float(mcfg.gripper_width),
                        **{k: v for k, v in placement_of(cfg).items() if k.endswith("clearance_m")},
                        "depth_m": float(cfg.inference.depth_m), "tip_offset_m": float(cfg.inference.tip_offset_m),
                        "batch_norm": str(cfg.inference.get("batch_norm", "running")),
                        "crop_margin_m": float(cfg.data.get("crop_margin", 0.0))}}
    variables = jax.device_get({"params": params, "batch_stats": batch_stats})
    convert.save_weights(workdir, variables, meta)


# ----------------------------------------------------------------------------- the loop

def format_terms(m: dict) -> str:
    return (f"loss {m['loss']:.4f} (confidence {m['confidence']:.4f}, adds {m['adds']:.4f}, width {m['width']:.6f}"
            f"; {m['positives']:.1f} positive centres, adds on them {m['adds_positives']:.4f} m)")


def make_sources(cfg, log=print):
    """(train source, validation source or None) for ``cfg`` (the world's views)."""
    return world_sources(cfg, log)


def train(cfg, workdir, *, log: Callable[[str], None] = print, sources=None) -> dict:
    """Trains (or resumes) Contact-GraspNet in ``workdir``; returns a summary dict.

    sources: (train, val or None) example sources instead of ``cfg.data``'s world (tests).
    Errors (GsjError, before anything is written where possible): bad settings, a workdir of
    another config, imported weights of another network size, a non-finite loss.
    """
    workdir = Path(workdir)
    check_config(cfg)
    budget.check_cgn(cfg)   # sizes the machine cannot hold (data.num_points=1e8): refused before allocating
    imported = load_imported(cfg, log)   # of another size: refused before anything is read or written
    # --- devices
    n_dev = int(cfg.num_devices)
    par_ = trainer.Parallel(cfg.parallel, jax.local_devices()[:n_dev] if n_dev > 0 else None)
    par.check_batch_size(int(cfg.batch_size), par_.n_devices)
    n_proc, pid = jax.process_count(), jax.process_index()
    per_process = int(cfg.batch_size) // n_proc
    rows_here = slice(pid * per_process, (pid + 1) * per_process)
    log(f"devices: {par_.describe()}; global batch {cfg.batch_size}")

    # --- workdir, config, data (a workdir that never made a checkpoint is replaced: gsj.train.workdir)
    wd.check(workdir, cfg, "cgn", RESUMABLE_KEYS)
    targets.set_view_cache(int(cfg.data.get("cache_views", targets.CACHE_VIEWS)))
    train_src, val_src = sources if sources is not None else make_sources(cfg, log)
    train_src = augmented(train_src, cfg)   # training views only: validation sees the views as they are
    if len(train_src) == 0:
        raise GsjError("no training examples")
    log(f"data: {len(train_src)} training views" + (f", {len(val_src)} validation views" if val_src else ""))
    trainer.claim(workdir, cfg, "cgn", RESUMABLE_KEYS, log=log)

    # --- model, optimiser, state
    model = make_model(cfg)
    steps_per_epoch = max(1, len(train_src) // int(cfg.batch_size))
    tx, schedule = loop.make_optimizer(cfg.optim, steps_per_epoch)
    state = init_state(cfg, model, tx, schedule, log, imported)
    n_params = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(state["params"]))
    total = int(cfg.max_steps)
    log(f"model: Contact-GraspNet, {n_params:,} parameters, {cfg.data.num_points} points, centres "
        f"{list(model.cfg.centers)}; {total} steps of {cfg.batch_size} clouds")

    # --- the family: its step, batches (a function of the step), logging, validation, export
    loss_kw = loss_settings(cfg)
    eval_fn = make_eval_fn(model, loss_kw, str(cfg.inference.get("batch_norm", "running"))) if val_src is not None and int(cfg.eval_every_steps) > 0 else None
    seed, bsz = int(cfg.seed), int(cfg.batch_size)

    def evaluate(st, step):
        h = jax.device_get(par_.host_state(st))
        sums = None
        for i in range(len(val_src)):
            ex = val_src.example(i, np.random.default_rng([seed, 2, i]))
            loss, terms = eval_fn(h["params"], h["batch_stats"], ex)
            t = dict(jax.device_get(terms), loss=loss)
            sums = t if sums is None else {k: sums[k] + t[k] for k in t}
        ev = {k: float(v) / len(val_src) for k, v in sums.items()}
        return ev, f"step {step}: validation {format_terms(ev)}"

    every, eval_every = int(cfg.checkpoint_every_steps), int(cfg.eval_every_steps)
    family = trainer.Family(
        name="cgn", resumable=RESUMABLE_KEYS, state=state, total_steps=total, batch_size=bsz,
        log_every=int(cfg.log_every_steps), keep=int(cfg.keep_checkpoints),
        make_step=lambda ax: make_train_step(model, tx, loss_kw, axis_name=ax),
        # 0-based step s's batch trains step s + 1; module lookup at call time: tests replace step_batch
        batches=trainer.StepBatches(lambda s: globals()["step_batch"](train_src, s, bsz, seed, rows_here), total,
                                    int(cfg.data.get("workers", 1))),
        log_line=lambda step, m: f"step {step}: {format_terms({k[len('train/'):]: v for k, v in m.items()})}",
        evaluate=evaluate if eval_fn is not None else None,
        eval_at=lambda s: s % max(eval_every, 1) == 0 or s == total,
        save_at=lambda s: every > 0 and s % every == 0,
        on_save=lambda h, step: export_weights(workdir, cfg, model.cfg, h["params"], h["batch_stats"], step))
    out = trainer.run(family, cfg, workdir, par_, log=log)
    h, last = out["state"], {k[len("train/"):]: v for k, v in out["last"].items() if k.startswith("train/")}
    last.update({f"val_{k}": v for k, v in out["last_eval"].items()})
    return dict(step=int(h["step"]), seconds=out["seconds"], start=out["start"], params=h["params"],
                batch_stats=h["batch_stats"], **last)
