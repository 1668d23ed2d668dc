"""dex-net models of generated worlds (gsj.world.dexnet): dense meshes, SDFGen grids, their files.

References are independent of the code under test: the analytic box distance, a brute force over
every triangle with trimesh's per-triangle closest point and ray-cast inside test, trimesh's own
signed_distance, and verbatim copies of the parsing lines of dex-net's SdfFile / ObjFile as
bundled in graspnetAPI (graspnetAPI/utils/dexnet/grasping/meshpy/sdf_file.py, obj_file.py).
"""

import hashlib
import shutil

import numpy as np
import pytest
import trimesh

from gsj import graspnet
from gsj.errors import GsjError
from gsj.world import consumers, dexnet, objects
from gsj.world.generate import generate_world

from world_fixtures import tiny_config

pytestmark = pytest.mark.xdist_group("world_dexnet")


def _family(name, seed=0):
    return objects.make_family_mesh(np.random.default_rng(seed), name, 0.08)


# ------------------------------------------------------------------------------ dense mesh
def _surface_distance(mesh, points):
    """(n,) distance of points to the surface of mesh: brute force over all its triangles."""
    tri = mesh.triangles
    out = np.empty(len(points))
    for s in range(0, len(points), 256):
        p = points[s:s + 256]
        q = trimesh.triangles.closest_point(np.tile(tri, (len(p), 1, 1)), np.repeat(p, len(tri), axis=0))
        out[s:s + 256] = np.linalg.norm(q - np.repeat(p, len(tri), axis=0), axis=1).reshape(len(p), -1).min(1)
    return out


@pytest.mark.parametrize("family", ["box", "cylinder", "mug"])
def test_dense_mesh_is_the_same_surface_with_short_edges(family):
    mesh = _family(family)
    dense = dexnet.dense_mesh(mesh, 0.004)
    assert dense.is_watertight and dense.is_winding_consistent
    assert dense.edges_unique_length.max() <= 0.004
    assert len(dense.vertices) > 4 * len(mesh.vertices)
    # same surface: same area and volume, original vertices kept, every new vertex on the old faces
    assert abs(dense.area - mesh.area) < 1e-12 * mesh.area
    assert abs(dense.volume - mesh.volume) < 1e-12 * mesh.volume
    np.testing.assert_array_equal(dense.vertices[:len(mesh.vertices)], mesh.vertices)
    rng = np.random.default_rng(1)
    new = dense.vertices[len(mesh.vertices):]
    pick = new[rng.choice(len(new), min(len(new), 600), replace=False)]
    assert _surface_distance(mesh, pick).max() < 1e-9
    # density: every point of the surface within max_edge / sqrt(3) of a vertex
    samples, _ = trimesh.sample.sample_surface(mesh, 20000, seed=2)
    from scipy.spatial import cKDTree

    gap = cKDTree(dense.vertices).query(samples)[0]
    assert gap.max() <= 0.004 / np.sqrt(3) + 1e-12
    assert cKDTree(mesh.vertices).query(samples)[0].max() > 0.01  # the coarse mesh is not


def _voxel_cover(vertices, samples, voxel=0.008):
    """Fraction of the 8 mm voxels holding surface samples that hold a vertex, on the grid
    graspnetAPI's Open3D VoxelDownSample uses (origin = the cloud's min bound - voxel / 2)."""
    origin = vertices.min(axis=0) - voxel / 2

    def cells(p):
        return {tuple(c) for c in np.floor((p - origin) / voxel).astype(np.int64)}

    need = cells(samples)
    return len(need & cells(vertices)) / len(need)


def test_dense_vertices_cover_graspnetapis_8mm_voxel_grid():
    box = trimesh.creation.box(extents=(0.05, 0.07, 0.11))
    samples, _ = trimesh.sample.sample_surface(box, 50000, seed=0)
    dense = dexnet.dense_mesh(box, dexnet.DENSE_MAX_EDGE_M)
    assert _voxel_cover(dense.vertices, samples) > 0.97
    assert _voxel_cover(box.vertices, samples) < 0.1  # the 8-vertex box: its corners only


# -------------------------------------------------------------------------------------- SDF
def test_sdf_of_a_box_is_the_analytic_distance_on_sdfgens_grid():
    ext = np.array([0.035, 0.052, 0.06])
    box = trimesh.creation.box(extents=ext)
    values, origin, spacing = dexnet.sdf_grid(box, dim=100, padding=5)
    assert values.shape == (100, 100, 100)
    # jeffmahler/SDFGen: dx = longest side / (dim - 2 padding), the cube centred on the bbox
    assert spacing == pytest.approx(0.06 / 90, rel=1e-15)
    np.testing.assert_allclose(origin, -50 * spacing * np.ones(3), rtol=0, atol=1e-15)
    g = np.stack(np.meshgrid(*[np.arange(100)] * 3, indexing="ij"), -1)
    q = np.abs(origin + spacing * g) - ext / 2
    exact = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)  # negative inside
    np.testing.assert_allclose(values, exact, rtol=0, atol=1e-15)
    # the longest side spans cells 5 .. 95: padding 5 below, 4 above (SDFGen's centring)
    z = values[50, 50, :]
    assert z[5] == pytest.approx(0, abs=1e-15) and z[95] == pytest.approx(0, abs=1e-15)
    assert z[4] > 0 and z[6] < 0 and z[94] < 0 and z[96] > 0


@pytest.mark.parametrize("family,dim", [("mug", 40), ("cylinder", 40), ("convex_hull", 100)])
def test_sdf_equals_brute_force_and_trimesh_signed_distance(family, dim):
    mesh = _family(family, seed=3)
    values, origin, spacing = dexnet.sdf_grid(mesh, dim=dim, padding=5)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, dim, (600, 3))
    pts = origin + spacing * idx
    got = values[idx[:, 0], idx[:, 1], idx[:, 2]]
    # brute force: trimesh's closest point on every triangle, sign by its ray-cast inside test
    brute = _surface_distance(mesh, pts) * np.where(mesh.contains(pts), -1.0, 1.0)
    np.testing.assert_allclose(got, brute, rtol=0, atol=1e-12)
    # trimesh.proximity.signed_distance (positive inside): equal to 1e-6 where its candidate
    # search finds the closest face; elsewhere it reports a farther point, never a nearer one
    ref = -trimesh.proximity.signed_distance(mesh, pts)
    assert np.mean(np.abs(got - ref) < 1e-6) > 0.97
    off = np.abs(ref) > 1e-9  # grid points on the surface (|d| ~ 1e-17) have either sign
    assert np.all(np.abs(got) <= np.abs(ref) + 1e-12) and np.all(np.sign(got[off]) == np.sign(ref[off]))


def test_sdf_refuses_an_open_mesh():
    box = trimesh.creation.box(extents=(0.02, 0.03, 0.04))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    with pytest.raises(ValueError, match="watertight"):
        dexnet.sdf_grid(open_box)
    with pytest.raises(GsjError, match=r"^model 7 \(box\) is not a watertight mesh"):
        dexnet.require_watertight(open_box, "model 7 (box)")


# ------------------------------------------------------------------------------ file formats
def _sdf_file_read_3d(path):
    # Verbatim from graspnetAPI/utils/dexnet/grasping/meshpy/sdf_file.py, SdfFile._read_3d
    # (graspnet/graspnetAPI@bd6783c), returning the arrays instead of an Sdf3D.
    my_file = open(path, 'r')
    nx, ny, nz = [int(i) for i in my_file.readline().split()]     #dimension of each axis should all be equal for LSH
    ox, oy, oz = [float(i) for i in my_file.readline().split()]   #shape origin
    dims = np.array([nx, ny, nz])
    origin = np.array([ox, oy, oz])

    resolution = float(my_file.readline()) # resolution of the grid cells in original mesh coords
    sdf_data = np.zeros(dims)

    # loop through file, getting each value
    count = 0
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                sdf_data[i][j][k] = float(my_file.readline())
                count += 1
    my_file.close()
    return sdf_data, origin, resolution


def _obj_file_read(path):
    # Verbatim from graspnetAPI/utils/dexnet/grasping/meshpy/obj_file.py, ObjFile.read
    # (graspnet/graspnetAPI@bd6783c), returning the lists instead of a Mesh3D.
    numVerts = 0
    verts = []
    norms = None
    faces = []
    tex_coords = []
    face_norms = []
    f = open(path, 'r')

    for line in f:
        # Break up the line by whitespace
        vals = line.split()
        if len(vals) > 0:
            # Look for obj tags (see http://en.wikipedia.org/wiki/Wavefront_.obj_file)
            if vals[0] == 'v':
                # Add vertex
                v = list(map(float, vals[1:4]))
                verts.append(v)
            if vals[0] == 'vn':
                # Add normal
                if norms is None:
                    norms = []
                n = list(map(float, vals[1:4]))
                norms.append(n)
            if vals[0] == 'f':
                # Add faces (includes vertex indices, texture coordinates, and normals)
                vi = []
                vti = []
                nti = []
                if vals[1].find('/') == -1:
                    vi = list(map(int, vals[1:]))
                    vi = [i - 1 for i in vi]
                else:
                    for j in range(1, len(vals)):
                        # Break up like by / to read vert inds, tex coords, and normal inds
                        val = vals[j]
                        tokens = val.split('/')
                        for i in range(len(tokens)):
                            if i == 0:
                                vi.append(int(tokens[i]) - 1) # adjust for python 0 - indexing
                            elif i == 1:
                                if tokens[i] != '':
                                    vti.append(int(tokens[i]))
                            elif i == 2:
                                nti.append(int(tokens[i]))
                faces.append(vi)
                # Below two lists are currently not in use
                tex_coords.append(vti)
                face_norms.append(nti)
    f.close()
    return verts, faces, norms


def test_sdf_file_round_trips_through_dexnets_reader(tmp_path):
    mesh = _family("frustum", seed=4)
    values, origin, spacing = dexnet.sdf_grid(mesh, dim=30, padding=5)
    # an asymmetric array catches a transposed order: x fastest, then y, then z
    path = tmp_path / "textured.sdf"
    path.write_bytes(dexnet.encode_sdf(values, origin, spacing))
    data, o, res = _sdf_file_read_3d(path)
    assert data.shape == (30, 30, 30)
    np.testing.assert_array_equal(o, origin)
    assert res == spacing
    np.testing.assert_allclose(data, values, rtol=0, atol=5.0001e-8)  # fixed point, 1e-7 m
    lines = path.read_text().splitlines()
    assert lines[0] == "30 30 30" and len(lines) == 3 + 30 ** 3
    for line, ijk in ((1, (1, 0, 0)), (30, (0, 1, 0)), (900, (0, 0, 1)), (27000 - 1, (29, 29, 29))):
        assert abs(float(lines[3 + line]) - values[ijk]) <= 5.0001e-8
    far = np.abs(values) > 1e-7
    np.testing.assert_array_equal(np.sign(data[far]), np.sign(values[far]))  # inside stays negative


def test_obj_file_round_trips_through_dexnets_reader(tmp_path):
    dense = dexnet.dense_mesh(_family("cone", seed=5), 0.004)
    path = tmp_path / "textured.obj"
    path.write_bytes(dexnet.encode_obj(dense))
    verts, faces, norms = _obj_file_read(path)
    np.testing.assert_array_equal(np.array(verts), dense.vertices)  # exact: shortest repr
    np.testing.assert_array_equal(np.array(faces), dense.faces)
    assert norms is None
    # SDFGen reads every line starting with 'v' as a vertex: nothing else starts so
    assert all(line.startswith(("v ", "f ", "#")) for line in path.read_text().splitlines())


# ------------------------------------------------------------------------------ gsj world
def _cfg(**kw):
    base = dict(num_scenes=1, num_views=1, num_models=2, families="('box', 'convex_hull')",
                cameras="('kinect',)", min_objects=2, max_objects=2)
    base.update(kw)
    return tiny_config(**base)


def _tree(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "world.json"}


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    """Two worlds of one seed, without and with dex-net models."""
    base = tmp_path_factory.mktemp("dexnet_worlds")
    plain, dex = base / "plain", base / "dex"
    generate_world(_cfg(dexnet_models=False), plain, progress=False)
    generate_world(_cfg(dexnet_models=True), dex, progress=False)
    return plain, dex


@pytest.mark.slow  # two small worlds, three dex-net models of 100^3
def test_gsj_world_writes_dexnet_models_deterministically(worlds, tmp_path):
    plain, dex = worlds
    for i in range(2):
        mdir = dex / "models" / f"{i:03d}"
        assert {p.name for p in mdir.iterdir()} == {"nontextured.ply", "nontextured_simplified.ply",
                                                    "textured.obj", "textured.sdf"}
        coarse = trimesh.load(mdir / "nontextured_simplified.ply", force="mesh", process=False)
        full = trimesh.load(mdir / "nontextured.ply", force="mesh", process=False)
        assert full.edges_unique_length.max() <= dexnet.DENSE_MAX_EDGE_M and len(full.vertices) > 100
        values, o, s = dexnet.sdf_grid(coarse)  # the SDF of the mesh gsj reads
        if i == 0:  # dex-net's reader on one 100^3 file (a Python loop over a million lines)
            data, origin, spacing = _sdf_file_read_3d(mdir / "textured.sdf")
            np.testing.assert_array_equal(origin, o)
            assert spacing == s
            np.testing.assert_allclose(data, values, rtol=0, atol=5.0001e-8)
        else:
            head = (mdir / "textured.sdf").read_text().splitlines()[:3]
            assert head == ["100 100 100", " ".join(map(repr, o.tolist())), repr(s)]
    again = tmp_path / "again"
    generate_world(_cfg(dexnet_models=True), again, progress=False)
    assert _tree(again) == _tree(dex)
    # resume rewrites a deleted SDF / OBJ identically, and nothing else
    shutil.copytree(dex, tmp_path / "r")
    r = tmp_path / "r"
    (r / "models/001/textured.sdf").unlink()
    (r / "models/000/textured.obj").unlink()
    generate_world(_cfg(dexnet_models=True), r, resume=True, progress=False)
    assert _tree(r) == _tree(dex)


@pytest.mark.slow  # two small worlds, three dex-net models of 100^3
def test_dexnet_models_leave_gsjs_own_meshes_and_labels_unchanged(worlds):
    from gsj.grasps import make_grasps
    from gsj.labels import evaluate_view_grasps

    plain, dex = worlds
    a, b = _tree(plain), _tree(dex)
    # every scene file identical; gsj reads nontextured_simplified.ply, the very bytes the
    # loader read from nontextured.ply before dex-net models existed
    assert {k: v for k, v in a.items() if k.startswith("scenes/")} == \
        {k: v for k, v in b.items() if k.startswith("scenes/")}
    for i in range(2):
        assert b[f"models/{i:03d}/nontextured_simplified.ply"] == a[f"models/{i:03d}/nontextured_simplified.ply"]
        # the dense PLY (graspnetAPI's vertex cloud) is written with or without dex-net models
        assert b[f"models/{i:03d}/nontextured.ply"] == a[f"models/{i:03d}/nontextured.ply"]
        assert a[f"models/{i:03d}/nontextured_simplified.ply"] != a[f"models/{i:03d}/nontextured.ply"]
        assert graspnet.model_path(dex, i).name == "nontextured_simplified.ply"
    view_a, view_b = (graspnet.load_view(r, 0, "kinect", 0) for r in (plain, dex))
    meshes_a, meshes_b = (graspnet.load_meshes(r, view_a.object_ids) for r in (plain, dex))
    for i in meshes_a:
        np.testing.assert_array_equal(meshes_a[i].vertices, meshes_b[i].vertices)
        np.testing.assert_array_equal(meshes_a[i].faces, meshes_b[i].faces)
    # the labels of grasps on a view: identical, array for array
    # top-down grasps at observed object points, closing axis every 30 degrees
    from gsj.labels.evaluate import table_from_view

    R_cam_table = table_from_view(view_a)[:3, :3]
    ang = np.deg2rad(np.arange(0, 180, 30))
    ys = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1)
    xs = np.broadcast_to([0.0, 0.0, -1.0], ys.shape)
    R = np.einsum("ij,njk->nik", R_cam_table, np.stack([xs, ys, np.cross(xs, ys)], axis=2))
    pts, ids = graspnet.observed_points(view_a, per_object=True, clean=True)
    t = pts[np.random.default_rng(0).choice(np.flatnonzero(ids >= 0), 60, replace=False)]
    g = make_grasps(np.tile(R, (len(t), 1, 1)), np.repeat(t, len(R), 0), 0.08)
    ra, rb = evaluate_view_grasps(g, view_a, meshes_a), evaluate_view_grasps(g, view_b, meshes_b)
    assert set(ra) == set(rb) and np.any(np.asarray(ra["min_friction_ladder"]) > 0)  # some grasps hold
    for k in ra:
        np.testing.assert_array_equal(np.asarray(ra[k]), np.asarray(rb[k]), err_msg=k)


def test_a_model_without_a_watertight_mesh_is_refused_before_writing(tmp_path, monkeypatch, capsys):
    make = objects.make_object_meshes

    def with_an_open_model(rng, cfg):
        meshes = make(rng, cfg)
        m = meshes[1]
        meshes[1] = trimesh.Trimesh(m.vertices, m.faces[:-1], process=False)
        meshes[1].metadata["family"] = "convex_hull"
        return meshes

    monkeypatch.setattr(objects, "make_object_meshes", with_an_open_model)
    out = tmp_path / "w"
    with pytest.raises(GsjError, match=r"^model 1 \(convex_hull\) is not a watertight mesh"):
        generate_world(_cfg(dexnet_models=True), out, progress=False)
    assert not out.exists()


@pytest.mark.slow  # two small worlds, three dex-net models of 100^3
def test_check_for_graspnetapi_names_missing_dexnet_files_and_coarse_plys(worlds, tmp_path):
    plain, dex = worlds

    def report(root):
        r = consumers.check_consumer(root, "graspnetapi", cameras=("kinect",))
        return {kind: n for kind, n, _ in r["missing"]}, r["problems"]

    missing, problems = report(plain)
    assert missing["models/%03d/textured.obj"] == 88 and missing["models/%03d/textured.sdf"] == 88
    assert not [p for p in problems if "coarse" in p]  # the PLYs are dense without dex-net models too
    # a coarse PLY (e.g. a world written before PLYs were densified) is named
    old = tmp_path / "old"
    shutil.copytree(plain, old)
    (old / "models/000/nontextured.ply").write_bytes((old / "models/000/nontextured_simplified.ply").read_bytes())
    missing, problems = report(old)
    coarse = [p for p in problems if "too coarse" in p]
    assert len(coarse) == 1 and coarse[0].startswith("1 x models/%03d/nontextured.ply")
    assert str(old / "models" / "000" / "nontextured.ply") in coarse[0]
    missing, problems = report(dex)
    assert missing["models/%03d/textured.obj"] == 86 and missing["models/%03d/textured.sdf"] == 86
    assert not [p for p in problems if "coarse" in p]
    # gsj itself reads the simplified mesh of a generated world
    gsj_need = consumers.required_files(dex, "gsj", cameras=("kinect",))
    assert "models/%03d/nontextured_simplified.ply" in gsj_need
