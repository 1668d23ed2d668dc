"""The paper's Tables I-III and Fig. 1 as plain tables (markdown / CSV text), with its numbers beside ours.

A ``Table`` is a title, a header and rows of cells (str, int, float; NaN prints as "n/a").
The row builders take the scalar dicts of ``gsj.eval.sweep.point`` / ``baselines``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math

import numpy as np

from gsj.errors import GsjError, require
from gsj.eval.sweep import MU_LADDER

# Reference numbers of seeds/000 (Contact-GraspNet estimations, tau_score = tau_mu = 0.4, argmax).
# Table I's "total nr. of grasps" are the labelled (eligible: est_score > 0.4) grasps: Table III's
# 7,266 remaining x 57.07 % = 4,147 confident of 31,843 x 21.24 % = 6,763 gives the 0.61 recall
# of Table II.
PAPER = {
    "table1": {  # camera -> split -> (grasps, overconfident %, confident %)
        "kinect": {"train": (185314, 71.25, 28.75), "test": (31843, 78.76, 21.24)},
        "realsense": {"train": (156128, 69.78, 30.22), "test": (23244, 77.77, 22.23)},
    },
    "table2": {  # camera -> class -> (accuracy, precision, recall, F1)
        "kinect": {"overconfident": (0.82, 0.89, 0.88, 0.88), "confident": (0.82, 0.57, 0.61, 0.59)},
        "realsense": {"overconfident": (0.80, 0.89, 0.85, 0.87), "confident": (0.80, 0.54, 0.63, 0.58)},
    },
    "table3": {  # camera -> (remaining grasps, overconfident %, confident %)
        "kinect": (7266, 42.93, 57.07),
        "realsense": (6034, 46.42, 53.58),
    },
}


PAPER_SOURCE = ("paper rows: seeds/000 (overconfidence supervisor, Contact-GraspNet estimations, "
                "tau_score = tau_mu = 0.4, argmax), Sec. IV, Table {table}")


@dataclasses.dataclass
class Table:
    """A titled table: header (C,) and rows of C cells each."""
    title: str
    header: list[str]
    rows: list[list]
    note: str = ""
    col_digits: dict = dataclasses.field(default_factory=dict)   # column index -> digits (markdown)


def _fmt(value, digits: int) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return f"{int(value):,}"
    if isinstance(value, (float, np.floating)):
        if math.isnan(value):
            return "n/a"
        return f"{float(value):.{digits}f}"
    return str(value)


def to_markdown(table: Table, digits: int = 2) -> str:
    """GitHub markdown: '### title', the table, the note in italics."""
    head = "| " + " | ".join(table.header) + " |"
    sep = "|" + "|".join("---" if i == 0 else "---:" for i in range(len(table.header))) + "|"
    lines = [f"### {table.title}", "", head, sep]
    for row in table.rows:
        lines.append("| " + " | ".join(_fmt(v, table.col_digits.get(i, digits)) for i, v in enumerate(row)) + " |")
    if table.note:
        lines += ["", f"*{table.note}*"]
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    """CSV with the header row; floats at full precision, NaN as an empty cell."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(table.header)
    for row in table.rows:
        w.writerow(["" if isinstance(v, float) and math.isnan(v) else
                    (repr(float(v)) if isinstance(v, (float, np.floating)) else v) for v in row])
    return buf.getvalue()


def _pct(x: float) -> float:
    return float("nan") if x is None or math.isnan(x) else 100.0 * float(x)


def _paper_camera(camera: str | None) -> str | None:
    cam = (camera or "").lower()
    return cam if cam in PAPER["table3"] else None


def table1(points_by_split: dict[str, dict], camera: str | None = None, paper: bool = True) -> Table:
    """Table I: per split, all grasps, labelled (eligible) grasps, overconfident % and confident %.

    points_by_split: split -> dict with n_total, n_eligible, overconfident_rate, confident_rate
    (rates in [0,1]), tau_score, tau_mu. Paper rows are added for camera kinect/realsense.
    """
    rows = []
    taus = None
    for split, pt in points_by_split.items():
        taus = (pt["tau_score"], pt["tau_mu"])
        rows.append([f"ours: {camera or 'data'} - {split}", int(pt["n_total"]), int(pt["n_eligible"]),
                     _pct(pt["overconfident_rate"]), _pct(pt["confident_rate"])])
    cam = _paper_camera(camera)
    cams = [cam] if cam else list(PAPER["table1"])
    if paper:
        for c in cams:
            for split, (n, o, k) in PAPER["table1"][c].items():
                rows.append([f"paper: {c} - {split}", float("nan"), n, o, k])
    note = ("labelled = est_score > tau_score (the paper's 'total nr. of grasps' counts these); "
            "overconfident: collides, empty or needs friction > tau_mu"
            + ("; " + PAPER_SOURCE.format(table="I") if paper else ""))
    title = "Table I: dataset statistics"
    if taus:
        title += f" (tau_score = {taus[0]:g}, tau_mu = {taus[1]:g})"
    return Table(title, ["dataset", "all grasps", "labelled grasps", "overconfident %", "confident %"], rows, note)


def table2(pt: dict, camera: str | None = None, baselines: dict[str, dict] | None = None,
           paper: bool = True, name: str = "supervisor") -> Table:
    """Table II: per class accuracy, precision, recall, F1 of the model (and constant baselines, the paper)."""
    rows = []

    def add(label, d):
        rows.append([f"{label}: overconfident", d["accuracy"], d["precision_overconfident"],
                     d["recall_overconfident"], d["f1_overconfident"]])
        rows.append([f"{label}: confident", d["accuracy"], d["precision_confident"],
                     d["recall_confident"], d["f1_confident"]])

    add(f"ours ({name})", pt)
    for bname, b in (baselines or {}).items():
        add(f"baseline ({bname})", b)
    cam = _paper_camera(camera)
    if paper:
        for c in ([cam] if cam else list(PAPER["table2"])):
            for cls, vals in PAPER["table2"][c].items():
                rows.append([f"paper {c}: {cls}", *vals])
    title = (f"Table II: overconfidence estimation (tau_score = {pt['tau_score']:g}, tau_mu = {pt['tau_mu']:g}, "
             f"overconfident iff p > {pt['tau_p']:g})")
    return Table(title, ["grasps", "accuracy", "precision", "recall", "F1"], rows,
                 "accuracy is over both classes; positive class of the first row of each pair: overconfident"
                 + ("; " + PAPER_SOURCE.format(table="II") if paper else ""))


def table3(pt: dict, camera: str | None = None, baselines: dict[str, dict] | None = None,
           paper: bool = True, name: str = "supervisor") -> Table:
    """Table III: grasps remaining after filtering out predicted-overconfident ones, and their rates."""
    rows = [[f"before filtering ({camera or 'data'})", int(pt["n_eligible"]), _pct(pt["overconfident_rate"]),
             _pct(pt["confident_rate"])],
            [f"ours ({name})", int(pt["n_remaining"]), _pct(pt["remaining_overconfident_rate"]),
             _pct(pt["remaining_confident_rate"])]]
    for bname, b in (baselines or {}).items():
        rows.append([f"baseline ({bname})", int(b["n_remaining"]), _pct(b["remaining_overconfident_rate"]),
                     _pct(b["remaining_confident_rate"])])
    cam = _paper_camera(camera)
    if paper:
        for c in ([cam] if cam else list(PAPER["table3"])):
            n, o, k = PAPER["table3"][c]
            rows.append([f"paper {c}: before", PAPER["table1"][c]["test"][0], *PAPER["table1"][c]["test"][1:]])
            rows.append([f"paper {c}: after", n, o, k])
    title = (f"Table III: rates after filtering (tau_score = {pt['tau_score']:g}, tau_mu = {pt['tau_mu']:g}, "
             f"overconfident iff p > {pt['tau_p']:g})")
    return Table(title, ["grasps", "remaining grasps", "overconfident %", "confident %"], rows,
                 "remaining = labelled grasps the filter predicts confident; n/a where none remain"
                 + ("; " + PAPER_SOURCE.format(table="III (before: Table I)") if paper else ""))


def cross_score_matrix(est_score, ladder, collision, empty, *, n_score_bins: int = 10,
                       mu_list=MU_LADDER) -> dict:
    """Fig. 1: counts of grasps per (ground-truth friction row, estimated-score column).

    est_score: (N,) in [0,1]; ladder: (N,) float, a value of mu_list or -1; collision, empty:
    (N,) bool. Rows, top (most stable) to bottom: mu_list values, "fails at mu_max" (ladder
    -1, neither colliding nor empty), "empty / colliding". Columns: n_score_bins equal bins
    of [0, 1] (the last one closed). Returns dict(counts (R, B) int64, row_labels (R,) str,
    score_edges (B+1,) float).
    """
    est = np.asarray(est_score, np.float32).reshape(-1)
    lad = np.asarray(ladder, np.float32).reshape(-1)
    col = np.asarray(collision, bool).reshape(-1)
    emp = np.asarray(empty, bool).reshape(-1)
    n = est.shape[0]
    require(lad.shape[0] == n and col.shape[0] == n and emp.shape[0] == n,
            f"cross_score_matrix: arrays of different lengths ({n}, {lad.shape[0]}, {col.shape[0]}, {emp.shape[0]})")
    mus = np.asarray(mu_list, np.float32)
    bad = col | emp
    match = np.isclose(lad[:, None], mus[None, :], rtol=0, atol=1e-6)
    known = match.any(1) | (lad == -1)
    if not np.all(known | bad):
        odd = np.unique(lad[~(known | bad)])[:5]
        raise GsjError(f"cross_score_matrix: ladder values {odd.tolist()} are neither -1 nor in mu_list "
                       f"{mus.tolist()}; pass the mu_list the records were made with")
    row = np.where(bad, mus.size + 1, np.where(lad == -1, mus.size, np.argmax(match, 1)))
    edges = np.linspace(0.0, 1.0, n_score_bins + 1)
    # bins by float32 comparison with float32 edges, so a stored score 0.9 lands in [0.9, 1.0]
    colbin = np.clip(np.searchsorted(edges.astype(np.float32), est, side="right") - 1, 0,
                     n_score_bins - 1).astype(np.int64)
    counts = np.bincount(row * n_score_bins + colbin, minlength=(mus.size + 2) * n_score_bins)
    labels = [f"mu {m:g}" for m in mus] + [f"fails at {mus[-1]:g}", "empty / colliding"]
    return dict(counts=counts.reshape(mus.size + 2, n_score_bins).astype(np.int64),
                row_labels=np.asarray(labels), score_edges=edges)


def cross_score_table(matrix: dict, title: str = "Fig. 1: cross-score matrix") -> Table:
    """The Fig. 1 counts as a table: one row per friction row, one column per score bin."""
    e = matrix["score_edges"]
    header = ["friction \\ est. score"] + [f"{e[i]:.1f}-{e[i + 1]:.1f}" for i in range(len(e) - 1)] + ["total"]
    rows = [[str(lab), *[int(v) for v in r], int(r.sum())] for lab, r in zip(matrix["row_labels"], matrix["counts"])]
    rows.append(["total", *[int(v) for v in matrix["counts"].sum(0)], int(matrix["counts"].sum())])
    return Table(title, header, rows, "rows: smallest mu of the ladder at which the grasp is force closure")


def operating_point_table(points: dict[str, dict]) -> Table:
    """One row per named operating point with every figure (for the sweep summary)."""
    keys = ["tau_score", "tau_mu", "tau_p", "n_eligible", "n_overconfident", "n_confident", "accuracy",
            "precision_overconfident", "recall_overconfident", "f1_overconfident", "precision_confident",
            "recall_confident", "f1_confident", "n_remaining", "remaining_confident_rate"]
    rows = [[name, *[pt.get(k, float("nan")) for k in keys]] for name, pt in points.items()]
    return Table("Operating points", ["point", *keys], rows)


def headline_table(points: dict[str, dict], camera: str | None = None) -> Table:
    """The paper's claim per operating point: confident rate before -> after filtering, lift, kept fraction."""
    rows = []
    for name, pt in points.items():
        label = {"paper point": "the paper's rule (argmax)", "chosen point": "validation-chosen tau_p"}.get(name, name)
        rows.append([f"ours: {label}", pt["tau_p"], int(pt["n_eligible"]), _pct(pt["confident_rate"]),
                     int(pt["n_remaining"]), _pct(pt["remaining_confident_rate"]), pt["lift"],
                     _pct(pt["kept_confident_fraction"]), _pct(pt["majority_accuracy"])])
    cam = _paper_camera(camera)
    for c in ([cam] if cam else list(PAPER["table3"])):
        n_e, _, before = PAPER["table1"][c]["test"]
        n_r, _, after = PAPER["table3"][c]
        rows.append([f"paper {c} (argmax)", 0.5, n_e, before, n_r, after, after / before,
                     _pct(PAPER["table2"][c]["confident"][2]), PAPER["table1"][c]["test"][1]])
    return Table("Filtering effect (confident rate before -> after)",
                 ["operating point", "tau_p", "labelled", "confident % before", "remaining", "confident % after",
                  "lift", "kept confident %", "majority-class accuracy %"], rows,
                 "lift = after / before; kept confident = recall of the confident class; the paper's 'kept' is "
                 "its Table II confident recall; " + PAPER_SOURCE.format(table="I-III"))


def ap_table(ap_res: dict, camera: str | None = None, split: str = "test") -> Table:
    """GraspNet AP (%) before and after the supervisor: one row per ranking (``gsj.eval.ap.graspnet_ap``)."""
    rows = []
    for name, r in ap_res["rankings"].items():
        rows.append([name, int(r["n_grasps"]), 100 * r["ap"], 100 * r["ap_mu"][0.4], 100 * r["ap_mu"][0.8]])
    return Table(f"GraspNet AP before / after the supervisor ({camera or 'data'}, {split}, "
                 f"{len(ap_res['views'])} views)",
                 ["ranking", "grasps", "AP %", "AP0.4 %", "AP0.8 %"], rows,
                 f"graspnetAPI's protocol: per view at most {ap_res['per_object']} grasps per object, the top "
                 f"{ap_res['top_k']} by score, precision@k (k = 1..{ap_res['top_k']}, divided by k) at each mu of "
                 "the ladder, AP = mean over views, k and mu; estimator: ranked by est_score; re-ranked: by "
                 "est_score x (1 - p); filtered: p > tau_p removed, ranked by est_score")


def calibration_table(rel: dict, split: str = "test") -> Table:
    """Reliability bins of p_overconfident (``gsj.eval.calibration.reliability``) with the ECE in the title."""
    e = rel["edges"]
    rows = [[f"{e[i]:.1f}-{e[i + 1]:.1f}", int(rel["count"][i]), float(rel["confidence"][i]),
             float(rel["frequency"][i])] for i in range(len(rel["count"]))]
    return Table(f"Calibration of p(overconfident) ({split}, {rel['n']:,} labelled grasps): ECE = {rel['ece']:.3f}",
                 ["p bin", "grasps", "mean p", "fraction overconfident"], rows,
                 "ECE = sum over bins of (grasps in bin / all) x |fraction overconfident - mean p|")


POINT_LABELS = {"paper point": "the paper's rule (argmax)", "chosen point": "validation-chosen tau_p"}


def filter_order(names) -> list[str]:
    """Filter rows in report order: the supervisor, its variants (c), the classifiers (b), the est score (a)."""
    def rank(n):
        return (0 if n == "supervisor" else 1 if n.startswith("supervisor") else
                2 if n.startswith("logistic") else 3 if n.startswith("gradient") else 4, n)
    return sorted(names, key=rank)


def point_order(points) -> list[str]:
    """Operating points in report order: the paper's rule, then the validation-chosen point, then others."""
    return sorted(points, key=lambda k: ({"paper point": 0, "chosen point": 1}.get(k, 2), k))


def _unit(x, digits: int, unit: str) -> str:
    """x with its unit ("n/a" alone when missing)."""
    text = _fmt(x, digits)
    return text if text == "n/a" else text + unit


def _signed(x, digits: int) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{float(x):+.{digits}f}"


def baseline_table(res: dict, camera: str | None = None, split: str = "test") -> Table:
    """Every filter at the supervisor's kept count, per operating point (``gsj.eval.baselines.baseline_summary``)."""
    rows = []
    for pname in point_order(res["points"]):
        pt = res["points"][pname]
        label = f"{POINT_LABELS.get(pname, pname)}, p > {pt['tau_p']:g}"
        for fname in filter_order(pt["rows"]):
            r = pt["rows"][fname]
            rows.append([label, fname, int(r["kept"]), int(r["n_labelled"]), _pct(r["confident_before"]),
                         _pct(r["confident_after"]), r["lift"], _pct(r["kept_confident"]), r["auc"],
                         gain_text(r.get("supervisor_gain"))])
    feats = ", ".join(res["features"]) if res["features"] else "none (not fitted)"
    fits = "; ".join(f"{k}: {', '.join(f'{a}={b:g}' for a, b in v['params'].items())} (val AUC {v['val_auc']:.3f})"
                     for k, v in res["fits"].items())
    note = (f"each filter keeps the supervisor's number of the labelled {split} grasps (tau_score = "
            f"{res['tau_score']:g}, tau_mu = {res['tau_mu']:g}): its lowest-risk ones ({res['tie_break']}); "
            "AUC = ROC AUC of its risk for 'overconfident' over the same labelled grasps; est score: risk = "
            f"-est_score; classifiers on [{feats}], standardised, fitted on train, chosen on val by AUC "
            f"(seed {res['seed']})" + (f": {fits}" if fits else "") +
            ("; " + "; ".join(res["notes"]) if res["notes"] else "") +
            "; supervisor - filter: the supervisor's confident % after minus the filter's, in points, with a 95% "
            f"interval from resampling the {split} views with replacement (the kept sets fixed)")
    return Table(f"Baselines at the supervisor's kept count ({camera or 'data'}, {split})",
                 ["operating point", "filter", "kept", "of labelled", "confident % before", "confident % after",
                  "lift", "kept confident %", "AUC", "supervisor - filter, points [95% over views]"], rows, note,
                 col_digits={8: 3})


def gain_text(g: dict | None) -> str:
    """'+12.4 [+3.1, +21.0]' (points) from ``baselines.view_bootstrap_gain``; '' for the supervisor's own row."""
    if not g:
        return ""
    def bad(x):
        return x is None or (isinstance(x, float) and math.isnan(x))
    if bad(g.get("gain")):
        return "n/a"
    if bad(g.get("lo")) or bad(g.get("hi")):
        return f"{100 * g['gain']:+.1f} [no resample kept a grasp of both]"
    return f"{100 * g['gain']:+.1f} [{100 * g['lo']:+.1f}, {100 * g['hi']:+.1f}]"


def failure_auc_table(res: dict, camera: str | None = None, split: str = "test") -> Table:
    """Which failures each filter ranks: its ROC AUC for 'overconfident' over all labelled grasps, and over the
    confident ones with only the overconfident of one kind (``baselines.baseline_summary``'s auc_by_failure)."""
    kinds = list(res.get("auc_by_failure") or {})
    share = res.get("share_by_failure") or {}
    rows = [[f, res["auc"][f], *[res["auc_by_failure"][k].get(f, math.nan) for k in kinds]]
            for f in filter_order(res["auc"])]
    note = ("AUC of each filter's risk; 'collision or empty': the confident grasps against the overconfident ones "
            "that collide or close on nothing; 'friction only': against those that are collision-free but need more "
            "friction than tau_mu. Their shares of the labelled grasps: "
            + ", ".join(f"{k} {_pct(v):.1f}%" for k, v in share.items()))
    return Table(f"Which failures each filter ranks ({camera or 'data'}, {split})",
                 ["filter", "AUC: all", *[f"AUC: {k}" for k in kinds]], rows, note,
                 col_digits={i: 3 for i in range(1, 2 + len(kinds))})


def baseline_verdict(res: dict) -> list[str]:
    """One plain sentence per operating point: what the supervisor adds over the best other filter, and
    whether it beats the small classifiers (b)."""
    out = []
    for pname in point_order(res["points"]):
        pt = res["points"][pname]
        v = pt["versus"]
        head = f"At {POINT_LABELS.get(pname, pname)} (p > {pt['tau_p']:g}, {pt['k']:,} of {pt['n_labelled']:,} kept)"
        if v["best"] is None:
            out.append(f"{head}: no baseline rows to compare with.")
            continue
        b = pt["rows"][v["best"]]
        s = pt["rows"]["supervisor"]
        def pc(x):
            return _unit(_pct(x), 1, "%")
        line = (f"{head}: the supervisor keeps {pc(s['confident_after'])} confident against "
                f"{pc(b['confident_after'])} for the best baseline ({v['best']}): lift "
                f"{_unit(s['lift'], 2, 'x')} vs {_unit(b['lift'], 2, 'x')} ({_signed(v['lift_gain'], 2)}), AUC "
                f"{_fmt(s['auc'], 3)} vs {_fmt(b['auc'], 3)} ({_signed(v['auc_gain'], 3)}).")
        g = b.get("supervisor_gain")
        if g and g.get("n_boot"):
            line += (f" Resampling the {g['n_views']} test views, the supervisor's margin over it is "
                     f"{gain_text(g)} points (95%), not ahead in {100 * g['share_not_ahead']:.0f}% of resamples"
                     + (": these views cannot tell the two apart." if g["lo"] <= 0 <= g["hi"] else "."))
        if v["beats_classifiers"] is False:
            line += (" The supervisor does NOT beat the small classifier(s) on the grasp's own numbers here ("
                     + ", ".join(v["losing_to"]) + ": as good or better in confident rate after or AUC).")
        elif v["beats_classifiers"] is None:
            line += " The small classifiers (b) were not fitted (see the table's note)."
        else:
            line += " It beats both small classifiers on the grasp's own numbers in confident rate after and AUC."
        out.append(line)
    return out
