"""Hostile MQTT (issue 17; tools/bench_hostile_mqtt.py found these): a command whose error
reply would be over the broker's max_packet_size, a topic that fills a packet, integers
of more than 4300 digits, invalid UTF-8, a rate without a plant, retained commands
published while the service is connected, and an event sent while the bridge reconnects.
The broker here has the shipped configuration's max_packet_size."""

from __future__ import annotations

import asyncio
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from edge.app.command_handler import CommandHandler
from edge.app.commands import MAX_REASON_CHARS, CommandError, parse_command, reply
from edge.app.config import MqttConfig
from edge.app.machine import AppState
from edge.app.mqtt import MqttBridge
from tests.app.conftest import GARDEN, ROOT_DIR, Broker, Probe, free_port, local

SHIPPED = (ROOT_DIR / "deploy" / "mosquitto" / "polyprune.conf").read_text()
MAX_PACKET = int(re.search(r"^max_packet_size\s+(\d+)", SHIPPED, re.M).group(1))  # type: ignore[union-attr]
BASE = f"polyprune/{GARDEN}"


def many_unknown_keys(size: int = 16 * 1024) -> bytes:
    """A JSON object of as many short unknown keys as fit in `size` bytes."""
    parts: list[bytes] = []
    while 2 + sum(len(p) + 1 for p in parts) + len(b'"%d":0' % len(parts)) + 1 <= size:
        parts.append(b'"%d":0' % len(parts))
    return b"{" + b",".join(parts) + b"}"


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    """mosquitto with the shipped max_packet_size (replaces conftest's broker here)."""
    made = Broker(tmp_path, free_port())
    made.conf.write_text(made.conf.read_text() + f"max_packet_size {MAX_PACKET}\n")
    made.start()
    yield made
    made.stop()


def status(name: str, *statuses: str, cid: str | None = None):
    return lambda m: (m.topic == f"{BASE}/cmd/{name}/result"
                      and m.json()["status"] in statuses
                      and (cid is None or m.json().get("id") == cid))


def test_hostile_payloads_are_command_errors_with_short_reasons() -> None:
    many = many_unknown_keys()
    assert len(many) <= 16 * 1024
    with pytest.raises(CommandError) as caught:
        parse_command("prune", many)
    reason = str(caught.value)
    assert "Extra inputs are not permitted" in reason and reason.endswith(" more")
    assert len(reason) < 1500  # was 2000 lines (about 90 kB): over the broker's 64 KiB
    for payload in (b'{"rate": ' + b"1" * 5000 + b"}", b'{"id": -' + b"9" * 4400 + b"}"):
        with pytest.raises(CommandError, match="not JSON we read"):  # was a ValueError
            parse_command("prune", payload)
    for name in ("prune", "irrigate", "estop"):  # "\ufffd(" would be a valid id
        with pytest.raises(CommandError, match="not UTF-8"):
            parse_command(name, b'{"id": "\xc3\x28"}')
    with pytest.raises(CommandError, match="rate is the cut of one plant"):
        parse_command("prune", b'{"rate": 0.2}')  # was a whole session, the rate ignored
    assert parse_command("prune", b'{"rate": 0.2, "plant": "kale_1"}') is not None
    with pytest.raises(CommandError) as caught:
        parse_command("x" * 60_000, b"")
    assert len(str(caught.value)) < 300
    doc = reply("x" * 60_000, "error", reason="y" * 60_000)
    assert len(doc["command"]) < 200 and len(doc["reason"]) < MAX_REASON_CHARS + 100


class Target:
    """A CommandTarget whose parts raise where told."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def estop(self, reason: str) -> None:
        self.calls.append("estop")

    def __getattr__(self, name: str) -> Any:
        raise RuntimeError(f"{name}: a bug")


async def test_every_command_gets_a_reply_even_one_that_trips_a_bug() -> None:
    replies: list[dict[str, Any]] = []
    handler = CommandHandler(Target(), lambda name, doc: replies.append(doc))  # type: ignore[arg-type]
    handler.handle("pause", b"{}")  # the target's machine raises
    assert replies[-1] == {"command": "pause", "status": "error",
                           "reason": "internal error: RuntimeError"}
    handler.handle("irrigate", b"", retained=True)  # clearing a retained one: nothing done
    assert replies[-1]["status"] == "refused" and "empty retained" in replies[-1]["reason"]
    handler.handle("estop", b"", retained=True)  # an e-stop stops, empty and retained too
    assert handler.target.calls == ["estop"] and replies[-1]["status"] == "done"  # type: ignore[attr-defined]


async def test_no_command_costs_the_service_its_broker_connection(make_app, probe: Probe
                                                                  ) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    assert app.mqtt.max_packet_bytes == MAX_PACKET  # the broker said it in its CONNACK
    probe.command("prune", many_unknown_keys())
    error = await probe.wait_for("cmd/prune/result", status("prune", "error"))
    assert len(error.payload) < 2000
    # a topic that fills a packet (qos 0): the reply's would not fit; it is not sent
    topic = f"{BASE}/cmd/" + "y" * (MAX_PACKET - 1 - 3 - 2 - len(f"{BASE}/cmd/"))
    assert probe.client is not None
    probe.client.publish(topic, b"", qos=0)
    probe.command("prune", b'{"rate": ' + b"1" * 5000 + b"}")
    await probe.wait_for("cmd/prune/result", lambda m: "not JSON we read" in m.json().get(
        "reason", ""))
    probe.command("estop", '{"id": "after"}')
    await probe.wait_for("cmd/estop/result", status("estop", "done", cid="after"))
    assert app.machine.state == AppState.ESTOPPED
    assert app.mqtt.too_large == 1 and app.mqtt.connections == 1  # never disconnected


async def test_a_retained_command_published_live_is_refused(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    assert probe.client is not None
    mark = probe.mark()
    probe.client.publish(f"{BASE}/cmd/irrigate", b"{}", qos=1, retain=True).wait_for_publish(5)
    refused = await probe.wait_for("cmd/irrigate/result", status("irrigate", "refused"),
                                   after=mark)
    assert "retained" in refused.json()["reason"]  # MQTT 3.1.1 had cleared the flag: watered
    probe.client.publish(f"{BASE}/cmd/irrigate", b"", qos=1, retain=True).wait_for_publish(5)
    cleared = await probe.wait_for("cmd/irrigate/result", lambda m: "empty retained" in
                                   m.json().get("reason", ""), after=mark)
    assert cleared.json()["status"] == "refused"
    await asyncio.sleep(0.3)
    assert app.machine.state == AppState.IDLE
    assert not [m for m in probe.on("/event") if m.json()["type"] == "irrigated"]


class FakeClient:
    """Records publishes; the first one lets another thread try to send meanwhile."""

    def __init__(self, during_first: threading.Event, released: threading.Event) -> None:
        self.published: list[str] = []
        self.during_first = during_first
        self.released = released

    def subscribe(self, *args: Any) -> None:
        pass

    def publish(self, topic: str, payload: str, qos: int = 0, retain: bool = False) -> Any:
        self.published.append(payload)
        if len(self.published) == 1:
            self.during_first.set()
            self.released.wait(0.2)  # the sender blocks on the lock (with the fix)
        return type("Info", (), {"rc": 0})()


async def test_an_event_sent_while_the_bridge_reconnects_is_not_left_waiting() -> None:
    bridge = MqttBridge(MqttConfig(host="127.0.0.1", port=free_port(), discovery=False), "g",
                        asyncio.get_running_loop(), lambda *a: None)
    bridge.publish_event({"n": "before"})  # not connected: it waits
    during, released = threading.Event(), threading.Event()
    fake = FakeClient(during, released)
    bridge.client = fake  # type: ignore[assignment]

    def late_sender() -> None:
        during.wait(5)
        bridge.publish_event({"n": "late"})  # while _on_connect sends what waited
        released.set()

    sender = threading.Thread(target=late_sender)
    sender.start()
    ok = type("Reason", (), {"is_failure": False})()
    bridge._on_connect(fake, None, None, ok, None)  # type: ignore[arg-type]
    sender.join(5)
    time.sleep(0.01)
    assert any('"late"' in p for p in fake.published), fake.published
    assert not bridge._pending
