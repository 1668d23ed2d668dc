"""Overconfidence records: estimate, evaluate, crop, write (TFDS ArrayRecord builder on Beam).

Run:
  gsj prep --config configs/prep.py:quick --config.data_root=runs/world_quick \
      --config.camera=kinect --out runs/records/kinect
shows a progress bar over views and ends with lines such as
  prep kinect: 40 views (0 from cache) in 113.0 s -> train 1,737 records (30 views, 1,188 with
    est_score > 0.4, 799 overconfident at (0.4, 0.4); skipped 0 behind camera, 0 without depth); val ...; test ...
Splits are by scene and fixed by the config: test = test_scenes or the last test_fraction of the
scenes; val = val_scenes or the last val_fraction of the remaining (training) scenes; prep.json
records them (keys splits, split_scenes).
  wrote runs/records/kinect (prep.json, prep_report.json, raw_<split>.npz, tfds/ shards)
(the records are under OUT/tfds/gsj_overconfidence/kinect_antipodal/1.0.0/).
A killed run resumes from its per-view cache (OUT/cache/<camera>/) and gives identical records.
Presets:
  quick      P=512 points, 128x128 crops, 2 Beam workers (the demo; ~1-2 min per camera on a quick world)
  tiny       P=64, 32x32 crops, 1 in-process Beam worker, fast estimator (unit tests)
  paper      P=1000, 512x512 crops (the paper), scenes 0-84 train+val (val: 72-84) / 85-99 test
  synthetic  no data root: analytic stand-in views and ground truth (engine tests, benchmarks)
Beam: --config.beam.direct_num_workers=N, --config.beam.direct_running_mode=multi_processing|
multi_threading|in_memory, any other pipeline option with `gsj prep --beam-option=--flag=value`
(repeatable) or --config.beam.options='("--runner=...",)'.
"""

import ml_collections


def get_config(preset=None):
    preset = preset or "quick"
    from gsj.estimators.base import default_config as estimator_default
    from gsj.labels.config import default_config as labels_default

    c = ml_collections.ConfigDict()
    c.source = "graspnet"        # 'graspnet': a GraspNet-1Billion root (real or `gsj world`); 'synthetic'
    c.data_root = ""
    c.camera = "kinect"          # 'kinect' or 'realsense'
    c.seed = 0                   # per-view seeds derive from (seed, scene, view, camera)
    c.scenes = ()                # scenes to use; empty: every scene under data_root
    c.max_views_per_scene = 0    # > 0: only the first n views of each scene
    c.test_scenes = ()           # explicit test scenes; empty: the last test_fraction of the scenes
    c.test_fraction = 0.25
    # Validation scenes, carved out of the training scenes (every choice -- tau_p, presets,
    # settings -- is made on them; test is reported once): explicit val_scenes, else the last
    # ceil(val_fraction x #training scenes), at least 1 when there are >= 2 training scenes.
    c.val_scenes = ()
    c.val_fraction = 0.15

    # Crops (gsj.records.crops).
    c.num_points = 1000          # P: points within radius_m of the grasp centre, grasp frame
    c.radius_m = 0.05            # half the gripper's maximum opening (0.1 m)
    c.crop_size = 512            # S: S x S depth crop (uint16 mm) centred on the grasp centre pixel
    c.crop_chunk = 64            # grasps cropped at once (bounds memory at S = 512)

    # After the estimator: pose NMS (graspnetAPI's 3 cm / 30 deg), then at most max_grasps per view.
    c.nms_translation_m = 0.03
    c.nms_rotation_deg = 30.0
    c.max_grasps = 0             # 0: no cap

    c.estimator = estimator_default("antipodal")
    c.labels = labels_default()

    # Stand-in views (source='synthetic').
    c.synthetic = ml_collections.ConfigDict(dict(
        num_scenes=4, num_views=3, height=96, width=128, num_grasps=12, noise_m=0.0))

    # Apache Beam (DirectRunner locally; any runner via options).
    c.beam = ml_collections.ConfigDict(dict(
        runner="DirectRunner", direct_running_mode="multi_processing", direct_num_workers=2,
        options=()))

    if preset == "quick":
        c.num_points = 512
        c.crop_size = 128
        c.estimator = estimator_default("fast")
    elif preset == "tiny":
        c.num_points = 64
        c.crop_size = 32
        c.estimator = estimator_default("fast")
        c.beam.direct_running_mode = "in_memory"
        c.beam.direct_num_workers = 1
    elif preset == "paper":
        c.test_scenes = tuple(range(85, 100))
        c.scenes = tuple(range(100))
    elif preset == "synthetic":
        c.source = "synthetic"
        c.num_points = 64
        c.crop_size = 32
        c.beam.direct_running_mode = "in_memory"
        c.beam.direct_num_workers = 1
    else:
        raise ValueError(f"unknown preset {preset!r}; choose quick, tiny, paper or synthetic")
    return c
