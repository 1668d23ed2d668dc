"""Figures of the evaluation: Fig. 1 cross-score matrix, PR curves, threshold heatmaps, training curves.

Each ``*_figure`` function returns a matplotlib ``Figure`` made without pyplot (no global
backend is set or needed, so importing this module leaves a notebook's backend alone); ``save_png``
writes one atomically.
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.figure import Figure

from gsj import atomic
from gsj.errors import require
from gsj.eval.sweep import grid_index


def _subplots(nrows: int = 1, ncols: int = 1, *, figsize, **kw):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


def png_bytes(fig, dpi: int = 120) -> bytes:
    """fig as PNG bytes (notebooks show them with IPython.display.Image, whatever the backend)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def save_png(fig, path, dpi: int = 120) -> None:
    """Writes fig as a PNG at path (atomic) and closes it."""
    atomic.write_bytes(path, png_bytes(fig, dpi))


def cross_score_figure(matrix: dict, title: str = "", tau_score: float | None = None,
                       tau_mu: float | None = None):
    """Fig. 1: log-scaled counts, est. score bins left->right, stable friction at the top.

    matrix: ``tables.cross_score_matrix`` output. Dashed lines mark the labelling thresholds.
    """
    fig, ax = _subplots(figsize=(7.5, 4.2))
    _draw_cross_score(fig, ax, matrix, title or "cross-score matrix", tau_score, tau_mu)
    return fig


def cross_score_grid(panels: list[tuple[str, dict]], ncols: int = 2, tau_score: float | None = None,
                     tau_mu: float | None = None):
    """Several Fig. 1 matrices side by side (e.g. one per estimator-camera pair, as the paper's Fig. 1).

    panels: (title, ``tables.cross_score_matrix`` output) per panel, filled row by row; each panel
    has its own colour scale (its counts' log10 range), as ``cross_score_figure``.
    """
    n = len(panels)
    require(n > 0, "cross_score_grid: no panels")
    ncols = max(1, min(int(ncols), n))
    nrows = -(-n // ncols)
    fig, axes = _subplots(nrows, ncols, figsize=(7.5 * ncols, 4.2 * nrows), squeeze=False)
    for ax, (title, matrix) in zip(axes.flat, panels):
        _draw_cross_score(fig, ax, matrix, title, tau_score, tau_mu)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.subplots_adjust(hspace=0.45, wspace=0.3)
    return fig


def _draw_cross_score(fig, ax, matrix: dict, title: str, tau_score: float | None, tau_mu: float | None) -> None:
    counts = np.asarray(matrix["counts"], np.float64)
    edges = np.asarray(matrix["score_edges"])
    labels = [str(s) for s in matrix["row_labels"]]
    im = ax.imshow(np.log10(counts + 1), cmap="Greys", aspect="auto",
                   extent=(edges[0], edges[-1], len(labels) - 0.5, -0.5))
    logc = np.log10(counts + 1)
    lo, hi = float(logc.min()), float(logc.max())
    for r in range(counts.shape[0]):
        for c in range(counts.shape[1]):
            if counts[r, c] > 0:
                v = (logc[r, c] - lo) / max(hi - lo, 1e-9)  # position on the colour scale
                ax.text((edges[c] + edges[c + 1]) / 2, r, f"{int(counts[r, c])}", ha="center", va="center",
                        fontsize=6, color="white" if v > 0.6 else "black")
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels)
    ax.set_xticks(edges)
    ax.set_xticklabels([f"{e:.1f}" for e in edges], fontsize=7)
    ax.set_xlabel("estimated grasp score")
    ax.set_ylabel("ground-truth friction (force closure)")
    if tau_score is not None:
        ax.axvline(tau_score, color="tab:red", ls="--", lw=1)
    if tau_mu is not None:
        mus = [float(s.split()[1]) for s in labels if s.startswith("mu ")]
        row = np.searchsorted(np.asarray(mus, np.float32), np.float32(tau_mu), side="right") - 0.5
        ax.axhline(row, color="tab:red", ls="--", lw=1)
    fig.colorbar(im, ax=ax, label="log10(count + 1)")
    ax.set_title(title)


def pr_figure(grid: dict, tau_score: float, tau_mu: float, marks: dict[str, float] | None = None, title: str = ""):
    """Precision-recall of both classes over tau_p at (tau_score, tau_mu); marks: name -> tau_p."""
    s, m = grid_index(grid, "tau_score", tau_score), grid_index(grid, "tau_mu", tau_mu)
    fig, ax = _subplots(figsize=(5.5, 4.5))
    for cls, color in (("overconfident", "tab:red"), ("confident", "tab:green")):
        rec = np.asarray(grid[f"recall_{cls}"][s, m])
        pre = np.asarray(grid[f"precision_{cls}"][s, m])
        ok = np.isfinite(rec) & np.isfinite(pre)
        ax.plot(rec[ok], pre[ok], "-", color=color, label=f"{cls}")
        base = grid[f"n_{cls}"][s, m] / max(int(grid["n_eligible"][s]), 1)
        ax.axhline(base, color=color, ls=":", lw=1, label=f"{cls}: constant predictor ({base:.2f})")
        for name, tp in (marks or {}).items():
            t = grid_index(grid, "tau_p", tp)
            if np.isfinite(rec[t]) and np.isfinite(pre[t]):
                ax.plot(rec[t], pre[t], "o", color=color)
                ax.annotate(f"{name} (p>{tp:g})", (rec[t], pre[t]), fontsize=7, xytext=(4, 4),
                            textcoords="offset points")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(title or f"PR over tau_p (tau_score={tau_score:g}, tau_mu={tau_mu:g})")
    return fig


def heatmap_figure(grid: dict, tau_p: float, title: str = ""):
    """Confident rate before and after filtering at tau_p, over (tau_score rows, tau_mu columns)."""
    t = grid_index(grid, "tau_p", tau_p)
    before = np.asarray(grid["confident_rate"], np.float64)
    after = np.asarray(grid["remaining_confident_rate"][:, :, t], np.float64)
    ts, tm = np.asarray(grid["tau_score"]), np.asarray(grid["tau_mu"])
    fig, axes = _subplots(1, 2, figsize=(9, 5), sharey=True)
    for ax, data, name in ((axes[0], before, "before filtering"), (axes[1], after, f"after filtering (p > {tau_p:g})")):
        im = ax.imshow(np.ma.masked_invalid(data), origin="lower", aspect="auto", cmap="viridis",
                       vmin=0, vmax=1)
        ax.set_xticks(range(len(tm)))
        ax.set_xticklabels([f"{v:g}" for v in tm])
        step = max(1, len(ts) // 11)
        ax.set_yticks(range(0, len(ts), step))
        ax.set_yticklabels([f"{v:.2f}" for v in ts[::step]])
        ax.set_xlabel("tau_mu (friction threshold)")
        ax.set_title(f"confident rate {name}", fontsize=9)
        for i in range(len(ts)):
            for j in range(len(tm)):
                if np.isfinite(data[i, j]) and i % step == 0:
                    ax.text(j, i, f"{data[i, j]:.2f}", ha="center", va="center", fontsize=6, color="white")
    axes[0].set_ylabel("tau_score (estimated-score threshold)")
    fig.colorbar(im, ax=axes, label="confident rate")
    if title:
        fig.suptitle(title)
    return fig


def _curve_group(key: str) -> str | None:
    """The panel a metrics.jsonl key is drawn in (None: not drawn)."""
    name = key.split("/")[-1]
    if name == "count":
        return None
    for cls in ("overconfident", "confident"):
        if name.startswith(cls + "_") and not name.endswith("accuracy"):
            return f"{cls}: precision / recall / F1"
    if name == "loss":
        return "loss"
    if "accuracy" in name:
        return "accuracy"
    if name == "lr":
        return "learning rate"
    return key


def training_curves_figure(rows: list[dict], keys: list[str] | None = None):
    """Training curves from metrics.jsonl rows (dicts with "step"): related keys share a panel.

    Panels: loss (train/test), accuracy (incl. the majority baseline and per-class accuracy),
    precision/recall/F1 per class, learning rate, then any other key alone; ``keys`` limits
    the keys drawn. Missing or NaN values leave gaps.
    """
    numeric = sorted({k for r in rows for k, v in r.items()
                      if k != "step" and isinstance(v, (int, float)) and not isinstance(v, bool)})
    keys = [k for k in (keys or numeric) if k in numeric]
    groups: dict[str, list[str]] = {}
    for k in keys:
        g = _curve_group(k)
        if g is not None:
            groups.setdefault(g, []).append(k)
    order = ["loss", "accuracy", "overconfident: precision / recall / F1", "confident: precision / recall / F1",
             "learning rate"]
    names = [g for g in order if g in groups] + [g for g in groups if g not in order]
    n = max(len(names), 1)
    cols = min(3, n)
    nrows = (n + cols - 1) // cols
    fig, axes = _subplots(nrows, cols, figsize=(4.5 * cols, 3.0 * nrows), squeeze=False)
    for ax, g in zip(axes.ravel(), names):
        for key in groups[g]:
            pts = [(r["step"], r[key]) for r in rows if key in r and "step" in r]
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, ".-", ms=3, label=key)
        ax.set_title(g, fontsize=9)
        ax.set_xlabel("step")
        if len(groups[g]) > 1 or g != groups[g][0]:
            ax.legend(fontsize=6)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    return fig


def crop_examples_figure(rows: dict, titles: list[str] | None = None, max_examples: int = 6):
    """Per example: the depth crop (choose pixels dotted) and the points in the grasp frame with the gripper.

    rows: dict with points (K,P,3) grasp frame metres, mask (K,P), choose (K,P) flat crop index
    (-1 none), depth (K,S,S) uint16 mm (or float metres), grasp (K,17). Points are shown from
    above the gripper (approach x right, closing axis y up), coloured by height z.
    """
    n = min(len(rows["points"]), max_examples)
    fig, axes = _subplots(2, max(n, 1), figsize=(3.0 * max(n, 1), 6.0), squeeze=False)
    for i in range(n):
        depth = np.asarray(rows["depth"][i])
        depth_m = depth.astype(np.float64) / 1000.0 if depth.dtype.kind in "ui" else depth.astype(np.float64)
        ax = axes[0, i]
        ax.imshow(np.ma.masked_where(depth_m <= 0, depth_m), cmap="viridis")
        s = depth.shape[1]
        ch = np.asarray(rows["choose"][i])
        ch = ch[(ch >= 0) & np.asarray(rows["mask"][i], bool)]
        ax.plot(ch % s, ch // s, ".", color="red", ms=2, alpha=0.6)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(titles[i] if titles else f"#{i}", fontsize=8)
        ax = axes[1, i]
        m = np.asarray(rows["mask"][i], bool)
        pts = np.asarray(rows["points"][i])[m]
        ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=2, cmap="coolwarm")
        g = np.asarray(rows["grasp"][i])
        w, d = float(g[1]), float(g[3])
        # fingers along x from -0.02 (base) to depth at y = +-width/2; palm at x = -0.02
        for y in (-w / 2, w / 2):
            ax.plot([-0.02, d], [y, y], "k-", lw=2)
        ax.plot([-0.02, -0.02], [-w / 2, w / 2], "k-", lw=2)
        ax.set_aspect("equal")
        ax.set_xlabel("approach x (m)", fontsize=7)
        ax.set_ylabel("closing y (m)", fontsize=7)
        ax.tick_params(labelsize=6)
    if n == 0:
        axes[0, 0].set_title("no examples")
    fig.tight_layout()
    return fig


def precision_at_k_figure(ap_res: dict, title: str = ""):
    """GraspNet precision@k (k = 1..50) per ranking at mu 0.4 and 0.8 (``gsj.eval.ap.graspnet_ap`` output)."""
    mus = list(ap_res["mu_list"])
    fig, axes = _subplots(1, 2, figsize=(10, 4), sharey=True)
    colors = ["tab:gray", "tab:blue", "tab:green", "tab:orange", "tab:purple"]
    for ax, mu in zip(axes, (0.4, 0.8)):
        j = mus.index(mu)
        for i, (name, r) in enumerate(ap_res["rankings"].items()):
            prec = np.asarray(r["precision_at_k"])[:, j]
            ax.plot(np.arange(1, prec.size + 1), 100 * prec, "--" if name.startswith("filtered") else "-",
                    color=colors[i % len(colors)], label=f"{name} (AP@{mu:g} {100 * r['ap_mu'][mu]:.1f})")
        ax.set_xlabel("k (top-k grasps per view)")
        ax.set_title(f"mu = {mu:g}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("precision@k (%), mean over views")
    fig.suptitle(title or "GraspNet precision@k")
    return fig


def reliability_figure(rel: dict, title: str = ""):
    """Reliability diagram of p_overconfident (``gsj.eval.calibration.reliability`` output) with its ECE."""
    edges = np.asarray(rel["edges"])
    centres = (edges[:-1] + edges[1:]) / 2
    fig, (ax, axh) = _subplots(2, 1, figsize=(5, 5.5), sharex=True, gridspec_kw=dict(height_ratios=(3, 1)))
    ok = np.asarray(rel["count"]) > 0
    ax.bar(centres[ok], np.asarray(rel["frequency"])[ok], width=np.diff(edges)[ok] * 0.9, color="tab:red",
           alpha=0.6, label="fraction overconfident")
    ax.plot(np.asarray(rel["confidence"])[ok], np.asarray(rel["frequency"])[ok], "o", color="black", ms=3,
            label="(mean p, fraction)")
    ax.plot([0, 1], [0, 1], "--", color="tab:gray", lw=1, label="calibrated")
    ax.set_ylim(0, 1)
    ax.set_ylabel("fraction overconfident")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title or f"reliability (ECE {rel['ece']:.3f}, {rel['n']:,} labelled grasps)")
    axh.bar(centres, np.asarray(rel["count"]), width=np.diff(edges) * 0.9, color="tab:gray")
    axh.set_xlabel("predicted p(overconfident)")
    axh.set_ylabel("grasps")
    axh.set_xlim(0, 1)
    return fig
