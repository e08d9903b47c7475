"""A whole garden cycle on the simulator under a pruning policy."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from edge.errors import UserError
from edge.garden.cuts import CUT_EFFECTS, CutEffect, cut_plant
from edge.garden.metrics import GardenMetrics
from edge.garden.policy import Policy, PruneDecision, PruningSchedule
from edge.garden.sim import GardenSimulator
from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet

Shares = Callable[[GardenState, int], Mapping[str, float] | None]
"""Each type's share of the canopy that a policy judges over-representation on, from a
cycle's state and seed (the service's: the day's overhead label map,
`drivers.sim.measure.label_map_shares`)."""


@dataclass(frozen=True)
class PruneRecord:
    """A prune the policy decided on a day, the chosen plant's radius (cm) before and after
    it, and the neighbours the tool also cut."""

    day: int
    decision: PruneDecision
    radius_before_cm: float
    radius_after_cm: float
    neighbours_hit: tuple[str, ...] = ()


@dataclass
class CycleResult:
    """Daily metrics (index 0 is day 1), the prunes, and the final state of one cycle."""

    policy: str
    metrics: list[GardenMetrics] = field(default_factory=list)
    prunes: list[PruneRecord] = field(default_factory=list)
    final_state: GardenState | None = None

    @property
    def final(self) -> GardenMetrics:
        return self.metrics[-1]

    @property
    def prune_sessions(self) -> int:
        return len({p.day for p in self.prunes})


def run_cycle(
    placement: Placement,
    params: ParameterSet,
    policy: Policy,
    *,
    seed: int = 0,
    days: int = 60,
    schedule: PruningSchedule | None = None,
    cut: CutEffect | None = None,
    shares: Shares | None = None,
) -> CycleResult:
    """Grow `placement` for `days` days, pruning on the schedule's days (by default the
    parameter set's protocol, PruningSchedule.for_params) as `policy` decides;
    `cut` is what each cut does beyond the rate (default: AlphaGardenSim's ideal cut).
    `shares(state, seed)`, when given, is each type's share of the canopy that the policy
    judges over-representation on (the service: the day's overhead label map), instead of
    the disks'.

    The garden (plant parameters, soil, evaporation) depends on `seed` only, so different
    policies with the same seed start from identical gardens.
    """
    if days < 1:
        raise UserError(f"the number of days must be at least 1, got {days}")
    schedule = schedule or PruningSchedule.for_params(params, days)
    cut = cut or CUT_EFFECTS["ideal"]
    sim = GardenSimulator(placement, params, seed)
    policy_rng = np.random.default_rng([seed, 7919])
    result = CycleResult(policy.name)
    for _ in range(days):
        sim.step()
        if schedule.is_prune_day(sim.day):
            state = sim.state()
            judged = shares(state, seed) if shares is not None else None
            for decision in policy.decide(state, sim, policy_rng, shares=judged):
                done = cut_plant(sim, decision.plant_id, decision.rate, cut)
                result.prunes.append(PruneRecord(sim.day, decision, done.radius_before_cm,
                                                 done.radius_after_cm, done.neighbours_hit))
            sim.refresh_canopy()
        result.metrics.append(sim.metrics())
    result.final_state = sim.state()
    return result
