"""Contact-GraspNet point ops (FPS, ball query, kNN interpolation) against brute-force NumPy."""

from __future__ import annotations

import numpy as np
import pytest

from gsj.models import cgn_ops as ops


def fps_reference(points, k, start):
    """Textbook FPS in NumPy float32 (first index on ties)."""
    points = points.astype(np.float32)
    idx = [start]
    mind = np.full(points.shape[0], np.inf, np.float32)
    for _ in range(k - 1):
        d = ((points - points[idx[-1]]) ** 2).sum(-1, dtype=np.float32)
        mind = np.minimum(mind, d)
        idx.append(int(np.argmax(mind)))
    return np.array(idx)


def ball_reference(points, centres, r, k):
    """Per centre: the in-ball indices (d^2 < r^2) in index order, first k."""
    out = []
    for c in centres.astype(np.float32):
        d2 = ((points.astype(np.float32) - c) ** 2).sum(-1, dtype=np.float32)
        out.append(np.flatnonzero(d2 < np.float32(r) ** 2)[:k])
    return out


def random_cloud(seed, n):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-0.1, 0.1, (n, 3)).astype(np.float32)
    p[: n // 4, 2] = 0.0  # a plane (a table) plus a blob, like a view
    return p


@pytest.mark.parametrize("seed,start", [(0, 0), (1, 7), (2, 123)])
def test_fps_matches_bruteforce(seed, start):
    p = random_cloud(seed, 600)
    got = np.asarray(ops.farthest_point_sampling(p, 64, start))
    np.testing.assert_array_equal(got, fps_reference(p, 64, start))
    assert got[0] == start and len(set(got.tolist())) == 64


def test_fps_known_answer_on_a_line():
    # Points on a line at 0, 1, 3, 10: from 0 the farthest is 10, then 3 (3 vs 7 -> min 3 ... ) etc.
    p = np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0], [10, 0, 0]], np.float32)
    np.testing.assert_array_equal(np.asarray(ops.farthest_point_sampling(p, 4, 0)), [0, 3, 2, 1])
    np.testing.assert_array_equal(np.asarray(ops.farthest_point_sampling(p, 2, 3)), [3, 0])


@pytest.mark.parametrize("seed", [0, 3])
def test_ball_query_first_by_index(seed):
    p = random_cloud(seed, 700)
    rng = np.random.default_rng(seed + 10)
    centres = p[rng.choice(700, 50, replace=False)]
    radii = (0.02, 0.04, 0.08)
    k = 16  # small cap so that many balls overflow it (the rule under test)
    got = ops.ball_query(p, centres, radii, k, chunk=16)  # 50 centres: a padded last chunk
    overflow = 0
    for (idx, valid), r in zip(got, radii):
        idx, valid = np.asarray(idx), np.asarray(valid)
        ref = ball_reference(p, centres, r, k)
        full = ball_reference(p, centres, r, 10 ** 9)
        for i in range(len(centres)):
            np.testing.assert_array_equal(idx[i][valid[i]], ref[i])
            assert (idx[i][~valid[i]] == p.shape[0]).all()
            overflow += len(full[i]) > k
    assert overflow > 20  # the cap really bit


def test_ball_query_centre_is_its_own_neighbour_and_boundary_is_open():
    p = np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [0.25, 0, 0]], np.float32)
    (idx, valid), = ops.ball_query(p, p[:1], (0.5,), 4)
    # d = 0.5 is NOT inside radius 0.5 (strict), d = 0 and 0.25 are.
    np.testing.assert_array_equal(np.asarray(idx)[0], [0, 3, 4, 4])
    np.testing.assert_array_equal(np.asarray(valid)[0], [True, True, False, False])


def test_knn_interpolate_matches_bruteforce():
    rng = np.random.default_rng(5)
    px = rng.normal(size=(80, 3)).astype(np.float32)
    x = rng.normal(size=(80, 7)).astype(np.float32)
    py = rng.normal(size=(30, 3)).astype(np.float32)
    py[0] = px[4]  # exact hit: the 1e-16 clamp makes it (almost) copy x[4]
    got = np.asarray(ops.knn_interpolate(x, px, py, k=3))
    d2 = ((py[:, None].astype(np.float64) - px[None]) ** 2).sum(-1)
    nn = np.argsort(d2, axis=1)[:, :3]
    w = 1.0 / np.maximum(np.take_along_axis(d2, nn, 1), 1e-16)
    ref = (w[:, :, None] * x[nn]).sum(1) / w.sum(1, keepdims=True)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got[0], x[4], rtol=1e-5, atol=1e-6)


def test_knn_interpolate_onto_own_positions_is_identity():
    # cgn's first feature-propagation level interpolates the 128 centres onto themselves.
    rng = np.random.default_rng(6)
    px = rng.normal(size=(40, 3)).astype(np.float32)
    x = rng.normal(size=(40, 5)).astype(np.float32)
    np.testing.assert_allclose(np.asarray(ops.knn_interpolate(x, px, px, k=3)), x, rtol=1e-5, atol=1e-6)
