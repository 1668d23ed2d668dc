"""Dense grasp labels of one object on GraspNet-1Billion's grid, and their scene collision labels.

GraspNet-1Billion labels every object once, in its model frame: grasp points sampled on the
surface, and at each point a grid of 300 approach views x 12 in-plane angles x 4 depths. A
grasp of the grid has graspnetAPI's frame (``loadGrasp``): approach x = -view, rotation
``viewpoint_params_to_matrix(-view, angle)``, translation = the grasp point, fingertips at
translation + depth * x. Its label is

  * ``offsets[..., :] = (angle, depth, width)``, width the opening the jaws need: twice the
    farther contact's distance from the fingertip centre along the closing axis, plus
    ``width_margin_m`` a side, capped at the gripper's ``max_width``;
  * ``scores`` the minimum friction for force closure rounded up onto ``friction_grid``
    (GraspNet's 0.1 ... 1.0), -1 where no force closure (a jaw finds no contact within the
    gripper's maximum opening, starts inside the object, or needs more than the grid's top).

Contacts and normals come from the exact mesh (the same embree ray casts and Nguyen test as
the per-view labeller, ``gsj.labels.force_closure``): both jaws start at the maximum opening
and close onto the first front-facing surface. Collision is not part of these labels (as in
GraspNet): ``scene_collision_labels`` tests every grid grasp of every object of a posed scene
against the scene's points (the per-view labeller's ``points_in_gripper`` on its GT scene:
voxel-sampled model surfaces and the table slab) -> True where the gripper collides.

How it scales: the 14,400 rotations of a point's grid are built once per object; a chunk of
points becomes one batch of 2 x P x 14,400 rays (one embree call) and one vectorised friction
test; no Python loop over grasps, views, angles or depths.
"""

from __future__ import annotations

import numpy as np

from gsj.labels.force_closure import ladder_from_min_friction, min_friction_from_contacts
from gsj.labels.scene_points import sample_model_points

FRICTION_GRID = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
NUM_VIEWS, NUM_ANGLES, NUM_DEPTHS = 300, 12, 4
DEPTHS = (0.01, 0.02, 0.03, 0.04)


def generate_views(n: int, phi: float = float((np.sqrt(5) - 1) / 2), center=np.zeros(3, dtype=np.float32),
                   radius: float = 1.0):
    """graspnetAPI's ``generate_views``: n points (n, 3) float32 of a Fibonacci lattice on a sphere
    (float32 as on the numpy 1.x graspnetAPI pins, where the float64 scalar phi does not promote)."""
    idx = np.arange(n, dtype=np.float32)
    z = (2 * idx + 1) / n - 1
    x = np.sqrt(1 - z ** 2) * np.cos(2 * idx * np.pi * phi)
    y = np.sqrt(1 - z ** 2) * np.sin(2 * idx * np.pi * phi)
    return radius * np.stack([x, y, z], axis=1) + center


def viewpoint_params_to_matrix(towards: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """graspnetAPI's ``batch_viewpoint_params_to_matrix``: (N, 3) approach, (N,) in-plane angle ->
    (N, 3, 3) rotations with x = approach, y = closing axis (float32 as graspnetAPI returns)."""
    towards = np.asarray(towards)
    angle = np.asarray(angle)
    ax = towards
    zeros = np.zeros(ax.shape[0], dtype=ax.dtype)
    ones = np.ones(ax.shape[0], dtype=ax.dtype)
    ay = np.stack([-ax[:, 1], ax[:, 0], zeros], axis=-1)
    ay[np.linalg.norm(ay, axis=-1) == 0] = np.array([0, 1, 0])
    ax = ax / np.linalg.norm(ax, axis=-1, keepdims=True)
    ay = ay / np.linalg.norm(ay, axis=-1, keepdims=True)
    az = np.cross(ax, ay)
    s, c = np.sin(angle), np.cos(angle)
    R1 = np.zeros((ax.shape[0], 3, 3), dtype=ax.dtype)
    R1[:, 0, :] = np.stack([ones, zeros, zeros], -1)
    R1[:, 1, :] = np.stack([zeros, c, -s], -1)
    R1[:, 2, :] = np.stack([zeros, s, c], -1)
    R2 = np.stack([ax, ay, az], axis=-1)
    return np.matmul(R2, R1).astype(np.float32)


def grid_angles(num_angles: int = NUM_ANGLES) -> np.ndarray:
    """The in-plane angles (A,) of GraspNet's grid: k pi / A, k = 0..A-1."""
    return (np.arange(num_angles) * np.pi / num_angles).astype(np.float32)


def grid_rotations(num_views: int = NUM_VIEWS, num_angles: int = NUM_ANGLES) -> np.ndarray:
    """(V, A, 3, 3) float32 rotations of the grid, as graspnetAPI's loadGrasp builds them."""
    views = generate_views(num_views)
    angles = grid_angles(num_angles)
    towards = np.repeat(-views, num_angles, axis=0)
    return viewpoint_params_to_matrix(towards, np.tile(angles, num_views)).reshape(num_views, num_angles, 3, 3)


def sample_grasp_points(mesh, spacing_m: float, seed: int = 0) -> np.ndarray:
    """Grasp points (Np, 3) float32 on the surface, model frame: seeded area samples, one per
    ``spacing_m`` voxel (the sample nearest each occupied voxel's mean), so they lie on the mesh."""
    from scipy.spatial import cKDTree


    mean = sample_model_points(mesh, spacing_m, samples_per_voxel=8.0, seed=seed)
    # voxel means of a curved surface lie slightly inside it: snap each to the surface
    closest, _, _ = mesh.nearest.on_surface(mean)
    order = np.lexsort(closest.T[::-1])
    pts = closest[order]
    keep = np.ones(len(pts), bool)
    if len(pts) > 1:  # two means may snap to one point: keep the first
        dup = cKDTree(pts).query_pairs(1e-9, output_type="ndarray")
        keep[dup.max(axis=1) if len(dup) else []] = False
    return pts[keep].astype(np.float32)


def first_front_hits(mesh, origins, directions, max_dist, *, back_faces: bool = False):
    """``gsj.labels.force_closure.first_hits`` on embree's first-hit query alone (the hit point
    from the triangle's plane), about 4x faster for millions of rays: same (found, points, normals);
    ``back_faces``: a first hit of either facing counts (a ray starting inside exits there)."""
    r = origins.shape[0]
    tri = mesh.ray.intersects_first(origins, directions)
    hit = tri >= 0
    ti = np.where(hit, tri, 0)
    normal = mesh.face_normals[ti]
    v0 = mesh.triangles[ti, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = np.einsum("ij,ij->i", directions, normal)
        dist = np.einsum("ij,ij->i", v0 - origins, normal) / denom
        facing = (denom != 0) if back_faces else (denom < 0)
        ok = hit & facing & (dist >= -1e-9) & (dist <= max_dist + 1e-9)
        pts = np.where(ok[:, None], origins + dist[:, None] * directions, np.nan)
    nrm = np.where(ok[:, None], normal, np.nan)
    return ok, pts.reshape(r, 3), nrm.reshape(r, 3)


def dense_object_labels(mesh, points: np.ndarray, *, depths=DEPTHS, num_views: int = NUM_VIEWS,
                        num_angles: int = NUM_ANGLES, max_width: float = 0.1, width_margin_m: float = 0.005,
                        friction_grid=FRICTION_GRID, chunk_grasps: int = 400_000,
                        mode: str = "exact") -> dict:
    """Labels of every grid grasp at ``points`` (Np, 3) model frame on ``mesh`` (model frame, metres).

    mode (``gsj.labels.config``): ``exact``, both jaws close from the maximum opening over the
    whole of it onto front faces; ``graspnetapi``, each jaw closes only to the fingertip centre
    (half the maximum opening) and a jaw starting inside the object contacts where it exits
    (dex-net's close_fingers, as graspnetAPI's evaluation would score the grasp).

    Returns dict(offsets (Np, V, A, D, 3) float32 (angle, depth, width), scores (Np, V, A, D)
    float32 friction-grid level or -1, min_friction (Np, V, A, D) float32 continuous, inf where
    no contact).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    depths = np.asarray(depths, dtype=np.float64)
    R = grid_rotations(num_views, num_angles).astype(np.float64)       # (V, A, 3, 3)
    x = R[..., 0]                                                       # (V, A, 3) approach
    y = R[..., 1]                                                       # (V, A, 3) closing axis
    n_pts, n_d = points.shape[0], len(depths)
    per_point = num_views * num_angles * n_d
    mu = np.full((n_pts, num_views, num_angles, n_d), np.inf)
    width = np.full_like(mu, float(max_width))
    step = max(1, int(chunk_grasps) // per_point)
    half = 0.5 * float(max_width)
    if mode not in ("exact", "graspnetapi"):
        raise ValueError(f"dense_object_labels: unknown mode {mode!r}")
    reach_max = half if mode == "graspnetapi" else 2 * half
    for s in range(0, n_pts, step):
        p = points[s:s + step]                                          # (P, 3)
        c = p[:, None, None, None, :] + depths[None, None, None, :, None] * x[None, :, :, None, :]
        yy = np.broadcast_to(y[None, :, :, None, :], c.shape)
        c, yy = c.reshape(-1, 3), yy.reshape(-1, 3)
        n = c.shape[0]
        origins = np.concatenate([c - half * yy, c + half * yy])
        dirs = np.concatenate([yy, -yy])
        found, hit, normal = first_front_hits(mesh, origins, dirs, np.full(2 * n, reach_max),
                                              back_faces=mode == "graspnetapi")
        ok = found[:n] & found[n:]
        m = min_friction_from_contacts(hit[:n], normal[:n], hit[n:], normal[n:])
        reach = np.maximum(np.abs(np.einsum("ij,ij->i", hit[:n] - c, yy)),
                           np.abs(np.einsum("ij,ij->i", hit[n:] - c, yy)))
        w = 2.0 * reach + 2.0 * float(width_margin_m)
        fits = ok & np.isfinite(m) & (w <= float(max_width) + 1e-12)
        shape = (p.shape[0], num_views, num_angles, n_d)
        mu[s:s + step] = np.where(fits, m, np.inf).reshape(shape)
        width[s:s + step] = np.where(ok, np.minimum(w, float(max_width)), float(max_width)).reshape(shape)
    scores = ladder_from_min_friction(mu.reshape(-1), friction_grid).reshape(mu.shape)
    angles = grid_angles(num_angles)
    offsets = np.empty(mu.shape + (3,), np.float32)
    offsets[..., 0] = angles[None, None, :, None]
    offsets[..., 1] = depths[None, None, None, :]
    offsets[..., 2] = width
    return dict(offsets=offsets, scores=scores.astype(np.float32), min_friction=mu.astype(np.float32))


def grid_grasp_arrays(points: np.ndarray, offsets: np.ndarray, T_frame_obj: np.ndarray,
                      height: float = 0.02) -> np.ndarray:
    """graspnetAPI grasp arrays (Np*V*A*D, 17) of every grid grasp, posed by T_frame_obj (4, 4).

    Built as graspnetAPI's loadGrasp builds them (rotation from -view and the stored angle,
    translation = the grasp point), score column 0, object id column -1.
    """
    n_pts, n_v, n_a, n_d = offsets.shape[:4]
    R = grid_rotations(n_v, n_a).astype(np.float64)
    T = np.asarray(T_frame_obj, dtype=np.float64)
    Rw = np.einsum("ij,vajk->vaik", T[:3, :3], R)                       # (V, A, 3, 3)
    t = np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]          # (Np, 3)
    g = np.zeros((n_pts, n_v, n_a, n_d, 17), np.float32)
    g[..., 1] = offsets[..., 2]
    g[..., 2] = height
    g[..., 3] = offsets[..., 1]
    g[..., 4:13] = Rw.reshape(1, n_v, n_a, 1, 9)
    g[..., 13:16] = t[:, None, None, None, :]
    g[..., 16] = -1
    return g.reshape(-1, 17)


def scene_collision_labels(objects: list, scene_points: np.ndarray, gripper, *,
                           chunk_rows: int = 2048) -> list[np.ndarray]:
    """Collision of every grid grasp of every posed object with the scene.

    objects: [(points (Np, 3) model frame, offsets (Np, V, A, D, 3), T_frame_obj (4, 4))] in
    scene order; scene_points (M, 3) in the same frame (all objects and the table). Returns
    [bool (Np, V, A, D)] per object, True where a finger or the palm holds a scene point:
    exactly ``gsj.labels.collision.points_in_gripper``'s boxes (strict inequalities).

    How it scales: the grid shares its grasp point across its V x A x D grasps, so each grasp
    point makes one KD-tree ball query (the gripper's reach). The candidates of all points are
    concatenated (owner ids by np.repeat) and cut into chunks of ``chunk_rows``; per chunk one
    (S, 3) x (3, V A) product gives the heights z in every grid rotation's frame and one
    (S, 3) x (3, V) product the approach coordinate x (a view's angles share its approach
    axis). The height slab |z| < h/2 and the x range leave about a tenth of the pairs; their
    closing coordinate y comes from a third product, and only pairs inside a finger's band
    (|y| between the narrowest and widest half-opening of the grasp's depths, + finger width)
    or the palm's slab are tested against every depth and scattered by flat index. The
    products are skinny (inner size 3): on one BLAS thread with reused output buffers they
    run several times faster than threaded (threads only contend), with the same bits.
    """
    from scipy.spatial import cKDTree
    from threadpoolctl import threadpool_limits

    scene_points = np.asarray(scene_points, dtype=np.float64).reshape(-1, 3)
    tree = cKDTree(scene_points) if len(scene_points) else None
    h2, fw, db = 0.5 * gripper.height, gripper.finger_width, gripper.depth_base
    out = []
    for points, offsets, T in objects:
        n_pts, n_v, n_a, n_d = offsets.shape[:4]
        n_g = n_v * n_a
        coll = np.zeros((n_pts, n_g, n_d), bool)
        if tree is None or n_pts == 0:
            out.append(coll.reshape(n_pts, n_v, n_a, n_d))
            continue
        T = np.asarray(T, dtype=np.float64)
        R = np.einsum("ij,gjk->gik", T[:3, :3], grid_rotations(n_v, n_a).astype(np.float64).reshape(-1, 3, 3))
        # viewpoint_params_to_matrix: a view's angles rotate about its approach, which they share
        Xv = np.ascontiguousarray(R[::n_a, :, 0].T)                     # (3, V)
        Y, Z = np.ascontiguousarray(R[:, :, 1].T), np.ascontiguousarray(R[:, :, 2].T)  # (3, G)
        t = np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]
        depth = offsets[0, 0, 0, :, 1].astype(np.float64)               # the grid's depths (D,)
        half = 0.5 * offsets[..., 2].astype(np.float64).reshape(n_pts, n_g, n_d)
        dmax = float(depth.max())
        band_lo, band_hi = half.min(-1), half.max(-1) + fw              # (Np, G) a finger's |y| band
        reach = np.sqrt(max(float(depth.max()), db + fw) ** 2 + (0.5 * gripper.max_width + fw) ** 2 + h2 ** 2)
        cands = tree.query_ball_point(t, reach + 1e-9, return_sorted=False)
        counts = np.fromiter((len(c) for c in cands), np.int64, n_pts)
        flat = np.fromiter((k for c in cands for k in c), np.int64, int(counts.sum()))
        owner_all = np.repeat(np.arange(n_pts), counts)
        rows = max(1, min(int(chunk_rows), len(flat)))
        zbuf, ybuf = np.empty((rows, n_g)), np.empty((rows, n_g))
        slab, tmp = np.empty((rows, n_g), bool), np.empty((rows, n_g), bool)
        flat_coll = coll.reshape(-1)
        with threadpool_limits(limits=1, user_api="blas"):
            for r0 in range(0, len(flat), rows):
                owner = owner_all[r0:r0 + rows]
                q = scene_points[flat[r0:r0 + rows]] - t[owner]         # (S, 3)
                s = len(q)
                z = np.matmul(q, Z, out=zbuf[:s])
                np.less(z, h2, out=slab[:s])                            # |z| < h/2 without an abs copy
                np.greater(z, -h2, out=tmp[:s])
                slab[:s] &= tmp[:s]
                xv = q @ Xv                                             # (S, V)
                slab[:s].reshape(s, n_v, n_a)[...] &= ((xv > -(db + fw)) & (xv < dmax))[:, :, None]
                k, g = np.nonzero(slab[:s])
                if k.size == 0:
                    continue
                x = xv[k, g // n_a]
                ay = np.abs(np.matmul(q, Y, out=ybuf[:s])[k, g])
                i = owner[k]
                sel = (ay < band_hi[i, g]) & ((x < -db) | ((x < dmax) & (ay > band_lo[i, g])))
                i, g, xk, yk = i[sel], g[sel], x[sel][:, None], ay[sel][:, None]
                hw = half[i, g]                                         # (M, D)
                finger = (xk > -db) & (xk < depth[None, :]) & (yk > hw) & (yk < hw + fw)
                palm = (xk > -(db + fw)) & (xk < -db) & (yk < hw + fw)
                m, j = np.nonzero(finger | palm)
                flat_coll[(i[m] * n_g + g[m]) * n_d + j] = True
        out.append(coll.reshape(n_pts, n_v, n_a, n_d))
    return out
