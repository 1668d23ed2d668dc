"""Contact-GraspNet training targets from GraspNet-format labels (generated worlds or GraspNet-1Billion).

Contact-GraspNet (Sundermeyer et al., ICRA 2021; NVlabs/contact_graspnet) learns, per point of
the observed cloud, whether a successful grasp's jaw contact lies there, and that grasp's
baseline, approach and width. Its labels come in two steps, which this module follows:

1. **Grasps -> contacts** (``tools/create_contact_infos.py``, ``mesh_utils.grasp_contact_location``,
   ``tf_train_ops.load_contact_grasps``): every successful, collision-free grasp of the scene
   gives its two jaw contacts on the mesh as TWO rows, ``scene_contact_points (M, 2, 3)`` ->
   contact 0 with direction ``-(c0 - c1) / |c0 - c1|`` and contact 1 with the flipped direction
   ``(c0 - c1) / |c0 - c1|`` (each row's baseline points from it towards the other jaw's contact),
   width ``|c0 - c1|`` ("finger diffs", at least float32 eps), approach = the grasp's approach
   axis (its z column). ``num_pos_contacts: 8000`` grasps (16000 rows) per scene are sampled.
2. **Contacts -> points** (``contact_graspnet.compute_labels``): the rows moved into the camera
   frame; a point is a positive contact iff the mean squared distance of its ``k`` nearest
   rows is < ``max_radius**2`` (config.yaml ``DATA.labels``: ``k: 1``, ``max_radius: 0.005``),
   and takes the (normalised mean) baseline, approach and width of those ``k`` rows. Its
   ``filter_z`` (``z_val: -0.1``: drop rows whose camera-frame baseline has z <= -0.1, i.e.
   contacts on the far side of the object) masks the mesh-frame copy of the rows while the
   distances use the camera-frame copy, so in the released code it has no effect; here it is
   ``point_targets(..., z_val=None)`` (the released behaviour), ``z_val=-0.1`` the intended one.
   The loss then rebuilds, at every positive point, the grasp ``build_6d_grasp(approach,
   baseline, point, width)`` (columns baseline, approach x baseline, approach; translation
   ``contact + width/2 * baseline - gripper_depth * approach``, gripper_depth 0.1034).

What differs, because the labels differ: CGN's grasps are ACRONYM's (flex simulation success);
here a grasp is a cell of GraspNet's dense grid (``grasp_label/%03d_labels.npz``: grasp point x
300 views x 12 angles x 4 depths, graspnetAPI's ``loadGrasp`` frame) that is GOOD: force
closure at friction <= ``mu`` (``0 < score <= mu``, compared in float32 as graspnetAPI does)
and not in collision in that scene (``collision_label/scene_%04d/collision_labels.npz``,
``arr_i`` = the scene's i-th object in the view's meta order, as graspnetAPI's loadGrasp pairs
them). Its jaw contacts are the labeller's own (``gsj.labels.dense``): both jaws start at the
gripper's maximum opening on the fingertip line ``t + depth * approach`` and close along the
closing axis onto the first front-facing surface (``dense.first_front_hits``, the same embree
casts that gave the stored score; in the labels' ``graspnetapi`` mode each jaw closes only to
the fingertip centre and a jaw starting inside takes its exit, dex-net's ``close_fingers``);
jaw 1 (from ``-y``) is row 2k, jaw 2 row 2k+1. The gripper's maximum opening and the mode come
from ``grasp_label/labels.json`` (what ``gsj world-labels`` used), else (a GraspNet-1Billion
copy, dex-net's labels) gsj's default gripper (0.1 m, GraspNet's) and ``graspnetapi``.

gsj cgn-train's recipe (issue 27; ``view_example`` keys, CGN's behaviour by default): the rows
drawn once per scene (``grasp_draw='scene'``, seeded by ``(label_seed, scene)``, cached per view)
instead of per example; only the rows whose grasp, rebuilt as the estimator rebuilds a prediction
(``placement.place_grasps``, the width of its bin), is good under gsj's ground truth
(``positives='rebuilt'``, ``rebuilt_good``); and per point up to ``candidates`` such rows within
the radius (``cand_*``: the ADD-S candidates).

A scene with fewer good grasps than the draw uses each once (cgn tops up with repeats, which
changes no nearest-row label).

Cost: a scene's good cells (a few bytes each) are found once per process and kept (LRU,
``CACHE_SCENES`` scenes, revalidated by file mtimes); per view only the drawn grasps are
ray-cast (``label_rows // 2`` in ``view_example``, 2 rays each) and the points' nearest contacts
come from one KD-tree query: no Python loop over grasps or points. ``benchmarks/cgn_targets.py``
(quick world, cgn's sizes): 0.3 s per view with the scene cached, 3.6% of one forward pass of
the paper-size network on the same cloud, so training computes targets in its input pipeline
(a fresh cloud subset and grasp draw per example) rather than reading them from records.
"""

from __future__ import annotations

import collections
import json
import threading
from pathlib import Path

import numpy as np

from gsj.errors import GsjError

GRIPPER_DEPTH = 0.1034     # cgn: hand base -> contact along the approach (build_6d_grasp default)
LABEL_RADIUS = 0.005       # cgn config.yaml DATA.labels.max_radius
NUM_POS_CONTACTS = 8000    # cgn config.yaml DATA.labels.num_pos_contacts (grasps; 2 rows each)
Z_VAL = -0.1               # cgn config.yaml DATA.labels.z_val (filter_z: see the module docstring)
CACHE_SCENES = 32
CACHE_VIEWS = 64
DEPTH_KINDS = ("noisy", "clean", "mixed")
POSITIVES = ("contact", "rebuilt")
GRASP_DRAWS = ("step", "scene")


def default_target_config():
    """The target settings view_example reads (CGN's config.yaml defaults), as a ConfigDict."""
    import ml_collections

    c = ml_collections.ConfigDict()
    c.num_points = 20000                 # cgn DATA.raw_num_points (the network's input size)
    c.label_rows = 2 * NUM_POS_CONTACTS  # contact rows the point labels come from: cgn's 8000 grasps
    c.max_grasps = 2 * NUM_POS_CONTACTS  # padded rows of gt_poses (a subset of the label rows)
    c.radius = LABEL_RADIUS
    c.mu = 0.4                           # good = force closure at friction <= mu (seed 000's cut)
    c.gripper_depth = GRIPPER_DEPTH
    c.depth = "noisy"                    # 'noisy' (the sensor's depth) or 'clean' (generated worlds)
    c.z_val = ml_collections.FieldReference(None, field_type=float)  # None = cgn's released rule
    c.crop_margin = 0.0                  # > 0: only the points within this of an object (crop_near_objects)
    c.label_choice = "nearest"           # which good grasp labels a point (point_targets)
    # The recipe of issue 27 (configs/cgn_train.py's presets set these; the defaults are CGN's):
    c.grasp_draw = "step"                # 'step': the label rows drawn afresh per example (CGN, from rng);
    #                                      'scene': once per scene, seeded by (label_seed, scene)
    c.label_seed = 0
    c.positives = "contact"              # 'contact': within radius of a good contact (CGN); 'rebuilt':
    #                                      within radius of a row whose grasp, rebuilt as the estimator
    #                                      rebuilds it (``placement``, the width of its bin), is good
    c.candidates = 1                     # per point, the K nearest (rebuilt-good) rows within radius
    c.width_bins = ()                    # bin edges: rebuilt widths are the value of the width's bin
    return c


LABEL_CHOICES = ("nearest", "view")
_VIEW_CANDIDATES = 32


# ------------------------------------------------------------------------------ scene cache
class _SceneGood:
    """The good cells of one scene's objects (view meta order), model frame, compact.

    Per object: object id, grasp points (Np, 3) float64, and per good cell its point index,
    view index, stored angle, depth and width (the opening) and score (the friction level).
    """

    def __init__(self, object_ids, points, pidx, vidx, angle, depth, width, score, num_views):
        self.object_ids = object_ids
        self.points, self.pidx, self.vidx = points, pidx, vidx
        self.angle, self.depth, self.width, self.score = angle, depth, width, score
        self.num_views = num_views
        self.counts = np.array([len(p) for p in pidx], np.int64)


_CACHE: "collections.OrderedDict[tuple, _SceneGood]" = collections.OrderedDict()
_LOCK = threading.Lock()


def _npz(path: Path, keys, what: str) -> dict:
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in keys if k not in f.files]
            if missing:
                raise GsjError(f"{path}: {what} has no {', '.join(missing)} (GraspNet-1Billion's keys: "
                               f"{', '.join(keys)})")
            return {k: f[k] for k in keys}
    except GsjError:
        raise
    except Exception as e:  # corrupt / truncated zip, bad .npy header
        raise GsjError(f"{path}: {what} is not a readable .npz ({type(e).__name__}: {e}); "
                       "relabel with 'gsj world-labels'") from e


def _label_files(root: Path, scene: int, object_ids) -> tuple[list[Path], Path]:
    from gsj.graspnet import collision_label_path, grasp_label_path

    grasp = [grasp_label_path(root, oid) for oid in object_ids]
    for oid, p in zip(object_ids, grasp):
        if not p.is_file():
            raise GsjError(f"{p}: grasp labels of object {int(oid)} (in scene {int(scene)}) are missing; "
                           f"run 'gsj world-labels --root {root}' (training skips scene {int(scene)})")
    coll = collision_label_path(root, scene)
    if not coll.is_file():
        raise GsjError(f"{coll}: collision labels of scene {int(scene)} are missing; run "
                       f"'gsj world-labels --root {root}' (training skips scene {int(scene)})")
    return grasp, coll


def _scene_good(root: Path, scene: int, object_ids: np.ndarray, mu: float) -> _SceneGood:
    """The scene's good cells (cached; the cache key holds the files' mtimes)."""
    grasp_paths, coll_path = _label_files(root, scene, object_ids)
    key = (str(root.resolve()), int(scene), tuple(int(i) for i in object_ids), float(np.float32(mu)),
           tuple(p.stat().st_mtime_ns for p in grasp_paths), coll_path.stat().st_mtime_ns)
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    n = len(object_ids)
    coll = _npz(coll_path, [f"arr_{i}" for i in range(n)], f"collision labels of scene {int(scene)} "
                f"({n} objects in its views)")
    mu32 = np.float32(mu)
    points, pidx, vidx, angle, depth, width, score = [], [], [], [], [], [], []
    num_views = None
    for i, (oid, path) in enumerate(zip(object_ids.tolist(), grasp_paths)):
        lab = _npz(path, ["points", "offsets", "scores"], f"grasp labels of object {oid}")
        s = np.asarray(lab["scores"], np.float32)
        off = lab["offsets"]
        c = np.asarray(coll[f"arr_{i}"], bool)
        if s.ndim != 4 or off.shape != s.shape + (3,) or lab["points"].shape != (s.shape[0], 3):
            raise GsjError(f"{path}: grasp labels of object {oid} have points {lab['points'].shape}, offsets "
                           f"{off.shape}, scores {s.shape}; expected (Np, 3), (Np, V, A, D, 3), (Np, V, A, D)")
        if c.shape != s.shape:
            raise GsjError(f"{coll_path}: arr_{i} (object {oid} of scene {int(scene)}) has shape {c.shape}, "
                           f"its grasp labels {path.name} have {s.shape}; relabel the scene")
        if num_views is None:
            num_views = s.shape[1]
        elif s.shape[1] != num_views:
            raise GsjError(f"{path}: {s.shape[1]} views, the scene's other objects {num_views}")
        # graspnetAPI loadGrasp: mask = (fric_coefs <= thresh) & (fric_coefs > 0) & ~collision (float32)
        flat = np.flatnonzero(((s <= mu32) & (s > 0) & ~c).reshape(-1))
        p_i, v_i, _, _ = np.unravel_index(flat, s.shape)
        o = off.reshape(-1, 3)
        points.append(np.asarray(lab["points"], np.float64))
        pidx.append(p_i.astype(np.int32))
        vidx.append(v_i.astype(np.int32))
        angle.append(o[flat, 0].astype(np.float32))
        depth.append(o[flat, 1].astype(np.float32))
        width.append(o[flat, 2].astype(np.float32))
        score.append(s.reshape(-1)[flat])
    good = _SceneGood(np.asarray(object_ids, np.int64), points, pidx, vidx, angle, depth, width, score,
                      num_views or 1)
    with _LOCK:
        _CACHE[key] = good
        while len(_CACHE) > CACHE_SCENES:
            _CACHE.popitem(last=False)
    return good


def label_rules(root) -> tuple[float, str]:
    """(max_width, mode) the labeller cast its jaws with: ``grasp_label/labels.json``'s scene
    config (``gsj world-labels``; labels from before modes existed are ``exact``), else, for a
    GraspNet-1Billion copy (dex-net's labels), the default gripper (0.1 m) and ``graspnetapi``."""
    from gsj.grasps.gripper import gripper_from_config
    from gsj.labels.config import resolve_config

    path = Path(root) / "grasp_label" / "labels.json"
    if not path.is_file():
        return float(gripper_from_config(resolve_config(None).gripper).max_width), "graspnetapi"
    try:
        scene_cfg = json.loads(path.read_text())["config"]["scene"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise GsjError(f"{path}: unreadable labels manifest ({type(e).__name__}: {e}); relabel") from e
    c = resolve_config(scene_cfg)
    return float(gripper_from_config(c.gripper).max_width), str(c.get("mode", "exact"))


_VIEWS: dict[int, np.ndarray] = {}


def _views(n: int) -> np.ndarray:
    from gsj.labels import dense

    if n not in _VIEWS:
        _VIEWS[n] = dense.generate_views(n)
    return _VIEWS[n]


def _object_contacts(mesh, points, pidx, vidx, angle, depth, num_views, max_width, mode, chunk=250_000):
    """Jaw contacts of the given good cells on ``mesh`` (model frame), as the labeller finds them.

    Rotation = graspnetAPI's ``batch_viewpoint_params_to_matrix(-view, stored angle)``; fingertip
    centre c = point + depth * approach; jaws from c -+ (max_width/2) y closing along -+y over the
    whole opening onto front faces (mode ``exact``), or only to c, an exit counting (``graspnetapi``),
    as ``dense.dense_object_labels`` casts them -> (found (k,), p1 (k, 3), p2 (k, 3), R (k, 3, 3)) float64.
    """
    from gsj.labels import dense

    k = len(pidx)
    found = np.zeros(k, bool)
    p1 = np.zeros((k, 3))
    p2 = np.zeros((k, 3))
    rot = np.zeros((k, 3, 3))
    half = 0.5 * max_width
    reach = half if mode == "graspnetapi" else 2 * half
    kw = dict(back_faces=True) if mode == "graspnetapi" else {}
    for s in range(0, k, chunk):  # chunks of rays, not a loop over grasps
        sl = slice(s, s + chunk)
        R = dense.viewpoint_params_to_matrix(-_views(num_views)[vidx[sl]], angle[sl]).astype(np.float64)
        x, y = R[:, :, 0], R[:, :, 1]
        c = points[pidx[sl]] + depth[sl].astype(np.float64)[:, None] * x
        n = len(c)
        ok, hit, _ = dense.first_front_hits(mesh, np.concatenate([c - half * y, c + half * y]),
                                            np.concatenate([y, -y]), np.full(2 * n, reach), **kw)
        found[sl] = ok[:n] & ok[n:]
        p1[sl], p2[sl], rot[sl] = hit[:n], hit[n:], R
    return found, p1, p2, rot


# ------------------------------------------------------------------------------ public API
def _empty_gt() -> dict:
    return dict(contacts=np.zeros((0, 3), np.float32), baseline=np.zeros((0, 3), np.float32),
                approach=np.zeros((0, 3), np.float32), width=np.zeros((0,), np.float32),
                poses=np.zeros((0, 4, 4), np.float32), object_id=np.zeros((0,), np.int32),
                score=np.zeros((0,), np.float32), grasp=np.zeros((0, 17), np.float32))


def cgn_poses(contacts, baseline, approach, width, gripper_depth=GRIPPER_DEPTH) -> np.ndarray:
    """CGN's ``build_6d_grasp`` (NumPy, float64): (G, 4, 4) with columns baseline, approach x
    baseline, approach; translation contact + width/2 * baseline - gripper_depth * approach."""
    b = np.asarray(baseline, np.float64)
    a = np.asarray(approach, np.float64)
    T = np.zeros((len(b), 4, 4))
    T[:, :3, 0] = b
    T[:, :3, 1] = np.cross(a, b)
    T[:, :3, 2] = a
    T[:, :3, 3] = (np.asarray(contacts, np.float64) + 0.5 * np.asarray(width, np.float64)[:, None] * b
                   - float(gripper_depth) * a)
    T[:, 3, 3] = 1.0
    return T


def view_gt_grasps(view, *, mu: float = 0.4, gripper_depth: float = GRIPPER_DEPTH, max_grasps=None,
                   seed=0) -> dict:
    """``gt_grasps`` of an already loaded ``gsj.graspnet.View`` (see there)."""
    from gsj import graspnet

    root = Path(view.root)
    if max_grasps is not None and int(max_grasps) < 0:
        raise GsjError(f"max_grasps={max_grasps}: must be >= 0 (contact rows; None = all)")
    good = _scene_good(root, view.scene, np.asarray(view.object_ids, np.int64), mu)
    total = int(good.counts.sum())
    if max_grasps is None or 2 * total <= int(max_grasps):
        chosen = np.arange(total)
    else:  # cgn load_contact_grasps: a random subset of the scene's grasps, without replacement
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        chosen = np.sort(rng.choice(total, size=int(max_grasps) // 2, replace=False))
    if chosen.size == 0:
        return _empty_gt()
    starts = np.concatenate([[0], np.cumsum(good.counts)])
    max_width, mode = label_rules(root)
    meshes = graspnet.load_meshes(root, good.object_ids)
    parts = []
    for i, oid in enumerate(good.object_ids.tolist()):  # one batch of rays per object
        sel = chosen[(chosen >= starts[i]) & (chosen < starts[i + 1])] - starts[i]
        if sel.size == 0:
            continue
        found, p1, p2, Rg = _object_contacts(meshes[oid], good.points[i], good.pidx[i][sel], good.vidx[i][sel],
                                             good.angle[i][sel], good.depth[i][sel], good.num_views, max_width, mode)
        T = np.asarray(view.poses[i], np.float64)
        R, t = T[:3, :3], T[:3, 3]
        f = found
        Rc = np.einsum("ij,kjl->kil", R, Rg[f])
        # graspnetAPI loadGrasp's 17 floats: score 1.1 - friction, width, height 0.02, depth, R, t, id
        g17 = np.concatenate([1.1 - good.score[i][sel][f, None].astype(np.float64), good.width[i][sel][f, None],
                              np.full((int(f.sum()), 1), 0.02), good.depth[i][sel][f, None], Rc.reshape(-1, 9),
                              good.points[i][good.pidx[i][sel][f]] @ R.T + t, np.full((int(f.sum()), 1), oid)], 1)
        parts.append((p1[f] @ R.T + t, p2[f] @ R.T + t, Rc[:, :, 0],
                      np.full(int(f.sum()), oid, np.int32), good.score[i][sel][f], g17))
    if not parts:
        return _empty_gt()
    p1, p2, a, oid, score, g17 = (np.concatenate(x) for x in zip(*parts))
    d01 = p1 - p2
    w = np.maximum(np.linalg.norm(d01, axis=1), np.finfo(np.float32).eps)
    g = len(w)
    contacts = np.empty((2 * g, 3))
    baseline = np.empty((2 * g, 3))
    contacts[0::2], contacts[1::2] = p1, p2
    baseline[0::2] = -d01 / w[:, None]   # row 2k: from jaw 1's contact towards jaw 2's
    baseline[1::2] = d01 / w[:, None]    # row 2k+1: flipped (cgn load_contact_grasps)
    approach = np.repeat(a / np.linalg.norm(a, axis=1, keepdims=True), 2, axis=0)
    width = np.repeat(w, 2)
    poses = cgn_poses(contacts, baseline, approach, width, gripper_depth)
    return dict(contacts=contacts.astype(np.float32), baseline=baseline.astype(np.float32),
                approach=approach.astype(np.float32), width=width.astype(np.float32),
                poses=poses.astype(np.float32), object_id=np.repeat(oid, 2),
                score=np.repeat(score, 2).astype(np.float32), grasp=np.repeat(g17, 2, axis=0).astype(np.float32))


def gt_grasps(root, scene, camera, view, *, mu: float = 0.4, gripper_depth: float = GRIPPER_DEPTH,
              max_grasps=None, seed=0) -> dict:
    """The view's good grasps as CGN's contact rows, in the camera frame of that view (float32).

    Good = force closure at friction <= ``mu`` in the dense labels and not in collision in the
    scene's collision labels (module docstring). Each grasp gives two rows, 2k (jaw 1) and 2k+1
    (jaw 2): contacts (G, 3), baseline (G, 3) unit from the row's contact towards the other
    jaw's, approach (G, 3) unit, width (G,) contact-to-contact distance, poses (G, 4, 4) CGN's
    grasp pose (``cgn_poses``); extra: object_id (G,) int32, score (G,) the stored friction level,
    grasp (G, 17) the grid cell as graspnetAPI's loadGrasp gives it (score 1.1 - friction, the
    stored opening, height 0.02, depth, R, t = the grasp point, object id).
    ``max_grasps``: at most this many ROWS (``max_grasps // 2`` grasps drawn without
    replacement, seeded by ``seed``); None = every good grasp of the scene (can be millions).
    Labels missing for an object of the scene -> GsjError naming the object and the file.
    """
    from gsj import graspnet

    return view_gt_grasps(graspnet.load_view(root, scene, camera, view), mu=mu, gripper_depth=gripper_depth,
                          max_grasps=max_grasps, seed=seed)


def point_targets(points, gt: dict, radius: float, *, z_val=None, choose: str = "nearest") -> dict:
    """CGN's ``compute_labels`` (k = 1) for points (N, 3) in the frame of ``gt``'s rows.

    contact (N,) float32 1 iff the nearest row's squared distance < radius**2 (strict, as cgn);
    baseline, approach (N, 3), width (N,) of that row (zeros where contact == 0); gt_index (N,)
    int32 its row (-1 where none). ``z_val``: None = cgn's released code (its filter_z has no
    effect); a float keeps only rows whose baseline z > z_val (cgn's intended filter_z).
    ``choose``: which row labels a contact point: 'nearest' (cgn) the nearest row, one arbitrary
    good grasp of its contact; 'view' of the rows within the radius (at most the 32 nearest), the
    one whose approach is most aligned with the camera ray through the point (the frame's origin
    is the camera): neighbouring points then get the same mode of a contact's good grasps, and
    the hand comes from the side the camera sees. The contact labels are the same in both.
    """
    if choose not in LABEL_CHOICES:
        raise GsjError(f"label_choice={choose!r}: choose one of {', '.join(LABEL_CHOICES)}")
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(pts)
    out = dict(contact=np.zeros(n, np.float32), baseline=np.zeros((n, 3), np.float32),
               approach=np.zeros((n, 3), np.float32), width=np.zeros(n, np.float32),
               gt_index=np.full(n, -1, np.int32))
    c = np.asarray(gt["contacts"], np.float64).reshape(-1, 3)
    rows = np.arange(len(c))
    if z_val is not None:
        rows = rows[np.asarray(gt["baseline"], np.float64).reshape(-1, 3)[:, 2] > float(z_val)]
    if n == 0 or rows.size == 0 or not radius > 0:
        return out
    tree = cKDTree(c[rows])
    # The k nearest rows within the bound (cgn: k = 1), then the radius rule on exact distances.
    k = 1 if choose == "nearest" else min(_VIEW_CANDIDATES, len(rows))
    d, j = tree.query(pts, k=k, distance_upper_bound=float(radius) * (1 + 1e-6) + 1e-12)
    d, j = d.reshape(n, k), j.reshape(n, k)
    near = np.isfinite(d)
    rk = rows[np.where(near, j, 0)]                                       # (N, k) candidate rows
    within = near & (np.sum((pts[:, None] - c[rk]) ** 2, axis=2) < float(radius) ** 2)
    if choose == "view":   # the candidate whose approach is best aligned with the camera ray
        ray = pts / np.maximum(np.linalg.norm(pts, axis=1, keepdims=True), 1e-12)
        pref = np.einsum("nkj,nj->nk", np.asarray(gt["approach"], np.float64)[rk], ray)
    else:                  # k = 1: the nearest
        pref = np.zeros((n, k))
    best = np.argmax(np.where(within, pref, -np.inf), axis=1)
    r = rk[np.arange(n), best]
    hit = within.any(axis=1)
    idx = np.where(hit, r, -1)
    out["contact"] = hit.astype(np.float32)
    out["gt_index"] = idx.astype(np.int32)
    for k in ("baseline", "approach"):
        out[k] = np.where(hit[:, None], np.asarray(gt[k], np.float32)[r], 0).astype(np.float32)
    out["width"] = np.where(hit, np.asarray(gt["width"], np.float32)[r], 0).astype(np.float32)
    return out


_VIEW_CACHE: "collections.OrderedDict[tuple, dict]" = collections.OrderedDict()


def network_widths(width, width_bins) -> np.ndarray:
    """The width a network outputs for a label width: its bin's value (``width_bins`` edges), or
    the width itself without bins."""
    from gsj.models.cgn import width_bin_index, width_bin_values

    w = np.asarray(width, np.float32)
    if not width_bins:
        return w
    return width_bin_values(width_bins)[width_bin_index(w, width_bins)]


def rebuilt_grasps(gt: dict, placement, width_bins=()) -> np.ndarray:
    """Each contact row's grasp rebuilt as the estimator rebuilds a prediction (``placement.
    place_grasps`` of its contact, approach, baseline and the width of its bin) -> (G, 17) float32."""
    from gsj.estimators.contact_graspnet.placement import place_grasps
    from gsj.grasps.array import make_grasps

    if len(gt["width"]) == 0:
        return np.zeros((0, 17), np.float32)
    max_width = float(_get(placement, "max_width_m", 0.1))
    R, t, op = place_grasps(gt["contacts"], gt["approach"], gt["baseline"], network_widths(gt["width"], width_bins),
                            placement, max_width)
    return make_grasps(R, t, op, depths=float(placement["depth_m"]),
                       object_ids=np.asarray(gt["object_id"])).astype(np.float32)


def perfect_grasps(points, tgt: dict, placement, width_bins=(), object_ids=None) -> np.ndarray:
    """What a network that predicts its targets exactly outputs at ``points`` (M, 3): each point's
    label grasp (``tgt``: baseline, approach, width per point; the nearest candidate) built AT
    the point with its width's bin value, as the estimator places a prediction -> (M, 17) float32
    (rows of points without a label: an arbitrary frame; mask them with tgt['contact'])."""
    b = np.asarray(tgt["baseline"], np.float64)
    a = np.asarray(tgt["approach"], np.float64)
    ok = np.linalg.norm(b, axis=1) > 0
    b = np.where(ok[:, None], b, [1.0, 0.0, 0.0])
    a = np.where(ok[:, None], a, [0.0, 0.0, 1.0])
    gt = dict(contacts=np.asarray(points, np.float64), baseline=b, approach=a, width=np.asarray(tgt["width"]),
              object_id=np.full(len(b), -1) if object_ids is None else np.asarray(object_ids))
    return rebuilt_grasps(gt, placement, width_bins)


def judge_grasps(view, grasps, mu: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """(good (G,), collision (G,)) of graspnetAPI grasps under gsj's ground truth: force closure
    at friction <= mu, no collision."""
    from gsj import graspnet
    from gsj.labels import evaluate_view_grasps, good_grasps

    if len(grasps) == 0:
        return np.zeros(0, bool), np.zeros(0, bool)
    r = evaluate_view_grasps(np.asarray(grasps, np.float32), view, graspnet.load_meshes(view.root, view.object_ids))
    return good_grasps(r, mu), np.asarray(r["collision"], bool)


def rebuilt_good(view, gt: dict, placement, width_bins=(), mu: float = 0.4) -> np.ndarray:
    """(G,) bool: the row's rebuilt grasp (``rebuilt_grasps``) is good under gsj's ground truth
    (force closure at friction <= mu, no collision), the measure the estimator is judged by."""
    return judge_grasps(view, rebuilt_grasps(gt, placement, width_bins), mu)[0]


def point_candidates(points, contacts, radius: float, k: int) -> np.ndarray:
    """(N, k) int32: per point the rows of ``contacts`` within ``radius`` (strictly), nearest
    first, -1 padded (one KD-tree query)."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    c = np.asarray(contacts, np.float64).reshape(-1, 3)
    out = np.full((len(pts), int(k)), -1, np.int32)
    if len(pts) == 0 or len(c) == 0 or int(k) < 1:
        return out
    kk = min(int(k), len(c))
    d, j = cKDTree(c).query(pts, k=kk, distance_upper_bound=float(radius) * (1 + 1e-6) + 1e-12)
    d, j = d.reshape(len(pts), kk), j.reshape(len(pts), kk)
    near = np.isfinite(d)
    jj = np.where(near, j, 0)
    within = near & (np.sum((pts[:, None] - c[jj]) ** 2, axis=2) < float(radius) ** 2)
    out[:, :kk] = np.where(within, jj, -1)
    return out


def _get(cfg, key, default):
    if cfg is None:
        return default
    if hasattr(cfg, "get"):
        v = cfg.get(key, default)
    else:
        v = getattr(cfg, key, default)
    return default if v is None and key != "z_val" else v


def crop_near_objects(points: np.ndarray, object_ids: np.ndarray, margin: float) -> np.ndarray:
    """Row indices (sorted) of the points on an object (``object_ids >= 0``, the segmentation) or
    within ``margin`` metres of one: the clutter with the table around it, as CGN's inference
    crops local regions around segmented objects (``--local_regions``). ``margin <= 0`` or no
    object point: every row. One KD-tree query, no loop over points."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    on = np.asarray(object_ids).reshape(-1) >= 0
    if not margin > 0 or not on.any():
        return np.arange(len(pts))
    d, _ = cKDTree(pts[on]).query(pts[~on], k=1, distance_upper_bound=float(margin))
    keep = on.copy()
    keep[~on] = d <= float(margin)
    return np.flatnonzero(keep)


def sample_cloud(points: np.ndarray, num_points: int, rng: np.random.Generator) -> np.ndarray:
    """Row indices (num_points,) of a cloud of M points: a random subset in random order, or, when
    M < num_points, all M then random repeats (cgn ``regularize_pc_point_count``)."""
    m = len(points)
    if m == 0:
        raise GsjError("the view has no valid depth pixel: no cloud to train on")
    if m >= num_points:
        return rng.permutation(m)[:num_points]
    return np.concatenate([rng.permutation(m), rng.integers(0, m, num_points - m)])


def set_view_cache(n: int) -> None:
    """Keep at most ``n`` views' contact rows in memory (``_view_rows``, least recently used
    dropped first). A hit is the array a miss computes (they are pure functions of the view and
    the key), so results never depend on it; cgn-train sets it from ``data.cache_views``."""
    global CACHE_VIEWS
    n = int(n)
    if n < 1:
        raise GsjError(f"cache_views={n}: at least 1 (views whose contact rows are kept in memory)")
    with _LOCK:
        CACHE_VIEWS = n
        while len(_VIEW_CACHE) > CACHE_VIEWS:
            _VIEW_CACHE.popitem(last=False)


def _view_rows(v, mu, gripper_depth, label_rows, grasp_draw, label_seed, positives, placement, width_bins, rng):
    """The view's contact rows (``view_gt_grasps``) for one example: drawn from ``rng``
    (grasp_draw 'step') or once per scene from (label_seed, scene) ('scene', cached per view),
    keeping only the rows whose rebuilt grasp is good (positives 'rebuilt')."""
    if grasp_draw == "step":
        gt = view_gt_grasps(v, mu=mu, gripper_depth=gripper_depth, max_grasps=label_rows,
                            seed=int(rng.integers(0, 2 ** 63 - 1)))
        if positives == "rebuilt":
            keep = rebuilt_good(v, gt, placement, width_bins, mu)
            gt = {k: a[keep] for k, a in gt.items()}
        return gt
    key = (str(Path(v.root).resolve()), int(v.scene), str(v.camera), int(v.view), float(mu), float(gripper_depth),
           int(label_rows), int(label_seed), positives,
           tuple(sorted((k, float(placement[k])) for k in placement)) if placement is not None else None,
           tuple(float(e) for e in width_bins))
    with _LOCK:
        hit = _VIEW_CACHE.get(key)
        if hit is not None:
            _VIEW_CACHE.move_to_end(key)
            return hit
    gt = view_gt_grasps(v, mu=mu, gripper_depth=gripper_depth, max_grasps=label_rows,
                        seed=np.random.default_rng([int(label_seed), int(v.scene)]))
    if positives == "rebuilt":
        keep = rebuilt_good(v, gt, placement, width_bins, mu)
        gt = {k: a[keep] for k, a in gt.items()}
    with _LOCK:
        _VIEW_CACHE[key] = gt
        while len(_VIEW_CACHE) > CACHE_VIEWS:
            _VIEW_CACHE.popitem(last=False)
    return gt


def view_example(root, scene, camera, view, cfg=None, rng=None, placement=None) -> dict:
    """One training example of fixed shapes (jit-friendly) for a view; cfg keys: see
    ``default_target_config`` (num_points, label_rows, max_grasps, radius, mu, gripper_depth,
    depth, z_val, crop_margin); rng: np.random.Generator or seed (draws the cloud subset and the grasps).
    ``crop_margin`` > 0: the cloud is first cropped to the points within that of an object
    (``crop_near_objects``), as the estimator crops it for a checkpoint trained so.

    points (num_points, 3) float32 observed cloud, camera frame (not centred); contact, baseline,
    approach, width per point (``point_targets`` against ``label_rows`` drawn rows, cgn's 16,000:
    every good grasp of a scene with fewer); gt_poses (max_grasps, 4, 4), gt_width
    (max_grasps,), gt_valid (max_grasps,) bool: at most max_grasps of those rows (pairs kept
    together), padded (identity pose, width 0, invalid). Extra: gt_contacts, gt_baseline,
    gt_approach (max_grasps, 3) padded with zeros, point_object (num_points,) int32 (label - 1,
    -1 = table or background), T_table_cam (4, 4) float32.
    """
    from gsj import graspnet

    d = default_target_config()
    num_points = int(_get(cfg, "num_points", d.num_points))
    max_grasps = int(_get(cfg, "max_grasps", d.max_grasps))
    label_rows = int(_get(cfg, "label_rows", d.label_rows))
    radius = float(_get(cfg, "radius", d.radius))
    mu = float(_get(cfg, "mu", d.mu))
    gripper_depth = float(_get(cfg, "gripper_depth", d.gripper_depth))
    depth = str(_get(cfg, "depth", d.depth))
    z_val = _get(cfg, "z_val", None)
    crop_margin = float(_get(cfg, "crop_margin", 0.0))
    label_choice = str(_get(cfg, "label_choice", "nearest"))
    grasp_draw = str(_get(cfg, "grasp_draw", d.grasp_draw))
    positives = str(_get(cfg, "positives", d.positives))
    k_cand = int(_get(cfg, "candidates", d.candidates))
    width_bins = tuple(float(e) for e in _get(cfg, "width_bins", d.width_bins))
    if depth not in DEPTH_KINDS:
        raise GsjError(f"depth={depth!r}: choose one of {', '.join(DEPTH_KINDS)}")
    if grasp_draw not in GRASP_DRAWS:
        raise GsjError(f"grasp_draw={grasp_draw!r}: choose one of {', '.join(GRASP_DRAWS)}")
    if positives not in POSITIVES:
        raise GsjError(f"positives={positives!r}: choose one of {', '.join(POSITIVES)}")
    if positives == "rebuilt" and placement is None:
        raise GsjError("positives='rebuilt' needs the placement the estimator rebuilds grasps with (depth_m, "
                       "tip_offset_m, near_clearance_m, far_clearance_m)")
    if k_cand < 1:
        raise GsjError(f"candidates={k_cand}: at least 1 (the rows within the radius each point keeps)")
    if num_points < 1 or max_grasps < 0 or label_rows < 0 or not radius > 0:
        raise GsjError(f"num_points={num_points} (>= 1), max_grasps={max_grasps} (>= 0), label_rows={label_rows} "
                       f"(>= 0), radius={radius} (> 0)")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(0 if rng is None else rng)
    v = graspnet.load_view(root, scene, camera, view)
    clean = depth == "clean" or (depth == "mixed" and bool(rng.random() < 0.5))
    if clean and v.depth_clean_m is None:
        raise GsjError(f"{graspnet.image_path(root, scene, camera, 'depth_clean', view)}: missing (the noise-free "
                       f"depth data.depth={depth} trains on); generate the world with 'gsj world' (it writes "
                       "depth_clean/), or train with --config.data.depth=noisy")
    pts, obj = graspnet.observed_points(v, per_object=True, clean=clean)
    if len(pts) == 0:
        raise GsjError(f"{graspnet.image_path(root, scene, camera, 'depth', view)}: view {view} of scene {scene} "
                       f"({camera}) has no valid depth pixel")
    crop = crop_near_objects(pts, obj, crop_margin)
    pts, obj = pts[crop], obj[crop]
    order = sample_cloud(pts, num_points, rng)
    pts, obj = pts[order], obj[order]
    gt = _view_rows(v, mu, gripper_depth, label_rows, grasp_draw, int(_get(cfg, "label_seed", 0)), positives,
                    placement, width_bins, rng)
    tgt = point_targets(pts, gt, radius, z_val=z_val, choose=label_choice)
    cand = point_candidates(pts, gt["contacts"], radius, k_cand) if k_cand > 1 else tgt["gt_index"][:, None]
    cvalid = cand >= 0
    cj = np.where(cvalid, cand, 0)
    cands = {}
    for k in ("baseline", "approach", "width"):
        src = np.asarray(gt[k], np.float32)
        if len(src) == 0:
            cands[f"cand_{k}"] = np.zeros(cand.shape + src.shape[1:], np.float32)
        else:
            cands[f"cand_{k}"] = np.where(cvalid.reshape(cvalid.shape + (1,) * (src.ndim - 1)), src[cj], 0).astype(np.float32)
    if len(gt["width"]) > max_grasps:  # a random subset of the pairs for the padded pose targets
        pairs = np.sort(rng.choice(len(gt["width"]) // 2, size=max_grasps // 2, replace=False))
        rows = np.stack([2 * pairs, 2 * pairs + 1], 1).reshape(-1)
        gt = {k: a[rows] for k, a in gt.items()}
    g = len(gt["width"])
    poses = np.broadcast_to(np.eye(4, dtype=np.float32), (max_grasps, 4, 4)).copy()
    poses[:g] = gt["poses"]
    pad3 = {k: np.zeros((max_grasps, 3), np.float32) for k in ("contacts", "baseline", "approach")}
    for k in pad3:
        pad3[k][:g] = gt[k]
    width = np.zeros(max_grasps, np.float32)
    width[:g] = gt["width"]
    valid = np.zeros(max_grasps, bool)
    valid[:g] = True
    return dict(points=pts.astype(np.float32), contact=tgt["contact"], baseline=tgt["baseline"],
                approach=tgt["approach"], width=tgt["width"], gt_poses=poses, gt_width=width, gt_valid=valid,
                gt_contacts=pad3["contacts"], gt_baseline=pad3["baseline"], gt_approach=pad3["approach"],
                point_object=obj.astype(np.int32), T_table_cam=np.asarray(v.T_table_cam, np.float32),
                cand_valid=cvalid, **cands)
