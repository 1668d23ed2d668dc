"""Synthetic rectangle labels: top-down views of a scene, top-down grasps judged on the meshes.

As the seed uses a robot's successful top pinch grasps as its positives, we render the scene
from straight above (``gsj.world.render.SceneRenderer``), sample top-down parallel-jaw grasps on
object pixels (random closing angle and opening width), judge each on the ground-truth meshes
with the labels layer (scene points inside the fingers/palm = collision, too few between the
jaws = empty, jaw contacts on the exact mesh -> minimum friction ladder), and keep the
successful ones (no collision, not empty, ladder in (0, friction_threshold]) as positive
rectangles. Crops are then rotated so that one positive's fingers are vertical
(``gsj.rects.augment``); every positive that is vertical within a tolerance in that crop is a
ground-truth box of it.

Grasp frame (graspnetAPI): approach x = straight down (-z of the table), closing axis y in the
table plane at angle ``a``, height z = x cross y. The fingertips sit ``grasp_depth_m`` below the
top of the object at the sampled pixel, but never lower than ``min_clearance_m`` above the table.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from gsj import geometry
from gsj.grasps.array import make_grasps
from gsj.grasps.gripper import GripperModel
from gsj.labels.collision import points_in_gripper
from gsj.labels.force_closure import grasp_contacts, ladder_from_min_friction, min_friction_from_contacts
from gsj.labels.scene_points import sample_model_points, table_points
from gsj.rects.augment import flip_lr, rotate_180, rotate_crop, vertical_boxes
from gsj.rects.iou import angle_difference, boxes_to_rects, rects_to_boxes


@dataclasses.dataclass
class TopDownView:
    """A rendered top-down view: images, camera, and the table-frame hit points."""
    rgb: np.ndarray            # (H, W, 3) uint8
    depth_m: np.ndarray        # (H, W) float32 camera z, 0 = miss
    label: np.ndarray          # (H, W) int32 object id + 1, 0 table
    points_table: np.ndarray   # (H, W, 3) float64
    K: np.ndarray              # (3, 3)
    T_table_cam: np.ndarray    # (4, 4)


def top_down_camera(size_px: int, pixel_size_m: float, height_m: float):
    """(K (3,3), T_table_cam (4,4)) of a camera ``height_m`` above the table centre looking down.

    The focal length makes one pixel ``pixel_size_m`` wide on the table surface; image x is the
    table's +x and image y its -y.
    """
    f = height_m / pixel_size_m
    c = (size_px - 1) / 2.0
    K = geometry.intrinsics(f, f, c, c)
    T = geometry.look_at([0.0, 0.0, height_m], [0.0, 0.0, 0.0], up=(0.0, 1.0, 0.0))
    return K, T


def render_top_down(renderer, size_px: int, pixel_size_m: float, height_m: float) -> TopDownView:
    """Renders one top-down view with a ``gsj.world.render.SceneRenderer``."""
    K, T = top_down_camera(size_px, pixel_size_m, height_m)
    out = renderer.render(T, K, size_px, size_px)
    return TopDownView(rgb=out["rgb"], depth_m=out["depth_m"], label=out["label"],
                       points_table=out["points_table"], K=K, T_table_cam=T)


def sample_top_down_grasps(rng: np.random.Generator, view: TopDownView, num: int, widths,
                           grasp_depth_m: float, min_clearance_m: float, gripper_height_m: float):
    """Top-down grasps (N, 17) in the table frame at random object pixels.

    Returns (grasps, pixel (N, 2) int (u, v) of each grasp's pixel, object model id (N,) int).
    """
    v, u = np.nonzero(view.label > 0)
    if len(u) == 0 or num <= 0:
        return np.zeros((0, 17), np.float32), np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    pick = rng.integers(0, len(u), num)
    u, v = u[pick], v[pick]
    top = view.points_table[v, u]                                   # (N, 3)
    a = rng.uniform(0.0, np.pi, num)
    width = np.asarray(widths, np.float64)[rng.integers(0, len(widths), num)]
    c, s = np.cos(a), np.sin(a)
    x = np.broadcast_to([0.0, 0.0, -1.0], (num, 3))
    y = np.stack([c, s, np.zeros(num)], 1)
    z = np.stack([s, -c, np.zeros(num)], 1)                          # x cross y
    R = np.stack([x, y, z], axis=2)
    tip_z = np.maximum(top[:, 2] - grasp_depth_m, min_clearance_m)
    t = np.stack([top[:, 0], top[:, 1], tip_z + grasp_depth_m], 1)  # fingertips at t + depth x
    g = make_grasps(R, t, width, scores=1.0, heights=gripper_height_m, depths=grasp_depth_m,
                    object_ids=view.label[v, u] - 1)
    return g, np.stack([u, v], 1), view.label[v, u].astype(np.int64) - 1


def scene_points_table(meshes, T_table_obj, voxel_size_m: float, table_size_m: float = 1.0):
    """Ground-truth scene points (M, 3) in the table frame: model surfaces and the table slab."""
    pts = [table_points(table_size_m, 0.05, voxel_size_m)]
    for mesh, T in zip(meshes, np.asarray(T_table_obj, np.float64)):
        p = sample_model_points(mesh, voxel_size_m)
        pts.append(p @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(pts)


def evaluate_top_down(grasps_table, owner, meshes, T_table_obj, object_ids, gripper: GripperModel,
                      *, voxel_size_m: float, empty_thresh: int, mu_list):
    """Ground truth of table-frame grasps: dict of (N,) collision, empty, min_friction, ladder.

    owner (N,) model id of the object under each grasp's pixel; contacts are found on that
    object's exact mesh (a loop over the scene's few objects, vectorised over grasps).
    """
    n = len(grasps_table)
    pts = scene_points_table(meshes, T_table_obj, voxel_size_m)
    hit = points_in_gripper(grasps_table, pts, gripper, tree=cKDTree(pts))
    mu = np.full(n, np.inf)
    R = grasps_table[:, 4:13].reshape(-1, 3, 3).astype(np.float64)
    t = grasps_table[:, 13:16].astype(np.float64)
    for mesh, T, oid in zip(meshes, np.asarray(T_table_obj, np.float64), np.asarray(object_ids)):
        sel = np.nonzero(owner == oid)[0]
        if len(sel) == 0:
            continue
        Ti = geometry.invert(T)
        g_obj = make_grasps(Ti[:3, :3] @ R[sel], t[sel] @ Ti[:3, :3].T + Ti[:3, 3], grasps_table[sel, 1],
                            scores=1.0, heights=grasps_table[sel, 2], depths=grasps_table[sel, 3])
        c = grasp_contacts(g_obj, mesh)
        m = min_friction_from_contacts(c["p1"], c["n1"], c["p2"], c["n2"])
        mu[sel] = np.where(c["found"], m, np.inf)
    empty = hit["inner_count"] < empty_thresh
    ladder = ladder_from_min_friction(mu, mu_list)
    ladder = np.where(hit["collision"] | empty, -1.0, ladder).astype(np.float32)
    return dict(collision=hit["collision"], empty=empty, min_friction=mu.astype(np.float32),
                min_friction_ladder=ladder, inner_count=hit["inner_count"])


def grasp_image_rects(grasps_table, view: TopDownView, rect_height_m: float) -> np.ndarray:
    """Image rectangles (N, 5) (cx, cy, w, h, theta) of top-down grasps.

    The centre and the jaws' ends are projected at the fingertip height; w spans the opening,
    h is ``rect_height_m`` (the jaw's drawn size) at the same scale.
    """
    T_cam_table = geometry.invert(view.T_table_cam)
    R = grasps_table[:, 4:13].reshape(-1, 3, 3).astype(np.float64)
    tip = grasps_table[:, 13:16].astype(np.float64) + grasps_table[:, 3:4] * R[:, :, 0]
    half = 0.5 * grasps_table[:, 1:2] * R[:, :, 1]
    pts = np.concatenate([tip, tip - half, tip + half])
    uv, zc = geometry.project(geometry.transform_points(T_cam_table, pts), view.K)
    n = len(grasps_table)
    ctr, a, b = uv[:n], uv[n:2 * n], uv[2 * n:]
    d = b - a
    w = np.hypot(d[:, 0], d[:, 1])
    h = rect_height_m * view.K[0, 0] / zc[:n]
    theta = np.mod(np.arctan2(d[:, 1], d[:, 0]) + np.pi / 2, np.pi) - np.pi / 2
    return np.stack([ctr[:, 0], ctr[:, 1], w, h, theta], 1).astype(np.float32)


def spread_indices(rng: np.random.Generator, centres: np.ndarray, k: int, min_dist: float) -> np.ndarray:
    """Up to k indices of ``centres`` (N, 2) in random order, pairwise >= min_dist apart (greedy)."""
    order = rng.permutation(len(centres))
    chosen: list[int] = []
    for i in order:
        if len(chosen) >= k:
            break
        if not chosen or np.min(np.hypot(*(centres[chosen] - centres[i]).T)) >= min_dist:
            chosen.append(int(i))
    return np.asarray(chosen, np.int64)


def crops_around_rects(rng: np.random.Generator, rgb, depth_m, rects, *, size: int, max_crops: int,
                       jitter: float, vertical_tolerance_deg: float, min_centre_dist_px: float,
                       augment=("mirror", "rot180")):
    """Rotated crops of one image, each centred near a positive with that positive upright.

    rgb (H, W, 3) uint8; depth_m (H, W) float32; rects (K, 5) positives. Returns a list of dicts
    rgb (S, S, 3) uint8, depth_m (S, S) float32, boxes (B, 4) float32 ground-truth boxes
    (every positive upright within the tolerance, clipped to the crop), aug (str), plus the
    augmented copies (``mirror``: left-right, ``rot180``).
    """
    out = []
    rects = np.asarray(rects, np.float32).reshape(-1, 5)
    if len(rects) == 0:
        return out
    for i in spread_indices(rng, rects[:, :2], max_crops, min_centre_dist_px):
        off = rng.uniform(-jitter, jitter, 2) * size
        ctr_out = ((size - 1) / 2 + off[0], (size - 1) / 2 + off[1])
        c_rgb, c_depth, c_rects = rotate_crop(rgb, depth_m, rects, centre_xy=rects[i, :2],
                                              angle_rad=float(rects[i, 4]), size=size, out_centre_xy=ctr_out)
        boxes = np.clip(vertical_boxes(c_rects, vertical_tolerance_deg), 0, size - 1)
        boxes = boxes[(boxes[:, 2] - boxes[:, 0] >= 2) & (boxes[:, 3] - boxes[:, 1] >= 2)]
        if len(boxes) == 0:
            continue
        out.append(dict(rgb=c_rgb, depth_m=c_depth, boxes=boxes, aug="none"))
        for name in augment:
            fn = {"mirror": flip_lr, "rot180": rotate_180}[name]
            img, r = fn(c_rgb, boxes_to_rects(boxes))
            dep, _ = fn(c_depth, boxes_to_rects(boxes))
            out.append(dict(rgb=np.ascontiguousarray(img), depth_m=np.ascontiguousarray(dep),
                            boxes=rects_to_boxes(r).astype(np.float32), aug=name))
    return out


def dedupe_rects(rects: np.ndarray, min_dist_px: float, min_angle_deg: float) -> np.ndarray:
    """Greedy near-duplicate removal: a rectangle is dropped when an earlier kept one has its
    centre within ``min_dist_px`` and its angle within ``min_angle_deg`` (mod 180). (K, 5) -> (K', 5)."""
    r = np.asarray(rects, np.float32).reshape(-1, 5)
    if len(r) == 0:
        return r
    d = np.hypot(r[:, None, 0] - r[None, :, 0], r[:, None, 1] - r[None, :, 1])
    close = (d < min_dist_px) & (angle_difference(r[:, None, 4], r[None, :, 4]) < np.deg2rad(min_angle_deg))
    keep = np.ones(len(r), bool)
    for i in range(len(r)):      # K is the few hundred positives of one view
        if keep[i]:
            keep[i + 1:] &= ~close[i, i + 1:]
    return r[keep]
