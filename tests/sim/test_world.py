"""The twin world: growth on the water given, cuts that take the leaves a tool reaches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.world import CutModel, GardenWorld
from edge.garden.state import placement_from_dict
from edge.garden.types import load_parameter_set

PLACEMENT = placement_from_dict({
    "name": "pair",
    "bed": {"width_cm": 150, "height_cm": 150},
    "plants": [
        {"id": "kale_1", "type": "kale", "x_cm": 50, "y_cm": 60},
        {"id": "sorrel_1", "type": "sorrel", "x_cm": 100, "y_cm": 60},
    ],
})


def grown(day: int = 35, **kwargs: object) -> GardenWorld:
    world = GardenWorld(PLACEMENT, load_parameter_set("calibrated"), seed=3, **kwargs)
    world.grow_to(day)
    return world


def outer_leaf(world: GardenWorld, plant: str) -> tuple[float, float]:
    state = world.truth()
    leaves = world.appearance.drawn_leaves(state, plant)
    centre = state.disks[plant].center_cm
    far = max(leaves, key=lambda leaf: math.dist(leaf.center_cm, centre))
    return far.center_cm


def test_a_cut_in_the_canopy_takes_leaves_and_shrinks_the_plant() -> None:
    world = grown()
    before = world.truth().disks["kale_1"].radius_cm
    point = outer_leaf(world, "kale_1")
    canopy = world.canopy_height_cm(point)
    assert canopy == pytest.approx(world.truth().height_cm("kale_1"))
    cut = world.cut("rotary", point, canopy - 5.0)
    assert cut.taken_from("kale_1") >= 1
    after = world.truth().disks["kale_1"].radius_cm
    assert 0.5 * before < after < before
    assert world.appearance.removed_leaf_ids("kale_1")
    assert world.truth().disks["sorrel_1"].radius_cm > 0  # the far neighbour is untouched
    assert cut.to_dict()["plants"][0]["plant"] == "kale_1"


def test_a_cut_above_the_canopy_or_beside_the_plant_takes_nothing() -> None:
    world = grown()
    point = outer_leaf(world, "kale_1")
    too_high = world.cut("rotary", point, world.canopy_height_cm(point) + 1.0)
    assert too_high.taken_from("kale_1") == 0
    beside = world.cut("shears", (140.0, 140.0), 0.0)
    assert beside.plants == () and beside.canopy_height_cm == 0.0
    assert not world.appearance.removed_leaf_ids("kale_1")


def test_the_rotary_pruner_takes_more_than_the_shears() -> None:
    points = [leaf.center_cm for leaf in
              grown().appearance.drawn_leaves(grown().truth(), "kale_1")[::2]]
    taken = {}
    for tool in ("rotary", "shears"):
        total = 0
        for point in points:  # one cut each in the same fresh garden
            world = grown()
            total += world.cut(tool, point,
                               world.canopy_height_cm(point) - 5).taken_from("kale_1")
        taken[tool] = total
    assert taken["rotary"] > taken["shears"] > 0


def test_a_torn_rotary_cut_stops_the_plant_growing_until_it_heals() -> None:
    models = {"rotary": CutModel(4.0, 1.0, recovery_days=3),
              "shears": CutModel(2.0, 1.0, recovery_days=0)}
    radii = {}
    for tool in ("rotary", "shears"):
        world = grown(day=30, watering="protocol", cut_models=models)
        point = outer_leaf(world, "kale_1")
        world.cut(tool, point, world.canopy_height_cm(point) - 5.0)
        cut = world.truth().disks["kale_1"].radius_cm
        world.advance_to(33)
        radii[tool] = (cut, world.truth().disks["kale_1"].radius_cm)
    assert radii["rotary"][1] == pytest.approx(radii["rotary"][0])
    assert radii["shears"][1] > radii["shears"][0]
    with pytest.raises(ValueError, match="recovery must be 0-60 days"):
        CutModel(4.0, 0.8, recovery_days=-2)


def test_plants_grow_on_the_water_the_nozzle_gives() -> None:
    dry, wet = grown(25), grown(25)
    for day in range(26, 36):
        for p in PLACEMENT.plants:
            wet.water(p.seed_cm, 200.0)
        wet.advance_to(day)
        dry.advance_to(day)
    assert wet.water_given_ml(30) == pytest.approx(400.0)
    r_wet = wet.truth().disks["kale_1"].radius_cm
    r_dry = dry.truth().disks["kale_1"].radius_cm
    assert r_wet > r_dry
    assert wet.metrics().coverage > dry.metrics().coverage


def test_the_protocol_watering_grows_without_tools() -> None:
    world = GardenWorld(PLACEMENT, load_parameter_set("calibrated"), seed=3,
                        watering="protocol")
    world.advance_to(30)
    assert world.truth().disks["kale_1"].radius_cm > 10


def test_renders_are_cached_until_the_garden_changes() -> None:
    world = grown(30)
    first = world.frame()
    assert world.frame() is first
    world.cut("rotary", outer_leaf(world, "kale_1"), 0.0)
    second = world.frame()
    assert second is not first and not np.array_equal(first.image_bgr, second.image_bgr)


def test_bad_input_is_refused_with_the_reason() -> None:
    world = grown(30)
    with pytest.raises(ValueError, match="no cut model for tool 'laser'"):
        world.cut("laser", (10.0, 10.0), 0.0)
    with pytest.raises(ValueError, match="dose"):
        world.water((10.0, 10.0), -5.0)
    with pytest.raises(ValueError, match="reach"):
        CutModel(reach_cm=0.0, take_probability=0.5)
    with pytest.raises(ValueError, match="watering"):
        GardenWorld(PLACEMENT, load_parameter_set("calibrated"), watering="rain")  # type: ignore[arg-type]
    outside = world.water((500.0, 10.0), 100.0)  # recorded, lost
    assert outside.dose_ml == 100.0 and world.water_given_ml(outside.day) == 100.0


def test_a_cut_leaf_grows_back_after_the_regrowth_time() -> None:
    world = grown(30)
    point = outer_leaf(world, "kale_1")
    cut = world.cut("rotary", point, world.canopy_height_cm(point) - 5.0)
    taken = {i for p in cut.plants if p.plant_id == "kale_1" for i in p.taken}
    assert taken
    drawn = {leaf.leaf_id for leaf in world.appearance.drawn_leaves(world.truth(), "kale_1")}
    assert not taken & drawn
    world.grow_to(30 + world.appearance.regrow_days)
    drawn = {leaf.leaf_id for leaf in world.appearance.drawn_leaves(world.truth(), "kale_1")}
    assert taken <= drawn
