"""Rectangle geometry, anchors, box coding, augmentation and the public-dataset readers."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from shapely.geometry import Polygon

from gsj.errors import GsjError
from gsj.models import anchors as an
from gsj.rects import augment, iou, readers

# py-faster-rcnn lib/rpn/generate_anchors.py: what generate_anchors() returns (base 16, ratios
# (0.5, 1, 2), scales (8, 16, 32), base window (0, 0, 15, 15)). By hand, ratio 0.5: w =
# round(sqrt(256 / 0.5)) = 23, h = round(11.5) = 12 (half to even), centre 7.5; x 8: 184 x 96
# -> (7.5 - 91.5, 7.5 - 47.5, 7.5 + 91.5, 7.5 + 47.5) = (-84, -40, 99, 55).
PY_FASTER_RCNN_ANCHORS = np.array([
    [-84, -40, 99, 55], [-176, -88, 191, 103], [-360, -184, 375, 199],
    [-56, -56, 71, 71], [-120, -120, 135, 135], [-248, -248, 263, 263],
    [-36, -80, 51, 95], [-80, -168, 95, 183], [-168, -344, 183, 359]], np.float64)


def test_anchors_equal_py_faster_rcnn():
    np.testing.assert_array_equal(an.generate_anchors(16, (0.5, 1, 2), (8, 16, 32)), PY_FASTER_RCNN_ANCHORS)
    np.testing.assert_array_equal(an.generate_anchors(), PY_FASTER_RCNN_ANCHORS)
    # One ratio, one scale by hand: ratio 2 -> w = round(sqrt(128)) = 11, h = 22, x 2: 22 x 44 about 7.5.
    np.testing.assert_array_equal(an.generate_anchors(16, (2,), (2,)), [[-3, -14, 18, 29]])


def test_shifted_anchors_order_and_feature_size():
    a = an.generate_anchors(16, (1,), (2,))
    s = an.shifted_anchors(a, 2, 3)
    assert s.shape == (6, 4)
    np.testing.assert_array_equal(s[1] - s[0], [16, 0, 16, 0])   # x fastest
    np.testing.assert_array_equal(s[3] - s[0], [0, 16, 0, 16])   # then y
    # By hand, 600: conv1 (600+6-7)//2+1 = 300, pool1 ceil(299/2)+1 = 151, conv2 76, pool2 ceil(75/2)+1 = 39.
    assert an.feature_size(600) == 39
    # 400: 200 -> 101 -> 51 -> 26; 160: 80 -> 41 -> 21 -> 11.
    assert an.feature_size(400) == 26 and an.feature_size(160) == 11


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=4, max_size=4), st.lists(st.floats(2, 100), min_size=4, max_size=4))  # ratios < 1000/16 (the dw clip)
def test_box_encode_decode_round_trip(shift, size):
    anc = np.array([[shift[0], shift[1], shift[0] + size[0] - 1, shift[1] + size[1] - 1]])
    gt = np.array([[shift[2], shift[3], shift[2] + size[2] - 1, shift[3] + size[3] - 1]])
    d = an.encode_boxes(anc, gt)
    np.testing.assert_allclose(an.decode_boxes(anc, d), gt, atol=1e-6)


def test_box_encode_known_values():
    anc = np.array([[0.0, 0.0, 15.0, 15.0]])       # 16x16 centred at 8
    gt = np.array([[8.0, 0.0, 39.0, 7.0]])         # 32x8 centred at (24, 4)
    np.testing.assert_allclose(an.encode_boxes(anc, gt), [[1.0, -0.25, np.log(2), np.log(0.5)]])
    np.testing.assert_allclose(an.box_iou(anc, gt), [[8 * 8 / (256 + 256 - 64)]])


def _shapely_iou(a, b):
    """Exact polygon IoU (shapely) computed in a's frame, where a is an exact axis-aligned box:
    GEOS can lose the overlap of nearly collinear rotated edges (found by hypothesis:
    nested rectangles with equal angle and height gave 0)."""
    ca, sa = np.cos(a[4]), np.sin(a[4])
    rel = iou.rect_corners(b) - a[:2]
    local = np.stack([rel[:, 0] * ca + rel[:, 1] * sa, -rel[:, 0] * sa + rel[:, 1] * ca], 1)
    pa = Polygon([(-a[2] / 2, -a[3] / 2), (a[2] / 2, -a[3] / 2), (a[2] / 2, a[3] / 2), (-a[2] / 2, a[3] / 2)])
    pb = Polygon(local)
    return pa.intersection(pb).area / pa.union(pb).area


rect_st = st.tuples(st.floats(0, 60), st.floats(0, 60), st.floats(1, 50), st.floats(1, 50),
                    st.floats(-np.pi, np.pi))


@settings(max_examples=150, deadline=None)
@given(rect_st, rect_st)
def test_rotated_iou_equals_shapely(a, b):
    a, b = np.array(a), np.array(b)
    assert iou.rotated_iou(a, b) == pytest.approx(_shapely_iou(a, b), abs=1e-7)


def test_rotated_iou_nested_equal_angle():
    # The case hypothesis found: b inside a, same centre, angle and height -> 6.25 / 37.
    a = np.array([14.0, 3.135, 37.0, 3.135, -2.427734375])
    b = np.array([14.0, 3.135, 6.25, 3.135, -2.427734375])
    assert iou.rotated_iou(a, b) == pytest.approx(6.25 / 37.0, rel=1e-9)
    assert _shapely_iou(a, b) == pytest.approx(6.25 / 37.0, rel=1e-9)


def test_rotated_iou_known_cases_and_matrix():
    r = np.array([10.0, 10.0, 20.0, 10.0, 0.3])
    assert iou.rotated_iou(r, r) == pytest.approx(1.0)
    assert iou.rotated_iou(r, r + [0, 0, 0, 0, np.pi]) == pytest.approx(1.0)      # symmetric under pi
    # Axis-aligned 20x10 vs the same rotated 90 degrees about its centre: 10x10 / (400 - 100).
    a = np.array([0.0, 0.0, 20.0, 10.0, 0.0])
    assert iou.rotated_iou(a, a + [0, 0, 0, 0, np.pi / 2]) == pytest.approx(100 / 300)
    assert iou.rotated_iou(a, a + [100, 0, 0, 0, 0]) == 0.0
    # Boxes converted to theta = 0 rectangles agree with the inclusive-pixel box IoU.
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 50, (20, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(3, 40, (20, 2))], 1)
    np.testing.assert_allclose(iou.rotated_iou_matrix(iou.boxes_to_rects(boxes[:10]), iou.boxes_to_rects(boxes[10:])),
                               an.box_iou(boxes[:10], boxes[10:]), atol=1e-9)
    np.testing.assert_allclose(iou.rects_to_boxes(iou.boxes_to_rects(boxes)), boxes)


def test_rectangle_metric_angle_and_iou():
    gt = np.array([[50.0, 50.0, 40.0, 20.0, 0.0]])
    pred = np.array([[50, 50, 40, 20, np.deg2rad(29.0)],    # angle ok, IoU high -> hit
                     [50, 50, 40, 20, np.deg2rad(31.0)],    # angle too far
                     [50, 50, 40, 20, np.deg2rad(179.0)],   # 1 degree modulo 180 -> hit
                     [85, 50, 40, 20, 0.0]])                # IoU 5x20 / (1600 - 100) <= 0.25
    np.testing.assert_array_equal(iou.rectangle_metric(pred, gt)[:, 0], [True, False, True, False])


def test_rotate_crop_makes_rect_axis_aligned():
    h, w = 120, 160
    rgb = np.zeros((h, w, 3), np.uint8)
    rect = np.array([[80.0, 60.0, 40.0, 16.0, np.deg2rad(35.0)]])
    cv2.fillPoly(rgb, [np.round(iou.rect_corners(rect[0])).astype(np.int32)], (255, 255, 255))
    out, depth, r = augment.rotate_crop(rgb, np.ones((h, w), np.float32), rect, centre_xy=(80, 60),
                                        angle_rad=float(rect[0, 4]), size=64)
    assert r.shape == (1, 5)
    np.testing.assert_allclose(r[0], [31.5, 31.5, 40, 16, 0], atol=1e-4)
    box = np.round(iou.rects_to_boxes(r[0])).astype(int)
    inside = out[box[1] + 2:box[3] - 1, box[0] + 2:box[2] - 1, 0]
    assert inside.min() == 255                             # the filled rectangle is now upright
    assert out[5, 5, 0] == 0 and depth.shape == (64, 64)
    f, rf = augment.flip_lr(out, r)
    np.testing.assert_allclose(rf[0, :4], [31.5, 31.5, 40, 16])
    rot, rr = augment.rotate_180(out, np.array([[10.0, 20.0, 8.0, 4.0, 0.2]]))
    np.testing.assert_allclose(rr[0], [53, 43, 8, 4, 0.2], atol=1e-6)
    np.testing.assert_array_equal(augment.flip_boxes_lr(np.array([[0, 0, 9, 4]]), 64), [[54, 0, 63, 4]])
    np.testing.assert_array_equal(augment.vertical_boxes(np.array([[10, 10, 4, 2, 0.1], [10, 10, 4, 2, 1.0]])),
                                  [[8.5, 9.5, 11.5, 10.5]])


# ----------------------------------------------------------------------------- readers

def test_cornell_reader_drops_nan_rectangles(tmp_path):
    d = tmp_path / "01"
    d.mkdir()
    cv2.imwrite(str(d / "pcd0100r.png"), np.full((48, 64, 3), 90, np.uint8))
    # Rectangle 1: closing edge (10,20)->(30,20) = width 20, jaw 20->28 = 8; rectangle 2 has a NaN.
    (d / "pcd0100cpos.txt").write_text("10 20\n30 20\n30 28\n10 28\n"
                                       "5.5 6\nNaN NaN\n9 9\n5 9\n")
    (d / "pcd0100cneg.txt").write_text("0 0\n0 10\n4 10\n4 0\n")
    pcd = "\n".join(["# .PCD v.7", "FIELDS x y z rgb index", "DATA ascii",
                     "0 0 600 0 0", "300 400 0 0 65"]) + "\n"
    (d / "pcd0100.txt").write_text(pcd)
    (s,) = list(readers.read_cornell(tmp_path))
    assert s.name == "pcd0100" and s.rgb.shape == (48, 64, 3)
    np.testing.assert_allclose(s.rects, [[20, 24, 20, 8, 0]])
    np.testing.assert_allclose(s.negative_rects, [[2, 5, 10, 4, readers.wrap_angle(np.pi / 2)]], atol=1e-6)
    assert s.depth_m[0, 0] == pytest.approx(0.6) and s.depth_m[1, 1] == pytest.approx(0.5)
    assert (s.depth_m > 0).sum() == 2
    (d / "pcd0100cpos.txt").write_text("10 20\n30 20\n30 x\n")
    with pytest.raises(GsjError, match="pcd0100cpos.txt"):
        list(readers.read_cornell(tmp_path))


def test_jacquard_reader_degrees_ccw(tmp_path):
    (tmp_path / "1a2b_0_grasps.txt").write_text("512.0;400.5;30;80;20\n100;100;-90;40;10\n")
    depth = np.full((32, 32), 0.7, np.float32)
    depth[0, 0] = np.nan
    cv2.imwrite(str(tmp_path / "1a2b_0_perfect_depth.tiff"), depth)
    (s,) = list(readers.read_jacquard(tmp_path))
    assert s.rgb is None and s.depth_m[0, 0] == 0 and s.depth_m[5, 5] == pytest.approx(0.7)
    np.testing.assert_allclose(s.rects, [[512, 400.5, 80, 20, -np.pi / 6], [100, 100, 40, 10, -np.pi / 2]], atol=1e-6)
    (tmp_path / "1a2b_0_grasps.txt").write_text("1;2;3\n")
    with pytest.raises(GsjError, match="x;y;theta;w;h"):
        list(readers.read_jacquard(tmp_path))


def test_patch_reader_data_info(tmp_path):
    for sp, cls, names in (("Train", "positive", ("a.png", "b.png")), ("Test", "negative", ("c.png",))):
        img_dir = tmp_path / sp / cls / "Images"
        img_dir.mkdir(parents=True)
        for n in names:
            cv2.imwrite(str(img_dir / n), np.zeros((40, 40, 3), np.uint8))
        (tmp_path / sp / cls / "dataInfo.txt").write_text("".join(f"{n}, {45 * i}\n" for i, n in enumerate(names)))
    samples = list(readers.read_patches(tmp_path))
    assert [s.name for s in samples] == ["Train/positive/a", "Train/positive/b"]
    np.testing.assert_allclose(samples[1].rects, [[19.5, 19.5, 20, 10, np.pi / 4]])
    neg = list(readers.read_patches(tmp_path, split="Test", include_negative=True))
    assert len(neg) == 1 and neg[0].label == 0 and neg[0].rects.shape == (0, 5)
    (tmp_path / "Train" / "positive" / "dataInfo.txt").write_text("a.png,45\nmissing.png,0\n")
    with pytest.raises(GsjError, match="missing.png"):
        list(readers.read_patches(tmp_path, split="Train"))


def test_rotated_evaluation_at_a_non_symmetric_angle_about_an_off_centre_point():
    # A bright 24 x 6 bar (theta 0) left of and below the centre of a 64 x 64 image, turned by
    # a = 0.37 rad about the image centre c. Known answer by hand (x right, y down; theta
    # turns the closing axis (1, 0) to (cos theta, sin theta)): the bar's centre p goes to
    # c + [[cos a, -sin a], [sin a, cos a]] (p - c) and its angle to a. A sign error (-a) moves
    # the centre by 2 sin(a) |p - c| = 11 px and the angle by 42 degrees: a miss. (The pi/2
    # turn about the centre of test_detector_core cannot tell the two apart.)
    from gsj.eval.detector import rect_metric_top_n, rotate_images, rotated_detections
    a = 0.37
    rgb = np.zeros((1, 64, 64, 3), np.uint8)
    rgb[0, 38:44, 8:32] = 255                                # pixel centres x 8..31, y 38..43
    bar = np.array([[19.5, 40.5, 24.0, 6.0, 0.0]])
    c = np.array([31.5, 31.5])
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    want = np.r_[c + rot @ (bar[0, :2] - c), 24.0, 6.0, a]
    r, d, Ms = rotate_images(rgb, np.ones((1, 64, 64), np.float32), np.array([a]))
    np.testing.assert_allclose(augment.transform_rects(bar, Ms[0])[0], want, atol=1e-4)
    # The turned image agrees: its bright pixels' centroid is the centre, their main axis the angle.
    ys, xs = np.nonzero(r[0, :, :, 0] > 127)
    xy = np.stack([xs, ys], 1).astype(np.float64)
    np.testing.assert_allclose(xy.mean(0), want[:2], atol=0.3)
    _, evecs = np.linalg.eigh(np.cov((xy - xy.mean(0)).T))
    main = evecs[:, 1] * np.sign(evecs[0, 1])
    assert abs(np.arctan2(main[1], main[0]) - a) < 0.03
    # Each bright pixel lies in the expected rectangle (grown by one pixel).
    u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    assert np.all(np.abs((xy - want[:2]) @ u) <= 12 + 1) and np.all(np.abs((xy - want[:2]) @ v) <= 3 + 1)

    # The rotated evaluation end to end: a detector that boxes the bright pixels (score: the
    # tighter the box, the higher), run at the angles 0, 0.37 and 0.74, finds the bar upright at
    # 0.37 and maps its box back onto the turned image: a hit against the known rectangle.
    def detect(rgb_, depth_):
        boxes, scores = [], []
        for im in rgb_:
            yy, xx = np.nonzero(im[:, :, 0] > 127)
            boxes.append([[xx.min(), yy.min(), xx.max(), yy.max()]])
            scores.append([-float((xx.max() - xx.min() + 1) * (yy.max() - yy.min() + 1))])
        return {"boxes": np.array(boxes, np.float32), "scores": np.array(scores, np.float32)}

    pred, scores = rotated_detections(detect, r, d, np.array([0.0, a, 2 * a]), top_n=1)
    np.testing.assert_allclose(pred[0, 0, :2], want[:2], atol=0.6)
    assert abs(pred[0, 0, 4] - a) < 1e-5
    np.testing.assert_allclose(rect_metric_top_n(pred, scores, [want[None]], 1), [1.0])
    flipped = np.r_[c + rot.T @ (bar[0, :2] - c), 24.0, 6.0, -a]  # where a sign error would put it
    np.testing.assert_allclose(rect_metric_top_n(pred, scores, [flipped[None]], 1), [0.0])
