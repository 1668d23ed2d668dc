"""The main job end to end on a miniature config (conftest.mini_demo): every artifact exists and
parses, REPORT.md's tables agree with the sweep, a rerun resumes."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from gsj.demo import plan, run_demo, stage_seconds

pytestmark = pytest.mark.xdist_group("demo")


def _table_rows(md: str, header_start: str) -> list[list[str]]:
    """Rows (cells) of the first markdown table whose header line starts with ``header_start``."""
    lines = md.splitlines()
    for i, line in enumerate(lines):
        if line.startswith(header_start):
            rows = []
            for row in lines[i + 2:]:
                if not row.startswith("|"):
                    break
                rows.append([c.strip() for c in row.strip("|").split("|")])
            return rows
    raise AssertionError(f"no table starting with {header_start!r} in the report")


_CACHE_CHILD = """
import os, sys
from gsj.demo import JAX_CACHE, _CompilationCache
out = sys.argv[1]
with _CompilationCache(out) as c:
    assert c.path == os.path.join(out, JAX_CACHE) and os.environ["JAX_COMPILATION_CACHE_DIR"] == c.path
    import jax, jax.numpy as jnp
    assert jax.config.jax_compilation_cache_dir == c.path
    jax.jit(lambda x: jnp.sin(x) * 2.0)(jnp.ones(3)).block_until_ready()
assert "JAX_COMPILATION_CACHE_DIR" not in os.environ and not jax.config.jax_compilation_cache_dir
print(len(os.listdir(c.path)))
"""


def test_compilation_cache_is_the_demos_only_while_it_runs(tmp_path, monkeypatch):
    # A fresh process (JAX not imported yet, as under `gsj demo`): the demo's OUT/.jax_cache through
    # JAX_COMPILATION_CACHE_DIR, filled by a compile, then unset. With JAX loaded (this process):
    # through jax.config, restored on exit; a cache the user set is left alone.
    import os
    import subprocess
    import sys

    import jax

    from gsj.demo import _CompilationCache

    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    r = subprocess.run([sys.executable, "-c", _CACHE_CHILD, str(tmp_path / "a")], env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout.split()[-1]) >= 1  # the jitted function's executable
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    before = jax.config.jax_compilation_cache_dir
    if not before:
        with _CompilationCache(tmp_path / "b") as c:
            assert jax.config.jax_compilation_cache_dir == c.path
        assert not jax.config.jax_compilation_cache_dir
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))
    r = subprocess.run([sys.executable, "-c", "import os, sys\nfrom gsj.demo import _CompilationCache\n"
                        "with _CompilationCache(sys.argv[1]):\n    print(os.environ['JAX_COMPILATION_CACHE_DIR'])",
                        str(tmp_path / "c")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == str(tmp_path / "mine"), r.stderr


def test_every_stage_ran_and_left_a_marker(mini_demo):
    cfg, out, _, logs = mini_demo
    names = [s.name for s in plan(cfg, out)]
    assert names[0] == "world" and names[-1] == "detector-eval"
    assert sorted(stage_seconds(out)) == sorted(names)
    assert all(any(line.startswith(f"[{i}/{len(names)}] {n}: finished") for line in logs)
               for i, n in enumerate(names, 1))


def test_artifacts_exist_and_parse(mini_demo):
    cfg, out, _, _ = mini_demo
    world = out / "world"
    assert (world / "world.json").is_file() and json.loads((world / "world.json").read_text())
    assert list((world / "scenes").glob("scene_*/kinect/depth/0000.png"))
    for cam in cfg.cameras:
        wd = out / "supervisor" / cam
        assert (wd / "config.json").is_file()
        metrics = [json.loads(line) for line in (wd / "metrics.jsonl").read_text().splitlines() if line]
        assert metrics and all(np.isfinite(float(v)) for m in metrics for k, v in m.items()
                                if k.endswith("loss"))
        with np.load(wd / "predictions" / "test.npz", allow_pickle=False) as z:
            p = z["p_overconfident"]
            assert p.ndim == 1 and p.size > 0 and np.all((p >= 0) & (p <= 1))
            assert z["est_score"].shape == p.shape
        sj = json.loads((wd / "sweep" / "sweep.json").read_text())
        assert "paper point" in sj["points"]
        with np.load(wd / "predictions" / "val.npz", allow_pickle=False) as z:
            assert set(np.unique(z["scene"])) == set(json.loads((wd / "splits.json").read_text())["val"])
        for png in ("fig1_cross_score.png", "pr_curves.png", "heatmap_confident_rate.png",
                    "graspnet_precision_at_k.png", "reliability.png"):
            assert (wd / "sweep" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ev = out / "detector" / "eval"
    assert list(ev.glob("*.md")) and list(ev.glob("*.png"))


def test_report_tables_match_the_sweep(mini_demo):
    cfg, out, text, _ = mini_demo
    report = (out / "REPORT.md").read_text()
    assert report == text
    stages = _table_rows(report, "| stage | seconds |")
    assert [r[0] for r in stages[:-1]] == [s.name for s in plan(cfg, out)]
    # each row and the total are rounded to 0.1 s: they differ by at most 0.05 per row + 0.05
    n = len(stages) - 1
    assert float(stages[-1][1]) == pytest.approx(sum(float(r[1]) for r in stages[:-1]), abs=0.05 * (n + 1) + 1e-9)
    rows = _table_rows(report, "| operating point | tau_p |")
    cam = cfg.cameras[0]
    sj = json.loads((out / "supervisor" / cam / "sweep" / "sweep.json").read_text())
    # the paper's rule first, the paper's row of the same camera beside it, then the validation-chosen point
    assert rows[0][0] == "ours: the paper's rule (argmax)" and rows[1][0] == f"paper, {cam} (argmax)"
    argmax, pt = rows[0], sj["points"]["paper point"]
    assert argmax[1] == "0.5" and int(argmax[2].replace(",", "")) == pt["n_eligible"]
    assert float(argmax[3].rstrip("%")) == pytest.approx(100 * pt["confident_rate"], abs=0.006)
    paper_cells = {"kinect": ["21.24%", "57.07%", "2.69x", "61.00%", "0.57 / 0.61 / 0.59", "0.82"],
                   "realsense": ["22.23%", "53.58%", "2.41x", "63.00%", "0.54 / 0.63 / 0.58", "0.80"]}[cam]
    assert [rows[1][i] for i in (3, 5, 6, 7, 8, 9)] == paper_cells
    chosen = sj["chosen"]
    assert chosen["split"] == "val" and chosen["tau_p"] == sj["chosen_tau_p"]
    val_row = [r for r in rows if r[0] == "ours: validation-chosen"][0]
    cp = sj["points"]["chosen point"]
    assert val_row[1] == f"{chosen['tau_p']:g} (chosen on val)" and int(val_row[4].replace(",", "")) == cp["n_remaining"]
    assert float(val_row[5].rstrip("%")) == pytest.approx(100 * cp["remaining_confident_rate"], abs=0.006)
    assert "one training run (seed 0)" in report and "over 3 training seeds" in report
    # a run on a trained Contact-GraspNet's records does not cite the antipodal seed study
    from gsj.demo import supervisor_section
    cgn_lines = "\n".join(supervisor_section(cam, sj, 0, seeds_measured=False))
    assert "one training run (seed 0)" in cgn_lines and "over 3 training seeds" not in cgn_lines
    assert "No spread over seeds was measured" in cgn_lines
    # every baseline row of the sweep at both operating points (the paper's rule first), as the sweep computed it
    base = _table_rows(report, "| filter (keeps as many as the supervisor) |")
    bf = sj["baseline_filters"]
    want = [(f, p) for p in ("paper point", "chosen point") for f in sorted(bf["points"][p]["rows"])]
    assert sorted((r[0], "chosen point" if r[1].startswith("validation") else "paper point") for r in base) == sorted(want)
    assert base[0][0] == "supervisor" and base[0][1].startswith("the paper's rule")
    assert {"supervisor", "est score (higher threshold)"} <= {r[0] for r in base}
    for r in base:
        p = "chosen point" if r[1].startswith("validation") else "paper point"
        row = bf["points"][p]["rows"][r[0]]
        assert r[2] == f"{row['kept']:,} of {row['n_labelled']:,}" and row["kept"] == sj["points"][p]["n_remaining"]
        assert r[3] == ("n/a" if row["confident_after"] is None else f"{100 * row['confident_after']:.1f}%")
    assert "the best baseline" in report or "no baseline rows" in report
    assert "### Baselines at the supervisor's kept count" in report   # SUMMARY.md's table, with its note
    # GraspNet AP before / after, as the sweep computed it
    ap_rows = _table_rows(report, "| ranking | grasps | AP |")
    assert [r[0] for r in ap_rows[:2]] == ["estimator", "re-ranked"] and len(ap_rows) == len(sj["ap"]["rankings"])
    for r in ap_rows:
        assert float(r[2]) == pytest.approx(100 * sj["ap"]["rankings"][r[0]]["ap"], abs=0.006)
    assert f"ECE {sj['calibration']['ece']:.3f}" in report
    assert "### Table I: dataset statistics" in report
    # the detector table carries eval.json's top-1 / top-3 accuracy (3 decimals)
    ev = json.loads((out / "detector" / "eval" / "eval.json").read_text())
    det = [r for r in _table_rows(report, "| setting | workdir | top-1") if r[1] == "detector"][0]
    assert float(det[2]) == pytest.approx(ev["top1"], abs=5e-4)
    assert float(det[3]) == pytest.approx(ev["top3"], abs=5e-4)


def test_second_run_skips_every_stage(mini_demo):
    cfg, out, text, _ = mini_demo
    logs = []
    again = run_demo(cfg, out, log=logs.append)
    assert sum("skipped" in line for line in logs) == len(plan(cfg, out))
    assert again == text


def test_readme_block_is_this_runs_report_and_leaves_the_rest(mini_demo, tmp_path):
    from gsj.demo import README_BEGIN, README_END, readme_block, write_readme_block
    from gsj.errors import GsjError

    cfg, out, report, _ = mini_demo
    readme = tmp_path / "README.md"
    readme.write_text(f"# head\n\nkept\n{README_BEGIN}\nold figures 1.23%\n{README_END}\n\ntail kept\n")
    block = readme_block(out, cfg, commit="abc1234", when="2026-12-23", machine="2 CPU cores")
    write_readme_block(readme, block)
    text = readme.read_text()
    assert text.startswith("# head\n\nkept\n" + README_BEGIN) and text.endswith(README_END + "\n\ntail kept\n")
    assert "old figures" not in text and "commit abc1234, 2026-12-23, 2 CPU cores" in text
    # every table row of the block is a row of this run's REPORT.md (the same figures, one source)
    rows = [line for line in block.splitlines() if line.startswith("| ")]
    assert rows and all(r in report.splitlines() for r in rows)
    headline = [r for r in rows if r.startswith("| ours: the paper's rule")]
    assert len(headline) == len(cfg.cameras)
    assert len(rows) == len(set(rows))           # the paper's row once per camera
    # of the baselines, the excerpt keeps REPORT.md's line of what the supervisor adds, per camera
    verdicts = [line for line in block.splitlines() if line.startswith("At the paper's rule (argmax)")]
    assert len(verdicts) == len(cfg.cameras) and all(v in report.splitlines() for v in verdicts)
    assert not any(line.startswith("| gradient-boosted trees") for line in block.splitlines())
    write_readme_block(readme, block)            # idempotent: the markers are kept
    assert readme.read_text() == text
    readme.write_text("no markers\n")
    with pytest.raises(GsjError, match="needs exactly one <!-- demo -->"):
        write_readme_block(readme, block)
    assert readme.read_text() == "no markers\n"
