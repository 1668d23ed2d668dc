"""Every notebooks/*.ipynb runs top to bottom with nbclient on a small real run's artifacts.

The run is the mini demo (conftest.mini_demo: real world, prep, trained supervisor with
predictions and sweep, trained detector and its evaluation). Each notebook's first cell holds
its parameters (``workdir = ...``); the test replaces that cell's source to point into the run.
A new notebook needs a builder: an entry in BUILDERS (name stem -> function(mini_demo)
returning the first cell's new source), or a module ``tests/_nb_<stem>.py`` defining
``params(mini_demo) -> str``.
"""

import json
from pathlib import Path

import nbformat
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))


def _check_table1(workdir: Path) -> None:
    """Table I of the sweep lists the records' splits with the prep's counts."""
    from gsj.records import class_counts
    records = json.loads((workdir / "config.json").read_text())["data"]["records_dir"]
    t1 = json.loads((workdir / "sweep" / "sweep.json").read_text())["table1"]
    for split in ("train", "test"):
        c = class_counts(records, split)
        assert (t1[split]["n_total"], t1[split]["n_confident"], t1[split]["n_overconfident"]) == \
            (c["total"], c["confident"], c["overconfident"])


def _dataset_params(demo) -> str:
    wd = demo[1] / "supervisor" / demo[0].cameras[0]
    _check_table1(wd)
    return f"workdir = {str(wd)!r}\nrecords_dir = None\n"


def _supervisor_params(demo) -> str:
    return f"workdir = {str(demo[1] / 'supervisor' / demo[0].cameras[0])!r}\nsplit = 'test'\n"


def _detector_params(demo) -> str:
    return f"workdir = {str(demo[1] / 'detector')!r}\nsplit = 'test'\n"


BUILDERS = {"01_dataset": _dataset_params, "02_supervisor": _supervisor_params, "03_detector": _detector_params}


def test_notebooks_exist():
    assert {"01_dataset", "02_supervisor"} <= {p.stem for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_committed_clean(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    first = nb.cells[0]
    assert first.cell_type == "code" and "workdir" in first.source, "first cell must hold the workdir parameter"
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name} is committed with outputs"


@pytest.mark.xdist_group("demo")  # runs on the mini demo's real artifacts (conftest.mini_demo)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, mini_demo, tmp_path, monkeypatch):
    from nbclient import NotebookClient

    # the kernel inherits the environment: conftest's MPLBACKEND=Agg would hide plt.show() figures
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")

    builder = BUILDERS.get(path.stem)
    if builder is None:
        import importlib
        try:
            builder = importlib.import_module(f"_nb_{path.stem}").params
        except ImportError:
            pytest.fail(f"{path.name}: no artifact builder: add tests/_nb_{path.stem}.py with "
                        "params(mini_demo) -> first-cell source, or an entry in BUILDERS")
    nb = nbformat.read(path, as_version=4)
    nb.cells[0].source = builder(mini_demo)
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    images = sum(1 for c in nb.cells if c.cell_type == "code" for o in c.outputs
                 if o.output_type == "display_data" and "image/png" in o.get("data", {}))
    # 01: Fig. 1 per split + crops per class; 02: curves, PR, heatmap, precision@k, reliability + crops
    assert images >= {"01_dataset": 4, "02_supervisor": 6}.get(path.stem, 1), f"{path.name} showed {images} figures"
    text = json.dumps([c.outputs for c in nb.cells if c.cell_type == "code"])
    if path.stem == "01_dataset":
        assert "Table I" in text and "paper: kinect - test" in text
    if path.stem == "02_supervisor":
        assert "Table II" in text and "Table III" in text and "| removed but confident |" in text
        assert "(validation-chosen)" in text and "GraspNet AP before / after the supervisor" in text
        assert "ECE = " in text and "| estimator |" in text and "| re-ranked |" in text
