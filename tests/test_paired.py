"""gsj.eval.paired: the scene-level paired comparison of two estimators' per-view figures, against
a hand-computed table and scipy's own paired t-test on the scene means."""

import numpy as np
import pytest
from scipy import stats

from gsj.errors import GsjError
from gsj.eval.paired import paired_by_scene


def test_hand_computed_two_scenes():
    # scene 7: views (0.6 - 0.5, 0.4 - 0.4) -> d = 0.05; scene 3: (0.8 - 0.5, 0.7 - 0.6, 0.5 - 0.7) -> d = 0.2 / 3
    a = [0.6, 0.4, 0.8, 0.7, 0.5]
    b = [0.5, 0.4, 0.5, 0.6, 0.7]
    r = paired_by_scene(a, b, [7, 7, 3, 3, 3])
    assert r["scene_diffs"] == pytest.approx({3: 0.2 / 3, 7: 0.05})
    diff = (0.05 + 0.2 / 3) / 2
    assert r["diff"] == pytest.approx(diff)
    # two scene means: sd = |d1 - d2| / sqrt(2), se = sd / sqrt(2) = |d1 - d2| / 2; t(0.975, 1) = 12.7062
    half = 12.7062047 * abs(0.05 - 0.2 / 3) / 2
    assert (r["low"], r["high"]) == pytest.approx((diff - half, diff + half), abs=1e-6)
    assert (r["views_above"], r["views_level"], r["views_below"]) == (3, 1, 1)
    assert (r["scenes"], r["views"], r["mean_a"], r["mean_b"]) == (2, 5, pytest.approx(0.6), pytest.approx(0.54))


def test_matches_scipy_paired_t_on_scene_means():
    rng = np.random.default_rng(3)
    scenes = np.repeat(np.arange(10), rng.integers(2, 7, 10))
    a = rng.random(len(scenes))
    b = a - 0.05 + 0.1 * rng.random(len(scenes))
    r = paired_by_scene(a, b, scenes, level=0.9)
    ma = np.array([a[scenes == s].mean() for s in range(10)])
    mb = np.array([b[scenes == s].mean() for s in range(10)])
    t = stats.ttest_rel(ma, mb)
    ci = t.confidence_interval(0.9)
    assert r["p"] == pytest.approx(t.pvalue)
    assert (r["low"], r["high"]) == pytest.approx((ci.low, ci.high))
    # a view-level t-test (views as independent) is not what it computes: scenes are the unit
    assert r["p"] != pytest.approx(stats.ttest_rel(a, b).pvalue)


def test_one_scene_has_no_interval_and_equal_differences_no_p():
    r = paired_by_scene([0.5, 0.7], [0.4, 0.6], [1, 1])
    assert r["diff"] == pytest.approx(0.1) and r["low"] is None and r["p"] is None
    r = paired_by_scene([0.5, 0.7], [0.4, 0.6], [1, 2])
    assert r["low"] == pytest.approx(0.1) and r["high"] == pytest.approx(0.1) and r["p"] is None


@pytest.mark.parametrize("a, b, s, level, msg", [([0.1, 0.2], [0.1], [1, 2], 0.95, "same views"),
                                                  ([], [], [], 0.95, "same views"),
                                                  ([0.1], [0.2], [1], 1.5, "level=1.5")])
def test_bad_input_is_one_clear_error(a, b, s, level, msg):
    with pytest.raises(GsjError, match=msg):
        paired_by_scene(a, b, s, level)
