"""The labels config's mode ``graspnetapi`` (graspnetAPI 1.2.11's rules) against hand-built known answers.

(a) the collision cloud = the mesh's vertices voxel-averaged on Open3D's grid (min_bound - v/2);
(b) each jaw closes only to the grasp centre (half the width);
(c) a jaw that starts inside the object contacts where it exits.
Mode ``exact`` keeps gsj's own rules (the other labels tests run in it, unchanged).
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from gsj.errors import GsjError
from gsj.grasps import make_grasps
from gsj.labels.config import resolve_config
from gsj.labels.evaluate import cached_model_points, evaluate_view_grasps
from gsj.labels.force_closure import grasp_contacts, min_friction_from_contacts
from gsj.labels.scene_points import open3d_voxel_downsample, vertex_model_points

pytestmark = pytest.mark.xdist_group("tiny_world")   # two tests read the shared tiny world

# closing axis +y, approach +x: the jaws sit at c -+ (w/2) y on the fingertip line c = t + depth x
GRASP_FRAME = np.eye(3)


def _grasp(t, width, depth=0.0):
    return make_grasps(GRASP_FRAME[None], np.asarray(t, float)[None], width, depths=depth)


def _slab(y0, y1, half=0.02):
    """A closed box spanning y in [y0, y1] and |x|, |z| <= half (metres)."""
    box = trimesh.creation.box(extents=(2 * half, y1 - y0, 2 * half))
    box.apply_translation((0.0, 0.5 * (y0 + y1), 0.0))
    return box


def _two_slabs(a, b):
    return trimesh.util.concatenate([_slab(*a), _slab(*b)])


# ---------------------------------------------------------------------------------- (a)
def _brute_force_open3d(points, v):
    """Open3D's VoxelDownSample written out point by point: a dict of voxel -> points."""
    lo = [min(p[k] for p in points) - v / 2 for k in range(3)]
    groups = {}
    for p in points:
        key = tuple(int(math.floor((p[k] - lo[k]) / v)) for k in range(3))
        groups.setdefault(key, []).append(p)
    return np.array([[sum(q[k] for q in g) / len(g) for k in range(3)] for g in groups.values()])


def _rows_sorted(a):
    a = np.asarray(a, float)
    return a[np.lexsort(a.T[::-1])]


def test_open3d_voxel_grid_equals_a_brute_force_group_by():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.031, 0.047, size=(1500, 3))
    got = open3d_voxel_downsample(pts, 0.008)
    want = _brute_force_open3d(pts.tolist(), 0.008)
    assert got.shape == want.shape
    np.testing.assert_allclose(_rows_sorted(got), _rows_sorted(want), atol=1e-15)


def test_open3d_grid_starts_half_a_voxel_below_the_cloud():
    # x = 1 and 7 mm: on Open3D's grid (origin 1 - 4 = -3 mm) they fall in voxels 0 and 1, two
    # centroids; an origin-anchored 8 mm grid would merge them into one at 4 mm
    pts = np.array([[0.001, 0.0, 0.0], [0.007, 0.0, 0.0]])
    np.testing.assert_allclose(_rows_sorted(open3d_voxel_downsample(pts, 0.008)), pts, atol=1e-15)
    pts = np.array([[0.001, 0.0, 0.0], [0.004, 0.0, 0.0], [0.0105, 0.0, 0.0]])  # -3 mm: [0, 8) [8, 16)
    np.testing.assert_allclose(_rows_sorted(open3d_voxel_downsample(pts, 0.008)),
                               [[0.0025, 0, 0], [0.0105, 0, 0]], atol=1e-15)


def test_vertex_cloud_of_a_box_is_its_corners():
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    np.testing.assert_allclose(_rows_sorted(vertex_model_points(box)), _rows_sorted(box.vertices), atol=1e-15)
    # cached per mode: the exact cloud (area samples) is a different, much larger set
    assert len(cached_model_points(box, 0.008, 4.0, 0, "exact")) > 1000
    assert len(cached_model_points(box, 0.008, 4.0, 0, "graspnetapi")) == 8


def _view(mesh_id=0):
    return SimpleNamespace(object_ids=np.array([mesh_id]), poses=np.eye(4)[None], camera_pose=np.eye(4),
                           cam0_wrt_table=np.eye(4))


def test_collision_sees_only_vertices_in_graspnetapi_mode():
    # a gripper straddling the centre of a 20 cm box's top face, approaching downwards: the face's
    # area samples fill its fingers (collision) and closing region (not empty); the box's only
    # vertices are its 8 corners, 10 cm away, so graspnetAPI's cloud sees nothing (empty, no collision)
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    R = np.stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]], axis=1)   # approach -z, closing +x
    g = make_grasps(R[None], np.array([[0.0, 0.0, 0.1]]), 0.08, depths=0.02)
    view = _view()
    exact = evaluate_view_grasps(g, view, {0: box}, {"with_table": False})
    gapi = evaluate_view_grasps(g, view, {0: box}, {"with_table": False, "mode": "graspnetapi"})
    assert exact["collision"].tolist() == [True] and exact["empty"].tolist() == [False]
    assert gapi["collision"].tolist() == [False] and gapi["empty"].tolist() == [True]
    assert gapi["num_inner_points"].tolist() == [0]


# ---------------------------------------------------------------------------------- (b)
def test_half_width_jaws_do_not_reach_the_far_wall():
    # one wall at y in [10, 20] mm, grasp centre at y = 0, width 80 mm: over the full width jaw 1
    # (from y = -40 mm, moving +y) meets the wall's near face at y = 10 mm and jaw 2 (from +40 mm)
    # its far face at 20 mm: antipodal, min friction 0. Jaw 1 closing only to the centre meets nothing.
    wall = _slab(0.01, 0.02)
    g = _grasp([0, 0, 0], 0.08)
    full = grasp_contacts(g, wall, mode="exact")
    assert full["found"].tolist() == [True]
    np.testing.assert_allclose(full["p1"][0], [0, 0.01, 0], atol=1e-9)
    np.testing.assert_allclose(full["p2"][0], [0, 0.02, 0], atol=1e-9)
    assert min_friction_from_contacts(full["p1"], full["n1"], full["p2"], full["n2"])[0] == pytest.approx(0.0)
    half = grasp_contacts(g, wall, mode="graspnetapi")
    assert half["found"].tolist() == [False] and np.isnan(half["p1"]).all()
    np.testing.assert_allclose(half["p2"][0], [0, 0.02, 0], atol=1e-9)   # jaw 2 still finds its face


def test_u_shape_full_width_finds_the_far_wall_half_width_does_not():
    # a U's two walls at y in [-25, -15] and [5, 10] mm, the grasp centred at y = 12 mm (between the
    # right wall and nothing), width 80 mm: jaws start at -28 and +52 mm. Jaw 1 meets the left
    # wall's outer face (-25 mm) either way. Jaw 2 over the full width travels 80 mm and meets the
    # right wall's face at 10 mm, 2 mm past the centre; closing only to the centre (40 mm) it meets
    # nothing, so graspnetAPI's rule has no second contact.
    u = _two_slabs((-0.025, -0.015), (0.005, 0.010))
    g = _grasp([0, 0.012, 0], 0.08)         # jaws start at y = -28 and +52 mm
    full = grasp_contacts(g, u, mode="exact")
    half = grasp_contacts(g, u, mode="graspnetapi")
    np.testing.assert_allclose(full["p1"][0], [0, -0.025, 0], atol=1e-9)
    np.testing.assert_allclose(full["p2"][0], [0, 0.010, 0], atol=1e-9)   # 2 mm past the centre
    np.testing.assert_allclose(half["p1"][0], [0, -0.025, 0], atol=1e-9)
    assert full["found"].tolist() == [True] and half["found"].tolist() == [False]
    assert np.isnan(half["p2"]).all()


# ---------------------------------------------------------------------------------- (c)
def test_a_jaw_starting_inside_contacts_where_it_exits():
    # slab A y in [-50, -10] mm holds jaw 1's start (-40 mm); slab B y in [10, 30] mm: jaw 2 from
    # +40 mm meets B's face at 30 mm. exact: jaw 1's first hit is A's face at -10 mm seen from
    # behind -> no contact. graspnetapi: that exit is jaw 1's contact (normal +y, on the line).
    obj = _two_slabs((-0.05, -0.01), (0.01, 0.03))
    g = _grasp([0, 0, 0], 0.08)
    assert obj.contains([[0, -0.04, 0]]).tolist() == [True]
    exact = grasp_contacts(g, obj, mode="exact")
    assert exact["found"].tolist() == [False] and np.isnan(exact["p1"]).all()
    gapi = grasp_contacts(g, obj, mode="graspnetapi")
    assert gapi["found"].tolist() == [True]
    np.testing.assert_allclose(gapi["p1"][0], [0, -0.01, 0], atol=1e-9)
    np.testing.assert_allclose(gapi["n1"][0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(gapi["p2"][0], [0, 0.03, 0], atol=1e-9)
    mu = min_friction_from_contacts(gapi["p1"], gapi["n1"], gapi["p2"], gapi["n2"])
    assert mu[0] == pytest.approx(0.0)
    # a jaw inside for the whole half width finds nothing in either mode
    g = _grasp([0, -0.03, 0], 0.02)           # jaw 1 from -40 to -30 mm, all inside A
    assert not grasp_contacts(g, obj, mode="graspnetapi")["found"][0]


def test_the_mode_reaches_the_min_friction_through_evaluate_view_grasps():
    # the inside-start case above through the whole per-view labeller (min friction is raw,
    # independent of collision): exact -> no contact (inf, ladder -1); graspnetapi -> 0
    obj = _two_slabs((-0.05, -0.01), (0.01, 0.03))
    g = _grasp([0, 0, 0], 0.08)
    exact = evaluate_view_grasps(g, _view(), {0: obj}, {"with_table": False})
    gapi = evaluate_view_grasps(g, _view(), {0: obj}, {"with_table": False, "mode": "graspnetapi"})
    assert np.isinf(exact["min_friction"][0]) and exact["min_friction_ladder"][0] == -1
    assert gapi["min_friction"][0] == pytest.approx(0.0)


def test_unknown_mode_is_refused_with_the_known_ones():
    with pytest.raises(GsjError, match=r"mode='dex-net'.*\['exact', 'graspnetapi', 'dexnet'\]"):
        resolve_config({"mode": "dex-net"})
    assert resolve_config().mode == "exact"   # gsj prep's and evaluate-grasps' default


def test_generated_world_cloud_comes_from_nontextured_ply(tmp_path_factory, tmp_path):
    # in a generated world gsj reads nontextured_simplified.ply (the generated mesh); graspnetAPI
    # reads nontextured.ply, which may be a denser copy: mode graspnetapi's cloud is that file's
    # vertices, mode exact's the generated mesh's area samples (unchanged by the copy)
    import os
    import shutil

    from gsj import atomic
    from gsj import graspnet
    from gsj.world import dexnet
    from world_fixtures import tiny_world

    root = tmp_path / "w"
    shutil.copytree(tiny_world(tmp_path_factory), root)
    ply = root / "models" / "000" / "nontextured.ply"
    coarse = graspnet.load_meshes(root, [0])[0]
    exact_before = cached_model_points(coarse, 0.008, 4.0, 0, "exact").copy()
    dense = dexnet.dense_mesh(trimesh.load(ply, force="mesh", process=False), 0.003)
    atomic.write_bytes(ply, graspnet.encode_ply(dense))
    st = ply.stat()
    os.utime(ply, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))   # a distinct mtime for the loader's cache
    mesh = graspnet.load_meshes(root, [0])[0]
    assert len(mesh.vertices) == len(coarse.vertices) < len(dense.vertices)
    stored = dense.vertices.astype(np.float32).astype(np.float64)     # the PLY holds float32
    np.testing.assert_array_equal(mesh.metadata["graspnetapi_vertices"], stored)
    np.testing.assert_allclose(_rows_sorted(cached_model_points(mesh, 0.008, 4.0, 0, "graspnetapi")),
                               _rows_sorted(_brute_force_open3d(stored.tolist(), 0.008)), atol=1e-12)
    np.testing.assert_array_equal(cached_model_points(mesh, 0.008, 4.0, 0, "exact"), exact_before)


def test_evaluate_grasps_cli_selects_the_mode(tmp_path_factory, tmp_path, capsys):
    from gsj.cli import main
    from gsj.grasps import save_grasps
    from gsj import graspnet
    from world_fixtures import tiny_world

    root = tiny_world(tmp_path_factory)
    view = graspnet.load_view(root, 0, "kinect", 0)
    meshes = graspnet.load_meshes(root, view.object_ids)
    rng = np.random.default_rng(0)
    t = np.concatenate([np.asarray(m.vertices) @ T[:3, :3].T + T[:3, 3] for m, T in
                        zip([meshes[int(i)] for i in view.object_ids], view.poses)])
    t = t[rng.choice(len(t), 40, replace=False)] + rng.normal(0, 0.005, (40, 3))
    g = make_grasps(np.repeat(np.eye(3)[None], 40, 0), t, 0.06)
    gpath, out = tmp_path / "g.npy", tmp_path / "gt.npz"
    save_grasps(gpath, g)
    args = ["evaluate-grasps", "--data-root", str(root), "--scene", "0", "--view", "0", "--camera", "kinect",
            "--grasps", str(gpath), "--out", str(out)]
    assert main(args + ["--config.mode=graspnetapi"]) == 0
    lib = evaluate_view_grasps(g, view, meshes, {"mode": "graspnetapi"})
    with np.load(out, allow_pickle=False) as z:
        for k, v in lib.items():
            np.testing.assert_array_equal(z[k], v, err_msg=k)
    exact = evaluate_view_grasps(g, view, meshes)
    assert not all(np.array_equal(lib[k], exact[k]) for k in ("collision", "empty", "num_inner_points"))
    out.unlink()
    capsys.readouterr()
    assert main(args + ["--config.mode=dex-net"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mode='dex-net'" in err[0] and "graspnetapi" in err[0] and not out.exists()
