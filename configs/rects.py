"""Rectangle-grasp records for the ZF detector (gsj.records.rect_prep).

Run:
  gsj world --config configs/world.py:quick --out runs/world_quick
  gsj rect-prep --config configs/rects.py:quick --config.data_root=runs/world_quick --out runs/rects_quick
prints a progress bar over scenes and then a line such as
  rect-prep: 8 scenes, 1591 positive grasps of 32000 (5.0%) -> train 288 / test 96 crops (160x160) in 9 s -> runs/rects_quick
(10-30 s on 2 CPU cores for quick). Presets:
  quick    160x160 crops at 1.25 mm/px, 4000 top-down grasps per scene (the demo)
  seed     400x400 crops at 0.75 mm/px, as the seed's preprocessing (more grasps, more crops)
  tiny     a couple of scenes, few grasps (unit tests)
Other sources (no downloads; point data_root at your copy):
  --config.source=cornell|jacquard|patches --config.data_root=DIR
  --config.source=graspnet_rect --config.data_root=WORLD  (GraspNet-1Billion's <camera>/rect/%04d.npy:
      a world labelled by 'gsj world-labels', or a real copy with its rect labels unpacked)
"""

import ml_collections


def get_config(preset=None):
    preset = preset or "quick"
    c = ml_collections.ConfigDict()
    c.source = "synthetic"        # synthetic (a gsj world / GraspNet layout), cornell, jacquard, patches, graspnet_rect
    c.graspnet_camera = "kinect"  # graspnet_rect: whose views' rect/%04d.npy (kinect, realsense)
    c.data_root = ""
    c.seed = 0
    c.max_scenes = -1             # -1: every scene (synthetic) / every image (readers)
    c.test_fraction = 0.25        # whole scenes / source images go to test (augmented copies stay together)
    c.crop_size = 160
    # Top-down camera over the table centre (synthetic).
    c.render_size = 320
    c.pixel_size_m = 0.00125      # on the table surface
    c.camera_height_m = 0.7
    # Top-down grasps judged on the meshes (gsj.labels): success = no collision, not empty,
    # ladder friction in (0, friction_threshold].
    c.grasps_per_scene = 4000
    c.widths_m = (0.08, 0.1)
    c.grasp_depth_m = 0.02
    c.min_clearance_m = 0.005
    c.friction_threshold = 0.6
    c.voxel_size_m = 0.005
    c.empty_thresh = 10
    c.mu_list = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    c.gripper = ml_collections.ConfigDict(dict(height=0.02, finger_width=0.01, depth_base=0.02, max_width=0.1))
    c.rect_height_m = 0.025       # drawn jaw size of a rectangle (its vertical side after rotation)
    # Positives: near-duplicates merged; crops rotated so a positive's fingers are vertical.
    c.dedupe_dist_px = 6.0
    c.dedupe_angle_deg = 15.0
    c.crops_per_image = 16
    c.crop_jitter = 0.2           # crop centre offset from the positive, fraction of crop size
    c.min_crop_dist_px = 12.0     # crop-defining positives at least this far apart
    c.vertical_tolerance_deg = 10.0
    c.augment = ("mirror", "rot180")
    # Readers: rectangle size of a patch (fractions of the patch side), patch angle unit.
    c.patch_rect_width_frac = 0.5
    c.patch_rect_height_frac = 0.25
    c.patch_angle_unit = "degrees"

    if preset == "quick":
        pass
    elif preset == "seed":
        c.crop_size = 400
        c.render_size = 640
        c.pixel_size_m = 0.00075
        c.grasps_per_scene = 8000
        c.crops_per_image = 16
        c.min_crop_dist_px = 20.0
        c.dedupe_dist_px = 10.0
    elif preset == "tiny":
        c.max_scenes = 3
        c.test_fraction = 0.5
        c.crop_size = 96
        c.render_size = 192
        c.pixel_size_m = 0.002
        c.grasps_per_scene = 1500
        c.crops_per_image = 3
        c.augment = ("mirror",)
    else:
        raise ValueError(f"unknown preset {preset!r} (known: quick, seed, tiny)")
    return c
