"""The supervisor's headline figures as mean +- std over training seeds, both cameras (the demo's world).

    .venv/bin/python experiments/supervisor-seeds/seeds.py [--out runs/seeds] [--seeds 0,1,2] [--cameras kinect,realsense]
    .venv/bin/python experiments/supervisor-seeds/seeds.py --out runs/seeds --summarize-only   # tables from finished runs

It runs the documented commands (through ``gsj.cli.main``, as ``gsj demo`` does) with the
settings of ``configs/demo.py`` (default preset): ``gsj world`` once, ``gsj prep`` per camera,
then per camera and seed ``gsj train --config.seed=S``, ``gsj eval`` (train + val + test) and
``gsj sweep``. Only the training seed changes between runs (initial weights, shuffling); the
world and records are shared. Every finished step leaves OUT/.done/<step>.json, so a rerun
skips it (``--world DIR`` / ``--records DIR`` reuse a world or records written elsewhere).

Per camera it prints and writes (OUT/seeds.md, OUT/seeds.json) mean +- std (sample std,
ddof 1) over the seeds of: the lift of the confident rate and the kept confident fraction at
the paper's rule (argmax, tau_p 0.5) and at the validation-chosen tau_p, Table II's confident
F1 and accuracy at both, GraspNet AP (%) of the estimator's ranking, the re-ranking
est x (1 - p) and the two filters, the ECE of p, and the baselines of ``gsj sweep`` (the confident
rate after of each simpler filter keeping the seed's supervisor's number of grasps, and every
filter's ROC AUC); all on the test scenes. The last line of
stdout is one JSON line (``{"benchmark": "seeds", "figures": {...}}``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def figures_of(sj: dict) -> dict[str, float | None]:
    """The headline figures of one sweep.json (gsj/eval/reports.py documents its keys)."""
    out = {}
    for key, name in (("paper point", "argmax"), ("chosen point", "val-chosen")):
        pt = sj["points"].get(key)
        if pt is None:
            continue
        out[f"{name}: lift"] = pt["lift"]
        out[f"{name}: kept confident"] = pt["kept_confident_fraction"]
        out[f"{name}: confident after"] = pt["remaining_confident_rate"]
        out[f"{name}: confident F1"] = pt["f1_confident"]
        out[f"{name}: confident precision"] = pt["precision_confident"]
        out[f"{name}: confident recall"] = pt["recall_confident"]
        out[f"{name}: overconfident F1"] = pt["f1_overconfident"]
        out[f"{name}: accuracy"] = pt["accuracy"]
    if sj.get("chosen"):
        out["val-chosen: tau_p"] = sj["chosen"]["tau_p"]
    out["confident before"] = sj["points"]["paper point"]["confident_rate"]
    for name, r in sj.get("ap", {}).get("rankings", {}).items():
        label = name.split(",")[0].replace("(", "").strip() if name.startswith("filtered") else name
        out[f"AP %: {label}"] = 100 * r["ap"]
        out[f"AP0.4 %: {label}"] = 100 * r["ap_mu"]["0.4"]
        out[f"AP0.8 %: {label}"] = 100 * r["ap_mu"]["0.8"]
    cal = sj.get("calibration") or {}
    out["ECE"] = cal.get("ece")
    # the simpler filters at the supervisor's kept count (gsj sweep's baseline_filters; absent in older sweeps)
    bf = sj.get("baseline_filters") or {}
    for key, name in (("paper point", "argmax"), ("chosen point", "val-chosen")):
        for f, r in (bf.get("points", {}).get(key) or {}).get("rows", {}).items():
            if f != "supervisor":
                out[f"{name}: confident after, {f} (same kept)"] = r["confident_after"]
    for f, a in bf.get("auc", {}).items():
        out[f"AUC: {f}"] = a
    for kind, per in (bf.get("auc_by_failure") or {}).items():   # absent in older sweeps
        for f, a in per.items():
            out[f"AUC, {kind}: {f}"] = a
    return out


def mean_std(values: list) -> tuple[float, float, int]:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return float("nan"), float("nan"), 0
    return statistics.fmean(vals), (statistics.stdev(vals) if len(vals) > 1 else float("nan")), len(vals)


def summarize(out: Path, cameras: list[str], seeds: list[int]) -> dict:
    per = {}
    for cam in cameras:
        runs = {}
        for s in seeds:
            p = out / "supervisor" / cam / f"seed_{s}" / "sweep" / "sweep.json"
            if p.is_file():
                runs[s] = figures_of(json.loads(p.read_text()))
        keys = list(dict.fromkeys(k for r in runs.values() for k in r))
        per[cam] = dict(seeds=sorted(runs), per_seed=runs,
                        stats={k: mean_std([r.get(k) for r in runs.values()]) for k in keys})
    return per


def markdown(per: dict) -> str:
    lines = []
    for cam, res in per.items():
        extra = f"; train overrides {' '.join(res['train_overrides'])}" if res.get("train_overrides") else ""
        lines += [f"#### {cam} ({len(res['seeds'])} seeds: {', '.join(map(str, res['seeds']))}{extra})", "",
                  "| figure (test scenes) | mean +- std | per seed |", "|---|---|---|"]
        for k, (m, sd, n) in res["stats"].items():
            pct = k.startswith(("argmax: kept", "val-chosen: kept", "argmax: confident after",
                                "val-chosen: confident after", "confident before"))
            scale, unit = (100.0, " %") if pct else (1.0, "")
            digits = 3 if k in ("ECE",) or k.startswith("AUC") or k.endswith(("F1", "accuracy")) else 2
            fmt = (lambda v: f"{scale * v:.{digits}f}")  # noqa: E731
            vals = [res["per_seed"][s].get(k) for s in res["seeds"]]
            cell = " / ".join("n/a" if v is None else fmt(v) for v in vals)
            ms = "n/a" if n == 0 else (f"{fmt(m)} +- {fmt(sd)}" if sd == sd else fmt(m)) + unit
            lines.append(f"| {k} | {ms} | {cell} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(REPO / "runs" / "seeds"))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--cameras", default="kinect,realsense")
    ap.add_argument("--world", default=None, help="an existing world (default: OUT/world, generated)")
    ap.add_argument("--records", default=None, help="a directory holding <camera>/ records (default: OUT/records)")
    ap.add_argument("--demo-config", default=str(REPO / "configs" / "demo.py") + ":default")
    ap.add_argument("--summarize-only", action="store_true", help="only the tables, from finished runs")
    ap.add_argument("--no-prep", action="store_true", help="the --records DIR is a finished gsj prep: do not rerun it")
    ap.add_argument("--train-override", action="append", default=[],
                    help="an extra --config.key=value for gsj train (repeatable; recorded in seeds.json)")
    args = ap.parse_args(argv)

    from gsj import configlib
    from gsj.demo import Stage, resolve_spec, run_stage

    out = Path(args.out)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    cameras = [c.strip() for c in args.cameras.split(",") if c.strip()]
    cfg = configlib.load_config(args.demo_config)
    t0 = time.perf_counter()
    if not args.summarize_only:
        out.mkdir(parents=True, exist_ok=True)
        world = Path(args.world) if args.world else out / "world"
        records = Path(args.records) if args.records else out / "records"
        stages = []
        if not args.world:
            stages.append(Stage("world", ["world", "--config", resolve_spec(cfg.world), "--out", str(world),
                                          *cfg.world_overrides], world, keep_partial=True, resume_argv=("--resume",)))
        for cam in cameras:
            rec = records / cam
            if not args.no_prep:
                stages.append(Stage(f"prep-{cam}", ["prep", "--config", resolve_spec(cfg.prep),
                                                    f"--config.data_root={world}", f"--config.camera={cam}",
                                                    "--out", str(rec), "--no-progress", *cfg.prep_overrides],
                                    rec, keep_partial=True))
            for s in seeds:
                wd = out / "supervisor" / cam / f"seed_{s}"
                stages += [
                    Stage(f"train-{cam}-seed{s}", ["train", "--config", resolve_spec(cfg.train), "--workdir", str(wd),
                                                  f"--config.data.records_dir={rec}", f"--config.seed={s}",
                                                  "--config.progress=false",
                                                  f"--config.compilation_cache_dir={out / 'jax_cache'}",
                                                  *cfg.train_overrides, *args.train_override], wd, keep_partial=True),
                    Stage(f"eval-{cam}-seed{s}", ["eval", "--workdir", str(wd), "--no-progress"], wd / "predictions",
                          keep_partial=True),
                    Stage(f"sweep-{cam}-seed{s}", ["sweep", "--workdir", str(wd), *cfg.sweep_overrides], wd / "sweep",
                          keep_partial=True),
                ]
        for i, st in enumerate(stages, 1):
            run_stage(out, st, i, len(stages))
    per = summarize(out, cameras, seeds)
    for cam in per:
        per[cam]["train_overrides"] = list(cfg.train_overrides) + list(args.train_override)
    md = markdown(per)
    print(md)
    if not args.summarize_only or out.is_dir():
        (out / "seeds.md").write_text(md)
        (out / "seeds.json").write_text(json.dumps(per, indent=1, default=float))
    print(json.dumps({"benchmark": "seeds", "seconds": round(time.perf_counter() - t0, 1),
                      "figures": {cam: {k: {"mean": m, "std": sd, "n": n} for k, (m, sd, n) in r["stats"].items()}
                                  for cam, r in per.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
