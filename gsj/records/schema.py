"""The overconfidence record: one per estimated grasp (DESIGN.md "Overconfidence record").

The schema version is the builder VERSION's major number and is also stored in every record;
a reader refuses records whose version differs from ``SCHEMA_VERSION``.
"""

from __future__ import annotations

import numpy as np

from gsj.errors import require

SCHEMA_VERSION = 1
# Raw per-grasp numbers kept beside the shards (``raw_<split>.npz``, record order) so reports
# and eligibility filters never decode crops.
RAW_KEYS = ("est_score", "min_friction", "min_friction_ladder", "collision", "empty", "object_id",
            "scene", "view", "grasp_index")
# The ladder is kept as float64 rounded to 6 decimals: its values are the mu list's (0.2, 0.4, ...),
# and float32(0.4) > 0.4 in float64 would make a grasp with ladder 0.4 fail "friction > 0.4".
RAW_DTYPES = dict(est_score=np.float32, min_friction=np.float32, min_friction_ladder=np.float64,
                  collision=np.bool_, empty=np.bool_, object_id=np.int32, scene=np.int32,
                  view=np.int32, grasp_index=np.int32)
# Keys are ints so that TFDS (disable_shuffling) writes records sorted by (scene, view, grasp).
_VIEW_FACTOR = 10_000
_GRASP_FACTOR = 100_000


def record_key(scene: np.ndarray, view: np.ndarray, grasp_index: np.ndarray) -> np.ndarray:
    """Integer record keys (int64), ordered like (scene, view, grasp_index)."""
    scene, view, grasp_index = (np.asarray(a, dtype=np.int64) for a in (scene, view, grasp_index))
    return (scene * _VIEW_FACTOR + view) * _GRASP_FACTOR + grasp_index


def check_key_ranges(scene: int, view: int, num_grasps: int) -> None:
    """Raises GsjError when ids do not fit the integer record key."""
    require(0 <= scene < 100_000 and 0 <= view < _VIEW_FACTOR,
            f"scene {scene} / view {view}: record keys need 0 <= scene < 100000 and 0 <= view < {_VIEW_FACTOR}")
    require(num_grasps <= _GRASP_FACTOR,
            f"scene {scene} view {view}: {num_grasps} grasps after NMS; at most {_GRASP_FACTOR} per view fit "
            "the record key (lower the estimator's number of grasps)")


def features(num_points: int, crop_size: int):
    """The TFDS FeaturesDict of one record (P points, S x S depth crop, zlib-encoded)."""
    import tensorflow_datasets as tfds
    T, Sc = tfds.features.Tensor, tfds.features.Scalar
    P, S = int(num_points), int(crop_size)
    return tfds.features.FeaturesDict({
        "points": T(shape=(P, 3), dtype=np.float32, doc="points within the radius, grasp frame, metres"),
        "mask": T(shape=(P,), dtype=np.bool_, doc="True for real points, False for padding"),
        "choose": T(shape=(P,), dtype=np.int32, doc="flat index row*S+col into the depth crop, -1 none"),
        "depth": T(shape=(S, S), dtype=np.uint16, encoding=tfds.features.Encoding.ZLIB,
                   doc="observed depth crop centred on the grasp centre pixel, mm, 0 invalid/outside"),
        "grasp": T(shape=(17,), dtype=np.float32, doc="graspnetAPI 17-float grasp, camera frame"),
        "est_score": Sc(dtype=np.float32, doc="estimated grasp quality score"),
        "min_friction": Sc(dtype=np.float32, doc="continuous minimum friction (inf: no contact)"),
        "min_friction_ladder": Sc(dtype=np.float32, doc="graspnetAPI mu ladder; -1 fail/collision/empty"),
        "collision": Sc(dtype=np.bool_),
        "empty": Sc(dtype=np.bool_),
        "object_id": Sc(dtype=np.int32, doc="ground-truth object the grasp was assigned to (-1 none)"),
        "scene": Sc(dtype=np.int32),
        "view": Sc(dtype=np.int32),
        "grasp_index": Sc(dtype=np.int32, doc="index of the grasp in its view after NMS"),
        "camera": tfds.features.Text(),
        "schema_version": Sc(dtype=np.int32),
    })
