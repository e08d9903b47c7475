"""The twin world behind the firmware emulator: the tools' cuts and water reach it through
the wire (motor pin, the shears' closing servo, the valve, the depth sensor)."""

from __future__ import annotations

import math

import pytest

from drivers.sim.hookup import WorldHookup
from drivers.sim.world import GardenWorld
from edge.garden.types import load_parameter_set
from tests.sim.test_world import PLACEMENT
from tests.tools.conftest import LIMITS, TIME_SCALE, Rig, fast_config


async def hooked(rig: Rig, mounted: str | None = "rotary_y", **config: object
                 ) -> tuple[GardenWorld, WorldHookup, object]:
    world = GardenWorld(PLACEMENT, load_parameter_set("calibrated"), seed=3)
    world.grow_to(35)
    tools_config = fast_config(**config)  # type: ignore[arg-type]
    tools = await rig.toolkit(tools_config, mounted=mounted, time_scale=TIME_SCALE)
    hookup = WorldHookup(world, rig.emulator, tools_config, half="left",
                         z_soil_mm=LIMITS.z_soil_mm, rack=rig.twin)
    return world, hookup, tools


def kale_leaf(world: GardenWorld) -> tuple[float, float]:
    state = world.truth()
    leaves = world.appearance.drawn_leaves(state, "kale_1")
    centre = state.disks["kale_1"].center_cm
    return max(leaves, key=lambda leaf: math.dist(leaf.center_cm, centre)).center_cm


async def test_the_depth_sensor_reads_the_worlds_canopy(rig: Rig) -> None:
    world, hookup, tools = await hooked(rig)
    point = kale_leaf(world)
    # the rotary tool on the UTM: the sensor face is 80 mm above its tip
    expected = (0 - LIMITS.z_soil_mm) / 10 + 8.0 - world.canopy_height_cm(point)
    record = await tools.prune(world.truth().disks["kale_1"].center_cm, point, "rotary")
    assert record.depth_cm == pytest.approx(expected, abs=0.6)
    hookup.close()


async def test_a_rotary_cut_through_the_wire_takes_kale_leaves(rig: Rig) -> None:
    world, hookup, tools = await hooked(rig)
    point = kale_leaf(world)
    canopy = world.canopy_height_cm(point)
    before = world.truth().disks["kale_1"].radius_cm
    record = await tools.prune(world.truth().disks["kale_1"].center_cm, point, "rotary")
    assert record.outcome == "done"
    assert len(world.cuts) == 1
    cut = world.cuts[0]
    assert cut.tool == "rotary"
    assert math.dist(cut.point_cm, point) < 0.2
    # d + 5 cm below the sensor: the tip went 5 cm into the canopy
    assert cut.tip_height_cm == pytest.approx(canopy - 5.0, abs=0.6)
    assert cut.taken_from("kale_1") >= 1
    assert world.truth().disks["kale_1"].radius_cm < before
    hookup.close()


async def test_a_shears_cut_through_the_wire(rig: Rig) -> None:
    world, hookup, tools = await hooked(rig, mounted=None, shears={"close_s": 0.5})
    point = kale_leaf(world)
    record = await tools.prune(world.truth().disks["kale_1"].center_cm, point, "shears")
    assert record.outcome == "done"
    assert [c.tool for c in world.cuts] == ["shears"]
    assert math.dist(world.cuts[0].point_cm, point) < 0.2
    hookup.close()


async def test_shears_that_do_not_close_fully_cut_nothing(rig: Rig) -> None:
    # the toolkit winds for 0.5 s; the world's shears need 80 % of 30 s of winding to close
    world, hookup, tools = await hooked(rig, mounted=None, shears={"close_s": 0.5})
    hookup.tools = fast_config(shears={"close_s": 30.0})
    point = kale_leaf(world)
    await tools.prune(world.truth().disks["kale_1"].center_cm, point, "shears")
    assert world.cuts == []
    hookup.close()


async def test_the_nozzle_waters_the_world_where_it_is(rig: Rig) -> None:
    flow = {"flow_ml_per_s": 200.0, "valve_max_open_s": 2.0}
    world, hookup, tools = await hooked(rig, mounted=None, nozzle=flow)
    await tools.irrigate({"kale_1": (50.0, 60.0), "sorrel_1": (110.0, 110.0)}, 100.0)
    assert len(world.doses) == 2
    # the valve is open from F41 V1 to F41 V0 in firmware time: the host's wait plus one
    # round trip of the link (stretched by the time scale), never less than the wait
    valve = [w for w in rig.writes if w.pin == 8]
    given, opened_at = [], None
    for write in valve:
        if write.value == 1 and opened_at is None:
            opened_at = write.firmware_time_s
        elif write.value == 0 and opened_at is not None:
            given.append((write.firmware_time_s - opened_at) * 200.0)
            opened_at = None
    assert [d.dose_ml for d in world.doses] == pytest.approx(given)
    assert all(d.dose_ml >= 99.0 for d in world.doses)
    spots = sorted(d.point_cm for d in world.doses)
    assert spots[0] == pytest.approx((50.0, 60.0), abs=0.2)
    assert spots[1] == pytest.approx((110.0, 110.0), abs=0.2)
    hookup.close()
    assert not rig.emulator._motion_hooks  # unwired


async def test_a_gpio_valve_waters_the_world_through_the_mock_pins(rig: Rig,
                                                                   mock_factory) -> None:
    world = GardenWorld(PLACEMENT, load_parameter_set("calibrated"), seed=3)
    world.grow_to(35)
    config = fast_config(nozzle={"valve": {"kind": "gpio", "pin": 22},
                                 "flow_ml_per_s": 200.0, "valve_max_open_s": 2.0})
    tools = await rig.toolkit(config, pin_factory=mock_factory, mounted=None,
                              time_scale=TIME_SCALE)
    hookup = WorldHookup(world, rig.emulator, config, half="left",
                         z_soil_mm=LIMITS.z_soil_mm, rack=rig.twin, pin_factory=mock_factory)
    await tools.irrigate({"kale_1": (50.0, 60.0)}, 100.0)
    assert len(world.doses) == 1
    # timed by this host (0.5 machine s = 5 ms here), stretched by the link's latency
    assert world.doses[0].dose_ml >= 99.0
    assert world.doses[0].point_cm == pytest.approx((50.0, 60.0), abs=0.2)
    hookup.close()
    assert "changed" not in repr(mock_factory.pin(22)._change_state)
