"""The gantry API over the link and the emulator: soft limits, all-axes moves, homing."""

from __future__ import annotations

import math
import re

import pytest

from drivers.farmbot import params as P
from drivers.farmbot.codec import Position
from drivers.farmbot.errors import LimitError, PositionMismatch, PositionUnknown
from drivers.farmbot.gantry import Gantry, GantryLimits

from .conftest import Bench

LIMITS = GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-500)


def _untagged(lines: list[str]) -> list[str]:
    return [re.sub(r" Q\d+$", "", line) for line in lines]


@pytest.mark.parametrize(
    "target",
    [
        (-1.0, 0.0, 0.0),
        (2900.5, 0.0, 0.0),
        (0.0, 1400.01, 0.0),
        (0.0, -0.2, 0.0),
        (0.0, 0.0, 1.0),  # above the safe height (z = 0 is the top)
        (0.0, 0.0, -500.5),  # below the soil
        (math.nan, 0.0, 0.0),
        (0.0, math.inf, 0.0),
    ],
)
async def test_targets_outside_the_limits_are_refused_before_sending(
    bench: Bench, target: tuple[float, float, float]
) -> None:
    gantry = Gantry(await bench.link(), LIMITS)
    mark = len(bench.emulator.received)
    with pytest.raises(LimitError, match="soft limits"):
        await gantry.move_to(*target)
    with pytest.raises(LimitError):
        await gantry.travel_to(*target)
    assert bench.received_since(mark) == []


async def test_move_to_always_sends_all_three_axes(bench: Bench) -> None:
    gantry = Gantry(await bench.link(), LIMITS)
    mark = len(bench.emulator.received)
    assert await gantry.move_to(120.4, 0, 0) == Position(120.4, 0.0, 0.0)
    assert await gantry.move_to(10, 20, -30, speed_pct=50) == Position(10.0, 20.0, -30.0)
    assert _untagged(bench.received_since(mark)) == [
        "G00 X120.4 Y0 Z0",
        "G00 X10 Y20 Z-30 A200 B200 C200",
    ]
    assert bench.emulator.physical_position_mm == pytest.approx((10.0, 20.0, -30.0))
    with pytest.raises(ValueError):
        await gantry.move_to(1, 1, -1, speed_pct=0)
    with pytest.raises(ValueError):
        await gantry.move_to(1, 1, -1, speed_pct=120)


async def test_move_by_is_relative_and_checked(bench: Bench) -> None:
    gantry = Gantry(await bench.link(), LIMITS)
    await gantry.move_to(100, 100, -100)
    assert await gantry.move_by(dx_mm=5, dz_mm=-10) == Position(105.0, 100.0, -110.0)
    mark = len(bench.emulator.received)
    with pytest.raises(LimitError):
        await gantry.move_by(dz_mm=200)  # would go above the top
    assert bench.received_since(mark) == []


async def test_travel_to_lifts_crosses_and_lowers(bench: Bench) -> None:
    gantry = Gantry(await bench.link(), GantryLimits(x_max_mm=2900, y_max_mm=1400,
                                                     z_soil_mm=-500, z_safe_mm=-20))
    await gantry.move_to(15, 10, -150)
    mark = len(bench.emulator.received)
    assert await gantry.travel_to(300, 50, -40) == Position(300.0, 50.0, -40.0)
    assert _untagged(bench.received_since(mark)) == [
        "G00 X15 Y10 Z-20", "G00 X300 Y50 Z-20", "G00 X300 Y50 Z-40",
    ]


async def test_moves_wait_for_homing(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    gantry = Gantry(link, LIMITS)
    assert not gantry.position_known
    mark = len(bench.emulator.received)
    with pytest.raises(PositionUnknown, match="home first"):
        await gantry.move_to(10, 10, -10)
    assert bench.received_since(mark) == []
    assert await gantry.home() == Position(0.0, 0.0, 0.0)
    assert _untagged(bench.received_since(mark)) == ["F13", "F12", "F11", "F82"]
    assert gantry.position_known
    assert await gantry.move_to(10, 10, -10) == Position(10.0, 10.0, -10.0)
    mark = len(bench.emulator.received)
    with pytest.raises(ValueError):
        await gantry.home("xw")
    assert bench.received_since(mark) == []


async def test_moves_before_homing_when_allowed(bench: Bench) -> None:
    gantry = Gantry(await bench.link(home_at_start=()), LIMITS, require_known_position=False)
    assert not gantry.position_known
    assert await gantry.move_to(10, 10, -10) == Position(10.0, 10.0, -10.0)


async def test_a_move_clamped_by_the_firmware_is_a_mismatch(bench: Bench) -> None:
    parameters = {**P.GENESIS_ENCODERS, P.AXIS_NR_STEPS_X: 500, P.STOP_AT_MAX_X: 1}
    gantry = Gantry(await bench.link(parameters=parameters), LIMITS)
    with pytest.raises(PositionMismatch) as info:
        await gantry.move_to(200, 0, 0)  # the firmware's axis is 100 mm long
    assert info.value.position_mm == (100.0, 0.0, 0.0)
    assert info.value.target_mm == (200.0, 0.0, 0.0)


def test_limits_are_validated() -> None:
    for bad in (
        {"x_max_mm": 0.0, "y_max_mm": 10, "z_soil_mm": -10},
        {"x_max_mm": 10, "y_max_mm": -1, "z_soil_mm": -10},
        {"x_max_mm": 10, "y_max_mm": 10, "z_soil_mm": -10, "z_safe_mm": 5},
        {"x_max_mm": 10, "y_max_mm": 10, "z_soil_mm": -10, "z_safe_mm": -20},
        {"x_max_mm": math.nan, "y_max_mm": 10, "z_soil_mm": -10},
    ):
        with pytest.raises(ValueError):
            GantryLimits(**bad)  # type: ignore[arg-type]
    limits = GantryLimits(x_max_mm=10, y_max_mm=10, z_soil_mm=-10, z_safe_mm=-2)
    assert limits.violations(5, 5, -5) == []
    assert limits.violations(11, 5, -1) == [
        "x=11.00 mm outside 0.00..10.00 mm", "z=-1.00 mm outside -10.00..-2.00 mm",
    ]
