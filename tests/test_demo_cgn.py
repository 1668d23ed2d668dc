"""The demo's Contact-GraspNet presets (configs/demo.py:cgn, cgn_mini): their stage plan.

The end-to-end cgn_mini run is mentioned in docs/cgn.md; here: cgn-train sees only the training
scenes of prep's split rule (never the scenes the supervisor is tested on), prep and filter get
the trained checkpoint, and the other presets' plans have no CGN stage.
"""

from pathlib import Path

from gsj import configlib
from gsj.demo import plan


def _stages(preset):
    return {s.name: s for s in plan(configlib.load_config(f"configs/demo.py:{preset}"), Path("/tmp/out"))}


def test_cgn_train_sees_only_the_training_scenes():
    st = _stages("cgn")
    # quick world: 8 scenes; prep's rule: test = last ceil(0.25 * 8) = 2 (6, 7), val = last
    # ceil(0.15 * 6) = 1 of the rest (5), train 0-4.
    argv = st["cgn-train"].argv
    assert "--config.data.train_scenes=(0, 1, 2, 3, 4)" in argv
    assert "--config.data.val_scenes=(5,)" in argv
    assert "--config.data.data_root=/tmp/out/world" in argv
    names = list(st)
    assert names.index("world") < names.index("world-labels") < names.index("cgn-train") < names.index("prep-kinect")
    # 3 scenes (cgn_mini): train 0, val 1, test 2.
    mini = _stages("cgn_mini")["cgn-train"].argv
    assert "--config.data.train_scenes=(0,)" in mini and "--config.data.val_scenes=(1,)" in mini


def test_prep_and_filter_use_the_trained_checkpoint():
    st = _stages("cgn")
    for cam in ("kinect", "realsense"):
        argv = st[f"prep-{cam}"].argv
        assert argv[argv.index("--config") + 1].endswith("configs/prep_cgn.py:quick")
        assert "--config.estimator.contact_graspnet.checkpoint=/tmp/out/cgn" in argv
    f = st["filter-kinect"].argv
    assert f[f.index("--config") + 1].endswith("configs/cgn.py")
    assert "--config.contact_graspnet.checkpoint=/tmp/out/cgn" in f
    # world-labels writes into the world: a rerun resumes it, never deletes the world.
    wl = st["world-labels"]
    assert wl.keep_partial and wl.resume_argv == ("--resume",) and wl.output != Path("/tmp/out/world")


def test_other_presets_have_no_cgn_stage():
    for preset in ("default", "one_camera", "mini"):
        st = _stages(preset)
        assert "cgn-train" not in st and "world-labels" not in st
        assert not any("contact_graspnet" in a for s in st.values() for a in s.argv)


def test_prep_cgn_config_is_prep_with_the_cgn_estimator():
    base = configlib.load_config("configs/prep.py:quick")
    cgn = configlib.load_config("configs/prep_cgn.py:quick")
    assert cgn.estimator.name == "contact_graspnet"
    assert cgn.estimator.contact_graspnet.checkpoint == ""
    assert {k: v for k, v in cgn.items() if k != "estimator"} == {k: v for k, v in base.items() if k != "estimator"}
