"""Seconds per dex-net model (textured.sdf, textured.obj, dense nontextured.ply) of a generated world.

Run:  .venv/bin/python benchmarks/world_sdf.py [--models 30] [--baseline-points 2000]
Prints one JSON line. On configs/world.py:quick's models (the first --models of its 30):
- figures.sdf_s_per_model: ``gsj.world.dexnet.sdf_grid`` (SDFGen's 100^3 grid, exact signed
  distance), median over the models, wall clock and process CPU; also the largest, and the
  total of writing one model's three files (dense mesh, OBJ and SDF text included);
- baseline.trimesh_s_per_model: ``trimesh.proximity.signed_distance`` (rtree candidates, embree
  inside test: the library a user would pick) on --baseline-points random grid points of
  the box, cylinder and mug models, projected to the 10^6 points of a grid; ratio =
  baseline / gsj per model on those same models. Each of those models is timed alternately:
  REPS rounds of (gsj on the full grid, trimesh on the points), medians.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from _common import REPS, emit, median  # noqa: E402

from gsj import configlib  # noqa: E402
from gsj import graspnet  # noqa: E402
from gsj.world import dexnet, objects  # noqa: E402


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=int, default=30)
    ap.add_argument("--baseline-points", type=int, default=2000)
    args = ap.parse_args()

    cfg = configlib.load_config(os.path.join(os.path.dirname(__file__), "..", "configs", "world.py") + ":quick")
    meshes = objects.make_object_meshes(np.random.default_rng([int(cfg.seed), 0]), cfg)
    ids = sorted(meshes)[:args.models]
    # as gsj world makes them: from the mesh as stored (float32 PLY vertices)
    meshes = {i: graspnet.decode_ply(graspnet.encode_ply(meshes[i])) for i in ids}
    dexnet.sdf_grid(meshes[ids[0]], dim=20)  # warm-up

    wall, cpu, files, faces = [], [], [], []
    for i in ids:
        m = meshes[i]
        (values, origin, spacing), w, c = _timed(lambda: dexnet.sdf_grid(m))
        _, wf, _ = _timed(lambda: (dexnet.encode_obj(dexnet.dense_mesh(m)), dexnet.encode_sdf(values, origin, spacing),
                                   graspnet.encode_ply(dexnet.dense_mesh(m))))
        wall.append(w), cpu.append(c), files.append(w + wf), faces.append(len(m.faces))

    # baseline, alternated with gsj on the same models
    rng = np.random.default_rng(0)
    fams = tuple(cfg.families)  # model i is of family fams[i % len(fams)] (objects.make_object_meshes)
    pick = {f: next(i for i in ids if fams[i % len(fams)] == f) for f in ("box", "cylinder", "mug")
            if any(fams[i % len(fams)] == f for i in ids)}
    import trimesh

    per_model = {}
    for fam, i in pick.items():
        m = meshes[i]
        origin, spacing = dexnet.sdf_grid_geometry(m)
        pts = origin + spacing * rng.integers(0, dexnet.SDF_DIM, (args.baseline_points, 3))
        trimesh.proximity.signed_distance(m, pts[:10])  # warm-up (rtree, embree scene)
        ours, theirs = [], []
        for _ in range(REPS):
            ours.append(_timed(lambda: dexnet.sdf_grid(m))[1])
            theirs.append(_timed(lambda: trimesh.proximity.signed_distance(m, pts))[1])
        proj = median(theirs) * dexnet.SDF_DIM ** 3 / len(pts)
        per_model[fam] = dict(model=i, faces=len(m.faces), gsj_s=round(median(ours), 3),
                              trimesh_projected_s=round(proj, 1), ratio=round(proj / median(ours), 1))

    emit("world_sdf", figures=dict(
        models=len(ids), grid=f"{dexnet.SDF_DIM}^3", padding=dexnet.SDF_PADDING,
        sdf_s_per_model_median=round(median(wall), 3), sdf_cpu_s_per_model_median=round(median(cpu), 3),
        sdf_s_per_model_max=round(max(wall), 3), files_s_per_model_median=round(median(files), 3),
        sdf_s_total=round(sum(wall), 1), faces_median=int(median(faces)), faces_max=int(max(faces)),
        per_model=per_model),
        baseline={f"trimesh_s_per_model_{k}": v["trimesh_projected_s"] for k, v in per_model.items()},
        ratio={f"trimesh_over_gsj_{k}": v["ratio"] for k, v in per_model.items()})


if __name__ == "__main__":
    main()
