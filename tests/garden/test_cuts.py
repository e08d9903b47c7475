"""The tools' cut effects in the simulator: prune point, neighbour damage, healing."""

import math

import pytest

from edge.errors import UserError
from edge.garden.cuts import (
    CUT_EFFECTS,
    ROTARY_NEIGHBOUR_RATE,
    ROTARY_TARGET_RATE,
    CutEffect,
    cut_effect,
    cut_plant,
    neighbours_hit,
    plants_in_reach,
    prune_point,
    rotary_cut_effect,
)
from edge.garden.sim import GardenSimulator
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage
from edge.garden.types import load_parameter_set

PLANTS = (Plant("big", "kale", (30, 30)), Plant("near", "sorrel", (52, 30)),
          Plant("low", "cilantro", (30, 52)), Plant("far", "turnip", (80, 80)))


def _state(heights: dict[str, float] | None = None) -> GardenState:
    return GardenState(
        40, Placement(Bed(100, 100), PLANTS),
        {"big": Disk((30, 30), 20), "near": Disk((52, 30), 6), "low": Disk((30, 52), 5),
         "far": Disk((80, 80), 8)},
        {p.id: Stage.GROWTH for p in PLANTS},
        heights or {"big": 20, "near": 18, "low": 3, "far": 10},
    )


def test_the_point_lies_towards_the_most_overlapping_neighbour():
    point = prune_point(_state(), "big", 0.15)
    assert point == pytest.approx((30 + 17, 30))  # towards "near", at 0.85 of the radius


def test_a_rotary_cut_hits_the_taller_neighbours_within_its_reach():
    state = _state()
    rotary = cut_effect("rotary")
    point = prune_point(state, "big", 0.15)
    assert point is not None
    # "near" reaches within 4 cm of the point and stands above the tip (20 - 5 cm);
    # "low" is under the tip, "far" out of reach
    assert neighbours_hit(state, "big", point, rotary) == ["near"]
    tall = _state({"big": 20, "near": 18, "low": 16, "far": 10})
    assert neighbours_hit(tall, "big", (30.0, 44.0), rotary) == ["low"]
    assert neighbours_hit(state, "big", point, cut_effect("shears")) == []


def test_cut_plant_prunes_the_plant_and_its_neighbours_and_they_heal():
    params = load_parameter_set("calibrated")
    placement = Placement(Bed(80, 60), (Plant("a", "kale", (30, 30)),
                                        Plant("b", "borage", (55, 30))))
    sims = {name: GardenSimulator(placement, params, seed=2, ample_water=True)
            for name in ("ideal", "rotary")}
    for sim in sims.values():
        sim.run(35)
    before = {pid: sims["rotary"].radius_cm(pid) for pid in ("a", "b")}
    assert math.dist((30, 30), (55, 30)) < before["a"] + before["b"]  # they overlap
    # cutting the lower borage towards the kale: the kale stands above the tip, is hit
    ideal = cut_plant(sims["ideal"], "b", 0.15, cut_effect("ideal"))
    rotary = cut_plant(sims["rotary"], "b", 0.15, cut_effect("rotary"))
    assert ideal.neighbours_hit == () and rotary.neighbours_hit == ("a",)
    # the rotary takes what the twin's blades take on average, not the policy's rate
    assert ideal.radius_after_cm == pytest.approx(0.85 * before["b"])
    assert rotary.radius_after_cm == pytest.approx((1 - ROTARY_TARGET_RATE) * before["b"])
    assert sims["rotary"].radius_cm("a") == pytest.approx((1 - ROTARY_NEIGHBOUR_RATE)
                                                          * before["a"])
    assert sims["ideal"].radius_cm("a") == pytest.approx(before["a"])
    for sim in sims.values():
        sim.run(3)
    assert sims["rotary"].radius_cm("b") == pytest.approx(rotary.radius_after_cm)  # healing
    assert sims["ideal"].radius_cm("b") > ideal.radius_after_cm
    rotary_effect = cut_effect("rotary")
    assert rotary_effect == rotary_cut_effect()
    assert rotary_effect.recovery_days == 8 and rotary_effect.neighbour_recovery_days == 6
    # the healing scales with the twin's leaf regrowth time; the rates do not
    slow = rotary_cut_effect(regrow_days=20)
    assert (slow.recovery_days, slow.neighbour_recovery_days) == (16, 12)
    assert slow.target_rate == rotary_effect.target_rate
    sims["rotary"].run(6)  # the chosen plant grows again after its 8 days
    assert sims["rotary"].radius_cm("b") > rotary.radius_after_cm


def test_bad_cut_effects_are_refused_with_the_reason():
    with pytest.raises(UserError, match="unknown cut 'saw'"):
        cut_effect("saw")
    with pytest.raises(UserError, match="recovery days of the x cut"):
        CutEffect("x", recovery_days=-1)
    with pytest.raises(UserError, match="recovery days of the x cut"):
        CutEffect("x", neighbour_recovery_days=-2)
    with pytest.raises(UserError, match="target rate must be 0-1"):
        CutEffect("x", target_rate=1.0)
    with pytest.raises(UserError, match="reach of 0-50 cm"):
        CutEffect("x", reach_cm=80)
    assert set(CUT_EFFECTS) == {"ideal", "rotary", "shears"}


def test_the_twin_measurement_tool_reports_the_rates_of_the_simulators_cut(capsys):
    from tools.measure_rotary_cut import main

    assert main(["--gardens", "1"]) == 0
    out = capsys.readouterr().out
    assert "rotary cuts in 1 gardens" in out and "neighbours hit" in out
    for label in ("chosen plant", "neighbours"):
        line = next(x for x in out.splitlines() if x.startswith(label + ":"))
        taken = float(line.split("leaves taken in ")[1].split("%")[0]) / 100
        rate = float(line.split("mean radius lost ")[1].split(",")[0])
        assert 0 < taken <= 1 and 0 < rate < 0.5, line
    assert "twin rotary protocol, day 60: diversity" in out


def test_the_canopy_height_is_the_tallest_disk_over_the_point():
    state = _state()
    assert state.canopy_height_cm((47.0, 30.0)) == 20  # "big" over "near"
    assert state.canopy_height_cm((55.0, 30.0)) == 18  # "near" alone
    assert state.canopy_height_cm((5.0, 95.0)) == 0.0  # soil
    # reach counts from the disk's edge; the tip rules out lower plants
    assert sorted(plants_in_reach(state, (47.0, 30.0), 4.0, 0.0)) == ["big", "near"]
    assert plants_in_reach(state, (47.0, 30.0), 4.0, 19.0) == ["big"]


def test_the_measurement_aims_at_the_nearest_leaf_the_camera_sees():
    from types import SimpleNamespace

    from drivers.sim.render import LeafTruth
    from tools.measure_rotary_cut import leaf_point

    frame = SimpleNamespace(leaves={"k": (LeafTruth(1, (10.0, 10.0), True),
                                          LeafTruth(2, (20.0, 11.0), False),
                                          LeafTruth(3, (30.0, 10.0), True))})
    # leaf 2 is nearest but covered by a taller plant: the camera shows leaf 3 instead
    assert leaf_point(frame, "k", (21.0, 10.0)) == (30.0, 10.0)
    assert leaf_point(frame, "k", (12.0, 10.0)) == (10.0, 10.0)
    assert leaf_point(frame, "other", (5.0, 5.0)) == (5.0, 5.0)  # nothing shown: the point
