"""Runs graspnet-baseline's own data loader, unmodified, on a gsj-generated world (its venv only).

    .venv-graspnet-baseline/bin/python experiments/graspnet-baseline-loader/run_loader.py \
        --root runs/world_baseline --work /tmp/gb --out /tmp/gb/batch.npz

Needs the venv of venv.sh beside this file (torch CPU, the torch._six shim, graspnet-baseline's
dataset/graspnet_dataset.py, dataset/generate_tolerance_label.py and utils/data_utils.py in
VENV/graspnet-baseline/). What it does, in its own code:

1. copies those files to WORK/graspnet-baseline (its loader opens ``dataset/tolerance/`` beside
   itself) and runs its ``generate_tolerance_label.py --dataset_root ROOT`` there as its
   command_generate_tolerance_label.sh does (``--num_workers`` lower: 2 cores);
2. ``load_grasp_labels(ROOT)`` (all 87 models it knows: 000-087 less 018), then
   ``GraspNetDataset(ROOT, ..., camera='kinect', split='train', num_points=20000,
   remove_outlier=True, augment=True)`` with train.py's settings, and one batch of train.py's
   ``DataLoader(batch_size=2, collate_fn=collate_fn, worker_init_fn=my_worker_init_fn)``.

Two things of the harness, not of its code: ``GraspNetDataset(split='train')`` lists 256 views of
each of scenes 0-99 and opens ``collision_label/scene_%04d/collision_labels.npz`` of all 100 in its
constructor, but a view's images only when indexed. A world with fewer scenes is run through an
overlay root (WORK/root: symlinks to ROOT's folders; the collision labels of each train scene the
world lacks are a symlink to scene 0's, opened by the constructor and never indexed; their count
is in the JSON). The DataLoader is train.py's but with ``shuffle=False`` and ``num_workers=0``, so
its first batch is views 0 and 1 of scene 0, the ones the world has (train.py: shuffle=True,
num_workers=4).

Writes OUT (npz, no pickle: the collated batch; list entries as ``b{sample}_o{object}_{key}``) and
OUT with .json: counts, dtypes, shapes and the loader's memory (RSS) before / after
load_grasp_labels.
"""

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time

import numpy as np


def rss_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def overlay_root(root, work):
    """WORK/root: symlinks to ROOT's scenes, models, grasp_label, collision_label/scene_*; train
    scenes (0-99) without collision labels get scene 0's (read by the constructor only)."""
    over = os.path.join(work, "root")
    os.makedirs(os.path.join(over, "collision_label"))
    for name in ("scenes", "models", "grasp_label"):
        os.symlink(os.path.join(root, name), os.path.join(over, name))
    have = sorted(d for d in os.listdir(os.path.join(root, "collision_label")) if d.startswith("scene_"))
    if "scene_0000" not in have:
        sys.exit(f"{root}/collision_label/scene_0000 missing: run gsj world-labels first")
    stand_ins = 0
    for s in range(100):
        name = f"scene_{s:04d}"
        src = name if name in have else "scene_0000"
        stand_ins += src != name
        os.symlink(os.path.join(root, "collision_label", src), os.path.join(over, "collision_label", name))
    return over, stand_ins


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", required=True, help="generated world after gsj world-labels")
    ap.add_argument("--work", required=True, help="empty or new folder for the copy, overlay and tolerance")
    ap.add_argument("--out", required=True, help="batch .npz (a .json beside it)")
    ap.add_argument("--src", default=os.path.join(sys.prefix, "graspnet-baseline"),
                    help="graspnet-baseline files (default: VENV/graspnet-baseline)")
    ap.add_argument("--num-workers", type=int, default=2, help="its tolerance script's --num_workers")
    ap.add_argument("--tolerance-from", default=None,
                    help="a folder of its %%03d_tolerance.npy made by its script for ROOT's grasp_label/ "
                         "(a previous run's WORK/graspnet-baseline/dataset/tolerance): copied, not remade")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    root = os.path.abspath(args.root)
    work = os.path.abspath(args.work)
    os.makedirs(work, exist_ok=True)
    code = os.path.join(work, "graspnet-baseline")
    shutil.copytree(args.src, code)
    over, stand_ins = overlay_root(root, work)
    info = dict(root=root, stand_in_collision_scenes=stand_ins,
                commit=open(os.path.join(code, "COMMIT")).read().strip())

    # 1. its tolerance labels, by its own script (writes ./tolerance/%03d_tolerance.npy)
    t0 = time.perf_counter()
    if args.tolerance_from:
        shutil.copytree(args.tolerance_from, os.path.join(code, "dataset", "tolerance"))
        r = subprocess.CompletedProcess([], 0, "", "")
    else:
        r = subprocess.run([sys.executable, "generate_tolerance_label.py", "--dataset_root", over,
                            "--num_workers", str(args.num_workers)], cwd=os.path.join(code, "dataset"),
                           capture_output=True, text=True)
    made = sorted(os.listdir(os.path.join(code, "dataset", "tolerance"))) if os.path.isdir(
        os.path.join(code, "dataset", "tolerance")) else []
    info["tolerance_seconds"] = time.perf_counter() - t0
    info["tolerance_copied_from"] = args.tolerance_from
    info["tolerance_files"] = len(made)
    if r.returncode != 0 or len(made) != 88:
        sys.stderr.write(r.stderr[-3000:])
        sys.exit(f"generate_tolerance_label.py: exit {r.returncode}, {len(made)} of 88 tolerance files")

    # 2. its loader
    sys.path.insert(0, os.path.join(code, "dataset"))
    import torch
    from torch.utils.data import DataLoader
    import graspnet_dataset as gd

    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    rss0 = rss_bytes()
    t0 = time.perf_counter()
    valid_obj_idxs, grasp_labels = gd.load_grasp_labels(over)
    info["load_grasp_labels_seconds"] = time.perf_counter() - t0
    rss1 = rss_bytes()
    info["rss_before_labels"] = rss0
    info["rss_after_labels"] = rss1
    info["maxrss_after_labels"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    info["label_points"] = {str(k): int(len(v[0])) for k, v in grasp_labels.items()}
    info["label_bytes"] = int(sum(a.nbytes for v in grasp_labels.values() for a in v))
    info["valid_obj_idxs"] = [int(i) for i in valid_obj_idxs]

    dataset = gd.GraspNetDataset(over, valid_obj_idxs, grasp_labels, camera="kinect", split="train",
                                 num_points=20000, remove_outlier=True, augment=True)
    info["len_dataset"] = len(dataset)

    def my_worker_init_fn(worker_id):  # train.py's
        np.random.seed(np.random.get_state()[1][0] + worker_id)

    loader = DataLoader(dataset, batch_size=2, shuffle=False, num_workers=0,
                        worker_init_fn=my_worker_init_fn, collate_fn=gd.collate_fn)
    t0 = time.perf_counter()
    batch = next(iter(loader))
    info["batch_seconds"] = time.perf_counter() - t0
    info["maxrss_end"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    info["torch"] = torch.__version__

    arrays, kinds = {}, {}
    for key, val in batch.items():
        if isinstance(val, torch.Tensor):
            arrays[key] = val.numpy()
            kinds[key] = dict(type="Tensor", dtype=str(val.dtype), shape=list(val.shape))
        else:
            kinds[key] = dict(type=type(val).__name__, per_sample=[len(v) for v in val],
                              types=sorted({type(t).__name__ for v in val for t in v}))
            for b, per in enumerate(val):
                for o, t in enumerate(per):
                    arrays[f"b{b}_o{o}_{key}"] = t.numpy()
    info["batch"] = kinds
    tmp = args.out + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, args.out)
    with open(os.path.splitext(args.out)[0] + ".json", "w") as f:
        json.dump(info, f, indent=1)
    print(json.dumps({k: info[k] for k in ("len_dataset", "tolerance_files", "label_bytes", "rss_after_labels",
                                           "maxrss_end", "batch_seconds")}))


if __name__ == "__main__":
    main()
