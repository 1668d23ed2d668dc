"""Shared by the benchmarks: machine facts, medians of timed reps, the interleaved matmul floor, one JSON line.

Each benchmark prints exactly one JSON line (the last line of its stdout):
``{"benchmark": NAME, "figures": {...}, "baseline": {...}, "ratio": {...}, "machine": {...}}``
where ``baseline`` is a floor or reference measured in the same run and ``ratio`` relates
the figures to it (these machines are shared and noisy: compare ratios, not raw numbers).

Timing rule of every benchmark: one warm-up call (compiling, caches), then ``REPS`` (>= 5)
timed calls, the median reported. A workload and its floor are timed *alternately* (rep i of
the workload, then rep i of the floor, ...), so both see the same load of the shared machine.

The matmul floor (benchmarks that report a fraction of dense-matmul FLOP/s: train, detector,
gpu_bench): a float32 ``n x n @ n x n`` matmul, jitted, on the default JAX device, timed
interleaved with the workload by :func:`interleaved_with_matmul`. ``n`` is one size for the
whole run: ``GSJ_BENCH_MATMUL_N`` when set (``make bench`` sets it to the best of
``MATMUL_SIZES`` measured once at the start, :func:`best_matmul_size`), else ``MATMUL_N``
(CPU) / ``MATMUL_N_ACCELERATOR`` (GPU/TPU).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time

REPS = 5                       # timed reps after warm-up, everywhere (the median is reported)
MATMUL_N = 1024                # CPU default floor size (2 cores: 10-60 ms a rep, cheap to interleave)
MATMUL_N_ACCELERATOR = 8192    # GPU default (large enough to saturate an H100-class device)
MATMUL_SIZES = (512, 1024, 2048)   # sizes make bench tries once (best median GFLOP/s wins)
FLOOR_REP_S = 0.25             # one floor rep: matmuls for at least this long (median per call)
# ... and at least this many calls: right after a large step (a paper-sized training step frees
# GBs) one matmul can stall for ~0.5 s, longer than FLOOR_REP_S; with 1-3 calls that stall was the
# median and the floor read 5-15 GFLOP/s instead of ~150-200 (fractions of matmul above 1).
FLOOR_MIN_CALLS = 7


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict:
    info = {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version()}
    try:
        import jax
        info["jax"] = jax.__version__
        info["device"] = str(jax.devices()[0].device_kind)
        info["platform"] = jax.default_backend()
    except Exception:  # a benchmark without jax still reports the machine
        pass
    try:
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    except OSError:
        pass
    return info


def median(xs) -> float:
    return float(statistics.median(xs))


def time_reps(fn, reps: int = REPS, warmup: int = 1) -> list[float]:
    """Seconds of each of ``reps`` timed calls of fn() after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def timeit(fn, *, reps: int = REPS, warmup: int = 1) -> float:
    """Median seconds per call of fn() over ``reps`` timed calls after ``warmup`` calls."""
    return median(time_reps(fn, reps, warmup))


def interleaved(fns: dict, reps: int = REPS, warmup: int = 1) -> dict[str, list[float]]:
    """Time several callables alternately: warm-up each, then rep i of each in turn.

    fns: name -> fn(); returns name -> list of ``reps`` seconds (the same load for all of them).
    """
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return times


def matmul_size() -> int:
    """The floor's matrix size for this run (see the module docstring)."""
    env = os.environ.get("GSJ_BENCH_MATMUL_N")
    if env:
        return int(env)
    import jax
    return MATMUL_N if jax.default_backend() == "cpu" else MATMUL_N_ACCELERATOR


def matmul_fn(n: int, dtype: str = "float32"):
    """fn() running one jitted n x n float32 matmul to completion, and its FLOPs (2 n^3)."""
    import jax
    import jax.numpy as jnp
    a = jnp.ones((n, n), dtype)
    b = jnp.ones((n, n), dtype)
    f = jax.jit(lambda x, y: x @ y)
    return (lambda: f(a, b).block_until_ready()), 2.0 * n ** 3


def best_matmul_size(sizes=MATMUL_SIZES, reps: int = REPS) -> dict:
    """Median matmul FLOP/s of each size (timed alternately), and the best size."""
    fns = {n: matmul_fn(n)[0] for n in sizes}
    for fn in fns.values():
        fn()
    times = {n: [] for n in sizes}
    for _ in range(reps):
        for n, fn in fns.items():
            times[n].append(matmul_rep(fn))
    rates = {n: 2.0 * n ** 3 / median(t) for n, t in times.items()}
    return {"best_n": max(rates, key=rates.get), "flops_per_s": {str(n): r for n, r in rates.items()}}


def matmul_rep(fn, min_s: float = FLOOR_REP_S, min_calls: int = FLOOR_MIN_CALLS) -> float:
    """One rep of the floor: fn() called until ``min_s`` seconds and ``min_calls`` calls have
    passed; the median seconds per call (a single 10 ms matmul would sample one instant of the
    load beside a workload step that may take seconds, and one stalled call must not be the
    median)."""
    out, start = [], time.perf_counter()
    while len(out) < min_calls or time.perf_counter() - start < min_s:
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return median(out)


def interleaved_with_matmul(workload, workload_flops: float, reps: int = REPS, warmup: int = 1,
                            n: int | None = None) -> dict:
    """Time workload() and the matmul floor alternately; achieved FLOP/s as a fraction of the floor.

    workload: fn() that runs one step to completion (block_until_ready inside);
    workload_flops: FLOPs of one call. Each of ``reps`` rounds times one workload call, then one
    floor rep (:func:`matmul_rep`). Returns seconds per call (median), the floor's FLOP/s
    (median), the fraction (median of the per-round fractions: each call against the floor
    measured right beside it) and the floor's size.
    """
    n = int(n or matmul_size())
    mm, mm_flops = matmul_fn(n)
    mm()
    for _ in range(warmup):
        workload()
    work, floor = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        workload()
        work.append(time.perf_counter() - t0)
        floor.append(matmul_rep(mm))
    fractions = [(workload_flops / w) / (mm_flops / m) for w, m in zip(work, floor)]
    return {"s_per_call": median(work), "matmul_flops_per_s": mm_flops / median(floor),
            "fraction_of_matmul": median(fractions), "matmul_n": n, "reps": reps,
            "achieved_flops_per_s": workload_flops / median(work)}


def cost_flops(compiled) -> float:
    """XLA's FLOPs of a compiled computation (``jax.jit(f).lower(...).compile()``); NaN if unknown."""
    cost = compiled.cost_analysis()
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else {}
    return float((cost or {}).get("flops", float("nan")))


def paper_sizes(cfg):
    """A supervisor config whose records-sized inputs (data.num_points / data.crop_size 0) are the
    paper's records, configs/prep.py:paper (P = 1000, S = 512): synthetic batches have no records."""
    from pathlib import Path

    from gsj import configlib
    from gsj.train import loop

    prep = configlib.load_config(str(Path(__file__).resolve().parents[1] / "configs/prep.py:paper"))
    return loop.with_record_sizes(cfg, int(prep.num_points), int(prep.crop_size))


def supervisor_step(preset: str, batch_size: int | None = None):
    """(cfg, model, par, step, state, batch) of one supervisor train step on synthetic records:
    configs/supervisor.py:<preset>, jit on one device, a batch of ``batch_size`` (default the preset's)."""
    from pathlib import Path

    import jax
    import numpy as np

    from gsj import configlib
    from gsj.models import supervisor as sup
    from gsj.train import data as tdata
    from gsj.train import loop

    cfg = paper_sizes(configlib.load_config(str(Path(__file__).resolve().parents[1] / f"configs/supervisor.py:{preset}")))
    B = int(batch_size or cfg.batch_size)
    P, S = cfg.data.num_points, cfg.data.crop_size
    model = sup.from_config(cfg.model)
    tx, sched = loop.make_optimizer(cfg.optim, 1000)
    state = loop.init_state(model, tx, sched, 0, P, S, (0.5, 0.5))
    src = tdata.SyntheticSource(B, P, S, seed=0)
    rows = [src[i] for i in range(B)]
    batch = tdata.device_batch({k: np.stack([r[k] for r in rows]) for k in rows[0]}, P, S)
    par = loop.Parallel("jit", devices=jax.devices()[:1])
    step = loop.make_train_step(model, tx, log_every=cfg.log_every_steps)
    return cfg, model, par, step, state, batch


def compiled_train_step(par, step, state, batch):
    """(compiled step, compile seconds, FLOPs per step, device state, device batch): ``step``
    through ``par.train_step`` (a ``gsj.train.loop.Parallel``) lowered on ``state`` / ``batch``
    and compiled, not run."""
    state, batch = par.put_state(state), par.put_batch(batch)
    t0 = time.perf_counter()
    compiled = par.train_step(step).lower(state, batch).compile()
    return compiled, time.perf_counter() - t0, cost_flops(compiled), state, batch


def time_train_step(par, step, state, batch, steps: int) -> dict:
    """Compile a train step, then time ``steps`` runs of it (after one warm-up) interleaved with
    the matmul floor (:func:`interleaved_with_matmul`). Returns that dict plus compile_s,
    flops_step and state (the state after the timed steps)."""
    import jax

    compiled, compile_s, flops, state, batch = compiled_train_step(par, step, state, batch)
    holder = [state]

    def one_step():
        holder[0], m = compiled(holder[0], batch)
        jax.block_until_ready((holder[0], m))

    t = interleaved_with_matmul(one_step, flops, reps=steps, warmup=1)
    return dict(t, compile_s=round(compile_s, 2), flops_step=flops, state=holder[0])


def emit_matmul_fractions(name: str, figures: dict) -> dict:
    """:func:`emit` for training-step benchmarks whose figures (one dict per setting, from
    :func:`time_train_step`) carry ``matmul_flops_per_s``, ``fraction_of_matmul`` and ``matmul_n``:
    the baseline is each setting's same-run matmul floor, the ratio its fraction of it."""
    baseline = {f"{k}_matmul_flops_per_s": v["matmul_flops_per_s"] for k, v in figures.items()}
    baseline["matmul_n"] = next(iter(figures.values()))["matmul_n"]
    ratio = {f"{k}_fraction_of_matmul": v["fraction_of_matmul"] for k, v in figures.items()}
    return emit(name, figures, baseline, ratio)


def skipped(name: str, reason: str) -> int:
    """A benchmark that needs inputs ``make bench`` does not give: the reason on stderr, a skipped
    JSON line (readme_table shows it), exit status 0."""
    print(f"{name}: skipped: {reason}", file=sys.stderr)
    emit(name, {"skipped": reason}, {}, {})
    return 0


def emit(name: str, figures: dict, baseline: dict, ratio: dict) -> dict:
    record = {"benchmark": name, "figures": figures, "baseline": baseline, "ratio": ratio,
              "machine": machine_info()}
    print(json.dumps(record, sort_keys=True), flush=True)
    return record
