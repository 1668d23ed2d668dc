"""``gsj ap`` against graspnetAPI 1.2.11's own eval_scene on the same dump folder: AP and speed, one run.

Run:  .venv/bin/python benchmarks/ap_speed.py [--views 4] [--objects 5] [--dump DIR] [--json FILE]

A one-scene kinect world with dex-net models (``experiments/graspnetapi-agreement``'s
``make_world``: the tiny preset, --views views, dense PLYs, textured.obj/.sdf), the antipodal
estimator's grasps of every view dumped as graspnetAPI's dump folder (scene_0000/kinect/%04d.npy),
then (1) gsj: ``gsj.eval.ap.dump_ap`` cold (mesh and SDF caches emptied: model loading included), and
(2) graspnetAPI: ``_graspnetapi_ap.py`` in its venv (eval_scene's body over the views: its own
GraspGroup NMS, eval_grasp, collision_detection, get_grasp_score; models loaded included). Prints
both APs, the fraction of (view, k, mu) entries equal, and seconds per view (wall and CPU) with
the ratio, cold (each side's model loading included) and with the models loaded (gsj: a second,
warm run; graspnetAPI: its run less its model loading; a test split's 256 views a scene amortise
the loading); one JSON line (figures.gsj_s_per_view, baseline.graspnetapi_s_per_view). Without the
venv (``make graspnetapi-venv``) it prints gsj's figures only and says so (baseline null).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "experiments" / "graspnetapi-agreement"))

from _common import emit  # noqa: E402


def run_gsj(root: str, dump: str, scenes) -> tuple:
    from gsj import graspnet
    from gsj.eval import ap
    from gsj.labels import evaluate

    with graspnet.views._MESH_LOCK:
        graspnet.views._MESH_CACHE.clear()
    evaluate._SDF_CACHE.clear()
    t0, c0 = time.perf_counter(), time.process_time()
    res = ap.dump_ap(root, dump, "kinect", scenes)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    ap.dump_ap(root, dump, "kinect", scenes)        # warm: models, SDFs and clouds cached
    return res, wall, cpu, time.perf_counter() - t0, time.process_time() - c0


def run_graspnetapi(py: str, root: str, dump: str, views: list[int], work: str) -> dict:
    job = dict(root=root, dump=dump, camera="kinect", scenes={"0": views}, out=os.path.join(work, "graspnetapi_ap"))
    path = os.path.join(work, "job_ap.json")
    with open(path, "w") as f:
        json.dump(job, f)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("OMP_NUM_THREADS", "1")
    r = subprocess.run([py, str(REPO / "experiments" / "graspnetapi-agreement" / "_graspnetapi_ap.py"), path],
                       capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise SystemExit(f"graspnetAPI eval_scene failed (rc {r.returncode}):\n{r.stderr[-4000:]}")
    t = json.load(open(os.path.join(job["out"], "result.json")))["scenes"]["0"]
    return dict(acc=np.load(os.path.join(job["out"], "scene_0000.npy")), wall=t["wall"], cpu=t["cpu"],
                eval_wall=t["wall"] - t["models_wall"], eval_cpu=t["cpu"] - t["models_cpu"])


def main(argv=None) -> int:
    import graspnetapi_agreement as agreement

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--views", type=int, default=4)
    p.add_argument("--objects", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--venv", default=None)
    p.add_argument("--dump", default=None, help="keep the world and the dump folder here")
    p.add_argument("--json", default=None, help="also write the JSON line here")
    args = p.parse_args(argv)
    work = args.dump or tempfile.mkdtemp(prefix="gsj_ap_")
    os.makedirs(work, exist_ok=True)
    root = os.path.join(work, "world")
    if os.path.isdir(root):
        import shutil

        shutil.rmtree(root)
    from gsj import configlib
    from gsj.estimators import default_config, make_estimator
    from gsj.world.generate import generate_world
    from gsj import graspnet

    cfg = configlib.load_config(str(REPO / "configs" / "world.py") + ":tiny")
    cfg = configlib.apply_overrides(cfg, {"num_scenes": "1", "num_views": str(args.views), "min_objects": str(args.objects),
                                          "max_objects": str(args.objects), "cameras": "('kinect',)",
                                          "resolution": "0.5", "seed": str(args.seed)}, source="ap_speed world")
    generate_world(cfg, root, progress=False)
    agreement.dexnet_ready(root)
    ecfg = default_config("dense")
    est = make_estimator("antipodal", ecfg)
    dump = os.path.join(work, "dump")
    views = list(range(args.views))
    n_grasps = 0
    for v in views:
        g = est(graspnet.load_view(root, 0, "kinect", v), np.random.default_rng([args.seed, v]))
        d = Path(dump) / "scene_0000" / "kinect"
        d.mkdir(parents=True, exist_ok=True)
        np.save(d / f"{v:04d}.npy", g.astype(np.float32), allow_pickle=False)
        n_grasps += len(g)
    res, wall, cpu, warm, warm_cpu = run_gsj(root, dump, [0])
    from gsj.eval import ap as ap_lib

    exact_ap = 100 * ap_lib.dump_ap(root, dump, "kinect", [0], labels_mode="exact")["ap"]   # physics-true labels
    V = len(views)
    figures = dict(views=V, grasps_dumped=n_grasps, gsj_ap=100 * res["ap"], gsj_ap_04=100 * res["ap_mu"][0.4],
                   gsj_ap_08=100 * res["ap_mu"][0.8], gsj_s_per_view=wall / V, gsj_cpu_s_per_view=cpu / V,
                   gsj_s_per_view_warm=warm / V, gsj_cpu_s_per_view_warm=warm_cpu / V, gsj_ap_exact_labels=exact_ap)
    py = agreement.venv_python(args.venv)
    baseline, ratio = {"graspnetapi_s_per_view": None}, {}
    if py is None:
        print(f"ap_speed: graspnetAPI venv not built ({args.venv or agreement.DEFAULT_VENV}); gsj only. "
              f"Build it with {agreement.SETUP}", flush=True)
    else:
        ref = run_graspnetapi(py, root, dump, views, work)
        mine = res["per_view_precision"]
        figures.update(graspnetapi_ap=100 * float(ref["acc"].mean()),
                       graspnetapi_ap_04=100 * float(ref["acc"][:, :, 1].mean()),
                       graspnetapi_ap_08=100 * float(ref["acc"][:, :, 3].mean()),
                       ap_difference=100 * (res["ap"] - float(ref["acc"].mean())),
                       entries_equal=float(np.mean(np.isclose(mine, ref["acc"], atol=1e-12))),
                       graspnetapi_cpu_s_per_view=ref["cpu"] / len(views))
        baseline = {"graspnetapi_s_per_view": ref["wall"] / len(views)}
        figures.update(graspnetapi_s_per_view_models_loaded=ref["eval_wall"] / V,
                       graspnetapi_cpu_s_per_view_models_loaded=ref["eval_cpu"] / V)
        ratio = {"graspnetapi_over_gsj": ref["wall"] / wall, "graspnetapi_over_gsj_cpu": ref["cpu"] / cpu,
                 "graspnetapi_over_gsj_models_loaded": ref["eval_wall"] / warm,
                 "graspnetapi_over_gsj_models_loaded_cpu": ref["eval_cpu"] / warm_cpu}
        print(f"ap_speed: {len(views)} views, {n_grasps} grasps dumped: AP gsj {figures['gsj_ap']:.2f} / graspnetAPI "
              f"{figures['graspnetapi_ap']:.2f} (AP0.4 {figures['gsj_ap_04']:.2f} / {figures['graspnetapi_ap_04']:.2f}, "
              f"AP0.8 {figures['gsj_ap_08']:.2f} / {figures['graspnetapi_ap_08']:.2f}), (view, k, mu) entries equal "
              f"{figures['entries_equal']:.1%}; seconds per view gsj {figures['gsj_s_per_view']:.3f} "
              f"(CPU {figures['gsj_cpu_s_per_view']:.3f}), graspnetAPI {baseline['graspnetapi_s_per_view']:.2f} "
              f"(CPU {figures['graspnetapi_cpu_s_per_view']:.2f}): {ratio['graspnetapi_over_gsj']:.0f}x "
              f"(CPU {ratio['graspnetapi_over_gsj_cpu']:.0f}x), both cold (model loading included); with the models "
              f"loaded gsj {figures['gsj_s_per_view_warm']:.3f} s (CPU {figures['gsj_cpu_s_per_view_warm']:.3f}), "
              f"graspnetAPI {figures['graspnetapi_s_per_view_models_loaded']:.2f} s (CPU "
              f"{figures['graspnetapi_cpu_s_per_view_models_loaded']:.2f}) a view: "
              f"{ratio['graspnetapi_over_gsj_models_loaded']:.0f}x (CPU "
              f"{ratio['graspnetapi_over_gsj_models_loaded_cpu']:.0f}x); the same protocol on gsj's exact labels: "
              f"AP {exact_ap:.2f}", flush=True)
    rec = emit("ap_speed", figures, baseline, ratio)
    if args.json:
        with open(args.json + ".tmp", "w") as f:
            json.dump(rec, f, sort_keys=True)
        os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
