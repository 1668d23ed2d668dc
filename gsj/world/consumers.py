"""What each consumer of a GraspNet-1Billion root needs, and which of it a root lacks.

The file lists are the ones the consumers open, read from their public source:
  graspnetapi  graspnetAPI's ``GraspNet.checkDataCompleteness`` (models 000-087 with
               nontextured.ply, textured.obj, textured.sdf; grasp_label/%03d_labels.npz;
               collision_label/scene_%04d/collision_labels.npz; per scene object_id_list.txt,
               rs_wrt_kn.npy; per camera camK.npy, camera_poses.npy, cam0_wrt_table.npy and 256
               views of rgb, depth, label, meta, annotations, rect); and every nontextured.ply
               dense enough for its vertex cloud (``coarse_models``).
  baseline     graspnet-baseline's ``dataset/graspnet_dataset.py``: ``load_grasp_labels``
               (grasp_label for every object 0-87 but 18), ``GraspNetDataset`` (256 views of
               rgb, depth, label, meta per scene and camera, collision_label per scene, images
               1280x720 as its ``CameraInfo(1280.0, 720.0, ...)`` assumes; cam0_wrt_table and
               camera_poses for ``remove_outlier``). Its ``tolerance/%03d_tolerance.npy`` files
               are made by its own ``gen_tolerance_label.py`` from grasp_label, so are not checked.
  gsj          gsj's reader (``gsj.graspnet.load_view`` / ``load_meshes``): for every view
               present (a file of it in any per-view folder) its depth, label and meta (and, in a
               generated world, depth_clean), the camera's camera_poses and cam0_wrt_table, and
               the models a scene names; any number of views (but one at least per scene and
               camera) and any image size.

The check runs over the scenes present (their numbers decide the splits a tool can load:
0-99 train, 100-189 test) and lists, per kind of file, how many are missing and the first one.
"""

from __future__ import annotations

from pathlib import Path

from gsj import graspnet
from gsj.errors import GsjError

CONSUMERS = ("graspnetapi", "baseline", "gsj")
NUM_MODELS = 88          # GraspNet-1Billion's object count: both tools loop over range(88)
NUM_VIEWS = 256          # both tools loop over range(256) views per scene
IMAGE_SIZE = (720, 1280)  # graspnet-baseline's CameraInfo(1280.0, 720.0, ...)
SPLITS = {"train": range(0, 100), "test_seen": range(100, 130), "test_similar": range(130, 160),
          "test_novel": range(160, 190)}


def _scene_object_ids(root: Path, scene: int) -> list[int]:
    """The scene's model ids ([] without object_id_list.txt: that file is then listed missing)."""
    if not (graspnet.scene_dir(root, scene) / "object_id_list.txt").is_file():
        return []
    return graspnet.read_object_ids(root, scene).tolist()


#: per view, the files gsj's reader opens (``load_view``): (folder, extension); a generated world's
#: views add depth_clean (``gsj cgn-train``'s clean-depth targets read it)
GSJ_VIEW_KINDS = (("depth", ".png"), ("label", ".png"), ("meta", ".mat"))
GSJ_GENERATED_VIEW_KINDS = GSJ_VIEW_KINDS + (("depth_clean", ".png"),)
_VIEW_DIRS = ("rgb", "depth", "label", "meta", "annotations", "depth_clean", "rect")


def present_views(root, scene: int, camera: str) -> list[int]:
    """Every view number of a scene and camera that any of its per-view folders (rgb, depth,
    label, meta, annotations, depth_clean, rect) holds a file of."""
    import os
    import re

    cdir = graspnet.camera_dir(root, scene, camera)
    views = set()
    for sub in _VIEW_DIRS:
        d = cdir / sub
        if d.is_dir():
            views |= {int(n[:4]) for n in os.listdir(d) if re.fullmatch(r"\d{4}\.[a-z]+", n)}
    return sorted(views)


def required_files(root, consumer: str, cameras=graspnet.CAMERAS) -> dict[str, list[Path]]:
    """{kind of file: [paths the consumer opens]} for the scenes present under root."""
    if consumer not in CONSUMERS:
        raise GsjError(f"--for {consumer}: unknown consumer (known: {', '.join(CONSUMERS)})")
    root = Path(root)
    scenes = graspnet.scene_ids(root)
    need: dict[str, list[Path]] = {}

    def add(kind, path):
        need.setdefault(kind, []).append(Path(path))

    models = root / "models"
    if consumer == "gsj":
        ids = sorted({i for s in scenes for i in _scene_object_ids(root, s)})
        for i in ids:
            path = graspnet.model_path(root, i)  # nontextured_simplified.ply in a generated world
            add(f"models/%03d/{path.name}", path)
        kinds = GSJ_GENERATED_VIEW_KINDS if (root / "world.json").is_file() else GSJ_VIEW_KINDS
        for s in scenes:
            add("object_id_list.txt", graspnet.scene_dir(root, s) / "object_id_list.txt")
            for cam in cameras:
                cdir = graspnet.camera_dir(root, s, cam)
                add(f"{cam}/camera_poses.npy", cdir / "camera_poses.npy")
                add(f"{cam}/cam0_wrt_table.npy", cdir / "cam0_wrt_table.npy")
                for v in present_views(root, s, cam):  # each view gsj would read: all its files
                    for kind, ext in kinds:
                        add(f"{cam}/{kind}/%04d{ext}", cdir / kind / f"{v:04d}{ext}")
        return need

    obj_range = range(NUM_MODELS)
    if consumer == "graspnetapi":
        for i in obj_range:
            for name in ("nontextured.ply", "textured.obj", "textured.sdf"):
                add(f"models/%03d/{name}", models / f"{i:03d}" / name)
    for i in obj_range:
        if consumer == "baseline" and i == 18:  # load_grasp_labels skips object 18
            continue
        add("grasp_label/%03d_labels.npz", root / "grasp_label" / f"{i:03d}_labels.npz")
    view_kinds = (("rgb", "png"), ("depth", "png"), ("label", "png"), ("meta", "mat"))
    if consumer == "graspnetapi":
        view_kinds += (("annotations", "xml"), ("rect", "npy"))
    for s in scenes:
        sdir = graspnet.scene_dir(root, s)
        add("collision_label/scene_%04d/collision_labels.npz",
            root / "collision_label" / f"scene_{s:04d}" / "collision_labels.npz")
        if consumer == "graspnetapi":
            add("scene_%04d/object_id_list.txt", sdir / "object_id_list.txt")
            add("scene_%04d/rs_wrt_kn.npy", sdir / "rs_wrt_kn.npy")
        for cam in cameras:
            cdir = graspnet.camera_dir(root, s, cam)
            names = ("camK.npy", "camera_poses.npy", "cam0_wrt_table.npy") if consumer == "graspnetapi" \
                else ("camera_poses.npy", "cam0_wrt_table.npy")
            for name in names:
                add(f"{cam}/{name}", cdir / name)
            for kind, ext in view_kinds:
                for v in range(NUM_VIEWS):
                    add(f"{cam}/{kind}/%04d.{ext}", cdir / kind / f"{v:04d}.{ext}")
    return need


MIN_VERTEX_DENSITY_M = 0.004  # graspnetAPI's vertex cloud needs a vertex every 4 mm of surface


def coarse_models(root) -> list[str]:
    """One line per models/%03d/nontextured.ply with fewer than one vertex per (4 mm)^2 of surface:
    graspnetAPI takes the PLY's vertices (voxel-downsampled at 8 mm) as the object's collision
    cloud, so a coarse mesh (a box of 8 vertices) leaves most of the object out of its checks."""
    import trimesh

    out = []
    for path in sorted(Path(root).glob("models/[0-9][0-9][0-9]/nontextured.ply")):
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
            area, n = float(mesh.area), len(mesh.vertices)
        except Exception as e:
            out.append(f"{path}: not a readable PLY mesh ({type(e).__name__}: {e})")
            continue
        per_vertex = area / max(n, 1)
        if per_vertex > MIN_VERTEX_DENSITY_M ** 2:
            out.append(f"{path}: too coarse for graspnetAPI's vertex cloud ({n} vertices for "
                       f"{area * 1e4:.1f} cm^2, one per {per_vertex * 1e6:.0f} mm^2; it needs one per "
                       f"{MIN_VERTEX_DENSITY_M ** 2 * 1e6:.0f} mm^2): 'gsj world' writes it dense; regenerate the world")
    return out


def check_consumer(root, consumer: str, cameras=graspnet.CAMERAS) -> dict:
    """What ``consumer`` lacks under root: dict(missing [(kind, count, first path)], problems
    [str], scenes [int], splits [complete split names])."""
    root = Path(root)
    scenes = graspnet.scene_ids(root)
    if not scenes:
        raise GsjError(f"{root / 'scenes'}: no scene_%04d directories")
    missing = []
    for kind, paths in required_files(root, consumer, cameras).items():
        absent = [p for p in paths if not p.is_file()]
        if absent:
            missing.append((kind, len(absent), absent[0]))
    problems = []
    if consumer == "baseline":
        for cam in cameras:
            for s in scenes:
                p = graspnet.image_path(root, s, cam, "depth", 0)
                if p.is_file():
                    shape = graspnet.read_png(p, what="depth image").shape
                    if tuple(shape) != IMAGE_SIZE:
                        problems.append(f"{p}: {shape[1]}x{shape[0]} images, graspnet-baseline assumes "
                                        "1280x720 (generate with configs/world.py:graspnet or "
                                        "--config.resolution=1.0)")
                    break
    if consumer == "gsj":
        for cam in cameras:
            empty = [s for s in scenes if not present_views(root, s, cam)]
            if empty:
                problems.append(f"{graspnet.camera_dir(root, empty[0], cam)}: no {cam} views ({len(empty)} such "
                                f"scene(s)): gsj reads the views a scene has, so it has none to read there")
    if consumer == "graspnetapi":
        coarse = coarse_models(root)
        if coarse:
            problems.append(f"{len(coarse)} x models/%03d/nontextured.ply too coarse or unreadable (first: {coarse[0]})")
    if consumer in ("graspnetapi", "baseline"):
        bad = [s for s in scenes if s >= 190]
        if bad:
            problems.append(f"scenes {bad[:4]}{'...' if len(bad) > 4 else ''} are outside GraspNet's "
                            "splits (0-189): neither tool loads them")
    present = set(scenes)
    splits = [name for name, r in SPLITS.items() if set(r) <= present]
    return dict(root=str(root), consumer=consumer, missing=missing, problems=problems,
                scenes=scenes, splits=splits)


def format_report(report: dict) -> list[str]:
    """Lines: one per missing kind and problem, or one 'ok' line."""
    c, root = report["consumer"], report["root"]
    splits = ", ".join(report["splits"]) or "none complete"
    lines = []
    for kind, n, first in report["missing"]:
        lines.append(f"{c}: missing {n} x {kind} (first: {first})")
    lines += [f"{c}: {p}" for p in report["problems"]]
    if not lines:
        lines.append(f"{c}: ok: {root} has every file {c} reads for its {len(report['scenes'])} scenes "
                     f"(complete GraspNet splits: {splits})")
    return lines
