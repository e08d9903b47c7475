"""Parameter data against the real firmware's dump, and the speed profile's arithmetic."""

from __future__ import annotations

import math

import pytest

from drivers.farmbot import params as P
from drivers.farmbot.codec import parse_report
from drivers.farmbot.motion import (
    AxisProfile,
    axis_profile,
    move_duration_s,
)

from .conftest import TranscriptLine

DEFAULT = AxisProfile(0, 50, 400, 300)


def test_parameter_ids_defaults_and_order_are_the_boot_dump(
    transcript: list[TranscriptLine],
) -> None:
    dump = [
        parse_report(line.text)
        for line in transcript
        if line.direction == "<<" and line.text.startswith("R21 ") and line.t_s < 1.0
    ]
    assert [(r.get("P"), r.get("V")) for r in dump] == [(s.id, s.default) for s in P.SPECS]


def test_param_lookup() -> None:
    assert P.param_id("movement_max_spd_x") == 71
    assert P.param_id(57) == 57
    assert P.axis_param(P.STEP_PER_MM_X, "z") == 57
    with pytest.raises(KeyError):
        P.param_id(1234)
    with pytest.raises(KeyError):
        P.param_id("NO_SUCH_PARAM")
    values = P.merged({"MOVEMENT_MAX_SPD_X": 800})
    assert values[71] == 800 and values[72] == 400


def test_short_move_matches_the_reference() -> None:
    # 10 mm on X at 5 steps/mm: the real firmware stepped for 0.78 s
    profile = AxisProfile(50, 50, 400, 300)
    assert profile.duration_s == pytest.approx(0.788, abs=0.005)
    assert profile.cruise_s == 0
    assert [state for _, state in profile.phases()] == [2, 4]


@pytest.mark.parametrize("steps", [700, 1000, 5000, 15000])
def test_long_moves_follow_the_reference_formula(steps: int) -> None:
    profile = AxisProfile(steps, 50, 400, 300)
    assert profile.duration_s == pytest.approx((steps - 600) / 400 + 3.6, abs=0.05)
    assert [state for _, state in profile.phases()] == [2, 3, 4]


def test_100_mm_move_total_time_is_near_the_measured_one() -> None:
    profile = AxisProfile(500, 50, 400, 300)
    assert move_duration_s([profile]) == pytest.approx(3.70, abs=0.15)


@pytest.mark.parametrize("steps", [1, 50, 599, 600, 601, 3000])
def test_position_and_time_are_inverse_and_monotonic(steps: int) -> None:
    profile = AxisProfile(steps, 50, 400, 300)
    previous = -1.0
    for n in range(101):
        t = profile.duration_s * n / 100
        done = profile.steps_at(t)
        assert done >= previous - 1e-9
        previous = done
        assert profile.time_at(done) == pytest.approx(t, abs=1e-6)
    assert profile.steps_at(profile.duration_s) == steps
    assert profile.steps_at(-1) == 0


def test_transcript_positions_during_the_10_mm_move() -> None:
    # R82 X2.20 about 0.20 s after the first step, R82 X8.00 about 0.62 s after it
    profile = AxisProfile(50, 50, 400, 300)
    assert math.floor(profile.steps_at(0.20)) / 5 == 2.2
    assert math.floor(profile.steps_at(0.62)) / 5 == 8.0


def test_constant_speed_profile() -> None:
    profile = AxisProfile(100, 50, 50, 300)
    assert profile.duration_s == pytest.approx(2.0)
    assert profile.steps_at(1.0) == pytest.approx(50)


def test_axis_profile_reads_parameters_and_speed_override() -> None:
    values = P.merged({})
    assert axis_profile(values, "x", 50).duration_s == pytest.approx(0.788, abs=0.005)
    slow = axis_profile(values, "x", 5000, max_speed_steps_s=200)
    fast = axis_profile(values, "x", 5000)
    assert slow.duration_s > fast.duration_s
    ignored = axis_profile(values, "x", 5000, max_speed_steps_s=900)  # above the maximum
    assert ignored.duration_s == fast.duration_s
    values[P.MAX_SPD_Z2] = 800
    up = axis_profile(values, "z", 5000, going_up=True)
    down = axis_profile(values, "z", 5000)
    assert up.duration_s < down.duration_s


def test_profile_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        AxisProfile(-1, 50, 400, 300)
    with pytest.raises(ValueError):
        AxisProfile(10, 0, 400, 300)
