"""The GraspNet-1Billion folder layout: where every file of a scene and a model lies, and which exist.

A GraspNet-1Billion copy (or a world written by ``gsj world``), as graspnetAPI /
graspnet-baseline read it:

  scenes/scene_%04d/object_id_list.txt                 0-based model ids, one a line
  scenes/scene_%04d/rs_wrt_kn.npy                      (V,4,4) realsense pose in the kinect frame, per view
  scenes/scene_%04d/<camera>/rgb/%04d.png              8-bit colour
  scenes/scene_%04d/<camera>/depth/%04d.png            uint16 millimetres (factor_depth 1000), 0 = none
  scenes/scene_%04d/<camera>/label/%04d.png            object id + 1, 0 = table / background
  scenes/scene_%04d/<camera>/depth_clean/%04d.png      generated worlds only: noise-free depth
  scenes/scene_%04d/<camera>/meta/%04d.mat             cls_indexes int32 (1-based: id + 1), poses (3,4,n)
                                                       float32 T_cam_obj, intrinsic_matrix, factor_depth
  scenes/scene_%04d/<camera>/annotations/%04d.xml      graspnetAPI xml (obj_id 0-based, T_cam_obj
                                                       as position + quaternion w x y z)
  scenes/scene_%04d/<camera>/camK.npy                  (3,3) intrinsics
  scenes/scene_%04d/<camera>/camera_poses.npy          (V,4,4) view v's camera pose in view 0's frame
  scenes/scene_%04d/<camera>/cam0_wrt_table.npy        (4,4) view 0's camera pose in the table frame
  models/%03d/nontextured.ply                          model meshes, metres (generated worlds: dense
                                                       for graspnetAPI when dexnet_models is on)
  models/%03d/nontextured_simplified.ply               generated worlds: the generated mesh, what gsj reads
  models/%03d/textured.obj, textured.sdf               generated worlds with dexnet_models: dex-net's model
                                                       (gsj.world.dexnet), read by graspnetAPI's evaluation

The files' contents are ``gsj.graspnet.files`` (writers and readers), a whole view is
``gsj.graspnet.views``, the check of a whole root ``gsj.graspnet.checks``, and the label files
``gsj.graspnet.labels_io``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from gsj.errors import GsjError

CAMERAS = ("kinect", "realsense")
FACTOR_DEPTH = 1000.0
IMAGE_KINDS = ("rgb", "depth", "label", "depth_clean")
#: the largest object id a meta file, object_id_list.txt or a grasp array may name (ids index
#: models/%03d; GraspNet-1Billion has 88, a generated world at most ``generate.MAX_MODELS``)
MAX_OBJECT_ID = 1_000_000
DONE_DIR = ".gsj_done"  # gsj world's per-view done markers (gsj.world.generate)


# ----------------------------------------------------------------------------------- paths
def scene_dir(root, scene: int) -> Path:
    return Path(root) / "scenes" / f"scene_{int(scene):04d}"


def camera_dir(root, scene: int, camera: str) -> Path:
    return scene_dir(root, scene) / camera


def image_path(root, scene: int, camera: str, kind: str, view: int) -> Path:
    """Path of rgb / depth / label / depth_clean PNG of one view."""
    return camera_dir(root, scene, camera) / kind / f"{int(view):04d}.png"


def meta_path(root, scene: int, camera: str, view: int) -> Path:
    return camera_dir(root, scene, camera) / "meta" / f"{int(view):04d}.mat"


def annotation_path(root, scene: int, camera: str, view: int) -> Path:
    return camera_dir(root, scene, camera) / "annotations" / f"{int(view):04d}.xml"


def model_path(root, object_id: int) -> Path:
    """The model mesh gsj reads: models/%03d/nontextured.ply of a GraspNet-1Billion copy; in a
    world gsj generated (world.json present) nontextured_simplified.ply, the generated mesh
    itself (its nontextured.ply may be the dense copy for graspnetAPI: same surface, more
    triangles, which would change gsj's area samples and so every label)."""
    mdir = Path(root) / "models" / f"{int(object_id):03d}"
    generated = (Path(root) / "world.json").is_file()
    return mdir / ("nontextured_simplified.ply" if generated else "nontextured.ply")


def view_files(root, scene: int, camera: str, view: int, *, with_clean: bool = True) -> list[Path]:
    """All per-view files of one camera view (what a generated view consists of)."""
    kinds = IMAGE_KINDS if with_clean else IMAGE_KINDS[:3]
    return ([image_path(root, scene, camera, k, view) for k in kinds]
            + [meta_path(root, scene, camera, view), annotation_path(root, scene, camera, view)])


# ----------------------------------------------------------------------------------- listing
def _check_root(root) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise GsjError(f"data root {root} does not exist or is not a directory "
                       "(give a GraspNet-1Billion copy or a directory written by 'gsj world')")
    if not (root / "scenes").is_dir():
        raise GsjError(f"data root {root} has no 'scenes' directory: not a GraspNet-1Billion layout "
                       "(expected scenes/scene_%04d/<camera>/...; generate one with 'gsj world')")
    return root


def _check_camera(camera: str) -> str:
    if camera not in CAMERAS:
        raise GsjError(f"camera {camera!r} is not one of {', '.join(CAMERAS)}")
    return camera


def scene_ids(root) -> list[int]:
    """Sorted scene numbers present under root/scenes (scene_%04d directories)."""
    root = _check_root(root)
    ids = []
    for p in (root / "scenes").iterdir():
        m = re.fullmatch(r"scene_(\d{4})", p.name)
        if m and p.is_dir():
            ids.append(int(m.group(1)))
    return sorted(ids)


def view_ids(root, scene: int, camera: str) -> list[int]:
    """Sorted view numbers of one scene and camera with depth, label and meta present."""
    cdir = camera_dir(root, scene, _check_camera(camera))

    def stems(sub, ext):
        d = cdir / sub
        if not d.is_dir():
            return set()
        return {int(n[:-len(ext)]) for n in os.listdir(d) if re.fullmatch(r"\d{4}" + re.escape(ext), n)}

    return sorted(stems("depth", ".png") & stems("label", ".png") & stems("meta", ".mat"))


def list_views(root, camera: str) -> list[tuple[int, int]]:
    """All (scene, view) pairs of a camera under root, sorted."""
    root = _check_root(root)
    _check_camera(camera)
    return [(s, v) for s in scene_ids(root) for v in view_ids(root, s, camera)]


def read_object_ids(root, scene: int) -> np.ndarray:
    """(n,) int64 model ids of scenes/scene_%04d/object_id_list.txt (0-based, one a line);
    GsjError naming the file and line for a missing file or a token that is not an integer id."""
    path = scene_dir(root, scene) / "object_id_list.txt"
    if not path.is_file():
        raise GsjError(f"{path}: object_id_list.txt is missing (one 0-based model id a line)")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise GsjError(f"{path}: not a text file of object ids (one 0-based model id a line)") from None
    ids = []
    for line_no, line in enumerate(text.splitlines(), 1):
        for token in line.split():
            try:
                value = int(token)
            except ValueError:
                value = None
            if value is None or not 0 <= value <= MAX_OBJECT_ID:
                raise GsjError(f"{path}: line {line_no}: {token!r} is not an object id (an integer in "
                               f"0..{MAX_OBJECT_ID:,}, one 0-based model id a line); fix the file")
            ids.append(value)
    return np.array(ids, dtype=np.int64)


def _short(items: list, n: int = 8) -> str:
    if not items:
        return "none"
    s = ", ".join(str(i) for i in items[:n])
    return s + (f", ... ({len(items)} in all)" if len(items) > n else "")
