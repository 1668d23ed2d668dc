"""Two estimators on the same held-out views, compared view by view with the scene as the unit
(gsj.eval.paired.paired_by_scene: the mean over scenes of the per-scene mean difference in top-50
good, or with --figure ap in AP (graspnetAPI's, per view), its Student-t interval, the views above /
level / below).

    .venv/bin/python experiments/cgn-world/paired.py A.json ROW_A B.json ROW_B [--level 0.95] [--figure top50|ap]

A.json / B.json: a results file of benchmarks/cgn_train_quality.py (--out) or a log whose last JSON
line holds benchmarks/g6d_quality.py's "rows"; ROW_A / ROW_B: the estimators' row names (e.g.
'restart x16+cc', 'antipodal'). One line per camera and depth both files hold, one per depth with
the cameras pooled ('both': each scene's views of both cameras), then one JSON line.
The files must have run on the same views (the same scenes of the same world).
"""

from __future__ import annotations

import argparse
import json
import sys

from gsj.errors import GsjError
from gsj.eval.paired import paired_by_scene


def load_rows(path: str) -> dict:
    """The "rows" of a quality results file (one JSON object, or the last JSON line of a log)."""
    try:
        text = open(path, encoding="utf-8").read()
    except OSError as e:
        raise GsjError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError:
        raise GsjError(f"{path}: not a text file (give a quality results JSON)") from None
    for chunk in [text] + text.splitlines()[::-1]:
        try:
            d = json.loads(chunk)
        except ValueError:
            continue
        if isinstance(d, dict) and isinstance(d.get("rows"), dict):
            return d["rows"]
    raise GsjError(f"{path}: no quality results in it (a JSON object with 'rows', as cgn_train_quality.py --out writes)")


def per_view(rows: dict, path: str, name: str, figure: str = "top50") -> dict:
    """{(camera, depth): (FIGURE_per_view, scene_per_view)} of row ``name``."""
    out = {}
    for key, r in rows.items():
        est, _, rest = key.partition("/")
        if est == name:
            if f"{figure}_per_view" not in r:
                raise GsjError(f"{path}: row {key!r} has no per-view {figure} (written before they were kept); "
                               "rerun its benchmark")
            out[tuple(rest.split("/"))] = (r[f"{figure}_per_view"], r["scene_per_view"])
    if not out:
        names = sorted({k.partition("/")[0] for k in rows})
        raise GsjError(f"{path}: no row {name!r}; it has {', '.join(names)}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a_file")
    ap.add_argument("a_row")
    ap.add_argument("b_file")
    ap.add_argument("b_row")
    ap.add_argument("--level", type=float, default=0.95)
    ap.add_argument("--figure", choices=("top50", "ap"), default="top50", help="top-50 good or AP (%%) per view")
    args = ap.parse_args(argv)
    if not 0.0 < args.level < 1.0:
        ap.error(f"--level {args.level}: give a confidence level in (0, 1)")
    try:
        a = per_view(load_rows(args.a_file), args.a_file, args.a_row, args.figure)
        b = per_view(load_rows(args.b_file), args.b_file, args.b_row, args.figure)
        common = [k for k in a if k in b]
        if not common:
            raise GsjError(f"{args.a_file} and {args.b_file}: no camera and depth in common")
        res = {}
        print(f"| camera | depth ({args.figure}) | scenes / views | {args.a_row} | {args.b_row} | difference "
              f"({100 * args.level:.0f}% interval over scenes) | p | views above / level / below |")
        print("|---|---|---|---|---|---|---|---|")
        for depth in dict.fromkeys(d for _, d in common):
            cams = [c for c, d in common if d == depth]
            if len(cams) > 1:
                common.append(("both", depth))
                for x in (a, b):
                    x[("both", depth)] = tuple(sum((list(x[(c, depth)][i]) for c in cams), []) for i in (0, 1))
        for cam, depth in common:
            (ta, sa), (tb, sb) = a[(cam, depth)], b[(cam, depth)]
            if list(sa) != list(sb):
                raise GsjError(f"{cam} {depth}: the two files ran on different views (scenes {sorted(set(sa))} "
                               f"against {sorted(set(sb))})")
            r = paired_by_scene(ta, tb, sa, args.level)
            res[f"{cam}/{depth}"] = r
            ci = "n/a" if r["low"] is None else f"{r['low']:+.3f} .. {r['high']:+.3f}"
            p = "n/a" if r["p"] is None else f"{r['p']:.2g}"
            print(f"| {cam} | {depth} | {r['scenes']} / {r['views']} | {r['mean_a']:.3f} | {r['mean_b']:.3f} | "
                  f"{r['diff']:+.3f} ({ci}) | {p} | {r['views_above']} / {r['views_level']} / {r['views_below']} |")
    except GsjError as e:
        print(f"paired: {e}", file=sys.stderr)
        return 2
    print(json.dumps(dict(a=[args.a_file, args.a_row], b=[args.b_file, args.b_row], figure=args.figure,
                          level=args.level, pairs=res)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
