"""``gsj ap`` beside graspnetAPI 1.2.11's own eval_scene on the same dump folder (optional: its venv).

Runs benchmarks/ap_speed.py on a one-scene world (2 views, antipodal grasps dumped): gsj's
``dump_ap`` and graspnetAPI's eval_scene body (its GraspGroup NMS, eval_grasp, collision_detection,
get_grasp_score) in .venv-graspnetapi (``make graspnetapi-venv``). Skipped, saying so, without it.
"""

import json
import os
import subprocess
import sys

import pytest

from world_fixtures import REPO

sys.path.insert(0, str(REPO / "experiments" / "graspnetapi-agreement"))
import graspnetapi_agreement as agreement  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("graspnetapi_agreement")]


def test_gsj_ap_equals_graspnetapis_eval_scene(tmp_path):
    if agreement.venv_python() is None:
        where = os.environ.get("GSJ_GRASPNETAPI_VENV", agreement.DEFAULT_VENV)
        pytest.skip(f"graspnetAPI venv not built ({where}); run: {agreement.SETUP}")
    out = tmp_path / "ap.json"
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "ap_speed.py"), "--views", "2",
                        "--json", str(out)], capture_output=True, text=True, cwd=REPO, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    f = json.loads(out.read_text())["figures"]
    assert abs(f["gsj_ap"] - f["graspnetapi_ap"]) <= 0.5, f          # the bar; measured: equal
    assert f["entries_equal"] >= 0.99, f
    assert 0 < f["graspnetapi_ap"] < 100, f                          # not a vacuous 0 = 0
