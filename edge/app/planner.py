"""Planning a prune session: the policy chooses plants, then a prune point for each.

The point (cm in the bed half) lies on the line from the plant's centre towards its most
overlapping neighbour (the leaves that crowd it out), at `(1 - rate)` of the radius, so a
cut there takes back the fraction `rate` of the radius on the crowded side. A plant with
no neighbour in reach is cut towards the bed's centre. Points are kept 1 cm inside the bed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.garden.policy import make_policy
from edge.garden.state import GardenState
from edge.garden.types import ParameterSet

EDGE_MARGIN_CM = 1.0
MIN_RADIUS_CM = 1.0


@dataclass(frozen=True)
class PlannedPrune:
    """One planned cut: plant, its centre and radius, the point, the rate and why."""

    plant: str
    center_cm: tuple[float, float]
    radius_cm: float
    point_cm: tuple[float, float]
    rate: float
    reason: str

    def to_dict(self) -> dict[str, object]:
        """JSON-ready data (the journal's plan column)."""
        return {"plant": self.plant, "center_cm": list(self.center_cm),
                "radius_cm": self.radius_cm, "point_cm": list(self.point_cm),
                "rate": self.rate, "reason": self.reason}

    @classmethod
    def from_dict(cls, doc: dict[str, object]) -> PlannedPrune:
        """Back from the journal."""
        center = doc["center_cm"]
        point = doc["point_cm"]
        assert isinstance(center, list) and isinstance(point, list)
        return cls(str(doc["plant"]), (float(center[0]), float(center[1])),
                   float(doc["radius_cm"]),  # type: ignore[arg-type]
                   (float(point[0]), float(point[1])), float(doc["rate"]),  # type: ignore[arg-type]
                   str(doc["reason"]))


def prune_point(state: GardenState, plant_id: str, rate: float) -> tuple[float, float] | None:
    """The cut point of `plant_id` (see the module docstring); None if it is too small."""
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


def plan_session(state: GardenState, policy_name: str, params: ParameterSet,
                 seed: int = 0) -> list[PlannedPrune]:
    """The session's cuts: the policy's decisions with a point each (heavy: the `search`
    policy runs the simulator; call it in the worker)."""
    policy = make_policy(policy_name, params)
    decisions = policy.decide(state, None, np.random.default_rng([seed, state.day]))
    return [p for p in (plan_one(state, d.plant_id, d.rate, d.reason) for d in decisions) if p]


def plan_one(state: GardenState, plant_id: str, rate: float, reason: str) -> PlannedPrune | None:
    """One plant's cut, None if there is nothing to cut."""
    point = prune_point(state, plant_id, rate)
    if point is None:
        return None
    disk = state.disks[plant_id]
    return PlannedPrune(plant_id, disk.center_cm, disk.radius_cm, point, rate, reason)
