"""``gsj sweep --workdir DIR``: Tables I-III over a threshold grid, plots, from DIR/predictions/<split>.npz."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsj.cli.common import add_config_argument, config_file, config_from_args, workdir_inputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workdir", required=True, help="training workdir holding predictions/<split>.npz")
    parser.add_argument("--split", default=None, help="split to sweep (default: the config's split, 'test')")
    parser.add_argument("--predictions", default=None, help="predictions .npz (default DIR/predictions/<split>.npz)")
    parser.add_argument("--val-predictions", default=None,
                        help="validation predictions tau_p is chosen on (default DIR/predictions/<choose_split>.npz)")
    parser.add_argument("--train-predictions", default=None,
                        help="train predictions the classifier baselines are fitted on (default "
                             "DIR/predictions/<fit_split>.npz; missing: those rows are skipped with a note)")
    parser.add_argument("--compare", nargs="+", default=[], metavar="NAME=PATH",
                        help="other supervisors' predictions of the same grasps as baseline rows, e.g. "
                             "points=RUN_POINTS depth=RUN_DEPTH (model.mode=points|depth runs); PATH: a workdir "
                             "(its predictions/<split>.npz) or a predictions .npz")
    parser.add_argument("--out", default=None, help="output directory (default DIR/sweep)")
    parser.add_argument("--data-root", default=None,
                        help="the records' data root, for AP rows on graspnetAPI's labels (labels mode dexnet) and "
                             "the baselines' height feature (the views' camera poses); "
                             "default: the records' prep config's data_root when it exists; --data-root none: "
                             "the records' own labels")
    # absolute, so that gsj sweep works from any directory
    add_config_argument(parser, default=str(Path(__file__).resolve().parents[2] / "configs" / "sweep.py"))


def run(args: argparse.Namespace) -> int:
    from gsj import atomic
    from gsj.errors import require
    from gsj.eval import predict, reports

    cfg = config_from_args(args)
    split = args.split or cfg.split
    workdir = Path(args.workdir)
    path = Path(args.predictions) if args.predictions else workdir / "predictions" / f"{split}.npz"
    out = Path(args.out) if args.out else workdir / "sweep"
    choose = cfg.get("choose_split", "val")
    vpath = Path(args.val_predictions) if args.val_predictions else workdir / "predictions" / f"{choose}.npz"
    fit = cfg.get("fit_split", "train")
    tpath = Path(args.train_predictions) if args.train_predictions else workdir / "predictions" / f"{fit}.npz"
    compare_paths = _compare_paths(args.compare, split)
    # before anything is read: the output folder (replaced whole) must not hold or be any input
    atomic.check_io_paths([("--predictions", path), ("--val-predictions", vpath), ("--train-predictions", tpath),
                           *[(f"--compare {k}", v) for k, v in compare_paths.items()],
                           ("--config", config_file(args.config)), *workdir_inputs(workdir)], [("--out", out, "dir")])
    require(fit not in (split, choose), f"--config.fit_split={fit!r} is the reported or the choice split: the "
            "baselines must be fitted on the train split")
    reports.check_sweep_out(out)
    preds = _nonempty(predict.load_predictions(path), path)
    require(choose != split, f"--config.choose_split={choose!r} is the reported split: tau_p must be chosen on "
            "validation predictions, not on the split it is reported on")
    if vpath.is_file():
        choose_preds = _nonempty(predict.load_predictions(vpath), vpath)
        require(str(choose_preds["camera"]) == str(preds["camera"]),
                f"{vpath} is for camera {str(choose_preds['camera'])!r}, {path} for {str(preds['camera'])!r}")
    else:
        choose_preds = None
        print(f"note: no validation predictions at {vpath} (run: gsj eval --workdir {workdir} --split {choose}); "
              "only the paper's argmax point is reported")
    notes, fit_preds = [], None
    if tpath.is_file():
        fit_preds = _nonempty(predict.load_predictions(tpath), tpath)
        require(str(fit_preds["camera"]) == str(preds["camera"]),
                f"{tpath} is for camera {str(fit_preds['camera'])!r}, {path} for {str(preds['camera'])!r}")
    else:
        notes.append(f"no {fit} predictions at {tpath}: the classifier baselines are skipped "
                     f"(run: gsj eval --workdir {workdir} --split {fit})")
        print(f"note: {notes[-1]}")
    compare = {}
    for name, cpath in compare_paths.items():
        compare[name] = _nonempty(predict.load_predictions(cpath), cpath)
        require(str(compare[name]["camera"]) == str(preds["camera"]),
                f"--compare {name}: {cpath} is for camera {str(compare[name]['camera'])!r}, {path} for "
                f"{str(preds['camera'])!r}")
    summary = reports.write_sweep_dir(preds, out, cfg, split=split, source=str(path),
                                      other_splits=_other_splits(workdir, split), choose_preds=choose_preds,
                                      choose_source=str(vpath) if choose_preds is not None else "",
                                      views=_split_views(workdir, split),
                                      data_root=_ap_data_root(args, workdir, preds), fit_preds=fit_preds,
                                      compare=compare, baseline_notes=notes)
    def pct(x):
        return "n/a" if x != x else f"{100 * x:.2f} %"

    def num(x):
        return "n/a" if x != x else f"{x:.3f}"

    names = {"paper point": "paper point (argmax)", "chosen point": f"validation-chosen point (tau_p from {choose})"}
    for name, pt in summary["points"].items():
        print(f"{names.get(name, name)}: tau_score {pt['tau_score']:g}, tau_mu {pt['tau_mu']:g}, overconfident iff p > "
              f"{pt['tau_p']:g}: labelled {pt['n_eligible']:,}, confident {pct(pt['confident_rate'])} "
              f"-> after filtering {pct(pt['remaining_confident_rate'])} (remaining {pt['n_remaining']:,}); "
              f"accuracy {num(pt['accuracy'])}, recall(confident) {num(pt['recall_confident'])}")
    bf = summary["baseline_filters"]
    for name, bp in bf["points"].items():
        print(f"baselines at {names.get(name, name)}, each keeping {bp['k']:,} of {bp['n_labelled']:,} "
              "(confident after / AUC): " + "; ".join(f"{f} {pct(r['confident_after'])} / {num(r['auc'])}"
                                                       for f, r in bp["rows"].items()))
    from gsj.eval import tables
    for line in tables.baseline_verdict(bf):
        print(line)
    if summary["chosen_tau_p"] is None and choose_preds is not None:
        print(f"chosen point: none (no tau_p reaches recall(confident) >= {cfg.min_recall_confident:g} on {choose})")
    ap_res = summary["ap"]
    lab = "graspnetAPI's labels (mode dexnet)" if ap_res.get("labels") == "dexnet" else "the records' labels"
    print(f"GraspNet AP on {split} ({len(ap_res['views'])} views, graspnetAPI's protocol on {lab}; "
          "AP / AP0.4 / AP0.8, %):")
    for name, r in ap_res["rankings"].items():
        print(f"  {name}: {100 * r['ap']:.2f} / {100 * r['ap_mu'][0.4]:.2f} / {100 * r['ap_mu'][0.8]:.2f} "
              f"({r['n_grasps']:,} grasps)")
    print(f"calibration on {split}: ECE {num(summary['calibration']['ece'])} over "
          f"{summary['calibration']['n']:,} labelled grasps")
    print(f"wrote {out}/ (SUMMARY.md, tables .md/.csv, grid.npz, PNG plots)")
    return 0


def _compare_paths(specs: list[str], split: str) -> dict[str, Path]:
    """--compare NAME=PATH ... -> {NAME: predictions file} (a workdir: its predictions/<split>.npz)."""
    from gsj.errors import require
    out = {}
    for spec in specs:
        name, sep, where = spec.partition("=")
        require(bool(sep and name.strip() and where.strip()),
                f"--compare {spec!r}: expected NAME=PATH (e.g. points=runs/points), PATH a workdir or a .npz")
        require(name.strip() not in out, f"--compare: the name {name.strip()!r} is given twice")
        p = Path(where.strip())
        out[name.strip()] = p / "predictions" / f"{split}.npz" if p.is_dir() else p
    return out


def _ap_data_root(args, workdir: Path, preds: dict):
    """The data root the AP rows relabel on (None: the records' labels): --data-root, else the
    records' prep config's data_root when that folder exists and the predictions carry grasps."""
    import json

    from gsj.errors import GsjError
    from gsj.eval import reports

    if args.data_root is not None:
        if args.data_root.lower() == "none":
            return None
        if not Path(args.data_root, "scenes").is_dir():
            raise GsjError(f"--data-root {args.data_root}: not a GraspNet-1Billion root (no scenes/)")
        if "grasp" not in preds:
            raise GsjError("--data-root: the predictions hold no grasp arrays to relabel; rerun gsj eval")
        return args.data_root
    if "grasp" not in preds or not (workdir / "config.json").is_file():
        return None
    try:
        cfg = reports.run_config(workdir)
        root = json.loads((Path(cfg.data.records_dir) / "prep.json").read_text())["config"]["data_root"]
    except (GsjError, OSError, ValueError, KeyError, AttributeError):
        return None
    return root if root and Path(root, "scenes").is_dir() else None


def _split_views(workdir: Path, split: str):
    """Every (scene, view) of split in the workdir's records (prep.json), None when unknown."""
    import json

    from gsj.errors import GsjError
    from gsj.eval import reports

    if not (workdir / "config.json").is_file():
        return None
    try:
        cfg = reports.run_config(workdir)
        if cfg.data.source != "records":
            return None
        meta = json.loads((Path(cfg.data.records_dir) / "prep.json").read_text())
        return meta["splits"][split]
    except (GsjError, OSError, ValueError, KeyError):
        return None


def _other_splits(workdir: Path, split: str) -> dict:
    """Raw arrays of the other splits of the workdir's records (Table I's other rows); {} if none."""
    from gsj.errors import GsjError
    from gsj.eval import reports

    if not (workdir / "config.json").is_file():
        return {}
    try:
        cfg = reports.run_config(workdir)
        if cfg.data.source != "records":
            return {}
        from gsj.records.loader import open_records
        rec = open_records(cfg.data.records_dir)
        return {s: reports.raw_split_arrays(cfg, s) for s in rec.splits if s != split}
    except (GsjError, OSError, ValueError, KeyError) as e:
        print(f"note: Table I shows the {split} split only ({e})")
        return {}


def _nonempty(preds: dict, path: Path) -> dict:
    """preds, refused when it holds no grasp (every table would be n/a)."""
    from gsj.errors import require
    require(preds["p_overconfident"].shape[0] > 0,
            f"predictions file {path} holds 0 predictions: nothing to sweep (is the split empty? "
            "re-run gsj eval on a split that has records)")
    return preds
