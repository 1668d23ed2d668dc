"""Metric writers: JSON lines (``metrics.jsonl``) and TensorBoard scalars in a workdir."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from gsj.atomic import write_text


def _to_float(value) -> float:
    arr = np.asarray(value)
    if arr.size != 1:
        raise ValueError(f"metric values must be scalars, got shape {arr.shape}")
    return float(arr.reshape(()))


class MetricWriter:
    """Appends ``{"step": s, name: value, ...}`` lines to ``workdir/metrics.jsonl`` and TB scalars.

    Values are converted to Python floats (NaN/inf are written as JSON ``NaN``/``Infinity``,
    which ``json.loads`` reads back). TensorBoard event files go to ``workdir/tb`` (override with
    ``tb_dir``; ``tb_dir=False`` disables TensorBoard). Only process 0 of a multi-host run should
    write: pass ``enabled=False`` on the others.
    """

    def __init__(self, workdir, *, filename: str = "metrics.jsonl", tb_dir=None, enabled: bool = True):
        self.workdir = Path(workdir)
        self.path = self.workdir / filename
        self.enabled = enabled
        self._tb = None
        self._file = None
        if not enabled:
            return
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")
        if tb_dir is not False:
            from tensorboardX import SummaryWriter  # imported lazily: heavy-ish
            self._tb = SummaryWriter(str(tb_dir if tb_dir is not None else self.workdir / "tb"))

    def write(self, step: int, scalars: dict) -> dict:
        """Writes one line for ``step``; returns the dict written (floats)."""
        record = {"step": int(step)}
        record.update({str(k): _to_float(v) for k, v in scalars.items()})
        if not self.enabled:
            return record
        self._file.write(json.dumps(record, sort_keys=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        if self._tb is not None:
            for k, v in record.items():
                if k != "step" and math.isfinite(v):
                    self._tb.add_scalar(k, v, global_step=int(step))
            self._tb.flush()
        return record

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_metrics(workdir, filename: str = "metrics.jsonl") -> list[dict]:
    """All lines of ``workdir/metrics.jsonl`` as dicts (empty list if the file does not exist).

    A run killed while writing can leave a truncated last line; it is dropped (any other
    unreadable line is an error).
    """
    path = Path(workdir) / filename
    if not path.exists():
        return []
    with open(path, encoding="utf-8") as f:
        lines = [line for line in f if line.strip()]
    out = []
    for i, line in enumerate(lines):
        try:
            out.append(json.loads(line))
        except ValueError:
            if i == len(lines) - 1 and not line.endswith("\n"):
                break
            raise
    return out


def truncate_metrics(workdir, after_step: int, filename: str = "metrics.jsonl") -> None:
    """Drops lines with ``step > after_step`` (a resumed run rewrites what came after its checkpoint)."""
    path = Path(workdir) / filename
    if not path.exists():
        return
    kept = [r for r in read_metrics(workdir, filename) if r["step"] <= after_step]
    write_text(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))
