"""Oracle ceilings of the 6-DOF GraspNet estimator: can this recipe beat antipodal at all?

    .venv/bin/python experiments/g6d-recipe/oracle.py --data-root W --vae VAE --evaluator EVAL --scenes 4 5 \
        [--samples 32 200] [--label-positives 16 100] [--cameras kinect realsense] [--depths clean noisy] [--out o.json]

Every estimator below is the ``graspnet6dof`` estimator (gsj.estimators.graspnet6dof) with only its
per-object candidates replaced (``GraspNet6DofEstimator.candidates``, the seam): the segmentation
of the observed depth, the openings from the object's slab, min score, pose NMS, the per-object
and per-view caps and the ordering are the estimator's own, and benchmarks/g6d_quality.py's
``quality`` scores every one of them the same way (top-50 good, AP, overconfident fraction) on
the held-out views, on the clean and the noisy depth:

- ``oracle_a_vae+truth`` (perfect evaluator): the trained VAE's ``--samples`` grasps per object
  (the sampler's own draw, the same rng as g6d_sampler), each scored 1 if it is good by gsj's
  ground truth (``evaluate_view_grasps`` of the grasp as the estimator builds it, opening
  included: force closure at mu <= 0.4 and no collision), else 0. Is the sampler's coverage
  enough to beat antipodal?
- ``oracle_b_labels+evaluator`` (perfect sampler): per object ``--label-positives`` of its dense
  labels' good cells in this scene (gsj.train.graspnet6dof.scene_cells: force closure at
  friction <= 0.4 and no collision, as the networks were trained) and as many of its bad cells,
  at the networks' canonical depth, posed in the camera frame, scored by the trained evaluator
  (its probability, on the object's cloud drawn as the estimator draws it). Does it rank?
- ``oracle_c_labels+truth`` (both perfect): the same label grasps scored by the ground truth: the
  ceiling of the estimator's post-processing on label grasps.
- beside them, in the same run: ``g6d_evaluator`` (the trained VAE + evaluator, at the first
  budget only: at 200 it costs 600 PointNet++ passes a view) and ``antipodal``.

Each at the candidate budgets per object given (``name@N``: N candidates per object; the label
grasps' N = 2 x ``--label-positives``, half good by the labels, paired with ``--samples``).

Binary scores tie; the stable orders of NMS and the caps then keep the candidates' draw order
(the VAE's latents, the labels' seeded subset). Prints the table (one block per depth and camera)
and one JSON line; ``--out`` also writes that JSON.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import g6d_quality  # noqa: E402

from gsj import configlib, graspnet  # noqa: E402
from gsj.estimators import make_estimator  # noqa: E402
from gsj.estimators.graspnet6dof import GraspNet6DofEstimator  # noqa: E402
from gsj.grasps.array import make_grasps  # noqa: E402
from gsj.labels.evaluate import evaluate_view_grasps  # noqa: E402
from gsj.train import graspnet6dof as g6t  # noqa: E402

MU = 0.4   # the estimator's "good" (g6d_quality.good_mask) and the labels' (g6d-train's data.mu)
_SCORE_FNS: dict = {}


def evaluator_score_fn(ecfg):
    """jit(params, points (N, 3), R (S, 3, 3), t (S, 3)) -> (S,) the evaluator's probability."""
    if ecfg not in _SCORE_FNS:
        import jax

        from gsj.models import graspnet6dof as g6d
        ev, cp = g6d.GraspEvaluator(ecfg), np.asarray(ecfg.control_points())
        _SCORE_FNS[ecfg] = jax.jit(lambda p, pts, R, t: jax.nn.sigmoid(g6d.evaluate_grasps(ev, p, pts, R, t, cp)))
    return _SCORE_FNS[ecfg]


class OracleEstimator(GraspNet6DofEstimator):
    """The graspnet6dof estimator with its candidates from ``source`` ('vae' or 'labels') scored
    by ``scorer`` ('truth', or 'evaluator' for label grasps)."""

    def __init__(self, settings, *, source: str, scorer: str, label_positives: int = 16):
        s = copy.deepcopy(settings)
        s.mode = "sampler" if scorer == "truth" else "evaluator"   # the networks it loads
        super().__init__(s)
        self.source, self.scorer, self.label_positives = source, scorer, int(label_positives)

    def label_grasps(self, view, object_id: int, rng):
        """(R, t) camera frame: up to label_positives good and as many bad label cells of the object."""
        k = int(np.flatnonzero(np.asarray(view.object_ids) == object_id)[0])
        cells = g6t.scene_cells(view.root, view.scene, view.object_ids, mu=MU, depth0=float(self.vcfg.depth),
                                max_cells=4000, seed=0)[k]
        n_pos = min(self.label_positives, len(cells.good_t))
        n_neg = min(n_pos, len(cells.bad_t))
        pos = rng.choice(len(cells.good_t), size=n_pos, replace=False)
        neg = rng.choice(len(cells.bad_t), size=n_neg, replace=False)
        R = np.concatenate([cells.good_R[pos], cells.bad_R[neg]])
        t = np.concatenate([cells.good_t[pos], cells.bad_t[neg]])
        return g6t.posed(R, t, view.poses[k])

    def truth(self, view, object_id: int, points, R, t) -> np.ndarray:
        """1.0 where the grasp, built as __call__ builds it, is good by the ground truth, else 0.0."""
        g = make_grasps(R, t, self.openings(points, R, t), heights=self.gripper.height,
                        depths=float(self.vcfg.depth), object_ids=object_id)
        r = evaluate_view_grasps(g, view, graspnet.load_meshes(view.root, view.object_ids))
        return g6d_quality.good_mask(r).astype(np.float64)

    def candidates(self, view, object_id, points, rng):
        if self.source == "vae":
            R, t, score = self.object_grasps(points, rng)          # mode sampler: the VAE's draw
        else:
            R, t = self.label_grasps(view, object_id, rng)
            if len(t) and self.scorer == "evaluator":
                n, m = int(self.vcfg.num_points), len(points)       # the cloud as object_grasps draws it
                idx = rng.permutation(m)[:n] if m >= n else np.concatenate([rng.permutation(m), rng.integers(0, m, n - m)])
                pts = np.asarray(points, np.float64)[idx]
                c = pts.mean(axis=0)
                pad = np.resize(np.arange(len(t)), 2 * self.label_positives)   # one shape: one compile
                score = np.asarray(evaluator_score_fn(self.ecfg)(self.eparams, (pts - c).astype(np.float32),
                                                                 R[pad].astype(np.float32), (t[pad] - c).astype(np.float32)),
                                   np.float64)[:len(t)]
            else:
                score = np.zeros(len(t))
        if self.scorer == "truth" and len(t):
            score = self.truth(view, object_id, points, R, t)
        return R, t, score


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The world, networks, views and candidate budgets (this script's and coverage.py's)."""
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--vae", required=True)
    ap.add_argument("--evaluator", required=True)
    ap.add_argument("--scenes", type=int, nargs="+", required=True)
    ap.add_argument("--cameras", nargs="+", default=["kinect", "realsense"])
    ap.add_argument("--samples", type=int, nargs="+", default=[32, 200],
                    help="candidate budgets per object: VAE latents (g6d_quality's --samples; 200 the estimator's default)")
    ap.add_argument("--label-positives", type=int, nargs="+", default=[16, 100],
                    help="label positives per object (and as many negatives), one per --samples (the same budget)")


def parse_args(ap: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    args = ap.parse_args(argv)
    if len(args.samples) != len(args.label_positives):
        ap.error("give one --label-positives per --samples")
    return args


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    ap.add_argument("--depths", nargs="+", default=["clean", "noisy"])
    ap.add_argument("--no-trained", action="store_true", help="skip g6d_evaluator and antipodal")
    ap.add_argument("--out")
    args = parse_args(ap, argv)
    ests = {}
    if not args.no_trained:
        ests["antipodal"] = make_estimator("antipodal", configlib.load_config(str(REPO / "configs" / "estimator.py")))
    for n, lp in zip(args.samples, args.label_positives):
        c = configlib.load_config(f"{REPO / 'configs' / 'graspnet6dof.py'}:evaluator")
        s = c.graspnet6dof
        s.vae, s.evaluator, s.num_samples = args.vae, args.evaluator, int(n)
        if not args.no_trained and n == args.samples[0]:   # the trained pipeline at the first budget only
            ests[f"g6d_evaluator@{n}"] = make_estimator(None, c)
        ests[f"oracle_a_vae+truth@{n}"] = OracleEstimator(s, source="vae", scorer="truth")
        ests[f"oracle_b_labels+evaluator@{2 * lp}"] = OracleEstimator(s, source="labels", scorer="evaluator",
                                                                      label_positives=lp)
        ests[f"oracle_c_labels+truth@{2 * lp}"] = OracleEstimator(s, source="labels", scorer="truth",
                                                                  label_positives=lp)
    rows = g6d_quality.quality(ests, args.data_root, args.scenes, args.cameras, args.depths,
                               out=lambda line: print(line, flush=True))
    rec = {"vae": args.vae, "evaluator": args.evaluator, "scenes": args.scenes, "samples": args.samples,
           "label_positives": args.label_positives, "rows": {"/".join(k): v for k, v in rows.items()}}
    print(json.dumps(rec))
    if args.out:
        Path(args.out).write_text(json.dumps(rec, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
