"""``gsj eval --workdir DIR [--split val,test] [--checkpoint STEP]``: per-grasp predictions -> DIR/predictions/<split>.npz.

By default the train split (``gsj sweep`` fits its classifier baselines on it), the validation
split (where ``gsj sweep`` makes its choices) and the test split (reported once) are predicted,
those of them the records have (a records dir without a validation split gives train and test).
``--distributed=SETTING`` (training's ``--config.distributed`` value) runs the same command in
several processes: each predicts its share, process 0 writes the whole split in its usual order.
"""

from __future__ import annotations

import argparse

from gsj.cli.common import positive_int, workdir_inputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workdir", required=True, help="training workdir (config.json, checkpoints/)")
    parser.add_argument("--split", default=None,
                        help="split(s) to predict, comma-separated (default: train,val,test, those the records have)")
    parser.add_argument("--checkpoint", type=int, default=None, help="checkpoint step (default: the latest)")
    parser.add_argument("--batch-size", type=positive_int, default=None,
                        help="batch size (default: the training config's)")
    parser.add_argument("--records-dir", default=None,
                        help="records directory (default: data.records_dir of DIR/config.json)")
    parser.add_argument("--out", default=None, help="output .npz (default DIR/predictions/<split>.npz; one split only)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--distributed", default=None, metavar="SETTING",
                        help="several processes (hosts) predict one split: true (auto-detect a cluster) or a dict, "
                             "as training's --config.distributed, e.g. '{\"coordinator_address\": \"HOST:PORT\", "
                             "\"num_processes\": 2, \"process_id\": 0}'; each predicts its share, process 0 "
                             "writes the file")


def run(args: argparse.Namespace) -> int:
    from gsj.errors import memory_advice

    with memory_advice("--batch-size"):   # out of memory anyway: eval's own size
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from gsj.errors import require
    from gsj.eval import predict
    from gsj.train import parallel as par

    par.maybe_initialize_distributed(args.distributed, where="--distributed")  # before any JAX work
    main = par.is_main_process()
    say = print if main else (lambda *a, **k: None)
    from gsj.train import workdir as wd
    stored = wd.require_workdir_family(args.workdir, "supervisor")  # a cgn-train / detector workdir: one line
    if stored is not None and args.batch_size:
        from gsj import configlib
        from gsj.train import budget
        budget.check_supervisor_inference(configlib.config_from_json(json.dumps(stored)), args.batch_size)

    if args.split:
        splits = [s.strip() for s in args.split.split(",") if s.strip()]
        require(bool(splits), f"--split {args.split!r}: name at least one split (e.g. val,test)")
    else:
        have = predict.available_splits(args.workdir, args.records_dir)
        # train too: gsj sweep fits its classifier baselines on it (configs/sweep.py fit_split)
        splits = [s for s in ("train", "val", "test") if have is None or s in have]
        if have is not None and "val" not in have:
            say("note: the records have no validation split (re-prep with >= 2 training scenes); predicting "
                f"{' and '.join(splits)} only")
    require(args.out is None or len(splits) == 1, f"--out names one file but --split gives {len(splits)} splits; "
            "pass one --split with --out")
    from gsj import atomic
    outs = [Path(args.out) if args.out else predict.predictions_path(args.workdir, s) for s in splits]
    atomic.check_io_paths([*workdir_inputs(args.workdir), ("--records-dir", args.records_dir)],
                          [("--out", o, "file") for o in outs])
    loaded = predict.load_supervisor(args.workdir, args.checkpoint)
    for split in splits:
        preds, info = predict.predict_split(args.workdir, split, step=args.checkpoint, batch_size=args.batch_size,
                                            records_dir=args.records_dir, progress=not args.no_progress, loaded=loaded)
        out = Path(args.out) if args.out else predict.predictions_path(args.workdir, split)
        if not main:
            continue  # process 0 writes the whole split
        predict.save_predictions(out, preds)
        p = preds["p_overconfident"]
        eligible = preds["est_score"] > np.float32(0.4)  # float32, as the labels compare
        print(f"{split}: {p.shape[0]:,} grasps ({int(eligible.sum()):,} with est_score > 0.4), "
              f"checkpoint {'unknown' if info['step'] is None else info['step']}, "
              f"predicted overconfident (p > 0.5): {int((p > 0.5).sum()):,}")
        print(f"wrote {out}")
    return 0
