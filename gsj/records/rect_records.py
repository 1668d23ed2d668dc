"""The rect record: one rotated crop with its upright ground-truth grasp boxes, in ArrayRecord.

A records directory holds ``rects_<split>.array_record`` (one record per crop) and
``rects.json`` (schema version, crop size, counts, source, the prep config). Each record is
an ``.npz`` archive (``np.savez_compressed``, read with ``allow_pickle=False``) of:

- ``rgb`` (S, S, 3) uint8, ``depth_mm`` (S, S) uint16 (0 = no reading);
- ``boxes`` (B, 4) float32 inclusive pixel boxes (x1, y1, x2, y2): vertical sides = fingers;
- ``group`` () int64 (the scene or source image; augmented copies share it), ``aug`` () str.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from gsj.errors import GsjError, os_error_in_text, require

RECT_SCHEMA_VERSION = 1
META_NAME = "rects.json"
KEYS = ("rgb", "depth_mm", "boxes", "group", "aug")


def record_path(records_dir, split: str) -> Path:
    return Path(records_dir) / f"rects_{split}.array_record"


def encode_rect_record(rgb, depth_m, boxes, group: int, aug: str = "none") -> bytes:
    """One crop -> record bytes (npz; depth stored as uint16 millimetres)."""
    depth_mm = np.clip(np.round(np.asarray(depth_m, np.float64) * 1000.0), 0, 65535).astype(np.uint16)
    buf = io.BytesIO()
    np.savez_compressed(buf, rgb=np.asarray(rgb, np.uint8), depth_mm=depth_mm,
                        boxes=np.asarray(boxes, np.float32).reshape(-1, 4), group=np.int64(group),
                        aug=np.str_(aug))
    return buf.getvalue()


def decode_rect_record(data: bytes, source: str = "record") -> dict:
    """Record bytes -> dict of arrays (see the module docstring)."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            out = {k: z[k] for k in KEYS}
    except (KeyError, ValueError, OSError) as e:
        raise GsjError(f"{source}: not a rect record ({e}); re-run gsj rect-prep") from None
    out["group"] = int(out["group"])
    out["aug"] = str(out["aug"])
    return out


def write_rect_records(records_dir, split: str, records) -> int:
    """Writes encoded records (iterable of bytes) to ``rects_<split>.array_record``; returns the count."""
    from array_record.python.array_record_module import ArrayRecordWriter
    path = record_path(records_dir, split)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    try:
        writer = ArrayRecordWriter(str(path), "group_size:1")
        try:
            for rec in records:
                writer.write(rec)
                n += 1
        finally:
            writer.close()
    except RuntimeError as e:  # ArrayRecord reports a failed write() as RuntimeError text
        os_error = os_error_in_text(str(e), path)
        if os_error is None:
            raise
        raise os_error from e
    return n


def read_meta(records_dir) -> dict:
    path = Path(records_dir) / META_NAME
    require(path.exists(), f"{path}: missing; is {records_dir} a 'gsj rect-prep' output directory?")
    meta = json.loads(path.read_text())
    require(meta.get("schema_version") == RECT_SCHEMA_VERSION,
            f"{path}: rect schema version {meta.get('schema_version')} != {RECT_SCHEMA_VERSION}; re-run gsj rect-prep")
    return meta


class RectRecords:
    """Random access to one split's crops (``len``, ``[i]`` -> decoded dict)."""

    def __init__(self, records_dir, split: str):
        from array_record.python.array_record_module import ArrayRecordReader
        self.meta = read_meta(records_dir)
        self.path = record_path(records_dir, split)
        require(self.path.exists(), f"{self.path}: missing; splits written: {sorted(self.meta.get('splits', {}))}")
        self._reader = ArrayRecordReader(str(self.path))

    def __len__(self) -> int:
        return int(self._reader.num_records())

    def __getitem__(self, i: int) -> dict:
        return decode_rect_record(self._reader.read([int(i)])[0], f"{self.path}[{i}]")

    def close(self):
        self._reader.close()


def load_rect_split(records_dir, split: str, max_boxes: int | None = None) -> dict:
    """A whole split in memory: rgb (N,S,S,3) uint8, depth_m (N,S,S) float32, boxes (N,B,4)
    float32 padded with -1, num_boxes (N,) int32, group (N,) int64 (B = max boxes, or max_boxes)."""
    recs = RectRecords(records_dir, split)
    items = [recs[i] for i in range(len(recs))]
    recs.close()
    require(bool(items), f"{recs.path}: the split has no records")
    nb = np.array([len(r["boxes"]) for r in items], np.int32)
    b = int(max_boxes or max(1, nb.max()))
    boxes = np.full((len(items), b, 4), -1.0, np.float32)
    for i, r in enumerate(items):
        boxes[i, :min(b, len(r["boxes"]))] = r["boxes"][:b]
    return dict(rgb=np.stack([r["rgb"] for r in items]),
                depth_m=np.stack([r["depth_mm"] for r in items]).astype(np.float32) / 1000.0,
                boxes=boxes, num_boxes=np.minimum(nb, b), group=np.array([r["group"] for r in items], np.int64))
