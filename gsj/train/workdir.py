"""A training workdir's config: which command's run it holds, whether it made progress, one policy.

Every trainer (``gsj train``, ``gsj cgn-train``, ``gsj detector-train``) claims its workdir with
``claim``, the one policy for all three:

- a workdir with a finished checkpoint (a numbered step folder under ``checkpoints/``) made
  progress: its ``config.json`` must be of the same family and agree on every key outside
  the trainer's resumable keys, else the run is refused (one line naming the keys); a
  checkpoint without ``config.json`` is refused too (nothing says what it was trained with);
- a workdir without one never made progress (a run that failed before its first checkpoint:
  out of memory, a NaN loss, bad data): a rerun replaces its ``config.json`` and says so, so a
  failed run never blocks the corrected command;
- a workdir holding another command's run (``config.json`` of another family) is refused
  whether or not it made progress.

``config_family`` / ``require_family`` tell the three config families apart by the keys only one
of them has, so a supervisor config given to ``gsj cgn-train`` (or a cgn-train workdir given to
``gsj eval``) is one line naming what was expected, not a KeyError.
"""

from __future__ import annotations

import json
from pathlib import Path

from gsj import configlib
from gsj.atomic import write_text
from gsj.errors import GsjError

# family -> (the command that trains it, a shipped config of it, keys only that family has)
FAMILIES = {
    "supervisor": ("gsj train", "configs/supervisor.py:kinect", ("model.mode", "data.tau_score", "data.crop_size")),
    "cgn": ("gsj cgn-train", "configs/cgn_train.py:quick", ("init", "model.centers", "data.data_root")),
    "detector": ("gsj detector-train", "configs/detector.py:1s3r", ("anchors", "targets", "data.input_mode")),
    "graspnet6dof": ("gsj g6d-train", "configs/graspnet6dof_train.py:quick",
                     ("network", "model.latent_size", "data.grasps_per_object")),
}
# Keys a family gained after workdirs were written, with the value that reproduces the runs before
# them: a stored config without such a key compares as that value (those workdirs still resume).
ADDED_KEYS = {"cgn": {"data.mirror": 0.0, "data.roll_deg": 0.0, "model.hypotheses": 1, "loss.coverage": 0.0},
              "graspnet6dof": {"init_from": "", "data.sampler_vae": "", "data.sampler_fraction": 0.0,
                               "data.sampler_width_margin_m": 0.01, "model.frame": "object"}}
_WHAT = {"supervisor": "a supervisor config", "cgn": "a Contact-GraspNet training config",
         "detector": "a rectangle-detector config", "graspnet6dof": "a 6-DOF GraspNet training config"}


def _flat(d, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _as_dict(cfg) -> dict:
    if hasattr(cfg, "to_dict"):
        return json.loads(configlib.config_to_json(cfg))
    return dict(cfg)


def _has(d: dict, key: str) -> bool:
    node = d
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def config_family(cfg) -> str | None:
    """'supervisor', 'cgn', 'detector' or 'graspnet6dof': the family whose marker keys ``cfg`` (ConfigDict or dict) has; None."""
    d = _as_dict(cfg)
    found = [f for f, (_, _, keys) in FAMILIES.items() if all(_has(d, k) for k in keys)]
    return found[0] if len(found) == 1 else None


def require_family(cfg, family: str, where: str = "the config given") -> None:
    """GsjError unless ``cfg`` is of ``family``: names the family it is, or the keys it lacks."""
    command, example, keys = FAMILIES[family]
    d = _as_dict(cfg)
    if all(_has(d, k) for k in keys):
        return
    other = config_family(d)
    if other is not None:
        raise GsjError(f"{where} is {_WHAT[other]} (for {FAMILIES[other][0]}), not {_WHAT[family]}; "
                       f"{command} needs e.g. --config {example}")
    missing = [k for k in keys if not _has(d, k)]
    raise GsjError(f"{where} is not {_WHAT[family]} (it has no key {', '.join(missing)}); "
                   f"{command} needs e.g. --config {example}")


def require_workdir_family(workdir, family: str) -> dict | None:
    """``workdir/config.json`` (a dict, None if absent), GsjError unless it is of ``family``: a
    cgn-train or detector workdir given to ``gsj eval`` is one line, not a KeyError."""
    path = Path(workdir) / "config.json"
    if not path.is_file():
        return None
    old = stored_config(workdir)
    found = config_family(old) if isinstance(old, dict) else None
    if found != family:
        made_by = f"a {FAMILIES[found][0]} workdir" if found else f"not a {FAMILIES[family][0]} workdir"
        raise GsjError(f"{workdir} is {made_by} ({path} is not {_WHAT[family]}); give the --workdir of a "
                       f"`{FAMILIES[family][0]}` run")
    return old


def finished_steps(workdir, subdir: str = "checkpoints") -> list[int]:
    """The finished checkpoint steps under ``workdir/subdir`` (orbax names a step's folder by its
    number only once it is complete; an unfinished save has a temporary name)."""
    d = Path(workdir) / subdir
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def made_progress(workdir, subdir: str = "checkpoints") -> bool:
    """Whether ``workdir`` holds a finished checkpoint (a run there got somewhere)."""
    return bool(finished_steps(workdir, subdir))


def stored_config(workdir) -> dict | None:
    """``workdir/config.json`` as a dict; None if absent; GsjError if unreadable."""
    path = Path(workdir) / "config.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise GsjError(f"{path}: unreadable ({e}); use a new --workdir") from e


def check(workdir, cfg, family: str, resumable=()) -> str:
    """What ``claim`` will do with ``workdir`` for a run of ``cfg``: 'fresh', 'replace' (a run that
    never made progress) or 'resume' (same config); GsjError for a workdir it must not use.

    resumable: keys that may differ from the stored run's (a dict-valued key covers its sub-keys).
    """
    workdir = Path(workdir)
    if workdir.exists() and not workdir.is_dir():
        raise GsjError(f"--workdir {workdir} is a file, not a directory; pass a directory")
    old = stored_config(workdir) if workdir.is_dir() else None
    progress = workdir.is_dir() and made_progress(workdir)
    command = FAMILIES[family][0]
    if old is not None:
        other = config_family(old)
        if other is not None and other != family:
            raise GsjError(f"workdir {workdir} holds a {FAMILIES[other][0]} run (its config.json is "
                           f"{_WHAT[other]}), not a {command} run; pass a new --workdir")
    if not progress:
        if old is not None and config_family(old) is None:   # not a config.json gsj wrote: the user's
            raise GsjError(f"{workdir / 'config.json'} is not a gsj training config; pass a new --workdir "
                           "(a trainer writes its own config.json there)")
        return "fresh" if old is None else "replace"
    if old is None:
        raise GsjError(f"workdir {workdir} holds checkpoints ({workdir / 'checkpoints'}) but no config.json, so "
                       f"nothing says what they were trained with; pass a new --workdir")
    a, b = _flat(old), _flat(_as_dict(cfg))
    a = {**ADDED_KEYS.get(family, {}), **a}
    ok = lambda k: any(k == r or k.startswith(r + ".") for r in resumable)  # noqa: E731
    diff = [k for k in sorted(set(a) | set(b)) if not ok(k) and a.get(k) != b.get(k)]
    if diff:
        shown = "; ".join(f"{k}: {a.get(k)!r} there, {b.get(k)!r} now" for k in diff[:6])
        raise GsjError(f"workdir {workdir} holds a run of a different config ({shown}); "
                       "resume it with the same config or pass a new --workdir")
    return "resume"


def claim(workdir, cfg, family: str, resumable=(), *, write: bool = True, log=print) -> str:
    """``check``, then (``write``: process 0) ``workdir/config.json`` written atomically; returns
    the verdict of ``check``. A run that never made progress is replaced with a note."""
    workdir = Path(workdir)
    verdict = check(workdir, cfg, family, resumable)
    text = configlib.config_to_json(cfg)
    if verdict == "replace" and (workdir / "config.json").read_text() != text:
        log(f"note: {workdir} holds a run that made no checkpoint; replacing its config.json with this run's")
    if write:
        workdir.mkdir(parents=True, exist_ok=True)
        write_text(workdir / "config.json", text)
    return verdict
