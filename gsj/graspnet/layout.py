"""The GraspNet-1Billion folder layout: the writer (for generated worlds) and the reader.

The reader loads a view of a real GraspNet-1Billion copy or of a world written by
``gsj world`` with the same code, following graspnetAPI / graspnet-baseline conventions:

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

Writers encode in memory and go through ``gsj.atomic`` (temporary name, then rename), and
are byte-deterministic: PNGs by OpenCV, .npy by NumPy, and .mat by SciPy with its
timestamped text header replaced by a fixed one.
"""

from __future__ import annotations

import dataclasses
import io
import os
import re
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import scipy.io
from scipy.spatial.transform import Rotation

from gsj import atomic, geometry
from gsj.errors import GsjError

CAMERAS = ("kinect", "realsense")
FACTOR_DEPTH = 1000.0
IMAGE_KINDS = ("rgb", "depth", "label", "depth_clean")
_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by gsj (GraspNet-1Billion layout)"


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


# ---------------------------------------------------------------------------------- writers
def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a (H,W) uint8/uint16 grayscale or (H,W,3) uint8 RGB image (deterministic)."""
    image = np.ascontiguousarray(image)
    if image.ndim == 3:
        if image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"colour PNG needs (H,W,3) uint8, got {image.shape} {image.dtype}")
        image = np.ascontiguousarray(image[..., ::-1])  # OpenCV stores BGR
    elif image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"grayscale PNG needs (H,W) uint8/uint16, got {image.shape} {image.dtype}")
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - OpenCV only fails on unsupported dtypes, excluded above
        raise RuntimeError("cv2.imencode failed")
    return buf.tobytes()


def write_file(path, data: bytes) -> None:
    """Writes ``data`` under a temporary name and renames it onto ``path`` (no fsync: per-view
    files are many and small; the generator fsyncs the view's done marker written after them)."""
    with atomic.atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def write_png(path, image: np.ndarray) -> None:
    write_file(path, encode_png(image))


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H,W) metres (0 = none) -> uint16 millimetres, rounded, clipped to 65535."""
    mm = np.round(np.asarray(depth_m, dtype=np.float64) * FACTOR_DEPTH)
    return np.clip(np.where(np.isfinite(mm), mm, 0), 0, 65535).astype(np.uint16)


def label_to_png_dtype(label: np.ndarray) -> np.ndarray:
    """Label image as uint8 (as GraspNet stores it) or uint16 when ids exceed 254."""
    label = np.asarray(label)
    return label.astype(np.uint8 if int(label.max(initial=0)) <= 255 else np.uint16)


def encode_meta(object_ids: np.ndarray, poses_cam_obj: np.ndarray, K: np.ndarray) -> bytes:
    """meta .mat bytes: cls_indexes (1,n) int32 id + 1, poses (3,4,n) float32, intrinsic_matrix,
    factor_depth (GraspNet-1Billion's dtypes: integer class indexes, single-precision poses)."""
    object_ids = np.asarray(object_ids, dtype=np.int64).reshape(-1)
    poses = np.asarray(poses_cam_obj, dtype=np.float64).reshape(-1, 4, 4).astype(np.float32)
    buf = io.BytesIO()
    scipy.io.savemat(buf, {
        "cls_indexes": (object_ids + 1).astype(np.int32).reshape(1, -1),
        "poses": np.ascontiguousarray(np.transpose(poses[:, :3, :], (1, 2, 0))),
        "intrinsic_matrix": np.asarray(K, dtype=np.float64),
        "factor_depth": np.array([[FACTOR_DEPTH]]),
    }, do_compression=False, oned_as="row")
    data = bytearray(buf.getvalue())
    # The 116-byte descriptive text of the MAT-5 header holds a timestamp: make it fixed.
    data[:116] = _MAT_HEADER.ljust(116, b" ")
    return bytes(data)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(3,3) rotation -> unit quaternion (4,) [w, x, y, z] with w >= 0: the annotation xml's
    ``ori_in_world`` (graspnetAPI reads it with transforms3d, scalar first)."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat(canonical=True, scalar_first=True)


def quaternion_to_matrix(q) -> np.ndarray:
    """[w, x, y, z] (normalised here; ValueError if zero) -> (3,3) rotation."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True).as_matrix()


def encode_annotation(object_ids: np.ndarray, poses_cam_obj: np.ndarray, models_dir: str = "models") -> bytes:
    """graspnetAPI annotation xml: per object obj_id, obj_name, obj_path, pos_in_world, ori_in_world.

    graspnetAPI's xmlReader reads the children of <obj> by position, in this order; the pose
    is T_cam_obj of this view (graspnetAPI multiplies it by the camera pose to align).
    """
    lines = ["<?xml version=\"1.0\" ?>", "<scene>"]
    for obj_id, T in zip(np.asarray(object_ids).reshape(-1), np.asarray(poses_cam_obj).reshape(-1, 4, 4)):
        q = matrix_to_quaternion(T[:3, :3])
        name = f"{int(obj_id):03d}.ply"
        lines += [
            "    <obj>",
            f"        <obj_id>{int(obj_id)}</obj_id>",
            f"        <obj_name>{name}</obj_name>",
            f"        <obj_path>{models_dir}/{int(obj_id):03d}/nontextured.ply</obj_path>",
            "        <pos_in_world>{:.8f} {:.8f} {:.8f}</pos_in_world>".format(*T[:3, 3]),
            "        <ori_in_world>{:.8f} {:.8f} {:.8f} {:.8f}</ori_in_world>".format(*q),
            "    </obj>",
        ]
    lines.append("</scene>")
    return ("\n".join(lines) + "\n").encode("utf-8")


def encode_ply(mesh) -> bytes:
    """Binary little-endian PLY of a trimesh (vertices float32 metres, faces)."""
    return mesh.export(file_type="ply", encoding="binary")


def decode_ply(data: bytes):
    """The trimesh.Trimesh of PLY bytes, as ``load_meshes`` reads the file (process=False)."""
    import trimesh

    return trimesh.load(io.BytesIO(data), file_type="ply", force="mesh", process=False)


# ----------------------------------------------------------------------------------- reader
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


def read_png(path, *, what: str = "image") -> np.ndarray:
    """A PNG as stored (uint8/uint16, colour converted to RGB); GsjError if missing or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise GsjError(f"{path}: {what} is missing")
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise GsjError(f"{path}: {what} is not a readable PNG (corrupt or truncated file; "
                       "regenerate it, e.g. delete the view and run 'gsj world --resume')")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[..., :3]
        img = np.ascontiguousarray(img[..., ::-1])
    return img


def _read_depth(path, what: str) -> np.ndarray:
    img = read_png(path, what=what)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise GsjError(f"{path}: {what} must be a single-channel uint16 PNG in millimetres, "
                       f"got shape {img.shape} dtype {img.dtype}")
    return img


def load_npy(path: Path, what: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    if not path.is_file():
        raise GsjError(f"{path}: {what} is missing")
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as e:
        raise GsjError(f"{path}: {what} is not a readable .npy file ({e})") from e
    if arr.ndim < len(shape_tail) or arr.shape[arr.ndim - len(shape_tail):] != shape_tail:
        raise GsjError(f"{path}: {what} must have shape (..., {', '.join(map(str, shape_tail))}), got {arr.shape}")
    return np.asarray(arr, dtype=np.float64)


#: the largest object id a meta file, object_id_list.txt or a grasp array may name (ids index
#: models/%03d; GraspNet-1Billion has 88, a generated world at most ``generate.MAX_MODELS``)
MAX_OBJECT_ID = 1_000_000


def _mat_number_array(mat: dict, key: str, path: Path) -> np.ndarray:
    """A .mat field as a real float64 array; GsjError naming the file and key for text, cells,
    structs, complex or boolean values (what scipy.io reads from a malformed file)."""
    value = np.asarray(mat[key])
    if value.dtype.kind not in "iuf":
        kind = {"U": "text", "S": "text", "O": "a cell array or struct", "c": "complex numbers",
                "b": "booleans", "V": "a struct"}.get(value.dtype.kind, f"dtype {value.dtype}")
        raise GsjError(f"{path}: meta file's '{key}' holds {kind}, not real numbers; rewrite the file "
                       "(gsj world) or fix the dataset copy")
    return value.astype(np.float64)


def read_meta(path) -> dict:
    """meta .mat -> dict(object_ids (n,) int64 0-based, poses (n,4,4) T_cam_obj, K (3,3) or None,
    factor_depth float); GsjError naming the file on anything missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise GsjError(f"{path}: meta file is missing")
    try:
        mat = scipy.io.loadmat(path)
    except Exception as e:
        raise GsjError(f"{path}: meta file is not a readable .mat file ({type(e).__name__}: {e})") from e
    for key in ("cls_indexes", "poses"):
        if key not in mat:
            raise GsjError(f"{path}: meta file has no '{key}' (expected cls_indexes, poses (3,4,n), "
                           "intrinsic_matrix, factor_depth as in GraspNet-1Billion)")
    cls = _mat_number_array(mat, "cls_indexes", path).reshape(-1)
    if cls.size and (not np.all(np.isfinite(cls)) or np.any(cls < 1) or np.any(cls != np.round(cls))
                     or np.any(cls > MAX_OBJECT_ID + 1)):
        raise GsjError(f"{path}: cls_indexes must be positive integers (object id + 1, at most "
                       f"{MAX_OBJECT_ID + 1:,}), got {cls.tolist()[:8]}")
    poses = _mat_number_array(mat, "poses", path)
    n = cls.size
    if poses.ndim == 2 and n == 1:
        poses = poses[:, :, None]
    if poses.shape != (3, 4, n):
        raise GsjError(f"{path}: poses must have shape (3, 4, {n}) for {n} cls_indexes, got {poses.shape}")
    T = np.zeros((n, 4, 4))
    T[:, :3, :] = np.transpose(poses, (2, 0, 1))
    T[:, 3, 3] = 1.0
    K = None
    if "intrinsic_matrix" in mat:
        K = _mat_number_array(mat, "intrinsic_matrix", path)
        if K.shape != (3, 3):
            raise GsjError(f"{path}: intrinsic_matrix must be 3x3, got {K.shape}")
        if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
            raise GsjError(f"{path}: intrinsic_matrix must be finite with positive focal lengths "
                           f"(K[0, 0], K[1, 1]), got {K.tolist()}")
    factor = FACTOR_DEPTH
    if "factor_depth" in mat:
        f = _mat_number_array(mat, "factor_depth", path).reshape(-1)
        if f.size != 1:
            raise GsjError(f"{path}: factor_depth must be one number (depth units per metre; "
                           f"GraspNet: 1000), got {f.size} values")
        factor = float(f[0])
    if not (np.isfinite(factor) and factor > 0):
        raise GsjError(f"{path}: factor_depth must be finite and positive, got {factor}")
    return dict(object_ids=cls.astype(np.int64) - 1, poses=T, K=K, factor_depth=factor)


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


def read_annotation(path) -> tuple[np.ndarray, np.ndarray]:
    """graspnetAPI annotation xml -> (object_ids (n,) int64, T_cam_obj (n,4,4))."""
    path = Path(path)
    if not path.is_file():
        raise GsjError(f"{path}: annotation file is missing")
    try:
        top = ET.parse(path).getroot()
        ids, Ts = [], []
        for obj in top:
            ids.append(int(obj.find("obj_id").text))
            T = np.eye(4)
            T[:3, 3] = [float(x) for x in obj.find("pos_in_world").text.split()]
            T[:3, :3] = quaternion_to_matrix([float(x) for x in obj.find("ori_in_world").text.split()])
            Ts.append(T)
    except (ET.ParseError, AttributeError, ValueError, TypeError) as e:
        raise GsjError(f"{path}: not a graspnetAPI annotation xml ({type(e).__name__}: {e})") from e
    return np.array(ids, dtype=np.int64), np.array(Ts).reshape(-1, 4, 4)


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
    depth = _read_depth(dpath, "depth image")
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
        clean = _read_depth(cpath, "clean depth image")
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


def _short(items: list, n: int = 8) -> str:
    if not items:
        return "none"
    s = ", ".join(str(i) for i in items[:n])
    return s + (f", ... ({len(items)} in all)" if len(items) > n else "")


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


RIGID_TOL = 1e-4  # max |R^T R - I| and |det R - 1| of a pose (float32 storage keeps ~1e-7)
DONE_DIR = ".gsj_done"  # gsj world's per-view done markers (gsj.world.generate)


def rigid_errors(T: np.ndarray) -> np.ndarray:
    """(n,) deviation of (n, 4, 4) transforms from rigid: max over |R^T R - I|, |det R - 1| and the
    bottom row's |[0, 0, 0, 1] - row|; inf where any entry is not finite."""
    T = np.asarray(T, np.float64).reshape(-1, 4, 4)
    row = np.abs(T[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    err = np.maximum(geometry.rotation_errors(T[:, :3, :3]), row)
    return np.where(np.isfinite(T).all(axis=(1, 2)), err, np.inf)


def _require_rigid(T: np.ndarray, path: Path, what: str, tol: float = RIGID_TOL) -> None:
    err = rigid_errors(T)
    bad = np.flatnonzero(~(err <= tol))
    if bad.size:
        i = int(bad[0])
        why = ("has non-finite values" if not np.isfinite(err[i]) else
               f"is not a rigid transform (R orthonormal with det +1: off by {err[i]:.3g}, tolerance {tol:g})")
        raise GsjError(f"{path}: {what(i)} {why}; rewrite the file (gsj world) or fix the dataset copy")


def _unfinished_views(root: Path, scene: int, camera: str, generated: bool) -> list[tuple[int, str]]:
    """(view, what is missing) of views with some of their files but not all (or, in a generated
    world, without the done marker)."""
    cdir = camera_dir(root, scene, camera)
    kinds = {"rgb": ".png", "depth": ".png", "label": ".png", "meta": ".mat", "annotations": ".xml"}
    if generated:
        kinds["depth_clean"] = ".png"
    present = {}
    for sub, ext in kinds.items():
        d = cdir / sub
        names = os.listdir(d) if d.is_dir() else []
        present[sub] = {int(n[:4]) for n in names if re.fullmatch(r"\d{4}" + re.escape(ext), n)}
    if generated:
        d = cdir / DONE_DIR
        present[DONE_DIR] = {int(n[:4]) for n in (os.listdir(d) if d.is_dir() else [])
                             if re.fullmatch(r"\d{4}\.json", n)}
    seen = set().union(*present.values())
    out = []
    for v in sorted(seen):
        missing = [f"{sub}/{v:04d}{kinds.get(sub, '.json')}" for sub in present if v not in present[sub]]
        if missing:
            out.append((v, ", ".join(missing)))
    return out


def check_root(root, cameras=CAMERAS, *, progress: bool = False) -> dict:
    """Reads every view of ``cameras`` and every model a scene names; GsjError on the first bad file.

    Besides reading, it refuses: a view with some of its files missing (rgb, depth, label, meta,
    annotation; in a generated world also depth_clean and the done marker, i.e. a view gsj world
    did not finish), and any object, camera or table pose that is not finite and rigid (R
    orthonormal, det +1, bottom row 0 0 0 1, within ``RIGID_TOL``).
    Returns dict(scenes, views {camera: count}, models) of what was read.
    """
    from tqdm import tqdm

    root = _check_root(root)
    scenes = scene_ids(root)
    if not scenes:
        raise GsjError(f"{root / 'scenes'}: no scene_%04d directories")
    generated = (root / "world.json").is_file()
    counts, models = {}, set()
    for camera in cameras:
        for scene in scenes:
            unfinished = _unfinished_views(root, scene, camera, generated)
            if unfinished:
                v, missing = unfinished[0]
                fix = (f"run gsj world --resume --out {root} to finish it" if generated
                       else "complete or remove that view's files")
                raise GsjError(f"{camera_dir(root, scene, camera)}: view {v} is unfinished ({len(unfinished)} "
                               f"such view(s) in this scene): missing {missing}; {fix}")
        views = list_views(root, camera)
        counts[camera] = len(views)
        for scene, view in tqdm(views, desc=f"check {camera}", unit="view", disable=not progress):
            v = load_view(root, scene, camera, view)
            _require_rigid(v.poses, meta_path(root, scene, camera, view),
                           lambda i, ids=v.object_ids: f"the pose of object {int(ids[i])} (poses[:, :, {i}])")
            cdir = camera_dir(root, scene, camera)
            _require_rigid(v.camera_pose, cdir / "camera_poses.npy", lambda i, view=view: f"camera pose {view}")
            _require_rigid(v.cam0_wrt_table, cdir / "cam0_wrt_table.npy", lambda i: "the table alignment")
            new = [int(i) for i in v.object_ids if int(i) not in models]
            load_meshes(root, new)
            models.update(new)
    return dict(root=str(root), scenes=len(scenes), views=counts, models=len(models))
