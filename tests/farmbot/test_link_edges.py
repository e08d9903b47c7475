"""The link against the edge states of the real firmware 6.6.23, over a real pty: the e-stop
that must hold in every state, zeroing, homing that never ends, untagged reports, the
firmware's plain lines, the DTR reset on every open."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest

from drivers.farmbot import params as P
from drivers.farmbot.codec import Command
from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.errors import (
    EmergencyStopped,
    FirmwareTimeout,
    GaveUp,
    InvalidCommand,
    ZeroNotApplied,
)
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import LinkState
from drivers.farmbot.pty_server import PtyServer

from .conftest import TIME_SCALE, Bench, wait_for, wait_state

LIMITS = GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-500)


async def test_an_e_lost_during_a_command_is_sent_again_when_it_ends(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    replies: list[float] = []
    link.add_report_listener(lambda r: replies.append(asyncio.get_running_loop().time())
                             if r.format().startswith("R02") else None)
    bench.emulator.faults.slow_command("F22", 2.0)  # an EEPROM write: 2 s deaf to input
    write = asyncio.create_task(link.write_param(P.MOV_NR_RETRY, 2))
    await wait_for(lambda: bench.emulator.busy)
    link.emergency_stop()
    await asyncio.sleep(0.5 / TIME_SCALE)
    assert not bench.emulator.estopped  # the firmware did not read it: lost
    await write  # the F22 itself completes
    await wait_for(lambda: bench.emulator.estopped)  # E again as soon as its R02 came
    assert bench.emulator.estop_times_s[-1] >= replies[0]
    await wait_for(lambda: link.estop_confirmed)
    assert link.state is LinkState.ESTOPPED


async def test_an_e_stop_during_homing_stops_it_at_once(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    gantry = Gantry(link, LIMITS)
    await gantry.home("x")
    await link.set_zero("y")  # the Y axis counts as known without moving
    home = asyncio.create_task(link.find_home("x"))
    await wait_for(lambda: bench.emulator.moving)
    link.emergency_stop()
    with pytest.raises(EmergencyStopped):
        await home
    assert bench.emulator.estopped
    assert "x" not in link.known_axes


async def test_homing_that_never_finds_home_is_stopped_at_the_configured_limit(
    bench: Bench,
) -> None:
    # no encoders, no end stops: F11 homes for ever, reporting all the while
    link = await bench.link(home_at_start=(), parameters={P.TIMEOUT_X: 6},
                            homing_timeout_s=60.0)
    with pytest.raises(GaveUp) as info:
        await link.find_home("x")
    assert info.value.stopped
    assert bench.emulator.estopped
    assert link.estop_latched and link.state is LinkState.ESTOPPED
    assert link.estop_cause == "gave up"  # the link's own: the service clears it itself
    link.emergency_stop()
    assert link.estop_cause == "requested"  # an operator's e-stop is never the link's
    where = bench.emulator.physical_position_mm[0]
    await asyncio.sleep(0.1)
    assert bench.emulator.physical_position_mm[0] == where  # it does not move any more
    assert "x" not in link.known_axes
    assert bench.emulator.now_s() >= 60.0  # it was waited for as long as it worked


async def test_homing_z_that_gives_up_is_a_timeout_and_z_stays_unknown(bench: Bench) -> None:
    link = await bench.link(home_at_start=(), parameters={P.TIMEOUT_X + 2: 3})
    with pytest.raises(FirmwareTimeout) as info:
        await link.find_home("z")
    assert info.value.axis == "z"  # from the untagged R73
    assert "z" not in link.known_axes


async def test_set_zero_waits_for_the_idle_report_and_checks_it(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    await gantry.move_to(50, 20, 0)
    await link.set_zero("x")
    assert (await link.get_position()).x_mm == 0.0
    assert link.position_known
    await gantry.move_to(10, 20, 0)  # from the new origin: 10 mm further out
    assert bench.emulator.physical_position_mm[0] == pytest.approx(60.0)


async def test_set_zero_without_an_idle_report_fails_and_leaves_the_axis_unknown(
    tmp_path: Path,
) -> None:
    emulator = FirmwareEmulator(time_scale=TIME_SCALE, heartbeat_s=1e6)  # never idle-reports
    async with PtyServer(emulator, link_path=tmp_path / "tty") as server:
        bench = Bench(emulator, server)
        link = await bench.link(idle_report_s=5.0)
        with pytest.raises(ZeroNotApplied, match="no idle report"):
            await link.set_zero("x")
        assert "x" not in link.known_axes
        await link.close()


async def test_the_firmware_s_plain_lines_are_not_garbled(
    bench: Bench, caplog: pytest.LogCaptureFixture
) -> None:
    link = await bench.link(home_at_start=())
    caplog.set_level(logging.ERROR, logger="drivers.farmbot")
    assert await link.read_end_stops() == {"XA": 1, "XB": 1, "YA": 1, "YB": 1, "ZA": 1,
                                           "ZB": 1}
    await link.set_zero(())  # nothing to zero: the firmware would print a bare tag
    await link._run(Command.make("F84", X=0, Y=0, Z=0), kind="write")
    assert link.stats.garbled_lines == 0
    assert not [r for r in caplog.records if "garbled" in r.getMessage()]


async def test_an_unknown_parameter_id_is_an_invalid_command(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    with pytest.raises(InvalidCommand, match="does not know this parameter"):
        await link._run(Command.make("F21", P=9999), kind="query")
    assert link.state is LinkState.READY


async def test_abort_outside_a_move_writes_nothing(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    link.abort()
    assert (await link.get_position()).x_mm == 0.0  # no '@' in front of the F82


async def test_closing_during_a_move_stops_the_firmware_first(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    move = asyncio.create_task(gantry.move_to(2000, 0, 0))
    await wait_for(lambda: bench.emulator.physical_position_mm[0] > 1)
    await link.close()
    assert bench.emulator.estopped
    assert not bench.emulator.moving
    with pytest.raises(Exception):  # noqa: B017 - EmergencyStopped or LinkLost
        await move


async def test_a_reconnect_lands_on_a_freshly_booted_board(tmp_path: Path) -> None:
    """Every open resets a Mega (DTR): the link configures and homes again, mid-session."""
    emulator = FirmwareEmulator(time_scale=TIME_SCALE, reset_on_open=True)
    async with PtyServer(emulator, link_path=tmp_path / "tty") as server:
        bench = Bench(emulator, server)
        await wait_for(lambda: emulator.booted)
        link = await bench.link()
        assert emulator.boots == 2  # power-on, then the link's open
        gantry = Gantry(link, LIMITS)
        await gantry.move_to(300, 100, 0)
        server.unplug()
        await wait_state(link, LinkState.CONNECTING)
        await server.replug()
        await link.wait_ready(timeout_s=10)
        await wait_for(lambda: link.position_known)
        assert emulator.boots == 3
        assert emulator.config_ok
        assert emulator.parameters[P.ENCODER_ENABLED_X] == 1  # uploaded again
        assert emulator.physical_position_mm == pytest.approx((0.0, 0.0, 0.0))  # homed again
        assert await gantry.move_to(10, 10, 0)
        await link.close()
