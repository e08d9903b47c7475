"""Fixtures for the application tests: a real mosquitto on a free loopback port, an MQTT
probe (a second paho client that records everything under the garden's topics), fast
configurations (the firmware emulator at 100x, the twin camera at 2 px/cm, a small
placement), and the app built on them."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import getpass
import json
import shutil
import socket
import subprocess
import threading
import time
import tomllib
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion

from edge.app.app import GardenApp
from edge.app.clock import SimClock
from edge.app.config import AppConfig, parse_config
from edge.app.service import build_app

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
ROOT_DIR = Path(__file__).resolve().parents[2]
GARDEN = "t1"
BERLIN = dt.timezone(dt.timedelta(hours=2))  # CEST, the garden's offset in May

PLACEMENT = {
    "name": "four",
    "bed": {"width_cm": 150, "height_cm": 150},
    "plants": [
        {"id": "kale_1", "type": "kale", "x_cm": 30, "y_cm": 30},
        {"id": "borage_1", "type": "borage", "x_cm": 115, "y_cm": 35},
        {"id": "kale_2", "type": "kale", "x_cm": 35, "y_cm": 115},
        {"id": "turnip_1", "type": "turnip", "x_cm": 110, "y_cm": 115},
    ],
}


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Broker:
    """mosquitto on 127.0.0.1:`port`, anonymous, started and stopped by the tests."""

    def __init__(self, folder: Path, port: int) -> None:
        self.port = port
        self.conf = folder / "mosquitto.conf"
        # persistence: the probe's session (clean_session=False) and its queued messages
        # survive a broker restart, as an operator's Home Assistant session does
        self.conf.write_text(f"user {getpass.getuser()}\n"  # root: do not drop to 'mosquitto'
                             f"listener {port} 127.0.0.1\nallow_anonymous true\n"
                             f"persistence true\npersistence_location {folder}/\n"
                             f"log_dest stderr\n")
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start and wait until the port accepts connections."""
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited with {self.proc.returncode} "
                                   f"(its configuration: {self.conf})")
            with contextlib.suppress(OSError), socket.create_connection(
                    ("127.0.0.1", self.port), timeout=0.2):
                return
            time.sleep(0.02)
        raise RuntimeError("mosquitto did not start")

    def stop(self) -> None:
        """Stop the broker (SIGTERM, then wait)."""
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(10)
            self.proc = None


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    """A running mosquitto."""
    made = Broker(tmp_path, free_port())
    made.start()
    yield made
    made.stop()


@dataclass
class Message:
    """One received message."""

    topic: str
    payload: bytes
    retain: bool

    def json(self) -> Any:
        """The payload as JSON."""
        return json.loads(self.payload)


@dataclass
class Probe:
    """An operator's MQTT client: records every message under `polyprune/#` and
    `homeassistant/#`, and publishes commands."""

    port: int
    messages: list[Message] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    client: mqtt.Client | None = None

    def start(self) -> None:
        """Connect and subscribe (retained messages arrive too)."""
        client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"probe-{time.time_ns()}",
                             clean_session=False)
        client.on_message = self._on_message
        connected = threading.Event()
        client.on_connect = lambda c, *a: (c.subscribe([("polyprune/#", 1),
                                                        ("homeassistant/#", 1)]),
                                           connected.set())
        client.reconnect_delay_set(0.1, 0.5)  # type: ignore[arg-type]
        client.connect("127.0.0.1", self.port)
        client.loop_start()
        assert connected.wait(5), "the probe could not connect"
        self.client = client

    def stop(self) -> None:
        """Disconnect."""
        if self.client is not None:
            self.client.disconnect()
            self.client.loop_stop()

    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        with self.lock:
            self.messages.append(Message(msg.topic, bytes(msg.payload), bool(msg.retain)))

    def on(self, suffix: str) -> list[Message]:
        """Messages whose topic ends with `suffix`."""
        with self.lock:
            return [m for m in self.messages if m.topic.endswith(suffix)]

    def _find(self, suffix: str, test: Callable[[Message], bool], after: int) -> Message | None:
        with self.lock:
            found = [m for m in self.messages[after:] if m.topic.endswith(suffix)]
        for m in found:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                if test(m):
                    return m
        return None

    def _missing(self, suffix: str, timeout_s: float) -> AssertionError:
        return AssertionError(f"no message on ...{suffix} passing the test within "
                              f"{timeout_s} s; seen: {[m.payload[:160] for m in self.on(suffix)]}")

    async def wait_for(self, suffix: str, test: Callable[[Message], bool] = lambda m: True,
                       timeout_s: float = 20.0, after: int = 0) -> Message:
        """The first message on `...suffix` (index >= after) passing `test` (async: the
        app's loop keeps running meanwhile)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = self._find(suffix, test, after)
            if found is not None:
                return found
            await asyncio.sleep(0.02)
        raise self._missing(suffix, timeout_s)

    def wait_for_sync(self, suffix: str, test: Callable[[Message], bool] = lambda m: True,
                      timeout_s: float = 20.0, after: int = 0) -> Message:
        """wait_for for synchronous tests (the service in another process)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = self._find(suffix, test, after)
            if found is not None:
                return found
            time.sleep(0.02)
        raise self._missing(suffix, timeout_s)

    def mark(self) -> int:
        """The number of messages so far (for wait_for(after=...))."""
        with self.lock:
            return len(self.messages)

    def command(self, name: str, payload: str | bytes = b"") -> None:
        """Publish a command."""
        assert self.client is not None
        self.client.publish(f"polyprune/{GARDEN}/cmd/{name}", payload, qos=1).wait_for_publish(5)


@pytest.fixture
def probe(broker: Broker) -> Iterator[Probe]:
    """A connected probe."""
    made = Probe(broker.port)
    made.start()
    yield made
    made.stop()


def config_toml(data_dir: Path, port: int, *, extra: str = "", placement: str | None = None,
                camera: str = 'source = "twin"\ntwin_px_per_cm = 2.0\npx_per_cm = 2.0',
                segmentation: str = "twin-truth", cycle_start: str = "2026-05-01",
                cut_speed_pct: float = 100.0, prune_points: str = "baseline",
                servo: bool = False, farmbot: str = "emulator") -> str:
    """A fast test configuration as TOML text."""
    if placement is None:
        path = data_dir / "placement.json"
        data_dir.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(PLACEMENT))
        placement = str(path)
    return f"""
[garden]
id = "{GARDEN}"
cycle_start = {cycle_start}
timezone = "Europe/Berlin"
placement = "{placement}"
policy = "analytic"
[schedule]
prune_first_day = 30
[mqtt]
host = "127.0.0.1"
port = {port}
reconnect_min_s = 0.1
reconnect_max_s = 0.5
keepalive_s = 5
[hardware]
farmbot = "{farmbot}"
gpio = "mock"
time_scale = 100.0
canopy_cm = 20.0
[camera]
{camera}
[perception]
segmentation = "{segmentation}"
tracker = "kmeans"
model = "{ROOT_DIR / 'models' / 'segmentation.onnx'}"
prune_points = "{prune_points}"
prune_point_model = "{ROOT_DIR / 'models' / 'prunepoints.onnx'}"
servo = {str(servo).lower()}
[service]
data_dir = "{data_dir}"
loop_tick_s = 0.2
[tools]
[tools.rotary]
spin_up_s = 0.0
cut_speed_pct = {cut_speed_pct}
[tools.rotary.variants.rotary_y]
cut_axis = "y"
slot = {{ x_mm = 20, y_mm = 250, z_mm = -60.0, speed_pct = 100.0, pull_out_dx_mm = 60.0 }}
geometry = {{ sensor_above_tip_mm = 80 }}
[tools.rotary.variants.rotary_x]
cut_axis = "x"
slot = {{ x_mm = 20, y_mm = 400, z_mm = -60.0, speed_pct = 100.0, pull_out_dx_mm = 60.0 }}
geometry = {{ sensor_above_tip_mm = 80 }}
[tools.shears]
close_s = 0.02
reopen_s = 0.02
settle_s = 0.0
[tools.nozzle]
flow_ml_per_s = 4000.0
valve_max_open_s = 1.0
dose_z_mm = -40.0
slot = {{ x_mm = 20, y_mm = 100, z_mm = -60.0, speed_pct = 100.0, pull_out_dx_mm = 60.0 }}
[tools.depth]
samples = 1
{extra}
"""


def make_config(data_dir: Path, port: int, **kwargs: Any) -> AppConfig:
    """The fast test configuration, validated."""
    return parse_config(tomllib.loads(config_toml(data_dir, port, **kwargs)), "test", env={})


def local(day: int, hour: int, minute: int = 0) -> dt.datetime:
    """Cycle day `day` (from 2026-05-01) at hour:minute Berlin summer time."""
    return dt.datetime(2026, 5, 1, hour, minute, tzinfo=BERLIN) + dt.timedelta(days=day)


@pytest.fixture
async def make_app(tmp_path: Path, broker: Broker) -> AsyncIterator[Callable[..., Any]]:
    """`await make_app(start=local(31, 19, 29), **config kwargs)`: a started GardenApp on a
    stopped simulated clock (move it with app.clock.jump_to)."""
    made: list[GardenApp] = []

    async def factory(start: dt.datetime, *, data_dir: Path | None = None,
                      auto_advance: bool = False, **kwargs: Any) -> GardenApp:
        config = make_config(data_dir or tmp_path / "data", broker.port, **kwargs)
        clock = SimClock(start, rate=0.0, auto_advance=auto_advance)
        app = await build_app(config, clock=clock)
        made.append(app)
        await app.start()
        return app

    yield factory
    for app in made:
        await app.stop("test over")


@pytest.fixture
async def garden(tmp_path: Path) -> AsyncIterator[Any]:
    """A small GardenContext for the room tests (tests/app/rooms.py)."""
    from tests.app.rooms import make_garden

    made = make_garden(tmp_path)
    yield made
    made.worker.close()
    await made.journal_thread.close()
