"""gsj eval / gsj sweep: predictions from fixed-size padded batches, the predictions file, the sweep dir."""

import json
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gsj import configlib
from gsj.cli import main
from gsj.errors import GsjError
from gsj.eval import predict, sweep

TRACES = {"n": 0}


@jax.jit
def fake_model(points, valid):
    """A stand-in supervisor: p = sigmoid(60 * mean approach coordinate of the valid rows' points)."""
    TRACES["n"] += 1
    return jax.nn.sigmoid(60.0 * points[..., 0].mean(-1)) * valid


SHAPES = set()


def fake_apply(batch):
    SHAPES.add(tuple(np.shape(batch["points"])))
    return np.asarray(fake_model(jnp.asarray(batch["points"]), jnp.asarray(batch["valid"])))


def synthetic_batches(n, batch_size, seed=0):
    rng = np.random.default_rng(seed)
    for start in range(0, n, batch_size):
        m = min(batch_size, n - start)
        valid = np.arange(batch_size) < m
        idx = start + np.arange(batch_size)
        yield dict(points=rng.normal(size=(batch_size, 5, 3)).astype(np.float32), valid=valid,
                   est_score=(idx % 10 / 10).astype(np.float32), min_friction=np.full(batch_size, 0.3, np.float32),
                   min_friction_ladder=np.full(batch_size, 0.4, np.float32), collision=idx % 7 == 0,
                   empty=np.zeros(batch_size, bool), object_id=idx.astype(np.int32) % 3,
                   scene=idx.astype(np.int32), view=np.zeros(batch_size, np.int32),
                   grasp=np.tile(idx[:, None].astype(np.float32), (1, 17)))


def test_collect_predictions_keeps_valid_rows_and_compiles_once():
    TRACES["n"] = 0
    batches = list(synthetic_batches(21, 8))
    preds = predict.collect_predictions(fake_apply, batches, camera="kinect")
    assert preds["p_overconfident"].shape == (21,)
    np.testing.assert_array_equal(preds["scene"], np.arange(21))          # padding rows dropped, order kept
    np.testing.assert_array_equal(preds["grasp"][:, 0], np.arange(21))
    expect = np.concatenate([1 / (1 + np.exp(-60 * b["points"][..., 0].mean(-1)))[b["valid"]] for b in batches])
    np.testing.assert_allclose(preds["p_overconfident"], expect, rtol=1e-5)
    np.testing.assert_array_equal(preds["collision"], np.arange(21) % 7 == 0)
    assert TRACES["n"] == 1  # the padded last batch has the same shape: no recompilation
    assert str(preds["camera"]) == "kinect"


def test_predictions_roundtrip_and_errors(tmp_path):
    preds = predict.collect_predictions(fake_apply, synthetic_batches(10, 4), camera="realsense")
    path = predict.save_predictions(tmp_path / "p" / "test.npz", preds)
    back = predict.load_predictions(path)
    for k in predict.PER_GRASP:
        np.testing.assert_array_equal(back[k], preds[k])
        assert back[k].dtype == predict.PER_GRASP[k]
    assert str(back["camera"]) == "realsense" and back["grasp"].shape == (10, 17)
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == sorted(list(predict.PER_GRASP) + ["camera", "grasp"])
    with pytest.raises(GsjError, match="does not exist"):
        predict.load_predictions(tmp_path / "nope.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(GsjError, match="not a readable"):
        predict.load_predictions(tmp_path / "bad.npz")
    broken = dict(preds)
    del broken["collision"]
    with pytest.raises(GsjError, match="missing arrays"):
        predict.save_predictions(tmp_path / "x.npz", broken)
    assert not (tmp_path / "x.npz").exists()
    broken = dict(preds, p_overconfident=preds["p_overconfident"] + 2)
    with pytest.raises(GsjError, match="probabilities"):
        predict.save_predictions(tmp_path / "x.npz", broken)


@pytest.fixture
def trained_workdir(tmp_path, monkeypatch):
    """A workdir with config.json (synthetic data source) and a fake gsj.train.inference."""
    cfg = configlib.load_config("configs/supervisor.py:quick")
    with cfg.unlocked():
        cfg.data.source = "synthetic"
        cfg.data.synthetic_test = 21
        cfg.data.num_points = 16
        cfg.data.crop_size = 8
        cfg.batch_size = 8
    workdir = tmp_path / "run"
    workdir.mkdir()
    (workdir / "config.json").write_text(configlib.config_to_json(cfg))
    seen = []

    def load_for_inference(wd, step=None):
        seen.append((str(wd), step))
        return configlib.config_from_json((workdir / "config.json").read_text()), fake_apply

    fake = types.ModuleType("gsj.train.inference")
    fake.load_for_inference = load_for_inference
    monkeypatch.setitem(sys.modules, "gsj.train.inference", fake)
    return workdir, seen


def test_eval_then_sweep_cli(trained_workdir, capsys):
    workdir, seen = trained_workdir
    SHAPES.clear()
    assert main(["eval", "--workdir", str(workdir), "--checkpoint", "3", "--no-progress"]) == 0
    assert seen == [(str(workdir), 3)]
    assert SHAPES == {(8, 16, 3)}  # 21 grasps in batches of 8: the last one padded, one shape, one compile
    preds = predict.load_predictions(workdir / "predictions" / "test.npz")
    assert preds["p_overconfident"].shape == (21,)
    np.testing.assert_array_equal(preds["scene"], np.arange(21))  # synthetic source: scene = index
    assert str(preds["camera"]) == "kinect"
    assert int(preds["checkpoint_step"]) == 3
    printed = capsys.readouterr().out
    assert "test: 21 grasps" in printed and "val: 21 grasps" in printed   # train, val and test by default, one load
    assert "train: " in printed and (workdir / "predictions" / "train.npz").is_file()   # the baselines' fit split
    val = predict.load_predictions(workdir / "predictions" / "val.npz")
    assert not np.array_equal(val["p_overconfident"], preds["p_overconfident"])  # another split's grasps
    SHAPES.clear()
    assert main(["eval", "--workdir", str(workdir), "--split", "val", "--checkpoint", "3", "--no-progress"]) == 0
    assert "val: 21 grasps" in capsys.readouterr().out and seen[-1] == (str(workdir), 3)

    assert main(["sweep", "--workdir", str(workdir), "--config", "configs/sweep.py:coarse",
                 "--config.min_recall_confident=0.0"]) == 0
    out = workdir / "sweep"
    for name in ["SUMMARY.md", "sweep.json", "grid.npz", "table1.md", "table1.csv", "table2_paper_point.md",
                 "table3_paper_point.csv", "fig1_cross_score.png", "pr_curves.png", "heatmap_confident_rate.png"]:
        assert (out / name).is_file(), name
    summary = json.loads((out / "sweep.json").read_text())
    grid = sweep.sweep(preds["p_overconfident"], preds["est_score"], preds["min_friction_ladder"],
                       preds["collision"], preds["empty"], tau_score=np.arange(11) / 10, tau_p=np.arange(11) / 10)
    want = sweep.point(grid, 0.4, 0.4, 0.5)
    got = summary["points"]["paper point"]
    for k in ("n_eligible", "n_confident", "tp", "fp", "fn", "tn", "n_remaining"):
        assert got[k] == want[k], k
    assert summary["n_total"] == 21 and summary["camera"] == "kinect" and summary["checkpoint_step"] == 3
    assert "chosen point" in summary["points"]
    # tau_p is chosen on the validation predictions, the chosen point measured on test
    vgrid = sweep.sweep(val["p_overconfident"], val["est_score"], val["min_friction_ladder"], val["collision"],
                        val["empty"], tau_score=[0.4], tau_mu=[0.4], tau_p=np.arange(11) / 10)
    assert summary["chosen"]["tau_p"] == sweep.choose_tau_p(vgrid, 0.4, 0.4, 0.0) == summary["chosen_tau_p"]
    assert summary["chosen"]["split"] == "val" and summary["chosen"]["source"].endswith("predictions/val.npz")
    assert summary["points"]["chosen point"]["n_remaining"] == sweep.point(grid, 0.4, 0.4, summary["chosen_tau_p"])[
        "n_remaining"]
    with np.load(out / "grid.npz", allow_pickle=False) as z:
        assert z["tp"].shape == (11, 6, 11)
    assert (out / "fig1_cross_score.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every baseline row at both operating points, in baselines.md, SUMMARY.md and sweep.json
    names = ["supervisor", "logistic regression (5 numbers)", "gradient-boosted trees (5 numbers)",
             "est score (higher threshold)"]
    bf = summary["baseline_filters"]
    md, summary_md = (out / "baselines.md").read_text(), (out / "SUMMARY.md").read_text()
    for key, label in (("paper point", "the paper's rule (argmax)"), ("chosen point", "validation-chosen tau_p")):
        assert sorted(bf["points"][key]["rows"]) == sorted(names)
        assert bf["points"][key]["k"] == summary["points"][key]["n_remaining"]
        rows = [line.split("|")[2].strip() for line in md.splitlines() if line.startswith(f"| {label},")]
        assert rows == names and all(f"| {n} |" in summary_md for n in names)
    assert (out / "baselines.csv").read_text().count("\n") == 1 + 2 * len(names)
    assert "height above the table left out" in md     # synthetic data: no camera poses
    # a second sweep replaces its own previous output; --compare adds a supervisor variant's row
    variant = dict(preds, p_overconfident=preds["p_overconfident"][::-1].copy())
    predict.save_predictions(workdir / "points.npz", variant)
    assert main(["sweep", "--workdir", str(workdir), "--config", "configs/sweep.py:coarse",
                 "--compare", f"points={workdir / 'points.npz'}"]) == 0
    bf = json.loads((out / "sweep.json").read_text())["baseline_filters"]
    assert "supervisor (points)" in bf["points"]["paper point"]["rows"]
    assert "| supervisor (points) |" in (out / "baselines.md").read_text()
    # an old workdir without train.npz: the classifier rows are skipped, with a line saying why
    (workdir / "predictions" / "train.npz").unlink()
    capsys.readouterr()
    assert main(["sweep", "--workdir", str(workdir), "--config", "configs/sweep.py:coarse"]) == 0
    note = f"gsj eval --workdir {workdir} --split train"
    assert note in capsys.readouterr().out and note in (out / "baselines.md").read_text()
    assert sorted(json.loads((out / "sweep.json").read_text())["baseline_filters"]["points"]["paper point"][
        "rows"]) == ["est score (higher threshold)", "supervisor"]


def test_cli_errors(tmp_path, trained_workdir, capsys):
    workdir, _ = trained_workdir
    assert main(["sweep", "--workdir", str(tmp_path)]) == 2
    assert "predictions file" in capsys.readouterr().err
    assert main(["eval", "--workdir", str(tmp_path / "missing"), "--no-progress"]) == 2
    assert "no config.json" in capsys.readouterr().err
    assert main(["eval", "--workdir", str(workdir), "--no-progress"]) == 0
    assert int(predict.load_predictions(workdir / "predictions" / "test.npz")["checkpoint_step"]) == -1
    for d in ("5", "12", "tmp-3"):
        (workdir / "checkpoints" / d).mkdir(parents=True)
    assert predict.latest_checkpoint_step(workdir) == 12
    cfg = configlib.config_from_json((workdir / "config.json").read_text())
    assert predict.split_size(cfg, "test") == 21
    with cfg.unlocked():
        cfg.data.source, cfg.data.records_dir = "records", str(tmp_path / "none")
    assert predict.split_size(cfg, "test") is None
    assert main(["sweep", "--workdir", str(workdir), "--config.paper_point.tau_p=0.505"]) == 2
    assert "not on the sweep grid" in capsys.readouterr().err
    (workdir / "other").mkdir()
    (workdir / "other" / "keep.txt").write_text("x")
    assert main(["sweep", "--workdir", str(workdir), "--out", str(workdir / "other")]) == 2
    assert (workdir / "other" / "keep.txt").exists()


def test_worst_mistakes_hand():
    from gsj.eval import reports, tables
    # labels at (0.4, 0.4): 0 0 1 1 1 1 0 -1 -1 1 1 (see tests/test_sweep.py HAND)
    preds = dict(est_score=np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.45, 0.95, 0.35, 0.1, 0.85, 0.41], np.float32),
                 min_friction_ladder=np.array([0.2, 0.4, 0.6, -1, 0.2, 0.2, 0.2, 0.2, 1.2, 1.0, 0.8], np.float32),
                 collision=np.array([0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], bool),
                 empty=np.array([0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0], bool),
                 p_overconfident=np.array([0.105, 0.295, 0.905, 0.805, 0.205, 0.705, 0.605, 0.105, 0.905, 0.5, 0.955],
                                          np.float32),
                 scene=np.arange(11, dtype=np.int32) + 100, view=np.zeros(11, np.int32),
                 object_id=np.arange(11, dtype=np.int32))
    m = reports.worst_mistakes(preds, k=5)
    assert m["kept but overconfident"].tolist() == [4, 9]   # overconfident, p 0.205 and 0.5 (not > 0.5)
    assert m["removed but confident"].tolist() == [6]       # confident, p 0.605
    m1 = reports.worst_mistakes(preds, k=1, tau_p=0.1)      # p > 0.1: every labelled confident grasp removed
    assert m1["kept but overconfident"].tolist() == [] and m1["removed but confident"].tolist() == [6]
    md = tables.to_markdown(reports.mistakes_table(preds, m), digits=3)
    assert "| kept but overconfident | 4 | 104 | 0 | 4 | 0.500 | 0.200 | True | False | 0.205 |" in md


def test_training_curve_panels():
    from gsj.eval import plots
    g = plots._curve_group
    assert g("train/loss") == g("test/loss") == "loss"
    assert g("test/accuracy") == g("test/majority_accuracy") == g("test/confident_accuracy") == "accuracy"
    assert g("test/overconfident_f1") == "overconfident: precision / recall / F1"
    assert g("test/confident_recall") == "confident: precision / recall / F1"
    assert g("train/lr") == "learning rate" and g("test/count") is None and g("perf/x") == "perf/x"
    rows = [{"step": 1, "train/loss": 0.7, "test/loss": 0.8, "test/count": 3.0}, {"step": 2, "train/loss": 0.5}]
    fig = plots.training_curves_figure(rows)
    visible = [ax for ax in fig.axes if ax.axison]
    assert [ax.get_title() for ax in visible] == ["loss"] and len(visible[0].lines) == 2
    plots.png_bytes(fig)


def test_cross_score_grid_panels():
    # Hand-made matrices: each panel writes exactly its non-zero counts, in its own title; a 3-panel
    # grid of 2 columns hides the fourth axis; the single figure draws the same cells as a panel.
    from gsj.eval import plots, tables
    m1 = tables.cross_score_matrix([0.05, 0.45, 0.45, 0.95], [0.2, 0.2, -1, 1.2], [False, False, False, False],
                                   [False, False, False, False])
    m2 = tables.cross_score_matrix([0.55, 0.65], [-1, -1], [True, False], [False, False])
    m3 = tables.cross_score_matrix([0.35], [0.4], [False], [False])

    def cells(ax):
        return sorted((round(t.get_position()[0], 2), round(t.get_position()[1]), t.get_text()) for t in ax.texts)

    fig = plots.cross_score_grid([("a", m1), ("b", m2), ("c", m3)], ncols=2, tau_score=0.4, tau_mu=0.4)
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.get_title()]
    assert [ax.get_title() for ax in panels] == ["a", "b", "c"]
    assert sum(not ax.get_visible() for ax in fig.axes) == 1
    rows = {lab: i for i, lab in enumerate(m1["row_labels"])}
    assert cells(panels[0]) == sorted([(0.05, rows["mu 0.2"], "1"), (0.45, rows["mu 0.2"], "1"),
                                       (0.45, rows["fails at 1.2"], "1"), (0.95, rows["mu 1.2"], "1")])
    assert cells(panels[1]) == sorted([(0.55, rows["empty / colliding"], "1"), (0.65, rows["fails at 1.2"], "1")])
    one = plots.cross_score_figure(m1, "a", 0.4, 0.4)
    assert cells(one.axes[0]) == cells(panels[0])
    plots.png_bytes(fig)
    with pytest.raises(GsjError, match="no panels"):
        plots.cross_score_grid([])


def test_prediction_camera_comes_from_the_records(tmp_path):
    # A supervisor preset names a default camera; the records' prep.json says which one they are.
    from gsj.errors import GsjError
    from gsj.eval.predict import records_camera
    (tmp_path / "prep.json").write_text('{"camera": "realsense", "status": "complete"}')
    assert records_camera(tmp_path, "kinect") == "realsense"
    assert records_camera(tmp_path / "nothing", "kinect") == "kinect"
    assert records_camera("", "kinect") == "kinect"
    (tmp_path / "prep.json").write_text("{not json")
    with pytest.raises(GsjError, match="prep.json: not valid JSON"):
        records_camera(tmp_path, "kinect")
