"""A behavioural emulator of the FarmBot Arduino / Farmduino firmware 6.6.x.

It is the other side of the wire: bytes from the host go in through `feed()`, the
firmware's lines come out through the writer given to `connect_output()`. It knows nothing
of the transport; `pty_server` serves it on a pseudo-terminal. It runs as tasks of the
asyncio event loop it is started in (`await emulator.start()`).

What it reproduces (byte for byte where the protocol reference gives the format):

- the boot banner with the parameter dump, `R88` until `F22 P2 V1`, 5 s idle heartbeats
  (`R00` or `R87`, `R82`, `R84`, `R85`, `R81`, `R88` while not configured), parameter
  defaults and writes (F20-F22, kept over a reset only with USE_EEPROM = 1), `R83`;
- per command `R08 *<line>*`, `R01`, `R02` or `R03 V<code>`, tagged `Q<q>`; `R09` for
  unknown or unimplemented commands; one command in flight (input arriving meanwhile is
  dropped; `E` and `@` are acted on anywhere);
- moves timed by the firmware's speed profile (`motion`), with `R05`, `R04` and `R82`
  reports while moving, clamping (stop at home / at max, axis lengths, R15-R17), homing
  (through the encoders or the end stops: without either it runs into its timeout), axis
  length calibration, `G28`, `F84`;
- emergency stop (`R87`, written pins back to 0, servos detached, only F09, F20-F22 and
  F81-F83 run), `F09`, abort with `@`;
- pins (`pins.PinBank`): writes, reads, modes, servos on 4, 5, 6 and 11, the pin guard;
- a physical carriage per axis (hard stops at 0 and the axis length, jams on demand), so a
  reset loses the position and homing finds the real home again;
- faults on demand (`faults`): drop or garble a reply, corrupt a command on its way in,
  reset in the middle of a move, stall an axis, time out, stop answering.

Inferences (behaviour the reference does not give; chosen to be plausible and consistent):
`R09 Q<q>` carries the tag; unknown parameter ids and pins get `R03 V14`; `@` gives `R86`
then `R03 V5`; clamp reports read `R15 X<mm>`; `R61` lines for the pins in parameters 198 /
199 follow `R81` in the heartbeat; the Z2 speed parameters apply to Z moves going up; a
still X or Y axis reports `R05 4` once and a still Z nothing (as in the transcript); R04 /
R82 come every 0.42 firmware s (the firmware counts loop passes); only stalls are retried;
a stall is noticed after missed-steps-max + 1 steps past the obstacle (no decay); `E`
also ends an `F44` wait; the pin guard acts silently; input during boot is lost.

Time: firmware durations (a move's profile, the 5 s heartbeat, timeouts, pauses) pass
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
    CodecError,
    ParsedCommand,
    Report,
    parse_command,
)
from drivers.farmbot.errors import (
    AXES,
    ERROR_ABORT,
    ERROR_EMERGENCY_STOP,
    ERROR_INVALID_COMMAND,
    ERROR_NONE,
    ERROR_STALL,
    ERROR_STALL_X,
    ERROR_TIMEOUT,
)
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
BOOT_S = 0.14  # from reset to the first banner line, firmware s
REPORT_PAUSE_S = 0.1  # the pauses around a move's final reports, firmware s
BUSY_FIRST_S, POSITION_FIRST_S, REPORT_PERIOD_S = 0.09, 0.20, 0.42  # R04 / R82 while moving
MAX_TICKS = 100_000  # bound on R04 / R82 pairs planned for one motion

ESTOP_ALLOWED = frozenset({"F09", "F20", "F21", "F22", "F81", "F82", "F83"})
CONFIG_GATED = frozenset({"G00", "G28", "F11", "F12", "F13", "F14", "F15", "F16"})
RETRYABLE = frozenset({ERROR_STALL, ERROR_STALL_X, ERROR_STALL_X + 1, ERROR_STALL_X + 2})
BANNER_BEFORE = ("Serial connection started", "Set input/output", "Read parameters")
BANNER_AFTER = (
    "Load movement settings",
    "Set motor enables off",
    "Start pin guard",
    "Start interrupt",
    "Check homing on boot",
    "ARDUINO STARTUP COMPLETE",
)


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

    def travel_mm(self, index: int) -> tuple[float, float]:
        """(low, high) hard stops of axis `index` in mm."""
        if index == 2:
            return (-self.z_length_mm, 0.0)
        return (0.0, (self.x_length_mm, self.y_length_mm)[index])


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


class Faults:
    """Faults on demand, for tests. Each applies to the emulator it belongs to."""

    def __init__(self, emulator: FirmwareEmulator) -> None:
        self._emulator = emulator
        self.drop: list[tuple[int, int]] = []  # (report code, remaining count)
        self.garble: list[tuple[int | None, int]] = []
        self.reset_at_fraction: float | None = None
        self.jams_mm: dict[int, list[float]] = {}
        self.timeout_axes: set[int] = set()
        self.corruptions: list[tuple[str, str]] = []
        self.answering = True

    def drop_reply(self, code: int = R_DONE, count: int = 1) -> None:
        """Do not send the next `count` reports with code `code` (R02 by default)."""
        self.drop.append((code, count))

    def garble_reply(self, code: int | None = None, count: int = 1) -> None:
        """Corrupt the next `count` lines with code `code` (any line when None) on the wire."""
        self.garble.append((code, count))

    def reset_mid_move(self, fraction: float = 0.5) -> None:
        """Reset the board when the next move has done `fraction` (0-1) of its stepping time."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError("fraction must be within 0..1")
        self.reset_at_fraction = fraction

    def stall_axis(self, axis: str, at_mm: float | None = None) -> None:
        """Jam `axis` at physical `at_mm` (the carriage's current place when None).

        With the axis's encoder enabled the firmware notices the missed steps (`R03 V31`-33
        after its retries); without, it steps on and its position is silently wrong.
        """
        index = P.AXIS_INDEX[axis]
        where = self._emulator.physical_position_mm[index] if at_mm is None else at_mm
        self.jams_mm.setdefault(index, []).append(where)

    def clear_stalls(self) -> None:
        """Remove every jam."""
        self.jams_mm.clear()

    def time_out_next_move(self, axis: str) -> None:
        """The next move of `axis` does not step (a hung driver): `R71`-73, then `R03 V2`."""
        self.timeout_axes.add(P.AXIS_INDEX[axis])

    def corrupt_input(self, old: str, new: str) -> None:
        """Line noise towards the board: the next line holding `old` is read with `new`."""
        self.corruptions.append((old, new))

    def stop_answering(self) -> None:
        """The board hangs: input is ignored and nothing is sent until resume_answering()."""
        self.answering = False

    def resume_answering(self) -> None:
        """End stop_answering() (the board goes on from where it hung)."""
        self.answering = True

    def clear(self) -> None:
        """Remove every fault."""
        self.drop.clear()
        self.garble.clear()
        self.reset_at_fraction = None
        self.jams_mm.clear()
        self.timeout_axes.clear()
        self.corruptions.clear()
        self.answering = True

    def _take(self, rules: list[tuple[int | None, int]] | list[tuple[int, int]], code: int) -> bool:
        for n, (want, left) in enumerate(rules):
            if want is None or want == code:
                if left <= 1:
                    del rules[n]
                else:
                    rules[n] = (want, left - 1)
                return True
        return False


def garble(line: bytes) -> bytes:
    """The kind of damage line noise does: high bits set on two bytes, and a stray byte."""
    data = bytearray(line)
    for n in (1, 2):
        if n < len(data) - 2:
            data[n] |= 0x80
    data.insert(min(4, len(data) - 2), 0xFF)
    return bytes(data)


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
    ) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = time_scale
        self.version = version
        self.geometry = geometry or Geometry()
        self.heartbeat_s = heartbeat_s
        self.pins = PinBank()
        self.faults = Faults(self)
        self.received: list[str] = []  # every command line the firmware read, as received
        self.sent: deque[str] = deque(maxlen=20000)  # every line sent (before fault damage)
        self.boots = 0
        self._write: Callable[[bytes], None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._epoch = 0.0
        self._values: dict[int, int] = dict(P.DEFAULTS)
        self._eeprom: dict[int, int] = dict(P.DEFAULTS)
        self._steps = [0, 0, 0]
        self._physical_mm = list(self.geometry.start_mm)
        self._estopped = False
        self._state = "off"  # off, booting, idle, busy
        self._line = bytearray()
        self._pending: str | None = None
        self._line_ready = asyncio.Event()
        self._interrupt = asyncio.Event()
        self._interrupt_reason: str | None = None
        self._q = 0
        self._motion: _Motion | None = None
        self._main: asyncio.Task[None] | None = None
        self._last_activity = 0.0
        self._guard_timers: dict[int, asyncio.TimerHandle] = {}
        self._pulse_due: dict[int, float] = {}  # pin -> firmware time its F44 pulse ends
        self._motion_hooks: list[Callable[[tuple[float, float, float]], None]] = []
        self._handlers: dict[str, Callable[[ParsedCommand], Awaitable[int]]] = {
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
        self._cancel_guards()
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
        self._cancel_guards()
        self._power_on()

    def feed(self, data: bytes) -> None:
        """Bytes from the host, as they arrive on the wire."""
        if self._state in ("off", "booting") or not self.faults.answering:
            return
        assert self._loop is not None
        self._last_activity = self._loop.time()
        for byte in data:
            if byte == 0x45:  # E
                self._emergency_stop()
            elif byte == 0x40:  # @
                self._abort()
            elif self._state != "idle" or self._pending is not None:
                continue  # the firmware drops input that arrives during a command
            elif byte == 0x0A:
                line = self._line.decode("ascii", "replace")
                self._line.clear()
                if line.strip():
                    self._take_line(line)
            else:
                self._line.append(byte)
                if len(self._line) >= MAX_INPUT_CHARS:
                    line = self._line.decode("ascii", "replace")
                    self._line.clear()
                    self._take_line(line)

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
        line = report.format()
        self.sent.append(line)
        if not self.faults.answering:
            return
        if self.faults._take(self.faults.drop, report.code):
            log.debug("fault: dropped %r", line)
            return
        data = (line + "\r\n").encode("ascii")
        if self.faults._take(self.faults.garble, report.code):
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

    def _heartbeat(self) -> None:
        self._emit(Report.of(R_ESTOPPED if self._estopped else R_IDLE, q=0))
        for code in (R_POSITION, R_ENCODERS_MM, R_ENCODERS_RAW):
            self._emit(self._position_report(code, 0))
        self._emit(self._end_stops(0))
        for param in (P.PIN_REPORT_1, P.PIN_REPORT_2):
            pin = self._values[param]
            if pin:
                value = self.pins.read(pin, ValueMode.ANALOG)
                self._emit(Report.of(R_PIN_REPORT, q=0, P=pin, V=value))
        if not self.config_ok:
            self._emit(Report.of(R_NOT_CONFIGURED, q=0))

    # -- main loop ---------------------------------------------------------------------------

    def _power_on(self) -> None:
        assert self._loop is not None
        self._state = "booting"
        self._values = dict(self._eeprom) if self._eeprom[P.USE_EEPROM] == 1 else dict(P.DEFAULTS)
        self._steps = [0, 0, 0]
        self._estopped = False
        self._line.clear()
        self._pending = None
        self._interrupt.clear()
        self._interrupt_reason = None
        self._motion = None
        self._q = 0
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
        assert self._loop is not None
        self._last_activity = self._loop.time()
        period_s = self.heartbeat_s / self.time_scale
        while True:
            if self._pending is None:
                now = self._loop.time()
                due = self._last_activity + period_s
                if now >= due:
                    self._heartbeat()
                    self._last_activity = now
                    continue
                self._line_ready.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._line_ready.wait(), due - now)
                continue
            line, self._pending = self._pending, None
            await self._execute(line)
            self._last_activity = self._loop.time()

    async def _home_at_boot(self) -> None:
        for index in (2, 1, 0):
            if self._values[P.HOME_AT_BOOT_X + index]:
                self._state = "busy"
                await self._home(index, q=0)

    def _take_line(self, line: str) -> None:
        for n, (old, new) in enumerate(self.faults.corruptions):
            if old in line:
                line = line.replace(old, new, 1)
                del self.faults.corruptions[n]
                break
        self._pending = line
        self._line_ready.set()

    async def _execute(self, raw: str) -> None:
        self._state = "busy"
        self.received.append(raw)
        self._interrupt.clear()
        self._interrupt_reason = None
        self._emit(Report(R_ECHO, text=raw))
        try:
            command = parse_command(raw)
        except CodecError:
            self._finish(Report.of(R_INVALID, q=0))
            return
        self._q = q = command.q
        handler = self._handlers.get(command.code)
        if handler is None:
            self._finish(Report.of(R_INVALID, q=q))
            return
        if self._estopped and command.code not in ESTOP_ALLOWED:
            self._finish(Report.of(R_ESTOPPED, q=q))
            return
        if not self.config_ok and command.code in CONFIG_GATED:
            self._finish(Report.of(R_NOT_CONFIGURED, q=q))
            return
        attempts = 0
        while True:
            if attempts:
                self._emit(Report.of(R_RETRY, q=q))
            self._emit(Report.of(R_STARTED, q=q))
            code = await handler(command)
            attempts += 1
            if code in RETRYABLE and attempts <= self._values[P.MOV_NR_RETRY]:
                continue
            break
        if code and command.code in CONFIG_GATED and self._values[P.E_STOP_ON_MOV_ERR] == 1:
            self._estopped = True
        if code == ERROR_NONE:
            self._finish(Report.of(R_DONE, q=q))
        else:
            self._finish(Report.of(R_ERROR, q=q, V=code))

    def _finish(self, report: Report) -> None:
        self._state = "idle"
        self._q = 0
        self._emit(report)

    # -- E and @ -----------------------------------------------------------------------------

    def _emergency_stop(self) -> None:
        busy = self._state == "busy"
        if busy and not self._estopped:
            self._emit(Report.of(R_ESTOPPED, q=self._q))
        if not self._estopped:
            self._estopped = True
            for pin in self.pins.emergency_stop(self.now_s()):
                self._emit(Report.of(R_PIN, q=self._q, P=pin, V=0))
            self._cancel_guards()
        if busy:
            self._interrupt_reason = "estop"
            self._interrupt.set()

    def _abort(self) -> None:
        if self._state == "busy" and self._motion is not None and self._interrupt_reason is None:
            self._emit(Report.of(R_ABORTED, q=self._q))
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
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._interrupt.wait(), remaining)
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
            direction = 1 if index == 2 else -1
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
        """Step `runs` (one per axis, in X, Y, Z order) with the firmware's reports.

        Returns (error code, index of the axis whose stall/home detection ended it).
        """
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
            elif kind == "detect":
                stop_t, detected = t, index
                if not homing:
                    self._say(f"deactivate motor {AXES[index].upper()} due to missed steps")
                    code = ERROR_STALL_X + index
                break
            elif kind == "timeout":
                self._emit(Report.of(71 + index, q=q))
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
        return code, detected

    async def _motion_reports(self, q: int, code: int) -> None:
        """The reports after the motors stopped, as the firmware prints them."""
        self._say("stopped")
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

    async def _home(self, index: int, q: int) -> int:
        """Find home on one axis: drive towards 0 until the encoder or the end stop says so."""
        run = self._make_run(index, 0, homing=True)
        code, detected = await self._motion_run([run], q, homing=True)
        if code == ERROR_NONE and detected == index:
            self._steps[index] = 0
        await self._motion_reports(q, code)
        if code == ERROR_NONE:
            self._emit(Report.of(11 + index, q=q))
        return code

    # -- command handlers --------------------------------------------------------------------

    async def _g00(self, command: ParsedCommand) -> int:
        q = command.q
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

    async def _g28(self, command: ParsedCommand) -> int:
        for index in (2, 1, 0):
            code = await self._move({index: 0}, command.q)
            if code != ERROR_NONE:
                return code
        return ERROR_NONE

    async def _home_x(self, command: ParsedCommand) -> int:
        return await self._home(0, command.q)

    async def _home_y(self, command: ParsedCommand) -> int:
        return await self._home(1, command.q)

    async def _home_z(self, command: ParsedCommand) -> int:
        return await self._home(2, command.q)

    async def _calibrate(self, index: int, q: int) -> int:
        """Measure the axis: home, drive to the far end until found, store its length, home."""
        code = await self._home(index, q)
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
        return await self._home(index, q)

    async def _calibrate_x(self, command: ParsedCommand) -> int:
        return await self._calibrate(0, command.q)

    async def _calibrate_y(self, command: ParsedCommand) -> int:
        return await self._calibrate(1, command.q)

    async def _calibrate_z(self, command: ParsedCommand) -> int:
        return await self._calibrate(2, command.q)

    async def _f09(self, command: ParsedCommand) -> int:
        self._estopped = False
        return ERROR_NONE

    async def _f20(self, command: ParsedCommand) -> int:
        for spec in P.SPECS:
            self._emit(Report.of(R_PARAM, q=command.q, P=spec.id, V=self._values[spec.id]))
        self._emit(Report.of(R_PARAMS_DONE, q=command.q))
        return ERROR_NONE

    async def _f21(self, command: ParsedCommand) -> int:
        pid = int(command.get("P"))
        if pid not in self._values:
            return ERROR_INVALID_COMMAND
        self._emit(Report.of(R_PARAM, q=command.q, P=pid, V=self._values[pid]))
        return ERROR_NONE

    async def _f22(self, command: ParsedCommand) -> int:
        pid, value = int(command.get("P")), int(command.get("V"))
        if pid not in self._values:
            return ERROR_INVALID_COMMAND
        self._values[pid] = value
        self._eeprom[pid] = value
        self._emit(Report.of(R_PARAM, q=command.q, P=pid, V=value))
        return ERROR_NONE

    def _pin_of(self, command: ParsedCommand) -> int | None:
        pin = int(command.get("P"))
        return pin if 0 <= pin < 70 else None

    async def _f41(self, command: ParsedCommand) -> int:
        pin = self._pin_of(command)
        if pin is None:
            return ERROR_INVALID_COMMAND
        mode = ValueMode.ANALOG if int(command.get("M")) == 1 else ValueMode.DIGITAL
        self._write_pin(pin, int(command.get("V")), mode, "command")
        return ERROR_NONE

    def _write_pin(self, pin: int, value: int, mode: ValueMode, cause: str,
                   at_s: float | None = None) -> None:
        written = self.pins.write(pin, value, mode, cause,
                                  self.now_s() if at_s is None else min(at_s, self.now_s()))
        self._guard(pin, written)

    def _guard(self, pin: int, value: int) -> None:
        """The pin guard: a guarded pin left active past its timeout is forced inactive."""
        assert self._loop is not None
        for base in P.PIN_GUARD_BASES:
            if pin == 0 or self._values[base] != pin:
                continue
            timer = self._guard_timers.pop(pin, None)
            if timer is not None:
                timer.cancel()
            active = self._values[base + 2]
            timeout_s = self._values[base + 1]
            if value == active and timeout_s > 0:
                self._guard_timers[pin] = self._loop.call_later(
                    timeout_s / self.time_scale, self._guard_expired, pin, 1 - active,
                    self.now_s() + timeout_s,
                )

    def _guard_expired(self, pin: int, inactive: int, due_s: float) -> None:
        self._guard_timers.pop(pin, None)
        pulse_end = self._pulse_due.get(pin)
        if pulse_end is not None and pulse_end <= due_s:
            return  # an F44 on this pin ends first in firmware time: a late loop woke us early
        self.pins.write(pin, inactive, ValueMode.DIGITAL, "pin_guard", min(due_s, self.now_s()))

    def _cancel_guards(self) -> None:
        for timer in self._guard_timers.values():
            timer.cancel()
        self._guard_timers.clear()

    async def _f42(self, command: ParsedCommand) -> int:
        pin = self._pin_of(command)
        if pin is None:
            return ERROR_INVALID_COMMAND
        mode = ValueMode.ANALOG if int(command.get("M")) == 1 else ValueMode.DIGITAL
        self._emit(Report.of(R_PIN, q=command.q, P=pin, V=self.pins.read(pin, mode)))
        return ERROR_NONE

    async def _f43(self, command: ParsedCommand) -> int:
        pin = self._pin_of(command)
        mode = int(command.get("M"))
        if pin is None or mode not in (0, 1, 2):
            return ERROR_INVALID_COMMAND
        self.pins.set_mode(pin, PinMode(mode))
        return ERROR_NONE

    async def _f44(self, command: ParsedCommand) -> int:
        pin = self._pin_of(command)
        if pin is None:
            return ERROR_INVALID_COMMAND
        mode = ValueMode.ANALOG if int(command.get("M")) == 1 else ValueMode.DIGITAL
        self._write_pin(pin, int(command.get("V")), mode, "command")
        until = self.now_s() + command.get("T") / 1000.0
        self._pulse_due[pin] = until
        try:
            if await self._sleep_until(until):
                return self._interrupt_code()
        finally:
            self._pulse_due.pop(pin, None)
        # stamped with the firmware time it is due at: the event loop may wake late, which
        # a high time scale would turn into firmware seconds the real board never loses
        self._write_pin(pin, int(command.get("W")), mode, "command", at_s=until)
        return ERROR_NONE

    async def _f61(self, command: ParsedCommand) -> int:
        pin = int(command.get("P"))
        self.pins.set_servo(pin, int(command.get("V")), self.now_s())  # other pins: ignored
        return ERROR_NONE

    async def _f81(self, command: ParsedCommand) -> int:
        self._emit(self._end_stops(command.q))
        return ERROR_NONE

    async def _f82(self, command: ParsedCommand) -> int:
        self._emit(self._position_report(R_POSITION, command.q))
        return ERROR_NONE

    async def _f83(self, command: ParsedCommand) -> int:
        self._emit(Report(R_VERSION, (), command.q, self.version))
        return ERROR_NONE

    async def _f84(self, command: ParsedCommand) -> int:
        for index, letter in enumerate("XYZ"):
            if int(command.get(letter)) == 1:
                self._steps[index] = 0
        return ERROR_NONE


@dataclass
class EmulatorOptions:
    """Keyword arguments for FirmwareEmulator, as plain data (for the CLI and subprocesses)."""

    time_scale: float = 1.0
    version: str = DEFAULT_VERSION
    heartbeat_s: float = HEARTBEAT_S
    geometry: Geometry = field(default_factory=Geometry)

    def build(self) -> FirmwareEmulator:
        """A new emulator with these options."""
        return FirmwareEmulator(
            time_scale=self.time_scale,
            version=self.version,
            geometry=self.geometry,
            heartbeat_s=self.heartbeat_s,
        )
