"""One key for the crop: the supervisor's data.crop_size / data.num_points 0 (the paper presets'
default) are the records' S and P, read from their prep.json when training starts (issue 26)."""
import json

import pytest

from gsj import configlib
from gsj.demo import REPO_ROOT
from gsj.errors import GsjError
from gsj.train import loop


def _cfg(preset, **over):
    cfg = configlib.load_config(str(REPO_ROOT / "configs" / "supervisor.py") + f":{preset}")
    return configlib.apply_overrides(cfg, {k: str(v) for k, v in over.items()}, source="test")


def _records(tmp_path, **prep):
    (tmp_path / "prep.json").write_text(json.dumps({"status": "done", "config": prep}))
    return str(tmp_path)


def test_paper_presets_take_p_and_s_from_the_records(tmp_path):
    for preset in ("kinect", "realsense", "paper"):
        cfg = _cfg(preset, **{"data.records_dir": _records(tmp_path, num_points=1000, crop_size=512)})
        assert (cfg.data.num_points, cfg.data.crop_size) == (0, 0)   # one key: prep's
        got = loop.resolve_input_sizes(cfg)
        assert (got.data.num_points, got.data.crop_size) == (1000, 512)
        assert (cfg.data.num_points, cfg.data.crop_size) == (0, 0)   # a copy: the caller's config is kept


def test_a_positive_size_is_a_reduction_and_is_kept(tmp_path):
    cfg = _cfg("quick", **{"data.records_dir": _records(tmp_path, num_points=512, crop_size=128)})
    got = loop.resolve_input_sizes(cfg)
    assert (got.data.num_points, got.data.crop_size) == (256, 32)
    half = loop.resolve_input_sizes(_cfg("quick", **{"data.records_dir": str(tmp_path), "data.num_points": 0}))
    assert (half.data.num_points, half.data.crop_size) == (512, 32)


def test_records_sizes_without_records_are_one_clear_error(tmp_path):
    with pytest.raises(GsjError, match=r"data.num_points=0 means 'the records' size', but data.source='synthetic'"):
        loop.resolve_input_sizes(_cfg("kinect", **{"data.source": "synthetic"}))
    with pytest.raises(GsjError, match=r"prep.json is missing: data.num_points=0 takes the size from the records"):
        loop.resolve_input_sizes(_cfg("kinect", **{"data.records_dir": str(tmp_path / "nowhere")}))
    with pytest.raises(GsjError, match=r"no positive 'crop_size': not written by gsj prep"):
        loop.resolve_input_sizes(_cfg("kinect", **{"data.records_dir": _records(tmp_path, num_points=1000)}))
