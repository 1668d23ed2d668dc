"""dex-net's contact model, exactly as graspnetAPI 1.2.11 scores a grasp, vectorised over grasps.

graspnetAPI's ``eval_utils.get_grasp_score`` asks dex-net's ``PointGraspMetrics3D.grasp_quality``
(force closure, ``get_config()``) at mu = 1.2, 1.0, ..., 0.2; each call closes the fingers on the
object's SDF (``models/%03d/textured.sdf``, SDFGen's grid as ``SdfFile._read_3d`` reads it). This
module transcribes, rule for rule, the code on that path (graspnetAPI/utils/dexnet/grasping/):

* **grid** (``meshpy/sdf.py`` ``Sdf3D``): obj -> grid ``x / res - origin / res`` and grid -> obj
  ``res x + origin`` (autolab_core's SimilarityTransform, the input cast to float32 first, as
  ``transform_pt_obj_to_grid`` / ``transform_pt_grid_to_obj`` do); ``surface_thresh = res sqrt(2)/2``.
* **SDF value** (``Sdf3D._signed_distance``): coordinates clamped to [0, dims-1], trilinear over the
  8 corners in dex-net's corner order (a corner outside the grid counts 0), summed in that order.
  Outside the grid dex-net takes the distance to the nearest of 1000 *randomly drawn* surface
  voxels plus that voxel's value; we take the nearest of all surface voxels (deterministic; on
  SDFGen's padded grid such points are >= padding cells from the surface, never on it, so the
  value decides nothing).
* **lines of action** (``grasp.py`` ``close_fingers`` / ``create_line_of_action``): ``n =
  max(int(2 (w / res) / 2), 3)`` samples ``g + t axis``, t = linspace(0, w/2, n), from each jaw
  (g1 = c - w/2 axis moving +axis, g2 = c + w/2 axis moving -axis): each jaw only to the centre.
* **contact** (``find_contact``): the first sample i with |sdf| < surface_thresh whose zero
  crossing ``find_zero_crossing_quadratic`` accepts (through samples i-1, i, i+1; i, i+1, i+2 at
  the first; i-2, i-1, i at the last), and, except at the last, |sdf(i+1)| >= |sdf(i)|; else the
  march goes on. The quadratic rule: t along the unit line from the first point, measured on its
  first non-zero coordinate; w = solve(Vandermonde, sdf); the last real root of ``np.roots(w)``
  in [0, 10]; none if |w0| < 1e-10 (an SDF linear along the line: flat faces); no root -> the
  vertex -w1 / (2 w0); rejected if t is outside [-1, 1].
* **normal** (``Contact3D._compute_normal``, ``Sdf3D.surface_normal``): the contact (grid -> obj
  -> grid, float32 casts) must be on the surface, else no contact; the SDF is read at the 27
  points coords + 1.5 d / |d| (d in {-1.5, 0, 1.5}^3, d = 0 unscaled); those on the surface,
  sorted by value, centred, and the normal is the third left singular vector of their SVD.
* **force closure** (``quality.py`` ``force_closure``, ``use_abs_value``): at each contact
  alpha = arccos(|n . d| / |n| / |d|) against arctan(mu); coincident contacts fail; the ladder
  walk of ``get_grasp_score`` (monotone in mu here: the smallest passing mu, -1 if 1.2 fails).

Everything runs on (grasps, samples) arrays: no Python loop over grasps (loops over the 8
corners, the 27 normal offsets and the <= 27 surface-point counts only).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from gsj.errors import GsjError

FC_LIST = (1.2, 1.0, 0.8, 0.6, 0.4, 0.2)   # get_grasp_score's walk, largest first
SAMPLES_PER_GRID = 2                      # Grasp.samples_per_grid
NORMAL_DELTA = 1.5                        # Sdf3D.surface_normal(delta=1.5)
QUAD_EPS = 1.0                            # find_zero_crossing_quadratic(eps=1.0)
# corners of the trilinear stencil in Sdf3D's order (min_coords_x = [0, 2, 3, 5], ...): 1 = max
_CORNERS = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1),
                     (1, 1, 1)], dtype=np.int64)


def _normal_offsets(delta: float = NORMAL_DELTA) -> np.ndarray:
    """The 27 offsets of Sdf3D.surface_normal, computed by its own loop (same floats, same order)."""
    out = []
    dx = -delta
    while dx <= delta:
        dy = -delta
        while dy <= delta:
            dz = -delta
            while dz <= delta:
                d = np.array([dx, dy, dz])
                if dx != 0 or dy != 0 or dz != 0:
                    d = delta * d / np.linalg.norm(d)
                out.append(d)
                dz += delta
            dy += delta
        dx += delta
    return np.array(out)


_OFFSETS = _normal_offsets()


class DexSdf(NamedTuple):
    """An SDFGen grid as dex-net holds it: data[i, j, k] (metres) at origin + res (i, j, k)."""
    data: np.ndarray          # (nx, ny, nz) float64
    origin: np.ndarray        # (3,) float64
    resolution: float
    surface: np.ndarray       # (K, 3) int64 grid indices with |data| < surface_thresh (row-major order)
    padded: np.ndarray        # data with a zero layer past the high end of each axis, raveled (corner gathers)
    near: np.ndarray          # (nx, ny, nz) bool: the cell at this low corner may hold |sdf| < surface_thresh

    @property
    def surface_thresh(self) -> float:
        return self.resolution * np.sqrt(2) / 2


def make_sdf(data, origin, resolution) -> DexSdf:
    """A ``DexSdf`` from values (nx, ny, nz), origin (3,), spacing; ValueError on bad shapes."""
    data = np.asarray(data, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    resolution = float(resolution)
    if data.ndim != 3 or min(data.shape) < 2 or origin.shape != (3,) or not resolution > 0:
        raise ValueError(f"SDF grid of shape {data.shape}, origin {origin.shape}, resolution {resolution}")
    thresh = resolution * np.sqrt(2) / 2
    surface = np.stack(np.nonzero(np.abs(data) < thresh), axis=1).astype(np.int64)
    padded = np.zeros(tuple(d + 1 for d in data.shape))
    padded[:-1, :-1, :-1] = data
    # a trilinear value lies between its cell's smallest and largest corner value (the weights are
    # convex), so a cell whose corners all lie beyond +-thresh holds no surface point (margin: rounding)
    nx, ny, nz = data.shape
    corners = [padded[cx:cx + nx, cy:cy + ny, cz:cz + nz] for cx, cy, cz in _CORNERS.tolist()]
    lo, hi = np.minimum.reduce(corners), np.maximum.reduce(corners)
    margin = thresh * 1e-9 + 1e-15
    near = (lo < thresh + margin) & (hi > -thresh - margin)
    return DexSdf(data, origin, resolution, surface, padded.ravel(), near)


def _parse_values(body: bytes) -> np.ndarray:
    """One float a line. Fast path for gsj's fixed-point lines (' 0.0123457' / '-0.0123457': digits
    / 1e7 is the correctly rounded decimal, the float() of the line); else a plain parse."""
    n = len(body) // 11
    if n and len(body) in (11 * n, 11 * n - 1):
        a = np.frombuffer(body + b"\n" * (11 * n - len(body)), np.uint8).reshape(n, 11)
        digits = a[:, [1, 3, 4, 5, 6, 7, 8, 9]].astype(np.int64) - ord("0")
        if (np.all((a[:, 0] == ord(" ")) | (a[:, 0] == ord("-"))) and np.all(a[:, 2] == ord("."))
                and np.all(a[:, 10] == ord("\n")) and np.all((digits >= 0) & (digits <= 9))):
            units = digits @ (10 ** np.arange(7, -1, -1, dtype=np.int64))
            return np.where(a[:, 0] == ord("-"), -1.0, 1.0) * (units / 1e7)
    return np.array(body.split(), dtype=np.float64)


def read_sdf(path) -> DexSdf:
    """SDFGen's text file (``SdfFile._read_3d``: 'nx ny nz', 'ox oy oz', 'dx', values x fastest)."""
    path = Path(path)
    try:
        text = path.read_bytes().split(b"\n", 3)
        dims = [int(x) for x in text[0].split()]
        origin = [float(x) for x in text[1].split()]
        res = float(text[2])
        values = _parse_values(text[3]) if len(text) > 3 else np.zeros(0)
    except (OSError, ValueError, IndexError) as e:
        raise GsjError(f"{path}: not an SDFGen .sdf file (header 'nx ny nz' / 'ox oy oz' / 'dx', then "
                       f"one value a line): {e}; remake it with `gsj world ... --config.dexnet_models=true`") from None
    if len(dims) != 3 or len(origin) != 3 or min(dims) < 2 or values.size != int(np.prod(dims)) or not res > 0:
        raise GsjError(f"{path}: SDFGen header says {dims} x {origin} x {res} but the file holds "
                       f"{values.size} values; the file is truncated or not an SDF")
    if not np.all(np.isfinite(values)):
        raise GsjError(f"{path}: SDF has non-finite values")
    return make_sdf(values.reshape(dims, order="F"), origin, res)


def sdf_of_mesh(mesh) -> DexSdf:
    """The SDF graspnetAPI would read for ``mesh``: gsj's exact SDF on SDFGen's 100^3 grid
    (``gsj.world.dexnet.sdf_grid``), rounded to the 1e-7 m of the file it would be written to."""
    from gsj.world import dexnet as world_dexnet

    values, origin, spacing = world_dexnet.sdf_grid(mesh)
    return make_sdf(np.rint(values * 1e7) / 1e7, origin, spacing)


# ----------------------------------------------------------------------------- grid transforms
def obj_to_grid(sdf: DexSdf, x) -> np.ndarray:
    """transform_pt_obj_to_grid: float32 input, then s x + t with s = 1/res, t = -s origin."""
    s = 1.0 / sdf.resolution
    t = -s * sdf.origin
    return s * np.asarray(x, dtype=np.float32).astype(np.float64) + t


def grid_to_obj(sdf: DexSdf, x) -> np.ndarray:
    """transform_pt_grid_to_obj: float32 input, then res x + origin."""
    return sdf.resolution * np.asarray(x, dtype=np.float32).astype(np.float64) + sdf.origin


def sdf_at(sdf: DexSdf, coords) -> np.ndarray:
    """Sdf3D._signed_distance at grid coordinates coords (..., 3) (float): (...,) float64."""
    c = np.asarray(coords, dtype=np.float64)
    shape = c.shape[:-1]
    c = c.reshape(-1, 3)
    dims = np.asarray(sdf.data.shape)
    out = np.zeros(c.shape[0])
    oob = np.any(c < 0, axis=1) | np.any(c >= dims, axis=1)
    inb = ~oob
    if inb.any():
        buf = np.clip(c[inb], 0, dims - 1)
        lo = np.floor(buf)
        # per axis the weights of the low / high corner, -|p - buf| + 1 as dex-net computes them
        f = (-np.abs(lo - buf) + 1, -np.abs((lo + 1) - buf) + 1)
        # a corner past the high end reads the padded zero layer (dex-net: out of bounds -> 0)
        s1, s2 = dims[1] + 1, dims[2] + 1
        li = lo.astype(np.int64)
        base = (li[:, 0] * s1 + li[:, 1]) * s2 + li[:, 2]
        sd = np.zeros(buf.shape[0])
        for cx, cy, cz in _CORNERS.tolist():
            v = sdf.padded[base + ((cx * s1 + cy) * s2 + cz)]
            w = (f[cx][:, 0] * f[cy][:, 1]) * f[cz][:, 2]
            sd = sd + w * v
        out[inb] = sd
    if oob.any():
        if len(sdf.surface) == 0:
            raise GsjError("SDF has no surface voxels (|value| < res sqrt(2)/2): not an object's SDF")
        _, k = _surface_tree(sdf).query(c[oob])
        near = sdf.surface[k]
        out[oob] = (np.linalg.norm(grid_to_obj(sdf, near) - grid_to_obj(sdf, c[oob]), axis=1)
                    + sdf.data[near[:, 0], near[:, 1], near[:, 2]])
    return out.reshape(shape)


_TREES: dict = {}


def _surface_tree(sdf: DexSdf):
    """A KD-tree of the SDF's surface voxels (grid coordinates), cached per SDF."""
    from scipy.spatial import cKDTree

    key = id(sdf.surface)
    hit = _TREES.get(key)
    if hit is None or hit[0] is not sdf.surface:
        if len(_TREES) > 64:
            _TREES.clear()
        hit = _TREES[key] = (sdf.surface, cKDTree(sdf.surface.astype(np.float64)))
    return hit[1]


def _norm3(v: np.ndarray) -> np.ndarray:
    return np.sqrt((v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1]) + v[..., 2] * v[..., 2])


# ----------------------------------------------------------------------------- zero crossing
def zero_crossing_quadratic(x1, y1, x2, y2, x3, y3, eps: float = QUAD_EPS):
    """Sdf3D.find_zero_crossing_quadratic for K triples at once.

    x1, x2, x3 (K, 3) grid points on a line, y1, y2, y3 (K,) SDF values. Returns (ok (K,) bool,
    x_zc (K, 3)): ok False where dex-net returns None.
    """
    x1, x2, x3 = (np.asarray(a, np.float64).reshape(-1, 3) for a in (x1, x2, x3))
    y = np.stack([np.asarray(a, np.float64).reshape(-1) for a in (y1, y2, y3)], axis=1)
    k = x1.shape[0]
    ok = np.zeros(k, bool)
    x_zc = np.full((k, 3), np.nan)
    if k == 0:
        return ok, x_zc
    d = x2 - x1
    with np.errstate(divide="ignore", invalid="ignore"):
        v = d / _norm3(d)[:, None]
    nz = v != 0
    first = np.argmax(nz, axis=1)
    r = np.arange(k)
    valid = nz.any(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t2 = d[r, first] / v[r, first]
        t3 = (x3 - x1)[r, first] / v[r, first]
    X = np.zeros((k, 3, 3))
    X[:, 0, 2] = 1.0
    X[:, 1] = np.stack([t2 ** 2, t2, np.ones(k)], axis=1)
    X[:, 2] = np.stack([t3 ** 2, t3, np.ones(k)], axis=1)
    valid &= np.isfinite(t2) & np.isfinite(t3) & (t2 != 0) & (t3 != 0) & (t2 != t3) & np.all(np.isfinite(y), 1)
    w = np.full((k, 3), np.nan)
    if valid.any():
        try:
            w[valid] = np.linalg.solve(X[valid], y[valid][:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:   # a singular row in the batch: solve row by row (rare)
            for i in np.flatnonzero(valid):
                try:
                    w[i] = np.linalg.solve(X[i], y[i])
                except np.linalg.LinAlgError:
                    valid[i] = False
    a, b, c = w[:, 0], w[:, 1], w[:, 2]
    valid &= ~(np.abs(a) < 1e-10)          # "if no positive roots find min": None when |w0| < 1e-10
    valid &= np.isfinite(w).all(axis=1)
    # np.roots(w) (a != 0 here): companion eigenvalues; c == 0 -> [-b/a, 0]; b == c == 0 -> [0, 0]
    roots = np.full((k, 2), np.nan + 0j)
    gen = valid & (c != 0)
    if gen.any():
        A = np.zeros((int(gen.sum()), 2, 2))
        A[:, 0, 0] = -b[gen] / a[gen]
        A[:, 0, 1] = -c[gen] / a[gen]
        A[:, 1, 0] = 1.0
        roots[gen] = np.linalg.eigvals(A)
    lin = valid & (c == 0) & (b != 0)
    roots[lin, 0] = -b[lin] / a[lin]
    roots[lin, 1] = 0.0
    zero = valid & (c == 0) & (b == 0)
    roots[zero] = 0.0
    real = (roots.imag == 0) & (roots.real >= 0) & (roots.real <= 10)
    t = np.where(real[:, 1], roots[:, 1].real, np.where(real[:, 0], roots[:, 0].real, np.nan))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(np.isnan(t), -b / (2 * a), t)
    valid &= ~((t < -eps) | (t > eps)) & np.isfinite(t)
    ok[valid] = True
    x_zc[valid] = x1[valid] + t[valid, None] * v[valid]
    return ok, x_zc


# ----------------------------------------------------------------------------- contacts
def lines_of_action(sdf: DexSdf, centers, axes, widths):
    """Both jaws' lines of action in grid coordinates (close_fingers / create_line_of_action).

    centers, axes (N, 3) object frame (axes unit), widths (N,) metres. Returns (L1, L2 (N, M, 3),
    n (N,) int samples per line; entries past n[i] are NaN).
    """
    centers = np.asarray(centers, np.float64).reshape(-1, 3)
    axes = np.asarray(axes, np.float64).reshape(-1, 3)
    w = np.asarray(widths, np.float64).reshape(-1)
    s = 1.0 / sdf.resolution
    n = np.maximum((SAMPLES_PER_GRID * (s * w) / 2).astype(np.int64), 3)
    m = int(n.max()) if n.size else 3
    kk = np.arange(m)
    stop = w / 2 - 0.0 / 2
    step = stop / (n - 1)
    t = kk[None, :] * step[:, None]
    t = np.where(kk[None, :] == (n - 1)[:, None], stop[:, None], t)          # linspace's last = stop
    t = np.where(kk[None, :] < n[:, None], t, np.nan)
    g1 = centers - (w / 2.0)[:, None] * axes
    g2 = centers + (w / 2.0)[:, None] * axes
    L1 = obj_to_grid(sdf, g1[:, None, :] + t[:, :, None] * axes[:, None, :])
    L2 = obj_to_grid(sdf, g2[:, None, :] + t[:, :, None] * (-axes)[:, None, :])
    return L1, L2, n


def find_contacts(sdf: DexSdf, L: np.ndarray, n: np.ndarray):
    """ParallelJawPtGrasp3D.find_contact on N lines at once (L (N, M, 3) grid, n (N,) lengths).

    Returns (found (N,) bool, point (N, 3) grid coordinates of the zero crossing, NaN if none).
    The normal check (Contact3D) is ``contact_normals``'s.
    """
    N, M = L.shape[:2]
    S = np.full((N, M), np.nan)
    valid = np.arange(M)[None, :] < n[:, None]
    # exact values only where a sample may be on the surface (its cell, ``DexSdf.near``; off the grid:
    # always) and at the neighbours find_contact reads around such a sample (i-2 .. i+2)
    maybe = np.zeros((N, M), bool)
    pts = L[valid]
    dims = np.asarray(sdf.data.shape)
    oob = np.any(pts < 0, axis=1) | np.any(pts >= dims, axis=1)
    li = np.floor(np.clip(pts, 0, dims - 1)).astype(np.int64)
    # off the grid the value is >= the distance to the grid's box less thresh (the nearest surface
    # voxel lies inside the box; its |value| < thresh): on the surface only within 2 thresh of the box
    box = np.linalg.norm(np.maximum(np.maximum(-pts, pts - (dims - 1)), 0), axis=1) * sdf.resolution
    maybe[valid] = np.where(oob, box < 2 * sdf.surface_thresh * (1 + 1e-6) + 1e-12,
                            sdf.near[li[:, 0], li[:, 1], li[:, 2]])
    need = maybe.copy()
    for sh in (1, 2):
        need[:, sh:] |= maybe[:, :-sh]
        need[:, :-sh] |= maybe[:, sh:]
    need &= valid
    S[need] = sdf_at(sdf, L[need])
    on = need & maybe & (np.abs(S) < sdf.surface_thresh)
    rows, idx = np.nonzero(on)                  # candidate (line, sample) pairs, row-major
    last = idx == n[rows] - 1
    i0 = np.where(idx == 0, 0, np.where(last, idx - 2, idx - 1))
    a, b, c = i0, i0 + 1, i0 + 2
    ok, zc = zero_crossing_quadratic(L[rows, a], S[rows, a], L[rows, b], S[rows, b], L[rows, c], S[rows, c])
    nxt = np.minimum(idx + 1, M - 1)
    ok &= last | ~(np.abs(S[rows, nxt]) < np.abs(S[rows, idx]))
    found = np.zeros(N, bool)
    pt = np.full((N, 3), np.nan)
    if ok.any():
        r_ok, z_ok = rows[ok], zc[ok]
        firsts = np.ones(r_ok.size, bool)
        firsts[1:] = r_ok[1:] != r_ok[:-1]       # row-major: the first accepted sample of each line
        found[r_ok[firsts]] = True
        pt[r_ok[firsts]] = z_ok[firsts]
    return found, pt


def contact_normals(sdf: DexSdf, pt_grid: np.ndarray):
    """Contact3D: the contact in the object frame and dex-net's normal there (K contacts).

    pt_grid (K, 3) zero crossings (grid). Returns (ok (K,) bool: the normal exists, point (K, 3)
    object frame, normal (K, 3) object frame (unit up to float32 rounding; its sign is dex-net's
    only up to the flips that force closure ignores)).
    """
    pt_grid = np.asarray(pt_grid, np.float64).reshape(-1, 3)
    K = pt_grid.shape[0]
    point = grid_to_obj(sdf, pt_grid)
    normal = np.full((K, 3), np.nan)
    if K == 0:
        return np.zeros(0, bool), point, normal
    coords = obj_to_grid(sdf, point)
    ok = np.abs(sdf_at(sdf, coords)) < sdf.surface_thresh
    P = coords[:, None, :] + _OFFSETS[None, :, :]              # (K, 27, 3)
    vals = sdf_at(sdf, P)
    on = np.abs(vals) < sdf.surface_thresh
    count = on.sum(axis=1)
    for cnt in np.unique(count[ok]).tolist():
        rows = np.flatnonzero(ok & (count == cnt))
        sel = on[rows]
        # the kept points in offset order, then sorted by value (Python's stable list.sort)
        order = np.argsort(~sel, axis=1, kind="stable")[:, :cnt]
        v = np.take_along_axis(vals[rows], order, axis=1)
        order = np.take_along_axis(order, np.argsort(v, axis=1, kind="stable"), axis=1)
        X = np.take_along_axis(P[rows], order[:, :, None], axis=1)             # (R, cnt, 3)
        acc = X[:, 0, :].copy()
        for j in range(1, cnt):
            acc = acc + X[:, j, :]
        A = X - (acc / cnt)[:, None, :]
        U = np.linalg.svd(np.swapaxes(A, 1, 2))[0]                             # (R, 3, 3)
        normal[rows] = U[:, :, 2]
    normal = np.asarray(normal, np.float32).astype(np.float64)      # grid -> obj direction (float32 cast)
    return ok, point, normal


def close_fingers(sdf: DexSdf, centers, axes, widths) -> dict:
    """Both contacts of N dex-net grasps (ParallelJawPtGrasp3D.close_fingers, check_approach=False).

    Returns dict(found (N,) bool, p1, n1, p2, n2 (N, 3) object frame, NaN where not found)."""
    L1, L2, n = lines_of_action(sdf, centers, axes, widths)
    N = L1.shape[0]
    out = dict(found=np.zeros(N, bool))
    found = np.ones(N, bool)
    for j, L in ((1, L1), (2, L2)):
        f, pt = find_contacts(sdf, L, n)
        p = np.full((N, 3), np.nan)
        nn = np.full((N, 3), np.nan)
        rows = np.flatnonzero(f)
        ok, pts, nrm = contact_normals(sdf, pt[rows])
        p[rows[ok]], nn[rows[ok]] = pts[ok], nrm[ok]
        f[rows[~ok]] = False
        found &= f
        out[f"p{j}"], out[f"n{j}"] = p, nn
    out["found"] = found
    return out


def force_closure_alpha(p1, n1, p2, n2) -> np.ndarray:
    """(N, 2) dex-net's angles alpha at both contacts (``force_closure``); NaN where it is NaN."""
    p1, n1, p2, n2 = (np.asarray(a, np.float64).reshape(-1, 3) for a in (p1, n1, p2, n2))
    out = []
    with np.errstate(divide="ignore", invalid="ignore"):
        for normal, contact, other in ((-n1, p1, p2), (-n2, p2, p1)):
            diff = other - contact
            proj = np.abs(np.einsum("ij,ij->i", normal, diff)) / _norm3(normal)
            out.append(np.arccos(proj / _norm3(diff)))
    return np.stack(out, axis=1)


def ladder_score(found, p1, n1, p2, n2, fc_list=FC_LIST) -> np.ndarray:
    """get_grasp_score (N,) float32: the walk over fc_list (largest first), -1 without contacts."""
    found = np.asarray(found, bool).reshape(-1)
    p1, p2 = (np.asarray(a, np.float64).reshape(-1, 3) for a in (p1, p2))
    alpha = force_closure_alpha(p1, n1, p2, n2)
    same = np.all(p1 == p2, axis=1)
    fcs = [round(float(f), 2) for f in fc_list]
    # FC(mu): found, distinct contacts, neither alpha > arctan(mu) (NaN > x is False: passes)
    fc = np.stack([found & ~same & ~np.any(alpha > np.arctan(mu), axis=1) for mu in fcs], axis=1)
    score = np.full(found.shape[0], -1.0)
    done = np.zeros(found.shape[0], bool)
    for i, mu in enumerate(fcs):     # the walk of get_grasp_score, vectorised over grasps
        if i == 0:
            done |= ~fc[:, 0]
            continue
        stop = ~done & fc[:, i - 1] & ~fc[:, i]
        score[stop] = fcs[i - 1]
        done |= stop
        if i == len(fcs) - 1:
            last = ~done & fc[:, i]
            score[last] = mu
            done |= last
    return score.astype(np.float32)


def dexnet_grasps(grasps_cam: np.ndarray, T_cam_obj: np.ndarray, grasp_dtype=np.float64):
    """graspnetAPI collision_detection's dex-net grasp of each camera-frame grasp (N, 17) on an
    object posed at T_cam_obj (float32 as parse_posevector makes it): (centers, axes, widths),
    object frame. centre = t + depth R x, through inv(pose); axis = (pose^T R)'s y, normalised.

    grasp_dtype: the dtype of the grasp array collision_detection receives. eval_scene's is
    float64 (``GraspGroup.nms`` returns grasp_nms's double array), so pose^T R is a float64
    product; a float32 array (collision_detection called directly on float32 grasps) makes it a
    float32 product. The values are the float32 grasps' either way."""
    g = np.asarray(np.asarray(grasps_cam, np.float32), grasp_dtype)
    pose = np.asarray(T_cam_obj, np.float32)
    R = g[:, 4:13].reshape(-1, 3, 3)
    t = g[:, 13:16]
    depth = g[:, 3]
    # np.matmul, not einsum: the same BLAS products and sums as graspnetAPI's np.dot / np.matmul
    # (einsum's float32 sums round differently, and a 1e-8 change of the axis moves contacts)
    center = np.matmul(R, np.stack([depth, np.zeros_like(depth), np.zeros_like(depth)], 1)[:, :, None]
                       .astype(np.float64))[:, :, 0] + t
    inv = np.linalg.inv(pose)
    ch = np.concatenate([center, np.ones((len(g), 1))], axis=1)
    center_obj = np.matmul(inv[None], ch[:, :, None])[:, :3, 0]
    R_obj = np.matmul(np.ascontiguousarray(pose[:3, :3].T).astype(grasp_dtype)[None], R)
    binormal = R_obj[:, :, 1].astype(np.float64)
    axes = binormal / _norm3(binormal)[:, None]
    return center_obj, axes, g[:, 1].astype(np.float64)


def score_grasps(grasps_cam: np.ndarray, T_cam_obj: np.ndarray, sdf: DexSdf, fc_list=FC_LIST,
                 grasp_dtype=np.float64) -> dict:
    """graspnetAPI's get_grasp_score of camera-frame grasps (N, 17) on one object: dict(score (N,)
    float32 ladder, -1 = no force closure at 1.2 or no contacts; found; p1, n1, p2, n2 object frame).
    grasp_dtype: see ``dexnet_grasps`` (float64: eval_scene's)."""
    centers, axes, widths = dexnet_grasps(grasps_cam, T_cam_obj, grasp_dtype)
    c = close_fingers(sdf, centers, axes, widths)
    c["score"] = ladder_score(c["found"], c["p1"], c["n1"], c["p2"], c["n2"], fc_list)
    return c


# ----------------------------------------------------------------------------- poses
def posevector_pose(translation, quat) -> np.ndarray:
    """The float32 T_cam_obj graspnetAPI builds from an annotation's pos_in_world / ori_in_world:
    xmlReader.getposevectorlist (transforms3d quat2euler 'sxyz', to degrees) then parse_posevector
    (back to radians, euler2mat, float32). (4, 4) float32."""
    import math

    w, x, y, z = (float(q) for q in quat)
    Nq = w * w + x * x + y * y + z * z
    if Nq < np.finfo(np.float64).eps:
        M = np.eye(3)
    else:
        s = 2.0 / Nq
        X, Y, Z = x * s, y * s, z * s
        wX, wY, wZ = w * X, w * Y, w * Z
        xX, xY, xZ = x * X, x * Y, x * Z
        yY, yZ, zZ = y * Y, y * Z, z * Z
        M = np.array([[1.0 - (yY + zZ), xY - wZ, xZ + wY],
                      [xY + wZ, 1.0 - (xX + zZ), yZ - wX],
                      [xZ - wY, yZ + wX, 1.0 - (xX + yY)]])
    cy = math.sqrt(M[0, 0] * M[0, 0] + M[1, 0] * M[1, 0])
    if cy > np.finfo(float).eps * 4.0:
        ax, ay, az = math.atan2(M[2, 1], M[2, 2]), math.atan2(-M[2, 0], cy), math.atan2(M[1, 0], M[0, 0])
    else:
        ax, ay, az = math.atan2(-M[1, 2], M[1, 1]), math.atan2(-M[2, 0], cy), 0.0
    ai, aj, ak = (a * (180.0 / np.pi) / 180.0 * np.pi for a in (ax, ay, az))
    si, sj, sk = math.sin(ai), math.sin(aj), math.sin(ak)
    ci, cj, ck = math.cos(ai), math.cos(aj), math.cos(ak)
    cc, cs = ci * ck, ci * sk
    sc, ss = si * ck, si * sk
    R = np.array([[cj * ck, sj * sc - cs, sj * cc + ss],
                  [cj * sk, sj * ss + cc, sj * cs - sc],
                  [-sj, cj * si, cj * ci]])
    T = np.zeros((4, 4), np.float32)
    T[:3, :3] = R
    T[:3, 3] = [float(t) for t in translation]
    T[3, 3] = 1
    return T


def annotation_poses(path) -> dict:
    """{object id: float32 T_cam_obj} of a graspnetAPI annotation xml, as graspnetAPI reads it
    (children of <obj> by position: 0 obj_id, 3 pos_in_world, 4 ori_in_world)."""
    import xml.etree.ElementTree as ET

    try:
        top = ET.parse(path).getroot()
        return {int(o[0].text): posevector_pose(o[3].text.split(), o[4].text.split()) for o in top}
    except (ET.ParseError, IndexError, AttributeError, ValueError, TypeError, OSError) as e:
        raise GsjError(f"{path}: not a graspnetAPI annotation xml ({type(e).__name__}: {e})") from None
