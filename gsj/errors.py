"""Expected failures and their one-line messages.

``GsjError`` is bad input or state, raised by the library with its message. The CLI's one error
boundary (``gsj.cli.main``) prints ``gsj <command>: error: <message>`` and exits with status 2
for it and for the other expected failures, whose message ``failure_message`` writes: an
``OSError`` (full or read-only disk, permission denied, a missing path: the path and what to
do), running out of memory, and a truncated or corrupt archive that a reader did not name.
Anything else is a bug and keeps its traceback.

Counts the machine cannot hold are refused before anything is allocated: ``require_memory``
compares a command's estimate with ``available_memory_bytes()``; ``memory_advice(knobs)`` names
the command's own sizes when memory runs out anyway (the boundary's ``MEMORY_ADVICE`` is generic).
"""

from __future__ import annotations

import contextlib
import errno
import os
import zipfile


class GsjError(Exception):
    """Bad input or state: say what is wrong, in which file or key, and what to do.

    The CLI prints ``gsj <command>: error: <message>`` and exits with status 2.
    """


def require(condition: bool, message: str) -> None:
    """Raises GsjError(message) unless condition holds."""
    if not condition:
        raise GsjError(message)


# errno -> what to do (the strerror says what happened).
_OS_ADVICE = {
    errno.ENOSPC: "free space on that disk or write somewhere else",
    errno.EDQUOT: "free space within your quota or write somewhere else",
    errno.EROFS: "that file system is mounted read-only; write somewhere else",
    errno.EACCES: "choose a path you may read/write, or change its permissions",
    errno.EPERM: "choose a path you may read/write, or change its permissions",
    errno.ENOENT: "check the path",
    errno.EEXIST: "remove it or choose another path",
    errno.EISDIR: "it is a directory; give a file path",
    errno.ENOTDIR: "a part of the path is a file, not a directory; check the path",
    errno.ENAMETOOLONG: "use a shorter path",
    errno.EMFILE: "too many open files; raise the limit (ulimit -n)",
    errno.EIO: "the device reported an I/O error; check the disk",
}


def os_error_message(e: OSError, outputs: tuple[str, ...] = ()) -> str:
    """One line for an OSError: the path (or, if the error has none, the outputs being written),
    what happened, and what to do."""
    what = e.strerror or str(e) or type(e).__name__
    if e.filename is not None:
        where = str(e.filename) + (f" -> {e.filename2}" if e.filename2 is not None else "")
    elif outputs:
        where = "writing " + ", ".join(outputs)
    else:
        where = "a file operation"
    advice = _OS_ADVICE.get(e.errno)
    return f"{where}: {what[:1].lower() + what[1:]}" + (f"; {advice}" if advice else "")


def os_error_in_text(text: str, path=None) -> OSError | None:
    """The OSError whose strerror (e.g. "No space left on device") a library's RuntimeError text
    quotes (ArrayRecord's writer, Beam's remote errors), or None."""
    for code in _OS_ADVICE:
        if os.strerror(code) in text:
            return OSError(code, os.strerror(code), None if path is None else str(path))
    return None


# Generic: the boundary does not know which sizes the command has (a command that does names its
# own knobs with ``memory_message``).
MEMORY_ADVICE = ("out of memory; ask the command for less (its sizes and counts: see its --help and config keys), "
                 "or run on a machine with more memory")


def memory_message(knobs: str) -> str:
    """The out-of-memory line of a command whose sizes are ``knobs`` (e.g. "--config.batch_size")."""
    return f"out of memory; lower {knobs}, or run on a machine with more memory"


@contextlib.contextmanager
def memory_advice(knobs: str):
    """Turns running out of memory inside the block into GsjError(memory_message(knobs)): the
    command's own sizes, where the boundary could only say something generic."""
    try:
        yield
    except GsjError:
        raise
    except Exception as e:
        if is_memory_error(e):
            raise GsjError(memory_message(knobs)) from e
        raise


def is_memory_error(e: BaseException) -> bool:
    """A host MemoryError or an accelerator's exhausted allocator (XLA RESOURCE_EXHAUSTED)."""
    return isinstance(e, MemoryError) or _is_device_oom(e)


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_available() -> int | None:
    # cgroup v2 (memory.max / memory.current), else v1 (limit / usage): a container's own limit.
    for limit, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                         ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            with open(limit) as f:
                text = f.read().strip()
            if text == "max":
                return None
            with open(usage) as f:
                used = int(f.read().strip())
            lim = int(text)
            return max(lim - used, 0) if lim < 1 << 60 else None
        except (OSError, ValueError):
            continue
    return None


def available_memory_bytes() -> int | None:
    """Bytes of memory this process can still take: /proc/meminfo's MemAvailable, within a cgroup's
    limit; else free physical pages (os.sysconf); None where the system does not say."""
    found = [v for v in (_meminfo_available(), _cgroup_available()) if v is not None]
    if not found:
        try:
            found = [os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")]
        except (ValueError, OSError, AttributeError):
            return None
    return min(found)


def format_bytes(n: float) -> str:
    """1.5 GB, 230 MB, 12 kB (decimal units)."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def require_memory(nbytes: float, what: str, advice: str, available: int | None = None) -> None:
    """GsjError, before anything is allocated, when ``what`` (e.g. "--config.data.num_points=100000000: a
    training step") needs an estimated ``nbytes`` and the machine has less available.

    advice: what to lower. available: bytes available (default ``available_memory_bytes()``); no
    check where that is unknown.
    """
    avail = available_memory_bytes() if available is None else int(available)
    if avail is not None and nbytes > avail:
        raise GsjError(f"{what} needs about {format_bytes(nbytes)}, more than the {format_bytes(avail)} of memory "
                       f"available; {advice}")


def _is_device_oom(e: BaseException) -> bool:
    # JAX / XLA report an exhausted allocator as XlaRuntimeError("RESOURCE_EXHAUSTED: ...").
    return type(e).__name__ in ("XlaRuntimeError", "JaxRuntimeError") and "RESOURCE_EXHAUSTED" in str(e)


def failure_message(e: BaseException, outputs: tuple[str, ...] = ()) -> str | None:
    """The one-line message of an expected failure, or None for a bug (keep the traceback).

    outputs: the paths the command writes (named when an OSError carries no path of its own).
    """
    if isinstance(e, GsjError):
        return str(e)
    if isinstance(e, OSError):
        return os_error_message(e, outputs)
    if isinstance(e, MemoryError) or _is_device_oom(e):
        return MEMORY_ADVICE
    if isinstance(e, (zipfile.BadZipFile, EOFError)):
        return (f"an input file is truncated or not the archive it should be ({type(e).__name__}: {e}); "
                "rewrite it with the gsj command that made it")
    return None
