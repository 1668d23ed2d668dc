"""Rigid transforms, rotations and the pinhole camera. Pure NumPy, vectorised.

Conventions: 4x4 homogeneous transforms ``T_a_b`` map points in frame b to frame a
(``p_a = T_a_b @ p_b``). Cameras follow OpenCV / GraspNet: x right, y down, z forward; pixel
(u, v) = (column, row) has its centre at integer coordinates, so
``x = (u - cx) * z / fx`` as graspnetAPI back-projects depth.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations and (..., 3) translations -> (..., 4, 4) transforms."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Applies one (4, 4) transform to points (..., 3)."""
    T = np.asarray(T)
    return points @ T[:3, :3].T + T[:3, 3]


def transform_vectors(T: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotates direction vectors (..., 3) by the rotation part of T (4, 4)."""
    return vectors @ np.asarray(T)[:3, :3].T


def axis_angle_to_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: axes (..., 3) (normalised here) and angles (...,) radians -> (..., 3, 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, dtype=np.float64)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    R = np.stack([
        np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], -1),
        np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], -1),
        np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], -1),
    ], -2)
    return R


def rot_x(a):
    return axis_angle_to_matrix(np.array([1.0, 0, 0]), a)


def rot_y(a):
    return axis_angle_to_matrix(np.array([0, 1.0, 0]), a)


def rot_z(a):
    return axis_angle_to_matrix(np.array([0, 0, 1.0]), a)


def rotation_angle_between(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians) between rotations (..., 3, 3), broadcasting."""
    tr = np.einsum("...ij,...ij->...", R1, R2)  # trace(R1^T R2)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def rotation_errors(R: np.ndarray) -> np.ndarray:
    """Per matrix (..., 3, 3): max of |R^T R - I| and |det R - 1| (0 for a rotation); inf if not finite."""
    R = np.asarray(R, dtype=np.float64)
    finite = np.all(np.isfinite(R), axis=(-1, -2))
    Rs = np.where(finite[..., None, None], R, np.eye(3))
    ortho = np.abs(np.swapaxes(Rs, -1, -2) @ Rs - np.eye(3)).max(axis=(-1, -2))
    det = np.abs(np.linalg.det(Rs) - 1.0)
    return np.where(finite, np.maximum(ortho, det), np.inf)


def is_rotation(R: np.ndarray, atol: float = 1e-4) -> np.ndarray:
    """Per matrix (..., 3, 3): finite, orthonormal and det +1 within atol."""
    return rotation_errors(R) <= atol


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """n uniformly distributed rotations (n, 3, 3): normalised Gaussian quaternions (w, x, y, z)."""
    return Rotation.from_quat(rng.normal(size=(n, 4)), scalar_first=True).as_matrix()


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam (4, 4) of an OpenCV camera at ``eye`` looking at ``target``.

    The camera's y axis (image down) points along -up projected on the image plane.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, dtype=np.float64), z)
    if np.linalg.norm(x) < 1e-9:  # looking along up: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
        if np.linalg.norm(x) < 1e-9:
            x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3x3 pinhole matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def scale_intrinsics(K: np.ndarray, factor: float) -> np.ndarray:
    """K for an image resized by ``factor`` (pixel centres at integers: c' = (c + .5) f - .5)."""
    K2 = np.array(K, dtype=np.float64)
    K2[0, 0] *= factor
    K2[1, 1] *= factor
    K2[0, 2] = (K2[0, 2] + 0.5) * factor - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * factor - 0.5
    return K2


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (..., 3), metres, camera frame -> (uv (..., 2) pixels float, z (...,) metres)."""
    z = points_cam[..., 2]
    safe = np.where(np.abs(z) > 1e-12, z, 1e-12)
    u = K[0, 0] * points_cam[..., 0] / safe + K[0, 2]
    v = K[1, 1] * points_cam[..., 1] / safe + K[1, 2]
    return np.stack([u, v], axis=-1), z


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Per-pixel ray directions (H, W, 3) with z = 1 (so a depth z gives point z * ray)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)


def backproject(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """depth (H, W) metres (0 = invalid) -> points (H, W, 3) camera frame (0 where invalid)."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    return pixel_rays(K, *depth_m.shape) * depth_m[..., None]


def voxel_downsample(points: np.ndarray, voxel_m: float, *extra: np.ndarray):
    """Mean of the points in each occupied voxel (open3d's ``voxel_down_sample``).

    points (M, 3), voxel edge ``voxel_m`` (metres; <= 0: no downsampling, inputs returned as
    float64); voxel of a point = floor(p / voxel_m). Returns the (K, 3) float64 means, rows in
    lexicographic order of the voxel index (so independent of the input order), followed by the
    per-voxel means of each ``extra`` (M, k) array (e.g. normals), if given. The voxel index is
    packed into one int64 so the grouping is a 1-D sort; sums per voxel are bincounts, in input
    order.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    # (M, k) rows of each extra; an empty cloud keeps k (reshape(0, -1) cannot infer it).
    arrays = [points] + [np.asarray(a, dtype=np.float64).reshape(
        points.shape[0], -1 if points.shape[0] else (np.shape(a)[-1] if np.ndim(a) > 1 else 1)) for a in extra]
    if points.shape[0] == 0 or not voxel_m > 0:
        return tuple(arrays) if extra else points
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    if float(np.prod(span.astype(np.float64))) < 2.0 ** 62:
        _, inv, counts = np.unique((keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2],
                                   return_inverse=True, return_counts=True)
    else:   # a cloud too wide to pack: group the index rows directly (same order)
        _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    outs = []
    for a in arrays:
        sums = np.stack([np.bincount(inv, weights=a[:, j], minlength=counts.shape[0]) for j in range(a.shape[1])], 1)
        outs.append(sums / counts[:, None])
    return tuple(outs) if extra else outs[0]
