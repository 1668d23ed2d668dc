"""The Flax Contact-GraspNet against an independent NumPy forward pass of cgn-pytorch's network.

The reference reads a torch-layout state dict (cgn's key names, Linear weights (out, in),
Conv1d weights (out, in, 1)) and follows contact_graspnet.py / pointnet2.py / torch_geometric
literally with Python loops: per centre the in-ball sources in index order, capped, the edges
j == i removed and the self loop (source i) added (PointNetConv), Linear -> ReLU -> BN, max;
kNN interpolation; heads; build_6d_grasps. The Flax model gets the same weights through
``convert.convert_state_dict``. A small network (same structure, fewer centres and channels)
keeps the test fast.
"""

from __future__ import annotations

import collections

import numpy as np
import pytest

from gsj.estimators.contact_graspnet import convert
from gsj.estimators.contact_graspnet.estimator import network_fn
from gsj.models.cgn import CgnConfig

SMALL = CgnConfig(radii=((0.03, 0.08), (0.06, 0.12), (0.12, 0.24)), centers=(96, 32, 12),
                  mlps=(((8, 16), (8, 8, 16)), ((16, 24), (16, 16)), ((16, 16), (24, 16))),
                  sa_final=(32, 16, 24), fp_k=(3, 3, 3), fp_mlps=((24, 16), (16, 16), (16, 16, 16)),
                  head_hidden=16, out_dims=(1, 3, 3, 1), max_neighbours=64)
N_POINTS = 1500  # the estimator tests use the same network and cloud size: one compilation
pytestmark = pytest.mark.xdist_group("cgn_net")


def torch_layout_state_dict(cfg: CgnConfig, seed: int = 0) -> "collections.OrderedDict[str, np.ndarray]":
    """Random weights with cgn-pytorch's key names and layouts for network cfg (torch module order)."""
    rng = np.random.default_rng(seed)
    sd = collections.OrderedDict()

    def mlp(prefix, channels):
        for k in range(1, len(channels)):
            i, o = channels[k - 1], channels[k]
            sd[f"{prefix}.{k - 1}.0.weight"] = (rng.normal(size=(o, i)) / np.sqrt(i)).astype(np.float32)
            sd[f"{prefix}.{k - 1}.0.bias"] = rng.normal(scale=0.1, size=o).astype(np.float32)
            sd[f"{prefix}.{k - 1}.2.weight"] = rng.uniform(0.5, 1.5, o).astype(np.float32)
            sd[f"{prefix}.{k - 1}.2.bias"] = rng.normal(scale=0.1, size=o).astype(np.float32)
            sd[f"{prefix}.{k - 1}.2.running_mean"] = rng.uniform(0, 0.5, o).astype(np.float32)
            sd[f"{prefix}.{k - 1}.2.running_var"] = rng.uniform(0.2, 2.0, o).astype(np.float32)
            sd[f"{prefix}.{k - 1}.2.num_batches_tracked"] = np.array(1000, np.int64)

    feat = 0
    cat_sizes = [0]
    for lvl, mlps in enumerate(cfg.mlps):
        for s, f in enumerate(mlps):
            mlp(f"set_abstract_msg.{lvl}.{s}.conv.local_nn", (feat + 3,) + tuple(f))
        feat = sum(f[-1] for f in mlps)
        cat_sizes.insert(0, feat)
    mlp("set_abstract_final", cfg.sa_final)
    size = cat_sizes[0]
    for i, f in enumerate(cfg.fp_mlps):
        size += cat_sizes[i]
        mlp(f"feat_prop.{i}.nn", (size,) + tuple(f))
        size = f[-1]
    for h, d in enumerate(cfg.out_dims):
        hid, inp = cfg.head_hidden, size + 3
        sd[f"multihead.{h}.0.weight"] = (rng.normal(size=(hid, inp, 1)) / np.sqrt(inp)).astype(np.float32)
        sd[f"multihead.{h}.0.bias"] = rng.normal(scale=0.1, size=hid).astype(np.float32)
        sd[f"multihead.{h}.1.weight"] = rng.uniform(0.5, 1.5, hid).astype(np.float32)
        sd[f"multihead.{h}.1.bias"] = rng.normal(scale=0.1, size=hid).astype(np.float32)
        sd[f"multihead.{h}.1.running_mean"] = rng.uniform(0, 0.5, hid).astype(np.float32)
        sd[f"multihead.{h}.1.running_var"] = rng.uniform(0.2, 2.0, hid).astype(np.float32)
        sd[f"multihead.{h}.1.num_batches_tracked"] = np.array(1000, np.int64)
        sd[f"multihead.{h}.3.weight"] = (rng.normal(size=(d, hid, 1)) / np.sqrt(hid)).astype(np.float32)
        sd[f"multihead.{h}.3.bias"] = rng.normal(scale=0.1, size=d).astype(np.float32)
    return sd


# ---- the NumPy reference (float64, loops) --------------------------------------------------

def ref_mlp(sd, prefix, x):
    k = 0
    while f"{prefix}.{k}.0.weight" in sd:
        x = x @ sd[f"{prefix}.{k}.0.weight"].T.astype(np.float64) + sd[f"{prefix}.{k}.0.bias"]
        x = np.maximum(x, 0.0)
        p = f"{prefix}.{k}.2"
        x = (x - sd[p + ".running_mean"]) / np.sqrt(sd[p + ".running_var"] + 1e-5) * sd[p + ".weight"] + sd[p + ".bias"]
        k += 1
    return x


def ref_fps(points, k, start):
    points = points.astype(np.float32)
    idx = [start]
    mind = np.full(points.shape[0], np.inf, np.float32)
    for _ in range(k - 1):
        mind = np.minimum(mind, ((points - points[idx[-1]]) ** 2).sum(-1, dtype=np.float32))
        idx.append(int(np.argmax(mind)))
    return np.array(idx)


def ref_sa(sd, prefix, x, pos, idx, r, cap):
    centres = pos[idx]
    out = []
    for i, c in enumerate(centres):
        d2 = ((pos.astype(np.float32) - c.astype(np.float32)) ** 2).sum(-1, dtype=np.float32)
        nb = np.flatnonzero(d2 < np.float32(r) ** 2)[:cap]   # torch_cluster radius: first by index
        nb = np.append(nb[nb != i], i)                       # PointNetConv: remove j == i, add loop (i, i)
        msg = pos[nb].astype(np.float64) - c
        if x is not None:
            msg = np.concatenate([x[nb], msg], axis=1)
        out.append(ref_mlp(sd, prefix, msg).max(axis=0))
    return np.stack(out)


def ref_knn(x, pos_x, pos_y, k):
    d2 = ((pos_y[:, None].astype(np.float64) - pos_x[None]) ** 2).sum(-1)
    nn = np.argsort(d2, axis=1, kind="stable")[:, :k]
    w = 1.0 / np.maximum(np.take_along_axis(d2, nn, 1), 1e-16)
    return (w[:, :, None] * x[nn]).sum(1) / w.sum(1, keepdims=True)


def ref_forward(sd, cfg: CgnConfig, points, start=0):
    x, pos = None, points.astype(np.float64)
    skips = []
    for lvl, (centers, radii) in enumerate(zip(cfg.centers, cfg.radii)):
        idx = ref_fps(pos, centers, start)
        feats = [ref_sa(sd, f"set_abstract_msg.{lvl}.{s}.conv.local_nn", x, pos, idx, r, cfg.max_neighbours)
                 for s, r in enumerate(radii)]
        x, pos = np.concatenate(feats, 1), pos[idx]
        skips.insert(0, (x, pos))
    sa_final = ref_mlp(sd, "set_abstract_final", x)
    for i, (xs, ps) in enumerate(skips):
        x = ref_mlp(sd, f"feat_prop.{i}.nn", np.concatenate([ref_knn(x, pos, ps, cfg.fp_k[i]), xs], 1))
        pos = ps
    feat = np.concatenate([pos, x], 1)
    outs = []
    for h in range(4):
        y = feat @ sd[f"multihead.{h}.0.weight"][:, :, 0].T + sd[f"multihead.{h}.0.bias"]
        p = f"multihead.{h}.1"
        y = (y - sd[p + ".running_mean"]) / np.sqrt(sd[p + ".running_var"] + 1e-5) * sd[p + ".weight"] + sd[p + ".bias"]
        outs.append(y @ sd[f"multihead.{h}.3.weight"][:, :, 0].T + sd[f"multihead.{h}.3.bias"])
    s, z1, z2, w = outs
    z1 = z1 / np.linalg.norm(z1, axis=1, keepdims=True)
    z2 = z2 - (z1 * z2).sum(1, keepdims=True) * z1
    z2 = z2 / np.linalg.norm(z2, axis=1, keepdims=True)
    w = np.clip(w[:, 0], -cfg.gripper_width, cfg.gripper_width / 2)
    poses = []
    for i in range(pos.shape[0]):   # build_6d_grasps, one grasp at a time as cgn does
        g = np.eye(4)
        g[:3, 0] = z1[i] / np.linalg.norm(z1[i])
        a = z2[i] - (g[:3, 0] @ z2[i]) * g[:3, 0]
        g[:3, 2] = a / np.linalg.norm(a)
        y = np.cross(g[:3, 2], g[:3, 0])
        g[:3, 1] = y / np.linalg.norm(y)
        g[:3, 3] = pos[i] - cfg.gripper_depth * g[:3, 2] + w[i] / 2 * g[:3, 0]
        poses.append(g)
    return dict(contacts=pos, logits=s[:, 0], width=np.maximum(w, 0), pose=np.stack(poses), sa_final=sa_final)


def scene_cloud(seed, n=N_POINTS):
    """A table patch plus two boxes, centred, in random order (what the estimator feeds)."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.25, 0.25, (n // 2, 2)), np.zeros(n // 2)]
    box1 = rng.uniform([-0.05, -0.05, 0], [0.0, 0.03, 0.08], (n // 4, 3))
    box2 = rng.uniform([0.05, 0.0, 0], [0.12, 0.04, 0.05], (n - n // 2 - n // 4, 3))
    p = np.concatenate([table, box1, box2])
    p = p[rng.permutation(n)]
    return (p - p.mean(0)).astype(np.float32)


@pytest.fixture(scope="module")
def small_net():
    sd = torch_layout_state_dict(SMALL)
    variables, origin = convert.convert_state_dict(sd)
    convert.check_against_model(variables, SMALL)
    # The estimator's jitted network (shared with tests/test_cgn_estimator.py: one compilation).
    return sd, {k: variables[k] for k in ("params", "batch_stats")}, network_fn(SMALL)


@pytest.mark.parametrize("seed,start", [(0, 0), (1, 5)])
def test_flax_port_matches_numpy_reference(small_net, seed, start):
    sd, variables, fn = small_net
    pts = scene_cloud(seed)
    got = {k: np.asarray(v) for k, v in fn(variables, pts, start).items()}
    ref = ref_forward(sd, SMALL, pts, start)
    # the 64-neighbour cap bites on some level-0 balls (so the first-by-index rule is exercised)
    c = pts[got["fps_index"]]
    in_ball = ((pts[None] - c[:, None]) ** 2).sum(-1) < np.float32(SMALL.radii[0][-1]) ** 2
    assert (in_ball.sum(1) > SMALL.max_neighbours).sum() >= 5
    np.testing.assert_array_equal(got["contacts"], ref["contacts"].astype(np.float32))
    np.testing.assert_array_equal(pts[got["fps_index"]], got["contacts"])
    np.testing.assert_allclose(got["sa_final"], ref["sa_final"], rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(got["logits"], ref["logits"], rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(got["width"], ref["width"], rtol=2e-4, atol=2e-5)
    np.testing.assert_allclose(got["pose"], ref["pose"], rtol=2e-4, atol=2e-5)
    # The grasp frames are rotations; translation = contact - depth * approach + w/2 * baseline.
    R = got["pose"][:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-5)
    assert got["width"].max() <= SMALL.gripper_width / 2 + 1e-7   # the 0.04 m cap


def test_point_conv_self_loop_quirk_known_answer():
    """PointNetConv as cgn calls it: centre k aggregates its ball PLUS SOURCE POINT k.

    Sources on the x axis at 0, 5, -10, 3 with features 1000, 200, 300, 400; centres = sources
    2 and 1; radius 1 (each ball holds only the centre); identity MLP, so a centre's output is
    the max over its set of [x_j, pos_j - pos_centre]. Centre 0 (x = -10) also gets source 0
    (x = 0, feature 1000): [1000, 10, 0, 0]. Centre 1 (x = 5) is source 1 itself, removed from
    its ball and added back as the loop: [200, 0, 0, 0]. Without the quirk (self_loop 'centre'):
    centre 0 = [300, 0, 0, 0].
    """
    from gsj.models import cgn_ops as ops
    from gsj.models.cgn import point_conv_max
    pos = np.array([[0.0, 0, 0], [5, 0, 0], [-10, 0, 0], [3, 0, 0]], np.float32)
    x = np.array([[1000.0], [200], [300], [400]], np.float32)
    (idx, valid), = ops.ball_query(pos, pos[[2, 1]], (1.0,), 4)
    np.testing.assert_array_equal(np.asarray(idx)[np.asarray(valid)], [2, 1])  # balls: the centres only
    got = point_conv_max(lambda m: m, x, pos, pos[[2, 1]], idx, valid)
    np.testing.assert_array_equal(np.asarray(got), [[1000, 10, 0, 0], [200, 0, 0, 0]])
    # self_loop 'centre' (gsj cgn-train): each centre's own point once, the quirk's source k gone
    own = point_conv_max(lambda m: m, x, pos, pos[[2, 1]], idx, valid, centre_idx=np.array([2, 1]))
    np.testing.assert_array_equal(np.asarray(own), [[300, 0, 0, 0], [200, 0, 0, 0]])


def test_port_self_loop_quirk_on_the_network_weights(small_net):
    """The port's level-0 conv (sa_0_0, converted weights) equals the NumPy reference, and moving
    only a far point i changes centre i's features (the quirk), none of the far centres'."""
    from gsj.models import cgn_ops as ops
    from gsj.models.cgn import SharedMLP, point_conv_max
    sd, variables, _ = small_net
    pts = scene_cloud(3)
    idx = np.asarray(ops.farthest_point_sampling(pts, SMALL.centers[0], 0))
    np.testing.assert_array_equal(idx, ref_fps(pts, SMALL.centers[0], 0))
    c = pts[idx]
    # a centre position i whose index-i SOURCE point is far from it and is not a centre
    far = [i for i in np.flatnonzero(np.linalg.norm(pts[: len(idx)] - c, axis=1) > 0.3) if i not in set(idx.tolist())]
    assert far, "test cloud should have a far self-loop source"
    i = far[0]
    moved = pts.copy()
    moved[i] += np.float32([0.0, 0.0, 0.05])
    r = SMALL.radii[0][0]
    mlp = SharedMLP(tuple(SMALL.mlps[0][0])).bind(
        {"params": variables["params"]["sa_0_0"], "batch_stats": variables["batch_stats"]["sa_0_0"]})

    def port(p):
        (bi, bv), = ops.ball_query(p, p[idx], (r,), SMALL.max_neighbours)
        return np.asarray(point_conv_max(mlp, None, p, p[idx], bi, bv))

    got_a, got_b = port(pts), port(moved)
    ref_a = ref_sa(sd, "set_abstract_msg.0.0.conv.local_nn", None, pts.astype(np.float64), idx, r, 64)
    ref_b = ref_sa(sd, "set_abstract_msg.0.0.conv.local_nn", None, moved.astype(np.float64), idx, r, 64)
    np.testing.assert_allclose(got_a, ref_a, rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(got_b, ref_b, rtol=2e-4, atol=2e-4)
    assert np.abs(got_a[i] - got_b[i]).max() > 1e-2          # the quirk: centre i sees source i
    others = np.ones(len(idx), bool)
    others[i] = False
    near = np.linalg.norm(c - pts[i], axis=1) < 0.12  # centres whose balls could hold point i
    np.testing.assert_array_equal(got_a[others & ~near], got_b[others & ~near])


def test_converted_tree_is_a_bijection_with_the_state_dict():
    sd = torch_layout_state_dict(SMALL, seed=2)
    variables, origin = convert.convert_state_dict(sd)
    assert sorted(origin.values()) == sorted(sd)
    assert convert.count_leaves(variables) == len(sd)
    flat = dict(convert._flatten(variables))
    for path, key in origin.items():
        a = sd[key]
        if path.endswith("kernel"):
            a = a[:, :, 0].T if a.ndim == 3 else a.T
        np.testing.assert_array_equal(flat[path], a)
    from gsj.errors import GsjError
    bad = collections.OrderedDict(sd, **{"multihead.0.2.weight": np.zeros(3, np.float32)})  # dropout has none
    with pytest.raises(GsjError, match="not a tensor of the cgn network"):
        convert.convert_state_dict(bad)
    extra = collections.OrderedDict(sd, **{"multihead.9.0.weight": np.zeros((2, 2, 1), np.float32)})
    with pytest.raises(GsjError, match="unexpected"):
        convert.check_against_model(convert.convert_state_dict(extra)[0], SMALL)
    wrong = collections.OrderedDict(sd, **{"feat_prop.0.nn.0.0.bias": np.zeros(5, np.float32)})
    with pytest.raises(GsjError, match="wrong shapes"):
        convert.check_against_model(convert.convert_state_dict(wrong)[0], SMALL)
