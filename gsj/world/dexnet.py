"""dex-net models of a mesh: the dense ``textured.obj`` / ``nontextured.ply`` and SDFGen's ``textured.sdf``.

graspnetAPI's evaluation reads, per object, ``models/%03d/nontextured.ply`` as an Open3D point
cloud (its *vertices*, voxel-downsampled at 8 mm, are the object's collision cloud) and
``textured.obj`` + ``textured.sdf`` through dex-net's ``ObjFile`` / ``SdfFile``
(``graspnetAPI/utils/utils.py`` ``load_dexnet_model``). This module makes both from a watertight
triangle mesh, as pure functions returning arrays or bytes:

- ``dense_mesh``: the same piecewise-planar surface with every edge <= ``max_edge_m``, by
  splitting long edges at their midpoints (conforming: a split edge is split in both faces, so
  the mesh stays watertight). Each round splits every edge longer than the bound; a face with
  1, 2 or 3 split edges becomes 2, 3 or 4 faces (the quad of the 2-split case cut along its
  shorter diagonal). Midpoints lie on the original faces, so the surface is unchanged.
- ``sdf_grid``: the signed distance on the grid dex-net's SDFGen (jeffmahler/SDFGen, run as
  ``SDFGen textured.obj 100 5``) uses: a ``dim``^3 cube of spacing ``dx = longest bbox side /
  (dim - 2 padding)``, centred on the bbox centre (so ``padding`` cells on the low side),
  point (i, j, k) at ``origin + dx (i, j, k)``, negative inside. Unlike SDFGen (exact only in a
  one-cell band, fast sweeping elsewhere) every value is the exact distance to the triangles.
  How it scales: a hierarchy of grid blocks (20, 4, 2 cells, then single points) prunes the
  triangles each block can be closest to (a triangle can be closest to some point of a block of
  centre c and half-diagonal h only if its distance to c is <= d(c) + 2h), so each grid point
  tests a handful of triangles; every level is one vectorised pass over flat (block, triangle)
  pairs. The sign comes from the angle-weighted pseudonormal of the closest feature (face,
  edge or vertex; Baerentzen & Aanaes 2005), exact for a watertight mesh and free of rays.
- ``encode_sdf`` / ``encode_obj``: the text formats ``SdfFile._read_3d`` and ``ObjFile.read``
  parse (SDF values with x fastest, then y, then z, one a line, fixed-point to 1e-7 m).
"""

from __future__ import annotations

import numpy as np

from gsj.errors import GsjError

SDF_DIM = 100         # SDFGen's cube dimension as graspnetAPI's models were made
SDF_PADDING = 5       # cells between the bbox and the grid boundary
DENSE_MAX_EDGE_M = 0.004  # graspnetAPI's vertex cloud: a vertex at least every 4 mm of surface
_BLOCKS = (20, 10, 5, 2, 1)  # block sizes (cells) of the pruning hierarchy


# ------------------------------------------------------------------------------ watertight
def require_watertight(mesh, what: str) -> None:
    """GsjError naming ``what`` unless ``mesh`` is a closed, consistently wound, positive-volume mesh
    (the SDF's sign, inside vs outside, is undefined otherwise)."""
    ok = (len(mesh.faces) > 0 and bool(mesh.is_watertight) and bool(mesh.is_winding_consistent)
          and float(mesh.volume) > 0)
    if not ok:
        raise GsjError(f"{what} is not a watertight mesh (closed, consistently wound, outward normals): "
                       "its signed distance field (textured.sdf) is undefined; repair or drop it")


# ------------------------------------------------------------------------------ dense mesh
def dense_mesh(mesh, max_edge_m: float = DENSE_MAX_EDGE_M, max_rounds: int = 64):
    """The same surface as ``mesh`` with every edge <= ``max_edge_m`` (conforming midpoint splits).

    Original vertices keep their indices (new ones are appended), faces keep their orientation.
    Returns a trimesh.Trimesh (process=False).
    """
    import trimesh

    max_edge = float(max_edge_m)
    if not max_edge > 0:
        raise ValueError(f"max_edge_m must be > 0, got {max_edge_m}")
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    for _ in range(int(max_rounds)):
        edges = np.sort(np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=1).reshape(-1, 2), axis=1)
        uniq, inverse = np.unique(edges, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1, 3)
        length = np.linalg.norm(V[uniq[:, 0]] - V[uniq[:, 1]], axis=1)
        split = length > max_edge
        if not split.any():
            return trimesh.Trimesh(V, F, process=False)
        mid_index = np.full(len(uniq), -1, dtype=np.int64)
        mid_index[split] = len(V) + np.arange(int(split.sum()))
        V = np.concatenate([V, 0.5 * (V[uniq[split, 0]] + V[uniq[split, 1]])])
        F = _split_faces(V, F, split[inverse], mid_index[inverse])
    raise RuntimeError(f"dense_mesh: edges still above {max_edge} m after {max_rounds} rounds")


def _split_faces(V, F, marked, mids):
    """Faces after splitting the marked edges (F (n,3); marked, mids (n,3) per edge 01, 12, 20)."""
    count = marked.sum(axis=1)
    out = [F[count == 0]]
    # one split edge: rotate it to position 01, then (v0, m, v2), (m, v1, v2)
    sel = count == 1
    if sel.any():
        r = np.argmax(marked[sel], axis=1)
        f, m = _rotate(F[sel], r), _rotate(mids[sel], r)[:, 0]
        out += [np.stack([f[:, 0], m, f[:, 2]], 1), np.stack([m, f[:, 1], f[:, 2]], 1)]
    # two split edges: rotate so the unsplit one is 20; (m01, v1, m12) and the quad (v0, m01, m12, v2)
    sel = count == 2
    if sel.any():
        r = (np.argmin(marked[sel], axis=1) + 1) % 3
        f, m = _rotate(F[sel], r), _rotate(mids[sel], r)
        a, b = m[:, 0], m[:, 1]
        out.append(np.stack([a, f[:, 1], b], 1))
        diag_v0 = np.linalg.norm(V[f[:, 0]] - V[b], axis=1) <= np.linalg.norm(V[a] - V[f[:, 2]], axis=1)
        q1 = np.where(diag_v0[:, None], np.stack([f[:, 0], a, b], 1), np.stack([f[:, 0], a, f[:, 2]], 1))
        q2 = np.where(diag_v0[:, None], np.stack([f[:, 0], b, f[:, 2]], 1), np.stack([a, b, f[:, 2]], 1))
        out += [q1, q2]
    sel = count == 3
    if sel.any():
        f, m = F[sel], mids[sel]
        a, b, c = m[:, 0], m[:, 1], m[:, 2]
        out += [np.stack([f[:, 0], a, c], 1), np.stack([a, f[:, 1], b], 1),
                np.stack([c, b, f[:, 2]], 1), np.stack([a, b, c], 1)]
    return np.concatenate(out)


def _rotate(x, r):
    """Rows of (n,3) ``x`` cyclically shifted left by r (n,): row i becomes x[i, (k + r_i) % 3]."""
    k = (np.arange(3)[None, :] + r[:, None]) % 3
    return np.take_along_axis(x, k, axis=1)


# ---------------------------------------------------------------------- point-triangle distance
_CHUNK = 8192  # pairs per kernel call: the kernel's ~40 temporaries stay in cache


class _Triangles:
    """Per-triangle constants of the distance kernel (one row per quantity, one column per
    triangle, so a gather is one ``take`` per row) and the pseudonormals of the sign."""

    def __init__(self, mesh):
        V = np.asarray(mesh.vertices, dtype=np.float64)
        F = np.asarray(mesh.faces, dtype=np.int64)
        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        verts = np.stack([a, b, c], axis=1)                                   # (T,3,3) vertices 0, 1, 2
        edges = np.stack([b - a, c - b, a - c], axis=1)                       # (T,3,3) edges 01, 12, 20
        n = np.cross(b - a, c - a)
        nn = np.einsum("ij,ij->i", n, n)                                      # |n|^2 (0: degenerate)
        ee = np.einsum("ijk,ijk->ij", edges, edges)
        inv_ee = np.where(ee > 0, 1.0 / np.where(ee > 0, ee, 1.0), 0.0)
        inv_nn = np.where(nn > 0, 1.0 / np.where(nn > 0, nn, 1.0), 0.0)
        inward = np.cross(n[:, None, :], edges)                               # in-plane inward edge normals
        T = len(F)
        # rows: 0-8 vertices, 9-17 edges, 18-20 1/|e|^2, 21-29 inward normals, 30-32 n, 33 1/|n|^2
        self.table = np.ascontiguousarray(np.concatenate([
            verts.transpose(1, 2, 0).reshape(9, T), edges.transpose(1, 2, 0).reshape(9, T), inv_ee.T,
            inward.transpose(1, 2, 0).reshape(9, T), n.T, inv_nn[None]], axis=0))
        self.verts, self.edges = verts, edges
        unit = n * np.sqrt(inv_nn)[:, None]
        # Pseudonormals: face; edge = sum of its two faces' normals; vertex = angle-weighted sum.
        edge_ids = np.asarray(mesh.faces_unique_edges, dtype=np.int64)       # (T,3) for edges 01, 12, 20
        edge_pn = np.zeros((len(mesh.edges_unique), 3))
        np.add.at(edge_pn, edge_ids.ravel(), np.repeat(unit, 3, axis=0))
        angles = np.nan_to_num(np.asarray(mesh.face_angles, dtype=np.float64))
        vert_pn = np.zeros((len(V), 3))
        np.add.at(vert_pn, F.ravel(), (angles[:, :, None] * unit[:, None, :]).reshape(-1, 3))
        # (T,7,3): feature 0 face, 1-3 edges 01/12/20, 4-6 vertices 0/1/2
        self.pn = np.concatenate([unit[:, None, :], edge_pn[edge_ids], vert_pn[F]], axis=1)


def _dist2(p, tris: _Triangles, t):
    """Squared distance (n,) of points p (n,3) to triangles t (n,) (pairs), in chunks."""
    out = np.empty(len(t))
    for s in range(0, len(t), _CHUNK):
        q = p[s:s + _CHUNK]
        out[s:s + _CHUNK] = _dist2_chunk(q[:, 0], q[:, 1], q[:, 2], np.take(tris.table, t[s:s + _CHUNK], axis=1))
    return out


def _dist2_chunk(px, py, pz, g):
    """The kernel: inside the face's prism, the plane distance; else the nearest of the 3 edges."""
    for k in range(3):
        dx, dy, dz = px - g[3 * k], py - g[3 * k + 1], pz - g[3 * k + 2]
        ex, ey, ez = g[9 + 3 * k], g[10 + 3 * k], g[11 + 3 * k]
        s = (dx * ex + dy * ey + dz * ez) * g[18 + k]
        np.clip(s, 0.0, 1.0, out=s)
        rx, ry, rz = dx - s * ex, dy - s * ey, dz - s * ez
        seg = rx * rx + ry * ry + rz * rz
        ins = (dx * g[21 + 3 * k] + dy * g[22 + 3 * k] + dz * g[23 + 3 * k]) >= 0
        if k == 0:
            h = dx * g[30] + dy * g[31] + dz * g[32]
            best, inside = seg, ins
        else:
            np.minimum(best, seg, out=best)
            inside &= ins
    inside &= g[33] > 0
    return np.where(inside, h * h * g[33], best)


def _closest_feature(p, tris: _Triangles, t):
    """(closest point (n,3), feature (n,)) of points p on triangles t (pairs), in chunks: feature
    0 face, 1-3 edge 01/12/20, 4-6 vertex 0/1/2 (the pseudonormal to take)."""
    q = np.empty((len(t), 3))
    feature = np.empty(len(t), dtype=np.int64)
    for s in range(0, len(t), _CHUNK):
        c = p[s:s + _CHUNK]
        q[s:s + _CHUNK], feature[s:s + _CHUNK] = _closest_chunk(c[:, 0], c[:, 1], c[:, 2],
                                                                 np.take(tris.table, t[s:s + _CHUNK], axis=1))
    return q, feature


def _closest_chunk(px, py, pz, g):
    best = None
    for k in range(3):
        dx, dy, dz = px - g[3 * k], py - g[3 * k + 1], pz - g[3 * k + 2]
        ex, ey, ez = g[9 + 3 * k], g[10 + 3 * k], g[11 + 3 * k]
        s = np.clip((dx * ex + dy * ey + dz * ez) * g[18 + k], 0.0, 1.0)
        qx, qy, qz = g[3 * k] + s * ex, g[3 * k + 1] + s * ey, g[3 * k + 2] + s * ez
        seg = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
        feat = np.where(s <= 0.0, 4 + k, np.where(s >= 1.0, 4 + (k + 1) % 3, 1 + k))
        ins = (dx * g[21 + 3 * k] + dy * g[22 + 3 * k] + dz * g[23 + 3 * k]) >= 0
        if k == 0:
            h = (dx * g[30] + dy * g[31] + dz * g[32]) * g[33]
            best, inside, q, feature = seg, ins, np.stack([qx, qy, qz], 1), feat
        else:
            better = seg < best
            best = np.where(better, seg, best)
            q = np.where(better[:, None], np.stack([qx, qy, qz], 1), q)
            feature = np.where(better, feat, feature)
            inside &= ins
    inside &= g[33] > 0
    q_face = np.stack([px - h * g[30], py - h * g[31], pz - h * g[32]], 1)
    return np.where(inside[:, None], q_face, q), np.where(inside, 0, feature)


# ------------------------------------------------------------------------------------- SDF
def sdf_grid_geometry(mesh, dim: int = SDF_DIM, padding: int = SDF_PADDING):
    """(origin (3,), spacing) of SDFGen's ``dim``^3 grid for ``mesh`` (jeffmahler/SDFGen main.cpp:
    dx = longest bbox side / (dim - 2 padding), the cube centred on the bbox centre)."""
    dim, padding = int(dim), int(padding)
    padding = max(padding, 1)  # SDFGen: "Minimum is 1"
    if dim < 2 or 2 * padding >= dim:
        raise ValueError(f"SDF dim {dim} must exceed 2 * padding {padding}")
    lo, hi = np.asarray(mesh.bounds, dtype=np.float64)
    spacing = float((hi - lo).max()) / (dim - 2 * padding)
    if not spacing > 0:
        raise ValueError("SDF of a mesh with an empty bounding box")
    origin = (lo + hi) / 2.0 - dim * spacing / 2.0
    return origin, spacing


def sdf_grid(mesh, dim: int = SDF_DIM, padding: int = SDF_PADDING):
    """Exact signed distance (metres, negative inside) of a watertight mesh on SDFGen's grid.

    Returns (values (dim, dim, dim) float64 indexed [i, j, k] at origin + spacing * (i, j, k),
    origin (3,) float64, spacing float). ValueError if the mesh is not watertight.
    The cost grows with the triangle count (the top blocks test every triangle): give the
    coarsest mesh of the surface, e.g. the generated mesh rather than its ``dense_mesh`` (same
    surface and bbox, so the same grid and values).
    """
    if not (len(mesh.faces) and mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise ValueError("sdf_grid needs a watertight, consistently wound mesh of positive volume")
    dim = int(dim)
    origin, spacing = sdf_grid_geometry(mesh, dim, padding)
    tris = _Triangles(mesh)
    top = _BLOCKS[0]
    values = np.empty((dim, dim, dim))
    starts = np.arange(0, dim, top)
    corners = np.stack(np.meshgrid(starts, starts, starts, indexing="ij"), -1).reshape(-1, 3)
    all_tris = np.arange(len(mesh.faces))
    chunk = 4  # top blocks per pass (8000 grid points each): bounds the pair arrays' memory
    for start in range(0, len(corners), chunk):
        blocks = corners[start:start + chunk]
        ext = np.minimum(top, dim - blocks)
        pair_block = np.repeat(np.arange(len(blocks)), len(all_tris))
        pair_tri = np.tile(all_tris, len(blocks))
        pair_dist = None
        for child in _BLOCKS[1:]:
            blocks, ext, pair_block, pair_tri, pair_dist = _refine(
                blocks, ext, child, pair_block, pair_tri, pair_dist, origin, spacing, tris)
        # the last level's blocks are grid points with their candidate triangles: keep the closest
        first, best = _segment_argmin(pair_block, pair_dist, len(blocks))
        pts = origin + spacing * blocks.astype(np.float64)
        winner = pair_tri[first]
        q, feature = _closest_feature(pts, tris, winner)
        side = np.sign(np.einsum("ij,ij->i", pts - q, tris.pn[winner, feature]))
        values[blocks[:, 0], blocks[:, 1], blocks[:, 2]] = side * best
    return values, origin, spacing


def _refine(blocks, ext, child, pair_block, pair_tri, pair_dist, origin, spacing, tris):
    """Children (at most ``child`` cells a side) of ``blocks`` (corner (B,3), extent (B,3) in
    cells) with the triangles that can be closest to some grid point of each child.

    Pairs are flat arrays sorted by block: (block, triangle, distance from the block's centre).
    A parent's pair is carried to a child only if it passes a free lower bound first (distance
    from the parent's centre minus the centres' offset, against the child's distance to the
    parent's closest triangle), then the exact test (distance from the child's centre <= the
    child's closest + 2 half-diagonals). For single points (child 1) the second test is the
    minimum itself: the returned pairs hold each point's candidates and their distances.
    """
    n_axis = -(-ext // child)                                                 # (B,3) children per axis
    n_kids = n_axis.prod(axis=1)
    parent = np.repeat(np.arange(len(blocks)), n_kids)
    local = np.arange(len(parent)) - np.repeat(np.cumsum(n_kids) - n_kids, n_kids)
    ny, nz = n_axis[parent, 1], n_axis[parent, 2]
    idx = np.stack([local // (ny * nz), (local // nz) % ny, local % nz], axis=1)
    kids = blocks[parent] + child * idx
    kid_ext = np.minimum(child, blocks[parent] + ext[parent] - kids)
    centre = origin + spacing * (kids + (kid_ext - 1) / 2.0)
    half_diag = np.linalg.norm(kid_ext - 1, axis=1) * spacing / 2.0
    counts = np.bincount(pair_block, minlength=len(blocks))
    first_pair = np.cumsum(counts) - counts
    per_kid = counts[parent]
    seg_start = np.cumsum(per_kid) - per_kid
    c_block = np.repeat(np.arange(len(kids)), per_kid)
    src = np.repeat(first_pair[parent] - seg_start, per_kid) + np.arange(int(per_kid.sum()))
    if pair_dist is not None:
        best_pair, _ = _segment_argmin(pair_block, pair_dist, len(blocks))
        upper = np.sqrt(_dist2(centre, tris, pair_tri[best_pair][parent]))   # >= each kid centre's distance
        parent_centre = origin + spacing * (blocks + (ext - 1) / 2.0)
        offset = np.linalg.norm(centre - parent_centre[parent], axis=1)
        bound = (upper + 2.0 * half_diag) * (1.0 + 1e-9) + 1e-12 + offset
        sel = pair_dist[src] <= bound[c_block]
        c_block, src = c_block[sel], src[sel]
    c_tri = pair_tri[src]
    dist = np.sqrt(_dist2(centre[c_block], tris, c_tri))
    if child == 1:
        return kids, kid_ext, c_block, c_tri, dist
    starts = np.concatenate([[0], np.flatnonzero(np.diff(c_block)) + 1])
    dmin = np.full(len(kids), np.inf)
    dmin[c_block[starts]] = np.minimum.reduceat(dist, starts)
    keep = dist <= (dmin + 2.0 * half_diag)[c_block] * (1.0 + 1e-9) + 1e-12
    return kids, kid_ext, c_block[keep], c_tri[keep], dist[keep]


def _segment_argmin(seg, values, n):
    """(first pair index of the minimum of each segment, the minimum) for sorted segment ids."""
    starts = np.concatenate([[0], np.flatnonzero(np.diff(seg)) + 1])
    mins = np.minimum.reduceat(values, starts)
    hit = np.flatnonzero(values == mins[seg])
    first = hit[np.concatenate([[True], seg[hit][1:] != seg[hit][:-1]])]
    if len(first) != n:  # pragma: no cover - every grid point has candidates by construction
        raise RuntimeError("sdf_grid: a grid point lost all its candidate triangles")
    return first, mins


def encode_sdf(values, origin, spacing) -> bytes:
    """SDFGen's text format: 'nx ny nz', 'ox oy oz', 'dx', then the values with x fastest, one a
    line (the order dex-net's SdfFile._read_3d fills sdf_data[i][j][k]).

    Header numbers are Python's shortest exact repr. Values are fixed-point metres to 1e-7 m
    (' 0.0123457' / '-0.0123457', 11 bytes a line; SdfFile reads them with float()), written by
    vectorised digit arithmetic: a million lines take milliseconds instead of seconds of
    per-value string formatting (the fallback when some |value| >= 10 m).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 3:
        raise ValueError(f"SDF values must be (nx, ny, nz), got {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError("SDF values must be finite")
    head = "{} {} {}\n{} {} {}\n{}\n".format(*values.shape, *(repr(float(o)) for o in origin), repr(float(spacing)))
    flat = values.ravel(order="F")
    units = np.rint(np.abs(flat) * 1e7).astype(np.int64)
    if units.size and units.max() >= 10 ** 8:
        return (head + "".join(map("{:.9g}\n".format, flat.tolist()))).encode("ascii")
    text = np.empty((flat.size, 11), dtype=np.uint8)
    text[:, 0] = np.where(np.signbit(flat) & (units > 0), ord("-"), ord(" "))
    text[:, 1] = ord("0") + units // 10 ** 7
    text[:, 2] = ord(".")
    for k in range(7):
        text[:, 3 + k] = ord("0") + (units // 10 ** (6 - k)) % 10
    text[:, 10] = ord("\n")
    return head.encode("ascii") + text.tobytes()


def encode_obj(mesh) -> bytes:
    """Wavefront OBJ text of a triangle mesh: 'v x y z' (metres, shortest exact repr) then
    'f i j k' (1-based), nothing else (SDFGen reads any line starting with 'v' as a vertex)."""
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64) + 1
    lines = [f"# gsj dex-net model: {len(V)} vertices, {len(F)} triangles"]
    lines += ["v {!r} {!r} {!r}".format(*v) for v in V.tolist()]
    lines += ["f {} {} {}".format(*f) for f in F.tolist()]
    return ("\n".join(lines) + "\n").encode("ascii")
