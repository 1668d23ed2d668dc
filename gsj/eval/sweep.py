"""Tables I-III of the paper over a whole threshold grid tau_score x tau_mu x tau_p, in one pass.

Labels follow ``gsj.labels.label_overconfidence``: a grasp is *eligible* at tau_score iff
est_score > tau_score; an eligible grasp is *overconfident* at tau_mu iff it collides, is
empty, has friction < 0 (ladder -1: fails at 1.2) or friction > tau_mu (inf = no contact),
else *confident*. The supervisor predicts overconfident iff p_overconfident > tau_p
("argmax" of a two-class softmax = tau_p 0.5). The positive class of Table II is
"overconfident"; Table III's remaining grasps are the eligible ones predicted confident.

How it scales: every threshold test is a comparison against a sorted grid, so each grasp
has three bin indices (k_s = #tau_score < est_score, j = #tau_mu < friction or M when bad,
k_p = #tau_p < p). A histogram over (k_s, j, k_p) -- a segment sum over fixed-size chunks
of grasps, so memory stays flat for 1e6+ grasps and nothing recompiles for a new N -- and
three cumulative sums give the confusion counts of every grid point at once; a vmapped
per-point function turns counts into metrics.

Every comparison is in float32, the dtype the numbers are stored in, exactly as the training
labels are made (``gsj.labels.label_overconfidence`` via ``gsj.records.loader.derive_labels``):
a stored value 0.4 equals the threshold 0.4, so a ladder 0.4 is confident at tau_mu = 0.4, an
est_score 0.4 is not labelled at tau_score = 0.4 and p = 0.5 is not "> 0.5". (In float64,
float32(0.4) = 0.4000000059604645 would read as "> 0.4".)
"""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np

from gsj.errors import GsjError, require

MU_LADDER = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
PAPER_POINT = dict(tau_score=0.4, tau_mu=0.4, tau_p=0.5)
CHUNK = 1 << 18

# Number of times each jitted function body was traced (tests prove the grid compiles once).
TRACE_COUNTS: collections.Counter = collections.Counter()

COUNT_KEYS = ("tp", "fp", "fn", "tn")
POINT_METRIC_KEYS = (
    "accuracy", "precision_overconfident", "recall_overconfident", "f1_overconfident",
    "precision_confident", "recall_confident", "f1_confident",
    "n_remaining", "remaining_overconfident_rate", "remaining_confident_rate")


def default_grid() -> dict[str, np.ndarray]:
    """The default thresholds: tau_score 0..1 step 0.05 (21), the mu ladder (6), tau_p 0..1 step 0.01 (101)."""
    return dict(tau_score=np.round(np.arange(21) * 0.05, 2).astype(np.float32),
                tau_mu=np.asarray(MU_LADDER, np.float32),
                tau_p=np.round(np.arange(101) * 0.01, 2).astype(np.float32))


def _check_grid(name: str, values) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float32).reshape(-1)
    require(arr.size >= 1, f"threshold grid {name} is empty: give at least one value")
    require(bool(np.all(np.isfinite(arr))), f"threshold grid {name} has non-finite values: {arr.tolist()}")
    require(bool(np.all(np.diff(arr) > 0)),
            f"threshold grid {name} must be strictly increasing, got {arr.tolist()}")
    return arr


def decimal_of(value) -> float:
    """The decimal a float32 grid value was written as (float32 0.4 -> 0.4)."""
    return round(float(value), 6)


def friction_of(preds: dict, friction: str) -> np.ndarray:
    """The friction column labels are made from: "ladder" -> min_friction_ladder, "continuous" -> min_friction."""
    keys = {"ladder": "min_friction_ladder", "continuous": "min_friction"}
    if friction not in keys:
        raise GsjError(f"friction={friction!r}: choose 'ladder' (the paper's) or 'continuous'")
    return preds[keys[friction]]


def _bin_indices(p, est_score, friction, bad, tau_score, tau_mu, tau_p):
    """(k_s, j, k_p) int32 per grasp; see the module docstring."""
    k_s = jnp.searchsorted(tau_score, est_score, side="left")
    j = jnp.searchsorted(tau_mu, friction, side="left")
    j = jnp.where(bad | (friction < 0), tau_mu.shape[0], j)  # -1 = fails at every mu
    k_p = jnp.searchsorted(tau_p, p, side="left")
    return k_s.astype(jnp.int32), j.astype(jnp.int32), k_p.astype(jnp.int32)


def _hist_chunk_impl(p, est_score, friction, bad, weight, tau_score, tau_mu, tau_p):
    TRACE_COUNTS["hist_chunk"] += 1
    n_s, n_m, n_t = tau_score.shape[0] + 1, tau_mu.shape[0] + 1, tau_p.shape[0] + 1
    k_s, j, k_p = _bin_indices(p, est_score, friction, bad, tau_score, tau_mu, tau_p)
    flat = (k_s * n_m + j) * n_t + k_p
    hist = jax.ops.segment_sum(weight, flat, num_segments=n_s * n_m * n_t)
    return hist.reshape(n_s, n_m, n_t)


_hist_chunk = jax.jit(_hist_chunk_impl)


def _point_metrics(tp, fp, fn, tn):
    """Table II/III figures of one grid point from its confusion counts (positive = overconfident)."""
    tp, fp, fn, tn = (x.astype(jnp.float32) for x in (tp, fp, fn, tn))

    def ratio(a, b):
        return jnp.where(b > 0, a / jnp.where(b > 0, b, 1.0), jnp.nan)

    eligible = tp + fp + fn + tn
    remaining = tn + fn
    return dict(
        accuracy=ratio(tp + tn, eligible),
        precision_overconfident=ratio(tp, tp + fp),
        recall_overconfident=ratio(tp, tp + fn),
        f1_overconfident=ratio(2 * tp, 2 * tp + fp + fn),
        precision_confident=ratio(tn, tn + fn),
        recall_confident=ratio(tn, tn + fp),
        f1_confident=ratio(2 * tn, 2 * tn + fn + fp),
        n_remaining=remaining,
        remaining_overconfident_rate=ratio(fn, remaining),
        remaining_confident_rate=ratio(tn, remaining))


def _grid_from_hist_impl(hist):
    """Counts and metrics of every (tau_score, tau_mu, tau_p) from the (S+1, M+1, T+1) histogram."""
    TRACE_COUNTS["grid_from_hist"] += 1
    n_m = hist.shape[1] - 1
    # eligible at s: k_s >= s + 1 (reverse cumulative sum over the score bins)
    g = jnp.flip(jnp.cumsum(jnp.flip(hist, 0), 0), 0)[1:]
    # confident at m: j <= m
    g_conf = jnp.cumsum(g, 1)[:, :n_m]

    def pred_over(x):  # predicted overconfident at t: k_p >= t + 1
        return jnp.flip(jnp.cumsum(jnp.flip(x, -1), -1), -1)[..., 1:]

    n_eligible = g.sum((1, 2))                                   # (S,)
    n_confident = g_conf.sum(2)                                  # (S, M)
    n_overconfident = n_eligible[:, None] - n_confident          # (S, M)
    n_pred_over = pred_over(g.sum(1))                            # (S, T)
    fp = pred_over(g_conf)                                       # (S, M, T) confident, predicted over
    tp = n_pred_over[:, None, :] - fp
    fn = n_overconfident[..., None] - tp
    tn = n_confident[..., None] - fp
    metrics = jax.vmap(jax.vmap(jax.vmap(_point_metrics)))(tp, fp, fn, tn)
    ne = n_eligible.astype(jnp.float32)[:, None]
    safe = jnp.where(ne > 0, ne, 1.0)
    out = dict(n_eligible=n_eligible, n_overconfident=n_overconfident, n_confident=n_confident,
               overconfident_rate=jnp.where(ne > 0, n_overconfident / safe, jnp.nan),
               confident_rate=jnp.where(ne > 0, n_confident / safe, jnp.nan),
               tp=tp, fp=fp, fn=fn, tn=tn)
    out.update(metrics)
    return out


_grid_from_hist = jax.jit(_grid_from_hist_impl)


def validate_sweep_inputs(p_overconfident, est_score, friction, collision, empty, source="predictions"):
    """Checks shapes/values of the per-grasp arrays; returns them as float32/bool (N,) arrays."""
    arrays = dict(p_overconfident=p_overconfident, est_score=est_score, friction=friction,
                  collision=collision, empty=empty)
    arrays = {k: np.asarray(v).reshape(-1) if np.ndim(v) <= 1 else np.asarray(v) for k, v in arrays.items()}
    for k, v in arrays.items():
        require(v.ndim == 1, f"{source}: {k} must be one value per grasp (N,), got shape {v.shape}")
    n = arrays["p_overconfident"].shape[0]
    for k, v in arrays.items():
        require(v.shape[0] == n, f"{source}: {k} has {v.shape[0]} values but p_overconfident has {n}")
    p = arrays["p_overconfident"].astype(np.float32)
    s = arrays["est_score"].astype(np.float32)
    f = arrays["friction"].astype(np.float32)
    require(not np.isnan(p).any(), f"{source}: p_overconfident has NaN values (re-run gsj eval)")
    require(bool(np.all((p >= 0) & (p <= 1))), f"{source}: p_overconfident must lie in [0, 1]")
    bad_s, bad_f = int((~np.isfinite(s)).sum()), int((np.isnan(f) | np.isneginf(f)).sum())
    require(bad_s == 0, f"{source}: est_score has {bad_s} non-finite (NaN or inf) values of {n}: they would count "
                        "as labelled (inf) or never (NaN); give finite estimated scores")
    require(bad_f == 0, f"{source}: friction has {bad_f} NaN or -inf values of {n} (use inf for 'no contact', "
                        "-1 for fails)")
    return p, s, f, arrays["collision"].astype(bool), arrays["empty"].astype(bool)


def sweep_counts_hist(p_overconfident, est_score, friction, collision, empty, *, tau_score, tau_mu, tau_p,
                      friction_kind: str = "ladder", chunk_size: int = CHUNK) -> np.ndarray:
    """The (S+1, M+1, T+1) int64 histogram of per-grasp bin indices (k_s, j, k_p), chunk by chunk.

    p_overconfident, est_score, friction: (N,) float; collision, empty: (N,) bool;
    tau_*: strictly increasing 1-D grids; friction_kind: "ladder" or "continuous" (checked and
    recorded; both compare the same way, in float32: a float32 ladder value is its decimal). Every chunk
    has exactly chunk_size rows (zero-weight padding), so the jitted histogram compiles once
    per grid shape whatever N is.
    """
    p, s, f, c, e = validate_sweep_inputs(p_overconfident, est_score, friction, collision, empty)
    ts, tm, tp = _check_grid("tau_score", tau_score), _check_grid("tau_mu", tau_mu), _check_grid("tau_p", tau_p)
    require(friction_kind in ("ladder", "continuous"),
            f"friction_kind={friction_kind!r}: expected 'ladder' or 'continuous'")
    bad = c | e
    n = p.shape[0]
    hist = np.zeros((ts.size + 1, tm.size + 1, tp.size + 1), np.int64)
    jts, jtm, jtp = jnp.asarray(ts), jnp.asarray(tm), jnp.asarray(tp)  # float32 (see the module docstring)
    for start in range(0, max(n, 1), chunk_size):
        stop = min(start + chunk_size, n)
        m = stop - start
        if m <= 0:
            break

        def pad(x, fill):
            out = np.full((chunk_size,), fill, dtype=x.dtype)
            out[:m] = x[start:stop]
            return out

        weight = np.zeros((chunk_size,), np.int32)
        weight[:m] = 1
        hist += np.asarray(_hist_chunk(pad(p, 0), pad(s, 0), pad(f, 0), pad(bad, False), weight, jts, jtm, jtp))
    return hist


def sweep(p_overconfident, est_score, friction, collision, empty, *, tau_score=None, tau_mu=None, tau_p=None,
          friction_kind: str = "ladder", chunk_size: int = CHUNK) -> dict[str, np.ndarray]:
    """Table I/II/III figures at every grid point (tau_score[s], tau_mu[m], tau_p[t]).

    p_overconfident: (N,) float in [0,1]; est_score: (N,); friction: (N,) ladder (-1 = fails;
    friction_kind="ladder") or continuous (inf = no contact; friction_kind="continuous");
    collision, empty: (N,) bool. tau_*: 1-D increasing grids
    (default: ``default_grid()``). Returns numpy arrays: the grids; n_total (); n_eligible (S,);
    n_overconfident, n_confident, overconfident_rate, confident_rate (S, M); tp, fp, fn, tn
    (S, M, T) int (positive = overconfident); accuracy, precision_/recall_/f1_overconfident,
    precision_/recall_/f1_confident, n_remaining, remaining_overconfident_rate,
    remaining_confident_rate (S, M, T) float32, NaN where a denominator is 0.
    """
    grid = default_grid()
    ts = _check_grid("tau_score", grid["tau_score"] if tau_score is None else tau_score)
    tm = _check_grid("tau_mu", grid["tau_mu"] if tau_mu is None else tau_mu)
    tp = _check_grid("tau_p", grid["tau_p"] if tau_p is None else tau_p)
    hist = sweep_counts_hist(p_overconfident, est_score, friction, collision, empty,
                             tau_score=ts, tau_mu=tm, tau_p=tp, friction_kind=friction_kind,
                             chunk_size=chunk_size)
    require(hist.sum() < 2 ** 31 - 1, "sweep: more than 2^31 grasps; split the predictions")
    out = {k: np.asarray(v) for k, v in _grid_from_hist(jnp.asarray(hist.astype(np.int32))).items()}
    out["n_remaining"] = out["n_remaining"].astype(np.int64)
    out.update(tau_score=ts, tau_mu=tm, tau_p=tp, n_total=np.asarray(int(hist.sum()), np.int64))
    return out


def labels_at(est_score, friction, collision, empty, tau_score: float, tau_mu: float,
              friction_kind: str = "ladder") -> np.ndarray:
    """(N,) int8 labels at one point, as training derives them: -1 ineligible, 0 confident, 1 overconfident.

    ``gsj.labels.label_overconfidence`` (float32 comparisons), the ladder snapped to its
    decimals first, as ``gsj.records.loader.derive_labels`` does.
    """
    from gsj.labels import label_overconfidence
    f = np.asarray(friction)
    if friction_kind == "ladder":
        f = np.round(f.astype(np.float64), 6)
    return np.asarray(label_overconfidence(est_score, f, collision, empty, tau_score=decimal_of(tau_score),
                                           tau_mu=decimal_of(tau_mu))).astype(np.int8)


def grid_index(grid: dict, name: str, value: float) -> int:
    """Index of ``value`` in grid[name] (float32 match); GsjError listing the grid if absent."""
    values = np.asarray(grid[name], np.float32)
    hits = np.nonzero(np.isclose(values, np.float32(value), rtol=0, atol=1e-6))[0]
    if hits.size == 0:
        raise GsjError(f"{name}={value} is not on the sweep grid ({', '.join(f'{v:g}' for v in values)}); "
                       f"add it to the config's {name} list")
    return int(hits[0])


def _tau(value) -> float:
    """A float32 threshold as the decimal it was written as (0.4, not 0.4000000059604645)."""
    return decimal_of(value)


def point(grid: dict, tau_score: float, tau_mu: float, tau_p: float) -> dict:
    """All scalars of one grid point (Table I counts/rates + Table II/III figures) as Python numbers."""
    s, m, t = grid_index(grid, "tau_score", tau_score), grid_index(grid, "tau_mu", tau_mu), \
        grid_index(grid, "tau_p", tau_p)
    out = dict(tau_score=_tau(grid["tau_score"][s]), tau_mu=_tau(grid["tau_mu"][m]),
               tau_p=_tau(grid["tau_p"][t]), n_total=int(grid["n_total"]),
               n_eligible=int(grid["n_eligible"][s]))
    for k in ("n_overconfident", "n_confident"):
        out[k] = int(grid[k][s, m])
    for k in ("overconfident_rate", "confident_rate"):
        out[k] = float(grid[k][s, m])
    for k in COUNT_KEYS + ("n_remaining",):
        out[k] = int(grid[k][s, m, t])
    for k in POINT_METRIC_KEYS:
        if k != "n_remaining":
            out[k] = float(grid[k][s, m, t])
    out.update(derived_figures(out))
    return out


def derived_figures(pt: dict) -> dict:
    """Headline figures of one point: lift, kept fraction of the confident grasps, majority baseline.

    lift = confident rate after / before filtering; kept_confident_fraction = confident grasps
    kept / confident grasps (= recall of the confident class); kept_fraction = remaining /
    labelled; majority_class and majority_accuracy = the constant predictor of the larger class.
    NaN where undefined.
    """
    nan = float("nan")
    before, after = pt["confident_rate"], pt["remaining_confident_rate"]
    n_e, n_o, n_c = pt["n_eligible"], pt["n_overconfident"], pt["n_confident"]
    return dict(
        lift=after / before if before and before == before and after == after else nan,
        kept_confident_fraction=pt["tn"] / n_c if n_c else nan,
        kept_fraction=pt["n_remaining"] / n_e if n_e else nan,
        majority_class="overconfident" if n_o >= n_c else "confident",
        majority_accuracy=max(n_o, n_c) / n_e if n_e else nan)


def choose_tau_p(grid: dict, tau_score: float, tau_mu: float, min_recall_confident: float = 0.5) -> float | None:
    """tau_p maximising the confident rate after filtering subject to recall(confident) >= min_recall.

    Ties go to the larger recall, then the smaller tau_p. None if no tau_p meets the recall.
    """
    s, m = grid_index(grid, "tau_score", tau_score), grid_index(grid, "tau_mu", tau_mu)
    rate = np.asarray(grid["remaining_confident_rate"][s, m], np.float64)
    recall = np.asarray(grid["recall_confident"][s, m], np.float64)
    ok = np.isfinite(rate) & np.isfinite(recall) & (recall >= min_recall_confident - 1e-9)
    if not ok.any():
        return None
    rate = np.where(ok, rate, -np.inf)
    best = np.nonzero(rate == rate.max())[0]
    best = best[recall[best] == recall[best].max()]
    return _tau(grid["tau_p"][best[0]])


def baselines(grid: dict, tau_score: float, tau_mu: float) -> dict[str, dict]:
    """The two constant predictors at (tau_score, tau_mu): "all overconfident" and "all confident".

    All overconfident keeps nothing (no remaining grasps: rates undefined = NaN); all confident
    keeps every eligible grasp (rates = Table I). Same keys as ``point`` (tau_p = NaN).
    """
    s, m = grid_index(grid, "tau_score", tau_score), grid_index(grid, "tau_mu", tau_mu)
    n_o, n_c = int(grid["n_overconfident"][s, m]), int(grid["n_confident"][s, m])
    out = {}
    for name, (tp, fp, fn, tn) in {"all overconfident": (n_o, n_c, 0, 0),
                                   "all confident": (0, 0, n_o, n_c)}.items():
        vals = {k: float(v) for k, v in _point_metrics(*(jnp.asarray(x) for x in (tp, fp, fn, tn))).items()}
        vals["n_remaining"] = int(tn + fn)
        out[name] = dict(tau_score=_tau(grid["tau_score"][s]), tau_mu=_tau(grid["tau_mu"][m]), tau_p=float("nan"),
                         n_total=int(grid["n_total"]), n_eligible=n_o + n_c, n_overconfident=n_o,
                         n_confident=n_c, overconfident_rate=float(grid["overconfident_rate"][s, m]),
                         confident_rate=float(grid["confident_rate"][s, m]), tp=tp, fp=fp, fn=fn, tn=tn, **vals)
        out[name].update(derived_figures(out[name]))
    return out
