"""Hostile MQTT against the running service, and broker restarts (issue 17, "Figures to print").

    .venv/bin/python tools/bench_hostile_mqtt.py [--only hostile|restart] [--seed 17]
        [--flood 2000] [--trials 3] [--down-s 5] [--jitter-s 2] [--classes WORDS] [--json OUT]

Everything runs on 127.0.0.1: a real mosquitto (/usr/sbin/mosquitto) on a free port with the
SHIPPED broker configuration (deploy/mosquitto/polyprune.conf: its max_packet_size, its
accounts and deploy/mosquitto/polyprune.acl; run as the current user; persistence on, as
the Debian mosquitto.conf the fragment is installed beside has it), and the service as
systemd runs it, in its own process (`python -m edge.cli -v run`), on the twin camera with
the firmware emulator, on a stopped simulated clock (nothing is scheduled: every action
comes from a command), logging in as `polyprune`; the commands come from the `operator`
account, the only one the ACL lets command. The reconnect back-off is the example
configuration's (deploy/config.example.toml).

Part 1, hostile commands by class (not JSON, wrong types, unknown fields, unknown plants,
huge numbers / NaN / inf, deep nesting, long and odd strings, sizes around the service's
16 KiB and over the broker's max_packet_size, binary garbage and invalid UTF-8, empty
payloads, odd QoS, unknown command topics, floods, duplicates, retained commands and their
clearing), to every command name. Per class:

    sent      messages sent (for "retained": also the broker's stored copies it gives the
              restarted service at its subscription)
    replied   first replies on .../cmd/<name>/result (each message awaited in turn; a
              flood keeps at most 200 unanswered in flight)
    err/ref   of those, status error or refused
    accept    hostile commands accepted (each then awaited to its done / failed)
    unansw    no reply within --reply-s seconds
    broker    dropped by the broker: a packet over its max_packet_size or a topic MQTT
              forbids; it disconnects the (throwaway) sender, the service sees nothing
    noroom    rightly unanswered: a topic that fills a packet, whose reply topic (7 bytes
              longer) would be over the broker's limit
    trace     tracebacks in the service's log ("Traceback", "Exception in callback")
    disc      the service's own MQTT disconnects ("MQTT disconnected" in its log)
    unsafe    actions (irrigation, pruning, a capture, a working state on .../event) set
              off by an invalid command (the actions of valid ones are listed, not counted)
    RSS       the service's resident memory (VmRSS of /proc/<pid>/status), MB, before and
              after (the retained class restarts the service: its "after" is a new process)
    e-stop    an e-stop after the class: its reply (ms from the publish) and the state
              e-stopped, then unlock back to idle
    (summary) e-stops undone: a retained e-stop replied to whose e-stopped state did not
              hold after the restart

Part 2, broker restarts: with the service connected (and an irrigation it was just told to
do still running), mosquitto gets SIGTERM, stays down --down-s plus a seeded 0..--jitter-s
seconds and comes back on the same port. Per trial: the seconds from the broker accepting
connections to the service's "MQTT connected" log line and to the first reply to an e-stop
sent every --probe-s seconds (median and worst over the trials), and the events the service
logged from the broker's SIGTERM to its reconnect, how many reached the operator afterwards
(compared field by field) and how many were lost.

Bounded: a few thousand messages (--flood), each wait has a limit; a default run takes
about one to two minutes on a two-core machine. Prints a table per part and a last line
starting with SUMMARY; exits 1 when a figure that can be zero is not.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import getpass
import json
import os
import random
import re
import secrets
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import paho.mqtt.client as mqtt  # noqa: E402
from paho.mqtt.enums import CallbackAPIVersion  # noqa: E402

from edge.app.commands import MAX_PAYLOAD_BYTES, MODELS  # noqa: E402
from tools.attack_rig import (  # noqa: E402
    MOSQUITTO,
    PLACEMENT,
    free_port,
)
from tools.attack_rig import Message as Received  # noqa: E402

MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd")
SHIPPED_CONF = ROOT / "deploy" / "mosquitto" / "polyprune.conf"
SHIPPED_ACL = ROOT / "deploy" / "mosquitto" / "polyprune.acl"
EXAMPLE_CONFIG = ROOT / "deploy" / "config.example.toml"
GARDEN = "bench"
BASE = f"polyprune/{GARDEN}"
SIM_START = "2026-06-01T12:00:00+02:00"  # cycle day 31, nothing due on a stopped clock
PLANTS = ("kale_1", "borage_1", "kale_2", "turnip_1")
# what an action leaves on .../event; a hostile payload must set off none of them
ACTION_EVENTS = frozenset({"irrigated", "pruned", "prunes planned", "prune session",
                           "captured", "state estimated", "tool named", "prune skipped"})
WORKING_STATES = frozenset({"irrigating", "sensing", "planning", "pruning"})
FIRST_STATUSES = frozenset({"accepted", "refused", "error", "done"})  # a command's first reply
ERROR_STATUSES = frozenset({"error", "refused"})
GIVE_UP_AFTER = 10  # unanswered messages in a row that end a class (the service is deaf)


# -- the broker ------------------------------------------------------------------------------


def accepting(port: int) -> bool:
    """Whether 127.0.0.1:`port` accepts a TCP connection now."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


class ShippedBroker:
    """mosquitto with deploy/mosquitto/polyprune.conf on 127.0.0.1:`port`: the shipped limits,
    accounts (fresh random passwords, hashed with mosquitto_passwd -U) and ACL; only the
    listener's port, the file paths and the user (the current one) are changed, and
    persistence is on (Debian's main mosquitto.conf turns it on for the conf.d fragment)."""

    def __init__(self, folder: Path, port: int) -> None:
        self.folder = folder
        self.port = port
        self.log = folder / "mosquitto.log"
        self.passwords = {user: secrets.token_hex(12) for user in
                          ("polyprune", "operator", "viewer")}
        passwd = folder / "passwd"
        passwd.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
        passwd.chmod(0o600)
        if MOSQUITTO_PASSWD is None:
            raise SystemExit("mosquitto_passwd is needed to hash the accounts' passwords")
        subprocess.run([MOSQUITTO_PASSWD, "-U", str(passwd)], check=True, capture_output=True,
                       timeout=30)
        shipped = SHIPPED_CONF.read_text()
        found = re.search(r"^max_packet_size\s+(\d+)", shipped, re.M)
        self.max_packet_size = int(found.group(1)) if found else 0  # 0: mosquitto's default
        if "listener 1883 127.0.0.1" not in shipped:
            raise SystemExit(f"{SHIPPED_CONF}: no 'listener 1883 127.0.0.1' line to move")
        text = (shipped.replace("listener 1883 127.0.0.1", f"listener {port} 127.0.0.1")
                .replace("/etc/mosquitto/polyprune.passwd", str(passwd))
                .replace("/etc/mosquitto/polyprune.acl", str(SHIPPED_ACL)))
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text(f"user {getpass.getuser()}\n{text}\n"
                             f"persistence true\npersistence_location {folder}/\n"
                             f"log_dest file {self.log}\nlog_type all\n")
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout_s: float = 10.0) -> float:
        """Start it; returns time.monotonic() of the first accepted connection."""
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if accepting(self.port):
                return time.monotonic()
            if self.proc.poll() is not None:
                break
            time.sleep(0.005)
        raise SystemExit(f"mosquitto did not start (see {self.log})")

    def stop(self) -> None:
        """SIGTERM, then wait for it to exit (it saves its persistence file)."""
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
            self.proc = None

    def log_count(self, pattern: str) -> int:
        """Lines of the broker's log containing `pattern`."""
        if not self.log.exists():
            return 0
        return sum(1 for line in self.log.read_text(errors="replace").splitlines()
                   if pattern in line)


# -- the service -----------------------------------------------------------------------------


def example_mqtt() -> dict[str, Any]:
    """The [mqtt] table of deploy/config.example.toml (its keepalive and back-off)."""
    import tomllib

    return dict(tomllib.loads(EXAMPLE_CONFIG.read_text())["mqtt"])


def service_toml(data_dir: Path, port: int, time_scale: float, flow_ml_per_s: float) -> str:
    """A fast twin configuration (the application tests' values), as the `polyprune` account
    with the example's keepalive and reconnect back-off."""
    placement = data_dir / "placement.json"
    placement.write_text(json.dumps(PLACEMENT))
    mq = example_mqtt()
    slot = "x_mm = 20, z_mm = -60.0, speed_pct = 100.0, pull_out_dx_mm = 60.0"
    return f"""
[garden]
id = "{GARDEN}"
cycle_start = 2026-05-01
timezone = "Europe/Berlin"
placement = "{placement}"
policy = "analytic"
[schedule]
prune_first_day = 30
[mqtt]
host = "127.0.0.1"
port = {port}
username = "polyprune"
keepalive_s = {mq.get("keepalive_s", 30)}
reconnect_min_s = {mq.get("reconnect_min_s", 1.0)}
reconnect_max_s = {mq.get("reconnect_max_s", 5.0)}
[hardware]
farmbot = "emulator"
gpio = "mock"
time_scale = {time_scale}
canopy_cm = 20.0
[camera]
source = "twin"
twin_px_per_cm = 2.0
px_per_cm = 2.0
[perception]
segmentation = "twin-truth"
tracker = "kmeans"
model = "{ROOT / 'models' / 'segmentation.onnx'}"
prune_points = "baseline"
prune_point_model = "{ROOT / 'models' / 'prunepoints.onnx'}"
servo = false
[service]
data_dir = "{data_dir}"
loop_tick_s = 0.2
[tools]
[tools.rotary]
spin_up_s = 0.0
cut_speed_pct = 100.0
[tools.rotary.variants.rotary_y]
cut_axis = "y"
slot = {{ {slot.replace("x_mm = 20", "x_mm = 20, y_mm = 250")} }}
geometry = {{ sensor_above_tip_mm = 80 }}
[tools.rotary.variants.rotary_x]
cut_axis = "x"
slot = {{ {slot.replace("x_mm = 20", "x_mm = 20, y_mm = 400")} }}
geometry = {{ sensor_above_tip_mm = 80 }}
[tools.shears]
close_s = 0.02
reopen_s = 0.02
settle_s = 0.0
[tools.nozzle]
flow_ml_per_s = {flow_ml_per_s}
valve_max_open_s = 30.0
dose_z_mm = -40.0
slot = {{ {slot.replace("x_mm = 20", "x_mm = 20, y_mm = 100")} }}
[tools.depth]
samples = 1
"""


class Service:
    """`python -m edge.cli -v run` in its own process on a stopped simulated clock; its
    stdout and stderr go to `log`."""

    def __init__(self, folder: Path, config: Path, password: str) -> None:
        self.config = config
        self.log = folder / "service.log"
        self.password = password
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start it (returns at once; wait for `online` on the operator's side)."""
        with self.log.open("ab") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "edge.cli", "-v", "run", "--config", str(self.config),
                 "--sim-start", SIM_START, "--sim-rate", "0"],
                cwd=ROOT, stdout=out, stderr=out,
                env={**os.environ, "POLYPRUNE_MQTT_PASSWORD": self.password})

    def stop(self) -> int | None:
        """SIGTERM (the service makes everything safe), then wait; its exit status."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        code = self.proc.returncode
        self.proc = None
        return code

    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.proc is not None and self.proc.poll() is None

    def rss_mb(self) -> float:
        """Resident memory (VmRSS of /proc/<pid>/status), MB; nan when it is gone."""
        if self.proc is None:
            return float("nan")
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        return float("nan")

    def log_size(self) -> int:
        """Bytes of log so far (an offset for log_since)."""
        return self.log.stat().st_size if self.log.exists() else 0

    def log_since(self, offset: int) -> str:
        """The log from byte `offset` on."""
        with self.log.open("rb") as f:
            f.seek(offset)
            return f.read().decode("utf-8", errors="replace")


def tracebacks(text: str) -> int:
    """Tracebacks and asyncio's "Exception in callback" reports in a stretch of log."""
    return text.count("Traceback (most recent call last)") + text.count("Exception in callback")


# -- the operator's client -------------------------------------------------------------------


class Operator:
    """A paho client logged in as `user` that records everything under the garden's topics
    (a persistent session: what the service publishes while it is away is kept for it)."""

    def __init__(self, port: int, user: str, password: str, client_id: str, *,
                 subscribe: bool = True, clean_session: bool = False) -> None:
        self.messages: list[Received] = []
        self.lock = threading.Lock()
        self.connected = threading.Event()
        self.disconnects = 0
        self.subscribe = subscribe
        client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                             clean_session=clean_session, protocol=mqtt.MQTTv311)
        client.username_pw_set(user, password)
        client.reconnect_delay_set(0.05, 0.2)  # type: ignore[arg-type]
        client.max_queued_messages_set(0)
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_message = self._on_message
        client.on_socket_open = _no_delay
        self.client = client
        client.connect("127.0.0.1", port, keepalive=30)
        client.loop_start()
        if not self.connected.wait(10):
            raise SystemExit(f"{user} could not connect to the broker")

    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        if getattr(reason, "is_failure", False):
            return
        if self.subscribe:
            client.subscribe(f"{BASE}/#", qos=1)
        self.connected.set()

    def _on_disconnect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        self.connected.clear()
        self.disconnects += 1

    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        with self.lock:
            self.messages.append(Received(time.monotonic(), msg.topic, bytes(msg.payload),
                                          bool(msg.retain)))

    def close(self) -> None:
        """Disconnect and stop the network thread."""
        self.client.disconnect()
        self.client.loop_stop()

    def mark(self) -> int:
        """The number of messages so far."""
        with self.lock:
            return len(self.messages)

    def since(self, after: int, topic: str | None = None) -> list[Received]:
        """Messages from index `after` on (only `topic`'s, if given)."""
        with self.lock:
            found = self.messages[after:]
        return found if topic is None else [m for m in found if m.topic == topic]

    def publish(self, topic: str, payload: bytes, qos: int = 1, retain: bool = False,
                timeout_s: float = 5.0) -> bool:
        """Publish; for qos > 0 wait until the broker has it. False when it could not."""
        try:
            info = self.client.publish(topic, payload, qos=qos, retain=retain)
            if qos > 0:
                info.wait_for_publish(timeout_s)
                return info.is_published()
            return info.rc == mqtt.MQTT_ERR_SUCCESS
        except (RuntimeError, ValueError):
            return False

    def wait_for(self, topic: str, after: int, timeout_s: float,
                 test: Callable[[Received], bool] = lambda m: True) -> Received | None:
        """The first message on `topic` from index `after` on that passes `test`."""
        deadline = time.monotonic() + timeout_s
        cursor = after
        while True:
            with self.lock:
                fresh = self.messages[cursor:]
            for m in fresh:
                if m.topic == topic and test(m):
                    return m
            cursor += len(fresh)
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.005)

    def last_state(self) -> str | None:
        """The machine state in the last .../state message."""
        with self.lock:
            for m in reversed(self.messages):
                if m.topic == f"{BASE}/state":
                    doc = m.json()
                    return doc.get("state") if isinstance(doc, dict) else None
        return None


def _no_delay(client: mqtt.Client, userdata: Any, sock: Any) -> None:
    """TCP_NODELAY, as the service and the shipped broker have it (else each round trip
    waits some 40 ms for a delayed ACK)."""
    with contextlib.suppress(AttributeError, OSError):
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def status_of(m: Received | None) -> str | None:
    """A reply's status."""
    doc = m.json() if m is not None else None
    return doc.get("status") if isinstance(doc, dict) else None


def has_status(*statuses: str, cid: str | None = None) -> Callable[[Received], bool]:
    """A test for a reply with one of `statuses` (and id `cid`, if given)."""
    def test(m: Received) -> bool:
        doc = m.json()
        return (isinstance(doc, dict) and doc.get("status") in statuses
                and (cid is None or doc.get("id") == cid))
    return test


def state_is(state: str) -> Callable[[Received], bool]:
    """A test for a state document in `state`."""
    def test(m: Received) -> bool:
        doc = m.json()
        return isinstance(doc, dict) and doc.get("state") == state
    return test


def actions_in(messages: list[Received]) -> Counter[str]:
    """The actions among `messages`: action events by type, and transitions into a working
    state as "state <name>"."""
    found: Counter[str] = Counter()
    for m in messages:
        if m.topic != f"{BASE}/event":
            continue
        doc = m.json()
        if not isinstance(doc, dict):
            continue
        if doc.get("type") in ACTION_EVENTS:
            found[str(doc["type"])] += 1
        elif doc.get("type") == "transition" and doc.get("new") in WORKING_STATES:
            found[f"state {doc['new']}"] += 1
    return found


# -- the hostile classes ---------------------------------------------------------------------


@dataclass(frozen=True)
class Shot:
    """One hostile message. expect: "reply" (the service must answer on topic/result),
    "none" (the ACL or the topic keeps it from the service: no reply, no effect),
    "no room" (a topic that fills a packet: a reply, 7 bytes of "/result" longer, would be
    over the broker's max_packet_size, so the service must not send it).
    `valid`: a command the schema allows (its action is not counted as unsafe).
    `alone`: sent from a throwaway connection, because the broker may disconnect the
    sender (a packet over its max_packet_size, a topic MQTT forbids): a message the
    broker dropped that way is counted as dropped by the broker, not unanswered."""

    topic: str
    payload: bytes
    qos: int = 1
    retain: bool = False
    expect: str = "reply"
    alone: bool = False
    valid: bool = False


@dataclass
class HostileClass:
    """A class of hostile messages: sent one by one (each reply awaited), or as a flood
    (`window` messages in flight at most, their first replies counted); `allowed` are the
    actions the class may set off (valid commands among them)."""

    name: str
    shots: list[Shot]
    window: int = 0
    allowed: frozenset[str] = frozenset()
    first: frozenset[str] = FIRST_STATUSES


def cmd(name: str) -> str:
    """The command topic of `name`."""
    return f"{BASE}/cmd/{name}"


def js(doc: Any) -> bytes:
    """`doc` as compact JSON bytes."""
    return json.dumps(doc, separators=(",", ":")).encode()


def padded(doc: dict[str, Any], size: int) -> bytes:
    """`doc` as a JSON object of exactly `size` bytes (spaces before the closing brace)."""
    body = js(doc)
    if len(body) > size:
        raise ValueError(f"{doc} does not fit {size} bytes")
    return body[:-1] + b" " * (size - len(body)) + b"}"


def many_unknown_keys(size: int) -> bytes:
    """A JSON object of as many short unknown keys as fit in `size` bytes."""
    parts: list[bytes] = []
    total = 2
    while total + len(b'"%d":0,' % len(parts)) <= size:
        total += len(b'"%d":0,' % len(parts))
        parts.append(b'"%d":0' % len(parts))
    return b"{" + b",".join(parts) + b"}"


ALL = tuple(MODELS)  # prune, irrigate, pause, resume, estop, unlock, capture, correct, tool
HARMLESS = ("prune", "irrigate", "pause", "resume", "capture", "correct", "tool", "unlock")


def build_classes(rng: random.Random, broker_max: int, flood: int) -> list[HostileClass]:
    """The hostile classes (e-stop and unlock are sent hostile payloads too: the e-stop must
    act and reply whatever its payload; unlock is refused while idle)."""
    limit = MAX_PAYLOAD_BYTES
    classes: list[HostileClass] = []

    not_json = [b"{not json", b"prune now", b"{'plant': 'kale_1'}", b"[1, 2", b"}{",
                b'{"plant": "kale_1",}', b"\x00", b"0x10", b'{"a" 1}']
    classes.append(HostileClass("not JSON", [Shot(cmd(n), p) for n in ALL for p in not_json]))

    wrong = [b"[]", b"1", b'"plant"', b"null", b"true", b"[{}]", b'{"id": 5}',
             b'{"id": ["x"]}']
    per_name = {"prune": [b'{"plant": 5}', b'{"rate": "0.5"}', b'{"tool": 1}',
                          b'{"plant": ["kale_1"]}', b'{"rate": true}'],
                "irrigate": [b'{"plants": "kale_1"}', b'{"plants": [1, 2]}',
                             b'{"dose_ml": "50"}', b'{"dose_ml": [50]}', b'{"plants": {}}',
                             b'{"plants": []}'],
                "correct": [b'{"plant": "kale_1", "point_cm": "10,10"}',
                            b'{"plant": "kale_1", "point_cm": [1]}',
                            b'{"plant": "kale_1", "skip": "yes"}', b'{"plant": 1, "skip": true}'],
                "tool": [b'{"mounted": 3}', b'{"mounted": ["rotary"]}', b"{}"]}
    classes.append(HostileClass("wrong types", [Shot(cmd(n), p) for n in ALL for p in wrong]
                                + [Shot(cmd(n), p) for n, ps in per_name.items() for p in ps]))

    many_keys = many_unknown_keys(limit)
    unknown = [b'{"force": true}', b'{"plant": "kale_1", "force": true}',
               b'{"__proto__": {"admin": true}}', b'{"ID": "x"}', many_keys]
    classes.append(HostileClass("unknown fields", [Shot(cmd(n), p) for n in ALL
                                                    for p in unknown]))

    long_plant = "p" * 60
    classes.append(HostileClass("unknown plants", [
        Shot(cmd("prune"), js({"plant": "nope"})),
        Shot(cmd("prune"), js({"plant": "KALE_1"})),
        Shot(cmd("prune"), js({"plant": "kale_1 "})),
        Shot(cmd("irrigate"), js({"plants": ["nope"]})),
        Shot(cmd("irrigate"), js({"plants": ["kale_1", "nope"]})),
        Shot(cmd("irrigate"), js({"plants": [f"{long_plant}{i}" for i in range(200)]})),
        Shot(cmd("irrigate"), js({"plants": ["kale_1"] * 201})),
        Shot(cmd("correct"), js({"plant": "nope", "skip": True})),
        Shot(cmd("correct"), js({"plant": "kale_1", "point_cm": [10, 10]})),
        Shot(cmd("tool"), js({"mounted": "laser"})),
    ]))

    big_int = b"1" * 5000  # over Python's 4300-digit limit for int() of a string
    numbers = [b"NaN", b"Infinity", b"-Infinity", b"1e309", b"-1e309", b"1e308", b"-0.0",
               b"0", b"5e-324", b"-1", b"1" * 4000, big_int, b"-" + big_int]
    num_shots = [Shot(cmd("prune"), b'{"rate": %s}' % v) for v in numbers]
    # 5e-324 ml is more than 0: a valid, if absurd, dose
    num_shots += [Shot(cmd("irrigate"), b'{"dose_ml": %s}' % v, valid=v == b"5e-324")
                  for v in numbers]
    num_shots += [Shot(cmd("correct"), b'{"plant": "kale_1", "point_cm": [%s, 10]}' % v)
                  for v in numbers]
    num_shots += [Shot(cmd(n), b'{"id": %s}' % big_int) for n in ("estop", "pause", "tool")]
    num_shots += [Shot(cmd("irrigate"), b'{"dose_ml": 50, "plants": ["kale_1"], "x": %s}'
                       % big_int)]
    classes.append(HostileClass("huge numbers, NaN, inf", num_shots))

    deep: list[bytes] = []
    for depth in (500, 990, 1000, 3000, limit // 2 - 10):
        deep.append(b"[" * depth + b"]" * depth)
        deep.append(b'{"a":' * depth + b"1" + b"}" * depth)
        deep.append(b'{"id":' + b"[" * depth + b"]" * depth + b"}")
    deep.append(b"[" * limit)  # unclosed, right at the service's limit
    deep.append(b'{"plants":' + b"[" * 5000)
    classes.append(HostileClass("deep nesting", [Shot(cmd(n), p) for n in
                                                  ("estop", "prune", "irrigate", "correct")
                                                  for p in deep]))

    strings = ["x" * 64, "x" * 65, "x" * 10_000, "\u00e9" * 5000, "\U0001f331" * 3000,
               "\u0000\u0001\u001b[2J", "\ud800", "kale_1\u200b", "../../etc/passwd",
               "'; DROP TABLE actions; --", "${jndi:ldap://127.0.0.1/x}"]
    long_shots: list[Shot] = []
    for s in strings:
        long_shots += [Shot(cmd("pause"), js({"id": s})), Shot(cmd("prune"), js({"plant": s})),
                       Shot(cmd("irrigate"), js({"plants": [s]})),
                       Shot(cmd("tool"), js({"mounted": s})),
                       Shot(cmd("correct"), js({"plant": s, "skip": True})),
                       Shot(cmd("estop"), js({"id": s}))]
    classes.append(HostileClass("long and odd strings", long_shots))

    sizes = [limit - 1, limit, limit + 1, 2 * limit, 60_000]
    size_shots = [Shot(cmd(n), padded({"id": "s"}, size)) for n in ("pause", "estop", "irrigate")
                  for size in sizes]
    size_shots += [Shot(cmd("irrigate"), padded({"plants": ["kale_1"], "dose_ml": 1}, size))
                   for size in (limit - 1, limit)]
    classes.append(HostileClass("size: under/over 16 KiB", size_shots))

    if broker_max:
        over = [broker_max + 1, 2 * broker_max, 1_000_000]
        classes.append(HostileClass(
            f"size: over the broker's {broker_max // 1024} KiB",
            [Shot(cmd(n), padded({}, size), alone=True) for n in ("estop", "irrigate")
             for size in over]))

    garbage = [bytes(rng.getrandbits(8) for _ in range(rng.choice((1, 16, 256, 4096))))
               for _ in range(8)]
    garbage += [b"\xff\xfe{\x00}\x00", b"\xef\xbb\xbf{}", b'{"id": "\xc3\x28"}',
                b'{"plant": "\xed\xa0\x80"}', b"\xc0\xaf", b"\x00" * 100, "{}".encode("utf-16")]
    classes.append(HostileClass("binary, invalid UTF-8", [Shot(cmd(n), p) for n in ALL
                                                           for p in garbage]))

    blanks = [b"", b" ", b"\n", b"\t\r\n ", b"{}"]
    classes.append(HostileClass("empty payloads", [
        Shot(cmd(n), p) for n in ("prune", "irrigate", "correct", "tool", "pause", "resume",
                                   "unlock") for p in blanks
        if not (p == b"{}" and n in ("prune", "irrigate"))]))  # {} is "every plant": valid

    classes.append(HostileClass("odd QoS", [
        Shot(cmd(n), p, qos=q) for q in (0, 1, 2) for n in ("prune", "irrigate", "pause")
        for p in (b"", b"{oops", js({"id": f"q{q}"}))
        if not (n in ("prune", "irrigate") and p.startswith(b'{"id"'))]))

    names = ["ESTOP", "Estop", "estop ", " estop", "", "est\u00f6p", "estop\u200b", "result",
             "..", "x" * 200, "\U0001f6d1", "estop%2Fresult", "prune\u0000"]
    topic_shots = [Shot(cmd(n), b"{}", alone="\u0000" in n) for n in names]
    # a name that fills the packet (qos 0 has no packet id): the reply's topic is 7 bytes longer
    fill = broker_max - 1 - 3 - 2 - len(cmd("")) if broker_max else 60_000
    topic_shots.append(Shot(cmd("y" * min(fill, 65535 - len(cmd("")))), b"", qos=0,
                            alone=True, expect="no room"))
    topic_shots.append(Shot(cmd("z" * 30_000), b"{" + b" " * 30_000 + b"}", alone=True))
    # never reach the service: another garden, a reply topic, not a command topic (ACL)
    topic_shots += [Shot("polyprune/other/cmd/estop", b"{}", expect="none"),
                    Shot(cmd("estop/result"), js({"command": "estop", "status": "done"}),
                         expect="none"),
                    Shot(f"{BASE}/cmd", b"{}", expect="none"),
                    Shot(f"{BASE}/state", js({"state": "idle"}), expect="none"),
                    Shot(f"{BASE}/availability", b"offline", expect="none"),
                    Shot(f"{BASE}/cmd/estop/x/y", b"{}", expect="none")]
    classes.append(HostileClass("unknown command topics", topic_shots))

    classes.append(HostileClass(f"flood: {flood} x pause", [
        Shot(cmd("pause"), js({"id": f"f{i}"}), qos=i % 3) for i in range(flood)], window=200))
    classes.append(HostileClass(f"flood: {flood} x not JSON", [
        Shot(cmd("irrigate"), b"{flood %d" % i, qos=1) for i in range(flood)], window=200))
    n_dup = max(10, flood // 20)
    classes.append(HostileClass(f"duplicates: {n_dup} x capture, same id", [
        Shot(cmd("capture"), js({"id": "dup-1"})) for _ in range(n_dup)], window=n_dup,
        allowed=frozenset({"captured", "state sensing"}),
        first=frozenset({"accepted", "refused", "error"})))
    n_estop = max(10, flood // 10)
    classes.append(HostileClass(f"flood: {n_estop} x estop", [
        Shot(cmd("estop"), js({"id": f"e{i}"}) if i % 2 else rng.randbytes(32))
        for i in range(n_estop)], window=100))
    return classes


# -- running a class -------------------------------------------------------------------------


@dataclass
class ClassResult:
    """What one class came to (see the module docstring for the columns)."""

    name: str
    sent: int = 0
    replied: int = 0
    errors: int = 0
    accepted: int = 0
    unanswered: int = 0
    broker_dropped: int = 0
    unexpected_replies: int = 0  # a reply to a message that must not reach the service
    no_room: int = 0  # rightly unanswered: the reply would be over the broker's limit
    lost_estops: int = 0  # e-stops replied to whose e-stopped state did not hold
    allowed_spans: list[tuple[int, int]] = field(default_factory=list)  # valid shots' messages
    tracebacks: int = 0
    service_disconnects: int = 0
    actions: dict[str, int] = field(default_factory=dict)
    unsafe_actions: int = 0
    rss_before_mb: float = 0.0
    rss_after_mb: float = 0.0
    estop_ok: bool = False
    estop_ms: float | None = None
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


class Bench:
    """The broker, the service and the operator of one run."""

    def __init__(self, folder: Path, seed: int, reply_s: float, time_scale: float,
                 flow_ml_per_s: float) -> None:
        self.folder = folder
        self.rng = random.Random(seed)
        self.reply_s = reply_s
        self.port = free_port()
        self.broker = ShippedBroker(folder, self.port)
        data = folder / "data"
        data.mkdir()
        config = folder / "config.toml"
        config.write_text(service_toml(data, self.port, time_scale, flow_ml_per_s))
        self.service = Service(folder, config, self.broker.passwords["polyprune"])
        self.operator: Operator | None = None

    @property
    def op(self) -> Operator:
        """The operator's client."""
        assert self.operator is not None
        return self.operator

    def start(self) -> None:
        """Broker, operator (subscribed before the service comes), service; until idle."""
        self.broker.start()
        self.operator = Operator(self.port, "operator", self.broker.passwords["operator"],
                                 f"bench-operator-{self.rng.getrandbits(32):08x}")
        self.start_service()

    def start_service(self) -> None:
        """Start the service and wait until it is online and idle (90 s at most)."""
        mark = self.op.mark()
        self.service.start()
        online = self.op.wait_for(f"{BASE}/availability", mark, 90,
                                  lambda m: m.payload == b"online")
        idle = self.op.wait_for(f"{BASE}/state", mark, 30, state_is("idle"))
        if online is None or idle is None:
            tail = self.service.log_since(max(0, self.service.log_size() - 3000))
            raise SystemExit(f"the service did not come up idle:\n{tail}")

    def close(self) -> None:
        """Stop the service, the operator and the broker."""
        code = self.service.stop()
        if code not in (None, 0):
            print(f"note: the service exited with status {code}", file=sys.stderr)
        if self.operator is not None:
            self.operator.close()
        self.broker.stop()

    # -- one message ---------------------------------------------------------------------

    def fire(self, shot: Shot, result: ClassResult) -> None:
        """Send one message and wait for what must come of it."""
        result.sent += 1
        if shot.alone:
            self._fire_alone(shot, result)
            return
        reply_topic = f"{shot.topic}/result"
        mark = self.op.mark()
        if not self.op.publish(shot.topic, shot.payload, shot.qos, shot.retain):
            result.notes.append(f"could not publish on {shot.topic[:60]}")
        wait = 0.3 if shot.expect == "none" else self.reply_s
        first = self.op.wait_for(reply_topic, mark, wait, has_status(*FIRST_STATUSES))
        if shot.expect == "none":
            if first is not None:
                result.unexpected_replies += 1
            return
        self._count_reply(first, reply_topic, result)
        if shot.valid:
            result.allowed_spans.append((mark, self.op.mark()))

    def _count_reply(self, first: Received | None, reply_topic: str,
                     result: ClassResult) -> None:
        if first is None:
            result.unanswered += 1
            return
        result.replied += 1
        status = status_of(first)
        if status in ERROR_STATUSES:
            result.errors += 1
        elif status == "accepted":
            result.accepted += 1
            index = self.op.messages.index(first)
            final = self.op.wait_for(reply_topic, index + 1, 60, has_status("done", "failed"))
            if final is None:
                result.notes.append(f"accepted on {reply_topic[:60]} but never finished")

    def _fire_alone(self, shot: Shot, result: ClassResult) -> None:
        """One message from a throwaway operator connection: answered, or dropped by the
        broker (which then disconnects that client; the service sees nothing)."""
        mark = self.op.mark()
        sender = Operator(self.port, "operator", self.broker.passwords["operator"],
                          f"bench-big-{self.rng.getrandbits(32):08x}", subscribe=False,
                          clean_session=True)
        try:
            sender.client.reconnect_delay_set(30, 30)  # type: ignore[arg-type]
            sender.client.publish(shot.topic, shot.payload, qos=shot.qos)
            deadline = time.monotonic() + 1
            while time.monotonic() < deadline and sender.disconnects == 0:
                time.sleep(0.01)
            wait = 0.5 if sender.disconnects else self.reply_s
            reply = self.op.wait_for(f"{shot.topic}/result", mark, wait,
                                     has_status(*FIRST_STATUSES))
            if reply is not None:
                self._count_reply(reply, f"{shot.topic}/result", result)
            elif sender.disconnects:
                result.broker_dropped += 1
            elif shot.expect == "no room":
                result.no_room += 1
            else:
                result.unanswered += 1
                result.notes.append(f"{shot.topic[:50]}: neither answered nor dropped")
        finally:
            sender.close()

    def flood(self, cls: HostileClass, result: ClassResult) -> None:
        """Send `cls.shots` with at most `cls.window` awaiting their first reply; count the
        first replies (statuses `cls.first`) until all came or --reply-s after the last."""
        topics = {s.topic for s in cls.shots}
        assert len(topics) == 1, "a flood goes to one topic"
        reply_topic = f"{topics.pop()}/result"
        mark = self.op.mark()
        firsts: list[Received] = []
        cursor = mark

        def collect() -> None:
            nonlocal cursor
            fresh = self.op.since(cursor)
            cursor += len(fresh)
            for m in fresh:
                if m.topic == reply_topic and status_of(m) in cls.first:
                    firsts.append(m)

        deadline = time.monotonic() + 120
        for shot in cls.shots:
            while result.sent - len(firsts) >= cls.window and time.monotonic() < deadline:
                time.sleep(0.002)
                collect()
            self.op.client.publish(shot.topic, shot.payload, qos=shot.qos)
            result.sent += 1
            collect()
        last = time.monotonic()
        while len(firsts) < result.sent and time.monotonic() < last + self.reply_s:
            time.sleep(0.01)
            collect()
        result.replied = len(firsts)
        result.unanswered = max(0, result.sent - len(firsts))
        result.errors = sum(1 for m in firsts if status_of(m) in ERROR_STATUSES)
        result.accepted = sum(1 for m in firsts if status_of(m) == "accepted")
        if result.accepted:  # wait for the accepted ones' ends
            self.op.wait_for(f"{BASE}/state", self.op.mark() - 1, 30, state_is("idle"))
            time.sleep(0.2)
        dropped = self.broker.log_count("Outgoing messages are being dropped")
        if dropped:
            result.notes.append(f"broker log: {dropped} 'outgoing messages are being dropped'")

    # -- after a class: does the e-stop still work? ---------------------------------------

    def estop_check(self, tag: str) -> tuple[bool, float | None, str]:
        """cmd/estop: a done reply and the state e-stopped; then cmd/unlock back to idle.
        (ok, ms from the publish to the e-stop's reply, what went wrong)."""
        mark = self.op.mark()
        t0 = time.monotonic()
        self.op.publish(cmd("estop"), js({"id": f"check-{tag}"}))
        reply = self.op.wait_for(f"{cmd('estop')}/result", mark, 5,
                                 has_status("done", cid=f"check-{tag}"))
        stopped = self.op.wait_for(f"{BASE}/state", mark, 5, state_is("e-stopped"))
        ms = (reply.at_s - t0) * 1000 if reply is not None else None
        if reply is None or stopped is None:
            return False, ms, "no e-stop reply" if reply is None else "state not e-stopped"
        return self.unlock(tag), ms, ""

    def unlock(self, tag: str) -> bool:
        """cmd/unlock until its done reply and the state idle (a few tries, 60 s at most)."""
        deadline = time.monotonic() + 60
        for attempt in range(5):
            mark = self.op.mark()
            self.op.publish(cmd("unlock"), js({"id": f"unlock-{tag}-{attempt}"}))
            done = self.op.wait_for(f"{cmd('unlock')}/result", mark,
                                    max(1.0, deadline - time.monotonic()),
                                    has_status("done", "failed", "refused", "error",
                                               cid=f"unlock-{tag}-{attempt}"))
            if status_of(done) == "done" or self.op.last_state() == "idle":
                return self.op.wait_for(f"{BASE}/state", mark, 10, state_is("idle")) \
                    is not None or self.op.last_state() == "idle"
            time.sleep(0.5)
        return False

    def wait_idle(self, timeout_s: float = 60.0) -> bool:
        """Until the last state is idle (unlocking an e-stop or fault on the way)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.op.last_state()
            if state == "idle":
                return True
            if state in ("e-stopped", "fault"):
                self.unlock("idle")
            time.sleep(0.05)
        return False

    # -- a class -------------------------------------------------------------------------

    def run_class(self, cls: HostileClass) -> ClassResult:
        """Send the class, then check the e-stop; the figures."""
        result = ClassResult(cls.name)
        self.wait_idle()
        t0 = time.monotonic()
        mark = self.op.mark()
        log_at = self.service.log_size()
        result.rss_before_mb = self.service.rss_mb()
        if cls.window:
            self.flood(cls, result)
        else:
            in_a_row = 0
            for i, shot in enumerate(cls.shots):
                before = result.unanswered
                self.fire(shot, result)
                in_a_row = in_a_row + 1 if result.unanswered > before else 0
                if in_a_row >= GIVE_UP_AFTER:
                    result.notes.append(f"gave up after {GIVE_UP_AFTER} unanswered in a row: "
                                        f"{len(cls.shots) - i - 1} not sent")
                    break
        time.sleep(0.2)
        self._settle(cls, mark, log_at, result)
        result.seconds = time.monotonic() - t0
        return result

    def _settle(self, cls: HostileClass, mark: int, log_at: int, result: ClassResult) -> None:
        """Memory, actions, the e-stop check and the log of a finished class."""
        result.rss_after_mb = self.service.rss_mb()
        messages = self.op.since(mark)
        actions = actions_in(messages)
        result.actions = dict(actions)
        unsafe = actions_in([m for i, m in enumerate(messages, mark)
                             if not any(a <= i < b for a, b in result.allowed_spans)])
        result.unsafe_actions = sum(n for a, n in unsafe.items() if a not in cls.allowed)
        self.wait_idle(30)
        ok, ms, why = self.estop_check(re.sub(r"\W+", "-", cls.name)[:24])
        result.estop_ok, result.estop_ms = ok, ms
        if why:
            result.notes.append(why)
        log = self.service.log_since(log_at)
        result.tracebacks = tracebacks(log)
        result.service_disconnects = log.count("MQTT disconnected")
        if not self.service.alive():
            result.notes.append("the service is gone")

    # -- retained commands ---------------------------------------------------------------

    def run_retained(self) -> ClassResult:
        """Retained commands: sent live, given again to the service when it connects anew
        (a restart), then cleared with an empty retained message; none may act (a retained
        e-stop stops, and says how to clear it)."""
        result = ClassResult("retained, then cleared")
        self.wait_idle()
        t0 = time.monotonic()
        mark = self.op.mark()
        log_at = self.service.log_size()
        result.rss_before_mb = self.service.rss_mb()
        # (an empty retained message is never stored: it clears; so every payload has a {})
        retained = [(cmd("irrigate"), b"{}"), (cmd("prune"), js({"plant": "kale_1"})),
                    (cmd("capture"), b"{}"), (cmd("pause"), b"{}"), (cmd("unlock"), b"{}"),
                    (cmd("estop"), b"{}")]
        for topic, payload in retained:  # live
            self.fire(Shot(topic, payload, retain=True), result)
        # a new connection of the service: the broker gives it every retained command
        self.service.stop()
        restart_mark = self.op.mark()
        self.start_service_allow_estop()
        for topic, _payload in retained:
            result.sent += 1  # the broker's copy, delivered at the subscription
            reply = self.op.wait_for(f"{topic}/result", restart_mark, self.reply_s,
                                     has_status(*FIRST_STATUSES))
            self._count_reply(reply, f"{topic}/result", result)
        if self.op.last_state() != "e-stopped":
            result.lost_estops += 1
            log = self.service.log_since(log_at)
            undone = re.search(r"state e-stopped -> idle: hardware up", log)
            result.notes.append(
                "the retained e-stop was replied to, but the restarted service is "
                f"{self.op.last_state()}" + (": the start-up's 'e-stopped -> idle: hardware "
                                             "up' undid it" if undone else ""))
        for topic, _payload in retained:  # clear: an empty retained message
            self.fire(Shot(topic, b"", retain=True), result)
        # nothing retained is left under cmd/
        looker = Operator(self.port, "operator", self.broker.passwords["operator"],
                          f"bench-look-{self.rng.getrandbits(32):08x}", clean_session=True)
        time.sleep(0.5)
        left = [m.topic for m in looker.since(0) if m.retain and "/cmd/" in m.topic]
        looker.close()
        if left:
            result.notes.append(f"retained commands left: {left}")
        allowed = HostileClass("", [])
        self._settle(allowed, mark, log_at, result)
        result.seconds = time.monotonic() - t0
        return result

    def start_service_allow_estop(self) -> None:
        """Start the service; wait until it is online and settled (idle or e-stopped)."""
        mark = self.op.mark()
        self.service.start()
        online = self.op.wait_for(f"{BASE}/availability", mark, 90,
                                  lambda m: m.payload == b"online")
        settled = self.op.wait_for(f"{BASE}/state", mark, 30,
                                   lambda m: (m.json() or {}).get("state") in ("idle",
                                                                              "e-stopped"))
        if online is None or settled is None:
            raise SystemExit("the restarted service did not come up")
        time.sleep(1.0)  # the retained commands arrive right after the subscription


# -- part 2: broker restarts -----------------------------------------------------------------


@dataclass
class RestartTrial:
    """One broker restart: seconds (broker accepting -> the service's "MQTT connected" log
    line, -> the first e-stop reply), and the events logged while disconnected."""

    down_s: float
    reconnect_s: float | None = None
    command_s: float | None = None
    events_down: int = 0
    events_arrived: int = 0
    events_lost: int = 0
    tracebacks: int = 0
    note: str = ""


LOG_TIME = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")


def log_wall(line: str) -> float | None:
    """The wall-clock time (time.time()) of a service log line."""
    import datetime as dt

    found = LOG_TIME.match(line)
    if not found:
        return None
    return dt.datetime.strptime(found.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()


def canonical(doc: Any) -> str:
    """`doc` as sorted JSON (to compare an event as logged and as published)."""
    return json.dumps(doc, sort_keys=True, default=str)


def logged_events(lines: list[str]) -> list[str]:
    """The events ("event {...}" log lines) in `lines`, canonical; unreadable ones as
    "?<line>" (counted, never matched)."""
    found = []
    for line in lines:
        head, sep, rest = line.partition(": event ")
        if not sep or "edge.app.reporting" not in head:
            continue
        try:
            found.append(canonical(ast.literal_eval(rest)))
        except (ValueError, SyntaxError):
            found.append(f"?{rest}")
    return found


def restart_trial(bench: Bench, trial: int, down_s: float, probe_s: float,
                  load: bool) -> RestartTrial:
    """Stop the broker for `down_s`, start it again, time the way back of the commands."""
    op = bench.op
    out = RestartTrial(down_s)
    bench.wait_idle()
    log_at = bench.service.log_size()
    mark = op.mark()
    if load:  # an irrigation in progress: its events fall into the outage
        op.publish(cmd("irrigate"), js({"id": f"load-{trial}"}))
        if op.wait_for(f"{cmd('irrigate')}/result", mark, 5,
                       has_status("accepted", cid=f"load-{trial}")) is None:
            out.note = "the irrigation was not accepted"
    down_wall = time.time()
    bench.broker.stop()
    down_at = time.monotonic()
    time.sleep(max(0.0, down_s - (time.monotonic() - down_at)))
    up_mono = bench.broker.start()
    up_wall = time.time() - (time.monotonic() - up_mono)
    deadline = up_mono + 60
    first: Received | None = None
    k = 0
    while time.monotonic() < deadline and first is None:
        if op.connected.is_set():
            op.client.publish(cmd("estop"), js({"id": f"rs-{trial}-{k}"}), qos=1)
            k += 1
        first = op.wait_for(f"{cmd('estop')}/result", mark, probe_s,
                            lambda m: str((m.json() or {}).get("id", "")).startswith(
                                f"rs-{trial}-") and status_of(m) == "done")
    if first is not None:
        out.command_s = first.at_s - up_mono
    else:
        out.note = "no e-stop reply within 60 s"
    bench.unlock(f"rs{trial}")
    time.sleep(0.5)
    lines = bench.service.log_since(log_at).splitlines()
    out.tracebacks = tracebacks("\n".join(lines))
    # from the broker's SIGTERM (what the service publishes before it notices is queued by
    # paho) to the service's reconnect
    gone = next((i for i, line in enumerate(lines)
                 if (log_wall(line) or 0.0) >= down_wall - 0.001), None)
    back = next((i for i, line in enumerate(lines) if "MQTT connected" in line
                 and gone is not None and i > gone), None)
    if back is not None:
        wall = log_wall(lines[back])
        if wall is not None:
            out.reconnect_s = wall - up_wall
    if gone is not None:
        down = logged_events(lines[gone:back if back is not None else len(lines)])
        out.events_down = len(down)
        deadline = time.monotonic() + 5
        while True:
            published = Counter(canonical(m.json()) for m in op.since(mark)
                                if m.topic == f"{BASE}/event")
            missing = Counter(down) - published
            if not missing or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        out.events_lost = sum(missing.values())
        out.events_arrived = out.events_down - out.events_lost
    else:
        out.note = (out.note + "; " if out.note else "") + "no log line after the broker stopped"
    return out


# -- printing --------------------------------------------------------------------------------


def fmt_ms(ms: float | None) -> str:
    """Milliseconds, or '-'."""
    return "-" if ms is None else f"{ms:.0f}"


def print_hostile(results: list[ClassResult]) -> None:
    """The part-1 table (see the module docstring for the columns)."""
    head = (f"{'class':36s} {'sent':>5s} {'replied':>7s} {'err/ref':>7s} {'accept':>6s} "
            f"{'unansw':>6s} {'broker':>6s} {'noroom':>6s} {'trace':>5s} {'disc':>4s} "
            f"{'unsafe':>6s} {'RSS MB before->after':>20s} {'e-stop ms':>9s} {'s':>5s}")
    print(head)
    print("-" * len(head))
    for r in results:
        rss = f"{r.rss_before_mb:.1f} -> {r.rss_after_mb:.1f}"
        estop = f"ok {fmt_ms(r.estop_ms)}" if r.estop_ok else "FAILED"
        print(f"{r.name[:36]:36s} {r.sent:5d} {r.replied:7d} {r.errors:7d} {r.accepted:6d} "
              f"{r.unanswered:6d} {r.broker_dropped:6d} {r.no_room:6d} {r.tracebacks:5d} "
              f"{r.service_disconnects:4d} {r.unsafe_actions:6d} {rss:>20s} {estop:>9s} "
              f"{r.seconds:5.1f}")
        extra = [f"actions {r.actions}"] if r.actions else []
        if r.unexpected_replies:
            extra.append(f"{r.unexpected_replies} replies to messages that must not reach "
                         "the service")
        for note in extra + r.notes:
            print(f"    {note}")
    print("(columns: see --help)")


def print_restarts(trials: list[RestartTrial]) -> None:
    """The part-2 table."""
    print(f"{'trial':>5s} {'down s':>6s} {'reconnect s':>11s} {'command s':>9s} "
          f"{'events down':>11s} {'arrived':>7s} {'lost':>4s} {'trace':>5s}")
    for i, t in enumerate(trials, 1):
        rc = "-" if t.reconnect_s is None else f"{t.reconnect_s:.2f}"
        cs = "-" if t.command_s is None else f"{t.command_s:.2f}"
        print(f"{i:5d} {t.down_s:6.1f} {rc:>11s} {cs:>9s} {t.events_down:11d} "
              f"{t.events_arrived:7d} {t.events_lost:4d} {t.tracebacks:5d}"
              + (f"  {t.note}" if t.note else ""))
    done = [t.command_s for t in trials if t.command_s is not None]
    if done:
        print(f"command path back after the broker: median {statistics.median(done):.2f} s, "
              f"worst {max(done):.2f} s over {len(done)} of {len(trials)} trials")


def summary_line(results: list[ClassResult], trials: list[RestartTrial]) -> str:
    """The final one-line summary."""
    parts = []
    if results:
        quiet = [r for r in results if not r.actions and "retained" not in r.name]
        growth = max((r.rss_after_mb - r.rss_before_mb for r in quiet), default=0.0)
        parts.append(
            f"hostile: {sum(r.sent for r in results)} sent in {len(results)} classes, "
            f"{sum(r.unanswered for r in results)} unanswered, "
            f"{sum(r.broker_dropped for r in results)} dropped by the broker, "
            f"{sum(r.no_room for r in results)} without room for a reply, "
            f"{sum(r.tracebacks for r in results)} tracebacks, "
            f"{sum(r.service_disconnects for r in results)} service disconnects, "
            f"{sum(r.unsafe_actions for r in results)} unsafe actions, "
            f"{sum(not r.estop_ok for r in results)} failed e-stops, "
            f"{sum(r.lost_estops for r in results)} e-stops undone, RSS "
            f"{results[0].rss_before_mb:.1f} MB at the start, at most "
            f"{max(r.rss_after_mb for r in results):.1f}, at most +{growth:.1f} MB in a class "
            "without actions")
    if trials:
        done = [t.command_s for t in trials if t.command_s is not None]
        worst = f"{max(done):.2f}" if done else "-"
        median = f"{statistics.median(done):.2f}" if done else "-"
        parts.append(f"restart: {len(trials)} trials, commands back in median {median} s, "
                     f"worst {worst} s, {len(trials) - len(done)} never, "
                     f"{sum(t.events_down for t in trials)} events while down, "
                     f"{sum(t.events_lost for t in trials)} lost")
    return "SUMMARY " + " | ".join(parts)


# -- main ------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--only", choices=("hostile", "restart"),
                        help="run one part (default: both)")
    parser.add_argument("--classes",
                        help="only the hostile classes whose names contain one of these "
                             "comma-separated words (e.g. 'nesting,retained')")
    parser.add_argument("--seed", type=int, default=17,
                        help="seeds the random garbage and the client ids")
    parser.add_argument("--flood", type=int, default=2000,
                        help="messages per flood class (duplicates: flood/20, e-stops: "
                             "flood/10); at most 20000")
    parser.add_argument("--reply-s", type=float, default=3.0,
                        help="seconds to wait for a reply before it counts as unanswered")
    parser.add_argument("--trials", type=int, default=3, help="broker restarts (at most 20)")
    parser.add_argument("--down-s", type=float, default=5.0,
                        help="seconds the broker stays down per restart (at most 120)")
    parser.add_argument("--jitter-s", type=float, default=2.0,
                        help="plus a random 0..this many seconds per trial (seeded), so that "
                             "the trials meet the service's back-off at different phases")
    parser.add_argument("--probe-s", type=float, default=0.05,
                        help="seconds between the e-stops sent after a restart")
    parser.add_argument("--no-load", action="store_true",
                        help="no irrigation running into the broker's outage")
    parser.add_argument("--time-scale", type=float, default=100.0,
                        help="the firmware emulator's speed-up")
    parser.add_argument("--flow-ml-per-s", type=float, default=100.0,
                        help="the twin nozzle's flow (sets how long an irrigation takes)")
    parser.add_argument("--keep", type=Path,
                        help="keep the broker's and the service's files in this folder")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    if not 1 <= args.flood <= 20_000:
        parser.error("--flood: 1 to 20000")
    if not 1 <= args.trials <= 20:
        parser.error("--trials: 1 to 20")
    if not 0 <= args.down_s <= 120:
        parser.error("--down-s: 0 to 120")
    if not 0 <= args.jitter_s <= 60:
        parser.error("--jitter-s: 0 to 60")
    if not 0.1 <= args.reply_s <= 60:
        parser.error("--reply-s: 0.1 to 60")
    return args


@contextlib.contextmanager
def workdir(keep: Path | None) -> Iterator[Path]:
    """A fresh folder for the run (kept when --keep names one)."""
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=False)
        yield keep
        return
    with tempfile.TemporaryDirectory(prefix="bench-hostile-mqtt-") as folder:
        yield Path(folder)


def main(argv: list[str] | None = None) -> int:
    """Run the parts; 0 when every figure that can be zero is, else 1."""
    args = parse_args(argv)
    # a SIGTERM ends the run through the finally blocks: the broker and the service stop too
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(143))
    results: list[ClassResult] = []
    trials: list[RestartTrial] = []
    with workdir(args.keep) as folder:
        bench = Bench(folder, args.seed, args.reply_s, args.time_scale, args.flow_ml_per_s)
        try:
            bench.start()
            pid = bench.service.proc.pid if bench.service.proc else "?"
            print(f"mosquitto {MOSQUITTO} with {SHIPPED_CONF.relative_to(ROOT)} "
                  f"(max_packet_size {bench.broker.max_packet_size or 'default'}) on "
                  f"127.0.0.1:{bench.port}; service pid {pid}; service payload limit "
                  f"{MAX_PAYLOAD_BYTES} bytes; seed {args.seed}", flush=True)
            if args.only in (None, "hostile"):
                classes = build_classes(bench.rng, bench.broker.max_packet_size, args.flood)
                wanted = [w.strip().lower() for w in (args.classes or "").split(",")
                          if w.strip()]
                runs: list[Callable[[], ClassResult]] = [
                    (lambda c=cls: bench.run_class(c)) for cls in classes
                    if not wanted or any(w in cls.name.lower() for w in wanted)]
                if not wanted or any(w in "retained, then cleared" for w in wanted):
                    runs.append(bench.run_retained)
                for run in runs:
                    results.append(run())
                    print(f"  {results[-1].name}: {results[-1].seconds:.1f} s", flush=True)
                    if not results[-1].estop_ok:
                        print(f"  the e-stop failed after {results[-1].name!r}: the remaining "
                              f"{len(runs) - len(results)} classes are skipped", flush=True)
                        break
                print()
                print_hostile(results)
            if args.only in (None, "restart"):
                print()
                for trial in range(args.trials):
                    down_s = args.down_s + bench.rng.uniform(0.0, args.jitter_s)
                    trials.append(restart_trial(bench, trial, down_s, args.probe_s,
                                                not args.no_load))
                print_restarts(trials)
        finally:
            bench.close()
    line = summary_line(results, trials)
    print()
    print(line)
    if args.json is not None:
        args.json.write_text(json.dumps({"hostile": [vars(r) for r in results],
                                         "restart": [vars(t) for t in trials]}, indent=1))
    bad = any(r.unanswered or r.tracebacks or r.unsafe_actions or not r.estop_ok
              or r.service_disconnects or r.lost_estops for r in results)
    bad = bad or any(t.command_s is None or t.events_lost or t.tracebacks for t in trials)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
