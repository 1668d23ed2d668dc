"""RESULTS.md's latest-run block (and the summary table ``make bench`` prints), rendered from one results.json.

    .venv/bin/python benchmarks/readme_table.py [benchmarks/results.json] [--write]

``make bench`` (``run_all.py --write-docs``) calls :func:`write_docs` after its run: the text
between ``<!-- bench-table:begin -->`` and ``<!-- bench-table:end -->`` in benchmarks/RESULTS.md
is replaced (written to a temporary name, then renamed), nothing else in it changes. The README
does not repeat the table (it links to RESULTS.md; issue 26), so no other file is touched.
Without --write it prints the summary (the run line and the table). No figure is typed
by hand: every number comes from results.json. A benchmark that failed or skipped gets its
row too (every run reported).

results.json (written by run_all.py): ``{"run": {...}, "benchmarks": [record, ...]}``, a record
being a benchmark's JSON line (``_common.emit``) plus ``wall_s`` and ``args``, or
``{"benchmark", "failed", "wall_s", "args"}`` for one that failed.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

BEGIN, END = "<!-- bench-table:begin -->", "<!-- bench-table:end -->"
HEADER = ("| benchmark | figure | fair baseline / floor (same run) | ratio |",
          "|---|---|---|---|")
OLD_HEADER = ("| benchmark | figure | fair baseline / floor (same run) | ratio | old baseline (this run only) |",
              "|---|---|---|---|---|")


def num(x, sig: int = 3) -> str:
    """A figure for a table: integers >= 1000 with thousands separators, else ``sig`` significant digits."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return str(x)
    if x != x:
        return "n/a"
    if abs(x) >= 1000:
        return f"{round(x):,}"
    return f"{x:.{sig}g}"


def _g(d: dict, *path, default=None):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def _render(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    return (f"kinect {num(f['kinect_views_per_s'])} / realsense {num(f['realsense_views_per_s'])} views/s "
            f"at {f['resolution']}",
            f"embree ray-cast floor {num(b['floor_rays_per_s'] / 1e6)} M rays/s",
            f"view time / floor {num(q['kinect_view_time_over_floor'])} / {num(q['realsense_view_time_over_floor'])}",
            "")


def _labels(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    return (f"{num(f['grasps_per_s'])} grasps/s ({num(f['grasps_per_cpu_s'])} per CPU-s), "
            f"{num(f['grasps'])}-grasp view",
            f"per-object KD-tree loop (graspnetAPI's structure) {num(b['per_object_loop_grasps_per_s'])} grasps/s",
            f"{num(q['vectorised_over_per_object_loop'])}x (CPU time {num(q['vectorised_over_per_object_loop_cpu'])}x)",
            f"per-grasp crop loop {num(b['old_loop_grasps_per_s'])} grasps/s: {num(q['vectorised_over_old_loop'])}x"
            if "old_loop_grasps_per_s" in b else "")


def _estimate(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    res = "x".join(str(v) for v in f.get("resolution", []))
    return (f"{num(f['views_per_s'])} views/s, {num(f['grasps_per_s'])} grasps/s (`{f['preset']}`, {res})",
            f"back-projection + KD-tree floor {num(b['floor_views_per_s'])} views/s",
            f"{num(q['estimator_over_floor'])}x the floor's time",
            "")


def _records(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    return (f"{num(f['bytes_per_record_S128'])} / {num(f['bytes_per_record_S512'])} bytes/record (S=128 / 512); "
            f"prep {num(f['prep_grasps_per_s_S128'])} / {num(f['prep_grasps_per_s_S512'])} records/s; "
            f"grain read {num(f['read_records_per_s_S128'])} / {num(f['read_records_per_s_S512'])} records/s",
            f"raw {num(b['raw_bytes_per_record_S128'])} / {num(b['raw_bytes_per_record_S512'])} bytes; "
            f"crops alone {num(b['crop_grasps_per_s_S128'])} / {num(b['crop_grasps_per_s_S512'])} grasps/s; "
            f"TFDS decode {num(b['decode_records_per_s_S128'])} / {num(b['decode_records_per_s_S512'])} records/s",
            f"compression {num(q['compression_S128'])} / {num(q['compression_S512'])}; "
            f"prep / crops {num(q['prep_over_crop_S128'])} / {num(q['prep_over_crop_S512'])}; "
            f"grain / decode {num(q['grain_over_decode_S128'])} / {num(q['grain_over_decode_S512'])}",
            "")


def _steps(n: int) -> str:
    return f"median of {n} timed steps" if n != 1 else "1 timed step"


def _train(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    quick, paper = f["quick"], f.get("paper")
    fig = f"quick {num(quick['samples_per_s'])} samples/s ({_steps(quick['steps_timed'])})"
    floor = f"{b['matmul_n']}x{b['matmul_n']} f32 matmul, interleaved: {num(b['quick_matmul_flops_per_s'] / 1e9)}"
    rat = f"{num(q['quick_fraction_of_matmul'])}"
    if paper:
        fig += (f"; paper {num(paper['samples_per_s'])} samples/s at batch {paper['batch_size']} "
                f"({num(paper['flops_per_sample'] / 1e9)} GFLOP/sample, {_steps(paper['steps_timed'])})")
        floor += f" / {num(b['paper_matmul_flops_per_s'] / 1e9)}"
        rat += f" / {num(q['paper_fraction_of_matmul'])}"
    return fig, floor + " GFLOP/s", rat + " of matmul FLOP/s", ""


def _sweep(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    old = ""
    if "old_loop_s_extrapolated" in b:
        old = (f"loop over grid points {num(b['old_loop_s_extrapolated'])} s (extrapolated): "
               f"{num(q['old_loop_over_sweep'])}x")
    return (f"{num(f['n_predictions'])} predictions x {num(f['grid_points'])} thresholds in {num(f['sweep_s'])} s",
            f"same algorithm in NumPy {num(b['numpy_s'])} s (identical counts); "
            f"memory-read floor {num(b['read_floor_s'])} s",
            f"NumPy / gsj {num(q['numpy_over_sweep'])}x; gsj / floor {num(q['sweep_over_read_floor'])}x",
            old)


def _detector(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    size = f["image_size"]
    old = ""
    if "forward_only_fps_batch1" in f:
        old = f"forward only, no NMS/top-N (old scope): {num(f['forward_only_fps_batch1'])} FPS at batch 1"
    return (f"ZF {size}x{size} `detect()` (with NMS/top-{f['top_n']}): {num(f['fps_batch1'])} FPS at batch 1, "
            f"best {num(f['fps_best'])} (batch {f['best_batch']}); HOG+SVM {num(f['hog_svm_s_per_frame'])} s/frame",
            f"{b['matmul_n']}x{b['matmul_n']} f32 matmul, interleaved: {num(b['matmul_gflops'])} GFLOP/s",
            f"{num(q['achieved_over_matmul_best'])} of matmul FLOP/s; ZF / HOG+SVM speed "
            f"{num(q['zf_batch1_over_hog_speed'])}x",
            old)


def _cgn_quality(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    return (f"top-{f['top']} good: contact_graspnet {num(f['contact_graspnet_good'])} "
            f"({f['views']} {f['camera']} views)",
            f"antipodal {num(b['antipodal_good'])}",
            f"{num(q['cgn_good_over_antipodal'])}",
            "")


def _g6d_train(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    keys = [k for k in (f"{n}_{p}" for p in ("quick", "paper", "tiny") for n in ("vae", "evaluator")) if k in f][:4]
    return ("; ".join(f"{k.replace('_', ' ')} {num(f[k]['clouds_per_s'])} clouds/s ({num(f[k]['grasps_per_s'])} grasps/s, "
                      f"{num(f[k]['flops_per_cloud'] / 1e9)} GFLOP/cloud)" for k in keys),
            f"{b['matmul_n']}x{b['matmul_n']} f32 matmul, interleaved: "
            + " / ".join(num(b[f"{k}_matmul_flops_per_s"] / 1e9) for k in keys) + " GFLOP/s",
            " / ".join(num(q[f"{k}_fraction_of_matmul"]) for k in keys) + " of matmul FLOP/s",
            "")


def _filter(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    sizes = [k for k in ("quick", "paper") if k in f]
    return ("; ".join(f"{k} {num(f[k]['filter_grasps_per_s'])} grasps/s ({f[k]['grasps']} grasps, {f[k]['image']} view)"
                      for k in sizes),
            "bare supervisor forward " + " / ".join(num(b[k]["forward_grasps_per_s"]) for k in sizes) + " grasps/s",
            "filter / forward " + " / ".join(num(q[f"{k}_filter_over_forward"]) for k in sizes),
            "")


def _world_labels(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    return (f"dense friction labels {num(f['dense_grasps_per_s'])} grasps/s, collision labels "
            f"{num(f['collision_grasps_per_s'])} grasps/s; tiny world {num(f['tiny_world_labels_s'])} s",
            f"per-view labeller {num(b['per_view_grasps_per_s'])} grasps/s (same grasps)",
            f"{num(q['dense_over_per_view'])}x / {num(q['collision_over_per_view'])}x",
            "")


def _world_sdf(r):
    f, b, q = r["figures"], r["baseline"], r["ratio"]
    fams = [k.rsplit("_", 1)[1] for k in b]
    return (f"exact SDFGen-grid SDF ({f['grid']}) {num(f['sdf_cpu_s_per_model_median'])} s CPU / "
            f"{num(f['sdf_s_per_model_median'])} s wall a model (median of {f['models']} quick-world models)",
            "`trimesh.proximity.signed_distance` on the grid: " + ", ".join(
                f"{k} {num(b[f'trimesh_s_per_model_{k}'])} s" for k in fams),
            " / ".join(f"{num(q[f'trimesh_over_gsj_{k}'])}x" for k in fams),
            "")


ROWS = {"render": _render, "labels": _labels, "estimate": _estimate, "records": _records,
        "train": _train, "sweep": _sweep, "detector": _detector, "cgn_quality": _cgn_quality,
        "g6d_train": _g6d_train, "filter": _filter, "world_labels": _world_labels, "world_sdf": _world_sdf}


def _generic(r):
    def flat(d, k=4):
        items = [(key, v) for key, v in d.items() if isinstance(v, (int, float, str)) and not isinstance(v, bool)]
        return ", ".join(f"{key} {num(v)}" for key, v in items[:k])
    return flat(r.get("figures", {})), flat(r.get("baseline", {})), flat(r.get("ratio", {})), ""


def row_cells(r: dict) -> tuple[str, str, str, str]:
    """(figure, baseline, ratio, old baseline) of one benchmark record."""
    if "failed" in r:
        return f"**failed** ({r['failed']})", "", "", ""
    skipped = _g(r, "figures", "skipped")
    if skipped:   # the reason up to its first "; " (the how-to that may follow is in RESULTS.md's details)
        return f"skipped: {str(skipped).split('; ')[0]}", "", "", ""
    try:
        return ROWS.get(r["benchmark"], _generic)(r)
    except (KeyError, TypeError, ZeroDivisionError):   # a benchmark whose keys changed: still one honest row
        return _generic(r)


def table(results: dict) -> list[str]:
    """The markdown table (header + one row per benchmark, in run order)."""
    cells = [(r["benchmark"], row_cells(r)) for r in results["benchmarks"]]
    with_old = any(c[3] for _, c in cells)
    lines = list(OLD_HEADER if with_old else HEADER)
    for name, (fig, base, rat, old) in cells:
        parts = [f"`{name}.py`", fig, base, rat] + ([old] if with_old else [])
        lines.append("| " + " | ".join(parts) + " |")
    return lines


def run_line(results: dict) -> str:
    run = results["run"]
    m = run.get("machine", {})
    mins, secs = divmod(int(round(run["wall_s"])), 60)
    rates = sorted((int(n), r) for n, r in run["matmul"]["flops_per_s"].items())   # JSON keys sort as text
    sizes = ", ".join(f"{n}: {r / 1e9:.1f}" for n, r in rates)
    return (f"One `make bench` run, {run['start_utc']}, {mins} min {secs:02d} s in all; {m.get('cpu', '?')}, "
            f"{m.get('cores', '?')} cores, jax {m.get('jax', '?')} on {m.get('platform', '?')}, load average "
            f"{num(run.get('load_average_start', float('nan')))} at the start, "
            f"{num(run.get('load_average_end', float('nan')))} at the end; matmul floor "
            f"{run['matmul']['best_n']}x{run['matmul']['best_n']} float32 (the best median of "
            f"{sizes} GFLOP/s at the start).")


def summary_block(results: dict) -> str:
    """The run line and the table: what ``make bench`` prints at the end, and the head of RESULTS.md's block."""
    return "\n".join([run_line(results), ""] + table(results)) + "\n"


def _details(r: dict) -> list[str]:
    out = [f"- `{r['benchmark']}.py` (args: `{' '.join(r.get('args', [])) or 'defaults'}`, "
           f"{num(r.get('wall_s', float('nan')))} s)"]
    if "failed" in r:
        out.append(f"  - failed: {r['failed']}")
        if r.get("stderr_tail"):
            out.append(f"  - stderr (last line): `{r['stderr_tail'].strip().splitlines()[-1]}`")
        return out
    for part in ("figures", "baseline", "ratio"):
        out.append(f"  - {part}: `{json.dumps(r.get(part, {}), sort_keys=True)}`")
    return out


def results_block(results: dict) -> str:
    """RESULTS.md's block: the run line, the table, then every figure of every benchmark."""
    lines = [run_line(results), ""] + table(results) + ["", "Every figure of that run (results.json):", ""]
    for r in results["benchmarks"]:
        lines += _details(r)
    return "\n".join(lines) + "\n"


def replace_block(text: str, block: str, name: str) -> str:
    """text with the part between the BEGIN and END markers replaced by block."""
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        raise ValueError(f"{name}: no '{BEGIN}' ... '{END}' markers; add them around the benchmark table")
    return text[: i + len(BEGIN)] + "\n" + block + text[j:]


def write_block(path: Path, block: str) -> None:
    text = path.read_text()
    new = replace_block(text, block, str(path))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(new)
    os.replace(tmp, path)


def write_docs(results: dict, repo: Path) -> None:
    """Rewrites RESULTS.md's block; the only file ``make bench`` writes besides results.json."""
    write_block(repo / "benchmarks" / "RESULTS.md", results_block(results))


def main(argv: list[str]) -> int:
    args = [a for a in argv if not a.startswith("--")]
    path = Path(args[0]) if args else Path(__file__).resolve().parent / "results.json"
    try:
        results = json.loads(path.read_text())
        if "--write" in argv:
            write_docs(results, Path(__file__).resolve().parents[1])
        else:
            print(summary_block(results), end="")
    except (OSError, ValueError, KeyError) as e:
        print(f"readme_table: {path}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
