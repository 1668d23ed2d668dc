"""Force closure of a two-finger grasp: contacts on the exact mesh and the antipodal test.

The test (Nguyen; dex-net ``PointGraspMetrics3D.force_closure`` as graspnetAPI uses it): a
grasp with contacts p1, p2 and surface normals n1, n2 is force closure at friction mu iff at
both contacts the angle alpha between the normal and the line joining the contacts is
<= arctan(mu). dex-net takes |n . d| (``use_abs_value``), so the normal's sign does not
matter; we do the same. Hence the continuous minimum friction is
``max(tan(alpha_1), tan(alpha_2))`` and the graspnetAPI ladder score is the smallest mu in
``mu_list`` with mu >= min friction (monotone in mu, so this equals graspnetAPI's walk down
the list), -1 if none.

Contacts (dex-net ``close_fingers``): the jaws sit on the fingertip line c = t + depth * x at
c -+ (w/2) y and close towards each other along the closing axis y over the full width w;
each jaw's contact is the first mesh surface it meets. We ray-cast that (trimesh + embree),
batched over all grasps. Choices, documented:
  * a jaw that starts inside the object (its first hit is a face seen from behind, i.e. the
    face normal points along the ray) finds no contact;
  * no hit within the width -> no contact;
  * no contact at either jaw -> contact_found False, min friction inf, ladder -1.

``mode="graspnetapi"`` follows dex-net's ``close_fingers`` instead (graspnetAPI 1.2.11): each
jaw's line of action runs from its start only to the grasp centre (half the width, so a jaw
never finds the surface beyond the centre), and its contact is the first surface it crosses
either way (a jaw starting inside the object contacts where it exits). Normals stay the exact
face normals in both modes.
"""

from __future__ import annotations

import numpy as np

from gsj.grasps.array import DEPTH, WIDTH, grasp_rotations, grasp_translations

MU_LIST = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)


def min_friction_from_contacts(p1, n1, p2, n2) -> np.ndarray:
    """Minimum friction coefficient for force closure: (N,) float64, inf if degenerate.

    p1, p2 (N, 3) contact points; n1, n2 (N, 3) surface normals (either sign, any length).
    Result: max over the two contacts of tan(angle between the normal line and p2 - p1).
    Degenerate (inf): coincident contacts, zero or non-finite normals/points, or a normal
    perpendicular to the contact line.
    """
    p1, n1, p2, n2 = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in (p1, n1, p2, n2))
    d = p2 - p1
    dn = np.linalg.norm(d, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        def tan_alpha(n):
            nn = np.linalg.norm(n, axis=1)
            c = np.abs(np.einsum("ij,ij->i", n, d)) / (nn * dn)
            c = np.clip(c, 0.0, 1.0)
            s = np.sqrt(np.maximum(0.0, 1.0 - c * c))
            tan = np.where(c > 0, s / c, np.inf)
            return np.where((nn > 0) & np.isfinite(c), tan, np.inf)
        mu = np.maximum(tan_alpha(n1), tan_alpha(n2))
    ok = (dn > 0) & np.all(np.isfinite(d), axis=1)
    return np.where(ok & np.isfinite(mu), mu, np.inf)


def ladder_from_min_friction(mu, mu_list=MU_LIST) -> np.ndarray:
    """graspnetAPI ladder score (N,) float32: smallest mu in mu_list with mu >= min friction,
    -1 if none (fails at the largest mu, or inf/NaN). mu: (N,) continuous min friction."""
    mu = np.asarray(mu, dtype=np.float64)
    levels = np.sort(np.asarray(mu_list, dtype=np.float64))
    # first level >= mu (ties pass: alpha <= arctan(level) is force closure)
    idx = np.searchsorted(levels, np.where(np.isnan(mu), np.inf, mu), side="left")
    out = np.where(idx < len(levels), levels[np.minimum(idx, len(levels) - 1)], -1.0)
    return out.astype(np.float32)


def jaw_rays(grasps: np.ndarray):
    """Ray origins/directions of both jaws on the fingertip line.

    grasps (N, 17) -> (origins1, dir1, origins2, dir2, widths) each (N, 3) / (N,), metres,
    grasp array's frame. Jaw 1 starts at c - (w/2) y moving +y; jaw 2 at c + (w/2) y moving -y.
    """
    R = grasp_rotations(grasps)
    t = grasp_translations(grasps)
    w = grasps[:, WIDTH].astype(np.float64)
    d = grasps[:, DEPTH].astype(np.float64)
    x, y = R[:, :, 0], R[:, :, 1]
    c = t + d[:, None] * x
    o1 = c - 0.5 * w[:, None] * y
    o2 = c + 0.5 * w[:, None] * y
    return o1, y, o2, -y, w


def first_hits(mesh, origins, directions, max_dist, *, back_faces: bool = False):
    """First front-facing hit of each ray on ``mesh`` within max_dist.

    origins/directions (R, 3) (unit directions), max_dist (R,) metres, mesh frame ->
    (found (R,) bool, points (R, 3), normals (R, 3) unit face normals). A ray whose first hit
    is a back face (the ray starts inside the mesh) is not found, unless ``back_faces``: then
    the first hit of either facing counts (the ray's exit from the mesh).
    """
    r = origins.shape[0]
    found = np.zeros(r, dtype=bool)
    pts = np.full((r, 3), np.nan)
    nrm = np.full((r, 3), np.nan)
    if r == 0:
        return found, pts, nrm
    tri, ray, loc = mesh.ray.intersects_id(origins, directions, multiple_hits=False,
                                            return_locations=True)
    if len(ray) == 0:
        return found, pts, nrm
    normals = mesh.face_normals[tri]
    dist = np.einsum("ij,ij->i", loc - origins[ray], directions[ray])
    facing = np.einsum("ij,ij->i", normals, directions[ray])
    front = facing != 0 if back_faces else facing < 0
    ok = front & (dist >= -1e-9) & (dist <= max_dist[ray] + 1e-9)
    found[ray[ok]] = True
    pts[ray[ok]] = loc[ok]
    nrm[ray[ok]] = normals[ok]
    return found, pts, nrm


def grasp_contacts(grasps_obj: np.ndarray, mesh, *, mode: str = "exact"):
    """Both jaw contacts of grasps (N, 17) expressed in ``mesh``'s frame.

    mode ``exact``: each jaw over the whole width onto a front face; ``graspnetapi``: each jaw
    to the grasp centre (half the width), exits count (module docstring).
    Returns dict(found (N,) bool, p1, n1, p2, n2 (N, 3)); NaN rows where not found.
    """
    if mode not in ("exact", "graspnetapi"):
        raise ValueError(f"grasp_contacts: unknown mode {mode!r}")
    o1, d1, o2, d2, w = jaw_rays(grasps_obj)
    n = grasps_obj.shape[0]
    reach = 0.5 * w if mode == "graspnetapi" else w
    f, p, nn = first_hits(mesh, np.concatenate([o1, o2]), np.concatenate([d1, d2]),
                          np.concatenate([reach, reach]), back_faces=mode == "graspnetapi")
    return dict(found=f[:n] & f[n:], p1=p[:n], n1=nn[:n], p2=p[n:], n2=nn[n:])
