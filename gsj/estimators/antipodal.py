"""The antipodal estimator (default): scored 6-DOF grasps from one view's observed depth.

Per object segment of the observed depth (``label - 1``, pixels with depth > 0; an object with
fewer than ``min_object_points`` such pixels gets no grasps):

1. normals from the observed, organised depth (``gsj.estimators.normals``: PCA windows plus
   occluding-contour normals). With ``contour_model='table'`` the table plane is fitted on the
   background pixels; contour normals are taken perpendicular to it and the contour points are
   extruded down towards it (``extrude_hidden``), standing in for the sides the camera cannot
   see (a single view of a convex object never shows two opposite faces);
2. ``num_seeds`` grasp points drawn on the object's observed cloud; per seed ``views_per_seed``
   Fibonacci approach views within ``max_approach_angle_deg`` of its estimated normal (approach
   = -view), ``num_angles`` in-plane angles and every depth in ``depths_m`` (graspnet-baseline's
   sampling);
3. in each candidate's grasp frame the object points (observed + extruded) of the closing slab
   (|z| < height/2, -depth_base < x < depth, |y| < max_width) set the opening: the grasp is
   re-centred between the slab's extremes along the closing axis and opened to their distance
   + ``width_margin_m``. The two contacts are where the jaws meet the cloud on the fingertip
   line, as the ground truth closes them (extremes within ``jaw_tube_m`` of that line);
4. the estimated antipodality is the ground truth's formula (``min_friction_from_contacts``) on
   the ESTIMATED normals of the two contacts (with ``patch_friction`` also every normal of both
   contact patches against the closing axis), ``a = clip(1 - mu_est / mu_max, 0, 1)``;
5. the best ``precollision_keep`` per object are checked against the voxelised observed scene
   cloud (plus the extruded sides) with the gripper model (``points_in_gripper``): colliding
   grasps are dropped, and the points between the fingers give the support term
   ``min(1, inner / support_full) ** support_power``; score = a * support;
6. pose NMS over the view (``nms_grasps``), then at most ``max_per_object`` per object and
   ``max_per_view`` per view, in descending score.

Everything is vectorised over candidates and points; the only Python loops run over objects,
over the (few) configured depths and over fixed-size chunks that bound memory. The rng draws the
object subsets, seeds and views, so the same seed gives the same grasps.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from gsj import geometry
from gsj.errors import GsjError
from gsj.estimators.base import register_estimator
from gsj.estimators.normals import estimate_normals
from gsj.estimators.views import (fibonacci_views, grasp_angles, sample_views_in_cone,
                                  viewpoint_params_to_matrix)
from gsj.grasps.array import OBJECT_ID, SCORE, make_grasps
from gsj.grasps.gripper import gripper_from_config
from gsj.grasps.nms import nms_grasps
from gsj.labels.collision import points_in_gripper
from gsj.labels.force_closure import min_friction_from_contacts

_CHUNK_ELEMENTS = 3_000_000  # candidate x point pairs per block (bounds temporary memory)


def observed_scene_points(depth_m: np.ndarray, K: np.ndarray, voxel_m: float) -> np.ndarray:
    """The observed scene cloud (M, 3) float64, camera frame: valid pixels, voxel-averaged."""
    pts = geometry.backproject(np.asarray(depth_m, dtype=np.float64), K)[depth_m > 0]
    return geometry.voxel_downsample(pts, voxel_m)


def scene_collisions(g: np.ndarray, depth_m: np.ndarray, K: np.ndarray, gripper, voxel_m: float) -> np.ndarray:
    """(N,) bool: the grasps of ``g`` whose fingers or base hold a point of the view's observed
    scene cloud (``depth_m`` > 0 and finite, voxel-averaged at ``voxel_m``), graspnetAPI's boxes
    (``gsj.labels.collision.points_in_gripper``). The model-free check an estimator that sees only
    its objects' points (graspnet6dof) or no clutter test of its own (contact_graspnet) can run
    after it; graspnet-baseline's ModelFreeCollisionDetector plays this part there."""
    depth = np.asarray(depth_m, np.float64)
    scene = observed_scene_points(np.where(np.isfinite(depth), depth, 0.0), np.asarray(K, np.float64), float(voxel_m))
    return np.asarray(points_in_gripper(g, scene, gripper)["collision"], bool)


def fit_support_plane(depth_m: np.ndarray, K: np.ndarray, label: np.ndarray, *, min_points: int = 200,
                      inlier_m: float = 0.01, rounds: int = 3, max_points: int = 20000):
    """Unit normal (3,) of the table plane from the observed background pixels, facing the camera.

    Least squares (smallest principal axis) on the valid pixels with label 0, refit ``rounds``
    times on the points within ``inlier_m`` of the previous plane (so walls and flying pixels
    drop out). Deterministic: a regular subsample of at most max_points pixels. None if fewer
    than min_points background points remain. Returns (normal (3,), point on the plane (3,)).
    """
    sel = np.flatnonzero(((depth_m > 0) & (label == 0)).reshape(-1))
    if sel.size < min_points:
        return None
    sel = sel[:: max(1, sel.size // max_points)]
    rays = geometry.pixel_rays(K, *depth_m.shape).reshape(-1, 3)[sel]
    pts = rays * depth_m.reshape(-1)[sel, None]
    keep = np.ones(len(pts), bool)
    normal = None
    for _ in range(max(1, rounds)):
        if keep.sum() < min_points:
            return None
        q = pts[keep]
        c = q.mean(0)
        _, _, vt = np.linalg.svd(q - c, full_matrices=False)
        normal = vt[2]
        keep = np.abs((pts - c) @ normal) < inlier_m
    if normal @ c > 0:  # face the camera (the camera centre is the origin)
        normal = -normal
    return normal, c


def extrude_contours(points: np.ndarray, normals: np.ndarray, contour: np.ndarray, up: np.ndarray,
                     plane_point: np.ndarray, step_m: float, max_m: float):
    """Hidden sides behind occluding contours, extruded down along -up towards the table.

    points/normals (P, 3), contour (P,) bool; up (3,) unit table normal, plane_point (3,) on the
    table. Each contour point is copied every step_m down to the table, at most max_m, with its
    (contour) normal. Returns (points (E, 3), normals (E, 3)).
    """
    p, nrm = points[contour], normals[contour]
    height = (p - plane_point) @ up
    levels = np.maximum(np.floor(np.minimum(height, max_m) / step_m), 0).astype(np.int64)
    total = int(levels.sum())
    if total == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    src = np.repeat(np.arange(len(p)), levels)
    k = np.arange(total) - np.repeat(np.cumsum(levels) - levels, levels) + 1
    return p[src] - (k * step_m)[:, None] * up[None, :], nrm[src]


def _group_starts(sorted_ids: np.ndarray) -> np.ndarray:
    """Start indices of the runs of equal values in a sorted 1-D array (empty -> empty)."""
    if sorted_ids.size == 0:
        return np.zeros(0, np.int64)
    return np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])


def slab_contacts(points: np.ndarray, t: np.ndarray, R: np.ndarray, depths, gripper,
                  normals: np.ndarray | None = None, jaw_tube_m: float = 0.004,
                  contact_tol_m: float = 0.003) -> dict:
    """Width and jaw contacts of each candidate in its grasp frame (x approach, y closing).

    points (P, 3) object cloud, t (C, 3) grasp points, R (C, 3, 3) rotations (camera frame),
    depths (D,) metres. The closing slab is |z| < height/2, -depth_base < x < depth,
    |y| < max_width: its extremes along y set the opening. The contacts follow the ground
    truth's jaws (dex-net ``close_fingers``), which close along the fingertip line
    (x = depth, z = 0): the extreme points along y within a tube |x - depth| < jaw_tube_m,
    |z| < jaw_tube_m (at most height/2) around it. Returns dict of (D, C) arrays: ``count``
    int32 slab points, ``y_min`` / ``y_max`` float64 slab extremes (+-inf if empty), ``i1`` /
    ``i2`` int64 indices of the -y / +y jaw contacts (-1 if the tube is empty); with normals
    (P, 3) also ``cos1`` / ``cos2``: over each jaw's contact patch (tube points within
    contact_tol_m of its contact along y) the smallest cosine between a normal and the
    direction the jaw pushes (-n.y at the -y contact, n.y at the +y one); +inf where the tube
    is empty. Ties between equal y go to the lower point index.

    Speed: the (candidate, point) pairs inside the slab's bounding box are found with dense
    float32 GEMMs and one mask, then every per-depth reduction runs on that sparse pair list
    (sorted by candidate: ``reduceat``), not on the dense C x P grid.
    """
    depths = np.asarray(depths, dtype=np.float64).reshape(-1)
    C, P, D = R.shape[0], points.shape[0], depths.shape[0]
    out = dict(count=np.zeros((D, C), np.int32), y_min=np.full((D, C), np.inf),
               y_max=np.full((D, C), -np.inf), i1=np.full((D, C), -1, np.int64),
               i2=np.full((D, C), -1, np.int64), cos1=np.full((D, C), np.inf),
               cos2=np.full((D, C), np.inf))
    if C == 0 or P == 0 or D == 0:
        return out
    pts32 = points.astype(np.float32)
    R32 = R.astype(np.float32)
    nrm32 = None if normals is None else normals.astype(np.float32)
    tR = np.einsum("ci,cij->cj", t, R).astype(np.float32)  # t^T R, so local = p^T R - t^T R
    h2, db, wmax = 0.5 * gripper.height, gripper.depth_base, gripper.max_width
    tube = min(float(jaw_tube_m), h2)
    x_hi = float(depths.max()) + tube
    step = max(1, _CHUNK_ELEMENTS // max(P, 1))
    for s in range(0, C, step):
        e = min(C, s + step)
        # Grasp-frame coordinates in one GEMM: rows (c, axis) of R^T times the points, minus
        # axis_c . t_c (a contiguous copy of R^T: strided operands make matmul 10x slower).
        axes = np.ascontiguousarray(R32[s:e].transpose(0, 2, 1)).reshape(-1, 3)
        local = (axes @ pts32.T).reshape(e - s, 3, P)
        local -= tR[s:e, :, None]
        x, y, z = local[:, 0], local[:, 1], local[:, 2]
        box = (np.abs(z) < h2) & (x > -db) & (x < x_hi) & (np.abs(y) < wmax)
        # The pairs in row-major order (sorted by candidate, then point index), gathered by flat index.
        flat = np.flatnonzero(box)
        ci, pi = np.divmod(flat, P)
        at = flat + ci * (2 * P)  # x of pair (c, p) in local's buffer; y, z follow P and 2P later
        lf = local.reshape(-1)
        xs, ys, zs = lf[at], lf[at + P], lf[at + 2 * P]
        yaxes = axes.reshape(e - s, 3, 3)[:, 1] if nrm32 is not None else None
        for k, d in enumerate(depths):
            # Slab extremes (opening) and count.
            m = xs < d
            cs = ci[m]
            if cs.size:
                st = _group_starts(cs)
                rows = cs[st] + s
                ym = ys[m]
                out["count"][k, rows] = np.diff(np.r_[st, cs.size])
                out["y_min"][k, rows] = np.minimum.reduceat(ym, st)
                out["y_max"][k, rows] = np.maximum.reduceat(ym, st)
            # Jaw contacts on the fingertip line.
            tm = (np.abs(zs) < tube) & (np.abs(xs - d) < tube)
            tc, ty, tp = ci[tm], ys[tm], pi[tm]
            if tc.size == 0:
                continue
            st = _group_starts(tc)
            rows = tc[st] + s
            # Per candidate: the first point of the lowest y, the first of the highest y (the runs
            # are in point order, so the first position holding the run's extreme is that point).
            grp = np.repeat(np.arange(st.size), np.diff(np.r_[st, tc.size]))
            pos = np.arange(tc.size)
            lo_idx = np.minimum.reduceat(np.where(ty == np.minimum.reduceat(ty, st)[grp], pos, tc.size), st)
            hi_idx = np.minimum.reduceat(np.where(ty == np.maximum.reduceat(ty, st)[grp], pos, tc.size), st)
            out["i1"][k, rows] = tp[lo_idx]
            out["i2"][k, rows] = tp[hi_idx]
            if nrm32 is not None:
                # n . y of the tube points only (the same per-pair product as over every slab pair)
                tny = np.einsum("kd,kd->k", nrm32[tp], yaxes[tc])
                near1 = ty <= ty[lo_idx][grp] + contact_tol_m
                near2 = ty >= ty[hi_idx][grp] - contact_tol_m
                out["cos1"][k, rows] = np.minimum.reduceat(np.where(near1, -tny, np.inf), st)
                out["cos2"][k, rows] = np.minimum.reduceat(np.where(near2, tny, np.inf), st)
    return out


def object_candidates(rng: np.random.Generator, points: np.ndarray, normals: np.ndarray,
                      views: np.ndarray, gripper, acfg, extra_points=None, extra_normals=None) -> dict:
    """Antipodal candidates on one object's observed cloud (before collision checks).

    points/normals (P, 3) camera frame (seeds are drawn among these); extra_points/normals
    (E, 3): inferred hidden surface that takes part in the contacts; views (V, 3) unit
    Fibonacci views. Returns dict of
    (N,) / (N, 3) / (N, 3, 3) arrays: rotation, translation (re-centred), width, depth,
    antipodality a in [0, 1], mu_est (continuous estimated min friction), slab_count.
    """
    P = points.shape[0]
    n_seeds = min(int(acfg.num_seeds), P)
    seed_idx = np.sort(rng.choice(P, size=n_seeds, replace=False))
    view_idx = sample_views_in_cone(rng, views, normals[seed_idx], int(acfg.views_per_seed),
                                    float(acfg.max_approach_angle_deg))  # (S, Vs)
    angles = grasp_angles(int(acfg.num_angles))
    S, Vs, A = n_seeds, view_idx.shape[1], angles.shape[0]
    approach = -views[view_idx.reshape(-1)]                        # (S*Vs, 3)
    R = viewpoint_params_to_matrix(np.repeat(approach, A, axis=0), np.tile(angles, S * Vs))
    t = np.repeat(points[seed_idx], Vs * A, axis=0)                # (C, 3)
    depths = np.asarray(acfg.depths_m, dtype=np.float64).reshape(-1)
    if extra_points is not None and len(extra_points):
        points = np.concatenate([points, extra_points])
        normals = np.concatenate([normals, extra_normals])
    sc = slab_contacts(points, t, R, depths, gripper, normals=normals,
                       jaw_tube_m=float(acfg.jaw_tube_m), contact_tol_m=float(acfg.contact_tol_m))
    D, C = depths.shape[0], R.shape[0]
    # Flatten (D, C) -> (D*C,), depth-major; every candidate rotation appears once per depth.
    i1, i2 = sc["i1"].reshape(-1), sc["i2"].reshape(-1)
    y1, y2 = sc["y_min"].reshape(-1), sc["y_max"].reshape(-1)
    count = sc["count"].reshape(-1)
    rot = np.tile(R, (D, 1, 1))
    trans = np.tile(t, (D, 1))
    depth = np.repeat(depths, C)
    span = y2 - y1
    width = span + float(acfg.width_margin_m)
    ok = (count >= int(acfg.min_slab_points)) & (i1 >= 0) & (i1 != i2) & (span > 0) & (width <= gripper.max_width)
    idx = np.flatnonzero(ok)
    i1, i2, rot, trans, depth, width = i1[idx], i2[idx], rot[idx], trans[idx], depth[idx], width[idx]
    y1, y2, count = y1[idx], y2[idx], count[idx]
    cos_patch = np.minimum(sc["cos1"].reshape(-1)[idx], sc["cos2"].reshape(-1)[idx])
    yaxis = rot[:, :, 1]
    p1, p2, n1, n2 = points[i1], points[i2], normals[i1], normals[i2]
    mu = min_friction_from_contacts(p1, n1, p2, n2)
    if bool(acfg.require_facing):
        # Contact 1 is on the -y side: its outward normal must face jaw 1 (n1 . y < 0), and vice versa.
        facing = (np.einsum("nd,nd->n", n1, yaxis) < 0) & (np.einsum("nd,nd->n", n2, yaxis) > 0)
        mu = np.where(facing, mu, np.inf)
    if bool(acfg.patch_friction):
        # A jaw pad touches the whole contact patch: every normal in it must be in the cone.
        c = np.clip(cos_patch, 0.0, 1.0)
        with np.errstate(divide="ignore"):
            mu_patch = np.where(c > 0, np.sqrt(np.maximum(0.0, 1.0 - c * c)) / c, np.inf)
        mu = np.maximum(mu, mu_patch)
    a = np.clip(1.0 - mu / float(acfg.mu_max), 0.0, 1.0)
    a = np.where(np.isfinite(mu), a, 0.0)
    centre = trans + (0.5 * (y1 + y2))[:, None] * yaxis
    return dict(rotation=rot, translation=centre, width=width, depth=depth, antipodality=a,
                mu_est=mu, slab_count=count)


def cap_per_object(grasps: np.ndarray, max_per_object: int) -> np.ndarray:
    """Indices (K,) of at most max_per_object grasps per object id, grasps sorted by score desc."""
    if grasps.shape[0] == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-grasps[:, SCORE].astype(np.float64), kind="stable")
    oid = grasps[order, OBJECT_ID]
    # Rank of each grasp within its object (stable: order of descending score).
    by_obj = np.argsort(oid, kind="stable")
    sorted_oid = oid[by_obj]
    first = np.r_[0, np.flatnonzero(np.diff(sorted_oid)) + 1]
    start = np.repeat(first, np.diff(np.r_[first, len(sorted_oid)]))
    rank = np.empty(len(oid), np.int64)
    rank[by_obj] = np.arange(len(oid)) - start
    return order[rank < max_per_object]


def estimate_antipodal(view, rng: np.random.Generator, cfg) -> np.ndarray:
    """Antipodal grasps (N, 17) float32 of one view, camera frame, descending score.

    view: anything with ``depth_m`` (H, W) metres (0 = no reading), ``label`` (H, W) int
    (object id + 1, 0 = table/background) and ``K`` (3, 3); cfg: the estimator config
    (``configs/estimator.py``: ``gripper`` and ``antipodal``). An object with fewer than
    ``min_object_points`` valid pixels (occluded, or absent from the segmentation) gets none.
    """
    acfg = cfg.antipodal
    gripper = gripper_from_config(cfg.get("gripper", None) if hasattr(cfg, "get") else None)
    depth_m = np.asarray(view.depth_m, dtype=np.float64)
    label = np.asarray(view.label).astype(np.int64)
    K = np.asarray(view.K, dtype=np.float64)
    empty = np.zeros((0, 17), np.float32)
    valid = np.isfinite(depth_m) & (depth_m > 0)
    depth_m = np.where(valid, depth_m, 0.0)
    seg = np.where(valid, label, 0)
    ids, counts = np.unique(seg[seg > 0], return_counts=True)
    ids = ids[counts >= int(acfg.min_object_points)]
    if ids.size == 0:
        return empty
    views = fibonacci_views(int(acfg.num_views))
    plane = None
    if str(acfg.contour_model) == "table":
        plane = fit_support_plane(depth_m, K, seg, min_points=int(acfg.table_min_points),
                                  inlier_m=float(acfg.table_inlier_m))
    elif str(acfg.contour_model) != "ray":
        raise GsjError(f"estimator config antipodal.contour_model={acfg.contour_model!r}; "
                       "choose 'table' or 'ray'")
    up = None if plane is None else plane[0]
    # Pass 1: each object's observed cloud, normals and (with a table) extruded hidden sides.
    clouds = []
    flat = seg.reshape(-1)
    for lab in ids.tolist():  # one object at a time; everything inside is vectorised
        pix = np.flatnonzero(flat == lab)
        if pix.size > int(acfg.max_object_points):
            pix = np.sort(rng.choice(pix, size=int(acfg.max_object_points), replace=False))
        rows, cols = np.divmod(pix, depth_m.shape[1])
        nrm = estimate_normals(
            depth_m, K, seg, rows, cols, radius_px=int(acfg.normal_radius_px),
            stride_px=int(acfg.normal_stride_px), depth_tol_m=float(acfg.normal_depth_tol_m),
            min_neighbours=int(acfg.normal_min_neighbours), contour_normals=bool(acfg.contour_normals),
            contour_radius_px=int(acfg.contour_radius_px), occlusion_tol_m=float(acfg.occlusion_tol_m),
            up=up)
        ext_p, ext_n = np.zeros((0, 3)), np.zeros((0, 3))
        if plane is not None and bool(acfg.extrude_hidden):
            ext_p, ext_n = extrude_contours(nrm["points"], nrm["normals"], nrm["contour"], plane[0],
                                            plane[1], float(acfg.extrude_step_m), float(acfg.extrude_max_m))
            ext_p, ext_n = geometry.voxel_downsample(ext_p, float(acfg.extrude_step_m), ext_n)
            ext_n = ext_n / np.maximum(np.linalg.norm(ext_n, axis=1, keepdims=True), 1e-12)
            if len(ext_p) > int(acfg.max_hidden_points):
                sub = np.sort(rng.choice(len(ext_p), size=int(acfg.max_hidden_points), replace=False))
                ext_p, ext_n = ext_p[sub], ext_n[sub]
        clouds.append((lab, nrm["points"], nrm["normals"], ext_p, ext_n))
    scene = observed_scene_points(depth_m, K, float(acfg.scene_voxel_m))
    hidden = [c[3] for c in clouds if len(c[3])]
    if hidden:
        scene = np.concatenate([scene, geometry.voxel_downsample(np.concatenate(hidden), float(acfg.scene_voxel_m))])
    tree = cKDTree(scene)
    # Pass 2: candidates, estimated antipodality, collision and support.
    out = []
    for lab, pts, nrms, ext_p, ext_n in clouds:
        cand = object_candidates(rng, pts, nrms, views, gripper, acfg, extra_points=ext_p,
                                 extra_normals=ext_n)
        keep = np.flatnonzero(cand["antipodality"] > 0)
        if keep.size == 0:
            continue
        keep = keep[np.argsort(-cand["antipodality"][keep], kind="stable")][:int(acfg.precollision_keep)]
        g = make_grasps(cand["rotation"][keep], cand["translation"][keep], cand["width"][keep],
                        scores=cand["antipodality"][keep], heights=gripper.height,
                        depths=cand["depth"][keep], object_ids=lab - 1)
        chk = points_in_gripper(g, scene, gripper, tree=tree)
        support = np.minimum(1.0, chk["inner_count"] / float(acfg.support_full)) ** float(acfg.support_power)
        score = cand["antipodality"][keep] * support
        g[:, SCORE] = np.clip(score, 0.0, 1.0)
        g = g[~chk["collision"] & (score >= float(acfg.min_score))]
        out.append(g)
    if not out:
        return empty
    g = np.concatenate(out)
    g = g[nms_grasps(g, translation=float(acfg.nms_translation_m), rotation_deg=float(acfg.nms_rotation_deg))]
    g = g[cap_per_object(g, int(acfg.max_per_object))]
    g = g[np.argsort(-g[:, SCORE].astype(np.float64), kind="stable")][:int(acfg.max_per_view)]
    return np.ascontiguousarray(g, dtype=np.float32)


@register_estimator("antipodal")
def make_antipodal(cfg):
    """Factory: ``est(view, rng) -> (N, 17)`` with the estimator config ``cfg``."""
    def antipodal(view, rng):
        return estimate_antipodal(view, rng, cfg)
    return antipodal
