"""Checks of a command's settings made before anything is allocated or written (``gsj world``,
``gsj world-labels``, the estimators): the config is of the right kind, and every count is
bounded by what this machine can hold.

* ``require_config_keys``: a config given to the wrong command (a supervisor config as the
  estimator's) lacks the keys the command reads; one line naming the config and a missing key,
  instead of a KeyError deep inside.
* ``require_memory``: a unit of work's memory, estimated from the settings, against the memory
  available now (``gsj.errors.available_memory_bytes``: /proc/meminfo's MemAvailable, or the
  cgroup limit less its usage where that is lower; the training commands use the same); the message names the key whose value makes it too
  large (``culprit``: the key whose shipped default shrinks the estimate most).
* ``require_at_most``: a documented maximum, for a count that costs time rather than memory.
"""

from __future__ import annotations

from typing import Callable, Mapping

from gsj.errors import GsjError, available_memory_bytes, format_bytes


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
