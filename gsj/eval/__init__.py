"""Evaluation: per-grasp predictions, threshold sweeps, the paper's tables, plots.

Modules (import them directly; this file stays light):
  predict  -- run a trained supervisor over a split, save/load ``predictions/<split>.npz``
  sweep    -- one jitted computation of Tables I-III over tau_score x tau_mu x tau_p
  tables   -- operating points, Table I/II/III rows, Fig. 1 cross-score matrix, md/CSV text,
              the paper's reference numbers
  plots    -- PNG figures (cross-score matrix, PR curves, heatmaps, training curves)
  baselines -- simpler filters at the supervisor's kept count (est score, classifiers on the
              grasp's own numbers, other supervisors) and ROC AUC
  reports  -- the output directories of ``gsj sweep`` and ``gsj dataset-report``
"""
