"""benchmarks/readme_table.py: RESULTS.md's benchmark block rendered from results.json.

Known answers: a small made-up results.json and the exact table rows it must give (numbers
formatted by hand: 3 significant digits, thousands separators from 1,000), a failed and a
skipped benchmark still get a row, and only the text between RESULTS.md's markers is rewritten:
the README (which links to RESULTS.md rather than repeating the table, issue 26) is never touched.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("readme_table", REPO / "benchmarks" / "readme_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


rt = _module()

RUN = {"start_utc": "2026-12-16 16:35 UTC", "wall_s": 1085.4,
       "machine": {"cpu": "Intel(R) Xeon(R) Processor", "cores": 2, "jax": "0.10.2", "platform": "cpu"},
       "matmul": {"best_n": 1024, "flops_per_s": {"1024": 3e10, "2048": 2.5e10, "512": 2e10}},   # as JSON sorts
       "load_average_start": 7.5, "load_average_end": 9.25}
SWEEP = {"benchmark": "sweep",
         "figures": {"n_predictions": 1000000, "grid_points": 12726, "sweep_s": 0.0421},
         "baseline": {"numpy_s": 0.0652, "read_floor_s": 0.00231, "old_loop_s_extrapolated": 21.4},
         "ratio": {"numpy_over_sweep": 1.55, "sweep_over_read_floor": 18.2, "old_loop_over_sweep": 508.3}}
LABELS = {"benchmark": "labels",
          "figures": {"grasps_per_s": 24992.4, "grasps_per_cpu_s": 33374.0, "grasps": 4000},
          "baseline": {"per_object_loop_grasps_per_s": 812.4, "old_loop_grasps_per_s": 117.0},
          "ratio": {"vectorised_over_per_object_loop": 30.8, "vectorised_over_per_object_loop_cpu": 41.2,
                    "vectorised_over_old_loop": 213.6}}
FAILED = {"benchmark": "records", "failed": "exit 1", "wall_s": 3.2, "args": [], "stderr_tail": "boom\nValueError: x\n"}
SKIPPED = {"benchmark": "cgn_quality", "figures": {"skipped": "no imported weights; build them: a long how-to"},
           "baseline": {}, "ratio": {}}
UNKNOWN = {"benchmark": "newthing", "figures": {"a_per_s": 12.345, "name": "x", "flag": True, "nested": {}},
           "baseline": {"floor_s": 0.5}, "ratio": {"r": 2.0}}
RESULTS = {"run": RUN, "benchmarks": [SWEEP, LABELS, FAILED, SKIPPED, UNKNOWN]}


def test_num_formats_figures():
    assert [rt.num(x) for x in (24992.4, 1000000, 812.4, 0.0421, 0.00231, 2.0, 508.3, float("nan"), "x")] == \
        ["24,992", "1,000,000", "812", "0.0421", "0.00231", "2", "508", "n/a", "x"]


def test_table_rows_known_answer():
    assert rt.table(RESULTS) == [
        "| benchmark | figure | fair baseline / floor (same run) | ratio | old baseline (this run only) |",
        "|---|---|---|---|---|",
        "| `sweep.py` | 1,000,000 predictions x 12,726 thresholds in 0.0421 s | same algorithm in NumPy 0.0652 s "
        "(identical counts); memory-read floor 0.00231 s | NumPy / gsj 1.55x; gsj / floor 18.2x | "
        "loop over grid points 21.4 s (extrapolated): 508x |",
        "| `labels.py` | 24,992 grasps/s (33,374 per CPU-s), 4,000-grasp view | per-object KD-tree loop "
        "(graspnetAPI's structure) 812 grasps/s | 30.8x (CPU time 41.2x) | per-grasp crop loop 117 grasps/s: 214x |",
        "| `records.py` | **failed** (exit 1) |  |  |  |",
        "| `cgn_quality.py` | skipped: no imported weights |  |  |  |",
        "| `newthing.py` | a_per_s 12.3, name x | floor_s 0.5 | r 2 |  |",
    ]


def test_no_old_column_without_old_baselines_and_changed_keys_fall_back():
    changed = {"benchmark": "sweep", "figures": {"sweep_s": 0.1}, "baseline": {}, "ratio": {}}
    assert rt.table({"run": RUN, "benchmarks": [FAILED, changed]}) == [
        "| benchmark | figure | fair baseline / floor (same run) | ratio |",
        "|---|---|---|---|",
        "| `records.py` | **failed** (exit 1) |  |  |",
        "| `sweep.py` | sweep_s 0.1 |  |  |",
    ]


def test_run_line_known_answer():
    assert rt.run_line(RESULTS) == (
        "One `make bench` run, 2026-12-16 16:35 UTC, 18 min 05 s in all; Intel(R) Xeon(R) Processor, 2 cores, "
        "jax 0.10.2 on cpu, load average 7.5 at the start, 9.25 at the end; matmul floor 1024x1024 float32 "
        "(the best median of 512: 20.0, 1024: 30.0, 2048: 25.0 GFLOP/s at the start).")


def test_results_block_lists_every_figure_and_the_failure():
    block = rt.results_block(RESULTS)
    assert f"  - figures: `{json.dumps(SWEEP['figures'], sort_keys=True)}`" in block
    assert f"  - ratio: `{json.dumps(LABELS['ratio'], sort_keys=True)}`" in block
    assert "  - failed: exit 1" in block and "  - stderr (last line): `ValueError: x`" in block


def test_results_block_known_answer_head():
    # the block starts with the run line and the table, then the per-benchmark details
    block = rt.results_block(RESULTS)
    assert block.startswith(rt.run_line(RESULTS) + "\n\n" + "\n".join(rt.table(RESULTS)) + "\n\n"
                            "Every figure of that run (results.json):\n\n- `sweep.py` (args: `defaults`, n/a s)\n")
    assert rt.summary_block(RESULTS) == rt.run_line(RESULTS) + "\n\n" + "\n".join(rt.table(RESULTS)) + "\n"


def test_write_docs_rewrites_only_results_between_markers(tmp_path):
    (tmp_path / "benchmarks").mkdir()
    marked = "intro\n<!-- bench-table:begin -->\nold table\n<!-- bench-table:end -->\nrest\n"
    (tmp_path / "README.md").write_text(marked)          # even with markers, the README is not written
    (tmp_path / "benchmarks" / "RESULTS.md").write_text("# R\n" + marked)
    rt.write_docs(RESULTS, tmp_path)
    assert (tmp_path / "README.md").read_text() == marked
    assert (tmp_path / "benchmarks" / "RESULTS.md").read_text() == \
        "# R\nintro\n<!-- bench-table:begin -->\n" + rt.results_block(RESULTS) + "<!-- bench-table:end -->\nrest\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md", "benchmarks"]   # no temp file left
    assert sorted(p.name for p in (tmp_path / "benchmarks").iterdir()) == ["RESULTS.md"]


def test_write_docs_needs_no_readme(tmp_path):
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "RESULTS.md").write_text("<!-- bench-table:begin -->\n<!-- bench-table:end -->\n")
    rt.write_docs(RESULTS, tmp_path)
    assert (tmp_path / "benchmarks" / "RESULTS.md").read_text() == \
        "<!-- bench-table:begin -->\n" + rt.results_block(RESULTS) + "<!-- bench-table:end -->\n"
    assert not (tmp_path / "README.md").exists()


def test_repository_block_in_results_md_only():
    # the repository's own files: RESULTS.md has exactly one block; the README has none (it links to RESULTS.md)
    results_md = (REPO / "benchmarks" / "RESULTS.md").read_text()
    assert results_md.count(rt.BEGIN) == 1 and results_md.count(rt.END) == 1
    assert results_md.index(rt.BEGIN) < results_md.index(rt.END)
    readme = (REPO / "README.md").read_text()
    assert rt.BEGIN not in readme and "benchmarks/RESULTS.md" in readme


def test_missing_markers_refused_and_file_untouched(tmp_path):
    p = tmp_path / "README.md"
    p.write_text("no markers here\n")
    with pytest.raises(ValueError, match="bench-table:begin"):
        rt.write_block(p, "x\n")
    assert p.read_text() == "no markers here\n"


def test_cli_exit_2_on_corrupt_results(tmp_path, capsys):
    bad = tmp_path / "results.json"
    bad.write_text("{not json")
    assert rt.main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err


def test_g6d_train_row_known_answer():
    # the presets in the order quick, paper, tiny (at most 4), each network's clouds/s, grasps/s and GFLOP/cloud
    def fig(c, g, fl):
        return {"clouds_per_s": c, "grasps_per_s": g, "flops_per_cloud": fl}
    rec = {"benchmark": "g6d_train",
           "figures": {"vae_tiny": fig(60.51, 242.04, 1.3476e7), "vae_quick": fig(1.234, 19.744, 2.5e9),
                       "evaluator_quick": fig(3.0, 48.0, 1.25e9)},
           "baseline": {"matmul_n": 1024, "vae_quick_matmul_flops_per_s": 3e10, "evaluator_quick_matmul_flops_per_s": 2.9e10,
                        "vae_tiny_matmul_flops_per_s": 1.3447e10},
           "ratio": {"vae_quick_fraction_of_matmul": 0.0123, "evaluator_quick_fraction_of_matmul": 0.00456,
                     "vae_tiny_fraction_of_matmul": 0.0637}}
    assert rt.row_cells(rec) == (
        "vae quick 1.23 clouds/s (19.7 grasps/s, 2.5 GFLOP/cloud); evaluator quick 3 clouds/s (48 grasps/s, "
        "1.25 GFLOP/cloud); vae tiny 60.5 clouds/s (242 grasps/s, 0.0135 GFLOP/cloud)",
        "1024x1024 f32 matmul, interleaved: 30 / 29 / 13.4 GFLOP/s",
        "0.0123 / 0.00456 / 0.0637 of matmul FLOP/s", "")


@pytest.mark.parametrize("name, why", [("g6d_quality", "no world and trained networks given"),
                                       ("cgn_train_quality", "no world given")])
def test_quality_benchmarks_without_arguments_skip_as_make_bench_runs_them(name, why):
    # run_all.py runs every benchmarks/*.py without arguments: the quality tables need a world and
    # networks, so they say skipped (exit 0, one JSON line) instead of argparse's exit 2 (a failed make bench)
    import subprocess
    import sys

    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / f"{name}.py")], capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0 and rec["benchmark"] == name and "skipped" in rec["figures"]
    assert rt.row_cells(rec)[0] == f"skipped: {why}"


def test_cgn_train_quality_forward_passes_rows_and_bad_count():
    # one row per checkpoint and pass count: 'NAME' for 1 pass (the rows of earlier tables), 'NAME xP'
    # beyond; a count below 1 is refused before any world is read (argparse's exit 2, one line)
    import subprocess
    import sys

    sys.path.insert(0, str(REPO / "benchmarks"))
    import cgn_train_quality as q

    assert [q.row_name("s1600", p) for p in (1, 2, 4)] == ["s1600", "s1600 x2", "s1600 x4"]
    assert q.row_name("s1600", 8, True) == "s1600 x8+cc" and q.row_name("s1600", 1, True) == "s1600+cc"
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "cgn_train_quality.py"), "--data-root", "/nonexistent",
                        "--forward-passes", "1", "0"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2 and "--forward-passes [1, 0]: each must be >= 1" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_a_floor_rep_is_not_its_one_stalled_call(monkeypatch):
    """benchmarks/_common.matmul_rep: a rep's first call stalls 0.3 s (past FLOOR_REP_S, what a
    paper-sized step left behind), the rest take ~0 s; the rep still holds >= FLOOR_MIN_CALLS calls,
    so its median is a fast call, not the stall (with one call it read the stall: fractions of
    matmul above 1)."""
    import sys
    import time

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    sys.modules.pop("_common", None)
    import _common

    calls = []

    def fn():
        calls.append(1)
        if len(calls) == 1:
            time.sleep(0.3)
    assert _common.FLOOR_REP_S < 0.3
    assert _common.matmul_rep(fn) < 0.01
    assert len(calls) >= _common.FLOOR_MIN_CALLS >= 3
