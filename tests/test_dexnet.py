"""gsj.labels.dexnet against verbatim transcriptions of dex-net's own rules, on hand-made SDF grids.

The transcriptions below copy graspnetAPI 1.2.11's code line by line (meshpy/sdf.py
``Sdf3D._signed_distance``, ``find_zero_crossing_quadratic``, ``surface_normal``; grasping/grasp.py
``close_fingers``, ``create_line_of_action``, ``find_contact``; contacts.py ``_compute_normal``;
quality.py ``force_closure``; eval_utils.py ``get_grasp_score``), one point and one grasp at a time,
with autolab_core's transforms written out (x_grid = x/res - origin/res on float32 input). The
grids are analytic: a plane (an SDF linear along every line, where dex-net's quadratic fit finds
no crossing) and a sphere.
"""

import math

import numpy as np
import pytest

from gsj.labels import dexnet

RES = 0.002
DIM = 40


def _grid(fn):
    idx = np.arange(DIM)
    origin = np.array([-0.04, -0.04, -0.04])
    X, Y, Z = np.meshgrid(*(origin[k] + RES * idx for k in range(3)), indexing="ij")
    return dexnet.make_sdf(fn(X, Y, Z), origin, RES)


@pytest.fixture(scope="module")
def sphere():
    return _grid(lambda x, y, z: np.sqrt(x * x + y * y + z * z) - 0.02)


@pytest.fixture(scope="module")
def plane():
    n = np.array([0.3, -0.2, 0.9])
    n /= np.linalg.norm(n)
    return _grid(lambda x, y, z: n[0] * x + n[1] * y + n[2] * z - 0.003)


# ------------------------------------------------------------------ verbatim transcriptions
class Ref:
    """dex-net's Sdf3D + grasp code, one point at a time (out-of-bounds: all surface voxels)."""
    min_coords_x = [0, 2, 3, 5]
    max_coords_x = [1, 4, 6, 7]
    min_coords_y = [0, 1, 3, 6]
    max_coords_y = [2, 4, 5, 7]
    min_coords_z = [0, 1, 2, 4]
    max_coords_z = [3, 5, 6, 7]

    def __init__(self, s):
        self.s, self.data_, self.dims_ = s, s.data, s.data.shape
        self.resolution_ = s.resolution
        self.surface_thresh_ = self.resolution_ * np.sqrt(2) / 2

    def to_grid(self, x):
        return (1.0 / self.resolution_) * np.asarray(x, np.float32).astype(np.float64) + (-(1.0 / self.resolution_) * self.s.origin)

    def to_obj(self, x):
        return self.resolution_ * np.asarray(x, np.float32).astype(np.float64) + self.s.origin

    def is_out_of_bounds(self, coords):
        return np.array(coords < 0).any() or np.array(coords >= self.dims_).any()

    def __getitem__(self, coords):
        if self.is_out_of_bounds(coords):
            surface = self.s.surface
            closest = surface[np.argmin(np.linalg.norm(surface - coords, axis=-1))]
            return np.linalg.norm(self.to_obj(closest) - self.to_obj(coords)) + self.data_[tuple(closest)]
        buf = np.zeros(3)
        for k in range(3):
            buf[k] = max(0, min(coords[k], self.dims_[k] - 1))
        min_coords = np.floor(buf)
        max_coords = min_coords + 1
        pts = np.zeros([8, 3], dtype=int)
        pts[self.min_coords_x, 0] = min_coords[0]
        pts[self.max_coords_x, 0] = max_coords[0]
        pts[self.min_coords_y, 1] = min_coords[1]
        pts[self.max_coords_y, 1] = max_coords[1]
        pts[self.min_coords_z, 2] = min_coords[2]
        pts[self.max_coords_z, 2] = max_coords[2]
        sd = 0.0
        for i in range(8):
            p = pts[i, :]
            v = 0.0 if self.is_out_of_bounds(p) else self.data_[p[0], p[1], p[2]]
            w = np.prod(-np.abs(p - buf) + 1)
            sd = sd + w * v
        return sd

    def on_surface(self, coords):
        v = self[coords]
        return (np.abs(v) < self.surface_thresh_), v

    @staticmethod
    def find_zero_crossing_quadratic(x1, y1, x2, y2, x3, y3, eps=1.0):
        v = x2 - x1
        v = v / np.linalg.norm(v)
        t1 = 0
        t2 = (x2 - x1)[v != 0] / v[v != 0]
        t2 = t2[0]
        t3 = (x3 - x1)[v != 0] / v[v != 0]
        t3 = t3[0]
        X = np.array([[t1 ** 2, t1, 1], [t2 ** 2, t2, 1], [t3 ** 2, t3, 1]])
        y_vec = np.array([y1, y2, y3])
        try:
            w = np.linalg.solve(X, y_vec)
        except np.linalg.LinAlgError:
            return None
        possible_t = np.roots(w)
        t_zc = None
        for i in range(possible_t.shape[0]):
            if 0 <= possible_t[i] <= 10 and not np.iscomplex(possible_t[i]):
                t_zc = possible_t[i]
        if np.abs(w[0]) < 1e-10:
            return None
        if t_zc is None:
            t_zc = -w[1] / (2 * w[0])
        if t_zc < -eps or t_zc > eps:
            return None
        return x1 + t_zc * v

    def surface_normal(self, coords, delta=1.5):
        index_coords = np.zeros(3)
        if np.abs(self[coords]) >= self.surface_thresh_:
            return None
        X = []
        dx = -delta
        while dx <= delta:
            dy = -delta
            while dy <= delta:
                dz = -delta
                while dz <= delta:
                    d = np.array([dx, dy, dz])
                    if dx != 0 or dy != 0 or dz != 0:
                        d = delta * d / np.linalg.norm(d)
                    index_coords[0] = coords[0] + d[0]
                    index_coords[1] = coords[1] + d[1]
                    index_coords[2] = coords[2] + d[2]
                    sdf_val = self[index_coords]
                    if np.abs(sdf_val) < self.surface_thresh_:
                        X.append([index_coords[0], index_coords[1], index_coords[2], sdf_val])
                    dz += delta
                dy += delta
            dx += delta
        X.sort(key=lambda x: x[3])
        X = np.array(X)[:, :3]
        A = X - np.mean(X, axis=0)
        U, S, V = np.linalg.svd(A.T)
        return U[:, 2]

    def line_of_action(self, g, axis, width, num_samples):
        num_samples = max(num_samples, 3)
        loa = [g + t * axis for t in np.linspace(0, float(width) / 2 - float(0) / 2, num=num_samples)]
        return list(self.to_grid(np.array(loa)))

    def find_contact(self, line_of_action):
        contact_found, pt_zc = False, None
        num_pts = len(line_of_action)
        sdf_here = sdf_before = 0
        pt_grid = pt_before = None
        i = 0
        while i < num_pts and not contact_found:
            pt_before_before = pt_before
            pt_before = pt_grid
            sdf_before_before = sdf_before
            sdf_before = sdf_here
            pt_grid = line_of_action[i]
            on_surface, sdf_here = self.on_surface(pt_grid)
            if on_surface:
                contact_found = True
                if i == 0:
                    pt_after = line_of_action[i + 1]
                    sdf_after = self[pt_after]
                    pt_after_after = line_of_action[i + 2]
                    sdf_after_after = self[pt_after_after]
                    pt_zc = self.find_zero_crossing_quadratic(pt_grid, sdf_here, pt_after, sdf_after,
                                                              pt_after_after, sdf_after_after)
                    if pt_zc is None or np.abs(sdf_after) < np.abs(sdf_here):
                        contact_found = False
                elif i == len(line_of_action) - 1:
                    pt_zc = self.find_zero_crossing_quadratic(pt_before_before, sdf_before_before, pt_before,
                                                              sdf_before, pt_grid, sdf_here)
                    if pt_zc is None:
                        contact_found = False
                else:
                    pt_after = line_of_action[i + 1]
                    sdf_after = self[pt_after]
                    pt_zc = self.find_zero_crossing_quadratic(pt_before, sdf_before, pt_grid, sdf_here, pt_after,
                                                              sdf_after)
                    if pt_zc is None or np.abs(sdf_after) < np.abs(sdf_here):
                        contact_found = False
            i = i + 1
        if not contact_found:
            return False, None, None
        point = self.to_obj(pt_zc)                   # Contact3D(obj, pt_zc_world)
        as_grid = self.to_grid(point)                # _compute_normal
        if not self.on_surface(as_grid)[0]:
            return False, None, None
        normal = self.surface_normal(as_grid)
        if normal is None:
            return False, None, None
        return True, point, np.asarray(normal, np.float32).astype(np.float64)

    def close_fingers(self, center, axis, width):
        num_samples = int(2 * float((1.0 / self.resolution_) * width) / 2)
        g1, g2 = center - (width / 2.0) * axis, center + (width / 2.0) * axis
        f1, p1, n1 = self.find_contact(self.line_of_action(g1, axis, width, num_samples))
        f2, p2, n2 = self.find_contact(self.line_of_action(g2, -axis, width, num_samples))
        return f1 and f2, (p1, n1), (p2, n2)

    @staticmethod
    def force_closure(c1, c2, friction_coef):
        (p1, n1), (p2, n2) = c1, c2
        if p1 is None or p2 is None or n1 is None or n2 is None:
            return 0
        n1, n2 = -n1, -n2
        if (p1 == p2).all():
            return 0
        for normal, contact, other_contact in [(n1, p1, p2), (n2, p2, p1)]:
            diff = other_contact - contact
            normal_proj = abs(normal.dot(diff)) / np.linalg.norm(normal)
            alpha = np.arccos(normal_proj / np.linalg.norm(diff))
            if alpha > np.arctan(friction_coef):
                return 0
        return 1

    def grasp_score(self, center, axis, width, fc_list=(1.2, 1.0, 0.8, 0.6, 0.4, 0.2)):
        found, c1, c2 = self.close_fingers(center, axis, width)
        tmp, is_fc = False, False
        quality = -1
        for ind_, value_fc in enumerate(fc_list):
            value_fc = round(value_fc, 2)
            tmp = is_fc
            is_fc = found and self.force_closure(c1, c2, value_fc)
            if tmp and not is_fc:
                quality = round(fc_list[ind_ - 1], 2)
                break
            elif is_fc and value_fc == fc_list[-1]:
                quality = value_fc
                break
            elif value_fc == fc_list[0] and not is_fc:
                break
        return quality


def _random_grasps(rng, n, spread=0.012):
    c = rng.normal(scale=spread, size=(n, 3))
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return c, a, rng.uniform(0.02, 0.1, n)


# ------------------------------------------------------------------ tests
def test_sdf_values_are_dexnets_trilinear_rule_inside_and_outside_the_grid(sphere):
    ref = Ref(sphere)
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform(0, DIM - 1, (200, 3)), rng.uniform(-3, DIM + 2, (40, 3)),
                          [[DIM - 1, 5, 5], [DIM - 0.5, 3.2, 7.1], [0, 0, 0]]])
    got = dexnet.sdf_at(sphere, pts)
    want = np.array([ref[p] for p in pts])
    np.testing.assert_array_equal(got, want)
    # at grid points it is the grid value
    np.testing.assert_array_equal(dexnet.sdf_at(sphere, [[3.0, 4.0, 5.0]]), sphere.data[3, 4, 5])


def test_zero_crossing_quadratic_rule(sphere, plane):
    ref = Ref(sphere)
    rng = np.random.default_rng(1)
    x1 = rng.uniform(5, 30, (300, 3))
    v = rng.normal(size=(300, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    step = rng.uniform(0.3, 0.8, 300)[:, None]
    x2, x3 = x1 + step * v, x1 + 2 * step * v
    for s in (sphere, plane):
        y = [dexnet.sdf_at(s, x) for x in (x1, x2, x3)]
        ok, zc = dexnet.zero_crossing_quadratic(x1, y[0], x2, y[1], x3, y[2])
        want = [Ref.find_zero_crossing_quadratic(x1[i], y[0][i], x2[i], y[1][i], x3[i], y[2][i]) for i in range(300)]
        assert ok.tolist() == [w is not None for w in want]
        np.testing.assert_array_equal(zc[ok], np.array([w for w in want if w is not None]).reshape(-1, 3))
    # a linear SDF along the line (a plane inside one cell): |w0| < 1e-10 -> no crossing, as dex-net
    x1 = np.array([[10.1, 10.2, 10.3]])
    d = np.array([[1.0, 0.0, 0.0]])
    ok, _ = dexnet.zero_crossing_quadratic(x1, 0.001, x1 + 0.5 * d, 0.0005, x1 + d, 0.0)
    assert not ok[0] and Ref.find_zero_crossing_quadratic(x1[0], 0.001, (x1 + 0.5 * d)[0], 0.0005,
                                                          (x1 + d)[0], 0.0) is None
    # a true parabola: the root in [0, 1] comes back (t = 0.5 on a unit line from x1)
    ok, zc = dexnet.zero_crossing_quadratic(x1, -0.25, x1 + 0.5 * d, 0.0, x1 + d, 0.75)
    assert ok[0]
    np.testing.assert_allclose(zc[0], x1[0] + 0.5 * d[0])


def test_normals_are_dexnets_plane_fit(sphere):
    ref = Ref(sphere)
    rng = np.random.default_rng(2)
    u = rng.normal(size=(60, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts_obj = 0.02 * u + rng.normal(scale=2e-4, size=(60, 3))
    grid = ref.to_grid(pts_obj)
    ok, point, normal = dexnet.contact_normals(sphere, grid)
    for i in range(60):
        as_grid = ref.to_grid(ref.to_obj(grid[i]))
        on = ref.on_surface(as_grid)[0]
        assert ok[i] == on
        if on:
            n = ref.surface_normal(as_grid)
            np.testing.assert_allclose(np.abs(normal[i] @ n), 1.0, atol=1e-6)
    # and it is near the sphere's radial direction, up to the plane fit's error (degrees, as on meshes)
    cos = np.abs(np.einsum("ij,ij->i", normal[ok], u[ok]))
    assert np.median(cos) > 0.995 and cos.min() > 0.95, np.degrees(np.arccos(np.clip(cos, 0, 1)))
    assert ok.sum() > 40


@pytest.mark.parametrize("grid", ["sphere", "plane"])
def test_close_fingers_and_ladder_equal_the_transcription(grid, request):
    s = request.getfixturevalue(grid)
    ref = Ref(s)
    rng = np.random.default_rng(3)
    c, a, w = _random_grasps(rng, 60)
    got = dexnet.close_fingers(s, c, a, w)
    score = dexnet.ladder_score(got["found"], got["p1"], got["n1"], got["p2"], got["n2"])
    n_found = 0
    for i in range(len(c)):
        f, (p1, n1), (p2, n2) = ref.close_fingers(c[i], a[i], w[i])
        assert got["found"][i] == f, i
        if f:
            n_found += 1
            np.testing.assert_array_equal(got["p1"][i], p1)
            np.testing.assert_array_equal(got["p2"][i], p2)
            np.testing.assert_allclose(np.abs(got["n1"][i] @ n1), 1.0, atol=1e-6)
        assert math.isclose(score[i], ref.grasp_score(c[i], a[i], w[i]), rel_tol=1e-6), i
    if grid == "sphere":
        assert n_found > 20
        # contacts lie on the sphere (to a fraction of a cell)
        f = got["found"]
        r = np.linalg.norm(got["p1"][f], axis=1)
        assert np.all(np.abs(r - 0.02) < 0.5 * RES)
    else:
        # inside the grid a plane's SDF is linear along every line: dex-net's quadratic fit finds no
        # crossing (|w0| < 1e-10); a contact is found only off the grid (the nearest-voxel rule there)
        f = got["found"]
        g = np.concatenate([dexnet.obj_to_grid(s, got["p1"][f]), dexnet.obj_to_grid(s, got["p2"][f])])
        off = np.any((g < 0) | (g > DIM - 1), axis=1).reshape(2, -1).any(axis=0)
        assert off.all() and n_found <= 3, (n_found, off)


def test_ladder_walk_on_known_angles():
    # contacts 2 cm apart along x; normals tilted by known angles at contact 1
    ang = np.radians([0.0, 10.0, 25.0, 35.0, 45.0, 55.0, 70.0])
    n = len(ang)
    p1, p2 = np.zeros((n, 3)), np.tile([0.02, 0, 0], (n, 1))
    n1 = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], 1)
    n2 = np.tile([1.0, 0, 0], (n, 1))
    score = dexnet.ladder_score(np.ones(n, bool), p1, n1, p2, n2)
    # smallest mu with atan(mu) >= angle: tan 10 = 0.18 -> 0.2; tan 25 = 0.47 -> 0.6; tan 35 = 0.70 -> 0.8;
    # tan 45 = 1.0 -> 1.0; tan 55 = 1.43 -> -1; tan 70 -> -1
    np.testing.assert_allclose(score, [0.2, 0.2, 0.6, 0.8, 1.0, -1, -1], rtol=1e-6)
    # coincident contacts and missing contacts fail
    assert dexnet.ladder_score([True], p1[:1], n1[:1], p1[:1], n2[:1])[0] == -1
    assert dexnet.ladder_score([False], p1[:1], n1[:1], p2[:1], n2[:1])[0] == -1


def test_sdf_file_round_trip(tmp_path, sphere):
    from gsj.errors import GsjError
    from gsj.world import dexnet as world_dexnet

    path = tmp_path / "textured.sdf"
    path.write_bytes(world_dexnet.encode_sdf(sphere.data, sphere.origin, sphere.resolution))
    back = dexnet.read_sdf(path)
    np.testing.assert_allclose(back.data, sphere.data, atol=6e-8)
    np.testing.assert_array_equal(back.origin, sphere.origin)
    assert back.resolution == sphere.resolution
    bad = tmp_path / "bad.sdf"
    bad.write_text("40 40 40\n0 0 0\n0.002\n0.1\n")
    with pytest.raises(GsjError, match="truncated"):
        dexnet.read_sdf(bad)


def test_posevector_pose_is_the_quaternions_rotation_in_float32():
    q = np.array([0.28696332, 0.53689543, -0.57457242, -0.54704835])
    q /= np.linalg.norm(q)
    T = dexnet.posevector_pose([0.1, -0.2, 0.5], q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    assert T.dtype == np.float32
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-6)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 0.5], atol=1e-7)
