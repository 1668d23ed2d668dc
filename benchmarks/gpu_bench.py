"""Accelerator figures in one run (what `benchmarks/gpu.sh` runs on a GPU machine).

- supervisor training samples/s, `paper` preset shapes (P=1000 points, 512x512 depth crop,
  full width), on synthetic in-memory batches (no records needed), batch 4 (the paper's) and 32;
- ZF detector frames/s at 400x400 (1 scale x 3 ratios), batch 1 and 64, end to end as
  `benchmarks/detector.py` times it: ``Detector.detect`` (jitted forward + box decoding, then
  NMS / top-N on the host);
- the device's dense matmul FLOP/s (the floor), timed interleaved with each workload
  (``_common.interleaved_with_matmul``: one warm-up, REPS (5) or more timed calls, medians; one
  matrix size for the run, ``_common.matmul_size``: 8192 on an accelerator), and the achieved
  FLOP/s of each workload as a fraction of it (supervisor FLOPs from XLA's cost analysis of the
  step, detector FLOPs from ``gsj.models.zf.forward_flops``).

Needs this checkout's dependencies (``pip install -e .``: jax, flax, optax, ml_collections, orbax, ...;
no data).
`--smoke` shrinks everything so it runs on a CPU in seconds (used to check the script).
Prints a table, then one JSON line (benchmarks/_common.emit).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import REPS, emit, interleaved_with_matmul, matmul_size  # noqa: E402
from gsj.models.supervisor import Supervisor  # noqa: E402


def _cost_flops(compiled) -> float:
    cost = compiled.cost_analysis()
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else {}
    return float((cost or {}).get("flops", float("nan")))


def supervisor_train(batch: int, points: int, crop: int, width: float, repeats: int, mm: int) -> dict:
    rng = np.random.default_rng(0)
    b = {"points": jnp.asarray(rng.normal(0, 0.02, (batch, points, 3)), jnp.float32),
         "mask": jnp.ones((batch, points), bool),
         "choose": jnp.asarray(rng.integers(0, crop * crop, (batch, points)), jnp.int32),
         "depth": jnp.asarray(rng.uniform(0.4, 0.8, (batch, crop, crop)), jnp.float32),
         "grasp": jnp.zeros((batch, 17), jnp.float32).at[:, 15].set(0.6),
         "label": jnp.asarray(rng.integers(0, 2, batch), jnp.int32)}
    model = Supervisor(width=width)
    params = model.init(jax.random.key(0), b)["params"]
    tx = optax.adam(1e-4)
    opt = tx.init(params)

    def step(params, opt, b):
        def loss_fn(p):
            lp = model.apply({"params": p}, b)
            return -jnp.mean(jnp.take_along_axis(lp, b["label"][:, None], 1))
        loss, g = jax.value_and_grad(loss_fn)(params)
        upd, opt = tx.update(g, opt, params)
        return optax.apply_updates(params, upd), opt, loss

    compiled = jax.jit(step, donate_argnums=(0, 1)).lower(params, opt, b).compile()
    flops = _cost_flops(compiled)
    state = [params, opt]

    def run(b):
        state[0], state[1], loss = compiled(state[0], state[1], b)
        return loss

    t = interleaved_with_matmul(lambda: jax.block_until_ready(run(b)), flops, reps=repeats, n=mm)
    return dict(samples_per_s=batch / t["s_per_call"], flops_per_step=flops, flops_per_s=t["achieved_flops_per_s"],
                fraction=t["fraction_of_matmul"], matmul=t["matmul_flops_per_s"])


def detector_fps(batch: int, size: int, width: float, repeats: int, mm: int) -> dict:
    """Detector.detect end to end (forward + decoding + NMS / top-N), as benchmarks/detector.py."""
    from gsj import configlib
    from gsj.models.zf import forward_flops
    from gsj.rects.detect import Detector, anchor_set, in_channels, make_model
    cfg = configlib.load_config(str(Path(__file__).resolve().parents[1] / "configs" / "detector.py") + ":1s3r")
    cfg.model.width = width
    x = jnp.zeros((1, size, size, in_channels(cfg)), jnp.float32)   # speed does not depend on the weights
    det = Detector(cfg, make_model(cfg).init(jax.random.key(0), x)["params"], size)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (batch, size, size, 3)).astype(np.uint8)
    dep = np.full((batch, size, size), 0.6, np.float32)
    flops = forward_flops(size, in_channels(cfg), len(anchor_set(cfg)), width, int(cfg.model.head_channels)) * batch
    t = interleaved_with_matmul(lambda: det.detect(rgb, dep, batch_size=batch), flops, reps=repeats, n=mm)
    return dict(fps=batch / t["s_per_call"], flops_per_s=t["achieved_flops_per_s"], fraction=t["fraction_of_matmul"],
                matmul=t["matmul_flops_per_s"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (a CPU check of the script)")
    args = ap.parse_args(argv)
    if args.smoke:
        P, S, W, size, dbatches, sbatches, rep, mm = 64, 32, 0.125, 96, (1, 4), (4,), REPS, 256
    else:
        P, S, W, size, dbatches, sbatches, rep, mm = 1000, 512, 1.0, 400, (1, 64), (4, 32), 20, matmul_size()
    rows, figures, ratio, floors = [], {}, {}, []
    for bs in sbatches:
        r = supervisor_train(bs, P, S, W, rep, mm)
        floors.append(r["matmul"])
        figures[f"supervisor_paper_train_samples_per_s_b{bs}"] = r["samples_per_s"]
        ratio[f"supervisor_b{bs}_flops_fraction_of_matmul"] = r["fraction"]
        rows.append((f"supervisor train (P={P}, S={S}, batch {bs})", f"{r['samples_per_s']:.1f} samples/s",
                     f"{r['flops_per_s'] / 1e12:.2f} TFLOP/s", f"{r['fraction']:.2f}"))
    for bs in dbatches:
        r = detector_fps(bs, size, 1.0 if not args.smoke else W, rep, mm)
        floors.append(r["matmul"])
        figures[f"detector_detect_fps_{size}_b{bs}"] = r["fps"]
        ratio[f"detector_b{bs}_flops_fraction_of_matmul"] = r["fraction"]
        rows.append((f"ZF detector {size}x{size} 1s3r, detect() with NMS/top-N (batch {bs})",
                     f"{r['fps']:.1f} frames/s", f"{r['flops_per_s'] / 1e12:.2f} TFLOP/s", f"{r['fraction']:.2f}"))
    floor = float(np.median(floors))
    rows.append((f"dense matmul {mm}x{mm} float32 (floor, median over the workloads' interleaved reps)", "",
                 f"{floor / 1e12:.2f} TFLOP/s", "1.00"))
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}")
    print("| workload | throughput | achieved | fraction of matmul |")
    print("|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    emit("gpu", figures, {"matmul_flops_per_s": floor, "matmul_n": mm, "reps": rep}, ratio)
    return 0


if __name__ == "__main__":
    sys.exit(main())
