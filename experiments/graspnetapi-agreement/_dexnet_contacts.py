"""dex-net's own close_fingers + get_grasp_score on given grasps: runs INSIDE the graspnetAPI venv.

    .venv-graspnetapi/bin/python experiments/graspnetapi-agreement/_dexnet_contacts.py MODEL IN.npy OUT_DIR

MODEL: models/%03d/textured (load_dexnet_model's argument); IN.npy (N, 7) float64 rows (centre (3),
axis (3), width) in the object frame, as collision_detection hands them to ParallelJawPtGrasp3D.
Writes OUT_DIR/{found,contacts,score}.npy: found (N,) bool (close_fingers), contacts (N, 4, 3) p1, n1,
p2, n2 (NaN without contact), score (N,) get_grasp_score over fc_list 1.2 ... 0.2 with get_config()'s
force-closure settings. .npy only (no pickle). Used by gsj/labels/dexnet.py's agreement check
(``dexnet_agreement.py`` beside this file).
"""

import os
import sys

import numpy as np


def main(model, inp, out) -> int:
    from graspnetAPI.utils.config import get_config
    from graspnetAPI.utils.dexnet.grasping.grasp import ParallelJawPtGrasp3D
    from graspnetAPI.utils.dexnet.grasping.grasp_quality_config import GraspQualityConfigFactory
    from graspnetAPI.utils.eval_utils import get_grasp_score, load_dexnet_model

    obj = load_dexnet_model(model)
    rows = np.load(inp)
    config = get_config()
    fc_list = np.array([1.2, 1.0, 0.8, 0.6, 0.4, 0.2])
    fcq = {}
    for value_fc in fc_list:
        value_fc = round(value_fc, 2)
        config['metrics']['force_closure']['friction_coef'] = value_fc
        fcq[value_fc] = GraspQualityConfigFactory.create_config(config['metrics']['force_closure'])
    n = len(rows)
    found = np.zeros(n, bool)
    contacts = np.full((n, 4, 3), np.nan)
    score = np.full(n, -1.0)
    for i, r in enumerate(rows):
        g = ParallelJawPtGrasp3D(ParallelJawPtGrasp3D.configuration_from_params(r[:3], r[3:6], r[6], 0.0), 0.0)
        f, cs = g.close_fingers(obj, check_approach=False)
        if f:
            found[i] = True
            contacts[i] = [np.ravel(cs[0].point), np.ravel(cs[0].normal), np.ravel(cs[1].point), np.ravel(cs[1].normal)]
        score[i] = get_grasp_score(g, obj, fc_list, fcq)
    os.makedirs(out, exist_ok=True)
    for name, arr in (("found", found), ("contacts", contacts), ("score", score)):
        np.save(os.path.join(out, f"{name}.npy"), arr, allow_pickle=False)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
