"""Readers for public rectangle-grasp datasets: Cornell, Jacquard, Pinto & Gupta patches.

Each reader yields ``RectSample``s: an image (RGB and/or depth) with its positive grasp
rectangles ``(cx, cy, w, h, theta)`` (see ``gsj.rects.iou``). Format facts:

- Cornell: ``pcdXXXXr.png`` (RGB), ``pcdXXXXcpos.txt`` / ``pcdXXXXcneg.txt``: 4 lines ``x y``
  per rectangle. The edge vertex 0 -> 1 is taken as the closing axis (its length is the
  opening width) and 1 -> 2 as the jaw, as the common loaders do (ggcnn). Some vertices are
  ``NaN``: such a rectangle is dropped. Depth comes from ``pcdXXXXd.tiff`` when present
  (metres), else from the ASCII ``pcdXXXX.txt`` point cloud (``x y z rgb index``, mm; the range
  ``|p|`` is written at pixel ``index``).
- Jacquard: ``*_grasps.txt`` lines ``x;y;theta;w;h`` with theta in degrees, counter-clockwise as
  displayed (our theta = -radians), w the opening, h the jaw; ``*_RGB.png`` (1024x1024) and
  ``*_perfect_depth.tiff`` (float metres).
- GraspNet-1Billion (a real copy or a labelled ``gsj world``): ``scenes/scene_%04d/<camera>/rect/%04d.npy``
  (M, 7) rows ``[center_x, center_y, open_x, open_y, height, score, object_id]`` (graspnetAPI's
  RectGraspGroup; score = 1.1 - friction) beside ``rgb/%04d.png`` and ``depth/%04d.png`` (mm); the
  rectangle spans centre +- (open - centre) and +- height / 2 across (``gsj.rects.graspnet``).
- Pinto & Gupta patch release: ``{Train,Validation,Test}/{positive,negative}/Images/<name>`` and
  a ``dataInfo.txt`` (in the class folder or beside the images) with lines ``name,angle``. A
  patch is centred on the grasp point; its rectangle is the centre with the given angle
  (degrees unless told) and a configured width and height.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from gsj import graspnet
from gsj.errors import GsjError, require
from gsj.grasps.array import validate_rect_grasps
from gsj.rects.graspnet import rect_grasps_to_rects
from gsj.rects.iou import wrap_angle


@dataclasses.dataclass
class RectSample:
    """One image with its grasp rectangles (positive unless ``label`` says otherwise)."""
    name: str
    rects: np.ndarray                 # (K, 5) float32 (cx, cy, w, h, theta) pixels / radians
    rgb: np.ndarray | None = None     # (H, W, 3) uint8
    depth_m: np.ndarray | None = None  # (H, W) float32 metres, 0 = invalid
    negative_rects: np.ndarray | None = None  # (M, 5) float32 labelled failures, if any
    label: int = 1                    # patches: 1 positive, 0 negative
    scores: np.ndarray | None = None  # (K,) per rectangle, where the format has one (GraspNet)
    group: int | None = None          # images of one group (a GraspNet scene) share a split


def _read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise GsjError(f"{path}: cannot be read as an image (corrupt or not an image file)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _read_depth_tiff(path: Path) -> np.ndarray:
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2:
        raise GsjError(f"{path}: cannot be read as a single-channel depth TIFF")
    d = d.astype(np.float32)
    d[~np.isfinite(d)] = 0.0
    return d


# ----------------------------------------------------------------------------- Cornell

def cornell_vertices_to_rects(vertices: np.ndarray) -> np.ndarray:
    """(K, 4, 2) Cornell vertices (x, y) -> (K, 5) rectangles; rows with any NaN are dropped."""
    v = np.asarray(vertices, np.float64).reshape(-1, 4, 2)
    v = v[np.all(np.isfinite(v), axis=(1, 2))]
    e01 = v[:, 1] - v[:, 0]
    e12 = v[:, 2] - v[:, 1]
    ctr = v.mean(axis=1)
    theta = wrap_angle(np.arctan2(e01[:, 1], e01[:, 0]))
    return np.stack([ctr[:, 0], ctr[:, 1], np.hypot(*e01.T), np.hypot(*e12.T), theta], 1).astype(np.float32)


def parse_cornell_rects(path: Path) -> np.ndarray:
    """A ``cpos.txt`` / ``cneg.txt`` file -> (K, 5) float32 rectangles (NaN rectangles dropped)."""
    rows = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 2:
            raise GsjError(f"{path}:{lineno}: expected 'x y', got {line!r}")
        try:
            rows.append([float(parts[0]), float(parts[1])])   # float('NaN') parses
        except ValueError:
            raise GsjError(f"{path}:{lineno}: not numbers: {line!r}") from None
    if len(rows) % 4:
        raise GsjError(f"{path}: {len(rows)} vertex lines, not a multiple of 4 (4 lines per rectangle)")
    return cornell_vertices_to_rects(np.asarray(rows).reshape(-1, 4, 2))


def parse_pcd_depth(path: Path, height: int = 480, width: int = 640) -> np.ndarray:
    """Cornell ASCII point cloud (x y z rgb index, mm) -> (H, W) float32 range in metres."""
    lines = Path(path).read_text().splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.startswith("DATA")) + 1
    except StopIteration:
        raise GsjError(f"{path}: no 'DATA ascii' line; not a PCD point cloud") from None
    data = np.loadtxt(lines[start:], ndmin=2) if start < len(lines) else np.zeros((0, 5))
    require(data.shape[1] >= 5, f"{path}: expected 5 columns (x y z rgb index), got {data.shape[1]}")
    depth = np.zeros(height * width, np.float32)
    idx = data[:, 4].astype(np.int64)
    ok = (idx >= 0) & (idx < height * width)
    depth[idx[ok]] = np.linalg.norm(data[ok, :3], axis=1) / 1000.0
    return depth.reshape(height, width)


def read_cornell(root) -> Iterator[RectSample]:
    """Every ``pcdXXXXr.png`` under ``root`` (recursively) with its positive/negative rectangles."""
    root = Path(root)
    require(root.is_dir(), f"--cornell {root}: not a directory")
    images = sorted(root.rglob("pcd*r.png"))
    require(bool(images), f"--cornell {root}: no pcdXXXXr.png files found (is this the Cornell grasp dataset?)")
    for img_path in images:
        stem = img_path.name[:-len("r.png")]
        pos_path = img_path.with_name(stem + "cpos.txt")
        require(pos_path.exists(), f"{img_path}: its rectangles {pos_path.name} are missing")
        neg_path = img_path.with_name(stem + "cneg.txt")
        depth = None
        if img_path.with_name(stem + "d.tiff").exists():
            depth = _read_depth_tiff(img_path.with_name(stem + "d.tiff"))
        elif img_path.with_name(stem + ".txt").exists():
            rgb_shape = _read_rgb(img_path).shape
            depth = parse_pcd_depth(img_path.with_name(stem + ".txt"), rgb_shape[0], rgb_shape[1])
        yield RectSample(
            name=stem, rects=parse_cornell_rects(pos_path), rgb=_read_rgb(img_path), depth_m=depth,
            negative_rects=parse_cornell_rects(neg_path) if neg_path.exists() else None)


# ----------------------------------------------------------------------------- Jacquard

def parse_jacquard_grasps(path: Path) -> np.ndarray:
    """A ``*_grasps.txt`` file (``x;y;theta_deg;w;h``) -> (K, 5) float32 rectangles."""
    rows = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.strip().split(";")
        try:
            x, y, theta_deg, w, h = (float(p) for p in parts)
        except ValueError:
            raise GsjError(f"{path}:{lineno}: expected 'x;y;theta;w;h' numbers, got {line!r}") from None
        rows.append([x, y, w, h, float(wrap_angle(-np.deg2rad(theta_deg)))])
    return np.asarray(rows, np.float32).reshape(-1, 5)


def read_jacquard(root) -> Iterator[RectSample]:
    """Every ``*_grasps.txt`` under ``root`` with its RGB and perfect depth."""
    root = Path(root)
    require(root.is_dir(), f"--jacquard {root}: not a directory")
    files = sorted(root.rglob("*_grasps.txt"))
    require(bool(files), f"--jacquard {root}: no *_grasps.txt files found (is this the Jacquard dataset?)")
    for g in files:
        stem = g.name[:-len("_grasps.txt")]
        rgb_path = g.with_name(stem + "_RGB.png")
        depth_path = g.with_name(stem + "_perfect_depth.tiff")
        require(rgb_path.exists() or depth_path.exists(),
                f"{g}: neither {rgb_path.name} nor {depth_path.name} exists beside it")
        yield RectSample(name=stem, rects=parse_jacquard_grasps(g),
                         rgb=_read_rgb(rgb_path) if rgb_path.exists() else None,
                         depth_m=_read_depth_tiff(depth_path) if depth_path.exists() else None)


# ----------------------------------------------------------------------------- Pinto & Gupta

_SPLITS = ("Train", "Validation", "Test")


def parse_data_info(path: Path) -> dict[str, float]:
    """``dataInfo.txt`` lines ``name,angle`` -> {name: angle} (angle as written)."""
    out = {}
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = [p.strip() for p in re.split(r"[,\s]+", line.strip()) if p.strip()]
        if len(parts) != 2:
            raise GsjError(f"{path}:{lineno}: expected 'name,angle', got {line!r}")
        try:
            out[parts[0]] = float(parts[1])
        except ValueError:
            raise GsjError(f"{path}:{lineno}: angle {parts[1]!r} is not a number") from None
    return out


def read_patches(root, *, split: str | None = None, rect_width_frac: float = 0.5,
                 rect_height_frac: float = 0.25, angle_unit: str = "degrees",
                 include_negative: bool = False) -> Iterator[RectSample]:
    """Patches of the Pinto & Gupta release; one centred rectangle per positive patch.

    split: one of Train / Validation / Test, or None for all. rect_*_frac: rectangle size as
    a fraction of the patch side. Negative patches (label 0, no rectangles) only if asked.
    """
    root = Path(root)
    require(root.is_dir(), f"--patches {root}: not a directory")
    require(angle_unit in ("degrees", "radians"), f"angle_unit={angle_unit!r}: use degrees or radians")
    splits = _SPLITS if split is None else (split,)
    found = False
    for sp in splits:
        for cls, label in (("positive", 1), ("negative", 0)):
            folder = root / sp / cls
            if not folder.is_dir():
                continue
            info_path = next((p for p in (folder / "dataInfo.txt", folder / "Images" / "dataInfo.txt")
                              if p.exists()), None)
            require(info_path is not None, f"{folder}: no dataInfo.txt (expected lines 'name,angle')")
            found = True
            if label == 0 and not include_negative:
                continue
            info = parse_data_info(info_path)
            for name, angle in sorted(info.items()):
                img_path = folder / "Images" / name
                if not img_path.exists() and not Path(name).suffix:
                    img_path = next(iter(sorted((folder / "Images").glob(name + ".*"))), img_path)
                require(img_path.exists(), f"{info_path}: lists {name!r} but {img_path} does not exist")
                rgb = _read_rgb(img_path)
                h, w = rgb.shape[:2]
                theta = np.deg2rad(angle) if angle_unit == "degrees" else angle
                rects = np.zeros((0, 5), np.float32)
                if label == 1:
                    rects = np.array([[(w - 1) / 2, (h - 1) / 2, rect_width_frac * w, rect_height_frac * h,
                                       wrap_angle(theta)]], np.float32)
                yield RectSample(name=f"{sp}/{cls}/{Path(name).stem}", rects=rects, rgb=rgb, label=label)
    require(found, f"--patches {root}: no {{Train,Validation,Test}}/{{positive,negative}} folders found")


# ----------------------------------------------------------------------------- GraspNet-1Billion

def read_graspnet_rects(root, camera: str = "kinect", *, max_scenes: int = -1) -> Iterator[RectSample]:
    """Every view of ``camera`` with a ``rect/%04d.npy`` under ``root/scenes``: its RGB, depth and
    all its rectangles (with scores and group = scene number)."""
    root = Path(root)
    require(root.is_dir(), f"--config.data_root={root}: not a directory")
    require(camera in graspnet.CAMERAS, f"--config.graspnet_camera={camera!r}: use kinect or realsense")
    scenes = graspnet.scene_ids(root)
    if max_scenes > 0:
        scenes = scenes[:max_scenes]
    found = False
    for scene in scenes:
        rect_dir = graspnet.camera_dir(root, scene, camera) / "rect"
        views = sorted(int(p.stem) for p in rect_dir.glob("[0-9][0-9][0-9][0-9].npy")) if rect_dir.is_dir() else []
        for view in views:
            found = True
            path = rect_dir / f"{view:04d}.npy"
            try:
                rows = np.load(path, allow_pickle=False)
            except (ValueError, OSError, EOFError) as e:
                raise GsjError(f"{path}: not a readable .npy rect array ({type(e).__name__}: {e})") from None
            rows = validate_rect_grasps(rows, source=str(path))
            rgb = _read_rgb(graspnet.image_path(root, scene, camera, "rgb", view))
            dpath = graspnet.image_path(root, scene, camera, "depth", view)
            depth = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
            require(depth is not None and depth.ndim == 2, f"{dpath}: cannot be read as a uint16 depth PNG")
            yield RectSample(name=f"scene_{scene:04d}/{camera}/{view:04d}", rects=rect_grasps_to_rects(rows),
                             rgb=rgb, depth_m=depth.astype(np.float32) / graspnet.FACTOR_DEPTH,
                             scores=rows[:, 5].copy(), group=int(scene))
    require(found, f"{root}/scenes: no {camera}/rect/%04d.npy files (label a generated world with "
                   "'gsj world-labels', or unpack GraspNet-1Billion's rect labels)")
