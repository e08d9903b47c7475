"""The driver against every fault the emulator can inject, over a real pty."""

from __future__ import annotations

import asyncio
import logging

import pytest

from drivers.farmbot import params as P
from drivers.farmbot.codec import R_DONE, R_ERROR, R_POSITION, Position
from drivers.farmbot.errors import (
    AxisStalled,
    EchoMismatch,
    FirmwareReset,
    FirmwareTimeout,
    FirmwareUnresponsive,
    LinkLost,
    MoveUnconfirmed,
    PositionUnknown,
    ReplyLost,
)
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import LinkState

from .conftest import Bench, wait_for, wait_state

LIMITS = GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-500)


def _codes(lines: list[str]) -> list[str]:
    return [line.split()[0] for line in lines]


async def test_lost_reply_to_a_move_is_resolved_by_the_position(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    bench.emulator.faults.drop_reply(R_DONE)
    mark = len(bench.emulator.received)
    assert await gantry.move_to(50, 0, 0) == Position(50.0, 0.0, 0.0)
    assert _codes(bench.received_since(mark)) == ["G00", "F82"]  # never sent twice
    assert link.stats.lost_replies == 1


async def test_lost_reply_and_wrong_position_leaves_the_move_unconfirmed(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    bench.emulator.faults.drop_reply(R_ERROR)
    mark = len(bench.emulator.received)
    move = asyncio.create_task(gantry.move_to(2000, 0, 0))
    await wait_for(lambda: bench.emulator.physical_position_mm[0] > 1)
    link.emergency_stop()
    with pytest.raises(MoveUnconfirmed) as info:
        await move
    assert info.value.target_mm == (2000.0, 0.0, 0.0)
    assert info.value.position_mm is not None
    assert 0 < info.value.position_mm[0] < 2000
    assert _codes(bench.received_since(mark)) == ["G00", "F82"]


async def test_lost_reply_to_a_query_is_asked_again(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    bench.emulator.faults.drop_reply(R_DONE)
    mark = len(bench.emulator.received)
    assert await link.get_position() == Position(0.0, 0.0, 0.0)
    assert _codes(bench.received_since(mark)) == ["F82", "F83", "F82"]  # probe, then again


async def test_lost_reply_to_a_pulse_is_not_repeated(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    bench.emulator.faults.drop_reply(R_DONE)
    mark = len(bench.emulator.received)
    with pytest.raises(ReplyLost, match="not safe"):
        await link.pulse_pin(10, 1, 0, 40)
    assert _codes(bench.received_since(mark)) == ["F44", "F83"]
    assert link.state is LinkState.READY


async def test_garbled_lines_are_logged_and_skipped(
    bench: Bench, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.ERROR, logger="drivers.farmbot.link")
    link = await bench.link(home_at_start=())
    bench.emulator.faults.garble_reply(R_POSITION)
    assert await link.get_position() == Position(0.0, 0.0, 0.0)  # asked again
    assert "garbled line from the firmware" in caplog.text
    bench.emulator.faults.garble_reply(R_DONE)
    await link.write_param(71, 500)  # a lost R02 on an idempotent write: sent again
    assert bench.emulator.parameters[71] == 500
    bench.server.inject(b"\xff\xfe\x00noise\r\nR8@ junk\r\n" + b"x" * 2000)
    assert await link.read_version()
    assert link.state is LinkState.READY
    assert link.stats.garbled_lines >= 4


async def test_a_move_the_firmware_misread_is_e_stopped_at_once(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    bench.emulator.faults.corrupt_input("X50 ", "X500 ")  # noise on the way to the board
    with pytest.raises(EchoMismatch) as info:
        await gantry.move_to(50, 0, 0)
    assert info.value.echoed.startswith("G00 X500 Y0 Z0 Q")
    assert link.state is LinkState.ESTOPPED
    assert bench.emulator.estopped
    assert bench.emulator.physical_position_mm[0] < 500
    assert link.stats.echo_mismatches == 1


async def test_an_output_write_the_firmware_misread_is_e_stopped_at_once(bench: Bench) -> None:
    """Line noise turns a motor-off write into motor-on: the link e-stops the firmware,
    which zeroes the pin again, instead of leaving the blade spinning."""
    link = await bench.link(home_at_start=())
    await link.write_pin(48, 1)
    bench.emulator.faults.corrupt_input("P48 V0", "P48 V1")
    with pytest.raises(EchoMismatch, match="e-stopped"):
        await link.write_pin(48, 0)
    assert link.state is LinkState.ESTOPPED and link.estop_cause == "echo mismatch"
    await wait_for(lambda: link.estop_confirmed)
    assert bench.emulator.pins.value(48) == 0
    assert link.stats.echo_mismatches == 1


async def test_a_query_the_firmware_misread_fails_and_is_not_repeated(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    bench.emulator.faults.corrupt_input("P71 ", "P72 ")
    mark = len(bench.emulator.received)
    with pytest.raises(EchoMismatch):
        await link.read_param(71)
    assert _codes(bench.received_since(mark)) == ["F21"]
    assert link.state is LinkState.READY
    assert await link.read_param(71) == 400


async def test_reset_mid_move_reconfigures_and_the_position_is_unknown(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    gantry = Gantry(link, LIMITS)
    await gantry.home()
    bench.emulator.faults.reset_mid_move(0.5)
    with pytest.raises(FirmwareReset):
        await gantry.move_to(500, 0, 0)
    await link.wait_ready(timeout_s=10)
    assert link.stats.resets == 1
    assert link.known_axes == frozenset()
    assert bench.emulator.config_ok
    assert bench.emulator.parameters[P.ENCODER_ENABLED_X] == 1  # uploaded again
    mark = len(bench.emulator.received)
    with pytest.raises(PositionUnknown):
        await gantry.move_to(10, 0, 0)
    assert bench.received_since(mark) == []
    assert await gantry.home() == Position(0.0, 0.0, 0.0)
    assert bench.emulator.physical_position_mm[0] == pytest.approx(0.0)  # the real home
    assert await gantry.move_to(10, 0, 0) == Position(10.0, 0.0, 0.0)


async def test_reset_with_home_at_start_homes_again(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    await gantry.move_to(300, 100, -20)
    bench.emulator.reset()
    await wait_for(lambda: link.stats.resets == 1)
    await link.wait_ready(timeout_s=10)
    await wait_for(lambda: link.position_known)
    assert bench.emulator.physical_position_mm == pytest.approx((0.0, 0.0, 0.0))


async def test_unexpected_r88_means_the_configuration_was_lost(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    bench.emulator.set_parameter(P.CONFIG_OK, 0)
    await wait_for(lambda: link.stats.resets == 1)  # the next heartbeat says R88
    await link.wait_ready(timeout_s=10)
    assert bench.emulator.config_ok


@pytest.mark.parametrize("x_mm", [2.0, 400.0], ids=["no other R82", "an earlier R82"])
async def test_a_move_whose_last_position_report_was_garbled_asks_where_it_is(
        bench: Bench, x_mm: float) -> None:
    """Line noise on the move's final R82: the move is not taken for a mismatch (or a lost
    reply), and the last known position is not left at a report from the middle of it,
    which the next straight z move would travel back to with the tool lowered."""
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    faults = bench.emulator.faults
    remove = bench.emulator.on_motion_end(lambda _: faults.garble_reply(R_POSITION, 1))
    try:
        position = await gantry.move_to(x_mm, 0, 0)
    finally:
        remove()
    assert position == Position(x_mm, 0.0, 0.0)
    assert link.position == Position(x_mm, 0.0, 0.0)
    assert link.stats.garbled_lines == 1


async def test_stall_raises_axis_stalled(bench: Bench) -> None:
    link = await bench.link()
    gantry = Gantry(link, LIMITS)
    bench.emulator.faults.stall_axis("x", at_mm=20.0)
    mark = len(bench.emulator.received)
    with pytest.raises(AxisStalled) as info:
        await gantry.move_to(50, 0, 0)
    assert info.value.axis == "x"
    assert info.value.code == 31
    assert _codes(bench.received_since(mark)) == ["G00"]  # the firmware retried, not the host
    assert (await gantry.position()).x_mm == pytest.approx(20.0, abs=0.2)
    assert link.state is LinkState.READY


async def test_axis_timeout_raises_firmware_timeout(bench: Bench) -> None:
    link = await bench.link(parameters={**P.GENESIS_ENCODERS, P.TIMEOUT_X + 1: 3})
    gantry = Gantry(link, LIMITS)
    bench.emulator.faults.time_out_next_move("y")
    with pytest.raises(FirmwareTimeout) as info:
        await gantry.move_to(0, 30, 0)
    assert info.value.axis == "y"
    assert (await gantry.position()).y_mm == 0.0


async def test_a_firmware_that_stops_answering_is_a_fault_until_it_answers(
    bench: Bench,
) -> None:
    link = await bench.link()
    bench.emulator.faults.stop_answering()
    with pytest.raises(FirmwareUnresponsive):
        await link.get_position()
    assert link.estop_latched  # it tried to stop the firmware before giving up
    with pytest.raises(LinkLost, match=r"stopped answering|not ready|not connected"):
        await link.get_position()  # no further command on that port
    await wait_state(link, LinkState.FAULT)
    assert link.known_axes == frozenset()
    bench.emulator.faults.resume_answering()
    await link.wait_ready(timeout_s=10)
    assert link.state is LinkState.ESTOPPED  # it comes back stopped: not homed, not moved
    await wait_for(lambda: bench.emulator.estopped)
    await link.unlock()
    await Gantry(link, LIMITS).home()
    assert link.state is LinkState.READY and link.position_known


async def test_port_loss_and_reconnect_keep_the_e_stop_and_forget_the_position(
    bench: Bench,
) -> None:
    link = await bench.link(home_at_start=())
    gantry = Gantry(link, LIMITS)
    await gantry.home()
    move = asyncio.create_task(gantry.move_to(2800, 0, 0, speed_pct=20))  # ~3 min firmware
    await wait_for(lambda: bench.emulator.physical_position_mm[0] > 1)
    bench.server.unplug()  # the board keeps running (and moving) without its USB link
    with pytest.raises(LinkLost):
        await move
    await wait_state(link, LinkState.CONNECTING)
    assert link.known_axes == frozenset()
    with pytest.raises(LinkLost):
        await link.get_position()
    with pytest.raises(LinkLost):
        link.emergency_stop()  # not delivered now; it will be on reconnect
    await wait_for(lambda: link.last_error is not None and "No such file" in str(link.last_error))
    await bench.server.replug()
    await link.wait_ready(timeout_s=10)
    assert link.state is LinkState.ESTOPPED
    await wait_for(lambda: bench.emulator.estopped)
    assert bench.emulator.physical_position_mm[0] < 2800  # E went out as the port opened
    assert link.stats.connections >= 2
    await link.unlock()
    assert link.state is LinkState.READY
    with pytest.raises(PositionUnknown):
        await gantry.move_to(10, 0, 0)


async def test_replug_with_a_board_reset(bench: Bench) -> None:
    link = await bench.link(home_at_start=())
    bench.server.unplug()
    await wait_state(link, LinkState.CONNECTING)
    await bench.server.replug(reset=True)
    await link.wait_ready(timeout_s=10)
    assert bench.emulator.config_ok
    assert bench.emulator.parameters[P.ENCODER_ENABLED_X] == 1
