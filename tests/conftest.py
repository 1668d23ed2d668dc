"""Test configuration: 4 host CPU devices for the data-parallel tests (set before jax loads)."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=4")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")


import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Property tests are deterministic: the same examples on every run and every machine (a fresh
# clone has no example database, so a random search could meet a rare input once and pass on
# rerun). ``derandomize`` draws each test's examples from a seed fixed by the test; no database
# is read or written; no deadline (timings on a loaded 2-core CI box are not a property). Tests
# keep their own ``max_examples``. To search afresh, GSJ_HYPOTHESIS_SEARCH=N runs every property
# test on N random examples (pin what it finds with ``@example``).
settings.register_profile("gsj", derandomize=True, database=None, deadline=None, print_blob=True)
settings.load_profile("gsj")
_SEARCH = int(os.environ.get("GSJ_HYPOTHESIS_SEARCH", "0") or 0)


def pytest_collection_modifyitems(config, items):
    if not _SEARCH:
        return
    for item in items:
        fn = getattr(item, "obj", None)
        if getattr(fn, "hypothesis", None) is not None:
            own = getattr(fn, "_hypothesis_internal_use_settings", None)
            fn._hypothesis_internal_use_settings = settings(own, max_examples=_SEARCH, derandomize=False)


@pytest.fixture(scope="session")
def mini_demo(tmp_path_factory):
    """The demo pipeline on configs/demo.py:mini, run once per test process: (cfg, out, report, log).

    Real artifacts of every stage (world, records, a trained supervisor with predictions and a
    sweep, rect records, a trained detector and its evaluation); tests/test_demo.py checks them
    and tests/test_notebooks.py runs the notebooks on them. Tests that use it share the xdist
    group "demo" so that one worker builds it.
    """
    from gsj import configlib
    from gsj.demo import REPO_ROOT, run_demo

    cfg = configlib.load_config(str(REPO_ROOT / "configs" / "demo.py") + ":mini")
    out = tmp_path_factory.mktemp("demo")
    logs = []
    text = run_demo(cfg, out, log=logs.append)
    return cfg, out, text, logs
