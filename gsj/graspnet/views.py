"""One view of a GraspNet-1Billion scene as arrays (``View``, ``load_view``), its models, its points.

``load_view`` reads a view of a real GraspNet-1Billion copy or of a world written by
``gsj world`` with the same code, following graspnetAPI / graspnet-baseline conventions (the
layout: ``gsj.graspnet.layout``; each file: ``gsj.graspnet.files``).
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np

from gsj import geometry
from gsj.errors import GsjError
from gsj.graspnet.files import load_npy, read_depth, read_meta, read_png
from gsj.graspnet.layout import (_check_camera, _check_root, _short, camera_dir, image_path, meta_path,
                                 model_path, scene_dir, scene_ids, view_ids)

@dataclasses.dataclass(frozen=True, eq=False)
class View:
    """One camera view of a scene, as stored (see the module docstring for the conventions).

    depth_m (H,W) float32 metres, 0 = no reading; depth_clean_m (H,W) float32 or None (real
    data); label (H,W) int32 object id + 1, 0 = table/background; K (3,3) float64;
    object_ids (n,) int64 0-based model ids in scene order (cls_indexes - 1); poses (n,4,4)
    float64 T_cam_obj; camera_pose (4,4) this view's camera in view 0's camera frame;
    cam0_wrt_table (4,4) view 0's camera in the table frame.
    """

    root: Path
    scene: int
    camera: str
    view: int
    depth_m: np.ndarray
    depth_clean_m: np.ndarray | None
    label: np.ndarray
    K: np.ndarray
    object_ids: np.ndarray
    poses: np.ndarray
    camera_pose: np.ndarray
    cam0_wrt_table: np.ndarray

    @property
    def T_table_cam(self) -> np.ndarray:
        """(4,4) this view's camera pose in the table frame (cam0_wrt_table @ camera_pose)."""
        return self.cam0_wrt_table @ self.camera_pose

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.depth_m.shape)

    def read_rgb(self) -> np.ndarray:
        """(H,W,3) uint8 RGB of this view (read on demand)."""
        path = image_path(self.root, self.scene, self.camera, "rgb", self.view)
        img = read_png(path, what="rgb image")
        if img.ndim != 3 or img.shape[:2] != self.shape or img.dtype != np.uint8:
            raise GsjError(f"{path}: rgb image must be {self.shape[0]}x{self.shape[1]}x3 uint8, "
                           f"got shape {img.shape} dtype {img.dtype}")
        return img


def load_view(root, scene: int, camera: str, view: int) -> View:
    """Loads one view (GraspNet-1Billion conventions: depth / factor_depth, label = id + 1)."""
    root = _check_root(root)
    _check_camera(camera)
    scene, view = int(scene), int(view)
    sdir, cdir = scene_dir(root, scene), camera_dir(root, scene, camera)
    if not sdir.is_dir():
        raise GsjError(f"{sdir}: scene {scene} does not exist under {root} (scenes: {_short(scene_ids(root))})")
    if not cdir.is_dir():
        raise GsjError(f"{cdir}: scene {scene} has no {camera} camera directory")
    dpath = image_path(root, scene, camera, "depth", view)
    if not dpath.is_file():
        raise GsjError(f"{dpath}: view {view} of scene {scene} ({camera}) does not exist "
                       f"(views present: {_short(view_ids(root, scene, camera))})")
    meta = read_meta(meta_path(root, scene, camera, view))
    depth = read_depth(dpath, "depth image")
    lpath = image_path(root, scene, camera, "label", view)
    label = read_png(lpath, what="label image")
    if label.ndim != 2 or label.dtype not in (np.uint8, np.uint16):
        raise GsjError(f"{lpath}: label image must be a single-channel uint8/uint16 PNG, "
                       f"got shape {label.shape} dtype {label.dtype}")
    if label.shape != depth.shape:
        raise GsjError(f"{lpath}: label image is {label.shape[1]}x{label.shape[0]} but the depth "
                       f"image {dpath} is {depth.shape[1]}x{depth.shape[0]}")
    cpath = image_path(root, scene, camera, "depth_clean", view)
    clean = None
    if cpath.is_file():
        clean = read_depth(cpath, "clean depth image")
        if clean.shape != depth.shape:
            raise GsjError(f"{cpath}: clean depth is {clean.shape[1]}x{clean.shape[0]}, depth is "
                           f"{depth.shape[1]}x{depth.shape[0]}")
    K = meta["K"]
    if K is None:
        K = load_npy(cdir / "camK.npy", "camera intrinsics", (3, 3))
    poses_path = cdir / "camera_poses.npy"
    cam_poses = load_npy(poses_path, "camera poses", (4, 4))
    if cam_poses.ndim != 3 or view >= len(cam_poses):
        raise GsjError(f"{poses_path}: has {len(cam_poses) if cam_poses.ndim == 3 else 0} camera poses, "
                       f"view {view} needs at least {view + 1}")
    cam0 = load_npy(cdir / "cam0_wrt_table.npy", "table alignment (cam0_wrt_table)", (4, 4))
    factor = meta["factor_depth"]
    return View(
        root=root, scene=scene, camera=camera, view=view,
        depth_m=(depth.astype(np.float32) / np.float32(factor)),
        depth_clean_m=None if clean is None else clean.astype(np.float32) / np.float32(factor),
        label=label.astype(np.int32), K=K, object_ids=meta["object_ids"], poses=meta["poses"],
        camera_pose=cam_poses[view], cam0_wrt_table=cam0.reshape(4, 4))


_MESH_CACHE: dict[tuple[str, int, float], object] = {}
_MESH_LOCK = threading.Lock()


def load_meshes(root, object_ids) -> dict:
    """{model id: trimesh.Trimesh} from each ``model_path`` (cached per file).

    Where that is not models/%03d/nontextured.ply (a generated world), the vertices of that
    nontextured.ply ride along as ``mesh.metadata["graspnetapi_vertices"]`` (N, 3): graspnetAPI's
    evaluation takes them as the object's cloud, and so does the labels' mode ``graspnetapi``.
    """
    import trimesh

    root = Path(root)
    out = {}
    for obj_id in np.asarray(object_ids, dtype=np.int64).reshape(-1):
        obj_id = int(obj_id)
        path = model_path(root, obj_id)
        if not path.is_file():
            raise GsjError(f"{path}: object id {obj_id} has no model (expected models/{obj_id:03d}/{path.name} "
                           f"under {root})")
        ply = path.with_name("nontextured.ply")
        other = ply if ply != path and ply.is_file() else None
        key = (str(path.resolve()), obj_id, path.stat().st_mtime, other and other.stat().st_mtime)
        with _MESH_LOCK:
            mesh = _MESH_CACHE.get(key)
        if mesh is None:
            try:
                mesh = trimesh.load(path, force="mesh", process=False)
            except Exception as e:
                raise GsjError(f"{path}: model of object {obj_id} is not a readable PLY mesh ({e})") from e
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                raise GsjError(f"{path}: model of object {obj_id} has no triangles")
            if other is not None:
                try:
                    v = np.asarray(trimesh.load(other, force="mesh", process=False).vertices, np.float64)
                except Exception as e:
                    raise GsjError(f"{other}: model of object {obj_id} is not a readable PLY mesh ({e})") from e
                mesh.metadata["graspnetapi_vertices"] = v
            with _MESH_LOCK:
                _MESH_CACHE[key] = mesh
        out[obj_id] = mesh
    return out


def observed_points(view: View, *, per_object: bool = False, clean: bool = False):
    """Camera-frame points (M,3) float32 of the valid depth pixels (row-major pixel order).

    clean=True uses the noise-free depth (generated worlds only). per_object=True also returns
    (M,) int64 object ids (label - 1; -1 for table/background).
    """
    depth = view.depth_clean_m if clean else view.depth_m
    if depth is None:
        raise GsjError(f"{camera_dir(view.root, view.scene, view.camera)}: view {view.view} has no depth_clean "
                       "image (real GraspNet-1Billion data has none; use clean=False)")
    valid = depth > 0
    points = geometry.backproject(depth, view.K)[valid].astype(np.float32)
    if per_object:
        return points, view.label[valid].astype(np.int64) - 1
    return points
