"""Expected failures and their one-line messages.

``GsjError`` is bad input or state, raised by the library with its message. The CLI's one error
boundary (``gsj.cli.main``) prints ``gsj <command>: error: <message>`` and exits with status 2
for it and for the other expected failures, whose message ``failure_message`` writes: an
``OSError`` (full or read-only disk, permission denied, a missing path: the path and what to
do), running out of memory, and a truncated or corrupt archive that a reader did not name.
Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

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


MEMORY_ADVICE = ("out of memory; lower the batch size (--config.batch_size=N), the crop size or the number "
                 "of workers, or run on a machine with more memory")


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
