"""A synthetic box and its grasps for the 6-DOF GraspNet tests (no world: fast, analytic)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

BOX = np.array([0.06, 0.04, 0.10])   # extents along x, y, z (metres), centred at the origin
# the tests' network: 128 points, 16 / 4 centres, widths x 0.125
TINY = dict(num_points=128, nclusters=16, nsample=32, nclusters2=4, nsample2=16, scale=0.125, fc=64)


def box_cloud(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniform on the box's surface (faces by area)."""
    rng = np.random.default_rng(seed)
    ex = BOX / 2
    areas = np.array([BOX[1] * BOX[2], BOX[0] * BOX[2], BOX[0] * BOX[1]])
    face = rng.choice(3, size=n, p=areas / areas.sum())
    p = rng.uniform(-1, 1, size=(n, 3)) * ex
    sign = rng.choice([-1.0, 1.0], size=n)
    p[np.arange(n), face] = sign * ex[face]
    return p.astype(np.float32)


def frame(approach, closing) -> np.ndarray:
    a = np.asarray(approach, np.float64)
    y = np.asarray(closing, np.float64)
    return np.stack([a, y, np.cross(a, y)], axis=1)


def box_grasps(depth: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Four good grasps (R (4, 3, 3), t (4, 3)) closing across the box's 4 cm side: three from the
    top at x = -2, 0, 2 cm (fingertips 2 cm below the top face), one from the +x side."""
    top = frame([0, 0, -1], [0, 1, 0])
    side = frame([-1, 0, 0], [0, 1, 0])
    R = np.stack([top, top, top, side])
    tips = np.array([[-0.02, 0, 0.03], [0.0, 0, 0.03], [0.02, 0, 0.03], [0.01, 0, 0.0]])
    t = tips - depth * R[:, :, 0]
    return R, t


def perturb(rng, R, t, t_range, deg_range):
    """Each grasp moved by a translation of length uniform in t_range (metres) along a uniform
    direction, and turned about its grasp point by an angle uniform in deg_range about a uniform axis."""
    n = len(t)
    def unit(k):
        v = rng.normal(size=(k, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    dt = unit(n) * rng.uniform(*t_range, size=(n, 1))
    dR = Rotation.from_rotvec(unit(n) * np.deg2rad(rng.uniform(*deg_range, size=(n, 1)))).as_matrix()
    return np.einsum("kij,kjl->kil", dR, R), t + dt


def labelled_batch(rng, R, t, cp, points, clouds: int = 4, per_cloud: int = 8):
    """An evaluator batch on the box: half jittered positives (<= 2 mm, <= 3 deg), half negatives
    (either 1.5-5 cm away or turned 25-90 deg), control points (clouds, per_cloud, 6, 3)."""
    from gsj.train.graspnet6dof import control_points_np

    cps, labels, pts = [], [], []
    for _ in range(clouds):
        k = rng.integers(0, len(t), size=per_cloud)
        pR, pt = perturb(rng, R[k], t[k], (0.0, 0.002), (0.0, 3.0))
        neg = np.arange(per_cloud) >= per_cloud // 2
        shift = rng.random(per_cloud) < 0.5
        nR1, nt1 = perturb(rng, R[k], t[k], (0.015, 0.05), (0.0, 3.0))
        nR2, nt2 = perturb(rng, R[k], t[k], (0.0, 0.002), (25.0, 90.0))
        nR = np.where(shift[:, None, None], nR1, nR2)
        nt = np.where(shift[:, None], nt1, nt2)
        gR = np.where(neg[:, None, None], nR, pR)
        gt = np.where(neg[:, None], nt, pt)
        cps.append(control_points_np(gR, gt, cp))
        labels.append((~neg).astype(np.float32))
        pts.append(points[rng.permutation(len(points))])
    return dict(points=np.stack(pts).astype(np.float32), cp=np.stack(cps).astype(np.float32),
                label=np.stack(labels))


class BoxSource:
    """A training source (``len``, ``example(i, rng)``) of box clouds with the box's four good grasps
    and perturbed ones 3-5 cm off as the bad cells, through gsj.train.graspnet6dof.object_example."""

    def __init__(self, cfg, n: int = 4):
        from gsj.train import graspnet6dof as T

        self.cfg, self.n = cfg, n
        self.cp = T.model_config(cfg).control_points()
        self.R, self.t = box_grasps(float(cfg.model.depth))
        self.bR, self.bt = perturb(np.random.default_rng(1), self.R.repeat(8, 0), self.t.repeat(8, 0),
                                   (0.03, 0.05), (0.0, 10.0))

    def __len__(self):
        return self.n

    def example(self, i: int, rng):
        from gsj.train import graspnet6dof as T

        cloud = box_cloud(300, seed=i) + np.float32(0.3) * np.array([0, 0, 1], np.float32)   # 30 cm off the camera
        off = np.array([0, 0, 0.3])
        ex = T.object_example(cloud, self.R, self.t + off, self.bR, self.bt + off, str(self.cfg.network),
                              self.cfg.data, self.cp, int(self.cfg.model.num_points), rng)
        ex.pop("centre")
        return ex
