"""ml_collections config files: ``path.py[:preset]`` plus ``--config.a.b=v`` overrides.

A config file defines ``get_config(preset: str | None = None) -> ml_collections.ConfigDict``
and starts with a docstring giving the command that runs it and what it should print.
Overrides may only set keys that exist (a typo is an error that lists the known keys); the
value is parsed to the type of the current value.
"""

from __future__ import annotations

import ast
import importlib.util
import json
from pathlib import Path

import ml_collections

from gsj.errors import GsjError


# The checkout's root, or site-packages for an installed wheel: the `configs` package ships
# beside `gsj` there (pyproject's packages.find), so REPO_ROOT / "configs" is the checkout's
# configs/ from a checkout and the installed copy otherwise.
REPO_ROOT = Path(__file__).resolve().parents[1]


def resolve_config_path(path: str) -> Path:
    """``path`` as given if that file exists, else relative to the checkout / installed package.

    So ``configs/x.py`` is the user's own file where one exists in the working directory, else
    the checkout's ``configs/x.py`` (or the copy an installed wheel ships).
    """
    p = Path(path)
    if not p.is_file() and not p.is_absolute() and (REPO_ROOT / p).is_file():
        return REPO_ROOT / p
    return p


def shipped_configs() -> list[str]:
    """The config files shipped with gsj, as ``configs/x.py`` (sorted)."""
    d = REPO_ROOT / "configs"
    return sorted(f"configs/{f.name}" for f in d.glob("*.py") if not f.name.startswith("_")) if d.is_dir() else []


def load_config(spec: str) -> ml_collections.ConfigDict:
    """Loads ``configs/x.py:preset`` (preset optional) and returns a locked ConfigDict."""
    path, _, preset = str(spec).partition(":")
    file = resolve_config_path(path)
    if not file.is_file():
        known = ", ".join(shipped_configs()) or "none found"
        raise GsjError(f"config file {path!r} does not exist (shipped configs: {known})")
    module_spec = importlib.util.spec_from_file_location(f"gsj_config_{file.stem}", file)
    module = importlib.util.module_from_spec(module_spec)
    try:
        module_spec.loader.exec_module(module)
    except Exception as e:  # a broken config file is the user's input
        raise GsjError(f"config file {path!r} failed to load: {type(e).__name__}: {e}") from e
    if not hasattr(module, "get_config"):
        raise GsjError(f"config file {path!r} defines no get_config(preset)")
    try:
        cfg = module.get_config(preset or None)
    except (KeyError, ValueError) as e:
        raise GsjError(f"config file {path!r}: preset {preset!r}: {e}") from e
    if not isinstance(cfg, ml_collections.ConfigDict):
        raise GsjError(f"config file {path!r}: get_config must return an ml_collections.ConfigDict")
    cfg.lock()
    return cfg


def parse_bool(text: str) -> bool | None:
    """1/true/yes/on -> True, 0/false/no/off -> False (any case), anything else -> None."""
    low = str(text).strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    return None


def _parse_value(key: str, text: str, current):
    if isinstance(current, bool):
        value = parse_bool(text)
        if value is None:
            raise GsjError(f"--config.{key}={text}: expected a boolean (true/false)")
        return value
    if isinstance(current, int):
        try:
            return int(text)
        except ValueError:
            raise GsjError(f"--config.{key}={text}: expected an integer") from None
    if isinstance(current, float):
        try:
            return float(text)
        except ValueError:
            raise GsjError(f"--config.{key}={text}: expected a number") from None
    if isinstance(current, str):
        return text
    if isinstance(current, (tuple, list)) or current is None:
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            if current is None:
                return text
            if all(isinstance(v, str) for v in current):  # bare words: a,b,c
                words = tuple(w.strip() for w in text.split(",") if w.strip())
                return words if isinstance(current, tuple) else list(words)
            raise GsjError(f"--config.{key}={text}: expected a Python literal such as (1, 2)") from None
        if isinstance(current, tuple) and isinstance(value, list):
            value = tuple(value)
        if isinstance(current, (tuple, list)) and not isinstance(value, (tuple, list)):
            value = (value,) if isinstance(current, tuple) else [value]
        return value
    raise GsjError(f"--config.{key}: values of type {type(current).__name__} cannot be set from the command line")


def apply_overrides(cfg: ml_collections.ConfigDict, overrides: dict[str, str], source: str = "config"):
    """Sets ``cfg.a.b = parse(v)`` for each ``"a.b": "v"``; unknown keys raise GsjError."""
    for key, text in overrides.items():
        node = cfg
        parts = key.split(".")
        for i, part in enumerate(parts):
            known = sorted(node.keys()) if isinstance(node, ml_collections.ConfigDict) else []
            if part not in known:
                where = ".".join(parts[:i]) or "the top level"
                raise GsjError(
                    f"--config.{key}: key {part!r} does not exist in {source} (at {where}; "
                    f"known keys: {', '.join(known)})")
            if i < len(parts) - 1:
                node = node[part]
        current = node[parts[-1]]
        if isinstance(current, ml_collections.ConfigDict):
            raise GsjError(f"--config.{key}: is a group of keys, set one of {', '.join(sorted(current.keys()))}")
        with node.unlocked():
            node[parts[-1]] = _parse_value(key, text, current)
    return cfg


def config_to_json(cfg: ml_collections.ConfigDict) -> str:
    """A stable JSON text of the config (for config.json / world.json and comparisons)."""
    return json.dumps(cfg.to_dict(), indent=2, sort_keys=True, default=list) + "\n"


def config_from_json(text: str) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(json.loads(text))


# --------------------------------------------------------------------------- numeric settings

_RULES = {
    "int>0": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0, "a positive integer"),
    "int>=0": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "an integer >= 0"),
    ">0": (lambda v: _finite(v) and v > 0, "a positive finite number"),
    ">=0": (lambda v: _finite(v) and v >= 0, "a finite number >= 0"),
    "(0,1]": (lambda v: _finite(v) and 0 < v <= 1, "a number in (0, 1]"),
    "[0,1)": (lambda v: _finite(v) and 0 <= v < 1, "a number in [0, 1)"),
    "[0,1]": (lambda v: _finite(v) and 0 <= v <= 1, "a number in [0, 1]"),
}


def _finite(v) -> bool:
    import math
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_settings(cfg, rules: dict[str, str], source: str = "config") -> None:
    """Raises GsjError naming the first key whose value breaks its rule.

    rules: dotted key -> one of ``_RULES`` ("int>0", ">0", ">=0", "(0,1]", "[0,1)", "[0,1]",
    "int>=0"); a key the config does not have is skipped. Every element of a
    tuple/list value must satisfy the rule.
    """
    for key, rule in rules.items():
        node = cfg
        for part in key.split("."):
            node = node.get(part) if hasattr(node, "get") else None
            if node is None:
                break
        if node is None:
            continue
        ok, want = _RULES[rule]
        values = node if isinstance(node, (tuple, list)) else (node,)
        bad = [v for v in values if not ok(v)]
        if bad:
            raise GsjError(f"--config.{key}={node!r} in {source}: must be {want}")


SUPERVISOR_RULES = {
    "batch_size": "int>0", "num_epochs": "int>0", "log_every_steps": "int>0",
    "checkpoint_every_steps": "int>=0", "keep_checkpoints": "int>0", "eval_every_epochs": "int>0",
    "data.num_points": "int>=0", "data.crop_size": "int>=0", "data.synthetic_train": "int>0",
    "data.synthetic_test": "int>0", "data.synthetic_positive_fraction": "[0,1]",
    "model.width": ">0", "model.dropout": "[0,1)", "optim.lr": ">0", "optim.decay_epochs": ">=0",
    "optim.decay_factor": "(0,1]", "optim.b1": "[0,1)", "optim.b2": "[0,1)", "optim.eps": ">0",
    "optim.grad_clip_norm": ">=0",
}
DETECTOR_RULES = {
    "batch_size": "int>0", "num_steps": "int>0", "log_every_steps": "int>0", "checkpoint_every_steps": "int>=0",
    "keep_checkpoints": "int>0", "data.image_size": "int>=0", "data.max_boxes": "int>0", "model.width": ">0",
    "model.head_channels": "int>0", "targets.per_image": "int>0", "targets.positive_fraction": "(0,1]",
    "loss.sigma": ">0", "loss.box_weight": ">=0", "optim.lr": ">0", "optim.momentum": "[0,1)",
    "optim.weight_decay": ">=0", "optim.decay_every": "int>0", "optim.decay_factor": "(0,1]",
    "eval.batch_size": "int>0", "eval.max_top_n": "int>0", "eval.pre_nms_top": "int>0", "eval.angles": "int>0",
    "eval.fps_batches": "int>0",
}
PREP_RULES = {
    "num_points": "int>0", "crop_size": "int>0", "radius_m": ">0", "crop_chunk": "int>0", "max_views_per_scene": "int>=0",
    "test_fraction": "[0,1)", "val_fraction": "[0,1)", "nms_translation_m": ">=0", "nms_rotation_deg": ">=0",
    "max_grasps": "int>=0", "seed": "int>=0", "synthetic.num_scenes": "int>0", "synthetic.num_views": "int>0",
    "synthetic.height": "int>0", "synthetic.width": "int>0", "synthetic.num_grasps": "int>0",
    "synthetic.noise_m": ">=0", "beam.direct_num_workers": "int>=0",
}
RECT_RULES = {
    "seed": "int>=0", "crop_size": "int>0", "render_size": "int>0", "pixel_size_m": ">0", "camera_height_m": ">0",
    "grasps_per_scene": "int>0", "widths_m": ">0", "grasp_depth_m": ">0", "min_clearance_m": ">=0",
    "friction_threshold": ">0", "voxel_size_m": ">0", "empty_thresh": "int>=0", "mu_list": ">0",
    "gripper.height": ">0", "gripper.finger_width": ">0", "gripper.depth_base": ">=0", "gripper.max_width": ">0",
    "rect_height_m": ">0", "dedupe_dist_px": ">=0", "dedupe_angle_deg": ">=0", "crops_per_image": "int>0",
    "crop_jitter": "[0,1)", "min_crop_dist_px": ">=0", "vertical_tolerance_deg": ">=0",
    "patch_rect_width_frac": "(0,1]", "patch_rect_height_frac": "(0,1]",
}
