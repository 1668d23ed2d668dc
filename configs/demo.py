"""The main job end to end (`make demo`), on the embedded default: generated data, no downloads.

    gsj demo --out runs/demo                       # what `make demo` runs
    gsj demo --out /tmp/mini --config configs/demo.py:mini   # a miniature run (the tests use it)
    gsj demo --out runs/demo_cgn --config configs/demo.py:cgn  # the paper's setting: a trained Contact-GraspNet
    gsj demo --out runs/paper --config configs/demo.py:paper_setting  # seed 000's 4 datasets (docs/demo.md)

It runs, in-process, exactly the commands docs/ documents, one stage after another:
world -> prep (per camera) -> train (validating on the val scenes) -> eval (val + test) -> sweep
(per camera: tau_p chosen on val, reported on test) -> filter (gsj filter on one held-out view of the
first camera, with its overlay PNG) -> rect-prep -> detector-train ->
detector-eval -> REPORT.md. Each finished stage leaves OUT/.done/<stage>.json, so a second run
(or a run after an interruption) skips what is done. It prints one line per stage with its
time, then the report: per camera the paper's rule (argmax) and the validation-chosen point,
each beside the paper's row of the same camera, GraspNet AP before/after the supervisor, the
ECE, Tables I-III; then the detector table. The per-camera stages are built in
``gsj.demo.plan``: a new stage is one more ``Stage`` there.

Every stage's command is `<command> --config <file:preset> <overrides...>`; the overrides here
are plain `--config.key=value` strings, the same ones a user would type.
"""

import ml_collections


def get_config(preset=None):
    preset = preset or "default"
    c = ml_collections.ConfigDict()
    c.cameras = ("kinect", "realsense")
    c.world = "configs/world.py:quick"
    # The quick world at 24 scenes x 10 views: 15 train / 3 validation / 6 test scenes
    # (configs/prep.py's test_fraction and val_fraction), 6x the samples of the 8 x 5 preset.
    # The size was chosen from test-split lifts before the validation split existed and has
    # not been re-decided on validation (README, "Known limits").
    c.world_overrides = ("--config.num_scenes=24", "--config.num_views=10")
    c.world_workers = 2            # gsj world --workers: scenes in 2 processes (the same files as 1)
    c.prep = "configs/prep.py:quick"
    c.prep_overrides = ()
    c.train = "configs/supervisor.py:quick"
    c.train_overrides = ()
    c.sweep_overrides = ()
    c.detector = True
    c.rects = "configs/rects.py:quick"
    c.rects_overrides = ()
    c.detector_config = "configs/detector.py:quick"
    c.detector_overrides = ()
    # The paper's setting (presets cgn, cgn_mini): a learned estimator. '' = no CGN stages; else
    # world-labels (this config) -> cgn-train (cgn_train, on the train scenes of prep's split
    # rule) -> prep (a configs/prep_cgn.py preset: the contact_graspnet estimator) on that
    # checkpoint, and gsj filter with filter_config (configs/cgn.py) on it too.
    c.world_labels = "configs/world_labels.py:quick"
    c.cgn_train = ""
    c.cgn_train_overrides = ()
    c.filter_config = "configs/estimator.py:fast"
    c.filter = True                # the gsj filter stage (first camera; the single-estimator layout only)
    # 6-DOF GraspNet trained here: '' = none; else g6d-train (this config) twice, --config.network=vae
    # and =evaluator, on the train / val scenes of prep's split rule, into OUT/g6d_vae, OUT/g6d_evaluator.
    c.g6d_train = ""
    c.g6d_train_overrides = ()
    # Several estimators (paper_setting): () = one, `prep` above (records/<camera>, supervisor/<camera>,
    # stages prep-<camera>, ...). Else (name, prep config, estimator overrides) per estimator: records
    # /<name>/<camera>, supervisor/<name>/<camera>, stages prep-<camera>-<name>, train-, eval-, sweep-;
    # in the overrides {cgn}, {g6d_vae}, {g6d_evaluator} are the trained networks' workdirs.
    c.estimators = ()
    if preset == "default":
        pass
    elif preset == "one_camera":
        c.cameras = ("kinect",)
    elif preset == "mini":
        # A couple of scenes and a few steps: the end-to-end test (tests/test_demo.py).
        c.cameras = ("kinect",)
        c.world = "configs/world.py:tiny"
        c.world_overrides = ("--config.num_scenes=3",)
        c.world_workers = 1        # 3 tiny scenes: a worker process would cost more than it saves
        c.train_overrides = ("--config.model.score_input=true",)
        c.prep = "configs/prep.py:tiny"
        c.train = "configs/supervisor.py:tiny"
        c.rects = "configs/rects.py:tiny"
        c.detector_config = "configs/detector.py:tiny"
    elif preset == "cgn":
        # Contact-GraspNet trained here (configs/cgn_train.py:quick from scratch: on the validation
        # scene 5, top-50 good 0.4-2.4% against fine-tuning the imported weights' 0-1.0%, experiments/cgn-recipe/README.md;
        # nothing to import) instead of
        # the antipodal estimator, on the quick world (8 scenes x 5 views: train 0-4, val 5, test
        # 6-7) with the tiny labels (25 mm grasp points, as measured in docs/cgn.md); no detector.
        # The world's dense model PLYs (dexnet_models): labelled on the quick preset's coarse ones,
        # 38-51% of the label grasps are good by gsj's ground truth, on the dense ones 97-99%
        # (benchmarks/RESULTS.md, "targets round trip"); the quality table of docs/cgn.md is on those.
        c.world_overrides = ("--config.dexnet_models=true",)
        c.world_labels = "configs/world_labels.py:tiny"
        c.prep = "configs/prep_cgn.py:quick"
        c.cgn_train = "configs/cgn_train.py:quick"
        c.cgn_train_overrides = ("--config.init=scratch",)
        c.filter_config = "configs/cgn.py"
        c.detector = False
    elif preset == "cgn_mini":
        # The cgn path at the tiny sizes (a from-scratch tiny network; minutes on 2 cores).
        c.cameras = ("kinect",)
        c.world = "configs/world.py:tiny"
        c.world_overrides = ("--config.num_scenes=3",)
        c.world_workers = 1
        c.world_labels = "configs/world_labels.py:tiny"
        c.cgn_train = "configs/cgn_train.py:tiny"
        c.cgn_train_overrides = ("--config.max_steps=20",)
        c.filter_config = "configs/cgn.py"
        c.prep = "configs/prep_cgn.py:tiny"
        c.train = "configs/supervisor.py:tiny"
        # A 20-step tiny network gives a handful of grasps, often of one class: no class weights,
        # batches of 2.
        c.train_overrides = ("--config.model.score_input=true", "--config.loss.class_weights=none",
                             "--config.batch_size=2")
        c.detector = False
    elif preset in ("paper_setting", "paper_setting_mini"):
        # Seed 000's experiment: two learned estimators (Contact-GraspNet and 6-DOF GraspNet, each
        # trained here from scratch on the CLEAN depth of the train scenes: both trainers' default
        # data.depth = 'clean', as the paper's estimators were trained on synthetic noise-free data)
        # run on each camera's noisy sensor depth: 4 datasets (estimator x camera), a supervisor on
        # each, every pair's Tables I-III, Fig. 1 and baselines in REPORT.md. No filter / detector.
        # 6-DOF GraspNet mode 'evaluator' (VAE samples scored by the evaluator, no gradient
        # refinement): refined is ~10x slower per view (0.06 vs 0.44-0.79 views/s) and its grasps
        # ranked worse with CPU-trained evaluators (AP 7.6-9.8 vs 22.4-25.3, benchmarks/RESULTS.md,
        # "6-DOF GraspNet (issue 28)"); at the world below refined's prep alone would take ~1 h per camera.
        g6d = ("--config.estimator.graspnet6dof.vae={g6d_vae}",
               "--config.estimator.graspnet6dof.evaluator={g6d_evaluator}",
               "--config.estimator.graspnet6dof.mode=evaluator")
        cgn = ("--config.estimator.contact_graspnet.checkpoint={cgn}",)
        c.world_labels = "configs/world_labels.py:tiny"   # 25 mm grasp points, as the cgn preset
        c.filter = False
        c.detector = False
        if preset == "paper_setting":
            # The quick world at 12 scenes x 5 views, dense model PLYs: prep's rule gives train 0-6,
            # val 7-8, test 9-11 (15 test views per camera); docs/demo.md has the run-time estimate.
            c.world_overrides = ("--config.num_scenes=12", "--config.dexnet_models=true")
            c.cgn_train = "configs/cgn_train.py:quick"
            # 400 steps: twice the cgn preset's 200 (7 training scenes here, 5 there; ~2.6 s a step).
            c.cgn_train_overrides = ("--config.init=scratch", "--config.max_steps=400")
            # The quick preset's 300 steps per network (~1.7 s a step; RESULTS.md's table: 120).
            c.g6d_train = "configs/graspnet6dof_train.py:quick"
            c.estimators = (("cgn", "configs/prep_cgn.py:quick", cgn), ("g6d", "configs/prep_g6d.py:quick", g6d))
        else:
            # The same stages at the tiny sizes (tests/test_demo_paper_setting.py): 3 scenes (train 0,
            # val 1, test 2), 20-step tiny CGN, 6-step tiny 6-DOF GraspNet networks, tiny prep and
            # supervisor; such networks give few grasps, often one class: cgn_mini's supervisor settings.
            c.world = "configs/world.py:tiny"
            c.world_overrides = ("--config.num_scenes=3",)
            c.world_workers = 1
            c.cgn_train = "configs/cgn_train.py:tiny"
            # One device: its batch of 2 clouds would not split over the tests' 4 host devices.
            c.cgn_train_overrides = ("--config.max_steps=20", "--config.num_devices=1")
            c.g6d_train = "configs/graspnet6dof_train.py:tiny"
            c.estimators = (("cgn", "configs/prep_cgn.py:tiny", cgn), ("g6d", "configs/prep_g6d.py:tiny", g6d))
            c.train = "configs/supervisor.py:tiny"
            # batches of 4, not cgn_mini's 2: the global batch splits over the tests' 4 host devices
            c.train_overrides = ("--config.model.score_input=true", "--config.loss.class_weights=none",
                                 "--config.batch_size=4")
    else:
        raise ValueError(f"unknown preset {preset!r} (known: default, one_camera, mini, cgn, cgn_mini, "
                         "paper_setting, paper_setting_mini)")
    return c
