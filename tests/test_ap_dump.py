"""``gsj ap`` (gsj.eval.ap.dump_ap) = a plain-loop transcription of graspnetAPI's eval_scene.

Random dumps on the tiny world (2 scenes x 2 views, both cameras): the transcription below walks
graspnetAPI 1.2.11's ``GraspNetEval.eval_scene`` + ``eval_utils.eval_grasp`` line by line (width
clip, pose NMS, nearest-model-point assignment, ``sort_by_score()[:10]`` per object, the 50th-best
cut, the scene-level argsort and the precision@k loops dividing by k), one view at a time, with
the per-grasp labels taken from ``evaluate_view_grasps`` (mode dexnet) of every NMS-kept grasp.
gsj's vectorised path must give the same (views, 50, 6) array. Then the bad-input lines of the CLI.
"""

import json
import shutil

import numpy as np
import pytest

from gsj import graspnet
from gsj.cli import main
from gsj.eval import ap
from gsj.grasps.nms import nms_grasps
from gsj.labels.config import resolve_config
from gsj.labels.evaluate import evaluate_view_grasps, model_points
from world_fixtures import tiny_world

SCENES = (0, 1)


def _random_rotations(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.einsum("nii->ni", r))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def _dump_view(rng, root, scene, camera, view, meshes, n=90):
    v = ap.EvalView(root, scene, camera, view)
    c = resolve_config({"mode": "dexnet"})
    pts = np.concatenate([model_points(meshes[o], c) @ T[:3, :3].T + T[:3, 3] for o, T in zip(v.object_ids, v.poses)])
    g = np.zeros((n, 17), np.float32)
    g[:, 0] = rng.uniform(0, 1, n)
    g[: n // 6, 0] = np.round(g[: n // 6, 0], 1)      # some tied scores
    g[:, 1] = rng.uniform(0.01, 0.12, n)               # some wider than 0.1: clipped
    g[:, 2] = 0.02
    g[:, 3] = rng.choice([0.01, 0.02, 0.03, 0.04], n)
    g[:, 4:13] = _random_rotations(rng, n).reshape(n, 9)
    g[:, 13:16] = pts[rng.integers(0, len(pts), n)] + rng.normal(scale=0.01, size=(n, 3))
    g[:, 16] = -1
    return g


pytestmark = pytest.mark.xdist_group("ap_dump")   # one worker builds the module fixture once


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from gsj import atomic
    from gsj.estimators import default_config, make_estimator
    from gsj.world import dexnet as world_dexnet

    root = tmp_path_factory.mktemp("ap_world") / "world"
    shutil.copytree(tiny_world(tmp_path_factory), root)
    ids = sorted({int(o) for s in SCENES for o in ap.EvalView(root, s, "kinect", 0).object_ids})
    meshes = graspnet.load_meshes(root, ids)
    for oid in ids:     # coarse SDFs (40^3: fast to make) where graspnetAPI reads them
        sdf = world_dexnet.sdf_grid(meshes[oid], 40, 5)
        atomic.write_bytes(root / "models" / f"{oid:03d}" / "textured.sdf", world_dexnet.encode_sdf(*sdf))
    rng = np.random.default_rng(7)
    est = make_estimator("antipodal", default_config())
    dump = tmp_path_factory.mktemp("dump")
    for cam in ("kinect", "realsense"):
        for s in SCENES:
            for v in ap.annotated_views(root, s, cam):
                d = dump / f"scene_{s:04d}" / cam
                d.mkdir(parents=True, exist_ok=True)
                real = est(graspnet.load_view(root, s, cam, v), rng)     # antipodal grasps: some succeed
                np.save(d / f"{v:04d}.npy", np.concatenate([real, _dump_view(rng, root, s, cam, v, meshes, 30)]))
    return root, dump, meshes


def eval_scene_transcription(root, dump, camera, scene_id, meshes, TOP_K=50):
    """graspnetAPI's eval_scene, a loop over views, objects and k (per-grasp labels from gsj)."""
    cfg = resolve_config({"mode": "dexnet"})
    list_coe_of_friction = [0.2, 0.4, 0.6, 0.8, 1.0, 1.2]
    scene_accuracy = []
    for ann_id in ap.annotated_views(root, scene_id, camera):
        view = ap.EvalView(root, scene_id, camera, ann_id)
        gg_array = np.load(ap.dump_file(dump, scene_id, camera, ann_id)).astype(np.float32)
        gg_array[gg_array[:, 1] < 0, 1] = 0
        gg_array[gg_array[:, 1] > 0.1, 1] = 0.1
        # eval_grasp: nms, assign to the nearest point of the merged model clouds
        gg = gg_array[nms_grasps(gg_array, 0.03, 30.0)]
        model_trans_list, seg_mask = [], []
        for i, (oid, pose) in enumerate(zip(view.object_ids, view.poses)):
            m = model_points(meshes[int(oid)], cfg) @ pose[:3, :3].T + pose[:3, 3]
            model_trans_list.append(m)
            seg_mask.append(i * np.ones(m.shape[0], dtype=np.int32))
        seg_mask = np.concatenate(seg_mask)
        scene = np.concatenate(model_trans_list)
        d = np.linalg.norm(gg[:, None, 13:16].astype(np.float64) - scene[None], axis=-1)
        model_to_grasp = seg_mask[np.argmin(d, axis=-1)]
        labels = evaluate_view_grasps(gg, view, meshes, cfg)["min_friction_ladder"]
        pre_grasp_list, pre_label_list = [], []
        for i in range(len(view.object_ids)):
            rows = np.flatnonzero(model_to_grasp == i)
            index = np.argsort(gg[rows, 0])[::-1]            # sort_by_score
            pre_grasp_list.append(gg[rows[index]][:10])
            pre_label_list.append(labels[rows[index]][:10])
        all_grasp_list = np.vstack(pre_grasp_list)
        remain_mask = np.argsort(all_grasp_list[:, 0])[::-1]
        if len(remain_mask) == 0:
            scene_accuracy.append(np.zeros((TOP_K, 6)))
            continue
        min_score = all_grasp_list[remain_mask[min(49, len(remain_mask) - 1)], 0]
        grasp_list, score_list = [], []
        for i in range(len(view.object_ids)):
            keep = pre_grasp_list[i][:, 0] >= min_score
            grasp_list.append(pre_grasp_list[i][keep])
            score_list.append(pre_label_list[i][keep].astype(np.float64))
        grasp_list = np.concatenate([x for x in grasp_list if len(x)])
        score_list = np.concatenate([x for x in score_list if len(x)])
        indices = np.argsort(-grasp_list[:, 0])
        score_list = score_list[indices]
        grasp_accuracy = np.zeros((TOP_K, len(list_coe_of_friction)))
        for fric_idx, fric in enumerate(list_coe_of_friction):
            for k in range(0, TOP_K):
                s = score_list if k + 1 > len(score_list) else score_list[0:k + 1]
                grasp_accuracy[k, fric_idx] = np.sum(((s <= fric + 1e-6) & (s > 0)).astype(int)) / (k + 1)
        scene_accuracy.append(grasp_accuracy)
    return np.array(scene_accuracy)


@pytest.mark.parametrize("camera", ["kinect", "realsense"])
def test_dump_ap_equals_the_eval_scene_transcription(world, camera):
    root, dump, meshes = world
    res = ap.dump_ap(root, dump, camera, SCENES)
    want = np.concatenate([eval_scene_transcription(root, dump, camera, s, meshes) for s in SCENES])
    np.testing.assert_allclose(res["per_view_precision"], want, atol=1e-12)
    assert res["num_views"] == len(want) == 4
    np.testing.assert_allclose(res["ap"], want.mean(), atol=1e-12)
    np.testing.assert_allclose(res["ap_mu"][0.4], want[:, :, 1].mean(), atol=1e-12)
    assert 0 < res["ap"] < 1 and want[:, :, -1].max() > 0       # not a vacuous 0 = 0
    for s in SCENES:
        np.testing.assert_allclose(res["scenes"][s]["ap"], want[2 * s:2 * s + 2].mean(), atol=1e-12)
    assert res["splits"] == {}                                   # scenes 0, 1 are not GraspNet's test scenes


def test_cli_writes_json_and_png(world, tmp_path, capsys):
    root, dump, _ = world
    out = tmp_path / "ap.json"
    assert main(["ap", "--data-root", str(root), "--dump", str(dump), "--camera", "kinect", "--scenes", "0-1",
                 "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    res = ap.dump_ap(root, dump, "kinect", SCENES)
    assert doc["ap"] == round(100 * res["ap"], 4) and doc["ap_04"] == round(100 * res["ap_mu"][0.4], 4)
    assert set(doc["scenes"]) == {"0", "1"} and set(doc["scenes"]["0"]["views"]) == {"0", "1"}
    assert len(doc["precision_at_k"]["0.4"]) == 50 and doc["labels_mode"] == "dexnet"
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "AP " in capsys.readouterr().out


def _bad_dump(dump, tmp_path, edit):
    bad = tmp_path / "bad_dump"
    shutil.copytree(dump, bad)
    edit(bad)
    return bad


def _one_line_error(capsys, argv, out, want):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and want in err[0], err
    assert not out.exists() and not out.with_suffix(".png").exists()


def _edit_npy(rel, fn):
    def edit(d):
        p = d / rel
        np.save(p, fn(np.load(p)))
    return edit


@pytest.mark.parametrize("case,edit,want", [
    ("nan", _edit_npy("scene_0000/kinect/0001.npy", lambda a: np.where(np.arange(len(a))[:, None] == 3, np.nan, a)),
     "NaN"),
    ("16 columns", _edit_npy("scene_0001/kinect/0000.npy", lambda a: a[:, :16]), "(N, 17)"),
    ("missing view", lambda d: (d / "scene_0001/kinect/0001.npy").unlink(), "dump file missing"),
    ("wrong camera", lambda d: [shutil.copy(d / f"scene_0000/realsense/{v:04d}.npy", d / f"scene_0000/kinect/{v:04d}.npy")
                                for v in (0, 1)], "realsense"),
])
def test_bad_dumps_are_one_line_and_write_nothing(world, tmp_path, capsys, case, edit, want):
    root, dump, _ = world
    bad = _bad_dump(dump, tmp_path, edit)
    out = tmp_path / "ap.json"
    _one_line_error(capsys, ["ap", "--data-root", str(root), "--dump", str(bad), "--camera", "kinect",
                             "--scenes", "0,1", "--out", str(out)], out, want)


def test_missing_scene_and_model_are_one_line(world, tmp_path, capsys):
    root, dump, _ = world
    out = tmp_path / "ap.json"
    _one_line_error(capsys, ["ap", "--data-root", str(root), "--dump", str(dump), "--camera", "kinect",
                             "--scenes", "0,7", "--out", str(out)], out, "scene 7 is not in the data root")
    # a model with neither an SDF nor a mesh
    root2 = tmp_path / "world"
    shutil.copytree(root, root2)
    oid = int(ap.EvalView(root2, 0, "kinect", 0).object_ids[0])
    for p in (root2 / "models" / f"{oid:03d}").iterdir():
        p.unlink()
    _one_line_error(capsys, ["ap", "--data-root", str(root2), "--dump", str(dump), "--camera", "kinect",
                             "--scenes", "0", "--out", str(out)], out, f"object id {oid} has no model")


def test_selection_is_eval_grasps_per_object_and_top50_rule():
    # 8 objects x up to 15 grasps, tied scores included: the cut at the 50th best binds here
    rng = np.random.default_rng(3)
    n = 110
    g = np.zeros((n, 17), np.float32)
    g[:, 0] = np.round(rng.uniform(0, 1, n), 2)
    obj = rng.integers(0, 8, n)
    sel = ap.select_view_grasps(g, obj, 8)
    pre = []
    for i in range(8):                                   # eval_grasp, verbatim in list form
        grasp_i = g[obj == i]
        grasp_i = grasp_i[np.argsort(grasp_i[:, 0])[::-1]]
        pre.append(grasp_i[:10])
    all_grasp_list = np.vstack(pre)
    remain_mask = np.argsort(all_grasp_list[:, 0])[::-1]
    min_score = all_grasp_list[remain_mask[min(49, len(remain_mask) - 1)], 0]
    want = np.concatenate([p[p[:, 0] >= min_score] for p in pre])
    np.testing.assert_array_equal(g[sel], want)
    assert 50 <= len(sel) < 80 and np.bincount(obj[sel], minlength=8).max() <= 10


def test_sweep_ap_rows_relabel_with_graspnetapis_labels(world):
    # predictions as gsj eval writes them (records' labels in mode exact), on the dumps' grasps
    root, dump, meshes = world
    rng = np.random.default_rng(5)
    parts = []
    for s in SCENES:
        for v in (0, 1):
            g = ap.read_dump_view(ap.dump_file(dump, s, "kinect", v))      # widths clipped
            g = g[nms_grasps(g, 0.03, 30.0)]
            view = ap.EvalView(root, s, "kinect", v)
            ex = evaluate_view_grasps(g, view, meshes, resolve_config({"mode": "exact"}))
            dx = evaluate_view_grasps(g, view, meshes, resolve_config({"mode": "dexnet"}))
            parts.append(dict(grasp=g, est_score=g[:, 0], scene=np.full(len(g), s), view=np.full(len(g), v),
                              object_id=ex["object_id"], min_friction_ladder=ex["min_friction_ladder"],
                              dex_obj=dx["object_id"], dex_lad=dx["min_friction_ladder"]))
    preds = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    preds["p_overconfident"] = rng.uniform(0, 1, len(preds["est_score"])).astype(np.float32)
    preds["camera"] = np.str_("kinect")
    records = ap.graspnet_ap(preds)
    bench = ap.graspnet_ap(preds, data_root=root)
    assert records["labels"] == "records" and bench["labels"] == "dexnet"
    want = ap.graspnet_ap(dict(preds, object_id=preds["dex_obj"], min_friction_ladder=preds["dex_lad"]))
    for name in ("estimator", "re-ranked"):
        assert bench["rankings"][name]["ap"] == want["rankings"][name]["ap"]
    # the two label sets differ on these grasps, and so do the APs (exact vs the benchmark's)
    assert np.mean(preds["min_friction_ladder"] != preds["dex_lad"]) > 0.05
    assert bench["rankings"]["estimator"]["ap"] != records["rankings"]["estimator"]["ap"]
