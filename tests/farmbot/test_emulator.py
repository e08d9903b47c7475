"""The emulator against the real firmware's transcript, and its behaviour and faults."""

from __future__ import annotations

import asyncio
import time

import pytest

from drivers.farmbot import params as P
from drivers.farmbot.codec import CodecError, parse_report
from drivers.farmbot.emulator import FirmwareEmulator, Geometry
from drivers.farmbot.pins import PinMode, PinWrite, ServoMove, ValueMode

from .conftest import TIME_SCALE, TranscriptLine, Wire, booted, configured, running


def _firmware_between(transcript: list[TranscriptLine], start_s: float, end_s: float) -> list[str]:
    return [x.text for x in transcript if x.direction == "<<" and start_s <= x.t_s <= end_s]


async def test_boot_banner_is_the_real_one_byte_for_byte(
    transcript: list[TranscriptLine],
) -> None:
    emulator = FirmwareEmulator(time_scale=TIME_SCALE)
    data = bytearray()
    emulator.connect_output(data.extend)
    await emulator.start()
    await booted(emulator)
    await emulator.stop()
    expected = _firmware_between(transcript, 0.0, 0.3)
    assert expected[0] == "R99 Serial connection started"
    assert expected[-1] == "R99 ARDUINO STARTUP COMPLETE"
    assert bytes(data) == "".join(f"{line}\r\n" for line in expected).encode("ascii")


async def test_idle_heartbeat_is_the_real_one(transcript: list[TranscriptLine]) -> None:
    emulator = FirmwareEmulator(time_scale=TIME_SCALE)
    wire = Wire(emulator)
    emulator.connect_output(wire.data.extend)
    await emulator.start()
    await booted(emulator)
    mark = wire.mark()
    lines = await wire.until(lambda x: "R88 Q0" in x, since=mark)
    await emulator.stop()
    assert lines == _firmware_between(transcript, 5.0, 5.3)  # R00, R82, R84, R85, R81, R88


async def test_transcript_session_replayed(wire: Wire, transcript: list[TranscriptLine]) -> None:
    assert await wire.command("F83") == [
        "R08 *F83*", "R01 Q0", "R83 6.6.23.R.genesisK12-47732ea0 Q0", "R02 Q0",
    ]
    assert await wire.command("G00 X10 Y10 Z0 Q4") == ["R08 *G00 X10 Y10 Z0 Q4*", "R88 Q4"]
    assert await wire.command("F22 P2 V1 Q5") == _firmware_between(transcript, 10.319, 10.324)
    # the 10 mm move: every line as the real firmware printed it
    assert await wire.command("G00 X10 Y10 Z0 Q6") == _firmware_between(
        transcript, 10.326, 11.447
    )
    assert await wire.command("F82 Q7") == _firmware_between(transcript, 11.45, 11.455)
    mark = wire.mark()
    wire.emulator.feed(b"E")
    assert wire.lines_since(mark) == []  # no immediate reply to E while idle
    assert wire.emulator.estopped
    assert await wire.command("G00 X0 Y0 Z0 Q8") == ["R08 *G00 X0 Y0 Z0 Q8*", "R87 Q8"]
    assert await wire.command("F09 Q9") == ["R08 *F09 Q9*", "R01 Q9", "R02 Q9"]
    assert not wire.emulator.estopped


async def test_e_stop_during_a_move_as_the_real_firmware(
    wire: Wire, transcript: list[TranscriptLine]
) -> None:
    await configured(wire)
    await wire.command("G00 X10 Y10 Z0 Q6")
    mark = wire.mark()
    wire.emulator.feed(b"G00 X1010 Y10 Z0 Q10\n")  # longer than the real one: time for E
    await wire.until(lambda x: any(y.startswith("R82") for y in x), since=mark)
    wire.emulator.feed(b"E")
    lines = await wire.until(lambda x: "R03 V1 Q10" in x, since=mark)
    real = _firmware_between(transcript, 21.486, 22.396)
    assert [x.split()[0] for x in lines[:10]] == [x.split()[0] for x in real[:10]]
    stop = lines.index("R87 Q10")
    assert lines[stop : stop + 4] == ["R87 Q10", "R99 emergency stop", "R99 error", "R99 stopped"]
    assert lines[-2:] == ["R99 error 1", "R03 V1 Q10"]
    real_stop = real.index("R87 Q10")
    assert [x.split()[0] for x in lines[stop:]] == [x.split()[0] for x in real[real_stop:]]
    x_mm = wire.emulator.position_mm[0]
    assert 10 < x_mm < 1010
    assert f"R82 X{x_mm:.2f} Y10.00 Z0.00 Q11" in await wire.command("F82 Q11")


async def test_one_command_in_flight_drops_what_arrives_meanwhile(wire: Wire) -> None:
    await configured(wire)
    wire.emulator.feed(b"G00 X500 Y0 Z0 Q2\nF83 Q3\n")
    mark = wire.mark()
    await wire.until(lambda x: "R04 Q2" in x, since=mark)
    wire.emulator.feed(b"F82 Q4\n")
    await wire.until(lambda x: "R02 Q2" in x, since=mark)
    assert wire.emulator.received[-1] == "G00 X500 Y0 Z0 Q2"
    assert await wire.command("F82 Q5") == [
        "R08 *F82 Q5*", "R01 Q5", "R82 X500.00 Y0.00 Z0.00 Q5", "R02 Q5",
    ]
    assert "F83 Q3" not in wire.emulator.received
    assert "F82 Q4" not in wire.emulator.received


async def test_commands_allowed_while_e_stopped(wire: Wire) -> None:
    await configured(wire)
    wire.emulator.feed(b"E")
    for line in ("F20 Q20", "F21 P2 Q21", "F22 P5 V2 Q22", "F81 Q23", "F82 Q24", "F83 Q25"):
        assert (await wire.command(line))[-1] == f"R02 {line.split()[-1]}"
    for line in ("G00 X1 Y0 Z0 Q30", "F41 P8 V1 M0 Q31", "F11 Q32", "F61 P4 V9 Q33", "G28 Q34"):
        q = line.split()[-1]
        assert await wire.command(line) == [f"R08 *{line}*", f"R87 {q}"]
    assert (await wire.command("F09 Q40"))[-1] == "R02 Q40"


@pytest.mark.parametrize("line", ["F23 Q3", "F99 Q3", "F1 Q3"])
async def test_unknown_codes_get_r09_with_their_tag(wire: Wire, line: str) -> None:
    assert await wire.command(line) == [f"R08 *{line}*", "R09 Q3"]


@pytest.mark.parametrize("line", ["F31 P1 Q14", "F32 Q14", "G01 X1 Q14"])
async def test_codes_without_a_handler_say_so(wire: Wire, line: str) -> None:
    await configured(wire)
    mark = wire.mark()
    wire.emulator.feed(line.encode() + b"\n")
    lines = await wire.until(lambda x: "" in x, since=mark)
    assert lines == [f"R08 *{line}*", "R09 Q14", "R99 handler == NULL", ""]


async def test_g01_before_the_configuration_is_refused_as_a_move(wire: Wire) -> None:
    assert await wire.command("G01 X1 Q3") == ["R08 *G01 X1 Q3*", "R88 Q3"]


async def answer(wire: Wire, line: str, count: int = 2) -> list[str]:
    """The first `count` lines the emulator sends after `line` (LF added)."""
    mark = wire.mark()
    wire.emulator.feed(line.encode("ascii") + b"\n")
    return await wire.until(lambda x: len(x) >= count, since=mark)


@pytest.mark.parametrize("line", ["JUNK", "xyz Q12"])
async def test_garbage_line_gets_r09_untagged(wire: Wire, line: str) -> None:
    assert await answer(wire, line) == [f"R08 *{line}*", "R09 Q0"]


async def test_an_e_anywhere_in_the_input_is_an_emergency_stop(wire: Wire) -> None:
    assert await answer(wire, "HELLO") == ["R08 *HLLO*", "R87 Q0"]
    assert wire.emulator.estopped


async def test_a_lowercase_e_stops_too_and_leaves_the_echo(wire: Wire) -> None:
    assert await answer(wire, "help Q68") == ["R08 *hlp Q68*", "R87 Q0"]
    assert wire.emulator.estopped


async def test_cr_ends_up_inside_the_echo(wire: Wire) -> None:
    assert (await wire.command("F83\r"))[0] == "R08 *F83\r*"


async def test_long_input_is_cut_at_99_characters_and_executed(wire: Wire) -> None:
    line = "F82 " + "S1 " * 40
    lines = await wire.command(line[:99])  # no LF: the cut ends the line
    assert lines[0] == f"R08 *{line[:99]}*"
    assert lines[-1] == "R02 Q0"


async def test_an_axis_left_out_is_taken_as_zero(wire: Wire) -> None:
    await configured(wire)
    await wire.command("G00 X10 Y10 Z-2 Q2")
    await wire.command("G00 X20 Q3")
    assert wire.emulator.position_mm == (20.0, 0.0, 0.0)


async def test_cruise_phase_is_reported_on_long_moves(wire: Wire) -> None:
    await configured(wire)
    lines = await wire.command("G00 X300 Y0 Z0 Q2")
    assert "R05 X3 Q2" in lines
    assert lines.count("R04 Q2") > 5  # busy reports all along a 7 s move


async def test_clamping_at_home_and_at_the_axis_length(wire: Wire) -> None:
    await configured(wire, {P.STOP_AT_HOME_X: 1, P.AXIS_NR_STEPS_X + 1: 500,
                            P.STOP_AT_MAX_X + 1: 1})
    lines = await wire.command("G00 X-10 Y200 Z0 Q2")
    assert "R15 X0.00 Q2" in lines
    assert "R16 Y100.00 Q2" in lines
    assert wire.emulator.position_mm == (0.0, 100.0, 0.0)


async def test_homing_through_the_encoder_finds_the_physical_home(wire: Wire) -> None:
    await configured(wire, {P.ENCODER_ENABLED_X: 1})
    await wire.command("G00 X30 Y0 Z0 Q2")
    wire.emulator.reset()  # the firmware forgets; the carriage stays at 30 mm
    await booted(wire.emulator)
    assert wire.emulator.position_mm[0] == 0.0
    assert wire.emulator.physical_position_mm[0] == pytest.approx(30.0)
    await configured(wire, {P.ENCODER_ENABLED_X: 1})
    lines = await wire.command("F11 Q3")
    displaced = [x for x in lines if x.startswith("R99 homing displaced")]
    # home was 30 mm off: the first round is displaced too far, then three good rounds
    assert displaced[0] == "R99 homing displaced X 157 / 31 Y 0 / 0 Z 0 / 0"
    assert displaced[1:] == ["R99 homing displaced X 7 / 1 Y 0 / 0 Z 0 / 0"] * 3
    assert lines.count("R11 Q3") == 4  # each homing move that found home, after it stopped
    assert lines[lines.index("R11 Q3") - 1] == "R99 stopped"
    assert lines[-2:] == [displaced[-1], "R02 Q3"]
    assert wire.emulator.physical_position_mm[0] == pytest.approx(0.0)
    assert wire.emulator.position_mm[0] == 0.0


async def test_homing_with_end_stops(wire: Wire) -> None:
    await configured(wire, {P.ENABLE_ENDPOINTS_X + 2: 1})
    await wire.command("G00 X0 Y0 Z-10 Q2")
    assert (await wire.command("F81 Q3"))[3] == "R81 XA1 XB1 YA1 YB1 ZA0 ZB0 Q3"
    lines = await wire.command("F13 Q4")
    assert lines.count("R13 Q4") == 4  # the first homing move, then three good rounds
    assert lines[-1] == "R02 Q4"
    assert (await wire.command("F81 Q5"))[3] == "R81 XA1 XB1 YA1 YB1 ZA1 ZB0 Q5"


async def test_homing_x_without_encoder_or_end_stop_homes_for_ever(wire: Wire) -> None:
    await configured(wire, {P.TIMEOUT_X: 6})  # 6 s at 50 steps/s: far past home each time
    mark = wire.mark()
    wire.emulator.feed(b"F11 Q2\n")
    lines = await wire.until(
        lambda x: sum(y.startswith("R99 homing displaced") for y in x) >= 3, since=mark)
    assert not any(x.startswith(("R02", "R03", "R11")) for x in lines)
    assert lines.count("R71") == 3  # each homing move runs into the axis timeout, untagged
    assert lines.count("R99 timeout X axis") == 3
    assert "R04 Q2" in lines  # busy all along
    assert lines[lines.index("R71") - 1] != "R71 Q2"
    wire.emulator.feed(b"E")  # the only way out: an e-stop during one of its moves
    lines = await wire.until(lambda x: "R03 V1 Q2" in x, since=mark)
    assert "R87 Q2" in lines


async def test_homing_z_without_a_way_to_find_home_gives_up_after_the_timeouts(
    wire: Wire,
) -> None:
    await configured(wire, {P.TIMEOUT_X + 2: 3})
    lines = await wire.command("F13 Q2", timeout_s=10.0)
    assert lines.count("R73") == 4  # the first homing move and three rounds
    assert "R13 Q2" not in lines
    assert lines[-1] == "R03 V2 Q2"


async def test_g28_goes_to_zero_by_coordinates(wire: Wire) -> None:
    await configured(wire)
    await wire.command("G00 X5 Y6 Z-7 Q2")
    assert (await wire.command("G28 Q3"))[-1] == "R02 Q3"
    assert wire.emulator.position_mm == (0.0, 0.0, 0.0)


async def test_f84_zeroes_at_the_next_idle_report(beating: Wire) -> None:
    wire, emulator = beating, beating.emulator
    await configured(wire)
    await wire.command("G00 X5 Y6 Z-7 Q2")
    assert await wire.command("F84 X1 Y0 Z1 Q3") == [
        "R08 *F84 X1 Y0 Z1 Q3*", "R01 Q3", "R99 Will zero XR99 Will zero Z Q3", "R02 Q3"]
    assert "R82 X5.00 Y6.00 Z-7.00 Q4" in await wire.command("F82 Q4")  # not yet
    mark = wire.mark()
    lines = await wire.until(lambda x: any(y.startswith("R82") for y in x), since=mark)
    assert lines[:2] == ["R00 Q0", "R82 X0.00 Y6.00 Z0.00 Q0"]
    assert emulator.position_mm == (0.0, 6.0, 0.0)
    assert emulator.physical_position_mm == pytest.approx((5.0, 6.0, -7.0))


async def test_f84_without_axes_prints_a_bare_tag(wire: Wire) -> None:
    assert (await wire.command("F84 X0 Y0 Z0 Q19"))[2] == " Q19"


async def test_a_move_before_the_zero_took_effect_starts_from_the_old_origin(
    wire: Wire,
) -> None:
    await configured(wire)
    await wire.command("G00 X50 Y0 Z0 Q2")
    await wire.command("F84 X1 Y0 Z0 Q3")
    await wire.command("G00 X10 Y0 Z0 Q4")  # from 50: 40 mm towards home, not 10 away
    assert wire.emulator.position_mm[0] == 10.0
    assert wire.emulator.physical_position_mm[0] == pytest.approx(10.0)


async def test_axis_length_calibration(wire: Wire) -> None:
    wire.emulator.geometry = Geometry(x_length_mm=40.0)
    await configured(wire, {P.ENCODER_ENABLED_X: 1, P.HOME_SPEED_X: 400})
    lines = await wire.command("F14 Q2")
    assert "R23 P141 V200 Q2" in lines  # 40 mm at 5 steps/mm
    assert lines.count("R11 Q2") == 2  # found home before and after measuring
    assert lines[-1] == "R02 Q2"
    assert wire.emulator.parameters[141] == 200
    assert wire.emulator.physical_position_mm[0] == pytest.approx(0.0)


async def test_parameters_read_write_dump_and_reset(wire: Wire) -> None:
    assert await wire.command("F21 P71 Q2") == ["R08 *F21 P71 Q2*", "R01 Q2", "R21 P71 V400 Q2",
                                                "R02 Q2"]
    assert (await wire.command("F22 P71 V800 Q3"))[2] == "R21 P71 V800 Q3"
    assert await wire.command("F21 P9999 Q4") == [
        "R08 *F21 P9999 Q4*", "R01 Q4", "R99 Error: invalid parameter id", "R02 Q4"]
    assert (await wire.command("F22 P9999 V1 Q6"))[-2:] == [
        "R99 Error: invalid parameter id", "R02 Q6"]
    dump = await wire.command("F20 Q5")
    assert dump[-2:] == ["R20 Q5", "R02 Q5"]
    assert "R21 P71 V800 Q5" in dump
    assert len([x for x in dump if x.startswith("R21 ")]) == len(P.SPECS)
    wire.emulator.reset()
    await booted(wire.emulator)
    assert wire.emulator.parameters == P.DEFAULTS  # USE_EEPROM is 0


async def test_eeprom_keeps_parameters_over_a_reset(wire: Wire) -> None:
    await configured(wire, {P.USE_EEPROM: 1, 71: 700})
    wire.emulator.reset()
    await booted(wire.emulator)
    assert wire.emulator.parameters[71] == 700
    assert wire.emulator.config_ok


async def test_pins_write_read_modes_and_hooks(wire: Wire) -> None:
    writes: list[PinWrite] = []
    wire.emulator.pins.on_write(8, writes.append)
    assert await wire.command("F41 P8 V1 M0 Q2") == ["R08 *F41 P8 V1 M0 Q2*", "R01 Q2", "R02 Q2"]
    assert [(w.pin, w.value, w.mode, w.cause) for w in writes] == [
        (8, 1, ValueMode.DIGITAL, "command")
    ]
    assert (await wire.command("F42 P8 M0 Q3"))[2] == "R41 P8 V1 Q3"
    await wire.command("F41 P9 V128 M1 Q4")
    assert wire.emulator.pins.value(9) == 128
    assert (await wire.command("F42 P30 M0 Q5"))[2] == "R41 P30 V0 Q5"  # floating input
    await wire.command("F43 P63 M2 Q6")
    assert (await wire.command("F42 P63 M0 Q7"))[2] == "R41 P63 V1 Q7"  # pulled up: no tool
    wire.emulator.set_tool_mounted(True)
    assert (await wire.command("F42 P63 M0 Q8"))[2] == "R41 P63 V0 Q8"
    wire.emulator.set_tool_mounted(False)
    assert (await wire.command("F42 P63 M0 Q9"))[2] == "R41 P63 V1 Q9"
    wire.emulator.pins.attach_input(54, lambda: 2.5)
    assert (await wire.command("F42 P54 M1 Q10"))[2] == "R41 P54 V512 Q10"
    # pins the firmware does not write, and modes it does not know: silently ignored
    for n, line in enumerate(("F41 P75 V1 M0", "F41 P53 V1 M0", "F41 P0 V1 M0",
                              "F41 P12 V1 M2"), start=11):
        assert (await wire.command(f"{line} Q{n}"))[-1] == f"R02 Q{n}"
    assert wire.emulator.pins.written_pins() == [8, 9]
    assert (await wire.command("F43 P12 M5 Q20"))[-1] == "R02 Q20"
    assert wire.emulator.pins.mode(12) == PinMode.OUTPUT
    assert await wire.command("F42 P8 M3 Q21") == ["R08 *F42 P8 M3 Q21*", "R01 Q21", "R02 Q21"]


async def test_pulse_writes_twice(wire: Wire) -> None:
    writes: list[PinWrite] = []
    wire.emulator.pins.on_write(None, writes.append)
    assert (await wire.command("F44 P10 V1 W0 T500 M0 Q2"))[-1] == "R02 Q2"
    assert [(w.pin, w.value, w.cause) for w in writes] == [(10, 1, "command"), (10, 0, "command")]
    # delay(T) on the board: the pin is on exactly T firmware ms, however the host's loop ran
    assert writes[1].firmware_time_s - writes[0].firmware_time_s == pytest.approx(0.5, abs=1e-9)


async def test_servos_only_on_their_headers(wire: Wire) -> None:
    moves: list[ServoMove] = []
    wire.emulator.pins.on_servo(None, moves.append)
    for pin in (4, 5, 6, 11):
        assert (await wire.command(f"F61 P{pin} V90 Q2"))[-1] == "R02 Q2"
    assert (await wire.command("F61 P7 V90 Q3"))[-1] == "R02 Q3"  # silently ignored
    assert [(m.pin, m.angle_deg) for m in moves] == [(4, 90), (5, 90), (6, 90), (11, 90)]
    assert wire.emulator.pins.servo_angle(7) is None
    await wire.command("F61 P4 V400 Q4")
    assert wire.emulator.pins.servo_angle(4) == 180


async def test_e_stop_sets_written_pins_to_zero_and_detaches_servos(wire: Wire) -> None:
    writes: list[PinWrite] = []
    moves: list[ServoMove] = []
    wire.emulator.pins.on_write(None, writes.append)
    wire.emulator.pins.on_servo(None, moves.append)
    await wire.command("F41 P8 V1 M0 Q2")
    await wire.command("F41 P9 V200 M1 Q3")
    await wire.command("F61 P5 V45 Q4")
    mark = wire.mark()
    wire.emulator.feed(b"E")
    assert wire.lines_since(mark) == ["R99 resetting digital pin8", "R41 P8 V0 Q0",
                                      "R99 resetting analog pin9", "R41 P9 V0 Q0"]
    assert [(w.pin, w.value, w.cause) for w in writes[-2:]] == [
        (8, 0, "emergency_stop"), (9, 0, "emergency_stop"),
    ]
    assert (moves[-1].pin, moves[-1].angle_deg) == (5, None)


async def test_pin_guard_turns_a_valve_off(wire: Wire) -> None:
    writes: list[PinWrite] = []
    wire.emulator.pins.on_write(8, writes.append)
    await configured(wire, {201: 8, 202: 2, 203: 1})  # pin 8 may stay high for 2 s
    mark = wire.mark()
    await wire.command("F41 P8 V1 M0 Q2")
    lines = await wire.until(lambda x: "R41 P8 V0 Q0" in x, since=mark)
    assert lines[-1] == "R41 P8 V0 Q0"
    assert (writes[1].value, writes[1].cause) == (0, "pin_guard")
    open_s = writes[1].firmware_time_s - writes[0].firmware_time_s
    # it counts whole seconds: between timeout - 1 and timeout, at the tick it is due
    assert 1.0 <= open_s <= 2.0 + 1e-9


@pytest.mark.parametrize("command", ["F41 P8 V1 M0 Q2", "F44 P8 V1 W1 T100 M0 Q2"])
async def test_a_slow_host_does_not_cut_a_guarded_pin_short(wire: Wire, command: str,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    writes: list[PinWrite] = []
    wire.emulator.pins.on_write(8, writes.append)
    await configured(wire, {201: 8, 202: 2, 203: 1})
    code = command.split()[0]
    handler = wire.emulator._handlers[code]

    async def late(parsed):  # type: ignore[no-untyped-def]
        # the host stalls between the line's completion and the command's work: at the
        # emulator's time scale, 1.5 firmware s pass that the firmware never spends there
        time.sleep(1.5 / wire.emulator.time_scale)
        return await handler(parsed)

    monkeypatch.setitem(wire.emulator._handlers, code, late)
    mark = wire.mark()
    await wire.command(command)
    await wire.until(lambda x: "R41 P8 V0 Q0" in x, since=mark)
    off = next(w for w in writes if w.cause == "pin_guard")
    open_s = off.firmware_time_s - writes[0].firmware_time_s
    assert 1.0 <= open_s <= 2.0 + 1e-9  # as without the stall: the write is due at the line


async def test_abort_ends_the_move(wire: Wire) -> None:
    await configured(wire)
    mark = wire.mark()
    wire.emulator.feed(b"G00 X2000 Y0 Z0 Q2\n")
    await wire.until(lambda x: "R04 Q2" in x, since=mark)
    wire.emulator.feed(b"@")
    lines = await wire.until(lambda x: "R03 V5 Q2" in x, since=mark)
    stop = lines.index("R86 Q2")
    assert lines[stop + 1 : stop + 4] == ["R99 movement abort", "R99 error", "R99 stopped"]
    assert 0 < wire.emulator.position_mm[0] < 2000
    assert not wire.emulator.estopped


async def test_fault_drop_reply(wire: Wire) -> None:
    wire.emulator.faults.drop_reply()
    mark = wire.mark()
    wire.emulator.feed(b"F82 Q2\n")
    await wire.until(lambda x: "R82 X0.00 Y0.00 Z0.00 Q2" in x, since=mark)
    await asyncio.sleep(0.02)
    assert "R02 Q2" not in wire.lines_since(mark)
    assert (await wire.command("F82 Q3"))[-1] == "R02 Q3"


async def test_fault_garble_reply(wire: Wire) -> None:
    wire.emulator.faults.garble_reply(83)
    mark = len(wire.data)
    await wire.command("F83 Q2")
    lines = bytes(wire.data[mark:]).split(b"\r\n")
    with pytest.raises(CodecError):
        parse_report(lines[2])
    assert parse_report(lines[3]).format() == "R02 Q2"


async def test_fault_reset_in_the_middle_of_a_move(wire: Wire) -> None:
    await configured(wire)
    wire.emulator.faults.reset_mid_move(0.5)
    boots = wire.emulator.boots
    mark = wire.mark()
    wire.emulator.feed(b"G00 X100 Y0 Z0 Q2\n")
    lines = await wire.until(lambda x: "R99 ARDUINO STARTUP COMPLETE" in x, since=mark)
    assert "R99 Serial connection started" in lines
    assert not any(x.startswith(("R02", "R03")) for x in lines)
    assert wire.emulator.boots == boots + 1
    assert wire.emulator.position_mm == (0.0, 0.0, 0.0)
    assert 0 < wire.emulator.physical_position_mm[0] < 100
    assert not wire.emulator.config_ok
    assert wire.emulator.parameters == P.DEFAULTS


async def test_fault_stall_with_encoder_retries_then_fails(wire: Wire) -> None:
    await configured(wire, {P.ENCODER_ENABLED_X: 1})
    wire.emulator.faults.stall_axis("x", at_mm=20.0)
    lines = await wire.command("G00 X50 Y0 Z0 Q2")
    assert lines.count("R99 deactivate motor X due to missed steps") == 3
    assert lines.count("R07 Q2") == 2  # parameter 5 is the number of attempts: 3
    assert lines[-1] == "R03 V31 Q2"
    assert wire.emulator.position_mm[0] == pytest.approx(20.0)


async def test_fault_stall_without_encoder_goes_unnoticed(wire: Wire) -> None:
    await configured(wire)
    wire.emulator.faults.stall_axis("y", at_mm=10.0)
    assert (await wire.command("G00 X0 Y50 Z0 Q2"))[-1] == "R02 Q2"
    assert wire.emulator.position_mm[1] == 50.0
    assert wire.emulator.physical_position_mm[1] == pytest.approx(10.0)


async def test_e_stop_on_movement_error(wire: Wire) -> None:
    await configured(wire, {P.ENCODER_ENABLED_X + 2: 1, P.E_STOP_ON_MOV_ERR: 1,
                            P.MOV_NR_RETRY: 0})
    wire.emulator.faults.stall_axis("z")
    assert (await wire.command("G00 X0 Y0 Z-5 Q2"))[-1] == "R03 V33 Q2"
    assert wire.emulator.estopped


async def test_fault_timeout(wire: Wire) -> None:
    await configured(wire, {P.TIMEOUT_X + 1: 3})
    wire.emulator.faults.time_out_next_move("y")
    lines = await wire.command("G00 X5 Y5 Z0 Q2")
    timeout = lines.index("R72")  # the axis timeout carries no tag
    assert lines[timeout + 1] == "R99 timeout Y axis"
    assert lines.count("R07 Q2") == 0  # a timeout is not retried
    assert lines[-1] == "R03 V2 Q2"
    assert wire.emulator.position_mm[1] == 0.0
    assert (await wire.command("G00 X5 Y5 Z0 Q3"))[-1] == "R02 Q3"  # only the next move


async def test_fault_stop_answering(wire: Wire) -> None:
    wire.emulator.faults.stop_answering()
    mark = wire.mark()
    wire.emulator.feed(b"F83 Q2\n")
    await asyncio.sleep(0.05)
    assert wire.lines_since(mark) == []
    assert "F83 Q2" not in wire.emulator.received
    wire.emulator.faults.resume_answering()
    assert (await wire.command("F83 Q3"))[-1] == "R02 Q3"


async def test_input_during_boot_is_lost() -> None:
    emulator = FirmwareEmulator(time_scale=1.0)
    emulator.connect_output(lambda _: None)
    await emulator.start()
    emulator.feed(b"F83 Q1\n")
    assert not emulator.booted
    assert emulator.received == []
    await emulator.stop()


# -- the edge states of the real firmware 6.6.23 (its source: main loop, GCodeProcessor) -----


async def test_an_e_during_a_valve_pulse_is_lost(wire: Wire) -> None:
    writes: list[PinWrite] = []
    wire.emulator.pins.on_write(8, writes.append)
    mark = wire.mark()
    wire.emulator.feed(b"F44 P8 V1 W0 T3000 M0 Q2\n")
    await asyncio.sleep(0.9 / TIME_SCALE)  # 0.9 s into the 3 s pulse
    wire.emulator.feed(b"E")
    wire.emulator.feed(b"F82 Q3\n")
    lines = await wire.until(lambda x: "R02 Q2" in x, since=mark)
    assert lines == ["R08 *F44 P8 V1 W0 T3000 M0 Q2*", "R01 Q2", "R02 Q2"]
    assert not wire.emulator.estopped  # the E waited in the buffer, which was thrown away
    assert "F82 Q3" not in wire.emulator.received
    assert [w.value for w in writes] == [1, 0]
    assert writes[1].firmware_time_s - writes[0].firmware_time_s == pytest.approx(3.0, abs=0.2)
    assert (await wire.command("F82 Q4"))[-1] == "R02 Q4"  # live: the next command runs


async def test_an_e_during_a_move_stops_it_and_resets_the_pins_after_its_r03(wire: Wire) -> None:
    await configured(wire)
    await wire.command("F41 P13 V1 M0 Q2")
    mark = wire.mark()
    wire.emulator.feed(b"G00 X500 Y0 Z0 Q3\n")
    await wire.until(lambda x: "R04 Q3" in x, since=mark)
    wire.emulator.feed(b"e")  # lowercase stops a move too
    lines = await wire.until(lambda x: "R41 P13 V0 Q0" in x, since=mark)
    end = lines.index("R03 V1 Q3")
    assert lines[end:] == ["R03 V1 Q3", "R99 resetting digital pin13", "R41 P13 V0 Q0"]
    assert "R87 Q3" in lines[:end]
    assert wire.emulator.pins.value(13) == 0


async def test_the_input_during_a_command_is_thrown_away_when_it_ends(wire: Wire) -> None:
    await configured(wire)
    mark = wire.mark()
    wire.emulator.feed(b"F44 P10 V1 W0 T500 M0 Q2\n")
    wire.emulator.feed(b"F83 Q3\n")  # waits in the UART buffer, then is cleaned away
    await wire.until(lambda x: "R02 Q2" in x, since=mark)
    await asyncio.sleep(0.02)
    assert "F83 Q3" not in wire.emulator.received
    assert (await wire.command("F83 Q4"))[-1] == "R02 Q4"


async def test_f81_prints_home_the_end_stops_and_four_pins(wire: Wire) -> None:
    await wire.command("F41 P10 V1 M0 Q1")
    assert await wire.command("F81 Q2") == [
        "R08 *F81 Q2*", "R01 Q2", "home", "R81 XA1 XB1 YA1 YB1 ZA1 ZB1 Q2",
        "R41 P8 V0 Q2", "R41 P9 V0 Q2", "R41 P10 V1 Q2", "R41 P13 V0 Q2", "R02 Q2",
    ]


async def test_the_pin_report_comes_every_half_second_without_a_tag(wire: Wire) -> None:
    wire.emulator.pins.attach_input(54, lambda: 2.5)
    await wire.command("F22 P198 V54 Q2")
    mark = wire.mark()
    await asyncio.sleep(1.6 / TIME_SCALE)
    reports = [x for x in wire.lines_since(mark) if x.startswith("R61")]
    assert reports[:3] == ["R61 P54 V512"] * 3
    assert not any(x.startswith("R00") for x in wire.lines_since(mark))


async def test_the_pin_report_is_part_of_the_movement_reports(wire: Wire) -> None:
    await configured(wire, {P.PIN_REPORT_1: 54})
    lines = await wire.command("G00 X200 Y0 Z0 Q2")
    position = next(n for n, x in enumerate(lines) if x.startswith("R82 X"))
    assert lines[position + 1] == "R61 P54 V0"


async def test_an_idle_report_follows_a_command_longer_than_5_s(beating: Wire) -> None:
    mark = beating.mark()
    beating.emulator.feed(b"F44 P10 V1 W0 T6000 M0 Q2\n")
    lines = await beating.until(lambda x: "R00 Q0" in x, since=mark)
    assert lines[lines.index("R02 Q2") + 1] == "R00 Q0"


async def test_an_early_answer_leaves_its_tag_for_the_idle_report(beating: Wire) -> None:
    mark = beating.mark()
    beating.emulator.feed(b"G00 X1 Y1 Z0 Q4\n")  # not configured: R88 Q4, and Q4 stays
    lines = await beating.until(lambda x: "R88 Q4" in x and len(x) >= 8, since=mark)
    assert lines[:3] == ["R08 *G00 X1 Y1 Z0 Q4*", "R88 Q4", "R00 Q4"]
    assert lines[3].endswith(" Q4")


async def test_an_at_sign_outside_a_move_is_part_of_the_next_line(wire: Wire) -> None:
    wire.emulator.feed(b"@")
    assert await answer(wire, "F82 Q5") == ["R08 *@F82 Q5*", "R09 Q0"]


async def test_an_e_during_homing_waits_for_its_next_move(wire: Wire) -> None:
    await configured(wire, {P.TIMEOUT_X: 6})
    mark = wire.mark()
    wire.emulator.feed(b"F11 Q2\n")
    await wire.until(lambda x: any(y.startswith("R99 homing displaced") for y in x), since=mark)
    wire.emulator.feed(b"E")  # in the 0.5 s pause after a displaced round: buffered
    assert not wire.emulator.estopped
    lines = await wire.until(lambda x: "R03 V1 Q2" in x, since=mark)
    assert wire.emulator.estopped
    displaced = next(n for n, x in enumerate(lines) if x.startswith("R99 homing displaced"))
    assert "R87 Q2" in lines[displaced:]  # the next move of the homing read it at its start


async def test_reset_on_open_reboots_the_board_each_time_the_host_opens_it() -> None:
    emulator = FirmwareEmulator(time_scale=TIME_SCALE, reset_on_open=True, heartbeat_s=1e6)
    async with running(emulator) as wire:
        await configured(wire)
        await wire.command("G00 X20 Y0 Z0 Q2")
        mark = wire.mark()
        emulator.host_opened()
        lines = await wire.until(lambda x: "R99 ARDUINO STARTUP COMPLETE" in x, since=mark)
        assert lines[0] == "R99 Serial connection started"
        assert not emulator.config_ok and emulator.position_mm == (0.0, 0.0, 0.0)
        assert emulator.physical_position_mm[0] == pytest.approx(20.0)
        assert emulator.boots == 2
