"""What a pruning tool's cut does in the simulator, beyond the policy's prune rate.

The seed paper (sections VII, VIII) saw the rotary pruner tear its cuts: it damaged the
target leaf and the leaves of surrounding plants and left them vulnerable (both turnips of
cycle 1R neared wilting by day 60), where the shears cut cleanly and no plant of cycles
2L / 2R showed over-pruning. A cut in the simulator therefore does three things:
- the chosen plant loses a fraction of its radius: the policy's rate (r <- r (1 - rate)),
  AlphaGardenSim's cut, or the tool's own `target_rate` where the tool takes what it takes;
- a tool with a `reach_cm` also takes `neighbour_rate` of the radius from every other plant
  whose disk comes within that reach of the cut point and that stands above the tool's tip
  (lowered `tip_below_canopy_cm` under the canopy there, the paper's d + 5 cm);
- a tearing tool stops the plant it cut from growing for `recovery_days` while it heals,
  and each neighbour it hit for `neighbour_recovery_days`.

The cut point is the planner's geometric one (`prune_point`). The simulator is a mean-field
model of the twin: the rotary's numbers are what the twin's rotary cut (`CutModel`, the
twin's leaf-taking model, defined here so that the configuration needs no import of the
twin) does on average when it cuts the visible leaf of the chosen plant nearest that point,
as the product's prune points lie on leaves the camera sees (`tools/measure_rotary_cut.py`,
24 held-out gardens of the calibrated set, 501 cuts): the blades take leaves of the chosen
plant in 79 % of the cuts and of a neighbour in the simulator's reach in 62 %; the radius
lost, averaged over all cuts, is 0.072 and 0.065; and a plant that lost a leaf heals for
the twin's leaf regrowth time (`LEAF_REGROW_DAYS`), so 8 and 6 days on average.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from edge.errors import UserError
from edge.garden.state import GardenState

if TYPE_CHECKING:
    from edge.garden.sim import GardenSimulator

EDGE_MARGIN_CM = 1.0  # cut points stay this far inside the bed
MIN_RADIUS_CM = 1.0  # a smaller plant has nothing to cut
LEAF_REGROW_DAYS = 10  # the twin: a new leaf grows where one was cut, this many days later


@dataclass(frozen=True)
class CutEffect:
    """A tool's cut in the simulator (see the module docstring); lengths in cm."""

    tool: str
    recovery_days: int = 0
    reach_cm: float = 0.0
    neighbour_rate: float = 0.0
    tip_below_canopy_cm: float = 5.0
    target_rate: float | None = None  # None: the policy's rate
    neighbour_recovery_days: int = 0

    def __post_init__(self) -> None:
        if min(self.recovery_days, self.neighbour_recovery_days) < 0:
            raise UserError(f"recovery days of the {self.tool} cut must be >= 0,"
                            f" got {self.recovery_days} and {self.neighbour_recovery_days}")
        if self.target_rate is not None and not 0 <= self.target_rate < 1:
            raise UserError(f"the {self.tool} cut's target rate must be 0-1,"
                            f" got {self.target_rate}")
        if not (0 <= self.reach_cm <= 50 and 0 <= self.neighbour_rate <= 1):
            raise UserError(f"the {self.tool} cut needs a reach of 0-50 cm and a neighbour"
                            f" rate of 0-1, got {self.reach_cm} and {self.neighbour_rate}")


ROTARY_REACH_CM = 4.0
# the twin's rotary cut on average (module docstring; tools/measure_rotary_cut.py)
ROTARY_TARGET_TAKE = 0.79
ROTARY_TARGET_RATE = 0.072
ROTARY_NEIGHBOUR_TAKE = 0.62
ROTARY_NEIGHBOUR_RATE = 0.065


def rotary_cut_effect(regrow_days: int = LEAF_REGROW_DAYS) -> CutEffect:
    """The simulator's rotary cut, the twin's on average, for a leaf regrowth time of
    `regrow_days`: a plant heals that long times the share of cuts that take its leaves."""
    return CutEffect("rotary", round(ROTARY_TARGET_TAKE * regrow_days), ROTARY_REACH_CM,
                     ROTARY_NEIGHBOUR_RATE, target_rate=ROTARY_TARGET_RATE,
                     neighbour_recovery_days=round(ROTARY_NEIGHBOUR_TAKE * regrow_days))


CUT_EFFECTS: dict[str, CutEffect] = {
    # AlphaGardenSim's cut: the chosen plant's radius shrinks by the rate, nothing else
    "ideal": CutEffect("ideal"),
    "rotary": rotary_cut_effect(),
    "shears": CutEffect("shears"),
}


@dataclass(frozen=True)
class CutModel:
    """How one tool's cut takes leaves in the digital twin (drivers.sim.world): the reach
    around the tip (cm), the chance that a reached leaf is taken, and the days a plant that
    lost a leaf does not grow after (the rotary tears, the shears cut cleanly)."""

    reach_cm: float
    take_probability: float
    recovery_days: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.reach_cm) and 0 < self.reach_cm <= 50):
            raise ValueError(f"cut reach must be 0-50 cm, got {self.reach_cm}")
        if not 0 <= self.take_probability <= 1:
            raise ValueError(f"take probability must be 0-1, got {self.take_probability}")
        if not 0 <= self.recovery_days <= 60:
            raise ValueError(f"recovery must be 0-60 days, got {self.recovery_days}")


# the twin's tools: the rotary's blades reach further and take more (it completes more
# cuts and damages neighbours, seed paper VIII); the shears cut cleaner and miss more
DEFAULT_CUT_MODELS: dict[str, CutModel] = {
    "rotary": CutModel(reach_cm=ROTARY_REACH_CM, take_probability=0.8,
                       recovery_days=LEAF_REGROW_DAYS),
    "shears": CutModel(reach_cm=2.0, take_probability=0.7,
                       recovery_days=CUT_EFFECTS["shears"].recovery_days),
}


def cut_effect(name: str) -> CutEffect:
    """The packaged cut effect of a tool (`ideal`, `rotary` or `shears`)."""
    try:
        return CUT_EFFECTS[name]
    except KeyError:
        raise UserError(f"unknown cut {name!r} (choose from {', '.join(CUT_EFFECTS)})") from None


def prune_point(state: GardenState, plant_id: str, rate: float) -> tuple[float, float] | None:
    """Where to cut `plant_id` back by `rate` (bed cm), or None if it is too small.

    The point lies on the line from the plant's centre towards its most overlapping
    neighbour (the leaves that crowd it out), at `(1 - rate)` of the radius, so a cut there
    takes back the fraction `rate` of the radius on the crowded side; a plant with no
    neighbour in reach is cut towards the bed's centre. Points stay 1 cm inside the bed.
    """
    disk = state.disks[plant_id]
    if disk.radius_cm < MIN_RADIUS_CM:
        return None
    cx, cy = disk.center_cm
    best, overlap = None, 0.0
    for other, d in state.disks.items():
        if other == plant_id or not state.stages[other].visible:
            continue
        gap = math.dist(disk.center_cm, d.center_cm)
        depth = disk.radius_cm + d.radius_cm - gap
        if gap > 1e-6 and depth > overlap:
            best, overlap = d.center_cm, depth
    bed = state.placement.bed
    target = best or (bed.width_cm / 2, bed.height_cm / 2)
    dx, dy = target[0] - cx, target[1] - cy
    norm = math.hypot(dx, dy)
    if norm < 1e-6:
        dx, dy, norm = 1.0, 0.0, 1.0
    reach = disk.radius_cm * (1.0 - rate)
    reach = max(reach, MIN_RADIUS_CM / 2)
    x = float(np.clip(cx + dx / norm * reach, EDGE_MARGIN_CM, bed.width_cm - EDGE_MARGIN_CM))
    y = float(np.clip(cy + dy / norm * reach, EDGE_MARGIN_CM, bed.height_cm - EDGE_MARGIN_CM))
    if math.dist((x, y), (cx, cy)) < 0.1:
        return None
    return x, y


def plants_in_reach(state: GardenState, point_cm: tuple[float, float], reach_cm: float,
                    tip_height_cm: float) -> list[str]:
    """The visible plants a tool tip at `point_cm`, `tip_height_cm` above the soil, can
    touch: taller than the tip, with a disk that comes within `reach_cm` of the point. The
    twin's world (`drivers.sim.world`) cuts the leaves of these; the simulator their disks."""
    return [pid for pid, d in state.disks.items()
            if state.stages[pid].visible and d.radius_cm > 0
            and state.height_cm(pid) > tip_height_cm
            and math.dist(d.center_cm, point_cm) <= d.radius_cm + reach_cm]


def neighbours_hit(state: GardenState, plant_id: str, point_cm: tuple[float, float],
                   effect: CutEffect) -> list[str]:
    """The other plants a cut of `plant_id` at `point_cm` also takes leaves from."""
    if effect.reach_cm <= 0 or effect.neighbour_rate <= 0:
        return []
    tip_cm = max(0.0, state.canopy_height_cm(point_cm) - effect.tip_below_canopy_cm)
    return [pid for pid in plants_in_reach(state, point_cm, effect.reach_cm, tip_cm)
            if pid != plant_id]


@dataclass(frozen=True)
class CutOutcome:
    """What one cut did: the chosen plant's radius before and after (cm), the others hit."""

    radius_before_cm: float
    radius_after_cm: float
    neighbours_hit: tuple[str, ...]


def cut_plant(sim: GardenSimulator, plant_id: str, rate: float, effect: CutEffect) -> CutOutcome:
    """Cut `plant_id` at the point for `rate` in `sim` with the tool's effect (module
    docstring): back by `rate`, or by the tool's own target rate."""
    state = sim.state()
    point = prune_point(state, plant_id, rate) if effect.reach_cm > 0 else None
    hit = neighbours_hit(state, plant_id, point, effect) if point else []
    before = sim.radius_cm(plant_id)
    after = sim.prune(plant_id, rate=rate if effect.target_rate is None else effect.target_rate,
                      recovery_days=effect.recovery_days)
    for neighbour in hit:
        sim.prune(neighbour, rate=effect.neighbour_rate,
                  recovery_days=effect.neighbour_recovery_days)
    return CutOutcome(before, after, tuple(hit))
