"""Orbax checkpoints of a train-state pytree plus the data iterator's state (as JSON, no pickle).

One checkpoint step holds two items: ``state`` (any pytree of arrays: params, optimiser
state, step, rng keys as uint32 key data) and ``data`` (a JSON-serialisable dict, e.g. a grain
iterator's ``get_state()`` decoded to text). Orbax writes each step under a temporary name and
renames it when complete, so a run killed mid-save leaves the previous checkpoint intact.
"""

from __future__ import annotations

import base64
import json
import sys
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from gsj.errors import GsjError


def make_manager(workdir, max_to_keep: int | None = 3, save_interval_steps: int = 1, *,
                 subdir: str = "checkpoints", async_save: bool = False) -> ocp.CheckpointManager:
    """A CheckpointManager over ``workdir/<subdir>`` with items ``state`` and ``data``.

    save_interval_steps: ``save`` stores only steps divisible by it (``force=True`` overrides).
    async_save: write in a background thread (call ``wait(manager)`` before reading back).
    """
    directory = (Path(workdir) / subdir).absolute()
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, save_interval_steps=save_interval_steps, create=True,
        enable_async_checkpointing=async_save)
    return ocp.CheckpointManager(directory, options=options, item_names=("state", "data"))


def encode_data_state(data_state) -> dict | None:
    """Makes an iterator state JSON-safe: bytes (grain's ``get_state()``) become {"__bytes__": b64}."""
    if data_state is None:
        return None
    if isinstance(data_state, (bytes, bytearray)):
        return {"__bytes__": base64.b64encode(bytes(data_state)).decode("ascii")}
    json.dumps(data_state)  # raises TypeError early if not JSON-serialisable
    return {"__json__": data_state}


def decode_data_state(stored):
    """Inverse of encode_data_state."""
    if stored is None:
        return None
    if "__bytes__" in stored:
        return base64.b64decode(stored["__bytes__"])
    return stored.get("__json__")


def save(manager: ocp.CheckpointManager, step: int, state, data_state=None, *, force: bool = False) -> bool:
    """Saves ``state`` (pytree) and ``data_state`` (JSON dict, bytes or None) at ``step``.

    Returns whether a checkpoint was written (the manager's interval may skip the step).
    Refuses a state with NaN/inf in a floating leaf (GsjError) so a diverged run can never
    replace a good checkpoint.
    """
    bad = [jax.tree_util.keystr(path) for path, leaf in jax.tree_util.tree_leaves_with_path(state)
           if np.issubdtype(np.asarray(jax.device_get(leaf)).dtype, np.floating)
           and not np.all(np.isfinite(np.asarray(jax.device_get(leaf))))]
    if bad:
        raise GsjError(f"refusing to checkpoint step {step}: non-finite values in {', '.join(bad[:5])} "
                       "(the previous checkpoint is kept; lower the learning rate)")
    payload = {"__none__": True} if data_state is None else encode_data_state(data_state)
    return manager.save(int(step), args=ocp.args.Composite(
        state=ocp.args.StandardSave(state), data=ocp.args.JsonSave(payload)), force=force)


def wait(manager: ocp.CheckpointManager) -> None:
    """Blocks until pending (async) saves are finished."""
    manager.wait_until_finished()


def latest_step(manager: ocp.CheckpointManager) -> int | None:
    """The newest complete checkpoint step, or None."""
    return manager.latest_step()


def kept(manager: ocp.CheckpointManager) -> str:
    """What a failed run leaves behind, for its message: the checkpoint kept, or that there is none."""
    last = manager.latest_step()
    if last is None:
        return "no checkpoint was written, so the same --workdir takes the corrected command"
    return f"the checkpoint at step {last} is kept"


def _is_event_loop_noise(unraisable) -> bool:
    exc = getattr(unraisable, "exc_value", None)
    if isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed":
        return True
    code = getattr(getattr(unraisable, "object", None), "cr_code", None)   # an orbax read's coroutine, closed
    return code is not None and "orbax" in str(getattr(code, "co_filename", ""))


def silence_orbax_thread_noise() -> None:
    """Drops the thread noise of a failed restore, for the rest of the process.

    When one array of a checkpoint fails to read, orbax closes its event loop while TensorStore
    still completes the other reads; each completion's callback then fails on the closed loop
    and is reported through ``sys.unraisablehook`` from TensorStore's threads ("RuntimeError:
    Event loop is closed", or the read's coroutine closed with its error), and each failed read's task, garbage-collected later, is logged by
    asyncio ("Task exception was never retrieved"): one traceback per array, 100-4000 lines
    after the one-line error. Those two reports are dropped (the error itself is raised);
    every other report goes where it went.
    """
    previous = sys.unraisablehook
    if getattr(previous, "_gsj_orbax_filter", False):
        return
    import logging

    logging.getLogger("asyncio").addFilter(
        lambda record: not str(record.msg).startswith("Task exception was never retrieved"))

    def hook(unraisable):
        if not _is_event_loop_noise(unraisable):
            previous(unraisable)
    hook._gsj_orbax_filter = True
    sys.unraisablehook = hook


_SHAPE_WORDS = ("not compatible with the stored shape", "tree structure", "Missing keys", "Unexpected keys",
                "do not match", "mismatch", "not found in")


def restore_failure(directory, step: int, e: Exception) -> GsjError:
    """The one-line error of a checkpoint that could not be restored: of another model, or damaged."""
    where = Path(directory) / str(step)
    text = " ".join(str(e).split())
    first = text[:240] + ("..." if len(text) > 240 else "")
    cause = e.__cause__ if e.__cause__ is not None else e.__context__
    if cause is not None and type(e) is Exception:   # orbax wraps TensorStore's reason: show that
        first = " ".join(str(cause).split())[:240]
    if any(w.lower() in text.lower() for w in _SHAPE_WORDS):
        return GsjError(f"checkpoint {where} holds a model of another size or layout than the config asks for "
                        f"({type(e).__name__}: {first}); restore it with the config it was trained with "
                        "(its workdir's config.json) or train into a new --workdir")
    return GsjError(f"checkpoint {where} is truncated or damaged ({type(e).__name__}: {first}); remove that step "
                    "folder to fall back on an earlier checkpoint, or train again into a new --workdir")


def abstract_like(state):
    """A pytree of ShapeDtypeStruct (with the leaves' shardings) to restore into."""
    def one(x):
        sharding = getattr(x, "sharding", None)
        return jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype if sharding is None else x.dtype,
                                    sharding=sharding)
    return jax.tree_util.tree_map(one, state)


def checked_step(manager: ocp.CheckpointManager, step: int | None) -> int | None:
    """``step``, or the latest if None (None: no checkpoint); GsjError naming the available steps
    when ``step`` has no checkpoint."""
    step = manager.latest_step() if step is None else int(step)
    if step is not None and step not in manager.all_steps():
        raise GsjError(f"no checkpoint for step {step} in {manager.directory} "
                       f"(available: {sorted(manager.all_steps())})")
    return step


def restore(manager: ocp.CheckpointManager, abstract_state, step: int | None = None):
    """Restores ``(state, data_state)`` at ``step`` (default: latest); None if there is none.

    abstract_state: a pytree of arrays or ShapeDtypeStruct with the saved structure (its
    shardings decide where the restored arrays live).
    """
    step = checked_step(manager, step)
    if step is None:
        return None
    if not all(isinstance(x, jax.ShapeDtypeStruct) for x in jax.tree_util.tree_leaves(abstract_state)):
        abstract_state = abstract_like(abstract_state)
    try:
        restored = manager.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract_state), data=ocp.args.JsonRestore()))
    except (GsjError, MemoryError, KeyboardInterrupt):
        raise
    except OSError as e:
        if e.filename is not None:   # a permission / missing-file error names its path: the boundary says it
            raise
        silence_orbax_thread_noise()
        raise restore_failure(manager.directory, step, e) from e
    except Exception as e:  # a stored file's content is untrusted input: one line, not orbax's traceback
        silence_orbax_thread_noise()
        raise restore_failure(manager.directory, step, e) from e
    payload = restored["data"] if isinstance(restored["data"], dict) or restored["data"] is None else None
    if restored["data"] is not None and payload is None:
        raise restore_failure(manager.directory, step, ValueError(f"data item is {type(restored['data']).__name__}"))
    data_state = None if (payload is None or payload.get("__none__")) else decode_data_state(payload)
    return restored["state"], data_state


def restore_subtree(manager: ocp.CheckpointManager, abstract_subtree: dict, step: int | None = None):
    """Restores only the keys of ``abstract_subtree`` (e.g. ``{"params": ..., "step": ...}``) from the
    ``state`` item at ``step`` (default: latest), without building the rest (the optimiser's
    moments are neither needed nor read); None if there is no checkpoint. The leaves are placed
    on this process's first device unless the abstract leaves carry a sharding.
    """
    step = checked_step(manager, step)
    if step is None:
        return None
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    abstract = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=getattr(x, "sharding", None) or device),
        abstract_subtree)
    args = jax.tree_util.tree_map(lambda x: ocp.ArrayRestoreArgs(sharding=x.sharding), abstract)
    path = Path(manager.directory) / str(step) / "state"
    try:
        with ocp.PyTreeCheckpointer() as c:
            return c.restore(path, args=ocp.args.PyTreeRestore(abstract, restore_args=args, partial_restore=True))
    except (GsjError, MemoryError, KeyboardInterrupt):
        raise
    except OSError as e:
        if e.filename is not None:
            raise
        silence_orbax_thread_noise()
        raise restore_failure(manager.directory, step, e) from e
    except Exception as e:  # a stored file's content is untrusted input: one line
        silence_orbax_thread_noise()
        raise restore_failure(manager.directory, step, e) from e
