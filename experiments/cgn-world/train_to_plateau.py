"""Contact-GraspNet trained on the 200-scene world until validation top-50 good stops rising.

Run (after make_world.sh W):
  .venv/bin/python experiments/cgn-world/train_to_plateau.py --data-root W --workdir RUN \\
      [--every 200] [--patience 2] [--min-gain 0.005] [--max-steps 4000] [--val-first 6] \\
      [--one-process] [--set KEY=VALUE ...]

`gsj cgn-train --config configs/cgn_train.py:quick --config.init=scratch` (clean depth, the
fixed recipe) runs in segments of --every steps: each segment resumes the workdir's orbax
checkpoint with a larger max_steps (max_steps is a resumable key: the segments are the
uninterrupted run, each batch a function of its step), and its exported weights are copied to
RUN/at/STEP/. After each segment the checkpoint is scored on the validation scenes (the first
--val-first of cgn-train's val split; clean depth, both cameras) by benchmarks/_quality.py's
top-50 good; antipodal is scored once on the same views for reference. Training stops when
--patience evaluations in a row have not beaten the best one by --min-gain (the plateau), or at
--max-steps. Choices are made on these validation scenes only; the test scenes are scored once,
afterwards, by benchmarks/cgn_train_quality.py.

--one-process: one cgn-train process to --max-steps instead of one per segment (a process keeps
its views' contact rows cached, data.cache_views, so only its first epoch pays for them; separate
segments each re-pay it). Each export (every --every steps) is copied to RUN/at/.STEP.snap/ as it
appears, and the snapshots are scored after the process ends: the same curve and rule, applied to
the finished run (it does not stop the run early). A run stopped by hand after an export is
scored by rerunning with that export's step as --max-steps (every wanted snapshot then exists, so
nothing is trained again).

Stopping the script (Ctrl-C, or SIGTERM: `kill PID`) stops its training process with it, in one
line. Rerunning resumes: finished segments and evaluations are kept (RUN/at/STEP/val.json). Writes
RUN/curve.json (step, wall seconds of the segment, validation figures; the plateau step and the
best step) and RUN/curve.png, and prints a line per evaluation.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_REPO = _HERE.parents[1]
sys.path[:0] = [str(_REPO / "benchmarks"), str(_REPO)]

from _quality import quality  # noqa: E402
from cgn_train_quality import estimators, held_out  # noqa: E402  (the benchmark's split and estimators)

from gsj import atomic  # noqa: E402
from gsj.errors import GsjError  # noqa: E402

PRESET = "configs/cgn_train.py:quick"
POLL_S = 5.0   # --one-process: how often the run's cgn.json is read (exports are minutes apart)


def score(est, root, scenes) -> dict:
    rows = quality({"e": est}, root, scenes, depths=("clean",), out=None)
    out = {cam: round(r["top50_good"], 4) for (_, cam, _), r in rows.items()}
    out["mean"] = round(sum(out.values()) / len(out), 4)
    out["ap"] = round(sum(r["ap"] for r in rows.values()) / len(rows), 2)
    return out


def plot(curve: list, antipodal: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.6))
    steps = [c["step"] for c in curve]
    for cam, style in (("kinect", "o-"), ("realsense", "s-")):
        ax.plot(steps, [c["val"][cam] for c in curve], style, label=f"trained CGN, {cam}")
        ax.axhline(antipodal[cam], ls="--", lw=1, color="C0" if cam == "kinect" else "C1",
                   label=f"antipodal, {cam}")
    ax.set_xlabel("training step (batch 2)")
    ax.set_ylabel("validation top-50 good (clean depth)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--every", type=int, default=200)
    ap.add_argument("--patience", type=int, default=2)
    ap.add_argument("--min-gain", type=float, default=0.005)
    ap.add_argument("--max-steps", type=int, default=4000)
    ap.add_argument("--val-first", type=int, default=6)
    ap.add_argument("--one-process", action="store_true",
                    help="one cgn-train process to --max-steps; its exports scored afterwards")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                    help="another cgn-train config value (--config.KEY=VALUE), e.g. data.depth=mixed")
    args = ap.parse_args(argv)
    try:
        return run_to_plateau(args)
    except GsjError as e:
        print(f"train_to_plateau: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a full disk or a permission error while copying, writing or reading: one line
        where = e.filename or args.workdir
        print(f"train_to_plateau: {where}: {e.strerror or e} (free space or fix the "
              f"permissions, then rerun the same command to resume from the last checkpoint)", file=sys.stderr)
        return 1


def train_cmd(run: Path, root: Path, step: int, every: int, sets) -> list:
    return [str(_REPO / ".venv" / "bin" / "gsj"), "cgn-train", "--config", PRESET, "--workdir", str(run),
            f"--config.data.data_root={root}", "--config.init=scratch", f"--config.max_steps={step}",
            f"--config.checkpoint_every_steps={every}", "--config.progress=false",
            *[f"--config.{s}" for s in sets]]


def copy_export(run: Path, dest: Path) -> Path:
    """dest (replaced): a copy of the run's current export, weights/ + cgn.json."""
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir()
    shutil.copytree(run / "weights", dest / "weights")
    shutil.copy2(run / "cgn.json", dest / "cgn.json")
    return dest


def snapshot_name(step: int) -> str:
    return f".{step}.snap"


def train_one_process(args, root: Path, run: Path) -> int:
    """One cgn-train process to args.max_steps; each export copied to RUN/at/.STEP.snap/ as it
    appears (weights/ is written before cgn.json, each atomically: a cgn.json at STEP means the
    weights beside it are STEP's, and the next export is --every steps away)."""
    wanted = list(range(args.every, args.max_steps + 1, args.every))
    have = lambda s: (run / "at" / str(s) / "val.json").is_file() or (run / "at" / snapshot_name(s)).is_dir()
    if all(have(s) for s in wanted):
        return 0
    proc = subprocess.Popen(train_cmd(run, root, args.max_steps, args.every, args.sets), cwd=_REPO)
    last_t = time.time()

    def poll():
        nonlocal last_t
        meta = run / "cgn.json"
        try:
            step = int(json.loads(meta.read_text()).get("step", -1))
        except (OSError, ValueError):
            return
        if step not in wanted or have(step):
            return
        tmp = copy_export(run, run / "at" / f".{step}.copying")
        now = time.time()
        atomic.write_json(tmp / "seconds.json", dict(train_s=round(now - last_t, 1)))
        last_t = now
        os.replace(tmp, run / "at" / snapshot_name(step))
        print(f"step {step}: export kept for scoring", flush=True)

    try:
        while proc.poll() is None:
            poll()
            time.sleep(POLL_S)
    finally:
        # stopped by hand (Ctrl-C, or SIGTERM via exit_on_sigterm): stop the training process with us,
        # else it trains on and writes the workdir unseen (session 25's 3,600-step stop ran on to 4,800)
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    poll()
    if proc.returncode != 0:
        print(f"train_to_plateau: cgn-train failed (exit {proc.returncode})", file=sys.stderr)
    return proc.returncode


def run_to_plateau(args) -> int:
    root, run = Path(args.data_root), Path(args.workdir)
    scenes = held_out(root, "val")[:args.val_first]
    print(f"validation scenes {scenes} (clean depth, kinect + realsense)", flush=True)
    (run / "at").mkdir(parents=True, exist_ok=True)
    ref = run / "at" / "antipodal_val.json"
    if not ref.is_file():
        atomic.write_json(ref, score(estimators({}, imported=False, antipodal=True)[0]["antipodal"], root, scenes))
    antipodal = json.loads(ref.read_text())
    print(f"antipodal: {antipodal}", flush=True)

    if args.one_process:
        rc = train_one_process(args, root, run)
        if rc != 0:
            return rc
    curve, best, since_best, step, fired_at = [], None, 0, 0, None
    while step < args.max_steps and (args.one_process or since_best < args.patience):
        step = min(step + args.every, args.max_steps)
        at = run / "at" / str(step)
        snap = run / "at" / snapshot_name(step)
        if not (at / "val.json").is_file() and args.one_process:
            if not snap.is_dir():
                print(f"train_to_plateau: no export of step {step} in {run / 'at'} (the run's exports are every "
                      f"--every steps: rerun with the --every it was trained with)", file=sys.stderr)
                return 2
            tmp = snap
            seconds = json.loads((snap / "seconds.json").read_text())["train_s"]
        elif not (at / "val.json").is_file():
            t0 = time.time()
            r = subprocess.run(train_cmd(run, root, step, args.every, args.sets), cwd=_REPO)
            if r.returncode != 0:
                print(f"train_to_plateau: cgn-train failed at step {step} (exit {r.returncode})", file=sys.stderr)
                return r.returncode
            seconds = time.time() - t0
            tmp = copy_export(run, run / "at" / f".{step}.tmp")
        if not (at / "val.json").is_file():
            t1 = time.time()
            val = score(estimators({"trained": tmp}, imported=False, antipodal=False)[0]["trained"], root, scenes)
            atomic.write_json(tmp / "val.json", dict(step=step, train_s=round(seconds, 1),
                                                     val_s=round(time.time() - t1, 1), val=val))
            shutil.rmtree(at, ignore_errors=True)
            os.replace(tmp, at)
        rec = json.loads((at / "val.json").read_text())
        curve.append(rec)
        if best is None or rec["val"]["mean"] >= best["val"]["mean"] + args.min_gain:
            best, since_best = rec, 0
        else:
            since_best += 1
        if fired_at is None and since_best >= args.patience:
            fired_at = step
        print(f"step {step}: validation top-50 good {rec['val']} (segment {rec['train_s']:.0f} s); "
              f"best step {best['step']}", flush=True)
    plateau = fired_at is not None
    atomic.write_json(run / "curve.json", dict(
        validation_scenes=scenes, antipodal=antipodal, curve=curve, best_step=best["step"], plateau=plateau,
        stopped_at=step, rule_fired_at=fired_at, one_process=args.one_process, rule=dict(every=args.every, patience=args.patience, min_gain=args.min_gain,
                                   max_steps=args.max_steps), sets=args.sets))
    plot(curve, antipodal, run / "curve.png")
    print(f"{'plateau' if plateau else 'max steps'} at step {fired_at or step}; best validation step {best['step']} "
          f"({best['val']}) -> {run / 'curve.json'}", flush=True)
    return 0


class Stopped(BaseException):
    """Raised by the SIGTERM handler: unwinds like Ctrl-C, so the finally-clauses stop the training process."""


def exit_on_sigterm() -> None:
    """SIGTERM (kill PID) ends this script as Ctrl-C does: cleanly, its training process stopped with it."""
    def stop(signum, frame):
        raise Stopped()
    signal.signal(signal.SIGTERM, stop)


def cli(argv=None) -> int:
    """main() as the command line runs it: Ctrl-C and SIGTERM end it in one line, after the finally-clauses
    have stopped the training process."""
    exit_on_sigterm()
    try:
        return main(argv)
    except (KeyboardInterrupt, Stopped) as e:
        how, code = ("stopped by SIGTERM", 143) if isinstance(e, Stopped) else ("interrupted", 130)
        print(f"train_to_plateau: {how}; the training process was stopped too (rerun the same command to "
              f"resume from its last checkpoint)", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(cli())
