"""Write files and directories so that an interrupted run never leaves half a file.

Everything is written under a temporary name in the same directory, then renamed (rename is
atomic on POSIX within one filesystem).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from gsj.errors import GsjError


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path next to ``path``; renames it onto ``path`` on success.

    Works for files and directories. On an exception the temporary is removed and ``path``
    is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    _remove(tmp)
    try:
        yield tmp
        if path.is_dir() and tmp.is_dir():
            # Directories cannot be renamed over non-empty ones: swap via a second name.
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.rename(path, old)
            os.rename(tmp, path)
            _remove(old)
        else:
            os.replace(tmp, path)
    finally:
        _remove(tmp)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    elif p.exists() or p.is_symlink():
        p.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically (fsync before rename)."""
    try:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
    except OSError as e:
        if e.filename is not None:
            raise
        # write/flush/close errors (a full disk) carry no path: name the file being written
        raise OSError(e.errno, e.strerror, str(path)) from e


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """np.save, atomically, never with pickle."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    write_bytes(path, buf.getvalue())


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """np.savez_compressed, atomically; object arrays are refused (they would need pickle)."""
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise TypeError(f"save_npz: array {k!r} has dtype object, which needs pickle")
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    write_bytes(path, buf.getvalue())


# ----------------------------------------------------------------------------- leftovers of killed runs

def _stale_pattern(name: str):
    import re
    # atomic_path's .NAME.tmp-PID / .NAME.old-PID, temp_dir_beside's .NAME.tmp-PID-XXXXXXXX
    return re.compile(rf"^\.{re.escape(name)}\.(?:tmp|old)-(\d+)(?:-[A-Za-z0-9_]+)?$")


def _process_start_time(pid: int) -> float | None:
    """Wall-clock start time of process pid (Linux /proc), None when unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
        ticks = int(stat[stat.rindex(")") + 2:].split()[19])  # field 22, starttime
        return boot + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _owner_alive(pid: int, written: float) -> bool:
    """Whether the process that named a temporary after itself may still be writing it.

    pid gone: no. pid alive but started after the temporary was last written: a reused pid, no.
    """
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's live process
    except (OverflowError, ValueError, OSError):
        return False
    started = _process_start_time(pid)
    return not (started is not None and started > written + 2.0)


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Removes the temporaries a killed run left beside ``path`` (``.NAME.tmp-PID...``, ``.NAME.old-PID``)
    whose process is gone; a live writer's temporaries are kept. Returns the removed paths."""
    path = Path(path)
    pattern = _stale_pattern(path.name)
    removed = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return removed
    for entry in entries:
        m = pattern.match(entry.name)
        if not m:
            continue
        try:
            written = entry.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        if not _owner_alive(int(m.group(1)), written):
            _remove(Path(entry.path))
            removed.append(Path(entry.path))
    return removed


def temp_dir_beside(path: str | os.PathLike) -> Path:
    """A fresh temporary directory in the same parent as ``path`` (same filesystem).

    Named ``.NAME.tmp-PID-XXXXXXXX``; the temporaries of killed runs of the same ``path`` are
    removed first (``remove_stale_temporaries``), so a rerun cleans up after a kill.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    return Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=path.parent))


# ----------------------------------------------------------------------------- outputs vs inputs

def _resolved(p) -> Path:
    return Path(os.path.abspath(Path(p).expanduser())).resolve()


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inside(inner: Path, outer: Path) -> bool:
    return outer in inner.parents


def check_io_paths(inputs, outputs) -> None:
    """Refuses (GsjError) outputs that overlap the inputs or each other, before anything is written.

    inputs: (label, path) pairs, a label like ``--grasps``; a path that is a directory stands for
    everything under it; None paths are skipped. outputs: (label, path, kind) triples, kind
    'file' or 'dir' (a folder the command writes whole). Refused: an output that is an input
    (same resolved path, symlink or hard link), a folder output that contains an input, an
    output inside an input folder, two outputs on the same path or one inside another's
    folder, and a file output that is an existing directory.
    """
    ins = [(label, Path(p), _resolved(p)) for label, p in inputs if p is not None and str(p) != ""]
    outs = [(label, Path(p), _resolved(p), kind) for label, p, kind in outputs if p is not None and str(p) != ""]
    for i, (lo, po, ro, kind) in enumerate(outs):
        if kind == "file" and ro.is_dir():
            raise GsjError(f"{lo} {po} is an existing directory: give a file path")
        for li, pi, ri in ins:
            if ro == ri or _same_file(ro, ri):
                raise GsjError(f"{lo} {po} is the input {li} {pi}: writing it would overwrite the input; "
                               f"give {lo} a new path")
            if kind == "dir" and _inside(ri, ro):
                raise GsjError(f"{lo} {po} contains the input {li} {pi}: the folder is written whole and would "
                               f"replace it; give {lo} a new folder")
            if ri.is_dir() and _inside(ro, ri):
                raise GsjError(f"{lo} {po} is inside the input folder {li} {pi}: write outside what is read; "
                               f"give {lo} another path")
        for lo2, po2, ro2, kind2 in outs[i + 1:]:
            if ro == ro2 or _same_file(ro, ro2):
                raise GsjError(f"{lo} {po} and {lo2} {po2} are the same path: one output would overwrite the "
                               "other; give them different paths")
            for (la, pa, ra, ka), (lb, pb, rb) in (((lo, po, ro, kind), (lo2, po2, ro2)),
                                                   ((lo2, po2, ro2, kind2), (lo, po, ro))):
                if ka == "dir" and _inside(rb, ra):
                    raise GsjError(f"{lb} {pb} is inside the output folder {la} {pa}: one output would replace "
                                   "the other; give them separate paths")


# ----------------------------------------------------------------------------- folders written whole

#: key of a folder's marker JSON listing every file the command wrote there: {relative path: sha256}
MANIFEST_KEY = "written"


def _sha256(path: Path) -> str:
    import hashlib
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def folder_manifest(folder: str | os.PathLike, *, exclude: tuple[str, ...] = ()) -> dict[str, str]:
    """{relative posix path: sha256} of every file under folder (except ``exclude``), for a marker's
    ``MANIFEST_KEY``: what a later run may replace as its own."""
    folder = Path(folder)
    out = {}
    for dirpath, _, filenames in os.walk(folder):
        for name in filenames:
            p = Path(dirpath) / name
            rel = p.relative_to(folder).as_posix()
            if rel not in exclude:
                out[rel] = _sha256(p)
    return dict(sorted(out.items()))


def check_replaceable_dir(path: str | os.PathLike, marker: str, *, what: str, command: str, known=None) -> None:
    """GsjError unless ``path`` may be replaced whole: absent, an empty folder, or a folder every file
    of which is one ``command`` wrote there.

    The folder's ``marker`` JSON lists what was written (``MANIFEST_KEY``: names and sha256); a
    file not listed, or changed since, is the user's and is named in the refusal. A marker of an
    older version without that list falls back to ``known(relative_path) -> bool``, the names
    the command writes (refused when not given).
    """
    import json

    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    hint = f"move it away or choose another {what}"
    if path.is_symlink() or not path.is_dir():
        raise GsjError(f"{what} {path} exists and is not a folder written by {command}; {hint}")
    if not any(path.iterdir()):
        return
    mpath = path / marker
    if not mpath.is_file():
        raise GsjError(f"{what} {path} exists and was not written by {command} (no {marker} inside); {hint}")
    try:
        written = json.loads(mpath.read_text()).get(MANIFEST_KEY)
    except (OSError, ValueError, AttributeError):
        written = None
    if not isinstance(written, dict):
        written = None
        if known is None:
            raise GsjError(f"{what} {path}: its {marker} lists no files ({MANIFEST_KEY!r}), so which files "
                           f"{command} wrote there is unknown; {hint}")
    foreign, changed = [], []
    for dirpath, dirnames, filenames in os.walk(path):
        d = Path(dirpath)
        if not dirnames and not filenames and d != path:
            foreign.append(d.relative_to(path).as_posix() + "/")
        for name in dirnames:
            if (d / name).is_symlink():
                foreign.append((d / name).relative_to(path).as_posix())
        for name in filenames:
            p = d / name
            rel = p.relative_to(path).as_posix()
            if rel == marker:
                continue
            if p.is_symlink():
                foreign.append(rel)
            elif written is None:
                if not known(rel):
                    foreign.append(rel)
            elif rel not in written:
                foreign.append(rel)
            elif _sha256(p) != written[rel]:
                changed.append(rel)
    if foreign:
        raise GsjError(f"{what} {path} holds {path / sorted(foreign)[0]}, which {command} did not write"
                       f"{f' (and {len(foreign) - 1} more)' if len(foreign) > 1 else ''}: replacing the folder "
                       f"would delete it; {hint}")
    if changed:
        raise GsjError(f"{what} {path}: {path / sorted(changed)[0]} was changed after {command} wrote it"
                       f"{f' (and {len(changed) - 1} more)' if len(changed) > 1 else ''}: replacing the folder "
                       f"would lose the change; {hint}")
