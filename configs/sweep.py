"""Threshold sweep of a trained supervisor's predictions (Tables I-III over a grid, plots).

Run:   gsj sweep --workdir DIR [--config configs/sweep.py] [--config.min_recall_confident=0.6]
Needs: DIR/predictions/test.npz, val.npz and train.npz (written by `gsj eval --workdir DIR`;
without train.npz the classifier baselines are skipped, with a printed note).
Prints the paper's operating point (tau_score 0.4, tau_mu 0.4, argmax) first, then the point
whose tau_p was chosen on the validation predictions, both measured on test:
    paper point: labelled N, confident X % -> after filtering Y % (remaining R) ...
    chosen point (tau_p chosen on val): ...
then GraspNet AP (graspnetAPI's protocol) of the estimator's ranking, the re-ranking by
est_score x (1 - p) and the filters, and the ECE of p; writes DIR/sweep/ (SUMMARY.md,
table*.md/.csv, graspnet_ap.md/.csv, calibration.md/.csv, grid.npz, fig1_cross_score.png,
pr_curves.png, heatmap_confident_rate.png, graspnet_precision_at_k.png, reliability.png,
sweep.json; the validation-chosen tau_p is sweep.json["chosen"]["tau_p"], split "val").
Presets: (none) the issue's default grid; "coarse": tau_score and tau_p in steps of 0.1.
"""

import ml_collections
import numpy as np


def get_config(preset=None):
    cfg = ml_collections.ConfigDict()
    cfg.split = "test"          # the split reported (once)
    cfg.choose_split = "val"    # the split tau_p is chosen on (validation scenes, carved from training)
    # "ladder" (graspnetAPI mu ladder, the paper's) or "continuous" (min over contacts, inf = none)
    cfg.friction = "ladder"
    cfg.tau_score = tuple(float(v) for v in np.round(np.arange(21) * 0.05, 2))
    cfg.tau_mu = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    cfg.tau_p = tuple(float(v) for v in np.round(np.arange(101) * 0.01, 2))
    # The paper's operating point; must lie on the grids above.
    cfg.paper_point = ml_collections.ConfigDict(dict(tau_score=0.4, tau_mu=0.4, tau_p=0.5))
    # Chosen point: the tau_p maximising the confident rate after filtering with
    # recall(confident) >= this (at the paper's tau_score, tau_mu).
    cfg.min_recall_confident = 0.5
    cfg.n_score_bins = 10
    cfg.calibration_bins = 10   # equal bins of p for the reliability diagram / ECE
    # Baselines at the supervisor's kept count (gsj/eval/baselines.py): the classifiers on the
    # grasp's own numbers are fitted on fit_split's predictions (DIR/predictions/train.npz, written
    # by `gsj eval`), their hyper-parameters chosen on choose_split by ROC AUC from these grids.
    cfg.fit_split = "train"
    # height: the height-above-the-table feature (needs the data root's camera poses); false: 5 numbers.
    cfg.baselines = ml_collections.ConfigDict(dict(
        seed=0, height=True, logistic_C=(0.01, 0.1, 1.0, 10.0), trees_max_depth=(2, 3, 5), trees_max_iter=(50, 200),
        trees_learning_rate=0.1))
    if preset in (None, "", "default"):
        return cfg
    if preset == "coarse":
        cfg.tau_score = tuple(float(v) for v in np.round(np.arange(11) * 0.1, 1))
        cfg.tau_p = tuple(float(v) for v in np.round(np.arange(11) * 0.1, 1))
        return cfg
    raise ValueError(f"unknown preset {preset!r} (known: default, coarse)")
