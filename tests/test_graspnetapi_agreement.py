"""gsj's modes graspnetapi and dexnet beside graspnetAPI 1.2.11's own evaluation (optional: needs its venv).

Runs experiments/graspnetapi-agreement/graspnetapi_agreement.py on a tiny world (one view, 3
objects): graspnetAPI's own collision_detection and dex-net get_grasp_score in .venv-graspnetapi (built by
``make graspnetapi-venv``), gsj in its three modes on the same grasps. Skipped, saying so, without
that venv.
"""

import json
import os
import subprocess
import sys

import pytest

from world_fixtures import REPO

SCRIPT = REPO / "experiments" / "graspnetapi-agreement" / "graspnetapi_agreement.py"
sys.path.insert(0, str(SCRIPT.parent))
import graspnetapi_agreement as agreement  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("graspnetapi_agreement")]


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    if agreement.venv_python() is None:
        where = os.environ.get("GSJ_GRASPNETAPI_VENV", agreement.DEFAULT_VENV)
        pytest.skip(f"graspnetAPI venv not built ({where}); run: {agreement.SETUP}")
    out = tmp_path_factory.mktemp("agreement") / "agreement.json"
    r = subprocess.run([sys.executable, str(SCRIPT), "--views", "1",
                        "--objects", "3", "--grasps-per-view", "200", "--json", str(out)],
                       capture_output=True, text=True, cwd=REPO, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(out.read_text())["figures"]


def test_collision_and_empty_agree_with_graspnetapis_own_collision_detection(measured):
    gapi, exact = measured["graspnetapi"], measured["exact"]
    assert gapi["collision"] >= 0.97 and gapi["empty"] >= 0.99 and gapi["object"] >= 0.99, gapi
    assert gapi["collision"] >= exact["collision"]       # rule (a) is what closes the gap


def test_force_closure_differs_only_where_dexnet_normals_or_its_zero_crossing_do(measured):
    gapi = measured["graspnetapi"]
    # gsj's friction test on dex-net's own contacts and normals reproduces graspnetAPI's ladder
    assert gapi["ladder_from_graspnetapi_contacts"] >= 0.99, gapi
    # where both find contacts they are the same points (rules (b), (c)); the normals differ (d)
    assert gapi["contact_geometry"]["point_offset_mm_median"] < 0.1, gapi["contact_geometry"]
    assert gapi["contact_geometry"]["normal_angle_deg_median"] > 1.0, gapi["contact_geometry"]
    # so every "good at 0.4" disagreement is a normal (both have contacts) or a crossing dex-net's
    # quadratic fit rejects on a flat face (it finds none, gsj does); none from collision / empty
    causes = gapi["good04_disagreements"]
    assert causes["collision_or_empty"] == 0 and causes["gsj_no_contact"] == 0, causes
    assert causes["neither_contact"] == 0, causes
    assert causes["graspnetapi_no_contact"] == causes["graspnetapi_no_contact_zero_crossing_rejected"], causes
    assert causes["total"] == causes["both_contacts_normals"] + causes["graspnetapi_no_contact"], causes
    # kappa >= 0.85 on "good at 0.4" does not hold with exact normals (0.72 on 650 grasps of two
    # views, benchmarks/RESULTS.md); this floor only guards against a collapse
    assert gapi["kappa_good04"] >= 0.6, gapi


def test_mode_dexnet_is_graspnetapis_evaluation(measured):
    # mode dexnet transcribes dex-net's contact model on the SDF: the ladder (collision, empty and
    # the force-closure walk together) equals graspnetAPI's for >= 98% of grasps (100.0% measured)
    dex = measured["dexnet"]
    assert dex["collision"] >= 0.99 and dex["empty"] >= 0.99 and dex["object"] >= 0.99, dex
    assert dex["ladder_all"] >= 0.98, dex
    assert dex["kappa_good04"] >= 0.95, dex
    assert dex["contact_geometry"]["normal_angle_deg_median"] < 0.01, dex["contact_geometry"]
