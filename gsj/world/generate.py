"""Generates a synthetic world in the GraspNet-1Billion layout (both cameras), resumably.

Randomness: every stage draws from its own ``np.random.default_rng([seed, stage, ...])``
(models: [seed, 0]; scene s layout and views: [seed, 1, s]; noise of camera c, view v:
[seed, 2, s, c, v]), so a scene does not depend on which other scenes are generated, and
resuming reproduces exactly the bytes an uninterrupted run writes.

A view (one camera) is done when its done marker ``<camera>/.gsj_done/%04d.json`` exists;
the marker is written after all the view's files, each written atomically (temporary name,
then rename), so an interrupted run leaves whole files only and ``--resume`` redoes just the
views without a marker (or with a file missing).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from gsj import atomic, configlib, geometry, graspnet
from gsj.errors import GsjError
from gsj.world import checks, dexnet, objects, render, scenes, sensors

LAYOUT_VERSION = 1
WORLD_JSON = "world.json"


def image_size(cfg) -> tuple[int, int]:
    """(height, width) of the images at cfg.resolution."""
    res = float(cfg.resolution)
    if not 0 < res <= 4:
        raise GsjError(f"config key resolution={res}: must be in (0, 4] (1.0 = 1280x720)")
    return int(round(int(cfg.image_height) * res)), int(round(int(cfg.image_width) * res))


def camera_intrinsics(cfg, camera: str) -> np.ndarray:
    """(3,3) K of ``camera`` scaled to the configured resolution."""
    fx, fy, cx, cy = (float(v) for v in cfg.intrinsics[camera])
    return geometry.scale_intrinsics(geometry.intrinsics(fx, fy, cx, cy), float(cfg.resolution))


def sample_view_poses(rng: np.random.Generator, target: np.ndarray, cfg) -> np.ndarray:
    """(V,4,4) T_table_cam of the kinect: views on a sphere cap around ``target`` (3,) table frame.

    Azimuths sweep ``view_azimuth_span_deg`` in order (like the arm's trajectory in
    GraspNet-1Billion) from a random start; distance and elevation are uniform in their ranges.
    """
    n = int(cfg.num_views)
    if n < 1:
        raise GsjError(f"config key num_views={n}: must be >= 1")
    d_lo, d_hi = (float(v) for v in cfg.view_distance_m)
    e_lo, e_hi = (np.deg2rad(float(v)) for v in cfg.view_elevation_deg)
    az0 = rng.uniform(0.0, 2.0 * np.pi)
    span = np.deg2rad(float(cfg.view_azimuth_span_deg))
    az = az0 + span * np.arange(n) / max(n - 1, 1) + rng.uniform(-0.25, 0.25, n) * span / n
    el = rng.uniform(e_lo, e_hi, n)
    dist = rng.uniform(d_lo, d_hi, n)
    jitter = rng.normal(size=(n, 3)) * float(cfg.view_target_jitter_m)
    eyes = target + dist[:, None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    return np.stack([geometry.look_at(e, target + j) for e, j in zip(eyes, jitter)])


def camera_mount(cfg, camera: str) -> np.ndarray:
    """(4,4) T_kinect_camera: the realsense rides on the arm at a fixed offset from the kinect."""
    if camera == "kinect":
        return np.eye(4)
    return geometry.make_transform(np.eye(3), np.asarray(cfg.realsense_mount_offset_m, dtype=np.float64))


def _require(ok: bool, key: str, value, need: str) -> None:
    if not ok:
        raise GsjError(f"config key {key}={value!r}: {need}")


#: the keys every world config has (configs/world.py); a config lacking them is another command's
WORLD_KEYS = ("seed", "num_scenes", "first_scene", "num_views", "resolution", "cameras", "image_width",
              "image_height", "intrinsics", "num_models", "families", "max_grasp_extent_m", "min_objects",
              "max_objects", "placement_radius_m", "max_tries", "overlap_volume_m3", "table_size_m",
              "view_distance_m", "view_elevation_deg", "view_azimuth_span_deg", "view_target_jitter_m",
              "realsense_mount_offset_m", "realsense", "kinect")
#: documented maxima of the counts that cost time (a model takes 0.01-1 s to make and write; a
#: placement try one exact boolean intersection per placed neighbour)
MAX_MODELS = 10_000
MAX_TRIES = 10_000
#: peak memory of one view (render, sensor model, encode) per pixel, measured 190-250 B at
#: resolution 0.5-2 (experiments in gsj world's tests); the bound takes 256
VIEW_BYTES_PER_PIXEL = 256
_SIZE_DEFAULTS = dict(resolution=0.5, image_width=1280, image_height=720)  # configs/world.py:quick


def _view_bytes(v) -> float:
    h = int(round(int(v["image_height"]) * float(v["resolution"])))
    w = int(round(int(v["image_width"]) * float(v["resolution"])))
    return float(h) * float(w) * VIEW_BYTES_PER_PIXEL


def validate_config(cfg, source: str = "config") -> None:
    """Checks every world config value before anything is written (GsjError naming the key):
    the config is a world config, values in range, counts within what this machine holds."""
    checks.require_config_keys(cfg, WORLD_KEYS, source, "gsj world",
                               "give configs/world.py[:preset] (gsj world --config configs/world.py:quick)")
    for key in ("image_width", "image_height"):
        _require(int(cfg[key]) >= 1, key, cfg[key], "must be >= 1 pixels (GraspNet: 1280 x 720)")
    h, w = image_size(cfg)
    size = {k: cfg[k] for k in _SIZE_DEFAULTS}
    key = checks.culprit(_view_bytes, size, _SIZE_DEFAULTS)
    checks.require_memory(_view_bytes(size), key, cfg[key], f"rendering one {w}x{h} view",
                          "lower resolution (1.0 = 1280x720) or image_width / image_height")
    _require(int(cfg.max_tries) <= MAX_TRIES, "max_tries", cfg.max_tries,
             f"at most {MAX_TRIES:,} (placement tries per object; default 60)")
    _require(int(cfg.num_models) <= MAX_MODELS, "num_models", cfg.num_models,
             f"at most {MAX_MODELS:,} (GraspNet-1Billion has 88; each model takes up to a second to make)")
    _require(int(cfg.get("pybullet_max_models", 0)) >= 0, "pybullet_max_models", cfg.get("pybullet_max_models"),
             "must be >= 0")
    for c in cfg.cameras:
        _require(c in graspnet.CAMERAS, "cameras", tuple(cfg.cameras), f"unknown camera {c!r} "
                 f"(known: {', '.join(graspnet.CAMERAS)})")
    _require(len(cfg.cameras) >= 1, "cameras", tuple(cfg.cameras), "give at least one camera")
    _require(int(cfg.num_scenes) >= 1, "num_scenes", cfg.num_scenes, "must be >= 1")
    _require(0 <= int(cfg.first_scene) and int(cfg.first_scene) + int(cfg.num_scenes) <= 10000,
             "first_scene", cfg.first_scene, "scenes must be numbered 0..9999")
    _require(1 <= int(cfg.num_views) <= 10000, "num_views", cfg.num_views, "must be in 1..10000")
    image_size(cfg)
    _require(int(cfg.num_models) >= 1, "num_models", cfg.num_models, "must be >= 1")
    for f in cfg.families:
        _require(f in objects.FAMILIES, "families", tuple(cfg.families),
                 f"unknown family {f!r} (known: {', '.join(objects.FAMILIES)})")
    _require(len(cfg.families) >= 1, "families", tuple(cfg.families), "give at least one family")
    _require(1 <= int(cfg.min_objects) <= int(cfg.max_objects), "min_objects",
             (cfg.min_objects, cfg.max_objects), "need 1 <= min_objects <= max_objects")
    _require(float(cfg.placement_radius_m) > 0, "placement_radius_m", cfg.placement_radius_m, "must be > 0")
    _require(int(cfg.max_tries) >= 1, "max_tries", cfg.max_tries, "must be >= 1")
    d_lo, d_hi = (float(v) for v in cfg.view_distance_m)
    _require(0 < d_lo <= d_hi, "view_distance_m", tuple(cfg.view_distance_m), "need 0 < min <= max")
    e_lo, e_hi = (float(v) for v in cfg.view_elevation_deg)
    _require(0 < e_lo <= e_hi <= 90, "view_elevation_deg", tuple(cfg.view_elevation_deg),
             "need 0 < min <= max <= 90 degrees")
    _require(len(tuple(cfg.realsense_mount_offset_m)) == 3, "realsense_mount_offset_m",
             tuple(cfg.realsense_mount_offset_m), "give (x, y, z) in metres, kinect camera frame")
    for cam in graspnet.CAMERAS:
        _require(len(tuple(cfg.intrinsics[cam])) == 4, f"intrinsics.{cam}", tuple(cfg.intrinsics[cam]),
                 "give (fx, fy, cx, cy) at 1280x720")
        sc = cfg[cam]
        for key in sc.keys():
            v = sc[key]
            if isinstance(v, (int, float)):
                _require(float(v) >= 0, f"{cam}.{key}", v, "must be >= 0")
                if key.endswith("_prob") or key == "blob_fraction":
                    _require(float(v) <= 1, f"{cam}.{key}", v, "is a probability: must be in [0, 1]")
        _require(float(sc.min_depth_m) < float(sc.max_depth_m), f"{cam}.min_depth_m", sc.min_depth_m,
                 "must be below max_depth_m")
        side = max(image_size(cfg))
        for key in ("edge_band_px", "blob_sigma_px"):  # filter widths: beyond the image they only cost time
            if key in sc:
                _require(float(sc[key]) <= side, f"{cam}.{key}", sc[key],
                         f"at most the image's larger side ({side} px at this resolution)")


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("gsj", "numpy", "scipy", "trimesh", "embreex", "manifold3d", "opencv-python-headless",
                "opencv-python", "ml_collections"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def world_manifest(cfg) -> dict:
    """The world.json content: layout version, config, seed, image size, package versions."""
    h, w = image_size(cfg)
    return dict(layout="GraspNet-1Billion", gsj_layout_version=LAYOUT_VERSION, seed=int(cfg.seed),
                config=json.loads(configlib.config_to_json(cfg)), image_height=h, image_width=w,
                cameras=list(cfg.cameras), versions=_versions())


def _check_out_dir(out: Path, cfg, resume: bool) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise GsjError(f"--out {out}: exists and is not a directory")
    if not any(out.iterdir()):
        return
    manifest = out / WORLD_JSON
    if not resume:
        raise GsjError(f"--out {out}: directory exists and is not empty; pass --resume to continue "
                       "an interrupted 'gsj world' run there, or choose a new directory")
    if not manifest.is_file():
        raise GsjError(f"--out {out}: not empty and has no {WORLD_JSON}, so it was not written by "
                       "'gsj world' and cannot be resumed; choose a new directory")
    try:
        old = json.loads(manifest.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise GsjError(f"{manifest}: unreadable ({e}); cannot resume") from e
    new = world_manifest(cfg)
    if old.get("config") != new["config"]:
        a, b = old.get("config") or {}, new["config"]
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise GsjError(f"{manifest}: --resume with a different config than the one this world was "
                       f"started with (keys differ: {', '.join(diff)}); use the same config or a new --out")


def remove_stale_temporaries(root) -> int:
    """Deletes the temporaries (``.NAME.tmp-PID``) a killed run left under root; returns how many."""
    import os
    import re
    import shutil

    pattern = re.compile(r"^\..+\.(tmp|old)-\d+$")
    n = 0
    for dirpath, dirnames, filenames in os.walk(root):
        for name in [d for d in dirnames if pattern.match(d)]:
            shutil.rmtree(os.path.join(dirpath, name), ignore_errors=True)
            dirnames.remove(name)
            n += 1
        for name in filenames:
            if pattern.match(name):
                os.unlink(os.path.join(dirpath, name))
                n += 1
    return n


def done_marker(root, scene: int, camera: str, view: int) -> Path:
    return graspnet.camera_dir(root, scene, camera) / ".gsj_done" / f"{int(view):04d}.json"


def view_is_done(root, scene: int, camera: str, view: int) -> bool:
    """Marker present and every file of the view present."""
    return done_marker(root, scene, camera, view).is_file() and all(
        p.is_file() for p in graspnet.view_files(root, scene, camera, view))


def scene_layout(cfg, meshes: dict, scene: int):
    """(object_ids (n,) int64, T_table_obj (n,4,4), T_table_kinect (V,4,4)) of one scene."""
    rng = np.random.default_rng([int(cfg.seed), 1, int(scene)])
    ids, T_table_obj = scenes.generate_scene(rng, meshes, cfg)
    if len(ids) == 0:
        raise GsjError(f"scene {scene}: no object could be placed (check placement_radius_m, max_tries)")
    centre = T_table_obj[:, :3, 3].mean(axis=0)
    target = np.array([centre[0], centre[1], 0.02])
    return ids.astype(np.int64), T_table_obj, sample_view_poses(rng, target, cfg)


def render_view(cfg, renderer, T_table_cam: np.ndarray, camera: str, scene: int, view: int) -> dict:
    """Renders and observes one view: dict rgb, depth_m (observed), depth_clean_m, label."""
    h, w = image_size(cfg)
    K = camera_intrinsics(cfg, camera)
    rendered = renderer.render(T_table_cam, K, h, w)
    cam_index = graspnet.CAMERAS.index(camera)
    rng = np.random.default_rng([int(cfg.seed), 2, int(scene), cam_index, int(view)])
    observed = sensors.observe_depth(camera, rendered, renderer, T_table_cam, rng, cfg[camera])
    return dict(rgb=rendered["rgb"], depth_m=observed, depth_clean_m=rendered["depth_m"], label=rendered["label"])


def write_view(root, scene: int, camera: str, view: int, images: dict, object_ids, poses_cam_obj, K) -> None:
    """Writes one view's PNGs, meta and annotation atomically, then its done marker."""
    g = graspnet
    g.write_png(g.image_path(root, scene, camera, "rgb", view), images["rgb"])
    g.write_png(g.image_path(root, scene, camera, "depth", view), g.depth_to_mm(images["depth_m"]))
    g.write_png(g.image_path(root, scene, camera, "label", view), g.label_to_png_dtype(images["label"]))
    g.write_png(g.image_path(root, scene, camera, "depth_clean", view), g.depth_to_mm(images["depth_clean_m"]))
    g.write_file(g.meta_path(root, scene, camera, view), g.encode_meta(object_ids, poses_cam_obj, K))
    g.write_file(g.annotation_path(root, scene, camera, view), g.encode_annotation(object_ids, poses_cam_obj))
    files = [str(p.relative_to(root)) for p in g.view_files(root, scene, camera, view)]
    atomic.write_json(done_marker(root, scene, camera, view), {"files": files})


def write_model(root, obj_id: int, mesh, *, dexnet_models: bool, resume: bool = False) -> None:
    """Writes model ``obj_id``'s files under root/models/%03d/, each atomically, skipping on resume
    the ones present.

    nontextured_simplified.ply is the generated mesh itself, the one gsj reads
    (``graspnet.model_path``), so gsj's labels do not depend on the other files. nontextured.ply
    is always the same surface with an edge at most every 4 mm: graspnetAPI (and gsj's
    ``graspnetapi`` labels mode) take its vertices as the object's point cloud, which a coarse
    mesh (a box's 8 corners) would leave empty. With dexnet_models, also textured.obj (that
    dense mesh) and textured.sdf, SDFGen's 100^3 signed distance grid (dex-net's model, read by
    graspnetAPI's evaluation).
    """
    mdir = Path(root) / "models" / f"{int(obj_id):03d}"
    simplified, full = mdir / "nontextured_simplified.ply", mdir / "nontextured.ply"
    obj, sdf = mdir / "textured.obj", mdir / "textured.sdf"

    def todo(path):
        return not (resume and path.is_file())

    coarse = graspnet.encode_ply(mesh)
    if todo(simplified):
        atomic.write_bytes(simplified, coarse)
    # The dense and dex-net files are made from the mesh as stored (float32 vertices), the one gsj reads.
    mesh = graspnet.decode_ply(coarse)
    want_obj = dexnet_models and todo(obj)
    if todo(full) or want_obj:
        dense = dexnet.dense_mesh(mesh, dexnet.DENSE_MAX_EDGE_M)
        if want_obj:
            atomic.write_bytes(obj, dexnet.encode_obj(dense))
        if todo(full):
            atomic.write_bytes(full, graspnet.encode_ply(dense))
    if dexnet_models and todo(sdf):
        atomic.write_bytes(sdf, dexnet.encode_sdf(*dexnet.sdf_grid(mesh, dexnet.SDF_DIM, dexnet.SDF_PADDING)))


def write_scene(cfg, meshes: dict, out, scene: int, pending, on_view=None) -> tuple[int, dict]:
    """Writes scene ``scene``'s files and its ``pending`` {(camera, view)} views under ``out``.

    Returns (views written, {camera: [clean pixels with no observed depth, clean pixels]}).
    """
    out = Path(out)
    cameras = tuple(cfg.cameras)
    holes = {c: [0, 0] for c in cameras}
    done = 0
    ids, T_table_obj, T_table_kinect = scene_layout(cfg, meshes, scene)
    atomic.write_text(graspnet.scene_dir(out, scene) / "object_id_list.txt",
                      "".join(f"{int(i)}\n" for i in ids))
    renderer = render.SceneRenderer([meshes[int(i)] for i in ids], T_table_obj, ids,
                                    table_size_m=float(cfg.table_size_m))
    # GraspNet-1Billion's per-view realsense pose in the kinect frame (both on one arm).
    T_table_rs = T_table_kinect @ camera_mount(cfg, "realsense")
    atomic.save_npy(graspnet.scene_dir(out, scene) / "rs_wrt_kn.npy",
                    geometry.invert(T_table_kinect) @ T_table_rs)
    for camera in cameras:
        cdir = graspnet.camera_dir(out, scene, camera)
        K = camera_intrinsics(cfg, camera)
        T_table_cam = T_table_kinect @ camera_mount(cfg, camera)
        atomic.save_npy(cdir / "camK.npy", K)
        atomic.save_npy(cdir / "camera_poses.npy", geometry.invert(T_table_cam[0]) @ T_table_cam)
        atomic.save_npy(cdir / "cam0_wrt_table.npy", T_table_cam[0])
        for view in range(int(cfg.num_views)):
            if (camera, view) not in pending:
                continue
            images = render_view(cfg, renderer, T_table_cam[view], camera, scene, view)
            seen = images["depth_clean_m"] > 0
            holes[camera][0] += int(np.count_nonzero(seen & (images["depth_m"] == 0)))
            holes[camera][1] += int(np.count_nonzero(seen))
            poses = geometry.invert(T_table_cam[view]) @ T_table_obj
            write_view(out, scene, camera, view, images, ids, poses, K)
            done += 1
            if on_view is not None:
                on_view()
    return done, holes


_WORKER: dict = {}


def _worker_context():
    """'fork' (no imports to repeat: about 1.5 s of CPU less per worker than 'spawn') unless JAX is
    loaded in this process (its threads make a fork unsafe) or the platform has no fork."""
    import multiprocessing
    import sys

    fork = "fork" in multiprocessing.get_all_start_methods() and "jax" not in sys.modules
    return multiprocessing.get_context("fork" if fork else "spawn")


def _worker_init(cfg) -> None:
    """A world worker process: the config and its meshes (the same seed: the same meshes)."""
    _WORKER["cfg"] = cfg
    _WORKER["meshes"] = objects.make_object_meshes(np.random.default_rng([int(cfg.seed), 0]), cfg)


def _worker_scene(out: str, scene: int, pending) -> tuple[int, dict]:
    return write_scene(_WORKER["cfg"], _WORKER["meshes"], out, scene, pending)


def generate_world(cfg, out, *, resume: bool = False, progress: bool = True, workers: int = 1) -> dict:
    """Writes the world of ``cfg`` under ``out``; returns a summary dict (counts, seconds).

    workers > 1: scenes are written by that many processes (the same files as one process).
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    out = Path(out)
    validate_config(cfg)
    cameras = tuple(cfg.cameras)
    h, w = image_size(cfg)
    _check_out_dir(out, cfg, resume)
    meshes = objects.make_object_meshes(np.random.default_rng([int(cfg.seed), 0]), cfg)
    with_dexnet = bool(cfg.get("dexnet_models", False))
    if with_dexnet:  # refused before anything is written
        for obj_id, mesh in meshes.items():
            dexnet.require_watertight(mesh, f"model {obj_id} ({mesh.metadata.get('family', 'mesh')})")
    if resume and out.is_dir():
        remove_stale_temporaries(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic.write_json(out / WORLD_JSON, world_manifest(cfg))
    for obj_id, mesh in meshes.items():
        write_model(out, obj_id, mesh, dexnet_models=with_dexnet, resume=resume)

    scene_list = list(range(int(cfg.first_scene), int(cfg.first_scene) + int(cfg.num_scenes)))
    num_views = int(cfg.num_views)
    total = len(scene_list) * num_views * len(cameras)
    done = skipped = 0
    holes = {c: [0, 0] for c in cameras}  # per camera: clean pixels with no observed depth, clean pixels
    todo = []  # (scene, pending (camera, view) pairs), in scene order
    for scene in scene_list:
        pending = {(c, v) for c in cameras for v in range(num_views)
                   if not (resume and view_is_done(out, scene, c, v))}
        skipped += total // len(scene_list) - len(pending)
        if pending or not resume:
            todo.append((scene, pending))
    bar = tqdm(total=total, initial=skipped, desc="gsj world", unit="view", disable=not progress, dynamic_ncols=True)

    def add(result) -> None:
        nonlocal done
        n, scene_holes = result
        done += n
        for c, (a, b) in scene_holes.items():
            holes[c][0] += a
            holes[c][1] += b

    workers = max(1, min(int(workers), len(todo)))
    try:
        if workers == 1:
            for scene, pending in todo:
                add(write_scene(cfg, meshes, out, scene, pending, on_view=lambda: bar.update(1)))
        else:
            # Scenes in worker processes: each scene draws only from its own seeds, so the files are
            # the same bytes whichever process writes them (tests/test_world_generate.py).
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(max_workers=workers, mp_context=_worker_context(),
                                     initializer=_worker_init, initargs=(cfg,)) as pool:
                futures = {pool.submit(_worker_scene, str(out), scene, pending): len(pending)
                           for scene, pending in todo}
                for f in as_completed(futures):
                    add(f.result())
                    bar.update(futures[f])
    finally:
        bar.close()
    return dict(root=str(out), scenes=len(scene_list), views=num_views, cameras=list(cameras),
                hole_fraction={c: (h / n if n else None) for c, (h, n) in holes.items()},
                width=w, height=h, models=len(meshes), rendered=done, skipped=skipped,
                seconds=time.perf_counter() - t0)
