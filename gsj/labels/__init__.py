"""Ground-truth grasp labels: collision/empty, force-closure friction, assignment, overconfidence.

Light: importing ``gsj.labels`` loads NumPy/SciPy only; trimesh is used by ``evaluate``.
"""

from gsj.labels.collision import points_in_gripper  # noqa: F401
from gsj.labels.force_closure import (  # noqa: F401
    MU_LIST, ladder_from_min_friction, min_friction_from_contacts)
from gsj.labels.overconfidence import label_overconfidence  # noqa: F401


def good_grasps(result: dict, mu: float = 0.4):
    """(N,) bool of an ``evaluate_view_grasps`` result: good = force closure at friction <= mu
    (the ladder compared in float32, as stored) and no collision."""
    import numpy as np

    lad = np.asarray(result["min_friction_ladder"], np.float32)
    return (lad > 0) & (lad <= np.float32(mu)) & ~np.asarray(result["collision"], bool)


def evaluate_view_grasps(grasps, view, meshes, cfg=None, **kwargs):
    """Ground truth of grasps on one view; see gsj.labels.evaluate.evaluate_view_grasps."""
    from gsj.labels.evaluate import evaluate_view_grasps as _impl
    return _impl(grasps, view, meshes, cfg, **kwargs)
