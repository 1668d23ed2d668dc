"""The check of a whole GraspNet-1Billion root (``gsj world --check``): every view read, every pose rigid.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from gsj import geometry
from gsj.errors import GsjError
from gsj.graspnet.layout import CAMERAS, DONE_DIR, _check_root, camera_dir, list_views, meta_path, scene_ids
from gsj.graspnet.views import load_meshes, load_view

RIGID_TOL = 1e-4  # max |R^T R - I| and |det R - 1| of a pose (float32 storage keeps ~1e-7)


def rigid_errors(T: np.ndarray) -> np.ndarray:
    """(n,) deviation of (n, 4, 4) transforms from rigid: max over |R^T R - I|, |det R - 1| and the
    bottom row's |[0, 0, 0, 1] - row|; inf where any entry is not finite."""
    T = np.asarray(T, np.float64).reshape(-1, 4, 4)
    row = np.abs(T[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    err = np.maximum(geometry.rotation_errors(T[:, :3, :3]), row)
    return np.where(np.isfinite(T).all(axis=(1, 2)), err, np.inf)


def _require_rigid(T: np.ndarray, path: Path, what: str, tol: float = RIGID_TOL) -> None:
    err = rigid_errors(T)
    bad = np.flatnonzero(~(err <= tol))
    if bad.size:
        i = int(bad[0])
        why = ("has non-finite values" if not np.isfinite(err[i]) else
               f"is not a rigid transform (R orthonormal with det +1: off by {err[i]:.3g}, tolerance {tol:g})")
        raise GsjError(f"{path}: {what(i)} {why}; rewrite the file (gsj world) or fix the dataset copy")


def _unfinished_views(root: Path, scene: int, camera: str, generated: bool) -> list[tuple[int, str]]:
    """(view, what is missing) of views with some of their files but not all (or, in a generated
    world, without the done marker)."""
    cdir = camera_dir(root, scene, camera)
    kinds = {"rgb": ".png", "depth": ".png", "label": ".png", "meta": ".mat", "annotations": ".xml"}
    if generated:
        kinds["depth_clean"] = ".png"
    present = {}
    for sub, ext in kinds.items():
        d = cdir / sub
        names = os.listdir(d) if d.is_dir() else []
        present[sub] = {int(n[:4]) for n in names if re.fullmatch(r"\d{4}" + re.escape(ext), n)}
    if generated:
        d = cdir / DONE_DIR
        present[DONE_DIR] = {int(n[:4]) for n in (os.listdir(d) if d.is_dir() else [])
                             if re.fullmatch(r"\d{4}\.json", n)}
    seen = set().union(*present.values())
    out = []
    for v in sorted(seen):
        missing = [f"{sub}/{v:04d}{kinds.get(sub, '.json')}" for sub in present if v not in present[sub]]
        if missing:
            out.append((v, ", ".join(missing)))
    return out


def check_root(root, cameras=CAMERAS, *, progress: bool = False) -> dict:
    """Reads every view of ``cameras`` and every model a scene names; GsjError on the first bad file.

    Besides reading, it refuses: a view with some of its files missing (rgb, depth, label, meta,
    annotation; in a generated world also depth_clean and the done marker, i.e. a view gsj world
    did not finish), and any object, camera or table pose that is not finite and rigid (R
    orthonormal, det +1, bottom row 0 0 0 1, within ``RIGID_TOL``).
    Returns dict(scenes, views {camera: count}, models) of what was read.
    """
    from tqdm import tqdm

    root = _check_root(root)
    scenes = scene_ids(root)
    if not scenes:
        raise GsjError(f"{root / 'scenes'}: no scene_%04d directories")
    generated = (root / "world.json").is_file()
    counts, models = {}, set()
    for camera in cameras:
        for scene in scenes:
            unfinished = _unfinished_views(root, scene, camera, generated)
            if unfinished:
                v, missing = unfinished[0]
                fix = (f"run gsj world --resume --out {root} to finish it" if generated
                       else "complete or remove that view's files")
                raise GsjError(f"{camera_dir(root, scene, camera)}: view {v} is unfinished ({len(unfinished)} "
                               f"such view(s) in this scene): missing {missing}; {fix}")
        views = list_views(root, camera)
        counts[camera] = len(views)
        for scene, view in tqdm(views, desc=f"check {camera}", unit="view", disable=not progress):
            v = load_view(root, scene, camera, view)
            _require_rigid(v.poses, meta_path(root, scene, camera, view),
                           lambda i, ids=v.object_ids: f"the pose of object {int(ids[i])} (poses[:, :, {i}])")
            cdir = camera_dir(root, scene, camera)
            _require_rigid(v.camera_pose, cdir / "camera_poses.npy", lambda i, view=view: f"camera pose {view}")
            _require_rigid(v.cam0_wrt_table, cdir / "cam0_wrt_table.npy", lambda i: "the table alignment")
            new = [int(i) for i in v.object_ids if int(i) not in models]
            load_meshes(root, new)
            models.update(new)
    return dict(root=str(root), scenes=len(scenes), views=counts, models=len(models))
