"""The ground-truth scene as points: voxel-sampled model surfaces and the table slab.

Two model clouds (``gsj.labels.config`` ``mode``): ``exact`` = seeded area samples of the
surface averaged per voxel (``sample_model_points``), ``graspnetapi`` = the model file's
vertices averaged per voxel on Open3D's grid (``vertex_model_points``), as graspnetAPI's
``voxel_sample_points`` does (so its collision test sees only where the mesh has vertices).
"""

from __future__ import annotations

import numpy as np

from gsj import geometry
from gsj.errors import GsjError


def check_mesh(mesh, object_id) -> None:
    """GsjError if the mesh cannot be evaluated on (no faces, zero area, non-finite vertices)."""
    if mesh is None or len(getattr(mesh, "faces", ())) == 0:
        raise GsjError(f"mesh of object {object_id} has no faces; check models/{int(object_id):03d}")
    if not np.all(np.isfinite(mesh.vertices)):
        raise GsjError(f"mesh of object {object_id} has NaN/inf vertices; check "
                       f"models/{int(object_id):03d}")
    if not mesh.area > 0:
        raise GsjError(f"mesh of object {object_id} has zero surface area (degenerate); check "
                       f"models/{int(object_id):03d}")


def sample_model_points(mesh, voxel_size: float = 0.008, *, samples_per_voxel: float = 4.0,
                        seed: int = 0) -> np.ndarray:
    """Surface points (K, 3) of a mesh, model frame, metres: seeded area-uniform samples
    (about samples_per_voxel per voxel face) averaged per voxel, plus nothing else."""
    count = int(np.clip(np.ceil(samples_per_voxel * mesh.area / voxel_size ** 2), 64, 2_000_000))
    rng = np.random.default_rng(seed)
    tri = mesh.triangles  # (F, 3, 3)
    area = mesh.area_faces
    face = rng.choice(len(area), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    a, b, c = tri[face, 0], tri[face, 1], tri[face, 2]
    pts = (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c
    return geometry.voxel_downsample(pts, voxel_size)


def open3d_voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Open3D's ``PointCloud.voxel_down_sample`` in NumPy: (K, 3) float64 per-voxel centroids.

    Open3D's grid starts at the cloud's min_bound - voxel/2: voxel of p =
    floor((p - (min_bound - voxel/2)) / voxel), then the mean of each voxel's points. (Rows come
    in lexicographic voxel order; Open3D's order is its hash map's, so compare as sets.)
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] == 0:
        return points
    lo = points.min(axis=0) - 0.5 * float(voxel_size)
    _, means = geometry.voxel_downsample(points - lo, float(voxel_size), points)
    return means


def vertex_model_points(mesh, voxel_size: float = 0.008) -> np.ndarray:
    """graspnetAPI's model cloud (K, 3), model frame: the vertices of the model's nontextured.ply
    (every vertex record, as Open3D's read_point_cloud reads them) through
    ``open3d_voxel_downsample``. Those are ``mesh.metadata["graspnetapi_vertices"]`` where the
    loader put them there (a generated world, whose gsj mesh is nontextured_simplified.ply; see
    ``gsj.graspnet.load_meshes``), else the mesh's own vertices."""
    v = mesh.metadata.get("graspnetapi_vertices") if hasattr(mesh, "metadata") else None
    return open3d_voxel_downsample(np.asarray(mesh.vertices if v is None else v), voxel_size)


def table_points(size: float = 1.0, thickness: float = 0.05, grid: float = 0.008) -> np.ndarray:
    """The table slab (K, 3) in the table frame (z up, surface z = 0), centred on the origin.

    graspnetAPI's create_table_points(size, size, thickness, dx=-size/2, dy=-size/2,
    dz=-thickness, grid_size=grid): linspace(0, l, int(l / grid)) per axis.
    """
    xs = np.linspace(0, size, int(size / grid)) - size / 2
    zs = np.linspace(0, thickness, int(thickness / grid)) - thickness
    x, y, z = np.meshgrid(xs, xs, zs, indexing="xy")
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def scene_model_points(model_points_by_id: dict, object_ids, T_cam_obj) -> tuple[np.ndarray, np.ndarray]:
    """Model points of every scene object in the camera frame.

    model_points_by_id: id -> (K, 3) model frame; object_ids (n,); T_cam_obj (n, 4, 4) ->
    (points (M, 3) float64 camera frame, owner (M,) int32 object id of each point).
    """
    pts, owner = [], []
    for oid, T in zip(np.asarray(object_ids).tolist(), np.asarray(T_cam_obj, dtype=np.float64)):
        p = model_points_by_id[oid]
        pts.append(p @ T[:3, :3].T + T[:3, 3])
        owner.append(np.full(p.shape[0], oid, dtype=np.int32))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0,), np.int32)
    return np.concatenate(pts), np.concatenate(owner)
