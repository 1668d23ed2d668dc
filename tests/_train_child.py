"""`gsj train` in a child process that stops, for good, when it fetches the batch of a given step.

    python tests/_train_child.py MARKER STEP gsj-train-args...

The training iterator's ``next()`` for step STEP (1-based; every earlier step is done, and
so is every checkpoint before it) writes MARKER and then waits for a signal forever, so a
test can SIGKILL the run at exactly that point: it synchronises on the file, not on timing.
"""

import signal
import sys
from pathlib import Path


def main() -> int:
    marker, stop_at, argv = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
    from gsj.cli import main as gsj_main
    from gsj.train import data as tdata

    real = tdata.make_loader

    class Stopping:
        def __init__(self, it):
            self.it, self.n = it, 0

        def __iter__(self):
            return self

        def __next__(self):
            self.n += 1
            if self.n == stop_at:
                marker.write_text(str(stop_at))
                while True:
                    signal.pause()
            return next(self.it)

        def get_state(self):
            return self.it.get_state()

        def set_state(self, s):
            self.it.set_state(s)

    def make_loader(cfg, split, **kw):
        it = real(cfg, split, **kw)
        return Stopping(it) if kw.get("shuffle") else it  # the training stream (evaluation: shuffle=False)

    tdata.make_loader = make_loader
    return gsj_main(argv)


if __name__ == "__main__":
    sys.exit(main())
