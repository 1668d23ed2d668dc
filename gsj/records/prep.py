"""``gsj prep``: the overconfidence records of one camera, written into one output directory.

OUT/
  prep.json                 config, fingerprint, status, splits, TFDS path, shard sizes (the dataset's id)
  prep_report.json          counts: views, estimated / after NMS / skipped (documented) / records per split
  raw_<split>.npz           raw per-record numbers in record order (schema.RAW_KEYS), for reports
  cache/<camera>/scene_%04d_%04d.npz   per-view grasps + ground truth (resume)
  tfds/gsj_overconfidence/<camera>_<estimator>/<version>/   the ArrayRecord shards (TFDS)

A second run with the same config resumes (cached views are not recomputed; a finished dataset
is left as is); a run with a different config into the same OUT is refused.
"""

from __future__ import annotations

import json
import math
import shutil
import threading
import time
from pathlib import Path

import numpy as np

from gsj import atomic
from gsj.errors import GsjError, os_error_in_text, os_error_message, require
from gsj.records import pipeline, schema

PREP_MARKER = "prep.json"
RECORDS_LOST = "records_lost"  # prep.json status when the shards hold fewer records than the caches


# ----------------------------------------------------------------------------- views and splits

def select_views(cfg: dict) -> list[tuple[int, int]]:
    """(scene, view) pairs of the dataset, sorted."""
    if cfg["source"] == "synthetic":
        s = cfg["synthetic"]
        views = [(sc, v) for sc in range(s["num_scenes"]) for v in range(s["num_views"])]
    elif cfg["source"] == "graspnet":
        require(bool(cfg["data_root"]), "config key data_root is empty: pass --config.data_root=DIR "
                "(a GraspNet-1Billion copy or a directory written by `gsj world`)")
        from gsj import graspnet
        views = graspnet.list_views(cfg["data_root"], cfg["camera"])
        require(bool(views), f"data root {cfg['data_root']}: no {cfg['camera']} views found "
                f"(expected scenes/scene_%04d/{cfg['camera']}/{{depth,label,meta}}/%04d.*)")
    else:
        raise GsjError(f"config key source={cfg['source']!r}: expected 'graspnet' or 'synthetic'")
    if cfg["scenes"]:
        want = {int(s) for s in cfg["scenes"]}
        views = [sv for sv in views if sv[0] in want]
        require(bool(views), f"config key scenes={list(cfg['scenes'])}: none of these scenes has views")
    if cfg["max_views_per_scene"] > 0:
        by_scene: dict[int, list] = {}
        for s, v in views:
            by_scene.setdefault(s, []).append(v)
        views = [(s, v) for s, vs in by_scene.items() for v in sorted(vs)[: cfg["max_views_per_scene"]]]
    return sorted(views)


def split_scenes(cfg: dict, scenes) -> dict[str, list[int]]:
    """{'train': [...], 'val': [...], 'test': [...]} scene ids, disjoint, fixed by the config alone.

    test: config key test_scenes, else the last ceil(test_fraction x #scenes) scenes. val is carved
    out of the remaining (training) scenes: config key val_scenes, else the last
    ceil(val_fraction x #training scenes) of them, at least 1 when val_fraction > 0 and there
    are >= 2 training scenes, always leaving >= 1 to train on. 'val' is empty (and no val split
    is written) with val_fraction = 0 or a single training scene.
    """
    scenes = sorted({int(s) for s in scenes})
    if cfg["test_scenes"]:
        test = sorted({int(s) for s in cfg["test_scenes"]})
    else:
        n_test = int(math.ceil(cfg["test_fraction"] * len(scenes))) if cfg["test_fraction"] > 0 else 0
        test = scenes[len(scenes) - n_test:] if n_test else []
    rest = [s for s in scenes if s not in set(test)]
    frac = float(cfg.get("val_fraction", 0.0))
    require(0.0 <= frac < 1.0, f"config key val_fraction={frac}: must be in [0, 1) (0: no validation split)")
    if cfg.get("val_scenes"):
        val = sorted({int(s) for s in cfg["val_scenes"]})
        clash = sorted(set(val) & set(test))
        require(not clash, f"config keys val_scenes and test_scenes share scenes {clash}: validation scenes "
                "are carved out of the training scenes; choose disjoint lists")
        unknown = sorted(set(val) - set(rest))
        require(not unknown, f"config key val_scenes={val}: scenes {unknown} are not training scenes of this "
                f"dataset (training scenes: {rest})")
    else:
        n_val = int(math.ceil(frac * len(rest))) if frac > 0 and len(rest) >= 2 else 0
        n_val = min(max(n_val, 1 if frac > 0 and len(rest) >= 2 else 0), max(len(rest) - 1, 0))
        val = rest[len(rest) - n_val:] if n_val else []
    train = [s for s in rest if s not in set(val)]
    return dict(train=train, val=val, test=test)


def split_views(cfg: dict, views: list[tuple[int, int]]) -> dict[str, list[tuple[int, int]]]:
    """{'train': [...], 'val': [...], 'test': [...]} views by scene (``split_scenes``); no 'val' if it is empty."""
    by_split = split_scenes(cfg, [s for s, _ in views])
    scenes = sorted({s for s, _ in views})
    out = {k: [sv for sv in views if sv[0] in set(v)] for k, v in by_split.items()}
    if not out["val"]:
        del out["val"]
    for split, vs in out.items():
        require(bool(vs), f"split {split!r} has no views (scenes {scenes}, test scenes {by_split['test']}); "
                "use a data root with more scenes or set config keys test_scenes / test_fraction")
    return out


# ----------------------------------------------------------------------------- output dir

def _config_diff(a, b, prefix: str = "") -> list[str]:
    keys = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            keys += _config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            keys.append(f"{prefix}{k}")
    return keys


def _check_out(out: Path, fingerprint: str, cfg: dict) -> dict | None:
    """The existing prep.json of out (same dataset), None if out is new; refuses anything else."""
    if not out.exists():
        return None
    require(out.is_dir(), f"--out {out} exists and is not a directory")
    marker = out / PREP_MARKER
    if not marker.is_file():
        require(not any(out.iterdir()), f"--out {out} exists, is not empty and holds no {PREP_MARKER}: "
                "not a gsj prep output; choose another --out")
        return None
    try:
        meta = json.loads(marker.read_text())
    except (OSError, ValueError) as e:
        raise GsjError(f"{marker}: unreadable ({e}); remove {out} or choose another --out") from e
    if meta.get("fingerprint") != fingerprint:
        diff = [k for k in _config_diff(cfg, meta.get("config", {})) if not k.startswith(("beam.", "crop_chunk"))]
        raise GsjError(f"--out {out} holds a different dataset (its {PREP_MARKER} was written with another "
                       f"config; differing keys: {', '.join(diff[:8]) or 'unknown'}); choose another --out, "
                       "or delete it to rebuild")
    return meta


def _beam_options(cfg: dict, extra: list[str]):
    from apache_beam.options.pipeline_options import PipelineOptions
    b = cfg["beam"]
    flags = [f"--runner={b['runner']}", f"--direct_running_mode={b['direct_running_mode']}",
             f"--direct_num_workers={int(b['direct_num_workers'])}", "--default_sdk_harness_log_level=CRITICAL",
             *b["options"], *extra]
    from gsj.records.builder import check_beam_options
    check_beam_options(flags, "--beam-option / config key beam.options")
    return PipelineOptions(flags=flags)


def _progress(out: Path, cfg: dict, views, stop: threading.Event, bar) -> None:
    """Advances the bar as view cache files appear (Beam workers write them)."""
    paths = [pipeline.cache_path(out, cfg["camera"], s, v) for s, v in views]
    done = bar.n  # the views cached before this run
    while True:
        stopped = stop.wait(0.5)
        n = sum(p.is_file() for p in paths)
        if n > done:
            bar.update(n - done)
            done = n
        if stopped:
            return


def _shard_sizes(data_dir: Path) -> dict[str, int]:
    return {p.name: p.stat().st_size for p in sorted(data_dir.iterdir()) if ".array_record-" in p.name}


def _quiet_beam_import(record) -> bool:
    """Drops Beam's import-time note about the optional BigQuery client and TFDS's note that the
    builder config is not a registered one (both expected here)."""
    return not str(record.msg).startswith(("apitools not found", "Using custom data configuration"))


def run_prep(cfg, out, *, beam_options: list[str] | tuple = (), progress: bool = True) -> dict:
    """Runs the whole prep of one camera into ``out``; returns the prep report dict."""
    import logging

    logging.getLogger().addFilter(_quiet_beam_import)
    logging.getLogger("absl").addFilter(_quiet_beam_import)
    import tensorflow_datasets as tfds
    from tqdm import tqdm

    from gsj.records import builder as builder_lib

    cfg = cfg.to_dict() if hasattr(cfg, "to_dict") else dict(cfg)
    cfg = json.loads(json.dumps(cfg, default=list))  # plain JSON types (tuples -> lists)
    pipeline.camera_id(cfg["camera"])
    from gsj.configlib import PREP_RULES, check_settings
    check_settings(cfg, PREP_RULES, "the prep config")
    require(cfg["num_points"] > 0 and cfg["crop_size"] > 0 and cfg["radius_m"] > 0,
            "config keys num_points, crop_size and radius_m must be positive")
    out = Path(out)
    fingerprint = pipeline.dataset_fingerprint(cfg)
    old = _check_out(out, fingerprint, cfg)
    options = _beam_options(cfg, list(beam_options))  # a bad Beam flag is refused before anything is written
    views = select_views(cfg)
    splits = split_views(cfg, views)
    t0 = time.time()
    out.mkdir(parents=True, exist_ok=True)
    cached_before = sum(pipeline.cache_path(out, cfg["camera"], s, v).is_file() for s, v in views)
    meta = dict(schema_version=schema.SCHEMA_VERSION, fingerprint=fingerprint, camera=cfg["camera"],
                builder=builder_lib.NAME, config_name=builder_lib.config_name(cfg), version=builder_lib.VERSION,
                tfds_dir=f"tfds/{builder_lib.NAME}/{builder_lib.config_name(cfg)}/{builder_lib.VERSION}",
                splits={k: [list(sv) for sv in v] for k, v in splits.items()},
                split_scenes={k: sorted({int(s) for s, _ in v}) for k, v in splits.items()},
                num_points=cfg["num_points"], crop_size=cfg["crop_size"], config=cfg, status="running")
    if old is None or old.get("status") != "done":
        atomic.write_json(out / PREP_MARKER, meta)
    tfds_root = out / "tfds"
    data_dir = out / meta["tfds_dir"]
    # Leftovers of a killed TFDS write (it writes into *.incomplete* dirs and renames at the end).
    if tfds_root.is_dir():
        for p in tfds_root.rglob("*incomplete*"):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
    # Shards of an unfinished run (e.g. one whose records check failed: status 'records_lost') are
    # rebuilt from the per-view caches; TFDS would otherwise reuse them as a finished dataset.
    if (old is None or old.get("status") != "done") and data_dir.is_dir():
        shutil.rmtree(data_dir)

    tfds.disable_progress_bar()  # one bar: views (below)
    bcfg = builder_lib.make_config(cfg, str(out.resolve()), fingerprint, splits)
    builder = builder_lib.OverconfidenceBuilder(data_dir=str(tfds_root), config=bcfg, file_format="array_record")
    bar = tqdm(total=len(views), desc=f"prep {cfg['camera']}", unit="view", disable=not progress,
               initial=cached_before)
    stop = threading.Event()
    watcher = threading.Thread(target=_progress, args=(out, cfg, views, stop, bar), daemon=True)
    watcher.start()
    beam_logger = logging.getLogger("apache_beam")
    level = beam_logger.level
    # A failing worker's traceback is logged by Beam before the exception arrives here; the
    # exception itself carries the message, so Beam's own log stays quiet.
    beam_logger.setLevel(logging.CRITICAL)
    try:
        builder.download_and_prepare(download_config=tfds.download.DownloadConfig(
            beam_options=options, beam_runner=builder_lib.local_runner(options)))
    except Exception as e:
        # Beam re-raises worker errors (in-process: the same type, message extended with
        # "[while running ...]"; multi-processing: a RuntimeError holding the remote traceback).
        text = str(e)
        if type(e).__name__ == "KilledWorker":  # distributed.KilledWorker (--runner=DaskRunner)
            n = sum(pipeline.cache_path(out, cfg["camera"], s, v).is_file() for s, v in views)
            raise GsjError(f"a Dask worker died while running prep ({text.splitlines()[0] if text else 'KilledWorker'}); "
                           f"{n} of {len(views)} views are cached in {out / 'cache' / cfg['camera']}: rerun the same "
                           "command to finish from the cache (the worker's log says why it died)") from e
        if isinstance(e, GsjError) or "GsjError" in text:
            if not isinstance(e, GsjError):
                text = text.split("GsjError:", 1)[-1].strip().splitlines()[0]
            raise GsjError(text.split(" [while running", 1)[0].strip()) from e
        # A worker's OSError outside view_examples (TFDS writing a shard) arrives as text only.
        os_error = os_error_in_text(text)
        if os_error is not None:
            raise GsjError(os_error_message(os_error, (f"--out {out}",))) from e
        raise
    finally:
        beam_logger.setLevel(level)
        stop.set()
        watcher.join()
        bar.close()

    # Raw arrays and counts, from the per-view caches (same order as the records: sorted keys).
    results = {}
    for s, v in views:
        res = pipeline._read_cache(pipeline.cache_path(out, cfg["camera"], s, v), fingerprint)
        if res is None:
            raise GsjError(f"{pipeline.cache_path(out, cfg['camera'], s, v)}: missing after the pipeline ran; "
                           "rerun gsj prep")
        results[(s, v)] = res
    report = dict(camera=cfg["camera"], config_name=meta["config_name"], num_views=len(views),
                  views_from_cache=cached_before, splits={})
    _check_written(out, meta, data_dir, {split: (builder.info.splits[split].num_examples,
                                                 sum(int(pipeline.kept(results[sv]).sum()) for sv in vs))
                                         for split, vs in splits.items()})
    for split, vs in splits.items():
        sub = {sv: results[sv] for sv in vs}
        raw = pipeline.raw_from_results(sub)
        n_written = builder.info.splits[split].num_examples
        atomic.save_npz(out / f"raw_{split}.npz", schema_version=np.int32(schema.SCHEMA_VERSION),
                        fingerprint=np.array(fingerprint), **raw)
        skips = [pipeline.skip_counts(r) for r in sub.values()]
        labels = _label_counts(raw)
        report["splits"][split] = dict(
            views=len(vs), scenes=sorted({s for s, _ in vs}),
            estimated=int(sum(int(r["num_estimated"]) for r in sub.values())),
            after_nms=int(sum(len(r["grasps"]) for r in sub.values())),
            skipped_behind_camera=int(sum(k["behind_camera"] for k in skips)),
            skipped_no_depth=int(sum(k["no_depth"] for k in skips)),
            records=int(n_written), **labels)
    report["seconds"] = round(time.time() - t0, 2)
    report["records_per_second"] = round(sum(s["records"] for s in report["splits"].values())
                                         / max(report["seconds"], 1e-9), 2)
    atomic.write_json(out / "prep_report.json", report)
    meta["status"] = "done"
    meta["shards"] = _shard_sizes(data_dir)
    atomic.write_json(out / PREP_MARKER, meta)
    return report


def _check_written(out: Path, meta: dict, data_dir: Path, counts: dict[str, tuple[int, int]]) -> None:
    """Refuses shards that hold fewer (or more) records than the per-view caches give.

    counts: split -> (records in the shards, records the caches give). On a mismatch the shards
    are removed and prep.json's status becomes 'records_lost' (``gsj demo`` retries such a stage
    once); a rerun of the same command rebuilds the shards from the complete caches.
    """
    bad = {k: v for k, v in counts.items() if v[0] != v[1]}
    if not bad:
        return
    shutil.rmtree(data_dir, ignore_errors=True)
    atomic.write_json(out / PREP_MARKER, {**meta, "status": RECORDS_LOST,
                                          "records_lost": {k: dict(written=w, cached=c) for k, (w, c) in bad.items()}})
    what = "; ".join(f"split {k} holds {w} records, the caches give {c}" for k, (w, c) in bad.items())
    raise GsjError(f"{data_dir}: {what} (records lost between Beam stages: docs/prep.md); the view caches "
                   f"in {out / 'cache'} are complete and the bad shards were removed: rerun the same command to "
                   "rebuild the shards from the caches (nothing is recomputed)")


def _label_counts(raw: dict, tau_score: float = 0.4, tau_mu: float = 0.4) -> dict:
    from gsj.labels import label_overconfidence
    lab = np.asarray(label_overconfidence(raw["est_score"], pipeline.snap_ladder(raw["min_friction_ladder"]),
                                          raw["collision"], raw["empty"], tau_score=tau_score, tau_mu=tau_mu))
    return dict(eligible_at_0_4=int((lab >= 0).sum()), overconfident_at_0_4=int((lab == 1).sum()),
                confident_at_0_4=int((lab == 0).sum()))
