"""Threshold sweep: N predictions x the default grid (21 tau_score x 6 tau_mu x 101 tau_p), against NumPy.

Run:  .venv/bin/python benchmarks/sweep.py [--n 1000000] [--loop-points 40]

Every timed call is warmed up once, then the four are timed alternately, REPS (5) rounds, medians:
- figures.sweep_s: ``gsj.eval.sweep.sweep`` (input checks, jitted histogram + cumulative sums,
  compiled; Tables I-III at all 12,726 grid points); figures.compile_s: its first call.
- baseline.numpy_s (the fair baseline): the same algorithm in NumPy (:func:`numpy_sweep`: bin
  indices by ``np.searchsorted``, one ``np.bincount`` histogram, the same cumulative sums, the
  same metrics), asserted to give identical tp/fp/fn/tn at every grid point.
- baseline.read_floor_s: the memory-read floor, one pass over the input arrays (p, est_score,
  friction float32, collision, empty bool: 14 bytes per prediction), a sum over 8-byte words.
- baseline.old_loop_s_extrapolated: the OLD baseline (kept beside the fair ones for one run, to
  show the change): a loop over grid points recomputing labels over all N at each point,
  timed on --loop-points random points and extrapolated to the grid. It is not a fair
  baseline: labels depend only on the 126 (tau_score, tau_mu) pairs.
ratio.numpy_over_sweep = numpy_s / sweep_s; ratio.sweep_over_read_floor = sweep_s / read_floor_s.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from _common import REPS, emit, interleaved, median  # noqa: E402

from gsj.eval import sweep  # noqa: E402

LADDER = np.array([0.2, 0.4, 0.6, 0.8, 1.0, 1.2, -1.0], np.float32)


def make_predictions(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return dict(p=rng.random(n, dtype=np.float32), s=rng.random(n, dtype=np.float32), f=rng.choice(LADDER, n),
                c=rng.random(n) < 0.15, e=rng.random(n) < 0.05)


def numpy_sweep(p, s, f, c, e, ts, tm, tp) -> dict:
    """gsj's sweep algorithm in plain NumPy: counts and Table II/III metrics at every grid point.

    p, s, f: (N,) float32; c, e: (N,) bool; ts, tm, tp: float32 grids -> tp/fp/fn/tn (S, M, T)
    int64 and the metrics (S, M, T) float64 (NaN where a denominator is 0).
    """
    S, M, T = ts.size, tm.size, tp.size
    k_s = np.searchsorted(ts, s, side="left")                      # thresholds below est_score
    j = np.where(c | e | (f < 0), M, np.searchsorted(tm, f, side="left"))
    k_p = np.searchsorted(tp, p, side="left")
    hist = np.bincount((k_s * (M + 1) + j) * (T + 1) + k_p, minlength=(S + 1) * (M + 1) * (T + 1))
    hist = hist.reshape(S + 1, M + 1, T + 1)
    g = np.cumsum(hist[::-1], 0)[::-1][1:]                         # eligible at s
    g_conf = np.cumsum(g, 1)[:, :M]                                # confident at m
    pred_over = lambda x: np.cumsum(x[..., ::-1], -1)[..., ::-1][..., 1:]   # noqa: E731
    fp = pred_over(g_conf)
    tp_ = pred_over(g.sum(1))[:, None, :] - fp
    fn = (g.sum((1, 2))[:, None] - g_conf.sum(2))[..., None] - tp_
    tn = g_conf.sum(2)[..., None] - fp
    with np.errstate(invalid="ignore", divide="ignore"):
        div = lambda a, b: np.where(b > 0, a / np.where(b > 0, b, 1), np.nan)  # noqa: E731
        metrics = dict(accuracy=div(tp_ + tn, tp_ + fp + fn + tn), precision_overconfident=div(tp_, tp_ + fp),
                       recall_overconfident=div(tp_, tp_ + fn), f1_overconfident=div(2 * tp_, 2 * tp_ + fp + fn),
                       precision_confident=div(tn, tn + fn), recall_confident=div(tn, tn + fp),
                       f1_confident=div(2 * tn, 2 * tn + fn + fp), remaining_confident_rate=div(tn, tn + fn))
    return dict(tp=tp_, fp=fp, fn=fn, tn=tn, **metrics)


def read_floor(arrays) -> int:
    """One pass over every input byte (8-byte words, summed): the memory-read floor."""
    return sum(int(np.sum(a.view(np.uint64), dtype=np.uint64)) for a in arrays)


def loop_inputs(d: dict) -> dict:
    """The old loop's inputs (float32 as stored), with bad = collision | empty computed once."""
    return dict(s=d["s"], p=d["p"], f=d["f"], bad=d["c"] | d["e"])


def loop_point(d: dict, ts: np.float32, tm: np.float32, tp: np.float32) -> dict:
    """OLD baseline: one grid point recomputed over all N grasps (float32 comparisons)."""
    eligible = d["s"] > ts
    over = eligible & (d["bad"] | (d["f"] < 0) | (d["f"] > tm))
    conf = eligible & ~over
    pred = d["p"] > tp
    tp_, fp = np.count_nonzero(over & pred), np.count_nonzero(conf & pred)
    fn, tn = np.count_nonzero(over & ~pred), np.count_nonzero(conf & ~pred)
    n_e = tp_ + fp + fn + tn
    div = lambda a, b: a / b if b else float("nan")  # noqa: E731
    return dict(tp=tp_, fp=fp, fn=fn, tn=tn, accuracy=div(tp_ + tn, n_e), precision_overconfident=div(tp_, tp_ + fp),
                recall_overconfident=div(tp_, tp_ + fn), f1_overconfident=div(2 * tp_, 2 * tp_ + fp + fn),
                precision_confident=div(tn, tn + fn), recall_confident=div(tn, tn + fp),
                f1_confident=div(2 * tn, 2 * tn + fn + fp), remaining_confident_rate=div(tn, tn + fn),
                confident_rate=div(tn + fp, n_e))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--loop-points", type=int, default=40)
    ap.add_argument("--reps", type=int, default=REPS)
    args = ap.parse_args()
    d = make_predictions(args.n)
    grid = sweep.default_grid()
    ts, tm, tp = grid["tau_score"], grid["tau_mu"], grid["tau_p"]
    n_points = ts.size * tm.size * tp.size

    def run():
        return sweep.sweep(d["p"], d["s"], d["f"], d["c"], d["e"])

    t0 = time.perf_counter()
    result = run()
    compile_s = time.perf_counter() - t0

    ref = numpy_sweep(d["p"], d["s"], d["f"], d["c"], d["e"], ts, tm, tp)
    for key in sweep.COUNT_KEYS:   # identical counts at every grid point
        assert np.array_equal(np.asarray(result[key], np.int64), ref[key]), key
    for key in ("accuracy", "f1_overconfident", "remaining_confident_rate"):
        np.testing.assert_allclose(result[key], ref[key], rtol=1e-5, atol=1e-6, equal_nan=True)

    rng = np.random.default_rng(1)
    idx = [tuple(int(rng.integers(grid[k].size)) for k in ("tau_score", "tau_mu", "tau_p"))
           for _ in range(args.loop_points)]
    d_loop = loop_inputs(d)
    for i, j, k in idx:   # the old loop gives the same answer at its points
        pt = loop_point(d_loop, ts[i], tm[j], tp[k])
        for key in sweep.COUNT_KEYS:
            assert int(result[key][i, j, k]) == pt[key], (key, i, j, k)

    arrays = [d["p"], d["s"], d["f"], d["c"], d["e"]]
    times = interleaved({
        "sweep": run,
        "numpy": lambda: numpy_sweep(d["p"], d["s"], d["f"], d["c"], d["e"], ts, tm, tp),
        "floor": lambda: read_floor(arrays),
        "old_loop": lambda: [loop_point(d_loop, ts[i], tm[j], tp[k]) for i, j, k in idx],
    }, reps=args.reps)
    sweep_s, numpy_s, floor_s = (median(times[k]) for k in ("sweep", "numpy", "floor"))
    loop_per_point = median(times["old_loop"]) / len(idx)
    loop_s = loop_per_point * n_points
    nbytes = sum(a.nbytes for a in arrays)
    emit("sweep",
         figures=dict(n_predictions=args.n, grid_points=n_points, sweep_s=round(sweep_s, 4),
                      compile_s=round(compile_s, 3), predictions_x_points_per_s=round(args.n * n_points / sweep_s),
                      reps=args.reps),
         baseline=dict(numpy_s=round(numpy_s, 4), numpy_counts_identical=True,
                       read_floor_s=round(floor_s, 5), read_floor_bytes=nbytes,
                       read_floor_gb_per_s=round(nbytes / floor_s / 1e9, 2),
                       old_loop_s_extrapolated=round(loop_s, 2), old_loop_s_per_point=round(loop_per_point, 5),
                       old_loop_points_timed=len(idx)),
         ratio=dict(numpy_over_sweep=round(numpy_s / sweep_s, 2), sweep_over_read_floor=round(sweep_s / floor_s, 1),
                    numpy_over_read_floor=round(numpy_s / floor_s, 1),
                    old_loop_over_sweep=round(loop_s / sweep_s, 1)))


if __name__ == "__main__":
    main()
