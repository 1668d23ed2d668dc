"""Seed 000's experiment on gsj's generated world: the four (estimator, camera) datasets' tables in one place.

    .venv/bin/python experiments/paper-setting/collect.py --run D --seeds-out S [--seeds 0,1,2] \
        [--out experiments/paper-setting]

D is a finished ``gsj demo --config configs/demo.py:paper_setting --out D`` (its supervisors are
seed 0: D/supervisor/<est>/<camera>); S holds the other training seeds of the same records, one
``experiments/supervisor-seeds/seeds.py --out S/<est> --records D/records/<est> --no-prep`` per
estimator (S/<est>/supervisor/<camera>/seed_<s>). Where D/supervisor/<est>/<camera>/sweep_compare
exists (``gsj sweep --compare points=... depth=...`` on the one-branch supervisors, seed 0:
``seeds.py --train-override=--config.model.mode=points|depth``), its rows at the fused
supervisor's kept count are added.

It writes OUT/results.md (Table I per pair beside the paper's; Tables II-III, AP, ECE and every
baseline at the supervisor's kept count as mean +- sample std over the seeds; the one-branch
rows), OUT/results.json (every per-seed figure) and OUT/fig1_four_pairs.png (Fig. 1 per pair, test
scenes). Every number is read from the runs' sweep.json and prediction files; nothing is typed in.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

ESTIMATORS = {"cgn": "Contact-GraspNet", "g6d": "6-DOF GraspNet (evaluator mode)"}
CAMERAS = ("kinect", "realsense")


def _seeds_module():
    spec = importlib.util.spec_from_file_location("seeds", REPO / "experiments" / "supervisor-seeds" / "seeds.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def seed_dirs(run: Path, seeds_out: Path | None, est: str, cam: str, seeds: list[int]) -> dict[int, Path]:
    """Seed -> supervisor workdir (seed 0: the demo's own; others: seeds.py's), only those with a sweep."""
    out = {}
    for s in seeds:
        wd = run / "supervisor" / est / cam if s == 0 else (
            seeds_out / est / "supervisor" / cam / f"seed_{s}" if seeds_out else None)
        if wd is not None and (wd / "sweep" / "sweep.json").is_file():
            out[s] = wd
    return out


def _best_gain(sj: dict) -> dict:
    """Per operating point: the supervisor's margin over that seed's best other filter (``view_bootstrap_gain``)."""
    out = {}
    for pt, bp in (sj.get("baseline_filters") or {}).get("points", {}).items():
        best = (bp.get("versus") or {}).get("best")
        if best is not None and bp["rows"][best].get("supervisor_gain"):
            out[pt] = dict(bp["rows"][best]["supervisor_gain"], best=best)
    return out


def _fmt(m: float, sd: float, n: int, pct: bool, digits: int) -> str:
    if n == 0 or m != m:
        return "n/a"
    k = 100.0 if pct else 1.0
    body = f"{k * m:.{digits}f}" + (f" +- {k * sd:.{digits}f}" if n > 1 and sd == sd else "")
    return body + (" %" if pct else "")


def _stats(figs: dict, sd_mod) -> dict:
    """figure -> (mean, sample std, n) over the seeds' figure dicts (seeds.py's mean_std)."""
    keys = list(dict.fromkeys(k for f in figs.values() for k in f))
    return {k: sd_mod.mean_std([f.get(k) for f in figs.values()]) for k in keys}


def _cell(stats: dict, key: str, pct: bool, digits: int) -> str:
    return _fmt(*stats.get(key, (float("nan"), float("nan"), 0)), pct, digits)


def collect_variants(variants: dict[str, Path], seeds: list[int]) -> dict:
    """name -> "<est>/<camera>" -> stats over seeds of a supervisor variant trained by seeds.py into
    DIR/<est>/supervisor/<camera>/seed_<s> (every seed there, seed 0 included)."""
    sd_mod = _seeds_module()
    out = {}
    for name, root in variants.items():
        for est in ESTIMATORS:
            for cam in CAMERAS:
                figs = {}
                for s in seeds:
                    p = root / est / "supervisor" / cam / f"seed_{s}" / "sweep" / "sweep.json"
                    if p.is_file():
                        figs[s] = sd_mod.figures_of(json.loads(p.read_text()))
                if figs:
                    out.setdefault(name, {})[f"{est}/{cam}"] = dict(seeds=sorted(figs), stats=_stats(figs, sd_mod))
    return out


def collect(run: Path, seeds_out: Path | None, seeds: list[int]) -> dict:
    sd_mod = _seeds_module()
    from gsj.eval import baselines, predict, tables
    pairs = {}
    for est in ESTIMATORS:
        for cam in CAMERAS:
            dirs = seed_dirs(run, seeds_out, est, cam, seeds)
            if not dirs:
                continue
            sweeps = {s: json.loads((wd / "sweep" / "sweep.json").read_text()) for s, wd in dirs.items()}
            figs = {s: sd_mod.figures_of(sj) for s, sj in sweeps.items()}
            first = sweeps[min(sweeps)]
            preds = predict.load_predictions(dirs[min(dirs)] / "predictions" / "test.npz")
            matrix = tables.cross_score_matrix(preds["est_score"], preds["min_friction_ladder"], preds["collision"],
                                               preds["empty"])
            # the failure kinds among the labelled grasps, labelled as the sweep labels them
            bf0 = first["baseline_filters"]
            lab, over = baselines.labelled(preds, bf0["tau_score"], bf0["tau_mu"], first["config"]["friction"])
            col, emp = np.asarray(preds["collision"], bool)[lab], np.asarray(preds["empty"], bool)[lab]
            why = dict(n=int(lab.sum()), collision=float(col.mean()), empty=float((emp & ~col).mean()),
                       friction=float((over & ~col & ~emp).mean()))
            compare = run / "supervisor" / est / cam / "sweep_compare" / "sweep.json"
            one_branch = None
            if compare.is_file():
                bf = json.loads(compare.read_text())["baseline_filters"]
                one_branch = {pt: {f: r["confident_after"] for f, r in (bf["points"].get(pt) or {}).get("rows", {}).items()}
                              for pt in ("paper point", "chosen point")}
                one_branch["auc"] = bf["auc"]
            pairs[f"{est}/{cam}"] = dict(
                estimator=est, camera=cam, seeds=sorted(figs), per_seed=figs,
                stats=_stats(figs, sd_mod),
                table1=first["table1"], paper=first["paper"], matrix={k: np.asarray(v).tolist() for k, v in matrix.items()},
                kept={s: {pt: (sj["baseline_filters"]["points"].get(pt) or {}).get("k")
                          for pt in ("paper point", "chosen point")} for s, sj in sweeps.items()},
                one_branch=one_branch, why_overconfident=why, best_gain={s: _best_gain(sj) for s, sj in sweeps.items()})
    return pairs


def markdown(pairs: dict, variants: dict | None = None) -> str:
    names = list(pairs)
    head = "| | " + " | ".join(f"{ESTIMATORS[p['estimator']].split(' (')[0]}, {p['camera']}" for p in pairs.values()) + " |"
    sep = "|---|" + "---|" * len(names)
    L = ["### Table I: the four datasets (labelled = est score > 0.4; tau_mu 0.4)", "",
         head.replace("| |", "| split: labelled grasps (overconfident %) |", 1), sep]
    for split in ("train", "val", "test"):
        L.append(f"| {split} | " + " | ".join(
            f"{p['table1'][split]['n_eligible']:,} ({100 * p['table1'][split]['overconfident_rate']:.1f} %)"
            for p in pairs.values()) + " |")
    L.append("| paper, train (Contact-GraspNet) | " + " | ".join(
        "{:,} ({:.2f} %)".format(*p["paper"]["table1"][p["camera"]]["train"][:2]) for p in pairs.values()) + " |")
    L.append("| paper, test (Contact-GraspNet) | " + " | ".join(
        "{:,} ({:.2f} %)".format(*p["paper"]["table1"][p["camera"]]["test"][:2]) for p in pairs.values()) + " |")
    L.append("| test: overconfident by collision / empty / friction > 0.4 only (% of labelled) | " + " | ".join(
        "{:.1f} / {:.1f} / {:.1f}".format(*(100 * p["why_overconfident"][k] for k in ("collision", "empty", "friction")))
        for p in pairs.values()) + " |")
    L += ["", "*test scenes of gsj's world, the estimator run on the camera's noisy sensor depth; the paper's columns "
          "are its Contact-GraspNet datasets of the same camera (it reports no 6-DOF GraspNet Table I).*", ""]

    seeds = sorted({s for p in pairs.values() for s in p["seeds"]})
    L += [f"### Tables II-III, AP and calibration on the test scenes (mean +- sample std over training seeds "
          f"{', '.join(map(str, seeds))})", "", head.replace("| |", "| figure |", 1), sep]
    rows = [("confident before", "confident before", True, 2), ("argmax: confident after", "argmax (p > 0.5): confident after", True, 2),
            ("argmax: lift", "argmax: lift", False, 2), ("argmax: kept confident", "argmax: kept confident", True, 1),
            ("argmax: confident precision", "argmax: confident precision (Table II)", False, 3),
            ("argmax: confident recall", "argmax: confident recall (Table II)", False, 3),
            ("argmax: confident F1", "argmax: confident F1 (Table II)", False, 3),
            ("argmax: overconfident F1", "argmax: overconfident F1 (Table II)", False, 3),
            ("argmax: accuracy", "argmax: accuracy", False, 3),
            ("val-chosen: tau_p", "validation-chosen tau_p", False, 2),
            ("val-chosen: confident after", "val-chosen: confident after", True, 2), ("val-chosen: lift", "val-chosen: lift", False, 2),
            ("val-chosen: kept confident", "val-chosen: kept confident", True, 1),
            ("AP %: estimator", "GraspNet AP %: the estimator's ranking", False, 2),
            ("AP %: re-ranked", "AP %: re-ranked by est x (1 - p)", False, 2),
            ("AP %: filtered argmax", "AP %: filtered at argmax", False, 2), ("ECE", "ECE of p", False, 3)]
    for key, label, pct, digits in rows:
        L.append(f"| {label} | " + " | ".join(_cell(p["stats"], key, pct, digits)
                                             for p in pairs.values()) + " |")
    L.append("| kept grasps at argmax / val-chosen (per seed) | " + " | ".join(
        ", ".join(f"{k['paper point']}/{k['chosen point']}" for _, k in sorted(p["kept"].items())) for p in pairs.values()) + " |")
    L.append("| paper (Contact-GraspNet, argmax): before -> after; confident precision / recall / F1; overconfident F1 | "
             + " | ".join("{:.2f} -> {:.2f} %; {:.2f} / {:.2f} / {:.2f}; {:.2f}".format(
                 p["paper"]["table1"][p["camera"]]["test"][2], p["paper"]["table3"][p["camera"]][2],
                 *p["paper"]["table2"][p["camera"]]["confident"][1:4], p["paper"]["table2"][p["camera"]]["overconfident"][3])
                 for p in pairs.values()) + " |")
    L += ["", "*AP: gsj ap's GraspNet AP over the test views (the estimator's grasps ranked by its score, or re-ranked "
          "by est x (1 - p)). The paper reports no AP and no validation-chosen point.*", ""]

    from gsj.eval.tables import filter_order
    filters = filter_order(dict.fromkeys(k.split("AUC: ", 1)[1] for p in pairs.values() for k in p["stats"]
                                         if k.startswith("AUC: ")))
    L += ["### Baselines at the supervisor's kept count (test scenes, mean +- std over the same seeds)", "",
          "Each simpler filter keeps as many of the labelled test grasps as the supervisor keeps at that point (its "
          "lowest-risk ones); AUC = ROC AUC of its risk for 'overconfident'. The classifiers see six numbers of the "
          "grasp (est score, width, depth, camera distance, cos(approach, view ray), height above the table), fitted "
          "on the train scenes and chosen on validation.", "", head.replace("| |", "| filter: confident after (AUC) |", 1), sep]
    for pt, ptn in (("argmax", "argmax"), ("val-chosen", "val-chosen")):
        for f in filters:
            key = f"{pt}: confident after" if f == "supervisor" else f"{pt}: confident after, {f} (same kept)"
            cells = []
            for p in pairs.values():
                a = _cell(p["stats"], key, True, 2)
                u = _cell(p["stats"], f"AUC: {f}", False, 3)
                cells.append(f"{a} ({u})")
            L.append(f"| {ptn}: {f} | " + " | ".join(cells) + " |")
        cells = []
        for p in pairs.values():
            per = []
            for s, g in sorted(p["best_gain"].items()):
                g = g.get({"argmax": "paper point", "val-chosen": "chosen point"}[pt])
                per.append(f"{100 * g['gain']:+.1f} [{100 * g['lo']:+.1f}, {100 * g['hi']:+.1f}]" if g else "n/a")
            cells.append("; ".join(per) if per else "n/a")
        L.append(f"| {ptn}: supervisor minus the best baseline, points [95% over test views], per seed | " + " | ".join(cells) + " |")
    L.append("")
    kinds = list(dict.fromkeys(k.split(": ", 1)[0].removeprefix("AUC, ") for p in pairs.values() for k in p["stats"]
                               if k.startswith("AUC, ")))
    if kinds:
        L += ["Which failures each filter ranks: its AUC over the confident test grasps against the overconfident ones "
              "of one kind (baselines_by_failure.md of each sweep), mean +- std over the seeds:", "",
              head.replace("| |", "| failure kind: filter |", 1), sep]
        for kind in kinds:
            for f in filters:
                L.append(f"| {kind}: {f} | " + " | ".join(
                    _cell(p["stats"], f"AUC, {kind}: {f}", False, 3)
                    for p in pairs.values()) + " |")
        L.append("")
    if any(p["one_branch"] for p in pairs.values()):
        L += ["### One branch only (seed 0, at the fused supervisor's kept count; `gsj sweep --compare`)", "",
              head.replace("| |", "| supervisor: confident after at argmax / val-chosen (AUC) |", 1), sep]
        names_ob = list(dict.fromkeys(f for p in pairs.values() if p["one_branch"] for f in p["one_branch"]["auc"]
                                      if f in ("supervisor", "supervisor (points)", "supervisor (depth)")))
        for f in names_ob:
            cells = []
            for p in pairs.values():
                ob = p["one_branch"]
                if not ob or f not in ob["auc"]:
                    cells.append("n/a")
                    continue
                a, c = ob["paper point"].get(f), ob["chosen point"].get(f)
                cells.append(f"{100 * a:.2f} / {100 * c:.2f} % ({ob['auc'][f]:.3f})" if c is not None
                             else f"{100 * a:.2f} % ({ob['auc'][f]:.3f})")
            label = {"supervisor": "fused (seed 0)", "supervisor (points)": "points only (model.mode=points)",
                     "supervisor (depth)": "depth only (model.mode=depth)"}[f]
            L.append(f"| {label} | " + " | ".join(cells) + " |")
        L.append("")
    for vname, per in (variants or {}).items():
        L += [f"### The supervisor variant `{vname}` over its own training seeds (test scenes, its own kept count)", "",
              head.replace("| |", "| figure: fused / this variant |", 1), sep]
        for key, label, pct, digits in (("AUC: supervisor", "AUC (overconfident)", False, 3),
                                        ("AUC, collision or empty: supervisor", "AUC, collision or empty", False, 3),
                                        ("AUC, friction only: supervisor", "AUC, friction only", False, 3),
                                        ("argmax: confident after", "argmax: confident after", True, 2),
                                        ("val-chosen: confident after", "val-chosen: confident after", True, 2)):
            cells = []
            for name, p in pairs.items():
                v = per.get(name)
                mine = _cell(v["stats"], key, pct, digits) + (f" ({len(v['seeds'])} seeds)" if not pct else "") if v else "n/a"
                cells.append(f"{_cell(p['stats'], key, pct, digits)} / {mine}")
            L.append(f"| {label} | " + " | ".join(cells) + " |")
        L.append("")
    L += ["![Fig. 1 per pair](fig1_four_pairs.png)", ""]
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="a finished paper_setting demo directory")
    ap.add_argument("--seeds-out", default=None, help="seeds.py outputs, one subdirectory per estimator")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--out", default=str(REPO / "experiments" / "paper-setting"))
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=DIR",
                    help="a supervisor variant's seeds.py runs (DIR/<est>/supervisor/<camera>/seed_<s>), tabulated "
                         "beside the fused supervisor (repeatable), e.g. points=S/points")
    args = ap.parse_args(argv)
    from gsj import atomic
    from gsj.errors import GsjError
    from gsj.eval import plots
    run = Path(args.run)
    try:
        pairs = collect(run, Path(args.seeds_out) if args.seeds_out else None,
                        [int(s) for s in args.seeds.split(",") if s.strip()])
        if not pairs:
            raise GsjError(f"{run}: no supervisor/<est>/<camera>/sweep/sweep.json; run the paper_setting demo first")
        specs = {}
        for spec in args.variant:
            name, sep, where = spec.partition("=")
            if not (sep and name and where and Path(where).is_dir()):
                raise GsjError(f"--variant {spec!r}: expected NAME=DIR with DIR an existing directory")
            specs[name] = Path(where)
        variants = collect_variants(specs, [int(s) for s in args.seeds.split(",") if s.strip()])
    except GsjError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = markdown(pairs, variants)
    atomic.write_text(out / "results.md", md)
    atomic.write_text(out / "results.json", json.dumps(dict(pairs=pairs, variants=variants), indent=1, default=float))
    panels = [(f"{ESTIMATORS[p['estimator']].split(' (')[0]}, {p['camera']} (test scenes)",
               {k: np.asarray(v) for k, v in p["matrix"].items()}) for p in pairs.values()]
    plots.save_png(plots.cross_score_grid(panels, ncols=2, tau_score=0.4, tau_mu=0.4), out / "fig1_four_pairs.png", dpi=90)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
