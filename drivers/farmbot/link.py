"""The asyncio serial link to the FarmBot firmware 6.6.x.

This module is long on purpose: the connection's state machine, the one command in flight,
its recovery and the e-stop that must hold in every state share every piece of one
connection's state; split, each part would reach into the others.

One `FarmbotLink` owns one serial port (`serial:///dev/serial/by-id/...`, a device path,
or an emulator's pty). It opens the port exclusively and without asserting DTR (an
Arduino resets on DTR and loses its position), and runs a connection state machine:

    CONNECTING   open the port; wait for the banner or a heartbeat (or probe with F83)
    CONFIGURING  the configured outputs to their safe states, read back (F43, F41, F42;
                 servos F61) before anything else; upload the parameters (F22), then
                 `F22 P2 V1`, check the version (F83), home the axes configured to home
                 at start
    READY        commands run, one at a time
    ESTOPPED     after `emergency_stop()` or an e-stop the firmware reports: only F09,
                 F20-F22 and F81-F83 are sent until `unlock()`
    FAULT        the firmware is unusable (wrong version, or it stopped answering)
    CLOSED       after `close()`

A firmware reset (its banner, or `R88` while configured) at any time sends it back through
CONFIGURING; a lost port (USB unplugged) back to CONNECTING, with back-off. Either way the
position is marked unknown until the axes are homed again (`known_axes`).

Commands: exactly one in flight, tagged with a rolling `Q` (1..999); the `R08` echo is
checked; the reply timeout of a move follows from its length and the configured speeds,
and a move or a homing is waited for as long as the firmware keeps reporting on it (a
homing within `homing_timeout_s`). `R03` codes raise typed errors (errors.py). When a
reply is lost, a move is never sent again: the position is queried and decides; reads and
idempotent writes are sent once more after a probe. An echo that differs from the line
sent fails the command (EchoMismatch); for a motion or an output command (pin write,
pulse, servo), sent or read, the link sends `E` at once, since the firmware may be moving
somewhere else or driving an output it was not told to (a motor-off write read as
motor-on); the e-stop zeroes every pin the firmware wrote. When the link gives up on a command that
is still running it first stops the firmware (`E`, then `@`) and waits to see it stop
(GaveUp); a firmware that answers nothing any more gets no further command on that port.

The firmware reads its input only between commands and inside its movement loop, and
throws away what came during any other command. So no command sent here blocks it for
long (no multi-second `F44`), and `emergency_stop()` writes `E` at once, bypassing the
queue, from any state, and again as soon as the command in flight ends, and then probes
until the firmware says it is e-stopped (`R87`): the e-stop holds in every state.
`F84` zeroes take effect only at the firmware's next idle report: `set_zero()` waits for
it and checks the position. Every line in and out is logged at DEBUG on the logger
"drivers.farmbot.trace".

Moves are not public here: `gantry.Gantry` sends them, after checking its soft limits.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import time
import urllib.parse
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TypeVar

import serial
import serial_asyncio_fast

from drivers.farmbot import params as P
from drivers.farmbot.codec import (
    R_DEBUG,
    R_DONE,
    R_ECHO,
    R_END_STOPS,
    R_ERROR,
    R_ESTOPPED,
    R_HOMED_X,
    R_IDLE,
    R_INVALID,
    R_NOT_CONFIGURED,
    R_PARAM,
    R_PIN,
    R_POSITION,
    R_STARTED,
    R_TIMEOUT_X,
    R_VERSION,
    CodecError,
    Command,
    Position,
    Report,
    decode_line,
    is_plain_firmware_line,
    parse_report,
    position_of,
    split_lines,
)
from drivers.farmbot.errors import (
    AXES,
    EchoMismatch,
    EmergencyStopped,
    FarmbotError,
    FirmwareReset,
    FirmwareUnresponsive,
    GaveUp,
    InvalidCommand,
    LinkLost,
    MoveUnconfirmed,
    NotConfigured,
    ReplyLost,
    UnsupportedFirmware,
    ZeroNotApplied,
    error_for_code,
)
from drivers.farmbot.motion import axis_profile, move_duration_s
from drivers.farmbot.pins import SERVO_PINS, PinMode, ValueMode, check_pin

T = TypeVar("T")
log = logging.getLogger(__name__)
trace = logging.getLogger("drivers.farmbot.trace")

MOTION_CODES = frozenset({"G00", "G28", "F11", "F12", "F13", "F14", "F15", "F16"})
OUTPUT_CODES = frozenset({"F41", "F44", "F61"})  # they drive a pin or a servo
HOMING_CODES = frozenset({"F11", "F12", "F13", "F14", "F15", "F16"})
WRITABLE_PINS = range(1, 53)  # the firmware's F41 / F44 write pins 1-52 only
MAX_DEAF_S = 0.05  # no command may leave the firmware deaf to E longer (real time)
ESTOP_PROBE = Command.make("F42", P=13, M=0)  # harmless when live, R87 when e-stopped
INVALID_PARAMETER = "Error: invalid parameter id"
BANNER_FIRST = "Serial connection started"
BANNER_LAST = "ARDUINO STARTUP COMPLETE"
ESTOP_ALLOWED = frozenset({"F09", "F20", "F21", "F22", "F81", "F82", "F83"})
Q_FIRST, Q_LAST = 1, 999
LINK_ESTOP_CAUSES = frozenset({"gave up", "echo mismatch"})  # e-stops the link made itself
MAX_LINE_BYTES = 1024  # longer input without a line end is noise, not firmware output


class LinkState(enum.Enum):
    """The link's connection state (see the module docstring)."""

    CONNECTING = "connecting"
    CONFIGURING = "configuring"
    READY = "ready"
    ESTOPPED = "e-stopped"
    FAULT = "fault"
    CLOSED = "closed"


@dataclass(frozen=True)
class LinkConfig:
    """How to reach and configure the firmware. Durations are real seconds.

    `parameters` (id -> value) are uploaded after every reset, over the firmware defaults;
    `home_at_start` are the axes homed at every configuration, in that order (Z first
    lifts the tool before X and Y move). `time_scale` is the firmware clock's speed-up
    (1 for a board; an emulator's time scale otherwise): timeouts are divided by it.
    `homing_timeout_s` (firmware s) bounds one homing (F11-F16), however long the firmware
    keeps working on it; `idle_report_s` is the firmware's idle report period (the wait
    for an F84 zero); `stop_timeout_s` how long to wait to see the firmware stop after
    giving up on a command; `estop_retry_s` the period of `E` while an e-stop is not yet
    confirmed and the firmware does not answer the probe.
    `safe_pins` (pin -> digital value) and `safe_servos` (servo pin -> degrees) are the
    safe states of what the board drives (a blade's motor off, a valve closed, servos
    stowed): written first on every fresh link, before the parameters and any move, the
    pins read back; a pin that does not read back its safe value fails the configuration.
    """

    port: str
    parameters: Mapping[int, int] = field(default_factory=dict)
    safe_pins: Mapping[int, int] = field(default_factory=dict)
    safe_servos: Mapping[int, int] = field(default_factory=dict)
    home_at_start: tuple[str, ...] = ()
    version_prefix: str = "6.6."
    baudrate: int = 115200
    time_scale: float = 1.0
    first_line_timeout_s: float = 2.0
    banner_timeout_s: float = 5.0
    command_timeout_s: float = 2.0
    move_margin_s: float = 2.0
    move_factor: float = 1.5
    reconnect_min_s: float = 0.2
    reconnect_max_s: float = 30.0
    homing_timeout_s: float = 300.0
    idle_report_s: float = 5.0
    stop_timeout_s: float = 2.0
    estop_retry_s: float = 0.5

    def __post_init__(self) -> None:
        for axis in self.home_at_start:
            if axis not in AXES:
                raise ValueError(f"home_at_start: not an axis: {axis!r}")
        if self.time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        for name in ("homing_timeout_s", "idle_report_s", "stop_timeout_s", "estop_retry_s",
                     "command_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        normalized = {P.param_id(key): int(value) for key, value in self.parameters.items()}
        object.__setattr__(self, "parameters", normalized)  # ids, whatever the keys were
        for pin, value in self.safe_pins.items():
            _check_writable(pin)
            if value not in (0, 1):
                raise ValueError(f"safe_pins: pin {pin}: a digital value is 0 or 1, not {value}")
        for pin, angle_deg in self.safe_servos.items():
            if pin not in SERVO_PINS:
                raise ValueError(f"safe_servos: pin {pin} has no servo header "
                                 f"(servo pins: {SERVO_PINS})")
            if not 0 <= angle_deg <= 180:
                raise ValueError(f"safe_servos: pin {pin}: {angle_deg} outside 0-180 degrees")


@dataclass
class LinkStats:
    """Counters of what went wrong on the link since it was created."""

    lines_in: int = 0
    lines_out: int = 0
    garbled_lines: int = 0
    lost_replies: int = 0
    echo_mismatches: int = 0
    resets: int = 0
    connections: int = 0


def port_path(port: str) -> str:
    """The device path of `port`: `serial:///dev/ttyACM0` or `/dev/ttyACM0`."""
    if "://" not in port:
        return port
    parsed = urllib.parse.urlparse(port)
    if parsed.scheme != "serial" or not parsed.path:
        raise ValueError(f"not a serial port URL: {port!r} (use serial:///dev/...)")
    return urllib.parse.unquote(parsed.path)


class _NoReply(Exception):
    def __init__(self, tx: _Transaction) -> None:
        super().__init__(tx.line)
        self.tx = tx


@dataclass
class _Transaction:
    line: str
    q: int
    future: asyncio.Future[list[Report]]
    deadline: float
    busy_extension_s: float  # a line from the firmware meanwhile moves the deadline this far
    hard_deadline: float
    reports: list[Report] = field(default_factory=list)
    started: bool = False
    echo: str | None = None
    echo_error: EchoMismatch | None = None
    timeout_axis: str | None = None
    invalid_parameter: bool = False
    last_line_t: float = 0.0  # loop time of its last report
    idle_seen: bool = False  # an idle report came after its echo: it is over

    @property
    def code(self) -> str:
        return self.line.split(" ", 1)[0]


class _Protocol(asyncio.Protocol):
    def __init__(self, link: FarmbotLink) -> None:
        self._link = link
        self._buffer = bytearray()

    def data_received(self, data: bytes) -> None:
        self._buffer += data
        for line in split_lines(self._buffer):
            self._link._on_raw_line(line)
        if len(self._buffer) > MAX_LINE_BYTES:
            self._link._on_noise(bytes(self._buffer))
            self._buffer.clear()

    def connection_lost(self, exc: Exception | None) -> None:
        self._link._on_connection_lost(self, exc)


class FarmbotLink:
    """The link to one firmware (see the module docstring).

    Example::

        link = FarmbotLink(LinkConfig("serial:///dev/serial/by-id/usb-...", home_at_start=("z",)))
        await link.start()
        print(link.version, await link.get_position())
        await link.close()
    """

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self.stats = LinkStats()
        self.version: str | None = None
        self.last_error: BaseException | None = None
        self._path = port_path(config.port)
        self._state = LinkState.CONNECTING
        self._state_changed = asyncio.Event()
        self._values: dict[int, int] = P.merged(config.parameters)
        self._known: set[str] = set()
        self._position: Position | None = None
        self._transport: asyncio.Transport | None = None
        self._protocol: _Protocol | None = None
        self._lock = asyncio.Lock()
        self._tx: _Transaction | None = None
        self._q = Q_FIRST - 1
        self._session = 0
        self._configured = False
        self._in_banner = False
        self._banner_done = asyncio.Event()
        self._any_line = asyncio.Event()
        self._trouble: asyncio.Future[str] | None = None
        self._estop_latched = False
        self._estop_confirmed = False  # R87 seen since the e-stop was asked for
        self._estop_cause: str | None = None
        self._estop_generation = 0
        self._estop_task: asyncio.Task[None] | None = None
        self._unlocking = False  # F09 under way: no E to hold the e-stop meanwhile
        self._dead_session: int | None = None  # unresponsive: no command on this port
        self._supervisor: asyncio.Task[None] | None = None
        self._was_ready = False
        self._closing = False
        self._fatal: BaseException | None = None
        self._t0 = time.monotonic()
        self._state_listeners: list[Callable[[LinkState], None]] = []
        self._report_listeners: list[Callable[[Report], None]] = []

    # -- public state ------------------------------------------------------------------------

    @property
    def state(self) -> LinkState:
        """The connection state."""
        return self._state

    @property
    def position(self) -> Position | None:
        """The last position the firmware reported (R82), mm; None before any."""
        return self._position

    @property
    def known_axes(self) -> frozenset[str]:
        """Axes whose position is established (homed or zeroed) since the last reset/loss."""
        return frozenset(self._known)

    @property
    def position_known(self) -> bool:
        """Whether X, Y and Z are all established."""
        return self._known >= set(AXES)

    @property
    def parameters(self) -> dict[int, int]:
        """The parameter values the firmware holds once configured (defaults + uploads)."""
        return dict(self._values)

    @property
    def estop_latched(self) -> bool:
        """Whether an e-stop is in force (requested here or reported) until unlock()."""
        return self._estop_latched

    @property
    def max_pulse_ms(self) -> int:
        """The longest `pulse_pin` (firmware ms): 50 ms of real time, so on a board 50."""
        return int(MAX_DEAF_S * 1000 * self.config.time_scale)

    @property
    def estop_cause(self) -> str | None:
        """Why the e-stop is latched: "requested", the link's own ("gave up", "echo
        mismatch"), "firmware" (reported, not asked for); None when not latched."""
        return self._estop_cause if self._estop_latched else None

    @property
    def estop_confirmed(self) -> bool:
        """Whether the firmware has said it is e-stopped (R87) since the e-stop began."""
        return self._estop_latched and self._estop_confirmed

    def add_state_listener(self, listener: Callable[[LinkState], None]) -> Callable[[], None]:
        """Call `listener(state)` at every state change; returns the function that removes it."""
        self._state_listeners.append(listener)
        return lambda: self._state_listeners.remove(listener)

    def add_report_listener(self, listener: Callable[[Report], None]) -> Callable[[], None]:
        """Call `listener(report)` for every report received; returns its remover."""
        self._report_listeners.append(listener)
        return lambda: self._report_listeners.remove(listener)

    # -- life cycle --------------------------------------------------------------------------

    async def start(self, timeout_s: float | None = 30.0) -> None:
        """Start connecting (in the background) and wait until READY or ESTOPPED."""
        if self._closing:
            raise LinkLost("the link is closed")
        if self._supervisor is None:
            self._supervisor = asyncio.get_running_loop().create_task(
                self._supervise(), name=f"farmbot-link {self._path}"
            )
        await self.wait_ready(timeout_s)

    async def wait_ready(self, timeout_s: float | None = None) -> None:
        """Wait until READY or ESTOPPED; LinkLost after `timeout_s`, or the fatal error."""
        loop = asyncio.get_running_loop()
        deadline = None if timeout_s is None else loop.time() + timeout_s
        while self._state not in (LinkState.READY, LinkState.ESTOPPED):
            if self._fatal is not None:
                raise self._fatal
            if self._closing:
                raise LinkLost("the link is closed")
            changed = self._state_changed
            remaining = None if deadline is None else deadline - loop.time()
            if remaining is not None and remaining <= 0:
                raise LinkLost(
                    f"{self._path}: not ready after {timeout_s:.1f} s (state "
                    f"{self._state.value}; last error: {self.last_error or 'none'})"
                )
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(changed.wait(), remaining)

    async def close(self) -> None:
        """Close the port and stop reconnecting. Idempotent.

        A move or a homing still running is stopped first (`E`, `@`), and the port is closed
        once the firmware shows it stopped (or after `stop_timeout_s`).
        """
        tx = self._tx
        if (tx is not None and tx.code in MOTION_CODES and not tx.future.done()
                and self._transport is not None and not self._closing):
            log.warning("closing %s during %r: stopping the firmware first", self._path, tx.line)
            with contextlib.suppress(LinkLost):
                self.emergency_stop()
            await self._await_stop(tx)
        self._closing = True
        for task in (self._supervisor, self._estop_task):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        self._supervisor = self._estop_task = None
        self._drop_transport()
        self._set_state(LinkState.CLOSED)

    async def __aenter__(self) -> FarmbotLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- out of band -------------------------------------------------------------------------

    def emergency_stop(self, cause: str = "requested") -> None:
        """Write `E` now, ahead of anything queued, whatever the state.

        The firmware acts on `E` at once when idle or stepping, but loses it during any
        other command; so until it reports `R87`, `E` is written again the moment the
        command in flight ends, and a harmless probe (`F42`, refused with `R87` when
        e-stopped) checks that it took. The e-stop stays in force (and is sent again after
        a reconnect or reset) until unlock(). Raises LinkLost when no port is open: the `E`
        could not be delivered now. Call it in the link's event loop; from another thread,
        through `loop.call_soon_threadsafe(link.emergency_stop)`.

        `cause` is kept in `estop_cause`: "requested" (a caller's, the default), or the
        link's own ("gave up" on a command, "echo mismatch" of a move); a requested e-stop
        is never downgraded to the link's own.
        """
        if not self._estop_latched:
            self._estop_confirmed = False
            self._estop_cause = cause
        elif cause == "requested":
            self._estop_cause = cause
        self._estop_latched = True
        self._estop_generation += 1
        if self._state == LinkState.READY:
            self._set_state(LinkState.ESTOPPED)
        sent = self._write_raw(b"E")
        self._enforce_estop()
        if not sent:
            log.critical("emergency stop requested while %s is not open: it will be sent "
                         "as soon as the port is back", self._path)
            raise LinkLost(f"{self._path} is not open: the e-stop could not be sent now")
        log.warning("emergency stop sent")

    def abort(self) -> None:
        """Write `@` now: the firmware aborts the move in progress (it fails with
        MoveAborted). Outside a move the firmware would read `@` as part of the next
        command line, so then nothing is written."""
        tx = self._tx
        if tx is None or tx.code not in MOTION_CODES or tx.future.done():
            log.info("abort: no move in flight, nothing to abort")
            return
        if not self._write_raw(b"@"):
            raise LinkLost(f"{self._path} is not open")

    def _enforce_estop(self) -> None:
        """Start the task that holds the e-stop until the firmware confirms it."""
        if self._closing or (self._estop_task is not None and not self._estop_task.done()):
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return  # no loop (a synchronous caller): E was written, R00 will resend it
        self._estop_task = loop.create_task(self._hold_estop(), name="farmbot-estop")

    async def _hold_estop(self) -> None:
        """Until R87: E again (after the command in flight), then the probe."""
        loop = asyncio.get_running_loop()
        tries = 0
        while self._estop_latched and not self._estop_confirmed and not self._closing:
            if self._transport is None or self._state not in (LinkState.READY,
                                                              LinkState.ESTOPPED):
                await asyncio.sleep(self.config.estop_retry_s)  # E is sent again on open
                continue
            tries += 1
            started = loop.time()
            async with self._lock:
                if self._estop_confirmed or not self._estop_latched or self._unlocking:
                    return  # (an unlock that fails holds the e-stop again)
                self._write_raw(b"E")
                answered = False
                try:
                    await self._exchange(ESTOP_PROBE, self.config.command_timeout_s)
                    answered = True
                except EmergencyStopped:
                    self._estop_confirmed = True
                except (_NoReply, FarmbotError) as exc:
                    log.warning("e-stop not confirmed yet (%s): sending E again", exc)
            if self._estop_confirmed:
                log.info("the firmware confirms the e-stop (R87)")
                return
            if answered:
                log.error("the firmware is not e-stopped after E (it was busy): E again")
            if tries % 20 == 0:
                log.critical("the e-stop is still not confirmed after %d tries", tries)
            if not answered or tries % 3 == 0:
                await asyncio.sleep(max(0.0, self.config.estop_retry_s
                                        - (loop.time() - started)))

    async def unlock(self) -> None:
        """Clear the e-stop (F09, after the command in flight). Moves are allowed again.

        If emergency_stop() is called while this waits, the e-stop wins: EmergencyStopped.
        """
        generation = self._estop_generation
        # while F09 is under way, an e-stop not confirmed yet is not held with more E's
        # (one written after F09 would e-stop the firmware again); a new one still wins
        self._unlocking = True
        try:
            await self._run(Command("F09"), kind="write")
        except BaseException:
            if self._estop_latched:
                self._enforce_estop()
            raise
        finally:
            self._unlocking = False
        if generation != self._estop_generation:
            self._write_raw(b"E")
            self._enforce_estop()
            raise EmergencyStopped("an e-stop came while unlocking: still e-stopped", code=1)
        self._estop_latched = False
        self._estop_confirmed = False
        self._estop_cause = None
        if self._state == LinkState.ESTOPPED:
            self._set_state(LinkState.READY)
        log.info("e-stop cleared")

    # -- commands ----------------------------------------------------------------------------

    async def _query(self, command: Command, pick: Callable[[list[Report]], T]) -> T:
        """Run a read command and pick its data; once more if only the data line was lost."""
        reports = await self._run(command, kind="query")
        try:
            return pick(reports)
        except ReplyLost as exc:
            log.warning("%s: %s; asking again", command.code, exc)
            return pick(await self._run(command, kind="query"))

    async def get_position(self) -> Position:
        """F82: the firmware's position, mm."""
        return await self._query(Command("F82"), self._position_in)

    async def read_version(self) -> str:
        """F83: the version report, e.g. `6.6.23.R.genesisK12-47732ea0`."""

        def pick(reports: list[Report]) -> str:
            for report in reports:
                if report.code == R_VERSION and report.text:
                    return report.text
            raise ReplyLost("F83 ended without a version report")

        return await self._query(Command("F83"), pick)

    async def read_param(self, key: int | str) -> int:
        """F21: the value of parameter `key` (id or name)."""
        pid = P.param_id(key)
        return await self._query(Command.make("F21", P=pid),
                                 lambda reports: self._param_in(reports, pid))

    async def write_param(self, key: int | str, value: int) -> None:
        """F22: set parameter `key` (id or name) to `value`; kept until the next reset."""
        pid = P.param_id(key)
        reports = await self._run(Command.make("F22", P=pid, V=int(value)), kind="write")
        if self._param_in(reports, pid) != int(value):
            raise InvalidCommand(f"parameter {pid} did not take the value {value}", code=14)
        self._values[pid] = int(value)

    async def read_end_stops(self) -> dict[str, int]:
        """F81: the end stops, {"XA": 0/1, "XB": ..., "ZB": ...}."""

        def pick(reports: list[Report]) -> dict[str, int]:
            for report in reports:
                if report.code == R_END_STOPS:
                    return {k: int(v) for k, v in report.fields}
            raise ReplyLost("F81 ended without an end-stop report")

        return await self._query(Command("F81"), pick)

    async def read_pin(self, pin: int, mode: ValueMode = ValueMode.DIGITAL) -> int:
        """F42: the pin's value, 0/1 digital or 0-1023 analog."""
        check_pin(pin)

        def pick(reports: list[Report]) -> int:
            for report in reports:
                if report.code == R_PIN and report.get("P") == pin:
                    return int(report.get("V", 0) or 0)
            raise ReplyLost(f"F42 P{pin} ended without the pin's value")

        return await self._query(Command.make("F42", P=pin, M=int(mode)), pick)

    async def write_pin(self, pin: int, value: int, mode: ValueMode = ValueMode.DIGITAL) -> None:
        """F41: drive the pin (1-52: the firmware ignores others), 0/1 digital or 0-255 PWM."""
        _check_writable(pin)
        _check_pin_value(value, mode)
        await self._run(Command.make("F41", P=pin, V=int(value), M=int(mode)), kind="write")

    async def set_pin_mode(self, pin: int, mode: PinMode) -> None:
        """F43: INPUT, OUTPUT or INPUT_PULLUP."""
        check_pin(pin)
        await self._run(Command.make("F43", P=pin, M=int(PinMode(mode))), kind="write")

    async def pulse_pin(
        self,
        pin: int,
        value: int,
        then: int,
        duration_ms: int,
        mode: ValueMode = ValueMode.DIGITAL,
    ) -> None:
        """F44: write `value`, wait `duration_ms` (firmware ms), write `then`. Never resent.

        The firmware reads no input while it waits, so an `E` sent meanwhile is lost: only
        pulses of up to `max_pulse_ms` (50 ms of real time) are allowed; time longer ones
        with two write_pin() calls.
        """
        _check_writable(pin)
        _check_pin_value(value, mode)
        _check_pin_value(then, mode)
        if not 0 <= duration_ms <= self.max_pulse_ms:
            raise ValueError(f"pulse of {duration_ms} ms: the firmware is deaf to E while it "
                             f"waits, so pulses are 0-{self.max_pulse_ms} ms here (50 ms of "
                             f"real time); write on, then off")
        command = Command.make("F44", P=pin, V=int(value), W=int(then), T=int(duration_ms),
                               M=int(mode))
        timeout_s = duration_ms / 1000 / self.config.time_scale + self.config.command_timeout_s
        await self._run(command, kind="pulse", timeout_s=timeout_s)

    async def set_servo(self, pin: int, angle_deg: int) -> None:
        """F61: the servo on `pin` (4, 5, 6 or 11) to `angle_deg` (0-180)."""
        if pin not in SERVO_PINS:
            raise ValueError(f"pin {pin} has no servo header (servo pins: {SERVO_PINS})")
        if not 0 <= angle_deg <= 180:
            raise ValueError(f"servo angle {angle_deg} outside 0-180 degrees")
        await self._run(Command.make("F61", P=pin, V=int(angle_deg)), kind="write")

    async def find_home(self, axis: str) -> None:
        """F11 / F12 / F13: find home on `axis`; its position is then established (0)."""
        await self._find_home(axis, internal=False)

    async def set_zero(self, axes: Iterable[str]) -> None:
        """F84: declare the current position of `axes` to be 0; they count as established
        once a position report shows them at 0.

        The firmware applies the zero only at its next idle report, which comes
        `idle_report_s` after the last byte it read: nothing is sent meanwhile (a move then
        would start from the old origin). ZeroNotApplied when no report shows the zero.
        """
        chosen = set(axes)
        if not chosen <= set(AXES):
            raise ValueError(f"not axes: {sorted(chosen - set(AXES))}")
        if not chosen:
            return
        command = Command.make("F84", **{a.upper(): int(a in chosen) for a in AXES})
        loop = asyncio.get_running_loop()
        wait_s = self.config.idle_report_s * 1.5 / self.config.time_scale \
            + self.config.command_timeout_s
        async with self._lock:
            self._check_usable(command.code, False, self._session)
            for axis in chosen:
                self._known.discard(axis)
            stored: asyncio.Future[Position] = loop.create_future()

            def on_report(report: Report) -> None:
                if report.code == R_POSITION and report.q in (None, 0) and not stored.done():
                    with contextlib.suppress(CodecError):
                        stored.set_result(position_of(report))

            remove = self.add_report_listener(on_report)
            try:
                await self._exchange(command, self.config.command_timeout_s)
                # the idle report's R82 is printed after the position was stored
                position = await asyncio.wait_for(stored, wait_s)
            except (TimeoutError, _NoReply):
                raise ZeroNotApplied(
                    f"F84 {''.join(sorted(chosen)).upper()}: no idle report showed the zero "
                    f"within {wait_s:.1f} s; the axes stay unknown (home them)") from None
            finally:
                remove()
            values = dict(zip(AXES, position.as_tuple(), strict=True))
            off = {a: values[a] for a in chosen if abs(values[a]) > 0.005}
            if off:
                raise ZeroNotApplied(
                    f"F84: the firmware reports {', '.join(f'{a}={v:.2f}' for a, v in off.items())}"
                    " mm after the zero; the axes stay unknown (home them)")
            self._known |= chosen

    async def _move_abs(
        self, x_mm: float, y_mm: float, z_mm: float, *, speed_pct: float = 100.0
    ) -> Position:
        """G00 to (x, y, z) mm with every axis given; the position the firmware reports after.

        Unchecked: callers (the Gantry) check their limits first.
        """
        if not 0 < speed_pct <= 100:
            raise ValueError(f"speed_pct {speed_pct} outside (0, 100]")
        target = (x_mm, y_mm, z_mm)
        items: dict[str, float | int] = {"X": x_mm, "Y": y_mm, "Z": z_mm}
        if speed_pct < 100:
            for axis, letter in zip(AXES, "ABC", strict=True):
                top = self._values[P.axis_param(P.MAX_SPD_X, axis)]
                items[letter] = max(1, round(top * speed_pct / 100))
        command = Command.make("G00", **items)
        timeout_s = self._move_timeout_s(target, speed_pct)
        reports = await self._run(command, kind="move", timeout_s=timeout_s, target=target,
                                  limit_s=self._max_axis_timeout_s() + self.config.move_margin_s)
        try:
            position: Position | None = self._position_in(reports)
        except ReplyLost:
            position = None
        if position is None or not self.reached(position, target):
            # the final R82 damaged on the wire leaves none, or one from the middle of the
            # move as the last known position: ask before calling it a mismatch
            log.warning("%s ended at %s by its reports: asking the firmware where it is",
                        command.code, position)
            position = await self.get_position()
        return position

    # -- internals: command exchange ---------------------------------------------------------

    def _next_q(self) -> int:
        self._q = self._q + 1 if Q_FIRST <= self._q < Q_LAST else Q_FIRST
        return self._q

    def _check_usable(self, code: str, internal: bool, session: int) -> None:
        if self._closing:
            raise LinkLost("the link is closed")
        if self._transport is None:
            raise LinkLost(f"{self._path} is not connected (state {self._state.value})")
        if session != self._session:
            raise FirmwareReset("the firmware reset (or the port was lost) before this "
                                "command was sent; it was not sent")
        if internal:
            return
        if self._state == LinkState.ESTOPPED and code not in ESTOP_ALLOWED:
            raise EmergencyStopped(f"{code} refused: e-stopped (call unlock())", code=1,
                                   command=code)
        if self._state not in (LinkState.READY, LinkState.ESTOPPED):
            raise LinkLost(f"{self._path} is not ready (state {self._state.value})")

    async def _run(
        self,
        command: Command,
        *,
        kind: str,
        timeout_s: float | None = None,
        target: tuple[float, float, float] | None = None,
        internal: bool = False,
        session: int | None = None,
        limit_s: float | None = None,
    ) -> list[Report]:
        """Send `command` as the one command in flight and return its tagged reports.

        `kind`: "query" and "write" are safe to send again, "move", "home" and "pulse" not.
        `internal` commands (configuration) run outside READY; `session` is the connection
        and reset count the caller started in (a reset since then refuses the command).
        """
        session = self._session if session is None else session
        timeout_s = self.config.command_timeout_s if timeout_s is None else timeout_s
        async with self._lock:
            self._check_usable(command.code, internal, session)
            try:
                return await self._exchange(command, timeout_s, limit_s)
            except _NoReply as lost:
                self.stats.lost_replies += 1
                return await self._recover(command, kind, lost.tx, timeout_s, target)

    async def _exchange(self, command: Command, timeout_s: float,
                        limit_s: float | None = None) -> list[Report]:
        """Send `command` and wait for its final reply within `timeout_s`; with `limit_s`
        (a move, a homing) every line the firmware prints meanwhile moves the deadline, up
        to `limit_s` after sending. _NoReply when the deadline passes."""
        if self._dead_session is not None and self._dead_session == self._session:
            raise FirmwareUnresponsive(f"{self._path}: the firmware stopped answering; no "
                                       f"command is sent to it until it is reconnected")
        loop = asyncio.get_running_loop()
        q = self._next_q()
        tagged = command.tagged(q)
        line = tagged.encode()
        now = loop.time()
        if limit_s is not None:
            extension = max(self.config.command_timeout_s, 1.0 / self.config.time_scale)
            hard = now + max(limit_s, timeout_s)
        else:
            extension, hard = 0.0, now + timeout_s
        tx = _Transaction(line, q, loop.create_future(), now + timeout_s, extension, hard,
                          last_line_t=now)
        self._tx = tx
        try:
            if not self._write_raw(tagged.to_bytes(), line):
                raise LinkLost(f"{self._path} is not connected")
            while True:
                if tx.future.done():  # also when it completed just as the deadline passed
                    if tx.echo_error is not None and not isinstance(tx.future.exception(),
                                                                    LinkLost):
                        raise tx.echo_error
                    return tx.future.result()
                remaining = tx.deadline - loop.time()
                if remaining <= 0:
                    raise _NoReply(tx)
                await asyncio.wait([tx.future], timeout=remaining)  # neither raises nor cancels
        except asyncio.CancelledError:
            await self._finish_cancelled(tx)
            raise
        finally:
            if self._tx is tx:
                self._tx = None
            if not tx.future.done():
                tx.future.cancel()
            elif not tx.future.cancelled():
                tx.future.exception()  # mark it retrieved

    async def _finish_cancelled(self, tx: _Transaction) -> None:
        """The caller of `tx` was cancelled, but the firmware still runs it: stop a move
        (`@`), and wait (bounded) for its final reply, so that its echo and reply are not
        taken for those of the next command (the cleanup that usually follows)."""
        if tx.future.done() or self._transport is None:
            return
        loop = asyncio.get_running_loop()
        end = tx.deadline
        aborted = tx.code in MOTION_CODES and self._write_raw(b"@")
        if aborted:
            end = min(end, loop.time() + self.config.stop_timeout_s)
        while not tx.future.done() and (remaining := end - loop.time()) > 0:
            with contextlib.suppress(asyncio.CancelledError):  # raised once, by the caller
                await asyncio.wait([tx.future], timeout=remaining)
        if aborted:  # an '@' that came after the move's end would start the next line
            self._write_raw(b"\n")

    async def _recover(
        self,
        command: Command,
        kind: str,
        tx: _Transaction,
        timeout_s: float,
        target: tuple[float, float, float] | None,
    ) -> list[Report]:
        """Decide what happened to a command whose final reply never came."""
        loop = asyncio.get_running_loop()
        log.warning("no reply to %r (got: %s)", tx.line,
                    " ".join(r.name for r in tx.reports) or "nothing")
        if kind in ("move", "home"):
            if not tx.idle_seen and loop.time() - tx.last_line_t < tx.busy_extension_s:
                # still reporting at its limit: it is working, and would drop a probe
                raise await self._give_up(tx, f"{tx.line!r} still running after its limit")
            position = await self._probe_position()
            if position is None:
                raise await self._give_up(tx, f"no reply to {tx.line!r}, nor to a probe")
            if kind == "home" and any(R_HOMED_X <= r.code <= R_HOMED_X + 2
                                      for r in tx.reports):
                log.warning("%s: the firmware is idle and its last homing move found home",
                            tx.line)
                return tx.reports
            if kind == "move" and target is not None and self.reached(position, target):
                log.warning("%s: reply lost, but the position %s confirms the move", tx.line,
                            position)
                return [*tx.reports, Report(R_POSITION, tuple(zip("XYZ", position.as_tuple(),
                                                                 strict=True)), tx.q)]
            raise MoveUnconfirmed(
                f"no reply to {tx.line!r}; the firmware is at {position}, not sent again",
                target_mm=target, position_mm=position.as_tuple(),
            )
        if not await self._probe_alive():
            raise await self._give_up(tx, f"no reply to {tx.line!r}, nor to a probe")
        if kind in ("query", "write"):
            log.warning("sending %s again (it is safe to repeat)", command.code)
            try:
                return await self._exchange(command, timeout_s)
            except _NoReply as again:
                raise ReplyLost(f"no reply to {again.tx.line!r}, twice") from None
        raise ReplyLost(f"no reply to {tx.line!r}; it is not safe to send it again")

    async def _give_up(self, tx: _Transaction, why: str) -> FarmbotError:
        """Stop the firmware (`E`, then `@`) before giving up on `tx`, and see it stop: the
        GaveUp to raise, or FirmwareUnresponsive (no command is sent any more) when no sign
        of a stop came within `stop_timeout_s`."""
        log.error("%s: stopping the firmware (E, @) before giving up", why)
        with contextlib.suppress(LinkLost):
            self.emergency_stop(cause="gave up")
        if tx.code in MOTION_CODES:
            self._write_raw(b"@")
        # the verdict is reached even when the caller is cancelled meanwhile (an e-stop
        # cancels the action): a firmware that does not answer must not be used again
        waiting = asyncio.ensure_future(self._await_stop(tx))
        cancelled = False
        while not waiting.done():
            try:
                await asyncio.shield(waiting)
            except asyncio.CancelledError:
                cancelled = True
        if waiting.result():
            # a stray '@' would start the next line: a lone LF ends it harmlessly
            self._write_raw(b"\n")
            verdict: FarmbotError = GaveUp(
                f"{why}: the firmware was stopped and is e-stopped (unlock to go on)",
                command=tx.line, stopped=True)
        else:
            log.critical("%s: the firmware showed no sign of stopping within %.1f s", why,
                         self.config.stop_timeout_s)
            verdict = self._unresponsive(tx.line)
        if cancelled:
            raise asyncio.CancelledError
        return verdict

    async def _await_stop(self, tx: _Transaction) -> bool:
        """Wait up to `stop_timeout_s` for a sign that the firmware stopped: `tx` ended, or
        it said it is e-stopped (R87)."""
        loop = asyncio.get_running_loop()
        followed = tx.future.done() and self._tx is None  # given up on: follow it again
        if followed:
            tx.future = loop.create_future()
            self._tx = tx
        deadline = loop.time() + self.config.stop_timeout_s
        try:
            while loop.time() < deadline:
                if tx.future.done() or self._estop_confirmed:
                    return True
                if self._transport is None:
                    return False
                await asyncio.sleep(0.005)
            return False
        finally:
            if followed:
                if self._tx is tx:
                    self._tx = None
                if tx.future.done() and not tx.future.cancelled():
                    tx.future.exception()
                tx.future.cancel()

    def _unresponsive(self, line: str) -> FirmwareUnresponsive:
        exc = FirmwareUnresponsive(f"the firmware does not answer (after {line!r})")
        self.last_error = exc
        self._dead_session = self._session
        self._signal_trouble("unresponsive")
        return exc

    async def _probe_position(self) -> Position | None:
        try:
            reports = await self._exchange(Command("F82"), self.config.command_timeout_s)
        except _NoReply:
            return None
        try:
            return self._position_in(reports)
        except ReplyLost:
            return None

    async def _probe_alive(self) -> bool:
        try:
            await self._exchange(Command("F83"), self.config.command_timeout_s)
        except _NoReply:
            return False
        except LinkLost:
            raise  # a reset or a lost port during the probe is not an answer
        except FarmbotError:
            return True  # it answered, if only with an error
        return True

    def _position_in(self, reports: list[Report]) -> Position:
        for report in reversed(reports):
            if report.code == R_POSITION:
                try:
                    return position_of(report)
                except CodecError as exc:
                    log.error("bad position report: %s", exc)
        raise ReplyLost("the command ended without a position report")

    def _param_in(self, reports: list[Report], pid: int) -> int:
        for report in reports:
            if report.code == R_PARAM and report.get("P") == pid:
                return int(report.get("V", 0) or 0)
        raise ReplyLost(f"no value reported for parameter {pid}")

    def reached(self, position: Position, target: tuple[float, float, float]) -> bool:
        """Whether `position` is `target` (mm) to within one motor step per axis."""
        for axis, actual, wanted in zip(AXES, position.as_tuple(), target, strict=True):
            step_mm = 1.0 / max(self._values[P.axis_param(P.STEP_PER_MM_X, axis)], 1)
            if abs(actual - wanted) > step_mm + 0.01:
                return False
        return True

    def _max_axis_timeout_s(self) -> float:
        firmware_s = max(self._values[P.axis_param(P.TIMEOUT_X, a)] for a in AXES)
        return firmware_s / self.config.time_scale

    def _move_timeout_s(self, target: tuple[float, float, float], speed_pct: float) -> float:
        """Real seconds to wait for a move's R02: its expected time, a factor and a margin."""
        if self._position is None:
            expected_s = self._max_axis_timeout_s()
        else:
            profiles = []
            for index, axis in enumerate(AXES):
                spm = self._values[P.axis_param(P.STEP_PER_MM_X, axis)]
                distance = abs(target[index] - self._position.as_tuple()[index]) * spm
                top = self._values[P.axis_param(P.MAX_SPD_X, axis)] * speed_pct / 100
                going_up = axis == "z" and target[index] > self._position.z_mm
                profiles.append(axis_profile(self._values, axis, distance,
                                             max_speed_steps_s=top, going_up=going_up))
            expected_s = move_duration_s(profiles) / self.config.time_scale
        return expected_s * self.config.move_factor + self.config.move_margin_s

    async def _find_home(self, axis: str, *, internal: bool, session: int | None = None) -> None:
        if axis not in AXES:
            raise ValueError(f"not an axis: {axis!r}")
        code = ("F11", "F12", "F13")[AXES.index(axis)]
        self._known.discard(axis)
        # as long as the firmware keeps reporting, within the configured limit
        await self._run(Command(code), kind="home", timeout_s=self.config.command_timeout_s,
                        internal=internal, session=session,
                        limit_s=self.config.homing_timeout_s / self.config.time_scale)
        self._known.add(axis)
        if self._position is not None:
            values = list(self._position.as_tuple())
            values[AXES.index(axis)] = 0.0
            self._position = Position(*values)

    # -- internals: lines in -----------------------------------------------------------------

    def _clock(self) -> float:
        return time.monotonic() - self._t0

    def _write_raw(self, data: bytes, shown: str | None = None) -> bool:
        transport = self._transport
        if transport is None or transport.is_closing():
            return False
        trace.debug("[%10.3f] >> %s", self._clock(), shown if shown is not None else
                    data.decode("ascii", "replace"))
        self.stats.lines_out += 1
        transport.write(data)
        return True

    def _on_noise(self, data: bytes) -> None:
        self.stats.garbled_lines += 1
        log.error("%d bytes from the firmware without a line end (noise?), skipped: %r...",
                  len(data), data[:40])

    def _on_raw_line(self, raw: bytes) -> None:
        self._any_line.set()
        self.stats.lines_in += 1
        try:
            text = decode_line(raw)
            trace.debug("[%10.3f] << %s", self._clock(), text)
            if is_plain_firmware_line(text):
                return  # F81's "home", the empty line after R09, F84's bare tag
            report = parse_report(text)
        except CodecError as exc:
            trace.debug("[%10.3f] << %r", self._clock(), raw)
            self.stats.garbled_lines += 1
            log.error("garbled line from the firmware, skipped: %s", exc)
            return
        for listener in list(self._report_listeners):
            try:
                listener(report)
            except Exception:
                log.exception("report listener failed on %r", report.format())
        try:
            self._on_report(report)
        except Exception:
            log.exception("could not handle report %r", report.format())

    def _on_report(self, report: Report) -> None:
        code = report.code
        tx = self._tx
        if tx is not None and not tx.future.done():
            self._follow(tx, report)
        if code == R_DEBUG:
            if tx is not None and report.text == INVALID_PARAMETER:
                tx.invalid_parameter = True
            if report.text == BANNER_FIRST:
                self._banner_started()
            elif report.text == BANNER_LAST:
                if not self._in_banner:
                    self._banner_started()
                self._in_banner = False
                self._banner_done.set()
            return
        if code == R_POSITION:
            with contextlib.suppress(CodecError):
                self._position = position_of(report)
        if tx is not None and R_TIMEOUT_X <= code <= R_TIMEOUT_X + 2 and report.q is None:
            tx.timeout_axis = AXES[code - R_TIMEOUT_X]  # the firmware prints them untagged
            return
        if tx is not None and code == R_ECHO:
            tx.echo = report.text
            if report.text != tx.line and tx.echo_error is None:
                self._echo_mismatch(tx, report.text or "")
            return
        if tx is not None and report.q == tx.q:
            self._tx_report(tx, report)
            return
        if code == R_PARAM and self._in_banner:
            return
        if code == R_IDLE and self._estop_latched and self._configured:
            log.warning("the firmware is not e-stopped although it should be: sending E again")
            self._estop_confirmed = False
            self._write_raw(b"E")
            self._enforce_estop()
        elif code == R_ESTOPPED:
            self._firmware_estopped()
        elif code == R_NOT_CONFIGURED and self._configured:
            self._firmware_reset("R88: the firmware lost its configuration")

    def _follow(self, tx: _Transaction, report: Report) -> None:
        """What a report says of the command in flight: it works on it (its tagged reports,
        and R99 / R71-R73, which carry no tag), or it is idle (an idle report after the
        echo: the command ended and its final reply was lost)."""
        code = report.code
        now = asyncio.get_running_loop().time()
        if report.q == tx.q or (report.q is None and (
                code == R_DEBUG or R_TIMEOUT_X <= code <= R_TIMEOUT_X + 2)):
            tx.last_line_t = now
            if tx.busy_extension_s:
                tx.deadline = min(max(tx.deadline, now + tx.busy_extension_s),
                                  tx.hard_deadline)
        elif code in (R_IDLE, R_ESTOPPED) and tx.echo is not None:
            tx.idle_seen = True
            tx.deadline = now  # no need to wait longer for a reply that was lost

    def _echo_mismatch(self, tx: _Transaction, echoed: str) -> None:
        """The firmware read another line than the one sent: stop it if it may move or
        drive an output (a misread write may have switched a blade or a valve on)."""
        self.stats.echo_mismatches += 1
        acting = MOTION_CODES | OUTPUT_CODES
        message = f"the firmware read {echoed!r} instead of {tx.line!r}"
        if tx.line.split(" ", 1)[0] in acting or echoed[:3] in acting:
            log.error("%s: emergency stop", message)
            with contextlib.suppress(LinkLost):
                self.emergency_stop(cause="echo mismatch")
            message += " (e-stopped)"
        else:
            log.error(message)
        tx.echo_error = EchoMismatch(message, sent=tx.line, echoed=echoed)

    def _tx_report(self, tx: _Transaction, report: Report) -> None:
        tx.reports.append(report)
        code = report.code
        if tx.future.done():
            return
        if code in (R_DONE, R_ERROR, R_INVALID, R_NOT_CONFIGURED):
            self._estop_after_command(tx, code)
        if code == R_STARTED:
            tx.started = True
        elif R_TIMEOUT_X <= code <= R_TIMEOUT_X + 2:
            tx.timeout_axis = AXES[code - R_TIMEOUT_X]
        elif code == R_DONE and tx.invalid_parameter:
            tx.future.set_exception(InvalidCommand(
                f"{tx.line!r}: the firmware does not know this parameter id", code=14,
                command=tx.line))
        elif code == R_DONE:
            tx.future.set_result(tx.reports)
        elif code == R_ERROR:
            value = int(report.get("V", -1) or 0)
            tx.future.set_exception(error_for_code(value, tx.line, axis=tx.timeout_axis))
            if value == 1:
                self._firmware_estopped()
        elif code == R_INVALID:
            tx.future.set_exception(InvalidCommand(f"the firmware rejected {tx.line!r} (R09)",
                                                   code=14, command=tx.line))
        elif code == R_NOT_CONFIGURED:
            tx.future.set_exception(NotConfigured(f"{tx.line!r} refused: not configured (R88)",
                                                  code=15, command=tx.line))
            if self._configured:
                self._firmware_reset("R88: the firmware lost its configuration")
        elif code == R_ESTOPPED:
            self._firmware_estopped()
            if not tx.started:
                tx.future.set_exception(EmergencyStopped(
                    f"{tx.line!r} refused: the firmware is e-stopped (R87)", code=1,
                    command=tx.line))

    def _estop_after_command(self, tx: _Transaction, code: int) -> None:
        """A command ended (or was refused): the firmware reads its input again, so an e-stop
        that is not confirmed yet gets its `E` now (one sent meanwhile may have been lost)."""
        if (self._estop_latched and not self._estop_confirmed and code != R_ESTOPPED
                and not (self._unlocking and tx.code == "F09")):
            trace.debug("e-stop not confirmed: E again after %s", tx.line)
            self._write_raw(b"E")

    def _firmware_estopped(self) -> None:
        if not self._estop_latched:
            log.warning("the firmware reports an emergency stop")
            self._estop_generation += 1
            self._estop_cause = "firmware"
        self._estop_latched = True
        self._estop_confirmed = True
        if self._state == LinkState.READY:
            self._set_state(LinkState.ESTOPPED)

    def _banner_started(self) -> None:
        self._in_banner = True
        self._banner_done.clear()
        if self._state != LinkState.CONNECTING:
            self._firmware_reset("its banner")

    def _firmware_reset(self, why: str) -> None:
        self.stats.resets += 1
        self._session += 1
        self._configured = False
        self._known.clear()
        log.warning("the firmware reset (%s): position lost, configuring again", why)
        tx = self._tx
        if tx is not None and not tx.future.done():
            tx.future.set_exception(FirmwareReset(f"the firmware reset during {tx.line!r}"))
        if self._state in (LinkState.READY, LinkState.ESTOPPED):
            self._set_state(LinkState.CONFIGURING)
        self._signal_trouble("reset")

    def _on_connection_lost(self, protocol: _Protocol, exc: Exception | None) -> None:
        if protocol is not self._protocol:
            return
        self._transport = None
        self._protocol = None
        self._session += 1
        self._configured = False
        self._known.clear()
        tx = self._tx
        if tx is not None and not tx.future.done():
            tx.future.set_exception(LinkLost(f"{self._path} was lost during {tx.line!r}"))
        if not self._closing:
            log.warning("lost %s (%s): position unknown until homed", self._path,
                        exc or "closed")
        self._signal_trouble("lost")

    def _signal_trouble(self, reason: str) -> None:
        if self._trouble is not None and not self._trouble.done():
            self._trouble.set_result(reason)

    # -- internals: connection state machine -------------------------------------------------

    def _set_state(self, state: LinkState) -> None:
        if state == self._state:
            return
        log.info("link %s: %s -> %s", self._path, self._state.value, state.value)
        self._state = state
        self._state_changed.set()
        self._state_changed = asyncio.Event()
        for listener in list(self._state_listeners):
            try:
                listener(state)
            except Exception:
                log.exception("state listener failed")

    async def _supervise(self) -> None:
        delay_s = self.config.reconnect_min_s
        while not self._closing:
            self._set_state(LinkState.CONNECTING)
            try:
                await self._open()
            except (OSError, serial.SerialException) as exc:
                self.last_error = exc
                log.warning("cannot open %s: %s; next try in %.1f s", self._path, exc, delay_s)
                await asyncio.sleep(delay_s)
                delay_s = min(delay_s * 2, self.config.reconnect_max_s)
                continue
            self._was_ready = False
            try:
                reason = await self._serve()
            except UnsupportedFirmware as exc:
                self._fatal = self.last_error = exc
                log.error("%s", exc)
                self._drop_transport()
                self._set_state(LinkState.FAULT)
                return
            except FirmwareUnresponsive as exc:
                self.last_error, reason = exc, "unresponsive"
            except LinkLost as exc:
                self.last_error, reason = exc, "lost"
            except FarmbotError as exc:
                self.last_error, reason = exc, "fault"
                log.error("link %s: %s", self._path, exc)
            self._drop_transport()
            if self._closing:
                return
            if reason in ("unresponsive", "fault"):
                self._set_state(LinkState.FAULT)
            else:
                self._set_state(LinkState.CONNECTING)
            if self._was_ready:
                delay_s = self.config.reconnect_min_s
            log.info("reconnecting to %s in %.1f s (%s)", self._path, delay_s, reason)
            await asyncio.sleep(delay_s)
            delay_s = min(delay_s * 2, self.config.reconnect_max_s)

    async def _serve(self) -> str:
        """One open port: handshake, configure, serve. Returns why the port must go."""
        await self._handshake()
        while True:
            self._set_state(LinkState.CONFIGURING)
            trouble = self._trouble
            if trouble is None or (trouble.done() and trouble.result() == "reset"):
                self._trouble = asyncio.get_running_loop().create_future()
            elif trouble.done():
                return trouble.result()
            try:
                if self._in_banner:
                    await self._wait_banner_end()
                await self._configure()
            except FirmwareReset:
                continue
            assert self._trouble is not None
            if self._trouble.done():
                if self._trouble.result() == "reset":
                    continue
                return self._trouble.result()
            self._set_state(LinkState.ESTOPPED if self._estop_latched else LinkState.READY)
            self._was_ready = True
            reason = await self._trouble
            if reason != "reset":
                return reason

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        port = await loop.run_in_executor(None, self._open_serial)
        protocol = _Protocol(self)
        self._trouble = loop.create_future()
        self._any_line.clear()
        self._in_banner = False
        self._session += 1
        self._protocol = protocol
        transport, _ = await serial_asyncio_fast.connection_for_serial(
            loop, lambda: protocol, port
        )
        self._transport = transport
        self.stats.connections += 1
        log.info("opened %s", self._path)
        if self._estop_latched:  # requested while the port was away: the board may be moving
            self._write_raw(b"E")
            log.warning("e-stop in force: E sent on opening %s", self._path)

    def _open_serial(self) -> serial.Serial:
        port = serial.Serial()
        port.port = self._path
        port.baudrate = self.config.baudrate
        port.timeout = 0
        port.exclusive = True
        port.dtr = False  # applied at open: an Arduino resets when DTR is asserted
        port.rts = False
        port.open()
        _keep_dtr_on_close(port.fileno())
        return port

    def _drop_transport(self) -> None:
        transport, self._transport = self._transport, None
        self._protocol = None
        if transport is not None:
            transport.abort()
        self._configured = False
        self._known.clear()
        tx = self._tx
        if tx is not None and not tx.future.done():
            tx.future.set_exception(LinkLost(f"{self._path} closed during {tx.line!r}"))

    async def _handshake(self) -> None:
        """Wait for the firmware to talk, then probe it with F83.

        A firmware busy with a command (its R04 / R82 keep coming) drops the probe: probe
        again until it is done, within the longest axis timeout.
        """
        loop = asyncio.get_running_loop()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._any_line.wait(), self.config.first_line_timeout_s)
        if self._in_banner:
            await self._wait_banner_end()
        deadline = loop.time() + self._max_axis_timeout_s() + self.config.move_margin_s
        session = self._session
        while True:
            heard = self.stats.lines_in
            async with self._lock:
                self._check_usable("F83", True, session)
                if await self._probe_alive():
                    return
            if self._in_banner:
                await self._wait_banner_end()
                continue
            if self.stats.lines_in == heard or loop.time() > deadline:
                raise FirmwareUnresponsive(f"no answer from {self._path}")
            log.info("the firmware is busy (it talks but drops the probe): waiting")

    async def _wait_banner_end(self) -> None:
        try:
            await asyncio.wait_for(self._banner_done.wait(), self.config.banner_timeout_s)
        except TimeoutError:
            log.warning("the firmware's banner did not end within %.1f s",
                        self.config.banner_timeout_s)
            self._in_banner = False

    async def _make_outputs_safe(self, session: int) -> None:
        """The configured outputs to their safe states, the pins read back (InvalidCommand
        when one does not hold). Skipped while e-stopped: the firmware's E already zeroed
        every pin it wrote and detached the servos."""
        for pin, value in sorted(self.config.safe_pins.items()):
            await self._run(Command.make("F43", P=pin, M=int(PinMode.OUTPUT)), kind="write",
                            internal=True, session=session)
            await self._run(Command.make("F41", P=pin, V=value, M=int(ValueMode.DIGITAL)),
                            kind="write", internal=True, session=session)
            reports = await self._run(Command.make("F42", P=pin, M=int(ValueMode.DIGITAL)),
                                      kind="query", internal=True, session=session)
            got = next((r.get("V") for r in reports if r.code == R_PIN and r.get("P") == pin),
                       None)
            if got is None or int(got) != value:
                raise InvalidCommand(f"pin {pin} reads {got} after writing its safe value "
                                     f"{value}", code=14)
        for pin, angle_deg in sorted(self.config.safe_servos.items()):
            await self._run(Command.make("F61", P=pin, V=int(angle_deg)), kind="write",
                            internal=True, session=session)
        if self.config.safe_pins or self.config.safe_servos:
            log.info("outputs safe on %s: pins %s, servos %s", self._path,
                     dict(self.config.safe_pins), dict(self.config.safe_servos))

    async def _configure(self) -> None:
        session = self._session
        if not self._estop_latched:
            await self._make_outputs_safe(session)
        self._values = P.merged(self.config.parameters)
        self._values[P.CONFIG_OK] = 1
        for pid in sorted(self.config.parameters):
            if pid == P.CONFIG_OK:
                continue
            value = self._values[pid]
            reports = await self._run(Command.make("F22", P=pid, V=value), kind="write",
                                      internal=True, session=session)
            if self._param_in(reports, pid) != value:
                raise InvalidCommand(f"parameter {pid} did not take {value}", code=14)
        await self._run(Command.make("F22", P=P.CONFIG_OK, V=1), kind="write", internal=True,
                        session=session)
        self._configured = True
        reports = await self._run(Command("F83"), kind="query", internal=True, session=session)
        version = next((r.text for r in reports if r.code == R_VERSION and r.text), None)
        if version is None or not version.startswith(self.config.version_prefix):
            raise UnsupportedFirmware(
                f"{self._path}: firmware {version or '(no version)'} is not supported: this "
                f"driver speaks {self.config.version_prefix}x; flash FarmBot's Arduino "
                f"firmware {self.config.version_prefix}x"
            )
        self.version = version
        log.info("firmware %s on %s configured", version, self._path)
        if self._estop_latched:
            self._write_raw(b"E")
            log.warning("e-stop in force: E sent again, not homing")
            return
        position = await self._run(Command("F82"), kind="query", internal=True, session=session)
        self._position = self._position_in(position)
        for axis in self.config.home_at_start:
            try:
                await self._find_home(axis, internal=True, session=session)
            except EmergencyStopped:
                log.warning("e-stopped while homing %s at start", axis)
                return
            except (FirmwareReset, LinkLost):
                raise
            except FarmbotError as exc:
                self.last_error = exc
                log.error("homing %s at start failed: %s (position stays unknown)", axis, exc)
                return


def _check_writable(pin: int) -> None:
    check_pin(pin)
    if pin not in WRITABLE_PINS:
        raise ValueError(f"the firmware writes only pins {WRITABLE_PINS.start}-"
                         f"{WRITABLE_PINS.stop - 1}: a write to pin {pin} would be ignored")


def _check_pin_value(value: int, mode: ValueMode) -> None:
    top = 1 if mode == ValueMode.DIGITAL else 255
    if not 0 <= value <= top or (isinstance(value, float) and not math.isfinite(value)):
        raise ValueError(f"pin value {value} outside 0-{top} for {ValueMode(mode).name} writes")


def _keep_dtr_on_close(fd: int) -> None:
    """Clear HUPCL, so closing the port does not drop DTR (the next open would reset)."""
    try:
        import termios
    except ImportError:  # not a POSIX system
        return
    try:
        attrs = termios.tcgetattr(fd)
        attrs[2] &= ~termios.HUPCL
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (termios.error, OSError) as exc:
        log.debug("could not clear HUPCL on fd %d: %s", fd, exc)


__all__ = ["FarmbotLink", "LinkConfig", "LinkState", "LinkStats", "port_path"]
