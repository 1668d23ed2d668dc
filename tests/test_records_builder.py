"""The TFDS/Beam records: read back == written, raw arrays, skips, and bad input."""

import json
import shutil

import numpy as np
import pytest
from _records_util import assert_records_equal, decoded_records, prep_config, synthetic_records

from gsj.errors import GsjError
from gsj.records import pipeline, schema
from gsj.records.loader import open_records, read_raw_arrays
from gsj.records.prep import run_prep

pytestmark = pytest.mark.xdist_group("records_synthetic")


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    return synthetic_records(tmp_path_factory)


def _written(out, cfg, views):
    """The (key, example) pairs the pipeline produces for the views, sorted by key."""
    c = json.loads(json.dumps(cfg.to_dict(), default=list))
    fp = pipeline.dataset_fingerprint(c)
    pairs = [kv for sv in views for kv in pipeline.view_examples(json.dumps(c), str(out), fp, sv)]
    return [ex for _, ex in sorted(pairs, key=lambda kv: kv[0])]


def test_records_read_back_equal_written(synth):
    out, cfg, report = synth
    meta = json.loads((out / "prep.json").read_text())
    assert set(meta["splits"]) == {"train", "val", "test"}
    # 4 scenes, test = last 25 %: scene 3; val = last 15 % (at least 1) of the training scenes: scene 2.
    assert {s for s, _ in meta["splits"]["test"]} == {3} and {s for s, _ in meta["splits"]["val"]} == {2}
    for split in ("train", "val", "test"):
        got = decoded_records(out, split)
        want = _written(out, cfg, meta["splits"][split])
        assert len(got) == report["splits"][split]["records"] > 0
        for ex in want:
            ex["camera"] = ex["camera"].encode()
        assert_records_equal(got, want)
        keys = [(int(r["scene"]), int(r["view"]), int(r["grasp_index"])) for r in got]
        assert keys == sorted(keys)  # stored sorted by (scene, view, grasp)
        r = got[0]
        assert r["points"].shape == (64, 3) and r["depth"].shape == (32, 32) and r["depth"].dtype == np.uint16
        assert int(r["schema_version"]) == schema.SCHEMA_VERSION


def test_raw_arrays_match_records_and_skips_counted(synth):
    out, cfg, report = synth
    for split in ("train", "test"):
        raw = read_raw_arrays(out, split)
        recs = decoded_records(out, split)
        np.testing.assert_array_equal(raw["est_score"], [r["est_score"] for r in recs])
        np.testing.assert_array_equal(raw["grasp_index"], [r["grasp_index"] for r in recs])
        np.testing.assert_array_equal(raw["collision"], [r["collision"] for r in recs])
        np.testing.assert_allclose(raw["min_friction_ladder"], [r["min_friction_ladder"] for r in recs], rtol=1e-6)
        np.testing.assert_array_equal(raw["est_score"], [r["grasp"][0] for r in recs])
        # Every synthetic view has one grasp behind the camera and one far from every point.
        sp = report["splits"][split]
        assert sp["skipped_behind_camera"] == sp["views"] and sp["skipped_no_depth"] == sp["views"]
        assert sp["after_nms"] == sp["records"] + 2 * sp["views"]
        assert all(r["mask"].any() for r in recs)  # no record without points


def test_rerun_same_config_is_a_noop_and_different_config_refused(synth, tmp_path):
    out, cfg, _ = synth
    before = {p.name: p.stat().st_mtime_ns for p in (out / json.loads((out / "prep.json").read_text())["tfds_dir"]).iterdir()}
    rep = run_prep(cfg, out, progress=False)
    assert rep["views_from_cache"] == rep["num_views"]
    after = {p.name: p.stat().st_mtime_ns for p in (out / json.loads((out / "prep.json").read_text())["tfds_dir"]).iterdir()}
    assert before == after
    with pytest.raises(GsjError, match="different dataset.*crop_size"):
        run_prep(prep_config(crop_size=16), out, progress=False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(GsjError, match="not a gsj prep output"):
        run_prep(cfg, foreign, progress=False)


def _copy(out, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(out, dst)
    meta = json.loads((dst / "prep.json").read_text())
    return dst, meta, dst / meta["tfds_dir"]


def test_truncated_shard_refused(synth, tmp_path):
    dst, meta, data_dir = _copy(synth[0], tmp_path)
    shard = next(p for p in data_dir.iterdir() if "train.array_record" in p.name)
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(GsjError, match="truncated"):
        open_records(dst)


def test_foreign_shard_refused(synth, tmp_path):
    dst, meta, data_dir = _copy(synth[0], tmp_path)
    train = next(p for p in data_dir.iterdir() if "train.array_record" in p.name)
    test = next(p for p in data_dir.iterdir() if "test.array_record" in p.name)
    shutil.copy(test, train)  # a valid ArrayRecord file, but not this split's
    with pytest.raises(GsjError, match="foreign"):
        open_records(dst)
    # Same size but garbage bytes: caught when read.
    dst2, _, data_dir2 = _copy(synth[0], tmp_path / "b")
    train2 = next(p for p in data_dir2.iterdir() if "train.array_record" in p.name)
    train2.write_bytes(np.random.default_rng(0).integers(0, 256, train2.stat().st_size, dtype=np.uint8).tobytes())
    from gsj.records import make_supervisor_loader
    with pytest.raises(GsjError):
        next(make_supervisor_loader(dst2, "train", batch_size=2, shuffle=False))


def test_schema_version_mismatch_refused(synth, tmp_path):
    dst, meta, data_dir = _copy(synth[0], tmp_path)
    meta["schema_version"] = schema.SCHEMA_VERSION + 1
    (dst / "prep.json").write_text(json.dumps(meta))
    with pytest.raises(GsjError, match="schema version"):
        open_records(dst)
    dst2, meta2, _ = _copy(synth[0], tmp_path / "b")
    with np.load(dst2 / "raw_train.npz") as z:
        raw = {k: z[k] for k in z.files}
    raw["schema_version"] = np.int32(schema.SCHEMA_VERSION + 1)
    np.savez(dst2 / "raw_train.npz", **raw)
    with pytest.raises(GsjError, match="schema version"):
        read_raw_arrays(dst2, "train")


def test_unfinished_and_missing_records_refused(synth, tmp_path):
    dst, meta, _ = _copy(synth[0], tmp_path)
    meta["status"] = "running"
    (dst / "prep.json").write_text(json.dumps(meta))
    with pytest.raises(GsjError, match="did not finish"):
        open_records(dst)
    with pytest.raises(GsjError, match="no prep.json"):
        open_records(tmp_path)
    with pytest.raises(GsjError, match="no split 'valid'"):
        read_raw_arrays(synth[0], "valid")


def test_non_graspnet_data_root_refused(tmp_path):
    (tmp_path / "root").mkdir()
    with pytest.raises(GsjError, match="not a GraspNet-1Billion layout"):
        run_prep(prep_config("tiny", data_root=str(tmp_path / "root")), tmp_path / "out", progress=False)
    with pytest.raises(GsjError, match="data_root is empty"):
        run_prep(prep_config("tiny"), tmp_path / "out2", progress=False)
    with pytest.raises(GsjError, match="camera"):
        run_prep(prep_config(camera="webcam"), tmp_path / "out3", progress=False)


# ----------------------------------------------------------------------------- deterministic bytes

def test_canonical_example_bytes_do_not_depend_on_the_feature_map_order():
    # Without deterministic=True the bytes follow the map's hash-table layout, which here depends
    # on the insertion order (and, across processes, on upb's address-seeded hash).
    from tensorflow_datasets.proto import tf_example_pb2, tf_feature_pb2

    from gsj.records.builder import canonical_example_bytes

    keys = list(schema.features(4, 2).keys())  # the record's 16 feature names
    assert len(keys) == 16
    out = set()
    for seed in range(20):
        order = np.random.default_rng(seed).permutation(keys)
        f = {k: tf_feature_pb2.Feature(int64_list=tf_feature_pb2.Int64List(value=[keys.index(k)])) for k in order}
        ex = tf_example_pb2.Example(features=tf_feature_pb2.Features(feature=f))
        data = canonical_example_bytes(ex.SerializeToString())
        assert tf_example_pb2.Example.FromString(data) == ex  # the same record
        assert canonical_example_bytes(data) == data
        out.add(data)
    assert len(out) == 1


def _prep_subprocess(out, tmpdir, hashseed, *extra):
    import os
    import subprocess
    import sys

    from _records_util import PREP_CONFIG, REPO
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONHASHSEED": str(hashseed), "TMPDIR": str(tmpdir)}
    return subprocess.run([sys.executable, "-m", "gsj.cli", "prep", "--config", f"{PREP_CONFIG}:synthetic",
                           "--out", str(out), "--no-progress", *extra],
                          env=env, cwd=str(tmpdir.parent), capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_shards_are_byte_identical_across_processes_and_leave_tmpdir_empty(tmp_path):
    """Two `gsj prep` processes (different hash seeds and address layouts, in-process vs two
    worker processes) write byte-identical shards, TFDS metadata, raw arrays and view caches;
    neither leaves anything in its TMPDIR, on success or on failure."""
    runs = []
    for i, extra in enumerate([(), ("--config.beam.direct_running_mode=multi_processing",
                                    "--config.beam.direct_num_workers=2")]):
        tmpdir = tmp_path / f"tmp{i}"
        tmpdir.mkdir()
        r = _prep_subprocess(tmp_path / f"out{i}", tmpdir, 11 + i, *extra)
        assert r.returncode == 0, r.stderr[-2000:]
        assert sorted(tmpdir.iterdir()) == []  # no beam-temp*, tmp*tfds, ...
        runs.append(tmp_path / f"out{i}")
    a, b = runs
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name not in ("prep.json", "prep_report.json"))
    assert sum(".array_record-" in str(p) for p in files) == 3  # train, val, test shards
    assert files == sorted(p.relative_to(b) for p in b.rglob("*")
                           if p.is_file() and p.name not in ("prep.json", "prep_report.json"))
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    assert json.loads((a / "prep.json").read_text())["shards"] == json.loads((b / "prep.json").read_text())["shards"]
    # A prep that fails in a Beam worker cleans its temporary directories too.
    tmpdir = tmp_path / "tmp_fail"
    tmpdir.mkdir()
    r = _prep_subprocess(tmp_path / "out_fail", tmpdir, 13, "--config.synthetic.num_grasps=100000")
    assert r.returncode == 2 and "synthetic.num_grasps" in r.stderr.strip().splitlines()[-1]
    assert "Traceback" not in r.stderr
    assert sorted(tmpdir.iterdir()) == []


@pytest.mark.slow
def test_rect_records_are_byte_identical_across_processes(tmp_path_factory, tmp_path):
    """Rect records are npz archives (fixed zip timestamps) in ArrayRecord: no protobuf map, and
    the same bytes from two processes; only rects.json's timing differs."""
    import os
    import subprocess
    import sys

    from _records_util import REPO
    from world_fixtures import tiny_world
    world = tiny_world(tmp_path_factory)
    outs = []
    for seed in (3, 4):
        out = tmp_path / f"rects{seed}"
        env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONHASHSEED": str(seed)}
        r = subprocess.run([sys.executable, "-m", "gsj.cli", "rect-prep", "--config", str(REPO / "configs" / "rects.py")
                            + ":tiny", f"--config.data_root={world}", "--out", str(out)],
                           env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(out)
    names = sorted(p.name for p in outs[0].iterdir())
    assert names == ["rects.json", "rects_test.array_record", "rects_train.array_record"]
    for name in names[1:]:
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    a, b = (json.loads((o / "rects.json").read_text()) for o in outs)
    a.pop("seconds"), b.pop("seconds")
    assert a == b


def test_a_runner_beam_does_not_know_is_one_clear_error(tmp_path):
    # Beam's own message is a ValueError traceback from deep inside TFDS's download_and_prepare
    # (refused by the options check before anything is written)
    with pytest.raises(GsjError, match=r"^--beam-option / config key beam.options --runner=NoSuchRunner: Unexpected "
                                       r"pipeline runner: NoSuchRunner.*; use DirectRunner \(the default\), DaskRunner"):
        run_prep(prep_config(), tmp_path / "out", beam_options=["--runner=NoSuchRunner"], progress=False)
    assert not (tmp_path / "out").exists()
