"""Rendering speed of the synthetic world at full resolution, against the embree ray-cast floor.

Run: ``.venv/bin/python benchmarks/render.py [--rounds 9]`` (about 30 s on 2 quiet cores).
One scene of the ``quick`` world (seed 0, scene 0) at 1280x720:

- figures: views/s of one kinect view and one realsense view (ray-cast render -> depth, label,
  rgb, normals; then the sensor model; the realsense adds the second imager's shadow rays),
  views/s of both cameras together, and the PNG encoding time of one view's four images;
- baseline: the floor, rays/s of one ``SceneRenderer.intersect_faces`` call (one embree ``run``) with all 921,600 pixel rays of
  the same embree scene (what rendering costs with nothing else done);
- ratio: time per view / (rays that view casts / floor rays per second), i.e. how many times
  the bare ray casts the full pipeline costs (1.0 would be all time spent in embree); floor and
  views are timed interleaved after one warm-up view per camera, --rounds (default 9) rounds,
  medians (the per-round ratio for ``ratio``); the PNG encoding: one warm-up, 5 timed, median.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import emit, timeit  # noqa: E402

ROUNDS = 9

from gsj import configlib, geometry  # noqa: E402
from gsj import graspnet  # noqa: E402
from gsj.world import generate, objects, render  # noqa: E402


def main(argv=None) -> None:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=ROUNDS, help="interleaved rounds (medians; >= 5)")
    rounds = ap.parse_args(argv).rounds
    repo = Path(__file__).resolve().parents[1]
    cfg = configlib.load_config(f"{repo / 'configs' / 'world.py'}:quick")
    cfg = configlib.apply_overrides(cfg, {"resolution": "1.0"})
    meshes = objects.make_object_meshes(np.random.default_rng([int(cfg.seed), 0]), cfg)
    ids, T_table_obj, T_table_kinect = generate.scene_layout(cfg, meshes, 0)
    renderer = render.SceneRenderer([meshes[int(i)] for i in ids], T_table_obj, ids,
                                    table_size_m=float(cfg.table_size_m))
    h, w = generate.image_size(cfg)
    T = {c: T_table_kinect[0] @ generate.camera_mount(cfg, c) for c in graspnet.CAMERAS}

    # Floor: one embree call with every pixel ray of the kinect view.
    K = generate.camera_intrinsics(cfg, "kinect")
    dirs = geometry.pixel_rays(K, h, w).reshape(-1, 3) @ T["kinect"][:3, :3].T
    origins = np.broadcast_to(T["kinect"][:3, 3], dirs.shape).copy()
    images = {c: generate.render_view(cfg, renderer, T[c], c, 0, 0) for c in graspnet.CAMERAS}  # warm-up
    rays = {c: h * w + (int((images[c]["depth_clean_m"] > 0).sum()) if c == "realsense" else 0)
            for c in graspnet.CAMERAS}
    # The machine is shared: interleave floor and pipeline in each round and take medians, so
    # both see the same load and the per-round ratio is robust.
    floor_t, view_t = [], {c: [] for c in graspnet.CAMERAS}
    for _ in range(rounds):
        t0 = time.perf_counter()
        renderer.intersect_faces(origins, dirs)
        floor_t.append(time.perf_counter() - t0)
        for c in graspnet.CAMERAS:
            t0 = time.perf_counter()
            generate.render_view(cfg, renderer, T[c], c, 0, 0)
            view_t[c].append(time.perf_counter() - t0)
    floor_t = np.array(floor_t)
    floor_s = float(np.median(floor_t))
    floor_rays_per_s = len(dirs) / floor_s

    figures, ratio, view_s = {}, {}, {}
    for c in graspnet.CAMERAS:
        sec = float(np.median(view_t[c]))
        view_s[c] = sec
        figures[f"{c}_views_per_s"] = round(1.0 / sec, 3)
        figures[f"{c}_rays_per_view"] = rays[c]
        per_round = np.array(view_t[c]) / (rays[c] / (len(dirs) / floor_t))
        ratio[f"{c}_view_time_over_floor"] = round(float(np.median(per_round)), 2)
    images = images["kinect"]

    def encode():
        graspnet.encode_png(images["rgb"])
        graspnet.encode_png(graspnet.depth_to_mm(images["depth_m"]))
        graspnet.encode_png(graspnet.label_to_png_dtype(images["label"]))
        graspnet.encode_png(graspnet.depth_to_mm(images["depth_clean_m"]))

    figures["both_cameras_views_per_s"] = round(1.0 / (view_s["kinect"] + view_s["realsense"]), 3)
    figures["png_encode_s_per_view"] = round(timeit(encode), 4)
    figures["resolution"] = f"{w}x{h}"
    figures["rounds"] = rounds
    figures["triangles"] = int(len(renderer.mesh.faces))
    emit("render", figures, {"floor_rays_per_s": round(floor_rays_per_s), "floor_s_per_view": round(floor_s, 4)},
         ratio)


if __name__ == "__main__":
    main()
