"""Pruning policies: which plants to cut back on a day, by how much, and why.

`none` never prunes. `analytic` is AlphaGardenSim's reference policy: a type whose share of
the canopy exceeds a threshold is over-represented, and at each sector (plant centres plus
a few random points) whose 5 x 5 cm window is mostly owned by such a type the tallest plant
there is pruned by the prune rate. `search` runs the analytic selection at several prune
rates on a copy of the garden and keeps the rate that maximises a weighted sum of diversity
and coverage a few days later.

A type's share of the canopy is its raw share of the canopy's cells by default, as
AlphaGardenSim's policy takes it (`share_basis = "canopy"`); with `"normalised"` it is the
share of the paper's size-normalised coverage v_i = c_i (R / R_i)^2, the quantity whose
evenness the diversity measures, so a big type is not cut for the size it is meant to have.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from edge.errors import UserError
from edge.garden.cuts import CUT_EFFECTS, CutEffect, cut_plant
from edge.garden.metrics import metrics_from_labels, metrics_from_type_coverage, owner_map
from edge.garden.sim import AG_RANDOM_POINT_BOUNDS_CM, AG_RANDOM_POINTS, GardenSimulator
from edge.garden.state import GardenState
from edge.garden.types import ParameterSet, plant_catalog


@dataclass(frozen=True)
class PruningSchedule:
    """Prune days of a cycle: from `first_day` every `every_days` days, before `last_day`."""

    first_day: int = 30
    every_days: int = 5
    last_day: int = 60

    def __post_init__(self) -> None:
        if self.first_day < 0 or self.every_days < 1 or self.last_day < self.first_day:
            raise UserError(
                f"bad pruning schedule: first_day={self.first_day}, every_days={self.every_days},"
                f" last_day={self.last_day} (need 0 <= first <= last and every >= 1)"
            )

    @classmethod
    def for_params(cls, params: ParameterSet, last_day: int) -> PruningSchedule:
        """The schedule a parameter set's protocol uses: the paper's (day 30, every 5 days),
        or AlphaGardenSim's analytic policy, which looks every day from day 21."""
        if params.prune_protocol == "alphagarden":
            return cls(AG_PRUNE_FIRST_DAY, 1, max(last_day, AG_PRUNE_FIRST_DAY))
        return cls(last_day=max(last_day, 30))

    def is_prune_day(self, day: int) -> bool:
        return (self.first_day <= day < self.last_day
                and (day - self.first_day) % self.every_days == 0)


AG_PRUNE_FIRST_DAY = 21  # AlphaGardenSim: timestep > PRUNE_DELAY * 22 sector observations


@dataclass(frozen=True)
class PruneDecision:
    """Cut plant `plant_id` back by `rate` (r <- r (1 - rate)); `reason` says why."""

    plant_id: str
    rate: float
    reason: str


ShareBasis = Literal["canopy", "normalised"]
SHARE_BASES: tuple[ShareBasis, ...] = ("canopy", "normalised")


@dataclass(frozen=True)
class AnalyticConfig:
    """Parameters of the analytic policy (AlphaGardenSim's values by default); `share_basis`:
    what a type's share of the canopy is measured as (module docstring)."""

    share_threshold: float = 0.17
    prune_rate: float = 0.15
    window_cm: int = 5
    window_min_cells: int = 20
    sectors_per_plant: float = 1.1
    share_basis: ShareBasis = "canopy"

    def __post_init__(self) -> None:
        if self.share_basis not in SHARE_BASES:
            raise UserError(f"unknown share basis {self.share_basis!r}"
                            f" (choose from {', '.join(SHARE_BASES)})")

    @property
    def share_name(self) -> str:
        """What the shares are of, for reasons."""
        return "the canopy" if self.share_basis == "canopy" else "the size-normalised canopy"


@dataclass
class Policy:
    """A pruning policy; `decide` is called on prune days only."""

    name: str = "none"

    def decide(self, state: GardenState, sim: GardenSimulator | None = None,
               rng: np.random.Generator | None = None, *,
               shares: Mapping[str, float] | None = None) -> list[PruneDecision]:
        """The cuts of prune day `state.day`. `shares`: each type's share of the canopy as
        measured elsewhere (the overhead image), used for the over-representation test in
        place of the disks' own."""
        return []


@dataclass
class AnalyticPolicy(Policy):
    name: str = "analytic"
    config: AnalyticConfig = field(default_factory=AnalyticConfig)

    def decide(self, state: GardenState, sim: GardenSimulator | None = None,
               rng: np.random.Generator | None = None, *,
               shares: Mapping[str, float] | None = None) -> list[PruneDecision]:
        return select_prunes(state, self.config.prune_rate, self.config,
                             rng or np.random.default_rng(state.day), shares=shares)


@dataclass
class SearchPolicy(Policy):
    """Analytic selection with the prune rate chosen by look-ahead on a simulator copy."""

    name: str = "search"
    config: AnalyticConfig = field(default_factory=AnalyticConfig)
    rates: Sequence[float] = (0.05, 0.1, 0.16, 0.2, 0.3, 0.4)
    lookahead_days: int = 5
    params: ParameterSet | None = None
    cut: CutEffect = field(default_factory=lambda: CUT_EFFECTS["ideal"])

    def weights(self, day: int) -> tuple[float, float]:
        """(w_diversity, w_coverage): w1 = (day - 20) / 50 clipped to 0..1, w2 = 1 - w1."""
        w1 = float(np.clip((day - 20) / 50, 0.0, 1.0))
        return w1, 1.0 - w1

    def decide(self, state: GardenState, sim: GardenSimulator | None = None,
               rng: np.random.Generator | None = None, *,
               shares: Mapping[str, float] | None = None) -> list[PruneDecision]:
        rng = rng or np.random.default_rng(state.day)
        if sim is None:
            if self.params is None:
                raise ValueError("the search policy needs a simulator or a parameter set")
            sim = GardenSimulator.from_state(state, self.params, seed=state.day)
        w_div, w_cov = self.weights(state.day)
        best: tuple[float, list[PruneDecision]] | None = None
        seed = int(rng.integers(1 << 31))
        for rate in self.rates:
            decisions = select_prunes(state, rate, self.config, np.random.default_rng(seed),
                                      shares=shares)
            trial = sim.copy()
            for d in decisions:
                cut_plant(trial, d.plant_id, d.rate, self.cut)
            trial.run(self.lookahead_days)
            m = trial.metrics()
            score = w_div * m.diversity + w_cov * m.coverage
            if best is None or score > best[0] + 1e-12:
                best = (score, [PruneDecision(d.plant_id, d.rate,
                                              f"{d.reason}; rate {rate:g} scored {score:.3f}")
                                for d in decisions])
        return best[1] if best else []


def canopy_shares(labels: np.ndarray, type_names: Sequence[str]) -> dict[str, float]:
    """Each type's share of the canopy in a label map (catalog label ids, 0 soil); empty
    without a canopy."""
    per_type = metrics_from_labels(labels, type_names).per_type
    canopy = sum(per_type.values())
    return {t: c / canopy for t, c in per_type.items()} if canopy > 0 else {}


def size_normalised_shares(shares: Mapping[str, float]) -> dict[str, float]:
    """Canopy shares turned into shares of the paper's v_i = c_i (R / R_i)^2 (R_i each type's
    r_max, R their mean over the types given); empty when they sum to 0."""
    v = metrics_from_type_coverage(shares, sum(shares.values())).normalised
    total = sum(v.values())
    return {t: x / total for t, x in v.items()} if total > 0 else {}


def over_represented(state: GardenState, owner: np.ndarray, threshold: float,
                     shares: Mapping[str, float] | None = None,
                     basis: ShareBasis = "canopy"
                     ) -> tuple[np.ndarray, dict[str, float], set[str]]:
    """For the canopy `owner` (plant index + 1 per cell, 0 soil): the type label of each
    cell, each type's share on `basis`, and the types whose share is over `threshold`
    (none without a canopy). The canopy shares are the canopy's own, or `shares` when given
    (as measured elsewhere: the overhead image)."""
    labels = np.array([0] + [plant_catalog().label_id(p.type) for p in state.plants],
                      np.uint8)[owner]
    found = dict(shares) if shares is not None else canopy_shares(
        labels, state.placement.type_names)
    if basis == "normalised":
        found = size_normalised_shares(found)
    return labels, found, {t for t, s in found.items() if s > threshold}


def select_prunes(state: GardenState, rate: float, config: AnalyticConfig,
                  rng: np.random.Generator, *, shares: Mapping[str, float] | None = None
                  ) -> list[PruneDecision]:
    """The analytic selection: plants of over-represented types owning their sector's
    window (over-represented by `shares` when given, else by the disks' canopy)."""
    owner = owner_map(state)
    plants = state.plants
    _, shares, over = over_represented(state, owner, config.share_threshold, shares,
                                       config.share_basis)
    if not over:
        return []
    rows, cols = owner.shape
    centres = [state.disks[p.id].center_cm for p in plants if state.stages[p.id].visible]
    extra = max(0, round(config.sectors_per_plant * len(plants)) - len(centres))
    sectors = centres + [(float(rng.uniform(0, cols)), float(rng.uniform(0, rows)))
                         for _ in range(extra)]
    half = config.window_cm // 2
    chosen: dict[str, PruneDecision] = {}
    for x, y in sectors:
        c, r = int(x), int(y)
        window = owner[max(0, r - half): r + half + 1, max(0, c - half): c + half + 1]
        ids, counts = np.unique(window[window > 0], return_counts=True)
        for idx in ids[np.argsort(-counts)]:
            plant = plants[idx - 1]
            owned = int(counts[ids == idx][0])
            if plant.type in over and owned > config.window_min_cells and plant.id not in chosen:
                chosen[plant.id] = PruneDecision(
                    plant.id, rate,
                    f"{plant.type} holds {shares[plant.type]:.0%} of {config.share_name}"
                    f" (over {config.share_threshold:.0%}); owns {owned} of"
                    f" {config.window_cm * config.window_cm} cells at ({x:.0f}, {y:.0f}) cm",
                )
            break  # the window's main owner only: the tallest plant there
    return list(chosen.values())


@dataclass
class AlphaGardenAnalyticPolicy(Policy):
    """AlphaGardenSim's analytic policy as its code does it (`baselines/analytic_policy.py`
    160-194, `garden.py` 244-255 and 816-849): on every day it is called, the types over
    `share_threshold` of the canopy are violations; in each sector (the plants' seeds and
    two random points) whose 5 x 5 window, one column left of centre, has more than
    `window_min_cells` cells of a violating type, every plant that is the tallest in at
    least one cell of the centred 5 x 5 window is cut by `prune_rate`, whatever its type
    (a plant can be cut by several sectors a day)."""

    name: str = "analytic"
    config: AnalyticConfig = field(default_factory=AnalyticConfig)

    def decide(self, state: GardenState, sim: GardenSimulator | None = None,
               rng: np.random.Generator | None = None, *,
               shares: Mapping[str, float] | None = None) -> list[PruneDecision]:
        rng = rng or np.random.default_rng(state.day)
        # the simulator's own canopy when there is one (seeds cover their cell there)
        owner = sim.last_owner if sim is not None else owner_map(state)
        plants = state.plants
        labels, _, over = over_represented(state, owner, self.config.share_threshold, shares,
                                           self.config.share_basis)
        if not over:
            return []
        rows, cols = owner.shape
        (x0, x1), (y0, y1) = AG_RANDOM_POINT_BOUNDS_CM
        sectors = [p.seed_cm for p in plants] + [
            (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
            for _ in range(AG_RANDOM_POINTS)]
        half = self.config.window_cm // 2
        over_labels = {t: plant_catalog().label_id(t) for t in over}
        decisions = []
        for x, y in sectors:
            c, r = min(int(x), cols - 1), min(int(y), rows - 1)
            test = labels[max(0, r - half): r + half + 1, max(0, c - half - 1): c + half]
            hit = [t for t, label in over_labels.items()
                   if int(np.count_nonzero(test == label)) > self.config.window_min_cells]
            if not hit:
                continue
            window = owner[max(0, r - half): r + half + 1, max(0, c - half): c + half + 1]
            for idx in np.unique(window[window > 0]):
                plant = plants[int(idx) - 1]
                decisions.append(PruneDecision(
                    plant.id, self.config.prune_rate,
                    f"{', '.join(sorted(hit))} over {self.config.share_threshold:.0%} of "
                    f"{self.config.share_name} and owning the window at ({x:.0f}, {y:.0f})"
                    f" cm: {plant.id} is "
                    "the tallest in one of its cells"))
        return decisions


POLICIES = ("none", "analytic", "search")


def make_policy(name: str, params: ParameterSet | None = None,
                cut: CutEffect | None = None, *, share_basis: ShareBasis = "canopy") -> Policy:
    """A policy by name; `search` looks ahead with `params` and the tool's `cut` effect; the
    analytic selections judge shares on `share_basis`."""
    config = AnalyticConfig(share_basis=share_basis)
    if name == "none":
        return Policy()
    if name == "analytic":
        if params is not None and params.mechanics == "alphagarden":
            return AlphaGardenAnalyticPolicy(config=config)
        return AnalyticPolicy(config=config)
    if name == "search":
        return SearchPolicy(params=params, cut=cut or CUT_EFFECTS["ideal"], config=config)
    raise UserError(f"unknown policy {name!r} (choose from {', '.join(POLICIES)})")
