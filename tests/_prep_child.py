"""`gsj prep` in a child process that stops itself (SIGSTOP) right after its N-th view cache.

    python tests/_prep_child.py N gsj-prep-args...

Every ``atomic.save_npz`` of a view cache (``<out>/cache/<camera>/*.npz``) runs under one lock;
the N-th, once renamed into place, SIGSTOPs the whole process while holding that lock, so
exactly N views are cached and no other cache write is half done. A test waits for the stop
(``waitpid(WUNTRACED)``) and then SIGKILLs: it synchronises on the stop, not on timing.

The hook lives in this process, so the child must run Beam's DirectRunner in this process
(``--config.beam.direct_running_mode=multi_threading`` or ``in_memory``): the workers of
``multi_processing`` are fresh interpreters this patch does not reach. Beam settings are not
part of the dataset fingerprint, so a resume with the default runner accepts the output.
"""

import os
import signal
import sys
import threading


def main() -> int:
    stop_after, argv = int(sys.argv[1]), sys.argv[2:]
    from gsj import atomic
    from gsj.cli import main as gsj_main

    real, lock, count = atomic.save_npz, threading.Lock(), [0]

    def save_npz(path, **arrays):
        if os.path.basename(os.path.dirname(os.path.dirname(os.fspath(path)))) != "cache":
            return real(path, **arrays)
        with lock:
            real(path, **arrays)
            count[0] += 1
            if count[0] == stop_after:
                os.kill(os.getpid(), signal.SIGSTOP)  # stops every thread; the test SIGKILLs us here
                while True:  # continued instead of killed: never write another cache
                    signal.pause()

    atomic.save_npz = save_npz
    return gsj_main(argv)


if __name__ == "__main__":
    sys.exit(main())
