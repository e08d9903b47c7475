#!/usr/bin/env python3
"""Measure what the twin's rotary cut takes, to set the simulator's rotary protocol.

Grows held-out gardens of the paper's protocol in the twin (`GardenWorld`, protocol
watering), and on each prune day (30, 35, ..., 55) cuts every plant the analytic policy
chooses with the rotary pruner at the planner's geometric prune point, its tip 5 cm under
the canopy there (the paper's d + 5 cm). Prints the fraction of the radius the chosen plant
lost, how many other plants per cut the simulator's rule counts as hit (disk within the
reach of the point, taller than the tip), and the fraction of the radius those lost in the
twin (0 where the blades took none of their leaves): the `neighbour_rate` of
`edge.garden.cuts`.

    python tools/measure_rotary_cut.py --gardens 6
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from drivers.sim.world import DEFAULT_CUT_MODELS, GardenWorld
from edge.garden.calibration import protocol_scenarios
from edge.garden.cuts import CutEffect, neighbours_hit, prune_point
from edge.garden.policy import AnalyticPolicy, PruningSchedule
from edge.garden.types import load_parameter_set


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gardens", type=int, default=6, help="held-out gardens to grow")
    ap.add_argument("--seed", type=int, default=1000, help="first seed of the gardens")
    ap.add_argument("--params", default="calibrated")
    args = ap.parse_args(argv)
    params = load_parameter_set(args.params)
    model = DEFAULT_CUT_MODELS["rotary"]
    rule = CutEffect("rotary", 0, model.reach_cm, 1.0)
    policy, schedule = AnalyticPolicy(), PruningSchedule()
    target_rates: list[float] = []
    neighbour_rates: list[float] = []
    cuts = 0
    for placement, seed in protocol_scenarios(args.gardens, seed=args.seed):
        world = GardenWorld(placement, params, seed=seed, watering="protocol")
        rng = np.random.default_rng([seed, 7919])
        for day in range(1, 60):
            world.advance_to(day)
            if not schedule.is_prune_day(day):
                continue
            state = world.truth()
            for decision in policy.decide(state, None, rng):
                now = world.truth()
                point = prune_point(now, decision.plant_id, decision.rate)
                if point is None:
                    continue
                hit = neighbours_hit(now, decision.plant_id, point, rule)
                tip_cm = max(0.0, world.canopy_height_cm(point) - 5.0)
                record = world.cut("rotary", point, tip_cm)
                lost = {c.plant_id: 1 - c.radius_after_cm / c.radius_before_cm
                        for c in record.plants if c.radius_before_cm > 0}
                cuts += 1
                target_rates.append(lost.get(decision.plant_id, 0.0))
                neighbour_rates += [lost.get(n, 0.0) for n in hit]
    if not cuts:
        print("no cuts were chosen", file=sys.stderr)
        return 1
    print(f"{cuts} rotary cuts in {args.gardens} gardens ({args.params} set, seeds from"
          f" {args.seed}); reach {model.reach_cm:g} cm, take probability"
          f" {model.take_probability:g}")
    print(f"chosen plant: mean radius lost {np.mean(target_rates):.3f}"
          f" (median {np.median(target_rates):.3f}; the policy's rate is 0.15)")
    print(f"neighbours hit by the simulator's rule: {len(neighbour_rates) / cuts:.2f} per cut,"
          f" mean radius lost in the twin {np.mean(neighbour_rates) if neighbour_rates else 0:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
