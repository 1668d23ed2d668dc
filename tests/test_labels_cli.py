"""gsj evaluate-grasps and evaluate_view_grasps on a generated world read from disk."""

import numpy as np
import pytest

from gsj.cli import main
from gsj.geometry import backproject, invert
from gsj.grasps import make_grasps, save_grasps
from gsj.labels import evaluate_view_grasps
from gsj.labels.evaluate import table_from_view
from gsj.graspnet import list_views, load_meshes, load_view

from world_fixtures import tiny_world

pytestmark = pytest.mark.xdist_group("tiny_world")


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    return tiny_world(tmp_path_factory)


def _top_down(T_cam_table, points_table, width=0.08, depth=0.02):
    x, y = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    R = T_cam_table[:3, :3] @ np.stack([x, y, np.cross(x, y)], 1)
    t = np.asarray(points_table) @ T_cam_table[:3, :3].T + T_cam_table[:3, 3]
    return make_grasps(np.repeat(R[None], len(t), 0), t, width, depths=depth)


def test_table_pose_chain_on_stored_views(world_root):
    # the noise-free depth of table pixels, back-projected, lies on z = 0 of
    # T_cam_table = inv(cam0_wrt_table @ camera_poses[v]) for every stored view (mm depth: 1 mm)
    for camera in ("kinect", "realsense"):
        for scene, v in list_views(world_root, camera):
            view = load_view(world_root, scene, camera, v)
            table = (view.label == 0) & (view.depth_clean_m > 0)
            assert table.sum() > 100
            pts = backproject(view.depth_clean_m, view.K)[table]
            T = invert(table_from_view(view))
            z = (pts @ T[:3, :3].T + T[:3, 3])[:, 2]
            assert np.percentile(np.abs(z), 99) < 1.5e-3, (camera, scene, v)


def test_object_points_assign_to_their_own_object(world_root):
    # grasp points on the observed surface of each object (clean depth, segmentation) are
    # assigned to that object: the GT model points are within a voxel of the rendered surface
    scene, v = list_views(world_root, "kinect")[0]
    view = load_view(world_root, scene, "kinect", v)
    meshes = load_meshes(world_root, view.object_ids)
    pts = backproject(view.depth_clean_m, view.K)
    lab = view.label
    obj = (lab > 0) & (view.depth_clean_m > 0)
    rng = np.random.default_rng(0)
    pick = rng.choice(np.flatnonzero(obj.ravel()), 300, replace=False)
    t = pts.reshape(-1, 3)[pick]
    g = make_grasps(np.repeat(np.eye(3)[None], len(t), 0), t, 0.05)
    r = evaluate_view_grasps(g, view, meshes)
    want = lab.ravel()[pick] - 1
    assert np.mean(r["object_id"] == want) > 0.97


def test_cli_writes_the_library_result(world_root, tmp_path):
    scene, v = list_views(world_root, "realsense")[-1]
    view = load_view(world_root, scene, "realsense", v)
    T = table_from_view(view)
    # far from the clutter (placement radius 12 cm): into the table, in the air
    known = _top_down(T, [[0.35, 0.35, 0.005], [0.35, 0.35, 0.4]])
    rng = np.random.default_rng(1)
    pts = backproject(view.depth_clean_m, view.K).reshape(-1, 3)
    pick = rng.choice(np.flatnonzero(view.label.ravel() > 0), 40, replace=False)
    on_obj = _top_down(T, pts[pick] @ invert(T)[:3, :3].T + invert(T)[:3, 3])
    g = np.concatenate([known, on_obj])
    gpath, out = tmp_path / "g.npy", tmp_path / "out" / "gt.npz"
    save_grasps(gpath, g)
    rc = main(["evaluate-grasps", "--data-root", str(world_root), "--scene", str(scene),
               "--view", str(v), "--camera", "realsense", "--grasps", str(gpath), "--out", str(out)])
    assert rc == 0
    with np.load(out, allow_pickle=False) as z:
        got = {k: z[k] for k in z.files}
    assert got["collision"][:2].tolist() == [True, False]
    assert got["empty"][:2].tolist() == [False, True]
    np.testing.assert_array_equal(got["min_friction_ladder"][:2], [-1, -1])
    np.testing.assert_array_equal(got["grasps"], g)
    assert int(got["scene"]) == scene and int(got["view"]) == v and str(got["camera"]) == "realsense"
    lib = evaluate_view_grasps(g, view, load_meshes(world_root, view.object_ids))
    for k, val in lib.items():
        np.testing.assert_array_equal(got[k], val, err_msg=k)
    assert {"contact_found", "p1", "n1", "p2", "n2"} <= set(got)
    # settings through --config.KEY=VALUE: no table -> the first grasp no longer collides
    rc = main(["evaluate-grasps", "--data-root", str(world_root), "--scene", str(scene),
               "--view", str(v), "--camera", "realsense", "--grasps", str(gpath), "--out",
               str(out), "--config.with_table=false"])
    assert rc == 0
    with np.load(out, allow_pickle=False) as z:
        assert not bool(z["collision"][0])


def test_cli_bad_input_exits_2_without_output(world_root, tmp_path, capsys):
    scene, v = list_views(world_root, "kinect")[0]
    base = ["evaluate-grasps", "--data-root", str(world_root), "--scene", str(scene),
            "--view", str(v), "--camera", "kinect"]
    out = tmp_path / "x.npz"
    cases = {"missing": None, "shape": np.zeros((3, 16), np.float32),
             "empty": np.zeros((0, 17), np.float32)}
    for name, arr in cases.items():
        p = tmp_path / f"{name}.npy"
        if arr is not None:
            np.save(p, arr)
        assert main(base + ["--grasps", str(p), "--out", str(out)]) == 2, name
        assert not out.exists()
    err = capsys.readouterr().err
    assert "does not exist" in err and "(N, 17)" in err and "0 grasps" in err
    good = tmp_path / "good.npy"
    save_grasps(good, make_grasps(np.eye(3)[None], [[0, 0, 0.5]], 0.05))
    assert main(base + ["--grasps", str(good), "--out", str(out), "--config.voxel=1"]) == 2
    assert main(base[:-4] + ["--view", "99", "--camera", "kinect", "--grasps", str(good),
                             "--out", str(out)]) == 2
    assert not out.exists()
    err = capsys.readouterr().err
    assert "voxel" in err and "view 99" in err


def _reference_setup(view, meshes):
    from trimesh.ray.ray_triangle import RayMeshIntersector

    from gsj.labels.evaluate import cached_model_points
    from gsj.labels.scene_points import table_points
    model = [cached_model_points(meshes[o], 0.008, 4.0, 0) @ T[:3, :3].T + T[:3, 3]
             for o, T in zip(view.object_ids.tolist(), view.poses)]
    Tt = table_from_view(view)
    scene = np.concatenate(model + [table_points() @ Tt[:3, :3].T + Tt[:3, 3]])
    rays = {o: RayMeshIntersector(meshes[o]) for o in view.object_ids.tolist()}
    return model, scene, rays


def _reference_one(row, view, meshes, gm, setup):
    """One grasp, the slow obvious way: dense box test over every GT point, nearest model point,
    and trimesh's pure-Python ray/triangle intersector (not embree) for the contacts."""
    model, scene, rays = setup
    R, t, w, d = row[4:13].reshape(3, 3), row[13:16], row[1], row[3]
    p = (scene - t) @ R
    h, fw, db = gm.height, gm.finger_width, gm.depth_base
    inz = np.abs(p[:, 2]) < h / 2
    finger = inz & (p[:, 0] > -db) & (p[:, 0] < d) & (np.abs(p[:, 1]) > w / 2) \
        & (np.abs(p[:, 1]) < w / 2 + fw)
    palm = inz & (p[:, 0] > -(db + fw)) & (p[:, 0] < -db) & (np.abs(p[:, 1]) < w / 2 + fw)
    inner = int(np.sum(inz & (p[:, 0] > -db) & (p[:, 0] < d) & (np.abs(p[:, 1]) <= w / 2)))
    k = int(np.argmin([np.min(np.linalg.norm(m - t, axis=1)) for m in model]))
    Ti = invert(view.poses[k])
    mesh = meshes[int(view.object_ids[k])]
    c = Ti[:3, :3] @ (t + d * R[:, 0]) + Ti[:3, 3]
    y = Ti[:3, :3] @ R[:, 1]
    contacts = []
    for o, u in ((c - w / 2 * y, y), (c + w / 2 * y, -y)):
        loc, _, tri = rays[int(view.object_ids[k])].intersects_location(o[None], u[None], multiple_hits=True)
        loc = np.asarray(loc, dtype=np.float64).reshape(-1, 3)
        dist = (loc - o) @ u
        ok = dist >= 0
        if not ok.any():
            contacts.append(None)
            continue
        j = np.flatnonzero(ok)[np.argmin(dist[ok])]
        n = mesh.face_normals[tri[j]]
        contacts.append((loc[j], n) if (n @ u < 0 and dist[j] <= w) else None)
    mu = np.inf
    if all(cn is not None for cn in contacts):
        line = contacts[1][0] - contacts[0][0]
        line = line / np.linalg.norm(line)
        mu = max(np.tan(np.arccos(min(1.0, abs(n @ line)))) for _, n in contacts)
    return int(view.object_ids[k]), bool(finger.any() or palm.any()), inner, mu


def test_matches_a_per_grasp_reference_on_a_stored_view(world_root):
    from gsj.geometry import axis_angle_to_matrix
    from gsj.grasps import GripperModel
    scene, v = list_views(world_root, "kinect")[-1]
    view = load_view(world_root, scene, "kinect", v)
    meshes = load_meshes(world_root, view.object_ids)
    rng = np.random.default_rng(5)
    n = 30
    pts = backproject(view.depth_clean_m, view.K).reshape(-1, 3)
    t = pts[rng.choice(np.flatnonzero(view.label.ravel() > 0), n, replace=False)]
    # approach roughly along the viewing ray (+z camera), random closing angle and tilt
    T = table_from_view(view)
    x = np.tile(T[:3, :3] @ [0, 0, -1.0], (n, 1))
    tilt = axis_angle_to_matrix(rng.normal(size=(n, 3)), rng.uniform(0, 0.5, n))
    x = np.einsum("nij,nj->ni", tilt, x)
    y = np.cross(x, rng.normal(size=(n, 3)))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    R = np.stack([x, y, np.cross(x, y)], axis=2)
    depth = rng.uniform(0.005, 0.03, n)
    g = make_grasps(R, t - (depth[:, None] - 0.01) * x, rng.uniform(0.07, 0.1, n), depths=depth)
    r = evaluate_view_grasps(g, view, meshes)
    setup = _reference_setup(view, meshes)
    ref = [_reference_one(row, view, meshes, GripperModel(), setup) for row in g.astype(np.float64)]
    oid, coll, inner, mu = (np.array(a) for a in zip(*ref))
    np.testing.assert_array_equal(r["object_id"], oid)
    np.testing.assert_array_equal(r["collision"], coll)
    np.testing.assert_array_equal(r["num_inner_points"], inner)
    np.testing.assert_array_equal(np.isfinite(r["min_friction"]), np.isfinite(mu))
    fin = np.isfinite(mu)
    assert fin.sum() >= 10 and (~coll).sum() >= 5  # a mixed sample
    np.testing.assert_allclose(r["min_friction"][fin], mu[fin], rtol=1e-4, atol=1e-5)
