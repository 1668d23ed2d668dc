"""The output directories of ``gsj sweep`` (DIR/sweep/) and ``gsj dataset-report`` (tables, plots, JSON).

``gsj sweep`` writes DIR/sweep/: SUMMARY.md (all tables), headline, baselines, table1, table2_paper_point,
table3_paper_point, table2_chosen_point, table3_chosen_point, graspnet_ap, calibration,
operating_points, fig1_cross_score (.md + .csv each), grid.npz (every array of
``gsj.eval.sweep.sweep``), fig1_cross_score.png, pr_curves.png, heatmap_confident_rate.png (+
_chosen.png when the chosen tau_p differs), graspnet_precision_at_k.png, reliability.png and
sweep.json with the keys

  source, split (the reported split, test), camera, friction, checkpoint_step (of the
  predictions; null/-1 unknown), n_total, min_recall_confident,
  chosen: {tau_p, split ("val": the split it was chosen on), min_recall_confident, source (the
          validation predictions file), val_point: P on the validation split} or null when there
          are no validation predictions or no tau_p meets the recall there,
  chosen_tau_p (= chosen.tau_p; null if none),
  config (the sweep config), paper (``tables.PAPER``: Tables I-III of the paper),
  points: {"paper point": P (argmax, tau_p 0.5), "chosen point": P at chosen.tau_p (absent
          without a choice)}, both on the reported split,
  ap: {rankings: {name: {ap, ap_mu: {"0.2": .., ..., "1.2": ..}, n_grasps, tau_p, precision_at_k
      (50 x 6)}} for "estimator", "re-ranked", "filtered (argmax, p > 0.5)" and "filtered
      (val-chosen, p > T)"; num_views, mu_list, top_k, per_object} (``gsj.eval.ap``, fractions),
  calibration: {ece, n, edges, count, confidence, frequency} (``gsj.eval.calibration``),
  baselines: {"all overconfident": P, "all confident": P},
  baseline_filters: the simpler filters at the supervisor's kept count (``gsj.eval.baselines.baseline_summary``):
          {tau_score, tau_mu, n_labelled, features, seed, tie_break, notes, auc: {filter: ROC AUC},
           auc_by_failure: {"collision or empty" | "friction only": {filter: ROC AUC}}, share_by_failure,
           fits: {classifier: {params, val_auc, grid, n_train, n_val}},
           points: {"paper point" | "chosen point": {tau_p, k, n_labelled, n_confident, confident_before,
                    rows: {filter: {kept, kept_confident_count, confident_after, lift, kept_confident, auc,
                                    supervisor_gain (other filters: {gain, lo, hi, share_not_ahead, n_boot,
                                    n_views}, ``baselines.view_bootstrap_gain``), ..}},
                    versus: {best, lift_gain, after_gain, auc_gain, beats_classifiers, losing_to}}}},
  table1: {split: {n_total, n_eligible, n_overconfident, n_confident, overconfident_rate,
          confident_rate}} for the swept split and, when the workdir's records are readable, the others

where each P (``sweep.point`` + ``sweep.derived_figures``; NaN written as null) holds
  thresholds   tau_score, tau_mu, tau_p
  Table I      n_total, n_eligible (labelled), n_overconfident, n_confident, overconfident_rate,
               confident_rate (rates in [0, 1], among labelled grasps = "before filtering")
  Table II     tp, fp, fn, tn (positive = overconfident), accuracy, precision_overconfident,
               recall_overconfident, f1_overconfident, precision_confident, recall_confident,
               f1_confident
  Table III    n_remaining (predicted confident), remaining_overconfident_rate,
               remaining_confident_rate ("after filtering")
  headline     lift (after / before), kept_confident_fraction (= recall_confident), kept_fraction
               (remaining / labelled), majority_class, majority_accuracy (constant predictor).

Each marker also holds ``written``: {relative path: sha256} of every other file of the folder.

Each directory is built under a temporary name and renamed into place whole, so a failed run
leaves no half directory (and a rerun removes the temporaries of a killed one). An existing
output directory is replaced only when every file in it is one this module wrote there (listed
in its marker's ``written``, unchanged); a folder holding anything else is refused, naming the
file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gsj import atomic, records
from gsj.errors import GsjError, require
from gsj.eval import ap as ap_lib
from gsj.eval import baselines as baselines_lib
from gsj.eval import calibration, plots, sweep, tables
from gsj.eval.predict import prediction_batches

SWEEP_MARKER = "sweep.json"
REPORT_MARKER = "report.json"


_SWEEP_STEMS = ("headline", "baselines", "baselines_by_failure", "table1", "table2_paper_point", "table3_paper_point",
                "table2_chosen_point", "table3_chosen_point", "graspnet_ap", "calibration", "operating_points", "fig1_cross_score")
_SWEEP_FILES = frozenset([f"{s}.{e}" for s in _SWEEP_STEMS for e in ("md", "csv")] + [
    "SUMMARY.md", "grid.npz", "fig1_cross_score.png", "pr_curves.png", "heatmap_confident_rate.png",
    "heatmap_confident_rate_chosen.png", "graspnet_precision_at_k.png", "reliability.png"])


def _report_file(rel: str) -> bool:
    import re
    return rel in ("REPORT.md", "table1.md", "table1.csv") or re.fullmatch(r"fig1_[^/]+\.(md|csv|png)", rel) is not None


def check_sweep_out(out_dir, what: str = "--out") -> None:
    """GsjError unless out_dir may be written whole by gsj sweep (absent, empty, or all of it a sweep's own)."""
    atomic.check_replaceable_dir(out_dir, SWEEP_MARKER, what=what, command="gsj sweep",
                                 known=_SWEEP_FILES.__contains__)


def check_report_out(out_dir, what: str = "--out") -> None:
    """GsjError unless out_dir may be written whole by gsj dataset-report."""
    atomic.check_replaceable_dir(out_dir, REPORT_MARKER, what=what, command="gsj dataset-report", known=_report_file)


def _write_marker(tmp: Path, marker: str, content: dict) -> None:
    """The folder's marker JSON with the manifest of every other file written there."""
    atomic.write_json(tmp / marker, dict(content, **{atomic.MANIFEST_KEY: atomic.folder_manifest(tmp, exclude=(marker,))}))


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if math.isnan(float(obj)) else float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    return obj


def _write_table(tmp: Path, stem: str, table: tables.Table) -> str:
    atomic.write_text(tmp / f"{stem}.md", tables.to_markdown(table))
    atomic.write_text(tmp / f"{stem}.csv", tables.to_csv(table))
    return tables.to_markdown(table)


def sweep_summary(preds: dict, cfg, choose_preds: dict | None = None, *, fit_preds: dict | None = None,
                  compare: dict[str, dict] | None = None, data_root=None, baseline_notes=()) -> dict:
    """Runs the sweep on preds (the reported split) with cfg's grids; tau_p is chosen on choose_preds.

    choose_preds: the validation split's predictions (``cfg.choose_split``); None: no chosen
    point (the paper's argmax point needs no choice). fit_preds: the train split's predictions
    (``cfg.fit_split``) the classifier baselines are fitted on (None: those rows are left out);
    compare: name -> another supervisor's predictions of the same grasps; data_root: where the
    views' camera poses are read for the height feature (None: left out). Returns dict(grid,
    points, baselines, chosen_tau_p, chosen (dict(tau_p, split, min_recall_confident, val_point)
    or None), matrix, baseline_filters (``baseline_filters``)).
    """
    fr = sweep.friction_of(preds, cfg.friction)
    grid = sweep.sweep(preds["p_overconfident"], preds["est_score"], fr, preds["collision"], preds["empty"],
                       tau_score=cfg.tau_score, tau_mu=cfg.tau_mu, tau_p=cfg.tau_p, friction_kind=cfg.friction)
    pp = cfg.paper_point
    points = {"paper point": sweep.point(grid, pp.tau_score, pp.tau_mu, pp.tau_p)}
    chosen_tau, chosen = None, None
    if choose_preds is not None:
        fv = sweep.friction_of(choose_preds, cfg.friction)
        gval = sweep.sweep(choose_preds["p_overconfident"], choose_preds["est_score"], fv, choose_preds["collision"],
                           choose_preds["empty"], tau_score=[pp.tau_score], tau_mu=[pp.tau_mu], tau_p=cfg.tau_p,
                           friction_kind=cfg.friction)
        chosen_tau = sweep.choose_tau_p(gval, pp.tau_score, pp.tau_mu, cfg.min_recall_confident)
        if chosen_tau is not None:
            points["chosen point"] = sweep.point(grid, pp.tau_score, pp.tau_mu, chosen_tau)
            chosen = dict(tau_p=chosen_tau, split=cfg.get("choose_split", "val"),
                          min_recall_confident=cfg.min_recall_confident,
                          val_point=sweep.point(gval, pp.tau_score, pp.tau_mu, chosen_tau))
    base = sweep.baselines(grid, pp.tau_score, pp.tau_mu)
    matrix = tables.cross_score_matrix(preds["est_score"], preds["min_friction_ladder"], preds["collision"],
                                       preds["empty"], n_score_bins=cfg.n_score_bins)
    filters = baseline_filters(preds, cfg, points, fit_preds=fit_preds, choose_preds=choose_preds, compare=compare,
                               data_root=data_root, notes=baseline_notes)
    return dict(grid=grid, points=points, baselines=base, chosen_tau_p=chosen_tau, chosen=chosen, matrix=matrix,
                baseline_filters=filters)


def table_poses(data_root, camera: str, preds: dict) -> np.ndarray:
    """(N, 4, 4) each grasp's camera pose in the table frame (cam0_wrt_table @ camera_poses[view]), read from
    DATA_ROOT/scenes/scene_%04d/<camera>/ (GraspNet-1Billion's calibration); GsjError naming a missing file."""
    from gsj.graspnet.files import load_npy
    from gsj.graspnet.layout import camera_dir
    sv = np.stack([np.asarray(preds["scene"], np.int64), np.asarray(preds["view"], np.int64)], 1)
    if sv.shape[0] == 0:
        return np.zeros((0, 4, 4))
    views, inv = np.unique(sv, axis=0, return_inverse=True)
    per_view, cache = np.zeros((len(views), 4, 4)), {}
    for i, (scene, view) in enumerate(views):
        if scene not in cache:
            cdir = camera_dir(data_root, int(scene), camera)
            cache[scene] = (load_npy(cdir / "camera_poses.npy", "camera poses", (4, 4)),
                            load_npy(cdir / "cam0_wrt_table.npy", "table alignment (cam0_wrt_table)", (4, 4)))
        poses, cam0 = cache[scene]
        require(poses.ndim == 3 and view < len(poses), f"{camera_dir(data_root, int(scene), camera)}/camera_poses.npy "
                                                      f"has no pose for view {view}")
        per_view[i] = cam0.reshape(4, 4) @ poses[view]
    return per_view[inv.reshape(-1)]


def baseline_filters(preds: dict, cfg, points: dict, *, fit_preds=None, choose_preds=None, compare=None,
                     data_root=None, notes=()) -> dict:
    """``gsj.eval.baselines.baseline_summary`` at the sweep's operating points, with cfg.baselines' grid and
    seed; the height feature when data_root holds every view's camera poses (else left out, with a note)."""
    notes, poses = list(notes), None
    camera = str(preds["camera"])
    b = cfg.get("baselines") or {}
    if fit_preds is not None and choose_preds is not None and all("grasp" in d for d in (preds, fit_preds,
                                                                                          choose_preds)):
        if not b.get("height", True):
            notes.append("height above the table left out (--config.baselines.height=false)")
        elif data_root:
            try:
                poses = {s: table_poses(data_root, camera, d) for s, d in
                         (("train", fit_preds), ("val", choose_preds), ("test", preds))}
            except GsjError as e:
                notes.append(f"height above the table left out ({e})")
        else:
            notes.append("height above the table left out: no data root with the views' camera poses "
                         "(gsj sweep --data-root ROOT)")
    grid = {baselines_lib.LOGISTIC: [dict(C=float(c)) for c in b.get("logistic_C", (0.01, 0.1, 1.0, 10.0))],
            baselines_lib.TREES: [dict(max_depth=int(d), max_iter=int(m), learning_rate=float(b.get(
                "trees_learning_rate", 0.1))) for d in b.get("trees_max_depth", (2, 3, 5))
                for m in b.get("trees_max_iter", (50, 200))]}
    pp = cfg.paper_point
    return baselines_lib.baseline_summary(
        preds, {name: pt["tau_p"] for name, pt in points.items()}, tau_score=pp.tau_score, tau_mu=pp.tau_mu,
        friction=cfg.friction, train=fit_preds, val=choose_preds, compare=compare, poses=poses, grid=grid,
        seed=int(b.get("seed", 0)), notes=notes)


def ap_filters(summary: dict, cfg) -> dict[str, float]:
    """The filters whose GraspNet AP is reported: the paper's argmax and the validation-chosen tau_p."""
    out = {f"filtered (argmax, p > {cfg.paper_point.tau_p:g})": float(cfg.paper_point.tau_p)}
    if summary["chosen_tau_p"] is not None:
        out[f"filtered (val-chosen, p > {summary['chosen_tau_p']:g})"] = float(summary["chosen_tau_p"])
    return out


def write_sweep_dir(preds: dict, out_dir, cfg, *, split: str = "test", source: str = "",
                    other_splits: dict[str, dict] | None = None, choose_preds: dict | None = None,
                    choose_source: str = "", views=None, data_root=None, fit_preds: dict | None = None,
                    compare: dict[str, dict] | None = None, baseline_notes=()) -> dict:
    """Writes out_dir (normally WORKDIR/sweep/): tables (.md/.csv), grid.npz, PNG plots, sweep.json.

    preds: a validated predictions dict of the reported split; cfg: the configs/sweep.py
    ConfigDict; other_splits: split -> raw per-grasp arrays of the dataset's other splits (their
    Table I rows, as the paper's Table I has train and test); choose_preds: the validation
    predictions tau_p is chosen on (None: no chosen point); views: (V, 2) every (scene, view)
    of the reported split (GraspNet AP counts views without grasps as 0; default: the views
    with grasps); data_root: the records' data root, for AP rows on graspnetAPI's labels (``ap.graspnet_ap``).
    fit_preds, compare, baseline_notes: the baselines' train predictions, other supervisors'
    predictions, notes (``sweep_summary``); the baselines' height feature reads data_root's poses.
    Returns the sweep summary (see ``sweep_summary``) plus "ap" and "calibration".
    """
    out_dir = Path(out_dir)
    check_sweep_out(out_dir)
    atomic.remove_stale_temporaries(out_dir)
    camera = str(preds["camera"])
    summary = sweep_summary(preds, cfg, choose_preds, fit_preds=fit_preds, compare=compare, data_root=data_root,
                            baseline_notes=baseline_notes)
    ap_res = ap_lib.graspnet_ap(preds, ap_filters(summary, cfg), views, data_root=data_root)
    rel = calibration.split_reliability(preds, tau_score=cfg.paper_point.tau_score, tau_mu=cfg.paper_point.tau_mu,
                                        friction=cfg.friction, n_bins=int(cfg.get("calibration_bins", 10)))
    summary["ap"], summary["calibration"] = ap_res, rel
    grid, points, base, matrix = summary["grid"], summary["points"], summary["baselines"], summary["matrix"]
    pp = cfg.paper_point
    with atomic.atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        md = [f"# Sweep of {source or 'predictions'} ({camera or 'camera unknown'}, split {split}, "
              f"{int(grid['n_total']):,} grasps, friction: {cfg.friction})\n"]
        pt = points["paper point"]
        md.append(_write_table(tmp, "headline", tables.headline_table(points, camera)))
        md.append(_write_table(tmp, "baselines", tables.baseline_table(summary["baseline_filters"], camera, split)))
        md.append("\n".join(tables.baseline_verdict(summary["baseline_filters"])) + "\n")
        md.append(_write_table(tmp, "baselines_by_failure",
                               tables.failure_auc_table(summary["baseline_filters"], camera, split)))
        t1 = {}
        if other_splits:
            t1 = dataset_tables(other_splits, camera=camera, tau_score=pp.tau_score, tau_mu=pp.tau_mu,
                                friction=cfg.friction)["points"]
        t1[split] = pt
        md.append(_write_table(tmp, "table1", tables.table1(t1, camera)))
        md.append(_write_table(tmp, "table2_paper_point", tables.table2(pt, camera, base)))
        md.append(_write_table(tmp, "table3_paper_point", tables.table3(pt, camera, base)))
        if "chosen point" in points:
            cp = points["chosen point"]
            md.append(f"Validation-chosen operating point: tau_p = {cp['tau_p']:g}, the largest confident rate "
                      f"after filtering with recall(confident) >= {cfg.min_recall_confident:g} on the "
                      f"{summary['chosen']['split']} split ({choose_source or 'validation predictions'}); "
                      f"reported here on {split}.\n")
            md.append(_write_table(tmp, "table2_chosen_point", tables.table2(cp, camera, None, paper=False)))
            md.append(_write_table(tmp, "table3_chosen_point", tables.table3(cp, camera, None, paper=False)))
        elif choose_preds is None:
            md.append("No validation predictions: no chosen point (run `gsj eval --split val`, then the sweep again).\n")
        else:
            md.append(f"No tau_p reaches recall(confident) >= {cfg.min_recall_confident:g} on validation: "
                      "no chosen point.\n")
        md.append(_write_table(tmp, "graspnet_ap", tables.ap_table(ap_res, camera, split)))
        md.append(_write_table(tmp, "calibration", tables.calibration_table(rel, split)))
        allpts = dict(points)
        allpts.update({f"baseline: {k}": v for k, v in base.items()})
        md.append(_write_table(tmp, "operating_points", tables.operating_point_table(allpts)))
        md.append(_write_table(tmp, "fig1_cross_score", tables.cross_score_table(matrix)))
        atomic.write_text(tmp / "SUMMARY.md", "\n".join(md))
        atomic.save_npz(tmp / "grid.npz", **grid)
        plots.save_png(plots.cross_score_figure(matrix, f"Fig. 1 ({camera}, {split})", pp.tau_score, pp.tau_mu),
                       tmp / "fig1_cross_score.png")
        marks = {"argmax": pp.tau_p}
        if summary["chosen_tau_p"] is not None:
            marks["chosen"] = summary["chosen_tau_p"]
        plots.save_png(plots.pr_figure(grid, pp.tau_score, pp.tau_mu, marks), tmp / "pr_curves.png")
        plots.save_png(plots.heatmap_figure(grid, pp.tau_p, f"{camera} {split}"), tmp / "heatmap_confident_rate.png")
        plots.save_png(plots.precision_at_k_figure(ap_res, f"GraspNet precision@k ({camera}, {split}, "
                                                            f"{len(ap_res['views'])} views)"),
                       tmp / "graspnet_precision_at_k.png")
        plots.save_png(plots.reliability_figure(rel), tmp / "reliability.png")
        if summary["chosen_tau_p"] is not None and summary["chosen_tau_p"] != pp.tau_p:
            plots.save_png(plots.heatmap_figure(grid, summary["chosen_tau_p"], f"{camera} {split}"),
                           tmp / "heatmap_confident_rate_chosen.png")
        _write_marker(tmp, SWEEP_MARKER, _jsonable(dict(
            source=str(source), split=split, camera=camera, friction=cfg.friction,
            checkpoint_step=int(preds["checkpoint_step"]) if "checkpoint_step" in preds else None,
            n_total=int(grid["n_total"]), min_recall_confident=cfg.min_recall_confident,
            chosen_tau_p=summary["chosen_tau_p"],
            chosen=(None if summary["chosen"] is None else dict(summary["chosen"], source=str(choose_source))),
            points=points, baselines=base, baseline_filters=summary["baseline_filters"],
            ap=dict(rankings={k: dict(ap=v["ap"], ap_mu={f"{m:g}": x for m, x in v["ap_mu"].items()},
                                      n_grasps=v["n_grasps"], tau_p=v["tau_p"],
                                      precision_at_k=v["precision_at_k"])
                              for k, v in ap_res["rankings"].items()},
                    num_views=len(ap_res["views"]), mu_list=ap_res["mu_list"], top_k=ap_res["top_k"],
                    per_object=ap_res["per_object"]),
            calibration={k: rel[k] for k in ("ece", "n", "edges", "count", "confidence", "frequency")},
            table1={k: {f: v[f] for f in ("n_total", "n_eligible", "n_overconfident", "n_confident",
                                          "overconfident_rate", "confident_rate")} for k, v in t1.items()},
            paper=tables.PAPER, config=cfg.to_dict())))
    return summary


def dataset_tables(raw_by_split: dict[str, dict], *, camera: str | None, tau_score: float, tau_mu: float,
                   friction: str = "ladder", n_score_bins: int = 10) -> dict:
    """Table I over splits and one Fig. 1 matrix per split from raw per-grasp arrays (no model).

    raw_by_split: split -> dict of (N,) est_score, min_friction, min_friction_ladder, collision,
    empty. Labels come from the same sweep code at the single point (tau_score, tau_mu).
    """
    points, matrices = {}, {}
    for split, raw in raw_by_split.items():
        n = np.asarray(raw["est_score"]).reshape(-1).shape[0]
        fr = sweep.friction_of(raw, friction)
        g = sweep.sweep(np.zeros(n, np.float32), raw["est_score"], fr, raw["collision"], raw["empty"],
                        tau_score=[tau_score], tau_mu=[tau_mu], tau_p=[0.5], friction_kind=friction)
        points[split] = sweep.point(g, tau_score, tau_mu, 0.5)
        matrices[split] = tables.cross_score_matrix(raw["est_score"], raw["min_friction_ladder"], raw["collision"],
                                                    raw["empty"], n_score_bins=n_score_bins)
    return dict(table1=tables.table1(points, camera), points=points, matrices=matrices)


def write_dataset_report(raw_by_split: dict[str, dict], out_dir, *, camera: str | None, tau_score: float = 0.4,
                         tau_mu: float = 0.4, friction: str = "ladder", source: str = "") -> dict:
    """Writes out_dir: table1.md/.csv, fig1_<split>.md/.csv/.png, REPORT.md, report.json."""
    out_dir = Path(out_dir)
    check_report_out(out_dir)
    atomic.remove_stale_temporaries(out_dir)
    require(raw_by_split, "dataset report: no splits to report")
    res = dataset_tables(raw_by_split, camera=camera, tau_score=tau_score, tau_mu=tau_mu, friction=friction)
    with atomic.atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        md = [f"# Dataset report of {source or 'records'} ({camera or 'camera unknown'}, friction: {friction})\n",
              _write_table(tmp, "table1", res["table1"])]
        for split, matrix in res["matrices"].items():
            md.append(_write_table(tmp, f"fig1_{split}", tables.cross_score_table(
                matrix, f"Fig. 1: cross-score matrix ({split})")))
            plots.save_png(plots.cross_score_figure(matrix, f"Fig. 1 ({camera or ''} {split})", tau_score, tau_mu),
                           tmp / f"fig1_{split}.png")
        atomic.write_text(tmp / "REPORT.md", "\n".join(md))
        _write_marker(tmp, REPORT_MARKER, _jsonable(dict(
            source=str(source), camera=camera, tau_score=tau_score, tau_mu=tau_mu, friction=friction,
            points=res["points"], matrices={k: dict(counts=v["counts"], row_labels=v["row_labels"],
                                                    score_edges=v["score_edges"])
                                            for k, v in res["matrices"].items()},
            paper=tables.PAPER["table1"])))
    return res


def fail_if_missing(path: Path, what: str, hint: str) -> None:
    if not path.exists():
        raise GsjError(f"{what} {path} does not exist; {hint}")


# ----------------------------------------------------------------------------- notebooks: a run's artifacts

def run_config(workdir):
    """The training config of ``workdir`` (its config.json) as a ConfigDict."""
    from gsj import configlib
    path = Path(workdir) / "config.json"
    fail_if_missing(path, "training config", f"{workdir} is not a training workdir (run gsj train --workdir DIR)")
    return configlib.config_from_json(path.read_text())


RAW_KEYS = ("est_score", "min_friction", "min_friction_ladder", "collision", "empty", "object_id", "scene", "view")


def raw_split_arrays(cfg, split: str, records_dir: str | None = None) -> dict:
    """Per-grasp raw arrays (est_score, frictions, collision, empty, ids) of every grasp of ``split``.

    Records: ``gsj.records.read_raw_arrays``; the synthetic source: read from its batches.
    """
    if cfg.data.source == "records":
        raw = records.read_raw_arrays(records_dir or cfg.data.records_dir, split)
        return {k: np.asarray(raw[k]) for k in RAW_KEYS if k in raw}
    parts = {k: [] for k in RAW_KEYS}
    for b in prediction_batches(cfg, split, batch_size=64):
        v = np.asarray(b["valid"], bool)
        for k in RAW_KEYS:
            parts[k].append(np.asarray(b[k])[v])
    return {k: np.concatenate(v) for k, v in parts.items()}


CROP_KEYS = ("points", "mask", "choose", "depth", "grasp") + RAW_KEYS


def rows_of_split(cfg, split: str, select, *, records_dir: str | None = None, batch_size: int = 64,
                  max_rows: int | None = None) -> dict:
    """Crops and raw numbers of chosen grasps of ``split``, in the order ``gsj eval`` predicts them.

    select: (N,) -> bool function on a batch's raw arrays (a dict of (B,) arrays plus "index",
    the grasp's position in the split), or an index array. Reading stops once max_rows rows
    (or every index) are found. Returns a dict of stacked arrays (CROP_KEYS + "index").
    """
    wanted = None
    if not callable(select):
        wanted = np.unique(np.asarray(select, np.int64))
        max_rows = wanted.size if max_rows is None else max_rows
        select_fn = lambda d: np.isin(d["index"], wanted)  # noqa: E731
    else:
        select_fn = select
    out = {k: [] for k in CROP_KEYS + ("index",)}
    start, found = 0, 0
    for b in prediction_batches(cfg, split, batch_size=batch_size, records_dir=records_dir):
        v = np.asarray(b["valid"], bool)
        d = {k: np.asarray(b[k])[v] for k in RAW_KEYS}
        d["index"] = start + np.arange(int(v.sum()))
        start += int(v.sum())
        keep = np.asarray(select_fn(d), bool)
        if max_rows is not None:
            keep &= np.cumsum(keep) <= max_rows - found
        if keep.any():
            for k in CROP_KEYS:
                out[k].append(np.asarray(b[k])[v][keep])
            out["index"].append(d["index"][keep])
            found += int(keep.sum())
        if max_rows is not None and found >= max_rows:
            break
        if wanted is not None and start > wanted[-1]:
            break
    return {k: (np.concatenate(v) if v else np.zeros((0,))) for k, v in out.items()}


def example_crops(cfg, split: str, *, per_class: int = 3, tau_score: float = 0.4, tau_mu: float = 0.4,
                  friction: str = "ladder", records_dir: str | None = None) -> dict:
    """The first ``per_class`` overconfident and confident grasps of ``split`` with their crops.

    Returns dict(overconfident=rows, confident=rows) (see ``rows_of_split``), rows with a
    "label" array added.
    """
    out = {}
    for name, label in (("overconfident", 1), ("confident", 0)):
        def select(d, label=label):
            return sweep.labels_at(d["est_score"], sweep.friction_of(d, friction), d["collision"], d["empty"],
                                   tau_score, tau_mu, friction) == label
        rows = rows_of_split(cfg, split, select, records_dir=records_dir, max_rows=per_class)
        rows["label"] = np.full(len(rows["index"]), label, np.int8)
        out[name] = rows
    return out


def worst_mistakes(preds: dict, *, tau_score: float = 0.4, tau_mu: float = 0.4, tau_p: float = 0.5,
                   friction: str = "ladder", k: int = 5) -> dict[str, np.ndarray]:
    """Indices of the most confidently wrong predictions among labelled grasps.

    "kept but overconfident": overconfident grasps with the lowest p (they survive filtering:
    the dangerous mistakes); "removed but confident": confident grasps with the highest p.
    Each (<= k,) int64, most wrong first; only real mistakes at tau_p are listed.
    """
    lab = sweep.labels_at(preds["est_score"], sweep.friction_of(preds, friction), preds["collision"],
                          preds["empty"], tau_score, tau_mu, friction)
    p = np.asarray(preds["p_overconfident"], np.float32)
    pred_over = p > np.float32(tau_p)  # float32, as the sweep compares
    kept_bad = np.nonzero((lab == 1) & ~pred_over)[0]
    removed_good = np.nonzero((lab == 0) & pred_over)[0]
    return {"kept but overconfident": kept_bad[np.argsort(p[kept_bad], kind="stable")][:k].astype(np.int64),
            "removed but confident": removed_good[np.argsort(-p[removed_good], kind="stable")][:k].astype(np.int64)}


def mistakes_table(preds: dict, mistakes: dict[str, np.ndarray]) -> tables.Table:
    """One row per listed mistake: kind, index, scene, view, object, est. score, ladder, collision, empty, p."""
    rows = []
    for kind, idx in mistakes.items():
        for i in idx:
            rows.append([kind, int(i), int(preds["scene"][i]), int(preds["view"][i]), int(preds["object_id"][i]),
                         float(preds["est_score"][i]), float(preds["min_friction_ladder"][i]),
                         bool(preds["collision"][i]), bool(preds["empty"][i]), float(preds["p_overconfident"][i])])
    return tables.Table("Worst mistakes", ["kind", "index", "scene", "view", "object", "est. score", "ladder mu",
                                           "collision", "empty", "p(overconfident)"], rows)


def sweep_config(workdir=None):
    """The sweep config of ``workdir``'s last ``gsj sweep`` (sweep/sweep.json), else configs/sweep.py's default."""
    import ml_collections
    if workdir is not None and (Path(workdir) / "sweep" / SWEEP_MARKER).is_file():
        stored = json.loads((Path(workdir) / "sweep" / SWEEP_MARKER).read_text())["config"]
        return ml_collections.ConfigDict(stored)
    from gsj import configlib
    repo = Path(__file__).resolve().parents[2]
    return configlib.load_config(str(repo / "configs" / "sweep.py"))
