"""Grasps labelled per second (assignment + collision + empty + force closure) on one view.

Run:  .venv/bin/python benchmarks/labels.py [--grasps 4000] [--loop-grasps 400] [--old-loop 50]
Prints one JSON line. figures.grasps_per_s: ``gsj.labels.evaluate_view_grasps`` on a
generated cluttered scene (8 objects + table, 4000 antipodal-style grasps; wall clock, model
points cached as in a prep over many views); grasps_per_cpu_s: the same in process CPU time
(fairer on a shared, loaded machine); cold_grasps_per_s: the first call, including the 8 mm
surface sampling of every model.
baseline (same run, every call warmed up once, then REPS (5) rounds timed alternately, medians):
- per_object_loop (the fair per-grasp baseline, graspnetAPI's own structure): one KD-tree
  assignment, the scene cropped once per object (object box + 5 cm), then a Python loop over
  the object's grasps (gripper box test, two embree ray casts, friction ladder), on
  --loop-grasps grasps spread over the view;
- old_loop (the OLD baseline, kept beside it for one run to show the change): the same loop
  with a brute-force nearest model point and a fresh crop of the ~100k scene points per grasp,
  on --old-loop grasps.
Both are checked to give gsj's labels (``*_agreement``: fraction of grasps with the same object,
collision, empty and ladder). ratio = vectorised / loop rate. Target: >= 10,000 grasps/s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from types import SimpleNamespace

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from _common import REPS, emit, interleaved, median  # noqa: E402

from gsj.geometry import axis_angle_to_matrix, invert, look_at  # noqa: E402
from gsj.grasps import GripperModel, make_grasps  # noqa: E402
from gsj.labels import evaluate_view_grasps  # noqa: E402
from gsj.labels.evaluate import cached_model_points, table_from_view  # noqa: E402
from gsj.labels.force_closure import ladder_from_min_friction  # noqa: E402
from gsj.labels.scene_points import table_points  # noqa: E402


def generated_view(seed: int = 0):
    """A cluttered scene from the world generator (graspnet preset families), seen from one view."""
    from configs.world import get_config
    from gsj.world.objects import make_object_meshes
    from gsj.world.scenes import generate_scene
    cfg = get_config("quick")
    cfg.num_models = 10
    cfg.min_objects = cfg.max_objects = 8
    rng = np.random.default_rng(seed)
    meshes = make_object_meshes(rng, cfg)
    ids, T_table_obj = generate_scene(rng, meshes, cfg)
    T_table_cam0 = look_at([0.3, -0.3, 0.5], [0, 0, 0])
    T_table_cam = look_at([-0.25, 0.35, 0.45], [0, 0, 0.02])
    view = SimpleNamespace(object_ids=np.asarray(ids, np.int64),
                           poses=invert(T_table_cam)[None] @ T_table_obj,
                           camera_pose=invert(T_table_cam0) @ T_table_cam,
                           cam0_wrt_table=T_table_cam0, scene=0, camera="kinect", view=1)
    return view, {int(i): meshes[int(i)] for i in ids}


def surface_grasps(view, meshes, n: int, seed: int = 1):
    """n grasps as an antipodal estimator proposes them: from a sampled surface point p, the
    closing axis runs against the normal (tilted up to 20 deg) to the opposite surface; the grasp
    centre is the midpoint, the width the span + 1-2 cm, the approach a random direction
    perpendicular to the closing axis from the camera's side, the depth 1-4 cm."""
    import trimesh
    rng = np.random.default_rng(seed)
    per = int(np.ceil(1.5 * n / len(view.object_ids)))
    ts, Rs, ws = [], [], []
    for oid, T in zip(view.object_ids.tolist(), view.poses):
        mesh = meshes[oid]
        p, f = trimesh.sample.sample_surface(mesh, per, seed=int(rng.integers(1 << 30)))
        tilt = axis_angle_to_matrix(rng.normal(size=(per, 3)), rng.uniform(0, np.deg2rad(20), per))
        y = np.einsum("nij,nj->ni", tilt, -mesh.face_normals[f])
        o = p + 1e-4 * y
        tri, ray, loc = mesh.ray.intersects_id(o, y, multiple_hits=False, return_locations=True)
        span = np.full(per, np.nan)
        span[ray] = np.linalg.norm(loc - o[ray], axis=1)
        ok = np.isfinite(span) & (span < 0.08)
        p, y, span = p[ok], y[ok], span[ok]
        c = p + 0.5 * span[:, None] * y
        a = np.cross(y, rng.normal(size=y.shape))
        x = a / np.linalg.norm(a, axis=1, keepdims=True)
        # approach from the camera's side: into the scene, camera-frame z component > 0
        x *= np.where((x @ T[:3, :3].T)[:, 2] < 0, -1.0, 1.0)[:, None]
        depth = rng.choice([0.01, 0.02, 0.03, 0.04], len(c))
        cc = c @ T[:3, :3].T + T[:3, 3]
        Rc = T[:3, :3] @ np.stack([x, y, np.cross(x, y)], axis=2)
        ts.append(cc - depth[:, None] * Rc[:, :, 0])
        Rs.append(Rc)
        ws.append(np.stack([np.minimum(span + rng.uniform(0.01, 0.02, len(c)), 0.1), depth], 1))
    R, t, wd = (np.concatenate(a)[:n] for a in (Rs, ts, ws))
    return make_grasps(R, t, wd[:, 0], depths=wd[:, 1], scores=rng.random(len(t)))


def _posed_scene(view, meshes):
    """Posed model points per object (camera frame) and the whole GT scene (models + table)."""
    ids = view.object_ids.tolist()
    model = [cached_model_points(meshes[o], 0.008, 4.0, 0) @ T[:3, :3].T + T[:3, 3]
             for o, T in zip(ids, view.poses)]
    T_ct = table_from_view(view)
    table = table_points() @ T_ct[:3, :3].T + T_ct[:3, 3]
    return ids, model, np.concatenate(model + [table])


def _crop(scene, model_points):
    """The scene points inside the object's box + 5 cm (graspnetAPI's crop around an object)."""
    lo, hi = model_points.min(0) - 0.05, model_points.max(0) + 0.05
    return scene[np.all((scene > lo) & (scene < hi), axis=1)]


def _one_grasp(row, ws, k, ids, view, meshes, gripper):
    """Labels of one grasp (float64 row) on the cropped scene points ws of object k: the gripper
    box test (collision, empty), then the two jaw ray casts on the mesh and the friction ladder."""
    h, fw, db = gripper.height, gripper.finger_width, gripper.depth_base
    R, t, w, d = row[4:13].reshape(3, 3), row[13:16], row[1], row[3]
    p = (ws - t) @ R
    m1 = (p[:, 2] > -h / 2) & (p[:, 2] < h / 2)
    m2 = (p[:, 0] > -db) & (p[:, 0] < d)
    m3, m4 = p[:, 1] > -(w / 2 + fw), p[:, 1] < -w / 2
    m5, m6 = p[:, 1] < (w / 2 + fw), p[:, 1] > w / 2
    m7 = (p[:, 0] > -(db + fw)) & (p[:, 0] < -db)
    coll = bool(np.any((m1 & m2 & m3 & m4) | (m1 & m2 & m5 & m6) | (m1 & m3 & m5 & m7)))
    empty = int(np.sum(m1 & m2 & ~m4 & ~m6)) < 10
    Ti = invert(view.poses[k])
    Ro, to = Ti[:3, :3] @ R, Ti[:3, :3] @ t + Ti[:3, 3]
    c = to + d * Ro[:, 0]
    y = Ro[:, 1]
    mesh = meshes[ids[k]]
    hits = []
    for o, direction in ((c - 0.5 * w * y, y), (c + 0.5 * w * y, -y)):
        tri, _, loc = mesh.ray.intersects_id(o[None], direction[None], multiple_hits=False, return_locations=True)
        ok = len(tri) and mesh.face_normals[tri[0]] @ direction < 0 and (loc[0] - o) @ direction <= w + 1e-9
        hits.append((loc[0], mesh.face_normals[tri[0]]) if ok else None)
    mu = np.inf
    if hits[0] is not None and hits[1] is not None:
        line = hits[1][0] - hits[0][0]
        line /= np.linalg.norm(line)
        mu = max(np.tan(np.arccos(min(1.0, abs(nv @ line)))) for _, nv in hits)
    ladder = -1.0 if (coll or empty or not np.isfinite(mu)) else float(ladder_from_min_friction([mu])[0])
    return ids[k], coll, empty, mu, ladder


def per_object_loop(g, view, meshes, gripper=GripperModel()):
    """The FAIR per-grasp baseline, graspnetAPI's own structure (``eval_utils.eval_grasp``):
    grasps assigned by one KD-tree over all posed model points (``compute_closest_points``),
    the scene cropped once per object, then a Python loop over that object's grasps (box test,
    two embree ray casts each)."""
    ids, model, scene = _posed_scene(view, meshes)
    seg = np.concatenate([np.full(len(m), k) for k, m in enumerate(model)])
    _, nearest = cKDTree(np.concatenate(model)).query(g[:, 13:16].astype(np.float64))
    owner = seg[nearest]
    out = [None] * len(g)
    rows = g.astype(np.float64)
    for k in np.unique(owner).tolist():
        ws = _crop(scene, model[k])
        for i in np.flatnonzero(owner == k).tolist():
            out[i] = _one_grasp(rows[i], ws, k, ids, view, meshes, gripper)
    return out


def old_loop(g, view, meshes, gripper=GripperModel()):
    """The OLD baseline (kept beside the fair one for one run): per grasp, brute-force nearest
    model point over every object and a fresh crop of the ~100k scene points."""
    ids, model, scene = _posed_scene(view, meshes)
    out = []
    for row in g.astype(np.float64):
        t = row[13:16]
        k = int(np.argmin([np.min(np.linalg.norm(m - t, axis=1)) for m in model]))
        out.append(_one_grasp(row, _crop(scene, model[k]), k, ids, view, meshes, gripper))
    return out


def agreement(ref, rs) -> float:
    """Fraction of grasps whose object, collision, empty and ladder agree between a loop and gsj."""
    return float(np.mean([(a[0] == b0 and a[1] == b1 and a[2] == b2 and a[4] == b4)
                          for a, b0, b1, b2, b4 in zip(ref, rs["object_id"], rs["collision"],
                                                        rs["empty"], rs["min_friction_ladder"])]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=4000)
    ap.add_argument("--loop-grasps", type=int, default=400, help="grasps of the per-object KD-tree loop")
    ap.add_argument("--old-loop", type=int, default=50, help="grasps of the old per-grasp-crop loop")
    ap.add_argument("--reps", type=int, default=REPS)
    args = ap.parse_args()
    view, meshes = generated_view()
    g = surface_grasps(view, meshes, args.grasps)
    t0 = time.perf_counter()
    r = evaluate_view_grasps(g, view, meshes)
    cold = time.perf_counter() - t0
    fair_sub = g[:: max(1, len(g) // args.loop_grasps)][: args.loop_grasps]
    old_sub = g[:: max(1, len(g) // args.old_loop)][: args.old_loop]
    # the loops compute the same labels as gsj
    agree_fair = agreement(per_object_loop(fair_sub, view, meshes), evaluate_view_grasps(fair_sub, view, meshes))
    agree_old = agreement(old_loop(old_sub, view, meshes), evaluate_view_grasps(old_sub, view, meshes))

    def cpu_timed(fn):   # wall and process CPU time of each call (CPU time: fairer on a loaded machine)
        def run():
            c0 = time.process_time()
            fn()
            cpu.setdefault(fn, []).append(time.process_time() - c0)
        return run
    cpu = {}
    fns = {"vectorised": lambda: evaluate_view_grasps(g, view, meshes),
           "per_object": lambda: per_object_loop(fair_sub, view, meshes),
           "old": lambda: old_loop(old_sub, view, meshes)}
    wrapped = {k: cpu_timed(f) for k, f in fns.items()}
    times = interleaved(wrapped, reps=args.reps)
    cpu_s = {k: median(cpu[f][1:]) for k, f in fns.items()}   # [0] is the warm-up call
    wall = {k: median(v) for k, v in times.items()}
    n = {"vectorised": len(g), "per_object": len(fair_sub), "old": len(old_sub)}
    rate = {k: n[k] / wall[k] for k in n}
    cpu_rate = {k: n[k] / cpu_s[k] for k in n}
    figures = dict(grasps=len(g), objects=len(view.object_ids), grasps_per_s=round(rate["vectorised"], 1),
                   grasps_per_cpu_s=round(cpu_rate["vectorised"], 1),
                   cold_grasps_per_s=round(len(g) / cold, 1), seconds_per_view=round(wall["vectorised"], 4),
                   collision_rate=round(float(r["collision"].mean()), 3),
                   empty_rate=round(float(r["empty"].mean()), 3),
                   force_closure_rate_mu_0_4=round(float(np.mean((r["min_friction_ladder"] > 0)
                                                                  & (r["min_friction_ladder"] <= 0.4))), 3),
                   target_grasps_per_s=10000, reps=args.reps)
    baseline = dict(per_object_loop_grasps_per_s=round(rate["per_object"], 1),
                    per_object_loop_grasps_per_cpu_s=round(cpu_rate["per_object"], 1),
                    per_object_loop_grasps=len(fair_sub), per_object_loop_agreement=agree_fair,
                    old_loop_grasps_per_s=round(rate["old"], 1), old_loop_grasps_per_cpu_s=round(cpu_rate["old"], 1),
                    old_loop_grasps=len(old_sub), old_loop_agreement=agree_old)
    ratio = dict(vectorised_over_per_object_loop=round(rate["vectorised"] / rate["per_object"], 1),
                 vectorised_over_per_object_loop_cpu=round(cpu_rate["vectorised"] / cpu_rate["per_object"], 1),
                 per_object_loop_over_old_loop=round(rate["per_object"] / rate["old"], 2),
                 vectorised_over_old_loop=round(rate["vectorised"] / rate["old"], 1))
    emit("labels", figures, baseline, ratio)


if __name__ == "__main__":
    main()
