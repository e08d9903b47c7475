"""The emulated board's pins, and the hooks through which a digital twin wires things to them.

An Arduino Mega / Farmduino has pins 0-69; 54-69 are the analog inputs A0-A15. What the
firmware writes (`F41`, `F44`, e-stop, pin guard, reset) is reported to write hooks; what it
reads (`F42`) comes from an input source attached to the pin, given in volts (0-5 V), or
from the pin's own state:

- an OUTPUT (or any written) pin reads back what was written;
- an INPUT_PULLUP pin with nothing attached reads 1 (5 V), an INPUT pin reads 0;
- digital reads see 1 at or above 2.5 V; analog reads give round(volts / 5 * 1023).

Example (a water valve on pin 8 and a depth sensor on A0)::

    bank.on_write(8, lambda event: valve.set_open(event.value == 1))
    bank.attach_input(54, lambda: sensor.output_volts())

Hooks run in the emulator's event loop thread; an exception in a hook is logged and does
not stop the emulator.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger(__name__)

PIN_COUNT = 70
ANALOG_FIRST_PIN = 54
SERVO_PINS: tuple[int, ...] = (4, 5, 6, 11)
TOOL_VERIFICATION_PIN = 63
SUPPLY_VOLTS = 5.0
ANALOG_MAX = 1023
PWM_MAX = 255


class PinMode(enum.IntEnum):
    """`F43 M<mode>`."""

    INPUT = 0
    OUTPUT = 1
    INPUT_PULLUP = 2


class ValueMode(enum.IntEnum):
    """`M` of F41 / F42: digital (0/1) or analog (PWM 0-255 written, 0-1023 read)."""

    DIGITAL = 0
    ANALOG = 1


@dataclass(frozen=True)
class PinWrite:
    """A value driven onto `pin`: `value` (0/1 digital, 0-255 PWM) in `mode`.

    `cause` is "command" (F41, F44), "emergency_stop", "pin_guard" or "reset";
    `firmware_time_s` is the emulator's firmware clock at the write.
    """

    pin: int
    value: int
    mode: ValueMode
    cause: str
    firmware_time_s: float


@dataclass(frozen=True)
class ServoMove:
    """Servo on `pin` set to `angle_deg` (0-180), or detached when `angle_deg` is None."""

    pin: int
    angle_deg: int | None
    firmware_time_s: float


WriteHook = Callable[[PinWrite], None]
ServoHook = Callable[[ServoMove], None]
VoltsSource = Callable[[], float]


@dataclass
class _Pin:
    mode: PinMode = PinMode.INPUT
    value: int = 0
    value_mode: ValueMode = ValueMode.DIGITAL
    written: bool = False


class PinBank:
    """The pins of one emulated board, with write hooks, servo hooks and input sources.

    The hook methods and the state readers are for the twin and for tests; the methods
    under "firmware side" are what the emulator calls when it runs a command.
    """

    def __init__(self) -> None:
        self._pins = [_Pin() for _ in range(PIN_COUNT)]
        self._write_hooks: dict[int | None, list[WriteHook]] = {}
        self._servo_hooks: dict[int | None, list[ServoHook]] = {}
        self._sources: dict[int, VoltsSource] = {}
        self._servos: dict[int, int] = {}

    # -- hooks -------------------------------------------------------------------------------

    def on_write(self, pin: int | None, hook: WriteHook) -> Callable[[], None]:
        """Call `hook(PinWrite)` whenever `pin` (every pin when None) is written.

        Returns a function that removes the hook.
        """
        if pin is not None:
            check_pin(pin)
        self._write_hooks.setdefault(pin, []).append(hook)
        return lambda: self._write_hooks[pin].remove(hook)

    def on_servo(self, pin: int | None, hook: ServoHook) -> Callable[[], None]:
        """Call `hook(ServoMove)` when the servo on `pin` (any when None) moves or detaches."""
        if pin is not None and pin not in SERVO_PINS:
            raise ValueError(f"pin {pin} has no servo header (servo pins: {SERVO_PINS})")
        self._servo_hooks.setdefault(pin, []).append(hook)
        return lambda: self._servo_hooks[pin].remove(hook)

    def attach_input(self, pin: int, volts: VoltsSource) -> Callable[[], None]:
        """Wire a source to `pin`: `volts()` gives its voltage (0-5 V) at each read.

        Returns a function that disconnects it (the pin then floats again).
        """
        check_pin(pin)
        self._sources[pin] = volts

        def detach() -> None:
            if self._sources.get(pin) is volts:
                del self._sources[pin]

        return detach

    def detach_input(self, pin: int) -> None:
        """Disconnect whatever source is wired to `pin` (it floats again)."""
        self._sources.pop(check_pin(pin), None)

    def set_input_volts(self, pin: int, volts: float) -> Callable[[], None]:
        """Wire a constant `volts` to `pin`; returns the function that disconnects it."""
        return self.attach_input(pin, lambda: volts)

    # -- state -------------------------------------------------------------------------------

    def mode(self, pin: int) -> PinMode:
        """The pin's mode (F43)."""
        return self._pins[check_pin(pin)].mode

    def value(self, pin: int) -> int:
        """The value last written to `pin` (0 when never written)."""
        return self._pins[check_pin(pin)].value

    def written_pins(self) -> list[int]:
        """Pins written since boot or the last e-stop, in pin order."""
        return [n for n, p in enumerate(self._pins) if p.written]

    def servo_angle(self, pin: int) -> int | None:
        """The servo angle on `pin` in degrees, None if detached."""
        return self._servos.get(pin)

    # -- firmware side -----------------------------------------------------------------------

    def set_mode(self, pin: int, mode: PinMode) -> None:
        """F43."""
        self._pins[check_pin(pin)].mode = mode

    def write(self, pin: int, value: int, mode: ValueMode, cause: str, now_s: float) -> int:
        """Drive `pin` (F41 semantics); returns the value actually written."""
        state = self._pins[check_pin(pin)]
        if mode == ValueMode.DIGITAL:
            value = 1 if value else 0
        else:
            value = min(max(int(value), 0), PWM_MAX)
        state.value, state.value_mode, state.written = value, mode, True
        self._notify_write(PinWrite(pin, value, mode, cause, now_s))
        return value

    def read(self, pin: int, mode: ValueMode) -> int:
        """F42: the digital (0/1) or analog (0-1023) reading of `pin`."""
        volts = self.volts(pin)
        if mode == ValueMode.DIGITAL:
            return 1 if volts >= SUPPLY_VOLTS / 2 else 0
        return min(max(round(volts / SUPPLY_VOLTS * ANALOG_MAX), 0), ANALOG_MAX)

    def volts(self, pin: int) -> float:
        """The pin's voltage as the firmware would measure it."""
        state = self._pins[check_pin(pin)]
        source = self._sources.get(pin)
        if source is not None:
            try:
                return float(source())
            except Exception:
                log.exception("input source of pin %d failed; reading 0 V", pin)
                return 0.0
        if state.written:
            if state.value_mode == ValueMode.DIGITAL:
                return SUPPLY_VOLTS if state.value else 0.0
            return state.value / PWM_MAX * SUPPLY_VOLTS
        if state.mode == PinMode.INPUT_PULLUP:
            return SUPPLY_VOLTS
        return 0.0

    def set_servo(self, pin: int, angle_deg: int, now_s: float) -> bool:
        """F61: set the servo on `pin`; False (nothing done) if the pin has no servo header."""
        if pin not in SERVO_PINS:
            return False
        angle_deg = min(max(int(angle_deg), 0), 180)
        self._servos[pin] = angle_deg
        self._notify_servo(ServoMove(pin, angle_deg, now_s))
        return True

    def emergency_stop(self, now_s: float) -> list[tuple[int, ValueMode]]:
        """Set every written pin to 0 and detach the servos; returns the pins set to 0 with
        the mode they were written in, digital ones first (the order the firmware resets
        them in)."""
        reset = sorted(((n, p.value_mode) for n, p in enumerate(self._pins) if p.written),
                       key=lambda item: (item[1], item[0]))
        for pin, mode in reset:
            state = self._pins[pin]
            state.value, state.written = 0, False
            self._notify_write(PinWrite(pin, 0, mode, "emergency_stop", now_s))
        self._detach_servos(now_s)
        return reset

    def power_on_reset(self, now_s: float) -> None:
        """A reset: every pin back to INPUT and 0 (hooks told about pins that were not 0)."""
        for pin, state in enumerate(self._pins):
            was_driven = state.written and state.value != 0
            mode = state.value_mode
            self._pins[pin] = _Pin()
            if was_driven:
                self._notify_write(PinWrite(pin, 0, mode, "reset", now_s))
        self._detach_servos(now_s)

    def _detach_servos(self, now_s: float) -> None:
        for pin in sorted(self._servos):
            del self._servos[pin]
            self._notify_servo(ServoMove(pin, None, now_s))

    def _notify_write(self, event: PinWrite) -> None:
        for hook in (*self._write_hooks.get(event.pin, ()), *self._write_hooks.get(None, ())):
            try:
                hook(event)
            except Exception:
                log.exception("write hook of pin %d failed", event.pin)

    def _notify_servo(self, event: ServoMove) -> None:
        for hook in (*self._servo_hooks.get(event.pin, ()), *self._servo_hooks.get(None, ())):
            try:
                hook(event)
            except Exception:
                log.exception("servo hook of pin %d failed", event.pin)


def check_pin(pin: int) -> int:
    """`pin` if it exists on the board (0-69), else ValueError."""
    if not 0 <= pin < PIN_COUNT:
        raise ValueError(f"no pin {pin} on the board (pins 0-{PIN_COUNT - 1})")
    return pin
