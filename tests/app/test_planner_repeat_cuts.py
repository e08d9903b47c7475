"""A plant the policy names several times (AlphaGardenSim's analytic policy names it once per
sector window it is tallest in): cut once by default, or as many times at separate points
(`garden.cuts_per_plant = "per-window"`)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from edge.app.planner import (
    REPEAT_CUT_SEPARATION_CM,
    PlannedPrune,
    Sensing,
    plan_cuts,
    plan_one,
    plan_session,
)
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage
from edge.garden.types import load_parameter_set, plant_catalog


def _kale_over_sorrel() -> GardenState:
    """A big kale whose disk covers two sorrel seeds: the windows at all three seeds are
    kale's."""
    plants = (Plant("big", "kale", (40, 40)), Plant("s1", "sorrel", (30, 40)),
              Plant("s2", "sorrel", (50, 40)), Plant("mid", "cilantro", (100, 100)))
    return GardenState(
        35, Placement(Bed(120, 120), plants),
        {"big": Disk((40, 40), 25), "s1": Disk((30, 40), 1), "s2": Disk((50, 40), 1),
         "mid": Disk((100, 100), 6)},
        {p.id: Stage.GROWTH for p in plants}, {"big": 9, "s1": 1, "s2": 1, "mid": 2})


def _sensing(state: GardenState) -> Sensing:
    """The day's image at 1 px/cm: the kale and the cilantro as discs."""
    labels = np.zeros((120, 120), np.uint8)
    for plant_id, type_name in (("big", "kale"), ("mid", "cilantro")):
        disk = state.disks[plant_id]
        centre = (int(disk.center_cm[0]), int(disk.center_cm[1]))
        cv2.circle(labels, centre, int(disk.radius_cm), int(plant_catalog().label_id(type_name)),
                   -1)
    image = np.zeros((120, 120, 3), np.uint8)
    image[labels > 0] = (40, 160, 40)
    return Sensing(state.day, image, labels, (1.0, 1.0))


def test_a_plant_named_by_several_windows_is_cut_once_by_default():
    state = _kale_over_sorrel()
    planned = plan_session(state, "analytic", load_parameter_set("calibrated"),
                           sensing=_sensing(state))
    assert [(p.plant, p.cut_index, p.rate) for p in planned] == [("big", 1, 0.15)]
    assert "named by 3 windows" in planned[0].reason


def test_per_window_cuts_give_a_plant_a_cut_for_each_naming_at_separate_points():
    state = _kale_over_sorrel()
    planned = plan_session(state, "analytic", load_parameter_set("calibrated"),
                           sensing=_sensing(state), cuts_per_plant="per-window")
    big = [p for p in planned if p.plant == "big"]
    assert len(big) == 3, [p.reason for p in planned]
    assert [p.cut_index for p in big] == [1, 2, 3]
    assert [p.key_plant for p in big] == ["big", "big#2", "big#3"]
    assert all("named by 3 windows" in p.reason and "baseline" in p.reason for p in big)
    points = [p.point_cm for p in big]
    assert all(math.dist(a, b) >= REPEAT_CUT_SEPARATION_CM
               for i, a in enumerate(points) for b in points[i + 1:])
    # the first is the one a single cut would take
    one = plan_one(state, "big", 0.15, "x", sensing=_sensing(state))
    assert one is not None and one.point_cm == points[0] and one.cut_index == 1


def test_without_the_days_image_a_plant_named_three_times_gets_one_deeper_cut():
    state = _kale_over_sorrel()
    cuts = plan_cuts(state, "big", [0.15, 0.15, 0.15], "named thrice")
    assert len(cuts) == 1 and cuts[0].cut_index == 1
    assert math.isclose(cuts[0].rate, 1 - 0.85 ** 3)
    single = plan_one(state, "big", 0.15, "once")
    assert single is not None
    # the geometric point lies at (1 - rate) of the radius: the compounded cut goes deeper
    centre = state.disks["big"].center_cm
    assert math.dist(cuts[0].point_cm, centre) < math.dist(single.point_cm, centre)


def test_fewer_separate_candidates_than_namings_give_fewer_cuts():
    state = _kale_over_sorrel()
    cuts = plan_cuts(state, "big", [0.15] * 40, "named often", sensing=_sensing(state))
    assert 1 < len(cuts) < 40  # the baseline's eight candidates, thinned by the separation
    assert plan_cuts(state, "big", [], "never") == []


def test_a_journal_plan_without_a_cut_index_is_the_plants_first_cut():
    cut = PlannedPrune("kale_1", (30.0, 30.0), 10.0, (38.0, 30.0), 0.15, "planned")
    doc = cut.to_dict()
    del doc["cut_index"]  # as journals written before repeated cuts hold it
    assert PlannedPrune.from_dict(doc) == cut and cut.key_plant == "kale_1"


def test_the_configuration_names_how_often_a_plant_is_cut_and_on_what_shares():
    import datetime as dt

    import pytest
    from pydantic import ValidationError

    from edge.app.config import GardenConfig

    day0 = dt.date(2026, 5, 1)
    assert GardenConfig(cycle_start=day0).cuts_per_plant == "one"
    assert GardenConfig(cycle_start=day0, cuts_per_plant="per-window").cuts_per_plant \
        == "per-window"
    with pytest.raises(ValidationError, match="cuts_per_plant"):
        GardenConfig(cycle_start=day0, cuts_per_plant="twice")
    assert GardenConfig(cycle_start=day0).over_representation == "canopy"
    with pytest.raises(ValidationError, match="over_representation"):
        GardenConfig(cycle_start=day0, over_representation="cells")
