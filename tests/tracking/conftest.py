"""Fixtures of the tracking tests: small beds and low resolutions, so every test stays fast."""

from __future__ import annotations

import numpy as np
import pytest

from edge.garden.metrics import label_map_from_state
from edge.garden.sim import GardenSimulator
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage, load_placement
from edge.garden.types import ParameterSet, load_parameter_set
from edge.tracking.labels import LabelFrame


@pytest.fixture(scope="session")
def params() -> ParameterSet:
    return load_parameter_set("calibrated")


@pytest.fixture(scope="session")
def paper20() -> Placement:
    return load_placement("paper-20")


@pytest.fixture(scope="session")
def simulated_days(paper20: Placement, params: ParameterSet) -> list[GardenState]:
    """The paper-20 garden simulated for 20 days (index 0 is day 1)."""
    sim = GardenSimulator(paper20, params, seed=0)
    states = []
    for _ in range(20):
        sim.step()
        states.append(sim.state())
    return states


def disk_frame(state: GardenState, px_per_cm: float) -> LabelFrame:
    """The state's disks rasterised (tallest on top) as a label frame."""
    return LabelFrame(label_map_from_state(state, px_per_cm), px_per_cm, px_per_cm, state.day)


def two_plant_state(day: int, radii_cm: tuple[float, float], types: tuple[str, str] = (
        "kale", "cilantro"), centers_cm: tuple[tuple[float, float], tuple[float, float]] = (
        (20.0, 20.0), (45.0, 20.0)), bed: Bed | None = None) -> GardenState:
    """A 60 x 40 cm bed (default) with two plants at the given radii (0: not germinated)."""
    bed = bed or Bed(60.0, 40.0)
    plants = (Plant("a", types[0], centers_cm[0]), Plant("b", types[1], centers_cm[1]))
    placement = Placement(bed, plants, "two")
    disks = {p.id: Disk(p.seed_cm, r) for p, r in zip(plants, radii_cm, strict=True)}
    stages = {p.id: Stage.GROWTH if r > 0 else Stage.GERMINATION
              for p, r in zip(plants, radii_cm, strict=True)}
    heights = {p.id: 0.5 * r for p, r in zip(plants, radii_cm, strict=True)}
    return GardenState(day, placement, disks, stages, heights)


def blank_like(frame: LabelFrame, day: int) -> LabelFrame:
    return LabelFrame(np.zeros_like(frame.labels), frame.px_per_cm_x, frame.px_per_cm_y, day)
