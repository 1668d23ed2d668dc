"""Paired comparison of two estimators on the same held-out views, with the scene as the unit.

The quality tables (benchmarks/_quality.py) give each estimator's top-50 good and AP per view. Two
estimators run on the same views are compared view by view, but views of one scene share its
objects and clutter: their differences are not independent draws. So the differences are first
averaged within each scene (d_s, one per scene), and the mean difference gets a Student-t
interval over the S scenes (S - 1 degrees of freedom), the paired t-test on scene means. The
views where A is above, level with and below B are counted beside it (a sign count, not a test).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from gsj.errors import require


def paired_by_scene(a, b, scenes, level: float = 0.95) -> dict:
    """``a``, ``b``: (V,) per-view figures of two estimators on the same V views; ``scenes``: (V,)
    the scene of each view. Returns {scenes, views, mean_a, mean_b, diff (mean over scenes of
    d_s), low, high (the ``level`` t-interval of diff; None with one scene), p (two-sided paired t
    on the d_s; None with one scene or when every d_s is equal), scene_diffs {scene: d_s},
    views_above, views_level, views_below}."""
    a, b, scenes = (np.asarray(x) for x in (a, b, scenes))
    require(a.shape == b.shape == scenes.shape and a.ndim == 1 and a.size > 0,
            f"paired_by_scene: per-view figures of the same views expected, got shapes {a.shape}, {b.shape}, "
            f"{scenes.shape}")
    require(0.0 < level < 1.0, f"paired_by_scene: level={level}: give a confidence level in (0, 1)")
    ids, inv = np.unique(scenes, return_inverse=True)
    n = np.bincount(inv).astype(np.float64)
    d = np.bincount(inv, weights=a.astype(np.float64) - b.astype(np.float64)) / n
    s = len(ids)
    diff = float(d.mean())
    low = high = p = None
    if s > 1:
        se = float(d.std(ddof=1)) / np.sqrt(s)
        half = float(stats.t.ppf(0.5 + level / 2.0, s - 1)) * se
        low, high = float(diff - half), float(diff + half)
        if se > 0:
            p = float(2.0 * stats.t.sf(abs(diff) / se, s - 1))
    return dict(scenes=int(s), views=int(a.size),
                mean_a=float(a.astype(np.float64).mean()), mean_b=float(b.astype(np.float64).mean()),
                diff=diff, low=low, high=high, p=p,
                scene_diffs={int(k) if np.issubdtype(ids.dtype, np.integer) else str(k): float(v)
                             for k, v in zip(ids, d)},
                views_above=int((a > b).sum()), views_level=int((a == b).sum()), views_below=int((a < b).sum()))
