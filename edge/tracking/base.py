"""What every bounding-disk tracker shares: the day's search bounds from the simulator, the
day-to-day limits on a disk, the wilting of fully occluded plants, and the commit of
measurements into the next TrackedState.

Per plant and day (cm; `gap` = days since the prior state):
  predicted  the simulator's radius one day (or `gap` days) ahead with ample water
             (`predict_next_day`): the largest radius the plant can have reached.
  upper      max(min_search_radius_cm, max(predicted, prior) + gap (slack_cm + slack_fraction
             prior)), optionally capped at prior * max_growth_ratio^gap for priors of at least
             growth_ratio_from_cm (the research code's 1.1x clamp; off by default, see below).
  lower      prior * min_shrink_ratio^gap (the research code's 0.9x clamp).
A tracker measures a radius, a centroid of the plant's pixels and the visible pixel count
inside these bounds; the commit then
  - clips the radius to [lower, upper];
  - moves the centre `center_blend` of the way to the centroid (the research code's mean of
    old centre and centroid), at most `max_center_step_cm` a day (research: about 7 px, 0.6 cm),
    and keeps it within `max_seed_offset_fraction` of the radius from the seed (a rule of ours:
    a plant's stem stays at its seed; the default 0 keeps the centre there);
  - for a plant hidden under other plants (`hidden_keeps_radius`: its disk shows more of
    other types than of soil), does not let the radius shrink: the leaves over it, not a
    cut, explain what it does not show; fully hidden, it grows by `hidden_growth_share` of
    the simulator's ample-water growth (the prediction above, which shades it by its
    neighbours) (HIDDEN);
  - a plant never seen whose seed lies under other plants' leaves (more of them than soil
    within `unseen_cover_radius_cm` of the seed) once the prediction has it germinated
    takes the predicted radius (HIDDEN), and grows on as a hidden plant;
  - for a plant that was visible and now shows fewer than `min_visible_cm2` of its type in its
    search disk without other plants over it, shrinks the disk with the simulator's wilting
    model (the parameter set's wilting days and final radius) from the radius it had when it
    disappeared, stage WILTING; it is never dropped and is measured again as soon as it shows;
  - a plant never seen yet stays a seed of radius 0 at its seed position (GERMINATION).
Confidence (0..1) per plant: for a measured disk, the fraction of its pixels that are of the
plant's type, halved when the measurement sat on a radius bound (the limits, not the image,
decided the radius); 0.5 for a plant seen but too small for a disk; 1 for a seed not yet up
(the image shows nothing there); for a wilting, occluded plant 0.5 x (radius / radius when it
disappeared), falling as it stays hidden.
Which rules, and why. Today's figures (mean circle IoU over days 20-60 against the true
disks, true label maps at 3 px/cm) come from four gardens that are not the held-out ones
(random protocol placements from default_rng(31337), garden seeds 4242-4245, K-Means):
  - centre at the seed (max_seed_offset_fraction 0 instead of 0.2): 0.564 -> 0.666 on the
    first three (the simulator's disks never leave their seed; a leaning canopy pulls the
    centroid away, and 0.2 r is 5 cm on a 25 cm plant);
  - hidden plants keep their radius: 0.666 -> 0.699 (a third of the plant-days after day 20
    show less than 20 % of their disk; the 0.9x clamp shrank them by a tenth a day, then the
    wilting model took them);
  - on the four gardens grown with today's image-calibrated set (0.698 with K-Means), fully
    hidden plants that only kept their radius were 7.6 cm too small on average (IoU 0.235
    over 666 plant-days), and 164 plant-days of plants germinated under a neighbour and
    never seen scored 0. Growing hidden plants by a share of the ample-water growth: 0.25
    0.759, 0.5 0.806, 1.0 0.770; with the unseen seeds grown too: 0.25 0.800, 0.4 0.820,
    0.5 0.844, 0.6 0.844, 0.75 0.836, 1.0 0.808. The default is 0.5, where the hidden
    plants' mean radius error is -0.1 cm;
  - the research code's 0.9x shrink clamp is kept, for plants not hidden: what a cut takes
    shows soil, not other plants;
  - its 1.1x growth clamp stays off: the simulator's ample-water prediction already bounds
    growth per plant, and calibrated plants grow far more than 10 % a day in their fast phase;
  - a wider radius bound (the type's mean r_max + 2 sd in the prediction) changed nothing
    (0.561 against 0.564): disks of plants that show themselves are not held by the bound.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from edge.garden.sim import predict_next_day
from edge.garden.state import Disk, GardenState, Placement, Stage
from edge.garden.types import ParameterSet, load_parameter_set, plant_catalog
from edge.tracking.geometry import window
from edge.tracking.labels import LabelFrame
from edge.tracking.state import TrackedState

PRIOR = "prior"
"""Tracker name of a disk carried over from the prior state (a seed not yet seen)."""
WILTING = "wilting"
"""Tracker name of a fully occluded plant's disk, shrunk with the wilting model."""
HIDDEN = "hidden"
"""Tracker name of a plant hidden under other plants' leaves, kept at its last radius."""


@dataclass(frozen=True)
class TrackingLimits:
    """Day-to-day limits on a plant's disk (cm, per day), shared by all trackers."""

    min_search_radius_cm: float = 4.5
    slack_cm: float = 0.5
    slack_fraction: float = 0.05
    max_growth_ratio: float | None = None
    growth_ratio_from_cm: float = 4.5
    min_shrink_ratio: float = 0.9
    center_blend: float = 0.5
    max_center_step_cm: float = 0.6
    max_seed_offset_fraction: float | None = 0.0
    min_visible_cm2: float = 0.2
    hidden_keeps_radius: bool = True
    hidden_growth_share: float = 0.5
    unseen_cover_radius_cm: float | None = 3.0

    def __post_init__(self) -> None:
        if not 0.0 < self.min_shrink_ratio <= 1.0:
            raise ValueError(f"min_shrink_ratio must lie in (0, 1], got {self.min_shrink_ratio}")
        if self.max_growth_ratio is not None and self.max_growth_ratio < 1.0:
            raise ValueError(f"max_growth_ratio must be >= 1, got {self.max_growth_ratio}")
        if not 0.0 <= self.center_blend <= 1.0:
            raise ValueError(f"center_blend must lie in 0..1, got {self.center_blend}")
        if not 0.0 <= self.hidden_growth_share <= 1.0:
            raise ValueError("hidden_growth_share must lie in 0..1, got"
                             f" {self.hidden_growth_share}")
        if self.unseen_cover_radius_cm is not None and self.unseen_cover_radius_cm <= 0:
            raise ValueError("unseen_cover_radius_cm must be > 0 or None, got"
                             f" {self.unseen_cover_radius_cm}")


@dataclass(frozen=True)
class SearchBounds:
    """Per plant id: the simulator's predicted radius and the radius bounds of the day (cm)."""

    predicted_cm: Mapping[str, float]
    lower_cm: Mapping[str, float]
    upper_cm: Mapping[str, float]


@dataclass(frozen=True)
class Measurement:
    """What a tracker saw of one plant: radius (cm), centroid of its pixels (cm, or None when
    none lie in the disk) and how many pixels of its type it could see in its search disk."""

    radius_cm: float
    centroid_cm: tuple[float, float] | None
    visible_px: float


def wilted_radius_cm(onset_radius_cm: float, days: int, params: ParameterSet) -> float:
    """The simulator's wilting model: from `onset_radius_cm`, shrink geometrically to
    min(onset / 2, wilt_final_radius_cm) over the mean wilting days, then stay there."""
    c = params.constants
    wilting_days = max(1, round(c.wilting_days[0]))
    final = min(onset_radius_cm / 2.0, c.wilt_final_radius_cm)
    if onset_radius_cm <= 0 or final >= onset_radius_cm:
        return onset_radius_cm
    factor = (final / onset_radius_cm) ** (1.0 / wilting_days)
    return onset_radius_cm * factor ** min(max(days, 0), wilting_days)


def predicted_radii_cm(prior: GardenState, params: ParameterSet, days: int) -> dict[str, float]:
    """Each plant's radius `days` days after the prior with ample water (cm).

    Plants are simulated as growing (radius > 0) or germinating (radius 0), whatever the
    tracker's stage, so the prediction is the largest radius they can have reached.
    """
    stages = {pid: Stage.GROWTH if d.radius_cm > 0 else Stage.GERMINATION
              for pid, d in prior.disks.items()}
    state = GardenState(prior.day, prior.placement, prior.disks, stages, prior.heights_cm)
    for _ in range(max(1, days)):
        state = predict_next_day(state, params)
    return {pid: d.radius_cm for pid, d in state.disks.items()}


def _disk_labels(frame: LabelFrame, disk: Disk) -> np.ndarray | None:
    """The labels of the pixels inside the disk, or None for an empty disk."""
    if disk.radius_cm <= 0:
        return None
    w = window(frame, disk.center_cm, disk.radius_cm)
    labels = w.labels[w.dist_cm <= np.float32(disk.radius_cm)]
    return labels if labels.size else None


def own_fill(frame: LabelFrame, disk: Disk, label_id: int) -> float:
    """Fraction (0..1) of the disk's pixels that are of the label; 0 for an empty disk."""
    labels = _disk_labels(frame, disk)
    return 0.0 if labels is None else float(np.count_nonzero(labels == label_id)) / labels.size


def other_cover(frame: LabelFrame, disk: Disk, label_id: int) -> float:
    """Fraction (0..1) of the disk's pixels labelled as another plant type (occlusion)."""
    labels = _disk_labels(frame, disk)
    if labels is None:
        return 0.0
    return float(np.count_nonzero((labels != 0) & (labels != label_id))) / labels.size


class DiskTracker(ABC):
    """A bounding-disk tracker of one garden: feed it each day's label map with `update`."""

    name: str = "tracker"

    def __init__(self, placement: Placement, params: ParameterSet | None = None,
                 limits: TrackingLimits | None = None) -> None:
        self.placement = placement
        self.params = params if params is not None else load_parameter_set("calibrated")
        self.limits = limits if limits is not None else TrackingLimits()
        catalog = plant_catalog()
        self.label_ids = {p.id: catalog.label_id(p.type) for p in placement.plants}
        self.reset()

    def reset(self) -> None:
        """Back to day 0: every plant a seed of radius 0."""
        garden = GardenState.initial(self.placement)
        ids = [p.id for p in self.placement.plants]
        self._state = TrackedState(garden, dict.fromkeys(ids, PRIOR), dict.fromkeys(ids, 1.0))
        self._occluded_days: dict[str, int] = dict.fromkeys(ids, 0)
        self._onset_cm: dict[str, float] = dict.fromkeys(ids, 0.0)

    def resume(self, state: GardenState | TrackedState) -> None:
        """Continue tracking from a stored state (e.g. after a restart) instead of day 0.

        Plants shown as wilting resume their wilting from their current radius.
        """
        tracked = state if isinstance(state, TrackedState) else TrackedState(
            state, dict.fromkeys(state.disks, PRIOR), dict.fromkeys(state.disks, 1.0))
        garden = tracked.garden
        if {p.id for p in garden.plants} != {p.id for p in self.placement.plants}:
            raise ValueError("the state to resume from has other plants than this tracker")
        self._state = tracked
        self._occluded_days = dict.fromkeys(garden.disks, 0)
        self._onset_cm = dict.fromkeys(garden.disks, 0.0)

    @property
    def state(self) -> TrackedState:
        """The latest tracked state (day 0 before the first update)."""
        return self._state

    def bounds(self, prior: GardenState, gap_days: int) -> SearchBounds:
        """The day's predicted radius and radius bounds per plant (cm); see the module doc."""
        lim = self.limits
        pred = predicted_radii_cm(prior, self.params, gap_days)
        lower, upper = {}, {}
        for pid, d in prior.disks.items():
            r = d.radius_cm
            up = max(pred[pid], r) + gap_days * (lim.slack_cm + lim.slack_fraction * r)
            if lim.max_growth_ratio is not None and r >= lim.growth_ratio_from_cm:
                up = min(up, r * lim.max_growth_ratio**gap_days + lim.slack_cm)
            lo = r * lim.min_shrink_ratio**gap_days
            upper[pid] = max(lim.min_search_radius_cm, up, lo)
            lower[pid] = lo
        return SearchBounds(pred, lower, upper)

    def update(self, frame: LabelFrame) -> TrackedState:
        """Track one day's label map; returns (and keeps) the new state."""
        prior = self._state.garden
        gap = self._gap(frame)
        bounds = self.bounds(prior, gap)
        measured = self.measure(frame, prior, bounds)
        return self.commit(frame, bounds, {pid: (m, self.name) for pid, m in measured.items()})

    @abstractmethod
    def measure(self, frame: LabelFrame, prior: GardenState,
                bounds: SearchBounds) -> dict[str, Measurement]:
        """This tracker's measurement of every plant (plant id -> Measurement)."""

    def _gap(self, frame: LabelFrame) -> int:
        gap = frame.day - self._state.day
        if gap < 1:
            raise ValueError(f"label map of day {frame.day} is not after the tracked day"
                             f" {self._state.day}")
        return gap

    def commit(self, frame: LabelFrame, bounds: SearchBounds,
               chosen: Mapping[str, tuple[Measurement, str]]) -> TrackedState:
        """Apply the limits to the chosen (measurement, tracker name) per plant and keep the
        resulting TrackedState."""
        lim = self.limits
        prior = self._state.garden
        gap = frame.day - prior.day
        min_px = max(1.0, lim.min_visible_cm2 / frame.pixel_area_cm2)
        disks: dict[str, Disk] = {}
        stages: dict[str, Stage] = {}
        names: dict[str, str] = {}
        conf: dict[str, float] = {}
        for p in self.placement.plants:
            pid = p.id
            old = prior.disks[pid]
            m, name = chosen[pid]
            lo, up = bounds.lower_cm[pid], bounds.upper_cm[pid]
            hidden = lim.hidden_keeps_radius and old.radius_cm > 0 and self._hidden(frame, old, pid)
            if hidden:  # other plants' leaves over it, not soil: it did not shrink
                lo = max(lo, old.radius_cm)
                up = max(up, lo)
            if hidden and m.visible_px < min_px:
                grown = old.radius_cm + lim.hidden_growth_share * max(
                    0.0, bounds.predicted_cm[pid] - old.radius_cm)
                disks[pid] = Disk(old.center_cm, float(min(max(lo, grown), up)))
                stages[pid] = prior.stages[pid] if prior.stages[pid].visible else Stage.GROWTH
                names[pid] = HIDDEN
                conf[pid] = 0.25
                self._occluded_days[pid] = 0
            elif m.visible_px >= min_px:
                r = float(np.clip(m.radius_cm, lo, up))
                at_bound = m.radius_cm >= up - 1e-6 or (lo > 0 and m.radius_cm <= lo + 1e-6)
                center = self._move_center(old.center_cm, m.centroid_cm, p.seed_cm, r, gap)
                disks[pid] = Disk(center, r)
                stages[pid] = Stage.GROWTH if r > 0 else Stage.GERMINATION
                names[pid] = name
                fill = own_fill(frame, disks[pid], self.label_ids[pid])
                conf[pid] = fill * (0.5 if at_bound else 1.0) if r > 0 else 0.5
                self._occluded_days[pid] = 0
            elif (old.radius_cm <= 0 and lim.unseen_cover_radius_cm is not None
                  and bounds.predicted_cm[pid] > 0
                  and self._hidden(frame, Disk(p.seed_cm, lim.unseen_cover_radius_cm), pid)):
                # never seen, its seed under other plants' leaves: it grows there unseen
                disks[pid] = Disk(p.seed_cm, float(bounds.predicted_cm[pid]))
                stages[pid] = Stage.GROWTH
                names[pid] = HIDDEN
                conf[pid] = 0.25
            elif old.radius_cm <= 0 and self._occluded_days[pid] == 0:
                disks[pid] = Disk(p.seed_cm, 0.0)
                stages[pid] = Stage.GERMINATION
                names[pid] = PRIOR
                conf[pid] = 1.0
            else:
                if self._occluded_days[pid] == 0:
                    self._onset_cm[pid] = old.radius_cm
                self._occluded_days[pid] += gap
                onset = self._onset_cm[pid]
                r = wilted_radius_cm(onset, self._occluded_days[pid], self.params)
                disks[pid] = Disk(old.center_cm, r)
                stages[pid] = Stage.WILTING
                names[pid] = WILTING
                conf[pid] = 0.5 * (r / onset) if onset > 0 else 0.0
        garden = GardenState(frame.day, self.placement, disks, stages)
        self._state = TrackedState(garden, names, conf)
        return self._state

    def _hidden(self, frame: LabelFrame, disk: Disk, pid: str) -> bool:
        """Whether the plant's disk shows more of other plants than of soil where it does
        not show itself (occluded rather than shrunk or gone)."""
        labels = _disk_labels(frame, disk)
        if labels is None:
            return False
        own = labels == self.label_ids[pid]
        soil = np.count_nonzero(labels == 0)
        others = labels.size - soil - np.count_nonzero(own)
        return others > soil

    def _move_center(self, old: tuple[float, float], centroid: tuple[float, float] | None,
                     seed: tuple[float, float], radius_cm: float,
                     gap: int) -> tuple[float, float]:
        lim = self.limits
        if centroid is None:
            return old
        ox, oy = old
        dx, dy = lim.center_blend * (centroid[0] - ox), lim.center_blend * (centroid[1] - oy)
        step = math.hypot(dx, dy)
        max_step = lim.max_center_step_cm * gap
        if step > max_step > 0:
            dx, dy = dx * max_step / step, dy * max_step / step
        nx, ny = ox + dx, oy + dy
        if lim.max_seed_offset_fraction is not None:
            off = math.hypot(nx - seed[0], ny - seed[1])
            max_off = lim.max_seed_offset_fraction * radius_cm
            if off > max_off:
                k = max_off / off if off > 0 else 0.0
                nx, ny = seed[0] + (nx - seed[0]) * k, seed[1] + (ny - seed[1]) * k
        return (float(nx), float(ny))
