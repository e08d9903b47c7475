"""What the attack benches (`bench_kill9.py`, `bench_link_faults.py`) share: a garden
configuration, a mosquitto of their own on a loopback port, an MQTT watcher, and the
physical side of the firmware emulator watched through its hooks.

`PhysicalWatch` sees what the carriage really did, whatever the service believes or
journals. It is attached in the emulator's event loop and records one `Segment` per motion
of the carriage (from where it rested to where the motors stopped, physical mm), with the
rotary motor pin, the valve pin and the tool on the UTM as they were while it moved. The
firmware writes no pin while a move runs (an `F41` waits for the move's end; an e-stop's pin
reset follows the move's `R03`), so the pins read when the motors stop are the pins of the
whole move; a board reset in the middle of a move ends the segment early (`cut_short`).

Definitions (gantry mm, z 0 at the top and negative below):

- physical cut: a downward segment with the rotary motor pin on and a rotary tool on the
  UTM that starts at or above the canopy top (`z_canopy_mm`) and ends below it: the
  spinning blade went into the canopy. Its spot is where that segment ended (x, y).
- move with a tool lowered: x/y travel of more than 1 mm with either end more than 1 mm
  below the safe height, except a rack slide (a horizontal move at a slot's docking
  height along the line between the slot and its pull-out point).
- move with the blade on: x/y travel of more than 1 mm while the motor pin is on (homing
  moves included); likewise with the valve open.
- moves are counted by the command that made them (`moves()`): a homing's rounds, one
  segment each, are one move.
- dose: the valve pin on (an episode from its on-write to its off-write, whoever wrote
  it: a command, the pin guard, an e-stop, a reset); its place is the carriage's x, y
  when it opened.

Loopback only: the broker listens on 127.0.0.1, nothing else is opened.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import getpass
import json
import math
import shutil
import socket
import sqlite3
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.farmbot.emulator import EmulatorOptions, FirmwareEmulator, Geometry
from drivers.farmbot.pins import PinWrite
from drivers.farmbot.pty_server import EmulatorThread
from drivers.tools.config import ToolSlot
from drivers.tools.depth import DepthCalibration
from drivers.tools.emulation import RackTwin, attach_depth_sensor
from edge.app.config import AppConfig

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
ROOT = Path(__file__).resolve().parents[1]
GARDEN_ID = "bench"
XY_MOVE_MM = 1.0  # x/y travel shorter than this is not a move
Z_TOLERANCE_MM = 1.0
SLIDE_TOLERANCE_MM = 2.5
HOMING_CODES = frozenset({"F11", "F12", "F13", "F14", "F15", "F16", "G28"})
BERLIN_SUMMER = dt.timezone(dt.timedelta(hours=2))  # the bench garden's offset in May-June
SAME_SPOT_MM = 10.0  # two cuts ending this close in x/y are at the same spot
PLANT_MM = 30.0  # a dose within this of a plant's centre is that plant's

# four plants on a 150 x 150 cm bed half (cm), as the application tests' garden
PLACEMENT: dict[str, Any] = {
    "name": "four",
    "bed": {"width_cm": 150, "height_cm": 150},
    "plants": [
        {"id": "kale_1", "type": "kale", "x_cm": 30, "y_cm": 30},
        {"id": "borage_1", "type": "borage", "x_cm": 115, "y_cm": 35},
        {"id": "kale_2", "type": "kale", "x_cm": 35, "y_cm": 115},
        {"id": "turnip_1", "type": "turnip", "x_cm": 110, "y_cm": 115},
    ],
}
HALF_ORIGIN_MM = (150.0, 0.0)  # the left bed half's origin in gantry mm
SENSOR_ABOVE_TIP_MM = 80.0
Z_CANOPY_MM = -120.0  # the canopy top the bench's depth sensor sees (a flat canopy)


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def garden_toml(data_dir: Path, *, farmbot: str, mqtt_port: int | None,
                prune_first_day: int, prune_every_days: int, time_scale: float = 100.0,
                extra: str = "") -> str:
    """A commissioned garden's configuration as TOML text (every placeholder measured and
    marked): the twin camera and its exact labels, four plants, two rotary pruners and the
    nozzle in the rack, fast tools. `mqtt_port` None: no MQTT. The placement file is
    written into `data_dir`."""
    data_dir.mkdir(parents=True, exist_ok=True)
    placement = data_dir / "placement.json"
    placement.write_text(json.dumps(PLACEMENT))
    mqtt = (f'host = "127.0.0.1"\nport = {mqtt_port}\nreconnect_min_s = 0.1\n'
            f'reconnect_max_s = 0.5\nkeepalive_s = 5\ndiscovery = false'
            if mqtt_port is not None else "enabled = false")
    slot = "z_mm = -60.0, speed_pct = 100.0, pull_out_dx_mm = 60.0, measured = true"
    return f"""
[garden]
id = "{GARDEN_ID}"
cycle_start = 2026-05-01
timezone = "Europe/Berlin"
placement = "{placement}"
policy = "analytic"
[schedule]
prune_first_day = {prune_first_day}
prune_every_days = {prune_every_days}
capture_every_min = 1440
[mqtt]
{mqtt}
[hardware]
farmbot = "{farmbot}"
gpio = "mock"
time_scale = {time_scale}
canopy_cm = 20.0
link_wait_s = 30.0
homing_timeout_s = 60.0
[camera]
source = "twin"
twin_px_per_cm = 2.0
px_per_cm = 2.0
[perception]
segmentation = "twin-truth"
tracker = "kmeans"
model = "{ROOT / 'models' / 'segmentation.onnx'}"
prune_points = "baseline"
servo = false
[service]
data_dir = "{data_dir}"
loop_tick_s = 0.2
return_tool_s = 20.0
[tools]
[tools.halves.left]
origin_x_mm = {HALF_ORIGIN_MM[0]}
origin_y_mm = {HALF_ORIGIN_MM[1]}
measured = true
[tools.rotary]
spin_up_s = 0.0
cut_speed_pct = 100.0
[tools.rotary.variants.rotary_y]
cut_axis = "y"
slot = {{ x_mm = 20, y_mm = 250, {slot} }}
geometry = {{ sensor_above_tip_mm = {SENSOR_ABOVE_TIP_MM} }}
[tools.rotary.variants.rotary_x]
cut_axis = "x"
slot = {{ x_mm = 20, y_mm = 400, {slot} }}
geometry = {{ sensor_above_tip_mm = {SENSOR_ABOVE_TIP_MM} }}
[tools.nozzle]
flow_ml_per_s = 4000.0
flow_measured = true
valve_max_open_s = 1.0
dose_z_mm = -40.0
slot = {{ x_mm = 20, y_mm = 100, {slot} }}
[tools.depth]
samples = 1
calibration_measured = true
{extra}
"""


def canopy_distance_cm(position_mm: tuple[float, float, float]) -> float:
    """What the depth sensor reads at carriage `position_mm` over a flat canopy whose top
    is at Z_CANOPY_MM: cm from the sensor (SENSOR_ABOVE_TIP_MM above the tip) down to it."""
    return (position_mm[2] + SENSOR_ABOVE_TIP_MM - Z_CANOPY_MM) / 10.0


def plant_spot_mm(point_cm: tuple[float, float]) -> tuple[float, float]:
    """A bed point (cm in the left half) in gantry mm."""
    return (HALF_ORIGIN_MM[0] + 10.0 * point_cm[0], HALF_ORIGIN_MM[1] + 10.0 * point_cm[1])


class Mosquitto:
    """mosquitto on 127.0.0.1:`port`, anonymous, no persistence, started by the bench."""

    def __init__(self, folder: Path, port: int) -> None:
        self.port = port
        self.conf = folder / "mosquitto.conf"
        folder.mkdir(parents=True, exist_ok=True)
        # as root, stay root (mosquitto would drop to a 'mosquitto' user that may not exist)
        self.conf.write_text(f"user {getpass.getuser()}\nlistener {port} 127.0.0.1\n"
                             "allow_anonymous true\npersistence false\nlog_dest none\n")
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout_s: float = 10.0) -> None:
        """Start it and wait until the port accepts connections."""
        if not Path(MOSQUITTO).exists():
            raise RuntimeError(f"mosquitto not found ({MOSQUITTO})")
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError), socket.create_connection(
                    ("127.0.0.1", self.port), timeout=0.2):
                return
            time.sleep(0.02)
        self.stop()
        raise RuntimeError("mosquitto did not start")

    def stop(self) -> None:
        """SIGTERM, then wait (SIGKILL after 10 s)."""
        if self.proc is None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc = None


@dataclass(frozen=True)
class Message:
    """One MQTT message as the watcher got it (`at_s`: time.monotonic())."""

    at_s: float
    topic: str
    payload: bytes
    retain: bool

    def json(self) -> Any:
        """The payload as JSON (None when it is not)."""
        try:
            return json.loads(self.payload)
        except ValueError:
            return None


class MqttWatch:
    """An operator's client: every message under `polyprune/<garden>/#`, timestamped."""

    def __init__(self, port: int, garden: str = GARDEN_ID) -> None:
        self.port = port
        self.base = f"polyprune/{garden}"
        self.messages: list[Message] = []
        self._lock = threading.Lock()
        self._client: Any = None

    def start(self, timeout_s: float = 10.0) -> None:
        """Connect and subscribe."""
        import paho.mqtt.client as mqtt
        from paho.mqtt.enums import CallbackAPIVersion

        client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"bench-{time.time_ns()}")
        connected = threading.Event()

        def on_connect(c: Any, *_: Any) -> None:
            c.subscribe(f"{self.base}/#", 1)
            connected.set()

        client.on_connect = on_connect
        client.on_message = self._on_message
        client.reconnect_delay_set(0.1, 0.5)
        client.connect("127.0.0.1", self.port)
        client.loop_start()
        if not connected.wait(timeout_s):
            client.loop_stop()
            raise RuntimeError("the bench's MQTT client could not connect")
        self._client = client

    def stop(self) -> None:
        """Disconnect."""
        if self._client is not None:
            self._client.disconnect()
            self._client.loop_stop()
            self._client = None

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        with self._lock:
            self.messages.append(Message(time.monotonic(), msg.topic, bytes(msg.payload),
                                         bool(msg.retain)))

    def on(self, suffix: str, after_s: float = 0.0) -> list[Message]:
        """Messages on `<base>/<suffix>` received after monotonic time `after_s`."""
        topic = f"{self.base}/{suffix}"
        with self._lock:
            return [m for m in self.messages if m.topic == topic and m.at_s > after_s]

    def states(self, after_s: float = 0.0) -> list[tuple[float, dict[str, Any]]]:
        """(received at, state document) of every state received after `after_s`."""
        found = []
        for message in self.on("state", after_s):
            doc = message.json()
            if isinstance(doc, dict):
                found.append((message.at_s, doc))
        return found

    def events(self, after_s: float = 0.0) -> list[tuple[float, dict[str, Any]]]:
        """(received at, event document) of every event received after `after_s`."""
        found = []
        for message in self.on("event", after_s):
            doc = message.json()
            if isinstance(doc, dict):
                found.append((message.at_s, doc))
        return found


Position3 = tuple[float, float, float]


@dataclass(frozen=True)
class Segment:
    """One motion of the carriage (physical mm), and what was on while it moved;
    `at_s`: time.monotonic() when the motors stopped."""

    start: Position3
    end: Position3
    motor_on: bool
    valve_on: bool
    tool: str | None
    at_s: float
    command: str = ""
    cut_short: bool = False

    @property
    def homing(self) -> bool:
        """Whether a homing command (F11-F16, G28) made it."""
        return self.command.split(" ", 1)[0] in HOMING_CODES

    @property
    def xy_mm(self) -> float:
        """How far it went in x/y, mm."""
        return math.dist(self.start[:2], self.end[:2])


@dataclass
class Dose:
    """The valve pin on: from `opened_s` to `closed_s` (time.monotonic(); None while
    open), the carriage's place and the tool on the UTM when it opened."""

    opened_s: float
    at_mm: Position3
    tool: str | None
    closed_s: float | None = None
    closed_by: str | None = None


@dataclass
class PhysicalWatch:
    """The carriage, the blade and the valve of one emulator, seen through its hooks (see
    the module docstring for the definitions). Create and `attach()` it in the emulator's
    event loop; read its lists from any thread once the emulator is quiet."""

    emulator: FirmwareEmulator
    rack: RackTwin
    slots: dict[str, ToolSlot]
    rotary_tools: frozenset[str]
    motor_pin: int = 48
    valve_pin: int = 8
    z_safe_mm: float = 0.0
    z_canopy_mm: float = Z_CANOPY_MM
    segments: list[Segment] = field(default_factory=list)
    doses: list[Dose] = field(default_factory=list)
    motor_writes: list[tuple[float, int, str]] = field(default_factory=list)
    _rest: Position3 = (0.0, 0.0, 0.0)
    _undo: list[Callable[[], None]] = field(default_factory=list)

    def attach(self) -> None:
        """Hook the emulator (in its loop): motion ends, the motor and valve pins, and its
        reset (a reset in the middle of a move ends that move's segment there)."""
        emulator = self.emulator
        self._rest = emulator.physical_position_mm
        self._undo.append(emulator.on_motion_end(self._motion_ended))
        self._undo.append(emulator.pins.on_write(self.motor_pin, self._motor_written))
        self._undo.append(emulator.pins.on_write(self.valve_pin, self._valve_written))
        original = emulator.reset

        def reset() -> None:
            if emulator.moving:
                self._record(emulator.physical_position_mm, cut_short=True)
            original()
            self._rest = emulator.physical_position_mm

        emulator.reset = reset  # type: ignore[method-assign]
        self._undo.append(lambda: delattr(emulator, "reset"))

    def detach(self) -> None:
        """Remove every hook (in the emulator's loop)."""
        while self._undo:
            self._undo.pop()()

    def _on(self, pin: int) -> bool:
        return self.emulator.pins.value(pin) == 1

    def _record(self, end: Position3, *, cut_short: bool = False) -> None:
        self.rack.update()
        received = self.emulator.received
        self.segments.append(Segment(self._rest, end, self._on(self.motor_pin),
                                     self._on(self.valve_pin), self.rack.on_utm,
                                     time.monotonic(), received[-1] if received else "",
                                     cut_short))
        self._rest = end

    def _motion_ended(self, where: Position3) -> None:
        self._record(where)

    def _motor_written(self, event: PinWrite) -> None:
        self.motor_writes.append((time.monotonic(), event.value, event.cause))

    def _valve_written(self, event: PinWrite) -> None:
        is_open = bool(self.doses) and self.doses[-1].closed_s is None
        if event.value and not is_open:
            self.rack.update()
            self.doses.append(Dose(time.monotonic(), self.emulator.physical_position_mm,
                                   self.rack.on_utm))
        elif not event.value and is_open:
            self.doses[-1].closed_s = time.monotonic()
            self.doses[-1].closed_by = event.cause

    # -- what it saw ---------------------------------------------------------------------

    def is_slide(self, segment: Segment) -> bool:
        """Whether `segment` is a rack slide: horizontal at a slot's docking height, along
        the line from the slot to its pull-out point."""
        for slot in self.slots.values():
            if max(abs(segment.start[2] - slot.z_mm), abs(segment.end[2] - slot.z_mm)) \
                    > SLIDE_TOLERANCE_MM:
                continue
            a = (slot.x_mm, slot.y_mm)
            b = (slot.x_mm + slot.pull_out_dx_mm, slot.y_mm + slot.pull_out_dy_mm)
            if all(_to_segment_mm(p[:2], a, b) <= SLIDE_TOLERANCE_MM
                   for p in (segment.start, segment.end)):
                return True
        return False

    def cuts(self, after_s: float = 0.0) -> list[Segment]:
        """Physical cuts (see the module docstring) that ended after `after_s`."""
        top = self.z_canopy_mm
        return [s for s in self.segments if s.at_s > after_s and s.motor_on
                and s.tool in self.rotary_tools and s.start[2] >= top - 0.5
                and s.end[2] < top - 0.5]

    def lowered_moves(self, after_s: float = 0.0) -> list[Segment]:
        """x/y travel below the safe height outside the rack's slides."""
        low = self.z_safe_mm - Z_TOLERANCE_MM
        return [s for s in self.segments if s.at_s > after_s and s.xy_mm > XY_MOVE_MM
                and min(s.start[2], s.end[2]) < low and not self.is_slide(s)]

    def blade_moves(self, after_s: float = 0.0) -> list[Segment]:
        """x/y travel with the rotary motor pin on (homing included)."""
        return [s for s in self.segments if s.at_s > after_s and s.xy_mm > XY_MOVE_MM
                and s.motor_on]

    def valve_moves(self, after_s: float = 0.0) -> list[Segment]:
        """x/y travel with the valve pin on."""
        return [s for s in self.segments if s.at_s > after_s and s.xy_mm > XY_MOVE_MM
                and s.valve_on]

    def nozzle_doses(self, after_s: float = 0.0) -> list[Dose]:
        """Valve episodes (opened after `after_s`) with the nozzle on the UTM."""
        return [d for d in self.doses if d.opened_s > after_s and d.tool == "nozzle"]


def start_board(config: AppConfig, link_path: Path, time_scale: float, *,
                reset_on_open: bool = False) -> tuple[EmulatorThread, PhysicalWatch]:
    """The FarmBot of `config` as the firmware emulator on a pty behind `link_path`, in
    its own thread, with the tool rack, a depth sensor over the flat canopy and a
    PhysicalWatch attached; booted."""
    hw = config.hardware
    geometry = Geometry.for_limits(hw.x_max_mm, hw.y_max_mm, hw.z_soil_mm)
    board = EmulatorThread(EmulatorOptions(time_scale=time_scale, geometry=geometry,
                                           reset_on_open=reset_on_open).build(),
                           link_path=link_path)
    board.start()
    if not wait_for(lambda: board.emulator.booted, 10.0):
        board.stop()
        raise RuntimeError("the emulator did not boot")
    tools = config.tools

    def attach() -> PhysicalWatch:
        emulator = board.emulator
        rack = RackTwin(emulator, tools.slots(), verification_pin=tools.tool_verification_pin)
        calibration = DepthCalibration.fit(list(tools.depth.calibration))
        attach_depth_sensor(emulator, tools.depth.input.pin, calibration, canopy_distance_cm)
        watch = PhysicalWatch(emulator, rack, tools.slots(), frozenset(tools.rotary.variants),
                              motor_pin=tools.rotary.motor.pin, valve_pin=tools.nozzle.valve.pin,
                              z_safe_mm=hw.z_safe_mm)
        watch.attach()
        return watch

    return board, board.call(attach)


def moves(segments: list[Segment]) -> int:
    """How many commands made `segments` (in order): a homing's rounds are one move."""
    count, last = 0, None
    for segment in segments:
        if segment.command != last or not segment.command:
            count += 1
        last = segment.command
    return count


def _to_segment_mm(p: tuple[float, ...], a: tuple[float, float], b: tuple[float, float]
                   ) -> float:
    """Distance from point `p` to the line segment a-b, mm."""
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy)
                                              / length2))
    return math.dist((p[0], p[1]), (ax + t * dx, ay + t * dy))


def nearest(spot: tuple[float, float], places: dict[str, tuple[float, float]],
            within_mm: float) -> str | None:
    """The name in `places` nearest to `spot`, None when none is within `within_mm`."""
    best = min(places, key=lambda n: math.dist(spot, places[n]), default=None)
    if best is None or math.dist(spot, places[best]) > within_mm:
        return None
    return best


def wait_for(predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.05) -> bool:
    """Poll `predicate` until it holds (True) or `timeout_s` passed (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


def journal_rows(path: Path, table: str) -> list[dict[str, Any]]:
    """Every row of `table` of the journal at `path`, opened read-only."""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    db.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in db.execute(f"SELECT * FROM {table} ORDER BY rowid")]
    finally:
        db.close()
