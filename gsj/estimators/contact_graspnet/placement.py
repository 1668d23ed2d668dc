"""Contact-GraspNet's contact grasps -> graspnetAPI grasps: the one placement shared by the
estimator (a network's predictions) and the training targets (which label grasps, rebuilt from
their contact, baseline, approach and the width the network can output, stay good).

A contact grasp is a contact point p, unit approach a and baseline b (from p towards the other
jaw's contact) and a width w (contact to contact). graspnetAPI's frame: R = [a, b, a x b]; the
fingertip line t + depth * a runs ``tip_offset_m`` beyond the contacts' midpoint along a.

Jaw clearance: the near contact p is observed, the far one is only predicted (w away), so a
width error moves only the far contact. With ``near_clearance_m`` n and ``far_clearance_m`` f
the near jaw starts n outside p and the far jaw f outside p + w b: opening w + n + f (at most
the gripper's), centred at p + (opening / 2 - n) b. A width a few mm short then still opens
beyond the far contact (the audit's oracle: 3.6 mm short turned 60-72% good label grasps into
42-56% with 5 mm each side, 58-74% with 10 mm at the far jaw). Without the two keys
(``width_margin_m`` m only: the imported network's settings) both jaws lie m / 2 outside:
centre p + w / 2 b, opening w + m. ``opening_m`` > 0: every grasp opens that wide instead.
"""

from __future__ import annotations

import numpy as np

PLACEMENT_KEYS = ("depth_m", "tip_offset_m", "width_margin_m", "near_clearance_m", "far_clearance_m", "opening_m")


def _get(settings, key, default=None):
    v = settings.get(key, default) if hasattr(settings, "get") else getattr(settings, key, default)
    return default if v is None else v


def place_grasps(contacts, approach, baseline, width, settings, max_width: float = 0.1):
    """contacts (G, 3), approach and baseline (G, 3) orthonormal pairs, width (G,) contact to
    contact; settings: ``depth_m``, ``tip_offset_m``, ``opening_m``, and ``near_clearance_m`` +
    ``far_clearance_m`` or ``width_margin_m`` (module docstring). -> R (G, 3, 3), t (G, 3),
    openings (G,), float64."""
    a = np.asarray(approach, np.float64)
    b = np.asarray(baseline, np.float64)
    w = np.maximum(np.asarray(width, np.float64), 0.0)
    p = np.asarray(contacts, np.float64)
    R = np.stack([a, b, np.cross(a, b)], axis=-1)
    near, far = _get(settings, "near_clearance_m"), _get(settings, "far_clearance_m")
    opening_m = float(_get(settings, "opening_m", 0.0))
    if near is None or far is None:        # symmetric: both jaws width_margin_m / 2 outside
        mid = p + 0.5 * np.asarray(width, np.float64)[:, None] * b
        widths = w + float(_get(settings, "width_margin_m", 0.0))
    else:                                  # the far jaw farther out than the near one
        widths = w + float(near) + float(far)
        mid = p + (0.5 * np.minimum(widths, max_width) - float(near))[:, None] * b
    if opening_m > 0:
        widths = np.full(w.shape, opening_m)
    widths = np.minimum(widths, max_width)
    t = mid + (float(_get(settings, "tip_offset_m", 0.0)) - float(settings["depth_m"])) * a
    return R, t, widths
