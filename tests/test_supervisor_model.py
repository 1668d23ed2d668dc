"""The supervisor network: parameter counts by hand, shapes, invariances, overfitting a batch."""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gsj.models import supervisor as sup
from gsj.train import loop


def _config(preset, **model):
    spec = importlib.util.spec_from_file_location("sup_cfg", "configs/supervisor.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    # The paper presets take P and S from the records (0): here configs/prep.py:paper's, 1000 and 512.
    cfg = loop.with_record_sizes(mod.get_config(preset), 1000, 512)
    for k, v in model.items():
        cfg.model[k] = v
    return cfg


def _hand_count(cfg) -> int:
    """The parameter count from the layer list (independent of the model code)."""
    m = cfg.model
    s = lambda c: max(1, int(round(c * m.width)))  # noqa: E731
    dense = lambda i, o: i * o + o  # noqa: E731
    conv3 = lambda i, o: 9 * i * o  # noqa: E731 (no bias before InstanceNorm)
    norm = lambda c: 2 * c  # noqa: E731 (InstanceNorm scale + bias)
    total = 0
    p1 = p2 = 0
    if m.mode in ("fused", "points"):
        total += dense(3, s(64)) + dense(s(64), s(128))
        p1 += s(64)
        p2 += s(128)
    if m.mode in ("fused", "depth"):
        enc = [s(c) for c in m.unet_encoder]
        dec = [s(c) for c in m.unet_decoder]
        cin = 2  # relative depth + validity
        for c in enc:
            total += conv3(cin, c) + norm(c) + conv3(c, c) + norm(c)
            cin = c
        for i, c in enumerate(dec):
            skip = enc[-2 - i]
            total += conv3(cin + skip, c) + norm(c) + conv3(c, c) + norm(c)
            cin = c
        total += dense(cin, s(m.pixel_features))  # final 1x1 conv
        total += dense(s(m.pixel_features), s(64)) + dense(s(64), s(128))  # e_conv1, e_conv2
        p1 += s(64)
        p2 += s(128)
    total += dense(p2, s(512)) + dense(s(512), s(1024))  # conv5, conv6
    cin = p1 + p2 + s(1024) + (2 if m.grasp_geometry else 0)  # + gripper width, depth
    cin += 1 if m.get("score_input", False) else 0             # + the estimator's score
    for c in m.head:
        total += dense(cin, s(c))
        cin = s(c)
    return total + dense(cin, 2)


def _count(cfg) -> int:
    model = sup.from_config(cfg.model)
    shapes = jax.eval_shape(model.init, jax.random.PRNGKey(0),
                            sup.dummy_batch(1, cfg.data.num_points, cfg.data.crop_size))
    return sup.parameter_count(shapes["params"])


@pytest.mark.parametrize("preset", ["kinect", "realsense", "quick", "tiny"])
@pytest.mark.parametrize("mode", ["fused", "points", "depth"])
def test_parameter_count_per_preset_matches_layer_sizes(preset, mode):
    cfg = _config(preset, mode=mode)
    assert _count(cfg) == _hand_count(cfg)


def test_grasp_geometry_adds_two_inputs_to_the_head():
    base, geo = _config("quick", grasp_geometry=False), _config("quick", grasp_geometry=True)
    assert _count(geo) - _count(base) == 2 * 80 == _hand_count(geo) - _hand_count(base)  # head0: s(640) = 80


def test_score_input_adds_one_input_to_the_head_and_changes_the_output():
    base, sc = _config("quick", score_input=False), _config("quick", score_input=True)
    assert _count(sc) - _count(base) == 80 == _hand_count(sc) - _hand_count(base)  # head0: s(640) = 80
    model = sup.from_config(sc.model)
    batch = sup.dummy_batch(2, sc.data.num_points, sc.data.crop_size)
    batch["grasp"] = batch["grasp"].at[:, 0].set(jnp.array([0.1, 0.9]))
    params = {"params": sup.init_params(model, 0, sc.data.num_points, sc.data.crop_size)}   # (model.init: 47 s)
    out = jax.jit(model.apply)(params, batch)  # same crops, different scores -> different outputs
    assert not np.allclose(out[0], out[1])


def test_paper_fused_parameter_count_by_hand():
    # conv1 3*64+64 = 256, conv2 8320; U-Net blocks (3x3 convs without bias, InstanceNorm
    # 2 per channel): enc 2->64->64: 1152+128+36864+128 = 38272, 64->128: 73728+256+147456+256
    # = 221696, 128->256: 294912+512+589824+512 = 885760, 256->256: 589824*2+1024 = 1180672;
    # dec 512->128: 589824+256+147456+256 = 737792, 256->64: 147456+128+36864+128 = 184576,
    # 128->64: 73728+128+36864+128 = 110848; out 64*32+32 = 2080; e_conv1 2112, e_conv2 8320;
    # conv5 131584, conv6 525312; head 1408*640+640 = 901760 (1408 = 128 + 256 + 1024 per
    # point), 164096, 32896; out 258.
    expected = (256 + 8320 + 38272 + 221696 + 885760 + 1180672 + 737792 + 184576 + 110848 + 2080
                + 2112 + 8320 + 131584 + 525312 + 901760 + 164096 + 32896 + 258)
    assert _count(_config("kinect")) == expected == 5_136_610


@pytest.mark.parametrize("mode", ["fused", "points", "depth"])
def test_output_shapes(mode):
    cfg = _config("quick", mode=mode)
    model = sup.from_config(cfg.model)
    batch = sup.dummy_batch(5, cfg.data.num_points, cfg.data.crop_size)
    params = jax.eval_shape(model.init, jax.random.PRNGKey(0), batch)
    out = jax.eval_shape(model.apply, params, batch)
    assert out.shape == (5, 2) and out.dtype == jnp.float32


def test_gather_and_masked_mean_against_numpy():
    rng = np.random.default_rng(0)
    fmap = rng.normal(size=(2, 4, 4, 3)).astype(np.float32)
    choose = np.array([[0, 5, -1, 15], [3, -1, 8, 2]], np.int32)
    got = np.asarray(sup.gather_pixels(jnp.asarray(fmap), jnp.asarray(choose)))
    for b in range(2):
        for p in range(4):
            c = choose[b, p]
            want = np.zeros(3) if c < 0 else fmap[b, c // 4, c % 4]
            np.testing.assert_allclose(got[b, p], want, rtol=1e-6)
    x = rng.normal(size=(2, 4, 3)).astype(np.float32)
    mask = np.array([[True, False, True, False], [False] * 4])
    got = np.asarray(sup.masked_mean(jnp.asarray(x), jnp.asarray(mask)))
    np.testing.assert_allclose(got[0], (x[0, 0] + x[0, 2]) / 2, rtol=1e-6)
    np.testing.assert_array_equal(got[1], np.zeros(3))


def _tiny_batch(seed=0, n=4):
    from gsj.train.data import SyntheticSource, device_batch
    src = SyntheticSource(64, 32, 16, seed=seed)
    rows = [src[i] for i in range(n)]
    return device_batch({k: np.stack([r[k] for r in rows]) for k in rows[0]}, 32, 16)


def test_log_probs_normalised_and_permutation_and_padding_invariant():
    cfg = _config("tiny")
    model = sup.from_config(cfg.model)
    params = sup.init_params(model, 0, 32, 16)
    fwd = jax.jit(lambda p, b: model.apply({"params": p}, b))
    batch = {k: v for k, v in _tiny_batch().items() if k in ("points", "mask", "choose", "depth", "grasp")}
    out = np.asarray(fwd(params, batch))
    np.testing.assert_allclose(np.exp(out).sum(-1), 1.0, rtol=1e-5)
    perm = np.random.default_rng(1).permutation(32)
    permuted = dict(batch, points=batch["points"][:, perm], mask=batch["mask"][:, perm],
                    choose=batch["choose"][:, perm])
    np.testing.assert_allclose(np.asarray(fwd(params, permuted)), out, atol=2e-5)
    # Padding slots (mask False) do not change the prediction, whatever their coordinates.
    junk = batch["points"].copy()
    junk[~batch["mask"]] = 7.0
    np.testing.assert_allclose(np.asarray(fwd(params, dict(batch, points=junk))), out, atol=2e-5)
    # The depth branch sees the crop: changing it changes the output.
    changed = dict(batch, depth=(batch["depth"].astype(np.int32) + 30).astype(np.uint16))
    assert np.abs(np.asarray(fwd(params, changed)) - out).max() > 1e-4


def test_init_params_deterministic_lecun_scale():
    model = sup.from_config(_config("quick", grasp_geometry=False, score_input=False).model)
    a = sup.init_params(model, 3, 256, 64)
    b = sup.init_params(model, 3, 256, 64)
    c = sup.init_params(model, 4, 256, 64)
    np.testing.assert_array_equal(a["conv6"]["kernel"], b["conv6"]["kernel"])
    assert not np.array_equal(a["conv6"]["kernel"], c["conv6"]["kernel"])
    k = np.asarray(a["head0"]["kernel"])  # fan_in 176 at width 1/8
    assert k.shape[0] == 176 and abs(k.std() - np.sqrt(1 / 176)) < 0.1 * np.sqrt(1 / 176)
    assert np.abs(k).max() <= 2 * np.sqrt(1 / 176) / 0.8796 + 1e-6
    np.testing.assert_array_equal(a["head0"]["bias"], 0.0)
    np.testing.assert_array_equal(a["depth_unet"]["enc0"]["norm0"]["scale"], 1.0)


def test_fused_model_overfits_a_batch_of_8():
    from gsj.train import loop
    cfg = _config("tiny")
    model = sup.from_config(cfg.model)
    cfg.optim.lr = 3e-3
    tx, sched = loop.make_optimizer(cfg.optim, 1000)
    batch = _tiny_batch(seed=5, n=8)
    assert 0 < batch["label"].sum() < 8
    # Random labels: the net must memorise, not only learn the synthetic rule.
    batch["label"] = np.array([1, 0, 0, 1, 1, 0, 1, 0], np.int32)
    state = loop.init_state(model, tx, sched, 0, 32, 16, class_weights=(0.5, 0.5))
    step = jax.jit(loop.make_train_step(model, tx, log_every=1))
    for _ in range(300):
        state, m = step(state, batch)
        if float(m["accuracy"]) == 1.0 and float(m["loss"]) < 0.05:
            break
    inputs = {k: batch[k] for k in ("points", "mask", "choose", "depth", "grasp")}
    pred = np.argmax(np.asarray(jax.jit(model.apply)({"params": state["params"]}, inputs)), -1)
    np.testing.assert_array_equal(pred, batch["label"])
