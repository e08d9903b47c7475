"""The link's first act on every fresh link: the configured outputs to their safe states,
read back, before any parameter, move or homing (a blade left spinning by a dead host)."""

from __future__ import annotations

import pytest

from drivers.farmbot.link import LinkConfig, LinkState
from drivers.farmbot.pins import ValueMode

from .conftest import Bench, wait_for, wait_state

SAFE_PINS = {48: 0, 8: 0}  # the rotary motor off, the valve closed
SAFE_SERVOS = {5: 90, 6: 0, 11: 90}  # the closer stopped, the shears stowed
MOTION = ("G00", "F11", "F12", "F13", "F14", "F15", "F16")


def _first_motion(lines: list[str]) -> int:
    return next(n for n, line in enumerate(lines) if line.startswith(MOTION))


def _safe_writes_end(lines: list[str]) -> int:
    """The index just after the last safe-state write or read-back."""
    wanted = [f"F41 P{pin} V{value} M0" for pin, value in SAFE_PINS.items()]
    wanted += [f"F42 P{pin} M0" for pin in SAFE_PINS]
    wanted += [f"F61 P{pin} V{deg}" for pin, deg in SAFE_SERVOS.items()]
    found = [next(n for n, line in enumerate(lines) if line.startswith(w)) for w in wanted]
    return max(found) + 1


async def test_a_motor_left_on_is_off_before_anything_else(bench: Bench) -> None:
    await wait_for(lambda: bench.emulator.booted)
    bench.emulator.pins.write(48, 1, ValueMode.DIGITAL, "command", 0.0)  # a dead host's motor
    mark = len(bench.emulator.received)
    await bench.link(safe_pins=SAFE_PINS, safe_servos=SAFE_SERVOS)
    lines = bench.received_since(mark)
    end = _safe_writes_end(lines)
    assert end < _first_motion(lines)
    parameters = [n for n, line in enumerate(lines) if line.startswith("F22")]
    assert end <= parameters[0]  # before the parameters too
    assert bench.emulator.pins.read(48, ValueMode.DIGITAL) == 0
    assert [bench.emulator.pins.servo_angle(pin) for pin in SAFE_SERVOS] == [90, 0, 90]


async def test_after_a_usb_blip_the_outputs_are_safe_before_the_link_homes(
    bench: Bench,
) -> None:
    link = await bench.link(safe_pins=SAFE_PINS, safe_servos=SAFE_SERVOS)
    await link.write_pin(48, 1)  # a cut in progress
    bench.server.unplug()  # the board keeps running, the motor with it
    await wait_state(link, LinkState.CONNECTING)
    assert bench.emulator.pins.read(48, ValueMode.DIGITAL) == 1
    mark = len(bench.emulator.received)
    await bench.server.replug()
    await link.wait_ready(timeout_s=10)
    lines = bench.received_since(mark)
    assert _safe_writes_end(lines) < _first_motion(lines)  # off before the re-homing
    assert bench.emulator.pins.read(48, ValueMode.DIGITAL) == 0


async def test_after_a_board_reset_the_outputs_are_written_safe_again(bench: Bench) -> None:
    link = await bench.link(safe_pins=SAFE_PINS, safe_servos=SAFE_SERVOS)
    mark = len(bench.emulator.received)
    bench.emulator.reset()
    await wait_state(link, LinkState.CONFIGURING)
    await link.wait_ready(timeout_s=10)
    lines = bench.received_since(mark)
    assert _safe_writes_end(lines) < _first_motion(lines)


def test_safe_outputs_are_checked_when_configured() -> None:
    with pytest.raises(ValueError, match="safe_pins: pin 48: a digital value is 0 or 1"):
        LinkConfig("/dev/ttyACM0", safe_pins={48: 2})
    with pytest.raises(ValueError, match="the firmware writes only pins"):
        LinkConfig("/dev/ttyACM0", safe_pins={63: 0})
    with pytest.raises(ValueError, match="safe_servos: pin 7 has no servo header"):
        LinkConfig("/dev/ttyACM0", safe_servos={7: 90})
    with pytest.raises(ValueError, match="safe_servos: pin 5: 200 outside 0-180"):
        LinkConfig("/dev/ttyACM0", safe_servos={5: 200})
