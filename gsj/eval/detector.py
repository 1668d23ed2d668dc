"""``gsj detector-eval``: the seed's detector figures for a trained workdir, HOG+SVM beside it.

Writes ``DIR/eval/``:

- ``eval.json`` -- the key numbers (documented in ``EVAL_KEYS``; the demo's REPORT.md reads it);
- ``table_settings.md/.csv`` -- Table 1: one row per anchor setting evaluated (this workdir and
  any ``--compare`` workdirs) plus the HOG+SVM baseline: top-1 / top-3 accuracy at IoU > 0.25,
  Cornell rectangle metric on rotated test images (top-1 / top-3), FPS or seconds per frame;
- ``table_top_n.md/.csv``, ``table_iou.md/.csv`` -- the two curves of the seed's Fig. 6;
- ``fig6_top_n.png``, ``fig6_iou.png`` -- top-N accuracy (N = 1..10, IoU > 0.25) and accuracy vs
  IoU threshold 0..1 at top 3, every setting and the baseline;
- ``fig5_examples.png`` -- input, graspable score map, top-3 rectangles (red, green, blue by
  descending score) for a few test images;
- ``fps.json`` -- images/s of the forward pass (+ decode) at each batch size tried.

A prediction is correct when its IoU with some ground-truth box of the image is > threshold
(the seed's grasp IoU; an image has every upright positive of its crop as ground truth).
Rotated evaluation (Cornell metric): each test crop is rotated by a random angle phi, so its
ground truth becomes rectangles at angle phi; the detector runs on the image turned back by
each angle of a grid (``--angles``, default 6: every 30 degrees of 0..180) and its upright boxes are mapped back as
rotated rectangles; the merged top-N are judged with the rectangle metric (angle within 30
degrees and rotated IoU > 0.25).
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path

import cv2
import numpy as np

from gsj import atomic
from gsj.errors import require
from gsj.eval import hog_svm as hs
from gsj.rects.augment import crop_matrix, transform_rects
from gsj.rects.iou import boxes_to_rects, rectangle_metric, rotated_iou_matrix
from gsj.rects.detect import Detector, best_iou, top_n_accuracy
from gsj.train.detector import load_detector, load_detector_split

EVAL_KEYS = {
    "setting": "anchor setting of this workdir, e.g. '1 scale x 3 ratios'",
    "num_test_images": "test crops evaluated",
    "iou_threshold": "grasp IoU threshold of the accuracies (prediction correct if IoU > it)",
    "top_n_accuracy": "list, N = 1..10: fraction of images with a correct box among the top N",
    "top1": "top-1 accuracy", "top3": "top-3 accuracy",
    "iou_thresholds": "list of thresholds of iou_accuracy_top3", "iou_accuracy_top3": "list: accuracy at top 3",
    "rect_metric_top1": "Cornell rectangle metric on rotated test crops, top 1",
    "rect_metric_top3": "the same, top 3", "angles": "rotations tried for the rect metric",
    "fps_batch1": "images/s at batch 1", "fps_best": "best images/s", "best_batch": "its batch size",
    "device": "JAX device kind of the timings",
    "hog_svm": "dict: top1, top3, top_n_accuracy, iou_accuracy_top3, rect_metric_top1/3, seconds_per_frame",
    "compare": "list of dicts (setting, workdir, top1, top3, rect_metric_top1/3, fps_batch1, fps_best)",
}


def setting_name(cfg) -> str:
    ns, nr = len(cfg.anchors.scales), len(cfg.anchors.ratios)
    return f"{ns} scale{'s' if ns > 1 else ''} x {nr} ratio{'s' if nr > 1 else ''}"


def iou_curve(best: np.ndarray, thresholds: np.ndarray, top: int = 3) -> np.ndarray:
    """Accuracy at each threshold using the first ``top`` predictions: best (B, N) -> (T,)."""
    b = np.asarray(best)[:, :top].max(axis=1)
    return (b[None, :] > np.asarray(thresholds)[:, None]).mean(axis=1)


def rotate_images(rgb, depth_m, angles_rad):
    """Each image turned by its angle about its centre: (rgb, depth, M (B, 2, 3)); a box
    (theta 0) at angle 0 maps to a rectangle at angle ``angle`` (transform_rects with M)."""
    s = rgb.shape[1]
    c = ((s - 1) / 2, (s - 1) / 2)
    Ms = np.stack([crop_matrix(c, -a, c) for a in angles_rad])
    r = np.stack([cv2.warpAffine(im, M, (s, s), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
                  for im, M in zip(rgb, Ms)])
    d = np.stack([cv2.warpAffine(np.asarray(dm, np.float32), M, (s, s), flags=cv2.INTER_NEAREST,
                                 borderMode=cv2.BORDER_CONSTANT) for dm, M in zip(depth_m, Ms)])
    return r, d, Ms


def rotated_detections(detect_fn, rgb, depth_m, angles_rad, top_n: int, nms_iou: float = 0.7):
    """Rotated rectangles (B, top_n, 5) and scores by running ``detect_fn`` at each angle.

    detect_fn(rgb, depth) -> dict boxes (B, N, 4), scores (B, N). For angle alpha the image is
    turned by -alpha (a grasp at alpha becomes upright), the boxes are mapped back (theta
    alpha); candidates of all angles are merged by score with rotated-IoU NMS.
    """
    b = len(rgb)
    cands, scores = [], []
    for a in angles_rad:
        r, d, Ms = rotate_images(rgb, depth_m, np.full(b, -a))
        det = detect_fn(r, d)
        for i in range(b):
            Minv = cv2.invertAffineTransform(Ms[i])
            cands.append((i, transform_rects(boxes_to_rects(det["boxes"][i]), Minv)))
            scores.append((i, det["scores"][i]))
    per_img_r = [np.concatenate([c for j, c in cands if j == i]) for i in range(b)]
    per_img_s = [np.concatenate([s for j, s in scores if j == i]) for i in range(b)]
    out_r = np.zeros((b, top_n, 5), np.float32)
    out_s = np.full((b, top_n), -np.inf, np.float32)
    for i in range(b):
        order = np.argsort(-per_img_s[i])[: 5 * top_n]
        rr, ss = per_img_r[i][order], per_img_s[i][order]
        iou = rotated_iou_matrix(rr, rr)
        alive = np.isfinite(ss)
        k = 0
        for j in range(len(rr)):             # greedy NMS over at most 5 * top_n candidates
            if not alive[j]:
                continue
            out_r[i, k], out_s[i, k] = rr[j], ss[j]
            k += 1
            if k == top_n:
                break
            alive &= ~(iou[j] > nms_iou)
    return out_r, out_s


def rect_metric_top_n(pred_rects, pred_scores, gt_rects_list, top_n: int) -> np.ndarray:
    """Fraction of images with a rectangle-metric hit among the first n, n = 1..top_n."""
    hits = np.zeros((len(pred_rects), top_n), bool)
    for i, gt in enumerate(gt_rects_list):
        ok = np.isfinite(pred_scores[i])
        m = rectangle_metric(pred_rects[i], gt).any(axis=1) & ok
        hits[i] = np.maximum.accumulate(m)
    return hits.mean(axis=0)


def rotated_test_set(data: dict, seed: int):
    """Random rotations of the test crops: (rgb, depth, gt rects list of (K, 5)) with angles phi."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, np.pi, len(data["rgb"]))
    r, d, Ms = rotate_images(data["rgb"], data["depth_m"], phi)
    gts = [transform_rects(boxes_to_rects(data["boxes"][i, :data["num_boxes"][i]]), Ms[i]) for i in range(len(r))]
    return r, d, gts


def measure_fps(detector: Detector, batch_sizes=(1, 2, 4, 8, 16, 32), min_time: float = 1.0) -> dict:
    """Images/s of ``detector.detect`` end to end (forward, box decoding, NMS, top-N) per batch size.

    The same scope as the HOG+SVM baseline's s/frame (windows, SVM, NMS), timed after compiling.
    """
    s = detector.image_size
    out = {}
    for bs in batch_sizes:
        rgb = np.zeros((bs, s, s, 3), np.uint8)
        dep = np.zeros((bs, s, s), np.float32)
        fwd = lambda: detector.detect(rgb, dep, batch_size=bs)
        fwd()
        n, t0 = 0, time.perf_counter()
        while n < 3 or time.perf_counter() - t0 < min_time:
            fwd()
            n += 1
        out[bs] = bs * n / (time.perf_counter() - t0)
    return out


def _table(title, header, rows):
    md = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    fmt = lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)
    md += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows([[fmt(v) for v in r] for r in rows])
    return "\n".join(md) + "\n", buf.getvalue()


def _fig5(path, rgb, score_map, boxes, n=4):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    n = min(n, len(rgb))
    fig, ax = plt.subplots(3, n, figsize=(3 * n, 9), squeeze=False)
    for j in range(n):
        ax[0, j].imshow(rgb[j])
        ax[1, j].imshow(cv2.resize(score_map[j], rgb.shape[1:3][::-1], interpolation=cv2.INTER_LINEAR),
                        cmap="gray", vmin=0, vmax=1)
        ax[2, j].imshow(rgb[j])
        for b, col in zip(boxes[j][:3], ("red", "green", "blue")):
            if b[2] >= 0:
                ax[2, j].add_patch(Rectangle((b[0], b[1]), b[2] - b[0] + 1, b[3] - b[1] + 1, fill=False, lw=2, ec=col))
        for a in ax[:, j]:
            a.set_xticks([])
            a.set_yticks([])
    ax[0, 0].set_ylabel("input")
    ax[1, 0].set_ylabel("graspable score")
    ax[2, 0].set_ylabel("top-3 rectangles")
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path):
    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic.write_bytes(path, buf.getvalue())


def _curves(path, xs, curves: dict, xlabel, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, ys in curves.items():
        ax.plot(xs, ys, marker="o", ms=3, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("accuracy")
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def evaluate_one(detector: Detector, data: dict, rot: tuple, angles, *, threshold: float, thresholds, top_n: int,
                 fps: bool, fps_batches=(1, 2, 4, 8, 16, 32)) -> dict:
    det = detector.detect(data["rgb"], data["depth_m"], top_n=top_n)
    best = best_iou(det["boxes"], data["boxes"], data["num_boxes"])
    acc = top_n_accuracy(best, threshold)
    pr, ps = rotated_detections(lambda r, d: detector.detect(r, d, top_n=top_n), rot[0], rot[1], angles, top_n)
    rm = rect_metric_top_n(pr, ps, rot[2], top_n)
    out = dict(setting=setting_name(detector.cfg), top_n_accuracy=acc.tolist(), top1=float(acc[0]),
               top3=float(acc[min(2, top_n - 1)]), iou_accuracy_top3=iou_curve(best, thresholds).tolist(),
               rect_metric_top1=float(rm[0]), rect_metric_top3=float(rm[min(2, top_n - 1)]),
               _det=det)
    if fps:
        f = measure_fps(detector, fps_batches)
        best_bs = max(f, key=f.get)
        out.update(fps_batch1=float(f.get(1, float("nan"))), fps_best=float(f[best_bs]), best_batch=int(best_bs), _fps=f)
    return out


def evaluate_workdir(workdir, *, split: str = "test", compare=(), num_angles: int | None = None, seed: int = 0,
                     hog: bool = True, fps: bool = True, max_images: int = 0, fps_batches=None,
                     log=print) -> dict:
    """Writes ``workdir/eval/`` (see the module docstring) and returns eval.json's dict.

    num_angles / fps_batches: None takes the run's ``eval.angles`` / ``eval.fps_batches``.
    """
    import jax
    workdir = Path(workdir)
    detector = load_detector(workdir)
    cfg = detector.cfg
    num_angles = int(num_angles or cfg.eval.get("angles", 6))
    fps_batches = tuple(int(b) for b in (fps_batches or cfg.eval.get("fps_batches", (1, 2, 4, 8, 16, 32))))
    data = load_detector_split(cfg, split)
    if max_images > 0:
        data = {k: v[:max_images] for k, v in data.items()}
    n = len(data["rgb"])
    require(n > 0, f"{cfg.data.records_dir}: split {split!r} is empty")
    threshold = float(cfg.eval.iou_threshold)
    top_n = int(cfg.eval.max_top_n)
    thresholds = np.round(np.linspace(0.0, 1.0, 21), 3)
    angles = np.linspace(0, np.pi, num_angles, endpoint=False)
    rot = rotated_test_set(data, seed)
    main = evaluate_one(detector, data, rot, angles, threshold=threshold, thresholds=thresholds, top_n=top_n, fps=fps,
                        fps_batches=fps_batches)
    rows = [dict(main, workdir=str(workdir))]
    for other in compare:
        d2 = load_detector(other)
        data2 = data if d2.image_size == detector.image_size else None
        require(data2 is not None, f"--compare {other}: image size {d2.image_size} differs from {detector.image_size}")
        rows.append(dict(evaluate_one(d2, data, rot, angles, threshold=threshold, thresholds=thresholds, top_n=top_n,
                                      fps=fps, fps_batches=fps_batches), workdir=str(other)))
    result = {k: v for k, v in main.items() if not k.startswith("_")}
    result.update(num_test_images=n, iou_threshold=threshold, angles=num_angles, iou_thresholds=thresholds.tolist(),
                  device=str(jax.devices()[0].device_kind), split=split, workdir=str(workdir))
    result["compare"] = [{k: v for k, v in r.items() if not k.startswith("_") and k not in ("top_n_accuracy", "iou_accuracy_top3")}
                         for r in rows[1:]]
    curves_n = {f"{r['setting']} ({Path(r['workdir']).name})": r["top_n_accuracy"] for r in rows}
    curves_iou = {f"{r['setting']} ({Path(r['workdir']).name})": r["iou_accuracy_top3"] for r in rows}
    table_rows = [[r["setting"], Path(r["workdir"]).name, r["top1"], r["top3"], r["rect_metric_top1"],
                   r["rect_metric_top3"], f"{r['fps_batch1']:.1f} FPS (batch 1), {r['fps_best']:.1f} (batch {r['best_batch']})"
                   if fps else "n/a"] for r in rows]
    if hog:
        train = load_detector_split(cfg, cfg.data.train_split)
        model = hs.train_hog_svm(train["rgb"], train["boxes"], train["num_boxes"], seed=seed)
        hd = hs.detect_hog_svm(model, data["rgb"], top_n=top_n, nms_iou=float(cfg.eval.nms_iou))
        hb = best_iou(hd["boxes"], data["boxes"], data["num_boxes"])
        hacc = top_n_accuracy(hb, threshold)
        pr, ps = rotated_detections(lambda r, d: hs.detect_hog_svm(model, r, top_n=top_n), rot[0], rot[1], angles, top_n)
        hrm = rect_metric_top_n(pr, ps, rot[2], top_n)
        result["hog_svm"] = dict(top_n_accuracy=hacc.tolist(), top1=float(hacc[0]), top3=float(hacc[min(2, top_n - 1)]),
                                 iou_accuracy_top3=iou_curve(hb, thresholds).tolist(), rect_metric_top1=float(hrm[0]),
                                 rect_metric_top3=float(hrm[min(2, top_n - 1)]),
                                 seconds_per_frame=float(hd["seconds_per_frame"]), train_seconds=float(model["seconds"]))
        h = result["hog_svm"]
        curves_n["HOG + linear SVM"] = h["top_n_accuracy"]
        curves_iou["HOG + linear SVM"] = h["iou_accuracy_top3"]
        table_rows.append(["HOG + linear SVM (sliding window)", "baseline", h["top1"], h["top3"], h["rect_metric_top1"],
                           h["rect_metric_top3"], f"{h['seconds_per_frame']:.3f} s/frame"])
    out = workdir / "eval"
    with atomic.atomic_path(out) as tmp:
        tmp.mkdir(parents=True)
        hdr = ["setting", "workdir", f"top-1 (IoU > {threshold})", "top-3", "rect metric top-1 (rotated)",
               "rect metric top-3", "speed"]
        tables = {"table_settings": _table(f"Table 1: anchor settings ({n} test crops, {result['device']})", hdr, table_rows),
                  "table_top_n": _table("Fig. 6(a): top-N accuracy at IoU > 0.25", ["N"] + list(curves_n),
                                        [[k + 1] + [float(c[k]) for c in curves_n.values()] for k in range(top_n)]),
                  "table_iou": _table("Fig. 6(b): accuracy vs IoU threshold, top 3", ["IoU threshold"] + list(curves_iou),
                                      [[float(t)] + [float(c[k]) for c in curves_iou.values()] for k, t in enumerate(thresholds)])}
        for name, (md, cs) in tables.items():
            atomic.write_text(tmp / f"{name}.md", md)
            atomic.write_text(tmp / f"{name}.csv", cs)
        _curves(tmp / "fig6_top_n.png", np.arange(1, top_n + 1), curves_n, "N (top-N rectangles)", "Top-N accuracy, IoU > 0.25")
        _curves(tmp / "fig6_iou.png", thresholds, curves_iou, "grasp IoU threshold", "Accuracy at top 3")
        det = main["_det"]
        _fig5(tmp / "fig5_examples.png", data["rgb"], det["score_map"], det["boxes"])
        if fps:
            atomic.write_json(tmp / "fps.json", {"device": result["device"], "image_size": detector.image_size,
                                                 "images_per_s": {str(k): v for k, v in main["_fps"].items()}})
        atomic.write_json(tmp / "eval.json", result)
    log(tables["table_settings"][0])
    return result
