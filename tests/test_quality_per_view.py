"""benchmarks/_quality.py keeps each view's top-50 good and AP with its scene (for gsj.eval.paired):
checked against a per-view recomputation through gsj's ground truth, and their means against the
table's own figures (AP is the mean over views of each view's mean precision)."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from gsj import configlib, graspnet
from gsj.estimators import make_estimator
from gsj.labels.evaluate import evaluate_view_grasps
from world_fixtures import REPO, tiny_world

sys.path.insert(0, str(REPO / "benchmarks"))
import _quality  # noqa: E402


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    root = tiny_world(tmp_path_factory)
    est = make_estimator("antipodal", configlib.load_config(str(REPO / "configs" / "estimator.py")))
    rows = _quality.quality({"a": est}, root, graspnet.scene_ids(root), cameras=("kinect",), depths=("clean",), out=None)
    return root, est, rows[("a", "kinect", "clean")]


def test_per_view_top50_is_each_views_own_in_scene_order(table):
    root, est, r = table
    want, scenes = [], []
    for s in graspnet.scene_ids(root):
        for v in graspnet.view_ids(root, s, "kinect"):
            view = graspnet.load_view(root, s, "kinect", v)
            view = dataclasses.replace(view, depth_m=view.depth_clean_m)
            g = est(view, np.random.default_rng([s, v, 7]))
            res = evaluate_view_grasps(g, view, graspnet.load_meshes(root, view.object_ids))
            good = _quality.good_mask(res)[np.argsort(-g[:, 0], kind="stable")[:50]]
            want.append(float(good.mean()) if len(good) else 0.0)
            scenes.append(int(s))
    assert r["scene_per_view"] == scenes
    assert r["top50_per_view"] == pytest.approx(want, abs=1e-4)
    assert len(set(want)) > 1   # the views differ: an order mix-up would show


def test_per_view_means_are_the_table_figures(table):
    _, _, r = table
    assert np.mean(r["top50_per_view"]) == pytest.approx(r["top50_good"], abs=1e-4)
    assert np.mean(r["ap_per_view"]) == pytest.approx(r["ap"], abs=1e-3)
    assert len(r["ap_per_view"]) == r["views"] and len(set(r["ap_per_view"])) > 1
