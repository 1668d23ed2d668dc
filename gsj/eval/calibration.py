"""Calibration of p_overconfident: the reliability diagram and the expected calibration error (ECE).

Over the labelled grasps of a split (est_score > tau_score, the labels of
``gsj.eval.sweep.labels_at``: 1 overconfident, 0 confident), p is binned into n_bins equal
bins of [0, 1] (bin b holds b/n <= p < (b+1)/n, the last one closed at 1). Per bin: the count,
the mean p (confidence) and the fraction that is overconfident (frequency);
ECE = sum_b (count_b / N) |frequency_b - confidence_b| (Naeini et al. 2015; Guo et al. 2017).
A calibrated supervisor has frequency = confidence in every bin and ECE 0.

How it scales: one bin index per grasp and three ``np.bincount`` calls; no loop over grasps or bins.
"""

from __future__ import annotations

import numpy as np

from gsj.errors import require


def reliability(p, label, n_bins: int = 10) -> dict:
    """Reliability bins and ECE of probabilities p (N,) in [0, 1] against labels (N,) in {0, 1}.

    Returns dict(edges (n_bins+1,), count (n_bins,) int64, confidence (n_bins,) mean p, NaN when
    empty, frequency (n_bins,) fraction of label 1, NaN when empty, ece float (NaN when N = 0), n int).
    """
    p = np.asarray(p, np.float64).reshape(-1)
    y = np.asarray(label).reshape(-1)
    require(p.shape == y.shape, f"reliability: p has {p.shape[0]} values, label {y.shape[0]}")
    require(int(n_bins) >= 1, f"n_bins={n_bins}: must be >= 1")
    require(not np.isnan(p).any() and bool(np.all((p >= 0) & (p <= 1))), "reliability: p must lie in [0, 1]")
    require(bool(np.all((y == 0) | (y == 1))), "reliability: labels must be 0 or 1 (pass the labelled grasps only)")
    n_bins = int(n_bins)
    b = np.minimum((p * n_bins).astype(np.int64), n_bins - 1)
    count = np.bincount(b, minlength=n_bins).astype(np.int64)
    sum_p = np.bincount(b, weights=p, minlength=n_bins)
    sum_y = np.bincount(b, weights=y.astype(np.float64), minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.where(count > 0, sum_p / np.maximum(count, 1), np.nan)
        freq = np.where(count > 0, sum_y / np.maximum(count, 1), np.nan)
    n = int(count.sum())
    ece = float(np.sum(np.abs(sum_y - sum_p)) / n) if n else float("nan")  # = sum_b n_b/N |freq_b - conf_b|
    return dict(edges=np.linspace(0.0, 1.0, n_bins + 1), count=count, confidence=conf, frequency=freq,
                ece=ece, n=n)


def split_reliability(preds: dict, *, tau_score: float = 0.4, tau_mu: float = 0.4, friction: str = "ladder",
                      n_bins: int = 10) -> dict:
    """``reliability`` of a predictions dict's labelled grasps at (tau_score, tau_mu)."""
    from gsj.eval import sweep
    lab = sweep.labels_at(preds["est_score"], sweep.friction_of(preds, friction), preds["collision"],
                          preds["empty"], tau_score, tau_mu, friction)
    keep = lab >= 0
    return reliability(np.asarray(preds["p_overconfident"])[keep], lab[keep], n_bins)
