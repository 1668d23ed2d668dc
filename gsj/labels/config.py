"""Defaults of the ground-truth evaluation (graspnetAPI's values), as an ml_collections dict.

``mode`` picks the rules where gsj's exact ground truth and graspnetAPI 1.2.11's evaluation
(``collision_detection`` + dex-net ``get_grasp_score``) differ:

  * ``exact`` (default; ``gsj prep``, ``gsj evaluate-grasps``): collision points are seeded
    area samples of the model surface averaged per voxel on an origin-anchored grid; each jaw
    closes over the whole width onto the first front-facing surface; a jaw that starts inside
    the object finds no contact.
  * ``graspnetapi`` (default of ``gsj world-labels``): graspnetAPI's rules (a) collision points
    = the model PLY's *vertices* averaged per ``voxel_size`` voxel on Open3D's grid (origin
    min_bound - voxel/2, per-voxel centroid: ``voxel_sample_points``); (b) each jaw closes only
    to the grasp centre, half the width (dex-net ``close_fingers``); (c) a jaw that starts inside
    the object and exits it takes the exit as its contact. Contact normals stay the exact face
    normals (dex-net's are fitted to its SDF grid, a median 5 degrees off).
  * ``dexnet``: graspnetAPI's evaluation exactly, the benchmark's number (``gsj ap``, ``gsj
    sweep``'s AP rows): collision as ``graspnetapi``; contacts, normals and the friction ladder
    by dex-net's own rules on the model's SDF (``models/%03d/textured.sdf``, or one made from the
    mesh on SDFGen's grid): ``gsj.labels.dexnet``. Use ``exact`` for physics-true labels (training
    targets), ``dexnet`` for figures to compare with GraspNet-1Billion papers.
"""

from __future__ import annotations

import ml_collections

from gsj.configlib import parse_bool
from gsj.errors import GsjError


def default_config() -> ml_collections.ConfigDict:
    """The evaluation settings; every length in metres."""
    c = ml_collections.ConfigDict()
    c.mode = "exact"                # or "graspnetapi" / "dexnet": graspnetAPI 1.2.11's rules (module docstring)
    c.voxel_size = 0.008            # model surfaces sampled at this voxel (graspnetAPI 0.008)
    c.samples_per_voxel = 4.0       # surface samples per voxel face area before voxel averaging
    c.sample_seed = 0               # the surface sampling is seeded: same points every run
    c.with_table = True
    c.table_size = 1.0              # graspnetAPI create_table_points(1.0, 1.0, 0.05, grid 0.008)
    c.table_thickness = 0.05
    c.table_grid = 0.008
    c.empty_thresh = 10             # fewer inner points than this -> empty
    c.mu_list = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    c.assign_max_distance = -1.0    # > 0: grasps farther from every model point get object -1
    c.gripper = ml_collections.ConfigDict(
        dict(height=0.02, finger_width=0.01, depth_base=0.02, max_width=0.1))
    return c


def resolve_config(cfg=None) -> ml_collections.ConfigDict:
    """Defaults overridden by ``cfg`` (a ConfigDict/dict, or one holding a ``labels`` sub-dict).

    Unknown keys are an error naming the known ones.
    """
    out = default_config()
    if cfg is None:
        return out
    if hasattr(cfg, "get") and cfg.get("labels", None) is not None and "voxel_size" not in cfg:
        cfg = cfg["labels"]
    items = cfg.items() if hasattr(cfg, "items") else vars(cfg).items()
    for k, v in items:
        if k not in out:
            raise GsjError(f"labels config: unknown key {k!r}; known keys: {sorted(out.keys())}")
        if k == "gripper":
            for gk, gv in (v.items() if hasattr(v, "items") else []):
                if gk not in out.gripper:
                    raise GsjError(f"labels config: unknown key gripper.{gk}; known keys: "
                                   f"{sorted(out.gripper.keys())}")
                try:
                    out.gripper[gk] = float(gv)
                except (TypeError, ValueError):
                    raise GsjError(f"labels config: gripper.{gk}={gv!r} is not a number") from None
        elif k == "mu_list":
            out.mu_list = tuple(float(x) for x in v)
        elif isinstance(out[k], bool):
            out[k] = _as_bool(k, v)
        else:
            try:
                out[k] = type(out[k])(v)
            except (TypeError, ValueError):
                raise GsjError(f"labels config: {k}={v!r} is not a valid "
                               f"{type(out[k]).__name__}") from None
    _check_values(out)
    return out


MODES = ("exact", "graspnetapi", "dexnet")
#: the table slab's points (``scene_points.table_points``) are held as float64 (24 B each) in every
#: evaluation; graspnetAPI's default slab has 93,750
MAX_TABLE_POINTS = 20_000_000


def _check_values(c) -> None:
    if c.mode not in MODES:
        raise GsjError(f"labels config: mode={c.mode!r} is not a labelling mode; use one of {list(MODES)}")
    for k in ("voxel_size", "samples_per_voxel", "table_size", "table_thickness", "table_grid"):
        if not c[k] > 0:
            raise GsjError(f"labels config: {k}={c[k]} must be > 0")
    n_table = int(c.table_size / c.table_grid) ** 2 * int(c.table_thickness / c.table_grid)
    if c.with_table and n_table > MAX_TABLE_POINTS:
        raise GsjError(f"labels config: table_grid={c.table_grid} makes {n_table:,} table points for a "
                       f"{c.table_size} m x {c.table_thickness} m slab, more than {MAX_TABLE_POINTS:,} "
                       f"({MAX_TABLE_POINTS * 24 / 1e9:.1f} GB); graspnetAPI uses 0.008 (93,750 points)")
    if c.empty_thresh < 0:
        raise GsjError(f"labels config: empty_thresh={c.empty_thresh} must be >= 0")
    for k in ("height", "finger_width", "max_width"):
        if not c.gripper[k] > 0:
            raise GsjError(f"labels config: gripper.{k}={c.gripper[k]} must be > 0")
    if c.gripper.depth_base < 0:
        raise GsjError(f"labels config: gripper.depth_base={c.gripper.depth_base} must be >= 0")
    if not c.mu_list or any(not m > 0 for m in c.mu_list):
        raise GsjError(f"labels config: mu_list={list(c.mu_list)} must be non-empty and positive")


def _as_bool(key, v) -> bool:
    if isinstance(v, str):
        value = parse_bool(v)
        if value is None:
            raise GsjError(f"labels config: {key}={v!r} is not a boolean (true/false)")
        return value
    return bool(v)
