"""Ground truth of every grasp of one view: object, collision, empty, force-closure friction.

graspnetAPI's evaluation (``GraspNetEval.eval_scene`` / ``eval_utils.eval_grasp``), computed
for all grasps of a view at once:

1. **GT scene points** (camera frame): each object's model surface sampled and averaged per
   8 mm voxel, posed by ``T_cam_obj``, plus the table slab (1 m x 1 m x 5 cm, 8 mm grid).
2. **Assignment**: a grasp belongs to the object owning the model point nearest its grasp
   point t (graspnetAPI's ``compute_closest_points``).
3. **Collision / empty**: ``points_in_gripper`` over every scene point (fingers, palm,
   closing region); empty if fewer than ``empty_thresh`` (10) points lie in the closing region.
4. **Force closure**: both jaws close along the closing axis on the fingertip line onto the
   exact mesh of the assigned object (embree ray casts, one batch per object), normals from
   the mesh faces, Nguyen's antipodal test -> continuous min friction, then the ladder.

Config ``mode`` (``gsj.labels.config``): ``exact`` as above; ``graspnetapi`` follows
graspnetAPI 1.2.11's rules where they differ: the model cloud of steps 1-3 is the mesh's
vertices voxel-averaged on Open3D's grid, each jaw closes only to the grasp centre, and a jaw
that starts inside the object takes its exit as the contact (normals stay exact). ``dexnet`` is
graspnetAPI's evaluation itself: the ``graspnetapi`` cloud, collision_detection's workspace (scene
points within the assigned object's bbox +- 5 cm), graspnetAPI's poses (the annotation xml through
its euler angles, float32) and dex-net's contacts, normals and ladder on the model's SDF
(``gsj.labels.dexnet``).

The table's pose in the camera frame. GraspNet-1Billion stores, per scene and camera,
``cam0_wrt_table.npy`` = T_table_cam0 (camera 0's pose in the table frame, table z up,
surface z = 0) and ``camera_poses.npy[v]`` = T_cam0_camv (view v's camera in camera 0's
frame). Chaining, T_table_camv = T_table_cam0 @ T_cam0_camv, hence

    T_camv_table = inv(cam0_wrt_table @ camera_poses[v])

which is exactly graspnetAPI's ``transform_points(table, inv(align_mat @ camera_pose))``.
(``table_from_view`` below; ``tests/test_labels_evaluate.py`` checks it on a rendered view.)

Output values, documented (all (N,) arrays):
  * ``object_id`` int32 — the assigned object's model id; -1 when the scene has no objects
    (or, with ``assign_max_distance > 0``, the nearest model point is farther than that).
  * ``collision`` bool, ``empty`` bool, ``num_inner_points`` int32 — raw, independent of each
    other and of friction.
  * ``min_friction`` float32 — continuous max(tan alpha_1, tan alpha_2) on the assigned
    object, computed even for colliding/empty grasps (raw number). **inf** when force closure
    cannot be evaluated: a jaw finds no contact within the width (it misses the object or
    starts inside it), the contacts coincide, or there is no assigned object.
  * ``min_friction_ladder`` float32 — graspnetAPI's score: smallest mu in ``mu_list`` with
    mu >= min_friction; **-1** if it fails at the largest mu, collides, is empty, or has no
    contact.
With ``return_contacts=True`` the dict also holds ``contact_found`` (N,) bool and the contacts
``p1, n1, p2, n2`` (N, 3) float32 in the camera frame (NaN where not found).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from gsj.errors import GsjError
from gsj.geometry import invert, is_rotation
from gsj.grasps.array import (OBJECT_ID, ROTATION, TRANSLATION, grasp_rotations,
                              grasp_translations, validate_grasps)
from gsj.grasps.gripper import gripper_from_config
from gsj.labels.assignment import assign_objects
from gsj.labels.collision import grasp_balls, points_in_gripper
from gsj.labels.config import resolve_config
from gsj.labels.force_closure import (grasp_contacts, ladder_from_min_friction,
                                      min_friction_from_contacts)
from gsj.labels.scene_points import (check_mesh, sample_model_points, table_points,
                                     vertex_model_points)

#: graspnetAPI collision_detection(outlier=0.05): the workspace margin around each object (mode dexnet)
WORKSPACE_OUTLIER = 0.05

RESULT_KEYS = ("object_id", "collision", "empty", "min_friction", "min_friction_ladder",
               "num_inner_points")


def _view_name(view) -> str:
    parts = []
    for k in ("root", "scene", "camera", "view"):
        v = getattr(view, k, None)
        if v is not None:
            parts.append(f"{k}={v}")
    return "view(" + ", ".join(parts) + ")" if parts else "view"


def _rigid(T, what: str, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise GsjError(f"{name}: {what} has shape {T.shape}; expected 4x4 rigid transforms")
    ok = is_rotation(T[..., :3, :3], atol=1e-3) & np.all(np.isfinite(T[..., :3, 3]), axis=-1)
    if not np.all(ok):
        raise GsjError(f"{name}: {what} is not a rigid transform (rotation not orthonormal, "
                       "or NaN/inf); check the meta/ and camera pose files of this view")
    return T


def table_from_view(view) -> np.ndarray:
    """T_cam_table (4, 4): the table frame (z up, surface z = 0) in this view's camera frame.

    = inv(cam0_wrt_table @ camera_pose); see the module docstring for the derivation.
    """
    name = _view_name(view)
    A = _rigid(view.cam0_wrt_table, "cam0_wrt_table", name)
    C = _rigid(view.camera_pose, "camera_pose", name)
    return invert(A @ C)


def cached_model_points(mesh, voxel_size: float, samples_per_voxel: float, seed: int,
                        mode: str = "exact") -> np.ndarray:
    """The model cloud of the collision test, cached on the mesh (model frame, (K, 3) float64):
    ``sample_model_points`` (mode exact) or ``vertex_model_points`` (mode graspnetapi)."""
    if mode in ("graspnetapi", "dexnet"):
        mode = "graspnetapi"
        key = ("_gsj_vertex_points", float(voxel_size))
    else:
        key = ("_gsj_model_points", float(voxel_size), float(samples_per_voxel), int(seed))
    cache = mesh.metadata.setdefault("_gsj_labels_cache", {})
    if key not in cache:
        if mode == "graspnetapi":
            cache[key] = vertex_model_points(mesh, voxel_size)
        else:
            cache[key] = sample_model_points(mesh, voxel_size, samples_per_voxel=samples_per_voxel,
                                             seed=seed)
    return cache[key]


def model_points(mesh, c) -> np.ndarray:
    """``cached_model_points`` with the settings of a resolved labels config ``c``."""
    return cached_model_points(mesh, c.voxel_size, c.samples_per_voxel, c.sample_seed, c.mode)


@functools.lru_cache(maxsize=8)
def _table_axes(size: float, thickness: float, grid: float) -> tuple[np.ndarray, np.ndarray]:
    """The 1-D grid coordinates (xy (K,), z (L,)) of ``table_points`` (table frame)."""
    p = table_points(size, thickness, grid)
    xy, z = np.unique(p[:, 0]), np.unique(p[:, 2])
    xy.setflags(write=False)
    z.setflags(write=False)
    return xy, z


def table_points_near(T_cam_table, lo_table, hi_table, size=1.0, thickness=0.05, grid=0.008):
    """The table slab points (camera frame, (K, 3)) inside the table-frame box [lo, hi].

    The same points as ``table_points`` (a regular grid, so the crop is a slice per axis).
    """
    xy, z = _table_axes(float(size), float(thickness), float(grid))
    xs = xy[(xy >= lo_table[0]) & (xy <= hi_table[0])]
    ys = xy[(xy >= lo_table[1]) & (xy <= hi_table[1])]
    zs = z[(z >= lo_table[2]) & (z <= hi_table[2])]
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="xy")
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    return p @ T_cam_table[:3, :3].T + T_cam_table[:3, 3]


def _scene_arrays(view):
    """(object_ids (n,) int64, T_cam_obj (n, 4, 4)) of the view, checked."""
    name = _view_name(view)
    ids = np.asarray(view.object_ids)
    if ids.ndim != 1 or (ids.size and not np.issubdtype(ids.dtype, np.integer)):
        raise GsjError(f"{name}: object_ids must be a 1-D integer array, got {ids.shape} {ids.dtype}")
    poses = np.asarray(view.poses, dtype=np.float64)
    if ids.size == 0:
        return ids.astype(np.int64), np.zeros((0, 4, 4))
    if poses.shape != (ids.size, 4, 4):
        raise GsjError(f"{name}: poses have shape {poses.shape} for {ids.size} objects; "
                       "expected (n, 4, 4) T_cam_obj")
    return ids.astype(np.int64), _rigid(poses, "an object pose", name)


def empty_result(n: int = 0, *, return_contacts: bool = False) -> dict:
    """The result dict for n grasps with nothing evaluated (object -1, no contact)."""
    out = dict(object_id=np.full(n, -1, np.int32), collision=np.zeros(n, bool),
               empty=np.ones(n, bool), min_friction=np.full(n, np.inf, np.float32),
               min_friction_ladder=np.full(n, -1.0, np.float32),
               num_inner_points=np.zeros(n, np.int32))
    if return_contacts:
        out["contact_found"] = np.zeros(n, bool)
        for k in ("p1", "n1", "p2", "n2"):
            out[k] = np.full((n, 3), np.nan, np.float32)
    return out


def _sdf_path(view, oid: int):
    root = getattr(view, "root", None)
    return None if root is None else Path(root) / "models" / f"{int(oid):03d}" / "textured.sdf"


_SDF_CACHE: dict = {}


def model_sdf(mesh, oid: int, path=None):
    """dex-net's SDF of model ``oid`` (mode dexnet): ``path`` (models/%03d/textured.sdf) when it
    exists, else made from ``mesh`` with gsj's exact SDF writer on SDFGen's grid; cached."""
    from gsj.labels import dexnet

    if path is not None and Path(path).is_file():
        key = (str(Path(path).resolve()), Path(path).stat().st_mtime_ns)
        if key not in _SDF_CACHE:
            if len(_SDF_CACHE) > 64:
                _SDF_CACHE.clear()
            _SDF_CACHE[key] = dexnet.read_sdf(path)
        return _SDF_CACHE[key]
    cache = mesh.metadata.setdefault("_gsj_labels_cache", {})
    if "_gsj_dexnet_sdf" not in cache:
        try:
            cache["_gsj_dexnet_sdf"] = dexnet.sdf_of_mesh(mesh)
        except ValueError as e:
            raise GsjError(f"object {oid}: no textured.sdf{f' at {path}' if path else ''} and its mesh cannot "
                           f"make one ({e}); give a watertight model or write the SDF with "
                           "`gsj world ... --config.dexnet_models=true`") from None
    return cache["_gsj_dexnet_sdf"]


def dexnet_poses(view, ids, T_cam_obj) -> np.ndarray:
    """Mode dexnet's object poses: graspnetAPI's (the annotation xml through its euler angles,
    float32: ``gsj.labels.dexnet.annotation_poses``) where the view has its xml, else T_cam_obj
    rounded to float32. (n, 4, 4) float64 holding float32 values."""
    from gsj.labels import dexnet

    root = getattr(view, "root", None)
    path = None if root is None else (Path(root) / "scenes" / f"scene_{int(view.scene):04d}" / str(view.camera)
                                      / "annotations" / f"{int(view.view):04d}.xml")
    poses = dexnet.annotation_poses(path) if path is not None and path.is_file() else {}
    out = np.asarray(T_cam_obj, np.float32).astype(np.float64)
    for k, oid in enumerate(np.asarray(ids).tolist()):
        if oid in poses:
            out[k] = poses[oid]
    return out


def evaluate_view_grasps(grasps, view, meshes, cfg=None, *, return_contacts: bool = False,
                         sdfs: dict | None = None) -> dict:
    """Ground truth of grasps (N, 17) (camera frame of ``view``) on that view's GT scene.

    view: a ``gsj.graspnet.View`` or any object with ``object_ids`` (n,), ``poses``
    (n, 4, 4) T_cam_obj, ``camera_pose`` (4, 4), ``cam0_wrt_table`` (4, 4) (and optionally
    root/scene/camera/view for messages). meshes: {model id: trimesh.Trimesh} in metres,
    model frame, holding every id of the view. cfg: overrides of
    ``gsj.labels.config.default_config()`` (or a config with a ``labels`` sub-dict).
    sdfs: mode ``dexnet`` only, optional {model id: ``gsj.labels.dexnet.DexSdf``}; default each
    model's ``models/%03d/textured.sdf`` under ``view.root``, else one made from its mesh.
    Returns dict of (N,) arrays (see the module docstring for the values of failures).
    GsjError on bad grasps (shape, NaN, rotations, widths outside the gripper), grasp object
    ids (column 16) that are neither -1 nor in the scene, missing or degenerate meshes.
    """
    c = resolve_config(cfg)
    gripper = gripper_from_config(c.gripper)
    name = _view_name(view)
    g = validate_grasps(grasps, source=f"grasps on {name}", max_width=gripper.max_width)
    n = g.shape[0]
    ids, T_cam_obj = _scene_arrays(view)
    T_cam_table = table_from_view(view) if c.with_table else None
    col = np.rint(g[:, OBJECT_ID]).astype(np.int64)
    stray = (col != -1) & ~np.isin(col, ids)
    if stray.any():
        i = int(np.flatnonzero(stray)[0])
        raise GsjError(f"grasps on {name}: {int(stray.sum())} grasps name object ids not in the "
                       f"scene (row {i}: object {int(col[i])}; scene objects {ids.tolist()}); "
                       "column 16 must be a scene object id or -1")
    for oid in ids.tolist():
        if oid not in meshes:
            raise GsjError(f"{name}: no mesh for object {oid}; pass meshes for all scene objects "
                           f"(gsj.graspnet.load_meshes(root, view.object_ids))")
        check_mesh(meshes[oid], oid)
    if n == 0:
        return empty_result(0, return_contacts=return_contacts)
    if c.mode == "dexnet":
        sdfs = {oid: (sdfs or {}).get(oid) or model_sdf(meshes[oid], oid, _sdf_path(view, oid))
                for oid in ids.tolist()}
        T_cam_obj = dexnet_poses(view, ids, T_cam_obj)

    # 1. GT scene points, camera frame; owner = instance index of each model point.
    model_pts, owner = [], []
    for k, (oid, T) in enumerate(zip(ids.tolist(), T_cam_obj)):
        p = model_points(meshes[oid], c)
        model_pts.append(p @ T[:3, :3].T + T[:3, 3])
        owner.append(np.full(p.shape[0], k, np.int32))
    model_pts = np.concatenate(model_pts) if model_pts else np.zeros((0, 3))
    owner = np.concatenate(owner) if owner else np.zeros(0, np.int32)
    t = grasp_translations(g)
    scene = model_pts
    if T_cam_table is not None:
        # exact crop: a table point outside every gripper's bounding ball cannot enter a gripper
        centre, radius = grasp_balls(g, gripper)
        T_table_cam = invert(T_cam_table)
        c_table = centre @ T_table_cam[:3, :3].T + T_table_cam[:3, 3]
        tab = table_points_near(T_cam_table, (c_table - radius[:, None]).min(0),
                                (c_table + radius[:, None]).max(0), c.table_size,
                                c.table_thickness, c.table_grid)
        scene = np.concatenate([scene, tab])

    # 2. assignment: instance of the nearest model point to the grasp point
    max_d = c.assign_max_distance if c.assign_max_distance > 0 else None
    inst, _ = assign_objects(t, model_pts, owner, max_distance=max_d)
    object_id = np.where(inst >= 0, ids[np.maximum(inst, 0)] if ids.size else -1, -1).astype(np.int32)

    # 3. collision / empty on every scene point (mode dexnet: collision_detection's workspace, the
    #    scene points strictly inside the assigned object's posed model-cloud bbox +- 5 cm)
    if c.mode == "dexnet":
        collision, inner = np.zeros(n, bool), np.zeros(n, np.int32)
        for k in np.unique(inst[inst >= 0]).tolist():
            sel = np.flatnonzero(inst == k)
            mp = model_pts[owner == k]
            lo, hi = mp.min(axis=0) - WORKSPACE_OUTLIER, mp.max(axis=0) + WORKSPACE_OUTLIER
            ws = scene[np.all((scene > lo) & (scene < hi), axis=1)]
            pig = points_in_gripper(g[sel], ws, gripper, tree=cKDTree(ws) if len(ws) else None)
            collision[sel], inner[sel] = pig["collision"], pig["inner_count"]
    else:
        pig = points_in_gripper(g, scene, gripper, tree=cKDTree(scene) if len(scene) else None)
        collision = pig["collision"]
        inner = pig["inner_count"]
    empty = inner < int(c.empty_thresh)

    # 4. contacts on the exact mesh of each grasp's assigned instance (one batch per instance)
    found = np.zeros(n, bool)
    mu = np.full(n, np.inf)
    dex_score = np.full(n, -1.0, np.float32)
    contacts = {k: np.full((n, 3), np.nan) for k in ("p1", "n1", "p2", "n2")} if return_contacts else None
    R = grasp_rotations(g)
    for k in np.unique(inst[inst >= 0]).tolist():
        sel = np.flatnonzero(inst == k)
        T_obj_cam = invert(T_cam_obj[k])
        go = g[sel].copy()
        Ro = np.einsum("ij,njk->nik", T_obj_cam[:3, :3], R[sel])
        go[:, ROTATION] = Ro.reshape(-1, 9)
        go[:, TRANSLATION] = t[sel] @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
        if c.mode == "dexnet":
            from gsj.labels import dexnet

            cts = dexnet.score_grasps(g[sel], T_cam_obj[k], sdfs[int(ids[k])], tuple(sorted(c.mu_list))[::-1])
            dex_score[sel] = cts["score"]
        else:
            cts = grasp_contacts(go, meshes[int(ids[k])], mode=c.mode)
        f = cts["found"]
        m = min_friction_from_contacts(cts["p1"], cts["n1"], cts["p2"], cts["n2"])
        mu[sel] = np.where(f, m, np.inf)
        found[sel] = f & np.isfinite(m)
        if contacts is not None:
            Tc = T_cam_obj[k]
            for key in ("p1", "p2"):
                contacts[key][sel] = cts[key] @ Tc[:3, :3].T + Tc[:3, 3]
            for key in ("n1", "n2"):
                contacts[key][sel] = cts[key] @ Tc[:3, :3].T

    ladder = dex_score if c.mode == "dexnet" else ladder_from_min_friction(mu, c.mu_list)
    ladder = np.where(collision | empty | ~found, -1.0, ladder).astype(np.float32)
    out = dict(object_id=object_id, collision=collision.astype(bool), empty=empty.astype(bool),
               min_friction=mu.astype(np.float32), min_friction_ladder=ladder,
               num_inner_points=inner.astype(np.int32))
    if contacts is not None:
        out["contact_found"] = found
        out.update({k: v.astype(np.float32) for k, v in contacts.items()})
    return out
