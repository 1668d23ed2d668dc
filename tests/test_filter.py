"""gsj filter / gsj.supervise: the trained supervisor of the mini demo (conftest.mini_demo) on views
stripped of every ground-truth file gives gsj eval's p; the dump-folder mode round-trips; bad input
is one line, exit 2, nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gsj import supervise
from gsj.cli import main
from gsj.errors import GsjError


# ----------------------------------------------------------------------------- pure parts

def test_keep_mask_is_the_sweeps_rule():
    # predicted overconfident iff p > tau_p (gsj.eval.sweep): p == tau_p is kept, NaN never
    p = np.array([0.2, 0.5, 0.5000001, 0.9, np.nan], np.float32)
    assert supervise.keep_mask(p, 0.5).tolist() == [True, True, False, False, False]
    assert supervise.keep_mask(p, 1.0).tolist() == [True, True, True, True, False]
    assert supervise.keep_mask(p, 0.0).tolist() == [False] * 5


def test_chosen_tau_p_takes_only_a_validation_choice(tmp_path):
    assert supervise.chosen_tau_p(tmp_path) == (0.5, supervise.chosen_tau_p(tmp_path)[1])
    assert "no sweep" in supervise.chosen_tau_p(tmp_path)[1]
    sj = tmp_path / "sweep" / "sweep.json"
    sj.parent.mkdir()
    sj.write_text(json.dumps({"chosen_tau_p": 0.62, "split": "test"}))  # chosen on test: not used
    tau, source = supervise.chosen_tau_p(tmp_path)
    assert tau == 0.5 and "argmax" in source
    sj.write_text(json.dumps({"chosen_tau_p": 0.62, "chosen": {"tau_p": 0.57, "split": "val"}}))
    tau, source = supervise.chosen_tau_p(tmp_path)
    assert tau == 0.57 and "validation" in source and "'chosen'" in source
    sj.write_text(json.dumps({"chosen": {"tau_p": 1.7, "split": "val"}}))
    with pytest.raises(GsjError, match=r"\[0, 1\]"):
        supervise.chosen_tau_p(tmp_path)


def test_depth_and_K_must_agree():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 179.5], [0, 0, 1]])
    d, K2 = supervise.check_depth_and_K(np.ones((360, 640), np.float32), K)
    assert d.shape == (360, 640) and np.array_equal(K2, K)
    with pytest.raises(GsjError, match="320x180 but K's principal point is \\(319.5, 179.5\\)"):
        supervise.check_depth_and_K(np.ones((180, 320), np.float32), K)


def test_in_frame_check_uses_the_pixel_grid():
    K = np.array([[100.0, 0, 9.5], [0, 100.0, 4.5], [0, 0, 1]])  # a 20 x 10 image
    g = np.zeros((3, 17), np.float32)
    g[:, 4:13] = np.eye(3).reshape(-1)
    # u = 100 x / z + 9.5: x = 0.1 -> u = 19.5 (the last pixel's right edge: outside), x = 0.099 -> 19.4
    g[:, 13:16] = [[0.0, 0.0, 1.0], [0.099, 0.0, 1.0], [-0.095, 0.0, 1.0]]
    supervise.check_in_frame(g, K, (10, 20))
    g[1, 13] = 0.1
    with pytest.raises(GsjError, match="1 of 3 grasp centres .* outside the 20x10 frame .*row 1"):
        supervise.check_in_frame(g, K, (10, 20))
    g[1, 13], g[2, 15] = 0.0, -1.0  # behind the camera
    with pytest.raises(GsjError, match="row 2"):
        supervise.check_in_frame(g, K, (10, 20))


# ----------------------------------------------------------------------------- on the mini demo's supervisor

pytestmark_demo = pytest.mark.xdist_group("demo")


@pytest.fixture(scope="module")
def demo_view(mini_demo, tmp_path_factory):
    """A held-out view of the mini demo copied into a fresh root without meta/, annotations/,
    depth_clean/ (and no models/): (workdir, root, scene, view, grasps after prep's NMS, cache, eval preds)."""
    cfg, out, _, _ = mini_demo
    cam = cfg.cameras[0]
    wd = out / "supervisor" / cam
    with np.load(wd / "predictions" / "test.npz", allow_pickle=False) as z:
        preds = {k: z[k] for k in z.files}
    scene = int(preds["scene"][0])
    root = tmp_path_factory.mktemp("robot")
    shutil.copytree(out / "world" / "scenes" / f"scene_{scene:04d}" / cam, root / "scenes" / f"scene_{scene:04d}" / cam)
    for sub in ("meta", "annotations", "depth_clean"):
        shutil.rmtree(root / "scenes" / f"scene_{scene:04d}" / cam / sub)
    assert not (root / "models").exists()
    views = sorted({int(v) for v in preds["view"][preds["scene"] == scene]})
    caches = {}
    for v in views:
        with np.load(out / "records" / cam / "cache" / cam / f"scene_{scene:04d}_{v:04d}.npz", allow_pickle=False) as z:
            caches[v] = {k: z[k] for k in z.files}
    return dict(wd=wd, root=root, cam=cam, scene=scene, views=views, caches=caches, preds=preds, out=out)


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _eval_p(d, view):
    """gsj eval's p of one view's records, by the view's grasp row (prep's kept rows, ascending)."""
    pr = d["preds"]
    sel = (pr["scene"] == d["scene"]) & (pr["view"] == view)
    rows = np.flatnonzero(d["caches"][view]["in_front"] & (d["caches"][view]["count"] > 0))
    assert np.array_equal(pr["grasp"][sel], d["caches"][view]["grasps"][rows])
    return rows, pr["p_overconfident"][sel]


@pytestmark_demo
def test_filter_on_a_stripped_view_gives_eval_p(demo_view, tmp_path, capsys):
    d = demo_view
    view = d["views"][0]
    g = d["caches"][view]["grasps"]
    np.save(tmp_path / "g.npy", g)
    rc, out, err = _run(["filter", "--workdir", d["wd"], "--data-root", d["root"], "--camera", d["cam"],
                         "--scene", d["scene"], "--view", view, "--grasps", tmp_path / "g.npy",
                         "--out", tmp_path / "kept.npy", "--scores", tmp_path / "p.npz",
                         "--plot", tmp_path / "kept.png", "--tau-p", 0.5], capsys)
    assert rc == 0, err
    assert out.splitlines()[0] == "tau_p = 0.5 (given)"
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        p, kept, supervised = z["p_overconfident"], z["kept"], z["supervised"]
        assert np.array_equal(z["grasp"], g)
    rows, p_eval = _eval_p(d, view)
    assert len(p) == len(g) and supervised.sum() == len(rows) and np.array_equal(np.flatnonzero(supervised), rows)
    np.testing.assert_allclose(p[rows], p_eval, rtol=0, atol=1e-6)
    assert np.all(np.isnan(p[~supervised]))
    # the kept array: graspnetAPI's GraspGroup().from_npy is np.load of an (N, 17) float array
    k = np.load(tmp_path / "kept.npy", allow_pickle=False)
    assert k.dtype == np.float32 and k.shape == (int((p_eval <= 0.5).sum()), 17)
    assert np.array_equal(k, g[kept]) and np.array_equal(kept, ~np.isnan(p) & (p <= np.float32(0.5)))
    assert (tmp_path / "kept.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"{int(kept.sum())} kept (p <= 0.5)" in out


@pytestmark_demo
def test_the_workdir_alone_serves_its_records_moved_away(demo_view, tmp_path, capsys):
    """supervisor.json (written by gsj train) holds the records' crop settings: a copy of the
    workdir whose config.json names records that no longer exist filters to gsj eval's p."""
    d = demo_view
    wd = tmp_path / "wd"
    shutil.copytree(d["wd"], wd, ignore=shutil.ignore_patterns("predictions", "sweep"))
    info = json.loads((wd / "supervisor.json").read_text())
    prep = json.loads((d["out"] / "records" / d["cam"] / "prep.json").read_text())["config"]
    assert info["crop"] == {k: prep[k] for k in ("radius_m", "num_points", "crop_size", "seed")}
    cfg = json.loads((wd / "config.json").read_text())
    cfg["data"]["records_dir"] = str(tmp_path / "records_gone")
    (wd / "config.json").write_text(json.dumps(cfg))
    view = d["views"][0]
    np.save(tmp_path / "g.npy", d["caches"][view]["grasps"])
    rc, out, err = _run(["filter", "--workdir", wd, "--data-root", d["root"], "--camera", d["cam"],
                         "--scene", d["scene"], "--view", view, "--grasps", tmp_path / "g.npy",
                         "--out", tmp_path / "kept.npy", "--scores", tmp_path / "p.npz", "--tau-p", 0.5], capsys)
    assert rc == 0, err
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        p = z["p_overconfident"]
    rows, p_eval = _eval_p(d, view)
    np.testing.assert_allclose(p[rows], p_eval, rtol=0, atol=1e-6)
    # without supervisor.json (an older workdir) the records' prep.json is needed, and its absence named
    (wd / "supervisor.json").unlink()
    _bad(["filter", "--workdir", wd, "--data-root", d["root"], "--camera", d["cam"], "--scene", d["scene"],
          "--view", view, "--grasps", tmp_path / "g.npy", "--out", tmp_path / "k2.npy"], capsys,
         "records_gone/prep.json does not exist", absent=(tmp_path / "k2.npy",))


@pytestmark_demo
def test_estimator_config_estimates_as_prep_did(demo_view, tmp_path, capsys):
    # --config: the prep's estimator with its per-view seed and pose NMS -> the very grasps of the records
    d = demo_view
    view = d["views"][-1]
    rc, out, err = _run(["filter", "--workdir", d["wd"], "--data-root", d["root"], "--camera", d["cam"],
                         "--scene", d["scene"], "--view", view, "--config", "configs/estimator.py:fast",
                         "--out", tmp_path / "kept.npy", "--scores", tmp_path / "p.npz"], capsys)
    assert rc == 0, err
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        assert np.array_equal(z["grasp"], d["caches"][view]["grasps"])
        p = z["p_overconfident"]
    rows, p_eval = _eval_p(d, view)
    np.testing.assert_allclose(p[rows], p_eval, rtol=0, atol=1e-6)
    # no --tau-p: the mini demo's sweep chose one on validation, and that is the default
    chosen = json.loads((Path(d["wd"]) / "sweep" / "sweep.json").read_text())["chosen"]
    assert chosen["split"] == "val"
    assert out.splitlines()[0].startswith(f"tau_p = {chosen['tau_p']:g} (validation-chosen")


@pytestmark_demo
def test_bare_capture_and_python_api_agree(demo_view, tmp_path, capsys):
    d = demo_view
    view = d["views"][0]
    g = d["caches"][view]["grasps"]
    np.save(tmp_path / "g.npy", g)
    cdir = d["root"] / "scenes" / f"scene_{d['scene']:04d}" / d["cam"]
    rc, _, err = _run(["filter", "--workdir", d["wd"], "--depth", cdir / "depth" / f"{view:04d}.png",
                       "--K", cdir / "camK.npy", "--depth-scale", 1000, "--grasps", tmp_path / "g.npy",
                       "--out", tmp_path / "kept.npy", "--scores", tmp_path / "p.npz", "--tau-p", 0.5], capsys)
    assert rc == 0, err
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        p_cli = z["p_overconfident"]
    sup = supervise.load(d["wd"], tau_p=0.5)
    v = supervise.read_view(d["root"], d["scene"], d["cam"], view)
    p = sup.p_overconfident(v.depth_m, v.K, g)
    rows, p_eval = _eval_p(d, view)
    np.testing.assert_array_equal(np.isnan(p), np.isnan(p_cli))
    np.testing.assert_allclose(p[rows], p_cli[rows], rtol=0, atol=1e-6)
    np.testing.assert_allclose(p[rows], p_eval, rtol=0, atol=1e-6)
    assert np.array_equal(sup.filter(v.depth_m, v.K, g), g[supervise.keep_mask(p, 0.5)])
    assert np.array_equal(sup.filter(v.depth_m, v.K, g, tau_p=1.0), g[~np.isnan(p)])
    assert np.array_equal(np.load(tmp_path / "kept.npy"), g[supervise.keep_mask(p_cli, 0.5)])


def _make_dump(d, path, views):
    for v in views:
        f = path / f"scene_{d['scene']:04d}" / d["cam"] / f"{v:04d}.npy"
        f.parent.mkdir(parents=True, exist_ok=True)
        np.save(f, d["caches"][v]["grasps"])
    return path


@pytestmark_demo
def test_dump_folder_round_trips(demo_view, tmp_path, capsys):
    d = demo_view
    dump = _make_dump(d, tmp_path / "dump", d["views"])
    rc, out, err = _run(["filter", "--workdir", d["wd"], "--data-root", d["root"], "--camera", d["cam"],
                         "--dump", dump, "--out", tmp_path / "filtered", "--scores", tmp_path / "scores",
                         "--tau-p", 0.5, "--no-progress"], capsys)
    assert rc == 0, err
    rel = sorted(p.relative_to(tmp_path / "filtered").as_posix() for p in (tmp_path / "filtered").rglob("*.npy"))
    assert rel == sorted(p.relative_to(dump).as_posix() for p in dump.rglob("*.npy"))
    summary = json.loads((tmp_path / "filtered" / supervise.DUMP_MARKER).read_text())
    assert summary["views"] == len(d["views"]) and summary["problems"] == []
    for v in d["views"]:
        # the same grasps kept as in single-view mode
        single = tmp_path / f"single_{v}.npy"
        rc, _, err = _run(["filter", "--workdir", d["wd"], "--data-root", d["root"], "--camera", d["cam"],
                           "--scene", d["scene"], "--view", v, "--grasps", dump / rel[d["views"].index(v)],
                           "--out", single, "--tau-p", 0.5], capsys)
        assert rc == 0, err
        k = np.load(tmp_path / "filtered" / f"scene_{d['scene']:04d}" / d["cam"] / f"{v:04d}.npy", allow_pickle=False)
        assert k.dtype == np.float32 and k.ndim == 2 and k.shape[1] == 17
        assert np.array_equal(k, np.load(single))
        with np.load(tmp_path / "scores" / f"scene_{d['scene']:04d}" / d["cam"] / f"{v:04d}.npz") as z:
            rows, p_eval = _eval_p(d, v)
            np.testing.assert_allclose(z["p_overconfident"][rows], p_eval, rtol=0, atol=1e-6)
    # a second run replaces its own output
    rc, _, err = _run(["filter", "--workdir", d["wd"], "--data-root", d["root"], "--camera", d["cam"],
                       "--dump", dump, "--out", tmp_path / "filtered", "--tau-p", 0.0, "--no-progress"], capsys)
    assert rc == 0, err
    assert json.loads((tmp_path / "filtered" / supervise.DUMP_MARKER).read_text())["tau_p"] == 0.0


@pytestmark_demo
def test_dump_with_a_missing_view_says_which_and_filters_the_rest(demo_view, tmp_path, capsys):
    d = demo_view
    assert len(d["views"]) >= 2
    dump = _make_dump(d, tmp_path / "dump", d["views"][:1])
    missing = d["views"][1:]
    rc, out, err = _run(["filter", "--workdir", d["wd"], "--data-root", d["root"], "--camera", d["cam"],
                         "--dump", dump, "--out", tmp_path / "filtered", "--no-progress"], capsys)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert f"scene {d['scene']} views {missing} missing from the dump" in err
    v0 = tmp_path / "filtered" / f"scene_{d['scene']:04d}" / d["cam"] / f"{d['views'][0]:04d}.npy"
    assert v0.is_file() and np.load(v0).shape[1] == 17
    assert sorted((tmp_path / "filtered").rglob("*.npy")) == [v0]


def _bad(argv, capsys, match, *, absent=()):
    rc, _, err = _run(argv, capsys)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gsj filter: error: ") and "Traceback" not in err, err
    assert match in lines[0], lines[0]
    for p in absent:
        assert not p.exists(), p
    return lines[0]


@pytestmark_demo
def test_bad_inputs(demo_view, tmp_path, capsys):
    d = demo_view
    view = d["views"][0]
    g = d["caches"][view]["grasps"]
    out, scores, plot = tmp_path / "kept.npy", tmp_path / "p.npz", tmp_path / "kept.png"
    common = ["--data-root", d["root"], "--camera", d["cam"], "--scene", d["scene"], "--view", view]
    outs = ["--out", out, "--scores", scores, "--plot", plot]

    def grasps(name, a):
        np.save(tmp_path / name, a)
        return ["--grasps", tmp_path / name]

    good = grasps("g.npy", g)
    # a workdir that is not a trained supervisor: a detector's workdir, an empty dir, none at all
    _bad(["filter", "--workdir", d["out"] / "detector", *common, *good, *outs], capsys,
         "is a gsj detector-train workdir", absent=(out, scores, plot))
    (tmp_path / "empty").mkdir()
    _bad(["filter", "--workdir", tmp_path / "empty", *common, *good, *outs], capsys,
         "is not a training workdir", absent=(out,))
    _bad(["filter", "--workdir", tmp_path / "nope", *common, *good, *outs], capsys, "does not exist", absent=(out,))
    wd = ["--workdir", d["wd"]]
    # grasps: not (N, 17), NaN, in another camera's frame
    _bad(["filter", *wd, *common, *grasps("g16.npy", g[:, :16]), *outs], capsys, "expected (N, 17)", absent=(out,))
    nan = g.copy()
    nan[3, 14] = np.nan
    _bad(["filter", *wd, *common, *grasps("nan.npy", nan), *outs], capsys, "contain NaN", absent=(out,))
    far = g.copy()
    far[:, 13] += 2.0  # 2 m to the side: outside this camera's frame
    _bad(["filter", *wd, *common, *grasps("far.npy", far), *outs], capsys, "another camera's frame",
         absent=(out, scores, plot))
    # a depth image whose size disagrees with K
    import cv2
    cdir = d["root"] / "scenes" / f"scene_{d['scene']:04d}" / d["cam"]
    depth = cv2.imread(str(cdir / "depth" / f"{view:04d}.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(tmp_path / "half.png"), depth[:, : depth.shape[1] // 2])
    _bad(["filter", *wd, "--depth", tmp_path / "half.png", "--K", cdir / "camK.npy", *good, *outs], capsys,
         "K belongs to another image size", absent=(out,))
    # tau_p outside [0, 1]
    _bad(["filter", *wd, *common, *good, *outs, "--tau-p", 1.5], capsys, "tau_p = 1.5: must be a probability",
         absent=(out,))
    # a failed run leaves what was there untouched
    out.write_bytes(b"precious")
    _bad(["filter", *wd, *common, *grasps("far.npy", far), *outs], capsys, "another camera's frame")
    assert out.read_bytes() == b"precious" and not scores.exists() and not plot.exists()
    # a dump --out that gsj filter did not write is refused
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    dump = _make_dump(d, tmp_path / "dump", d["views"])
    _bad(["filter", *wd, "--data-root", d["root"], "--camera", d["cam"], "--dump", dump, "--out", tmp_path / "mine"],
         capsys, "was not written by gsj filter")
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["notes.txt"]


@pytestmark_demo
def test_demo_filters_a_held_out_view_and_reports_it(mini_demo):
    cfg, out, text, logs = mini_demo
    cam = cfg.cameras[0]
    marker = json.loads((out / ".done" / f"filter-{cam}.json").read_text())
    argv = marker["argv"]
    scene, view = int(argv[argv.index("--scene") + 1]), int(argv[argv.index("--view") + 1])
    prep = json.loads((out / "records" / cam / "prep.json").read_text())
    assert [scene, view] in prep["splits"]["test"]  # a held-out view
    with np.load(out / "filter" / "p.npz", allow_pickle=False) as z:
        p, kept, g = z["p_overconfident"], z["kept"], z["grasp"]
    with np.load(out / "supervisor" / cam / "predictions" / "test.npz", allow_pickle=False) as z:
        sel = (z["scene"] == scene) & (z["view"] == view)
        np.testing.assert_array_equal(z["grasp"][sel], g[~np.isnan(p)])
        np.testing.assert_allclose(p[~np.isnan(p)], z["p_overconfident"][sel], rtol=0, atol=1e-6)
    assert np.array_equal(np.load(out / "filter" / "kept.npy"), g[kept])
    assert (out / "filter" / "kept.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "![filter overlay: kept green, rejected red](filter/kept.png)" in text
    assert f"{len(g)} grasps, {int((~np.isnan(p)).sum())} supervised, {int(kept.sum())} kept" in text
