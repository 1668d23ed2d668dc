"""Grasp estimators on rendered views with known answers (issue 4).

The scenes are built directly with gsj.world.render.SceneRenderer (a box, or a box and a
cylinder, on the table) and seen from one camera; the ground truth comes from
gsj.labels.evaluate.evaluate_view_grasps on the exact meshes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from gsj import configlib, geometry
from gsj.errors import GsjError
from gsj.estimators import available_estimators, default_config, make_estimator
from gsj.grasps import array as ga
from gsj.labels.evaluate import evaluate_view_grasps
from gsj.labels.overconfidence import label_overconfidence
from gsj.graspnet import View
from gsj.world.render import SceneRenderer
from gsj.world.sensors import kinect_depth

REPO = Path(__file__).resolve().parents[1]
BOX = (0.05, 0.07, 0.06)   # extents (m): the gripper (max 0.1 m) fits across x and y
BOX_ID, CYL_ID = 3, 8
K_HALF = geometry.scale_intrinsics(geometry.intrinsics(631.55, 631.21, 638.43, 366.50), 0.5)
H, W = 360, 640


def _box_pose(yaw=0.3):
    return geometry.make_transform(geometry.rot_z(yaw), np.array([0.0, 0.0, BOX[2] / 2]))


def render_view(meshes: dict, T_table_obj: dict, eye=(0.12, -0.05, 0.48), target=(0.0, 0.0, 0.03),
                noise_seed: int | None = None):
    """(View, rendered dict): the objects on the table seen from eye (table frame)."""
    ids = sorted(meshes)
    T_table_cam = geometry.look_at(np.array(eye), np.array(target))
    r = SceneRenderer([meshes[i] for i in ids], np.stack([T_table_obj[i] for i in ids]), np.array(ids))
    out = r.render(T_table_cam, K_HALF, H, W)
    depth = out["depth_m"]
    if noise_seed is not None:
        kcfg = configlib.load_config(f"{REPO / 'configs' / 'world.py'}:quick").kinect
        depth = kinect_depth(out["depth_m"], np.random.default_rng(noise_seed), kcfg,
                             cos_incidence=out["cos_incidence"], albedo=out["albedo"])
    poses = np.stack([geometry.invert(T_table_cam) @ T_table_obj[i] for i in ids])
    view = View(root=Path("."), scene=0, camera="kinect", view=0, depth_m=depth.astype(np.float32),
                depth_clean_m=out["depth_m"], label=out["label"].astype(np.int32), K=K_HALF,
                object_ids=np.array(ids, np.int64), poses=poses, camera_pose=np.eye(4),
                cam0_wrt_table=T_table_cam)
    return view, out


@pytest.fixture(scope="module")
def box_scene():
    box = trimesh.creation.box(extents=BOX)
    meshes, poses = {BOX_ID: box}, {BOX_ID: _box_pose()}
    clean, _ = render_view(meshes, poses)
    noisy, _ = render_view(meshes, poses, noise_seed=5)
    return meshes, clean, noisy


@pytest.fixture(scope="module")
def estimator():
    return make_estimator("antipodal", default_config("antipodal"))


@pytest.fixture(scope="module")
def fast_estimator():
    return make_estimator("antipodal", default_config("fast"))


@pytest.fixture(scope="module")
def clean_grasps(box_scene, estimator):
    meshes, clean, _ = box_scene
    g = estimator(clean, np.random.default_rng(0))
    return g, evaluate_view_grasps(g, clean, meshes, return_contacts=True)


def test_clean_box_top_grasps_close_on_opposite_parallel_faces(box_scene, clean_grasps):
    meshes, view, _ = box_scene
    g, gt = clean_grasps
    assert len(g) >= 10
    top = slice(0, 10)
    # The ground-truth jaw contacts lie on two opposite faces of the box: antiparallel face
    # normals, both along one horizontal box axis (x or y), never the top/bottom (z).
    n1, n2 = gt["n1"][top].astype(np.float64), gt["n2"][top].astype(np.float64)
    assert np.all(gt["contact_found"][top])
    R_cam_box = view.poses[0][:3, :3]
    n1_box, n2_box = n1 @ R_cam_box, n2 @ R_cam_box
    axis1 = np.argmax(np.abs(n1_box), axis=1)
    opposite = (np.einsum("nd,nd->n", n1, n2) < -0.999) & (axis1 == np.argmax(np.abs(n2_box), axis=1))
    assert opposite.sum() >= 8, (n1_box, n2_box)
    assert np.all(axis1[opposite] != 2)
    # The closing axis is within 20 degrees of that face normal.
    y_box = ga.grasp_rotations(g[top])[:, :, 1] @ R_cam_box
    cos = np.abs(y_box[np.arange(10), axis1])
    assert np.all(cos[opposite] > np.cos(np.deg2rad(20)))
    # Ground-truth ladder score <= 0.4 (force closure at mu 0.4, no collision) for most.
    lad = gt["min_friction_ladder"][top]
    assert ((lad > 0) & (lad <= 0.4)).sum() >= 7, lad
    assert not gt["collision"][top].any() and not gt["empty"][top].any()
    # Widths: the face distance plus the configured margin (1 cm), well inside the gripper.
    face = np.asarray(BOX)[axis1[opposite]]
    assert np.allclose(g[top][opposite, ga.WIDTH], face + 0.01, atol=0.006)


@pytest.mark.parametrize("yaw,eye", [(2.0, (0.0, -0.3, 0.3)), (0.7, (-0.25, 0.1, 0.35))])
def test_clean_box_oblique_views_top_grasps_pass_ground_truth(estimator, yaw, eye):
    # Seen from 45 and 50 degrees elevation: the far faces are hidden, yet the top grasps
    # (hidden sides extruded from the silhouette) pass the ground truth at mu <= 0.4.
    box = trimesh.creation.box(extents=BOX)
    view, _ = render_view({BOX_ID: box}, {BOX_ID: _box_pose(yaw)}, eye=eye)
    g = estimator(view, np.random.default_rng(0))
    lad = evaluate_view_grasps(g, view, {BOX_ID: box})["min_friction_ladder"][:10]
    assert len(lad) == 10 and ((lad > 0) & (lad <= 0.4)).sum() >= 8, lad


def test_noisy_box_estimated_scores_differ_from_ground_truth(box_scene, estimator):
    meshes, _, noisy = box_scene
    g = estimator(noisy, np.random.default_rng(0))
    gt = evaluate_view_grasps(g, noisy, meshes)
    est = g[:, ga.SCORE]
    assert len(g) >= 10
    # Overconfident grasps (est > 0.4 but the GT needs mu > 0.4, or collides / is empty):
    # the phenomenon the supervisor learns.
    lab = label_overconfidence(est, gt["min_friction_ladder"], gt["collision"], gt["empty"])
    assert (lab == 1).sum() >= 3 and np.mean(lab[lab >= 0] == 1) >= 0.2
    # The estimated antipodality is not the GT's: same formula, GT friction vs estimated.
    mu_gt = gt["min_friction"].astype(np.float64)
    a_gt = np.where(gt["collision"] | gt["empty"], 0.0, np.clip(1.0 - mu_gt, 0.0, 1.0))
    assert np.mean(np.abs(est - a_gt)) > 0.05
    assert np.any((est > 0.6) & (a_gt < 0.3))


def test_noisy_depth_tilts_estimated_normals(box_scene):
    # The mechanism: on the clean rendering, PCA normals on the box faces are exact (known
    # answer: the rendered face normals); Kinect noise tilts them by degrees.
    from gsj.estimators.normals import estimate_normals
    box = trimesh.creation.box(extents=BOX)
    errs = []
    for seed in (None, 5):
        view, out = render_view({BOX_ID: box}, {BOX_ID: _box_pose()}, noise_seed=seed)
        rows, cols = np.nonzero((view.label > 0) & (view.depth_m > 0))
        nr = estimate_normals(view.depth_m, view.K, view.label, rows, cols, radius_px=3)
        interior = ~nr["contour"] & (nr["support"] == 49)  # full window on one face
        cos = np.abs(np.einsum("nd,nd->n", nr["normals"], out["normal_cam"][rows, cols]))
        errs.append(np.degrees(np.arccos(np.clip(cos[interior], 0, 1))))
    clean, noisy = errs
    assert np.median(clean) < 0.5
    assert np.median(noisy) > 3.0


def test_scores_ids_and_layout(box_scene, clean_grasps):
    _, view, noisy = box_scene
    g, _ = clean_grasps
    ga.validate_grasps(g, max_width=0.1)
    assert g.dtype == np.float32 and g.shape[1] == 17
    s = g[:, ga.SCORE]
    assert np.all((s >= 0) & (s <= 1)) and s.max() > 0.5
    assert np.all(np.diff(s) <= 0)  # descending score
    assert np.all(ga.grasp_object_ids(g) == BOX_ID)
    assert np.allclose(g[:, ga.HEIGHT], 0.02)
    assert np.all(np.min(np.abs(g[:, ga.DEPTH, None] - np.array([0.01, 0.02, 0.03, 0.04])), axis=1) < 1e-6)
    # Every grasp point lies near the observed box (within its half diagonal + the depth).
    pts = geometry.backproject(view.depth_m, view.K)[view.label == BOX_ID + 1]
    d = np.min(np.linalg.norm(ga.grasp_translations(g)[:, None] - pts[None, ::7], axis=2), axis=1)
    assert np.all(d < 0.05)


def test_same_seed_same_grasps(box_scene, fast_estimator):
    _, _, noisy = box_scene
    a = fast_estimator(noisy, np.random.default_rng(7))
    b = fast_estimator(noisy, np.random.default_rng(7))
    c = fast_estimator(noisy, np.random.default_rng(8))
    assert np.array_equal(a, b)
    assert not (a.shape == c.shape and np.array_equal(a, c))


def test_occluded_or_unsegmented_objects_get_no_grasps(fast_estimator):
    estimator = fast_estimator
    box = trimesh.creation.box(extents=BOX)
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=48)
    meshes = {BOX_ID: box, CYL_ID: cyl}
    poses = {BOX_ID: _box_pose(), CYL_ID: geometry.make_transform(np.eye(3), [0.1, 0.08, 0.04])}
    view, _ = render_view(meshes, poses, eye=(0.0, -0.05, 0.5), target=(0.05, 0.04, 0.03))
    g = estimator(view, np.random.default_rng(0))
    assert set(ga.grasp_object_ids(g).tolist()) == {BOX_ID, CYL_ID}
    # The cylinder's segment removed (fully occluded / not segmented): only box grasps remain.
    label = view.label.copy()
    label[label == CYL_ID + 1] = 0
    g2 = estimator(_replace(view, label=label), np.random.default_rng(0))
    assert len(g2) > 0 and set(ga.grasp_object_ids(g2).tolist()) == {BOX_ID}
    # Its depth pixels gone as well (a hole where an occluder's depth was not read).
    depth = view.depth_m.copy()
    depth[view.label == CYL_ID + 1] = 0
    g3 = estimator(_replace(view, depth_m=depth), np.random.default_rng(0))
    assert set(ga.grasp_object_ids(g3).tolist()) == {BOX_ID}
    # Only a sliver of the cylinder visible (fewer than min_object_points pixels): none for it.
    keep = np.flatnonzero((view.label == CYL_ID + 1).ravel())[:10]
    label = np.where(view.label == CYL_ID + 1, 0, view.label).ravel()
    label[keep] = CYL_ID + 1
    g4 = estimator(_replace(view, label=label.reshape(view.label.shape)), np.random.default_rng(0))
    assert CYL_ID not in set(ga.grasp_object_ids(g4).tolist())
    # Empty segmentation, and no depth at all: zero grasps, no error.
    for v in (_replace(view, label=np.zeros_like(view.label)),
              _replace(view, depth_m=np.zeros_like(view.depth_m))):
        e = estimator(v, np.random.default_rng(0))
        assert e.shape == (0, 17) and e.dtype == np.float32


def test_without_a_visible_table_contour_normals_fall_back_to_the_ray_model(box_scene, fast_estimator):
    # No background depth: no support plane to fit, so no extrusion and classical contour
    # normals (perpendicular to the viewing ray); still valid grasps on the box, no error.
    from gsj.estimators.antipodal import fit_support_plane
    meshes, view, _ = box_scene
    bare = _replace(view, depth_m=np.where(view.label > 0, view.depth_m, 0).astype(np.float32))
    assert fit_support_plane(bare.depth_m, bare.K, bare.label) is None
    assert fit_support_plane(view.depth_m, view.K, view.label) is not None
    g = fast_estimator(bare, np.random.default_rng(0))
    assert len(g) > 0 and np.all(ga.grasp_object_ids(g) == BOX_ID)
    ga.validate_grasps(g)
    # With the table seen, the hidden sides are modelled and the top grasps are better.
    good = []
    for v in (view, bare):
        g = fast_estimator(v, np.random.default_rng(0))
        lad = evaluate_view_grasps(g, v, meshes)["min_friction_ladder"][:10]
        good.append(((lad > 0) & (lad <= 0.4)).mean())
    assert good[0] > good[1]


def _replace(view, **kw):
    import dataclasses
    return dataclasses.replace(view, **kw)


def test_registry_and_config_errors(box_scene):
    assert {"antipodal", "file"} <= set(available_estimators())
    with pytest.raises(GsjError, match="unknown estimator 'nope'.*antipodal"):
        make_estimator("nope")
    cfg = default_config()
    cfg.unlock()
    cfg.antipodal.contour_model = "sphere"
    with pytest.raises(GsjError, match="contour_model"):
        make_estimator(None, cfg)(box_scene[1], np.random.default_rng(0))
    # A parent config holding the estimator as cfg.estimator selects by cfg.estimator.name.
    import ml_collections
    parent = ml_collections.ConfigDict(dict(estimator=default_config("file")))
    assert make_estimator(None, parent).__name__ == "file_estimator"


# ------------------------------------------------------------------------------- file estimator
def _file_cfg(tmp_path, **kw):
    cfg = default_config("file")
    cfg.unlock()
    cfg.file.grasp_dir = str(tmp_path)
    for k, v in kw.items():
        cfg.file[k] = v
    return cfg


def test_file_estimator_round_trip(tmp_path, box_scene, clean_grasps):
    _, view, _ = box_scene
    g, _ = clean_grasps
    path = tmp_path / "scene_0000" / "kinect" / "0000.npy"
    path.parent.mkdir(parents=True)
    ga.save_grasps(path, g)
    est = make_estimator(None, _file_cfg(tmp_path, object_id="keep"))
    assert np.array_equal(est(view, np.random.default_rng(0)), g)
    # Unknown ids (-1) are filled from the label image at the grasp point's pixel.
    h = g.copy()
    h[:, ga.OBJECT_ID] = -1
    ga.save_grasps(path, h)
    got = make_estimator(None, _file_cfg(tmp_path))(view, None)
    uv, _ = geometry.project(ga.grasp_translations(h), view.K)
    rc = np.rint(uv).astype(int)
    expect = view.label[rc[:, 1], rc[:, 0]] - 1
    assert np.array_equal(ga.grasp_object_ids(got), expect)
    assert (expect == BOX_ID).mean() > 0.5
    # A grasp far outside the image gets -1 under 'segmentation'.
    h[0, ga.TRANSLATION] = [5.0, 0.0, 0.1]
    ga.save_grasps(path, h)
    got = make_estimator(None, _file_cfg(tmp_path, object_id="segmentation"))(view, None)
    assert got[0, ga.OBJECT_ID] == -1


def test_file_estimator_errors(tmp_path, box_scene, clean_grasps):
    _, view, _ = box_scene
    g, _ = clean_grasps
    with pytest.raises(GsjError, match="scene_0000/kinect/0000.npy does not exist"):
        make_estimator(None, _file_cfg(tmp_path))(view, None)
    with pytest.raises(GsjError, match="grasp_dir is empty"):
        make_estimator(None, default_config("file"))(view, None)
    path = tmp_path / "scene_0000" / "kinect" / "0000.npy"
    path.parent.mkdir(parents=True)
    bad = g.copy()
    bad[:3, ga.SCORE] = 1.7
    np.save(path, bad)
    with pytest.raises(GsjError, match="3 grasp scores outside"):
        make_estimator(None, _file_cfg(tmp_path))(view, None)
    got = make_estimator(None, _file_cfg(tmp_path, scores="clip"))(view, None)
    assert np.all(got[:3, ga.SCORE] == 1.0)
    np.save(path, g[:, :16])
    with pytest.raises(GsjError, match=r"expected \(N, 17\)"):
        make_estimator(None, _file_cfg(tmp_path))(view, None)
    np.save(path, np.zeros((0, 17), np.float32))
    assert make_estimator(None, _file_cfg(tmp_path))(view, None).shape == (0, 17)


# ----------------------------------------------------------------------------- score formula

def _box_cloud(half=(0.02, 0.025), height=0.04, step=0.001):
    """Top face (seeds) and the four sides of an axis-aligned box on z = 0, with their exact normals.

    The grids are offset from each other by fractions of a step, so that no side point lies
    exactly on a tube boundary of a grasp seeded on the top face (no float32/float64 ties).
    """
    ax, ay = half
    gx, gy = np.arange(-ax + 0.47 * step, ax, step), np.arange(-ay + 0.53 * step, ay, step)
    sx, sy = np.arange(-ax + 0.21 * step, ax, step), np.arange(-ay + 0.29 * step, ay, step)
    gz = np.arange(0.37 * step, height, step)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    top = np.stack([X.ravel(), Y.ravel(), np.full(X.size, height)], 1)
    sides, normals = [], []
    for sign in (-1.0, 1.0):
        Yv, Z = np.meshgrid(sy, gz, indexing="ij")
        sides.append(np.stack([np.full(Yv.size, sign * ax), Yv.ravel(), Z.ravel()], 1))
        normals.append(np.tile([sign, 0.0, 0.0], (Yv.size, 1)))
        Xv, Z = np.meshgrid(sx, gz, indexing="ij")
        sides.append(np.stack([Xv.ravel(), np.full(Xv.size, sign * ay), Z.ravel()], 1))
        normals.append(np.tile([0.0, sign, 0.0], (Xv.size, 1)))
    return top, np.tile([0.0, 0.0, 1.0], (len(top), 1)), np.concatenate(sides), np.concatenate(normals)


def test_antipodality_is_the_friction_formula_on_the_contacts_and_true_normals():
    # A box cloud with exact face normals, grasps approaching straight down from seeds on the top
    # face at the in-plane angles k * 15 deg. Known answers, recomputed here by brute force:
    # the jaw contacts are the extreme points along the closing axis y inside the fingertip tube
    # (|x - depth| < tube, |z| < tube); mu_est = max(tan of the angle between each contact normal
    # and the contact line, tan of the widest angle between a patch normal and y); the
    # antipodality is clip(1 - mu_est / mu_max, 0, 1). On a flat face every patch normal is the
    # face normal, so the patch term is exactly tan(theta), theta the angle between y and it.
    from gsj.estimators.antipodal import object_candidates
    from gsj.grasps.gripper import gripper_from_config
    cfg = default_config("antipodal")
    a = cfg.antipodal
    a.num_seeds, a.mu_max = 12, 1.2
    top, top_n, sides, side_n = _box_cloud()
    gripper = gripper_from_config(None)
    cand = object_candidates(np.random.default_rng(1), top, top_n, np.array([[0.0, 0.0, 1.0]]), gripper, a,
                             extra_points=sides, extra_normals=side_n)
    pts, nrm = np.concatenate([top, sides]), np.concatenate([top_n, side_n])
    n = len(cand["antipodality"])
    assert n >= 100
    tube = min(a.jaw_tube_m, gripper.height / 2)
    want, mu_patch, theta, faces = np.empty(n), np.empty(n), np.empty(n), np.zeros(n, bool)
    for i in range(n):  # the independent (slow, obvious) recomputation, one candidate at a time
        R, c, d = cand["rotation"][i], cand["translation"][i], cand["depth"][i]
        loc = (pts - c) @ R
        idx = np.flatnonzero((np.abs(loc[:, 0] - d) < tube) & (np.abs(loc[:, 2]) < tube))
        y = loc[idx, 1]
        i1, i2 = idx[np.argmin(y)], idx[np.argmax(y)]
        line = (pts[i2] - pts[i1]) / np.linalg.norm(pts[i2] - pts[i1])
        tan = lambda cos: np.sqrt(1 - min(cos, 1.0) ** 2) / cos if cos > 0 else np.inf  # noqa: E731
        mu_c = max(tan(abs(nrm[i1] @ line)), tan(abs(nrm[i2] @ line)))
        patch1 = idx[y <= y.min() + a.contact_tol_m]
        patch2 = idx[y >= y.max() - a.contact_tol_m]
        cos_patch = min((-nrm[patch1] @ R[:, 1]).min(), (nrm[patch2] @ R[:, 1]).min())
        mu_patch[i] = tan(cos_patch)
        want[i] = np.clip(1 - max(mu_c, mu_patch[i]) / a.mu_max, 0, 1)
        theta[i] = np.arccos(min(1.0, abs(nrm[i1] @ R[:, 1])))
        # Both patches on one face each, opposite faces (not at an edge of the box).
        faces[i] = (nrm[i1] @ nrm[i2] == -1) and bool(np.all(nrm[patch1] == nrm[i1])) and \
            bool(np.all(nrm[patch2] == nrm[i2]))
    np.testing.assert_allclose(cand["antipodality"], want, atol=1e-5)
    # Across two opposite faces the patch term is tan(theta) exactly, theta one of the in-plane
    # angles k * 15 deg, and the score is at most 1 - tan(theta) / mu_max.
    assert faces.sum() >= 50
    np.testing.assert_allclose(mu_patch[faces], np.tan(theta[faces]), atol=1e-6)
    k = theta[faces] / np.deg2rad(15)
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)
    assert {0, 1, 2} <= set(np.round(k).astype(int).tolist())  # several angles, several answers
    assert np.all(cand["antipodality"][faces] <= 1 - np.tan(theta[faces]) / a.mu_max + 1e-6)
    assert np.ptp(cand["antipodality"][faces]) > 0.3


def test_estimated_score_is_antipodality_times_the_support_of_the_points_between_the_fingers(box_scene):
    # The estimator's final score on the clean rendered box: score = a * min(1, inner / support_full)
    # ** support_power, with inner the observed scene points between the fingers. Two runs with
    # the same seed draw the same candidates: one with support_power = 0 (score = a), one with
    # support_full = 2000 (a support well below 1 that differs between grasps); inner is counted
    # here on the observed cloud (the 'ray' contour model adds no hidden points to it).
    from gsj.estimators.antipodal import observed_scene_points
    from gsj.grasps.gripper import gripper_from_config
    from gsj.labels.collision import points_in_gripper
    _, view, _ = box_scene
    runs = []
    for power, full in ((0.0, 30), (0.5, 2000)):
        cfg = default_config("fast")
        cfg.antipodal.contour_model = "ray"
        cfg.antipodal.support_power, cfg.antipodal.support_full = power, full
        cfg.antipodal.max_per_view = cfg.antipodal.max_per_object = 1000
        cfg.antipodal.min_score = 1e-6
        runs.append(make_estimator("antipodal", cfg)(view, np.random.default_rng(0)))
    g_a, g_s = runs
    key = {row[1:].tobytes(): row[0] for row in g_a}
    both = np.array([row[1:].tobytes() in key for row in g_s])
    assert both.sum() >= 10
    g = g_s[both]
    a = np.array([key[row[1:].tobytes()] for row in g])
    scene = observed_scene_points(view.depth_m.astype(np.float64), view.K, cfg.antipodal.scene_voxel_m)
    chk = points_in_gripper(g, scene, gripper_from_config(None))
    assert not chk["collision"].any()
    support = np.minimum(1.0, chk["inner_count"] / 2000.0) ** 0.5
    assert np.ptp(support) > 0.05 and support.max() < 1
    np.testing.assert_allclose(g[:, ga.SCORE], a * support, rtol=1e-5, atol=1e-7)
