"""Helpers shared by the records tests: a synthetic-source prep config and record decoding."""

from __future__ import annotations

from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PREP_CONFIG = str(REPO / "configs" / "prep.py")


def prep_config(preset: str = "synthetic", **overrides):
    """configs/prep.py:<preset> with dotted-key overrides (``**{"synthetic.num_grasps": 8}``)."""
    from gsj import configlib

    cfg = configlib.load_config(f"{PREP_CONFIG}:{preset}")
    return configlib.apply_overrides(cfg, {k: str(v) for k, v in overrides.items()}, source="test")


def decoded_records(records_dir, split: str) -> list[dict]:
    """Every record of a split, decoded, in stored order."""
    from gsj.records.loader import open_records

    src = open_records(records_dir).builder.as_data_source(split)
    return [src[i] for i in range(len(src))]


def assert_records_equal(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert set(x) == set(y)
        for k in x:
            np.testing.assert_array_equal(np.asarray(x[k]), np.asarray(y[k]), err_msg=k)


_CACHE: dict[str, tuple] = {}


def synthetic_records(tmp_path_factory):
    """(out, cfg, report) of one synthetic-source prep, made once per test process.

    Tests that use it carry ``pytest.mark.xdist_group("records_synthetic")`` so that xdist runs
    them in one worker and the prep (Beam start-up dominates) happens once. Do not modify it:
    copy it (``shutil.copytree``) to change files.
    """
    from gsj.records.prep import run_prep

    key = str(tmp_path_factory.getbasetemp())
    if key not in _CACHE:
        out = tmp_path_factory.mktemp("records") / "syn"
        cfg = prep_config()
        _CACHE[key] = (out, cfg, run_prep(cfg, out, progress=False))
    return _CACHE[key]
