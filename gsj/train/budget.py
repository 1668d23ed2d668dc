"""Memory bounds of the training commands' counts, checked before anything is allocated.

Each trainer's sizes (batch, points, crop, image size, input threads, synthetic counts) decide
how much memory one step takes. ``check_*`` estimates it from the config, a LOWER bound (the
largest arrays the step must hold at once, forward and backward, nothing for XLA's own
scratch), and refuses a config whose estimate already exceeds what the machine has
(``gsj.errors.require_memory``: /proc/meminfo's MemAvailable within a cgroup limit; an
accelerator's free memory for its activations), naming the keys. A config that passes may
still run out of memory; one refused here could never have run (e.g.
``--config.data.num_points=100000000``: terabytes for one step, refused in a second instead
of swapping the machine).
"""

from __future__ import annotations

import math

from gsj.errors import GsjError, available_memory_bytes, format_bytes, memory_message, require_memory

F32 = 4


def device_memory_bytes() -> int | None:
    """Free bytes on the first accelerator (its allocator's limit minus use); the host's memory on CPU."""
    try:
        import jax

        dev = jax.local_devices()[0]
        if dev.platform != "cpu":
            stats = dev.memory_stats() or {}
            if stats.get("bytes_limit"):
                return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    except Exception:  # no backend detail: fall back on the host's memory
        pass
    return available_memory_bytes()


def _sizes(cfg, keys) -> str:
    parts = []
    for k in keys:
        node = cfg
        for p in k.split("."):
            node = node[p]
        parts.append(f"--config.{k}={node}")
    return ", ".join(parts)


def _require(nbytes, what, advice, *, device: bool) -> None:
    require_memory(nbytes, what, advice, available=device_memory_bytes() if device else None)


# ----------------------------------------------------------------------------- supervisor

def supervisor_step_bytes(cfg) -> tuple[int, int]:
    """(host bytes of one input batch, device bytes of one training step), lower bounds.

    Host: points (P, 3) f32 + mask + choose + the (S, S) depth crop per example. Device: the
    depth CNN's first level (S x S x c0 feature maps, forward and backward) and the fused
    per-point features (P x head[0]), per example of the global batch.
    """
    b, p, s = int(cfg.batch_size), int(cfg.data.num_points), int(cfg.data.crop_size)
    width = float(cfg.model.width)
    c0 = max(1, int(math.ceil(int(tuple(cfg.model.unet_encoder)[0]) * width)))
    head0 = max(1, int(math.ceil(int(tuple(cfg.model.head)[0]) * width))) if cfg.model.get("head") else 1
    host = b * (p * (3 * F32 + 1 + F32) + s * s * 2 + 17 * F32)
    device = b * F32 * (2 * s * s * (c0 + int(cfg.model.get("pixel_features", 1))) + 2 * p * head0)
    return host, device


def check_supervisor(cfg) -> None:
    """GsjError when the supervisor config cannot fit: the step, the synthetic source's label pass."""
    host, device = supervisor_step_bytes(cfg)
    keys = ("batch_size", "data.num_points", "data.crop_size")
    advice = "lower --config.data.crop_size, --config.data.num_points or --config.batch_size (the paper: 512, 1000, 4)"
    _require(host, f"{_sizes(cfg, keys)}: one input batch", advice, device=False)
    _require(device, f"{_sizes(cfg, keys)} with --config.model.width={cfg.model.width}: one training step",
             advice + " or --config.model.width", device=True)
    if cfg.data.get("source") == "synthetic":
        for key in ("synthetic_train", "synthetic_test"):
            n = int(cfg.data[key])
            # the label pass holds one Python int per example (~36 B in a list) plus the int32 array
            require_memory(40 * n, f"--config.data.{key}={n}: the synthetic split's labels",
                           f"lower --config.data.{key} (the tiny preset: 64)")


def check_supervisor_inference(cfg, batch_size: int, where: str = "--batch-size") -> None:
    """GsjError when a prediction batch of ``batch_size`` rows cannot fit (``gsj eval --batch-size``)."""
    import copy

    c = copy.deepcopy(cfg)
    with c.unlocked():
        c.batch_size = int(batch_size)
    host, device = supervisor_step_bytes(c)
    what = (f"{where} {batch_size} (crops of {cfg.data.crop_size} px, {cfg.data.num_points} points): one "
            "prediction batch")
    _require(host, what, f"lower {where}", device=False)
    _require(device // 2, what, f"lower {where}", device=True)   # forward only


# ----------------------------------------------------------------------------- Contact-GraspNet

def cgn_step_bytes(cfg) -> tuple[int, int]:
    """(host bytes of the batches in flight, device bytes of one training step), lower bounds.

    Host: each example's cloud (N points: xyz + contact + baseline + approach + width, f32) and
    its label grasps (max_grasps 4x4 poses), for the batch being trained and the
    ``data.workers`` batches prepared ahead. Device: the first level's ball query, which
    compares 256 centres at a time (at most centres[0]) with every point, one distance and a
    mask per radius each; the network's features at the centres; ADD-S between the centres
    and the label grasps.
    """
    b, n = int(cfg.batch_size), int(cfg.data.num_points)
    m = cfg.model
    centres = int(tuple(m.centers)[0])
    radii = len(tuple(tuple(m.radii)[0])) if m.get("radii") else 1
    grasps = int(cfg.data.max_grasps)
    k = int(m.max_neighbours)
    widest = max((max(int(c) for c in mlp) for mlp in tuple(tuple(m.mlps)[0])), default=1) if m.get("mlps") else 1
    example = n * 11 * F32 + grasps * 17 * F32
    host = b * example * (int(cfg.data.get("workers", 1)) + 1)
    chunk = min(256, centres)
    device = b * F32 * (n * (3 + chunk * (1 + 2 * radii)) + 2 * centres * k * radii * widest + 2 * centres * grasps)
    return host, device


# Input threads: each holds a batch and a thread stack; beyond a few per core they only wait (the
# measured gain: 1.59x for 2 threads on 2 cores, benchmarks/cgn_targets.py).
MAX_INPUT_WORKERS = 256


def check_cgn(cfg) -> None:
    """GsjError when the cgn-train config cannot fit (host batches, one device step, input threads)."""
    workers = int(cfg.data.get("workers", 1))
    if workers > MAX_INPUT_WORKERS:
        raise GsjError(f"--config.data.workers={workers}: more than {MAX_INPUT_WORKERS} input threads (each holds "
                       "a batch and a thread stack; a few per core is all they use); lower --config.data.workers "
                       "(cgn_paper: 4)")
    host, device = cgn_step_bytes(cfg)
    keys = ("batch_size", "data.num_points", "data.max_grasps", "data.workers")
    _require(host, f"{_sizes(cfg, keys)}: holding the input batches in flight",
             "lower --config.data.num_points (cgn_paper: 20000), --config.data.max_grasps, --config.data.workers "
             "or --config.batch_size", device=False)
    keys = ("batch_size", "data.num_points", "model.centers", "model.max_neighbours", "data.max_grasps")
    _require(device, f"{_sizes(cfg, keys)}: one training step",
             "lower --config.data.num_points (cgn_paper: 20000), --config.batch_size, --config.model.centers or "
             "--config.data.max_grasps", device=True)


# ----------------------------------------------------------------------------- detector

def detector_step_bytes(cfg, image_size: int, num_images: int = 0, num_eval_images: int = 0) -> tuple[int, int]:
    """(host bytes, device bytes) of detector-train at ``image_size``, lower bounds.

    Host: every training and evaluation image resized (RGB uint8 + f32 depth) with its
    data.max_boxes box slots, and eval.max_top_n kept boxes per evaluation image. Device: ZF's
    first convolution (96 x width channels at half resolution, forward and backward) and the IoU
    of every anchor with every box slot, per image of the batch (and of the eval batch); the head
    convolution's weights with their gradient and two Adam moments.
    """
    s, b = int(image_size), int(cfg.batch_size)
    width = float(cfg.model.width)
    c = lambda n: max(int(round(n * width)), 4)  # noqa: E731  (gsj.models.zf.ZFDetector._c)
    anchors = (max(s // 16, 1) ** 2) * max(1, len(tuple(cfg.anchors.ratios)) * len(tuple(cfg.anchors.scales)))
    boxes = int(cfg.data.max_boxes)
    per_image = s * s * (3 + F32) + boxes * 4 * F32
    host = int(num_images) * per_image + int(num_eval_images) * (per_image + int(cfg.eval.max_top_n) * 5 * F32)
    conv1 = 2 * (s // 2) ** 2 * c(96)
    device = (b * F32 * (conv1 + anchors * boxes) + int(cfg.eval.batch_size) * F32 * conv1 // 2
              + 4 * F32 * 9 * c(256) * c(int(cfg.model.head_channels)))
    return host, device


def detector_records_info(cfg) -> tuple[int, int, int] | None:
    """(crop size, training images, evaluation images) from the rect records' ``rects.json``; None if unread."""
    import json
    from pathlib import Path

    if not cfg.data.get("records_dir"):
        return None
    try:
        meta = json.loads((Path(cfg.data.records_dir) / "rects.json").read_text())
        splits = meta.get("splits", {})
        return (int(meta["crop_size"]), int(splits.get(cfg.data.train_split, 0)),
                int(splits.get(cfg.data.eval_split, 0)))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None   # the loader reports unreadable records


def check_detector(cfg, image_size: int, num_images: int = 0, num_eval_images: int = 0) -> None:
    host, device = detector_step_bytes(cfg, image_size, num_images, num_eval_images)
    what = (f"--config.data.image_size={cfg.data.image_size} (images of {image_size} px), "
            f"--config.data.max_boxes={cfg.data.max_boxes}")
    if num_images or num_eval_images:
        _require(host, f"{what}, --config.eval.max_top_n={cfg.eval.max_top_n}: the {num_images} training and "
                 f"{num_eval_images} evaluation images in memory", "lower --config.data.image_size (0 keeps the "
                 "records' crop size), --config.data.max_boxes or --config.eval.max_top_n", device=False)
    _require(device, f"{what}, --config.batch_size={cfg.batch_size}, --config.eval.batch_size={cfg.eval.batch_size}, "
             f"--config.model.width={cfg.model.width}, --config.model.head_channels={cfg.model.head_channels}: "
             "one training step", "lower one of them", device=True)


def detector_image_size(cfg, stored: int) -> int:
    """The size the detector trains at: data.image_size, or the records' own (0)."""
    return int(cfg.data.image_size) or int(stored)


# ----------------------------------------------------------------------------- out of memory anyway

SUPERVISOR_KNOBS = "--config.batch_size, --config.data.crop_size or --config.data.num_points"
CGN_KNOBS = "--config.batch_size, --config.data.num_points, --config.data.max_grasps or --config.data.workers"
DETECTOR_KNOBS = ("--config.batch_size, --config.data.image_size, --config.data.max_boxes, --config.eval.batch_size "
                  "or --config.eval.max_top_n")
EVAL_KNOBS = "--batch-size"

__all__ = ["check_supervisor", "check_cgn", "check_detector", "memory_message", "format_bytes"]
