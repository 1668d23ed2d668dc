"""Point-cloud operators of Contact-GraspNet's PointNet++ in JAX: FPS, ball query, kNN interpolation.

They reproduce torch_cluster / torch_geometric as the cgn-pytorch network calls them:

- ``farthest_point_sampling``: torch_cluster ``fps`` (squared Euclidean distances, float32, the
  next point is the first index of the largest min-distance). torch_cluster is called with
  ``random_start=True`` (an unseeded C ``rand()``); here the start index is a parameter, 0 for
  reproducible runs.
- ``ball_query``: torch_cluster ``radius(x, y, r, max_num_neighbors=K)``: source points with
  squared distance < r**2 of a centre. Almost every level-0 ball holds more than K = 64 points,
  so which K are kept matters: we keep the FIRST K BY POINT INDEX, the rule of torch_cluster's
  GPU kernel (with the input in random order, as the estimator feeds it, an unbiased subset;
  its CPU kernel keeps the first K in KD-tree order instead, a spatially biased subset).
- ``knn_interpolate``: torch_geometric ``knn_interpolate`` (k nearest by squared distance,
  weights 1 / max(d**2, 1e-16), normalised weighted sum).

All are vectorised (no Python loops over points) and jit-able with static sizes.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def pairwise_sq_dists(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """(M, 3), (N, 3) -> (M, N) squared distances, by explicit differences (exact for d = 0)."""
    diff = a[:, None, :] - b[None, :, :]
    return jnp.sum(diff * diff, axis=-1)


@partial(jax.jit, static_argnames=("num_samples",))
def farthest_point_sampling(points: jnp.ndarray, num_samples: int, start: int | jnp.ndarray = 0) -> jnp.ndarray:
    """Indices (num_samples,) int32 of the farthest point sampling of points (N, 3), from ``start``.

    Iteration k picks the point whose squared distance to the points picked so far is largest
    (first index on ties). num_samples <= N.
    """
    points = jnp.asarray(points, jnp.float32)
    n = points.shape[0]
    start = jnp.asarray(start, jnp.int32)
    idx = jnp.zeros((num_samples,), jnp.int32).at[0].set(start)

    def body(k, carry):
        idx, mind = carry
        last = points[idx[k - 1]]
        d = jnp.sum((points - last) ** 2, axis=-1)
        mind = jnp.minimum(mind, d)
        return idx.at[k].set(jnp.argmax(mind).astype(jnp.int32)), mind

    mind0 = jnp.full((n,), jnp.inf, jnp.float32)
    idx, _ = jax.lax.fori_loop(1, num_samples, body, (idx, mind0))
    return idx


def _first_k_true(mask: jnp.ndarray, k: int):
    """Per row of mask (M, N): the column indices (M, k) int32 of its first k True entries.

    The running count ``cumsum(mask)`` is non-decreasing, so the j-th True entry is the first
    column where the count reaches j + 1: a binary search per (row, j), no sort. Rows with
    fewer than k True entries are padded with index N and valid = False.
    """
    n = mask.shape[1]
    # int16 counts when they fit (half the memory traffic); a log-depth associative scan is
    # 2-3x faster than XLA's cumsum on CPU here.
    dtype = jnp.int16 if n < 2 ** 15 else jnp.int32
    counts = jax.lax.associative_scan(jnp.add, mask.astype(dtype), axis=1)
    targets = jnp.arange(1, k + 1, dtype=dtype)
    idx = jax.vmap(lambda c: jnp.searchsorted(c, targets, side="left"))(counts).astype(jnp.int32)
    valid = targets[None, :] <= counts[:, -1:]
    return jnp.where(valid, idx, n), valid


@partial(jax.jit, static_argnames=("radii", "max_neighbours", "chunk"))
def ball_query(points: jnp.ndarray, centres: jnp.ndarray, radii: tuple, max_neighbours: int = 64,
               chunk: int = 256):
    """Per radius: the first ``max_neighbours`` points BY INDEX within it of each centre.

    points (N, 3), centres (M, 3), radii: tuple of floats (metres) -> tuple (one per radius) of
    (idx (M, K) int32, valid (M, K) bool); invalid slots hold index N. In the ball: squared
    distance < r**2 (float32). Centres are processed ``chunk`` at a time (bounded memory).
    """
    points = jnp.asarray(points, jnp.float32)
    centres = jnp.asarray(centres, jnp.float32)
    r2 = jnp.asarray([float(r) ** 2 for r in radii], jnp.float32)

    def one(c):  # (chunk, 3)
        d2 = pairwise_sq_dists(c, points)
        return tuple(_first_k_true(d2 < r2[i], max_neighbours) for i in range(len(radii)))

    m = centres.shape[0]
    chunk = max(1, min(chunk, m))
    pad = (-m) % chunk
    cpad = jnp.concatenate([centres, jnp.zeros((pad, 3), centres.dtype)]) if pad else centres
    out = jax.lax.map(one, cpad.reshape(-1, chunk, 3))
    return tuple((i.reshape(-1, max_neighbours)[:m], v.reshape(-1, max_neighbours)[:m]) for i, v in out)


@partial(jax.jit, static_argnames=("k",))
def knn_interpolate(x: jnp.ndarray, pos_x: jnp.ndarray, pos_y: jnp.ndarray, k: int = 3) -> jnp.ndarray:
    """Features x (N, C) at pos_x (N, 3) interpolated to pos_y (M, 3) -> (M, C).

    The k nearest source points of each target (squared distance), weighted by
    1 / max(d**2, 1e-16) and normalised (torch_geometric ``knn_interpolate``).
    """
    d2 = pairwise_sq_dists(jnp.asarray(pos_y, jnp.float32), jnp.asarray(pos_x, jnp.float32))
    neg, idx = jax.lax.top_k(-d2, k)
    w = 1.0 / jnp.maximum(-neg, 1e-16)
    y = jnp.einsum("mk,mkc->mc", w, x[idx], precision=jax.lax.Precision.HIGHEST)
    return y / jnp.sum(w, axis=1, keepdims=True)
