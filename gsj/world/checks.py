"""Checks of a command's settings made before anything is allocated or written (``gsj world``,
``gsj world-labels``, the estimators): the config is of the right kind, and every count is
bounded by what this machine can hold.

* ``require_config_keys``: a config given to the wrong command (a supervisor config as the
  estimator's) lacks the keys the command reads; one line naming the config and a missing key,
  instead of a KeyError deep inside.
* ``require_memory``: a unit of work's memory, estimated from the settings, against the memory
  available now (``available_memory_bytes``: /proc/meminfo's MemAvailable, or the cgroup limit
  less its usage where that is lower); the message names the key whose value makes it too
  large (``culprit``: the key whose shipped default shrinks the estimate most).
* ``require_at_most``: a documented maximum, for a count that costs time rather than memory.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Mapping

from gsj.errors import GsjError


def available_memory_bytes() -> int | None:
    """Bytes of memory a new allocation may take now: MemAvailable, capped by a cgroup limit
    (v2 memory.max, v1 memory.limit_in_bytes) less its usage; None where neither can be read."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        avail = None
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_file).read_text().strip()
            if limit == "max":
                continue
            left = int(limit) - int(Path(usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
        if 0 < left < (1 << 60) and (avail is None or left < avail):
            avail = left
    return avail


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:,.1f} {unit}"
    return f"{int(n)} B"


def _has(cfg, dotted: str) -> bool:
    node = cfg
    for part in dotted.split("."):
        if not hasattr(node, "keys") or part not in node.keys():
            return False
        node = node[part]
    return True


def require_config_keys(cfg, keys, source: str, kind: str, fix: str) -> None:
    """GsjError unless ``cfg`` holds every (dotted) key of ``keys``, the keys a config for
    ``kind`` (e.g. "gsj world") always has: a config made for another command lacks them."""
    keys = list(keys)
    missing = [k for k in keys if not _has(cfg, k)]
    if missing:
        have = ", ".join(sorted(cfg.keys())[:8]) if hasattr(cfg, "keys") else type(cfg).__name__
        raise GsjError(f"{source}: not a config for {kind}: it lacks {len(missing)} of the {len(keys)} keys "
                       f"one has (first: {missing[0]}; it has: {have or 'no keys'}); {fix}")


def culprit(estimate: Callable[[Mapping], float], values: Mapping, defaults: Mapping) -> str:
    """The key of ``values`` whose default value (``defaults``) lowers ``estimate`` the most."""
    best, best_need = next(iter(values)), estimate(values)
    for k in values:
        if k not in defaults or values[k] == defaults[k]:
            continue
        need = estimate({**values, k: defaults[k]})
        if need < best_need:
            best, best_need = k, need
    return best


def require_memory(need_bytes: float, key: str, value, what: str, fix: str) -> None:
    """GsjError naming ``key=value`` when ``need_bytes`` exceed the memory available now."""
    avail = available_memory_bytes()
    if avail is None or need_bytes <= avail:
        return
    raise GsjError(f"config key {key}={value!r}: {what} would need about {format_bytes(need_bytes)} of memory, "
                   f"more than the {format_bytes(avail)} this machine has available; {fix}")


def require_at_most(value, limit, key: str, why: str) -> None:
    """GsjError naming ``key=value`` when value > limit (a documented maximum)."""
    if value > limit:
        raise GsjError(f"config key {key}={value!r}: at most {limit:,} ({why})")
