#!/usr/bin/env python3
"""Compare prune-point identification, baseline against the learned heatmap model.

On rendered garden days with known leaf centres (a held-out seed and layout; calibrated
simulator; twin camera at 11.6 px/cm), for every plant of at least 5 cm radius: the leaf
centres found (a true centre with a candidate within `--tolerance-cm`), candidates off the
plant (on soil) or on a neighbour (by the renderer's instance map), and the distance of the
candidates' centroid to the plant centre, as in the paper (32 % more leaf centres and a
centroid 38 % closer to the centre than the baseline). Plant masks come from the true
label map, so the figures measure the prune-point methods alone.

    python tools/eval_prunepoints.py [--update-card]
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
)
from tools.pp.data import garden_samples


def score(samples, method, tol_cm: float) -> dict[str, float]:
    found = total_true = n_points = off = neighbour = 0
    centroid_d, point_d = [], []
    for s in samples:
        pts = method(s)
        truth_cm = [s.crop.px_to_cm(c, r) for c, r in s.leaf_px]
        total_true += len(truth_cm)
        found += sum(any(math.dist(t, p) <= tol_cm for p in pts) for t in truth_cm)
        for p in pts:
            n_points += 1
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
            "off_plant_fraction": off / max(n_points, 1),
            "on_neighbour_fraction": neighbour / max(n_points, 1),
            "mean_point_distance_r": float(np.mean(point_d)) if point_d else float("nan"),
            "centroid_distance_r": float(np.mean(centroid_d)) if centroid_d else float("nan")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, default=DEFAULT_PRUNEPOINT_MODEL)
    ap.add_argument("--cycles", type=int, default=2)
    ap.add_argument("--days", default="30,40,50,60")
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--tolerance-cm", type=float, default=2.5)
    ap.add_argument("--update-card", action="store_true")
    args = ap.parse_args()
    model = PrunePointModel.load(args.model)
    samples = garden_samples(args.cycles, [int(d) for d in args.days.split(",")],
                             model.card.crop_px, args.seed)
    base = score(samples, lambda s: baseline_candidates(s.crop, s.center_cm), args.tolerance_cm)
    learned = score(samples, lambda s: model.candidates(s.crop), args.tolerance_cm)
    print(f"{len(samples)} plant crops (held-out seed {args.seed}, days {args.days}),"
          f" tolerance {args.tolerance_cm} cm")
    print(f"{'':28}{'baseline':>10}{'learned':>10}")
    for key in base:
        b, l_ = base[key], learned[key]
        fmt = "{:>10d}" if isinstance(b, int) else "{:>10.3f}"
        print(f"{key:28}" + fmt.format(b) + fmt.format(l_))
    more = learned["leaf_centres_found"] / max(base["leaf_centres_found"], 1) - 1
    closer = 1 - learned["centroid_distance_r"] / base["centroid_distance_r"]
    print(f"learned finds {more:+.0%} leaf centres and its centroid is {closer:.0%} closer to"
          " the centre than the baseline's (paper: +32 %, 38 % closer)")
    if args.update_card:
        card_path = args.model.with_suffix(".json")
        card = json.loads(card_path.read_text())
        card["metrics"] = {"protocol": f"tools/eval_prunepoints.py, seed {args.seed}, days"
                                       f" {args.days}, {len(samples)} crops, tolerance"
                                       f" {args.tolerance_cm} cm",
                           "baseline": base, "learned": learned,
                           "more_leaf_centres": round(more, 4), "centroid_closer": round(closer, 4)}
        card_path.write_text(json.dumps(card, indent=2) + "\n")
        print(f"updated {card_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
