"""The main job end to end: the documented commands run in order, resumable, then REPORT.md.

This is the one orchestrating module; it sits above the command layer (the one layer above
``gsj.cli``: it is also the ``gsj demo`` command, ``add_arguments`` / ``run`` at the end) and drives the
commands through ``gsj.cli.main`` with exactly the arguments a user would type (so the
demo exercises the README). It holds no numeric code: the report is assembled from what the
commands wrote (``sweep/sweep.json`` + ``sweep/SUMMARY.md`` of each supervisor workdir, and
the detector's ``eval/`` directory).

Resume: every finished stage writes ``OUT/.done/<stage>.json`` (argv, seconds, finished-at)
last. A stage with a marker is skipped; a stage without one is run again: ``world`` with
``--resume`` (it keeps its finished views), ``prep`` and ``train`` on their own resumable
outputs (prep keeps its per-view cache, train restores its latest checkpoint); the other
stages are cheap and are redone from scratch.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Callable

from gsj import atomic, cli, configlib
from gsj.cli.common import add_config_argument, config_from_args
from gsj.errors import GsjError, require

REPO_ROOT = configlib.REPO_ROOT
DONE = ".done"


@dataclasses.dataclass
class Stage:
    name: str
    argv: list[str]
    output: Path                 # what the stage writes (a dir)
    keep_partial: bool = False   # rerun on top of a partial output (the command resumes)
    resume_argv: tuple = ()      # extra args when rerun on a partial output
    retry_if: "Callable[[Path], str | None] | None" = None  # after a failure: why to rerun once, or None
    # before running: why there is nothing to run (the stage's marker then records it), or None
    skip_if: "Callable[[], str | None] | None" = None


@dataclasses.dataclass(frozen=True)
class Pair:
    """One (estimator, camera) dataset of the demo: its records and its supervisor workdir.

    estimator None: the single-estimator presets' layout (records/<cam>, supervisor/<cam>, stages
    prep-<cam>, ...); else the short name of a configs/demo.py ``estimators`` entry (records/<est>/<cam>,
    supervisor/<est>/<cam>, stages prep-<cam>-<est>, ...)."""
    estimator: "str | None"
    camera: str
    records: Path
    supervisor: Path
    prep: str = ""               # the prep config spec
    estimator_args: tuple = ()   # the entry's overrides, placeholders filled

    @property
    def suffix(self) -> str:
        return self.camera if self.estimator is None else f"{self.camera}-{self.estimator}"

    @property
    def title(self) -> str:
        return self.camera if self.estimator is None else f"{self.estimator}, {self.camera}"


def resolve_spec(spec: str) -> str:
    """A ``file.py[:preset]`` spec, made absolute against the repo root if not found as given."""
    path, sep, preset = str(spec).partition(":")
    return f"{configlib.resolve_config_path(path)}{sep}{preset}"


def layout(out: Path) -> dict[str, Path]:
    return dict(world=out / "world", records=out / "records", supervisor=out / "supervisor",
                rects=out / "rects", detector=out / "detector", filter=out / "filter", cgn=out / "cgn",
                g6d_vae=out / "g6d_vae", g6d_evaluator=out / "g6d_evaluator")


def _fill(arg: str, d: dict[str, Path], where: str) -> str:
    """``arg`` with each ``{name}`` of layout() replaced by that path (an estimator entry's checkpoints)."""
    import re
    for k, v in d.items():
        arg = arg.replace("{" + k + "}", str(v))
    left = re.findall(r"\{[A-Za-z_]+\}", arg)
    require(not left, f"{where}: {arg!r} names {', '.join(left)}, not a demo path (known: "
                      + ", ".join("{" + k + "}" for k in d) + ")")
    return arg


def estimator_entries(cfg) -> list[tuple]:
    """(name, prep spec, estimator overrides) of each estimator of the demo: configs/demo.py ``estimators``,
    or, when it is empty, one unnamed entry: ``prep`` (with the trained Contact-GraspNet's checkpoint
    when ``cgn_train`` is set), the single-estimator layout."""
    entries = [tuple(e) for e in (cfg.get("estimators") or ())]
    if not entries:
        cgn = ("--config.estimator.contact_graspnet.checkpoint={cgn}",) if cfg.get("cgn_train") else ()
        return [(None, cfg.prep, cgn)]
    for e in entries:
        require(len(e) == 3 and isinstance(e[0], str) and e[0] and isinstance(e[1], str),
                f"configs/demo.py estimators: {e!r} is not (name, prep config, estimator overrides)")
    names = [e[0] for e in entries]
    require(len(set(names)) == len(names), f"configs/demo.py estimators: names repeat ({names})")
    return entries


def pairs(cfg, out: Path) -> list[Pair]:
    """The demo's (estimator, camera) datasets in report order: per estimator entry, per camera."""
    d = layout(Path(out))
    res = []
    trained = {"cgn": "cgn_train", "g6d_vae": "g6d_train", "g6d_evaluator": "g6d_train"}
    for name, spec, over in estimator_entries(cfg):
        for k, key in trained.items():
            require(not any("{" + k + "}" in a for a in over) or cfg.get(key),
                    f"configs/demo.py estimators[{name}]: its overrides name {{{k}}}, but {key} is '' (that network "
                    f"is not trained by this demo): set {key} or drop the override")
        args = tuple(_fill(a, d, f"configs/demo.py estimators[{name}]") for a in over)
        for cam in cfg.cameras:
            sub = cam if name is None else f"{name}/{cam}"
            res.append(Pair(name, cam, d["records"] / sub, d["supervisor"] / sub, spec, args))
    return res


def learned(cfg) -> bool:
    """Whether the demo trains its estimators (the paper's setting) instead of the antipodal one."""
    return bool(cfg.get("cgn_train") or cfg.get("g6d_train"))


def _overridden(spec: str, overrides) -> "configlib.ConfigDict":
    over = dict(a[len("--config."):].split("=", 1) for a in overrides if a.startswith("--config."))
    return configlib.apply_overrides(configlib.load_config(resolve_spec(spec)), over, source=spec)


def held_out_scene(cfg) -> int:
    """The last scene of the demo's world: a test scene under prep's split rule (the last scenes)."""
    w = _overridden(cfg.world, cfg.world_overrides)
    return int(w.first_scene) + int(w.num_scenes) - 1


def world_splits(cfg) -> dict[str, list[int]]:
    """The demo world's scenes split by prep's rule (gsj.records.prep.split_scenes on its prep config)."""
    from gsj.records.prep import split_scenes
    w = _overridden(cfg.world, cfg.world_overrides)
    scenes = range(int(w.first_scene), int(w.first_scene) + int(w.num_scenes))
    specs = list(dict.fromkeys(e[1] for e in estimator_entries(cfg)))
    splits = [split_scenes(dict(_overridden(spec, cfg.prep_overrides)), scenes) for spec in specs]
    require(all(sp == splits[0] for sp in splits),
            f"configs/demo.py: the prep configs {specs} split the world's scenes differently ({splits}); "
            "the estimators must be trained and tested on the same scenes: give them the same split keys")
    return splits[0]


def plan(cfg, out: Path) -> list[Stage]:
    """The ordered stages of the demo for config ``cfg`` (configs/demo.py) writing under ``out``."""
    d = layout(out)
    world = d["world"]
    workers = int(cfg.get("world_workers", 1))
    stages = [Stage("world", ["world", "--config", resolve_spec(cfg.world), "--out", str(world),
                              *cfg.world_overrides, *(("--workers", str(workers)) if workers > 1 else ())],
                    world, keep_partial=True, resume_argv=("--resume",))]
    filter_args = []
    if learned(cfg):  # the paper's setting: the estimators trained on the world's train scenes (clean depth)
        sp = world_splits(cfg)
        scenes = [f"--config.data.train_scenes={tuple(sp['train'])}", f"--config.data.val_scenes={tuple(sp['val'])}"]
        stages.append(Stage("world-labels", ["world-labels", "--root", str(world), "--config",
                                             resolve_spec(cfg.world_labels)],
                            world / "collision_label", keep_partial=True, resume_argv=("--resume",)))
        if cfg.get("cgn_train"):
            cgn = d["cgn"]
            stages.append(Stage("cgn-train", ["cgn-train", "--config", resolve_spec(cfg.cgn_train), "--workdir",
                                              str(cgn), f"--config.data.data_root={world}", *scenes,
                                              *cfg.cgn_train_overrides], cgn, keep_partial=True))
            filter_args = [f"--config.contact_graspnet.checkpoint={cgn}"]
        if cfg.get("g6d_train"):
            for net in ("vae", "evaluator"):
                wd = d[f"g6d_{net}"]
                stages.append(Stage(f"g6d-train-{net}", [
                    "g6d-train", "--config", resolve_spec(cfg.g6d_train), "--workdir", str(wd),
                    f"--config.network={net}", f"--config.data.data_root={world}", *scenes,
                    *cfg.g6d_train_overrides], wd, keep_partial=True))
    for pr in pairs(cfg, out):
        rec, wd, sfx = pr.records, pr.supervisor, pr.suffix
        nothing = _nothing_to_train(cfg, rec) if pr.estimator is not None else None
        stages += [
            Stage(f"prep-{sfx}", ["prep", "--config", resolve_spec(pr.prep), f"--config.data_root={world}",
                                  f"--config.camera={pr.camera}", "--out", str(rec), *pr.estimator_args,
                                  *cfg.prep_overrides],
                  rec, keep_partial=True, retry_if=records_lost),
            Stage(f"train-{sfx}", ["train", "--config", resolve_spec(cfg.train), "--workdir", str(wd),
                                   f"--config.data.records_dir={rec}", *cfg.train_overrides],
                  wd, keep_partial=True, skip_if=nothing),
            Stage(f"eval-{sfx}", ["eval", "--workdir", str(wd)], wd / "predictions", keep_partial=True,
                  skip_if=nothing),
            Stage(f"sweep-{sfx}", ["sweep", "--workdir", str(wd), *cfg.sweep_overrides], wd / "sweep",
                  keep_partial=True, skip_if=nothing),
        ]
    if cfg.cameras and cfg.get("filter", True):  # gsj filter on one held-out view of the first camera
        cam, fdir = cfg.cameras[0], d["filter"]
        stages.append(Stage(f"filter-{cam}", [
            "filter", "--workdir", str(d["supervisor"] / cam), "--data-root", str(world), "--camera", cam,
            "--scene", str(held_out_scene(cfg)), "--view", "0",
            "--config", resolve_spec(cfg.get("filter_config", "configs/estimator.py:fast")), *filter_args,
            "--out", str(fdir / "kept.npy"), "--scores", str(fdir / "p.npz"), "--plot", str(fdir / "kept.png")], fdir))
    if cfg.detector:
        rects, det = d["rects"], d["detector"]
        stages += [
            Stage("rect-prep", ["rect-prep", "--config", resolve_spec(cfg.rects), f"--config.data_root={world}",
                                "--out", str(rects), *cfg.rects_overrides], rects),
            Stage("detector-train", ["detector-train", "--config", resolve_spec(cfg.detector_config),
                                     "--workdir", str(det), f"--config.data.records_dir={rects}",
                                     *cfg.detector_overrides], det, keep_partial=True),
            Stage("detector-eval", ["detector-eval", "--workdir", str(det)], det / "eval", keep_partial=True),
        ]
    return stages


def _nothing_to_train(cfg, records_dir: Path) -> "Callable[[], str | None]":
    """For the stages after a pair's prep: why the supervisor cannot be trained and tested on its records
    (fewer labelled grasps, est score > 0.4, in the train split than one batch, or none in test), or None;
    read from prep's prep_report.json when the stage is reached."""
    def why() -> "str | None":
        path = Path(records_dir) / "prep_report.json"
        try:
            splits = json.loads(path.read_text())["splits"]
        except (OSError, ValueError, KeyError):
            return None   # no report to judge by: the stage runs and says what is wrong
        batch = int(_overridden(cfg.train, cfg.train_overrides).batch_size)
        n = {k: int(splits.get(k, {}).get("eligible_at_0_4", 0)) for k in ("train", "val", "test")}
        if n["train"] < batch or n["test"] == 0:
            return (f"no supervisor for this pair: its estimator left {n['train']} labelled grasps (est score > 0.4) "
                    f"in train (a batch is {batch}), {n['val']} in val and {n['test']} in test ({path})")
        return None
    return why


def records_lost(records_dir: Path) -> str | None:
    """Why a failed ``gsj prep`` into ``records_dir`` is worth one rerun, or None: its records check
    found shards with fewer records than the complete per-view caches (prep.json status
    'records_lost'); the rerun rebuilds the shards from the caches."""
    from gsj.records.prep import PREP_MARKER, RECORDS_LOST
    try:
        meta = json.loads((Path(records_dir) / PREP_MARKER).read_text())
    except (OSError, ValueError):
        return None
    if meta.get("status") != RECORDS_LOST:
        return None
    lost = "; ".join(f"{k}: {v['written']} of {v['cached']} records" for k, v in meta.get("records_lost", {}).items())
    return f"the shards lost records ({lost})"


def _marker(out: Path, stage: Stage) -> Path:
    return out / DONE / f"{stage.name}.json"


def run_stage(out: Path, stage: Stage, index: int, total: int, log=print) -> float:
    """Runs one stage unless its done-marker exists; returns the seconds it took (0 if skipped)."""
    marker = _marker(out, stage)
    if marker.is_file():
        log(f"[{index}/{total}] {stage.name}: done before, skipped ({marker})")
        return 0.0
    why_not = stage.skip_if() if stage.skip_if is not None else None
    if why_not:
        atomic.write_json(marker, dict(stage=stage.name, argv=list(stage.argv), seconds=0.0, not_run=why_not,
                                       finished=time.strftime("%Y-%m-%dT%H:%M:%S%z")))
        log(f"[{index}/{total}] {stage.name}: not run, {why_not}")
        return 0.0
    argv = list(stage.argv)
    if stage.output.exists():
        if stage.keep_partial:
            argv += list(stage.resume_argv)
        else:
            shutil.rmtree(stage.output)
    log(f"[{index}/{total}] {stage.name}: gsj {' '.join(argv)}")
    t0 = time.perf_counter()
    rc = _run_cli(cli.main, argv)
    why = stage.retry_if(stage.output) if rc != 0 and stage.retry_if is not None else None
    if why:
        log(f"[{index}/{total}] {stage.name}: {why}; retrying the stage once (finished work is kept)")
        rc = _run_cli(cli.main, argv)
    seconds = time.perf_counter() - t0
    if rc != 0:
        raise GsjError(f"demo stage {stage.name!r} failed (exit {rc}): gsj {' '.join(argv)}; fix the cause "
                       f"above and run the demo again (finished stages are kept)")
    atomic.write_json(marker, dict(stage=stage.name, argv=argv, seconds=round(seconds, 2),
                                   finished=time.strftime("%Y-%m-%dT%H:%M:%S%z")))
    log(f"[{index}/{total}] {stage.name}: finished in {seconds:.1f} s")
    return seconds


def _run_cli(cli_main, argv: list[str]) -> int:
    try:
        return cli_main(argv)
    except SystemExit as e:  # argparse exits on a bad command line
        return e.code if isinstance(e.code, int) else 2


def stage_seconds(out: Path, order: list[str] | None = None) -> dict[str, float]:
    """Seconds per finished stage, from the done-markers (in ``order`` when given)."""
    res = {}
    markers = sorted((out / DONE).glob("*.json"))
    if order is not None:
        rank = {n: i for i, n in enumerate(order)}
        markers.sort(key=lambda m: rank.get(m.stem, len(rank)))
    for m in markers:
        try:
            res[m.stem] = float(json.loads(m.read_text())["seconds"])
        except (ValueError, KeyError) as e:
            raise GsjError(f"{m}: not a demo stage marker ({e}); delete it to redo that stage") from e
    return res


# ----------------------------------------------------------------------------- report

def _read_json(path: Path, what: str) -> dict:
    require(path.is_file(), f"{path} is missing: the {what} stage did not write it; delete "
                            f"{path.parent.parent / DONE} markers of that stage and run the demo again")
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise GsjError(f"{path}: not valid JSON ({e})") from e


def _pct(x) -> str:
    return "n/a" if x is None else f"{100.0 * float(x):.1f}%"


def supervisor_summary(sweep_json: dict) -> dict:
    """Headline numbers of one camera from its sweep.json: rates before/after filtering, lift, kept, Table II."""
    out = {}
    for name, pt in sweep_json.get("points", {}).items():
        # as gsj sweep computed them (gsj/eval/reports.py documents the keys)
        out[name] = dict(before=pt.get("confident_rate"), after=pt.get("remaining_confident_rate"),
                         lift=pt.get("lift"), kept=pt.get("kept_confident_fraction"),
                         tau_p=pt.get("tau_p"), n_eligible=pt.get("n_eligible"), n_remaining=pt.get("n_remaining"),
                         precision=pt.get("precision_confident"), recall=pt.get("recall_confident"),
                         f1=pt.get("f1_confident"), accuracy=pt.get("accuracy"))
    return out


def paper_row(camera: str) -> dict | None:
    """The paper's argmax figures of ``camera`` (seeds/000 Tables I-III) in ``supervisor_summary``'s keys."""
    from gsj.eval.tables import PAPER
    if camera not in PAPER["table3"]:
        return None
    n_e, _, before = PAPER["table1"][camera]["test"]
    n_r, _, after = PAPER["table3"][camera]
    acc, prec, rec, f1 = PAPER["table2"][camera]["confident"]
    return dict(before=before / 100, after=after / 100, lift=after / before, kept=rec, tau_p=0.5, n_eligible=n_e,
                n_remaining=n_r, precision=prec, recall=rec, f1=f1, accuracy=acc)


def _num(x, digits: int = 2) -> str:
    return "n/a" if x is None else f"{float(x):.{digits}f}"


HEADLINE_HEADER = ["| operating point | tau_p | labelled | confident before | remaining | confident after | lift "
                   "| kept confident | confident P / R / F1 | accuracy |", "|---|---|---|---|---|---|---|---|---|---|"]


def headline_row(label: str, s: dict, tau: str) -> str:
    lift = "n/a" if s["lift"] is None else f"{s['lift']:.2f}x"
    def pct(x):
        return "n/a" if x is None else f"{100.0 * float(x):.2f}%"
    return (f"| {label} | {tau} | {s['n_eligible']:,} | {pct(s['before'])} | {s['n_remaining']:,} | "
            f"{pct(s['after'])} | {lift} | {pct(s['kept'])} | {_num(s['precision'])} / {_num(s['recall'])} / "
            f"{_num(s['f1'])} | {_num(s['accuracy'])} |")


def supervisor_section(cam: str, sj: dict, train_seed: int | None, seeds_measured: bool = True,
                       excerpt: bool = False) -> list[str]:
    """REPORT.md lines of one camera: the paper's rule, the validation-chosen point, the baselines, AP,
    calibration. seeds_measured: whether experiments/supervisor-seeds/seeds.py's mean +- std covers this
    run's setting (the antipodal records; not the trained Contact-GraspNet's). excerpt (the README's
    block): the paper's row once, and of the baselines only the line saying what the supervisor adds."""
    summ = supervisor_summary(sj)
    paper = paper_row(cam)
    seed = "unknown" if train_seed is None else str(train_seed)
    spread = ("Mean +- std over 3 training seeds (this config, 8 epochs) is in benchmarks/RESULTS.md "
              "(`experiments/supervisor-seeds/seeds.py`)." if seeds_measured else
              "No spread over seeds was measured for this setting (a trained estimator's records).")
    lines = [f"Test scenes, reported once; these figures come from one training run (seed {seed}). {spread}", ""]
    lines += HEADLINE_HEADER
    pname = f"paper, {cam} (argmax)"
    if "paper point" in summ:
        lines.append(headline_row("ours: the paper's rule (argmax)", summ["paper point"], "0.5"))
        if paper:
            lines.append(headline_row(pname, paper, "0.5"))
    chosen = sj.get("chosen") or None
    if "chosen point" in summ and chosen:
        lines.append(headline_row("ours: validation-chosen", summ["chosen point"],
                                  f"{chosen['tau_p']:g} (chosen on {chosen['split']})"))
        if paper and not excerpt:
            lines.append(headline_row(pname, paper, "0.5"))
    lines.append("")
    if excerpt:
        from gsj.eval.tables import baseline_verdict
        bf = sj.get("baseline_filters")
        lines += [" ".join(baseline_verdict(bf)), ""] if bf else []
    else:
        lines += baseline_lines(sj)
    if chosen:
        lines += [f"The validation-chosen tau_p maximises the confident rate after filtering on the validation "
                  f"scenes with recall(confident) >= {chosen['min_recall_confident']:g}; test was not looked at.", ""]
    else:
        lines += ["No validation-chosen point (no validation predictions, or no tau_p meets the recall).", ""]
    ap = sj.get("ap")
    if ap:
        lines += [f"GraspNet AP on the test views ({ap['num_views']} views, graspnetAPI's protocol: <= "
                  f"{ap['per_object']} grasps per object, top {ap['top_k']} per view, mu ladder), %:", "",
                  "| ranking | grasps | AP | AP0.4 | AP0.8 |", "|---|---|---|---|---|"]
        # sweep.json is written with sorted keys: the estimator first, then the re-ranking, then the filters
        order = sorted(ap["rankings"], key=lambda k: ({"estimator": 0, "re-ranked": 1}.get(k, 2), "val" in k, k))
        for name in order:
            r = ap["rankings"][name]
            lines.append(f"| {name} | {r['n_grasps']:,} | {100 * r['ap']:.2f} | {100 * r['ap_mu']['0.4']:.2f} | "
                         f"{100 * r['ap_mu']['0.8']:.2f} |")
        lines.append("")
    cal = sj.get("calibration")
    if cal and cal.get("ece") is not None:
        lines += [f"Calibration of p(overconfident) on test: ECE {cal['ece']:.3f} over {cal['n']:,} labelled grasps "
                  "(reliability.png).", ""]
    return lines


BASELINE_HEADER = ["| filter (keeps as many as the supervisor) | operating point | kept | confident after | lift "
                   "| kept confident | AUC (overconfident) |", "|---|---|---|---|---|---|---|"]


def baseline_lines(sj: dict) -> list[str]:
    """REPORT.md lines of the simpler filters at the supervisor's kept count (sweep.json "baseline_filters",
    as gsj sweep computed them: gsj/eval/baselines.py), the paper's rule first, and what the supervisor adds."""
    from gsj.eval.tables import POINT_LABELS, baseline_verdict, filter_order, point_order
    bf = sj.get("baseline_filters")
    if not bf:
        return ["No baseline rows: this sweep predates them (rerun gsj eval for train.npz, then gsj sweep).", ""]

    def pct(x):
        return "n/a" if x is None else f"{100.0 * float(x):.1f}%"

    def times(x):
        return "n/a" if x is None else f"{float(x):.2f}x"

    lines = ["Does the supervisor earn its cost over simpler filters? Each keeps the supervisor's number of the "
             "labelled test grasps (its lowest-risk ones):", ""] + BASELINE_HEADER
    order = point_order(bf["points"])
    for name in order:
        pt = bf["points"][name]
        for fname in filter_order(pt["rows"]):
            r = pt["rows"][fname]
            lines.append(f"| {fname} | {POINT_LABELS.get(name, name)}, p > {pt['tau_p']:g} | {r['kept']:,} of "
                         f"{r['n_labelled']:,} | {pct(r['confident_after'])} | {times(r['lift'])} | "
                         f"{pct(r['kept_confident'])} | {_num(r['auc'], 3)} |")
    lines.append("")
    feats = ", ".join(bf["features"]) if bf["features"] else "none"
    lines += [f"Classifiers on the grasp's own numbers ({feats}): fitted on the train scenes, hyper-parameters "
              f"chosen on the validation scenes by AUC (seed {bf['seed']})."
              + (" " + "; ".join(bf["notes"]) + "." if bf["notes"] else ""), ""]
    lines += [" ".join(baseline_verdict(bf)), ""]
    return lines


def _train_seed(workdir: Path) -> int | None:
    try:
        return int(json.loads((workdir / "config.json").read_text())["seed"])
    except (OSError, ValueError, KeyError):
        return None


def filter_section(out: Path, cfg) -> list[str]:
    """REPORT.md lines of the filter stage: its command, what it kept, its p beside gsj eval's, the overlay."""
    import numpy as np

    cam, fdir = cfg.cameras[0], layout(out)["filter"]
    argv = _read_json(out / DONE / f"filter-{cam}.json", f"filter-{cam}")["argv"]
    path = fdir / "p.npz"
    require(path.is_file(), f"{path} is missing: the filter-{cam} stage did not write it; delete "
                            f"{out / DONE / f'filter-{cam}.json'} and run the demo again")
    with np.load(path, allow_pickle=False) as z:
        p, kept, g, tau = z["p_overconfident"], z["kept"], z["grasp"], float(z["tau_p"])
    scene, view = int(argv[argv.index("--scene") + 1]), int(argv[argv.index("--view") + 1])
    lines = [f"## gsj filter on a held-out view ({cam}, scene {scene}, view {view})", "",
             "The supervisor on a view as a robot has it (the depth image, K and the label image for the "
             "estimator; no poses, meshes or ground truth):", "", "```", "gsj " + " ".join(argv), "```", "",
             f"{len(g)} grasps, {int((~np.isnan(p)).sum())} supervised, {int(kept.sum())} kept "
             f"(p_overconfident <= {tau:g}), {int((~np.isnan(p)).sum() - kept.sum())} rejected."]
    preds = layout(out)["supervisor"] / cam / "predictions" / "test.npz"
    if preds.is_file():
        with np.load(preds, allow_pickle=False) as z:
            sel = (z["scene"] == scene) & (z["view"] == view)
            pe, ge = z["p_overconfident"][sel], z["grasp"][sel] if "grasp" in z.files else None
        rows = np.flatnonzero(~np.isnan(p))
        if ge is not None and len(ge) == len(rows) and np.array_equal(ge, g[rows]):
            diff = float(np.abs(p[rows] - pe).max()) if len(rows) else 0.0
            lines.append(f"Its p and gsj eval's p of the same {len(rows)} records of this view differ by at most "
                         f"{diff:.1e} (the crops and the network are gsj prep's and gsj eval's own code).")
        else:
            lines.append("gsj eval's test predictions hold other grasps for this view: no comparison.")
    lines += ["", f"![filter overlay: kept green, rejected red]({(fdir / 'kept.png').relative_to(out)})", ""]
    return lines


def not_run(out: Path, pr: Pair) -> "str | None":
    """Why the pair's supervisor stages did not run (their marker's not_run), or None."""
    m = out / DONE / f"train-{pr.suffix}.json"
    try:
        return json.loads(m.read_text()).get("not_run")
    except (OSError, ValueError):
        return None


def _estimator_name(pr: Pair) -> str:
    """The estimator a pair's records came from (its prep.json config), else its prep config's."""
    try:
        return str(json.loads((pr.records / "prep.json").read_text())["config"]["estimator"]["name"])
    except (OSError, ValueError, KeyError, TypeError):
        return str(configlib.load_config(resolve_spec(pr.prep)).estimator.name)


def pair_intro(out: Path, pr: Pair) -> list[str]:
    """The line of a pair's section saying whose grasps these are and how they were made."""
    argv = _read_json(out / DONE / f"prep-{pr.suffix}.json", f"prep-{pr.suffix}")["argv"]
    name = _estimator_name(pr)
    paper = ("seed 000's Contact-GraspNet dataset of this camera" if name == "contact_graspnet" else
             "seed 000's Contact-GraspNet dataset of this camera: the paper trains its supervisor on the two "
             "Contact-GraspNet datasets only (its 6-DOF GraspNet datasets appear in Fig. 1 c-d alone)")
    return [f"The {name} estimator's grasps on the {pr.camera}'s (noisy) sensor depth, labelled on the "
            f"ground-truth scene: `gsj {' '.join(argv)}`. The paper's rows beside ours are {paper}.", ""]


SUMMARY_HEADER = ["| estimator | camera | test labelled grasps | confident before -> after (paper's rule) | kept "
                  "| best baseline at the same kept count: confident after | AUC (overconfident): supervisor vs "
                  "best baseline | supervisor - best baseline, points [95% over test views] |",
                  "|---|---|---|---|---|---|---|---|"]


def pairs_summary(out: Path, cfg, prs: list[Pair]) -> list[str]:
    """REPORT.md's summary of a multi-estimator run: one row per (estimator, camera) pair at the paper's rule
    (argmax), from each pair's sweep.json (its points and baseline_filters, as gsj sweep computed them)."""
    lines = ["## Summary: one row per (estimator, camera) pair", "",
             "Held-out test scenes, the paper's rule (argmax, tau_p = 0.5); each baseline keeps as many labelled "
             "test grasps as the supervisor (the sections below have every row).", ""] + SUMMARY_HEADER
    from gsj.eval.tables import gain_text
    for pr in prs:
        head = f"| {_estimator_name(pr)} | {pr.camera} |"
        why = not_run(out, pr)
        sweep_json = pr.supervisor / "sweep" / "sweep.json"
        if why or not sweep_json.is_file():
            lines.append(head + " no supervisor: " + (why or f"{sweep_json} missing").removeprefix(
                "no supervisor for this pair: ") + " | | | | | |")
            continue
        sj = _read_json(sweep_json, f"sweep-{pr.suffix}")
        pt = supervisor_summary(sj).get("paper point")
        if pt is None:
            lines.append(head + " no paper point in sweep.json | | | | | |")
            continue
        best_txt, auc_txt, gain_txt = "n/a", "n/a", "n/a"
        bp = (sj.get("baseline_filters") or {}).get("points", {}).get("paper point")
        if bp:
            s, best = bp["rows"].get("supervisor", {}), bp["versus"]["best"]
            b = bp["rows"][best] if best is not None else None
            if b is not None:
                best_txt = f"{best}: {_pct(b['confident_after'])}"
                gain_txt = gain_text(b.get("supervisor_gain")) or "n/a"
            auc_txt = f"{_num(s.get('auc'), 3)} vs {_num(b['auc'] if b else None, 3)}"
        lines.append(f"{head} {pt['n_eligible']:,} | {_pct(pt['before'])} -> {_pct(pt['after'])} | "
                     f"{pt['n_remaining']:,} | {best_txt} | {auc_txt} | {gain_txt} |")
    return lines + [""]


def write_report(out: Path, cfg) -> str:
    """Builds OUT/REPORT.md from the stages' outputs; returns its text."""
    d = layout(out)
    secs = stage_seconds(out, [s.name for s in plan(cfg, out)])
    lines = ["# gsj demo report", "",
             "Everything below was computed by this run on generated data (no downloads); "
             "the paper's numbers are printed beside ours where the tables have them.", ""]
    lines += ["## Stages", "", "| stage | seconds |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in secs.items()]
    lines += [f"| total | {sum(secs.values()):.1f} |", ""]
    prs = pairs(cfg, out)
    named = [pr for pr in prs if pr.estimator is not None]
    if named:
        lines += pairs_summary(out, cfg, named)
    for pr in prs:
        sweep_dir = pr.supervisor / "sweep"
        lines += [f"## Supervisor, {pr.title} (held-out test scenes)", ""]
        if pr.estimator is not None:
            lines += pair_intro(out, pr)
            why = not_run(out, pr)
            if why:
                lines += [f"No supervisor for this pair: {why.removeprefix('no supervisor for this pair: ')}.", ""]
                continue
        sj = _read_json(sweep_dir / "sweep.json", f"sweep-{pr.suffix}")
        lines += supervisor_section(pr.camera, sj, _train_seed(pr.supervisor), seeds_measured=not learned(cfg))
        if pr.estimator is not None and (sweep_dir / "fig1_cross_score.png").is_file():
            lines += [f"Fig. 1 of this pair (est score x ground-truth score of the labelled test grasps): "
                      f"[{(sweep_dir / 'fig1_cross_score.png').relative_to(out)}]"
                      f"({(sweep_dir / 'fig1_cross_score.png').relative_to(out)}).", ""]
        summary_md = sweep_dir / "SUMMARY.md"
        if summary_md.is_file():
            lines += [summary_md.read_text().replace("\n# ", "\n### ").replace("# ", "### ", 1), ""]
        pngs = sorted(p.relative_to(out) for p in sweep_dir.glob("*.png"))
        lines += [f"![{p.stem}]({p})" for p in pngs] + [""]
    if cfg.cameras and cfg.get("filter", True):
        lines += filter_section(out, cfg)
    if cfg.detector:
        ev = d["detector"] / "eval"
        lines += ["## Rectangle detector (held-out images)", ""]
        mds = sorted(ev.glob("*.md"))
        require(mds, f"{ev} holds no tables (*.md): the detector-eval stage did not write them")
        for md in mds:
            lines += [md.read_text().replace("\n# ", "\n### ").replace("# ", "### ", 1), ""]
        pngs = sorted(p.relative_to(out) for p in ev.glob("*.png"))
        lines += [f"![{p.stem}]({p})" for p in pngs] + [""]
    text = "\n".join(lines)
    atomic.write_text(out / "REPORT.md", text)
    return text


JAX_CACHE = ".jax_cache"


class _CompilationCache:
    """JAX's persistent compilation cache in OUT/.jax_cache while the demo runs (the stages run in this
    process): a stage that compiles what an earlier one did (the second camera's train step, its eval
    and sweep programs) loads the executable instead of compiling it again: the same program, so the
    same numbers. A cache the user configured (JAX_COMPILATION_CACHE_DIR, jax_compilation_cache_dir)
    is kept; on exit the process's JAX settings are as before."""

    def __init__(self, out: Path):
        self.path = str((Path(out) / JAX_CACHE).absolute())
        self.set_env = self.set_config = False

    def __enter__(self):
        import os
        if "jax" in sys.modules:  # imported already (e.g. a test process): set for this run
            import jax
            if not jax.config.jax_compilation_cache_dir:
                jax.config.update("jax_compilation_cache_dir", self.path)
                self.set_config = True
        elif "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # read when the first stage imports JAX
            os.environ["JAX_COMPILATION_CACHE_DIR"] = self.path
            self.set_env = True
        return self

    def __exit__(self, *exc):
        import os
        if self.set_env:
            os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
        if (self.set_env or self.set_config) and "jax" in sys.modules:
            import jax
            from jax.experimental.compilation_cache import compilation_cache
            jax.config.update("jax_compilation_cache_dir", None)
            compilation_cache.reset_cache()  # the next compile reads the (restored) setting again
        return False


def run_demo(cfg, out, log=print) -> str:
    """Runs every stage (skipping finished ones), writes OUT/REPORT.md and returns its text."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stages = plan(cfg, out)
    t0 = time.perf_counter()
    with _CompilationCache(out):
        for i, st in enumerate(stages, 1):
            run_stage(out, st, i, len(stages), log=log)
    text = write_report(out, cfg)
    log(f"demo: finished in {time.perf_counter() - t0:.1f} s this run; report: {out / 'REPORT.md'}")
    return text


# ----------------------------------------------------------------------------- the README's block

README_BEGIN, README_END = "<!-- demo -->", "<!-- demo:end -->"


def _git_commit() -> str:
    """The short commit of the checkout the demo ran from ('+' if it had uncommitted changes), or 'unknown'."""
    import subprocess
    try:
        head = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head + ("+uncommitted changes" if dirty else "")) if head else "unknown"


def readme_block(out: Path, cfg, *, commit: str, when: str, machine: str) -> str:
    """The README's demo block: what ``make demo`` runs and an excerpt of this run's REPORT.md, every
    figure from this run's outputs (the same functions that write REPORT.md)."""
    d = layout(out)
    secs = stage_seconds(out, [s.name for s in plan(cfg, out)])
    lines = [README_BEGIN, "### What `make demo` prints", "",
             "`make demo` runs `gsj demo --out runs/demo --readme README.md`: world -> prep -> train -> eval -> sweep "
             "per camera, then filter, rect-prep, detector-train, detector-eval; it writes `runs/demo/REPORT.md` and "
             "this block (stages, resuming and the report's columns: [docs/demo.md](docs/demo.md)).", "",
             f"Written by `make demo` itself from one run: commit {commit}, {when}, {machine}; the pipeline "
             f"{sum(secs.values()):.0f} s (" + ", ".join(f"{k} {v:.0f} s" for k, v in secs.items() if k.startswith(
                 ("world", "prep", "train"))) + "; every stage in REPORT.md's Stages table). An excerpt:", "", "```"]
    for pr in pairs(cfg, out):
        lines += [f"## Supervisor, {pr.title} (held-out test scenes)"]
        why = not_run(out, pr) if pr.estimator is not None else None
        if why:
            lines += [f"No supervisor for this pair: {why.removeprefix('no supervisor for this pair: ')}."]
            continue
        sj = _read_json(pr.supervisor / "sweep" / "sweep.json", f"sweep-{pr.suffix}")
        lines += [line for line in supervisor_section(pr.camera, sj, _train_seed(pr.supervisor),
                                                      seeds_measured=not learned(cfg), excerpt=True) if line]
    if cfg.cameras and cfg.get("filter", True):
        lines += [line for line in filter_section(out, cfg) if line and not line.startswith("![")]
    if cfg.detector:
        table = d["detector"] / "eval" / "table_settings.md"
        if table.is_file():
            lines += ["## Rectangle detector (held-out images)"]
            lines += [line for line in table.read_text().splitlines() if line.startswith("|")]
    lines += ["```", README_END]
    return "\n".join(lines)


def check_readme(readme: Path) -> str:
    """The README's text, checked to hold one block to rewrite (GsjError otherwise)."""
    require(readme.is_file(), f"--readme {readme}: no such file")
    text = readme.read_text()
    require(text.count(README_BEGIN) == 1 and text.count(README_END) == 1,
            f"--readme {readme}: needs exactly one {README_BEGIN} and one {README_END} line (the block to rewrite)")
    return text


def write_readme_block(readme: Path, block: str) -> None:
    """Replaces the text between README_BEGIN and README_END (markers included) of ``readme``, atomically."""
    text = check_readme(Path(readme))
    a, b = text.index(README_BEGIN), text.index(README_END) + len(README_END)
    atomic.write_text(readme, text[:a] + block + text[b:])


# ------------------------------------------------------------------ the `gsj demo` command

def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser, str(REPO_ROOT / "configs" / "demo.py") + ":default")
    parser.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    parser.add_argument("--readme", help="also rewrite this README's demo block (between <!-- demo --> and "
                                         "<!-- demo:end -->) with this run's figures (make demo: README.md)")


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.readme:   # checked before the run, rewritten after it
        check_readme(Path(args.readme))
    import os
    load0 = os.getloadavg()[0]
    text = run_demo(cfg, args.out)
    if args.readme:
        machine = (f"{os.cpu_count()} CPU cores, load average {load0:.1f} at the start and "
                   f"{os.getloadavg()[0]:.1f} at the end")
        write_readme_block(Path(args.readme), readme_block(Path(args.out), cfg, commit=_git_commit(),
                                                           when=time.strftime("%Y-%m-%d"), machine=machine))
    print()
    print(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use `gsj demo`")
