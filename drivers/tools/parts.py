"""The parts: rotary pruner motor, shears on their gimbal, water nozzle.

Each part is built on the small interfaces of `outputs` and knows its safe state:
motor off; shears open, closer stopped, tilted horizontal; valve closed.

The valve can never stay open longer than `NozzleConfig.valve_max_open_s`, nor the rotary
motor run longer than `RotaryConfig.motor_max_on_s`, even when the controller hangs or
dies: on a firmware pin the firmware's own pin guard (parameters 201-223: pin, timeout s,
active state) turns it off, and the parameters from `tool_pin_guards()` belong in the
link's configuration so they are uploaded after every firmware reset; on a GPIO pin a timer
thread (not the event loop) turns it off while this process lives.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from drivers.farmbot import params as P
from drivers.farmbot.gantry import Gantry
from drivers.tools.config import NozzleConfig, OutputConfig, RotaryConfig, ShearsConfig, ToolsConfig
from drivers.tools.errors import ToolConfigError, ToolError
from drivers.tools.geometry import servo_angle_for_cut
from drivers.tools.outputs import (
    AngleServo,
    FirmwareSwitch,
    GpioSwitch,
    SpeedServo,
    Switch,
)

log = logging.getLogger(__name__)
Sleep = Callable[[float], Awaitable[None]]


def pin_guard_parameters(output: OutputConfig, guard: int, max_on_s: float) -> dict[int, int]:
    """Firmware pin guard `guard` (1-5) parameters (pin, timeout s, active state) that
    turn `output` off `max_on_s` s after it went on, at the latest; empty for a GPIO output.

    The firmware counts the seconds its once-a-second check sees the pin active, so a
    guard of T turns the output off between T - 1 and T seconds after it went on. T is
    max_on_s rounded up, plus 1: nothing that lasts at most max_on_s is cut short, and an
    output this host left on goes off within max_on_s + 2 s."""
    if output.kind != "firmware":
        return {}
    base = P.PIN_GUARD_BASES[guard - 1]
    return {
        base: output.pin,
        base + 1: math.ceil(max_on_s) + 1,
        base + 2: 1 if output.active_high else 0,
    }


def tool_pin_guards(config: ToolsConfig) -> dict[int, int]:
    """The pin guards of the tools' outputs on firmware pins: the water valve
    (NozzleConfig.valve_max_open_s) and the rotary motor (RotaryConfig.motor_max_on_s)."""
    return {
        **pin_guard_parameters(config.nozzle.valve, config.nozzle.pin_guard,
                               config.nozzle.valve_max_open_s),
        **pin_guard_parameters(config.rotary.motor, config.rotary.motor_pin_guard,
                               config.rotary.motor_max_on_s),
    }


async def ensure_parameters(gantry: Gantry, parameters: dict[int, int], what: str) -> None:
    """Write `parameters` where the firmware's differ, then read each back; ToolError
    naming `what` (the output they protect) when one does not hold."""
    for pid, value in parameters.items():
        if gantry.link.parameters.get(pid) != value:
            await gantry.link.write_param(pid, value)
    for pid, value in parameters.items():
        if (got := await gantry.link.read_param(pid)) != value:
            raise ToolError(f"pin guard parameter {pid} reads {got}, not {value}: "
                            f"the {what} would not be turned off by the firmware")


class LimitTimer:
    """Turns a GPIO switch off from a thread (not the event loop) when it stayed on longer
    than `limit_s` real seconds: the host's own backstop where no firmware guard exists."""

    def __init__(self, switch: GpioSwitch, limit_s: float) -> None:
        self.switch = switch
        self.limit_s = limit_s
        self.trips = 0  # how often it had to turn the switch off
        self._timer: threading.Timer | None = None
        self._lock = threading.Lock()

    def arm(self) -> None:
        """Start (or restart) the limit."""
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
            timer = threading.Timer(self.limit_s, self._expired)
            timer.daemon = True
            timer.name = f"{self.switch.name}-limit"
            self._timer = timer
            timer.start()

    def disarm(self) -> None:
        """Stop the limit (the switch went off in time)."""
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None

    def _expired(self) -> None:
        with self._lock:
            self._timer = None
        if self.switch.closed:
            return
        self.switch.write_now(False)
        self.trips += 1
        log.critical("%s on longer than %.1f s: turned off by its limit timer",
                     self.switch.name, self.limit_s)


class RotaryPruner:
    """The rotary pruners' motor relay (both variants draw power through the same relay)."""

    def __init__(self, motor: Switch, config: RotaryConfig) -> None:
        self.motor = motor
        self.config = config
        # a GPIO motor has no firmware pin guard: a timer thread stands in while the host runs
        self.limit = (LimitTimer(motor, config.motor_max_on_s)
                      if isinstance(motor, GpioSwitch) else None)

    @property
    def running(self) -> bool:
        """Whether the motor was last switched on."""
        return self.motor.is_on

    def firmware_parameters(self) -> dict[int, int]:
        """The motor's pin guard parameters (empty for a GPIO motor)."""
        return pin_guard_parameters(self.config.motor, self.config.motor_pin_guard,
                                    self.config.motor_max_on_s)

    async def prepare(self, gantry: Gantry | None) -> None:
        """Motor off; on a firmware pin, (re)write and check its pin guard."""
        await self.make_safe()
        guard = self.firmware_parameters()
        if guard and gantry is not None:
            await ensure_parameters(gantry, guard, self.motor.name)

    async def spin(self, on: bool) -> None:
        """Motor on (True) or off (False)."""
        if not on:
            await self.make_safe()
            return
        if self.limit is not None:
            self.limit.arm()
        try:
            await self.motor.set(True)
        except BaseException as exc:
            try:  # the failure to raise is `exc`, whatever making safe meets (an e-stop)
                await self.make_safe()
            except Exception as safe_exc:
                log.error("motor off after %r failed: %s", exc, safe_exc)
            raise

    async def spinning(self) -> bool:
        """Whether the motor is on now: a firmware pin is read back (its pin guard, an
        e-stop or a reset may have switched it off behind this host's back), a GPIO relay
        is as last switched (its limit timer switches it through this object)."""
        if isinstance(self.motor, FirmwareSwitch):
            value = await self.motor.gantry.read_pin(self.motor.pin)
            return value == (1 if self.motor.active_high else 0)
        return self.motor.is_on

    async def make_safe(self) -> None:
        """Motor off."""
        if self.limit is not None:
            self.limit.disarm()
        await self.motor.set(False)

    def force_safe_now(self) -> None:
        """Turn a GPIO motor off synchronously (a firmware motor relies on e-stop / guard)."""
        if self.limit is not None:
            self.limit.disarm()
        self.motor.force_safe_now()


class Shears:
    """The pruning shears: tilt servo, cut-angle servo and continuous closing servo.

    `stowed` is True only once the tilt servo was commanded to its stowed (horizontal)
    angle and the closer is stopped; until then (e.g. at start, or after an e-stop detached
    the servos) the shears count as possibly vertical and x/y travel is refused.
    """

    def __init__(self, tilt: AngleServo, angle: AngleServo, closer: SpeedServo,
                 config: ShearsConfig, *, sleep: Sleep = asyncio.sleep) -> None:
        self.tilt = tilt
        self.angle = angle
        self.closer = closer
        self.config = config
        self.sleep = sleep  # how the waits are made (the ToolKit's wakes up on an e-stop)

    @property
    def stowed(self) -> bool:
        """Tilted horizontal and not closing."""
        tilt = self.tilt.angle_deg
        return (tilt is not None and math.isclose(tilt, self.config.tilt_stowed_deg)
                and self.closer.speed == 0)

    async def orient(self, cut_angle_deg: float) -> float:
        """Turn the blades' line to `cut_angle_deg` (0-180 in the x-y plane); the servo's deg."""
        servo_deg = servo_angle_for_cut(cut_angle_deg, self.config.angle_zero_deg,
                                        self.config.angle_scale)
        await self.angle.set_angle(servo_deg)
        await self.sleep(self.config.settle_s)
        return servo_deg

    async def tilt_to_cut(self) -> None:
        """Swing the shears vertical."""
        await self.tilt.set_angle(self.config.tilt_cutting_deg)
        await self.sleep(self.config.settle_s)

    async def close_and_reopen(self) -> tuple[float, float]:
        """Wind the cable for close_s, unwind for reopen_s, stop; (close_s, reopen_s)."""
        try:
            await self.closer.set_speed(self.config.close_speed)
            await self.sleep(self.config.close_s)
            await self.closer.set_speed(-self.config.close_speed)
            await self.sleep(self.config.reopen_s)
        finally:
            await self.closer.stop()
        return self.config.close_s, self.config.reopen_s

    async def stow(self) -> None:
        """Closer stopped, tilt horizontal, cut angle at its stowed angle."""
        await self.closer.stop()
        await self.tilt.set_angle(self.config.tilt_stowed_deg)
        await self.angle.set_angle(self.config.angle_stowed_deg)


@dataclass(frozen=True)
class Dose:
    """Water given: `dose_ml` through a valve open for `open_s`."""

    dose_ml: float
    open_s: float


class Nozzle:
    """The water valve with its flow calibration and its open-time limit."""

    def __init__(self, valve: Switch, config: NozzleConfig, *,
                 sleep: Sleep = asyncio.sleep, time_scale: float = 1.0) -> None:
        self.valve = valve
        self.config = config
        self.sleep = sleep
        self.time_scale = time_scale  # machine seconds per real second of `sleep`
        self.limit = (LimitTimer(valve, config.valve_max_open_s)
                      if isinstance(valve, GpioSwitch) else None)

    @property
    def guard_trips(self) -> int:
        """How often the GPIO limit timer had to close the valve."""
        return self.limit.trips if self.limit is not None else 0

    @property
    def is_open(self) -> bool:
        """Whether the valve was last opened (and not closed since)."""
        return self.valve.is_on

    def firmware_parameters(self) -> dict[int, int]:
        """The pin guard parameters for this valve (see pin_guard_parameters)."""
        return pin_guard_parameters(self.config.valve, self.config.pin_guard,
                                    self.config.valve_max_open_s)

    async def prepare(self, gantry: Gantry | None) -> None:
        """Close the valve; on a firmware pin, (re)write and check the pin guard parameters."""
        await self.close()
        guard = self.firmware_parameters()
        if guard and gantry is not None:
            await ensure_parameters(gantry, guard, self.valve.name)

    def open_time_s(self, dose_ml: float) -> float:
        """Seconds the valve stays open for `dose_ml`; ToolConfigError beyond the limit."""
        if not (math.isfinite(dose_ml) and dose_ml > 0):
            raise ToolConfigError(f"dose {dose_ml!r} mL must be a positive number")
        open_s = dose_ml / self.config.flow_ml_per_s
        if open_s > self.config.valve_max_open_s:
            raise ToolConfigError(
                f"dose {dose_ml:g} mL needs the valve open {open_s:.1f} s at "
                f"{self.config.flow_ml_per_s:.1f} mL/s, more than valve_max_open_s "
                f"{self.config.valve_max_open_s:g} s"
            )
        return open_s

    async def open(self) -> None:
        """Open the valve (a GPIO valve gets its limit timer first)."""
        if self.limit is not None:
            self.limit.arm()
        try:
            await self.valve.set(True)
        except BaseException as exc:
            try:  # the failure to raise is `exc`, whatever closing meets (an e-stop)
                await self.close()
            except Exception as close_exc:
                log.error("closing the valve after %r failed: %s", exc, close_exc)
            raise

    async def close(self) -> None:
        """Close the valve and disarm the timer."""
        if self.limit is not None:
            self.limit.disarm()
        await self.valve.set(False)

    async def dose(self, dose_ml: float) -> Dose:
        """Give `dose_ml` mL: open for dose / flow seconds, then close (also on an error or
        an e-stop, which ends the wait at once).

        Timed by this host with an on and an off write, never by one long firmware command
        (the firmware would not read an `E` during an `F44`); the firmware's pin guard (or,
        on GPIO, a timer thread) closes the valve if this host dies meanwhile. The wait
        counts from when the on-write was sent: the off-write reaches the valve about as
        late as the on-write did (on a GPIO pin, from when it changed). Only where one
        `F44` leaves the firmware deaf for no longer than the link allows in real time (an
        emulator whose clock runs many times faster than real time, where host waits would
        be stretched as much) is the dose one firmware-timed pulse.
        """
        open_s = self.open_time_s(dose_ml)
        if isinstance(self.valve, FirmwareSwitch) and self.valve.can_pulse(open_s):
            try:  # an emulator at a high time scale: host waits would be stretched by it
                await self.valve.pulse(open_s)
            finally:
                await asyncio.shield(self.close())
            return Dose(dose_ml, open_s)
        loop = asyncio.get_running_loop()
        sent = loop.time()
        await self.open()
        # over the link the off-write reaches the valve about as late as the on-write did;
        # a GPIO pin has changed by the time open() returns, so its wait counts from then
        spent_s = ((loop.time() - sent) * self.time_scale
                   if isinstance(self.valve, FirmwareSwitch) else 0.0)
        try:
            await self.sleep(max(open_s - spent_s, 0.0))
        finally:
            await asyncio.shield(self.close())
        return Dose(dose_ml, open_s)

    async def make_safe(self) -> None:
        """Valve closed."""
        await self.close()

    def force_safe_now(self) -> None:
        """Close a GPIO valve synchronously (a firmware valve relies on e-stop / pin guard)."""
        if self.limit is not None:
            self.limit.disarm()
        self.valve.force_safe_now()
