"""Records against the ground truth, on the real data path: world -> gsj prep -> reader -> evaluate.

Every record's stored 17-float grasp, re-evaluated on its view's meshes with
``gsj.labels.evaluate_view_grasps``, gives the collision, empty, min-friction (ladder and
continuous) and object id the record carries (a grasp/label misalignment anywhere between the
estimator, NMS, the per-view cache and the writer would break it).
"""

import ml_collections
import numpy as np
import pytest
from _records_util import decoded_records, prep_config
from world_fixtures import tiny_world

from gsj import graspnet
from gsj.labels.evaluate import evaluate_view_grasps
from gsj.records import read_raw_arrays
from gsj.records.prep import run_prep

pytestmark = pytest.mark.xdist_group("tiny_world")


@pytest.fixture(scope="module")
def world_records(tmp_path_factory):
    root = tiny_world(tmp_path_factory)
    out = tmp_path_factory.mktemp("truth") / "kinect"
    cfg = prep_config("tiny", data_root=str(root), camera="kinect", max_views_per_scene=1)
    report = run_prep(cfg, out, progress=False)
    return root, out, cfg, report


def test_records_labels_equal_the_ground_truth_of_their_stored_grasps(world_records):
    root, out, cfg, report = world_records
    labels_cfg = ml_collections.ConfigDict(cfg.labels.to_dict())
    total = 0
    for split in ("train", "test"):
        recs = decoded_records(out, split)
        assert len(recs) == report["splits"][split]["records"] > 0
        raw = read_raw_arrays(out, split)
        by_view = {}
        for i, r in enumerate(recs):
            by_view.setdefault((int(r["scene"]), int(r["view"])), []).append(i)
        for (scene, view_id), rows in sorted(by_view.items()):
            view = graspnet.load_view(root, scene, "kinect", view_id)
            g = np.stack([recs[i]["grasp"] for i in rows])
            assert g.dtype == np.float32 and g.shape[1] == 17
            gt = evaluate_view_grasps(g, view, graspnet.load_meshes(root, view.object_ids), labels_cfg)
            got = {k: np.array([recs[i][k] for i in rows]) for k in
                   ("collision", "empty", "min_friction_ladder", "min_friction", "object_id", "est_score")}
            np.testing.assert_array_equal(got["collision"], gt["collision"])
            np.testing.assert_array_equal(got["empty"], gt["empty"])
            np.testing.assert_array_equal(got["object_id"], gt["object_id"])
            np.testing.assert_array_equal(got["min_friction_ladder"], np.float32(gt["min_friction_ladder"]))
            np.testing.assert_array_equal(got["min_friction"], np.float32(gt["min_friction"]))
            np.testing.assert_array_equal(got["est_score"], g[:, 0])
            # The raw arrays the reports and class weights read are the same numbers, row for row.
            np.testing.assert_array_equal(raw["collision"][rows], gt["collision"])
            np.testing.assert_array_equal(raw["object_id"][rows], gt["object_id"])
            np.testing.assert_allclose(raw["min_friction_ladder"][rows], gt["min_friction_ladder"], atol=1e-6)
            total += len(rows)
    assert total == sum(s["records"] for s in report["splits"].values())
    # The comparison is not vacuous: the records hold several distinct outcomes.
    ladders = np.concatenate([read_raw_arrays(out, s)["min_friction_ladder"] for s in ("train", "test")])
    colls = np.concatenate([read_raw_arrays(out, s)["collision"] for s in ("train", "test")])
    assert len(np.unique(ladders)) >= 3 and colls.any() and not colls.all()
