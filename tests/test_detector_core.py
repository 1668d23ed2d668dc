"""ZF layers, parameter counts, anchor targets, losses, NMS, accuracy and HOG: known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gsj.eval import hog_svm as hs
from gsj.eval.detector import iou_curve, rect_metric_top_n, rotate_images
from gsj.models import anchors as an
from gsj.models import zf
from gsj.train import detector as td


def test_zf_parameter_counts_and_output_shapes():
    # ZF as in py-faster-rcnn's ZF prototxt (width 1.0), 9 anchors: weights + biases per layer.
    model = zf.ZFDetector(num_anchors=9)
    shapes = jax.eval_shape(lambda: model.init(jax.random.PRNGKey(0), jnp.zeros((1, 224, 224, 3))))["params"]
    count = {k: sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(v)) for k, v in shapes.items()}
    assert count == {"conv1": 7 * 7 * 3 * 96 + 96, "conv2": 5 * 5 * 96 * 256 + 256, "conv3": 9 * 256 * 384 + 384,
                     "conv4": 9 * 384 * 384 + 384, "conv5": 9 * 384 * 256 + 256, "rpn_conv": 9 * 256 * 256 + 256,
                     "rpn_cls_score": 256 * 18 + 18, "rpn_bbox_pred": 256 * 36 + 36}
    out = jax.eval_shape(lambda p: model.apply({"params": p}, jnp.zeros((2, 224, 224, 3))), shapes)
    # 224: conv1 112, pool1 ceil(111/2)+1 = 57, conv2 29, pool2 ceil(28/2)+1 = 15.
    assert out["logits"].shape == (2, 15, 15, 9, 2) and out["deltas"].shape == (2, 15, 15, 9, 4)
    thin = zf.ZFDetector(num_anchors=3, width=0.125, head_channels=32)
    for size in (96, 160, 400):
        p = jax.eval_shape(lambda: thin.init(jax.random.PRNGKey(0), jnp.zeros((1, size, size, 1))))
        o = jax.eval_shape(lambda v: thin.apply(v, jnp.zeros((1, size, size, 1))), p)
        f = an.feature_size(size)
        assert o["logits"].shape == (1, f, f, 3, 2)
    # FLOPs of conv1 at 224: 112 x 112 outputs x 96 x 147 MACs, x 2.
    assert zf.forward_flops(224, 3, 9) > 2 * 112 * 112 * 96 * 147


def test_caffe_pool_and_lrn_known_values():
    x = np.arange(25, dtype=np.float32).reshape(1, 5, 5, 1)
    y = np.asarray(zf.caffe_max_pool(jnp.asarray(x)))
    # Caffe: ceil((5 + 2 - 3) / 2) + 1 = 3; windows start at -1, 1, 3 (pad 1, -inf outside).
    assert y.shape == (1, 3, 3, 1)
    np.testing.assert_array_equal(y[0, :, :, 0], [[6, 8, 9], [16, 18, 19], [21, 23, 24]])
    assert zf.caffe_max_pool(jnp.zeros((1, 6, 6, 1))).shape == (1, 4, 4, 1)   # ceil(5/2) + 1 = 4 (floor gives 3)
    c = 30.0
    z = np.asarray(zf.lrn_within_channel(jnp.full((1, 4, 4, 1), c)))
    assert z[0, 1, 1, 0] == pytest.approx(c / (1 + 5e-5 * c * c) ** 0.75, rel=1e-6)          # full 3x3 window
    assert z[0, 0, 0, 0] == pytest.approx(c / (1 + 5e-5 * 4 * c * c / 9) ** 0.75, rel=1e-6)  # corner: 4 of 9


def test_prepare_input_modes():
    rgb = np.full((1, 4, 4, 3), 255, np.uint8)
    d = np.array([[[0.5, 0.6, 0.0, 0.7]] * 4], np.float32)
    np.testing.assert_allclose(zf.prepare_input(rgb, d, "rgb"), 2.0)
    dep = zf.prepare_input(rgb, d, "depth")[0, 0, :, 0]
    np.testing.assert_allclose(dep, [-2.0, 0.0, 0.0, 2.0], atol=1e-5)    # mean 0.6, 5 cm units, invalid 0
    assert zf.prepare_input(rgb, d, "rgd").shape == (1, 4, 4, 3)
    with pytest.raises(ValueError):
        zf.prepare_input(rgb, d, "rgbd")


_targets = jax.jit(td.anchor_targets, static_argnames=("per_image", "positive_fraction"))


def test_anchor_targets_known_cases():
    anchors = jnp.array([[0, 0, 15, 15], [4, 0, 19, 15], [100, 100, 115, 115], [8, 0, 23, 15], [0, 100, 15, 115]],
                        jnp.float32)
    gt = jnp.array([[0, 0, 15, 15], [-1, -1, -1, -1]], jnp.float32)
    pos, neg, tgt = _targets(jax.random.PRNGKey(0), anchors, gt, 1, image_size=64)
    # IoUs with the ground truth: 1, 12/20 = 0.6 (ignored), 0, 8/24 = 0.33 (ignored), 0.
    np.testing.assert_array_equal(pos, [True, False, False, False, False])
    np.testing.assert_array_equal(neg, [False, False, True, False, True])
    np.testing.assert_allclose(tgt[1], an.encode_boxes(np.asarray(anchors[1:2]), np.asarray(gt[:1]))[0], atol=1e-6)
    # A ground truth that no anchor covers >= 0.9: its best anchors (a tie, IoU 14/18) are positive.
    gt2 = jnp.array([[2, 0, 17, 15], [-1, -1, -1, -1]], jnp.float32)
    pos, neg, _ = _targets(jax.random.PRNGKey(0), anchors, gt2, 1, positive_iou=0.9, image_size=64)
    np.testing.assert_array_equal(pos, [True, True, False, False, False])
    # allowed_border 0 drops the anchors outside the 64 x 64 image.
    pos, neg, _ = _targets(jax.random.PRNGKey(0), anchors, gt, 1, allowed_border=0.0, image_size=64)
    assert not neg[2] and not neg[4] and pos[0]
    # No ground truth: every anchor is a negative candidate; sampling caps at per_image.
    pos, neg, _ = _targets(jax.random.PRNGKey(1), anchors, gt, 0, per_image=4, image_size=64)
    assert not pos.any() and int(neg.sum()) == 4
    # Half positive at most: 3 positives, per_image 4 -> 2 positives + 2 negatives.
    anc = jnp.concatenate([jnp.tile(anchors[:1], (3, 1)), anchors[2:3], anchors[4:5]])
    pos, neg, _ = _targets(jax.random.PRNGKey(2), anc, gt, 1, per_image=4, image_size=64)
    assert int(pos.sum()) == 2 and int(neg.sum()) == 2 and not (pos & neg).any()


def test_smooth_l1_and_loss_values():
    np.testing.assert_allclose(jax.jit(td.smooth_l1)(jnp.array([0.1, -1.0, 0.0]), 3.0), [0.045, 1 - 0.5 / 9, 0.0],
                               rtol=1e-6)
    logits = jnp.zeros((1, 1, 1, 2, 2))
    out = {"logits": logits, "deltas": jnp.zeros((1, 1, 1, 2, 4))}
    pos = jnp.array([[True, False]])
    neg = jnp.array([[False, True]])
    tgt = jnp.array([[[1.0, 0, 0, 0], [5.0, 5, 5, 5]]])
    loss, m = jax.jit(td.rpn_loss, static_argnums=(4, 5))(out, pos, neg, tgt, 3.0, 1.0)
    assert float(m["cls_loss"]) == pytest.approx(np.log(2.0), rel=1e-6)       # uniform softmax
    assert float(m["box_loss"]) == pytest.approx((1 - 0.5 / 9) / 2, rel=1e-6)  # positive only, / 2 sampled


def test_nms_top_and_accuracy():
    boxes = np.array([[[0, 0, 9, 9], [1, 0, 10, 9], [20, 20, 29, 29], [0, 0, 4, 4]]], np.float32)
    scores = np.array([[0.9, 0.8, 0.7, 0.1]])
    b, s = td.nms_top(scores, boxes, 3, 0.7, 10)
    np.testing.assert_array_equal(b[0], boxes[0, [0, 2, 3]])     # box 1 suppressed (IoU 90/110)
    np.testing.assert_allclose(s[0], [0.9, 0.7, 0.1])
    b, s = td.nms_top(scores[:, :1], boxes[:, :1], 3, 0.7, 10)
    assert np.isneginf(s[0, 1:]).all() and (b[0, 1:] == -1).all()
    gt = np.array([[[20, 20, 29, 29], [-1, -1, -1, -1]]], np.float32)
    best = td.best_iou(np.array([[[0, 0, 9, 9], [20, 20, 29, 29], [-1, -1, -1, -1]]]), gt, np.array([1]))
    np.testing.assert_allclose(best, [[0.0, 1.0, 0.0]])
    np.testing.assert_allclose(td.top_n_accuracy(np.array([[0.1, 0.3, 0.0], [0.5, 0, 0]]), 0.25), [0.5, 1.0, 1.0])
    np.testing.assert_allclose(iou_curve(np.array([[0.1, 0.3, 0.9], [0.5, 0, 0]]), [0.0, 0.4, 0.95]), [1.0, 1.0, 0.0])


def test_rotated_evaluation_round_trip():
    rgb = np.zeros((2, 64, 64, 3), np.uint8)
    d = np.ones((2, 64, 64), np.float32)
    r, _, Ms = rotate_images(rgb, d, np.array([0.0, np.pi / 2]))
    from gsj.rects.augment import transform_rects
    out = transform_rects(np.array([[31.5, 31.5, 20, 10, 0.0]]), Ms[1])
    np.testing.assert_allclose(out[0, :4], [31.5, 31.5, 20, 10], atol=1e-5)
    assert abs(abs(out[0, 4]) - np.pi / 2) < 1e-5
    gts = [np.array([[30, 30, 20, 10, 0.5]]), np.array([[30, 30, 20, 10, 0.5]])]
    pred = np.array([[[30, 30, 20, 10, 0.5], [0, 0, 5, 5, 0]], [[30, 30, 20, 10, 1.5], [30, 30, 20, 10, 0.6]]])
    np.testing.assert_allclose(rect_metric_top_n(pred, np.zeros((2, 2)), gts, 2), [0.5, 1.0])


def test_hog_orientation_bins():
    step_x = np.zeros((16, 16), np.uint8)
    step_x[:, 8:] = 200                                    # vertical edge: gradient along x, angle 0
    h = hs.hog_cells(step_x)
    total = h.sum(axis=(0, 1))
    # Angle 0 sits halfway between the bin centres 170 and 10 degrees: half the votes each.
    assert total[0] == pytest.approx(total[8]) and total[0] > 0 and total[1:8].sum() == 0
    h2 = hs.hog_cells(step_x.T).sum(axis=(0, 1))           # horizontal edge: 90 degrees = bin 4's centre
    assert h2[4] > 0 and h2.sum() == pytest.approx(h2[4])
    assert h2[4] == pytest.approx(2 * total[0])            # same magnitudes, one bin instead of two halves
    d, xy = hs.window_descriptors(np.zeros((48, 80, 3), np.uint8))
    assert d.shape == (3 * 3, 7 * 3 * 36)                 # (80-64)/8+1 x (48-32)/8+1 windows, 7x3 blocks
    np.testing.assert_array_equal(xy[:3], [[0, 0], [8, 0], [16, 0]])
