"""Contact-GraspNet training targets (gsj.estimators.contact_graspnet.targets) against known answers:
a hand-made label file on a box of known size (contacts, baseline, approach, width, pose written
out by hand), the full GraspNet grid on a generated box against independent slab intersections,
point_targets against a brute-force distance matrix, missing labels named."""

from __future__ import annotations

import collections
import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gsj import graspnet
from gsj.errors import GsjError
from gsj.estimators.contact_graspnet import targets

# the labelled box world is built once per worker: keep its tests on one worker
pytestmark = pytest.mark.xdist_group("cgn_targets")


@pytest.fixture(scope="module")
def box_world(tmp_path_factory):
    """1 scene x 2 views x 2 cameras of one generated box, labelled on the full 300 x 12 x 4 grid."""
    from world_fixtures import labelled_box_world
    return labelled_box_world(tmp_path_factory)


# ------------------------------------------------------------------ a hand-made label file
EXT = np.array([0.05, 0.04, 0.06])  # the box we put in: x, y, z extents (m), centred


def _hand_world(box_world, tmp_path):
    """The box world with models/000 replaced by a 0.05 x 0.04 x 0.06 box and hand-written labels:
    1 view (approach -x in the model frame), 2 angles (closing along -y, then +z), 4 depths."""
    import trimesh

    from gsj.graspnet import collision_label_path, encode_npz, grasp_label_path

    root = tmp_path / "w"
    shutil.copytree(box_world, root)
    shutil.rmtree(root / "grasp_label")
    graspnet.model_path(root, 0).write_bytes(
        graspnet.encode_ply(trimesh.creation.box(extents=EXT)))
    points = np.array([[0.025, 0.0, 0.0], [0.025, 0.01, -0.01]], np.float32)   # both on the +x face
    scores = np.full((2, 1, 2, 4), -1.0, np.float32)
    scores[0, 0, 0, 0] = 0.1    # good
    scores[0, 0, 0, 1] = 0.4    # good: 0.4 <= mu 0.4 in float32, as graspnetAPI compares
    scores[0, 0, 0, 2] = 0.5    # fails at mu 0.4
    scores[0, 0, 1, 0] = 0.2    # force closure, but collides (below)
    scores[0, 0, 1, 1] = 0.3    # good
    scores[1, 0, 0, 3] = 0.2    # good
    offsets = np.zeros((2, 1, 2, 4, 3), np.float32)
    offsets[..., 0] = np.array([0.0, np.pi / 2], np.float32)[None, None, :, None]
    offsets[..., 1] = np.array([0.01, 0.02, 0.03, 0.04], np.float32)
    offsets[..., 2] = 0.05
    grasp_label_path(root, 0).parent.mkdir(parents=True, exist_ok=True)
    grasp_label_path(root, 0).write_bytes(encode_npz(dict(points=points, offsets=offsets, scores=scores)))
    coll = np.zeros((2, 1, 2, 4), bool)
    coll[0, 0, 1, 0] = True
    collision_label_path(root, 0).write_bytes(encode_npz({"arr_0": coll}))
    return root


# The good grasps worked out by hand in the model frame (row 2k = jaw 1, which starts at -y of
# the grasp frame; angle 0: y = (0, -1, 0), angle pi/2: y = (0, 0, 1); approach x = (-1, 0, 0);
# fingertip centre = point + depth * approach; jaws close on the faces y = +-0.02 or z = -+0.03).
HAND = [  # (contact 1, contact 2, baseline of row 2k, width)
    ((0.015, 0.02, 0.0), (0.015, -0.02, 0.0), (0, -1, 0), 0.04),      # point 0, angle 0, depth 0.01
    ((0.005, 0.02, 0.0), (0.005, -0.02, 0.0), (0, -1, 0), 0.04),      # point 0, angle 0, depth 0.02
    ((0.005, 0.0, -0.03), (0.005, 0.0, 0.03), (0, 0, 1), 0.06),       # point 0, angle pi/2, depth 0.02
    ((-0.015, 0.02, -0.01), (-0.015, -0.02, -0.01), (0, -1, 0), 0.04),  # point 1, angle 0, depth 0.04
]


def test_hand_made_box_labels_give_the_hand_computed_contacts_baseline_approach_width_pose(box_world, tmp_path):
    root = _hand_world(box_world, tmp_path)
    view = graspnet.load_view(root, 0, "kinect", 1)
    T = view.poses[0]
    gt = targets.gt_grasps(root, 0, "kinect", 1, mu=0.4)
    assert len(gt["width"]) == 8
    rows = []
    for c1, c2, b, w in HAND:
        rows += [(c1, b, w, c1), (c2, tuple(-np.array(b)), w, c2)]
    for r, (c, b, w, _) in enumerate(rows):
        c, b = np.array(c, float), np.array(b, float)
        a = np.array([-1.0, 0, 0])
        np.testing.assert_allclose(gt["contacts"][r], T[:3, :3] @ c + T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(gt["baseline"][r], T[:3, :3] @ b, atol=1e-6)
        np.testing.assert_allclose(gt["approach"][r], T[:3, :3] @ a, atol=1e-6)
        assert gt["width"][r] == pytest.approx(w, abs=1e-6)
        # cgn's pose, by hand: columns b, a x b, a; t = c + w/2 b - 0.1034 a
        P = np.eye(4)
        P[:3, 0], P[:3, 1], P[:3, 2] = b, np.cross(a, b), a
        P[:3, 3] = c + w / 2 * b - 0.1034 * a
        np.testing.assert_allclose(gt["poses"][r], T @ P, atol=1e-6)
    assert (gt["object_id"] == 0).all()
    np.testing.assert_allclose(gt["score"], np.repeat([0.1, 0.4, 0.3, 0.2], 2).astype(np.float32))
    # mu 0.2 keeps the grasps at 0.1 and 0.2 only
    gt2 = targets.gt_grasps(root, 0, "kinect", 1, mu=0.2)
    np.testing.assert_allclose(gt2["contacts"], gt["contacts"][[0, 1, 6, 7]], atol=1e-7)
    # max_grasps caps the rows; pairs stay together
    gt3 = targets.gt_grasps(root, 0, "kinect", 1, max_grasps=5, seed=1)
    assert len(gt3["width"]) == 4
    np.testing.assert_allclose(gt3["contacts"][0::2] + gt3["width"][0::2, None] * gt3["baseline"][0::2],
                               gt3["contacts"][1::2], atol=1e-6)


def test_view_example_labels_exactly_the_points_within_the_radius_of_its_rows(box_world):
    from scipy.spatial import cKDTree

    full = targets.gt_grasps(box_world, 0, "realsense", 0)
    n_rows = len(full["width"])
    assert 2000 < n_rows < 16000  # the label rows are every good grasp of this box (cgn: up to 16,000)
    cfg = dict(num_points=3000, max_grasps=400, radius=0.005, depth="clean")
    ex = targets.view_example(box_world, 0, "realsense", 0, cfg, np.random.default_rng(3))
    assert ex["points"].shape == (3000, 3) and ex["points"].dtype == np.float32
    assert ex["gt_poses"].shape == (400, 4, 4) and ex["gt_width"].shape == (400,)
    assert ex["gt_valid"].all()
    # the padded rows are 200 of the view's good grasps, pairs kept together
    d, j = cKDTree(full["contacts"]).query(ex["gt_contacts"])
    assert d.max() < 1e-7
    np.testing.assert_allclose(ex["gt_poses"], full["poses"][j], atol=1e-6)
    assert (j[0::2] % 2 == 0).all() and (j[1::2] == j[0::2] + 1).all()
    # brute force over all rows: contact iff the nearest is nearer than 5 mm, its targets
    d2 = ((ex["points"][:, None, :].astype(float) - full["contacts"][None].astype(float)) ** 2).sum(-1)
    hit = d2.min(1) < 0.005 ** 2
    np.testing.assert_array_equal(ex["contact"], hit.astype(np.float32))
    assert 10 < hit.sum() < 3000
    near = d2.argmin(1)[hit]
    for k in ("width", "baseline", "approach"):
        np.testing.assert_array_equal(ex[k][hit], full[k][near])
        assert not ex[k][~hit].any()
    # label_rows draws the label rows: then they are the padded ones
    few = targets.view_example(box_world, 0, "realsense", 0, dict(cfg, label_rows=400), np.random.default_rng(3))
    d2 = ((few["points"][:, None, :].astype(float) - few["gt_contacts"][None].astype(float)) ** 2).sum(-1)
    np.testing.assert_array_equal(few["contact"], (d2.min(1) < 0.005 ** 2).astype(np.float32))
    assert few["contact"].sum() < ex["contact"].sum()
    # the observed cloud is the view's clean depth, camera frame
    view = graspnet.load_view(box_world, 0, "realsense", 0)
    cloud = graspnet.observed_points(view, clean=True)
    assert cKDTree(cloud).query(ex["points"])[0].max() == 0
    # the same rng gives the same example; padding is identity / zero / invalid
    again = targets.view_example(box_world, 0, "realsense", 0, cfg, np.random.default_rng(3))
    for k in ex:
        np.testing.assert_array_equal(ex[k], again[k])
    small = targets.view_example(box_world, 0, "realsense", 0, dict(cfg, max_grasps=n_rows + 6), 0)
    assert small["gt_valid"].sum() == n_rows
    np.testing.assert_array_equal(small["gt_poses"][-6:], np.broadcast_to(np.eye(4), (6, 4, 4)))


# ------------------------------------------------------------- the full grid on a generated box
def _slab(c, d, half):
    """Entry / exit parameters of the lines c + s d (unit d) through the box |x_i| <= half_i."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - c) / d
        t2 = (half - c) / d
    lo = np.where(np.abs(d) > 1e-12, np.minimum(t1, t2), -np.inf).max(1)
    hi = np.where(np.abs(d) > 1e-12, np.maximum(t1, t2), np.inf).min(1)
    return lo, hi


def test_every_good_grid_grasp_of_a_box_has_its_slab_contacts(box_world):
    from gsj.graspnet import read_grasp_label

    mesh = graspnet.load_meshes(box_world, [0])[0]
    half = mesh.extents / 2
    view = graspnet.load_view(box_world, 0, "kinect", 0)
    T = view.poses[0]
    gt = targets.gt_grasps(box_world, 0, "kinect", 0)
    _, _, s = read_grasp_label(box_world, 0)
    coll = np.load(box_world / "collision_label" / "scene_0000" / "collision_labels.npz")["arr_0"]
    n_good = int(((s <= np.float32(0.4)) & (s > 0) & ~coll).sum())
    assert n_good > 200 and len(gt["width"]) == 2 * n_good
    # back to the model frame
    R, t = T[:3, :3], T[:3, 3]
    c = (gt["contacts"].astype(float) - t) @ R
    b = gt["baseline"].astype(float) @ R
    a = gt["approach"].astype(float) @ R
    # each row's contact is where its line enters the box along its baseline, and the other
    # jaw's contact is where it leaves: width = the chord (the box grown by 2 um: a few grasps
    # close along an edge, their line in a face plane, float32 contacts 1e-8 m outside it)
    lo, hi = _slab(c, b, half + 2e-6)
    np.testing.assert_allclose(lo, 0.0, atol=1e-5)
    np.testing.assert_allclose(hi, gt["width"], atol=1e-5)
    np.testing.assert_allclose(c[1::2], c[0::2] + gt["width"][0::2, None] * b[0::2], atol=1e-6)
    np.testing.assert_allclose(b[1::2], -b[0::2], atol=1e-7)
    np.testing.assert_allclose(a[1::2], a[0::2], atol=0)
    np.testing.assert_allclose(np.abs((a * b).sum(1)), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-6)
    on_face = np.abs(np.abs(c) - half).min(1)
    assert on_face.max() < 1e-6
    # each row is on its own grid cell's fingertip line t + depth x + s y, jaw 1 at s1 <= 0 <= s2
    g = gt["grasp"].astype(float)
    Rg = g[:, 4:13].reshape(-1, 3, 3)
    centre = g[:, 13:16] + g[:, 3:4] * Rg[:, :, 0]
    s = ((gt["contacts"] - centre) * Rg[:, :, 1]).sum(1)
    np.testing.assert_allclose(gt["contacts"], centre + s[:, None] * Rg[:, :, 1], atol=1e-6)
    assert (s[0::2] <= 1e-6).all() and (s[1::2] >= -1e-6).all()
    np.testing.assert_allclose(gt["approach"], Rg[:, :, 0], atol=1e-6)
    assert (g[:, 0] >= 1.1 - 0.4 - 1e-6).all() and (g[:, 16] == 0).all()
    P = gt["poses"].astype(float)
    RtR = P[:, :3, :3].transpose(0, 2, 1) @ P[:, :3, :3]
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(P[:, :3, :3]), 1.0, atol=1e-5)


# ------------------------------------------------------------------------- point_targets
def _brute(points, gt, radius, z_val=None):
    c = gt["contacts"].astype(float)
    keep = np.ones(len(c), bool) if z_val is None else gt["baseline"][:, 2] > z_val
    d2 = ((points[:, None, :] - c[None]) ** 2).sum(-1)
    d2[:, ~keep] = np.inf
    d2 = np.concatenate([d2, np.full((len(points), 1), np.inf)], 1)  # a far column: no rows -> none
    j = d2.argmin(1)
    hit = d2[np.arange(len(points)), j] < radius ** 2
    return hit, np.where(hit, j, -1)


@settings(max_examples=25)
@given(seed=st.integers(0, 2 ** 31 - 1), n=st.integers(0, 300), g=st.integers(0, 120),
       radius=st.floats(0.001, 0.02), z_val=st.sampled_from([None, -0.1, 0.3]))
def test_point_targets_follow_the_radius_rule_of_a_brute_force_distance_matrix(seed, n, g, radius, z_val):
    rng = np.random.default_rng(seed)
    b = rng.normal(size=(g, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    gt = dict(contacts=rng.uniform(0, 0.05, (g, 3)).astype(np.float32), baseline=b.astype(np.float32),
              approach=rng.normal(size=(g, 3)).astype(np.float32), width=rng.uniform(0, 0.08, g).astype(np.float32))
    points = rng.uniform(0, 0.05, (n, 3))
    out = targets.point_targets(points, gt, radius, z_val=z_val)
    hit, j = _brute(points, gt, radius, z_val)
    np.testing.assert_array_equal(out["contact"], hit.astype(np.float32))
    np.testing.assert_array_equal(out["gt_index"], j)
    for k in ("baseline", "approach", "width"):
        padded = np.concatenate([gt[k], np.zeros((1, *gt[k].shape[1:]), np.float32)])  # row -1: zeros
        np.testing.assert_array_equal(out[k], padded[j])


@settings(max_examples=25)
@given(seed=st.integers(0, 2 ** 31 - 1), n=st.integers(0, 200), g=st.integers(0, 120),
       radius=st.floats(0.001, 0.02))
def test_view_label_choice_takes_the_row_within_the_radius_best_aligned_with_the_camera_ray(seed, n, g, radius):
    """label_choice 'view': the same contacts as 'nearest' (the radius rule); the row is, of the
    32 nearest rows within the radius, the one whose approach has the largest dot product with the
    unit ray from the origin (the camera) to the point (brute force over a distance matrix)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(g, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    gt = dict(contacts=rng.uniform(0, 0.05, (g, 3)).astype(np.float32), baseline=rng.normal(size=(g, 3)).astype(np.float32),
              approach=a.astype(np.float32), width=rng.uniform(0, 0.08, g).astype(np.float32))
    points = rng.uniform(0.001, 0.05, (n, 3))
    out = targets.point_targets(points, gt, radius, choose="view")
    hit, _ = _brute(points, gt, radius)
    np.testing.assert_array_equal(out["contact"], hit.astype(np.float32))
    d2 = ((points[:, None, :] - gt["contacts"].astype(float)[None]) ** 2).sum(-1)
    ray = points / np.linalg.norm(points, axis=1, keepdims=True)
    for i in np.flatnonzero(hit):
        cand = np.argsort(d2[i])[:32]
        cand = cand[d2[i, cand] < radius ** 2]
        want = cand[np.argmax(gt["approach"][cand].astype(float) @ ray[i])]
        assert out["gt_index"][i] == want
        np.testing.assert_array_equal(out["approach"][i], gt["approach"][want])
        np.testing.assert_array_equal(out["width"][i], gt["width"][want])
    assert np.all(out["gt_index"][~hit] == -1)


def test_view_label_choice_by_hand():
    """Two good grasps at one contact 1 mm and 3 mm from a point on the camera's optical axis: cgn's
    'nearest' takes the 1 mm one (approach across the ray, +x); 'view' the 3 mm one (approach along
    the ray, +z). A point 6 mm from both: no contact in either."""
    gt = dict(contacts=np.array([[0.001, 0, 0.5], [0.003, 0, 0.5]], np.float32),
              baseline=np.array([[0, 1, 0], [0, 1, 0]], np.float32),
              approach=np.array([[1, 0, 0], [0, 0, 1]], np.float32), width=np.array([0.03, 0.05], np.float32))
    points = np.array([[0.0, 0, 0.5], [0.009, 0, 0.5]])
    near = targets.point_targets(points, gt, 0.005)
    view = targets.point_targets(points, gt, 0.005, choose="view")
    np.testing.assert_array_equal(near["gt_index"], [0, -1])
    np.testing.assert_array_equal(view["gt_index"], [1, -1])
    np.testing.assert_array_equal(view["approach"][0], [0, 0, 1])
    np.testing.assert_array_equal(view["width"], np.array([0.05, 0.0], np.float32))
    with pytest.raises(GsjError, match="label_choice='far'"):
        targets.point_targets(points, gt, 0.005, choose="far")


@settings(max_examples=25)
@given(seed=st.integers(0, 2 ** 31 - 1), n=st.integers(0, 300), frac=st.floats(0.0, 1.0),
       margin=st.sampled_from([0.0, 0.002, 0.01, 0.05]), extent=st.sampled_from([0.1, 1.0]))
def test_crop_near_objects_keeps_object_points_and_the_points_within_the_margin_of_one(seed, n, frac, margin,
                                                                                      extent):
    """Against the brute-force distance to every object point, in a 10 cm and a 1 m cloud."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(0, extent, (n, 3))
    ids = np.where(rng.uniform(size=n) < frac, rng.integers(0, 3, n), -1)
    got = targets.crop_near_objects(points, ids, margin)
    on = ids >= 0
    if margin <= 0 or not on.any():
        want = np.arange(n)
    else:
        d = np.sqrt(((points[:, None] - points[on][None]) ** 2).sum(-1)).min(1)
        want = np.flatnonzero(on | (d <= margin))
    np.testing.assert_array_equal(got, want)


def test_view_example_with_a_crop_sees_only_the_clutter(box_world):
    """data.crop_margin: every training point lies on the box or within the margin of a box point
    of the whole view; without it the table far from the box is in the cloud."""
    from scipy.spatial import cKDTree

    view = graspnet.load_view(box_world, 0, "kinect", 0)
    pts, ids = graspnet.observed_points(view, per_object=True)
    tree = cKDTree(pts[ids >= 0])
    cfg = dict(num_points=256, max_grasps=64)
    crop = targets.view_example(box_world, 0, "kinect", 0, dict(cfg, crop_margin=0.02), rng=0)
    full = targets.view_example(box_world, 0, "kinect", 0, cfg, rng=0)
    assert tree.query(crop["points"])[0].max() <= 0.02 + 1e-6
    assert tree.query(full["points"])[0].max() > 0.05
    assert (crop["point_object"] >= 0).mean() > (full["point_object"] >= 0).mean()


# ------------------------------------------------------------------------------ bad input
def test_missing_labels_of_an_object_or_a_scene_name_the_object_and_the_file(box_world, tmp_path):
    root = tmp_path / "w"
    shutil.copytree(box_world, root)
    (root / "grasp_label" / "000_labels.npz").unlink()
    targets._CACHE.clear()
    with pytest.raises(GsjError, match=r"000_labels\.npz: grasp labels of object 0 \(in scene 0\) are missing"):
        targets.gt_grasps(root, 0, "kinect", 0)
    with pytest.raises(GsjError, match="object 0"):
        targets.view_example(root, 0, "kinect", 0, dict(num_points=100, max_grasps=10), 0)
    shutil.copytree(box_world / "grasp_label", root / "grasp_label", dirs_exist_ok=True)
    (root / "collision_label" / "scene_0000" / "collision_labels.npz").unlink()
    with pytest.raises(GsjError, match=r"collision_labels\.npz: collision labels of scene 0 are missing"):
        targets.gt_grasps(root, 0, "kinect", 0)
    from gsj.graspnet import encode_npz  # a collision array of another grid: named, not broadcast

    (root / "collision_label" / "scene_0000" / "collision_labels.npz").write_bytes(
        encode_npz({"arr_0": np.zeros((1, 300, 12, 4), bool)}))
    with pytest.raises(GsjError, match=r"collision_labels\.npz: arr_0 \(object 0 of scene 0\) "
                                       r"has shape \(1, 300, 12, 4\)"):
        targets.gt_grasps(root, 0, "kinect", 0)
    (root / "collision_label" / "scene_0000" / "collision_labels.npz").write_bytes(encode_npz({}))
    with pytest.raises(GsjError, match=r"collision_labels\.npz: collision labels of scene 0 \(1 objects in its views\) "
                                       r"has no arr_0"):
        targets.gt_grasps(root, 0, "kinect", 0)


# ------------------------------------------------------------------ the round trip to graspnetAPI grasps
def test_label_grasps_rebuilt_at_the_trained_placement_stay_good(box_world):
    """A perfect prediction of the targets, placed as the estimator places a trained network's
    contacts (configs/cgn_train.py ``inference``), is the labelled grasp's fingertip line: the
    two contacts' midpoint lies on the label's line t + depth x + s y (the labeller closes the
    jaws along it), so tip offset 0 puts the rebuilt line there; GraspNet's deepest depth keeps
    the palm off the object. Under gsj's ground truth most rebuilt grasps of the box stay good
    (labelled: 94%), far more than at the imported Panda network's placement (tip 8.8 mm, 0.02 m)."""
    from gsj import configlib
    from gsj.estimators.contact_graspnet.estimator import place_grasps
    from gsj.grasps.array import make_grasps
    from gsj.labels import evaluate_view_grasps
    from world_fixtures import REPO

    view = graspnet.load_view(box_world, 0, "kinect", 0)
    meshes = graspnet.load_meshes(box_world, view.object_ids)
    gt = targets.gt_grasps(box_world, 0, "kinect", 0, mu=0.4)
    c, a, b, w = (np.asarray(gt[k], np.float64) for k in ("contacts", "approach", "baseline", "width"))
    g = np.asarray(gt["grasp"], np.float64)
    R_lab, t_lab, d_lab = g[:, 4:13].reshape(-1, 3, 3), g[:, 13:16], g[:, 3]
    mid = c + 0.5 * w[:, None] * b
    off = mid - (t_lab + d_lab[:, None] * R_lab[:, :, 0])          # from the label's fingertip centre
    along = np.einsum("ij,ij->i", off, R_lab[:, :, 1])[:, None] * R_lab[:, :, 1]
    np.testing.assert_allclose(off - along, 0, atol=1e-6)           # on the line through it along y
    inf = configlib.load_config(str(REPO / "configs" / "cgn_train.py")).inference

    def good(tip, depth):
        s = dict(depth_m=depth, tip_offset_m=tip, width_margin_m=0.01, opening_m=0.0)
        R, t, op = place_grasps(c, a, b, w, s)
        np.testing.assert_allclose(t + depth * a, mid + tip * a, atol=1e-9)
        r = evaluate_view_grasps(make_grasps(R, t, op, depths=depth).astype(np.float32), view, meshes)
        lad, col = r["min_friction_ladder"], r["collision"]
        return float(np.mean((lad > 0) & (lad <= 0.4) & ~col))

    trained, panda = good(float(inf.tip_offset_m), float(inf.depth_m)), good(0.0088, 0.02)
    assert trained >= 0.75 and trained >= panda + 0.2, (trained, panda)


# ------------------------------------------------------------------ issue 27: the recipe's targets
def _recipe(**over):
    from gsj import configlib
    from gsj.train import cgn
    from world_fixtures import REPO

    cfg = configlib.load_config(str(REPO / "configs" / "cgn_train.py") + ":quick")
    cfg = configlib.apply_overrides(cfg, {"data.num_points": "2048", "model.centers": "(256, 64, 16)",
                                          **{k: str(v) for k, v in over.items()}})
    return cfg, dict(cfg.data.to_dict(), width_bins=tuple(cfg.model.width_bins)), cgn.placement_of(cfg)


def test_perfect_targets_rebuilt_as_the_estimator_rebuilds_them_are_good(box_world):
    """The training targets as cgn-train builds them (``cgn.WorldViews``: rows drawn once per
    scene, rebuilt-good positives, the FPS centres checked): a network predicting them exactly at
    its centres, its grasps placed by the estimator's ``place_grasps`` with the settings the
    checkpoint exports (cgn.json inference: depth 0.04, tip 0, jaw clearances 5 / 10 mm, the
    width's bin value), is good under gsj's ground truth for >= 85% of its positive centres
    (by construction all, unless the pipeline's centres, placement or widths differ from the
    step's and the estimator's). At every cloud point (rows checked at their own contacts only)
    the 0-5 mm from the row's contact to the point still breaks some (box: ~70% good, ~12%
    collide; a 2 mm radius: ~89%), fewer than CGN's old targets (contact positives, exact width,
    5 mm either side: ~55%, 32% collide)."""
    import jax.numpy as jnp

    from gsj.estimators.contact_graspnet.placement import place_grasps
    from gsj.grasps.array import make_grasps
    from gsj.models import cgn_ops
    from gsj.train import cgn

    cfg, _, _ = _recipe(**{"data.data_root": str(box_world)})
    keys = [(0, cam, v) for cam in ("kinect", "realsense") for v in (0, 1)]
    src = cgn.WorldViews(cfg, keys)
    inf = {"depth_m": float(cfg.inference.depth_m), "tip_offset_m": float(cfg.inference.tip_offset_m),
           "near_clearance_m": float(cfg.inference.near_clearance_m),
           "far_clearance_m": float(cfg.inference.far_clearance_m), "opening_m": 0.0}
    goods = []
    for i, key in enumerate(keys):
        raw = targets.view_example(box_world, *key, dict(cfg.data.to_dict(), width_bins=tuple(cfg.model.width_bins)),
                                   np.random.default_rng(i), placement=cgn.placement_of(cfg))
        ex = src.example(i, np.random.default_rng(i))       # the same draw, centred and checked
        centre = raw["points"].astype(np.float64).mean(0)
        fps = np.asarray(cgn_ops.farthest_point_sampling(jnp.asarray(ex["points"]), int(cfg.model.centers[0]), 0))
        pos = fps[ex["contact"][fps] > 0]
        width = targets.network_widths(ex["width"][pos], tuple(cfg.model.width_bins))
        R, t, op = place_grasps(ex["points"][pos] + centre, ex["approach"][pos], ex["baseline"][pos], width, inf)
        good, _ = targets.judge_grasps(graspnet.load_view(box_world, *key), make_grasps(R, t, op, depths=0.04))
        goods.append(good)
    good = np.concatenate(goods)
    assert good.size >= 20 and good.mean() >= 0.85, (good.size, good.mean())

    fractions = {}
    for name, over in (("issue27", {}), ("old", {"data.positives": "contact", "data.grasp_draw": "step",
                                                 "data.candidates": 1, "inference.far_clearance_m": 0.005,
                                                 "model.width_bins": "()"})):
        cfg, data, placement = _recipe(**over)
        goods, cols = [], []
        for key in keys:
            ex = targets.view_example(box_world, *key, data, np.random.default_rng(key[2]), placement=placement)
            pos = ex["contact"] > 0
            g = targets.perfect_grasps(ex["points"][pos], {k: ex[k][pos] for k in ("baseline", "approach", "width")},
                                       placement, tuple(cfg.model.width_bins))
            good, col = targets.judge_grasps(graspnet.load_view(box_world, *key), g)
            goods.append(good)
            cols.append(col)
        good, col = np.concatenate(goods), np.concatenate(cols)
        fractions[name] = (float(good.mean()), float(col.mean()), int(good.size))
    print("every point: rebuilt good / collide / positives:", fractions)
    assert fractions["issue27"][0] > fractions["old"][0] + 0.1, fractions


def test_a_memoriser_of_the_targets_has_adds_near_zero(box_world):
    """A network that memorises location -> label (at each point of one draw, the label of the
    nearest positive point of ANOTHER draw of the view, another cloud subset) has a candidate
    ADD-S (the nearest good grasp within 5 mm of the point) of a few mm at most under the issue-27
    targets (rows drawn once per scene, all good rows within the radius), and several times that
    under CGN's (a fresh grasp draw per example, one label per point): the targets stop moving."""
    import jax.numpy as jnp
    from scipy.spatial import cKDTree

    from gsj.estimators.contact_graspnet import losses as cl

    adds = {}
    for name, over in (("issue27", {}), ("old", {"data.grasp_draw": "step", "data.candidates": 1})):
        cfg, data, placement = _recipe(**over)
        data["label_rows"] = 1000      # a subset of the box's good grasps, as a scene of many objects has
        bins = tuple(cfg.model.width_bins)
        d1 = targets.view_example(box_world, 0, "kinect", 0, data, np.random.default_rng(1), placement=placement)
        d2 = targets.view_example(box_world, 0, "kinect", 0, data, np.random.default_rng(2), placement=placement)
        p1, pos = np.flatnonzero(d1["contact"] > 0), d2["contact"] > 0
        _, j = cKDTree(d1["points"][p1]).query(d2["points"][pos])
        mem = {k: d1[k][p1[j]] for k in ("baseline", "approach", "width")}
        c = jnp.asarray(d2["points"][pos])
        pose = cl.label_poses(c, jnp.asarray(mem["baseline"]), jnp.asarray(mem["approach"]),
                              jnp.asarray(targets.network_widths(mem["width"], bins)), targets.GRIPPER_DEPTH)
        cand = {k: jnp.asarray(d2[k][pos]) for k in cl.CANDIDATE_KEYS}
        cand["cand_width"] = jnp.asarray(targets.network_widths(d2["cand_width"][pos], bins))
        d, _, _ = cl.candidate_adds(pose, c, cand["cand_baseline"], cand["cand_approach"], cand["cand_width"],
                                    cand["cand_valid"], targets.GRIPPER_DEPTH)
        adds[name] = float(np.mean(np.asarray(d)))
    print("memoriser ADD-S (m):", adds)
    assert adds["issue27"] <= 0.005 and adds["old"] >= 3 * adds["issue27"], adds


def test_clean_noisy_and_mixed_depth_and_a_world_without_clean_depth_or_labels(box_world, tmp_path):
    """data.depth: 'clean' trains on depth_clean/ (the cloud is exactly the clean back-projection's
    points), 'noisy' on the sensor's depth, 'mixed' on either per example (both occur over 8
    draws). A world without depth_clean/ (clean or mixed) or without dense labels is refused by
    cgn-train's data check in one line naming the missing file and the command that makes it."""
    from gsj import configlib
    from gsj.train import cgn
    from world_fixtures import REPO

    view = graspnet.load_view(box_world, 0, "kinect", 0)
    clean = {tuple(p) for p in np.round(graspnet.observed_points(view, clean=True), 6)}
    noisy = {tuple(p) for p in np.round(graspnet.observed_points(view), 6)}
    kinds = []
    for seed in range(8):
        ex = targets.view_example(box_world, 0, "kinect", 0, {"num_points": 64, "depth": "mixed", "max_grasps": 8},
                                  np.random.default_rng(seed))
        pts = {tuple(p) for p in np.round(ex["points"], 6)}
        kinds.append("clean" if pts <= clean else "noisy" if pts <= noisy else "?")
    assert set(kinds) == {"clean", "noisy"}, kinds
    for depth, ref in (("clean", clean), ("noisy", noisy)):
        ex = targets.view_example(box_world, 0, "kinect", 0, {"num_points": 64, "depth": depth, "max_grasps": 8}, 0)
        assert {tuple(p) for p in np.round(ex["points"], 6)} <= ref

    def cfg_for(root, **over):
        c = configlib.load_config(str(REPO / "configs" / "cgn_train.py") + ":tiny")
        return configlib.apply_overrides(c, {"data.data_root": str(root), "data.train_scenes": "(0,)",
                                             "data.cameras": "('kinect',)", **over})
    root = tmp_path / "w"
    shutil.copytree(box_world, root)
    shutil.rmtree(graspnet.image_path(root, 0, "kinect", "depth_clean", 0).parent)
    with pytest.raises(GsjError, match=r"depth_clean/0000\.png: missing .*'gsj world'.*data\.depth=noisy"):
        cgn.world_sources(cfg_for(root), log=lambda s: None)
    assert len(cgn.world_sources(cfg_for(root, **{"data.depth": "noisy"}), log=lambda s: None)[0]) == 2
    shutil.rmtree(root / "grasp_label")
    with pytest.raises(GsjError, match=r"no training views with dense labels: .*000_labels\.npz: grasp labels of "
                                       r"object 0 .* run 'gsj world-labels --root"):
        cgn.world_sources(cfg_for(root, **{"data.depth": "noisy"}), log=lambda s: None)


def test_view_cache_keeps_the_last_n_views_and_a_hit_is_the_miss(box_world, monkeypatch):
    """set_view_cache(n) (cgn-train's data.cache_views): the contact rows of the n views used last
    stay in memory, an older one is recomputed; an example built from a hit equals one built from a
    miss, array for array; below 1 is refused in one line."""
    calls = []
    real = targets.view_gt_grasps
    monkeypatch.setattr(targets, "view_gt_grasps", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(targets, "_VIEW_CACHE", collections.OrderedDict())
    old = targets.CACHE_VIEWS
    cfg = dict(num_points=500, max_grasps=64, depth="clean", grasp_draw="scene")   # cgn-train's draw: cached
    views = [(c, v) for c in ("kinect", "realsense") for v in (0, 1)]
    try:
        targets.set_view_cache(3)
        miss = targets.view_example(box_world, 0, "kinect", 0, cfg, np.random.default_rng(5))
        for c, v in views[1:3]:
            targets.view_example(box_world, 0, c, v, cfg, 0)
        assert len(calls) == 3
        hit = targets.view_example(box_world, 0, "kinect", 0, cfg, np.random.default_rng(5))
        assert len(calls) == 3                       # 3 views kept: kinect 0 is still there
        for k in miss:
            np.testing.assert_array_equal(miss[k], hit[k])
        targets.view_example(box_world, 0, *views[3], cfg, 0)      # a 4th view drops the oldest (kinect 1)
        targets.view_example(box_world, 0, "kinect", 1, cfg, 0)
        assert len(calls) == 5
        targets.set_view_cache(1)
        assert len(targets._VIEW_CACHE) == 1
        with pytest.raises(GsjError, match="cache_views=0: at least 1"):
            targets.set_view_cache(0)
    finally:
        targets.set_view_cache(old)
