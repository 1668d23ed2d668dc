"""The main job end to end (`make demo`), on the embedded default: generated data, no downloads.

    gsj demo --out runs/demo                       # what `make demo` runs
    gsj demo --out /tmp/mini --config configs/demo.py:mini   # a miniature run (the tests use it)

It runs, in-process, exactly the commands the README documents, one stage after another:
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
    if preset == "default":
        pass
    elif preset == "one_camera":
        c.cameras = ("kinect",)
    elif preset == "mini":
        # A couple of scenes and a few steps: the end-to-end test (tests/test_demo.py).
        c.cameras = ("kinect",)
        c.world = "configs/world.py:tiny"
        c.world_overrides = ("--config.num_scenes=3",)
        c.train_overrides = ("--config.model.score_input=true",)
        c.prep = "configs/prep.py:tiny"
        c.train = "configs/supervisor.py:tiny"
        c.rects = "configs/rects.py:tiny"
        c.detector_config = "configs/detector.py:tiny"
    else:
        raise ValueError(f"unknown preset {preset!r} (known: default, one_camera, mini)")
    return c
