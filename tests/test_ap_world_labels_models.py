"""``gsj world-labels`` labels every model under models/ by default (graspnet-baseline's
``load_grasp_labels`` opens all of them), ``--only-scene-models`` only those some scene uses."""

import shutil

import pytest

from gsj import configlib, graspnet
from gsj.cli import main
from gsj.labelling.world_labels import label_world, model_ids
from world_fixtures import REPO, tiny_config


@pytest.mark.slow
def test_every_model_is_labelled_unless_only_scene_models(tmp_path):
    from gsj.world.generate import generate_world

    root = tmp_path / "world"
    generate_world(tiny_config(num_scenes=1, num_views=1, num_models=4, min_objects=2, max_objects=2,
                               cameras="('kinect',)"), root, progress=False)
    used = sorted(int(i) for i in graspnet.read_object_ids(root, 0))
    assert model_ids(root) == [0, 1, 2, 3] and len(used) == 2
    only = tmp_path / "only"
    shutil.copytree(root, only)
    cfg = configlib.load_config(str(REPO / "configs" / "world_labels.py") + ":tiny")
    s = label_world(root, cfg)
    assert s["objects"] == 4 and sorted(int(p.name[:3]) for p in (root / "grasp_label").glob("*_labels.npz")) == [0, 1, 2, 3]
    assert main(["world-labels", "--root", str(only), "--config", str(REPO / "configs" / "world_labels.py") + ":tiny",
                 "--only-scene-models"]) == 0
    assert sorted(int(p.name[:3]) for p in (only / "grasp_label").glob("*_labels.npz")) == used
    # the labels of a model a scene uses are the same either way
    for oid in used:
        name = f"grasp_label/{oid:03d}_labels.npz"
        assert (root / name).read_bytes() == (only / name).read_bytes()
