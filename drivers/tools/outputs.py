"""One small interface per kind of signal, each on a Pi GPIO pin or a FarmBot board pin.

About 400 lines: four kinds of signal, each with its GPIO and its firmware side, which
only make sense read together.

- `Switch`: on / off (a relay: the rotary motor, the water valve);
- `AngleServo`: a positional servo, degrees 0-180 (shears tilt and cut angle);
- `SpeedServo`: a continuous-rotation servo, speed -1..1, 0 / stop (the shears' closer);
- `AnalogInput`: a raw 10-bit reading, 0-1023 (the depth sensor).

GPIO parts use gpiozero (`OutputDevice`, `AngularServo`, `Servo`, `MCP3008`) with the pin
factory given at construction; firmware parts use the gantry (`F41`, `F61`, `F42 M1`), and
are therefore async. Every part knows its last commanded state, and has:

- `prepare()`: put the pin in its mode and its safe state (call once, after the link is up
  and after every firmware reset);
- `force_safe_now()`: the synchronous best effort used by an e-stop or at process exit. A
  GPIO part goes safe at once; a firmware part cannot be written without the event loop,
  and relies on the firmware's e-stop (every written pin to 0, servos detached);
- `close()`: release the pin (GPIO); closing twice is harmless, use after close raises
  DeviceClosed.

Example::

    factory = make_pin_factory("mock")
    valve = build_switch("valve", GpioOutput(pin=17), gantry=None, pin_factory=factory)
    await valve.set(True)
"""

from __future__ import annotations

import abc
import logging
import os
from importlib.metadata import entry_points
from typing import Any

from drivers.farmbot.gantry import Gantry
from drivers.farmbot.pins import PinMode
from drivers.tools.config import (
    AnalogInputConfig,
    FirmwareAnalogInput,
    FirmwareOutput,
    FirmwareServo,
    GpioOutput,
    GpioServo,
    Mcp3008Input,
    OutputConfig,
    ServoConfig,
)
from drivers.tools.errors import DeviceClosed, ToolConfigError

log = logging.getLogger(__name__)
ANALOG_MAX = 1023
SERVO_STOP_DEG = 90  # a continuous servo on a firmware header stands still here


def make_pin_factory(name: str | None = None) -> Any:
    """The gpiozero pin factory called `name`: "mock" (MockFactory with PWM pins), "lgpio",
    "rpigpio", "pigpio" or "native". None takes $GPIOZERO_PIN_FACTORY, and with that unset
    returns None (gpiozero then picks its default on first use)."""
    name = name or os.environ.get("GPIOZERO_PIN_FACTORY") or None
    if name is None:
        return None
    if name == "mock":
        from gpiozero.pins.mock import MockFactory, MockPWMPin

        return MockFactory(pin_class=MockPWMPin)
    found = [ep for ep in entry_points(group="gpiozero_pin_factories") if ep.name == name]
    if not found:
        known = sorted(ep.name for ep in entry_points(group="gpiozero_pin_factories"))
        raise ToolConfigError(f"unknown gpiozero pin factory {name!r} (known: {known})")
    try:
        return found[0].load()()
    except Exception as exc:  # a missing library or not on a Pi
        raise ToolConfigError(f"gpiozero pin factory {name!r} cannot start: {exc}") from exc


class _Part:
    """What every part has: a name, prepare / force_safe_now / close."""

    def __init__(self, name: str, where: str) -> None:
        self.name = name
        self.where = where  # e.g. "gpio 17", "firmware pin 8"
        self._closed = False
        self.device: Any = None  # the gpiozero device of a Pi part, closed with the part

    @property
    def closed(self) -> bool:
        """Whether close() was called."""
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise DeviceClosed(f"{self.name} ({self.where}) is closed")

    async def prepare(self) -> None:
        """Set the pin's mode and its safe state (a plain input has none to set)."""
        self._check_open()

    def force_safe_now(self) -> bool:
        """Go safe synchronously if this part can; True when it did."""
        return False

    def close(self) -> None:
        """Go safe, release the pin and its gpiozero device (idempotent)."""
        if self._closed:
            return
        self.force_safe_now()
        if self.device is not None:
            self.device.close()
        self._closed = True

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.where})"


# -- switches --------------------------------------------------------------------------------


class Switch(_Part, abc.ABC):
    """An on / off output. `is_on` is the last commanded state."""

    is_on: bool = False

    async def set(self, on: bool) -> None:
        """Switch on (True) or off (False)."""
        self._check_open()
        await self._write(on)
        self.is_on = on

    async def prepare(self) -> None:
        await self.set(False)

    @abc.abstractmethod
    async def _write(self, on: bool) -> None: ...


class GpioSwitch(Switch):
    """A relay on a Pi GPIO pin (gpiozero OutputDevice, off at construction).

    close() drives it off, then gpiozero releases the pin as an input: an active-low relay
    board needs its own pull-up (most have one) to stay off after that.
    """

    def __init__(self, name: str, config: GpioOutput, pin_factory: Any) -> None:
        from gpiozero import OutputDevice

        super().__init__(name, f"gpio {config.pin}")
        self.device = OutputDevice(config.pin, active_high=config.active_high,
                                   initial_value=False, pin_factory=pin_factory)

    async def _write(self, on: bool) -> None:
        self.write_now(on)

    def write_now(self, on: bool) -> None:
        """Switch synchronously (also from another thread: the valve's timer uses it)."""
        self._check_open()
        if on:
            self.device.on()
        else:
            self.device.off()
        self.is_on = on

    def force_safe_now(self) -> bool:
        if self._closed:
            return True
        self.device.off()
        self.is_on = False
        return True



class FirmwareSwitch(Switch):
    """An output of the FarmBot board: F43 OUTPUT once, then F41 M0 writes."""

    def __init__(self, name: str, config: FirmwareOutput, gantry: Gantry) -> None:
        super().__init__(name, f"firmware pin {config.pin}")
        self.pin = config.pin
        self.active_high = config.active_high
        self.gantry = gantry

    async def prepare(self) -> None:
        self._check_open()
        await self.gantry.set_pin_mode(self.pin, PinMode.OUTPUT)
        await super().prepare()

    async def _write(self, on: bool) -> None:
        await self.gantry.write_pin(self.pin, 1 if on == self.active_high else 0)

    def can_pulse(self, on_s: float) -> bool:
        """Whether the firmware may time `on_s` itself (one F44): only when it is deaf to E
        meanwhile for no longer than the link allows (never on a board for a whole dose;
        on an emulator whose clock runs fast, a dose is a few milliseconds of real time)."""
        return round(on_s * 1000) <= self.gantry.link.max_pulse_ms

    async def pulse(self, on_s: float) -> None:
        """On for `on_s` firmware seconds, then off, timed by the firmware itself (F44): the
        output goes off on time even if the host stalls. Only within can_pulse()."""
        self._check_open()
        on, off = (1, 0) if self.active_high else (0, 1)
        self.is_on = True
        try:
            await self.gantry.link.pulse_pin(self.pin, on, off, round(on_s * 1000))
        finally:
            self.is_on = False



# -- servos ----------------------------------------------------------------------------------


class AngleServo(_Part, abc.ABC):
    """A positional servo; `angle_deg` is the last commanded angle (None: never set)."""

    angle_deg: float | None = None

    async def set_angle(self, angle_deg: float) -> None:
        """Turn to `angle_deg`, 0-180."""
        self._check_open()
        if not 0 <= angle_deg <= 180:
            raise ToolConfigError(f"{self.name}: angle {angle_deg} outside 0-180 degrees")
        await self._write(float(angle_deg))
        self.angle_deg = float(angle_deg)

    @abc.abstractmethod
    async def _write(self, angle_deg: float) -> None: ...


class GpioAngleServo(AngleServo):
    """gpiozero AngularServo over 0-180 degrees; no pulses until the first set_angle()."""

    def __init__(self, name: str, config: GpioServo, pin_factory: Any) -> None:
        from gpiozero import AngularServo

        super().__init__(name, f"gpio {config.pin}")
        self.device = AngularServo(
            config.pin, initial_angle=None, min_angle=0, max_angle=180,
            min_pulse_width=config.min_pulse_ms / 1000, max_pulse_width=config.max_pulse_ms / 1000,
            frame_width=config.frame_ms / 1000, pin_factory=pin_factory,
        )

    async def _write(self, angle_deg: float) -> None:
        self.device.angle = angle_deg



class FirmwareAngleServo(AngleServo):
    """A servo on a FarmBot servo header: F61 P<pin> V<whole degrees>."""

    def __init__(self, name: str, config: FirmwareServo, gantry: Gantry) -> None:
        super().__init__(name, f"firmware servo {config.pin}")
        self.pin = config.pin
        self.gantry = gantry

    async def _write(self, angle_deg: float) -> None:
        await self.gantry.set_servo(self.pin, round(angle_deg))


class SpeedServo(_Part, abc.ABC):
    """A continuous-rotation servo: speed -1..1, 0 stopped. `speed` is the last commanded."""

    speed: float = 0.0

    async def set_speed(self, speed: float) -> None:
        """Turn at `speed` (-1..1; the sign is the direction); 0 stops."""
        self._check_open()
        if not -1 <= speed <= 1:
            raise ToolConfigError(f"{self.name}: speed {speed} outside -1..1")
        await self._write(float(speed))
        self.speed = float(speed)

    async def stop(self) -> None:
        """Stop turning."""
        await self.set_speed(0.0)

    async def prepare(self) -> None:
        await self.stop()

    @abc.abstractmethod
    async def _write(self, speed: float) -> None: ...


class GpioSpeedServo(SpeedServo):
    """gpiozero Servo; speed 0 sends no pulses at all (a detached servo does not creep)."""

    def __init__(self, name: str, config: GpioServo, pin_factory: Any) -> None:
        from gpiozero import Servo

        super().__init__(name, f"gpio {config.pin}")
        self.device = Servo(
            config.pin, initial_value=None,
            min_pulse_width=config.min_pulse_ms / 1000, max_pulse_width=config.max_pulse_ms / 1000,
            frame_width=config.frame_ms / 1000, pin_factory=pin_factory,
        )

    async def _write(self, speed: float) -> None:
        self.device.value = None if speed == 0 else speed

    def force_safe_now(self) -> bool:
        if not self._closed:
            self.device.value = None
            self.speed = 0.0
        return True



class FirmwareSpeedServo(SpeedServo):
    """A continuous servo on a FarmBot servo header: F61 at 90 + 90 * speed degrees (90 stops)."""

    def __init__(self, name: str, config: FirmwareServo, gantry: Gantry) -> None:
        super().__init__(name, f"firmware servo {config.pin}")
        self.pin = config.pin
        self.gantry = gantry

    async def _write(self, speed: float) -> None:
        await self.gantry.set_servo(self.pin, round(SERVO_STOP_DEG + 90 * speed))


# -- analog input ----------------------------------------------------------------------------


class AnalogInput(_Part, abc.ABC):
    """A 10-bit analog reading, 0-1023."""

    async def read_raw(self) -> int:
        """One reading, 0-1023."""
        self._check_open()
        return await self._read()

    @abc.abstractmethod
    async def _read(self) -> int: ...


class FirmwareAnalogIn(AnalogInput):
    """An analog pin of the FarmBot board: F42 P<pin> M1."""

    def __init__(self, name: str, config: FirmwareAnalogInput, gantry: Gantry) -> None:
        super().__init__(name, f"firmware analog pin {config.pin}")
        self.pin = config.pin
        self.gantry = gantry

    async def prepare(self) -> None:
        await self.gantry.set_pin_mode(self.pin, PinMode.INPUT)

    async def _read(self) -> int:
        return await self.gantry.read_pin(self.pin, analog=True)


class Mcp3008AnalogIn(AnalogInput):
    """A channel of an MCP3008 on the Pi's SPI bus (hardware SPI, or software on four pins)."""

    def __init__(self, name: str, config: Mcp3008Input, pin_factory: Any) -> None:
        from gpiozero import MCP3008

        super().__init__(name, f"mcp3008 channel {config.channel}")
        spi: dict[str, Any] = {"port": config.spi_port, "device": config.spi_device}
        if config.clock_pin is not None:
            spi = {"clock_pin": config.clock_pin, "mosi_pin": config.mosi_pin,
                   "miso_pin": config.miso_pin, "select_pin": config.select_pin}
        self.device = MCP3008(channel=config.channel, pin_factory=pin_factory, **spi)

    async def _read(self) -> int:
        return int(self.device.raw_value)



# -- builders --------------------------------------------------------------------------------


def _need_gantry(name: str, gantry: Gantry | None) -> Gantry:
    if gantry is None:
        raise ToolConfigError(f"{name} is on a firmware pin but no gantry (FarmBot link) is given")
    return gantry


def build_switch(name: str, config: OutputConfig, *, gantry: Gantry | None,
                 pin_factory: Any) -> Switch:
    """The Switch for `config` (GPIO or firmware)."""
    if isinstance(config, GpioOutput):
        return GpioSwitch(name, config, pin_factory)
    return FirmwareSwitch(name, config, _need_gantry(name, gantry))


def build_angle_servo(name: str, config: ServoConfig, *, gantry: Gantry | None,
                      pin_factory: Any) -> AngleServo:
    """The AngleServo for `config` (GPIO or firmware)."""
    if isinstance(config, GpioServo):
        return GpioAngleServo(name, config, pin_factory)
    return FirmwareAngleServo(name, config, _need_gantry(name, gantry))


def build_speed_servo(name: str, config: ServoConfig, *, gantry: Gantry | None,
                      pin_factory: Any) -> SpeedServo:
    """The SpeedServo for `config` (GPIO or firmware)."""
    if isinstance(config, GpioServo):
        return GpioSpeedServo(name, config, pin_factory)
    return FirmwareSpeedServo(name, config, _need_gantry(name, gantry))


def build_analog_input(name: str, config: AnalogInputConfig, *, gantry: Gantry | None,
                       pin_factory: Any) -> AnalogInput:
    """The AnalogInput for `config` (a board analog pin or an MCP3008 channel)."""
    if isinstance(config, Mcp3008Input):
        return Mcp3008AnalogIn(name, config, pin_factory)
    return FirmwareAnalogIn(name, config, _need_gantry(name, gantry))
