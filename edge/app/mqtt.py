"""MQTT for the garden: availability, state, events, commands and Home Assistant discovery.

Topics (`base` = `<prefix>/<garden id>`):

    base/availability       "online" / "offline", retained; the last will is "offline"
    base/state              retained JSON: machine state, cycle day, action, plant, gantry
                            position, last metrics, last error
    base/event              one JSON message per action (qos 1)
    base/cmd/<name>         commands (prune, irrigate, pause, resume, estop, unlock, capture,
                            correct, tool)
    base/cmd/<name>/result  replies: accepted / refused (reason) / done / failed / error
    <discovery>/device/<node>/config   Home Assistant device discovery (retained), sent on
                            every connect and again when `<discovery>/status` is "online"

paho-mqtt runs its network loop in its own thread and reconnects with exponential back-off
(reconnect_min_s .. reconnect_max_s); received commands are handed to the asyncio loop.
On every (re)connect: discovery, the current state (retained), then `online`; events
published while the broker was away are kept (up to `max_pending`) and sent then.

MQTT 5, for two of its features: the commands are subscribed with "retain as published", so
that a command published with the retain flag is seen as retained (and refused) when it
arrives live too, not only when the broker gives its stored copy at a later connection
(MQTT 3.1.1 clears the flag on live delivery); and the broker says its maximum packet size
in its CONNACK: a packet over it is never sent (it is logged), because the broker would
drop the connection and paho would send the same packet again after every reconnect.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import socket
import ssl
import threading
from collections.abc import Callable
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion, MQTTErrorCode
from paho.mqtt.subscribeoptions import SubscribeOptions

from edge.app.config import MqttConfig
from edge.app.machine import COMMANDS
from edge.garden.types import plant_catalog

log = logging.getLogger(__name__)
VERSION = "0.1.0"
CommandHandler = Callable[[str, bytes, bool], None]  # name, payload, retained
MAX_TOPIC_BYTES = 65535  # MQTT's own limit (a two-byte length)


class MqttBridge:
    """The service's MQTT client for garden `garden_id` (see the module docstring).

    `on_command(name, payload)` is called in `loop` for each message on `base/cmd/<name>`.
    """

    def __init__(self, config: MqttConfig, garden_id: str, loop: asyncio.AbstractEventLoop,
                 on_command: CommandHandler, *, max_pending: int = 1000) -> None:
        self.config = config
        self.garden_id = garden_id
        self.base = f"{config.prefix}/{garden_id}"
        self.availability_topic = f"{self.base}/availability"
        self.state_topic = f"{self.base}/state"
        self.event_topic = f"{self.base}/event"
        self.image_topic = f"{self.base}/image/overhead"
        self.loop = loop
        self.on_command = on_command
        self.client_id = config.client_id or f"polyprune-{garden_id}"
        self._state: dict[str, Any] | None = None
        self._image: bytes | None = None
        self._pending: collections.deque[tuple[str, str]] = collections.deque(maxlen=max_pending)
        self._lock = threading.Lock()
        self.connected = threading.Event()
        self.connections = 0
        self.failed_attempts = 0  # connection attempts that failed since the last success
        self.max_packet_bytes: int | None = None  # the broker's, from its CONNACK
        self.too_large = 0  # packets not sent because they were over the broker's limit
        self._stopping = False
        client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=self.client_id,
                             protocol=mqtt.MQTTv5)
        if config.username is not None:
            client.username_pw_set(config.username, config.password)
        if config.tls is not None:
            client.tls_set(
                ca_certs=str(config.tls.ca_file) if config.tls.ca_file else None,
                certfile=str(config.tls.cert_file) if config.tls.cert_file else None,
                keyfile=str(config.tls.key_file) if config.tls.key_file else None,
                cert_reqs=ssl.CERT_REQUIRED,
            )
        client.will_set(self.availability_topic, "offline", qos=1, retain=True)
        client.reconnect_delay_set(config.reconnect_min_s, config.reconnect_max_s)  # type: ignore[arg-type]
        client.on_connect = self._on_connect
        client.on_connect_fail = self._on_connect_fail
        client.on_disconnect = self._on_disconnect
        client.on_message = self._on_message
        client.on_socket_open = _no_delay
        self.client = client

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        """Connect in the background (retrying while the broker is away)."""
        self.client.connect_async(self.config.host, self.config.port, self.config.keepalive_s,
                                  clean_start=True)  # no session kept: as clean_session
        self.client.loop_start()

    def stop(self, timeout_s: float = 3.0) -> None:
        """Publish `offline` (retained), disconnect and stop the network thread."""
        self._stopping = True
        if self.connected.is_set():
            info = self.client.publish(self.availability_topic, "offline", qos=1, retain=True)
            try:
                info.wait_for_publish(timeout_s)
            except (RuntimeError, ValueError) as exc:
                log.warning("could not publish offline: %s", exc)
        self.client.disconnect()
        self.client.loop_stop()

    # -- publishing ------------------------------------------------------------------------

    def publish_state(self, state: dict[str, Any]) -> None:
        """The retained state; kept and re-sent on every reconnect."""
        with self._lock:
            self._state = state
            if self.connected.is_set():
                self._publish(self.state_topic, _dump(state), retain=True)

    def publish_event(self, event: dict[str, Any]) -> None:
        """One event (qos 1); kept while disconnected and sent on reconnect."""
        self._send(self.event_topic, _dump(event))

    def publish_image(self, jpeg: bytes) -> None:
        """The latest overhead image with the tracked disks (JPEG, retained; the last one
        is kept and sent on reconnect)."""
        with self._lock:
            self._image = jpeg
            if self.connected.is_set():
                self._publish(self.image_topic, jpeg, retain=True)

    def reply(self, name: str, doc: dict[str, Any]) -> None:
        """A command reply on `base/cmd/<name>/result`."""
        self._send(f"{self.base}/cmd/{name}/result", _dump(doc))

    def _send(self, topic: str, payload: str) -> None:
        # under the lock: _on_connect sends what waits and marks the bridge connected at once,
        # so nothing is left waiting for the next reconnect
        with self._lock:
            if self.connected.is_set():
                rc = self._publish(topic, payload)
                if rc in (MQTTErrorCode.MQTT_ERR_SUCCESS, MQTTErrorCode.MQTT_ERR_PAYLOAD_SIZE):
                    return  # sent, or never sendable
            if len(self._pending) == self._pending.maxlen:
                log.warning("MQTT: %d messages waiting; the oldest is dropped", len(self._pending))
            self._pending.append((topic, payload))

    def _publish(self, topic: str, payload: str | bytes, retain: bool = False) -> MQTTErrorCode:
        """Publish (qos 1) unless the packet is over the broker's limit (or MQTT's for the
        topic): then it is logged and dropped, the connection kept."""
        size = _packet_bytes(topic, payload)
        limit = self.max_packet_bytes
        if len(topic.encode()) > MAX_TOPIC_BYTES or (limit is not None and size > limit):
            self.too_large += 1
            log.warning("MQTT: not sent to %s...: %d bytes, over the broker's limit of %s",
                        topic[:80], size, limit if limit is not None else "MQTT's topic length")
            return MQTTErrorCode.MQTT_ERR_PAYLOAD_SIZE
        return self.client.publish(topic, payload, qos=1, retain=retain).rc

    # -- discovery -------------------------------------------------------------------------

    def discovery(self) -> tuple[str, dict[str, Any]]:
        """The Home Assistant device-discovery topic and document (abbreviated keys)."""
        node = f"polyprune_{self.garden_id}".replace("-", "_")
        metrics = "value_json.last_metrics"
        cmps: dict[str, Any] = {
            "state": {"p": "sensor", "name": "State", "val_tpl": "{{ value_json.state }}"},
            "cycle_day": {"p": "sensor", "name": "Cycle day", "unit_of_meas": "d",
                          "val_tpl": "{{ value_json.cycle_day }}"},
            "action": {"p": "sensor", "name": "Action",
                       "val_tpl": "{{ value_json.action or 'none' }}"},
            "last_error": {"p": "sensor", "name": "Last error",
                           "val_tpl": "{{ value_json.last_error or '' }}"},
            "coverage": {"p": "sensor", "name": "Coverage", "unit_of_meas": "%",
                         "stat_cla": "measurement",
                         "val_tpl": f"{{{{ ({metrics}.coverage * 100) | round(1)"
                                    f" if {metrics} else None }}}}"},
            "diversity": {"p": "sensor", "name": "Diversity", "stat_cla": "measurement",
                          "val_tpl": f"{{{{ {metrics}.diversity | round(3)"
                                     f" if {metrics} else None }}}}"},
            "estimate_day": {"p": "sensor", "name": "Estimated day", "unit_of_meas": "d",
                             "val_tpl": f"{{{{ {metrics}.day if {metrics} else None }}}}"},
            "e_stopped": {"p": "binary_sensor", "name": "E-stopped", "dev_cla": "safety",
                          "val_tpl": "{{ 'ON' if value_json.state == 'e-stopped' else 'OFF' }}"},
            "not_commissioned": {
                "p": "binary_sensor", "name": "Not commissioned", "dev_cla": "problem",
                "val_tpl": "{{ 'ON' if value_json.state == 'not-commissioned' else 'OFF' }}"},
            "operator_needed": {
                "p": "binary_sensor", "name": "Operator needed", "dev_cla": "problem",
                "val_tpl": "{{ 'ON' if value_json.operator_needed or value_json.action =="
                           " 'waiting for an operator' else 'OFF' }}"},
            "last_prune": {"p": "sensor", "name": "Last prune", "dev_cla": "timestamp",
                           "val_tpl": "{{ value_json.last_prune.at if value_json.last_prune"
                                      " else None }}",
                           "json_attr_t": self.state_topic,
                           "json_attr_tpl": "{{ (value_json.last_prune or {}) | tojson }}"},
            "last_dose": {"p": "sensor", "name": "Last dose", "dev_cla": "timestamp",
                          "val_tpl": "{{ value_json.last_dose.at if value_json.last_dose"
                                     " else None }}",
                          "json_attr_t": self.state_topic,
                          "json_attr_tpl": "{{ (value_json.last_dose or {}) | tojson }}"},
        }
        for name in plant_catalog().names:
            cmps[f"share_{name}"] = {
                "p": "sensor", "name": f"Share {name.replace('_', ' ')}",
                "stat_cla": "measurement",
                "val_tpl": f"{{{{ ({metrics}.normalised['{name}'] | default(0)) | round(3)"
                           f" if {metrics} and {metrics}.normalised else None }}}}"}
        for comp in cmps.values():
            comp["stat_t"] = self.state_topic
        cmps["overhead"] = {"p": "image", "name": "Overhead image",
                            "image_topic": self.image_topic, "content_type": "image/jpeg"}
        cmps["awaiting_confirmation"] = {
            "p": "binary_sensor", "name": "Awaiting confirmation", "stat_t": self.state_topic,
            "val_tpl": "{{ 'ON' if value_json.awaiting_confirmation else 'OFF' }}",
            "json_attr_t": self.state_topic,
            "json_attr_tpl": "{{ (value_json.awaiting_confirmation or {}) | tojson }}"}
        labels = {"prune": "Prune session (then Confirm)",
                  "irrigate": "Water every plant (then Confirm)",
                  "confirm": "Confirm the session"}
        for name in COMMANDS:
            if name == "tool":  # takes an argument: not a button
                continue
            # a whole session starts only when Confirm follows (cmd/confirm)
            cmps[f"cmd_{name}"] = {"p": "button", "name": labels.get(name, name.capitalize()),
                                   "cmd_t": f"{self.base}/cmd/{name}",
                                   "pl_prs": '{"confirm": true}' if name in ("prune",
                                                                          "irrigate") else ""}
        # the operator's answers to a cut that waits after failed servoing (cmd/correct)
        for key, label, payload in (("skip", "Skip the waiting cut", '{"skip": true}'),
                                    ("planned", "Cut the waiting cut as planned",
                                     '{"planned": true}')):
            cmps[f"cmd_correct_{key}"] = {"p": "button", "name": label,
                                          "cmd_t": f"{self.base}/cmd/correct",
                                          "pl_prs": payload}
        for name, comp in cmps.items():
            comp["uniq_id"] = f"{node}_{name}"
        doc = {
            "dev": {"ids": [node], "name": f"polyprune {self.garden_id}",
                    "mf": "polyprune", "mdl": "FarmBot polyculture pruner", "sw": VERSION},
            "o": {"name": "polyprune", "sw": VERSION},
            "avty_t": self.availability_topic,
            "qos": 1,
            "cmps": cmps,
        }
        return f"{self.config.discovery_prefix}/device/{node}/config", doc

    def send_discovery(self) -> None:
        """Publish the discovery document (retained)."""
        if self.config.discovery:
            topic, doc = self.discovery()
            self._publish(topic, _dump(doc), retain=True)

    # -- paho callbacks (network thread) ---------------------------------------------------

    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        if reason.is_failure:
            log.error("MQTT broker %s:%d refused the connection: %s", self.config.host,
                      self.config.port, reason)
            return
        self.connections += 1
        self.failed_attempts = 0
        self.max_packet_bytes = getattr(properties, "MaximumPacketSize", None)
        log.info("MQTT connected to %s:%d", self.config.host, self.config.port)
        client.subscribe([(f"{self.base}/cmd/+",
                           SubscribeOptions(qos=1, retainAsPublished=True)),
                          (f"{self.config.discovery_prefix}/status", SubscribeOptions(qos=1))])
        self.send_discovery()
        with self._lock:
            pending = list(self._pending)
            self._pending.clear()
            if self._state is not None:
                self._publish(self.state_topic, _dump(self._state), retain=True)
            if self._image is not None:
                self._publish(self.image_topic, self._image, retain=True)
            self._publish(self.availability_topic, "online", retain=True)
            for topic, payload in pending:
                self._publish(topic, payload)
            self.connected.set()

    def _on_connect_fail(self, client: mqtt.Client, userdata: Any) -> None:
        self.failed_attempts += 1
        log.error("MQTT broker %s:%d cannot be reached (attempt %d); trying again in up to "
                  "%g s (events wait meanwhile)", self.config.host, self.config.port,
                  self.failed_attempts, self.config.reconnect_max_s)

    def _on_disconnect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        self.connected.clear()
        if not self._stopping:
            log.warning("MQTT disconnected (%s); reconnecting with back-off", reason)

    def _on_message(self, client: mqtt.Client, userdata: Any, message: mqtt.MQTTMessage) -> None:
        topic = message.topic
        if topic == f"{self.config.discovery_prefix}/status":
            if message.payload.strip() == b"online":
                log.info("Home Assistant is online: discovery sent again")
                self.send_discovery()
            return
        prefix = f"{self.base}/cmd/"
        if not topic.startswith(prefix):
            return
        name = topic[len(prefix):]
        if "/" in name:
            return  # our own replies (.../cmd/<name>/result) never arrive here, but be safe
        payload = bytes(message.payload)
        try:
            self.loop.call_soon_threadsafe(self.on_command, name, payload, bool(message.retain))
        except RuntimeError:
            log.warning("MQTT command %s arrived after the loop closed", name)


def _no_delay(client: mqtt.Client, userdata: Any, sock: Any) -> None:
    """TCP_NODELAY: a reply or state is sent at once, not held back by Nagle's algorithm
    (which costs about 40 ms against a delayed ACK)."""
    with contextlib.suppress(AttributeError, OSError):
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def _packet_bytes(topic: str, payload: str | bytes) -> int:
    """The size of a qos 1 PUBLISH of `payload` on `topic` (MQTT 5, no properties)."""
    body = payload if isinstance(payload, bytes) else payload.encode()
    remaining = 2 + len(topic.encode()) + 2 + 1 + len(body)
    length_bytes = 1 if remaining < 128 else 2 if remaining < 16_384 else \
        3 if remaining < 2_097_152 else 4
    return 1 + length_bytes + remaining


def _dump(doc: dict[str, Any]) -> str:
    return json.dumps(doc, sort_keys=True, default=str)
