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


@pytest.fixture(scope="session", autouse=True)
def shared_compilation_cache(tmp_path_factory):
    """One persistent XLA cache for the whole run: the xdist workers and their child processes
    (which inherit JAX_COMPILATION_CACHE_DIR) share it, so a program compiled by one test (the
    tiny supervisor's step, a detector step, ...) is read by the next test that builds it.
    Only compilations of >= 1 s are written (writing every small one costs more than it saves).
    GSJ_TEST_JAX_CACHE=0 turns it off."""
    if os.environ.get("GSJ_TEST_JAX_CACHE", "1") == "0":
        yield None
        return
    import jax

    base = tmp_path_factory.getbasetemp()
    d = (base.parent if base.name.startswith("popen-gw") else base) / "jax_cache_session"
    d.mkdir(parents=True, exist_ok=True)
    keys = {"jax_compilation_cache_dir": str(d), "jax_persistent_cache_min_compile_time_secs": 1.0}
    old = {k: getattr(jax.config, k) for k in keys}
    env = {"JAX_COMPILATION_CACHE_DIR": str(d), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1.0"}
    old_env = {k: os.environ.get(k) for k in env}
    for k, v in keys.items():
        jax.config.update(k, v)
    os.environ.update(env)
    yield d
    for k, v in old.items():
        jax.config.update(k, v)
    for k, v in old_env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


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
