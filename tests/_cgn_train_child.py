"""A hand-made Contact-GraspNet training scene, and `gsj cgn-train` in a child process that stops for good.

``box_example``: a 4 x 6 x 10 cm box standing on a table patch, sampled as a point cloud, with
its known good grasps (pinches across the 4 cm faces from above on a 5 mm grid) and the
per-point labels of CGN's rule (a point is a positive contact within 5 mm of a good contact;
it takes that contact's baseline, approach and width), computed here in NumPy.

    python tests/_cgn_train_child.py MARKER STEP gsj-cgn-train-args...

runs ``gsj cgn-train`` on that scene (replacing the world's views); fetching the batch of
0-based step STEP writes MARKER and then waits for a signal forever, so a test can SIGKILL
the run at exactly that point (it synchronises on the file, not on timing).
"""

import signal
import sys
from pathlib import Path

import numpy as np

HALF = np.array([0.02, 0.03, 0.05])          # box half extents (x = the 4 cm jaw gap), centre z = 0.05
DEPTH = 0.1034                               # gripper depth (cgn)


def box_grasps():
    """The good grasps: (contacts (G, 3), baseline (G, 3), approach (G, 3), width (G,), poses (G, 4, 4));
    each pinch gives its two contacts as two rows, the baseline pointing to the other jaw."""
    ys, zs = np.meshgrid(np.arange(-0.02, 0.0201, 0.005), np.arange(0.05, 0.0901, 0.005), indexing="ij")
    ys, zs = ys.ravel(), zs.ravel()
    n = ys.size
    left = np.stack([np.full(n, -HALF[0]), ys, zs], 1)
    right = np.stack([np.full(n, HALF[0]), ys, zs], 1)
    contacts = np.concatenate([left, right])
    baseline = np.concatenate([np.tile([1.0, 0, 0], (n, 1)), np.tile([-1.0, 0, 0], (n, 1))])
    approach = np.tile([0.0, 0, -1.0], (2 * n, 1))
    width = np.full(2 * n, 2 * HALF[0])
    R = np.stack([baseline, np.cross(approach, baseline), approach], axis=-1)
    poses = np.tile(np.eye(4), (2 * n, 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = contacts - DEPTH * approach + width[:, None] / 2 * baseline
    return contacts, baseline, approach, width, poses


def box_cloud(num_points: int, seed: int = 0) -> np.ndarray:
    """(num_points, 3) points on the box's visible faces (sides and top) and a 16 x 16 cm table patch."""
    rng = np.random.default_rng(seed)
    n_x, n_y, n_top = int(0.4 * num_points), int(0.15 * num_points), int(0.1 * num_points)
    n_tab = num_points - n_x - n_y - n_top
    u = lambda k, lo, hi: rng.uniform(lo, hi, k)  # noqa: E731
    sx = np.stack([rng.choice([-1, 1], n_x) * HALF[0], u(n_x, -HALF[1], HALF[1]), u(n_x, 0, 0.1)], 1)
    sy = np.stack([u(n_y, -HALF[0], HALF[0]), rng.choice([-1, 1], n_y) * HALF[1], u(n_y, 0, 0.1)], 1)
    top = np.stack([u(n_top, -HALF[0], HALF[0]), u(n_top, -HALF[1], HALF[1]), np.full(n_top, 0.1)], 1)
    tab = np.empty((0, 3))
    while len(tab) < n_tab:   # the table around the box
        p = np.stack([u(4 * n_tab, -0.08, 0.08), u(4 * n_tab, -0.08, 0.08), np.zeros(4 * n_tab)], 1)
        p = p[(np.abs(p[:, 0]) > HALF[0]) | (np.abs(p[:, 1]) > HALF[1])]
        tab = np.concatenate([tab, p])
    pts = np.concatenate([sx, sy, top, tab[:n_tab]])
    return pts[rng.permutation(num_points)].astype(np.float32)


def point_labels(points, contacts, baseline, approach, width, radius=0.005):
    """CGN's label rule, NumPy: per point the nearest good contact; positive within ``radius``."""
    d2 = ((points[:, None, :].astype(np.float64) - contacts[None]) ** 2).sum(-1)
    j = d2.argmin(1)
    pos = d2[np.arange(len(points)), j] < radius ** 2
    z = lambda a: np.where(pos.reshape((-1,) + (1,) * (a.ndim - 1)), a[j], 0).astype(np.float32)  # noqa: E731
    return dict(contact=pos.astype(np.float32), baseline=z(baseline), approach=z(approach), width=z(width))


def box_example(num_points: int, max_grasps: int = 256, seed: int = 0) -> dict:
    """The scene as ``targets.view_example`` returns a view (fixed-size arrays)."""
    contacts, baseline, approach, width, poses = box_grasps()
    pts = box_cloud(num_points, seed)
    ex = dict(points=pts, **point_labels(pts, contacts, baseline, approach, width))
    g = len(poses)
    assert g <= max_grasps
    ex["gt_poses"] = np.concatenate([poses, np.tile(np.eye(4), (max_grasps - g, 1, 1))]).astype(np.float32)
    ex["gt_width"] = np.concatenate([width, np.zeros(max_grasps - g)]).astype(np.float32)
    ex["gt_valid"] = np.arange(max_grasps) < g
    return ex


def main() -> int:
    marker, stop_at, argv = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
    from gsj.cli import main as gsj_main
    from gsj.train import cgn

    def sources(cfg, log=print):
        return cgn.ArraySource([box_example(int(cfg.data.num_points), int(cfg.data.max_grasps))]), None

    real = cgn.step_batch

    def step_batch(source, step, *a, **kw):
        if step == stop_at:
            marker.write_text(str(stop_at))
            while True:
                signal.pause()
        return real(source, step, *a, **kw)

    cgn.make_sources = sources
    cgn.step_batch = step_batch
    return gsj_main(argv)


if __name__ == "__main__":
    sys.exit(main())
