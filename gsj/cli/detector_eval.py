"""``gsj detector-eval``: accuracy tables, Fig. 5/6, FPS and the HOG+SVM baseline of a detector run."""

from __future__ import annotations

from gsj.cli.common import nonnegative_int


def add_arguments(parser):
    parser.add_argument("--workdir", required=True, help="a 'gsj detector-train' workdir; writes WORKDIR/eval/")
    parser.add_argument("--split", default="test", help="records split to evaluate (default test)")
    parser.add_argument("--compare", nargs="*", default=[], metavar="WORKDIR",
                        help="other detector workdirs (e.g. the other anchor settings) for the settings table")
    parser.add_argument("--angles", type=int, default=None,
                        help="rotations tried for the rotated rectangle metric (default: the run's eval.angles, 6)")
    parser.add_argument("--no-baseline", action="store_true", help="skip the HOG+SVM baseline")
    parser.add_argument("--no-fps", action="store_true", help="skip the FPS measurement")
    parser.add_argument("--fps-batches", default=None,
                        help="batch sizes timed for FPS, comma-separated (default: the run's eval.fps_batches)")
    parser.add_argument("--max-images", type=nonnegative_int, default=0, help="evaluate only the first N images (0: all)")


def run(args) -> int:
    from gsj.errors import require
    from gsj.eval.detector import evaluate_workdir
    require(args.angles is None or args.angles >= 1, f"--angles {args.angles}: must be >= 1")
    batches = None
    if args.fps_batches is not None:
        try:
            batches = tuple(int(b) for b in args.fps_batches.split(",") if b.strip())
        except ValueError:
            batches = ()
        require(bool(batches) and min(batches) >= 1, f"--fps-batches {args.fps_batches!r}: give positive integers like 1,8,32")
    r = evaluate_workdir(args.workdir, split=args.split, compare=args.compare, num_angles=args.angles,
                         hog=not args.no_baseline, fps=not args.no_fps, max_images=args.max_images,
                         fps_batches=batches)
    line = (f"detector-eval: {r['setting']}: top-1 {r['top1']:.3f} top-3 {r['top3']:.3f} (IoU > {r['iou_threshold']}), "
            f"rect metric top-1 {r['rect_metric_top1']:.3f} on {r['num_test_images']} test crops")
    if "fps_batch1" in r:
        line += f", {r['fps_batch1']:.1f} FPS at batch 1 ({r['fps_best']:.1f} at batch {r['best_batch']})"
    if "hog_svm" in r:
        h = r["hog_svm"]
        line += f" | HOG+SVM top-1 {h['top1']:.3f} top-3 {h['top3']:.3f}, {h['seconds_per_frame']:.3f} s/frame"
    print(line + f" -> {args.workdir}/eval")
    return 0
