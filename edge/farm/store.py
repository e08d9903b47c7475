"""The farm's store: every bed's events, states, prunes and doses in PostgreSQL.

Each row is keyed by the idempotency key its garden gave it, so a replayed message, a
message the bridge delivered twice, or a second ingester writes nothing twice:

    events      (bed, event_id, at)      every event document as published
    states      (bed, cycle, day)        the day's coverage, diversity and shares (the
                                         latest estimate of the day wins)
    prunes      (bed, action_key)        each cut, by the journal's key
                                         (c<cycle>/d<day>/<plant>/prune)
    doses       (bed, action_key)        each dose, by the journal's key
    beds        (bed)                    the retained state document and availability

Schema migrations are numbered and applied in order, each in its own transaction, and
recorded in `schema_migrations`; a store is migrated before it is written. With the
TimescaleDB extension available, `events` becomes a hypertable on its time.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

MIGRATIONS: tuple[tuple[int, str, str], ...] = (
    (1, "beds, events, states, prunes and doses", """
CREATE TABLE beds (
    bed TEXT PRIMARY KEY,
    state JSONB,
    availability TEXT,
    updated_at TIMESTAMPTZ NOT NULL DEFAULT now());
CREATE TABLE events (
    bed TEXT NOT NULL,
    event_id TEXT NOT NULL,
    at TIMESTAMPTZ NOT NULL,
    type TEXT NOT NULL,
    cycle INTEGER,
    day INTEGER,
    doc JSONB NOT NULL,
    received_at TIMESTAMPTZ NOT NULL DEFAULT now(),
    PRIMARY KEY (bed, event_id, at));
CREATE INDEX events_bed_type ON events (bed, type, cycle, day);
CREATE TABLE states (
    bed TEXT NOT NULL,
    cycle INTEGER NOT NULL,
    day INTEGER NOT NULL,
    coverage DOUBLE PRECISION NOT NULL,
    diversity DOUBLE PRECISION NOT NULL,
    normalised JSONB NOT NULL,
    at TIMESTAMPTZ NOT NULL,
    PRIMARY KEY (bed, cycle, day));
CREATE TABLE prunes (
    bed TEXT NOT NULL,
    action_key TEXT NOT NULL,
    cycle INTEGER NOT NULL,
    day INTEGER NOT NULL,
    plant TEXT NOT NULL,
    tool TEXT,
    leaf_gone BOOLEAN,
    at TIMESTAMPTZ NOT NULL,
    doc JSONB NOT NULL,
    PRIMARY KEY (bed, action_key));
CREATE TABLE doses (
    bed TEXT NOT NULL,
    action_key TEXT NOT NULL,
    cycle INTEGER NOT NULL,
    day INTEGER NOT NULL,
    plant TEXT NOT NULL,
    dose_ml DOUBLE PRECISION NOT NULL,
    at TIMESTAMPTZ NOT NULL,
    PRIMARY KEY (bed, action_key));
"""),
    (2, "the time of the last message from each bed", """
ALTER TABLE beds ADD COLUMN last_message_at TIMESTAMPTZ;
"""),
)
TIMESCALE = ("SELECT create_hypertable('events', 'at', if_not_exists => TRUE, "
             "migrate_data => TRUE)")


class StoreError(RuntimeError):
    """The store cannot be used (the message says why)."""


def migrate(conn: Any) -> list[int]:
    """Apply the migrations not yet applied, in order; the versions applied now. Two
    ingesters starting at once take turns (an advisory lock)."""
    applied_now = []
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(7700021)")
        conn.execute("CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY "
                     "KEY, description TEXT NOT NULL, applied_at TIMESTAMPTZ NOT NULL "
                     "DEFAULT now())")
        done = {row[0] for row in conn.execute("SELECT version FROM schema_migrations")}
        newest = max((v for v, _, _ in MIGRATIONS), default=0)
        if done and max(done) > newest:
            raise StoreError(f"the store is at schema {max(done)}, newer than this "
                             f"polyprune's {newest}: upgrade polyprune")
        for version, description, sql in MIGRATIONS:
            if version in done:
                continue
            conn.execute(sql)
            conn.execute("INSERT INTO schema_migrations (version, description) VALUES "
                         "(%s, %s)", (version, description))
            applied_now.append(version)
        if 1 in applied_now and timescale_available(conn):
            conn.execute("CREATE EXTENSION IF NOT EXISTS timescaledb")
            conn.execute(TIMESCALE)
    return applied_now


def timescale_available(conn: Any) -> bool:
    """Whether the server offers the TimescaleDB extension."""
    row = conn.execute("SELECT 1 FROM pg_available_extensions WHERE name = 'timescaledb'"
                       ).fetchone()
    return row is not None


def schema_version(conn: Any) -> int:
    """The newest migration applied (0 for an empty store)."""
    row = conn.execute("SELECT to_regclass('schema_migrations')").fetchone()
    if row is None or row[0] is None:
        return 0
    found = conn.execute("SELECT max(version) FROM schema_migrations").fetchone()
    return int(found[0] or 0)


@dataclass(frozen=True)
class Message:
    """One message as the central broker gave it: topic, payload, retained or not."""

    topic: str
    payload: bytes
    retain: bool = False


def bed_of(topic: str, prefix: str = "polyprune") -> tuple[str, str] | None:
    """(bed, what) of a garden topic `prefix/<bed>/<what...>`, None for another topic."""
    parts = topic.split("/")
    if len(parts) < 3 or parts[0] != prefix or not parts[1]:
        return None
    return parts[1], "/".join(parts[2:])


@dataclass
class Rows:
    """What a batch of messages writes, table by table."""

    events: list[tuple[Any, ...]]
    states: list[tuple[Any, ...]]
    prunes: list[tuple[Any, ...]]
    doses: list[tuple[Any, ...]]
    beds: list[tuple[Any, ...]]
    refused: list[str]

    @classmethod
    def empty(cls) -> Rows:
        return cls([], [], [], [], [], [])


def _event_key(doc: Mapping[str, Any], payload: bytes) -> str:
    """The event's own id, or (a garden before ids) the hash of its payload."""
    if isinstance(doc.get("event_id"), str) and doc["event_id"]:
        return str(doc["event_id"])
    return "sha256:" + hashlib.sha256(payload).hexdigest()


MAX_INT = 2**31 - 1  # PostgreSQL's INTEGER


def _whole(value: Any, what: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_INT:
        raise ValueError(f"{what} {value!r} is not a day or cycle number")
    return value


def _text(value: Any, what: str, limit: int = 200) -> str:
    text = str(value)
    if "\x00" in text or len(text) > limit:
        raise ValueError(f"{what} is not a short text")
    return text


def _number(value: Any, what: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{what} {value!r} is not a finite number")
    return number


def _rows_of_one(out: Rows, bed: str, what: str, message: Message) -> None:
    doc = json.loads(message.payload)
    if not isinstance(doc, dict):
        raise ValueError("not a JSON object")
    # PostgreSQL's text and jsonb take no NUL character
    stored = json.dumps(doc)
    if "\\u0000" in stored:
        raise ValueError("a NUL character in the document")
    if what == "state":
        out.beds.append((bed, stored, None))
        return
    kind = _text(doc["type"], "type")
    at = dt.datetime.fromisoformat(_text(doc["at"], "at"))
    if at.tzinfo is None:
        raise ValueError(f"at {doc['at']!r} has no time zone")
    day, cycle = _whole(doc.get("day"), "day"), _whole(doc.get("cycle"), "cycle")
    key = doc.get("key")
    rows: list[tuple[str, tuple[Any, ...]]] = [
        ("events", (bed, _text(_event_key(doc, message.payload), "event_id"), at, kind,
                    cycle, day, stored))]
    if cycle is not None and day is not None:
        if kind == "state estimated":
            rows.append(("states", (bed, cycle, day, _number(doc["coverage"], "coverage"),
                                    _number(doc["diversity"], "diversity"),
                                    json.dumps(doc.get("normalised") or {}), at)))
        elif kind == "pruned" and isinstance(key, str):
            leaf_gone = doc.get("leaf_gone")
            rows.append(("prunes", (bed, _text(key, "key"), cycle, day,
                                    _text(doc.get("plant"), "plant"),
                                    None if doc.get("tool") is None
                                    else _text(doc["tool"], "tool"),
                                    leaf_gone if isinstance(leaf_gone, bool) else None,
                                    at, stored)))
        elif kind == "irrigated" and isinstance(key, str):
            rows.append(("doses", (bed, _text(key, "key"), cycle, day,
                                   _text(doc.get("plant"), "plant"),
                                   _number(doc.get("dose_ml") or 0.0, "dose_ml"), at)))
    for table, row in rows:  # all of a message's rows, or none
        getattr(out, table).append(row)


def rows_of(messages: Iterable[Message], prefix: str = "polyprune") -> Rows:
    """The rows `messages` write; a malformed one is named in `refused`, never written."""
    out = Rows.empty()
    for message in messages:
        found = bed_of(message.topic, prefix)
        if found is None:
            continue
        bed, what = found
        if len(bed) > 200 or "\x00" in bed:
            out.refused.append(f"{message.topic[:80]}: not a garden id")
            continue
        if what == "availability":
            state = message.payload.decode("utf-8", "replace")[:32].replace("\x00", "")
            out.beds.append((bed, None, state))
            continue
        if what not in ("event", "state"):
            continue
        try:
            _rows_of_one(out, bed, what, message)
        except (ValueError, KeyError, TypeError, UnicodeDecodeError,
                RecursionError) as exc:
            out.refused.append(f"{message.topic}: {type(exc).__name__}: {exc}")
    return out


_WRITES = {
    "events": "INSERT INTO events (bed, event_id, at, type, cycle, day, doc) VALUES "
              "(%s, %s, %s, %s, %s, %s, %s) ON CONFLICT DO NOTHING",
    "states": "INSERT INTO states VALUES (%s, %s, %s, %s, %s, %s, %s) "
              "ON CONFLICT (bed, cycle, day) DO UPDATE SET coverage = excluded.coverage, "
              "diversity = excluded.diversity, normalised = excluded.normalised, "
              "at = excluded.at WHERE states.at < excluded.at",
    "prunes": "INSERT INTO prunes VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s) "
              "ON CONFLICT DO NOTHING",
    "doses": "INSERT INTO doses VALUES (%s, %s, %s, %s, %s, %s, %s) ON CONFLICT DO NOTHING",
}


def write(conn: Any, rows: Rows) -> int:
    """Write `rows` in one transaction; how many rows were new."""
    new = 0
    with conn.transaction(), conn.cursor() as cur:
        for table, sql in _WRITES.items():
            batch: Sequence[tuple[Any, ...]] = getattr(rows, table)
            if batch:
                cur.executemany(sql, batch)
                new += max(cur.rowcount, 0)
        for bed, state, availability in rows.beds:
            cur.execute(
                "INSERT INTO beds (bed, state, availability, last_message_at) VALUES "
                "(%s, %s, %s, now()) ON CONFLICT (bed) DO UPDATE SET "
                "state = COALESCE(excluded.state, beds.state), "
                "availability = COALESCE(excluded.availability, beds.availability), "
                "updated_at = now(), last_message_at = now()", (bed, state, availability))
        beds = {row[0] for table in ("events", "states", "prunes", "doses")
                for row in getattr(rows, table)} - {row[0] for row in rows.beds}
        for bed in sorted(beds):
            cur.execute("INSERT INTO beds (bed, last_message_at) VALUES (%s, now()) "
                        "ON CONFLICT (bed) DO UPDATE SET last_message_at = now()", (bed,))
    return new
