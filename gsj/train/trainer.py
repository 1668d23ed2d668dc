"""One trainer skeleton for gsj's training loops (supervisor, Contact-GraspNet, the ZF detector, ...).

A family (``Family``) supplies what is its own: a fresh train state (a dict pytree holding
``step``), a pure step ``make_step(axis_name)(state, batch) -> (state, metrics)`` with
``metrics["loss"]``, its batches (``Batches``: ``StepBatches`` for batches that are a function of
the step, or an adapter around a stateful loader), what it logs, how it evaluates and what it
does with a checkpoint. ``run`` owns the rest, the same for every family:

- **Config guard.** ``claim`` (``gsj.train.workdir``): a workdir whose checkpoints came from
  another config or another family is refused, one line naming the first differing key; a
  workdir that never made a checkpoint is replaced.
- **Resume.** The latest orbax checkpoint (``gsj.train.checkpoints``: state + the batches' JSON
  state) restored into the fresh state's structure; metrics.jsonl truncated to the start step,
  so a resumed run writes exactly what the uninterrupted run writes.
- **NaN policy.** The step is wrapped so that ``state["first_bad"]`` records the first update
  whose loss was not finite (-1: none; one int32 in the state, no host sync per step). It is
  checked at every logging step and before every checkpoint: the run stops with one line, the
  step, the checkpoint that is kept and the family's advice; no non-finite state is ever saved.
- **Metrics.** ``family.log_scalars`` at every ``log_every`` steps and at the last, plus
  ``perf/samples_per_s`` of the window, to metrics.jsonl and TensorBoard (process 0);
  evaluations as ``<eval_prefix>/<name>``.
- **Checkpoints.** At ``family.save_at(step)`` and at the last step (forced); ``on_save`` sees
  each saved host state (e.g. cgn-train exports inference weights beside it).
- **Progress.** A tqdm bar (disabled by ``progress=False`` and on processes other than 0) with
  the loss and samples/s; log lines go through the bar.
- **Parallelism.** ``gsj.train.trainer.Parallel``: jit over a 1-D Mesh (the state replicated, the
  batch sharded on its leading axis) or pmap over local devices; the step gets the pmap axis
  name and combines its gradients with ``lax.pmean`` itself.
"""

from __future__ import annotations

import collections
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from gsj.errors import GsjError
from gsj.train import checkpoints as ck
from gsj.train import metrics as tmetrics
from gsj.train import parallel as par
from gsj.train import workdir as wd

NAN_ADVICE = "lower --config.optim.lr or set --config.optim.grad_clip_norm"


# ----------------------------------------------------------------------------- parallelism

class Parallel:
    """Places state and batches and wraps pure steps for ``mode`` 'jit' (Mesh) or 'pmap'."""

    def __init__(self, mode: str, devices=None):
        if mode not in ("jit", "pmap"):
            raise GsjError(f"config key parallel={mode!r}: expected 'jit' or 'pmap'")
        self.mode = mode
        if mode == "jit":
            self.mesh = par.make_mesh(devices)
            self.n_devices = self.mesh.devices.size
        else:
            if jax.process_count() > 1:  # pmap over several processes needs the global device list,
                # global host transfers and checkpoints of its outputs: not built nor tested here
                raise GsjError(f"config key parallel='pmap' runs in one process; with {jax.process_count()} "
                               "processes (config key distributed) use parallel='jit' (the default)")
            self.devices = list(jax.local_devices() if devices is None else devices)
            self.n_devices = len(self.devices) * jax.process_count()

    def describe(self) -> str:
        if self.mode == "jit":
            return f"jit over a Mesh('data': {self.n_devices}) of {jax.devices()[0].platform} devices"
        return f"pmap over {len(self.devices)} local {self.devices[0].platform} devices"

    def train_step(self, step_fn):
        """(state, host batch) -> (state, metrics); the state stays on the devices (donated)."""
        if self.mode == "jit":
            rep = par.replicated_sharding(self.mesh)
            return jax.jit(step_fn, in_shardings=(rep, par.batch_sharding(self.mesh)),
                           out_shardings=(rep, rep), donate_argnums=(0,))
        return jax.pmap(step_fn, axis_name=par.DATA_AXIS, devices=self.devices, donate_argnums=(0,))

    def eval_step(self, step_fn):
        if self.mode == "jit":
            rep = par.replicated_sharding(self.mesh)
            return jax.jit(step_fn, in_shardings=(rep, par.batch_sharding(self.mesh)), out_shardings=rep)
        return jax.pmap(step_fn, axis_name=par.DATA_AXIS, devices=self.devices)

    def put_state(self, state):
        """Copies ``state`` onto the devices (fresh buffers: the steps donate them, the caller's stay valid)."""
        state = jax.device_get(state)
        if self.mode == "jit":
            return par.replicate_state(state, self.mesh)
        return par.pmap_replicate(state, self.devices)

    def host_state(self, state):
        """The state as one (unreplicated) copy, for checkpoints and inspection."""
        return state if self.mode == "jit" else par.pmap_unreplicate(state)

    def put_batch(self, batch: dict):
        if self.mode == "jit":
            return par.shard_batch(batch, self.mesh)
        return par.pmap_split_batch(batch, len(self.devices))

    def scalars(self, tree):
        """Device metrics -> numpy (first replica under pmap). Waits for the device."""
        host = par.to_host(tree)
        return host if self.mode == "jit" else jax.tree_util.tree_map(lambda x: x[0], host)


# ----------------------------------------------------------------------------- batches

class Batches:
    """The batches of a run: ``start(step, saved)``, then ``take()`` once per step.

    ``state()`` is what a checkpoint stores (JSON-safe or bytes) so that ``start`` of a resumed
    run continues exactly where the checkpointed run was.
    """

    def start(self, step: int, saved) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def take(self) -> dict:  # pragma: no cover - interface
        raise NotImplementedError

    def state(self):
        return None

    def close(self) -> None:
        pass


class Prefetcher:
    """``fn(step)`` for step = start, start + 1, ... < stop, in that order, each computed on one of
    ``workers`` threads up to ``workers`` steps ahead of the one taken (an input pipeline of
    NumPy / SciPy / embree work releases the GIL for most of its time:
    ``benchmarks/cgn_targets.py``, 1.59x the views/s on 2 threads of a 2-core machine). A batch
    depends only on its step, so the number of workers changes no result."""

    def __init__(self, fn: Callable[[int], dict], start: int, stop: int, workers: int = 1):
        self.fn, self.next, self.stop = fn, int(start), int(stop)
        self.pool = ThreadPoolExecutor(max_workers=max(1, int(workers)))
        self.pending = collections.deque()
        for _ in range(max(1, int(workers))):
            self._submit()

    def _submit(self) -> None:
        if self.next < self.stop:
            self.pending.append(self.pool.submit(self.fn, self.next))
            self.next += 1

    def take(self) -> dict:
        """The next step's batch (blocks until it is ready); re-raises the worker's error."""
        if not self.pending:
            raise IndexError("Prefetcher: no step left")
        f = self.pending.popleft()
        self._submit()
        return f.result()

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


class StepBatches(Batches):
    """Batches that are a pure function of the 0-based step (``fn(s)`` trains update s -> s + 1),
    prefetched on ``workers`` threads; the stored state is the step."""

    def __init__(self, fn: Callable[[int], dict], total_steps: int, workers: int = 1):
        self.fn, self.total, self.workers = fn, int(total_steps), int(workers)
        self.prefetch, self.step = None, 0

    def start(self, step: int, saved) -> None:
        self.step = int(step)
        self.prefetch = Prefetcher(self.fn, self.step, self.total, self.workers)

    def take(self) -> dict:
        self.step += 1
        return self.prefetch.take()

    def state(self):
        return {"step": int(self.step)}

    def close(self) -> None:
        if self.prefetch is not None:
            self.prefetch.close()


# ----------------------------------------------------------------------------- step-indexed data

def training_scenes(d, all_scenes) -> tuple[list[int], list[int], list[int]]:
    """(train, val, held-out test) scene ids of config section ``data``: data.train_scenes and
    data.val_scenes as given, or with train_scenes () gsj prep's split rule
    (``gsj.records.prep.split_scenes``: the last test_fraction of the scenes are test scenes,
    never trained on; val = val_scenes or the last val_fraction of the rest)."""
    val = [int(s) for s in d.val_scenes]
    if d.train_scenes:
        return [int(s) for s in d.train_scenes], val, []
    from gsj.records.prep import split_scenes

    split = split_scenes(dict(test_scenes=(), test_fraction=float(d.test_fraction), val_scenes=tuple(val),
                              val_fraction=float(d.val_fraction)), all_scenes)
    return split["train"], split["val"], split["test"]


def step_rows(step: int, batch_size: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(example index (B,), global row (B,)) of 0-based step ``step``: rows step*B .. step*B+B-1,
    each epoch of n rows in the permutation of (seed, epoch)."""
    rows = step * batch_size + np.arange(batch_size)
    idx = np.empty(batch_size, np.int64)
    for e in np.unique(rows // n):
        sel = rows // n == e
        idx[sel] = np.random.default_rng([seed, int(e)]).permutation(n)[rows[sel] % n]
    return idx, rows


def step_batch(source, step: int, batch_size: int, seed: int, rows_of_process=slice(None)) -> dict:
    """The host batch of 0-based ``step`` (this process's rows): stacked examples."""
    idx, rows = step_rows(step, batch_size, len(source), seed)
    exs = [source.example(int(i), np.random.default_rng([seed, 1, int(r)]))
           for i, r in zip(idx[rows_of_process], rows[rows_of_process])]
    return {k: np.stack([e[k] for e in exs]) for k in exs[0]}


# ----------------------------------------------------------------------------- the family

def _never(step: int) -> bool:
    return False


@dataclass
class Family:
    """What one training family supplies to ``run`` (see the module docstring).

    state: the fresh host train state (dict; ``step`` int32 ()); ``run`` adds ``first_bad``.
    make_step: axis_name (None under jit, the pmap axis under pmap) -> pure step.
    log_scalars: (step, device state, device metrics of the step) -> {name: float} written at a
      logging step (default: every metric as ``train/<name>``).
    evaluate: (device state, step) -> ({name: float}, line to log) at ``eval_at(step)``.
    save_at: whether to checkpoint after ``step`` (< total_steps; the last step always is).
    on_save: (host state, step) after each checkpoint (process 0 only).
    """

    name: str
    resumable: tuple
    state: dict
    make_step: Callable[[str | None], Callable]
    batches: Batches
    total_steps: int
    batch_size: int
    log_every: int = 100
    keep: int = 3
    save_at: Callable[[int], bool] = _never
    log_scalars: Callable[[int, Any, Any], dict] | None = None
    log_line: Callable[[int, dict], str | None] | None = None
    evaluate: Callable[[Any, int], tuple[dict, str]] | None = None
    eval_at: Callable[[int], bool] = _never
    eval_prefix: str = "val"
    evaluate_when_done: bool = False
    on_save: Callable[[dict, int], None] | None = None
    nan_advice: str = NAN_ADVICE
    desc: str | None = None
    extras: dict = field(default_factory=dict)


def claim(workdir, cfg, family: str, resumable, *, log=print) -> None:
    """The config guard (before anything else is written into ``workdir``): see gsj.train.workdir."""
    wd.claim(workdir, cfg, family, resumable, write=jax.process_index() == 0, log=log)


def with_nan_record(step_fn: Callable) -> Callable:
    """The step, also recording in ``state["first_bad"]`` the first update whose loss was not finite."""

    def step(state, batch):
        new, metrics = step_fn(state, batch)
        bad = ~jnp.isfinite(metrics["loss"])
        first = jnp.where((state["first_bad"] < 0) & bad, state["step"] + 1, state["first_bad"])
        return dict(new, first_bad=first.astype(jnp.int32)), metrics

    return step


def default_scalars(par_, state, metrics) -> dict:
    return {f"train/{k}": float(v) for k, v in par_.scalars(metrics).items()}


# ----------------------------------------------------------------------------- the loop

def run(family: Family, cfg, workdir, par_, *, log: Callable[[str], None] = print) -> dict:
    """Trains (or resumes) ``family`` in ``workdir`` (already claimed by ``claim``).

    Returns {start, step, seconds, last (the last logged scalars), last_eval, state (host)}.
    """
    workdir = Path(workdir)
    is_main = jax.process_index() == 0
    total = int(family.total_steps)
    state = dict(family.state, first_bad=jnp.full((), -1, jnp.int32))
    manager = ck.make_manager(workdir, max_to_keep=int(family.keep))
    start, saved = 0, None
    try:
        restored = ck.restore(manager, state)
        if restored is not None:
            state, saved = restored
            start = int(state["step"])
            log(f"resuming from the checkpoint at step {start}")
        if is_main:
            tmetrics.truncate_metrics(workdir, start)
        state = par_.put_state(state)
        axis = par.DATA_AXIS if par_.mode == "pmap" else None
        train_fn = par_.train_step(with_nan_record(family.make_step(axis)))
    except BaseException:
        manager.close()
        raise
    batches = family.batches
    scalars = family.log_scalars or (lambda step, s, m: default_scalars(par_, s, m))

    def check_finite(where: str) -> None:
        bad = int(np.asarray(par_.scalars(state["first_bad"])))
        if bad >= 0:
            raise GsjError(f"the loss became NaN/inf at step {bad} ({ck.kept(manager)}; {where}); {family.nan_advice}")

    def host_state() -> dict:
        return jax.device_get(par_.host_state(state))

    def save(step: int) -> None:
        check_finite(f"not saving step {step}")
        h = host_state()
        ck.save(manager, step, h, batches.state(), force=True)
        if is_main and family.on_save is not None:
            family.on_save(h, step)

    writer = tmetrics.MetricWriter(workdir, enabled=is_main)
    from tqdm.auto import tqdm
    bar = tqdm(total=total, initial=start, unit="step", desc=family.desc,
               disable=not cfg.get("progress", True) or not is_main, dynamic_ncols=True)
    say = log if bar.disable else bar.write
    last, last_eval, t0 = {}, {}, time.perf_counter()
    t_window, window = time.perf_counter(), 0
    every = max(1, int(family.log_every))

    def evaluate(step: int) -> dict:
        ev, line = family.evaluate(state, step)
        writer.write(step, {f"{family.eval_prefix}/{k}": v for k, v in ev.items()})
        if line:
            say(line)
        return ev

    try:
        batches.start(start, saved)
        for step in range(start + 1, total + 1):
            state, metrics = train_fn(state, par_.put_batch(batches.take()))
            window += 1
            bar.update(1)
            if step % every == 0 or step == total:
                check_finite(f"logging step {step}")
                m = scalars(step, state, metrics)
                sps = window * int(family.batch_size) / max(time.perf_counter() - t_window, 1e-9)
                last = writer.write(step, {**m, "perf/samples_per_s": sps})
                loss = next((v for k, v in m.items() if k.endswith("loss")), float("nan"))
                bar.set_postfix(loss=f"{loss:.4f}", samples_per_s=f"{sps:.2f}")
                if family.log_line is not None and (line := family.log_line(step, m)):
                    say(line)
                t_window, window = time.perf_counter(), 0
            if family.evaluate is not None and family.eval_at(step):
                last_eval = evaluate(step)
                t_window, window = time.perf_counter(), 0
            if step < total and family.save_at(step):
                save(step)
                say(f"saved checkpoint at step {step}")
        if start < total:
            save(total)
            say(f"saved checkpoint at step {total}")
        else:
            say(f"the run had finished (checkpoint at step {start})")
            if family.evaluate is not None and family.evaluate_when_done:
                last_eval = evaluate(start)
        ck.wait(manager)
        h = host_state()
        return dict(start=start, step=int(h["step"]), seconds=time.perf_counter() - t0, last=last,
                    last_eval=last_eval, state=h)
    finally:
        batches.close()
        bar.close()
        writer.close()
        manager.close()
