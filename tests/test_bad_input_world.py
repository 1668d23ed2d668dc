"""Bad input to gsj world, world-labels, estimate and evaluate-grasps (issue 25, item 4): each
case is one line on stderr, exit 2, nothing written, nothing of the user's touched.

Classes guarded here:
  * a failed run blocks its own fix: world-labels checks everything before it writes, and a run
    that never finished a unit is replaced by the next one;
  * tracebacks: a full disk / out of memory inside world-labels' Beam units, object ids that are
    not integers (grasp column 16, object_id_list.txt, meta cls_indexes and the other meta
    fields), another command's config given to world / world-labels / estimate;
  * no upper bounds: every count key of world and world-labels against the memory available
    (or a documented maximum), before allocating;
  * garbage accepted: ``world --check --for gsj`` lists the per-view files a view lacks.
"""

from __future__ import annotations

import errno
import re
import shutil
import subprocess
import uuid
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from gsj import graspnet
from gsj.cli import main
from gsj.errors import GsjError
from world_fixtures import REPO, tiny_world

pytestmark = pytest.mark.xdist_group("tiny_world")

LABELS = str(REPO / "configs" / "world_labels.py") + ":tiny"
WORLD = str(REPO / "configs" / "world.py") + ":tiny"
ESTIMATOR = str(REPO / "configs" / "estimator.py") + ":fast"
SUPERVISOR = str(REPO / "configs" / "supervisor.py") + ":tiny"


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    return tiny_world(tmp_path_factory)


@pytest.fixture
def world(world_root, tmp_path):
    """A private copy of the tiny world (tests change its files)."""
    root = tmp_path / "w"
    shutil.copytree(world_root, root)
    return root


def run_cli(argv, capsys):
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return rc, [ln for ln in err.splitlines() if ln.strip() and not re.search(r"\d+%\|", ln)]


def one_line(rc, lines, *needles):
    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert "Traceback" not in lines[0] and ": error: " in lines[0], lines[0]
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def tree(root) -> dict:
    """{relative path: bytes} of every file under root."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


def labels(root, *extra):
    return ["world-labels", "--root", root, "--config", LABELS, "--config.num_views=20", *extra]


# ------------------------------------------------------------- a failed run blocks its own fix
@pytest.mark.parametrize("bad, needle", [
    ("--beam-option=--direct_num_workers=abc", "invalid int value: 'abc'"),
    ("--beam-option=--runner=NoSuchRunner", "Unexpected pipeline runner: NoSuchRunner"),
    ("--beam-option=--direct_num_wrkers=2", "--direct_num_wrkers=2: not an option Beam knows"),
    ("--config.num_views=100000000", "config key num_views=100000000"),
    ("--config.scene.table_grid=0.00001", "table_grid=1e-05"),
])
def test_world_labels_checks_every_setting_before_writing(world, capsys, bad, needle):
    before = tree(world)
    one_line(*run_cli(labels(world, bad), capsys), needle)
    assert tree(world) == before  # no grasp_label/labels.json: the corrected command is not refused


def test_a_labels_run_that_finished_no_unit_is_replaced_by_the_fix(world, capsys, monkeypatch):
    from gsj.labels import dense

    real = dense.dense_object_labels

    def oom(*a, **k):
        raise MemoryError()
    monkeypatch.setattr(dense, "dense_object_labels", oom)
    line = one_line(*run_cli(labels(world), capsys), "out of memory labelling model", "chunk_grasps")
    assert "batch size" not in line
    assert (world / "grasp_label" / "labels.json").is_file()  # the run had started: its manifest
    monkeypatch.setattr(dense, "dense_object_labels", real)
    # the fix (another config, no --resume) replaces the run that never finished a unit
    rc = main([str(a) for a in labels(world, "--config.width_margin_m=0.004")])
    out = capsys.readouterr().out
    assert rc == 0 and "6 objects and 2 scenes labelled now" in out, out
    assert not list(world.rglob(".*.tmp-*"))


def test_labels_not_ours_are_never_replaced(world, capsys):
    (world / "grasp_label").mkdir()
    theirs = world / "grasp_label" / "000_labels.npz"
    theirs.write_bytes(b"someone's labels")
    one_line(*run_cli(labels(world), capsys), "labels exist already", "--resume")
    assert theirs.read_bytes() == b"someone's labels" and sorted(p.name for p in theirs.parent.iterdir()) == [
        "000_labels.npz"]


# ------------------------------------------------------------------------------- tracebacks
def test_world_labels_disk_error_in_a_unit_is_one_line(world, capsys, monkeypatch):
    # a unit's write fails (what a full disk does) inside Beam's in-process runner
    from gsj.labelling import world_labels

    real = world_labels.atomic.write_bytes

    def full(path, data):  # the manifest fits, the first label file does not
        if str(path).endswith(".npz"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)
    monkeypatch.setattr(world_labels.atomic, "write_bytes", full)
    line = one_line(*run_cli(labels(world), capsys), world / "grasp_label", "no space left on device", "--resume")
    assert "while running" not in line and "RuntimeError" not in line


def _tmpfs(tmp_path, size):
    d = tmp_path / f"mnt-{uuid.uuid4().hex[:6]}"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.decode().strip()}")
    return d


@pytest.mark.parametrize("workers", [[], ["--beam-option=--direct_num_workers=2",
                                          "--beam-option=--direct_running_mode=multi_processing"]],
                         ids=["in_memory", "multi_processing"])
def test_world_labels_on_a_full_disk(world_root, tmp_path, capfd, workers):
    # a real full disk: the world fits, its labels do not (the manifest does: the units fail)
    d = _tmpfs(tmp_path, "8m")
    try:
        root = d / "w"
        shutil.copytree(world_root, root)
        filler = d / "filler"
        with open(filler, "wb", buffering=0) as f:
            try:
                while True:
                    f.write(b"\0" * 4096)
            except OSError as e:
                assert e.errno == errno.ENOSPC
        filler.write_bytes(filler.read_bytes()[:-16384])  # room for labels.json, not for an .npz
        capfd.readouterr()
        rc = main([str(a) for a in labels(root, *workers)])
        err = [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]  # workers' fd 2 included
        one_line(rc, err, root / "grasp_label", "no space left on device")
        assert not list(root.rglob(".*.tmp-*"))
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)


def test_grasp_object_ids_must_be_integers(world_root, tmp_path, capsys):
    g = tmp_path / "g.npy"
    assert main(["estimate", "--data-root", str(world_root), "--camera", "kinect", "--scene", "0", "--view", "0",
                 "--config", ESTIMATOR, "--out", str(g)]) == 0
    grasps = np.load(g)
    from gsj.grasps import validate_grasps

    for bad in (2.5, -2.0, 1e7, 0.5):  # 0.5 rounded to a scene object before
        a = grasps.copy()
        a[1, 16] = bad
        with pytest.raises(GsjError, match=r"object id \(column 16\).*row 1"):
            validate_grasps(a)
    a = grasps.copy()
    a[0, 16] = 2.5
    np.save(tmp_path / "bad.npy", a)
    out = tmp_path / "gt.npz"
    one_line(*run_cli(["evaluate-grasps", "--data-root", world_root, "--scene", 0, "--view", 0, "--camera",
                       "kinect", "--grasps", tmp_path / "bad.npy", "--out", out], capsys),
             tmp_path / "bad.npy", "column 16", "row 0: 2.5")
    assert not out.exists()


@pytest.mark.parametrize("text, token", [("1\n2.5\n3\n", "'2.5'"), ("1\nbox\n", "'box'"), ("-1\n", "'-1'"),
                                         ("1e3\n", "'1e3'")])
def test_object_id_list_must_hold_integer_ids(world, capsys, text, token):
    path = world / "scenes" / "scene_0001" / "object_id_list.txt"
    path.write_text(text)
    before = tree(world)
    one_line(*run_cli(labels(world), capsys), path, token, "line")
    assert tree(world) == before
    rc = main(["world", "--check", str(world), "--for", "gsj"])
    one_line(rc, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()], path, token)


META_CASES = {
    "cls_text": (dict(cls_indexes=np.array(["ab"])), "'cls_indexes' holds text"),
    "cls_half": (dict(cls_indexes=np.array([[2.5, 3.0, 4.0, 5.0]])), "cls_indexes must be positive integers"),
    "cls_huge": (dict(cls_indexes=np.array([[1e30, 3.0, 4.0, 5.0]])), "cls_indexes must be positive integers"),
    "cls_complex": (dict(cls_indexes=np.array([[1 + 2j, 3, 4, 5]])), "'cls_indexes' holds complex numbers"),
    "cls_cell": (dict(cls_indexes=np.array([[np.array([1]), np.array([2, 3])]], dtype=object)), "cell array"),
    "poses_text": (dict(poses=np.array(["abc"])), "'poses' holds text"),
    "K_text": (dict(intrinsic_matrix=np.array(["abc"])), "'intrinsic_matrix' holds text"),
    "K_zero": (dict(intrinsic_matrix=np.zeros((3, 3))), "positive focal lengths"),
    "factor_empty": (dict(factor_depth=np.zeros((0, 0))), "factor_depth must be one number"),
    "factor_text": (dict(factor_depth=np.array(["mm"])), "'factor_depth' holds text"),
}


@pytest.mark.parametrize("case", sorted(META_CASES))
def test_malformed_meta_fields_are_one_line(world, tmp_path, capsys, case):
    update, needle = META_CASES[case]
    path = graspnet.meta_path(world, 0, "kinect", 0)
    mat = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
    scipy.io.savemat(path, {**mat, **update})
    out = tmp_path / "g.npy"
    one_line(*run_cli(["estimate", "--data-root", world, "--camera", "kinect", "--scene", 0, "--view", 0,
                       "--config", ESTIMATOR, "--out", out], capsys), path, needle)
    assert not out.exists()


def test_another_commands_config_is_refused_by_name(world_root, tmp_path, capsys):
    out = tmp_path / "g.npy"
    one_line(*run_cli(["estimate", "--data-root", world_root, "--camera", "kinect", "--scene", 0, "--view", 0,
                       "--config", SUPERVISOR, "--out", out], capsys),
             f"--config {SUPERVISOR}", "not a config for the antipodal estimator", "configs/estimator.py")
    assert not out.exists()
    one_line(*run_cli(["world", "--config", SUPERVISOR, "--out", tmp_path / "w"], capsys),
             f"--config {SUPERVISOR}", "not a config for gsj world")
    one_line(*run_cli(["world-labels", "--root", world_root, "--config", WORLD], capsys),
             f"--config {WORLD}", "not a config for gsj world-labels")
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    # the library's own entry (prep's and filter's estimators) refuses it too
    from gsj import configlib
    from gsj.estimators import make_estimator

    with pytest.raises(GsjError, match="not a config for the antipodal estimator"):
        make_estimator(None, configlib.load_config(SUPERVISOR))
    file_cfg = configlib.load_config(str(REPO / "configs" / "estimator.py") + ":file").to_dict()
    del file_cfg["file"]["scores"]
    import ml_collections
    with pytest.raises(GsjError, match="first: file.scores"):
        make_estimator(None, ml_collections.ConfigDict(file_cfg))


# --------------------------------------------------------------------------- no upper bounds
@pytest.mark.parametrize("override, key", [
    ("--config.num_views=100000000", "num_views=100000000"),
    ("--config.num_angles=100000000", "num_angles=100000000"),
    ("--config.grasp_point_spacing_m=1e-7", "grasp_point_spacing_m=1e-07"),
    ("--config.depths_m=(" + ",".join(["0.01"] * 200_000) + ")", "config key depths_m="),
])
def test_world_labels_counts_are_bounded_before_allocating(world, capsys, override, key):
    before = tree(world)
    one_line(*run_cli(["world-labels", "--root", world, "--config", LABELS, override], capsys),
             key, "of memory", "available")
    assert tree(world) == before


def test_the_shipped_label_presets_fit_a_small_machine(world_root):
    # the bound must not refuse real work: GraspNet's grid at 5 mm on the tiny world's models
    from gsj.labelling.world_labels import unit_memory

    meshes = graspnet.load_meshes(world_root, range(6))
    areas = {i: float(m.area) for i, m in meshes.items()}
    scenes = {s: graspnet.read_object_ids(world_root, s).tolist() for s in graspnet.scene_ids(world_root)}
    need = unit_memory(dict(num_views=300, num_angles=12, num_depths=4, grasp_point_spacing_m=0.005,
                            chunk_grasps=400_000), areas, scenes)
    assert 1e8 < need < 4e9, need


@pytest.mark.parametrize("override, key", [
    ("--config.image_width=1000000000", "config key image_width=1000000000"),
    ("--config.resolution=4 --config.image_height=100000000", "config key image_height=100000000"),
    ("--config.num_models=100000000", "config key num_models=100000000: at most 10,000"),
    ("--config.max_tries=1000000000", "config key max_tries=1000000000: at most 10,000"),
    ("--config.kinect.edge_band_px=1000000000", "config key kinect.edge_band_px=1000000000"),
    ("--config.realsense.blob_sigma_px=1e12", "config key realsense.blob_sigma_px"),
    ("--config.image_height=0", "config key image_height=0"),
])
def test_world_counts_are_bounded_before_writing(tmp_path, capsys, override, key):
    out = tmp_path / "w"
    one_line(*run_cli(["world", "--config", WORLD, *override.split(), "--out", out, "--no-progress"], capsys), key)
    assert not out.exists()


# ------------------------------------------------------------------------- garbage accepted
@pytest.mark.parametrize("kind, ext", [("depth", "png"), ("label", "png"), ("meta", "mat"), ("depth_clean", "png")])
def test_check_for_gsj_lists_a_view_without_its_files(world, capsys, kind, ext):
    (world / "scenes" / "scene_0001" / "kinect" / kind / f"0001.{ext}").unlink()
    rc = main(["world", "--check", str(world), "--for", "gsj"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"gsj: missing 1 x kinect/{kind}/%04d.{ext} (first: "
                               f"{world / 'scenes' / 'scene_0001' / 'kinect' / kind / f'0001.{ext}'})"], err


def test_check_for_gsj_names_a_camera_without_views(world, capsys):
    cdir = world / "scenes" / "scene_0000" / "realsense"
    for sub in ("rgb", "depth", "label", "meta", "annotations", "depth_clean"):
        shutil.rmtree(cdir / sub)
    rc = main(["world", "--check", str(world), "--for", "gsj"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"gsj: {cdir}: no realsense views (1 such scene(s)): gsj reads the views a scene "
                               "has, so it has none to read there"], err
