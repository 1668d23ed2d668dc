"""Shared test fixture: a tiny generated world (2 scenes x 2 views x 2 cameras, 320x180).

Use from any test module:

    from world_fixtures import tiny_world

    @pytest.fixture(scope="module")
    def world_root(tmp_path_factory):
        return tiny_world(tmp_path_factory)

The world is generated once per test process (about 1-2 s) and must not be modified; copy
it (``shutil.copytree``) to change files.
"""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WORLD_CONFIG = str(REPO / "configs" / "world.py")
_CACHE: dict[str, Path] = {}


def tiny_config(**overrides):
    """The ``tiny`` preset of configs/world.py with keyword overrides (a locked ConfigDict)."""
    from gsj import configlib

    cfg = configlib.load_config(f"{WORLD_CONFIG}:tiny")
    return configlib.apply_overrides(cfg, {k: str(v) for k, v in overrides.items()}, source="tiny")


def tiny_world(tmp_path_factory) -> Path:
    """Root of a tiny world in the GraspNet-1Billion layout (generated once per process)."""
    key = str(tmp_path_factory.getbasetemp())
    if key not in _CACHE:
        from gsj.world.generate import generate_world

        root = tmp_path_factory.mktemp("tiny_world") / "world"
        generate_world(tiny_config(), root, progress=False)
        _CACHE[key] = root
    return _CACHE[key]


def labelled_box_world(tmp_path_factory) -> Path:
    """Root of a 1 scene x 2 views x 2 cameras world of one generated box, labelled (dense labels on
    the full 300 x 12 x 4 grid + collision labels; configs/world_labels.py:tiny), once per process.
    Must not be modified."""
    key = "box:" + str(tmp_path_factory.getbasetemp())
    if key not in _CACHE:
        from gsj import configlib
        from gsj.labelling.world_labels import label_world
        from gsj.world.generate import generate_world

        cfg = tiny_config(num_scenes=1, num_models=1, min_objects=1, max_objects=1)
        cfg.families = ("box",)
        root = tmp_path_factory.mktemp("box_world") / "world"
        generate_world(cfg, root, progress=False)
        label_world(root, configlib.load_config(str(REPO / "configs" / "world_labels.py") + ":tiny"))
        _CACHE[key] = root
    return _CACHE[key]
