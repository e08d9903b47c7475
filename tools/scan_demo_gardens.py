#!/usr/bin/env python3
"""Which seeds of the demo's garden (the paper-20 placement) grow like the paper's 1L.

For each seed, grows the paper-20 placement for 60 days without pruning in the simulator
(the calibrated set by default, protocol watering) and measures its day-60 garden from the
twin's exact label map, as the paper measured Table II. Prints the seed's diversity,
coverage and largest per-type error against 1L, and whether it lies within the issue's
tolerances (0.03 per type and on diversity, 0.05 on coverage); then how many seeds did.
With `--pruned`, also the same garden under the 1R protocol (the set's analytic policy from
day 30 every 5 days, judging over-representation on each prune day's label map, with the
rotary pruner's cut): its day-60 diversity and coverage from the label map, and the seeds
whose two halves both land where issue 18 asks of the demo (unpruned diversity 0.86 +- 0.05,
pruned diversity >= 0.95 and coverage >= 0.75).
The demo (`polyprune demo --seed N`) grows the same garden in the twin, watered by its tools;
the label maps wear the twin's looks of that cycle, as the demo's do.

    python tools/scan_demo_gardens.py --seeds 1-200 [--pruned]
"""

from __future__ import annotations

import argparse
import sys

from drivers.sim import twin_looks_seed
from drivers.sim.measure import label_map_metrics, label_map_shares
from edge.garden.calibration import TABLE_II_1L, TABLE_II_1L_TOTALS, evaluate
from edge.garden.cuts import cut_effect
from edge.garden.metrics import GardenMetrics
from edge.garden.policy import make_policy
from edge.garden.state import GardenState, load_placement
from edge.garden.types import load_parameter_set

TYPE_TOLERANCE = 0.03
DIVERSITY_TOLERANCE = 0.03
COVERAGE_TOLERANCE = 0.05
# issue 18's demo: the unpruned half near 1L, the pruned half near 1R or better
DEMO_UNPRUNED_DIVERSITY = (0.81, 0.91)
DEMO_PRUNED_DIVERSITY_MIN = 0.95
DEMO_PRUNED_COVERAGE_MIN = 0.75


def demo_garden_metrics(state: GardenState, seed: int) -> GardenMetrics:
    """The label-map metrics of the demo's garden of cycle `seed`, in the twin's looks for
    it (drivers/sim/appearance.twin_looks_seed)."""
    return label_map_metrics(state, twin_looks_seed(seed))


def demo_garden_shares(state: GardenState, seed: int) -> dict[str, float] | None:
    """Each type's canopy share in the demo garden's label map of cycle `seed` (what the
    service's policy judges over-representation on)."""
    return label_map_shares(state, twin_looks_seed(seed))


def seed_range(text: str) -> range:
    try:
        first, _, last = text.partition("-")
        seeds = range(int(first), int(last or first) + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a seed range like 1-200: {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError(f"empty seed range: {text!r}")
    return seeds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=seed_range, default=seed_range("1-50"))
    ap.add_argument("--params", default="calibrated")
    ap.add_argument("--placement", default="paper-20")
    ap.add_argument("--pruned", action="store_true",
                    help="also grow each seed under the 1R protocol (rotary cut)")
    args = ap.parse_args(argv)
    params = load_parameter_set(args.params)
    placement = load_placement(args.placement)
    policy = make_policy("analytic", params)
    print(f"{'seed':>6}{'diversity':>11}{'coverage':>10}{'worst type':>16}{'error':>8}  within"
          + (f"{'pruned div':>12}{'pruned cov':>12}{'prunes':>8}  demo" if args.pruned else ""))
    within, demo_like = [], []
    for seed in args.seeds:
        s = evaluate(params, [(placement, seed)], measure=demo_garden_metrics)
        errors = {n: s.normalised[n] - v for n, v in TABLE_II_1L.items()}
        worst = max(errors, key=lambda n: abs(errors[n]))
        ok = (abs(errors[worst]) <= TYPE_TOLERANCE
              and abs(s.diversity - TABLE_II_1L_TOTALS["diversity"]) <= DIVERSITY_TOLERANCE
              and abs(s.coverage - TABLE_II_1L_TOTALS["coverage"]) <= COVERAGE_TOLERANCE)
        if ok:
            within.append(seed)
        verdict = "yes" if ok else "no"
        row = (f"{seed:>6}{s.diversity:>11.3f}{s.coverage:>10.3f}{worst:>16}"
               f"{errors[worst]:>+8.3f}  {verdict.ljust(3) if args.pruned else verdict}")
        if args.pruned:
            p = evaluate(params, [(placement, seed)], policy, cut=cut_effect("rotary"),
                         measure=demo_garden_metrics, shares=demo_garden_shares)
            demo_ok = (DEMO_UNPRUNED_DIVERSITY[0] <= s.diversity <= DEMO_UNPRUNED_DIVERSITY[1]
                       and p.diversity >= DEMO_PRUNED_DIVERSITY_MIN
                       and p.coverage >= DEMO_PRUNED_COVERAGE_MIN)
            if demo_ok:
                demo_like.append(seed)
            row += (f"{p.diversity:>12.3f}{p.coverage:>12.3f}{p.prunes:>8.0f}"
                    f"  {'yes' if demo_ok else 'no'}")
        print(row, flush=True)
    print(f"{len(within)} of {len(args.seeds)} seeds within 1L's tolerances"
          f" ({args.params} set, {args.placement}): {', '.join(map(str, within)) or 'none'}")
    if args.pruned:
        print(f"{len(demo_like)} of {len(args.seeds)} seeds with both halves where issue 18"
              " asks of the demo (unpruned diversity 0.81-0.91; pruned diversity >= 0.95,"
              f" coverage >= 0.75): {', '.join(map(str, demo_like)) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
