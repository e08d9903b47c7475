"""The driver against the emulator over a real pty: configuration, commands, pins, e-stop."""

from __future__ import annotations

import asyncio
import logging
import re
import termios
import time

import pytest
import serial

from drivers.farmbot import params as P
from drivers.farmbot.codec import Position
from drivers.farmbot.emulator import DEFAULT_VERSION, FirmwareEmulator
from drivers.farmbot.errors import EmergencyStopped, LinkLost, UnsupportedFirmware
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import FarmbotLink, LinkConfig, LinkState, port_path
from drivers.farmbot.motion import axis_profile, move_duration_s
from drivers.farmbot.pins import PinMode, PinWrite, ServoMove
from drivers.farmbot.pty_server import EmulatorThread, PtyServer

from .conftest import TIME_SCALE, Bench, wait_for, wait_state

LIMITS = GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-500)


def _tags(lines: list[str]) -> list[int]:
    tags = []
    for line in lines:
        match = re.fullmatch(r"[GF]\d\d( [A-Z]-?[\d.]+)* Q(\d+)", line)
        assert match, f"untagged or malformed command {line!r}"
        tags.append(int(match.group(2)))
    return tags


async def test_configuration_uploads_parameters_checks_version_and_homes(bench: Bench) -> None:
    link = await bench.link()
    assert link.state is LinkState.READY
    assert link.version == DEFAULT_VERSION
    assert link.known_axes == {"x", "y", "z"}
    assert link.position == Position(0.0, 0.0, 0.0)
    values = bench.emulator.parameters
    assert all(values[pid] == value for pid, value in P.GENESIS_ENCODERS.items())
    assert bench.emulator.config_ok
    received = bench.emulator.received
    codes = [line.split()[0] for line in received]
    uploads = [line for line in received if line.startswith("F22")]
    assert codes[0] == "F83"  # the probe after opening
    assert [int(line.split()[1][1:]) for line in uploads[:-1]] == sorted(P.GENESIS_ENCODERS)
    assert uploads[-1].startswith("F22 P2 V1 ")
    assert codes[len(uploads) + 1 :] == ["F83", "F82", "F13", "F12", "F11"]
    tags = _tags(received)
    assert tags == list(range(tags[0], tags[0] + len(tags)))  # rolling, one per command


async def test_tags_roll_over_from_999_to_1(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    link._q = 998
    mark = len(bench.emulator.received)
    for _ in range(3):
        await link.get_position()
    assert _tags(bench.received_since(mark)) == [999, 1, 2]


async def test_queries_and_parameters(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    assert await link.get_position() == Position(0.0, 0.0, 0.0)
    assert await link.read_version() == DEFAULT_VERSION
    assert await link.read_param("MOVEMENT_MAX_SPD_X") == 400
    await link.write_param(71, 600)
    assert bench.emulator.parameters[71] == 600
    assert link.parameters[71] == 600
    assert await link.read_end_stops() == {
        "XA": 1, "XB": 1, "YA": 1, "YB": 1, "ZA": 1, "ZB": 1,
    }
    await link.set_zero("x")
    assert "x" in link.known_axes


async def test_pins_servos_and_the_tool_verification_pin(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    gantry = Gantry(link, LIMITS)
    writes: list[PinWrite] = []
    servos: list[ServoMove] = []
    bench.emulator.pins.on_write(None, writes.append)
    bench.emulator.pins.on_servo(None, servos.append)
    await gantry.write_pin(8, 1)
    await gantry.write_pin(9, 128, analog=True)
    assert [(w.pin, w.value) for w in writes] == [(8, 1), (9, 128)]
    assert await gantry.read_pin(8) == 1
    await gantry.set_pin_mode(63, PinMode.INPUT_PULLUP)
    assert await gantry.read_pin(63) == 1
    bench.emulator.set_tool_mounted(True)
    assert await gantry.read_pin(63) == 0
    bench.emulator.pins.attach_input(54, lambda: 1.25)
    assert await gantry.read_pin(54, analog=True) == 256
    await link.pulse_pin(10, 1, 0, 20)
    assert [(w.pin, w.value) for w in writes[2:]] == [(10, 1), (10, 0)]
    await gantry.set_servo(4, 90)
    assert [(s.pin, s.angle_deg) for s in servos] == [(4, 90)]
    mark = len(bench.emulator.received)
    for bad in (gantry.set_servo(7, 90), gantry.set_servo(4, 181), gantry.write_pin(70, 1),
                gantry.write_pin(8, 2), gantry.write_pin(9, 256, analog=True),
                gantry.write_pin(63, 1), gantry.write_pin(0, 1),  # the firmware ignores them
                link.pulse_pin(10, 1, 0, link.max_pulse_ms + 1)):  # deaf to E for > 50 ms
        with pytest.raises(ValueError):
            await bad
    assert bench.received_since(mark) == []


async def test_emergency_stop_mid_move_bypasses_the_queue(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    move = asyncio.create_task(gantry.move_to(2000, 0, 0))
    await wait_for(lambda: bench.emulator.physical_position_mm[0] > 1)
    queued = asyncio.create_task(link.get_position())  # waits behind the move
    await asyncio.sleep(0)
    link.emergency_stop()
    assert link.state is LinkState.ESTOPPED
    with pytest.raises(EmergencyStopped):
        await move  # R03 V1: the E reached the firmware while the move ran
    stopped = await queued  # F82 is allowed while e-stopped
    assert 0 < stopped.x_mm < 2000
    assert bench.emulator.estopped
    mark = len(bench.emulator.received)
    with pytest.raises(EmergencyStopped):
        await gantry.move_to(10, 0, 0)
    assert bench.received_since(mark) == []  # refused here, nothing sent
    await gantry.unlock()
    assert link.state is LinkState.READY
    assert not bench.emulator.estopped
    assert await gantry.move_to(10, 0, 0) == Position(10.0, 0.0, 0.0)


async def test_emergency_stop_while_idle(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    reports: list[str] = []
    link.add_report_listener(lambda r: reports.append(r.format()))
    link.emergency_stop()
    assert link.state is LinkState.ESTOPPED
    await wait_for(lambda: bench.emulator.estopped)  # idle, it acts on E as it arrives
    await wait_for(lambda: link.estop_confirmed)  # the probe was refused with R87
    probe = next(line for line in bench.emulator.received if line.startswith("F42 P13"))
    assert f"R87 {probe.split()[-1]}" in reports
    assert link.state is LinkState.ESTOPPED
    await link.unlock()
    assert link.state is LinkState.READY
    assert not bench.emulator.estopped


async def test_unlock_before_the_e_stop_is_confirmed_leaves_it_unlocked(bench: Bench) -> None:
    """The e-stop's R87 has not come yet (lost here; after a replug the firmware answers
    the commands an e-stop allows without one): the unlock clears it for good, no `E`
    sent to hold it lands after the F09."""
    link = await bench.link(home_at_start=())
    bench.emulator.faults.drop_reply(87, count=10_000)
    mark = len(bench.emulator.received)
    link.emergency_stop()
    await wait_for(lambda: bench.emulator.estopped)
    # the holder of the e-stop probes, and hears nothing
    await wait_for(lambda: any(line.startswith("F42")
                               for line in bench.emulator.received[mark:]))
    assert not link.estop_confirmed
    await link.unlock()
    await link.read_version()  # anything written after the F09 has been read by now
    bench.emulator.faults.clear()
    assert not bench.emulator.estopped
    assert link.state is LinkState.READY
    await link.find_home("z")


async def test_an_e_stop_during_unlock_wins(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    link.emergency_stop()
    async with link._lock:  # hold the queue so that unlock() waits in it
        unlock = asyncio.create_task(link.unlock())
        await asyncio.sleep(0.01)
        link.emergency_stop()
    with pytest.raises(EmergencyStopped):
        await unlock
    await wait_for(lambda: bench.emulator.estopped)
    assert link.state is LinkState.ESTOPPED


async def test_serial_trace_logs_every_line_with_a_timestamp(
    bench: Bench, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, logger="drivers.farmbot.trace")
    link = await bench.link(home_at_start=())
    await link.get_position()
    messages = [r.getMessage() for r in caplog.records if r.name == "drivers.farmbot.trace"]
    assert any(re.fullmatch(r"\[\s*\d+\.\d{3}\] >> F82 Q\d+", m) for m in messages)
    assert any(re.fullmatch(r"\[\s*\d+\.\d{3}\] << R82 X0\.00 Y0\.00 Z0\.00 Q\d+", m)
               for m in messages)


async def test_the_port_is_opened_exclusively(bench: Bench) -> None:
    await bench.link(home_at_start=())
    other = FarmbotLink(bench.config(home_at_start=()))
    with pytest.raises(LinkLost):
        await other.start(timeout_s=0.5)
    assert "exclusive" in str(other.last_error).lower()
    await other.close()


async def test_the_port_opens_with_dtr_low_and_keeps_it_on_close(bench: Bench) -> None:
    link = FarmbotLink(bench.config())
    port = await asyncio.get_running_loop().run_in_executor(None, link._open_serial)
    try:
        assert port.dtr is False and port.rts is False  # an Arduino resets on DTR
        assert port.exclusive is True
        assert termios.tcgetattr(port.fileno())[2] & termios.HUPCL == 0
    finally:
        port.close()


async def test_an_unsupported_firmware_is_a_fault() -> None:
    emulator = FirmwareEmulator(time_scale=TIME_SCALE, version="6.5.0.R.genesisK12-00000000")
    async with PtyServer(emulator) as server:
        link = FarmbotLink(LinkConfig(server.path, time_scale=TIME_SCALE,
                                      first_line_timeout_s=0.3))
        with pytest.raises(UnsupportedFirmware, match=r"6\.5\.0"):
            await link.start(timeout_s=5.0)
        assert link.state is LinkState.FAULT
        await link.close()
        assert link.state is LinkState.CLOSED


async def test_move_timeout_follows_the_move_length_and_speed(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    short = link._move_timeout_s((10.0, 0.0, 0.0), 100)
    long = link._move_timeout_s((2000.0, 0.0, 0.0), 100)
    slow = link._move_timeout_s((2000.0, 0.0, 0.0), 25)
    assert short < long < slow
    values = link.parameters
    profiles = [axis_profile(values, "x", 50), axis_profile(values, "y", 0),
                axis_profile(values, "z", 0)]
    expected = move_duration_s(profiles) / TIME_SCALE * 1.5 + 1.0
    assert short == pytest.approx(expected)


async def test_report_and_state_listeners(bench: Bench) -> None:
    link = FarmbotLink(bench.config(home_at_start=()))
    bench.links.append(link)
    states: list[LinkState] = []
    link.add_state_listener(states.append)
    await link.start(timeout_s=10)
    assert states[-2:] == [LinkState.CONFIGURING, LinkState.READY]
    await link.close()
    assert states[-1] is LinkState.CLOSED
    await link.close()  # closing twice is harmless
    with pytest.raises(LinkLost):
        await link.get_position()


def test_a_pulse_may_leave_the_firmware_deaf_for_50_ms_of_real_time() -> None:
    assert FarmbotLink(LinkConfig("/dev/ttyACM0")).max_pulse_ms == 50  # a board
    assert FarmbotLink(LinkConfig("/dev/ttyACM0", time_scale=100)).max_pulse_ms == 5000


def test_port_urls() -> None:
    assert port_path("serial:///dev/serial/by-id/usb-Arduino-if00") == (
        "/dev/serial/by-id/usb-Arduino-if00"
    )
    assert port_path("/dev/ttyACM0") == "/dev/ttyACM0"
    with pytest.raises(ValueError):
        port_path("tcp://host:1234")
    with pytest.raises(ValueError):
        LinkConfig("/dev/ttyACM0", home_at_start=("w",))


def test_config_parameters_by_name_become_ids() -> None:
    config = LinkConfig("/dev/ttyACM0", parameters={"MOVEMENT_MAX_SPD_X": 800, 101: 1})
    assert config.parameters == {71: 800, 101: 1}
    with pytest.raises(KeyError):
        LinkConfig("/dev/ttyACM0", parameters={"NO_SUCH": 1})


def test_a_plain_serial_terminal_talks_to_the_emulator() -> None:
    with EmulatorThread(FirmwareEmulator(time_scale=TIME_SCALE)) as board:
        for _ in range(500):
            if board.call(lambda: board.emulator.booted):
                break
            time.sleep(0.01)
        with serial.Serial(board.path, 115200, timeout=2) as port:
            port.write(b"F83 Q1\n")
            lines = []
            while "R02 Q1" not in lines:
                raw = port.readline()
                assert raw, f"no answer from the emulator (got {lines})"
                lines.append(raw.decode("ascii").rstrip("\r\n"))
        assert lines[-4:] == ["R08 *F83 Q1*", "R01 Q1", f"R83 {DEFAULT_VERSION} Q1", "R02 Q1"]


async def test_link_in_this_loop_to_an_emulator_in_a_thread() -> None:
    emulator = FirmwareEmulator(time_scale=TIME_SCALE)
    with EmulatorThread(emulator) as board:
        writes: list[PinWrite] = []
        board.call(emulator.pins.on_write, 8, writes.append)
        link = FarmbotLink(LinkConfig(board.path, time_scale=TIME_SCALE,
                                      first_line_timeout_s=0.3))
        await link.start(timeout_s=10)
        await link.write_pin(8, 1)
        await wait_state(link, LinkState.READY)
        await link.close()
        assert [(w.pin, w.value) for w in writes] == [(8, 1)]
