"""The estimator interface and the registry of estimators by name.

An estimator is a callable ``est(view, rng) -> (N, 17) float32``: one view (``gsj.graspnet.View``:
observed ``depth_m``, ``label``, ``K``, ids) and a ``numpy.random.Generator`` in, grasps in the
graspnetAPI layout out (camera frame, scores in [0, 1], object id from the segmentation).
``make_estimator(name, cfg)`` builds one from the estimator config (``configs/estimator.py``) or
from a parent config holding it as ``cfg.estimator``.
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from gsj.errors import GsjError
from gsj.world.checks import require_config_keys


class Estimator(Protocol):
    def __call__(self, view, rng: np.random.Generator) -> np.ndarray:
        """One view -> (N, 17) float32 grasps, camera frame, scores in [0, 1]."""


# name -> factory(cfg) -> Estimator; factories are imported lazily by module path.
_REGISTRY: dict[str, Callable] = {}
_BUILTIN = {"antipodal": "gsj.estimators.antipodal", "file": "gsj.estimators.file",
            "contact_graspnet": "gsj.estimators.contact_graspnet.estimator",
            "graspnet6dof": "gsj.estimators.graspnet6dof"}


def register_estimator(name: str):
    """Decorator: registers ``factory(cfg) -> Estimator`` under ``name``."""
    def deco(factory):
        _REGISTRY[name] = factory
        return factory
    return deco


def available_estimators() -> list[str]:
    """Registered names (built-ins and any registered at run time), sorted."""
    return sorted(set(_REGISTRY) | set(_BUILTIN))


def estimator_config(cfg):
    """The estimator sub-config: ``cfg.estimator`` if present, else ``cfg`` itself (may be None)."""
    if cfg is None:
        return None
    if "estimator" in cfg:
        return cfg["estimator"]
    return cfg


def default_config(preset: str | None = None):
    """The locked ConfigDict of ``configs/estimator.py[:preset]`` next to the package."""
    from pathlib import Path

    from gsj import configlib
    path = Path(__file__).resolve().parents[2] / "configs" / "estimator.py"
    return configlib.load_config(f"{path}:{preset}" if preset else str(path))


_SECTIONS = {"antipodal": "antipodal", "file": "file"}  # the section each built-in reads in full


def check_estimator_config(ecfg, name: str, source: str = "estimator config") -> None:
    """GsjError unless ``ecfg`` has every key the built-in estimator ``name`` reads (those of its
    section in configs/estimator.py): a config of another command (a supervisor config given as
    the estimator's) is refused in one line naming it, before any view is read."""
    section = _SECTIONS.get(name)
    if section is None:
        return
    reference = default_config()[section]
    require_config_keys(ecfg, [f"{section}.{k}" for k in reference.keys()], source, f"the {name} estimator",
                        "give configs/estimator.py[:preset] (or a prep config, whose estimator section is one)")


def make_estimator(name: str | None = None, cfg=None) -> Estimator:
    """Builds the estimator ``name`` (None: ``cfg.name``, else 'antipodal') from its config.

    cfg: the estimator ConfigDict (configs/estimator.py), a parent with ``cfg.estimator``, or
    None for the defaults. Unknown name -> GsjError listing the known ones; a config lacking
    the keys of the estimator's section (``check_estimator_config``) -> GsjError naming it.
    """
    ecfg = estimator_config(cfg)
    if ecfg is None:
        ecfg = default_config()
    if name is None:
        name = ecfg.get("name", "antipodal") if hasattr(ecfg, "get") else "antipodal"
    if isinstance(name, str) and name not in _REGISTRY and name in _BUILTIN:
        import importlib
        importlib.import_module(_BUILTIN[name])
    if not isinstance(name, str) or name not in _REGISTRY:
        raise GsjError(f"unknown estimator {name!r} (config key estimator.name); "
                       f"known: {', '.join(available_estimators())}")
    check_estimator_config(ecfg, name)
    return _REGISTRY[name](ecfg)
