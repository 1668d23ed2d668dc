"""gsj's ground truth against graspnetAPI 1.2.11's own evaluation, grasp by grasp, and the speed ratio.

Run (after ``make graspnetapi-venv``, which builds graspnetAPI in .venv-graspnetapi):

    .venv/bin/python experiments/graspnetapi-agreement/graspnetapi_agreement.py [--views 2] [--grasps-per-view 325]

What it does, on a tiny generated world (configs/world.py:tiny, one scene of 5 objects, kinect):
1. the world's models made dex-net ready with gsj.world.dexnet: nontextured.ply rewritten with
   every edge <= --max-edge-m (2 mm: graspnetAPI's collision cloud is the PLY's vertices),
   textured.obj and textured.sdf (SDFGen's grid, dim 100, padding 5, exact signed distance);
2. grasps: gsj's antipodal estimator on each view's observed depth (--grasps-per-view of them,
   seeded), saved as (N, 17) .npy;
3. graspnetAPI: ``_graspnetapi_eval.py`` (beside this script) in the graspnetAPI venv (a subprocess;
   .npy / .json in and out, no pickle): collision_detection and dex-net get_grasp_score, with
   graspnetAPI's own assignment (see that file);
4. gsj: ``evaluate_view_grasps`` in mode ``exact`` and mode ``graspnetapi``, each cold (fresh
   meshes: model sampling and BVH included), on the same grasps.
Prints, per mode: agreement on object, collision (graspnetAPI's raw collision mask), empty,
the exact ladder (all grasps; and on the grasps both call valid = neither collides nor is
empty), force closure at mu <= 0.4 on the grasps both call valid, Cohen's kappa on "good at 0.4"
(ladder in (0, 0.4]: valid and force closure at 0.4), and graspnetAPI's ms per grasp over gsj's
(evaluation only; and cold with model loading). Then one JSON line (benchmark
``graspnetapi_agreement``); ``--json FILE`` also writes it to FILE, ``--dump DIR`` keeps every
per-grasp array for a grasp-by-grasp look.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path[:0] = [HERE, os.path.join(REPO, "benchmarks"), REPO]   # _common (emit) / gsj

from _common import emit  # noqa: E402

DEFAULT_VENV = os.path.join(REPO, ".venv-graspnetapi")
SETUP = "make graspnetapi-venv  (bash experiments/graspnetapi-agreement/graspnetapi_venv.sh)"


def venv_python(venv: str | None = None) -> str | None:
    """The graspnetAPI venv's python if it is built (``graspnetapi_venv.sh``'s stamp), else None."""
    venv = venv or os.environ.get("GSJ_GRASPNETAPI_VENV", DEFAULT_VENV)
    py = os.path.join(venv, "bin", "python")
    return py if os.path.isfile(os.path.join(venv, ".graspnetapi-1.2.11-ok")) and os.access(py, os.X_OK) else None


def make_world(root: str, *, num_objects: int = 5, seed: int = 0, max_edge_m: float = 0.002) -> dict:
    """A one-scene tiny world with dex-net models (dense PLY, textured.obj, textured.sdf)."""
    from gsj import configlib
    from gsj.world.generate import generate_world

    cfg = configlib.load_config(os.path.join(REPO, "configs", "world.py") + ":tiny")
    cfg = configlib.apply_overrides(cfg, {"num_scenes": "1", "min_objects": str(num_objects),
                                          "max_objects": str(num_objects), "cameras": "('kinect',)",
                                          "resolution": "0.5", "seed": str(seed)}, source="agreement world")
    generate_world(cfg, root, progress=False)
    t0 = time.perf_counter()
    ids = dexnet_ready(root, max_edge_m)
    return dict(objects=ids, dexnet_seconds=time.perf_counter() - t0)


def dexnet_ready(root: str, max_edge_m: float = 0.002) -> list[int]:
    """The models scene 0 uses made dex-net ready: dense nontextured.ply, textured.obj, textured.sdf."""
    import trimesh

    from gsj import atomic, graspnet
    from gsj.world import dexnet

    ids = sorted({int(i) for i in (graspnet.scene_dir(root, 0) / "object_id_list.txt").read_text().split()})
    for oid in ids:
        # the generated mesh (gsj reads it: nontextured_simplified.ply in a generated world); the
        # dense copy goes to nontextured.ply, graspnetAPI's file (and mode graspnetapi's cloud)
        mesh = trimesh.load(graspnet.model_path(root, oid), force="mesh", process=False)
        path = Path(root) / "models" / f"{oid:03d}" / "nontextured.ply"
        dense = dexnet.dense_mesh(mesh, max_edge_m)
        values, origin, spacing = dexnet.sdf_grid(mesh)
        atomic.write_bytes(path, graspnet.encode_ply(dense))
        atomic.write_bytes(path.with_name("textured.obj"), dexnet.encode_obj(dense))
        atomic.write_bytes(path.with_name("textured.sdf"), dexnet.encode_sdf(values, origin, spacing))
    return ids


def make_grasps(root: str, views, per_view: int, seed: int) -> list[np.ndarray]:
    """Antipodal grasps on each (scene, camera, view)'s observed depth, ``per_view`` of them."""
    from gsj.estimators import default_config, make_estimator
    from gsj import graspnet

    cfg = default_config("dense")   # many candidates per object, light NMS: a few hundred per view
    cfg.antipodal.num_seeds = 256
    cfg.antipodal.views_per_seed = 6
    cfg.antipodal.max_per_object = 150
    cfg.antipodal.max_per_view = 600
    cfg.antipodal.nms_translation_m = 0.005
    est = make_estimator("antipodal", cfg)
    out = []
    for k, (scene, camera, view) in enumerate(views):
        rng = np.random.default_rng([seed, k])
        g = est(graspnet.load_view(root, scene, camera, view), rng)
        if len(g) > per_view:
            g = g[np.sort(rng.choice(len(g), per_view, replace=False))]
        g = g.copy()
        g[:, 16] = -1   # both sides assign objects themselves
        out.append(g.astype(np.float32))
    return out


def run_graspnetapi(py: str, root: str, views, grasp_files, work: str) -> dict:
    job = dict(root=root, out=os.path.join(work, "graspnetapi"),
               views=[dict(scene=s, camera=c, ann_id=v, grasps=f) for (s, c, v), f in zip(views, grasp_files)])
    job_path = os.path.join(work, "job.json")
    with open(job_path, "w") as f:
        json.dump(job, f)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.setdefault("OMP_NUM_THREADS", "1")
    r = subprocess.run([py, os.path.join(HERE, "_graspnetapi_eval.py"), job_path], capture_output=True,
                       text=True, env=env)
    if r.returncode != 0:
        raise SystemExit(f"graspnetAPI run failed (rc {r.returncode}):\n{r.stderr[-4000:]}")
    return load_graspnetapi(work, len(views))


def load_graspnetapi(work: str, num_views: int) -> dict:
    """The arrays and timings ``_graspnetapi_eval.py`` wrote under work/graspnetapi."""
    out = os.path.join(work, "graspnetapi")
    res = json.load(open(os.path.join(out, "result.json")))
    arrays = []
    for k in range(num_views):
        arrays.append({name: np.load(os.path.join(out, f"{k}_{name}.npy"))
                       for name in ("object", "collision", "collision_or_empty", "empty", "score", "contacts",
                                    "no_contact")})
    return dict(timing=res["views"], arrays=arrays)


def run_gsj(root: str, views, grasps, mode: str) -> dict:
    """gsj's labeller in ``mode`` on every view, cold: meshes read afresh by graspnet.load_meshes
    (its cache emptied: no cached model points, no BVH), timed as (mesh loading, evaluation)."""
    from gsj.labels.config import default_config
    from gsj.labels.evaluate import evaluate_view_grasps
    from gsj import graspnet

    cfg = default_config()
    cfg.mode = mode
    loaded = [graspnet.load_view(root, s, c, v) for s, c, v in views]
    ids = sorted({int(i) for v in loaded for i in v.object_ids})
    t0 = time.perf_counter()
    with graspnet.views._MESH_LOCK:  # the mesh cache of gsj.graspnet.views
        graspnet.views._MESH_CACHE.clear()
    meshes = graspnet.load_meshes(root, ids)
    t_load = time.perf_counter() - t0
    out = []
    t_eval = 0.0
    c_eval = 0.0
    for view, g in zip(loaded, grasps):
        t0, c0 = time.perf_counter(), time.process_time()
        out.append(evaluate_view_grasps(g, view, meshes, cfg, return_contacts=True))
        t_eval += time.perf_counter() - t0
        c_eval += time.process_time() - c0
    return dict(results=out, t_load=t_load, t_eval=t_eval, cpu_eval=c_eval, views=loaded)


def cohen_kappa(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    po = float(np.mean(a == b))
    pe = float(np.mean(a) * np.mean(b) + np.mean(~a) * np.mean(~b))
    return 1.0 if pe == 1.0 else (po - pe) / (1.0 - pe)


def compare(ref: dict, res: dict, mu_good: float = 0.4) -> dict:
    """Agreement of one gsj result with graspnetAPI's arrays (concatenated over views)."""
    from gsj.labels.force_closure import ladder_from_min_friction

    g_col, g_empty, g_score = ref["collision"], ref["empty"], ref["score"]
    g_final = np.where(ref["collision_or_empty"], -1.0, g_score)
    s_col, s_empty = res["collision"], res["empty"]
    s_final = res["min_friction_ladder"].astype(np.float64)
    s_raw = ladder_from_min_friction(res["min_friction"]).astype(np.float64)  # before collision/empty
    both_valid = ~(g_col | g_empty | s_col | s_empty)
    g_good = (g_final > 0) & (g_final <= mu_good + 1e-6)
    s_good = (s_final > 0) & (s_final <= mu_good + 1e-6)
    g_fc = (g_score > 0) & (g_score <= mu_good + 1e-6)
    s_fc = (s_raw > 0) & (s_raw <= mu_good + 1e-6)
    either = g_good | s_good
    return dict(
        grasps=int(len(g_col)),
        object=float(np.mean(ref["object"] == res["object_id"])),
        collision=float(np.mean(g_col == s_col)),
        empty=float(np.mean(g_empty == s_empty)),
        ladder_all=float(np.mean(np.isclose(g_final, s_final))),
        both_valid=int(both_valid.sum()),
        ladder_both_valid=float(np.mean(np.isclose(g_score, s_raw)[both_valid])) if both_valid.any() else float("nan"),
        fc04_both_valid=float(np.mean((g_fc == s_fc)[both_valid])) if both_valid.any() else float("nan"),
        kappa_good04=cohen_kappa(g_good, s_good),
        good04_graspnetapi=float(np.mean(g_good)), good04_gsj=float(np.mean(s_good)),
        good04_jaccard=float(np.mean((g_good & s_good)[either])) if either.any() else float("nan"),
        collision_graspnetapi=float(np.mean(g_col)), collision_gsj=float(np.mean(s_col)),
        good04_disagreements=causes(ref, res, g_good != s_good),
        ladder_from_graspnetapi_contacts=_ladder_from_their_contacts(ref),
    )


def _ladder_from_their_contacts(ref: dict) -> float:
    """gsj's force-closure formula and ladder on dex-net's own contacts and normals, where dex-net
    found them on a grasp it scored: the fraction equal to graspnetAPI's score (1.0 = the test is the
    same, so the ladders differ only through where the contacts are and their normals)."""
    from gsj.labels.force_closure import ladder_from_min_friction, min_friction_from_contacts

    c = ref["contacts"]
    ok = ~np.isnan(c[:, 0, 0]) & ~ref["empty"]
    if not ok.any():
        return float("nan")
    mu = min_friction_from_contacts(c[ok, 0], c[ok, 1], c[ok, 2], c[ok, 3])
    return float(np.mean(np.isclose(ladder_from_min_friction(mu), ref["score"][ok])))


def causes(ref: dict, res: dict, rows: np.ndarray) -> dict:
    """Why "good at 0.4" differs, grasp by grasp: collision/empty differ; graspnetAPI (dex-net)
    found no contact where gsj did; gsj found none where dex-net did; or both have contacts
    (at the same points, see contact_offset) and the ladders differ through the normals."""
    g_blocked = ref["collision_or_empty"]
    s_blocked = res["collision"] | res["empty"]
    g_contact = ~np.isnan(ref["contacts"][:, 0, 0])
    s_contact = res["contact_found"]
    first = g_blocked != s_blocked
    g_only = rows & ~first & s_contact & ~g_contact
    return dict(total=int(rows.sum()),
                collision_or_empty=int((rows & first).sum()),
                graspnetapi_no_contact=int(g_only.sum()),
                graspnetapi_no_contact_zero_crossing_rejected=int((g_only & (ref["no_contact"] == 2)).sum()),
                graspnetapi_no_contact_no_surface=int((g_only & (ref["no_contact"] == 1)).sum()),
                gsj_no_contact=int((rows & ~first & g_contact & ~s_contact).sum()),
                both_contacts_normals=int((rows & ~first & g_contact & s_contact).sum()),
                neither_contact=int((rows & ~first & ~g_contact & ~s_contact).sum()))


def contact_geometry(ref_views, gsj_views, loaded_views) -> dict:
    """Where both find both contacts on a valid grasp: distance between dex-net's and gsj's contact
    points and angle between their normals (model frame), medians and 90th percentiles."""
    from gsj.geometry import invert

    dist, ang = [], []
    for ref, res, view in zip(ref_views, gsj_views, loaded_views):
        ok = ~np.isnan(ref["contacts"][:, 0, 0]) & res["contact_found"] & ~ref["collision_or_empty"]
        for i in np.flatnonzero(ok):
            k = list(np.asarray(view.object_ids)).index(int(res["object_id"][i]))
            T = invert(view.poses[k])
            sp = [T[:3, :3] @ res[p][i] + T[:3, 3] for p in ("p1", "p2")]
            sn = [T[:3, :3] @ res[p][i] for p in ("n1", "n2")]
            gp, gn = ref["contacts"][i, [0, 2]], ref["contacts"][i, [1, 3]]
            if np.linalg.norm(gp[0] - sp[0]) > np.linalg.norm(gp[0] - sp[1]):
                sp, sn = sp[::-1], sn[::-1]
            for a in range(2):
                dist.append(float(np.linalg.norm(gp[a] - sp[a])))
                c = abs(float(np.dot(gn[a], sn[a]))) / (np.linalg.norm(gn[a]) * np.linalg.norm(sn[a]))
                ang.append(float(np.degrees(np.arccos(min(1.0, c)))))
    if not dist:
        return {}
    return dict(contacts=len(dist), point_offset_mm_median=1e3 * float(np.median(dist)),
                point_offset_mm_p90=1e3 * float(np.percentile(dist, 90)),
                normal_angle_deg_median=float(np.median(ang)), normal_angle_deg_p90=float(np.percentile(ang, 90)))


def _cat(dicts, keys):
    return {k: np.concatenate([d[k] for d in dicts]) for k in keys}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=2, help="views of scene 0 (kinect) to evaluate")
    ap.add_argument("--grasps-per-view", type=int, default=325)
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-edge-m", type=float, default=0.002, help="PLY subdivision (graspnetAPI's vertex cloud)")
    ap.add_argument("--venv", default=None, help=f"graspnetAPI venv (default {DEFAULT_VENV})")
    ap.add_argument("--json", default=None, help="also write the JSON line here")
    ap.add_argument("--dump", default=None, help="keep the world, grasps and every per-grasp array here")
    ap.add_argument("--reuse", action="store_true",
                    help="with --dump: reuse its world, grasps and graspnetAPI arrays (gsj's side only is rerun)")
    args = ap.parse_args(argv)
    py = venv_python(args.venv)
    if py is None:
        print(f"graspnetapi_agreement: no graspnetAPI venv at {args.venv or DEFAULT_VENV}; build it with {SETUP}",
              file=sys.stderr)
        return 2
    work = args.dump or tempfile.mkdtemp(prefix="gsj_gapi_")
    os.makedirs(work, exist_ok=True)
    try:
        root = os.path.join(work, "world")
        views = [(0, "kinect", v) for v in range(args.views)]
        files = [os.path.join(work, f"grasps_{k}.npy") for k in range(len(views))]
        if args.reuse and args.dump and os.path.isfile(os.path.join(work, "graspnetapi", "result.json")):
            ids = sorted({int(i) for i in open(os.path.join(root, "scenes", "scene_0000", "object_id_list.txt"))
                          .read().split()})
            wi = dict(objects=ids)
            grasps = [np.load(f) for f in files]
            ref = load_graspnetapi(work, len(views))
        else:
            if os.path.isdir(root):
                shutil.rmtree(root)
            wi = make_world(root, num_objects=args.objects, seed=args.seed, max_edge_m=args.max_edge_m)
            grasps = make_grasps(root, views, args.grasps_per_view, args.seed)
            for f, g in zip(files, grasps):
                np.save(f, g, allow_pickle=False)
            ref = run_graspnetapi(py, root, views, files, work)
        gsj = {m: run_gsj(root, views, grasps, m) for m in ("exact", "graspnetapi", "dexnet")}
    finally:
        if args.dump is None:
            shutil.rmtree(work, ignore_errors=True)
    n = sum(len(g) for g in grasps)
    refc = _cat(ref["arrays"], ("object", "collision", "collision_or_empty", "empty", "score", "contacts",
                                "no_contact"))
    t_gapi_eval = sum(t["t_collision"] + t["t_score"] for t in ref["timing"])
    t_gapi_models = sum(t["t_models"] for t in ref["timing"])
    c_gapi_eval = sum(t["cpu_collision"] + t["cpu_score"] for t in ref["timing"])
    figures, ratio = {"grasps": n, "views": len(views), "objects": len(wi["objects"]),
                      "graspnetapi_ms_per_grasp": 1e3 * t_gapi_eval / n,
                      "graspnetapi_cpu_ms_per_grasp": 1e3 * c_gapi_eval / n,
                      "graspnetapi_model_load_s": t_gapi_models}, {}
    for mode, r in gsj.items():
        resc = _cat(r["results"], ("object_id", "collision", "empty", "min_friction", "min_friction_ladder",
                                   "contact_found"))
        agree = compare(refc, resc)
        agree["contact_geometry"] = contact_geometry(ref["arrays"], r["results"], r["views"])
        figures[mode] = agree
        figures[mode]["gsj_ms_per_grasp_cold"] = 1e3 * r["t_eval"] / n
        figures[mode]["gsj_mesh_load_s"] = r["t_load"]
        figures[mode]["gsj_cpu_ms_per_grasp_cold"] = 1e3 * r["cpu_eval"] / n
        ratio[f"graspnetapi_over_gsj_{mode}"] = t_gapi_eval / r["t_eval"]
        ratio[f"graspnetapi_over_gsj_{mode}_cpu"] = c_gapi_eval / r["cpu_eval"]
        ratio[f"graspnetapi_over_gsj_{mode}_with_model_loading"] = (t_gapi_eval + t_gapi_models) / (r["t_eval"] + r["t_load"])
        print(f"mode {mode:11s}: object {agree['object']:.1%}, collision {agree['collision']:.1%} "
              f"(graspnetAPI {agree['collision_graspnetapi']:.1%}, gsj {agree['collision_gsj']:.1%}), "
              f"empty {agree['empty']:.1%}, exact ladder {agree['ladder_all']:.1%} of all / "
              f"{agree['ladder_both_valid']:.1%} of {agree['both_valid']} both valid, "
              f"FC at mu<=0.4 {agree['fc04_both_valid']:.1%} of both valid, kappa good@0.4 "
              f"{agree['kappa_good04']:.3f} (good: graspnetAPI {agree['good04_graspnetapi']:.1%}, gsj "
              f"{agree['good04_gsj']:.1%}; both of either {agree['good04_jaccard']:.1%}); "
              f"gsj {figures[mode]['gsj_ms_per_grasp_cold']:.3f} ms/grasp cold, graspnetAPI "
              f"{ratio[f'graspnetapi_over_gsj_{mode}']:.0f}x slower (CPU time "
              f"{ratio[f'graspnetapi_over_gsj_{mode}_cpu']:.0f}x)", flush=True)
        print(f"    good@0.4 disagreements by cause: {agree['good04_disagreements']}; contacts where both "
              f"found them: {agree['contact_geometry']}", flush=True)
    print(f"graspnetAPI {figures['graspnetapi_ms_per_grasp']:.2f} ms/grasp, {figures['graspnetapi_cpu_ms_per_grasp']:.2f} "
          f"CPU-ms/grasp (collision_detection + "
          f"get_grasp_score), model loading {t_gapi_models:.1f} s; {n} grasps on {len(views)} views", flush=True)
    rec = emit("graspnetapi_agreement", figures,
               {"graspnetapi_ms_per_grasp": figures["graspnetapi_ms_per_grasp"]}, ratio)
    if args.json:
        with open(args.json + ".tmp", "w") as f:
            json.dump(rec, f, sort_keys=True)
        os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
