"""The supervisor trainer, read top to bottom: one pure step, jit / pmap wrappers, the loop.

State is a plain dict pytree ``{params, opt_state, step, rng, acc}``; ``acc`` holds the running
sums of the current logging window (loss numerator/denominator, confusion counts) so that a
resumed run logs exactly what the uninterrupted run logs. The step is pure,
``(state, batch) -> (state, metrics)``, with ``rng = fold_in(rng, step)``. ``parallel='jit'``
shards the batch over a 1-D ``Mesh`` (``NamedSharding``) and replicates the state;
``parallel='pmap'`` maps the same step over local devices with ``lax.pmean`` of the gradients.
Both compute the weighted mean NLL of the *global* batch, so they agree to float rounding.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gsj.atomic import write_text
from gsj.errors import GsjError
from gsj.models import supervisor as sup
from gsj.train import budget, losses, trainer
from gsj.train.trainer import Parallel  # noqa: F401  (the trainer's; loop.Parallel for its users)
from gsj.train import workdir as wd
from gsj.train import data as tdata
from gsj.train import parallel as par

# Config keys that may change between a run and its resumption (they do not change the trajectory).
# Keys a run may change when it resumes: none changes what a step computes (data.workers: cgn-train's
# input threads, each batch a function of its step alone).
RESUMABLE_KEYS = ("progress", "max_steps", "distributed", "keep_checkpoints", "compilation_cache_dir",
                  "data.workers")
_TINY = 1e-12


# ----------------------------------------------------------------------------- optimiser, state

class StepSchedule:
    """lr(step) = lr * factor ** #{boundaries <= step}: ``factor`` after each of ``decay_epochs``.

    step is the 0-based index of the update (epoch e starts at step e * steps_per_epoch). The
    numbers live in the train state (``state()``), not in the compiled step, so one compiled
    program serves every dataset size and learning rate.
    """

    def __init__(self, lr: float, decay_epochs, factor: float, steps_per_epoch: int):
        self.lr, self.factor = float(lr), float(factor)
        self.boundaries = np.asarray([int(round(float(e) * steps_per_epoch)) for e in decay_epochs], np.int32)

    def __call__(self, step: int) -> float:
        return self.lr * self.factor ** int(np.sum(int(step) >= self.boundaries))

    def state(self) -> dict:
        return {"base": jnp.float32(self.lr), "factor": jnp.float32(self.factor),
                "boundaries": jnp.asarray(self.boundaries, jnp.int32)}


def learning_rate(lr_state: dict, step):
    """The traced lr of ``StepSchedule.state()`` at 0-based ``step``."""
    k = jnp.sum((step >= lr_state["boundaries"]).astype(jnp.float32))
    return lr_state["base"] * lr_state["factor"] ** k


def make_optimizer(optim_cfg, steps_per_epoch: int):
    """Adam (optax.scale_by_adam; the step scales by -lr) and its StepSchedule.

    Returns (optax transformation without the learning rate, StepSchedule). Same updates as
    ``optax.adam(lr)``, optionally after global-norm clipping.
    """
    schedule = StepSchedule(optim_cfg.lr, optim_cfg.decay_epochs, optim_cfg.decay_factor, steps_per_epoch)
    tx = optax.scale_by_adam(b1=float(optim_cfg.b1), b2=float(optim_cfg.b2), eps=float(optim_cfg.eps))
    if float(optim_cfg.grad_clip_norm) > 0:
        tx = optax.chain(optax.clip_by_global_norm(float(optim_cfg.grad_clip_norm)), tx)
    return tx, schedule


def zero_acc():
    """Empty running sums of a logging window."""
    return {"loss_num": jnp.zeros((), jnp.float32), "loss_den": jnp.zeros((), jnp.float32),
            "confusion": jnp.zeros((2, 2), jnp.int32)}


def init_state(model, tx, schedule: StepSchedule, seed: int, num_points: int, crop_size: int,
               class_weights=(1.0, 1.0)) -> dict:
    """A fresh train state: params from ``seed`` (sup.init_params), zero optimiser moments."""
    params = sup.init_params(model, seed, num_points, crop_size)
    return {"params": params, "opt_state": jax.jit(tx.init)(params), "step": jnp.zeros((), jnp.int32),
            "rng": jax.random.PRNGKey(int(seed) + 1), "acc": zero_acc(),
            "class_weights": jnp.asarray(class_weights, jnp.float32), "lr": schedule.state()}


# ----------------------------------------------------------------------------- pure steps

def make_train_step(model, tx, *, log_every: int, axis_name: str | None = None) -> Callable:
    """The pure step ``(state, batch) -> (state, metrics)``.

    batch: points (B,P,3), mask (B,P), choose (B,P), depth (B,S,S) mm, grasp (B,17), label (B,),
    valid (B,). metrics: loss (weighted mean NLL of the global batch) and accuracy of this step.
    With ``axis_name`` (pmap) the per-device sums are combined with ``lax.pmean``/``psum``.
    The class weights are a state leaf (``state["class_weights"]``, (2,)), not a constant, so
    one compiled step serves every dataset.
    """
    log_every = max(1, int(log_every))

    def step(state, batch):
        rng = jax.random.fold_in(state["rng"], state["step"])
        # Each example's row in the global batch keys its dropout mask (sup.example_dropout), so
        # the pmap step (B/n rows per device) drops what the jit step drops on the whole batch.
        n = batch["label"].shape[0]
        if "row" not in batch:  # the host's rows (loop._prepare) hold under several processes too
            first = jax.lax.axis_index(axis_name) * n if axis_name is not None else 0
            batch = dict(batch, row=first + jnp.arange(n, dtype=jnp.int32))

        def loss_fn(params):
            log_probs = model.apply({"params": params}, batch, train=True, rngs={"dropout": rng})
            num, den = losses.weighted_nll_terms(log_probs, batch["label"], batch["valid"],
                                                 state["class_weights"])
            return num, (den, log_probs)

        (num, (den, log_probs)), grad_num = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        confusion = losses.confusion_counts(jnp.argmax(log_probs, -1), batch["label"], batch["valid"])
        if axis_name is not None:
            # grad of sum_i w_i nll_i / sum_i w_i over the global batch = pmean(grad_num) / pmean(den).
            grad_num = jax.lax.pmean(grad_num, axis_name)
            den_mean = jax.lax.pmean(den, axis_name)
            num, den = jax.lax.psum(num, axis_name), jax.lax.psum(den, axis_name)
            confusion = jax.lax.psum(confusion, axis_name)
        else:
            den_mean = den
        grads = jax.tree_util.tree_map(lambda g: g / jnp.maximum(den_mean, _TINY), grad_num)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        lr = learning_rate(state["lr"], state["step"])
        params = jax.tree_util.tree_map(lambda p, u: p - lr * u, state["params"], updates)
        fresh = (state["step"] % log_every) == 0
        new = {"loss_num": num, "loss_den": den, "confusion": confusion}
        acc = jax.tree_util.tree_map(lambda a, n: jnp.where(fresh, jnp.zeros_like(a), a) + n, state["acc"], new)
        new_state = dict(state, params=params, opt_state=opt_state, step=state["step"] + 1, acc=acc)
        total = jnp.maximum(jnp.sum(confusion), 1)
        return new_state, {"loss": num / jnp.maximum(den, _TINY),
                           "accuracy": jnp.trace(confusion) / total}

    return step


def make_eval_step(model, *, axis_name: str | None = None) -> Callable:
    """The pure eval step ``(state, batch) -> {loss_num, loss_den, confusion}`` (sums over the batch)."""

    def step(state, batch):
        log_probs = model.apply({"params": state["params"]}, batch, train=False)
        num, den = losses.weighted_nll_terms(log_probs, batch["label"], batch["valid"], state["class_weights"])
        out = {"loss_num": num, "loss_den": den,
               "confusion": losses.confusion_counts(jnp.argmax(log_probs, -1), batch["label"], batch["valid"])}
        if axis_name is not None:
            out = jax.lax.psum(out, axis_name)
        return out

    return step


# ----------------------------------------------------------------------------- parallel wrappers

# ----------------------------------------------------------------------------- workdir, data

INFERENCE_INFO = "supervisor.json"   # the workdir's file of what inference needs besides the checkpoint
CROP_KEYS = ("radius_m", "num_points", "crop_size", "seed")


def records_meta(cfg) -> tuple[Path | None, dict | None]:
    """(path, contents) of the records' prep.json; (None, None) for the synthetic source or no
    records_dir, (path, None) when the file is absent (the loader reports a missing or unfinished
    records dir). GsjError, one line, when it cannot be read as JSON."""
    if cfg.data.source != "records" or not cfg.data.records_dir:
        return None, None
    path = Path(cfg.data.records_dir) / "prep.json"
    if not path.is_file():
        return path, None
    try:
        return path, json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise GsjError(f"{path}: cannot be read as JSON ({e}); rerun gsj prep into a fresh --out") from e


def inference_info(cfg) -> dict:
    """What inference needs besides the checkpoint: the records' crop settings (radius, P, S and
    seed of the gsj prep that cut them), their prep config, splits and camera, and how the network's
    inputs are fitted from them (data.num_points, data.crop_size, data.crop_fit). Read from the
    records' prep.json at train time, so that the workdir alone serves gsj filter / gsj.supervise."""
    info = {"model_input": {"num_points": int(cfg.data.num_points), "crop_size": int(cfg.data.crop_size),
                            "crop_fit": str(cfg.data.get("crop_fit", "center"))},
            "records_dir": None, "crop": None, "prep": None, "splits": {}, "camera": ""}
    path, meta = records_meta(cfg)
    if meta is None:
        return info
    pcfg = meta.get("config", {})
    missing = [k for k in CROP_KEYS if k not in pcfg]
    if missing:
        raise GsjError(f"{path}: its config lacks {missing}: not written by gsj prep; rerun gsj prep")
    return dict(info, records_dir=str(Path(cfg.data.records_dir).absolute()), crop={k: pcfg[k] for k in CROP_KEYS},
                prep=pcfg, splits=meta.get("splits", {}), camera=str(meta.get("camera", pcfg.get("camera", ""))))


def resolve_input_sizes(cfg):
    """``cfg`` with data.num_points / data.crop_size 0 replaced by the records' P / S.

    The crop is cut once, by gsj prep (its ``crop_size`` and ``num_points``): 0, the default,
    feeds the network the records as they are, so the paper's sizes are set in one place. A
    positive value is a deliberate reduction (the ``quick`` preset feeds 256 of 512 points and
    the 128 crop subsampled to 32). Resolved before the workdir's config is written, so a
    resumed run resolves to the same values; the synthetic source has no records to take them
    from and needs both set.
    """
    sizes = {"num_points": int(cfg.data.num_points), "crop_size": int(cfg.data.crop_size)}
    unset = [k for k, v in sizes.items() if v == 0]
    if not unset:
        return cfg
    path, meta = records_meta(cfg)
    if path is None:
        raise GsjError(f"config key data.{unset[0]}=0 means 'the records' size', but data.source="
                       f"{cfg.data.source!r} has no records: set --config.data.{unset[0]} to a positive size")
    if meta is None:
        raise GsjError(f"{path} is missing: data.{unset[0]}=0 takes the size from the records of gsj prep; "
                       "run gsj prep --out into that directory, or point --config.data.records_dir at its output")
    pcfg = meta.get("config", {})
    for k in unset:
        if int(pcfg.get(k, 0)) <= 0:
            raise GsjError(f"{path}: its config has no positive {k!r}: not written by gsj prep; rerun gsj prep")
    return with_record_sizes(cfg, int(pcfg["num_points"]), int(pcfg["crop_size"]))


def with_record_sizes(cfg, num_points: int, crop_size: int):
    """A copy of ``cfg`` whose data.num_points / data.crop_size 0 are records of these P and S
    (a positive value is kept). For code without records: benchmarks at the paper's sizes."""
    out = cfg.copy_and_resolve_references()
    for k, v in (("num_points", num_points), ("crop_size", crop_size)):
        if int(out.data[k]) == 0:
            out.data[k] = int(v)
    return out


def write_inference_info(workdir: Path, cfg) -> None:
    """workdir/supervisor.json := ``inference_info(cfg)`` (atomically)."""
    from gsj.atomic import write_json
    write_json(Path(workdir) / INFERENCE_INFO, inference_info(cfg))


def record_splits(cfg) -> dict | None:
    """{split: scene ids} of the records (their prep.json), checked to hold the train and eval splits.

    None for the synthetic source. GsjError when a split is missing (e.g. records prepped
    without a validation split) or when the eval split is the test split.
    """
    _, meta = records_meta(cfg)
    if meta is None:
        return None
    scenes = meta.get("split_scenes") or {k: sorted({int(s) for s, _ in v}) for k, v in meta.get("splits", {}).items()}
    for key in ("train_split", "eval_split"):
        name = cfg.data[key]
        if name not in scenes:
            raise GsjError(f"records dir {cfg.data.records_dir} has no split {name!r} (config key data.{key}; it has "
                           f"{', '.join(sorted(scenes))}); re-prep with config key val_fraction > 0 and at least "
                           "2 training scenes (validation scenes are carved out of the training scenes)")
    if cfg.data.eval_split == "test":
        raise GsjError("config key data.eval_split='test': per-epoch validation must not look at the test scenes; "
                       "use 'val' (carved out of the training scenes by gsj prep)")
    rank = {"train": 0, "val": 1, "test": 2}
    return {k: scenes[k] for k in sorted(scenes, key=lambda k: (rank.get(k, 3), k))}


def class_weights_for(cfg, train_labels: np.ndarray) -> np.ndarray:
    """(2,) float32 class weights: 'auto' = normalised 1/frequency of the training split, 'none' = 1."""
    mode = cfg.loss.class_weights
    if mode == "auto":
        return losses.class_weights_from_labels(train_labels)
    if mode == "none":
        return np.ones(2, np.float32)
    raise GsjError(f"config key loss.class_weights={mode!r}: expected 'auto' or 'none'")


def _prepare(cfg, batch, per_process_batch: int) -> dict:
    """A loader batch -> the step's host batch; with several processes plus ``row``, each example's row
    in the one-process global batch (``par.process_rows``), which keys its dropout mask (one
    process: the step's own arange, the same rows; the batch keeps its one-process structure)."""
    out = tdata.device_batch(tdata.pad_batch(batch, per_process_batch), cfg.data.num_points, cfg.data.crop_size,
                             cfg.data.get("crop_fit", "center"))
    if jax.process_count() > 1:
        out["row"] = par.process_rows(per_process_batch)
    return out


_PROCESS_KEYS = ("process_index", "process_count")


def global_data_state(state):
    """A loader state without this process's index / count: what every process's loader shares.

    Each process's loader yields its share of the same global batches (grain's position is the
    number of batches taken), so one stored state resumes any process count's run.
    """
    if isinstance(state, dict):
        return {k: v for k, v in state.items() if k not in _PROCESS_KEYS}
    return state


def local_data_state(state):
    """``global_data_state``'s result for this process's loader."""
    if isinstance(state, dict) and "grain" in state:
        return dict(state, process_index=jax.process_index(), process_count=jax.process_count())
    return state


# ----------------------------------------------------------------------------- evaluation

def evaluate(cfg, par_, eval_fn, state, split: str, per_process_batch: int) -> dict:
    """Table II metrics of ``split`` (all eligible samples, padded last batch) plus the loss."""
    it = tdata.make_loader(cfg, split, batch_size=per_process_batch, shuffle=False, seed=cfg.seed,
                           num_epochs=1, drop_remainder=False, process_index=jax.process_index(),
                           process_count=jax.process_count())
    totals = None
    for batch in it:
        out = eval_fn(state, par_.put_batch(_prepare(cfg, batch, per_process_batch)))
        totals = out if totals is None else jax.tree_util.tree_map(jnp.add, totals, out)
    if totals is None:
        raise GsjError(f"split {split!r} of {cfg.data.records_dir or 'the synthetic source'} has no eligible "
                       "samples to evaluate (check data.eval_split and the thresholds)")
    host = par_.scalars(totals)
    out = losses.table2_metrics(host["confusion"])
    counts = host["confusion"].sum(axis=1)
    out["majority_accuracy"] = float(counts.max() / max(counts.sum(), 1))
    out["loss"] = float(host["loss_num"] / max(float(host["loss_den"]), _TINY))
    return out


def format_eval(epoch: int, step: int, train_loss: float, m: dict, split: str = "val") -> str:
    return (f"epoch {epoch} step {step}: loss {train_loss:.4f} | {split} acc {m['accuracy']:.3f} "
            f"(majority {m['majority_accuracy']:.3f}), balanced {m['balanced_accuracy']:.3f} | overconfident P/R/F1 {m['overconfident_precision']:.3f}/"
            f"{m['overconfident_recall']:.3f}/{m['overconfident_f1']:.3f} | confident P/R/F1 "
            f"{m['confident_precision']:.3f}/{m['confident_recall']:.3f}/{m['confident_f1']:.3f}")


# ----------------------------------------------------------------------------- the loop

class LoaderBatches(trainer.Batches):
    """The supervisor's grain loader as the trainer's batches: one loader batch, padded to the step's
    host batch (``_prepare``), per step; its state is the loader's position shared by all processes."""

    def __init__(self, cfg, per_process_batch: int):
        self.cfg, self.per_process_batch = cfg, int(per_process_batch)
        self.it = tdata.make_loader(cfg, cfg.data.train_split, batch_size=self.per_process_batch, shuffle=True,
                                    seed=int(cfg.seed), num_epochs=int(cfg.num_epochs), drop_remainder=True,
                                    process_index=jax.process_index(), process_count=jax.process_count())
        self.step = 0

    def start(self, step: int, saved) -> None:
        self.step = int(step)
        if saved is not None:
            self.it.set_state(local_data_state(saved))

    def take(self) -> dict:
        self.step += 1
        try:
            batch = next(self.it)
        except StopIteration:
            raise GsjError(f"the training data ran out at step {self.step}") from None
        return _prepare(self.cfg, batch, self.per_process_batch)

    def state(self):
        return global_data_state(self.it.get_state())


def train_and_evaluate(cfg, workdir, *, log: Callable[[str], None] = print) -> dict:
    """Trains (or resumes) the supervisor of ``cfg`` in ``workdir``; returns the last eval metrics.

    Writes workdir/config.json, supervisor.json (what inference needs: ``write_inference_info``),
    metrics.jsonl + tb/ (process 0) and checkpoints/. Errors (GsjError): no eligible samples, a
    workdir of a different config, NaN loss, bad config. The loop is ``gsj.train.trainer``'s.
    """
    workdir = Path(workdir)
    from gsj.configlib import SUPERVISOR_RULES, check_settings
    wd.require_family(cfg, "supervisor")
    check_settings(cfg, SUPERVISOR_RULES, "the supervisor config")  # before anything is written
    cfg = resolve_input_sizes(cfg)   # data.num_points / data.crop_size 0: the records' P / S
    # --- processes, devices, compilation cache
    par.maybe_initialize_distributed(cfg.distributed, global_batch=int(cfg.batch_size))
    if cfg.get("compilation_cache_dir"):
        jax.config.update("jax_compilation_cache_dir", str(Path(cfg.compilation_cache_dir).absolute()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    par_ = Parallel(cfg.parallel)
    par.check_process_batch(int(cfg.batch_size), jax.process_count())
    par.check_batch_size(int(cfg.batch_size), par_.n_devices)
    budget.check_supervisor(cfg)  # sizes the machine cannot hold: refused before anything is allocated
    per_process_batch = int(cfg.batch_size) // jax.process_count()
    is_main = jax.process_index() == 0
    procs = f"; process {jax.process_index()} of {jax.process_count()}" if jax.process_count() > 1 else ""
    log(f"devices: {par_.describe()}; global batch {cfg.batch_size}{procs}")
    if not is_main:
        log = lambda s: None  # noqa: E731  (process 0 reports; the others train silently)

    # --- workdir and config (a workdir that never made a checkpoint is replaced: gsj.train.workdir)
    trainer.claim(workdir, cfg, "supervisor", RESUMABLE_KEYS, log=log)

    # --- splits: per-epoch validation on data.eval_split ('val', carved from the training scenes)
    splits = record_splits(cfg)
    if splits is not None:
        if is_main:
            write_text(workdir / "splits.json", json.dumps(splits, indent=1) + "\n")
        log("splits by scene: " + "; ".join(f"{k} {v}" for k, v in splits.items()) +
            f"; validating on {cfg.data.eval_split!r} each epoch")
    if is_main:
        write_inference_info(workdir, cfg)

    # --- input: class weights and epoch length from the training split's labels
    train_labels = tdata.split_labels(cfg, cfg.data.train_split)
    if len(train_labels) == 0:
        raise GsjError(f"split {cfg.data.train_split!r} of {cfg.data.records_dir or 'the synthetic source'} has "
                       f"no eligible samples (est_score > tau_score={cfg.data.tau_score}); lower data.tau_score "
                       "or prep more scenes")
    class_weights = class_weights_for(cfg, train_labels)
    counts = np.bincount(train_labels, minlength=2)
    log(f"train split: {len(train_labels)} eligible samples, {counts[1]} overconfident / {counts[0]} confident; "
        f"class weights (confident, overconfident) = ({class_weights[0]:.4f}, {class_weights[1]:.4f})")
    steps_per_epoch = len(train_labels) // int(cfg.batch_size)
    if steps_per_epoch == 0:
        raise GsjError(f"the training split has {len(train_labels)} eligible samples, fewer than one batch "
                       f"(batch_size={cfg.batch_size}); lower --config.batch_size")
    total_steps = int(cfg.num_epochs) * steps_per_epoch
    if int(cfg.max_steps) > 0:
        total_steps = min(total_steps, int(cfg.max_steps))

    # --- model, optimiser, state
    model = sup.from_config(cfg.model)
    tx, schedule = make_optimizer(cfg.optim, steps_per_epoch)
    state = init_state(model, tx, schedule, int(cfg.seed), cfg.data.num_points, cfg.data.crop_size, class_weights)
    n_params = sup.parameter_count(state["params"])
    log(f"model: {cfg.model.mode}, width {cfg.model.width}, {n_params:,} parameters; "
        f"{steps_per_epoch} steps/epoch, {total_steps} steps")

    # --- the family: its step, batches, logging, evaluation and checkpoint schedule
    axis = par.DATA_AXIS if cfg.parallel == "pmap" else None
    eval_fn = par_.eval_step(make_eval_step(model, axis_name=axis))
    split = cfg.data.eval_split
    last_train_loss = [float("nan")]

    def log_scalars(step, st, metrics):
        acc = par_.scalars(st["acc"])
        # The window restarts at multiples of log_every; a final partial window is its tail.
        loss = float(acc["loss_num"]) / max(float(acc["loss_den"]), _TINY)
        conf = acc["confusion"]
        last_train_loss[0] = loss
        return {"train/loss": loss, "train/accuracy": np.trace(conf) / max(conf.sum(), 1),
                "train/lr": float(schedule(step - 1))}

    def evaluate_at(st, step):
        m = evaluate(cfg, par_, eval_fn, st, split, per_process_batch)
        epoch = step // steps_per_epoch if step % steps_per_epoch == 0 else round(step / steps_per_epoch, 2)
        return m, format_eval(epoch, step, last_train_loss[0], m, split)

    every = int(cfg.checkpoint_every_steps)
    family = trainer.Family(
        name="supervisor", resumable=RESUMABLE_KEYS, state=state, total_steps=total_steps,
        batch_size=int(cfg.batch_size), log_every=int(cfg.log_every_steps), keep=int(cfg.keep_checkpoints),
        make_step=lambda ax: make_train_step(model, tx, log_every=cfg.log_every_steps, axis_name=ax),
        batches=LoaderBatches(cfg, per_process_batch), log_scalars=log_scalars, evaluate=evaluate_at,
        eval_at=lambda s: (s % steps_per_epoch == 0 and (s // steps_per_epoch) % max(1, int(cfg.eval_every_epochs)) == 0)
        or s == total_steps,
        eval_prefix=split, evaluate_when_done=True,
        save_at=lambda s: (every > 0 and s % every == 0) or (every <= 0 and s % steps_per_epoch == 0))
    return trainer.run(family, cfg, workdir, par_, log=log)["last_eval"]
