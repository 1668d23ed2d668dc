"""The ZF rectangle detector's training family: data, anchor targets, loss, pure step, the run.

The network, anchors and inference (forward, NMS, IoU, top-N accuracy) are
``gsj.rects.detect``'s; the loop is the trainer skeleton's (``gsj.train.trainer``: config guard,
resume, NaN policy, metrics.jsonl + TensorBoard, checkpoints, progress; jit over a Mesh or pmap).

Anchor targets follow py-faster-rcnn's ``anchor_target_layer``: an anchor is negative when its
best IoU with every ground truth is < 0.3, positive when >= 0.7 or when it is the best anchor of
some ground truth (ties included); 256 anchors per image are sampled, at most half positive, the
rest negative (random, from the step's rng). Loss: softmax cross-entropy over the sampled
anchors + smooth L1 (sigma 3) on the positives' (dx, dy, dw, dh), both normalised by the number
sampled (py-faster-rcnn's outside weights), averaged over the batch. All of it runs inside one
jitted step, vectorised over anchors and images. Train state: a plain dict {params, opt, step};
the step's rng is fold_in(seed key, step). Checkpoints hold the state and the batch order's
position. ``load_detector`` reads a workdir's params (no optimiser built or read).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gsj import atomic, configlib
from gsj.configlib import DETECTOR_RULES, check_settings
from gsj.errors import GsjError, require
from gsj.models import anchors as an
from gsj.models.zf import prepare_input
from gsj.records.rect_records import load_rect_split
from gsj.rects.detect import Detector, all_anchors, evaluate_split, in_channels, make_model
from gsj.train import budget, trainer
from gsj.train import checkpoints as ck
from gsj.train import parallel as par
from gsj.train import workdir as wd
from gsj.train.trainer import Parallel
from gsj.train.metrics import MetricWriter


# -------------------- Data: records splits in memory, batch order, flips ---------------------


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
    require(bool(cfg.data.records_dir), "--config.data.records_dir is empty: give a 'gsj rect-prep' output directory")
    return resize_split(load_rect_split(cfg.data.records_dir, split, int(cfg.data.max_boxes)), int(cfg.data.image_size))


class BatchOrder:
    """Epoch-wise random order of a split's rows; its position is the checkpointed data state."""

    def __init__(self, n: int, batch_size: int, seed: int, epoch: int = 0, index: int = 0):
        self.n, self.batch_size, self.seed, self.epoch, self.index = n, batch_size, seed, epoch, index

    def next(self) -> np.ndarray:
        rows = []
        while len(rows) < self.batch_size:
            perm = np.random.default_rng([self.seed, self.epoch]).permutation(self.n)
            take = perm[self.index:self.index + self.batch_size - len(rows)]
            rows.extend(take.tolist())
            self.index += len(take)
            if self.index >= self.n:
                self.epoch, self.index = self.epoch + 1, 0
        return np.asarray(rows)

    def state(self) -> dict:
        return {"epoch": self.epoch, "index": self.index}


def flip_batch(rng: np.random.Generator, rgb, depth_m, boxes):
    """Mirrors a random half of a batch left-right (boxes follow; padding rows stay -1)."""
    return flip_rows(rng.random(len(rgb)) < 0.5, rgb, depth_m, boxes)


def step_flips(seed: int, step: int, n: int):
    """The (n,) bool mirror mask of the global batch of 0-based step ``step``: a function of
    (seed, step) alone, so a run resumed at any step flips exactly as the uninterrupted one."""
    return np.random.default_rng([int(seed), 0x666C6970, int(step)]).random(int(n)) < 0.5


def flip_rows(flip, rgb, depth_m, boxes):
    """Mirrors the rows where ``flip`` (B,) bool holds left-right (boxes follow; padding rows stay -1)."""
    flip = np.asarray(flip, bool)
    w = rgb.shape[2]
    rgb, depth_m, boxes = rgb.copy(), depth_m.copy(), boxes.copy()
    rgb[flip] = rgb[flip][:, :, ::-1]
    depth_m[flip] = depth_m[flip][:, :, ::-1]
    b = boxes[flip]
    valid = b[..., 2] >= 0
    nb = b.copy()
    nb[..., 0], nb[..., 2] = w - 1 - b[..., 2], w - 1 - b[..., 0]
    boxes[flip] = np.where(valid[..., None], nb, -1.0)
    return rgb, depth_m, boxes


# -------------------- Training: anchor targets, loss, optimizer, state, the jitted step ------


def anchor_targets(rng, anchors, gt, num_gt, *, positive_iou=0.7, negative_iou=0.3, per_image=256,
                   positive_fraction=0.5, allowed_border=-1.0, image_size=None):
    """Sampled anchor labels and regression targets of one image (jnp, jit-able).

    anchors (A, 4), gt (G, 4) padded boxes, num_gt () int -> (positive (A,) bool,
    negative (A,) bool, targets (A, 4)); positive and negative are the sampled sets.
    """
    a = anchors.shape[0]
    valid = jnp.arange(gt.shape[0]) < num_gt
    iou = jnp.where(valid[None, :], an.box_iou(anchors, gt, xp=jnp), -1.0)         # (A, G)
    max_iou = iou.max(axis=1)
    arg = iou.argmax(axis=1)
    gt_max = iou.max(axis=0)                                                          # (G,)
    is_best = jnp.any((iou == gt_max[None, :]) & valid[None, :] & (gt_max[None, :] > 0), axis=1)
    labels = jnp.full((a,), -1, jnp.int32)
    labels = jnp.where(max_iou < negative_iou, 0, labels)
    labels = jnp.where(is_best | (max_iou >= positive_iou), 1, labels)
    if image_size is not None:   # allowed_border < 0 keeps every anchor (traced: no recompiles)
        inside = ((anchors[:, 0] >= -allowed_border) & (anchors[:, 1] >= -allowed_border)
                  & (anchors[:, 2] < image_size + allowed_border) & (anchors[:, 3] < image_size + allowed_border))
        labels = jnp.where(inside | (allowed_border < 0), labels, -1)
    k_pos, k_neg = jax.random.split(rng)

    def sample(mask, key, limit):
        r = jnp.where(mask, jax.random.uniform(key, (a,)), 2.0)
        rank = jnp.argsort(jnp.argsort(r))
        return mask & (rank < limit)
    pos = sample(labels == 1, k_pos, int(per_image * positive_fraction))
    neg = sample(labels == 0, k_neg, per_image - pos.sum())
    targets = an.encode_boxes(anchors, gt[arg], xp=jnp)
    return pos, neg, targets


def smooth_l1(x, sigma: float = 3.0):
    """py-faster-rcnn's smooth L1: 0.5 (sigma x)^2 if |x| < 1/sigma^2, else |x| - 0.5/sigma^2."""
    s2 = sigma * sigma
    ax = jnp.abs(x)
    return jnp.where(ax < 1.0 / s2, 0.5 * s2 * x * x, ax - 0.5 / s2)


def rpn_loss(out, pos, neg, targets, sigma: float, box_weight: float):
    """Per-batch loss: out logits (B, h, w, n, 2), deltas (B, h, w, n, 4); pos/neg (B, A);
    targets (B, A, 4) -> (loss, dict of scalars)."""
    b = pos.shape[0]
    logits = out["logits"].reshape(b, -1, 2)
    deltas = out["deltas"].reshape(b, -1, 4)
    sampled = (pos | neg).astype(jnp.float32)
    count = jnp.maximum(sampled.sum(axis=1), 1.0)
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, pos.astype(jnp.int32))
    cls = ((ce * sampled).sum(axis=1) / count).mean()
    box = ((smooth_l1(deltas - targets, sigma).sum(-1) * pos).sum(axis=1) / count).mean()
    acc = (((logits[..., 1] > logits[..., 0]) == pos) * sampled).sum() / jnp.maximum(sampled.sum(), 1.0)
    loss = cls + box_weight * box
    return loss, dict(loss=loss, cls_loss=cls, box_loss=box, anchor_acc=acc,
                      positives=pos.sum(axis=1).mean().astype(jnp.float32))


def make_optimizer(cfg):
    o = cfg.optim
    lr = optax.exponential_decay(float(o.lr), transition_steps=int(o.decay_every), decay_rate=float(o.decay_factor),
                                 staircase=True)
    parts = []
    if float(o.weight_decay) > 0:
        parts.append(optax.add_decayed_weights(float(o.weight_decay)))
    if o.name == "sgd":
        parts.append(optax.sgd(lr, momentum=float(o.momentum)))
    elif o.name == "adam":
        parts.append(optax.adam(lr))
    else:
        raise GsjError(f"--config.optim.name={o.name!r}: use sgd or adam")
    return optax.chain(*parts), lr


def init_params(model, cfg, image_size: int, seed: int):
    """The ZF initialisation drawn with NumPy (no XLA compile): He-normal backbone kernels
    (std sqrt(2 / fan_in)), N(0, 0.01) head kernels (the seed's Gaussian), zero biases."""
    x = jax.ShapeDtypeStruct((1, image_size, image_size, in_channels(cfg)), jnp.float32)
    shapes = jax.eval_shape(lambda k, v: model.init(k, v), jax.random.PRNGKey(0), x)["params"]
    rng = np.random.default_rng(seed)

    def one(path, leaf):
        names = [getattr(p, "key", str(p)) for p in path]
        if names[-1] == "bias":
            return jnp.zeros(leaf.shape, leaf.dtype)
        std = 0.01 if names[0].startswith("rpn_") else np.sqrt(2.0 / np.prod(leaf.shape[:-1]))
        return jnp.asarray(rng.normal(0.0, std, leaf.shape).astype(np.float32))
    return jax.tree_util.tree_map_with_path(one, shapes)


def init_state(cfg, model, image_size: int, key=None):
    """The train state {params, opt, step}; params from ``init_params`` with ``cfg.seed``."""
    tx, _ = make_optimizer(cfg)
    params = init_params(model, cfg, image_size, int(cfg.seed))
    return {"params": params, "opt": tx.init(params), "step": jnp.zeros((), jnp.int32)}


def make_train_step(cfg, model, image_size: int, axis_name: str | None = None):
    """The pure step (state, batch) -> (state, metrics); batch: rgb (B,S,S,3) uint8, depth_m (B,S,S),
    boxes (B,G,4), num_boxes (B,).

    The loss is the mean over the global batch under jit (any Mesh) and pmap (``axis_name``:
    gradients and metrics are ``pmean``-ed; each device samples its images' anchors with the keys
    the global batch's images get under jit, so both train the same network).
    """
    tx, lr_fn = make_optimizer(cfg)
    anchors = jnp.asarray(all_anchors(cfg, image_size))
    t = cfg.targets
    base_key = jax.random.PRNGKey(int(cfg.seed) + 1)
    targets_fn = jax.vmap(lambda k, g, n: anchor_targets(
        k, anchors, g, n, positive_iou=float(t.positive_iou), negative_iou=float(t.negative_iou),
        per_image=int(t.per_image), positive_fraction=float(t.positive_fraction),
        allowed_border=float(t.allowed_border), image_size=image_size))
    mode = cfg.data.input_mode
    sigma, box_weight = float(cfg.loss.sigma), float(cfg.loss.box_weight)

    def step(state, batch):
        rgb, depth_m, boxes, num_boxes = batch["rgb"], batch["depth_m"], batch["boxes"], batch["num_boxes"]
        key = jax.random.fold_in(base_key, state["step"])
        n = rgb.shape[0]
        if axis_name is None:
            keys = jax.random.split(key, n)
        else:   # this device's rows of the global batch's keys
            devices = jax.lax.psum(1, axis_name)
            keys = jax.lax.dynamic_slice_in_dim(jax.random.split(key, n * devices),
                                                jax.lax.axis_index(axis_name) * n, n)
        pos, neg, targets = targets_fn(keys, boxes, num_boxes)
        x = prepare_input(rgb, depth_m, mode)

        def loss_fn(params):
            return rpn_loss(model.apply({"params": params}, x), pos, neg, targets, sigma, box_weight)
        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        if axis_name is not None:
            grads, metrics = jax.lax.pmean((grads, metrics), axis_name)
        updates, opt = tx.update(grads, state["opt"], state["params"])
        params = optax.apply_updates(state["params"], updates)
        metrics["lr"] = lr_fn(state["step"])
        return dict(state, params=params, opt=opt, step=state["step"] + 1), metrics
    return step


# -------------------- A trained detector ------------------------------------------------------


def load_detector(workdir, step: int | None = None) -> Detector:
    """The detector of a ``gsj detector-train`` workdir (latest checkpoint unless ``step``)."""
    workdir = Path(workdir)
    cfg_path = workdir / "config.json"
    require(cfg_path.exists(), f"{cfg_path}: missing; is {workdir} a 'gsj detector-train' workdir?")
    cfg = configlib.config_from_json(json.dumps(wd.stored_config(workdir)))
    family = wd.config_family(cfg)
    require(family == "detector", f"{workdir} is " + (f"a {wd.FAMILIES[family][0]} workdir" if family else
            "not a detector workdir") + f" ({cfg_path} is no detector config); give the --workdir of a "
            "`gsj detector-train` run")
    try:
        info = json.loads((workdir / "detector.json").read_text()) if (workdir / "detector.json").exists() else {}
    except (UnicodeDecodeError, ValueError) as e:
        raise GsjError(f"{workdir}/detector.json: not valid JSON ({e}); re-run detector-train") from e
    require(isinstance(info, dict), f"{workdir}/detector.json: not a JSON object; re-run detector-train")
    require("image_size" in info, f"{workdir}/detector.json: missing or without image_size; re-run detector-train")
    manager = ck.make_manager(workdir, max_to_keep=None)
    step = ck.latest_step(manager) if step is None else step
    if step is None:
        raise GsjError(f"{workdir}/checkpoints: no checkpoint; run gsj detector-train first")
    model = make_model(cfg)
    size = int(info["image_size"])
    x = jax.ShapeDtypeStruct((1, size, size, in_channels(cfg)), jnp.float32)
    abstract = {"params": jax.eval_shape(lambda k, v: model.init(k, v), jax.random.PRNGKey(0), x)["params"]}
    try:
        restored = ck.restore_subtree(manager, abstract, step)
    finally:
        manager.close()
    return Detector(cfg, restored["params"], size)


# -------------------- The loop ---------------------------------------------------------------

# Keys a resumed run may change (none changes what a step computes): how long it runs, its logging,
# how many checkpoints it keeps, the processes it runs in.
RESUMABLE_KEYS = ("progress", "num_steps", "keep_checkpoints", "distributed", "log_every_steps",
                  "checkpoint_every_steps", "eval")


class RowBatches(trainer.Batches):
    """A loaded split's rows in ``BatchOrder``, mirrored by ``step_flips``; the state is the order's position.

    Every process draws the same global order and flips and takes its block of rows.
    """

    def __init__(self, cfg, train: dict):
        self.cfg, self.train = cfg, train
        self.order = BatchOrder(len(train["rgb"]), int(cfg.batch_size), int(cfg.seed))
        self.step = 0

    def start(self, step: int, saved) -> None:
        self.step = int(step)
        if saved:
            self.order.epoch, self.order.index = int(saved["epoch"]), int(saved["index"])

    def take(self) -> dict:
        rows = self.order.next()
        flip = step_flips(int(self.cfg.seed), self.step, len(rows)) if self.cfg.data.random_flip else None
        self.step += 1
        rows, flip = par.process_block(rows), None if flip is None else par.process_block(flip)
        tr = self.train
        rgb, depth, boxes = tr["rgb"][rows], tr["depth_m"][rows], tr["boxes"][rows]
        if flip is not None:
            rgb, depth, boxes = flip_rows(flip, rgb, depth, boxes)
        return {"rgb": rgb, "depth_m": depth, "boxes": boxes, "num_boxes": tr["num_boxes"][rows]}

    def state(self):
        return self.order.state()


def train_detector(cfg, workdir, *, train_data: dict | None = None, eval_data: dict | None = None,
                   log=print) -> dict:
    """Trains (or resumes) in ``workdir``; returns the closing summary.

    train_data / eval_data: loaded splits (as ``load_detector_split``) instead of the records.
    """
    workdir = Path(workdir)
    wd.require_family(cfg, "detector")
    check_settings(cfg, DETECTOR_RULES, "the detector config")  # before anything is written
    in_channels(cfg)
    make_optimizer(cfg)          # bad input fails before anything is written
    # Several processes: each feeds its block of every global batch; process 0 writes the files.
    par.maybe_initialize_distributed(cfg.get("distributed"), global_batch=int(cfg.batch_size))
    par.check_process_batch(int(cfg.batch_size), jax.process_count())
    par_ = Parallel(cfg.get("parallel", "jit"))
    par.check_batch_size(int(cfg.batch_size), par_.n_devices)
    is_main = jax.process_index() == 0
    info = budget.detector_records_info(cfg) if train_data is None else None
    if info is not None:   # the splits are padded and resized when loaded: refused before that
        budget.check_detector(cfg, budget.detector_image_size(cfg, info[0]), info[1],
                              info[2] if eval_data is None else 0)
    elif int(cfg.data.image_size) > 0:
        budget.check_detector(cfg, int(cfg.data.image_size))
    train = train_data if train_data is not None else load_detector_split(cfg, cfg.data.train_split)
    evald = eval_data if eval_data is not None else (
        load_detector_split(cfg, cfg.data.eval_split) if cfg.data.records_dir else None)
    size = int(train["rgb"].shape[1])
    require(train["rgb"].shape[1] == train["rgb"].shape[2], "detector crops must be square")
    require(size >= 32, f"image size {size}: the ZF stride-16 map needs >= 32 px")
    budget.check_detector(cfg, size)
    if not is_main:
        log = lambda s: None  # noqa: E731  (process 0 reports)
    # A workdir with checkpoints of another config is refused (resuming them would restore another
    # model); one that never made a checkpoint is replaced (gsj.train.workdir, as gsj train).
    trainer.claim(workdir, cfg, "detector", RESUMABLE_KEYS, log=log)
    if is_main:
        atomic.write_json(workdir / "detector.json", {"image_size": size,
                                                      "num_anchors": int(all_anchors(cfg, size).shape[0]),
                                                      "train_images": int(len(train["rgb"]))})
    model = make_model(cfg)
    state = init_state(cfg, model, size)
    every = int(cfg.checkpoint_every_steps)
    family = trainer.Family(
        name="detector", resumable=RESUMABLE_KEYS, state=state, total_steps=int(cfg.num_steps),
        batch_size=int(cfg.batch_size), log_every=int(cfg.log_every_steps), keep=int(cfg.keep_checkpoints),
        make_step=lambda ax: make_train_step(cfg, model, size, ax), batches=RowBatches(cfg, train),
        save_at=lambda s: every > 0 and s % every == 0, desc="detector-train",
        nan_advice="lower --config.optim.lr")
    out = trainer.run(family, cfg, workdir, par_, log=log)
    last = {k[len("train/"):]: v for k, v in out["last"].items() if k.startswith("train/")}
    summary = dict(step=out["step"], seconds=out["seconds"], **{k: last.get(k) for k in ("loss", "cls_loss", "box_loss")})
    params = out["state"]["params"]
    if evald is not None and is_main:   # the closing test figures: one process, its first device
        detector = Detector(cfg, params, size)
        ev = evaluate_split(detector, evald, float(cfg.eval.iou_threshold))
        summary["test_top1"] = float(ev["top_n"][0])
        summary["test_top3"] = float(ev["top_n"][min(2, len(ev["top_n"]) - 1)])
        summary["top_boxes"] = ev["detections"]["boxes"]
        with MetricWriter(workdir) as writer:
            writer.write(int(out["step"]), {"test/top1": summary["test_top1"], "test/top3": summary["test_top3"]})
    summary["params"] = params
    return summary
