"""GraspNet-1Billion's planar rectangle labels (``scenes/.../<camera>/rect/%04d.npy``) of a view.

GraspNet derives them from its 6-DOF labels, and so do we, step for step as graspnetAPI's
``examples/exam_generate_rectangle_grasp.py`` does (the script that made the released files):

  1. ``GraspNet.loadGrasp(format='6d', fric_coef_thresh=1.0)``: every grid grasp of every object
     of the view whose friction label is in (0, 1.0] and which does not collide, posed in the
     camera frame (rotation ``viewpoint_params_to_matrix(-view, angle)``, translation = the
     grasp point), score = 1.1 - friction, width from the offsets;
  2. ``GraspGroup.to_rect_grasp_group(camera)``: the grasps whose approach is within
     arccos(0.99) = 8.1 degrees of the camera's optical axis (R[2, 0] > 0.99; not the pixel's
     viewing ray: ``RectGraspGroup.to_grasp_group`` rebuilds approach = +z), projected by
     ``get_batch_key_points`` (``gsj.grasps.array.grasps_to_rects``);
  3. ``RectGraspGroup.save_npy``: an (M, 7) float32 array, rows
     ``[center_x, center_y, open_x, open_y, height, score, object_id]`` in pixels, in loadGrasp's
     order (objects in annotation order, then grasp point, view, angle, depth).

One difference: graspnetAPI projects with GraspNet's fixed 1280x720 intrinsics
(``get_camera_intrinsic``); we project with the view's own K, so the rectangles lie on the
world's images at any resolution (the same numbers at the ``graspnet`` world preset).

How it scales: a view's approach axes depend only on (view, angle) of the grid, so the 0.99
cap picks a few of the 300 x 12 (V, A) pairs first (a cap of 8 degrees holds ~0.5% of the
sphere), and only their (points x depths) labels are read; no loop over grasps.
"""

from __future__ import annotations

import numpy as np

from gsj.grasps.array import grasps_to_rects, make_grasps
from gsj.labels.dense import grid_rotations
from gsj.rects.iou import wrap_angle

MIN_COS = 0.99           # graspnetAPI GraspGroup.to_rect_grasp_group: rotations[:, 2, 0] > 0.99
MAX_FRICTION = 1.0       # exam_generate_rectangle_grasp.py: loadGrasp(..., fric_coef_thresh=1.0)
SCORE_OFFSET = 1.1       # loadGrasp: score = 1.1 - friction coefficient


def view_rect_grasps(objects, K: np.ndarray, *, max_friction: float = MAX_FRICTION,
                     min_cos: float = MIN_COS) -> np.ndarray:
    """Rectangle labels (M, 7) float32 of one view from its objects' dense labels.

    objects: [(object_id, points (Np, 3) model frame, offsets (Np, V, A, D, 3), scores
    (Np, V, A, D) friction or -1, collision (Np, V, A, D) bool, T_cam_obj (4, 4))] in the
    view's annotation order; K (3, 3) the view's intrinsics.
    """
    out = []
    rot_cache = {}
    for oid, points, offsets, scores, collision, T in objects:
        n_pts, n_v, n_a, n_d = offsets.shape[:4]
        if n_pts == 0:
            continue
        if (n_v, n_a) not in rot_cache:
            rot_cache[n_v, n_a] = grid_rotations(n_v, n_a).astype(np.float64).reshape(-1, 3, 3)
        T = np.asarray(T, np.float64)
        # the 17-float array stores R in float32: the cap is tested on those values, as graspnetAPI does
        R = np.einsum("ij,gjk->gik", T[:3, :3], rot_cache[n_v, n_a]).astype(np.float32)    # (V A, 3, 3)
        va = np.flatnonzero(R[:, 2, 0] > min_cos)                      # the few (view, angle) in the cap
        if va.size == 0:
            continue
        fric = np.asarray(scores, np.float32).reshape(n_pts, n_v * n_a, n_d)[:, va]        # (Np, S, D)
        hit = np.asarray(collision, bool).reshape(n_pts, n_v * n_a, n_d)[:, va]
        p, s, d = np.nonzero((fric <= np.float32(max_friction)) & (fric > 0) & ~hit)       # C order = loadGrasp's
        if p.size == 0:
            continue
        t = np.asarray(points, np.float64)[p] @ T[:3, :3].T + T[:3, 3]
        width = np.asarray(offsets, np.float32).reshape(n_pts, n_v * n_a, n_d, 3)[:, va][p, s, d, 2]
        g = make_grasps(R[va[s]], t, width, scores=np.float32(SCORE_OFFSET) - fric[p, s, d],
                        heights=0.02, depths=np.asarray(offsets)[0, 0, 0, d, 1], object_ids=int(oid))
        rects, _ = grasps_to_rects(g, np.asarray(K, np.float64), min_cos=min_cos)
        out.append(rects)
    return np.concatenate(out) if out else np.zeros((0, 7), np.float32)


def rect_grasps_to_rects(r: np.ndarray) -> np.ndarray:
    """graspnetAPI rect rows (N, 7) -> gsj rectangles (N, 5) float32 ``(cx, cy, w, h, theta)``.

    The rectangle graspnetAPI draws (``RectGrasp.to_opencv_image``) spans centre +- (open -
    centre) along the closing axis and +- height / 2 across it: w = 2 |open - centre|, h = height,
    theta = the angle of open - centre from the image +x axis towards +y (gsj.rects.iou), mod pi.
    """
    r = np.asarray(r, np.float64).reshape(-1, 7)
    d = r[:, 2:4] - r[:, 0:2]
    theta = wrap_angle(np.arctan2(d[:, 1], d[:, 0]))
    return np.stack([r[:, 0], r[:, 1], 2 * np.hypot(d[:, 0], d[:, 1]), r[:, 4], theta], 1).astype(np.float32)


def rect_friction(r: np.ndarray) -> np.ndarray:
    """The friction coefficient (N,) float32 of rect rows: 1.1 - score (loadGrasp's score)."""
    return np.float32(SCORE_OFFSET) - np.asarray(r, np.float32).reshape(-1, 7)[:, 5]
