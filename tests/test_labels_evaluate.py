"""evaluate_view_grasps on hand-built scenes with known answers.

Scenes are built in the table frame (z up, surface z = 0) and seen from a camera that is not
view 0, so every answer also exercises the table-pose chain
T_cam_table = inv(cam0_wrt_table @ camera_pose).
"""

from dataclasses import dataclass, field

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

from gsj.errors import GsjError
from gsj.geometry import (axis_angle_to_matrix, backproject, intrinsics, invert, look_at,
                          make_transform, random_rotations)
from gsj.grasps import make_grasps
from gsj.labels import evaluate_view_grasps
from gsj.labels.evaluate import table_from_view, table_points_near
from gsj.labels.scene_points import table_points

BOX = (0.04, 0.06, 0.05)          # extents x, y, z (m); rests on the table, centre (0, 0, 0.025)
CYL_R, CYL_H, CYL_SECTIONS = 0.025, 0.06, 64
CYL_AT = np.array([0.15, 0.0])   # cylinder axis position on the table


@dataclass
class FakeView:
    """The duck-typed fields of gsj.graspnet.View that the evaluator reads."""
    object_ids: np.ndarray
    poses: np.ndarray
    camera_pose: np.ndarray
    cam0_wrt_table: np.ndarray
    scene: int = 0
    camera: str = "kinect"
    view: int = 3
    K: np.ndarray = field(default_factory=lambda: intrinsics(300, 300, 79.5, 59.5))


def make_scene(T_world=np.eye(4)):
    """(view, meshes, T_table_camv): box id 4 and cylinder id 7 on the table.

    T_world (4, 4) moves the whole camera setup: the view's camera frame becomes
    T_world @ (original camera frame) (used by the rigid-invariance property).
    """
    box = trimesh.creation.box(extents=BOX)
    cyl = trimesh.creation.cylinder(radius=CYL_R, height=CYL_H, sections=CYL_SECTIONS)
    T_table_obj = np.stack([make_transform(np.eye(3), [0, 0, BOX[2] / 2]),
                            make_transform(np.eye(3), [*CYL_AT, CYL_H / 2])])
    T_table_cam0 = look_at([0.25, -0.35, 0.55], [0, 0, 0])
    T_table_camv = look_at([-0.3, 0.2, 0.5], [0.05, 0, 0])
    # the camera frame of the view is moved by T_world: T_camv'_table = T_world @ T_camv_table
    T_table_camv_moved = T_table_camv @ invert(T_world)
    camera_pose = invert(T_table_cam0) @ T_table_camv_moved  # T_cam0_camv
    poses = invert(T_table_camv_moved)[None] @ T_table_obj
    view = FakeView(object_ids=np.array([4, 7]), poses=poses, camera_pose=camera_pose,
                    cam0_wrt_table=T_table_cam0)
    return view, {4: box, 7: cyl}, T_table_camv_moved


def top_down(points_table, closing_angles, T_table_cam, width=0.08, depth=0.02, object_ids=-1):
    """Top-down grasps (approach -z_table), closing axis at ``closing_angles`` (rad) from x_table,
    grasp points (N, 3) table frame -> (N, 17) camera frame."""
    a = np.asarray(closing_angles, dtype=np.float64)
    x = np.tile([0.0, 0.0, -1.0], (len(a), 1))
    y = np.stack([np.cos(a), np.sin(a), 0 * a], 1)
    R_table = np.stack([x, y, np.cross(x, y)], axis=2)
    T_cam_table = invert(T_table_cam)
    R = T_cam_table[:3, :3] @ R_table
    t = np.asarray(points_table, dtype=np.float64) @ T_cam_table[:3, :3].T + T_cam_table[:3, 3]
    return make_grasps(R, t, width, depths=depth, object_ids=object_ids)


def test_table_pose_chain_matches_render():
    from gsj.world.render import SceneRenderer
    view, _, T_table_camv = make_scene()
    T_cam_table = table_from_view(view)
    np.testing.assert_allclose(T_cam_table, invert(T_table_camv), atol=1e-12)
    # independent check: the rendered table, back-projected from this view's depth, lies on
    # z = 0 of the table frame given by T_cam_table
    K, H, W = view.K, 120, 160
    r = SceneRenderer([], np.zeros((0, 4, 4)), np.zeros(0, np.int32)).render(T_table_camv, K, H, W)
    pts = backproject(r["depth_m"], K)[r["depth_m"] > 0]
    assert len(pts) > 1000
    z_table = (pts @ invert(T_cam_table)[:3, :3].T + invert(T_cam_table)[:3, 3])[:, 2]
    np.testing.assert_allclose(z_table, 0.0, atol=1e-5)
    # the wrong chain orders do not pass
    for wrong in (invert(view.camera_pose @ view.cam0_wrt_table),
                  invert(invert(view.cam0_wrt_table) @ view.camera_pose)):
        assert not np.allclose(wrong, T_cam_table, atol=1e-3)


def test_box_tilted_closing_axis_friction_is_tan_theta():
    view, meshes, T = make_scene()
    deg = np.array([0.0, 8.0, 20.0, 27.0, 33.0, 40.0, 50.0, 55.0])
    th = np.deg2rad(deg)
    n = len(th)
    # grasp point 1 cm below the box top; fingertips 2 cm below the grasp point
    g = top_down(np.tile([0.0, 0.0, 0.04], (n, 1)), th, T, width=0.08, depth=0.02)
    r = evaluate_view_grasps(g, view, meshes, return_contacts=True)
    assert r["object_id"].tolist() == [4] * n
    assert not r["collision"].any() and not r["empty"].any()
    assert r["contact_found"].all()
    np.testing.assert_allclose(r["min_friction"], np.tan(th), atol=2e-5)
    want_ladder = [0.2, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, -1.0]
    np.testing.assert_allclose(r["min_friction_ladder"], want_ladder)
    # contacts lie on the two x faces of the box, on the fingertip line (table z = 0.02)
    p1 = r["p1"] @ T[:3, :3].T + T[:3, 3]
    p2 = r["p2"] @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(p1[:, 0], -BOX[0] / 2, atol=1e-5)
    np.testing.assert_allclose(p2[:, 0], BOX[0] / 2, atol=1e-5)
    np.testing.assert_allclose(np.r_[p1[:, 2], p2[:, 2]], 0.02, atol=1e-5)
    assert r["min_friction"].dtype == np.float32 and r["min_friction_ladder"].dtype == np.float32
    assert r["object_id"].dtype == np.int32 and r["num_inner_points"].dtype == np.int32


def test_cylinder_grasp_through_axis_needs_no_friction():
    view, meshes, T = make_scene()
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2 * np.pi, 12)
    centre = np.tile([*CYL_AT, CYL_H - 0.01], (12, 1))
    r = evaluate_view_grasps(top_down(centre, a, T, width=0.07, depth=0.025), view, meshes)
    assert r["object_id"].tolist() == [7] * 12
    assert not r["collision"].any() and not r["empty"].any()
    # faceted cylinder: the face normal is within pi/sections of the radial direction
    assert np.all(r["min_friction"] <= np.tan(np.pi / CYL_SECTIONS) + 1e-5)
    np.testing.assert_allclose(r["min_friction_ladder"], 0.2)
    # a side grasp: horizontal approach, closing axis through the axis at a facet centre
    # (trimesh puts vertices at multiples of 360/64 degrees), so the normals are exactly radial
    phi = np.deg2rad(90.0 + 180.0 / CYL_SECTIONS)
    closing = np.array([np.cos(phi), np.sin(phi), 0.0])
    approach = np.array([np.sin(phi), -np.cos(phi), 0.0])
    R_table = np.stack([approach, closing, np.cross(approach, closing)], 1)
    Tc = invert(T)
    t = Tc[:3, :3] @ (np.array([*CYL_AT, 0.03]) - 0.015 * approach) + Tc[:3, 3]
    g = make_grasps((Tc[:3, :3] @ R_table)[None], t[None], 0.07, depths=0.015)
    r = evaluate_view_grasps(g, view, meshes)
    assert r["min_friction"][0] < 1e-4 and r["min_friction_ladder"][0] == pytest.approx(0.2)


def test_grasp_through_table_collides_and_grasp_in_air_is_empty():
    view, meshes, T = make_scene()
    pts = np.array([[-0.2, -0.2, 0.005],   # fingertips 1.5 cm into the table slab
                    [-0.2, -0.2, 0.30],    # far above everything
                    [0.0, 0.0, 0.04]])     # the good box grasp for contrast
    r = evaluate_view_grasps(top_down(pts, [0.3, 0.3, 0.0], T), view, meshes)
    assert r["collision"].tolist() == [True, False, False]
    assert r["empty"].tolist() == [False, True, False]
    assert r["num_inner_points"][1] == 0 and r["num_inner_points"][0] >= 10
    np.testing.assert_allclose(r["min_friction_ladder"], [-1.0, -1.0, 0.2])
    assert np.isinf(r["min_friction"][:2]).all()  # no contact on the assigned object
    # without the table the first grasp no longer collides
    r2 = evaluate_view_grasps(top_down(pts[:1], [0.3], T), view, meshes, dict(with_table=False))
    assert r2["collision"].tolist() == [False]


def test_collision_with_box_and_assignment_to_nearest_object():
    view, meshes, T = make_scene()
    # grasp closing across y, width 4 cm < the box's 6 cm: the fingers sit inside the box
    g = top_down([[0.0, 0.0, 0.04], [CYL_AT[0] - 0.02, 0.0, 0.05]], [np.pi / 2, 0.0], T,
                 width=0.04)
    r = evaluate_view_grasps(g, view, meshes)
    assert r["collision"].tolist() == [True, True]
    assert r["object_id"].tolist() == [4, 7]
    assert r["min_friction_ladder"].tolist() == [-1.0, -1.0]
    # assign_max_distance: a grasp 30 cm above is farther than 5 cm from every model point
    r = evaluate_view_grasps(top_down([[0.0, 0.0, 0.3]], [0.0], T), view, meshes,
                             dict(assign_max_distance=0.05))
    assert r["object_id"].tolist() == [-1]


def test_jaw_starting_inside_object_has_no_contact():
    view, meshes, T = make_scene()
    # closing along the box's 6 cm side with a 5 cm opening: both jaws start inside the box
    g = top_down([[0.0, 0.0, 0.04]], [np.pi / 2], T, width=0.05)
    r = evaluate_view_grasps(g, view, meshes, return_contacts=True)
    assert r["contact_found"].tolist() == [False] and np.isinf(r["min_friction"][0])
    assert r["min_friction_ladder"].tolist() == [-1.0]


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_labels_unchanged_under_rigid_motion(seed):
    rng = np.random.default_rng(seed)
    view, meshes, T = make_scene()
    n = 160
    # half: random poses near the objects; half: tilted top-down grasps over the objects' tops
    tops = np.where(rng.random(n)[:, None] < 0.5, [0.0, 0.0, BOX[2] - 0.01],
                    [*CYL_AT, CYL_H - 0.01])
    tilt = axis_angle_to_matrix(rng.normal(size=(n, 3)), rng.uniform(0, np.deg2rad(25), n))
    a = rng.uniform(0, 2 * np.pi, n)
    x = np.tile([0.0, 0.0, -1.0], (n, 1))
    y = np.stack([np.cos(a), np.sin(a), 0 * a], 1)
    R_top = tilt @ np.stack([x, y, np.cross(x, y)], axis=2)
    random_half = rng.random(n) < 0.5
    R_table = np.where(random_half[:, None, None], random_rotations(rng, n), R_top)
    t_table = tops + rng.normal(0, 0.004, (n, 3)) + random_half[:, None] * rng.normal(0, 0.02, (n, 3))
    Tc = invert(T)
    g = make_grasps(Tc[:3, :3] @ R_table, t_table @ Tc[:3, :3].T + Tc[:3, 3],
                    rng.uniform(0.06, 0.1, n), depths=rng.uniform(0.005, 0.03, n))
    base = evaluate_view_grasps(g, view, meshes)
    assert len(np.unique(base["min_friction_ladder"])) >= 4  # the sample is not degenerate
    W = make_transform(axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, np.pi)), rng.uniform(-1, 1, 3))
    view_w, _, _ = make_scene(W)
    gw = g.copy()
    R = g[:, 4:13].reshape(-1, 3, 3).astype(np.float64)
    gw[:, 4:13] = (W[:3, :3] @ R).reshape(-1, 9)
    gw[:, 13:16] = g[:, 13:16].astype(np.float64) @ W[:3, :3].T + W[:3, 3]
    moved = evaluate_view_grasps(gw, view_w, meshes)
    # float32 grasp storage moves points by ~1e-8 m: allow a boundary flip in the rare case
    for k in ("object_id", "collision", "empty", "num_inner_points", "min_friction_ladder"):
        assert np.mean(base[k] != moved[k]) <= 0.01, k
    fin = np.isfinite(base["min_friction"]) & np.isfinite(moved["min_friction"])
    assert np.mean(np.isfinite(base["min_friction"]) != np.isfinite(moved["min_friction"])) <= 0.01
    np.testing.assert_allclose(moved["min_friction"][fin], base["min_friction"][fin], rtol=1e-4,
                               atol=1e-5)


def test_empty_and_bad_input():
    view, meshes, T = make_scene()
    r = evaluate_view_grasps(np.zeros((0, 17), np.float32), view, meshes)
    assert all(v.shape == (0,) for v in r.values())
    good = top_down([[0.0, 0.0, 0.04]], [0.0], T)
    bad_nan = good.copy(); bad_nan[0, 14] = np.nan
    bad_rot = good.copy(); bad_rot[0, 4:13] *= 2
    bad_w = good.copy(); bad_w[0, 1] = 0.15
    with pytest.raises(GsjError, match="NaN"):
        evaluate_view_grasps(bad_nan, view, meshes)
    with pytest.raises(GsjError, match="orthonormal"):
        evaluate_view_grasps(bad_rot, view, meshes)
    with pytest.raises(GsjError, match="widths outside the gripper"):
        evaluate_view_grasps(bad_w, view, meshes)
    with pytest.raises(GsjError, match=r"shape \(1, 16\)"):
        evaluate_view_grasps(good[:, :16], view, meshes)
    with pytest.raises(GsjError, match="not in the scene"):
        evaluate_view_grasps(top_down([[0.0, 0.0, 0.04]], [0.0], T, object_ids=9), view, meshes)
    with pytest.raises(GsjError, match="no mesh for object 7"):
        evaluate_view_grasps(good, view, {4: meshes[4]})
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [2, 0, 0]], faces=[[0, 1, 2]],
                           process=False)
    with pytest.raises(GsjError, match="degenerate"):
        evaluate_view_grasps(good, view, {4: meshes[4], 7: flat})
    with pytest.raises(GsjError, match="unknown key 'voxel'"):
        evaluate_view_grasps(good, view, meshes, dict(voxel=0.01))
    with pytest.raises(GsjError, match="voxel_size=0.0 must be > 0"):
        evaluate_view_grasps(good, view, meshes, dict(voxel_size=0))
    with pytest.raises(GsjError, match="gripper.height=-0.01 must be > 0"):
        evaluate_view_grasps(good, view, meshes, dict(gripper=dict(height=-0.01)))
    with pytest.raises(GsjError, match="not a boolean"):
        evaluate_view_grasps(good, view, meshes, dict(with_table="maybe"))
    broken = FakeView(view.object_ids, view.poses, view.camera_pose * 2, view.cam0_wrt_table)
    with pytest.raises(GsjError, match="camera_pose is not a rigid transform"):
        evaluate_view_grasps(good, broken, meshes)


def test_table_crop_is_a_slice_of_the_full_slab():
    rng = np.random.default_rng(3)
    T = make_transform(random_rotations(rng, 1)[0], [0.1, -0.2, 0.6])
    full = table_points()
    assert full.shape == (125 * 125 * 6, 3)  # graspnetAPI: int(1.0 / 0.008) x ... x int(0.05 / 0.008)
    lo, hi = np.array([-0.13, 0.05, -0.02]), np.array([0.2, 0.31, 0.5])
    inside = full[np.all((full >= lo) & (full <= hi), axis=1)]
    got = table_points_near(T, lo, hi)
    want = inside @ T[:3, :3].T + T[:3, 3]
    assert len(got) == len(want) > 0
    np.testing.assert_allclose(np.unique(np.round(got, 9), axis=0),
                               np.unique(np.round(want, 9), axis=0), atol=1e-12)
