"""Kill points for the tests of resume (a kill at a known point, not a timing window).

A test sets an environment variable ``NAME=N`` in the process it runs; that process SIGKILLs
itself at its N-th ``kill_after(NAME)`` call. Unset (every user run), a call does nothing.
"""

from __future__ import annotations

import os
import signal

_counts: dict[str, int] = {}


def kill_after(env_var: str) -> None:
    n = os.environ.get(env_var)
    if n is None:
        return
    _counts[env_var] = _counts.get(env_var, 0) + 1
    if _counts[env_var] >= int(n):
        os.kill(os.getpid(), signal.SIGKILL)
