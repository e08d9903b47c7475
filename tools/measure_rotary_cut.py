#!/usr/bin/env python3
"""Measure what the twin's rotary cut takes, to set the simulator's rotary cut.

Grows held-out gardens of the paper's protocol in the twin (`GardenWorld`, protocol
watering), and on each prune day (30, 35, ..., 55) cuts every plant the analytic policy
chooses (over-representation judged on the day's overhead label map, as the service judges
it) with the rotary pruner. The product's prune points lie on leaves the camera sees, so
the tip goes to the centre of the chosen plant's visible leaf nearest the planner's
geometric prune point, 5 cm under the canopy there (the paper's d + 5 cm). Prints, for the
chosen plant and for the other plants the simulator's rule counts as hit (disk within the
reach of the point, taller than the tip): how often the blades took leaves of them, the
fraction of the radius they lost when they did, its mean over all cuts (the simulator's
`target_rate` and `neighbour_rate` in `edge.garden.cuts`), and the mean healing days that
gives with the twin's leaf regrowth time. Last, the twin's own rotary protocol at day 60
as its overhead label map reads it (mean and worst garden), beside Table II's 1R.

    python tools/measure_rotary_cut.py --gardens 24
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field

import numpy as np

from drivers.sim.measure import CALIBRATION_PX_PER_CM
from drivers.sim.render import OverheadFrame
from drivers.sim.world import DEFAULT_CUT_MODELS, GardenWorld
from edge.app.planner import image_shares
from edge.garden.calibration import TABLE_II_1R_TOTALS, protocol_scenarios
from edge.garden.cuts import LEAF_REGROW_DAYS, CutEffect, neighbours_hit, prune_point
from edge.garden.metrics import GardenMetrics, metrics_from_labels
from edge.garden.policy import AnalyticPolicy, PruningSchedule
from edge.garden.types import load_parameter_set


@dataclass
class Losses:
    """Radius fractions lost, one per (cut, plant) pair; 0 where the blades took nothing."""

    lost: list[float] = field(default_factory=list)

    def line(self, label: str) -> str:
        values = np.asarray(self.lost, dtype=float)
        if values.size == 0:
            return f"{label}: none"
        took = values > 0
        given = float(values[took].mean()) if took.any() else 0.0
        return (f"{label}: {values.size} cut(s), leaves taken in {took.mean():.1%},"
                f" radius lost when taken {given:.3f}, mean radius lost {values.mean():.3f},"
                f" mean healing {took.mean() * LEAF_REGROW_DAYS:.1f} days")


def leaf_point(frame: OverheadFrame, plant_id: str,
               point: tuple[float, float]) -> tuple[float, float]:
    """The centre of `plant_id`'s leaf nearest `point` among those the overhead image shows
    (the only ones a prune point can land on); the point itself if it shows none."""
    shown = [leaf.center_cm for leaf in frame.leaves.get(plant_id, ()) if leaf.visible]
    if not shown:
        return point
    x, y = min(shown, key=lambda c: math.dist(c, point))
    return float(x), float(y)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gardens", type=int, default=24, help="held-out gardens to grow")
    ap.add_argument("--seed", type=int, default=1000, help="first seed of the gardens")
    ap.add_argument("--params", default="calibrated")
    args = ap.parse_args(argv)
    params = load_parameter_set(args.params)
    model = DEFAULT_CUT_MODELS["rotary"]
    rule = CutEffect("rotary", 0, model.reach_cm, 1.0)
    policy, schedule = AnalyticPolicy(), PruningSchedule()
    chosen, neighbours = Losses(), Losses()
    finals: list[GardenMetrics] = []
    for placement, seed in protocol_scenarios(args.gardens, seed=args.seed):
        world = GardenWorld(placement, params, seed=seed, watering="protocol",
                            px_per_cm=CALIBRATION_PX_PER_CM)
        rng = np.random.default_rng([seed, 7919])
        for day in range(1, 61):
            world.advance_to(day)
            if day == 60 or not schedule.is_prune_day(day):
                continue
            # the day's overhead image, as the service plans a whole session from one: the
            # policy judges over-representation on its label map, the points on its leaves
            frame = world.frame()
            truth = world.truth()
            for decision in policy.decide(truth, None, rng,
                                          shares=image_shares(frame.labels, truth)):
                now = world.truth()
                point = prune_point(now, decision.plant_id, decision.rate)
                if point is None:
                    continue
                point = leaf_point(frame, decision.plant_id, point)
                hit = neighbours_hit(now, decision.plant_id, point, rule)
                tip_cm = max(0.0, world.canopy_height_cm(point) - 5.0)
                record = world.cut("rotary", point, tip_cm)
                lost = {c.plant_id: 1 - c.radius_after_cm / c.radius_before_cm
                        for c in record.plants if c.radius_before_cm > 0}
                chosen.lost.append(lost.get(decision.plant_id, 0.0))
                neighbours.lost += [lost.get(n, 0.0) for n in hit]
        finals.append(metrics_from_labels(world.frame().labels, placement.type_names))
    cuts = len(chosen.lost)
    if not cuts:
        print("no cuts were chosen", file=sys.stderr)
        return 1
    print(f"{cuts} rotary cuts in {args.gardens} gardens ({args.params} set, seeds from"
          f" {args.seed}); reach {model.reach_cm:g} cm, take probability"
          f" {model.take_probability:g}, at the chosen plant's leaf nearest the prune point")
    print(chosen.line("chosen plant"))
    print(f"neighbours hit by the simulator's rule: {len(neighbours.lost) / cuts:.2f} per cut")
    print(neighbours.line("neighbours"))
    div = [m.diversity for m in finals]
    cov = [m.coverage for m in finals]
    print(f"twin rotary protocol, day 60: diversity {np.mean(div):.3f} (worst {min(div):.3f}),"
          f" coverage {np.mean(cov):.3f} (worst {min(cov):.3f}); paper 1R"
          f" {TABLE_II_1R_TOTALS['diversity']:.3f} / {TABLE_II_1R_TOTALS['coverage']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
