#!/usr/bin/env python3
"""`polyprune sim --params research` against AlphaGardenSim itself.

The reference (`tools/data/alphagarden_reference.json`) is the research code's own output:
its summer-2021 simulator and policies run on this machine, seeds 0-9, 20 plants placed by
its own rule (see the file's `about`). This runs the same protocol here: for each seed a
placement by the same rule (`edge.garden.placement.research_placement`: types drawn with
replacement, seeds anywhere on the 150 x 150 cm bed; not the research code's random stream,
so the gardens are other draws of the same distribution), 60 days of the `none` and the
`analytic` policy, and prints coverage and diversity at days 30 and 60 (mean, worst and
best over the seeds) beside the reference's mean and seed-to-seed range, and whether the
mean lies within 0.05 of that range (issue 18's criterion); exit status 1 when one does not.

    python tools/compare_alphagarden.py [--seeds 10] [--params research] [--days 30 60]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from edge.garden.cycle import run_cycle  # noqa: E402
from edge.garden.placement import research_placement  # noqa: E402
from edge.garden.policy import PruningSchedule, make_policy  # noqa: E402
from edge.garden.types import load_parameter_set, plant_catalog  # noqa: E402

REFERENCE = ROOT / "tools" / "data" / "alphagarden_reference.json"
TOLERANCE = 0.05


def ours(params_name: str, policy_name: str, seeds: range, days: int
         ) -> dict[str, list[list[float]]]:
    """coverage and diversity per seed and day (index 0: day 1)."""
    params = load_parameter_set(params_name)
    policy = make_policy(policy_name, params)
    schedule = PruningSchedule.for_params(params, days)
    found: dict[str, list[list[float]]] = {"coverage": [], "diversity": []}
    for seed in seeds:
        placement = research_placement(plant_catalog().names,
                                       np.random.default_rng([seed, 2021]))
        result = run_cycle(placement, params, policy, seed=seed, days=days, schedule=schedule)
        found["coverage"].append([m.coverage for m in result.metrics])
        found["diversity"].append([m.diversity for m in result.metrics])
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    ap.add_argument("--params", default="research", help="parameter set (default research)")
    ap.add_argument("--days", type=int, nargs="+", default=[30, 60],
                    help="days to compare (default 30 60)")
    args = ap.parse_args(argv)
    reference = json.loads(REFERENCE.read_text())
    last = max(args.days)
    misses = 0
    print(f"params {args.params}, seeds 0-{args.seeds - 1}; reference: AlphaGardenSim, "
          f"seeds {reference['seeds'][0]}-{reference['seeds'][-1]}")
    print(f"{'policy':9} {'day':>3} {'metric':9} {'ours mean':>9} {'worst':>6} {'best':>6}"
          f"   {'ref mean':>8} {'ref range':>13}  within 0.05")
    for policy in ("none", "analytic"):
        mine = ours(args.params, policy, range(args.seeds), last)
        ref = reference["policies"][policy]
        for day in args.days:
            for metric in ("coverage", "diversity"):
                values = [run[day - 1] for run in mine[metric]]
                mean = statistics.mean(values)
                lo, hi = ref[metric]["min"][day - 1], ref[metric]["max"][day - 1]
                ok = lo - TOLERANCE <= mean <= hi + TOLERANCE
                misses += not ok
                print(f"{policy:9} {day:3d} {metric:9} {mean:9.3f} {min(values):6.3f} "
                      f"{max(values):6.3f}   {ref[metric]['mean'][day - 1]:8.3f} "
                      f"{lo:6.3f}-{hi:6.3f}  {'yes' if ok else 'NO'}")
    print(f"{misses} of {2 * 2 * len(args.days)} figures outside the reference's range "
          f"+- {TOLERANCE}")
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())
