"""The cost of GraspNet-1Billion at full size: measured per-view costs, Dask 1 -> 2 worker scaling, projection.

    .venv/bin/python experiments/full-size-cost/scale.py [--scenes 2] [--views 2] [--out DIR]

Measured here, on a generated world at GraspNet-1Billion's resolution (``configs/world.py:graspnet``,
1280x720, both cameras; ``--scenes`` x ``--views``, 12 models, no dex-net files):

* **per-view CPU-seconds by stage** (``time.process_time``, this process, all its threads), kinect
  and realsense: rendering + sensor noise + writing the view's files (``gsj world``); reading the
  view; the estimator (``configs/prep.py:quick``'s ``fast`` antipodal) + pose NMS; ground-truth
  labelling on the meshes; crops at the paper's size (P = 1000, S = 512); encoding and serialising
  the records (TFDS features + ``DeterministicExampleWriter``'s canonical bytes);
* **a real ``gsj prep`` at the paper's crop size** (DirectRunner in this process) on those views:
  its CPU-seconds per view, records per view, and bytes per record of its ArrayRecord shards;
* **``gsj prep`` on a Dask cluster** (``distributed.LocalCluster``, 1 thread per worker process,
  workers warmed up: Beam and gsj imported) with 1 and 2 workers, the same quick-size job (P = 512,
  S = 128, the world's kinect views, a fresh --out each), timed ABBA (1, 2, 2, 1 workers): the
  wall time of ``run_prep`` and the speed-up T1 / T2;
* **the supervisor's training FLOPs per sample** at the paper size (``configs/supervisor.py:kinect``,
  P = 1000, S = 512, full width), from XLA's cost analysis of the compiled train step (as
  ``benchmarks/train.py``; the step is compiled, not run).

The projection to GraspNet-1Billion's full size (190 scenes x 256 views x 2 cameras; the
supervisor trained on the paper preset's training scenes) multiplies these measured figures;
it is printed under ``projection`` and labelled as such. GPU-hours use a stated device peak and
utilisation (no GPU was measured). Prints one JSON line (the last line).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO / "benchmarks"), str(REPO)]   # _common (emit, matmul floor) / gsj

import _common  # noqa: E402

FULL_SCENES, FULL_VIEWS, FULL_CAMERAS = 190, 256, 2
# The paper preset of configs/prep.py (GraspNet's 100 training scenes): test 85-99, val 72-84.
PAPER_TRAIN_SCENES = 72
# Stated device peak for the GPU-hours (NVIDIA H100 SXM datasheet, dense, no sparsity), not measured here.
H100_PEAKS = {"fp32": 67e12, "tf32_tensor": 494.7e12}


class CpuTimer:
    """Accumulates process CPU-seconds and wall seconds per stage."""

    def __init__(self):
        self.cpu, self.wall = {}, {}

    def __call__(self, name):
        timer = self

        class _Ctx:
            def __enter__(self):
                self.c, self.w = time.process_time(), time.perf_counter()

            def __exit__(self, *exc):
                timer.cpu[name] = timer.cpu.get(name, 0.0) + time.process_time() - self.c
                timer.wall[name] = timer.wall.get(name, 0.0) + time.perf_counter() - self.w

        return _Ctx()


def world_config(scenes: int, views: int):
    from gsj import configlib
    cfg = configlib.load_config(str(REPO / "configs/world.py:graspnet"))
    return configlib.apply_overrides(cfg, {"num_scenes": str(scenes), "num_views": str(views), "num_models": "12",
                                           "dexnet_models": "False"}, source="scale")


def time_rendering(cfg, root: Path, timer: CpuTimer, scratch: Path) -> dict:
    """CPU-s per view of render_view + write_view (the per-view work of gsj world), each camera."""
    import numpy as np

    from gsj import geometry
    from gsj.world import generate, objects, render

    meshes = objects.make_object_meshes(np.random.default_rng([int(cfg.seed), 0]), cfg)
    n = {}
    for scene in range(int(cfg.num_scenes)):
        ids, T_table_obj, T_table_kinect = generate.scene_layout(cfg, meshes, scene)
        renderer = render.SceneRenderer([meshes[int(i)] for i in ids], T_table_obj, ids,
                                        table_size_m=float(cfg.table_size_m))
        for camera in cfg.cameras:
            T_table_cam = T_table_kinect @ generate.camera_mount(cfg, camera)
            K = generate.camera_intrinsics(cfg, camera)
            for view in range(int(cfg.num_views)):
                with timer(f"render_{camera}"):
                    images = generate.render_view(cfg, renderer, T_table_cam[view], camera, scene, view)
                    poses = geometry.invert(T_table_cam[view]) @ T_table_obj
                    generate.write_view(scratch, scene, camera, view, images, ids, poses, K)
                n[camera] = n.get(camera, 0) + 1
    return n


def time_prep_stages(prep_cfg: dict, root: Path, camera: str, views, timer: CpuTimer) -> dict:
    """CPU-s per stage of the per-view prep work (the stages of gsj.records.pipeline, one by one)."""
    import ml_collections
    import numpy as np
    import tensorflow_datasets as tfds

    from gsj.estimators import base as estimators
    from gsj.grasps.nms import nms_grasps
    from gsj.labels.evaluate import evaluate_view_grasps
    from gsj.records import builder, crops, pipeline, schema
    from gsj import graspnet

    cfg = dict(prep_cfg, camera=camera)
    features = schema.features(cfg["num_points"], cfg["crop_size"])
    serializer = tfds.core.example_serializer.ExampleSerializer(features.get_serialized_info())
    est = estimators.make_estimator(None, ml_collections.ConfigDict(cfg["estimator"]))
    counts = dict(views=0, grasps_estimated=0, grasps_after_nms=0, records=0, record_bytes_serialized=0)
    for scene, view in views:
        with timer(f"{camera}_read"):
            v = graspnet.load_view(root, scene, camera, view)
            meshes = graspnet.load_meshes(root, v.object_ids)
        rng = np.random.default_rng(pipeline.view_seed(cfg["seed"], scene, camera, view))
        with timer(f"{camera}_estimate_nms"):
            g = np.asarray(est(v, rng), dtype=np.float32).reshape(-1, 17)
            n_est = len(g)
            g = g[nms_grasps(g, cfg["nms_translation_m"], cfg["nms_rotation_deg"])] if len(g) else g
            if cfg["max_grasps"] > 0:
                g = g[: cfg["max_grasps"]]
        with timer(f"{camera}_label"):
            gt = evaluate_view_grasps(g, v, meshes, ml_collections.ConfigDict(cfg["labels"]))
        res = dict(grasps=g, object_id=gt["object_id"], collision=gt["collision"], empty=gt["empty"],
                   min_friction=gt["min_friction"], min_friction_ladder=gt["min_friction_ladder"])
        with timer(f"{camera}_crops"):
            context = crops.view_context(v.depth_m, v.K)
            _, in_front = crops.grasp_centre_pixels(g, v.K)
            g_idx, _ = crops.points_within_radius(context["points_cam"], g[:, 13:16], cfg["radius_m"], context["tree"])
            count = np.bincount(g_idx, minlength=len(g))
            idx = np.flatnonzero(in_front & (count > 0))
            chunks = []
            for start in range(0, len(idx), 64):
                sel = idx[start:start + 64]
                chunks.append((sel, crops.view_crops(context, g[sel], radius_m=cfg["radius_m"],
                                                     num_points=cfg["num_points"], crop_size=cfg["crop_size"],
                                                     seed=cfg["seed"], grasp_keys=sel)))
        with timer(f"{camera}_encode"):
            for sel, c in chunks:
                for j, gi in enumerate(sel):
                    ex = pipeline.example(camera, scene, view, int(gi), res, c, j)
                    b = builder.canonical_example_bytes(serializer.serialize_example(features.encode_example(ex)))
                    counts["record_bytes_serialized"] += len(b)
        counts["views"] += 1
        counts["grasps_estimated"] += n_est
        counts["grasps_after_nms"] += len(g)
        counts["records"] += len(idx)
    return counts


def prep_config(root: Path, camera: str, *, paper_size: bool, extra: dict | None = None):
    from gsj import configlib
    over = {"data_root": str(root), "camera": camera, "beam.direct_running_mode": "in_memory",
            "beam.direct_num_workers": "1"}
    if paper_size:
        over.update({"num_points": "1000", "crop_size": "512"})
    over.update(extra or {})
    return configlib.apply_overrides(configlib.load_config(str(REPO / "configs/prep.py:quick")), over, source="scale")


def real_prep(root: Path, camera: str, out: Path) -> dict:
    """gsj prep at the paper's crop size, DirectRunner in this process: CPU-s, records, shard bytes."""
    from gsj.records.prep import run_prep

    c0, w0 = time.process_time(), time.perf_counter()
    rep = run_prep(prep_config(root, camera, paper_size=True), out, progress=False)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    meta = json.loads((out / "prep.json").read_text())
    shard_bytes = sum(meta["shards"].values())
    records = sum(s["records"] for s in rep["splits"].values())
    eligible = sum(s["eligible_at_0_4"] for s in rep["splits"].values())
    cache_bytes = sum(p.stat().st_size for p in (out / "cache").rglob("*.npz"))
    return dict(views=rep["num_views"], records=records, eligible_at_0_4=eligible, cpu_s=round(cpu, 2),
                wall_s=round(wall, 2), shard_bytes=shard_bytes, bytes_per_record=shard_bytes / max(records, 1),
                cache_bytes_per_view=cache_bytes / rep["num_views"])


def dask_scaling(root: Path, scratch: Path, order=(1, 2, 2, 1)) -> dict:
    """Wall time of run_prep (quick crop size, kinect) on a LocalCluster of 1 and 2 single-threaded workers."""
    import importlib

    import distributed

    from gsj.records.prep import run_prep

    walls: dict[int, list[float]] = {}
    clusters = {}
    try:
        for n in sorted(set(order)):
            cl = distributed.LocalCluster(n_workers=n, processes=True, threads_per_worker=1, dashboard_address=None)
            with distributed.Client(cl.scheduler_address) as client:
                client.wait_for_workers(n, timeout=120)
                for mod in ("apache_beam.runners.dask.transform_evaluator", "gsj.records.pipeline",
                            "gsj.estimators.base", "gsj.labels.evaluate", "tensorflow_datasets"):
                    client.run(importlib.import_module, mod)
            clusters[n] = cl
        for i, n in enumerate(order):
            out = scratch / f"dask_{i}_{n}"
            cfg = prep_config(root, "kinect", paper_size=False)
            t0 = time.perf_counter()
            rep = run_prep(cfg, out, progress=False, beam_options=[
                "--runner=DaskRunner", f"--dask_client_address={clusters[n].scheduler_address}"])
            walls.setdefault(n, []).append(time.perf_counter() - t0)
            views = rep["num_views"]
            shutil.rmtree(out)
    finally:
        for cl in clusters.values():
            cl.close()
    med = {n: _common.median(w) for n, w in walls.items()}
    return dict(views=views, order=list(order), wall_s={str(n): [round(x, 2) for x in w] for n, w in walls.items()},
                median_wall_s={str(n): round(m, 2) for n, m in med.items()},
                speedup_1_to_2=med[1] / med[2], efficiency_2=med[1] / (2 * med[2]))


def train_flops_per_sample() -> dict:
    """XLA's FLOPs of one paper-size supervisor train step per sample (compiled, not run)."""
    B = 1
    cfg, _, par, step, state, batch = _common.supervisor_step("kinect", B)
    _, _, flops, _, _ = _common.compiled_train_step(par, step, state, batch)
    return dict(flops_per_sample=flops / B, num_epochs=int(cfg.num_epochs), batch_size=int(cfg.batch_size),
                num_points=int(cfg.data.num_points), crop_size=int(cfg.data.crop_size))


def project(per_view_cpu: dict, prep: dict, scaling: dict, train: dict, fraction_of_peak: float) -> dict:
    """GraspNet-1Billion at full size from the measured figures (a projection)."""
    views_per_camera = FULL_SCENES * FULL_VIEWS
    views = views_per_camera * FULL_CAMERAS
    prep_cpu_s = sum(per_view_cpu[c]["prep_total"] for c in per_view_cpu) * views_per_camera
    render_cpu_s = sum(per_view_cpu[c]["render"] for c in per_view_cpu) * views_per_camera
    rec_per_view = {c: prep[c]["records"] / prep[c]["views"] for c in prep}
    records = sum(rec_per_view[c] * views_per_camera for c in prep)
    bytes_total = sum(rec_per_view[c] * views_per_camera * prep[c]["bytes_per_record"] for c in prep)
    eff = min(1.0, scaling["efficiency_2"])
    wall = {str(n): (prep_cpu_s / 3600) / (n * eff) for n in (1, 16, 64, 256)}
    # Supervisor training: one camera, the paper preset's training scenes, eligible records only.
    elig_per_view = prep["kinect"]["eligible_at_0_4"] / prep["kinect"]["views"]
    train_samples = elig_per_view * PAPER_TRAIN_SCENES * FULL_VIEWS
    train_flops = train_samples * train["num_epochs"] * train["flops_per_sample"]
    gpu_h = {k: train_flops / (fraction_of_peak * peak) / 3600 for k, peak in H100_PEAKS.items()}
    return dict(note="projection: measured per-view figures x GraspNet-1Billion's size; not a measured run",
                views=views, records=records, record_bytes=bytes_total,
                prep_cpu_hours=prep_cpu_s / 3600, render_cpu_hours=render_cpu_s / 3600,
                prep_wall_hours_on_n_workers=wall, worker_efficiency_assumed=eff,
                supervisor_train_samples_per_epoch=train_samples, supervisor_train_flops=train_flops,
                gpu_hours_h100={k: v for k, v in gpu_h.items()}, fraction_of_peak_assumed=fraction_of_peak,
                h100_peak_flops_stated=H100_PEAKS)


def _log(stage: str, value) -> None:
    print(json.dumps({"stage": stage, "value": value}, default=float), file=sys.stderr, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--out", default=None, help="scratch directory (default: a temporary one, removed)")
    ap.add_argument("--fraction-of-peak", type=float, default=0.2,
                    help="GPU utilisation assumed for the GPU-hours (a stated assumption; the paper step "
                         "reaches ~0.19 of the CPU's matmul FLOP/s in benchmarks/train.py)")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    scratch = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="gsj_scale_"))
    scratch.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    try:
        from gsj.world.generate import generate_world
        wcfg = world_config(args.scenes, args.views)
        root = scratch / "world"
        c0 = time.process_time()
        summary = generate_world(wcfg, root, progress=False)
        world = dict(cpu_s=round(time.process_time() - c0, 2), wall_s=round(summary["seconds"], 2),
                     rendered=summary["rendered"], width=summary["width"], height=summary["height"])
        _log("world", world)
        timer = CpuTimer()
        rendered = time_rendering(wcfg, root, timer, scratch / "render_scratch")
        views = [(s, v) for s in range(args.scenes) for v in range(args.views)]
        base = prep_config(root, "kinect", paper_size=True).to_dict()
        stage_counts = {c: time_prep_stages(base, root, c, views, timer) for c in ("kinect", "realsense")}
        _log("stages", dict(cpu=timer.cpu, wall=timer.wall, counts=stage_counts))
        prep = {c: real_prep(root, c, scratch / f"prep_{c}") for c in ("kinect", "realsense")}
        _log("prep", prep)
        per_view_cpu = {}
        for c in ("kinect", "realsense"):
            n = stage_counts[c]["views"]
            st = {k: timer.cpu[f"{c}_{k}"] / n for k in ("read", "estimate_nms", "label", "crops", "encode")}
            per_view_cpu[c] = dict(render=timer.cpu[f"render_{c}"] / rendered[c], **st,
                                   prep_total=prep[c]["cpu_s"] / prep[c]["views"],
                                   records_per_view=stage_counts[c]["records"] / n,
                                   serialized_bytes_per_record=stage_counts[c]["record_bytes_serialized"]
                                   / max(stage_counts[c]["records"], 1))
        scaling = dask_scaling(root, scratch)
        _log("dask", scaling)
        train = train_flops_per_sample()
        frac = args.fraction_of_peak
        projection = project(per_view_cpu, prep, scaling, train, frac)
    finally:
        if not args.out:
            shutil.rmtree(scratch, ignore_errors=True)
    figures = dict(world=world, per_view_cpu_s=per_view_cpu, stage_counts=stage_counts, prep_paper_size=prep,
                   dask=scaling, train=train, projection=projection, wall_s=round(time.perf_counter() - t_all, 1))
    baseline = dict(dask_1_worker_median_wall_s=scaling["median_wall_s"]["1"])
    ratio = dict(dask_speedup_1_to_2=scaling["speedup_1_to_2"], dask_efficiency_2=scaling["efficiency_2"])
    _common.emit("scale", figures, baseline, ratio)
    return 0


if __name__ == "__main__":
    sys.exit(main())
