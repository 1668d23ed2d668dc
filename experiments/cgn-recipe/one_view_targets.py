"""The one-view fit against the loss's own targets: how close is the trained network to a network
that predicts exactly what its loss asks for, on the same cloud and centres?

The issue-27 oracle (recipe_oracle.py) puts at each centre the label of its NEAREST good contact
row. The loss does not ask for that grasp: with ``loss.adds_gt='candidates'`` its ADD-S term, and
its width / baseline / approach terms, pull each prediction towards the candidate (a good row
within 5 mm, rebuilt at the centre) NEAREST THE PREDICTION (``losses.candidate_adds``), so any one
of a centre's candidates is a perfect answer, and a network smooth in its input can pick the same
one for a whole neighbourhood. On the estimator's own cloud of the fitted view (``_cgn.centres``),
at the FPS centres on objects, three sets of per-centre grasps go through the same post-processing
(objects only, pose NMS 3 cm / 30 deg, best 100, top 50; recipe_oracle.top50):
- ``network``: the trained network's grasps and confidences;
- ``loss targets``: each centre's candidate matched by the network's own pose (the loss's target
  for it), confidence = the centre's training label (a good row within 5 mm whose grasp, rebuilt at
  the centre, is good: the centre check);
- ``nearest label`` (the issue's oracle on these centres): each centre's nearest row, same confidence;
and ``loss targets, network confidence`` (the targets' poses ranked by the network: the pose fit
alone). Rows: the training ones (drawn once per scene with data.label_seed, rebuilt-good).

    PYTHONPATH=. .venv/bin/python experiments/cgn-recipe/one_view_targets.py --data-root W --checkpoint RUN \\
        [--scene 0] [--camera kinect] [--view 0] [--depth clean] [--seeds 0 1 2]

Prints one JSON line per seed and one with the means and the ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [_HERE, os.path.dirname(os.path.dirname(_HERE))]   # _cgn, recipe_oracle / gsj


def main(argv=None) -> int:
    import jax.numpy as jnp
    from ml_collections import ConfigDict

    from gsj import graspnet
    from gsj.estimators.contact_graspnet import losses as cl
    from gsj.estimators.contact_graspnet import targets
    from gsj.train import cgn

    from _cgn import centres, trained_estimator, view_arguments, with_depth
    from recipe_oracle import top50

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    view_arguments(ap, (0, 1, 2))
    args = ap.parse_args(argv)

    est = trained_estimator(args.checkpoint, "one_view_targets")
    if est is None:
        return 2
    try:
        with open(os.path.join(args.checkpoint, "config.json")) as f:
            cfg = ConfigDict(json.load(f))
    except (OSError, ValueError) as e:
        print(f"one_view_targets: {os.path.join(args.checkpoint, 'config.json')}: unreadable ({type(e).__name__}); "
              "give the cgn-train workdir (its config.json holds the training rows' settings)", file=sys.stderr)
        return 2
    d, m = cfg.data, cfg.model
    placement, bins = cgn.placement_of(cfg), tuple(m.get("width_bins") or ())
    gd = float(m.gripper_depth)
    view = graspnet.load_view(args.data_root, args.scene, args.camera, args.view)
    vw = with_depth(view, args.depth)
    td = targets.default_target_config()
    rows = targets._view_rows(view, float(d.mu), gd, int(d.get("label_rows", td.label_rows)), "scene",
                              int(d.get("label_seed", 0)), "rebuilt", placement, bins, None)
    radius, k = float(d.get("radius", td.radius)), int(d.get("candidates", 16))

    def built(q, b, a, w, obj):   # object id -1 (unknown): the ground truth judges every object
        return targets.perfect_grasps(q, dict(baseline=b, approach=a, width=w), placement, bins, np.full(len(q), -1))

    per_seed = []
    for seed in args.seeds:
        cv = centres(est, vw, seed)
        out, on, c0 = cv["out"], cv["on_obj"], cv["centre"]
        idx = np.nonzero(on)[0]
        obj = np.zeros(len(idx), np.int64)              # all on objects (top50 keeps obj >= 0)
        q = out["contacts"].astype(np.float64)[idx] + c0
        conf_net = 1 / (1 + np.exp(-out["logits"][idx].astype(np.float64)))
        # the training label at each centre (nearest row) and its centre check
        tgt = targets.point_targets(q, rows, radius)
        pos = tgt["contact"] > 0
        if pos.any():
            ok, _ = targets.judge_grasps(view, built(q[pos], tgt["baseline"][pos], tgt["approach"][pos],
                                                     tgt["width"][pos], obj[pos]), float(d.mu))
            pos[np.flatnonzero(pos)[~ok]] = False
        rng = np.random.default_rng(seed + 100)
        conf_lab = np.where(pos, 0.9, 0.1) + 0.01 * rng.random(len(q))
        # the loss's target: the candidate nearest the network's own pose (candidate ADD-S)
        cand = targets.point_candidates(q, rows["contacts"], radius, k)
        cv_ = (cand >= 0) & pos[:, None]
        cj = np.where(cv_, cand, 0)
        cb, ca = rows["baseline"][cj].astype(np.float32), rows["approach"][cj].astype(np.float32)
        cw = rows["width"][cj].astype(np.float32)           # raw widths, as view_example's cand_width
        _, kk, _ = cl.candidate_adds(jnp.asarray(out["pose"][idx]), jnp.asarray(out["contacts"][idx]),
                                     jnp.asarray(cb), jnp.asarray(ca), jnp.asarray(cw), jnp.asarray(cv_), gd)
        kk = np.asarray(kk)
        r = np.arange(len(q))
        mb = np.where(pos[:, None], cb[r, kk], tgt["baseline"])
        ma = np.where(pos[:, None], ca[r, kk], tgt["approach"])
        mw = np.where(pos, rows["width"][cj[r, kk]], tgt["width"])
        g_net = built(q, out["baseline"][idx], out["approach"][idx], out["width_clamped"][idx], obj)
        g_loss = built(q, mb, ma, mw, obj)
        g_near = built(q, tgt["baseline"], tgt["approach"], tgt["width"], obj)
        res = dict(seed=seed, centres_on_objects=int(len(q)), positives=int(pos.sum()),
                   candidates_per_positive=round(float(cv_[pos].sum(1).mean()), 2) if pos.any() else 0.0)
        # before any NMS, at the positive centres: the share of grasps good under the ground truth,
        # for the matched candidate, for every candidate (the loss's admissible answers) and the nearest row
        if pos.any():
            pi = np.flatnonzero(pos)
            every = cv_[pi]
            pr, pk = np.nonzero(every)
            g_all = built(q[pi][pr], cb[pi][pr, pk], ca[pi][pr, pk], cw[pi][pr, pk], obj[pi][pr])
            res["good_at_positives"] = dict(
                matched=round(float(targets.judge_grasps(view, g_loss[pi], float(d.mu))[0].mean()), 3),
                every_candidate=round(float(targets.judge_grasps(view, g_all, float(d.mu))[0].mean()), 3),
                nearest=round(float(targets.judge_grasps(view, g_near[pi], float(d.mu))[0].mean()), 3),
                network=round(float(targets.judge_grasps(view, g_net[pi], float(d.mu))[0].mean()), 3))
        for name, g, s in (("network", g_net, conf_net), ("loss targets", g_loss, conf_lab),
                           ("nearest label", g_near, conf_lab), ("loss targets, network confidence", g_loss, conf_net)):
            t, kept = top50(vw, g, s, obj)
            res[name] = dict(top50=round(t, 3), nms_kept=kept)
        per_seed.append(res)
        print(json.dumps(res), flush=True)
    mean = {n: round(float(np.mean([r[n]["top50"] for r in per_seed])), 3)
            for n in ("network", "loss targets", "nearest label", "loss targets, network confidence")}
    print(json.dumps(dict(seeds=args.seeds, mean_top50=mean,
                          ratio_to_loss_targets=round(mean["network"] / max(mean["loss targets"], 1e-9), 3),
                          ratio_to_nearest_label=round(mean["network"] / max(mean["nearest label"], 1e-9), 3))),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
