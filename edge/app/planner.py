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

AlphaGardenSim's analytic policy names a plant once for every sector window it is tallest
in, and its simulator compounds the cuts. The service cuts such a plant once a session by
default (`garden.cuts_per_plant = "one"`); with `"per-window"` it gets a cut per naming,
each at another candidate at least `REPEAT_CUT_SEPARATION_CM` from the plant's earlier
ones, so that each takes other leaves (fewer cuts with fewer such candidates; with the
geometric point, one cut at the compounded rate).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from edge.garden.cuts import MIN_RADIUS_CM, ROTARY_REACH_CM, CutEffect, prune_point
from edge.garden.policy import PruneDecision, ShareBasis, canopy_shares, make_policy
from edge.garden.state import GardenState
from edge.garden.types import ParameterSet, plant_catalog
from edge.perception.prunepoints import (
    PrunePointModel,
    baseline_candidates,
    plant_crop,
    select_prune_point,
)

BASELINE_CROP_PX = 96
# twice the rotary pruner's reach: a plant's repeated cuts in a session take other leaves
REPEAT_CUT_SEPARATION_CM = 2 * ROTARY_REACH_CM
CutsPerPlant = Literal["one", "per-window"]


@dataclass(frozen=True, eq=False)
class Sensing:
    """The day's overhead image (BGR), its label map (any scale) and the image's px/cm."""

    day: int
    image_bgr: np.ndarray
    labels: np.ndarray
    px_per_cm: tuple[float, float]


@dataclass(frozen=True)
class PlannedPrune:
    """One planned cut: plant, its centre and radius, the point, the rate and why;
    `cut_index` counts the plant's cuts in the session from 1."""

    plant: str
    center_cm: tuple[float, float]
    radius_cm: float
    point_cm: tuple[float, float]
    rate: float
    reason: str
    cut_index: int = 1

    @property
    def key_plant(self) -> str:
        """The plant as the cut's journal key names it: its id, and for a plant's second and
        later cuts of a session `#n` after it."""
        return self.plant if self.cut_index == 1 else f"{self.plant}#{self.cut_index}"

    def to_dict(self) -> dict[str, object]:
        """JSON-ready data (the journal's plan column)."""
        return {"plant": self.plant, "center_cm": list(self.center_cm),
                "radius_cm": self.radius_cm, "point_cm": list(self.point_cm),
                "rate": self.rate, "reason": self.reason, "cut_index": self.cut_index}

    @classmethod
    def from_dict(cls, doc: dict[str, object]) -> PlannedPrune:
        """Back from the journal."""
        center = doc["center_cm"]
        point = doc["point_cm"]
        assert isinstance(center, list) and isinstance(point, list)
        return cls(str(doc["plant"]), (float(center[0]), float(center[1])),
                   float(doc["radius_cm"]),  # type: ignore[arg-type]
                   (float(point[0]), float(point[1])), float(doc["rate"]),  # type: ignore[arg-type]
                   str(doc["reason"]), int(doc.get("cut_index", 1)))  # type: ignore[call-overload]


def plan_session(state: GardenState, policy_name: str, params: ParameterSet,
                 seed: int = 0, *, history: list[GardenState] | None = None,
                 sensing: Sensing | None = None,
                 model: PrunePointModel | None = None,
                 cut: CutEffect | None = None,
                 cuts_per_plant: CutsPerPlant = "one",
                 share_basis: ShareBasis = "canopy") -> list[PlannedPrune]:
    """The session's cuts: the policy's decisions (over-representation judged on
    `share_basis`) with a point each, a plant named several times cut once or, with
    `cuts_per_plant="per-window"`, once per naming (heavy: the `search` policy runs the
    simulator with the tool's `cut` effect, the heatmap model runs ONNX; call it in the
    worker)."""
    policy = make_policy(policy_name, params, cut, share_basis=share_basis)
    shares = None
    if sensing is not None and sensing.day == state.day:
        shares = image_shares(sensing.labels, state)
    decisions = policy.decide(state, None, np.random.default_rng([seed, state.day]),
                              shares=shares)
    named: dict[str, list[PruneDecision]] = {}
    for d in decisions:
        named.setdefault(d.plant_id, []).append(d)
    planned: list[PlannedPrune] = []
    for plant_id, times in named.items():
        reason = times[0].reason if len(times) == 1 else (
            f"{times[0].reason} (named by {len(times)} windows)")
        rates = [d.rate for d in times] if cuts_per_plant == "per-window" else [times[0].rate]
        planned += plan_cuts(state, plant_id, rates, reason, history=history,
                             sensing=sensing, model=model)
    return planned


def image_shares(labels: np.ndarray, state: GardenState) -> dict[str, float] | None:
    """Each type's share of the canopy in the day's label map (None without a canopy)."""
    return canopy_shares(labels, state.placement.type_names) or None


def perceived_points(state: GardenState, plant_id: str, history: list[GardenState],
                     sensing: Sensing, model: PrunePointModel | None, cuts: int = 1
                     ) -> list[tuple[tuple[float, float], str]]:
    """Up to `cuts` of the paper's prune points of `plant_id` from the day's image, each the
    selection's choice among the candidates at least `REPEAT_CUT_SEPARATION_CM` from the
    points before it; empty without candidates."""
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
    on_leaf = []
    for x, y in candidates:
        col, row = crop.cm_to_px(x, y)
        c, r = round(col), round(row)
        on_leaf.append(0 <= r < crop.mask.shape[0] and 0 <= c < crop.mask.shape[1]
                       and bool(crop.mask[r, c]))
    points: list[tuple[tuple[float, float], str]] = []
    left = list(zip(candidates, on_leaf, strict=True))
    while left and len(points) < cuts:
        chosen = select_prune_point(plant_id, [p for p, _ in left], [*history, state],
                                    [ok for _, ok in left])
        if chosen is None:
            break
        points.append((chosen.point_cm, f"{source}, {len(candidates)} candidates:"
                                        f" {chosen.reason}"))
        left = [(p, ok) for p, ok in left
                if math.dist(p, chosen.point_cm) >= REPEAT_CUT_SEPARATION_CM]
    return points


def plan_cuts(state: GardenState, plant_id: str, rates: Sequence[float], reason: str, *,
              history: list[GardenState] | None = None, sensing: Sensing | None = None,
              model: PrunePointModel | None = None) -> list[PlannedPrune]:
    """A plant's cuts for a policy that named it once per rate in `rates` (fractions of the
    radius): one per perceived point, up to one per rate; else one geometric cut at the
    rates compounded; none if there is nothing to cut."""
    if not rates:
        return []
    disk = state.disks[plant_id]
    if disk.radius_cm < MIN_RADIUS_CM:
        return []
    found: list[tuple[tuple[float, float], str]] = []
    if sensing is not None and sensing.day == state.day:
        found = [(p, how) for p, how in perceived_points(
                     state, plant_id, history or [], sensing, model, len(rates))
                 if math.dist(p, disk.center_cm) >= 0.1]
    if found:
        return [PlannedPrune(plant_id, disk.center_cm, disk.radius_cm,
                             (float(p[0]), float(p[1])), rate, f"{reason}; point: {how}", n)
                for n, ((p, how), rate) in enumerate(zip(found, rates, strict=False), 1)]
    rate = 1.0 - float(np.prod([1.0 - r for r in rates]))
    fallback = prune_point(state, plant_id, rate)
    if fallback is None:
        return []
    return [PlannedPrune(plant_id, disk.center_cm, disk.radius_cm,
                         (float(fallback[0]), float(fallback[1])), rate,
                         f"{reason}; point: geometric: towards the most overlapping neighbour")]


def plan_one(state: GardenState, plant_id: str, rate: float, reason: str, *,
             history: list[GardenState] | None = None, sensing: Sensing | None = None,
             model: PrunePointModel | None = None) -> PlannedPrune | None:
    """One plant's cut, None if there is nothing to cut."""
    cuts = plan_cuts(state, plant_id, [rate], reason, history=history, sensing=sensing,
                     model=model)
    return cuts[0] if cuts else None
