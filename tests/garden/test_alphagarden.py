"""The research set runs AlphaGardenSim's own mechanisms (mechanics "alphagarden"), each
pinned here against the numbers of its summer-2021 code (see edge/garden/sim.py)."""

from __future__ import annotations

import numpy as np
import pytest

from edge.garden.placement import research_placement
from edge.garden.policy import AlphaGardenAnalyticPolicy, PruningSchedule, make_policy
from edge.garden.sim import AG_UPTAKE_SOIL_FRACTION, GardenSimulator, Irrigation
from edge.garden.state import Bed, GardenState, Placement, Plant, Stage
from edge.garden.types import load_parameter_set, plant_catalog


@pytest.fixture(scope="module")
def research():
    return load_parameter_set("research")


def _garden(*plants: tuple[str, str, float, float]) -> Placement:
    return Placement(Bed(), tuple(Plant(i, t, (x, y)) for i, t, x, y in plants), "test")


def test_the_research_set_uses_alphagarden_mechanics(research) -> None:
    assert research.mechanics == "alphagarden"
    assert research.prune_protocol == "alphagarden"
    # the product's set runs the same mechanisms, fitted to Table II, on the paper's days
    calibrated = load_parameter_set("calibrated")
    assert (calibrated.mechanics, calibrated.prune_protocol) == ("alphagarden", "paper")
    assert research.growth("turnip").c1[0] == pytest.approx(0.11)
    assert research.constants.h0_cm == 1.0  # start height N(1, 0.1): plant.py's default


def test_a_dose_adds_a_random_gain_in_rings_of_31_to_1_32nds(research) -> None:
    sim = GardenSimulator(_garden(("kale_1", "kale", 75.5, 75.5)), research, seed=1)
    sim.vwc[:] = 0.0
    watered = sim._irrigate([Irrigation(75.5, 75.5)])
    centre, ring8 = sim.vwc[75, 75], sim.vwc[75, 75 + 8]
    assert ring8 > 0 and centre / ring8 == pytest.approx(31.0)
    assert sim.vwc[75, 75 + 9] == 0.0 and np.count_nonzero(watered) == 197
    assert 0.03 < centre < 0.06  # 31/32 of N(0.0462, 0.0054)
    assert sim.vwc.sum() / centre * 31 / 32 == pytest.approx(74.3, abs=0.1)  # weights' sum


def test_the_soil_gives_up_a_fifteenth_of_what_a_plant_absorbs(research) -> None:
    sim = GardenSimulator(_garden(("kale_1", "kale", 75.5, 75.5)), research, seed=1)
    sim.stage[0], sim.radius[0], sim.height[0] = 1, 4.0, 2.0
    covers, visible = sim._covers()
    light, cells = sim._light(covers, visible)
    desired = research.constants.c2 * np.sqrt(light)
    before = sim.vwc.copy()
    taken = sim._uptake(covers, visible, desired, cells)
    assert taken[0] > 0
    assert (before - sim.vwc).sum() == pytest.approx(taken[0] * AG_UPTAKE_SOIL_FRACTION)


def test_plants_of_a_type_share_one_max_radius(research) -> None:
    placement = _garden(("kale_1", "kale", 20, 20), ("kale_2", "kale", 120, 120),
                        ("turnip_1", "turnip", 20, 120))
    sim = GardenSimulator(placement, research, seed=4)
    assert sim.r_max[0] == sim.r_max[1] != sim.r_max[2]


def test_every_day_irrigation_waters_the_plants_and_two_random_points(research) -> None:
    sim = GardenSimulator(_garden(("kale_1", "kale", 20, 20)), research, seed=2)
    given: list[list[Irrigation]] = []
    irrigate = sim._irrigate
    sim._irrigate = lambda doses: given.append(list(doses)) or irrigate(doses)  # type: ignore
    sim.step()
    sim.step()
    assert [len(day) for day in given] == [3, 3]
    assert all((d.x_cm, d.y_cm) == (20, 20) for d in (given[0][0], given[1][0]))
    extra = [(d.x_cm, d.y_cm) for day in given for d in day[1:]]
    assert len(set(extra)) == 4  # new random points every day
    assert all(7 <= x <= 143 and 15 <= y <= 135 for x, y in extra)


def test_research_analytic_prunes_daily_from_day_21_every_tallest_plant_of_the_window(
        research) -> None:
    assert isinstance(make_policy("analytic", research), AlphaGardenAnalyticPolicy)
    schedule = PruningSchedule.for_params(research, 60)
    assert not schedule.is_prune_day(20) and all(schedule.is_prune_day(d)
                                                 for d in range(21, 60))
    assert PruningSchedule.for_params(load_parameter_set("calibrated"), 60).first_day == 30
    # a big kale over a small sorrel in the kale's window: both are cut, whatever the type
    placement = _garden(("kale_1", "kale", 75.5, 75.5), ("sorrel_1", "sorrel", 77.5, 75.5))
    from edge.garden.state import Disk

    state = GardenState(30, placement, {"kale_1": Disk((75.5, 75.5), 20.0),
                                        "sorrel_1": Disk((77.5, 75.5), 2.0)},
                        {"kale_1": Stage.GROWTH, "sorrel_1": Stage.GROWTH},
                        heights_cm={"kale_1": 10.0, "sorrel_1": 12.0})
    decisions = AlphaGardenAnalyticPolicy().decide(state, rng=np.random.default_rng(0))
    assert {d.plant_id for d in decisions} == {"kale_1", "sorrel_1"}
    assert all(d.rate == 0.15 for d in decisions)


def test_the_research_placement_draws_types_with_replacement_on_distinct_cells() -> None:
    names = plant_catalog().names
    for seed in range(5):
        placement = research_placement(names, np.random.default_rng(seed))
        seeds = [p.seed_cm for p in placement.plants]
        assert len(placement.plants) == 20 and len(set(seeds)) == 20
        assert all(x % 1 == 0.5 and y % 1 == 0.5 for x, y in seeds)
    kinds = [len({p.type for p in research_placement(names, np.random.default_rng(s)).plants})
             for s in range(20)]
    assert min(kinds) < 10  # some gardens lack a type, as the research code's do


def test_a_seed_covers_its_own_cell_and_drinks_there_before_it_appears(research) -> None:
    placement = research_placement(plant_catalog().names, np.random.default_rng(3))
    sim = GardenSimulator(placement, research, seed=3)
    sim.step()
    assert (sim.stage == 0).all()  # all still germinating on day 1
    assert sim.metrics().coverage == pytest.approx(20 / 22500)  # AlphaGardenSim's day 1
    assert sim.last_water_vwc_cells.min() > 0  # each seed took water from its cell
    assert (sim.radius == 0).all()  # and did not grow


def test_a_plant_grows_from_the_day_after_it_appears(research) -> None:
    sim = GardenSimulator(_garden(("kale_1", "kale", 75.5, 75.5)), research, seed=1)
    while sim.stage[0] == 0:
        sim.step()
    appeared = float(sim.radius[0])
    assert appeared > 0 and sim.days_in_stage[0] == 0
    sim.step()
    assert sim.radius[0] > appeared
