"""``gsj rect-prep``: rectangle-grasp records from a synthetic world or a public dataset.

Synthetic (``source='synthetic'``): each scene of a GraspNet-1Billion layout (``gsj world``
output or a real copy: meshes ``models/%03d/nontextured.ply``, view 0's ``meta/0000.mat`` poses,
``camera_poses.npy``, ``cam0_wrt_table.npy``) is rendered from straight above, top-down grasps
are judged on the meshes and the successful ones become positive rectangles
(``gsj.rects.synthetic``). Readers (``cornell``, ``jacquard``, ``patches``): each image's positive
rectangles (``gsj.rects.readers``); ``graspnet_rect``: each view's GraspNet-1Billion
``<camera>/rect/%04d.npy`` (written by ``gsj world-labels``, or the released files), positives
at friction <= ``friction_threshold``, views grouped by scene. Either way every image gives rotated crops with upright
ground-truth boxes plus mirrored / rotated copies, written as ArrayRecord
(``gsj.records.rect_records``). Whole scenes / images go to one split, so augmented copies of
a test crop never train.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from gsj import atomic, graspnet
from gsj.errors import GsjError, require
from gsj.grasps.gripper import GripperModel
from gsj.records import rect_records as rr
from gsj.rects import readers
from gsj.rects import synthetic as syn
from gsj.rects.synthetic import crops_around_rects, dedupe_rects

_CAMERAS = ("kinect", "realsense")


def world_scene_ids(root: Path) -> list[int]:
    scenes = sorted(int(p.name[len("scene_"):]) for p in (root / "scenes").glob("scene_*") if p.is_dir())
    require(bool(scenes), f"{root}/scenes: no scene_XXXX folders (give --config.data_root=<gsj world output>)")
    return scenes


def load_world_scene(root: Path, scene: int):
    """(meshes list, T_table_obj (n,4,4), object_ids (n,)) of one scene from its view 0."""
    import scipy.io
    import trimesh
    sdir = root / "scenes" / f"scene_{scene:04d}"
    cam = next((c for c in _CAMERAS if (sdir / c / "meta" / "0000.mat").exists()), None)
    require(cam is not None, f"{sdir}: no kinect/ or realsense/ meta/0000.mat")
    meta_path = sdir / cam / "meta" / "0000.mat"
    try:
        meta = scipy.io.loadmat(str(meta_path))
        ids = np.asarray(meta["cls_indexes"]).reshape(-1).astype(np.int64) - 1
        poses = np.asarray(meta["poses"], np.float64).reshape(3, 4, -1)
    except (KeyError, ValueError, OSError) as e:
        raise GsjError(f"{meta_path}: cannot read cls_indexes/poses ({e})") from None
    T_cam_obj = np.tile(np.eye(4), (len(ids), 1, 1))
    T_cam_obj[:, :3, :] = poses.transpose(2, 0, 1)
    def npy(name):
        p = sdir / cam / name
        require(p.exists(), f"{p}: missing (GraspNet layout needs it)")
        return np.load(p, allow_pickle=False)
    T_table_cam0 = npy("cam0_wrt_table.npy") @ npy("camera_poses.npy")[0]
    meshes = []
    for oid in ids:
        mp = graspnet.model_path(root, oid)  # a generated world's own mesh (nontextured_simplified.ply)
        require(mp.exists(), f"{mp}: missing mesh of object {int(oid)} (scene {scene})")
        meshes.append(trimesh.load(str(mp), force="mesh", process=False))
    return meshes, T_table_cam0 @ T_cam_obj, ids


def synthetic_images(cfg, root: Path, rng: np.random.Generator, stats: dict):
    """Yields (group, rgb, depth_m, positive rects (K,5)) per scene of a world."""
    from gsj.world.render import SceneRenderer
    gripper = GripperModel(**{k: float(v) for k, v in cfg.gripper.items()})
    scenes = world_scene_ids(root)
    if cfg.max_scenes > 0:
        scenes = scenes[:cfg.max_scenes]
    from tqdm import tqdm
    for scene in tqdm(scenes, desc="rect-prep scenes", unit="scene"):
        meshes, T_table_obj, ids = load_world_scene(root, scene)
        view = syn.render_top_down(SceneRenderer(meshes, T_table_obj, ids), cfg.render_size,
                                   cfg.pixel_size_m, cfg.camera_height_m)
        g, _, owner = syn.sample_top_down_grasps(rng, view, cfg.grasps_per_scene, cfg.widths_m,
                                                 cfg.grasp_depth_m, cfg.min_clearance_m, gripper.height)
        ev = syn.evaluate_top_down(g, owner, meshes, T_table_obj, ids, gripper, voxel_size_m=cfg.voxel_size_m,
                                   empty_thresh=cfg.empty_thresh, mu_list=tuple(cfg.mu_list))
        lad = ev["min_friction_ladder"]
        ok = (lad > 0) & (lad <= cfg.friction_threshold)
        stats["grasps"] += len(g)
        stats["positive_grasps"] += int(ok.sum())
        stats["collision"] += int(ev["collision"].sum())
        stats["empty"] += int((ev["empty"] & ~ev["collision"]).sum())
        rects = syn.dedupe_rects(syn.grasp_image_rects(g[ok], view, cfg.rect_height_m),
                                 cfg.dedupe_dist_px, cfg.dedupe_angle_deg)
        yield scene, view.rgb, view.depth_m, rects


def reader_images(cfg, root: Path, stats: dict):
    """Yields (group, rgb, depth_m, rects) per image of a Cornell / Jacquard / patch copy."""
    if cfg.source == "cornell":
        it = readers.read_cornell(root)
    elif cfg.source == "jacquard":
        it = readers.read_jacquard(root)
    elif cfg.source == "graspnet_rect":
        it = readers.read_graspnet_rects(root, cfg.graspnet_camera, max_scenes=cfg.max_scenes)
    else:
        it = readers.read_patches(root, rect_width_frac=cfg.patch_rect_width_frac,
                                  rect_height_frac=cfg.patch_rect_height_frac, angle_unit=cfg.patch_angle_unit)
    for i, s in enumerate(it):
        if 0 < cfg.max_scenes <= i and cfg.source != "graspnet_rect":  # graspnet_rect: max_scenes counts scenes
            break
        rgb, depth = s.rgb, s.depth_m
        if rgb is None:   # depth only (Jacquard without RGB): grey image of the depth
            d = np.asarray(depth, np.float32)
            v = d[d > 0]
            lo, hi = (np.percentile(v, 1), np.percentile(v, 99)) if v.size else (0.0, 1.0)
            grey = np.clip((d - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
            rgb = np.repeat(grey[..., None], 3, -1)
        if depth is None:
            depth = np.zeros(rgb.shape[:2], np.float32)
        rects = s.rects
        stats["grasps"] += len(rects)
        if cfg.source == "graspnet_rect":
            # GraspNet's files hold every grasp up to friction 1.0 (score = 1.1 - friction):
            # positives as the synthetic source, friction <= friction_threshold, near-duplicates
            # merged (the 4 depths of a grid grasp draw one rectangle)
            rects = rects[np.float32(1.1) - s.scores <= np.float32(cfg.friction_threshold) + 1e-6]
            stats["positive_grasps"] += len(rects)
            rects = dedupe_rects(np.unique(rects, axis=0), cfg.dedupe_dist_px, cfg.dedupe_angle_deg)
        else:
            stats["positive_grasps"] += len(rects)
        yield (s.group if s.group is not None else i), rgb, depth, rects


def run_rect_prep(cfg, out) -> dict:
    """Writes the records directory ``out`` (atomically); returns the summary (also in rects.json)."""
    require(cfg.source in ("synthetic", "cornell", "jacquard", "patches", "graspnet_rect"),
            f"--config.source={cfg.source!r}: use synthetic, cornell, jacquard, patches or graspnet_rect")
    from gsj.configlib import RECT_RULES, check_settings
    check_settings(cfg, RECT_RULES, "the rects config")
    require(bool(cfg.data_root), "--config.data_root is empty: give a gsj world output (or a dataset copy)")
    root = Path(cfg.data_root)
    require(root.is_dir(), f"--config.data_root={root}: not a directory")
    require(0.0 < cfg.test_fraction < 1.0, f"--config.test_fraction={cfg.test_fraction}: must be in (0, 1)")
    for a in cfg.augment:
        require(a in ("mirror", "rot180"), f"--config.augment: unknown {a!r} (use mirror, rot180)")
    t0 = time.time()
    rng = np.random.default_rng(cfg.seed)
    stats = dict(grasps=0, positive_grasps=0, collision=0, empty=0)
    images = synthetic_images(cfg, root, rng, stats) if cfg.source == "synthetic" else reader_images(cfg, root, stats)
    per_group = []
    for group, rgb, depth, rects in images:
        crops = crops_around_rects(rng, rgb, depth, rects, size=cfg.crop_size, max_crops=cfg.crops_per_image,
                                   jitter=cfg.crop_jitter, vertical_tolerance_deg=cfg.vertical_tolerance_deg,
                                   min_centre_dist_px=cfg.min_crop_dist_px, augment=tuple(cfg.augment))
        recs = [rr.encode_rect_record(c["rgb"], c["depth_m"], c["boxes"], group, c["aug"]) for c in crops]
        if per_group and per_group[-1][0] == group:   # views of one scene (graspnet_rect) share a split
            per_group[-1][1].extend(recs)
            per_group[-1][2].extend(len(c["boxes"]) for c in crops)
        else:
            per_group.append((group, recs, [len(c["boxes"]) for c in crops]))
    per_group = [p for p in per_group if p[1]]
    require(len(per_group) >= 2, f"{root}: only {len(per_group)} scene(s)/image(s) gave a positive grasp crop; "
            "need >= 2 for a train/test split (more scenes, more --config.grasps_per_scene)")
    order = np.random.default_rng(cfg.seed + 1).permutation(len(per_group))
    n_test = int(np.clip(round(cfg.test_fraction * len(per_group)), 1, len(per_group) - 1))
    split_of = {int(g): ("test" if k < n_test else "train") for k, g in enumerate(order)}
    out = Path(out)
    with atomic.atomic_path(out) as tmp:
        tmp.mkdir(parents=True)
        counts, boxes = {}, {}
        for split in ("train", "test"):
            chosen = [per_group[i] for i in range(len(per_group)) if split_of[i] == split]
            counts[split] = rr.write_rect_records(tmp, split, (r for _, recs, _ in chosen for r in recs))
            boxes[split] = int(sum(sum(nb) for _, _, nb in chosen))
        summary = dict(schema_version=rr.RECT_SCHEMA_VERSION, source=cfg.source, data_root=str(root),
                       crop_size=int(cfg.crop_size), splits=counts, boxes=boxes,
                       groups={s: sorted(int(per_group[i][0]) for i in split_of if split_of[i] == s)
                               for s in ("train", "test")},
                       stats=stats, seconds=round(time.time() - t0, 2),
                       config=json.loads(cfg.to_json()))
        atomic.write_json(tmp / rr.META_NAME, summary)
    return summary
