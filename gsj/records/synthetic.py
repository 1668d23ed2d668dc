"""A stand-in world for the records pipeline: analytic depth views and synthetic ground truth.

``cfg.source = "synthetic"`` makes prep use these instead of a GraspNet root, estimator and
mesh evaluation, so the records engine (crops, Beam, cache/resume, loader) can be tested and
benchmarked on its own. A view is a tilted plane with one box on it, seen by a pinhole camera;
grasps sit on observed surface points with random rotations; the ground truth is random but
consistent (the ladder follows the continuous friction). Per view, two extra grasps exercise
the documented skips: one behind the camera, one far from every observed point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsj import geometry
from gsj.errors import require

MU_LIST = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)


@dataclass(frozen=True)
class SyntheticView:
    scene: int
    camera: str
    view: int
    depth_m: np.ndarray   # (H, W) float32 metres, 0 = invalid
    K: np.ndarray         # (3, 3)


def view_seed(seed: int, scene: int, camera: str, view: int) -> list[int]:
    """The per-view seed sequence (order-independent, so any worker computes the same view)."""
    return [int(seed), int(scene), int(view), sum(camera.encode())]


def synthetic_view(scene: int, camera: str, view: int, *, height: int = 96, width: int = 128,
                   seed: int = 0, noise_m: float = 0.0) -> SyntheticView:
    """A tilted plane at ~0.6 m with a 6 cm box on it; ~2% of pixels invalid; optional gaussian noise."""
    rng = np.random.default_rng(view_seed(seed, scene, camera, view) + [1])
    K = geometry.intrinsics(0.9 * width, 0.9 * width, (width - 1) / 2, (height - 1) / 2)
    rays = geometry.pixel_rays(K, height, width)
    # Plane n . p = d with a random small tilt.
    n = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), -1.0])
    n /= np.linalg.norm(n)
    d = -0.6 * rng.uniform(0.9, 1.1)
    depth = d / (rays @ n)
    r0, c0 = rng.integers(height // 4, height // 2), rng.integers(width // 4, width // 2)
    depth[r0:r0 + height // 4, c0:c0 + width // 4] -= 0.06
    if noise_m > 0:
        depth = depth + rng.normal(0.0, noise_m, depth.shape)
    depth[rng.random((height, width)) < 0.02] = 0.0
    return SyntheticView(scene, camera, view, depth.astype(np.float32), K)


def ladder(mu: np.ndarray) -> np.ndarray:
    """Smallest mu in MU_LIST >= mu (-1 if none)."""
    mu = np.asarray(mu, dtype=np.float64)
    idx = np.searchsorted(np.asarray(MU_LIST), mu, side="left")
    out = np.asarray(MU_LIST + (-1.0,), dtype=np.float32)[np.minimum(idx, len(MU_LIST))]
    return np.where(np.isfinite(mu), out, np.float32(-1.0)).astype(np.float32)


def synthetic_results(view: SyntheticView, rng: np.random.Generator, *, num_grasps: int = 12) -> dict:
    """Grasps and ground truth for one synthetic view (the stand-in of estimate+NMS+evaluate).

    Returns dict(grasps (N, 17) float32, object_id (N,) int32, collision, empty, contact_found
    (N,) bool, min_friction, min_friction_ladder (N,) float32, num_estimated int).
    """
    rows, cols = np.nonzero(view.depth_m > 0)
    require(num_grasps <= len(rows), f"config key synthetic.num_grasps={num_grasps}: a synthetic view has only "
            f"{len(rows)} pixels with depth to put grasps on; lower it (or raise synthetic.height / width)")
    pick = rng.choice(len(rows), size=num_grasps, replace=False)
    z = view.depth_m[rows[pick], cols[pick]].astype(np.float64)
    K = view.K
    t = np.stack([(cols[pick] - K[0, 2]) * z / K[0, 0], (rows[pick] - K[1, 2]) * z / K[1, 1], z], 1)
    t = np.concatenate([t, [[0.0, 0.0, -0.5], [0.0, 0.0, 3.0]]])  # behind camera; no points near
    n = len(t)
    R = geometry.random_rotations(rng, n)
    g = np.zeros((n, 17), np.float32)
    g[:, 0] = rng.uniform(0.0, 1.0, n)
    g[:, 1] = rng.uniform(0.02, 0.08, n)
    g[:, 2] = 0.02
    g[:, 3] = 0.02
    g[:, 4:13] = R.reshape(n, 9)
    g[:, 13:16] = t
    object_id = rng.integers(-1, 4, n).astype(np.int32)
    g[:, 16] = object_id
    collision = rng.random(n) < 0.2
    empty = ~collision & (rng.random(n) < 0.1)
    mu = rng.uniform(0.05, 1.6, n)
    mu[rng.random(n) < 0.1] = np.inf
    contact_found = np.isfinite(mu) & ~collision & ~empty
    mu = np.where(contact_found, mu, np.inf)
    lad = np.where(collision | empty, np.float32(-1.0), ladder(mu))
    return dict(grasps=g, object_id=object_id, collision=collision, empty=empty,
                contact_found=contact_found, min_friction=mu.astype(np.float32),
                min_friction_ladder=lad.astype(np.float32), num_estimated=np.int64(n + 3))
