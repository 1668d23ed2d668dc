"""``gsj filter`` throughput: grasps/s end to end on one view next to the bare supervisor forward pass.

    .venv/bin/python benchmarks/filter.py [--paper-grasps 2] [--paper-batch 1] [--reps 5] [--skip-paper]

One generated view (``configs/world.py:tiny``, one scene, one kinect view at resolution 0.5:
640 x 360) and its grasps from the ``fast`` antipodal estimator after pose NMS, as prep makes
them. For the ``quick`` sizes (prep quick P=512, S=128 -> supervisor quick, batch 8) and the
``paper`` sizes (P=1000, S=512, the full-width kinect preset, at --paper-batch: grasps/s do
not depend on it, and one batch-4 forward pass is ~0.8 TFLOP) it writes a supervisor
workdir (config.json, an orbax checkpoint of the initial weights: throughput does not depend on
their values, and a records prep.json with the crop settings) and loads it with
``gsj.supervise.load``, the code gsj filter runs. Timed, alternately (``_common.interleaved``),
after one warm-up call each:

  filter    read the depth PNG and camK.npy + ``Supervisor.p_overconfident`` (checks, the
            records' crops, the jitted forward in fixed batches): what gsj filter does per view
  forward   ``Supervisor.forward`` on the same grasps' crops, computed once before: the bare
            supervisor forward pass on the same batch (the floor: filter cannot be faster)

quick: all the view's grasps; paper: the first --paper-grasps (a paper forward pass on 2 CPU
cores takes seconds). Figures are medians; ratio = filter grasps/s / forward grasps/s (1.0
means the crops cost nothing). Prints one JSON line (last line).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _common  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZES = {  # name -> (supervisor preset, prep num_points, prep crop_size)
    "quick": ("quick", 512, 128),
    "paper": ("kinect", 1000, 512),
}


def make_view(tmp: Path):
    """(data root, grasps (N, 17)) of one generated kinect view and its fast-estimator grasps after NMS."""
    import numpy as np

    from gsj.cli import main
    from gsj.estimators.base import default_config, make_estimator
    from gsj.grasps.nms import nms_grasps
    from gsj.graspnet import load_view

    root = tmp / "world"
    rc = main(["world", "--config", str(ROOT / "configs/world.py:tiny"), "--out", str(root), "--config.num_scenes=1",
               "--config.num_views=1", "--config.resolution=0.5", "--config.cameras=kinect"])
    assert rc == 0, "gsj world failed"
    view = load_view(root, 0, "kinect", 0)  # the estimator needs the label image (as in gsj filter --config)
    g = make_estimator(None, default_config("fast"))(view, np.random.default_rng(0))
    return root, g[nms_grasps(g, 0.03, 30.0)]


def make_workdir(tmp: Path, size: str, batch_size: int | None = None) -> Path:
    """A supervisor workdir of the preset's shapes with its initial weights as checkpoint step 0."""
    import jax

    from gsj import atomic, configlib
    from gsj.models import supervisor as sup
    from gsj.train import checkpoints as ck
    from gsj.train import loop

    preset, P, S = SIZES[size]
    records = tmp / f"records_{size}"
    atomic.write_json(records / "prep.json", dict(camera="kinect", status="done", splits={}, config=dict(
        radius_m=0.05, num_points=P, crop_size=S, seed=0, camera="kinect", nms_translation_m=0.03,
        nms_rotation_deg=30.0, max_grasps=0)))
    cfg = configlib.load_config(str(ROOT / f"configs/supervisor.py:{preset}"))
    over = {"data.records_dir": str(records)}
    if batch_size:
        over["batch_size"] = str(batch_size)
    cfg = loop.resolve_input_sizes(configlib.apply_overrides(cfg, over, source="benchmark"))
    wd = tmp / f"sup_{size}"
    wd.mkdir()
    atomic.write_text(wd / "config.json", configlib.config_to_json(cfg))
    model = sup.from_config(cfg.model)
    tx, sched = loop.make_optimizer(cfg.optim, 1)
    state = loop.init_state(model, tx, sched, int(cfg.seed), cfg.data.num_points, cfg.data.crop_size)
    manager = ck.make_manager(wd)
    ck.save(manager, 0, jax.device_get(state), None, force=True)
    ck.wait(manager)
    manager.close()
    return wd


def measure(tmp: Path, root: Path, grasps, size: str, reps: int, batch_size: int | None = None) -> dict:
    import time

    import numpy as np

    from gsj import supervise

    wd = make_workdir(tmp, size, batch_size)
    t0 = time.perf_counter()
    sup = supervise.load(wd, tau_p=0.5)
    load_s = time.perf_counter() - t0
    view = supervise.read_view(root, 0, "kinect", 0)
    c = sup.crops(view.depth_m, view.K, grasps)
    g = grasps[c["supervised"]]  # every grasp the filter can supervise (the batch of both)
    inputs = {k: c[k][c["supervised"]] for k in ("points", "mask", "choose", "depth", "grasp")}
    t0 = time.perf_counter()
    p_first = sup.p_overconfident(view.depth_m, view.K, g)  # compiles the forward
    first_s = time.perf_counter() - t0
    assert np.array_equal(p_first, sup.forward(inputs)), "filter and forward disagree on the same grasps"

    def filter_view():
        v = supervise.read_view(root, 0, "kinect", 0)
        sup.p_overconfident(v.depth_m, v.K, g)

    times = _common.interleaved({"filter": filter_view, "forward": lambda: sup.forward(inputs)}, reps=reps)
    f_s, b_s = _common.median(times["filter"]), _common.median(times["forward"])
    return {"grasps": int(len(g)), "image": f"{view.shape[1]}x{view.shape[0]}", "batch_size": sup.batch_size,
            "num_points": int(sup.cfg.data.num_points), "crop_size": int(sup.cfg.data.crop_size),
            "records_num_points": sup.crop["num_points"], "records_crop_size": sup.crop["crop_size"],
            "reps": reps, "load_s": round(load_s, 2), "first_call_s": round(first_s, 2),
            "filter_s_per_view": f_s, "forward_s": b_s,
            "filter_grasps_per_s": len(g) / f_s, "forward_grasps_per_s": len(g) / b_s}


def main(argv=None) -> int:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paper-grasps", type=int, default=2, help="grasps at the paper sizes")
    ap.add_argument("--paper-batch", type=int, default=1,
                    help="forward batch at the paper sizes (the preset trains with 4; a batch-4 forward is ~0.8 TFLOP)")
    ap.add_argument("--reps", type=int, default=_common.REPS, help="timed reps after the warm-up")
    ap.add_argument("--skip-paper", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gsj_bench_filter_") as d:
        tmp = Path(d)
        root, grasps = make_view(tmp)
        figures = {"quick": measure(tmp, root, grasps, "quick", args.reps)}
        if not args.skip_paper:
            figures["paper"] = measure(tmp, root, np.asarray(grasps)[: args.paper_grasps], "paper", args.reps,
                                       args.paper_batch)
    baseline = {k: {"forward_grasps_per_s": v["forward_grasps_per_s"]} for k, v in figures.items()}
    ratio = {f"{k}_filter_over_forward": v["filter_grasps_per_s"] / v["forward_grasps_per_s"] for k, v in figures.items()}
    _common.emit("filter", figures, baseline, ratio)
    return 0


if __name__ == "__main__":
    sys.exit(main())
