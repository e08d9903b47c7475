"""Planning a prune session: the policy chooses plants, then a prune point for each.

With the day's overhead image and label map (`Sensing`), the point is the seed paper's
(edge.perception.prunepoints): candidate leaf centres from the learned heatmap model (or the
baseline, halfway between the centre and the mask's extreme points), then the candidate
closest to the neighbour shrinking fastest over the last days, else the one nearest the
centre on a leaf. Without them (or with no candidate), a geometric fallback: the point
lies on the line from the plant's centre towards its most overlapping neighbour (the
leaves that crowd it out), at `(1 - rate)` of the radius, so a cut there takes back the
fraction `rate` of the radius on the crowded side; a plant with no neighbour in reach is
cut towards the bed's centre. Points are kept 1 cm inside the bed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.garden.cuts import MIN_RADIUS_CM, CutEffect, prune_point
from edge.garden.policy import canopy_shares, make_policy
from edge.garden.state import GardenState
from edge.garden.types import ParameterSet, plant_catalog
from edge.perception.prunepoints import (
    PrunePointModel,
    baseline_candidates,
    plant_crop,
    select_prune_point,
)

BASELINE_CROP_PX = 96


@dataclass(frozen=True, eq=False)
class Sensing:
    """The day's overhead image (BGR), its label map (any scale) and the image's px/cm."""

    day: int
    image_bgr: np.ndarray
    labels: np.ndarray
    px_per_cm: tuple[float, float]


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


def plan_session(state: GardenState, policy_name: str, params: ParameterSet,
                 seed: int = 0, *, history: list[GardenState] | None = None,
                 sensing: Sensing | None = None,
                 model: PrunePointModel | None = None,
                 cut: CutEffect | None = None) -> list[PlannedPrune]:
    """The session's cuts: the policy's decisions with a point each (heavy: the `search`
    policy runs the simulator with the tool's `cut` effect, the heatmap model runs ONNX;
    call it in the worker)."""
    policy = make_policy(policy_name, params, cut)
    shares = None
    if sensing is not None and sensing.day == state.day:
        shares = image_shares(sensing.labels, state)
    decisions = policy.decide(state, None, np.random.default_rng([seed, state.day]),
                              shares=shares)
    planned = (plan_one(state, d.plant_id, d.rate, d.reason, history=history,
                        sensing=sensing, model=model) for d in decisions)
    return [p for p in planned if p is not None]


def image_shares(labels: np.ndarray, state: GardenState) -> dict[str, float] | None:
    """Each type's share of the canopy in the day's label map (None without a canopy)."""
    return canopy_shares(labels, state.placement.type_names) or None


def perceived_point(state: GardenState, plant_id: str, history: list[GardenState],
                    sensing: Sensing, model: PrunePointModel | None
                    ) -> tuple[tuple[float, float], str] | None:
    """The paper's prune point of `plant_id` from the day's image; None without candidates."""
    disk = state.disks[plant_id]
    plant = next(p for p in state.plants if p.id == plant_id)
    label_id = plant_catalog().label_id(plant.type)
    crop_px = model.card.crop_px if model is not None else BASELINE_CROP_PX
    crop = plant_crop(sensing.image_bgr, sensing.labels, sensing.px_per_cm, disk, label_id,
                      crop_px)
    if model is not None:
        candidates, source = model.candidates(crop), "heatmap model"
    else:
        candidates, source = baseline_candidates(crop, disk.center_cm), "baseline"
    if not candidates:
        return None
    on_leaf = []
    for x, y in candidates:
        col, row = crop.cm_to_px(x, y)
        c, r = round(col), round(row)
        on_leaf.append(0 <= r < crop.mask.shape[0] and 0 <= c < crop.mask.shape[1]
                       and bool(crop.mask[r, c]))
    chosen = select_prune_point(plant_id, candidates, [*history, state], on_leaf)
    if chosen is None:
        return None
    return chosen.point_cm, f"{source}, {len(candidates)} candidates: {chosen.reason}"


def plan_one(state: GardenState, plant_id: str, rate: float, reason: str, *,
             history: list[GardenState] | None = None, sensing: Sensing | None = None,
             model: PrunePointModel | None = None) -> PlannedPrune | None:
    """One plant's cut, None if there is nothing to cut."""
    disk = state.disks[plant_id]
    if disk.radius_cm < MIN_RADIUS_CM:
        return None
    found = None
    if sensing is not None and sensing.day == state.day:
        found = perceived_point(state, plant_id, history or [], sensing, model)
    if found is not None:
        point, how = found
        if math.dist(point, disk.center_cm) < 0.1:
            found = None
    if found is None:
        fallback = prune_point(state, plant_id, rate)
        if fallback is None:
            return None
        point, how = fallback, "geometric: towards the most overlapping neighbour"
    return PlannedPrune(plant_id, disk.center_cm, disk.radius_cm,
                        (float(point[0]), float(point[1])), rate, f"{reason}; point: {how}")
