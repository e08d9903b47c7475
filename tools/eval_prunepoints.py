#!/usr/bin/env python3
"""Compare prune-point identification, baseline against the learned heatmap model.

On rendered days of the held-out gardens (`tools/heldout.py`, which no training run may
render; calibrated simulator; twin camera at 11.6 px/cm), for every plant of at least 5 cm
radius, with both methods' candidates kept only where they fall on the plant's mask (the
learned model's extraction drops the others; the baseline's are filtered the same way): the leaf
centres found (a true centre with a candidate within `--tolerance-cm`), candidates off the
plant (on soil) or on a neighbour (by the renderer's instance map), and the distance of the
candidates' centroid to the plant centre, as in the paper (32 % more leaf centres and a
centroid 38 % closer to the centre than the baseline). Plant masks come from the true
label map, so the figures measure the prune-point methods alone. A third column scores the
true leaf centres themselves (on the mask) as the reference: where they lie is what a
perfect detector would report.

    python tools/eval_prunepoints.py [--gardens 10] [--update-card]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from edge.perception.prunepoints import (
    DEFAULT_PRUNEPOINT_MODEL,
    PrunePointModel,
    baseline_candidates,
    on_mask,
)
from tools.heldout import held_out_gardens
from tools.pp.data import samples_of_gardens


def score(samples, points, tol_cm: float) -> dict[str, float]:
    """The figures of one method, whose candidates (bed cm) for `samples[i]` are
    `points[i]`."""
    found = total_true = n_points = off = neighbour = at_leaf = 0
    centroid_d, point_d = [], []
    for s, pts in zip(samples, points, strict=True):
        truth_cm = [s.crop.px_to_cm(c, r) for c, r in s.leaf_px]
        total_true += len(truth_cm)
        found += sum(any(math.dist(t, p) <= tol_cm for p in pts) for t in truth_cm)
        for p in pts:
            n_points += 1
            at_leaf += any(math.dist(t, p) <= tol_cm for t in truth_cm)
            col, row = (round(v) for v in s.crop.cm_to_px(*p))
            inside = 0 <= row < s.instance_ok.shape[0] and 0 <= col < s.instance_ok.shape[1]
            own = inside and s.instance_ok[row, col]
            plant_here = inside and s.any_plant[row, col]
            off += not own and not plant_here
            neighbour += not own and plant_here
            point_d.append(math.dist(p, s.center_cm) / s.radius_cm)
        if pts:
            c = np.mean(pts, axis=0)
            centroid_d.append(math.dist(tuple(c), s.center_cm) / s.radius_cm)
    return {"leaf_centres_found": found, "true_leaf_centres": total_true,
            "recall": found / max(total_true, 1), "points": n_points,
            "at_leaf_centre_fraction": at_leaf / max(n_points, 1),
            "off_plant_fraction": off / max(n_points, 1),
            "on_neighbour_fraction": neighbour / max(n_points, 1),
            "mean_point_distance_r": float(np.mean(point_d)) if point_d else float("nan"),
            "centroid_distance_r": float(np.mean(centroid_d)) if centroid_d else float("nan")}


def gain(base: dict[str, float], learned: dict[str, float]) -> tuple[float, float]:
    """(how many more leaf centres the learned model finds, as a fraction of the baseline's;
    how much closer its centroid lies to the plant centre, as a fraction)."""
    more = learned["leaf_centres_found"] / max(base["leaf_centres_found"], 1) - 1
    return more, 1 - learned["centroid_distance_r"] / base["centroid_distance_r"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, default=DEFAULT_PRUNEPOINT_MODEL)
    ap.add_argument("--gardens", type=int, default=10,
                    help="how many of the held-out gardens (tools/heldout.py) to score")
    ap.add_argument("--days", default="30,40,50,60")
    ap.add_argument("--tolerance-cm", type=float, default=2.5)
    ap.add_argument("--update-card", action="store_true")
    args = ap.parse_args()
    model = PrunePointModel.load(args.model)
    gardens = held_out_gardens(args.gardens)
    days = [int(d) for d in args.days.split(",")]

    by_garden = {g.name: samples_of_gardens([(g.placement, g.seed)], days, model.card.crop_px)
                 for g in gardens}
    samples = [s for crops in by_garden.values() for s in crops]
    # each method's candidates once per crop, kept on the plant's mask alike
    found = {"baseline": {id(s): on_mask(s.crop, baseline_candidates(s.crop, s.center_cm))
                          for s in samples},
             "learned": {id(s): on_mask(s.crop, model.candidates(s.crop)) for s in samples},
             "truth": {id(s): on_mask(s.crop, [s.crop.px_to_cm(c, r) for c, r in s.leaf_px])
                       for s in samples}}

    def scored(crops, methods=("baseline", "learned")):
        return tuple(score(crops, [found[m][id(s)] for s in crops], args.tolerance_cm)
                     for m in methods)

    base, learned, truth = scored(samples, ("baseline", "learned", "truth"))
    per_garden = {}
    for name, crops in by_garden.items():
        more_g, closer_g = gain(*scored(crops))
        per_garden[name] = {"more_leaf_centres": round(more_g, 4),
                            "centroid_closer": round(closer_g, 4)}
    print(f"{len(samples)} plant crops of {len(gardens)} held-out gardens (days {args.days}),"
          f" tolerance {args.tolerance_cm} cm, both methods' points on the plant's mask only")
    print(f"{'':28}{'baseline':>10}{'learned':>10}{'truth':>10}")
    for key in base:
        fmt = "{:>10d}" if isinstance(base[key], int) else "{:>10.3f}"
        print(f"{key:28}" + "".join(fmt.format(m[key]) for m in (base, learned, truth)))
    more, closer = gain(base, learned)
    print(f"learned finds {more:+.0%} leaf centres and its centroid is {closer:.0%} closer to"
          " the centre than the baseline's (paper: +32 %, 38 % closer)")
    for label, key in (("day", lambda s: s.day), ("type", lambda s: s.plant_type)):
        groups: dict[object, list] = {}
        for s in samples:
            groups.setdefault(key(s), []).append(s)
        print(f"per {label}, leaf centres found baseline / learned (gain; worst garden):")
        for value, crops in sorted(groups.items()):
            b, l_ = scored(crops)
            ids = {id(s) for s in crops}
            worst = min(gain(*scored(sub))[0] for sub in (
                [s for s in garden if id(s) in ids] for garden in by_garden.values()) if sub)
            print(f"  {value!s:14} {b['leaf_centres_found']:5d} / {l_['leaf_centres_found']:5d}"
                  f" of {b['true_leaf_centres']:5d} ({gain(b, l_)[0]:+.0%}; {worst:+.0%})")
    worst_more = min(per_garden.items(), key=lambda kv: kv[1]["more_leaf_centres"])
    worst_closer = min(per_garden.items(), key=lambda kv: kv[1]["centroid_closer"])
    print(f"worst garden: {worst_more[1]['more_leaf_centres']:+.0%} leaf centres"
          f" ({worst_more[0]}), centroid {worst_closer[1]['centroid_closer']:.0%} closer"
          f" ({worst_closer[0]})")
    if args.update_card:
        card_path = args.model.with_suffix(".json")
        card = json.loads(card_path.read_text())
        card["metrics"] = {"protocol": f"tools/eval_prunepoints.py, the {len(gardens)}"
                                       " held-out gardens of tools/heldout.py, days"
                                       f" {args.days}, {len(samples)} crops, tolerance"
                                       f" {args.tolerance_cm} cm, both methods' points"
                                       " kept on the plant's mask only",
                           "baseline": base, "learned": learned, "true_leaf_centres": truth,
                           "more_leaf_centres": round(more, 4), "centroid_closer": round(closer, 4),
                           "per_garden": per_garden}
        card_path.write_text(json.dumps(card, indent=2) + "\n")
        print(f"updated {card_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
