"""Patches graspnetAPI 1.2.11's sdist for numpy 2 / no open3d / no IPython (graspnetapi_venv.sh).

    python experiments/graspnetapi-agreement/_graspnetapi_patch.py SRC/graspnetAPI

Only imports and the removed ``np.int`` alias change; every patch must match the 1.2.11 source
exactly once (a different sdist fails here, loudly, instead of being half patched).
"""

from __future__ import annotations

import sys
from pathlib import Path

OPEN3D = "import open3d as o3d\n"
OPEN3D_OPTIONAL = ("try:\n    import open3d as o3d\nexcept ImportError:  # gsj patch: only "
                   "voxel_sample_points needs it on the evaluation path\n    o3d = None\n")
IPYTHON = "import IPython\n"
IPYTHON_OPTIONAL = "try:\n    import IPython\nexcept ImportError:  # gsj patch: debugging only\n    IPython = None\n"

VOXEL_OLD = """    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    cloud = cloud.voxel_down_sample(voxel_size)
    points = np.array(cloud.points)
    return points
"""
VOXEL_NEW = """    if o3d is None:  # gsj patch: Open3D's VoxelDownSample in NumPy (grid from min_bound - v/2, centroids)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            return points
        lo = points.min(axis=0) - 0.5 * voxel_size
        idx = np.floor((points - lo) / voxel_size).astype(np.int64)
        _, inv, cnt = np.unique(idx, axis=0, return_inverse=True, return_counts=True)
        inv = inv.reshape(-1)
        out = np.stack([np.bincount(inv, weights=points[:, k], minlength=len(cnt)) for k in range(3)], axis=1)
        return out / cnt[:, None]
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    cloud = cloud.voxel_down_sample(voxel_size)
    points = np.array(cloud.points)
    return points
"""

PATCHES = {
    "graspnet_eval.py": [(OPEN3D, OPEN3D_OPTIONAL)],
    "grasp.py": [(OPEN3D, OPEN3D_OPTIONAL)],
    "graspnet.py": [(OPEN3D, OPEN3D_OPTIONAL)],
    "utils/utils.py": [(OPEN3D, OPEN3D_OPTIONAL)],
    "utils/eval_utils.py": [(OPEN3D, OPEN3D_OPTIONAL), (VOXEL_OLD, VOXEL_NEW)],
    "utils/dexnet/grasping/meshpy/mesh.py": [(".astype(np.int) - 1", ".astype(int) - 1")],
    "utils/dexnet/grasping/meshpy/sdf.py": [("dtype=np.int)", "dtype=int)"),
                                            ("astype(np.int)", "astype(int)")],
    **{f"utils/dexnet/grasping/{m}.py": [(IPYTHON, IPYTHON_OPTIONAL)]
       for m in ("contacts", "grasp", "grasp_quality_config", "quality", "graspable_object",
                 "grasp_quality_function")},
}


def main(pkg: str) -> int:
    root = Path(pkg)
    for rel, subs in PATCHES.items():
        path = root / rel
        text = path.read_bytes().decode()
        crlf = "\r\n" in text  # some 1.2.11 files have Windows line ends: patch in their style
        for old, new in subs:
            if crlf:
                old, new = old.replace("\n", "\r\n"), new.replace("\n", "\r\n")
            if text.count(old) != 1:
                print(f"graspnetapi patch: {path}: expected exactly one {old.strip()[:40]!r}, found "
                      f"{text.count(old)}; is this graspnetAPI 1.2.11's sdist?", file=sys.stderr)
                return 2
            text = text.replace(old, new)
        path.write_bytes(text.encode())
    print(f"graspnetapi patch: {len(PATCHES)} files patched under {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
