"""Known answers of the synthetic world: analytic depth and labels, sensor noise laws, objects, scenes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from shapely.geometry import Point, Polygon

from gsj import geometry
from gsj.world import objects, render, scenes, sensors

from world_fixtures import tiny_config

K_TINY = geometry.scale_intrinsics(geometry.intrinsics(631.55, 631.21, 638.43, 366.50), 0.25)
H, W = 180, 320


def _tilted_camera():
    return geometry.look_at([0.35, -0.2, 0.5], [0.02, 0.03, 0.0])


def test_table_plane_depth_is_analytic():
    r = render.SceneRenderer([], np.zeros((0, 4, 4)), np.zeros(0, np.int32), table_size_m=1.0)
    T = _tilted_camera()
    out = r.render(T, K_TINY, H, W)
    rays = geometry.pixel_rays(K_TINY, H, W) @ T[:3, :3].T  # table-frame directions, camera z = 1
    t = -T[2, 3] / rays[..., 2]  # ray parameter where z = 0; camera-frame depth equals t
    hit_pt = T[:3, 3] + t[..., None] * rays
    inside = (t > 0) & (np.abs(hit_pt[..., 0]) < 0.5 - 1e-6) & (np.abs(hit_pt[..., 1]) < 0.5 - 1e-6)
    outside = ~((t > 0) & (np.abs(hit_pt[..., 0]) < 0.5 + 1e-6) & (np.abs(hit_pt[..., 1]) < 0.5 + 1e-6))
    assert inside.mean() > 0.5
    np.testing.assert_allclose(out["depth_m"][inside], t[inside], rtol=0, atol=2e-6)
    assert np.all(out["depth_m"][outside] == 0)
    assert np.all(out["label"] == 0)
    # Camera-frame normal of the table is R^T (0,0,1), facing the camera.
    np.testing.assert_allclose(out["normal_cam"][inside], np.broadcast_to(T[:3, :3].T @ [0, 0, 1], (inside.sum(), 3)),
                               atol=1e-6)


def test_box_depth_and_label_match_projection():
    # A 6 x 4 x 3 cm box, yawed 30 deg, camera straight above looking down.
    ext = np.array([0.06, 0.04, 0.03])
    box = trimesh.creation.box(extents=ext)
    yaw = np.deg2rad(30.0)
    T_obj = geometry.make_transform(geometry.rot_z(yaw), [0.01, -0.02, ext[2] / 2])
    r = render.SceneRenderer([box], T_obj[None], np.array([7], np.int32))
    cam_h = 0.4
    T = geometry.look_at([0.0, 0.0, cam_h], [0.0, 0.0, 0.0], up=(0.0, 1.0, 0.0))
    out = r.render(T, K_TINY, H, W)
    # Independent ray/box test (slab method in the box frame); rays have camera z = 1, so the
    # entry parameter is the camera-frame depth.
    rays = geometry.pixel_rays(K_TINY, H, W) @ T[:3, :3].T
    o = T_obj[:3, :3].T @ (T[:3, 3] - T_obj[:3, 3])
    d = rays @ T_obj[:3, :3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-ext / 2 - o) / d, (ext / 2 - o) / d
    t_in, t_out = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
    on_box = t_out > t_in
    clear = np.abs(t_out - t_in) > 1e-4  # skip rays grazing an edge
    assert on_box.sum() > 100
    np.testing.assert_array_equal(out["label"][clear], np.where(on_box, 8, 0)[clear])  # label = id + 1
    np.testing.assert_allclose(out["depth_m"][on_box & clear], t_in[on_box & clear], atol=1e-6)
    np.testing.assert_allclose(out["depth_m"][~on_box & clear], cam_h, atol=1e-6)  # the table
    top = on_box & clear & (np.abs(t_in - (cam_h - ext[2])) < 1e-9)
    assert top.sum() > 0.8 * on_box.sum()  # mostly the top face, at depth cam_h - height
    # Independent check of the footprint with shapely: the projected box-top polygon.
    corners = np.array([[sx * ext[0] / 2, sy * ext[1] / 2, ext[2]] for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    uv, _ = geometry.project(geometry.transform_points(geometry.invert(T) @ T_obj, corners), K_TINY)
    poly = Polygon(uv)
    vv, uu = np.nonzero((out["label"] == 8) & (np.abs(out["depth_m"] - (cam_h - ext[2])) < 1e-6))
    assert all(poly.buffer(1.0).contains(Point(u, v)) for u, v in zip(uu, vv))
    assert abs(len(uu) - poly.area) < 0.1 * poly.area


def test_realsense_noise_grows_quadratically_kinect_does_not():
    cfg = tiny_config()
    zs = np.array([0.4, 0.8, 1.2, 1.6])
    rs_std, k_std = [], []
    for z in zs:
        clean = np.full((200, 200), z, np.float32)
        rs = sensors.realsense_depth(clean, np.random.default_rng(1), cfg.realsense)
        kn = sensors.kinect_depth(clean, np.random.default_rng(2), cfg.kinect)
        rs_std.append(np.std(rs[rs > 0] - z))
        err = kn[kn > 0] - z
        k_std.append(np.std(err - err.mean()))  # remove the per-view systematic offset
    rs_std, k_std = np.array(rs_std), np.array(k_std)
    c = cfg.realsense
    expect = zs ** 2 * c.subpixel_rms_px / (c.focal_px * c.baseline_m)
    np.testing.assert_allclose(rs_std, expect, rtol=0.1)
    slope_rs = np.polyfit(np.log(zs), np.log(rs_std), 1)[0]
    slope_k = np.polyfit(np.log(zs), np.log(k_std), 1)[0]
    assert 1.8 < slope_rs < 2.2
    assert abs(slope_k) < 0.4
    np.testing.assert_allclose(k_std, cfg.kinect.noise_std_m + cfg.kinect.noise_std_per_m * zs, rtol=0.08)
    # Disparity quantisation: every realsense depth is f B / (k * step) for an integer k.
    rs = sensors.realsense_depth(np.full((50, 50), 0.9, np.float32), np.random.default_rng(3), c)
    k = c.focal_px * c.baseline_m / rs[rs > 0] / c.disparity_step_px
    np.testing.assert_allclose(k, np.round(k), atol=2e-3)


def test_hole_fractions_on_a_flat_plane_are_the_configured_ones():
    cfg = tiny_config()
    n = 300 * 300
    clean = np.full((300, 300), 0.7, np.float32)
    rs = sensors.realsense_depth(clean, np.random.default_rng(4), cfg.realsense)
    p = cfg.realsense.speckle_prob
    expect = 1 - (1 - p) * (1 - cfg.realsense.blob_fraction)
    tol = 4 * np.sqrt(p * (1 - p) / n) + 1e-4
    assert abs((rs == 0).mean() - expect) < tol
    kn = sensors.kinect_depth(clean, np.random.default_rng(5), cfg.kinect)
    p = cfg.kinect.random_drop_prob
    assert abs((kn == 0).mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
    # Low signal: a dark surface (albedo 0.01) at grazing incidence is dropped with
    # probability 1 - signal / min_signal.
    alb, cos_i = 0.2, 0.1
    kn = sensors.kinect_depth(clean, np.random.default_rng(6), cfg.kinect,
                              cos_incidence=np.full(clean.shape, cos_i), albedo=np.full(clean.shape, alb))
    signal = alb * cos_i * (cfg.kinect.signal_ref_depth_m / 0.7) ** 2
    p_keep = (signal / cfg.kinect.min_signal) * (1 - cfg.kinect.random_drop_prob)
    assert abs((kn > 0).mean() - p_keep) < 4 * np.sqrt(p_keep * (1 - p_keep) / n)
    # Range limits.
    assert np.all(sensors.kinect_depth(np.full((20, 20), 0.1, np.float32), np.random.default_rng(0), cfg.kinect) == 0)
    assert np.all(sensors.realsense_depth(np.full((20, 20), 0.1, np.float32), np.random.default_rng(0),
                                          cfg.realsense) == 0)


def test_stereo_shadow_is_the_analytic_band_beside_a_box():
    cfg = tiny_config()
    hb, cam_h, B = 0.1, 0.6, cfg.realsense.baseline_m
    box = trimesh.creation.box(extents=(0.06, 0.06, hb))
    T_obj = geometry.make_transform(np.eye(3), [0, 0, hb / 2])
    r = render.SceneRenderer([box], T_obj[None], np.array([0], np.int32))
    # Camera above, image x along table +x, y along table -y.
    T = geometry.look_at([0, 0, cam_h], [0, 0, 0], up=(0, 1, 0))
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-12)
    out = r.render(T, K_TINY, H, W)
    shadow = sensors.stereo_shadow(r, out["points_table"], out["depth_m"] > 0, T, B)
    # The primary camera sees the table left of the box for x <= -a - a hb / (H - hb), the second
    # imager (at +B) for x <= -a - (a + B) hb / (H - hb): between them is the shadow band.
    x = out["points_table"][..., 0]
    y = out["points_table"][..., 1]
    a = 0.03
    width = B * hb / (cam_h - hb)
    row = (np.abs(y) < 0.02) & (out["depth_m"] > 0)
    s = shadow & row
    assert s.any()
    k = hb / (cam_h - hb)
    assert np.all(out["label"][s] == 0)
    assert np.all(x[s] <= -a - a * k + 1e-9) and np.all(x[s] >= -a - (a + B) * k - 1e-9)
    expect_px = width * K_TINY[0, 0] / cam_h
    per_row = s.sum(1)[row.any(1)]
    assert abs(np.median(per_row) - expect_px) <= 1.5
    assert not (shadow & (x > 0)).any()


def test_object_families_are_watertight_and_graspable():
    cfg = tiny_config()
    rng = np.random.default_rng(0)
    for fam in objects.FAMILIES:
        m = objects.make_family_mesh(rng, fam, 0.08)
        assert m.is_watertight and m.volume > 0, fam
        assert m.extents.min() < 0.08, fam
        np.testing.assert_allclose(m.bounds.mean(0), 0, atol=1e-9)
    hollow = objects.make_family_mesh(np.random.default_rng(1), "mug", 0.08)
    assert hollow.volume < 0.6 * hollow.convex_hull.volume  # the bore is really removed
    assert len(objects.make_object_meshes(np.random.default_rng(0), cfg)) == cfg.num_models


def test_intersection_volume_of_two_boxes_is_exact():
    a = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    T_a = np.eye(4)
    T_b = geometry.make_transform(np.eye(3), [0.07, 0.02, 0.0])
    assert scenes.intersection_volume(a, T_a, a, T_b) == pytest.approx(0.03 * 0.08 * 0.1, rel=1e-5)
    T_c = geometry.make_transform(np.eye(3), [0.2, 0, 0])
    assert scenes.intersection_volume(a, T_a, a, T_c) == 0.0


def test_scene_objects_rest_on_the_table_without_interpenetration():
    cfg = tiny_config(min_objects=4, max_objects=4, num_models=8)
    meshes = objects.make_object_meshes(np.random.default_rng(0), cfg)
    ids, T = scenes.generate_scene(np.random.default_rng(3), meshes, cfg)
    assert len(ids) == 4 and len(set(ids.tolist())) == 4
    for i, Ti in zip(ids, T):
        z = geometry.transform_points(Ti, meshes[int(i)].vertices)[:, 2]
        assert abs(z.min()) < 1e-9  # lowest point on the table
        assert geometry.is_rotation(Ti[:3, :3])
    for p in range(4):
        for q in range(p + 1, 4):
            v = scenes.intersection_volume(meshes[int(ids[p])], T[p], meshes[int(ids[q])], T[q])
            assert v <= cfg.overlap_volume_m3


def test_edge_artefacts_at_a_depth_step():
    cfg = tiny_config()
    z = np.full((120, 160), 0.8, np.float32)
    z[:, :80] = 0.5  # foreground on the left, jump at column 80
    n_rows = z.shape[0]
    # Kinect (band 1 px around the 2 edge columns): drop with edge_drop_prob, else mixed with
    # mixed_prob: a depth strictly between foreground and background.
    kc = cfg.kinect
    kn = sensors.kinect_depth(z, np.random.default_rng(0), kc)
    # Edge pixels are columns 79 | 80 (a 3x3 neighbourhood spans the jump); 1 px dilation: 78..81.
    np.testing.assert_array_equal(np.nonzero(sensors.discontinuity_band(z, kc.edge_jump_m, 1)[60])[0], [78, 79, 80, 81])
    core = kn[:, 78:82]
    n = core.size
    drop = (core == 0).mean()
    assert abs(drop - kc.edge_drop_prob) < 4 * np.sqrt(0.25 / n) + kc.random_drop_prob
    # Mixing uses the 3x3 extremes, which span the jump only at the edge columns 79, 80; a mix
    # alpha * 0.5 + (1 - alpha) * 0.8 lies 2 cm inside both ends for alpha in (0.067, 0.933).
    edge = kn[:, 79:81]
    between = (edge > 0.5 + 0.02) & (edge < 0.8 - 0.02)
    p_between = kc.mixed_prob * (1 - 2 * 0.02 / 0.3)
    assert abs(between.mean() - p_between) < 4 * np.sqrt(p_between * (1 - p_between) / edge.size)
    assert not ((kn[:, 78] > 0.52) & (kn[:, 78] < 0.78)).any()  # no mixes off the edge columns
    outside = kn[:, np.r_[0:70, 90:160]]
    err = outside[outside > 0] - np.where(np.arange(160)[np.r_[0:70, 90:160]] < 80, 0.5, 0.8)[None].repeat(n_rows, 0)[outside > 0]
    assert np.all(np.abs(err - np.median(err)) < 6 * (kc.noise_std_m + kc.noise_std_per_m * 0.8))
    # Realsense (band 2 px: columns 77..82): half dropped, the rest fattened to the nearest depth
    # of a 5x5 window, so background columns 80, 81 take the foreground depth.
    rc = cfg.realsense
    rs = sensors.realsense_depth(z, np.random.default_rng(1), rc)
    assert abs((rs[:, 77:83] == 0).mean() - rc.edge_drop_prob) < 0.06 + rc.speckle_prob + rc.blob_fraction
    bg_band = rs[:, 80:82]  # background side of the band
    kept = bg_band[bg_band > 0]
    assert abs((bg_band == 0).mean() - rc.edge_drop_prob) < 0.1
    np.testing.assert_allclose(kept, 0.5, atol=0.005)  # foreground depth, not 0.8
    far = rs[:, 90:]
    assert np.all(np.abs(far[far > 0] - 0.8) < 0.02)


def test_pybullet_random_urdfs_are_loaded_at_their_urdf_scale(tmp_path, monkeypatch):
    import sys
    import types

    # A stand-in pybullet_data with the random_urdfs layout: NNN/NNN.urdf naming NNN.obj at scale 0.015.
    for i, ext in enumerate([(2.0, 3.0, 4.0), (1.0, 1.0, 1.0)]):
        d = tmp_path / "random_urdfs" / f"{i:03d}"
        d.mkdir(parents=True)
        trimesh.creation.box(extents=ext).export(d / f"{i:03d}.obj")
        trimesh.creation.box(extents=(9, 9, 9)).export(d / f"{i:03d}_coll.obj")
        (d / f"{i:03d}.urdf").write_text(
            f'<robot name="r"><link name="base"><visual><geometry><mesh filename="{i:03d}.obj" '
            f'scale="0.015 0.015 0.015"/></geometry></visual><collision><geometry><mesh filename='
            f'"{i:03d}_coll.obj" scale="0.015 0.015 0.015"/></geometry></collision></link></robot>')
    fake = types.ModuleType("pybullet_data")
    fake.getDataPath = lambda: str(tmp_path)
    monkeypatch.setitem(sys.modules, "pybullet_data", fake)
    meshes = objects.pybullet_random_urdf_meshes()
    assert len(meshes) == 2
    np.testing.assert_allclose(sorted(meshes[0].extents), [0.03, 0.045, 0.06], atol=1e-9)
    cfg = tiny_config(use_pybullet=True)
    all_meshes = objects.make_object_meshes(np.random.default_rng(0), cfg)
    assert len(all_meshes) == cfg.num_models + 2
    assert all_meshes[cfg.num_models].metadata["source"].endswith("000/000.urdf")


def test_stable_poses_of_a_box_put_a_face_down_largest_face_most_likely():
    box = trimesh.creation.box(extents=(0.02, 0.05, 0.09))
    transforms, probs = scenes.stable_poses(box)
    assert np.isclose(probs.sum(), 1.0)
    for T in transforms:
        # Some box axis maps to +-z (a face on the table) and the lowest point is at z = 0.
        assert np.max(np.abs(T[:3, :3].T @ [0, 0, 1])) > 1 - 1e-9
        assert abs(geometry.transform_points(T, box.vertices)[:, 2].min()) < 1e-12
        com = geometry.transform_points(T, box.center_mass[None])[0]
        np.testing.assert_allclose(com[:2], 0, atol=1e-12)
    # The most probable pose lies on the largest face (0.05 x 0.09): the short axis is vertical.
    best = transforms[np.argmax(probs)]
    assert abs(abs((best[:3, :3] @ [1, 0, 0])[2]) - 1) < 1e-9


def test_the_two_sensors_differ_where_their_physics_differ_on_the_same_scene():
    # One rendered scene seen straight down from 1.45 m: three towers whose tops face the camera
    # at 0.45, 0.75 and 1.0 m, and the table at 1.45 m. Both sensor models observe the same
    # clean depth. Known answers on the interior of each face: RealSense (stereo) error std is
    # z^2 s / (f B) (disparity noise), Kinect (ToF) error std a + b z (nearly constant). They are
    # equal where z^2 s / (f B) = a + b z: at z* = 1.0 m with the configured values; nearer the
    # RealSense is the more precise sensor, farther the Kinect.
    from scipy import ndimage
    cfg = tiny_config()
    rc, kc = cfg.realsense, cfg.kinect
    cam_h = 1.45
    towers = [(0.0, 1.0, 0.2), (0.32, 0.7, 0.2), (-0.32, 0.45, 0.26)]  # (x, height, side)
    meshes = [trimesh.creation.box(extents=(s, s, h)) for _, h, s in towers]
    poses = np.stack([geometry.make_transform(np.eye(3), np.array([x, 0.0, h / 2])) for x, h, _ in towers])
    r = render.SceneRenderer(meshes, poses, np.arange(3), table_size_m=4.0)
    T = geometry.look_at([0.0, -0.001, cam_h], [0.0, 0.0, 0.0])
    out = r.render(T, K_TINY, H, W)
    z = out["depth_m"]
    rs = sensors.observe_depth("realsense", out, r, T, np.random.default_rng(0), rc)
    kn = sensors.observe_depth("kinect", out, r, T, np.random.default_rng(1), kc)
    zs = np.array([cam_h - h for _, h, _ in towers] + [cam_h])   # 0.45, 0.75, 1.0, 1.45
    labels = [1, 2, 3, 0]
    rs_std, kn_std = [], []
    for lab, zt in zip(labels, zs):
        face = ndimage.binary_erosion(out["label"] == lab, iterations=5) & (np.abs(z - zt) < 1e-4)
        for obs, acc in ((rs, rs_std), (kn, kn_std)):
            ok = face & (obs > 0)
            assert ok.sum() > 200
            acc.append(np.std(obs[ok] - z[ok]))
    rs_std, kn_std = np.array(rs_std), np.array(kn_std)
    fb = rc.focal_px * rc.baseline_m
    np.testing.assert_allclose(rs_std, zs ** 2 * rc.subpixel_rms_px / fb, rtol=0.12)
    np.testing.assert_allclose(kn_std, kc.noise_std_m + kc.noise_std_per_m * zs, rtol=0.1)
    # Between the sensors: the RealSense error grows 10x from 0.45 to 1.45 m ((1.45 / 0.45)^2),
    # the Kinect's by 1.2x; log-log slopes 2 and ~0.
    assert np.polyfit(np.log(zs), np.log(rs_std), 1)[0] == pytest.approx(2.0, abs=0.15)
    assert abs(np.polyfit(np.log(zs), np.log(kn_std), 1)[0]) < 0.3
    assert rs_std[3] / rs_std[0] == pytest.approx((zs[3] / zs[0]) ** 2, rel=0.15)
    assert kn_std[3] / kn_std[0] < 1.4
    # The crossing: z* from the configured constants, and the measured ratios around it.
    a, b, q = kc.noise_std_m, kc.noise_std_per_m, rc.subpixel_rms_px / fb
    z_star = (b + np.sqrt(b * b + 4 * q * a)) / (2 * q)
    assert z_star == pytest.approx(zs[2], abs=0.01)
    ratio = rs_std / kn_std
    assert ratio[0] < 0.3 and ratio[1] < 0.7 and ratio[2] == pytest.approx(1.0, abs=0.15) and ratio[3] > 1.6
