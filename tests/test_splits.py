"""Splits by scene: train, validation (carved from the training scenes) and test are disjoint and fixed
by the config alone; prep.json records them; training validates on val and never on test."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _records_util import prep_config, synthetic_records

from gsj import configlib
from gsj.errors import GsjError
from gsj.records.prep import split_scenes, split_views


def _cfg(**kw):
    c = configlib.load_config("configs/prep.py:quick").to_dict()
    c.update(kw)
    return c


@pytest.mark.parametrize("n", [2, 3, 4, 8, 24, 100])
def test_splits_are_disjoint_cover_the_scenes_and_follow_the_rule(n):
    sp = split_scenes(_cfg(), range(n))
    tr, va, te = set(sp["train"]), set(sp["val"]), set(sp["test"])
    assert not (tr & va) and not (tr & te) and not (va & te) and tr | va | te == set(range(n))
    n_test = int(np.ceil(0.25 * n))
    assert sp["test"] == list(range(n - n_test, n))          # the last 25 % of the scenes
    n_rest = n - n_test
    want_val = 0 if n_rest < 2 else max(1, int(np.ceil(0.15 * n_rest)))
    assert sp["val"] == list(range(n_rest - want_val, n_rest))  # the last 15 % of the training scenes
    assert len(sp["train"]) >= 1


def test_the_demo_world_and_paper_splits():
    sp = split_scenes(_cfg(), range(24))   # the demo world: 24 scenes
    assert sp == dict(train=list(range(15)), val=[15, 16, 17], test=list(range(18, 24)))
    paper = configlib.load_config("configs/prep.py:paper").to_dict()
    sp = split_scenes(paper, range(100))
    assert sp["test"] == list(range(85, 100)) and sp["val"] == list(range(72, 85)) and sp["train"] == list(range(72))


def test_splits_are_fixed_by_the_config_not_by_the_view_order():
    views = [(s, v) for s in range(8) for v in range(3)]
    rng = np.random.default_rng(0)
    shuffled = [views[i] for i in rng.permutation(len(views))]
    a, b = split_views(_cfg(), sorted(views)), split_views(_cfg(), sorted(shuffled))
    assert a == b and set(a) == {"train", "val", "test"}
    assert split_views(_cfg(val_fraction=0.0), views).keys() == {"train", "test"}
    # explicit lists
    sp = split_scenes(_cfg(val_scenes=(0, 2), test_scenes=(7,)), range(8))
    assert sp == dict(train=[1, 3, 4, 5, 6], val=[0, 2], test=[7])
    with pytest.raises(GsjError, match="share scenes"):
        split_scenes(_cfg(val_scenes=(7,), test_scenes=(7,)), range(8))
    with pytest.raises(GsjError, match="not training scenes"):
        split_scenes(_cfg(val_scenes=(9,)), range(8))
    with pytest.raises(GsjError, match="val_fraction"):
        split_scenes(_cfg(val_fraction=1.0), range(8))


@pytest.mark.xdist_group("records_synthetic")
def test_prep_json_records_the_splits(tmp_path_factory):
    out, cfg, report = synthetic_records(tmp_path_factory)
    meta = json.loads((out / "prep.json").read_text())
    assert meta["split_scenes"] == dict(train=[0, 1], val=[2], test=[3])
    assert meta["config"]["val_fraction"] == 0.15 and meta["config"]["val_scenes"] == []
    assert report["splits"]["val"]["scenes"] == [2] and report["splits"]["val"]["records"] > 0
    for split, svs in meta["splits"].items():
        assert {s for s, _ in svs} == set(meta["split_scenes"][split])


def test_training_refuses_missing_val_and_test_as_validation(tmp_path):
    from gsj.train.loop import record_splits
    (tmp_path / "prep.json").write_text(json.dumps(dict(splits={"train": [[0, 0]], "test": [[1, 0]]})))
    cfg = configlib.load_config("configs/supervisor.py:tiny")
    with cfg.unlocked():
        cfg.data.records_dir = str(tmp_path)
    with pytest.raises(GsjError, match="no split 'val'"):
        record_splits(cfg)
    (tmp_path / "prep.json").write_text(json.dumps(dict(split_scenes={"train": [0, 1], "val": [2], "test": [3]})))
    assert record_splits(cfg) == {"train": [0, 1], "val": [2], "test": [3]}
    cfg.data.eval_split = "test"
    with pytest.raises(GsjError, match="must not look at the test scenes"):
        record_splits(cfg)
    assert configlib.load_config("configs/supervisor.py:quick").data.eval_split == "val"


def test_prep_config_default_has_a_validation_split():
    c = prep_config()
    assert c.val_fraction == 0.15 and tuple(c.val_scenes) == ()
