"""`gsj g6d-train` in a child process on the box source (tests/_g6d_box.py) that stops for good.

    python tests/_g6d_train_child.py MARKER STEP gsj-g6d-train-args...

Fetching the batch of 0-based step STEP writes MARKER and then waits for a signal forever, so a
test can SIGKILL the run at exactly that point (it synchronises on the file, not on timing).
"""

import signal
import sys
from pathlib import Path


def main() -> int:
    marker, stop_at, argv = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
    from _g6d_box import BoxSource
    from gsj.cli import main as gsj_main
    from gsj.train import graspnet6dof as T

    T.world_sources = lambda cfg, log=print: (BoxSource(cfg), None)
    real = T.step_batch

    def step_batch(source, step, *a, **kw):
        if step == stop_at:
            marker.write_text(str(stop_at))
            while True:
                signal.pause()
        return real(source, step, *a, **kw)

    T.step_batch = step_batch
    return gsj_main(argv)


if __name__ == "__main__":
    sys.exit(main())
