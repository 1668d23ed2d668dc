"""GraspNet AP (gsj.eval.ap) against hand computations and a plain-loop copy of graspnetAPI's formula,
and the calibration figures (gsj.eval.calibration) against hand computations."""

from __future__ import annotations

import numpy as np
import pytest

from gsj.eval import ap, calibration
from gsj.eval.sweep import MU_LADDER


def graspnetapi_view_precision(score, ladder, object_id, top_k=50):
    """One view by graspnetAPI's own steps (eval_grasp + eval_scene), written as plain loops.

    Objects in ascending id; per object sort_by_score()[:10]; keep >= the 50th best score; concat;
    sort by -score (stable here: ties by the concatenation's order); precision@k at every mu with
    graspnetAPI's division by k+1.
    """
    pre = []
    for o in sorted(set(int(x) for x in object_id)):
        idx = [i for i in range(len(score)) if object_id[i] == o]
        idx.sort(key=lambda i: -score[i])  # stable: ties in input order
        pre.append(idx[:10])
    allg = [i for grp in pre for i in grp]
    if not allg:
        return np.zeros((top_k, len(MU_LADDER)))
    best = sorted((score[i] for i in allg), reverse=True)
    min_score = best[min(49, len(best) - 1)]
    kept = [i for grp in pre for i in grp if score[i] >= min_score]
    kept.sort(key=lambda i: -score[i])
    sl = np.array([ladder[i] for i in kept], np.float32)
    acc = np.zeros((top_k, len(MU_LADDER)))
    for f, fric in enumerate(MU_LADDER):
        fric = np.float32(fric)
        for k in range(top_k):
            s = sl if k + 1 > len(sl) else sl[:k + 1]
            acc[k, f] = np.sum(((s <= fric) & (s > 0)).astype(int)) / (k + 1)
    return acc


def test_hand_computed_small_views():
    # view 0: object 0 has 12 grasps (only its 10 best count), object 1 has 2; 12 grasps counted < 50.
    # ladder: object 0's grasps alternate good at 0.2 / collide (-1); object 1: good only at 0.8.
    s0 = np.linspace(0.99, 0.88, 12)          # object 0, descending
    l0 = np.array([0.2, -1] * 6, np.float32)
    s1 = np.array([0.95, 0.5])
    l1 = np.array([0.8, 0.8], np.float32)
    score = np.concatenate([s0, s1])
    lad = np.concatenate([l0, l1])
    obj = np.array([0] * 12 + [1] * 2)
    view = np.zeros(14, np.int64)
    # view 1 exists but has no grasps (counts 0).
    prec = ap.precision_at_k(score, lad, view, obj, num_views=2)
    assert prec.shape == (2, 50, 6)
    assert np.all(prec[1] == 0)
    # Ranked list of view 0: object 0's ten best (0.99 .. 0.90) and object 1's two, by score; s0[4] and
    # s1[0] tie at 0.95: object 0 first.
    items = [(score[i], obj[i], i) for i in range(14) if not (obj[i] == 0 and i >= 10)]
    items.sort(key=lambda t: (-t[0], t[1], t[2]))
    order_lad = [lad[i] for _, _, i in items]
    assert len(order_lad) == 12
    for j, mu in enumerate(MU_LADDER):
        hits = np.cumsum([(x > 0) and (x <= np.float32(mu)) for x in order_lad])
        want = np.array([hits[min(k, 11)] / (k + 1) for k in range(50)])
        np.testing.assert_allclose(prec[0, :, j], want, err_msg=f"mu {mu}")
    # Explicit values: at mu 0.2 only object 0's five good grasps among its top 10 count: 5 / 50 at k = 50,
    # and precision@1 = 1 (0.99 is good at 0.2); at mu 0.4 the same (object 1 needs 0.8).
    assert prec[0, 49, 0] == pytest.approx(5 / 50) and prec[0, 0, 0] == 1.0
    assert prec[0, 49, 3] == pytest.approx(7 / 50)  # mu 0.8: + object 1's two
    # k = 12 (all counted grasps) at mu 0.8: 7 / 12; the 11th/12th grasps of object 0 (0.89, 0.88) are capped.
    assert prec[0, 11, 3] == pytest.approx(7 / 12)
    summ = ap.ap_summary(prec)
    assert summ["ap"] == pytest.approx(prec.mean()) and summ["ap_mu"][0.4] == pytest.approx(prec[:, :, 1].mean())


def test_ties_are_broken_by_object_then_input_order():
    # Four grasps of equal score: object 1's two first in the input, object 0's two after.
    score = np.array([0.7, 0.7, 0.7, 0.7])
    lad = np.array([0.2, 0.2, -1, -1], np.float32)   # object 1's are good, object 0's collide
    obj = np.array([1, 1, 0, 0])
    prec = ap.precision_at_k(score, lad, np.zeros(4, np.int64), obj, top_k=4)
    # object 0 ranks first among ties: bad, bad, good, good
    np.testing.assert_allclose(prec[0, :, 0], [0, 0, 1 / 3, 2 / 4])
    # within one object ties keep the input order
    prec = ap.precision_at_k(score, lad, np.zeros(4, np.int64), np.zeros(4), top_k=4)
    np.testing.assert_allclose(prec[0, :, 0], [1, 1, 2 / 3, 2 / 4])


def test_top_50_cut_across_objects():
    # 8 objects x 10 grasps = 80 candidates; only the best 50 count. Object o's grasps score o + j/100;
    # objects 3..7 (50 grasps) fill the top 50, object 7's are all good, the rest bad.
    obj = np.repeat(np.arange(8), 10)
    score = obj + np.tile(np.arange(10), 8) / 100.0
    lad = np.where(obj == 7, 0.4, -1).astype(np.float32)
    prec = ap.precision_at_k(score, lad, np.zeros(80, np.int64), obj)
    np.testing.assert_allclose(prec[0, :, 1], np.minimum(np.arange(1, 51), 10) / np.arange(1, 51))
    assert prec[0, 49, 0] == 0.0  # mu 0.2: 0.4 does not count


def test_matches_plain_loop_of_graspnetapi_on_random_views():
    rng = np.random.default_rng(0)
    n_views = 7
    sizes = [0, 3, 49, 50, 64, 130, 17]
    score, lad, obj, view = [], [], [], []
    ladder_values = np.array([-1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2], np.float32)
    for v, n in enumerate(sizes):
        score.append(rng.random(n))
        lad.append(rng.choice(ladder_values, n))
        obj.append(rng.integers(-1, 9, n))
        view.append(np.full(n, v))
    score, lad, obj, view = (np.concatenate(x) for x in (score, lad, obj, view))
    perm = rng.permutation(len(score))   # views interleaved in the input
    prec = ap.precision_at_k(score[perm], lad[perm], view[perm], obj[perm], num_views=n_views)
    for v in range(n_views):
        m = view == v
        want = graspnetapi_view_precision(list(score[m]), list(lad[m]), list(obj[m]))
        np.testing.assert_allclose(prec[v], want, atol=1e-12, err_msg=f"view {v}")
    # graspnetAPI's AP = mean over views, k and mu
    assert ap.ap_summary(prec)["ap"] == pytest.approx(np.mean([graspnetapi_view_precision(
        list(score[view == v]), list(lad[view == v]), list(obj[view == v])) for v in range(n_views)]))


def test_graspnet_ap_rankings_and_views_without_grasps():
    preds = dict(est_score=np.array([0.9, 0.8, 0.7], np.float32), p_overconfident=np.array([0.9, 0.1, 0.2], np.float32),
                 min_friction_ladder=np.array([-1, 0.4, 0.2], np.float32), object_id=np.array([0, 1, 2]),
                 scene=np.array([5, 5, 5]), view=np.array([0, 0, 0]))
    res = ap.graspnet_ap(preds, {"filtered": 0.5}, views=[(5, 0), (5, 1)])
    r = res["rankings"]
    assert res["views"].tolist() == [[5, 0], [5, 1]]
    # estimator: bad, good, good; re-ranked by 0.9*0.1=0.09, 0.8*0.9=0.72, 0.7*0.8=0.56: good, good, bad;
    # filtered: p 0.9 > 0.5 removed: good, good. View (5, 1) has no grasps: 0.
    k = np.arange(1, 51)
    est = np.minimum(k - 1, 2) / k           # hits 0, 1, 2, 2, ... at mu 0.4
    np.testing.assert_allclose(r["estimator"]["precision_at_k"][:, 1], est / 2)
    np.testing.assert_allclose(r["re-ranked"]["precision_at_k"][:, 1], np.minimum(k, 2) / k / 2)
    np.testing.assert_allclose(r["filtered"]["precision_at_k"][:, 1], np.minimum(k, 2) / k / 2)
    assert r["filtered"]["n_grasps"] == 2 and r["estimator"]["n_grasps"] == 3
    # at mu 0.2 only the third grasp counts
    np.testing.assert_allclose(r["estimator"]["precision_at_k"][:, 0], (k >= 3) / k / 2)
    with pytest.raises(Exception, match="outside the given view list"):
        ap.graspnet_ap(preds, None, views=[(5, 1)])


def test_renms_is_a_no_op_on_records_grasps():
    """The records' grasps passed pose NMS once; a second NMS under any re-scoring keeps them all."""
    from gsj.grasps.nms import nms_grasps
    rng = np.random.default_rng(1)
    n = 300
    g = np.zeros((n, 17), np.float32)
    g[:, 0] = rng.random(n)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                  2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                  2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1)
    g[:, 4:13] = R
    g[:, 13:16] = rng.uniform(-0.05, 0.05, (n, 3))
    kept = g[nms_grasps(g, 0.03, 30.0)]
    assert 1 < len(kept) < n
    rescored = kept.copy()
    rescored[:, 0] = rng.random(len(kept))
    assert len(nms_grasps(rescored, 0.03, 30.0)) == len(kept)


def test_ece_and_reliability_bins_by_hand():
    p = np.array([0.05, 0.15, 0.12, 0.95, 1.0, 0.55])
    y = np.array([0, 1, 0, 1, 1, 0])
    r = calibration.reliability(p, y, n_bins=10)
    assert r["count"].tolist() == [1, 2, 0, 0, 0, 1, 0, 0, 0, 2]
    np.testing.assert_allclose(r["confidence"][[0, 1, 5, 9]], [0.05, 0.135, 0.55, 0.975])
    np.testing.assert_allclose(r["frequency"][[0, 1, 5, 9]], [0, 0.5, 0, 1])
    assert np.isnan(r["confidence"][2]) and np.isnan(r["frequency"][2])
    # ECE = (1 |0 - .05| + 2 |.5 - .135| + 1 |0 - .55| + 2 |1 - .975|) / 6
    assert r["ece"] == pytest.approx((0.05 + 2 * 0.365 + 0.55 + 2 * 0.025) / 6)
    perfect = calibration.reliability(np.array([0.0, 0.0, 1.0]), np.array([0, 0, 1]), n_bins=4)
    assert perfect["ece"] == 0.0
    with pytest.raises(Exception, match="0 or 1"):
        calibration.reliability(np.array([0.5]), np.array([-1]))


def test_prefetch_sdfs_makes_the_labelling_sdfs_in_threads(tmp_path):
    # Two watertight boxes without textured.sdf: made in 2 threads, cached on each mesh, the values
    # of gsj.labels.dexnet.sdf_of_mesh on a fresh copy; a box's SDF at its centre is minus half its
    # smallest side (20 mm box: -0.01). A model with textured.sdf on disk, or one made before, is left.
    import trimesh

    from gsj.labels import dexnet
    from gsj.labels.evaluate import model_sdf

    box, ball = trimesh.creation.box(extents=(0.02, 0.04, 0.06)), trimesh.creation.box(extents=(0.05, 0.03, 0.04))
    assert ap.prefetch_sdfs({0: box, 1: ball}, tmp_path, workers=2) == 2
    for mesh in (box, ball):
        got = mesh.metadata["_gsj_labels_cache"]["_gsj_dexnet_sdf"]
        ref = dexnet.sdf_of_mesh(mesh.copy())
        assert np.array_equal(got.data, ref.data) and np.array_equal(got.origin, ref.origin)
        assert model_sdf(mesh, 0) is got  # what the labelling reads
    sdf = box.metadata["_gsj_labels_cache"]["_gsj_dexnet_sdf"]
    centre = np.rint(-sdf.origin / sdf.resolution).astype(int)  # the grid point at the box's centre
    assert abs(sdf.data[tuple(centre)] - (-0.01)) < 1e-6
    (tmp_path / "models" / "002").mkdir(parents=True)
    (tmp_path / "models" / "002" / "textured.sdf").write_text("x")
    other, fresh = trimesh.creation.box(extents=(0.03, 0.03, 0.03)), trimesh.creation.box(extents=(0.03, 0.02, 0.03))
    # left: 0 and 1 (made), 2 (on disk); 3 alone is not worth a thread pool (the labelling makes it)
    assert ap.prefetch_sdfs({0: box, 1: ball, 2: other, 3: fresh}, tmp_path, workers=2) == 0
    assert "_gsj_labels_cache" not in other.metadata and "_gsj_labels_cache" not in fresh.metadata
