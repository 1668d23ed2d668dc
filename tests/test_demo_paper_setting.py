"""The paper's setting as one demo preset (configs/demo.py:paper_setting, paper_setting_mini).

Fast: the plan of paper_setting (stage order, the trained networks' workdirs given to the right
preps, cgn-train and both g6d-train runs on the train / val scenes of prep's split rule, the
per-pair layout) and its placeholders. Slow (multi-minute: the miniature run trains two
estimators and four supervisors): paper_setting_mini end to end once, every stage left a
marker, a rerun skips everything, REPORT.md has a section per (estimator, camera) pair with its
baseline rows, and the summary table's numbers are each pair's sweep.json values.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from test_demo import _table_rows  # the report's markdown tables, read as test_demo reads them

from gsj import configlib
from gsj.demo import REPO_ROOT, pairs, plan, run_demo, stage_seconds
from gsj.errors import GsjError

pytestmark = pytest.mark.xdist_group("demo_paper_setting")   # one worker runs the mini demo once

OUT = Path("/tmp/out")
PAIRS = [(e, c) for e in ("cgn", "g6d") for c in ("kinect", "realsense")]


def _cfg(preset):
    return configlib.load_config(str(REPO_ROOT / "configs" / "demo.py") + f":{preset}")


def _stages(preset):
    return {s.name: s for s in plan(_cfg(preset), OUT)}


def _val(argv, key):
    """The value of ``--config.KEY=V`` in argv (exactly one)."""
    hits = [a.split("=", 1)[1] for a in argv if a.startswith(f"--config.{key}=")]
    assert len(hits) == 1, (key, argv)
    return hits[0]


def test_paper_setting_plan():
    st = _stages("paper_setting")
    want = ["world", "world-labels", "cgn-train", "g6d-train-vae", "g6d-train-evaluator"]
    for e, c in PAIRS:
        want += [f"{k}-{c}-{e}" for k in ("prep", "train", "eval", "sweep")]
    assert list(st) == want                                 # no filter, no detector
    assert "--config.dexnet_models=true" in st["world"].argv and "--config.num_scenes=12" in st["world"].argv
    # 12 scenes, prep's rule: test = last ceil(0.25 * 12) = 3 (9-11), val = last ceil(0.15 * 9) = 2 (7, 8)
    for name in ("cgn-train", "g6d-train-vae", "g6d-train-evaluator"):
        argv = st[name].argv
        assert _val(argv, "data.train_scenes") == "(0, 1, 2, 3, 4, 5, 6)", name
        assert _val(argv, "data.val_scenes") == "(7, 8)", name
        assert _val(argv, "data.data_root") == str(OUT / "world")
    cgn = st["cgn-train"].argv
    assert cgn[cgn.index("--workdir") + 1] == str(OUT / "cgn") and _val(cgn, "init") == "scratch"
    for net in ("vae", "evaluator"):
        argv = st[f"g6d-train-{net}"].argv
        assert argv[0] == "g6d-train" and _val(argv, "network") == net
        assert argv[argv.index("--workdir") + 1] == str(OUT / f"g6d_{net}")
        assert argv[argv.index("--config") + 1].endswith("configs/graspnet6dof_train.py:quick")
    # the estimators train on clean synthetic depth: the trainers' default data.depth, not overridden
    for spec in ("configs/cgn_train.py:quick", "configs/graspnet6dof_train.py:quick"):
        assert configlib.load_config(spec).data.depth == "clean"
    assert not any(a.startswith("--config.data.depth") for n in ("cgn-train", "g6d-train-vae") for a in st[n].argv)
    for e, c in PAIRS:
        prep, train = st[f"prep-{c}-{e}"].argv, st[f"train-{c}-{e}"].argv
        rec, wd = OUT / "records" / e / c, OUT / "supervisor" / e / c
        assert prep[prep.index("--out") + 1] == str(rec) and _val(prep, "camera") == c
        assert _val(train, "data.records_dir") == str(rec) and train[train.index("--workdir") + 1] == str(wd)
        assert st[f"eval-{c}-{e}"].argv == ["eval", "--workdir", str(wd)]
        assert st[f"sweep-{c}-{e}"].argv == ["sweep", "--workdir", str(wd)]
        if e == "cgn":
            assert prep[prep.index("--config") + 1].endswith("configs/prep_cgn.py:quick")
            assert _val(prep, "estimator.contact_graspnet.checkpoint") == str(OUT / "cgn")
            assert not any("graspnet6dof" in a for a in prep)
        else:
            assert prep[prep.index("--config") + 1].endswith("configs/prep_g6d.py:quick")
            assert _val(prep, "estimator.graspnet6dof.vae") == str(OUT / "g6d_vae")
            assert _val(prep, "estimator.graspnet6dof.evaluator") == str(OUT / "g6d_evaluator")
            assert _val(prep, "estimator.graspnet6dof.mode") == "evaluator"
            assert not any("contact_graspnet" in a for a in prep)
    # the prep configs' estimators are the ones named (the overrides exist in them)
    assert configlib.load_config("configs/prep_g6d.py:quick").estimator.name == "graspnet6dof"
    assert configlib.load_config("configs/prep_cgn.py:quick").estimator.name == "contact_graspnet"
    # the mini preset: the same stages; 3 scenes: train 0, val 1, test 2
    mini = _stages("paper_setting_mini")
    assert list(mini) == want
    assert _val(mini["g6d-train-vae"].argv, "data.train_scenes") == "(0,)"
    assert _val(mini["cgn-train"].argv, "data.val_scenes") == "(1,)"


def test_prep_g6d_config_is_prep_with_the_g6d_estimator():
    base = configlib.load_config("configs/prep.py:quick")
    g6d = configlib.load_config("configs/prep_g6d.py:quick")
    assert g6d.estimator.name == "graspnet6dof" and g6d.estimator.graspnet6dof.vae == ""
    assert {k: v for k, v in g6d.items() if k != "estimator"} == {k: v for k, v in base.items() if k != "estimator"}


def test_estimator_entries_are_checked():
    cfg = _cfg("paper_setting_mini")
    with cfg.unlocked():
        cfg.estimators = (("cgn", "configs/prep_cgn.py:tiny", ("--config.estimator.contact_graspnet.checkpoint={cgm}",)),)
    with pytest.raises(GsjError, match=r"names \{cgm\}, not a demo path"):
        plan(cfg, OUT)
    with cfg.unlocked():
        cfg.estimators = (("a", "configs/prep_cgn.py:tiny", ()), ("a", "configs/prep_g6d.py:tiny", ()))
    with pytest.raises(GsjError, match="names repeat"):
        plan(cfg, OUT)
    # a trained network named but not trained here
    with cfg.unlocked():
        cfg.estimators = (("g6d", "configs/prep_g6d.py:tiny", ("--config.estimator.graspnet6dof.vae={g6d_vae}",)),)
        cfg.g6d_train = ""
    with pytest.raises(GsjError, match=r"name \{g6d_vae\}, but g6d_train is ''"):
        plan(cfg, OUT)
    with cfg.unlocked():
        cfg.g6d_train = "configs/graspnet6dof_train.py:tiny"
    # two prep configs that split the scenes differently: the estimators would be tested on trained scenes
    with cfg.unlocked():
        cfg.estimators = (("a", "configs/prep_cgn.py:tiny", ()), ("b", "configs/prep_g6d.py:paper", ()))
    with pytest.raises(GsjError, match="split the world's scenes differently"):
        plan(cfg, OUT)


# --------------------------------------------------------------------------- the miniature run

@pytest.fixture(scope="module")
def mini_run(tmp_path_factory):
    cfg = _cfg("paper_setting_mini")
    out = tmp_path_factory.mktemp("paper_setting")
    logs = []
    text = run_demo(cfg, out, log=logs.append)
    return cfg, out, text, logs


def _pc(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _section(report: str, title: str) -> str:
    head = f"## Supervisor, {title} (held-out test scenes)"
    assert report.count(head) == 1, head
    rest = report.split(head, 1)[1]
    return rest.split("\n## ", 1)[0]


@pytest.mark.slow
def test_mini_every_stage_left_a_marker_and_a_rerun_skips_all(mini_run):
    cfg, out, text, logs = mini_run
    names = [s.name for s in plan(cfg, out)]
    assert sorted(stage_seconds(out)) == sorted(names)
    assert all(any(line.startswith(f"[{i}/{len(names)}] {n}: ") for line in logs) for i, n in enumerate(names, 1))
    for d in ("cgn", "g6d_vae", "g6d_evaluator"):
        assert (out / d / "config.json").is_file()
    assert (out / "g6d_vae" / "g6d.json").is_file() and (out / "g6d_evaluator" / "g6d.json").is_file()
    for e, c in PAIRS:
        meta = json.loads((out / "records" / e / c / "prep.json").read_text())
        assert meta["config"]["estimator"]["name"] == {"cgn": "contact_graspnet", "g6d": "graspnet6dof"}[e]
    again = []
    assert run_demo(cfg, out, log=again.append) == text
    assert sum("done before, skipped" in line for line in again) == len(names)


@pytest.mark.slow
def test_mini_report_has_every_pair_and_its_baselines(mini_run):
    cfg, out, text, _ = mini_run
    report = (out / "REPORT.md").read_text()
    assert report == text
    est = {"cgn": "contact_graspnet", "g6d": "graspnet6dof"}
    summary = _table_rows(report, "| estimator | camera | test labelled grasps |")
    assert [(r[0], r[1]) for r in summary] == [(est[e], c) for e, c in PAIRS]
    for (e, c), row in zip(PAIRS, summary):
        sec = _section(report, f"{e}, {c}")
        marker = json.loads((out / ".done" / f"train-{c}-{e}.json").read_text())
        sweep_json = out / "supervisor" / e / c / "sweep" / "sweep.json"
        if "not_run" in marker:               # a tiny estimator left no grasps to supervise: said, not crashed
            assert not sweep_json.exists() and "No supervisor for this pair" in sec
            assert row[2].startswith("no supervisor:")
            continue
        sj = json.loads(sweep_json.read_text())
        pt = sj["points"]["paper point"]
        assert int(row[2].replace(",", "")) == pt["n_eligible"]
        assert row[3] == f"{_pc(pt['confident_rate'])} -> {_pc(pt['remaining_confident_rate'])}"
        assert int(row[4].replace(",", "")) == pt["n_remaining"]
        bp = sj["baseline_filters"]["points"]["paper point"]
        best = bp["versus"]["best"]
        if best is None:
            assert row[5] == "n/a"
        else:
            ca = bp["rows"][best]["confident_after"]
            assert row[5] == f"{best}: {_pc(ca)}"
            g = bp["rows"][best]["supervisor_gain"]
            assert row[7] == ("n/a" if g["gain"] is None else
                              f"{100 * g['gain']:+.1f} [{100 * g['lo']:+.1f}, {100 * g['hi']:+.1f}]")
        auc = [bp["rows"]["supervisor"]["auc"], bp["rows"][best]["auc"] if best else None]
        assert row[6] == " vs ".join("n/a" if a is None else f"{a:.3f}" for a in auc)
        # the pair's section: the paper's rule first, every baseline row, Table I, Fig. 1
        heads = _table_rows(sec, "| operating point | tau_p |")
        assert heads[0][0] == "ours: the paper's rule (argmax)" and heads[1][0] == f"paper, {c} (argmax)"
        base = _table_rows(sec, "| filter (keeps as many as the supervisor) |")
        bpts = sj["baseline_filters"]["points"]
        want = sorted((f, p) for p in bpts for f in bpts[p]["rows"])
        got = sorted((r[0], "chosen point" if r[1].startswith("validation") else "paper point") for r in base)
        assert got == want
        assert "### Table I: dataset statistics" in sec
        assert f"(supervisor/{e}/{c}/sweep/fig1_cross_score.png)" in sec
        assert (out / "supervisor" / e / c / "sweep" / "fig1_cross_score.png").read_bytes()[:4] == b"\x89PNG"


def test_a_pair_without_grasps_is_reported_not_run(tmp_path):
    """A tiny estimator that leaves no labelled test grasp: the pair's train / eval / sweep stages are not run
    (their markers say why), REPORT.md says so in the pair's section and summary row, nothing crashes."""
    from gsj.demo import run_stage, write_report

    cfg = _cfg("paper_setting_mini")
    with cfg.unlocked():
        cfg.cameras = ("kinect",)
        cfg.estimators = cfg.estimators[:1]
    out = tmp_path
    st = {s.name: s for s in plan(cfg, out)}
    pr = pairs(cfg, out)[0]
    pr.records.mkdir(parents=True)
    (pr.records / "prep_report.json").write_text(json.dumps({"splits": {
        "train": {"eligible_at_0_4": 5}, "val": {"eligible_at_0_4": 2}, "test": {"eligible_at_0_4": 0}}}))
    (out / ".done").mkdir()
    (out / ".done" / "prep-kinect-cgn.json").write_text(json.dumps({"argv": st["prep-kinect-cgn"].argv, "seconds": 1.0}))
    logs = []
    for name in ("train-kinect-cgn", "eval-kinect-cgn", "sweep-kinect-cgn"):
        assert run_stage(out, st[name], 1, 1, log=logs.append) == 0.0   # not run: no CLI call, no workdir
        assert "5 labelled grasps (est score > 0.4) in train (a batch is 4), 2 in val and 0 in test" in \
            json.loads((out / ".done" / f"{name}.json").read_text())["not_run"]
    assert not pr.supervisor.exists() and all(": not run, no supervisor for this pair" in line for line in logs)
    text = write_report(out, cfg)
    row = _table_rows(text, "| estimator | camera | test labelled grasps |")
    assert row[0][:2] == ["contact_graspnet", "kinect"] and row[0][2].startswith("no supervisor: its estimator left 5")
    assert "No supervisor for this pair: its estimator left 5 labelled grasps" in _section(text, "cgn, kinect")
    # enough grasps: the stage runs (its skip_if says nothing)
    (pr.records / "prep_report.json").write_text(json.dumps({"splits": {
        "train": {"eligible_at_0_4": 4}, "val": {"eligible_at_0_4": 0}, "test": {"eligible_at_0_4": 1}}}))
    assert st["train-kinect-cgn"].skip_if() is None


def test_summary_row_is_the_pairs_sweep(tmp_path):
    """The summary's row of a pair, by hand from a sweep.json: the paper point's counts and rates, the best
    baseline's (not the supervisor's) confident rate, the two AUCs."""
    from gsj.demo import pairs_summary

    cfg = _cfg("paper_setting_mini")
    with cfg.unlocked():
        cfg.cameras = ("realsense",)
        cfg.estimators = cfg.estimators[1:]
    pr = pairs(cfg, tmp_path)[0]
    (pr.supervisor / "sweep").mkdir(parents=True)
    rows = {"supervisor": dict(confident_after=0.5, auc=0.75),
            "gradient-boosted trees": dict(confident_after=0.625, auc=0.8125,
                                           supervisor_gain=dict(gain=-0.125, lo=-0.2031, hi=0.0449, n_boot=2000)),
            "est score (higher threshold)": dict(confident_after=0.25, auc=0.5)}
    sj = {"points": {"paper point": dict(confident_rate=0.125, remaining_confident_rate=0.5, n_eligible=1234,
                                         n_remaining=40)},
          "baseline_filters": {"points": {"paper point": dict(rows=rows, versus=dict(best="gradient-boosted trees"))}}}
    (pr.supervisor / "sweep" / "sweep.json").write_text(json.dumps(sj))
    lines = pairs_summary(tmp_path, cfg, [pr])
    assert lines[-2] == ("| graspnet6dof | realsense | 1,234 | 12.5% -> 50.0% | 40 | gradient-boosted trees: 62.5% "
                         "| 0.750 vs 0.812 | -12.5 [-20.3, +4.5] |")
