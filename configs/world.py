"""Synthetic GraspNet-1Billion world: procedural objects, tabletop scenes, two depth cameras.

Run:
  gsj world --config configs/world.py:quick --out runs/world_quick
prints a progress bar over views and then a summary line such as
  world: 8 scenes x 5 views x 2 cameras (640x360), 30 models -> runs/world_quick (80 views rendered, 0 kept, 18.6 s)
  depth holes (of the surface the noise-free depth sees, views rendered now): kinect 1.7 %, realsense 4.4 %
(about 20 s on 2 shared CPU cores, ~20 MB). Presets:
  quick     8 scenes x 5 views, resolution 0.5, 30 models, 5-8 objects (tests and the demo)
  graspnet  190 scenes (0-99 train, 100-189 test) x 256 views at 1280x720, 88 models, 5-10
            objects (as GraspNet-1Billion; graspnet-baseline's loader asserts 1280x720, 256 views),
            with dex-net models for graspnetAPI's evaluation (dexnet_models: textured.obj/.sdf)
  cgn_train 200 scenes of the quick world, with dex-net models (Contact-GraspNet's CPU training
            world: experiments/cgn-world/make_world.sh makes and labels it)
  tiny      2 scenes x 2 views, resolution 0.25, 6 models (unit tests)
Override any value, e.g. --config.num_scenes=3 --config.resolution=0.25.
"""

import ml_collections


def _realsense():
    c = ml_collections.ConfigDict()
    # Intel RealSense D435 datasheet: stereo baseline 50 mm.
    c.baseline_m = 0.050
    # Focal length of the depth imager at 1280x720 with the D435's 90 deg HFOV
    # (Intel white paper "Subpixel linearity improvement for D400": f = 0.5 Xres / tan(HFOV/2)).
    # The noise is modelled at the sensor's native 1280x720 whatever `resolution` is, so a
    # reduced-resolution world has the same depth error as the full-resolution one.
    c.focal_px = 640.0
    # Intel "Tuning depth cameras for best performance" (Grunnet-Jepsen et al.): RMS subpixel
    # error ~0.08 px on a well-textured target, so depth RMS = z^2 * 0.08 / (f * B).
    c.subpixel_rms_px = 0.08
    # D400 disparity is computed to 1/32 pixel ("Subpixel linearity improvement" white paper).
    c.disparity_step_px = 1.0 / 32.0
    # Minimum depth (Min-Z) of the D435 at 1280x720 is ~0.28 m (D400 datasheet); ideal range to ~10 m.
    c.min_depth_m = 0.20
    c.max_depth_m = 10.0
    # Edge artefacts of window-based matching (D400 census/correlation window ~7x7 px): a 2 px
    # band at jumps > 1 cm; half of it dropped, the rest fattened to the foreground depth.
    c.edge_jump_m = 0.01
    c.edge_band_px = 2
    c.edge_drop_prob = 0.5
    # Speckle dropouts: D435 fill rate on textured surfaces is ~99% (Intel depth-quality
    # tool's fill-rate metric); we drop 0.5% single pixels and 1% in smooth blobs.
    c.speckle_prob = 0.005
    c.blob_fraction = 0.01
    c.blob_sigma_px = 3.0
    return c


def _kinect():
    c = ml_collections.ConfigDict()
    # Azure Kinect DK hardware spec: random error std <= 17 mm; measured ~1.5-3 mm at 0.5-1.5 m
    # (Tolgyessy et al., "Evaluation of the Azure Kinect and its comparison to Kinect V1 and
    # Kinect V2", Sensors 2021), growing slowly with distance.
    c.noise_std_m = 0.002
    c.noise_std_per_m = 0.0005
    # Spec: systematic error < 11 mm + 0.1% of distance; one offset per view within +-2 mm.
    c.bias_max_m = 0.002
    # Operating range: WFOV 0.25 m to 2.88 m (binned), NFOV 0.5 m to 5.46 m (Azure Kinect spec).
    c.min_depth_m = 0.25
    c.max_depth_m = 5.46
    # Flying/mixed pixels at discontinuities (a ToF pixel integrates fore- and background);
    # the Azure Kinect SDK invalidates most of them, some remain as mixed depths.
    c.edge_jump_m = 0.02
    c.edge_band_px = 1
    c.edge_drop_prob = 0.5
    c.mixed_prob = 0.3
    # Low-signal invalidation: IR amplitude ~ albedo * cos(incidence) * (ref / z)^2; pixels
    # below min_signal drop with probability 1 - signal/min_signal (grazing angles, dark objects).
    c.signal_ref_depth_m = 1.0
    c.min_signal = 0.05
    c.random_drop_prob = 0.002
    return c


def get_config(preset=None):
    preset = preset or "quick"
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.num_scenes = 8
    c.first_scene = 0
    c.num_views = 5
    c.resolution = 0.5
    c.cameras = ("kinect", "realsense")
    # GraspNet-1Billion intrinsics (graspnetAPI utils.get_camera_intrinsic), 1280x720.
    c.image_width = 1280
    c.image_height = 720
    c.intrinsics = ml_collections.ConfigDict(dict(
        kinect=(631.55, 631.21, 638.43, 366.50),
        realsense=(927.17, 927.37, 651.32, 349.62),
    ))
    # Objects.
    c.num_models = 30
    c.families = ("box", "cylinder", "ellipsoid", "capsule", "frustum", "cone", "convex_hull", "mug", "bowl")
    c.max_grasp_extent_m = 0.08  # at least one extent below this: a 0.1 m gripper can hold it
    c.use_pybullet = False       # add pybullet_data/random_urdfs (extra `objects`) when importable
    c.pybullet_max_models = 1000
    # dex-net models for graspnetAPI's evaluation: models/%03d/textured.obj + textured.sdf (SDFGen's
    # 100^3 grid, exact) and a nontextured.ply dense enough for its vertex cloud (edges <= 4 mm).
    # About 1-3 s of CPU and 10 MB per model, so off in the quick and tiny presets.
    c.dexnet_models = True
    # Scenes.
    c.min_objects = 5
    c.max_objects = 8
    c.placement_radius_m = 0.12
    c.max_tries = 60
    c.overlap_volume_m3 = 1e-8  # 10 mm^3 of boolean intersection counts as interpenetration
    c.table_size_m = 1.0
    # Views: a sphere cap around the clutter, ordered along azimuth like the arm's trajectory.
    c.view_distance_m = (0.45, 0.65)
    c.view_elevation_deg = (35.0, 80.0)
    c.view_azimuth_span_deg = 300.0
    c.view_target_jitter_m = 0.02
    # Mount offset of the realsense relative to the kinect (both ride on the same arm).
    c.realsense_mount_offset_m = (0.0, -0.06, 0.0)
    c.realsense = _realsense()
    c.kinect = _kinect()

    if preset == "quick":
        c.dexnet_models = False
    elif preset == "cgn_train":
        # the quick world's scenes, 25x as many (a labelled scene ~25 CPU-s at world_labels tiny)
        c.num_scenes = 200
    elif preset == "graspnet":
        # GraspNet-1Billion's numbering: scenes 0-99 train, 100-189 test (seen / similar /
        # novel: 100-129 / 130-159 / 160-189), as graspnetAPI's and graspnet-baseline's splits read.
        c.num_scenes = 190
        c.num_views = 256
        c.resolution = 1.0
        c.num_models = 88
        c.min_objects = 5
        c.max_objects = 10
    elif preset == "tiny":
        c.num_scenes = 2
        c.num_views = 2
        c.resolution = 0.25
        c.num_models = 6
        c.min_objects = 3
        c.max_objects = 4
        c.dexnet_models = False
    else:
        raise ValueError(f"unknown preset {preset!r} (known: quick, cgn_train, graspnet, tiny)")
    return c
