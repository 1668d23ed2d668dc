"""Must-show: the detector overfits a few images to top-1 accuracy 100%; the CLI pipeline end to end."""

import json

import cv2
import numpy as np
import pytest
from _jax_util import persistent_compilation_cache

from gsj.cli import main
from gsj.configlib import apply_overrides, load_config
from gsj.rects import detect as rd
from gsj.train import detector as td
from gsj.train.detector import train_detector
from gsj.train.metrics import read_metrics


pytestmark = pytest.mark.xdist_group("detector_train")   # one compilation cache


@pytest.fixture(scope="module", autouse=True)
def compilation_cache(tmp_path_factory):
    """A persistent XLA cache for this module: the CLI test's three runs of one step compile it once."""
    yield from persistent_compilation_cache(tmp_path_factory, "jax_cache_detector")


def few_images(n=4, size=96, seed=0):
    """Images with one textured ellipse each and one upright grasp box across it."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(90, 140, (n, size, size, 3)).astype(np.uint8)
    boxes = np.full((n, 4, 4), -1.0, np.float32)
    for i in range(n):
        cx, cy = rng.uniform(35, size - 35, 2)
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.ellipse(rgb[i], (int(cx), int(cy)), (22, 14), 0, 0, 360, colour, -1)
        boxes[i, 0] = [cx - 30, cy - 9, cx + 29, cy + 10]
    return dict(rgb=rgb, depth_m=np.full((n, size, size), 0.6, np.float32), boxes=boxes,
                num_boxes=np.ones(n, np.int32), group=np.arange(n))


def test_detector_overfits_few_images_top1_100(tmp_path):
    cfg = load_config("configs/detector.py:tiny")
    # 160 steps: at 80, whether all 4 images fit depended on the draw (seeds 0-2 and two flip
    # streams gave top-1 0.75, 0 and 1.0); at 160 every one of them gives 1.0
    cfg = apply_overrides(cfg, {"progress": "false", "num_steps": "160"})
    data = few_images()
    s = train_detector(cfg, tmp_path, train_data=data, eval_data=data, log=lambda *_: None)
    assert s["test_top1"] == 1.0 and s["test_top3"] == 1.0
    rows = [r for r in read_metrics(tmp_path) if "train/loss" in r]
    assert rows[-1]["train/loss"] < 0.5 * rows[0]["train/loss"]
    assert read_metrics(tmp_path)[-1] == {"step": 160, "test/top1": 1.0, "test/top3": 1.0}
    # A different image (the box elsewhere) is not matched by the overfitted top-1 box by chance.
    wrong = dict(data, boxes=data["boxes"][::-1].copy())
    best = rd.best_iou(s["top_boxes"], wrong["boxes"], wrong["num_boxes"])
    assert best[:, 0].min() < 0.25


@pytest.fixture(scope="module")
def rect_records(tmp_path_factory):
    from test_rects_world import write_world
    root = tmp_path_factory.mktemp("det")
    write_world(root / "world", num_scenes=2)
    assert main(["rect-prep", "--config", "configs/rects.py:tiny", f"--config.data_root={root / 'world'}",
                 "--out", str(root / "rects")]) == 0
    return root


def test_detector_cli_train_resume_eval(rect_records, capsys):
    rec, wd = rect_records / "rects", rect_records / "run"
    args = ["detector-train", "--config", "configs/detector.py:tiny", "--workdir", str(wd),
            f"--config.data.records_dir={rec}", "--config.progress=false", "--config.checkpoint_every_steps=10"]
    assert main(args + ["--config.num_steps=10"]) == 0
    assert main(args + ["--config.num_steps=20"]) == 0          # resumes at 10
    out = capsys.readouterr().out
    assert "resuming from the checkpoint at step 10" in out and "detector-train: step 20" in out
    steps = [r["step"] for r in read_metrics(wd) if "train/loss" in r]
    assert steps == sorted(steps) and steps[-1] == 20 and len(steps) == len(set(steps))
    # ... and continues the same run: the uninterrupted 20 steps give the same weights (the data
    # order, the anchors' sampling and the random flips are functions of the seed and the step)
    once = rect_records / "run_once"
    assert main(["detector-train", "--config", "configs/detector.py:tiny", "--workdir", str(once),
                 f"--config.data.records_dir={rec}", "--config.progress=false", "--config.num_steps=20"]) == 0
    import jax
    for a, b in zip(jax.tree_util.tree_leaves(td.load_detector(wd).params),
                    jax.tree_util.tree_leaves(td.load_detector(once).params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert main(["detector-eval", "--workdir", str(wd), "--angles", "2", "--fps-batches", "1", "--max-images", "4"]) == 0
    ev = json.loads((wd / "eval" / "eval.json").read_text())
    from gsj.eval.detector import EVAL_KEYS
    assert set(EVAL_KEYS) <= set(ev)
    assert len(ev["top_n_accuracy"]) == 10 and np.all(np.diff(ev["top_n_accuracy"]) >= 0)
    assert ev["iou_accuracy_top3"][0] >= ev["iou_accuracy_top3"][-1]
    assert ev["compare"] == []
    assert ev["fps_batch1"] > 0 and ev["hog_svm"]["seconds_per_frame"] > 0
    for f in ("fig5_examples.png", "fig6_top_n.png", "fig6_iou.png", "table_settings.md", "table_settings.csv"):
        assert (wd / "eval" / f).stat().st_size > 0
    table = (wd / "eval" / "table_settings.md").read_text()
    assert "HOG + linear SVM" in table and "1 scale x 3 ratios" in table
    # Bad input: not a workdir; records missing.
    assert main(["detector-eval", "--workdir", str(rect_records)]) == 2
    assert main(["detector-train", "--config", "configs/detector.py:tiny", "--workdir", str(rect_records / "r2"),
                 f"--config.data.records_dir={rect_records / 'nope'}"]) == 2
