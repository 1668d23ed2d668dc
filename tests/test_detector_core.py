"""ZF layers, parameter counts, anchor targets, losses, NMS, accuracy and HOG: known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gsj.eval import hog_svm as hs
from gsj.eval.detector import iou_curve, rect_metric_top_n, rotate_images
from gsj.models import anchors as an
from gsj.models import zf
from gsj.rects import detect as rd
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
    b, s = rd.nms_top(scores, boxes, 3, 0.7, 10)
    np.testing.assert_array_equal(b[0], boxes[0, [0, 2, 3]])     # box 1 suppressed (IoU 90/110)
    np.testing.assert_allclose(s[0], [0.9, 0.7, 0.1])
    b, s = rd.nms_top(scores[:, :1], boxes[:, :1], 3, 0.7, 10)
    assert np.isneginf(s[0, 1:]).all() and (b[0, 1:] == -1).all()
    gt = np.array([[[20, 20, 29, 29], [-1, -1, -1, -1]]], np.float32)
    best = rd.best_iou(np.array([[[0, 0, 9, 9], [20, 20, 29, 29], [-1, -1, -1, -1]]]), gt, np.array([1]))
    np.testing.assert_allclose(best, [[0.0, 1.0, 0.0]])
    np.testing.assert_allclose(rd.top_n_accuracy(np.array([[0.1, 0.3, 0.0], [0.5, 0, 0]]), 0.25), [0.5, 1.0, 1.0])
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


def _hog_reference(img, win, *, sigma: float, gamma: bool):
    """OpenCV's HOG descriptor of one window, from its documented algorithm (hog.cpp), in NumPy.

    img (H, W) or (H, W, 3) uint8 = the window. Gradients [-1, 0, 1] with BORDER_REFLECT_101,
    the channel of largest squared magnitude; optional sqrt gamma; unsigned angle in 9 bins,
    bin = floor(9 a / pi - 0.5) mod 9 and the next one, split linearly; per 16 x 16 block, pixel
    (i, j) votes into cell c with weight prod over axes of max(0, 1 - |(j + 0.5) / 8 - 0.5 - c|),
    times exp(-((i - 8)^2 + (j - 8)^2) / (2 sigma^2)); L2-Hys: h / (|h| + 0.1 * 36), min 0.2,
    then h / (|h| + 1e-3). Blocks in the window and the 2 x 2 cells in a block are x-major.
    """
    im = np.asarray(img, np.float64)
    im = np.sqrt(im) if gamma else im
    im = im[..., None] if im.ndim == 2 else im
    p = np.pad(im, ((1, 1), (1, 1), (0, 0)), mode="reflect")       # numpy 'reflect' = OpenCV REFLECT_101
    gx = p[1:-1, 2:] - p[1:-1, :-2]
    gy = p[2:, 1:-1] - p[:-2, 1:-1]
    best = np.argmax((gx ** 2 + gy ** 2)[..., ::-1], axis=-1)       # ties: the last channel wins (hog.cpp)
    best = (im.shape[-1] - 1 - best)[..., None]
    gx = np.take_along_axis(gx, best, -1)[..., 0]
    gy = np.take_along_axis(gy, best, -1)[..., 0]
    mag = np.hypot(gx, gy)
    a = np.mod(np.arctan2(gy, gx), 2 * np.pi) * 9 / np.pi - 0.5
    lo = np.floor(a)
    frac = a - lo
    lo = lo.astype(int) % 9
    votes = np.zeros(mag.shape + (9,))
    np.put_along_axis(votes, lo[..., None], (mag * (1 - frac))[..., None], -1)
    up = np.zeros_like(votes)
    np.put_along_axis(up, ((lo + 1) % 9)[..., None], (mag * frac)[..., None], -1)
    votes += up
    k = np.arange(16)
    tent = np.maximum(1 - np.abs((k[:, None] + 0.5) / 8 - 0.5 - np.arange(2)[None]), 0)   # (pixel, cell)
    gauss = np.exp(-((k[:, None] - 8.0) ** 2 + (k[None] - 8.0) ** 2) / (2 * sigma ** 2))
    out = []
    for bx in range(0, win[0] - 16 + 1, 8):
        for by in range(0, win[1] - 16 + 1, 8):
            v = votes[by:by + 16, bx:bx + 16] * gauss[..., None]
            h = np.einsum("ijb,jx,iy->xyb", v, tent, tent).ravel()  # (cell x, cell y, bin)
            h = np.minimum(h / (np.sqrt((h ** 2).sum()) + 3.6), 0.2)
            out.append(h / (np.sqrt((h ** 2).sum()) + 1e-3))
    return np.concatenate(out)


def test_hog_constant_image_gives_a_zero_descriptor():
    d, xy = hs.window_descriptors(np.full((48, 80, 3), 77, np.uint8))
    assert d.shape == (3 * 3, 7 * 3 * 36)                 # (80-64)/8+1 x (48-32)/8+1 windows, 7x3 blocks
    np.testing.assert_array_equal(xy[:4], [[0, 0], [8, 0], [16, 0], [0, 8]])   # row-major windows
    assert not d.any()


def test_hog_step_edges_fill_the_bins_of_their_angle_in_the_blocks_they_cross():
    img = np.zeros((32, 64), np.uint8)
    img[:, 32:] = 200                         # vertical edge: gradient along +x at columns 31 and 32
    d = hs.patch_descriptor(img).reshape(7, 3, 2, 2, 9)      # (block x, block y, cell x, cell y, bin)
    # Angle 0 lies halfway between the bin centres 170 and 10 degrees: two equal halves, nothing else.
    assert not d[..., 1:8].any()
    np.testing.assert_allclose(d[..., 0], d[..., 8], rtol=1e-5)
    # Blocks start every 8 px: only those at x = 16 (ends at 31), 24 and 32 (starts at 32) see the
    # edge; of block 16 only its right cell (the spatial tent reaches 8 px from a cell's centre),
    # of block 32 only its left cell.
    seen = d.sum(axis=(1, 3, 4)) > 0                          # (block x, cell x)
    assert seen.tolist() == [[False, False], [False, False], [False, True], [True, True],
                             [True, False], [False, False], [False, False]]
    horizontal = np.zeros((32, 64), np.uint8)
    horizontal[16:] = 200                     # horizontal edge: 90 degrees, bin 4's centre
    h = hs.patch_descriptor(horizontal).reshape(7, 3, 2, 2, 9)
    assert np.abs(np.delete(h, 4, axis=-1)).max() < 1e-6
    seen = h[..., 4].sum(axis=(0, 2)) > 0                     # (block y, cell y): rows 15 and 16
    assert seen.tolist() == [[False, True], [True, True], [True, False]]


def test_hog_equals_opencvs_documented_algorithm():
    import cv2
    rng = np.random.default_rng(3)
    # Gaussian-free (sigma 1e6: every block weight 1.0), no gamma, one 16 x 16 block of 2 x 2
    # cells, grey: known values from the algorithm alone.
    grey = rng.integers(0, 256, (16, 16), dtype=np.uint8)
    plain = cv2.HOGDescriptor((16, 16), (16, 16), (8, 8), (8, 8), 9, 1, 1e6, cv2.HOGDescriptor_L2Hys, 0.2, False)
    np.testing.assert_allclose(plain.compute(grey).ravel(), _hog_reference(grey, (16, 16), sigma=1e6, gamma=False),
                               atol=2e-4)
    # The baseline's own descriptor: Gaussian sigma 4, sqrt gamma, colour, the 64 x 32 window.
    rgb = rng.integers(0, 256, (32, 64, 3), dtype=np.uint8)
    np.testing.assert_allclose(hs.patch_descriptor(rgb), _hog_reference(rgb, hs.WIN, sigma=4.0, gamma=True),
                               atol=2e-4)
