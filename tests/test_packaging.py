"""The wheel: built offline with ``python -m build``, installed in a fresh venv, run from elsewhere.

The fresh venv has no gsj of its own but the wheel; its third-party packages come from the
project's .venv through a ``.pth`` line (a path added that way is not a site directory, so
the editable install's own ``.pth`` hook in .venv is not run and cannot shadow the wheel).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gsj import __version__
from gsj.configlib import REPO_ROOT, resolve_config_path, shipped_configs

pytestmark = pytest.mark.xdist_group("packaging")


def test_config_resolution_prefers_the_working_directory_then_the_checkout(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_config_path("configs/world.py") == REPO_ROOT / "configs" / "world.py"
    own = tmp_path / "configs" / "world.py"
    own.parent.mkdir()
    own.write_text("# the user's own\n")
    assert resolve_config_path("configs/world.py") == Path("configs/world.py")
    assert "configs/world.py" in shipped_configs() and "configs/demo.py" in shipped_configs()


@pytest.mark.slow
def test_wheel_installs_in_a_fresh_venv_and_generates_a_world(tmp_path):
    # Build from a clean copy of the source: a stale build/ in the checkout must not leak in.
    src = tmp_path / "src"
    shutil.copytree(REPO_ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "runs", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache"))
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist),
                    str(src)], check=True, capture_output=True, cwd=tmp_path)
    wheels = list(dist.glob("gsj-*.whl"))
    assert [w.name for w in wheels] == [f"gsj-{__version__}-py3-none-any.whl"]
    names = set(zipfile.ZipFile(wheels[0]).namelist())
    shipped = {f"configs/{p.name}" for p in (REPO_ROOT / "configs").glob("*.py")}
    assert shipped and shipped <= names, sorted(shipped - names)
    meta = zipfile.ZipFile(wheels[0]).read(f"gsj-{__version__}.dist-info/METADATA").decode()
    assert "Requires-Dist: apache-beam" in meta  # Beam is a core dependency, not an extra

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "gsj_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", str(wheels[0])],
                   check=True, capture_output=True)

    work = tmp_path / "elsewhere"  # not the checkout: configs/ must come from the wheel
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run([str(py), "-c", "import gsj, gsj.configlib as c; print(gsj.__file__); "
                            "print(c.resolve_config_path('configs/world.py'))"],
                           check=True, capture_output=True, text=True, cwd=work, env=env).stdout.split()
    assert where[0].startswith(site) and where[1].startswith(site), where
    gsj_bin = env_dir / "bin" / "gsj"
    version = subprocess.run([str(gsj_bin), "--version"], capture_output=True, text=True, cwd=work, env=env)
    assert (version.returncode, version.stdout.strip()) == (0, f"gsj {__version__}")
    run = subprocess.run([str(gsj_bin), "world", "--config", "configs/world.py:tiny", "--out", "w",
                          "--no-progress", "--config.num_scenes=1"],
                         capture_output=True, text=True, cwd=work, env=env)
    assert run.returncode == 0, run.stderr
    assert "1 scenes x 2 views x 2 cameras (320x180)" in run.stdout
    depth = work / "w" / "scenes" / "scene_0000" / "kinect" / "depth"
    assert sorted(p.name for p in depth.iterdir()) == ["0000.png", "0001.png"]
    import json
    manifest = json.loads((work / "w" / "world.json").read_text())
    assert manifest["config"]["num_models"] == 6 and manifest["versions"]["gsj"] == __version__
    bad = subprocess.run([str(gsj_bin), "world", "--config", "configs/nope.py", "--out", "x"],
                         capture_output=True, text=True, cwd=work, env=env)
    assert bad.returncode == 2 and "configs/world.py" in bad.stderr and "Traceback" not in bad.stderr
    assert np.load(work / "w" / "scenes" / "scene_0000" / "kinect" / "camK.npy").shape == (3, 3)
