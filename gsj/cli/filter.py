"""``gsj filter``: a trained supervisor on views without ground truth (gsj.supervise).

One view of a GraspNet-1Billion layout (reads depth/%04d.png and camK.npy only):

    gsj filter --workdir runs/demo/supervisor/kinect --data-root runs/demo/world --camera kinect \\
        --scene 20 --view 0 --grasps g.npy --out kept.npy [--scores p.npz] [--plot kept.png] [--tau-p P]

``--config configs/estimator.py:fast`` instead of ``--grasps`` estimates the grasps first (as
gsj prep does: its per-view seed, pose NMS); ``--depth depth.png --K camK.npy [--depth-scale
1000]`` instead of the data root takes a bare capture. A graspnet-baseline dump folder
(``--dump DIR`` holding ``scene_%04d/<camera>/%04d.npy``) is filtered view by view into the same
layout under ``--out DIR``, so graspnetAPI's evaluation scores the filtered dump.
"""

from __future__ import annotations

import argparse

from gsj.cli.common import positive_float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workdir", required=True, help="the supervisor's gsj train workdir")
    parser.add_argument("--records-dir", help="only for a workdir without supervisor.json (trained before gsj wrote it): "
                                              "its training records, whose prep.json has the crop settings")
    parser.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
    parser.add_argument("--data-root", help="GraspNet-1Billion layout holding the view (depth and camK.npy are read)")
    parser.add_argument("--camera", choices=("kinect", "realsense"), help="camera of the view(s)")
    parser.add_argument("--scene", type=int, help="scene number (scene_%%04d)")
    parser.add_argument("--view", type=int, help="view number (%%04d)")
    parser.add_argument("--depth", help="a bare capture: uint16 depth PNG (instead of --data-root/--scene/--view)")
    parser.add_argument("--K", dest="K", help="the bare capture's 3x3 intrinsics (.npy, or a text file of 9 numbers)")
    parser.add_argument("--depth-scale", type=positive_float, default=1000.0,
                        help="depth PNG units per metre (default 1000: millimetres, GraspNet's factor_depth)")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--grasps", help="the view's grasps, a graspnetAPI (N, 17) .npy")
    src.add_argument("--config", help="estimate the grasps with this estimator config, e.g. configs/estimator.py:fast "
                                      "(override values with --config.KEY=VALUE)")
    src.add_argument("--dump", help="a graspnet-baseline dump folder DIR/scene_%%04d/<camera>/%%04d.npy (batch mode)")
    parser.add_argument("--out", required=True, help="kept grasps, (M, 17) .npy (batch mode: an output folder)")
    parser.add_argument("--tau-p", type=float, help="keep grasps with p_overconfident <= TAU_P (default: the "
                                                    "workdir's validation-chosen tau_p, else 0.5)")
    parser.add_argument("--scores", help="also write p per input grasp (.npz; batch mode: a folder of them)")
    parser.add_argument("--plot", help="also write a PNG of kept (green) / rejected (red) grippers over the depth")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (batch mode)")


def _read_view(args):
    """(the view, its name): depth and K read and checked (before the slow model load)."""
    from gsj import supervise
    from gsj.errors import require

    if args.depth or args.K:
        require(bool(args.depth and args.K), "a bare capture needs both --depth depth.png and --K camK.npy")
        require(args.data_root is None and args.scene is None and args.view is None,
                "give either --depth/--K (a bare capture) or --data-root/--scene/--view, not both")
        return supervise.read_capture(args.depth, args.K, args.depth_scale), f"capture {args.depth}"
    missing = [f for f, v in (("--data-root", args.data_root), ("--camera", args.camera), ("--scene", args.scene),
                              ("--view", args.view)) if v is None]
    require(not missing, f"missing {', '.join(missing)}: give the view (--data-root, --camera, --scene, --view) "
                         "or a bare capture (--depth, --K)")
    view = supervise.read_view(args.data_root, args.scene, args.camera, args.view, args.depth_scale)
    return view, f"scene {args.scene} {args.camera} view {args.view}"


def _inputs(args) -> list:
    """What gsj filter reads, as gsj.atomic.check_io_paths inputs (the dump is added by its own check)."""
    from pathlib import Path

    from gsj.cli.common import config_file, workdir_inputs
    ins = [("--grasps", args.grasps), ("--depth", args.depth), ("--K", args.K),
           ("--config", config_file(args.config)), ("--records-dir", args.records_dir),
           *workdir_inputs(args.workdir), ("--workdir", Path(args.workdir) / "sweep" / "sweep.json")]
    if not args.dump:
        ins.append(("--data-root", None if args.data_root is None else Path(args.data_root) / "scenes"))
    return ins


def _check_paths(args) -> None:
    """Outputs that overlap the inputs or each other are refused; stale temporaries of killed runs removed."""
    from gsj import atomic, supervise

    if args.dump:
        supervise.check_dump_outputs(args.dump, args.data_root, args.out, args.scores, inputs=_inputs(args))
        return
    outs = [("--out", args.out), ("--scores", args.scores), ("--plot", args.plot)]
    atomic.check_io_paths(_inputs(args), [(flag, p, "file") for flag, p in outs])
    for _, p in outs:
        if p:
            atomic.remove_stale_temporaries(p)


def _single(args, sup, tau_p: float, view, name: str) -> int:
    import time

    import numpy as np

    from gsj import supervise

    notes = []
    if args.camera and sup.camera and args.camera != sup.camera:
        notes.append(f"note: the supervisor was trained on {sup.camera} records, this view is {args.camera}")
    if args.scene is not None:
        for split, what in (("train", "training scenes"), ("val", "validation scenes (tau_p is chosen on them)")):
            if int(args.scene) in {int(s) for s, _ in sup.splits.get(split, [])}:
                notes.append(f"note: scene {args.scene} is one of the supervisor's {what}")
    if args.grasps:
        from gsj.grasps.array import load_grasps
        g = load_grasps(args.grasps)
        origin = args.grasps
    else:
        from gsj.cli.common import config_from_args
        g, n_est = supervise.estimate_as_prep(sup, view, config_from_args(args))
        origin = f"{args.config} ({n_est} estimated, {len(g)} after pose NMS)"
    supervise.check_in_frame(g, view.K, view.shape, source=str(args.grasps or args.config))
    t0 = time.perf_counter()
    p = sup.p_overconfident(view.depth_m, view.K, g)
    dt = time.perf_counter() - t0
    keep = supervise.keep_mask(p, tau_p)
    _write_single(args, view, g, p, keep, tau_p, name)
    n_sup = int((~np.isnan(p)).sum())
    for n in notes:
        print(n)
    outs = ", ".join(x for x in (args.out, args.scores, args.plot) if x)
    print(f"{name}: {len(g)} grasps from {origin}; {n_sup} supervised ({len(g) - n_sup} without depth within "
          f"{sup.crop['radius_m']:g} m), {int(keep.sum())} kept (p <= {tau_p:g}), {n_sup - int(keep.sum())} rejected; "
          f"crops + forward {dt:.2f} s (with the network's one-off compile) -> {outs}")
    return 0


def _write_single(args, view, g, p, keep, tau_p, name) -> None:
    """All outputs under temporary names, renamed together at the end (nothing half-written)."""
    import contextlib

    from gsj import atomic, supervise
    from gsj.grasps.array import save_grasps

    with contextlib.ExitStack() as stack:
        tmp_out = stack.enter_context(atomic.atomic_path(args.out))
        if args.plot:
            tmp_plot = stack.enter_context(atomic.atomic_path(args.plot))
            supervise.plot_filtered(tmp_plot, view, g, p, tau_p, title=f"{name}: {int(keep.sum())} of {len(g)} grasps "
                                                                      f"kept (green, p <= {tau_p:g})")
        if args.scores:
            tmp_scores = stack.enter_context(atomic.atomic_path(args.scores))
            supervise.save_scores(tmp_scores, p, keep, tau_p, grasps=g)
        save_grasps(tmp_out, g[keep])


def run(args: argparse.Namespace) -> int:
    from gsj import supervise
    from gsj.errors import GsjError, require

    tau = None if args.tau_p is None else supervise.check_tau_p(args.tau_p)
    # everything below up to the (slow) model load is checked first: nothing is read twice or written
    if args.dump:
        require(args.data_root and args.camera, "--dump needs --data-root (the views' depth and camK.npy) and --camera")
        require(args.scene is None and args.view is None and not args.depth and not args.plot,
                "--dump filters every view of the dump folder: drop --scene/--view/--depth/--plot")
    else:
        require(str(args.out).endswith(".npy"), f"--out {args.out}: the kept grasps are a .npy array; end it in .npy")
        require(not args.scores or str(args.scores).endswith(".npz"), f"--scores {args.scores}: end it in .npz")
        require(not args.plot or str(args.plot).endswith(".png"), f"--plot {args.plot}: end it in .png")
    _check_paths(args)
    view = name = None
    if not args.dump:
        view, name = _read_view(args)
    sup = supervise.load(args.workdir, step=args.step, records_dir=args.records_dir, tau_p=tau)
    print(f"tau_p = {sup.tau_p:g} ({sup.tau_p_source})")
    if not args.dump:
        return _single(args, sup, sup.tau_p, view, name)
    res = supervise.filter_dump(sup, args.dump, args.data_root, args.camera, args.out, scores_dir=args.scores,
                                depth_scale=args.depth_scale, progress=not args.no_progress)
    print(f"dump {args.dump}: {res['views']} views, {res['grasps']} grasps, {res['kept']} kept (p <= {sup.tau_p:g}) "
          f"-> {args.out}" + (f", {args.scores}" if args.scores else ""))
    if res["problems"]:
        shown = "; ".join(res["problems"][:6]) + (f"; ... ({len(res['problems'])} in all)" if len(res["problems"]) > 6 else "")
        n = len(res["problems"])
        raise GsjError(f"dump {args.dump}: {n} view{'s' if n > 1 else ''} not filtered ({shown}); the other "
                       f"{res['views']} views are in {args.out}; add the missing files and run again")
    return 0
