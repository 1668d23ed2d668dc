"""Writes a world's dense grasp labels and collision labels (GraspNet-1Billion files), resumably.

  grasp_label/%03d_labels.npz                       per model: points (Np, 3), offsets
                                                    (Np, 300, 12, 4, 3) angle/depth/width,
                                                    scores (Np, 300, 12, 4), all float32
  collision_label/scene_%04d/collision_labels.npz   per scene: arr_i (Np_i, 300, 12, 4) bool
                                                    of the scene's i-th object (object_id_list order)
  scenes/scene_%04d/<camera>/rect/%04d.npy          per view: GraspNet's planar rectangle labels
                                                    (M, 7) float32 (gsj.labelling.rect_labels; config
                                                    key rect_labels)

Two Beam pipelines (the DirectRunner by default, like ``gsj prep``): one unit per object, then
one per scene (a scene needs its objects' grasp points and offsets). Each unit writes its file
under a temporary name, renames it, then writes its done marker (``grasp_label/.gsj_done/%03d.json``,
``collision_label/.gsj_done/scene_%04d.json``); ``--resume`` redoes only units without a marker
and refuses a different config (``grasp_label/labels.json``).

Bad input writes nothing: the config's kind and values, the Beam options (a misspelt one too),
every scene's object ids and model, and the memory of the largest unit (``unit_memory``, times
the units Beam runs at once, against the memory available) are checked before labels.json is
written. A run that fails before finishing any unit (labels.json and temporaries only) is
replaced by the next run, with or without --resume. A full disk or running out of memory in a
unit is one line (``_unit``, ``_beam_failure``), in-process or from multi-processing workers
(whose stderr is held back while they run, and shown only if the failure is a bug). The .npz files are zip archives
written with fixed timestamps, so the same world and config give the same bytes.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gsj import atomic, configlib, graspnet
from gsj.errors import GsjError, failure_message, os_error_in_text, os_error_message
from gsj.graspnet import collision_label_path, encode_npz, grasp_label_path, read_grasp_label, scene_objects_in_table
from gsj.grasps.gripper import gripper_from_config
from gsj.labelling import rect_labels
from gsj.labels import dense
from gsj.labels.config import resolve_config
from gsj.labels.evaluate import model_points
from gsj.labels.scene_points import table_points
from gsj.testhooks import kill_after
from gsj.world import checks, consumers, generate

LABELS_JSON = "labels.json"


def object_marker(root, object_id: int) -> Path:
    return Path(root) / "grasp_label" / ".gsj_done" / f"{int(object_id):03d}.json"


def scene_marker(root, scene: int) -> Path:
    return Path(root) / "collision_label" / ".gsj_done" / f"scene_{int(scene):04d}.json"


def _gripper(cfg):
    scene = resolve_config(cfg["scene"])
    return scene, gripper_from_config(scene.gripper)


def _mesh(root, object_id: int):
    mesh = graspnet.load_meshes(root, [object_id])[int(object_id)]
    if not mesh.is_watertight:
        raise GsjError(f"{graspnet.model_path(root, object_id)}: model {int(object_id)} is not a watertight "
                       "mesh: its inside is undefined, so its grasps cannot be labelled; repair or drop it")
    return mesh


def label_object(root, cfg: dict, object_id: int) -> dict:
    """Labels one model and writes grasp_label/%03d_labels.npz and its marker; returns counts."""
    t0 = time.perf_counter()
    scene, gripper = _gripper(cfg)
    mesh = _mesh(root, object_id)
    points = dense.sample_grasp_points(mesh, float(cfg["grasp_point_spacing_m"]),
                                       seed=int(cfg["seed"]) * 1000 + int(object_id))
    lab = dense.dense_object_labels(
        mesh, points, depths=tuple(cfg["depths_m"]), num_views=int(cfg["num_views"]),
        num_angles=int(cfg["num_angles"]), max_width=gripper.max_width,
        width_margin_m=float(cfg["width_margin_m"]), friction_grid=tuple(cfg["friction_grid"]),
        chunk_grasps=int(cfg["chunk_grasps"]), mode=scene.mode)
    atomic.write_bytes(grasp_label_path(root, object_id), encode_npz(
        {"points": points.astype(np.float32), "offsets": lab["offsets"], "scores": lab["scores"]}))
    seconds = time.perf_counter() - t0
    n = int(lab["scores"].size)
    atomic.write_json(object_marker(root, object_id), dict(points=int(len(points)), grasps=n, seconds=seconds))
    return dict(kind="object", id=int(object_id), points=int(len(points)), grasps=n, seconds=seconds)


def label_scene(root, cfg: dict, scene: int) -> dict:
    """Collision labels of one scene -> collision_label/scene_%04d/collision_labels.npz + marker."""
    t0 = time.perf_counter()
    c, gripper = _gripper(cfg)
    ids, T_table_obj = scene_objects_in_table(root, scene)
    meshes = graspnet.load_meshes(root, ids)
    pts = []
    for oid, T in zip(ids.tolist(), T_table_obj):
        p = model_points(meshes[oid], c)
        pts.append(p @ T[:3, :3].T + T[:3, 3])
    if c.with_table:
        pts.append(table_points(c.table_size, c.table_thickness, c.table_grid))
    objects = []
    for oid, T in zip(ids.tolist(), T_table_obj):
        points, offsets, _ = read_grasp_label(root, oid)
        objects.append((points, offsets, T))
    labels = dense.scene_collision_labels(objects, np.concatenate(pts) if pts else np.zeros((0, 3)), gripper)
    atomic.write_bytes(collision_label_path(root, scene),
                       encode_npz({f"arr_{i}": lab for i, lab in enumerate(labels)}))
    seconds = time.perf_counter() - t0
    n = int(sum(lab.size for lab in labels))
    atomic.write_json(scene_marker(root, scene), dict(objects=len(labels), grasps=n, seconds=seconds))
    return dict(kind="scene", id=int(scene), grasps=n, seconds=seconds)


def _ours_only(root: Path) -> bool:
    """True when grasp_label/ and collision_label/ hold nothing but what a run that never
    finished a unit leaves: labels.json, temporaries of killed writes, empty folders (no done
    marker, no label file). Such a run may be replaced by a new one."""
    stale = re.compile(r"^\..+\.(tmp|old)-\d+$")
    for d in (root / "grasp_label", root / "collision_label"):
        if not d.is_dir():
            continue
        for dirpath, dirnames, filenames in os.walk(d):
            dirnames[:] = [n for n in dirnames if not stale.match(n)]
            for name in filenames:
                if stale.match(name) or (Path(dirpath) == root / "grasp_label" and name == LABELS_JSON):
                    continue
                return False
    return True


def _check_labels_dir(root: Path, cfg: dict, resume: bool) -> None:
    """Refuses labels that are not ours or (without --resume, or with another config) would be
    mixed with this run's. Folders holding only what a run that never finished a unit left (a
    failed start, ``_ours_only``) pass: the new run replaces that run, whatever its config was."""
    manifest = root / "grasp_label" / LABELS_JSON
    existing = [d for d in (root / "grasp_label", root / "collision_label") if d.is_dir() and any(d.iterdir())]
    if not existing or _ours_only(root):
        return
    if not resume:
        raise GsjError(f"{existing[0]}: labels exist already; pass --resume to continue an interrupted "
                       "'gsj world-labels' run, or delete grasp_label/ and collision_label/ to relabel")
    if not manifest.is_file():
        raise GsjError(f"{existing[0]}: not written by 'gsj world-labels' (no {manifest.name}); cannot resume")
    try:
        old = json.loads(manifest.read_text())
    except (OSError, ValueError) as e:
        raise GsjError(f"{manifest}: unreadable ({e}); cannot resume") from e
    if not isinstance(old, dict) or old.get("config") != cfg:
        prev = old.get("config", {}) if isinstance(old, dict) and isinstance(old.get("config"), dict) else {}
        diff = sorted(k for k in set(prev) | set(cfg) if prev.get(k) != cfg.get(k))
        raise GsjError(f"{manifest}: --resume with a different labels config than the one these labels were "
                       f"started with (keys differ: {', '.join(diff)}); use the same config or relabel")


_UNIT_WHAT = {"object": "labelling model {}", "scene": "the collision labels of scene {}",
              "rect": "the rect labels of scene {}"}
MEMORY_FIX = ("lower chunk_grasps (--config.chunk_grasps=N), num_views, num_angles or len(depths_m), raise "
              "grasp_point_spacing_m, run fewer Beam workers, or use a machine with more memory")


def _unit(fn, kind, root, unit):
    """Runs one unit; a full disk or running out of memory becomes a one-line GsjError here, in
    the worker (Beam hands other exceptions to the caller as text)."""
    what = _UNIT_WHAT[kind].format(unit)
    try:
        result = fn(unit)
    except MemoryError as e:
        raise GsjError(f"out of memory {what}; {MEMORY_FIX}; then rerun with --resume") from e
    except OSError as e:
        raise GsjError(f"{failure_message(e, (str(root),))} ({what}); then rerun with --resume "
                       "(finished units are kept)") from e
    kill_after("GSJ_TEST_KILL_AFTER_UNITS")  # tests: SIGKILL after the N-th done marker (the --resume tests)
    return result


def _apitools_line(record) -> bool:
    return not str(record.msg).startswith("apitools not found")


def _quiet_beam_import() -> None:
    """Beam's import logs "apitools not found ..." on the root logger (a GCP extra gsj does not use)."""
    root = logging.getLogger()
    if _apitools_line not in root.filters:
        root.addFilter(_apitools_line)


def _parallel_units(options: dict) -> int:
    """How many units Beam's DirectRunner runs at once with these options."""
    runner = str(options.get("runner") or "DirectRunner")
    if runner not in ("DirectRunner", "FnApiRunner", "SwitchingDirectRunner") or \
            options.get("direct_running_mode", "in_memory") == "in_memory":
        return 1
    n = int(options.get("direct_num_workers") or 1)
    return n if n > 0 else (os.cpu_count() or 1)


def _beam_failure(e: BaseException) -> GsjError | None:
    """A worker's failure as Beam hands it over (in-process: the same type with
    " [while running ...]" appended, or a RuntimeError of its text; multi-processing: a
    RuntimeError holding the remote traceback) -> one GsjError line, or None for a bug."""
    text = str(e)
    if isinstance(e, GsjError) or "GsjError: " in text:
        msg = text if isinstance(e, GsjError) else text.rsplit("GsjError: ", 1)[-1]
        return GsjError(msg.strip().splitlines()[0].split(" [while running", 1)[0].strip())
    if isinstance(e, MemoryError) or "MemoryError" in text:
        return GsjError(f"out of memory while labelling; {MEMORY_FIX}; then rerun with --resume")
    os_error = e if isinstance(e, OSError) else os_error_in_text(text)
    if os_error is not None:
        return GsjError(os_error_message(os_error) + "; then rerun with --resume (finished units are kept)")
    return None


@contextlib.contextmanager
def _worker_stderr(capture: bool):
    """Beam's multi-processing workers are subprocesses writing to this process's stderr (file
    descriptor 2): start-up INFO lines, and every failing unit's traceback, printed
    unconditionally by ``sdk_worker``. With capture, fd 2 goes to a temporary file for the run;
    yields a function returning what was written there."""
    if not capture:
        yield lambda: ""
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as log:
        os.dup2(log.fileno(), 2)
        try:
            def text():
                log.flush()
                log.seek(0)
                return log.read().decode("utf-8", "replace")
            yield text
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def _run_beam(fn, kind: str, root, units: list, beam_options) -> None:
    """Runs fn on every unit in a Beam pipeline (each unit writes its own files and marker)."""
    if not units:
        return
    _quiet_beam_import()
    import apache_beam as beam  # lazily: Beam's import costs seconds, and only the labelling needs it
    from apache_beam.options.pipeline_options import PipelineOptions
    from gsj.beamlib import DIRECT_RUNNER_NAMES, FnApiDirectRunner, check_beam_options  # imports apache_beam

    beam_logger = logging.getLogger("apache_beam")
    level = beam_logger.level
    # A failing unit's traceback is logged by Beam before the exception arrives here; the
    # exception carries the message, so Beam's own log stays quiet.
    beam_logger.setLevel(logging.CRITICAL)
    quiet = [] if any(str(f).startswith("--default_sdk_harness_log_level") for f in beam_options) \
        else ["--default_sdk_harness_log_level=CRITICAL"]
    parsed = check_beam_options(beam_options)
    subprocesses = parsed.get("direct_running_mode") == "multi_processing"
    failure = None
    try:
        with _worker_stderr(subprocesses) as worker_log:
            try:
                options = PipelineOptions(quiet + list(beam_options))
                runner = FnApiDirectRunner() if parsed.get("runner") in DIRECT_RUNNER_NAMES else None
                with beam.Pipeline(runner=runner, options=options) as p:
                    # Reshuffle: Create alone is one fused stage fed by one impulse, which the
                    # DirectRunner runs on one worker whatever direct_num_workers says.
                    _ = (p | "units" >> beam.Create(units, reshuffle=False)
                         | "spread" >> beam.Reshuffle()
                         | "label" >> beam.Map(functools.partial(_unit, fn, kind, str(root))))
            except Exception as e:
                failure = (e, _beam_failure(e), worker_log())
    finally:
        beam_logger.setLevel(level)
    if failure is not None:
        exc, err, log = failure
        if err is None:  # a bug: keep its traceback, and what the workers printed
            sys.stderr.write(log)
            raise exc
        raise err from exc


#: keys every world-labels config has (configs/world_labels.py; rect_labels and rect_max_friction
#: are optional)
LABELS_KEYS = ("seed", "grasp_point_spacing_m", "num_views", "num_angles", "depths_m", "width_margin_m",
               "friction_grid", "chunk_grasps", "scene")
#: configs/world_labels.py:quick's counts, against which ``checks.culprit`` names the key to lower
_COUNT_DEFAULTS = dict(num_views=300, num_angles=12, num_depths=4, grasp_point_spacing_m=0.01,
                       chunk_grasps=400_000)
# Peak memory (ru_maxrss of dense_object_labels + encode_npz on a tiny-world model: 164-453 B per
# grasp at chunk_grasps 0.4-4 M): a ray chunk ~450 B per grasp, an object's labels ~64 B per grasp
# (float64 friction and width, float32 offsets and scores); from the arrays scene_collision_labels
# holds: a scene's loaded labels and collision buffers ~26 B per grasp, ~18 B per rotation per
# collision row (2048 rows).
CHUNK_BYTES_PER_GRASP = 450
OBJECT_BYTES_PER_GRASP = 64
SCENE_BYTES_PER_GRASP = 26
COLLISION_ROWS = 2048


def _grasp_points(area_m2: float, spacing_m: float) -> float:
    """About how many grasp points ``dense.sample_grasp_points`` puts on a surface (one per
    occupied spacing voxel: ~ area / spacing^2)."""
    return area_m2 / float(spacing_m) ** 2 + 1.0


def unit_memory(v: dict, areas: dict, scenes: dict) -> float:
    """Estimated peak bytes of the largest unit: v holds num_views, num_angles, num_depths,
    grasp_point_spacing_m, chunk_grasps; areas {model id: surface m^2}; scenes {scene: [ids]}."""
    g = float(v["num_views"]) * float(v["num_angles"]) * float(v["num_depths"])  # grasps per point
    rot = float(v["num_views"]) * float(v["num_angles"])
    grasps = {i: _grasp_points(a, v["grasp_point_spacing_m"]) * g for i, a in areas.items()}
    per_object = max((OBJECT_BYTES_PER_GRASP * n + CHUNK_BYTES_PER_GRASP * min(n, max(float(v["chunk_grasps"]), g))
                      for n in grasps.values()), default=0.0)
    per_scene = max((SCENE_BYTES_PER_GRASP * sum(grasps[i] for i in ids) + 18.0 * COLLISION_ROWS * rot
                     for ids in scenes.values()), default=0.0)
    return max(per_object, per_scene) + 3 * 72.0 * rot  # + the grid's rotations (float64, a few copies)


def _check_memory(cfg: dict, meshes: dict, scene_ids: dict, workers: int) -> None:
    """Refuses, naming the key, counts whose largest unit (times the units Beam runs at once)
    would not fit in the memory available now."""
    values = dict(num_views=int(cfg["num_views"]), num_angles=int(cfg["num_angles"]),
                  num_depths=len(cfg["depths_m"]), grasp_point_spacing_m=float(cfg["grasp_point_spacing_m"]),
                  chunk_grasps=int(cfg["chunk_grasps"]))
    areas = {i: float(m.area) for i, m in meshes.items()}

    def need(v):
        return workers * unit_memory(v, areas, scene_ids)

    key = checks.culprit(need, values, _COUNT_DEFAULTS)
    shown = {"num_depths": "depths_m"}.get(key, key)
    value = cfg[shown] if shown in cfg else values[key]
    g = values["num_views"] * values["num_angles"] * values["num_depths"]
    what = (f"labelling with {g:,} grasps per point (num_views x num_angles x len(depths_m)) on "
            f"~{sum(_grasp_points(a, values['grasp_point_spacing_m']) for a in areas.values()):,.0f} grasp points"
            + (f", {workers} units at once" if workers > 1 else ""))
    checks.require_memory(need(values), shown, tuple(value) if isinstance(value, list) else value, what, MEMORY_FIX)


def model_ids(root) -> list[int]:
    """Every model of the world: the models/%03d folders (sorted ids)."""
    d = Path(root) / "models"
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and re.fullmatch(r"\d{3}", p.name))


def label_world(root, cfg, *, resume: bool = False, beam_options=(), source: str = "config",
                only_scene_models: bool = False) -> dict:
    """Writes every missing grasp_label and collision_label file of a world; returns a summary.

    Per-model grasp labels are made for every model under models/ (graspnet-baseline's
    ``load_grasp_labels`` opens the labels of every model it knows, used by a scene or not);
    ``only_scene_models``: only the models some scene uses.

    Everything is checked before anything is written (the config's kind and values, the Beam
    options, every scene's object ids and model, the memory of the largest unit), so a bad
    setting leaves the world as it was; a run that failed before finishing any unit is
    replaced by the next one, with or without --resume."""
    t0 = time.perf_counter()
    root = Path(root)
    if not (root / "scenes").is_dir() or not (root / "models").is_dir():
        raise GsjError(f"--root {root}: not a GraspNet-1Billion root (needs scenes/ and models/; "
                       "generate one with 'gsj world')")
    checks.require_config_keys(cfg, LABELS_KEYS, source, "gsj world-labels",
                               "give configs/world_labels.py[:preset] (gsj world-labels --config "
                               "configs/world_labels.py:quick)")
    cfg = json.loads(configlib.config_to_json(cfg))
    _check_values(cfg)
    _quiet_beam_import()
    from gsj.beamlib import check_beam_options  # lazily, as in _run_beam: gsj.beamlib imports apache_beam
    options = check_beam_options(beam_options)
    _check_labels_dir(root, cfg, resume)
    scenes = graspnet.scene_ids(root)
    scene_objects = {s: graspnet.read_object_ids(root, s).tolist() for s in scenes}
    ids = sorted({int(i) for v in scene_objects.values() for i in v})
    if not only_scene_models:
        ids = sorted(set(ids) | set(model_ids(root)))
    meshes = {oid: _mesh(root, oid) for oid in ids}  # refuse before anything is written: one line naming the model
    if cfg["scene"].get("mode") == "graspnetapi":
        coarse = consumers.coarse_models(root)
        if coarse:
            raise GsjError(f"{coarse[0]}; labels mode graspnetapi takes these vertices as the object's "
                           f"cloud ({len(coarse)} such model(s)); or label with --config.scene.mode=exact")
    _check_memory(cfg, meshes, scene_objects, _parallel_units(options))
    # checked: from here on the run writes
    for d in ("grasp_label", "collision_label"):
        if (root / d).is_dir():
            generate.remove_stale_temporaries(root / d)
    atomic.write_json(root / "grasp_label" / LABELS_JSON, dict(config=cfg, format="GraspNet-1Billion"))
    todo_obj = [i for i in ids if not (object_marker(root, i).is_file() and grasp_label_path(root, i).is_file())]
    todo_scn = [s for s in scenes if not (scene_marker(root, s).is_file() and collision_label_path(root, s).is_file())]
    _run_beam(functools.partial(label_object, str(root), cfg), "object", root, todo_obj, beam_options)
    _run_beam(functools.partial(label_scene, str(root), cfg), "scene", root, todo_scn, beam_options)
    # third stage: GraspNet's planar rect/%04d.npy of every view (gsj.labelling.rect_labels)

    todo_rect = [s for s in scenes if not rect_labels.rects_done(root, s)] if cfg.get("rect_labels", True) else []
    _run_beam(functools.partial(rect_labels.label_scene_rects, str(root), cfg), "rect", root, todo_rect, beam_options)
    obj = [json.loads(object_marker(root, i).read_text()) for i in ids]
    scn = [json.loads(scene_marker(root, s).read_text()) for s in scenes]
    return dict(root=str(root), objects=len(ids), scenes=len(scenes), labelled_objects=len(todo_obj),
                labelled_scenes=len(todo_scn), points=sum(o["points"] for o in obj),
                grasps=sum(o["grasps"] for o in obj), object_seconds=sum(o["seconds"] for o in obj),
                collision_grasps=sum(s["grasps"] for s in scn), scene_seconds=sum(s["seconds"] for s in scn),
                rect_scenes=len(todo_rect), **rect_labels.rect_summary(root, scenes),
                seconds=time.perf_counter() - t0)


def _check_values(cfg: dict) -> None:
    def need(ok, key, what):
        if not ok:
            raise GsjError(f"config key {key}={cfg.get(key)!r}: {what}")

    need(float(cfg["grasp_point_spacing_m"]) > 0, "grasp_point_spacing_m", "must be > 0 (metres)")
    need(int(cfg["num_views"]) >= 1, "num_views", "must be >= 1 (graspnetAPI and graspnet-baseline read 300)")
    need(int(cfg["num_angles"]) >= 1, "num_angles", "must be >= 1 (GraspNet: 12)")
    need(len(cfg["depths_m"]) >= 1 and all(float(d) > 0 for d in cfg["depths_m"]), "depths_m",
         "give positive depths in metres (GraspNet: 0.01, 0.02, 0.03, 0.04)")
    need(float(cfg["width_margin_m"]) >= 0, "width_margin_m", "must be >= 0")
    need(len(cfg["friction_grid"]) >= 1 and all(float(m) > 0 for m in cfg["friction_grid"]), "friction_grid",
         "give positive friction levels")
    need(int(cfg["chunk_grasps"]) >= 1, "chunk_grasps", "must be >= 1")
    need(isinstance(cfg.get("rect_labels", True), bool), "rect_labels", "must be True or False")
    need(0 < float(cfg.get("rect_max_friction", 1.0)) <= 10, "rect_max_friction",
         "must be a friction coefficient in (0, 10] (GraspNet's rect labels: 1.0)")

    resolve_config(cfg["scene"])
