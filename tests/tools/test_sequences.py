"""prune() and irrigate() against the firmware emulator over a pty: the commands on the wire,
the pin histories, the records, the rack, and the safety on faults, cancellation, e-stop."""

from __future__ import annotations

import asyncio

import pytest
from gpiozero.pins.mock import MockFactory

from drivers.farmbot.errors import EmergencyStopped
from drivers.tools.errors import (
    DepthOutOfRange,
    SequenceFailed,
    ToolConfigError,
    ToolMountError,
    TravelRefused,
)

from .conftest import LIMITS, TIME_SCALE, Rig, fast_config, untagged, wait_until

MOTOR, VALVE, CLOSER, ANGLE, TILT = 48, 8, 5, 11, 6


def _moves(lines: list[str]) -> list[str]:
    return [line for line in lines if line.startswith("G00")]


def _pins(lines: list[str], *codes: str) -> list[str]:
    return [line for line in lines if line.split()[0] in codes]


async def test_rotary_prune_chooses_the_variant_mounts_it_and_cuts(rig: Rig) -> None:
    tools = await rig.toolkit()
    rig.canopy_cm = 20.0
    mark = rig.mark()
    # centre -> point along +x: the y-cutter is orthogonal to it
    record = await tools.prune((40.0, 60.0), (52.0, 60.0), "rotary")
    sent = rig.sent_since(mark)
    assert record.outcome == "done" and record.variant == "rotary_y"
    assert record.orthogonality_deg == pytest.approx(90.0)
    assert record.point_mm == (670.0, 600.0)  # left half origin (150, 0) mm
    assert record.depth_cm == pytest.approx(20.0, abs=0.2)
    # tip to d + 5 cm below the sensor, the tip hanging 80 mm below the sensor
    assert record.z_cut_mm == pytest.approx(80.0 - 10 * (record.depth_cm + 5.0))
    assert _moves(sent) == [
        "G00 X20 Y250 Z0",  # over the slot
        "G00 X20 Y250 Z-60",  # docking height
        "G00 X80 Y250 Z-60",  # slide out with the tool
        "G00 X80 Y250 Z0",  # up
        "G00 X670 Y650 Z0",  # the sensor (50 mm behind in y) over the point
        "G00 X670 Y600 Z0",  # the tool over the point
        f"G00 X670 Y600 Z{record.z_cut_mm + 70:g}",  # fast to 2 cm above the canopy, motor on
        f"G00 X670 Y600 Z{record.z_cut_mm:g}",  # into the canopy at the cut speed
        "G00 X670 Y600 Z0",
    ]
    motor = [line for line in _pins(sent, "F41") if " P48 " in line]
    assert motor == ["F41 P48 V1 M0", "F41 P48 V0 M0", "F41 P48 V0 M0"]  # on, off, made safe
    on_at = sent.index("F41 P48 V1 M0")
    assert sent.index(f"G00 X670 Y600 Z{record.z_cut_mm:g}") > on_at
    assert sent.index("F41 P48 V0 M0") > sent.index("G00 X670 Y600 Z0", on_at)
    assert "F42 P54 M1" in sent and "F42 P63 M0" in sent
    assert rig.twin is not None and rig.twin.events == ["mounted rotary_y"]
    assert tools.rack.mounted == "rotary_y"
    names = [step.name for step in record.steps]
    assert names == ["mount", "travel to measure", "measure depth", "travel to cut",
                     "motor on", "approach", "lower", "raise", "motor off", "make safe"]
    assert all(step.ok and step.duration_s >= 0 for step in record.steps)
    assert rig.pin_values(MOTOR)[-1] == (0, "command")

    # the next point needs the other variant: swap through the rack
    mark = rig.mark()
    record = await tools.prune((40.0, 60.0), (40.0, 70.0), "rotary")
    assert record.variant == "rotary_x"
    assert record.steps[0].detail["actions"] == ["unmount rotary_y", "mount rotary_x"]
    assert rig.twin.events == ["mounted rotary_y", "returned rotary_y", "mounted rotary_x"]
    assert _moves(rig.sent_since(mark))[:4] == [
        "G00 X80 Y250 Z0", "G00 X80 Y250 Z-60", "G00 X20 Y250 Z-60", "G00 X20 Y250 Z0",
    ]


async def test_shears_prune_orients_tilts_closes_reopens_and_stows(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    rig.servos.clear()
    mark = rig.mark()
    record = await tools.prune((40.0, 60.0), (50.0, 70.0), "shears")  # v = (1, 1)
    sent = rig.sent_since(mark)
    assert record.outcome == "done" and record.variant is None
    assert record.cut_angle_deg == pytest.approx(135.0)
    assert record.servo_angle_deg == pytest.approx(135.0)
    assert _pins(sent, "F61") == [
        "F61 P11 V135",  # cut angle, orthogonal to centre -> point
        "F61 P6 V90",  # tilt vertical
        "F61 P5 V180", "F61 P5 V0", "F61 P5 V90",  # wind (close), unwind (reopen), stop
        "F61 P5 V90", "F61 P6 V0", "F61 P11 V90",  # stow
        "F61 P5 V90", "F61 P6 V0", "F61 P11 V90",  # made safe after the sequence
    ]
    tilt_at = sent.index("F61 P6 V90")
    lower = f"G00 X{record.point_mm[0]:g} Y{record.point_mm[1] - 60:g} Z{record.z_cut_mm:g}"
    assert sent.index(lower) > tilt_at  # lowered vertical, after tilting
    assert sent.index("F61 P5 V180") > sent.index(lower)
    xy_moves_while_vertical = [
        line for line in sent[tilt_at:sent.index("F61 P6 V0")]
        if line.startswith("G00") and not line.startswith(lower.rsplit(" Z", 1)[0])
    ]
    assert xy_moves_while_vertical == []
    assert rig.servo_angles(TILT) == [90, 0, 0]
    assert [s.name for s in record.steps] == [
        "clear utm", "travel to measure", "measure depth", "orient", "travel to cut", "tilt",
        "lower", "close and reopen", "raise", "stow", "make safe"]
    assert tools.shears.stowed


async def test_shears_on_gpio_servos_pin_histories(rig: Rig, mock_factory: MockFactory) -> None:
    config = fast_config(shears={
        "tilt": {"kind": "gpio", "pin": 12}, "angle": {"kind": "gpio", "pin": 13},
        "closer": {"kind": "gpio", "pin": 18}, "close_s": 0.02, "reopen_s": 0.02,
        "settle_s": 0.0,
    })
    tools = await rig.toolkit(config, pin_factory=mock_factory, mounted=None)
    record = await tools.prune((40.0, 60.0), (40.0, 50.0), "shears")  # v = (0, -1)
    assert record.cut_angle_deg == pytest.approx(0.0)

    def states(pin: int) -> list[float]:
        return [round(float(s.state), 4) for s in mock_factory.pin(pin).states]

    assert states(12) == [0.0, 0.05, 0.075, 0.05]  # stowed (prepare), vertical, stowed
    assert states(13) == [0.0, 0.075, 0.05, 0.075]  # stowed 90, cut 0, stowed 90
    assert states(18) == [0.0, 0.1, 0.05, 0.0]  # wind, unwind, no pulses


async def test_unknown_tool_half_and_points_are_refused_before_anything_moves(rig: Rig) -> None:
    tools = await rig.toolkit()
    mark = rig.mark()
    with pytest.raises(ToolConfigError, match="unknown tool 'saw'"):
        await tools.prune((10, 10), (12, 10), "saw")
    with pytest.raises(ToolConfigError, match="unknown bed half 'north'"):
        await tools.prune((10, 10), (12, 10), "shears", half="north")
    with pytest.raises(ToolConfigError, match="outside bed half"):
        await tools.prune((10, 10), (160, 10), "shears")
    with pytest.raises(ToolConfigError, match="plant centre"):
        await tools.prune((10, 10), (10, 10), "rotary")
    with pytest.raises(ToolConfigError, match="more than valve_max_open_s"):
        await tools.irrigate([(10, 10)], dose_ml=10_000)
    assert rig.sent_since(mark) == []


async def test_a_motor_its_pin_guard_stopped_spins_again_before_the_cut(rig: Rig) -> None:
    """A long wait on the way down (a lost reply) outlasted the motor's pin guard: the
    blade is switched on again above the canopy, so it never goes in standing still."""
    from drivers.farmbot.pins import ValueMode
    from drivers.tools.records import STEP_HOOK

    tools = await rig.toolkit()

    async def guard_trips(step: str, phase: str, ok: bool | None, detail: dict) -> None:
        if step == "approach" and phase == "start":  # the guard ends it during the approach
            rig.emulator.pins.write(MOTOR, 0, ValueMode.DIGITAL, "pin_guard",
                                    rig.emulator.now_s())

    token = STEP_HOOK.set(guard_trips)
    try:
        record = await tools.prune((40.0, 60.0), (52.0, 60.0), "rotary")
    finally:
        STEP_HOOK.reset(token)
    assert record.outcome == "done"
    approach = next(s for s in record.steps if s.name == "approach")
    assert approach.detail.get("motor_restarted") is True
    values = rig.pin_values(MOTOR)
    guard = values.index((0, "pin_guard"))
    assert values[guard - 1] == values[guard + 1] == (1, "command")  # on, tripped, on again
    lowered = f"G00 X670 Y600 Z{record.z_cut_mm:g}"
    sent = untagged(rig.emulator.received)
    assert sent.index(lowered) > max(n for n, line in enumerate(sent)
                                     if line == "F41 P48 V1 M0")


async def test_a_stall_mid_cut_turns_the_motor_off_and_stows_the_shears(rig: Rig) -> None:
    tools = await rig.toolkit()
    await tools.prune((40.0, 60.0), (52.0, 60.0), "rotary")  # mounted, at the safe height
    rig.writes.clear()
    rig.emulator.faults.stall_axis("z", at_mm=-130.0)  # below the fast approach
    mark = rig.mark()
    with pytest.raises(SequenceFailed, match="at step 'lower'") as info:
        await tools.prune((40.0, 60.0), (52.0, 62.0), "rotary")
    record = info.value.record
    assert record.outcome == "failed" and "stall" in record.error.lower()
    assert [s.name for s in record.steps][-3:] == ["approach", "lower", "make safe"]
    assert not record.steps[-2].ok
    sent = rig.sent_since(mark)
    assert sent.index("F41 P48 V0 M0") > sent.index("F41 P48 V1 M0")
    assert rig.pin_values(MOTOR)[-1] == (0, "command")
    assert rig.emulator.pins.value(MOTOR) == 0
    assert rig.emulator.pins.servo_angle(TILT) == 0 and rig.emulator.pins.servo_angle(CLOSER) == 90
    assert not tools.rotary.running and tools.shears.stowed


async def test_a_fault_mid_shears_cut_stows_them(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    rig.emulator.faults.stall_axis("z", at_mm=-40.0)
    with pytest.raises(SequenceFailed, match="at step 'lower'"):
        await tools.prune((40.0, 60.0), (50.0, 60.0), "shears")
    assert rig.emulator.pins.servo_angle(TILT) == 0  # horizontal again
    assert rig.emulator.pins.servo_angle(CLOSER) == 90
    assert tools.shears.stowed


async def test_cancelling_the_task_mid_cut_turns_the_motor_off(rig: Rig) -> None:
    config = fast_config(rotary={"spin_up_s": 10.0})
    tools = await rig.toolkit(config)
    task = asyncio.ensure_future(tools.prune((40.0, 60.0), (52.0, 60.0), "rotary"))
    await wait_until(lambda: rig.emulator.pins.value(MOTOR) == 1)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert rig.emulator.pins.value(MOTOR) == 0
    writes = rig.pin_values(MOTOR)
    on = max(i for i, w in enumerate(writes) if w == (1, "command"))
    # after the last switch-on only switch-offs: the cancel's and, when the safe-state
    # write of the stop came after it, that one too (how many depends on timing)
    assert writes[on + 1:] and set(writes[on + 1:]) == {(0, "command")}
    assert not tools.rotary.running


async def test_emergency_stop_mid_cut_zeroes_the_board_and_gpio_parts(
    rig: Rig, mock_factory: MockFactory,
) -> None:
    config = fast_config(rotary={"spin_up_s": 10.0, "motor": {"kind": "gpio", "pin": 17}})
    tools = await rig.toolkit(config, pin_factory=mock_factory)
    task = asyncio.ensure_future(tools.prune((40.0, 60.0), (52.0, 60.0), "rotary"))
    await wait_until(lambda: bool(mock_factory.pin(17).state))
    tools.emergency_stop()
    assert not mock_factory.pin(17).state  # off at once, synchronously
    with pytest.raises(SequenceFailed) as info:
        await task
    assert info.value.record.outcome == "estopped"
    assert isinstance(info.value.__cause__, EmergencyStopped)
    await wait_until(lambda: rig.emulator.estopped)
    assert all(rig.emulator.pins.servo_angle(pin) is None for pin in (CLOSER, ANGLE, TILT))
    with pytest.raises(EmergencyStopped, match="unlock the gantry"):
        await tools.irrigate([(10.0, 10.0)])
    assert not mock_factory.pin(17).state


async def test_depth_out_of_range_stops_the_prune_with_a_clear_error(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    rig.canopy_cm = 70.0  # beyond the sensor's 40 cm
    with pytest.raises(SequenceFailed, match="outside the valid range 10-40 cm") as info:
        await tools.prune((40.0, 60.0), (50.0, 60.0), "shears")
    assert isinstance(info.value.__cause__, DepthOutOfRange)
    assert info.value.record.steps[-2].name == "measure depth"
    assert tools.shears.stowed


async def test_a_failed_mount_verification_stops_with_a_clear_error(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    assert rig.twin is not None
    rig.twin.take_out("rotary_x")
    with pytest.raises(SequenceFailed, match="mounting rotary_x failed: pin 63 reads 1") as info:
        await tools.prune((40.0, 60.0), (40.0, 70.0), "rotary")
    assert isinstance(info.value.__cause__, ToolMountError)
    assert info.value.record.steps[0].name == "mount" and not info.value.record.steps[0].ok
    assert tools.rack.mounted is None
    assert rig.emulator.position_mm[2] == 0.0  # left at the safe height


@pytest.mark.parametrize("slide_out", [True, False], ids=["tool out", "tool still in"])
async def test_a_link_lost_mid_mount_knows_the_tool_once_it_is_back(rig: Rig,
                                                                     slide_out: bool) -> None:
    """The USB cable out during a mount: the tool on the UTM afterwards can only be the
    one that was being mounted (or none), so the next sequence goes on unattended."""
    from drivers.farmbot.link import LinkState

    tools = await rig.toolkit(mounted=None)
    moving = "G00 X80 Y400 Z-60" if slide_out else "G00 X20 Y400 Z-60"  # slide / lower
    task = asyncio.create_task(tools.prune((40.0, 60.0), (40.0, 70.0), "rotary"))
    await wait_until(lambda: any(line.startswith(moving) for line in rig.emulator.received))
    rig.server.unplug()  # the board finishes the move it has
    with pytest.raises(SequenceFailed):
        await task
    assert tools.rack.mounted == "?"
    await rig.server.replug()
    await wait_until(lambda: rig.link.state == LinkState.READY and rig.link.position_known)
    record = await tools.prune((40.0, 60.0), (40.0, 70.0), "rotary")
    assert record.outcome == "done"
    assert tools.rack.mounted == "rotary_x"
    assert rig.twin is not None and rig.twin.on_utm == "rotary_x"


async def test_travel_is_refused_with_the_shears_vertical(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    await tools.shears.tilt_to_cut()
    mark = rig.mark()
    with pytest.raises(TravelRefused, match="shears are not stowed"):
        await tools.motion.travel_xy(500.0, 500.0)
    with pytest.raises(TravelRefused):
        await tools.rack.mount("rotary_x")
    assert _moves(rig.sent_since(mark)) == []
    await tools.shears.stow()
    await tools.motion.travel_xy(500.0, 500.0)
    assert rig.emulator.position_mm == (500.0, 500.0, 0.0)


async def test_irrigate_visits_in_a_short_order_and_doses_each_plant(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None, time_scale=TIME_SCALE)  # doses in machine seconds
    assert {pid: rig.emulator.parameters[pid] for pid in (201, 202, 203)} == {
        201: VALVE, 202: 2, 203: 1}  # the firmware's pin guard holds the valve
    plants = {"far": (120.0, 10.0), "near": (10.0, 10.0), "middle": (60.0, 12.0)}
    mark = rig.mark()
    record = await tools.irrigate(plants, dose_ml=200.0)
    sent = rig.sent_since(mark)
    assert record.outcome == "done"
    assert record.order == ("near", "middle", "far")
    assert [d.dose_ml for d in record.doses] == [200.0, 200.0, 200.0]
    assert record.doses[0].open_s == pytest.approx(0.05)
    assert record.total_ml == 600.0
    valve = [line for line in _pins(sent, "F41", "F44") if " P8 " in line]
    # each dose timed by the firmware (F44: on, 50 ms, off), then closed once more: a
    # 50 ms pulse at this time scale leaves the firmware deaf for 0.5 ms of real time
    assert valve == ["F44 P8 V1 W0 T50 M0", "F41 P8 V0 M0"] * 3 + ["F41 P8 V0 M0"]
    assert rig.pin_values(VALVE)[-7:] == [(1, "command"), (0, "command"), (0, "command")] * 2 \
        + [(0, "command")]
    assert rig.twin is not None and rig.twin.events == ["mounted nozzle"]
    doses = [n for n, line in enumerate(sent) if line.startswith("F44 P8 V1")]
    for n, plant in zip(doses, ("near", "middle", "far"), strict=True):
        x_mm, y_mm = tools.transform("left").to_gantry_mm(plants[plant])
        assert sent[n - 1] == f"G00 X{x_mm:g} Y{y_mm:g} Z-40"  # at the dosing height
    assert rig.emulator.pins.value(VALVE) == 0


async def test_a_dose_longer_than_a_pulse_may_last_is_an_on_and_an_off_write(rig: Rig) -> None:
    """6 s of valve is 60 ms of real time here, more than the firmware may be deaf to E:
    the host times it between two writes, and the pin guard (8 s) stays out of it."""
    config = fast_config(nozzle={"flow_ml_per_s": 200.0 / 6.0, "valve_max_open_s": 7.0,
                                 "dose_z_mm": -40.0,
                                 "slot": {"x_mm": 20, "y_mm": 100, "z_mm": -60.0,
                                          "speed_pct": 100.0, "pull_out_dx_mm": 60.0}})
    tools = await rig.toolkit(config, mounted=None, time_scale=TIME_SCALE)
    assert rig.emulator.parameters[202] == 8
    mark = rig.mark()
    record = await tools.irrigate({"only": (40.0, 40.0)}, dose_ml=200.0)
    assert record.outcome == "done" and record.doses[0].open_s == pytest.approx(6.0)
    valve = [line for line in _pins(rig.sent_since(mark), "F41", "F44") if " P8 " in line]
    assert valve == ["F41 P8 V1 M0", "F41 P8 V0 M0", "F41 P8 V0 M0"]
    assert rig.pin_values(VALVE)[-3:] == [(1, "command"), (0, "command"), (0, "command")]


@pytest.mark.parametrize("valve_kind", ["firmware", "gpio"])
async def test_the_valve_is_closed_after_a_crash_of_the_sequence(
    rig: Rig, mock_factory: MockFactory, valve_kind: str
) -> None:
    pin = VALVE if valve_kind == "firmware" else 22
    config = fast_config(nozzle={"valve": {"kind": valve_kind, "pin": pin}})
    tools = await rig.toolkit(config, pin_factory=mock_factory, mounted=None)
    rig.emulator.faults.stall_axis("x", at_mm=1000.0)  # the way to the last plant is blocked
    with pytest.raises(SequenceFailed, match="irrigation failed at step 'travel'") as info:
        await tools.irrigate({"a": (10.0, 10.0), "b": (140.0, 10.0)})
    record = info.value.record
    assert [d.plant for d in record.doses] == ["a"]
    if valve_kind == "firmware":
        assert rig.emulator.pins.value(VALVE) == 0
        assert rig.pin_values(VALVE)[-1] == (0, "command")
    else:
        assert [s.state for s in mock_factory.pin(pin).states] == [0, 1.0, 0.0]
    assert not tools.nozzle.is_open


async def test_the_firmware_pin_guard_closes_a_valve_the_controller_left_open(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    await tools.nozzle.open()  # and the controller hangs: nobody closes it
    await wait_until(lambda: rig.emulator.pins.value(VALVE) == 0)
    assert rig.pin_values(VALVE)[-2:] == [(1, "command"), (0, "pin_guard")]


async def test_after_a_firmware_reset_the_tools_are_prepared_again(rig: Rig) -> None:
    from drivers.farmbot.link import LinkState

    tools = await rig.toolkit(mounted=None)
    rig.emulator.reset()  # pin modes, pin guard and servos are gone
    await wait_until(lambda: rig.link.state == LinkState.CONFIGURING)
    await wait_until(lambda: rig.link.state == LinkState.READY and rig.link.position_known)
    assert rig.emulator.parameters[201] == VALVE  # the link uploaded the pin guard again
    mark = rig.mark()
    record = await tools.prune((40.0, 60.0), (50.0, 60.0), "shears")
    sent = rig.sent_since(mark)
    assert record.outcome == "done"
    first_move = next(n for n, line in enumerate(sent) if line.startswith("G00"))
    before = sent[:first_move]
    assert "F43 P48 M1" in before and "F43 P8 M1" in before and "F43 P63 M2" in before
    assert "F61 P6 V0" in before  # stowed again before anything moved


async def test_irrigate_names_a_bad_plant_and_does_nothing_for_none(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    mark = rig.mark()
    with pytest.raises(ToolConfigError, match=r"plant 'kale-2': point .* outside bed half"):
        await tools.irrigate({"kale-1": (10.0, 10.0), "kale-2": (10.0, 190.0)})
    record = await tools.irrigate({})
    assert (record.outcome, record.order, record.total_ml) == ("done", (), 0.0)
    assert rig.sent_since(mark) == []


async def test_sequences_run_one_at_a_time(rig: Rig) -> None:
    tools = await rig.toolkit(mounted=None)
    mark = rig.mark()
    first = asyncio.ensure_future(tools.prune((40.0, 60.0), (50.0, 60.0), "shears"))
    second = asyncio.ensure_future(tools.irrigate({"a": (30.0, 30.0)}))
    prune, irrigation = await asyncio.gather(first, second)
    assert prune.outcome == irrigation.outcome == "done"
    sent = rig.sent_since(mark)
    # the irrigation's first move (over the nozzle's slot) waits for the whole prune
    assert sent.index("G00 X20 Y100 Z0") > sent.index("F61 P5 V0")  # after the shears reopened
    assert sent.index("G00 X20 Y100 Z0") > sent.index("F61 P6 V0")  # and were stowed
    assert rig.twin is not None and rig.twin.events == ["mounted nozzle"]


async def test_a_deep_cut_is_clamped_at_the_soil_and_the_tool_can_go_back(rig: Rig) -> None:
    config = fast_config(cut_overshoot_cm=30.0, rotary={"return_after_cut": True})
    tools = await rig.toolkit(config, mounted=None)
    rig.canopy_cm = 38.0  # tip wanted at 80 - 680 mm: below the soil limit of -400 mm
    mark = rig.mark()
    record = await tools.prune((40.0, 60.0), (40.0, 48.0), "rotary")
    assert (record.variant, record.z_cut_mm, record.clamped_at_soil) == ("rotary_x", -400.0, True)
    assert "G00 X550 Y480 Z-400" in rig.sent_since(mark)
    assert [s.name for s in record.steps][-2:] == ["return tool", "make safe"]
    assert rig.twin is not None and rig.twin.events == ["mounted rotary_x", "returned rotary_x"]
    assert tools.rack.mounted is None


async def test_a_low_canopy_is_measured_again_from_lower_down(rig: Rig) -> None:
    from drivers.tools.depth import DepthCalibration
    from drivers.tools.emulation import attach_depth_sensor

    tools = await rig.toolkit()
    config = fast_config()
    # a 5 cm canopy under the sensor: 55 cm away from the safe height (beyond 40 cm)
    attach_depth_sensor(rig.emulator, config.depth.input.pin,
                        DepthCalibration.fit(list(config.depth.calibration)),
                        lambda position: (position[2] - LIMITS.z_soil_mm) / 10 + 8.0 - 5.0)
    record = await tools.prune((40.0, 60.0), (52.0, 60.0), "rotary")
    assert record.outcome == "done"
    measure = next(s for s in record.steps if s.name == "measure depth")
    assert measure.detail["descents_mm"] == [-150.0]
    assert record.z_measure_mm == -150.0
    assert record.depth_cm == pytest.approx((-150.0 - LIMITS.z_soil_mm) / 10 + 3.0, abs=0.5)
    # the tip went 5 cm into the canopy: 5 cm canopy, so down to the soil line
    assert record.z_cut_mm == pytest.approx(LIMITS.z_soil_mm, abs=6.0)


async def test_nothing_in_range_after_the_descents_fails_safely(rig: Rig) -> None:
    from drivers.tools.depth import DepthCalibration
    from drivers.tools.emulation import attach_depth_sensor

    tools = await rig.toolkit()
    config = fast_config()
    attach_depth_sensor(rig.emulator, config.depth.input.pin,
                        DepthCalibration.fit(list(config.depth.calibration)),
                        lambda position: float("inf"))  # no echo at all
    with pytest.raises(SequenceFailed, match="also after lowering"):
        await tools.prune((40.0, 60.0), (52.0, 60.0), "rotary")
    assert rig.emulator.position_mm[2] == 0.0  # raised again
    assert rig.emulator.pins.value(MOTOR) == 0
