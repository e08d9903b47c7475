"""E-stop latency: from an operator's MQTT publish on `.../cmd/estop` to the `E` byte on the
FarmBot's serial line.

    .venv/bin/python tools/bench_estop.py [--runs 50] [--busy] [--json OUT]

It starts its own mosquitto on a free loopback port, the firmware emulator on a pty in its
own thread (the "board", with the emulated tool rack), and the garden service (GardenApp
with the real MQTT client, link, gantry and tools) in this process's event loop. An
operator client in another thread publishes `estop` and times until the emulator's thread
reads `E` from the pty (both on time.perf_counter); then `unlock`, and again. `--busy`
keeps the gantry moving (an irrigation round) during the measurements, so the E has to
overtake a queued motion command. Prints min / median / p95 / max in ms.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import json
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drivers.farmbot.emulator import FirmwareEmulator  # noqa: E402
from drivers.farmbot.pty_server import EmulatorThread  # noqa: E402
from drivers.tools.emulation import RackTwin  # noqa: E402
from edge.app.clock import SimClock  # noqa: E402
from edge.app.config import parse_config  # noqa: E402
from edge.app.hardware import tools_config  # noqa: E402
from edge.app.machine import AppState  # noqa: E402
from edge.app.service import build_app  # noqa: E402

TIME_SCALE = 100.0
CONFIG = """
[garden]
id = "bench"
cycle_start = 2026-05-01
timezone = "UTC"
placement = "paper-16"
[mqtt]
host = "127.0.0.1"
port = {port}
reconnect_min_s = 0.1
reconnect_max_s = 0.5
[hardware]
farmbot = "serial://{tty}"
gpio = "mock"
[camera]
source = "twin"
twin_px_per_cm = 1.0
px_per_cm = 1.0
[service]
data_dir = "{data}"
[tools.rotary]
spin_up_s = 0.0
[tools.rotary.variants.rotary_y]
cut_axis = "y"
slot = {{ x_mm = 20.0, y_mm = 250.0, z_mm = -350.0, measured = true }}
[tools.rotary.variants.rotary_x]
cut_axis = "x"
slot = {{ x_mm = 20.0, y_mm = 400.0, z_mm = -350.0, measured = true }}
[tools.halves.left]
origin_x_mm = 150.0
origin_y_mm = 0.0
measured = true
[tools.depth]
calibration_measured = true
[tools.nozzle]
flow_ml_per_s = 4000.0
valve_max_open_s = 1.0
dose_z_mm = -40.0
flow_measured = true
slot = {{ x_mm = 20.0, y_mm = 100.0, z_mm = -350.0, measured = true }}
"""  # the emulator stands for a commissioned machine: every placeholder marked measured


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_broker(folder: Path, port: int, extra: str = "") -> subprocess.Popen[bytes]:
    """mosquitto on 127.0.0.1:port, anonymous (`extra`: more configuration lines)."""
    conf = folder / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\nset_tcp_nodelay true\n"
                    + extra)
    exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    proc = subprocess.Popen([exe, "-c", str(conf)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            return proc
        time.sleep(0.02)
    proc.kill()
    raise RuntimeError("mosquitto did not start")


class Operator:
    """The operator's client: publishes commands, sees their replies."""

    def __init__(self, port: int) -> None:
        self.results: dict[str, list[str]] = {}
        self.cond = threading.Condition()
        ready = threading.Event()
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="bench-operator")
        self.client.on_connect = lambda c, *a: (c.subscribe("polyprune/bench/cmd/+/result", 1),
                                                ready.set())
        self.client.on_message = self._on_message
        self.client.on_socket_open = lambda c, u, sock: sock.setsockopt(
            socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # no Nagle delay on the command
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()
        if not ready.wait(10):
            raise RuntimeError("the operator could not connect")

    def _on_message(self, client: mqtt.Client, userdata: object, msg: mqtt.MQTTMessage) -> None:
        name = msg.topic.split("/")[-2]
        with self.cond:
            self.results.setdefault(name, []).append(json.loads(msg.payload)["status"])
            self.cond.notify_all()

    def command(self, name: str) -> None:
        """Publish `name` (the publish call itself is what the latency starts from)."""
        self.client.publish(f"polyprune/bench/cmd/{name}", b"", qos=1)

    def wait_result(self, name: str, status: str, count: int, timeout_s: float = 30) -> None:
        """Wait for the `count`-th reply `status` to `name`."""
        with self.cond:
            ok = self.cond.wait_for(
                lambda: self.results.get(name, []).count(status) >= count, timeout_s)
        if not ok:
            raise RuntimeError(f"no {status!r} reply #{count} to {name}: {self.results}")

    def close(self) -> None:
        """Disconnect."""
        self.client.disconnect()
        self.client.loop_stop()


async def wait_state(app: object, state: AppState, timeout_s: float) -> None:
    """Wait until the app is in `state`; RuntimeError after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while app.machine.state != state:  # type: ignore[attr-defined]
        if time.monotonic() > deadline:
            raise RuntimeError(f"the app did not reach {state} (it is "
                               f"{app.machine.state})")  # type: ignore[attr-defined]
        await asyncio.sleep(0.005)


async def bench(runs: int, busy: bool) -> list[float]:
    """`runs` e-stop latencies, ms."""
    folder = Path(tempfile.mkdtemp(prefix="bench-estop-"))
    port = free_port()
    broker = start_broker(folder, port)
    emulator = FirmwareEmulator(time_scale=TIME_SCALE)
    seen = threading.Event()
    stamps: list[float] = []
    feed = emulator.feed

    def timed_feed(data: bytes) -> None:  # the emulator's thread reads the pty
        if b"E" in data:
            stamps.append(time.perf_counter())
            seen.set()
        feed(data)

    emulator.feed = timed_feed  # type: ignore[method-assign]
    board = EmulatorThread(emulator)
    tty = board.start()
    doc = tomllib.loads(CONFIG.format(port=port, tty=tty, data=folder / "data"))
    config = parse_config(doc, "bench", env={})
    twin = board.call(lambda: RackTwin(emulator, tools_config(config).slots()))
    app = await build_app(config, clock=SimClock(dt.datetime(2026, 5, 20, 12, tzinfo=dt.UTC), 0),
                          link_overrides={"time_scale": TIME_SCALE, "command_timeout_s": 1.0})
    await app.start()
    operator = Operator(port)
    latencies: list[float] = []
    try:
        for i in range(1, runs + 1):
            if busy:
                await wait_state(app, AppState.IDLE, 20.0)
                while app.busy:  # the cancelled round's clean-up
                    await asyncio.sleep(0.005)
                app.handle_command("irrigate", b"")
                await wait_state(app, AppState.IRRIGATING, 5.0)
                await asyncio.sleep(0.05)  # the gantry is on its way to the nozzle
            seen.clear()

            def publish_and_wait() -> float:
                t0 = time.perf_counter()
                operator.command("estop")
                if not seen.wait(10):
                    raise RuntimeError("no E on the wire within 10 s")
                return (stamps[-1] - t0) * 1000.0

            latencies.append(await asyncio.to_thread(publish_and_wait))
            await asyncio.to_thread(operator.wait_result, "estop", "done", i)
            operator.command("unlock")
            await asyncio.to_thread(operator.wait_result, "unlock", "done", i)
    finally:
        operator.close()
        await app.stop("bench over")
        board.call(twin.close)
        board.stop()
        broker.terminate()
        broker.wait(10)
        shutil.rmtree(folder, ignore_errors=True)
    return latencies


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--busy", action="store_true", help="measure during an irrigation")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    latencies = asyncio.run(bench(args.runs, args.busy))
    ordered = sorted(latencies)
    figures = {
        "runs": len(latencies),
        "busy": args.busy,
        "min_ms": round(ordered[0], 3),
        "median_ms": round(statistics.median(ordered), 3),
        "p95_ms": round(ordered[max(0, round(0.95 * len(ordered)) - 1)], 3),
        "max_ms": round(ordered[-1], 3),
    }
    print(f"e-stop latency, MQTT publish -> E on the wire ({figures['runs']} runs"
          f"{', gantry busy' if args.busy else ', idle'}): min {figures['min_ms']:.2f} ms, "
          f"median {figures['median_ms']:.2f} ms, p95 {figures['p95_ms']:.2f} ms, "
          f"max {figures['max_ms']:.2f} ms")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
