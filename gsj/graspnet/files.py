"""GraspNet-1Billion's per-view files, one at a time: the writers (for generated worlds) and the readers.

Writers encode in memory and go through ``gsj.atomic`` (temporary name, then rename), and
are byte-deterministic: PNGs by OpenCV, .npy by NumPy, and .mat by SciPy with its
timestamped text header replaced by a fixed one. Readers raise one GsjError naming the file
on anything missing or malformed. (Where each file lies: ``gsj.graspnet.layout``.)
"""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import scipy.io
from scipy.spatial.transform import Rotation

from gsj import atomic
from gsj.errors import GsjError
from gsj.graspnet.layout import FACTOR_DEPTH, MAX_OBJECT_ID

_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by gsj (GraspNet-1Billion layout)"


# ----------------------------------------------------------------------------------- writers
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


# ----------------------------------------------------------------------------------- readers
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


def read_depth(path, what: str) -> np.ndarray:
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
