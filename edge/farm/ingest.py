"""`polyprune farm ingest`: the central broker's garden topics into the farm's store.

The ingester is one MQTT client with a persistent session (clean session off, a fixed
client id), so the central broker keeps what arrives while it is away. It acknowledges a
message only after the row it writes is committed: a crash between the two makes the
broker deliver it again, and the store's idempotency keys make the second delivery write
nothing. Several ingesters (different client ids) may write the same store.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
import psycopg
from paho.mqtt.enums import CallbackAPIVersion

from edge.farm.store import Message, Rows, migrate, rows_of, write

log = logging.getLogger(__name__)
TOPICS = ("+/event", "+/state", "+/availability")


@dataclass
class IngestOptions:
    """Where to read and where to write.

    `dsn`: a libpq connection string or URI. `host`/`port`: the central broker; `ca_file`
    turns TLS on. `batch_max`: messages per transaction; `batch_wait_s`: the longest a
    message waits for its batch to fill."""

    dsn: str
    host: str = "localhost"
    port: int = 1883
    username: str | None = None
    password: str | None = None
    ca_file: Path | None = None
    client_id: str = "polyprune-farm-ingest"
    prefix: str = "polyprune"
    batch_max: int = 500
    batch_wait_s: float = 0.05
    retry_s: float = 2.0
    # told each committed batch's messages and how many new rows they wrote
    on_commit: Callable[[list[Message], int], None] | None = field(default=None, repr=False)


@dataclass
class IngestStats:
    """What the ingester did so far."""

    received: int = 0
    committed: int = 0
    new_rows: int = 0
    refused: int = 0
    batches: int = 0
    db_errors: int = 0
    connected: bool = False


class Ingester:
    """Subscribe, batch, write, acknowledge (start(), then stop())."""

    def __init__(self, options: IngestOptions) -> None:
        self.options = options
        self.stats = IngestStats()
        self._queue: queue.Queue[tuple[int, int, Message]] = queue.Queue()
        self._stop = threading.Event()
        # set once the broker acknowledged the subscriptions (from then on the session
        # keeps what arrives)
        self.subscribed = threading.Event()
        self._writer: threading.Thread | None = None
        self._conn: Any = None
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=options.client_id,
                                  clean_session=False, protocol=mqtt.MQTTv311,
                                  manual_ack=True)
        if options.username is not None:
            self.client.username_pw_set(options.username, options.password)
        if options.ca_file is not None:
            self.client.tls_set(ca_certs=str(options.ca_file), tls_version=ssl.PROTOCOL_TLS_CLIENT)
        self.client.max_inflight_messages_set(options.batch_max)
        self.client.reconnect_delay_set(min_delay=1, max_delay=10)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_message
        self.client.on_subscribe = lambda *_: self.subscribed.set()

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        """Migrate the store, connect (retrying in the background), start writing."""
        self._connect_db()
        self._writer = threading.Thread(target=self._write_loop, name="farm-writer",
                                        daemon=True)
        self._writer.start()
        self.client.connect_async(self.options.host, self.options.port, keepalive=30)
        self.client.loop_start()

    def stop(self) -> None:
        """Stop reading, write what was received, disconnect (the session stays on the
        broker: what arrives meanwhile is delivered at the next start)."""
        self._stop.set()
        if self._writer is not None:
            self._writer.join(30)
        self.client.disconnect()
        self.client.loop_stop()
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()

    def _connect_db(self) -> None:
        self._conn = psycopg.connect(self.options.dsn, autocommit=True)
        applied = migrate(self._conn)
        if applied:
            log.info("farm store migrated to schema %d", applied[-1])

    # -- MQTT (network thread) -------------------------------------------------------------

    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        if reason.is_failure:
            log.warning("central broker refused the connection: %s", reason)
            return
        self.stats.connected = True
        client.subscribe([(f"{self.options.prefix}/{t}", 1) for t in TOPICS])
        log.info("ingesting from %s:%d (session %s)", self.options.host, self.options.port,
                 "resumed" if flags.session_present else "new")

    def _on_disconnect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        self.stats.connected = False
        if not self._stop.is_set():
            log.warning("central broker connection lost (%s): reconnecting", reason)

    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        self.stats.received += 1
        self._queue.put((msg.mid, msg.qos, Message(msg.topic, bytes(msg.payload),
                                                   bool(msg.retain))))

    # -- writing (writer thread) -----------------------------------------------------------

    def _take_batch(self) -> list[tuple[int, int, Message]]:
        try:
            batch = [self._queue.get(timeout=0.2)]
        except queue.Empty:
            return []
        deadline = time.monotonic() + self.options.batch_wait_s
        while len(batch) < self.options.batch_max:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                batch.append(self._queue.get(timeout=left))
            except queue.Empty:
                break
        return batch

    def _write_each(self, messages: list[Message], rows: Rows) -> int:
        """Write each message in its own transaction; one the store refuses is logged and
        counted in `rows.refused` (so one bad message cannot hold up the stream)."""
        new = 0
        for message in messages:
            try:
                new += write(self._conn, rows_of([message], self.options.prefix))
            except psycopg.OperationalError:
                raise
            except psycopg.DatabaseError as exc:
                rows.refused.append(f"{message.topic}: the store refused it: {exc}")
                log.warning("message not stored: %s: %s", message.topic, exc)
        return new

    def _write_loop(self) -> None:
        while not (self._stop.is_set() and self._queue.empty()):
            batch = self._take_batch()
            if batch:
                self._commit(batch)

    def _commit(self, batch: list[tuple[int, int, Message]]) -> None:
        rows = rows_of((m for _, _, m in batch), self.options.prefix)
        for problem in rows.refused:
            log.warning("message not stored: %s", problem)
        while True:
            try:
                if self._conn is None or self._conn.closed:
                    self._connect_db()
                try:
                    new = write(self._conn, rows)
                except psycopg.OperationalError:
                    raise
                except psycopg.DatabaseError as exc:  # a message the store will not take
                    log.warning("a batch was refused by the store (%s): writing its "
                                "messages one by one", exc)
                    new = self._write_each([m for _, _, m in batch], rows)
                break
            except Exception as exc:  # the database is away: keep the batch, try again
                self.stats.db_errors += 1
                log.warning("farm store write failed (%s): retrying in %.0f s", exc,
                            self.options.retry_s)
                with contextlib.suppress(Exception):
                    if self._conn is not None:
                        self._conn.close()
                self._conn = None
                if self._stop.wait(self.options.retry_s) and self._stop.is_set():
                    return  # not acknowledged: the broker gives them again next time
        for mid, qos, _ in batch:  # only now: a crash before this means a redelivery
            if qos > 0:
                self.client.ack(mid, qos)
        self.stats.committed += len(batch)
        self.stats.new_rows += new
        self.stats.refused += len(rows.refused)
        self.stats.batches += 1
        if self.options.on_commit is not None:
            self.options.on_commit([m for _, _, m in batch], new)
