"""A behavioural emulator of the FarmBot Arduino / Farmduino firmware 6.6.x (6.6.23).

This module is long on purpose: it is one firmware's protocol, whose parts (the main loop,
the command processor, the movement loop and the handlers) share one state, as they do on
the board. Fault injection lives in `faults`, the pins in `pins`, the speed profile in
`motion`.

It is the other side of the wire: bytes from the host go in through `feed()`, the
firmware's lines come out through the writer given to `connect_output()`. It knows nothing
of the transport; `pty_server` serves it on a pseudo-terminal. It runs as tasks of the
asyncio event loop it is started in (`await emulator.start()`).

What it reproduces, as the firmware's source (FarmBot/farmbot-arduino-firmware, `src/`)
does it, byte for byte where the source or the transcript of the real firmware gives it:

- The main loop: input is read a byte at a time between commands only; `E` or `e`
  anywhere e-stops (and never reaches the line, nor its echo); a line runs on LF (or cut
  at 99 characters). While a command runs, input waits in the 64-byte UART buffer and is
  thrown away when the command ends ("clean serial buffer"), so an `E` sent during `F44`,
  `F41`, `F42`, a parameter write or the pauses of homing is lost. Only the movement loop
  reads the input while a command runs: there `E`/`e` stop at once (`R87 Q<q>`) and `@`
  aborts (`R86 Q<q>`); every other byte is dropped. `@` outside a move is a character of
  the next line.
- The command processor: echo `R08 *<line>*`; e-stopped, anything but F09, F20-F22 and
  F81-F83 gets `R87 Q<q>`; before `F22 P2 V1` a move (G00, G01, F11-F16) gets `R88 Q<q>`;
  a garbage line `R09 Q0`, an unknown code `R09 Q<q>`, a code without a handler (F31,
  F32, G01) `R09 Q<q>`, `R99 handler == NULL` and an empty line; those early answers
  leave the command's Q in force (the next heartbeat prints it). Otherwise `R01`, the
  handler, up to parameter 5 attempts for a failing move (`R07` before each retry; a
  timeout is not retried), `R02` or `R03 V<error>`.
- After an e-stop, the next pass of the main loop sets every pin a command wrote back to
  0 (`R99 resetting digital pin<n>`, `R41 P<n> V0 Q0`) and detaches the servos: during a
  move that is after the move's `R03`.
- Reports: the idle report when 5 s passed since the last byte read between commands
  (`R00` or `R87`, `R82`, `R84`, `R85`, `R81`, `R88` while not configured), so it comes at
  once after a command that ran longer; the pin report (parameters 198 / 199) every 0.5 s
  between commands and in the movement loop's report cycle, `R61 P<pin> V<0-1023>`
  without a tag; the pin guard checked once a second between commands (a tripped guard
  prints `R41 P<pin> V<value> Q0`).
- Moves timed by the firmware's speed profile (`motion`), with `R05`, `R04` and `R82`
  reports while moving, clamping (stop at home / at max, axis lengths, R15-R17), axis
  timeouts (`R71`-`R73` without a tag, then `R99 timeout X axis`). G28 goes to 0 by
  coordinates, Z first.
- Homing as F11-F13 do it: to 0 by coordinates, then rounds of "move 10 mm away, home"
  until three rounds in a row end within the allowed displacement (`R99 homing displaced
  X <steps> / <mm> Y ... Z ...`; X and Y wait 0.5 s after a bad round). Home is found
  through the encoders or the end stops; with neither, each homing move runs into the axis
  timeout and X and Y home for ever, while Z gives up after three rounds with `R03 V2`
  (observed on 6.6.23). `R11`-`R13` follow each homing move that found home.
- `F84` prints `R99 Will zero X` (axes joined, a bare ` Q<q>` for none) and the zero takes
  effect at the next idle report, which stores the position: `F82` before it shows the
  old position, and a move before it starts from the old origin (the zero is lost).
- `F81` prints `home`, `R81`, and `R41` for pins 8, 9, 10 and 13. Unknown parameter ids in
  `F21` / `F22` print `R99 Error: invalid parameter id` and end `R02`. `F41` / `F44` write
  only pins 1-52 in mode 0 or 1 (anything else is silently ignored, `R02`); `F43` takes
  any mode (above 2 it is OUTPUT).
- Parameters (F20-F22, kept over a reset only with USE_EEPROM = 1), `R83`, servos on
  pins 4, 5, 6 and 11, a physical carriage per axis (hard stops at 0 and the axis length,
  jams on demand), so a reset loses the position and homing finds the real home again.
- `reset_on_open`: the Mega's DTR auto-reset, a reboot every time the host opens the port
  (`host_opened()`, which `pty_server` calls).

Inferences (the source does not give them): clamp reports read `R15 X<mm>`; the Z2 speed
parameters apply to Z moves going up; a still X or Y axis reports `R05 4` once and a
still Z nothing (as in the transcript); R04 / R82 come every 0.42 firmware s (the firmware
counts loop passes); a stall is noticed after missed-steps-max + 1 steps past the obstacle
(no decay); `@` ends with error 5; input during boot is lost.

Time: firmware durations (a move's profile, the 5 s report, timeouts, pauses) pass
`time_scale` times faster than real time, so tests run moves in milliseconds.
Coordinates: firmware coordinates in mm; z is 0 at the top (home) and negative below.
Threads: every method must be called in the emulator's event loop (see
`pty_server.EmulatorThread.call` for use from another thread); hooks run in that loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import re
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from drivers.farmbot import params as P
from drivers.farmbot.codec import (
    MAX_INPUT_CHARS,
    R_ABORTED,
    R_BUSY,
    R_DEBUG,
    R_DONE,
    R_ECHO,
    R_ENCODERS_MM,
    R_ENCODERS_RAW,
    R_END_STOPS,
    R_ERROR,
    R_ESTOPPED,
    R_IDLE,
    R_INVALID,
    R_NOT_CONFIGURED,
    R_PARAM,
    R_PARAM_CALIBRATED,
    R_PARAMS_DONE,
    R_PIN,
    R_PIN_REPORT,
    R_POSITION,
    R_RETRY,
    R_STARTED,
    R_VERSION,
    Report,
)
from drivers.farmbot.errors import (
    AXES,
    ERROR_ABORT,
    ERROR_EMERGENCY_STOP,
    ERROR_NONE,
    ERROR_STALL_X,
    ERROR_TIMEOUT,
)
from drivers.farmbot.faults import Faults, garble
from drivers.farmbot.motion import MOVE_START_S, AxisProfile, axis_profile
from drivers.farmbot.pins import (
    TOOL_VERIFICATION_PIN,
    PinBank,
    PinMode,
    ValueMode,
)

log = logging.getLogger(__name__)

DEFAULT_VERSION = "6.6.23.R.genesisK12-47732ea0"
HEARTBEAT_S = 5.0  # idle report period, firmware s
PIN_REPORT_S = 0.5  # periodic pin report (parameters 198 / 199), firmware s
PIN_GUARD_TICK_S = 1.0  # the pin guard counts whole seconds
HOMING_PAUSE_S = 0.5  # F11 / F12 after a homing round that was displaced too far
HOMING_AWAY_MM = 10.0  # how far homing moves away from home before each homing move
GOOD_HOMINGS = 3  # rounds in a row within the allowed displacement
BOOT_S = 0.14  # from reset to the first banner line, firmware s
REPORT_PAUSE_S = 0.1  # the pauses around a move's final reports, firmware s
BUSY_FIRST_S, POSITION_FIRST_S, REPORT_PERIOD_S = 0.09, 0.20, 0.42  # R04 / R82 while moving
MAX_TICKS = 100_000  # bound on R04 / R82 pairs planned for one motion
RX_BUFFER_BYTES = 64  # the Arduino's UART receive buffer
LINE_CUT_CHARS = MAX_INPUT_CHARS - 1  # a line is cut and run at 99 characters
WRITABLE_PINS = range(1, 53)  # PinControl::writeValue acts on pins 1-52 only
F81_PINS = (8, 9, 10, 13)  # F81 reads these after the end stops

ESTOP_ALLOWED = frozenset({"F09", "F20", "F21", "F22", "F81", "F82", "F83"})
MOVEMENT_CODES = frozenset({"G00", "G01", "F11", "F12", "F13", "F14", "F15", "F16"})
# codes the firmware's command parser knows; F31, F32 and G01 have no handler
KNOWN_CODES = frozenset({
    "G00", "G01", "G28", "F09", "F11", "F12", "F13", "F14", "F15", "F16", "F20", "F21",
    "F22", "F31", "F32", "F41", "F42", "F43", "F44", "F61", "F81", "F82", "F83", "F84",
})
SHORT_NAMES = {"G0": "G00", "G1": "G01"}
COMMAND_VALUE_LETTERS = frozenset("XYZABCSPVWTMQ")
BANNER_BEFORE = ("Serial connection started", "Set input/output", "Read parameters")
BANNER_AFTER = (
    "Load movement settings",
    "Set motor enables off",
    "Start pin guard",
    "Start interrupt",
    "Check homing on boot",
    "ARDUINO STARTUP COMPLETE",
)
_NUMBER_PREFIX = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)")


@dataclass(frozen=True)
class Geometry:
    """The emulated machine: physical travel per axis in mm, and where the carriage starts.

    X and Y travel from their home (0) to +length; Z from its home at the top (0) down to
    -length. Beyond that are hard stops. `start_mm` is the carriage at power-on.
    """

    x_length_mm: float = 3000.0
    y_length_mm: float = 1500.0
    z_length_mm: float = 600.0
    start_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def for_limits(cls, x_max_mm: float, y_max_mm: float, z_soil_mm: float) -> Geometry:
        """A machine as long as a gantry's soft limits (mm), with 10 cm below the soil."""
        return cls(x_length_mm=x_max_mm, y_length_mm=y_max_mm,
                   z_length_mm=max(600.0, 100.0 - z_soil_mm))

    def travel_mm(self, index: int) -> tuple[float, float]:
        """(low, high) hard stops of axis `index` in mm."""
        if index == 2:
            return (-self.z_length_mm, 0.0)
        return (0.0, (self.x_length_mm, self.y_length_mm)[index])


@dataclass(frozen=True)
class FirmwareCommand:
    """A command line as the firmware reads it: `code` ("G00"; None for a garbage line),
    `values` per letter (atof of what follows it; later letters win), the tag `q`."""

    code: str | None
    values: dict[str, float]
    q: int

    def get(self, letter: str, default: float = 0.0) -> float:
        """The value of `letter`, `default` if it was left out."""
        return self.values.get(letter, default)


def read_command(line: str) -> FirmwareCommand:
    """`line` parsed as the firmware's Command does: a first token that does not start
    with G or F is a garbage line (its letters are not parsed, so its Q is 0)."""
    tokens = line.strip().split()
    if not tokens or tokens[0][0] not in "GF":
        return FirmwareCommand(None, {}, 0)
    head = SHORT_NAMES.get(tokens[0], tokens[0])
    code = head if head in KNOWN_CODES else "?"
    values: dict[str, float] = {}
    for token in tokens[1:]:
        if token[0] in COMMAND_VALUE_LETTERS:
            match = _NUMBER_PREFIX.match(token[1:])
            values[token[0]] = float(match.group(0)) if match else 0.0
    return FirmwareCommand(code, values, int(values.pop("Q", 0.0)))


@dataclass
class _AxisRun:
    """One axis during a motion: its profile from `start_steps`, and what stops it."""

    index: int
    start_steps: int
    start_mm: float  # physical
    direction: int  # +1, -1, or 0 when not moving
    profile: AxisProfile
    steps_per_mm: float
    end_t: float  # firmware s after the first step at which this axis is done
    block_steps: float | None = None  # steps after which the carriage is physically blocked
    detect_t: float | None = None  # when the firmware notices the block (missed steps)
    frozen: bool = False  # its driver does not step at all (timeout fault)

    def done_steps(self, t_s: float) -> float:
        if self.frozen or self.direction == 0:
            return 0.0
        t_s = min(t_s, self.end_t)
        if t_s >= self.profile.duration_s:
            return self.profile.distance_steps
        return self.profile.steps_at(t_s)

    def firmware_steps(self, t_s: float) -> int:
        return self.start_steps + self.direction * math.floor(self.done_steps(t_s) + 1e-9)

    def physical_mm(self, t_s: float) -> float:
        done = self.done_steps(t_s)
        if self.block_steps is not None:
            done = min(done, self.block_steps)
        return self.start_mm + self.direction * done / self.steps_per_mm


@dataclass
class _Motion:
    runs: list[_AxisRun]
    t0_s: float  # firmware time of the first step


Handler = Callable[[FirmwareCommand], Awaitable[int]]


async def wait_event(event: asyncio.Event, timeout_s: float) -> bool:
    """Wait until `event` is set or `timeout_s` passed; whether it is set. Unlike
    `asyncio.wait_for` on Python 3.11, a cancellation that comes as the event is set is
    never swallowed (the emulator's tasks are cancelled by every reset)."""
    if event.is_set():
        return True
    waiter = asyncio.ensure_future(event.wait())
    try:
        await asyncio.wait({waiter}, timeout=timeout_s)
    finally:
        waiter.cancel()
    return event.is_set()


class FirmwareEmulator:
    """The firmware 6.6.x as a state machine over bytes (see the module docstring).

    Example::

        emulator = FirmwareEmulator(time_scale=100)
        emulator.connect_output(transport_write)
        await emulator.start()
        emulator.feed(b"F83 Q1\\n")
    """

    def __init__(
        self,
        *,
        time_scale: float = 1.0,
        version: str = DEFAULT_VERSION,
        geometry: Geometry | None = None,
        heartbeat_s: float = HEARTBEAT_S,
        reset_on_open: bool = False,
    ) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = time_scale
        self.version = version
        self.geometry = geometry or Geometry()
        self.heartbeat_s = heartbeat_s
        self.reset_on_open = reset_on_open
        self.pins = PinBank()
        self.faults = Faults(self)
        self.received: list[str] = []  # every command line the firmware read, as received
        self.sent: deque[str] = deque(maxlen=20000)  # every line sent (before fault damage)
        self.boots = 0
        self.estop_times_s: list[float] = []  # event-loop time of each e-stop taking effect
        self.bytes_lost = 0  # input dropped because the UART buffer was full
        self._write: Callable[[bytes], None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._epoch = 0.0
        self._values: dict[int, int] = dict(P.DEFAULTS)
        self._eeprom: dict[int, int] = dict(P.DEFAULTS)
        self._steps = [0, 0, 0]  # CurrentState: what F82 reports and moves start from
        self._pending_zero: set[int] = set()  # F84 axes, applied when the position is stored
        self._home_missed = [0, 0, 0]  # steps counted past home by the last homing moves
        self._physical_mm = list(self.geometry.start_mm)
        self._estopped = False
        self._estop_handled = False  # previousEmergencyStop of the main loop
        self._abort_requested = False
        self._state = "off"  # off, booting, idle, busy
        self._rx = bytearray()  # the UART receive buffer
        self._line = bytearray()  # the line being read between commands
        self._pending: str | None = None
        self._wake = asyncio.Event()
        self._serial_live = False  # the movement loop reads the input
        self._interrupt = asyncio.Event()
        self._interrupt_reason: str | None = None
        self._q = 0
        self._motion: _Motion | None = None
        self._main: asyncio.Task[None] | None = None
        self._last_action_s = 0.0
        self._last_pin_report_s = 0.0
        self._guard_check_s = 0.0
        self._line_done_s = 0.0  # when the command being executed completed (firmware s)
        self._guard_counts: dict[int, int] = {}
        self._motion_hooks: list[Callable[[tuple[float, float, float]], None]] = []
        self._handlers: dict[str, Handler] = {
            "G00": self._g00, "G28": self._g28, "F09": self._f09,
            "F11": self._home_x, "F12": self._home_y, "F13": self._home_z,
            "F14": self._calibrate_x, "F15": self._calibrate_y, "F16": self._calibrate_z,
            "F20": self._f20, "F21": self._f21, "F22": self._f22,
            "F41": self._f41, "F42": self._f42, "F43": self._f43, "F44": self._f44,
            "F61": self._f61, "F81": self._f81, "F82": self._f82, "F83": self._f83,
            "F84": self._f84,
        }

    # -- public: transport and life cycle ----------------------------------------------------

    def on_motion_end(self, hook: Callable[[tuple[float, float, float]], None]
                      ) -> Callable[[], None]:
        """Call `hook(physical position mm)` whenever the motors stop (a move done, stopped,
        aborted or e-stopped); returns the function that removes it (the digital twin
        follows the tools with it)."""
        self._motion_hooks.append(hook)

        def remove() -> None:
            if hook in self._motion_hooks:
                self._motion_hooks.remove(hook)

        return remove

    def connect_output(self, write: Callable[[bytes], None] | None) -> None:
        """Send the firmware's output to `write(bytes)` (None: output goes nowhere)."""
        self._write = write

    async def start(self) -> None:
        """Power on: boot (banner) and run, as tasks of the running event loop."""
        self._loop = asyncio.get_running_loop()
        self._epoch = self._loop.time()
        self._power_on()

    async def stop(self) -> None:
        """Power off."""
        task, self._main = self._main, None
        self._state = "off"
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def reset(self) -> None:
        """Reset the board now (reset button, DTR, brown-out): the banner follows.

        The carriage stays where it physically is; the firmware's position becomes 0, its
        parameters the defaults (or the EEPROM's with USE_EEPROM = 1), every pin INPUT and 0.
        """
        if self._loop is None:
            raise RuntimeError("the emulator is not started")
        self._freeze_motion()
        task = self._main
        if task is not None:
            task.cancel()
        self._power_on()

    def host_opened(self) -> None:
        """The host opened the port: with `reset_on_open` (a Mega's DTR auto-reset) the
        board reboots."""
        if self.reset_on_open and self._loop is not None and self._state != "off":
            log.info("the host opened the port: DTR resets the board")
            self.reset()

    def feed(self, data: bytes) -> None:
        """Bytes from the host, as they arrive on the wire."""
        if self._state in ("off", "booting") or not self.faults.answering:
            return
        for byte in data:
            if self._serial_live:
                self._rx.append(byte)
                self._read_in_motion()
            elif self._state == "idle" and self._pending is None:
                self._rx.append(byte)  # the main loop reads faster than bytes arrive
                self._read_between_commands()
            elif len(self._rx) < RX_BUFFER_BYTES:
                self._rx.append(byte)
            else:
                self.bytes_lost += 1  # the UART buffer is full
        self._wake.set()

    # -- public: state -----------------------------------------------------------------------

    def now_s(self) -> float:
        """Firmware time since start, s (real time multiplied by time_scale)."""
        if self._loop is None:
            return 0.0
        return (self._loop.time() - self._epoch) * self.time_scale

    @property
    def booted(self) -> bool:
        """Whether the banner is complete and the firmware is taking commands."""
        return self._state in ("idle", "busy")

    @property
    def busy(self) -> bool:
        """Whether a command is running."""
        return self._state == "busy"

    @property
    def reads_input(self) -> bool:
        """Whether the firmware reads its input now (between commands, or in the movement
        loop): an `E` arriving now takes effect at once."""
        return self._serial_live or (self._state == "idle" and self._pending is None)

    @property
    def moving(self) -> bool:
        """Whether the motors are stepping (a move or a homing move)."""
        return self._motion is not None

    @property
    def config_ok(self) -> bool:
        """Parameter 2 (CONFIG_OK) is 1."""
        return self._values[P.CONFIG_OK] == 1

    @property
    def estopped(self) -> bool:
        """Whether the firmware is emergency-stopped."""
        return self._estopped

    @property
    def parameters(self) -> dict[int, int]:
        """A copy of the current parameter values."""
        return dict(self._values)

    @property
    def position_mm(self) -> tuple[float, float, float]:
        """Where the firmware believes the gantry is, mm (what R82 reports)."""
        steps = self._live_steps()
        return tuple(steps[i] / self._spm(i) for i in range(3))  # type: ignore[return-value]

    @property
    def physical_position_mm(self) -> tuple[float, float, float]:
        """Where the carriage physically is, mm (live during a move)."""
        motion = self._motion
        if motion is None:
            return (self._physical_mm[0], self._physical_mm[1], self._physical_mm[2])
        t = self.now_s() - motion.t0_s
        return tuple(run.physical_mm(t) for run in motion.runs)  # type: ignore[return-value]

    def set_parameter(self, key: int | str, value: int) -> None:
        """Change a parameter behind the host's back (as an EEPROM tool or a glitch would)."""
        pid = P.param_id(key)
        self._values[pid] = int(value)
        self._eeprom[pid] = int(value)

    def set_tool_mounted(self, mounted: bool) -> None:
        """A tool on the UTM grounds the verification pin 63 (it reads 0 with its pull-up)."""
        if mounted:
            self.pins.set_input_volts(TOOL_VERIFICATION_PIN, 0.0)
        else:
            self.pins.detach_input(TOOL_VERIFICATION_PIN)

    # -- output ------------------------------------------------------------------------------

    def _emit(self, report: Report) -> None:
        self._emit_line(report.format(), report.code)

    def _emit_line(self, line: str, code: int | None = None) -> None:
        """Send `line` (CR LF added); `code` is its report code for the faults (None: none)."""
        self.sent.append(line)
        if not self.faults.answering:
            return
        key = -1 if code is None else code
        if self.faults.take(self.faults.drop, key):
            log.debug("fault: dropped %r", line)
            return
        data = (line + "\r\n").encode("ascii")
        if self.faults.take(self.faults.garble, key):
            data = garble(data)
            log.debug("fault: garbled %r", line)
        if self._write is not None:
            self._write(data)

    def _say(self, text: str) -> None:
        self._emit(Report(R_DEBUG, text=text))

    def _position_report(self, code: int, q: int, steps: list[int] | None = None) -> Report:
        steps = steps if steps is not None else self._live_steps()
        if code == R_POSITION:
            values = [steps[i] / self._spm(i) for i in range(3)]
        elif code == R_ENCODERS_MM:
            values = [self._encoder_mm(i) for i in range(3)]
        else:
            values = [self._encoder_counts(i) for i in range(3)]
        return Report(code, tuple(zip("XYZ", values, strict=True)), q)

    def _end_stops(self, q: int) -> Report:
        fields: list[tuple[str, int]] = []
        phys = self.physical_position_mm
        for i, axis in enumerate("XYZ"):
            if self._values[P.axis_param(P.ENABLE_ENDPOINTS_X, AXES[i])]:
                low, high = self.geometry.travel_mm(i)
                home_hit = abs(phys[i] - (high if i == 2 else low)) < 1e-6
                far_hit = abs(phys[i] - (low if i == 2 else high)) < 1e-6
                a, b = int(home_hit), int(far_hit)
                if self._values[P.axis_param(P.INVERT_ENDPOINTS_X, AXES[i])]:
                    a, b = 1 - a, 1 - b
            else:
                a, b = 1, 1
            fields += [(f"{axis}A", a), (f"{axis}B", b)]
        return Report(R_END_STOPS, tuple(fields), q)

    def _pin_reports(self) -> None:
        """`R61 P<pin> V<analog>` for the pins of parameters 198 / 199 (no tag)."""
        for param in (P.PIN_REPORT_1, P.PIN_REPORT_2):
            pin = self._values[param]
            if 0 < pin < 70:
                self._emit(Report.of(R_PIN_REPORT, P=pin, V=self.pins.read(pin,
                                                                          ValueMode.ANALOG)))

    def _pin_value_report(self, pin: int, q: int) -> None:
        """PinControl::readValue: `R41 P<pin> V<digital> Q<q>`."""
        self._emit(Report.of(R_PIN, q=q, P=pin, V=self.pins.read(pin, ValueMode.DIGITAL)))

    def _heartbeat(self) -> None:
        self._emit(Report.of(R_ESTOPPED if self._estopped else R_IDLE, q=self._q))
        self._store_position()
        for code in (R_POSITION, R_ENCODERS_MM, R_ENCODERS_RAW):
            self._emit(self._position_report(code, self._q))
        self._emit(self._end_stops(self._q))
        if not self.config_ok:
            self._emit(Report.of(R_NOT_CONFIGURED, q=self._q))

    def _store_position(self) -> None:
        """Movement::storePosition: the axes' own positions become CurrentState's (this is
        when an F84 zero takes effect)."""
        for index in sorted(self._pending_zero):
            self._steps[index] = 0
        self._pending_zero.clear()

    # -- main loop ---------------------------------------------------------------------------

    def _power_on(self) -> None:
        assert self._loop is not None
        self._state = "booting"
        self._values = dict(self._eeprom) if self._eeprom[P.USE_EEPROM] == 1 else dict(P.DEFAULTS)
        self._steps = [0, 0, 0]
        self._pending_zero.clear()
        self._home_missed = [0, 0, 0]
        self._estopped = self._estop_handled = self._abort_requested = False
        self._rx.clear()
        self._line.clear()
        self._pending = None
        self._serial_live = False
        self._interrupt.clear()
        self._interrupt_reason = None
        self._motion = None
        self._q = 0
        self._guard_counts.clear()
        self.pins.power_on_reset(self.now_s())
        self._main = self._loop.create_task(self._run(), name="farmbot-emulator")

    async def _run(self) -> None:
        await self._sleep(BOOT_S)
        self.boots += 1
        for text in BANNER_BEFORE:
            self._say(text)
        for spec in P.SPECS:
            self._emit(Report.of(R_PARAM, q=0, P=spec.id, V=self._values[spec.id]))
        for text in BANNER_AFTER[:-1]:
            self._say(text)
        await self._home_at_boot()
        self._say(BANNER_AFTER[-1])
        self._state = "idle"
        now = self.now_s()
        self._last_action_s = self._last_pin_report_s = self._guard_check_s = now
        self._line_done_s = now
        assert self._loop is not None
        while True:
            if self._pending is not None:
                line, self._pending = self._pending, None
                # the firmware's loop ran its guard ticks up to the moment the line completed
                self._check_pin_guard()
                self._line_done_s = self.now_s()
                await self._execute(line)
                self._check_emergency_stop()
                self._periodic_reports()
                self._read_between_commands()
                continue
            self._check_pin_guard()
            self._check_emergency_stop()
            self._periodic_reports()
            self._read_between_commands()
            if self._pending is not None:
                continue
            self._wake.clear()
            await wait_event(self._wake, self._idle_wait_s())

    def _idle_wait_s(self) -> float:
        """Real seconds until the main loop has something to do when no input comes."""
        now = self.now_s()
        due = [self._last_action_s + self.heartbeat_s]
        if self._values[P.PIN_REPORT_1] or self._values[P.PIN_REPORT_2]:
            due.append(self._last_pin_report_s + PIN_REPORT_S)
        if self._guarded_pin_active():
            due.append(self._guard_check_s + PIN_GUARD_TICK_S)
        # the firmware compares with ">": wake just after the due time
        return max(min(due) - now, 0.0) / self.time_scale + 1e-4

    def _periodic_reports(self) -> None:
        """periodicChecksAndReport: the pin report, then the idle report."""
        now = self.now_s()
        if now - self._last_pin_report_s > PIN_REPORT_S:
            self._last_pin_report_s = now
            self._pin_reports()
        if now - self._last_action_s > self.heartbeat_s:
            self._heartbeat()
            self._last_action_s = self.now_s()

    def _guarded_pin_active(self) -> bool:
        for base in P.PIN_GUARD_BASES:
            pin = self._values[base]
            if 0 < pin < 70 and self.pins.read(pin, ValueMode.DIGITAL) == self._values[base + 2]:
                return True
        return False

    def _check_pin_guard(self) -> None:
        """checkPinGuard: once a second (catching up after a command), count each guarded
        pin that is active; at its timeout drive it inactive and report it."""
        if not self._guarded_pin_active():
            # every tick would find its pin inactive and reset its count: skip them
            elapsed = self.now_s() - self._guard_check_s
            if elapsed >= PIN_GUARD_TICK_S:
                self._guard_check_s += math.floor(elapsed / PIN_GUARD_TICK_S) * PIN_GUARD_TICK_S
            self._guard_counts.clear()
            return
        while self.now_s() - self._guard_check_s >= PIN_GUARD_TICK_S:
            self._guard_check_s += PIN_GUARD_TICK_S
            for base in P.PIN_GUARD_BASES:
                pin = self._values[base]
                if not 0 < pin < 70:
                    continue
                timeout_s, active = self._values[base + 1], self._values[base + 2]
                if self.pins.read(pin, ValueMode.DIGITAL) != active:
                    self._guard_counts[base] = 0
                    continue
                count = self._guard_counts.get(base, 0) + 1
                self._guard_counts[base] = count
                if count >= timeout_s:
                    self._guard_counts[base] = 0
                    # stamped with the tick it is due at: a loaded host wakes the loop late,
                    # which a high time scale would turn into firmware seconds
                    self.pins.write(pin, 1 - active, ValueMode.DIGITAL, "pin_guard",
                                    self._guard_check_s)
                    self._pin_value_report(pin, self._q)

    def _check_emergency_stop(self) -> None:
        """checkEmergencyStop: on a new e-stop, motors off, written pins to 0 (reported),
        servos detached."""
        if self._estopped and not self._estop_handled:
            for pin, mode in self.pins.emergency_stop(self.now_s()):
                kind = "analog" if mode == ValueMode.ANALOG else "digital"
                self._say(f"resetting {kind} pin{pin}")
                self._pin_value_report(pin, self._q)
        self._estop_handled = self._estopped

    def _read_between_commands(self) -> None:
        """checkSerialInputs, byte by byte, until a line is complete (the rest waits)."""
        if self._state != "idle":
            return
        while self._rx and self._pending is None:
            byte = self._rx.pop(0)
            self._last_action_s = self.now_s()
            if byte in (0x45, 0x65):  # E, e
                self._engage_estop()
                self._check_emergency_stop()
                continue
            self._line.append(byte)
            if len(self._line) >= LINE_CUT_CHARS:
                self._line.append(0x0A)
            if self._line[-1] == 0x0A or len(self._line) >= MAX_INPUT_CHARS:
                text = self._line[:-1].decode("ascii", "replace")
                complete = len(self._line) > 1
                self._line.clear()
                if complete:
                    self._pending = self.faults.corrupted(text)
                    self._wake.set()

    async def _home_at_boot(self) -> None:
        for index in (2, 1, 0):
            if self._values[P.HOME_AT_BOOT_X + index]:
                self._state = "busy"
                await self._homing_move(index, 0)
                await self._motion_reports(0, ERROR_NONE)

    async def _execute(self, raw: str) -> None:
        """GCodeProcessor::execute for one line."""
        self._state = "busy"
        self.received.append(raw)
        self._emit(Report(R_ECHO, text=raw))
        command = read_command(raw)
        self._q = q = command.q
        code = command.code
        if self._estopped and code not in ESTOP_ALLOWED:
            return self._early(Report.of(R_ESTOPPED, q=q))
        if not self.config_ok and code in MOVEMENT_CODES:
            return self._early(Report.of(R_NOT_CONFIGURED, q=q))
        if code is None or code == "?":
            return self._early(Report.of(R_INVALID, q=q))
        handler = self._handlers.get(code)
        if handler is None:
            self._early(Report.of(R_INVALID, q=q))
            self._say("handler == NULL")
            self._emit_line("")
            return None
        self._emit(Report.of(R_STARTED, q=q))
        attempts = max(self._values[P.MOV_NR_RETRY], 1)
        attempt, error = 0, ERROR_NONE
        while attempt < 1 or (not self._estopped and not self._abort_requested
                              and attempt < attempts and error not in (ERROR_NONE,
                                                                       ERROR_TIMEOUT)):
            attempt += 1
            if attempt > 1:
                self._emit(Report.of(R_RETRY, q=q))
            error = await handler(command)
        delay_s = self.faults.slow.pop(code, 0.0)
        if delay_s:
            await self._sleep(delay_s)
        self._rx.clear()  # "clean serial buffer": what came meanwhile is lost
        if error and code in MOVEMENT_CODES and self._values[P.E_STOP_ON_MOV_ERR] == 1:
            self._engage_estop()
        self._state = "idle"
        if error == ERROR_NONE:
            self._emit(Report.of(R_DONE, q=q))
        else:
            self._emit(Report.of(R_ERROR, q=q, V=error))
        self._q = 0
        self._abort_requested = False
        return None

    def _early(self, report: Report) -> None:
        """An answer that ends a command before it runs (the Q stays, the input too)."""
        self._state = "idle"
        self._emit(report)

    # -- E and @ -----------------------------------------------------------------------------

    def _engage_estop(self) -> None:
        if not self._estopped:
            assert self._loop is not None
            self.estop_times_s.append(self._loop.time())
        self._estopped = True

    def _read_in_motion(self) -> None:
        """The movement loop's reads: E / e stop, @ aborts, anything else is dropped."""
        data, self._rx = bytes(self._rx), bytearray()
        for byte in data:
            if byte in (0x45, 0x65):
                self._engage_estop()
                if self._interrupt_reason != "estop":
                    self._emit(Report.of(R_ESTOPPED, q=self._q))
                    self._interrupt_reason = "estop"
                    self._interrupt.set()
            elif byte == 0x40 and self._interrupt_reason is None:
                self._emit(Report.of(R_ABORTED, q=self._q))
                self._abort_requested = True
                self._interrupt_reason = "abort"
                self._interrupt.set()

    # -- time --------------------------------------------------------------------------------

    async def _sleep(self, firmware_s: float) -> None:
        await asyncio.sleep(max(firmware_s, 0.0) / self.time_scale)

    async def _sleep_until(self, firmware_t: float) -> bool:
        """Sleep until firmware time `firmware_t`; True (early) on an e-stop or abort."""
        if self._interrupt_reason is not None:
            return True
        remaining = (firmware_t - self.now_s()) / self.time_scale
        if remaining <= 0:
            await asyncio.sleep(0)  # late: still look at the input, as each loop pass does
            return self._interrupt_reason is not None
        await wait_event(self._interrupt, remaining)
        return self._interrupt_reason is not None  # also when E came with the timeout

    # -- axes --------------------------------------------------------------------------------

    def _spm(self, index: int) -> float:
        return float(max(self._values[P.STEP_PER_MM_X + index], 1))

    def _live_steps(self) -> list[int]:
        motion = self._motion
        if motion is None:
            return list(self._steps)
        t = self.now_s() - motion.t0_s
        return [run.firmware_steps(t) for run in motion.runs]

    def _encoder_on(self, index: int) -> bool:
        return self._values[P.ENCODER_ENABLED_X + index] == 1

    def _encoder_mm(self, index: int) -> float:
        return self.physical_position_mm[index] if self._encoder_on(index) else 0.0

    def _encoder_counts(self, index: int) -> int:
        if not self._encoder_on(index):
            return 0
        scaling = max(self._values[P.ENCODER_SCALING_X + index], 1)
        steps = self.physical_position_mm[index] * self._spm(index)
        return round(steps * 10000 / scaling)

    def _barrier_mm(self, index: int, start_mm: float, direction: int) -> tuple[float, bool]:
        """The first physical obstacle from `start_mm` going `direction`: (mm, is_hard_stop)."""
        low, high = self.geometry.travel_mm(index)
        best, hard = (high, True) if direction > 0 else (low, True)
        for jam in self.faults.jams_mm.get(index, []):
            ahead = jam >= start_mm - 1e-9 if direction > 0 else jam <= start_mm + 1e-9
            closer = jam < best if direction > 0 else jam > best
            if ahead and (closer or jam == best):
                best, hard = jam, False
        return best, hard

    def _home_direction(self, index: int) -> int:
        return 1 if self._values[P.HOME_UP_X + index] == 1 else -1

    def _make_run(
        self,
        index: int,
        target_steps: int,
        speed_steps_s: float | None = None,
        *,
        homing: bool = False,
    ) -> _AxisRun:
        """The run of axis `index` from where it is to `target_steps` (homing: until found)."""
        axis = AXES[index]
        spm = self._spm(index)
        start = self._steps[index]
        start_mm = self._physical_mm[index]
        timeout_s = float(self._values[P.TIMEOUT_X + index])
        if homing:
            direction = self._home_direction(index)
        else:
            direction = (target_steps > start) - (target_steps < start)
        going_up = index == 2 and direction > 0
        frozen = index in self.faults.timeout_axes and direction != 0
        if frozen:
            self.faults.timeout_axes.discard(index)
        barrier_mm, hard_stop = self._barrier_mm(index, start_mm, direction or 1)
        block_steps = abs(barrier_mm - start_mm) * spm if direction else None
        missed_max = self._values[P.ENCODER_MISSED_STEPS_MAX_X + index]
        endstops = self._values[P.ENABLE_ENDPOINTS_X + index] == 1
        detect_steps: float | None = None
        if block_steps is not None:
            candidates = []
            if self._encoder_on(index):
                candidates.append(block_steps + missed_max + 1)
            if endstops and hard_stop:
                candidates.append(block_steps)
            detect_steps = min(candidates) if candidates else None
        if homing:
            v_home = self._values[P.HOME_SPEED_X + index]
            reach = detect_steps if detect_steps is not None else 0.0
            long_way = (max(v_home, 1) + 1) * (timeout_s + 1) + 2 * reach + 1000
            profile = axis_profile(
                self._values, axis, long_way, max_speed_steps_s=v_home, going_up=going_up
            )
            end_t = profile.time_at(detect_steps) if detect_steps is not None else math.inf
            detect_t = end_t if detect_steps is not None else None
        else:
            distance = abs(target_steps - start)
            profile = axis_profile(
                self._values, axis, distance, max_speed_steps_s=speed_steps_s, going_up=going_up
            )
            end_t = profile.duration_s
            detect_t = None
            if detect_steps is not None and detect_steps < distance:
                detect_t = profile.time_at(detect_steps)
            if endstops and hard_stop and block_steps is not None and block_steps < distance:
                end_t = min(end_t, profile.time_at(block_steps))  # the end stop halts the axis
        if frozen:
            end_t = math.inf
        return _AxisRun(
            index=index,
            start_steps=start,
            start_mm=start_mm,
            direction=direction,
            profile=profile,
            steps_per_mm=spm,
            end_t=end_t,
            block_steps=block_steps,
            detect_t=detect_t,
            frozen=frozen,
        )

    def _freeze_motion(self, at_t: float | None = None) -> None:
        """Store the positions of a motion in progress (at `at_t` after its start, or now)."""
        motion = self._motion
        if motion is None:
            return
        t = self.now_s() - motion.t0_s if at_t is None else at_t
        for run in motion.runs:
            self._steps[run.index] = run.firmware_steps(t)
            self._physical_mm[run.index] = run.physical_mm(t)
        self._motion = None

    async def _motion_run(
        self, runs: list[_AxisRun], q: int, *, homing: bool = False
    ) -> tuple[int, int | None]:
        """Step `runs` (one per axis, in X, Y, Z order) with the firmware's reports, the
        input read by the movement loop.

        Returns (error code, index of the axis whose stall/home detection ended it).
        """
        self._pending_zero.clear()  # moves start from CurrentState: an unstored zero is lost
        self._interrupt.clear()
        self._interrupt_reason = "estop" if self._estopped else None
        self._serial_live = True
        self._read_in_motion()  # what waited in the buffer (homing's pauses) is read now
        try:
            return await self._stepping(runs, q, homing)
        finally:
            self._serial_live = False

    async def _stepping(
        self, runs: list[_AxisRun], q: int, homing: bool
    ) -> tuple[int, int | None]:
        self._emit(self._end_stops(q))
        if await self._sleep_until(self.now_s() + MOVE_START_S):
            return self._motion_end(runs, 0.0, q, self._interrupt_code(), None)
        for index in range(3):
            self._emit(Report.of(5, q=q, **{AXES[index].upper(): 1}))
        t0 = self.now_s()
        moving = [run for run in runs if run.direction != 0]
        finite_ends = [run.end_t for run in moving if math.isfinite(run.end_t)]
        end_t = max(finite_ends, default=0.0)
        if any(not math.isfinite(run.end_t) for run in moving):
            end_t = math.inf
        events: list[tuple[float, int, str, int]] = []  # (t, order, kind, axis index)
        by_index = {run.index: run for run in runs}
        for index in range(3):
            run = by_index.get(index)
            if run is None or run.direction == 0:
                if index < 2 and not homing:
                    events.append((0.0, index, "phase4", index))  # as the real firmware does
                continue
            timeout_s = float(self._values[P.TIMEOUT_X + index])
            if run.end_t > timeout_s:
                events.append((timeout_s, 20, "timeout", index))
            if run.frozen:
                events.append((0.0, index, "phase2", index))
                continue
            for t, state in run.profile.phases():
                if t < run.end_t or t == 0.0:
                    events.append((t, index, f"phase{state}", index))
            if run.detect_t is not None and run.detect_t <= run.end_t:
                events.append((run.detect_t, 10, "detect", index))
        stops = [t for t, _, kind, _ in events if kind in ("detect", "timeout")]
        horizon = min(end_t, min(stops, default=math.inf))
        if not math.isfinite(horizon):
            horizon = 0.0
        tick = 0
        while tick < MAX_TICKS:
            t_busy = BUSY_FIRST_S + tick * REPORT_PERIOD_S
            t_pos = POSITION_FIRST_S + tick * REPORT_PERIOD_S
            if t_busy >= horizon:
                break
            events.append((t_busy, 30, "busy", -1))
            if t_pos < horizon:
                events.append((t_pos, 31, "position", -1))
            tick += 1
        if self.faults.reset_at_fraction is not None and math.isfinite(end_t) and end_t > 0:
            events.append((end_t * self.faults.reset_at_fraction, 40, "reset", -1))
        if math.isfinite(end_t):
            events.append((end_t, 50, "end", -1))
        events.sort(key=lambda e: (e[0], e[1]))
        self._motion = _Motion(runs, t0)
        code, detected, stop_t = ERROR_NONE, None, end_t
        for t, _, kind, index in events:
            if await self._sleep_until(t0 + t):
                stop_t = min(self.now_s() - t0, t)
                code = self._interrupt_code()
                break
            if kind.startswith("phase"):
                self._emit(Report.of(5, q=q, **{AXES[index].upper(): int(kind[5:])}))
            elif kind == "busy":
                self._emit(Report.of(R_BUSY, q=q))
            elif kind == "position":
                steps = [by_index[i].firmware_steps(t) if i in by_index else self._steps[i]
                         for i in range(3)]
                self._emit(self._position_report(R_POSITION, q, steps))
                self._pin_reports()
            elif kind == "detect":
                stop_t, detected = t, index
                if not homing:
                    self._say(f"deactivate motor {AXES[index].upper()} due to missed steps")
                    code = ERROR_STALL_X + index
                break
            elif kind == "timeout":
                self._emit_line(f"R{71 + index}", 71 + index)  # no tag: the firmware prints none
                self._say(f"timeout {AXES[index].upper()} axis")
                stop_t, code = t, ERROR_TIMEOUT
                break
            elif kind == "reset":
                self.faults.reset_at_fraction = None
                self._freeze_motion(t)
                self.reset()
                await asyncio.sleep(0)  # the reset cancelled this task
            elif kind == "end":
                break
        return self._motion_end(runs, stop_t, q, code, detected)

    def _interrupt_code(self) -> int:
        return ERROR_EMERGENCY_STOP if self._interrupt_reason == "estop" else ERROR_ABORT

    def _motion_end(
        self, runs: list[_AxisRun], stop_t: float, q: int, code: int, detected: int | None
    ) -> tuple[int, int | None]:
        for run in runs:
            self._steps[run.index] = run.firmware_steps(stop_t)
            self._physical_mm[run.index] = run.physical_mm(stop_t)
            if detected == run.index and code != ERROR_NONE:  # a stall: trust the encoder
                self._steps[run.index] = round(self._physical_mm[run.index] * run.steps_per_mm)
        self._motion = None
        where = (self._physical_mm[0], self._physical_mm[1], self._physical_mm[2])
        for hook in tuple(self._motion_hooks):
            try:
                hook(where)
            except Exception:
                log.exception("motion hook failed")
        if code == ERROR_EMERGENCY_STOP:
            self._say("emergency stop")
            self._say("error")
        elif code == ERROR_ABORT:
            self._say("movement abort")
            self._say("error")
        return code, detected

    async def _motion_reports(self, q: int, code: int, homed: int | None = None) -> None:
        """The reports after the motors stopped, as the firmware prints them; `homed`: the
        axis of a homing move, whose R11-R13 follows `R99 stopped` when it found home."""
        self._say("stopped")
        if homed is not None and code == ERROR_NONE:
            self._emit(Report.of(11 + homed, q=q))
        for index in range(3):
            self._emit(Report.of(5, q=q, **{AXES[index].upper(): 5}))
        await self._sleep(REPORT_PAUSE_S)
        self._emit(self._end_stops(q))
        for report_code in (R_POSITION, R_ENCODERS_MM, R_ENCODERS_RAW):
            self._emit(self._position_report(report_code, q))
        for index in range(3):
            self._emit(Report.of(5, q=q, **{AXES[index].upper(): 0}))
        await self._sleep(REPORT_PAUSE_S)
        self._say(f"error {code}")

    async def _move(
        self, targets: dict[int, int], q: int, speeds: dict[int, float] | None = None
    ) -> int:
        """Move the axes in `targets` (index -> steps); the others stay. Returns the code."""
        speeds = speeds or {}
        runs = [
            self._make_run(i, targets.get(i, self._steps[i]), speeds.get(i)) for i in range(3)
        ]
        code, _ = await self._motion_run(runs, q)
        await self._motion_reports(q, code)
        return code

    async def _homing_move(self, index: int, q: int) -> tuple[int, int]:
        """One move towards home on axis `index` until home is found (encoder or end stop)
        or the axis times out: (error code, steps counted past coordinate 0)."""
        start = self._steps[index]
        run = self._make_run(index, 0, homing=True)
        code, detected = await self._motion_run([run], q, homing=True)
        done = abs(self._steps[index] - start)
        if code == ERROR_NONE and detected == index:
            self._steps[index] = 0
        up = run.direction > 0
        if index == 2 and code == ERROR_TIMEOUT:
            missed = 0  # observed on 6.6.23: Z's count does not grow when nothing finds home
        elif (start >= 0) if up else (start <= 0):
            missed = done
        else:
            missed = max(0, done - abs(start) + 1)
        return code, missed

    async def _home(self, index: int, q: int) -> int:
        """F11 / F12 / F13: to 0 by coordinates, then rounds of moving away and homing until
        three in a row are displaced little enough (see the module docstring)."""
        spm = int(self._spm(index))
        missed_max = self._values[P.ENCODER_MISSED_STEPS_MAX_X + index]
        if index == 2:
            allowed = 5 + missed_max // spm
            code, self._home_missed[2] = await self._homing_move(2, q)
            await self._homing_reports(2, q, code)
            if self._estopped or self._abort_requested:
                return code
        else:
            allowed = 20 + (missed_max * 3) // spm
        away = round(self._home_direction(index) * -HOMING_AWAY_MM * spm)
        code = await self._move({index: 0}, q)
        good = 0
        while not (self._estopped or self._abort_requested):
            code = await self._move({index: away}, q)
            if self._estopped or self._abort_requested:
                break
            code, self._home_missed[index] = await self._homing_move(index, q)
            await self._homing_reports(index, q, code)
            if self._estopped or self._abort_requested:
                break
            self._say("homing displaced " + " ".join(
                f"{AXES[i].upper()} {self._home_missed[i]} / {self._home_missed[i] // spm}"
                for i in range(3)))
            if self._home_missed[index] // spm < allowed:
                good += 1
                if good >= GOOD_HOMINGS:
                    self._steps[index] = 0
                    break
            else:
                good = 0
                if index < 2:
                    await self._sleep(HOMING_PAUSE_S)  # input waits in the buffer meanwhile
        return code

    async def _homing_reports(self, index: int, q: int, code: int) -> None:
        await self._motion_reports(q, code, homed=index)

    # -- command handlers --------------------------------------------------------------------

    async def _g00(self, command: FirmwareCommand) -> int:
        q = self._q
        targets: dict[int, int] = {}
        speeds: dict[int, float] = {}
        for index, (letter, speed_letter) in enumerate((("X", "A"), ("Y", "B"), ("Z", "C"))):
            spm = self._spm(index)
            dest = round(command.get(letter, 0.0) * spm)  # an axis left out is taken as 0
            clamped = self._clamp(index, dest)
            if clamped != dest:
                self._emit(Report(15 + index, ((letter, clamped / spm),), q))
            targets[index] = clamped
            speed = command.get(speed_letter, 0.0)
            if speed > 0:
                speeds[index] = speed
        return await self._move(targets, q, speeds)

    def _clamp(self, index: int, dest: int) -> int:
        values, axis = self._values, AXES[index]
        home_up = values[P.axis_param(P.HOME_UP_X, axis)] == 1
        length = values[P.axis_param(P.AXIS_NR_STEPS_X, axis)]
        if values[P.axis_param(P.STOP_AT_HOME_X, axis)] == 1:
            dest = min(dest, 0) if home_up else max(dest, 0)
        if values[P.axis_param(P.STOP_AT_MAX_X, axis)] == 1 and length > 0:
            dest = max(dest, -length) if home_up else min(dest, length)
        return dest

    async def _g28(self, command: FirmwareCommand) -> int:
        for index in (2, 1, 0):
            code = await self._move({index: 0}, self._q)
            if code != ERROR_NONE:
                return code
        return ERROR_NONE

    async def _home_x(self, command: FirmwareCommand) -> int:
        return await self._home(0, self._q)

    async def _home_y(self, command: FirmwareCommand) -> int:
        return await self._home(1, self._q)

    async def _home_z(self, command: FirmwareCommand) -> int:
        return await self._home(2, self._q)

    async def _calibrate(self, index: int, q: int) -> int:
        """Measure the axis: home, drive to the far end until found, store its length, home."""
        code, _ = await self._homing_move(index, q)
        await self._homing_reports(index, q, code)
        if code != ERROR_NONE:
            return code
        run = self._make_run(index, -(10**9) if index == 2 else 10**9)
        code, detected = await self._motion_run([run], q, homing=True)
        length = abs(round(self._physical_mm[index] * run.steps_per_mm))
        if code == ERROR_NONE and detected == index:
            param = P.AXIS_NR_STEPS_X + index
            self._values[param] = length
            self._eeprom[param] = length
            self._steps[index] = length * (-1 if index == 2 else 1)
        await self._motion_reports(q, code)
        if code != ERROR_NONE:
            return code
        self._emit(Report.of(R_PARAM_CALIBRATED, q=q, P=P.AXIS_NR_STEPS_X + index, V=length))
        code, _ = await self._homing_move(index, q)
        await self._homing_reports(index, q, code)
        return code

    async def _calibrate_x(self, command: FirmwareCommand) -> int:
        return await self._calibrate(0, self._q)

    async def _calibrate_y(self, command: FirmwareCommand) -> int:
        return await self._calibrate(1, self._q)

    async def _calibrate_z(self, command: FirmwareCommand) -> int:
        return await self._calibrate(2, self._q)

    async def _f09(self, command: FirmwareCommand) -> int:
        self._estopped = False
        return ERROR_NONE

    async def _f20(self, command: FirmwareCommand) -> int:
        for spec in P.SPECS:
            self._emit(Report.of(R_PARAM, q=self._q, P=spec.id, V=self._values[spec.id]))
        self._emit(Report.of(R_PARAMS_DONE, q=self._q))
        return ERROR_NONE

    async def _f21(self, command: FirmwareCommand) -> int:
        pid = int(command.get("P"))
        if pid not in self._values:
            self._say("Error: invalid parameter id")
            return ERROR_NONE
        self._emit(Report.of(R_PARAM, q=self._q, P=pid, V=self._values[pid]))
        return ERROR_NONE

    async def _f22(self, command: FirmwareCommand) -> int:
        pid, value = int(command.get("P")), int(command.get("V"))
        if pid not in self._values:
            self._say("Error: invalid parameter id")
            return ERROR_NONE
        self._values[pid] = value
        self._eeprom[pid] = value
        self._emit(Report.of(R_PARAM, q=self._q, P=pid, V=value))
        return ERROR_NONE

    def _write_pin(self, pin: int, value: int, mode: int, at_s: float | None = None) -> None:
        """PinControl::writeValue: pins 1-52, mode 0 or 1; anything else does nothing.
        `at_s`: the firmware time the write is due at (default: when the command's line
        completed, as the firmware writes microseconds later; a loaded host at a high time
        scale takes firmware seconds to get here, and a guard tick counted in between would
        cut a guarded output short)."""
        if pin in WRITABLE_PINS and mode in (0, 1):
            when = min(self._line_done_s if at_s is None else at_s, self.now_s())
            self.pins.write(pin, value, ValueMode(mode), "command", when)

    async def _f41(self, command: FirmwareCommand) -> int:
        self._write_pin(int(command.get("P")), int(command.get("V")), int(command.get("M")))
        return ERROR_NONE

    async def _f42(self, command: FirmwareCommand) -> int:
        pin, mode = int(command.get("P")), int(command.get("M"))
        if 0 <= pin < 70 and mode in (0, 1):
            self._emit(Report.of(R_PIN, q=self._q, P=pin, V=self.pins.read(pin, ValueMode(mode))))
        return ERROR_NONE

    async def _f43(self, command: FirmwareCommand) -> int:
        pin, mode = int(command.get("P")), int(command.get("M"))
        if 0 <= pin < 70:
            self.pins.set_mode(pin, PinMode(mode) if mode in (0, 1, 2) else PinMode.OUTPUT)
        return ERROR_NONE

    async def _f44(self, command: FirmwareCommand) -> int:
        pin, mode = int(command.get("P")), int(command.get("M"))
        self._write_pin(pin, int(command.get("V")), mode)
        until = self._line_done_s + command.get("T") / 1000.0
        await self._sleep(command.get("T") / 1000.0)  # delay(): the input is not read
        # stamped with the firmware time it is due at: the event loop may wake late, which
        # a high time scale would turn into firmware seconds the real board never loses
        self._write_pin(pin, int(command.get("W")), mode, at_s=until)
        return ERROR_NONE

    async def _f61(self, command: FirmwareCommand) -> int:
        pin = int(command.get("P"))
        self.pins.set_servo(pin, int(command.get("V")), self._line_done_s)  # others: ignored
        return ERROR_NONE

    async def _f81(self, command: FirmwareCommand) -> int:
        self._emit_line("home")
        self._emit(self._end_stops(self._q))
        for pin in F81_PINS:
            self._pin_value_report(pin, self._q)
        return ERROR_NONE

    async def _f82(self, command: FirmwareCommand) -> int:
        self._emit(self._position_report(R_POSITION, self._q))
        return ERROR_NONE

    async def _f83(self, command: FirmwareCommand) -> int:
        self._emit(Report(R_VERSION, (), self._q, self.version))
        return ERROR_NONE

    async def _f84(self, command: FirmwareCommand) -> int:
        said = []
        for index, letter in enumerate("XYZ"):
            if command.get(letter) == 1:
                said.append(f"R99 Will zero {letter}")
                self._pending_zero.add(index)
        self._emit_line(f"{''.join(said)} Q{self._q}", R_DEBUG if said else None)
        return ERROR_NONE


@dataclass
class EmulatorOptions:
    """Keyword arguments for FirmwareEmulator, as plain data (for the CLI and subprocesses)."""

    time_scale: float = 1.0
    version: str = DEFAULT_VERSION
    heartbeat_s: float = HEARTBEAT_S
    geometry: Geometry = field(default_factory=Geometry)
    reset_on_open: bool = False

    def build(self) -> FirmwareEmulator:
        """A new emulator with these options."""
        return FirmwareEmulator(
            time_scale=self.time_scale,
            version=self.version,
            geometry=self.geometry,
            heartbeat_s=self.heartbeat_s,
            reset_on_open=self.reset_on_open,
        )
