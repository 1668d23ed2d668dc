"""experiments/g6d-recipe/oracle.py: the graspnet6dof estimator with its candidates scored by the
ground truth. Known answer: after the estimator's own post-processing (openings, NMS, caps) every
returned grasp's score is exactly its ground truth (1 good / 0 not, gsj.labels.evaluate_view_grasps
at mu <= 0.4 without collision) of that very grasp; and the grasps are the sampler's (the same
poses as mode 'sampler' with the same rng, only the scores and so the order differ)."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from _g6d_box import TINY
from gsj import configlib, graspnet
from gsj.estimators.graspnet6dof import GraspNet6DofEstimator
from gsj.labels.evaluate import evaluate_view_grasps
from gsj.models import graspnet6dof as g6d
from world_fixtures import REPO, tiny_world


def _oracle():
    sys.path.insert(0, str(REPO / "benchmarks"))
    spec = importlib.util.spec_from_file_location("g6d_oracle", REPO / "experiments" / "g6d-recipe" / "oracle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tiny_world(tmp_path_factory)
    d = tmp_path_factory.mktemp("g6d_oracle_exports")
    cfg = g6d.G6dConfig(**TINY)
    for net in g6d.NETWORKS:
        g6d.save_export(d / net, net, cfg, g6d.init_params(g6d.make_network(net, cfg), cfg, 1), {"step": 0})
    s = configlib.load_config(str(REPO / "configs" / "graspnet6dof.py") + ":sampler").graspnet6dof
    s.vae, s.evaluator, s.num_samples = str(d / "vae"), str(d / "evaluator"), 24
    return root, s


def test_truth_scores_are_the_returned_grasps_ground_truth(setup):
    root, s = setup
    mod = _oracle()
    view = graspnet.load_view(root, 0, "kinect", 0)
    est = mod.OracleEstimator(s, source="vae", scorer="truth")
    g = est(view, np.random.default_rng(3))
    assert len(g) > 0
    r = evaluate_view_grasps(g, view, graspnet.load_meshes(root, view.object_ids))
    good = mod.g6d_quality.good_mask(r)
    np.testing.assert_array_equal(g[:, 0], good.astype(np.float32))
    # the same poses as the sampler's (same rng), before NMS: every returned pose is one of them
    base = GraspNet6DofEstimator(s)
    s_nocap = s.copy_and_resolve_references()
    s_nocap.nms_translation_m, s_nocap.nms_rotation_deg, s_nocap.max_per_object, s_nocap.max_per_view = 0.0, 0.0, 10**6, 10**6
    every = GraspNet6DofEstimator(s_nocap)(view, np.random.default_rng(3))
    keys = {tuple(np.round(row[4:16], 5)) for row in every}
    assert all(tuple(np.round(row[4:16], 5)) in keys for row in g)
    assert base.s.mode == "sampler"


def test_truth_scores_with_good_and_bad_candidates(setup):
    # untrained networks give no good grasp; antipodal's poses of each object as the candidates
    # give both, so the opening and depth the truth sees must be the returned grasp's
    from gsj.estimators import make_estimator

    root, s = setup
    mod = _oracle()
    view = graspnet.load_view(root, 0, "kinect", 0)
    ant = make_estimator("antipodal", configlib.load_config(str(REPO / "configs" / "estimator.py")))(
        view, np.random.default_rng(0))

    class AntipodalPoses(mod.OracleEstimator):
        def candidates(self, view, object_id, points, rng):
            self.oid = object_id
            return super().candidates(view, object_id, points, rng)

        def object_grasps(self, points, rng):
            a = ant[ant[:, 16].astype(int) == self.oid].astype(np.float64)
            return a[:, 4:13].reshape(-1, 3, 3), a[:, 13:16], np.full(len(a), 0.5)

    g = AntipodalPoses(s, source="vae", scorer="truth")(view, np.random.default_rng(3))
    good = mod.g6d_quality.good_mask(evaluate_view_grasps(g, view, graspnet.load_meshes(root, view.object_ids)))
    assert 0 < good.sum() < len(g)
    np.testing.assert_array_equal(g[:, 0], good.astype(np.float32))
