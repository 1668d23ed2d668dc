"""Per-grasp predictions of a trained supervisor over a split, and the ``predictions/<split>.npz`` format.

The file holds, per grasp (N,): p_overconfident float32, est_score float32, min_friction
float32 (continuous, inf = no contact), min_friction_ladder float32 (-1 = fails / collides /
empty), collision, empty bool, object_id, scene, view int32; plus camera, a 0-d '<U' string,
grasp (N, 17) float32 when known, and checkpoint_step, a 0-d int64 (-1 unknown), when known.
Written with ``np.savez_compressed`` (never pickle).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from gsj import atomic
from gsj.errors import GsjError, require
from gsj.train.data import make_loader, pad_batch

PER_GRASP = {
    "p_overconfident": np.float32, "est_score": np.float32, "min_friction": np.float32,
    "min_friction_ladder": np.float32, "collision": np.bool_, "empty": np.bool_,
    "object_id": np.int32, "scene": np.int32, "view": np.int32,
}
OPTIONAL = {"grasp": np.float32}
RAW_KEYS = tuple(k for k in PER_GRASP if k != "p_overconfident")
ORDER_KEY = "_position"   # a row's position in its split (not written to the file)


def validate_predictions(preds: dict, source: str = "predictions") -> dict:
    """Checks keys, shapes and values; returns a copy with canonical dtypes (GsjError naming source)."""
    missing = [k for k in list(PER_GRASP) + ["camera"] if k not in preds]
    require(not missing, f"{source}: missing arrays {missing}; it must hold {sorted(PER_GRASP) + ['camera']} "
                         f"(write it with gsj eval)")
    out = {}
    n = np.asarray(preds["p_overconfident"]).reshape(-1).shape[0]
    for k, dtype in PER_GRASP.items():
        v = np.asarray(preds[k])
        require(v.ndim == 1 and v.shape[0] == n,
                f"{source}: {k} must have shape ({n},) like p_overconfident, got {v.shape}")
        out[k] = v.astype(dtype)
    p = out["p_overconfident"]
    require(not np.isnan(p).any() and bool(np.all((p >= 0) & (p <= 1))),
            f"{source}: p_overconfident must be probabilities in [0, 1] without NaN (a NaN from gsj eval "
            f"means the checkpoint's model outputs NaN: check its training loss)")
    def refuse_bad(key, bad, what, note=""):
        k = int(bad.sum())
        require(k == 0, f"{source}: {key} has {k} {what} value{'s' if k > 1 else ''} of {n} (first at row "
                        f"{int(np.flatnonzero(bad)[0]) if k else -1}){note}: not a label; re-run gsj eval on "
                        "records written by gsj prep")

    # a non-finite est_score would count as labelled (inf > tau_score) and a NaN as never
    refuse_bad("est_score", ~np.isfinite(out["est_score"]), "non-finite (NaN or inf)")
    refuse_bad("min_friction", np.isnan(out["min_friction"]) | np.isneginf(out["min_friction"]), "NaN or -inf",
               "; inf = no contact is its only non-finite value")
    refuse_bad("min_friction_ladder", ~np.isfinite(out["min_friction_ladder"]), "non-finite (NaN or inf)",
               "; -1 = fails")
    camera = np.asarray(preds["camera"])
    require(camera.dtype.kind == "U" and camera.ndim == 0,
            f"{source}: camera must be a 0-d unicode string array, got dtype {camera.dtype} shape {camera.shape}")
    out["camera"] = camera
    if "grasp" in preds:
        g = np.asarray(preds["grasp"], np.float32)
        require(g.shape == (n, 17), f"{source}: grasp must have shape ({n}, 17), got {g.shape}")
        out["grasp"] = g
    if "checkpoint_step" in preds:
        step = np.asarray(preds["checkpoint_step"])
        require(step.ndim == 0 and step.dtype.kind in "iu", f"{source}: checkpoint_step must be a 0-d integer")
        out["checkpoint_step"] = step.astype(np.int64)
    return out


def save_predictions(path, preds: dict) -> Path:
    """Validates and writes preds to path (.npz, atomic, no pickle); returns the path."""
    path = Path(path)
    clean = validate_predictions(preds, source=str(path))
    atomic.remove_stale_temporaries(path)
    atomic.save_npz(path, **clean)
    return path


def load_predictions(path) -> dict:
    """Reads a predictions .npz written by ``save_predictions``; GsjError if missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise GsjError(f"predictions file {path} does not exist (run: gsj eval --workdir DIR --split SPLIT)")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise GsjError(f"predictions file {path} is not a readable .npz ({type(e).__name__}: {e}); "
                       f"re-run gsj eval") from e
    return validate_predictions(data, source=str(path))


def collect_predictions(apply_fn: Callable[[dict], np.ndarray], batches: Iterable[dict], *, camera: str = "",
                        progress=None, keep_order: bool = False) -> dict:
    """Runs apply_fn on every batch and keeps the valid rows.

    apply_fn: batch dict -> (B,) p_overconfident (a jitted function of fixed-shape batches);
    batches: supervisor batches (records contract: ``valid`` (B,) bool marks real rows of a
    padded last batch). Returns the predictions dict (see module docstring); with ``keep_order``
    also ``ORDER_KEY``, each row's position in its split (for ``gather_predictions``).
    """
    parts: dict[str, list] = {k: [] for k in list(PER_GRASP) + ["grasp", ORDER_KEY]}
    for batch in batches:
        valid = np.asarray(batch["valid"], bool) if "valid" in batch else None
        p = np.asarray(apply_fn(batch), np.float32).reshape(-1)
        keep = valid if valid is not None else np.ones(p.shape[0], bool)
        require(p.shape[0] == keep.shape[0], f"model returned {p.shape[0]} values for a batch of {keep.shape[0]}")
        parts["p_overconfident"].append(p[keep])
        for k in RAW_KEYS:
            require(k in batch, f"supervisor batch has no {k!r} (records contract); cannot write predictions")
            parts[k].append(np.asarray(batch[k])[keep])
        if "grasp" in batch:
            parts["grasp"].append(np.asarray(batch["grasp"], np.float32)[keep])
        if keep_order:
            key = "record_index" if "record_index" in batch else "scene"
            require(key in batch, "supervisor batch has neither 'record_index' nor 'scene'; cannot order predictions")
            parts[ORDER_KEY].append(np.asarray(batch[key], np.int64)[keep])
        if progress is not None:
            progress.update(int(keep.sum()))
    out = {}
    for k, dtype in PER_GRASP.items():
        out[k] = np.concatenate(parts[k]).astype(dtype) if parts[k] else np.zeros((0,), dtype)
    if parts["grasp"] and len(parts["grasp"]) == len(parts["p_overconfident"]):
        out["grasp"] = np.concatenate(parts["grasp"]).astype(np.float32)
    if keep_order:
        out[ORDER_KEY] = np.concatenate(parts[ORDER_KEY]) if parts[ORDER_KEY] else np.zeros((0,), np.int64)
    out["camera"] = np.asarray(str(camera))
    return out


def gather_predictions(local: dict) -> dict:
    """Every process's share of a split's predictions -> the whole split, in the one-process order.

    local: ``collect_predictions(..., keep_order=True)`` of this process's share (the loaders
    give process p the grasps i with i % n == p). The rows of all processes are gathered
    (``multihost_utils.process_allgather``: every process gets the whole) and sorted by their
    position in the split (``record_index``; ``scene`` for the synthetic source, where it is the
    sample's index), so the result equals the one-process predictions row for row.
    """
    import jax
    from jax.experimental import multihost_utils

    if jax.process_count() == 1:
        return {k: v for k, v in local.items() if k != ORDER_KEY}
    n = int(local[ORDER_KEY].shape[0])
    counts = np.asarray(multihost_utils.process_allgather(np.asarray([n], np.int32))).reshape(-1)
    m = int(counts.max())
    keys = [k for k in list(PER_GRASP) + ["grasp", ORDER_KEY] if k in local]

    def padded(v):
        v = np.asarray(v)
        v = v.astype(np.uint8) if v.dtype == np.bool_ else v
        v = v.astype(np.int32) if v.dtype == np.int64 else v  # jax without x64: 32-bit (positions < 2**31)
        return np.concatenate([v, np.zeros((m - n,) + v.shape[1:], v.dtype)])

    stacked = multihost_utils.process_allgather({k: padded(local[k]) for k in keys}, tiled=False)
    out = {}
    order = np.concatenate([np.asarray(stacked[ORDER_KEY])[i, :c] for i, c in enumerate(counts)]).astype(np.int64)
    perm = np.argsort(order, kind="stable")
    require(bool(np.all(np.diff(order[perm]) > 0)),
            "the processes' prediction shares overlap (a grasp predicted twice); every process must run "
            "the same gsj eval command with its own process_id")
    for k in keys:
        if k == ORDER_KEY:
            continue
        v = np.concatenate([np.asarray(stacked[k])[i, :c] for i, c in enumerate(counts)])[perm]
        dtype = PER_GRASP.get(k, OPTIONAL.get(k))
        out[k] = v.astype(dtype)
    out["camera"] = local["camera"]
    return out


def prediction_batches(cfg, split: str, *, batch_size: int, records_dir: str | None = None,
                       process_index: int = 0, process_count: int = 1) -> Iterable[dict]:
    """Fixed-size batches of EVERY grasp of ``split`` (eligible or not), in order; last one padded.

    With ``process_count`` > 1: this process's share, the grasps i with i % process_count ==
    process_index (the loaders' sharding), in order.

    cfg: the training config (``cfg.data.source`` 'records' or 'synthetic'). Records come from
    ``gsj.records.make_supervisor_loader(..., eligible_only=False, drop_remainder=False)``;
    every batch has ``batch_size`` rows (padding rows have valid=False), so a jitted model
    compiles once.
    """
    require(int(batch_size) > 0, f"batch size must be positive, got {batch_size}")
    source = cfg.data.source
    if source == "synthetic":
        it = make_loader(cfg, split, batch_size=batch_size, shuffle=False, seed=0, num_epochs=1,
                         drop_remainder=False, process_index=process_index, process_count=process_count)
    elif source == "records":
        rdir = records_dir or cfg.data.records_dir
        if not rdir or not Path(rdir).exists():
            raise GsjError(f"records dir {rdir!r} does not exist (config.json key data.records_dir of the "
                           f"workdir; pass --records-dir DIR to point elsewhere)")
        try:
            from gsj.records import make_supervisor_loader
        except ImportError as e:
            raise GsjError(f"the records loader (gsj.records.make_supervisor_loader) is not available: {e}") from e
        it = make_supervisor_loader(rdir, split, tau_score=cfg.data.tau_score, tau_mu=cfg.data.tau_mu,
                                    friction=cfg.data.friction, eligible_only=False, batch_size=batch_size,
                                    shuffle=False, seed=0, num_epochs=1, drop_remainder=False,
                                    process_index=process_index, process_count=process_count)
    else:
        raise GsjError(f"config key data.source={source!r}: expected 'records' or 'synthetic'")
    for batch in it:
        batch = dict(batch)
        if "label" not in batch:  # pad_batch sizes batches by their label column
            batch["label"] = np.zeros(len(batch["valid"]), np.int32)
        yield pad_batch(batch, batch_size)


def split_size(cfg, split: str, records_dir: str | None = None) -> int | None:
    """Number of grasps of ``split`` (for the progress bar); None when it cannot be told cheaply."""
    try:
        if cfg.data.source == "synthetic":
            return int(cfg.data.synthetic_train if split == cfg.data.train_split else cfg.data.synthetic_test)
        from gsj.records.loader import open_records
        return int(open_records(records_dir or cfg.data.records_dir).num_examples(split))
    except Exception:  # the loader itself reports a bad records dir or split clearly
        return None


def records_camera(records_dir, default: str = "") -> str:
    """The camera a records dir was prepped for (its prep.json), else ``default``.

    The records are the truth: a supervisor preset's ``data.camera`` is only a default name.
    """
    meta = Path(str(records_dir)) / "prep.json" if records_dir else None
    if meta is None or not meta.is_file():
        return default
    try:
        return str(json.loads(meta.read_text()).get("camera") or default)
    except ValueError as e:
        raise GsjError(f"{meta}: not valid JSON ({e}); re-run gsj prep for {records_dir}") from e


def load_supervisor(workdir, step: int | None = None):
    """(training config, jitted apply_fn) of the supervisor in ``workdir`` at checkpoint ``step`` (default latest)."""
    try:
        from gsj.train.inference import load_for_inference
    except ImportError as e:
        raise GsjError(f"gsj.train.inference is not available ({e}); cannot load a trained supervisor") from e
    workdir = Path(workdir)
    require((workdir / "config.json").is_file(),
            f"{workdir} is not a training workdir (no config.json); run gsj train --workdir {workdir} first")
    return load_for_inference(workdir, step)


def available_splits(workdir, records_dir: str | None = None) -> list[str] | None:
    """The splits of the workdir's records (their prep.json), None when not told cheaply (synthetic source)."""
    from gsj import configlib
    path = Path(workdir) / "config.json"
    if not path.is_file():
        return None
    cfg = configlib.config_from_json(path.read_text())
    if cfg.data.source != "records":
        return None
    meta = Path(str(records_dir or cfg.data.records_dir)) / "prep.json"
    try:
        return sorted(json.loads(meta.read_text())["splits"])
    except (OSError, ValueError, KeyError):
        return None


def predict_split(workdir, split: str = "test", *, step: int | None = None, batch_size: int | None = None,
                  records_dir: str | None = None, progress: bool = True, loaded=None) -> tuple[dict, dict]:
    """Predictions of the supervisor in ``workdir`` (checkpoint ``step``, default latest) on ``split``.

    loaded: ``load_supervisor(workdir, step)``'s result, to predict several splits with one
    compile. Returns (predictions dict as in the module docstring, info dict(step, batch_size,
    records_dir, camera, source)). Nothing is written. Under ``jax.distributed`` (several
    processes) each process predicts its share and all get the whole split, in the one-process
    order (``gather_predictions``); every process must call it.
    """
    import jax

    workdir = Path(workdir)
    cfg, apply_fn = loaded if loaded is not None else load_supervisor(workdir, step)
    if step is None:
        step = latest_checkpoint_step(workdir)
    bs = int(batch_size or cfg.batch_size)
    camera = records_camera(records_dir or cfg.data.get("records_dir", ""), str(cfg.data.get("camera", "") or ""))
    share = dict(process_index=jax.process_index(), process_count=jax.process_count())
    several = share["process_count"] > 1
    bar = None
    if progress and share["process_index"] == 0:
        from tqdm import tqdm
        bar = tqdm(desc=f"predict {split}", unit=" grasps", dynamic_ncols=True,
                   total=split_size(cfg, split, records_dir))
    try:
        preds = collect_predictions(apply_fn, prediction_batches(cfg, split, batch_size=bs, records_dir=records_dir,
                                                                 **share),
                                    camera=camera, progress=bar, keep_order=several)
    finally:
        if bar is not None:
            bar.close()
    if several:  # each process predicted its share; every process gets the whole split, in order
        preds = gather_predictions(preds)
    require(preds["p_overconfident"].shape[0] > 0, f"split {split!r} of {cfg.data.source} data has no grasps")
    preds["checkpoint_step"] = np.asarray(-1 if step is None else int(step), np.int64)
    info = dict(step=step, batch_size=bs, records_dir=str(records_dir or cfg.data.get("records_dir", "")),
                camera=camera, source=str(cfg.data.source))
    return preds, info


def latest_checkpoint_step(workdir) -> int | None:
    """The largest step directory under WORKDIR/checkpoints (orbax layout), None if none."""
    d = Path(workdir) / "checkpoints"
    steps = [int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit()] if d.is_dir() else []
    return max(steps) if steps else None


def predictions_path(workdir, split: str) -> Path:
    """WORKDIR/predictions/<split>.npz."""
    return Path(workdir) / "predictions" / f"{split}.npz"
