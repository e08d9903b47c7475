"""The growth simulator: determinism, stages, light, water, pruning, starting from a state."""

import itertools

import numpy as np
import pytest

from edge.garden.sim import GardenSimulator, Irrigation, predict_next_day
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage, load_placement
from edge.garden.types import load_parameter_set


@pytest.fixture(scope="module")
def params():
    return load_parameter_set("research")


def test_same_seed_same_garden(params):
    p = load_placement("paper-20")
    a, b = GardenSimulator(p, params, seed=3), GardenSimulator(p, params, seed=3)
    a.run(30)
    b.run(30)
    np.testing.assert_array_equal(a.radius, b.radius)
    c = GardenSimulator(p, params, seed=4)
    c.run(30)
    assert not np.array_equal(a.radius, c.radius)


def test_plants_germinate_grow_and_cover(params):
    sim = GardenSimulator(load_placement("paper-20"), params, seed=1)
    sim.run(3)
    assert (sim.stage == 0).all()  # no type germinates before day 5 in the research set
    sim.run(40)
    assert (sim.radius > 0).sum() >= 15
    assert 0 < sim.metrics().coverage < 1


def _pair(params, dist_cm=6.0):
    placement = Placement(Bed(60, 60), (Plant("tall", "kale", (30, 30)),
                                        Plant("low", "sorrel", (30 + dist_cm, 30))))
    disks = {"tall": Disk((30, 30), 10), "low": Disk((30 + dist_cm, 30), 4)}
    state = GardenState(20, placement, disks,
                        {"tall": Stage.GROWTH, "low": Stage.GROWTH}, {"tall": 8.0, "low": 1.0})
    return GardenSimulator.from_state(state, params, seed=0)


def test_light_goes_to_the_tallest(params):
    sim = _pair(params)
    r_tall = sim.radius[0]
    sim.step(irrigation=[])
    # the low plant lies entirely under the tall one: it gets the second share (0.5) at most
    low_cells = (sim.dist[1] <= 4).sum()
    assert sim.last_light[1] == pytest.approx(0.5 * low_cells, rel=0.05)
    assert sim.last_light[0] == pytest.approx((sim.dist[0] <= r_tall).sum())
    assert (sim.label_map() > 0).sum() == (sim.last_owner == 1).sum()  # canopy: the tall one


def test_water_limits_growth(params):
    wet, dry = _pair(params, 30), _pair(params, 30)
    dry.vwc[:] = 0.0
    for _ in range(5):
        wet.step([Irrigation(30, 30, 400), Irrigation(60, 30, 400)])
        dry.step(irrigation=[])
    assert wet.radius[0] > dry.radius[0]
    assert dry.stress_days[0] == 5 or dry.stage[0] == 4  # under-watered five days: dead


def test_ample_water_grows_more_and_predicts_max_radius(params):
    sim = _pair(params, 30)
    state = sim.state()
    nxt = predict_next_day(state, params)
    assert nxt.day == state.day + 1
    assert nxt.disks["tall"].radius_cm > state.disks["tall"].radius_cm
    normal = GardenSimulator.from_state(state, params)
    normal.step()
    assert nxt.disks["tall"].radius_cm >= normal.radius[0]


def test_prune_by_rate_and_to_radius(params):
    sim = _pair(params)
    assert sim.prune("tall", rate=0.15) == pytest.approx(8.5)
    assert sim.prune("tall", radius_cm=5.0) == pytest.approx(5.0)
    with pytest.raises(ValueError):
        sim.prune("tall", rate=1.5)
    with pytest.raises(KeyError, match="nobody"):
        sim.prune("nobody", rate=0.1)


def test_a_healing_cut_stops_growth_for_its_recovery_days(params):
    placement = Placement(Bed(60, 60), (Plant("k", "kale", (30, 30)),))
    healing, clean = (GardenSimulator(placement, params, seed=1, ample_water=True)
                      for _ in range(2))
    for sim in (healing, clean):
        sim.run(20)
    assert healing.radius_cm("k") == clean.radius_cm("k") > 0
    healing.prune("k", rate=0.2, recovery_days=4)
    clean.prune("k", rate=0.2)
    cut_radius = healing.radius_cm("k")
    for _ in range(4):
        healing.step()
        clean.step()
        assert healing.radius_cm("k") == pytest.approx(cut_radius)
    assert clean.radius_cm("k") > cut_radius
    healing.step()
    assert healing.radius_cm("k") > cut_radius  # healed: it grows again
    with pytest.raises(ValueError, match="recovery days"):
        healing.prune("k", rate=0.1, recovery_days=-1)


def test_wilting_then_death(params):
    placement = Placement(Bed(40, 40), (Plant("k", "kale", (20, 20)),))
    state = GardenState(80, placement, {"k": Disk((20, 20), 20)}, {"k": Stage.WILTING})
    sim = GardenSimulator.from_state(state, params)
    sim.days_in_stage[0] = 0
    r = [sim.radius[0]]
    for _ in range(int(sim.wilting_days[0])):
        sim.step()
        r.append(sim.radius[0])
    assert all(b <= a for a, b in itertools.pairwise(r))
    assert sim.state().stages["k"] == Stage.DEAD


def _light_by_sorting(sim: GardenSimulator) -> tuple[np.ndarray, np.ndarray]:
    """Light per plant and each cell's owner, by ranking every cell's covers by height."""
    visible = (sim.stage >= 1) & (sim.stage <= 3) & (sim.radius > 0)  # growth .. wilting
    if sim.alphagarden:
        visible |= sim.stage == 0  # AlphaGardenSim's seeds cover their own cell
    reach = np.where(visible, np.maximum(sim.radius, 0.71), -1.0).astype(np.float32)
    masks = sim.dist <= reach[:, None, None]
    vis = np.flatnonzero(visible)
    light = np.zeros(len(sim.ids))
    key = (sim.height + 1e-6 * sim.radius)[vis].astype(np.float32)
    stacked = np.where(masks[vis], key[:, None, None], np.float32(-1.0))
    depth = min(3, vis.size)
    order = np.argsort(-stacked, axis=0, kind="stable")[:depth]
    top = np.take_along_axis(stacked, order, axis=0)
    for rank, weight in enumerate(sim.params.constants.light_weights[:depth]):
        covered = top[rank] >= 0
        light[vis] += weight * np.bincount(order[rank][covered], minlength=vis.size)
    owner = np.where(top[0] >= 0, vis[order[0]] + 1, 0)
    return light, owner


@pytest.mark.parametrize("params_name", ["research", "calibrated"])
def test_light_is_split_among_the_three_tallest_covers_of_each_cell(params_name: str) -> None:
    sim = GardenSimulator(load_placement("paper-20"), load_parameter_set(params_name), seed=5)
    for day in range(45):
        sim.step()
        if day % 9 == 8:
            covers, visible = sim._covers()
            light, _ = sim._light(covers, visible)
            expected_light, expected_owner = _light_by_sorting(sim)
            np.testing.assert_allclose(light, expected_light)
            np.testing.assert_array_equal(sim.last_owner, expected_owner)
