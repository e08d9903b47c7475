"""The garden's journal: SQLite in WAL mode, written before an action starts and when it ends.

Tables (times are UTC ISO 8601 strings; JSON columns hold the records as data):

    tasks      scheduled tasks by key (`estimate@12`): done, missed, failed, with a reason
    actions    every planned and executed action by idempotency key
               `c<cycle>/d<day>/<plant>/<action>`: planned -> started -> done | failed |
               cancelled | interrupted (started, then the service died)
    states     the GardenState of each day (JSON), and where it came from
    metrics    each day's coverage, diversity and per-type share as the overhead image
               gave them (the paper's measure), and from which segmentation
    tracks     the tracker's output per day (disks, tracker names, confidences)
    prunes     prune records (the tool sequence's record as JSON)
    doses      water given, per plant and day, mL
    errors     every error the service recorded (where, message)
    images     every capture: path, status (ok / refused) and reason
    cut_steps  each step of each attempt at a cut or a dose, as it starts and ends (how
               far it got when the service died: a restart cuts again only what was not
               cut, and gives only a dose whose valve never opened)
    mounts     every mount and unmount of a tool, as it starts and ends (which tool is on
               the UTM after a restart)

A finished action (`done`) is never run again for the same key: after a power cut the
service reads the journal and carries on. `synchronous=FULL`: a commit survives a power cut.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import secrets
import sqlite3
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# 2: the metrics table (a journal of version 1 gains it, empty, when opened)
SCHEMA_VERSION = 2
TABLES = ("tasks", "actions", "states", "metrics", "tracks", "prunes", "doses", "errors",
          "images", "cut_steps", "mounts")
FINAL = ("done", "failed", "cancelled", "interrupted", "skipped")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (
    cycle INTEGER NOT NULL, key TEXT NOT NULL, day INTEGER NOT NULL, kind TEXT NOT NULL,
    due_at TEXT NOT NULL, status TEXT NOT NULL, reason TEXT, started_at TEXT, ended_at TEXT,
    PRIMARY KEY (cycle, key));
CREATE TABLE IF NOT EXISTS actions (
    key TEXT PRIMARY KEY, cycle INTEGER NOT NULL, day INTEGER NOT NULL, plant TEXT NOT NULL,
    action TEXT NOT NULL, status TEXT NOT NULL, planned_at TEXT NOT NULL, started_at TEXT,
    ended_at TEXT, plan TEXT, result TEXT, error TEXT);
CREATE TABLE IF NOT EXISTS states (
    cycle INTEGER NOT NULL, day INTEGER NOT NULL, source TEXT NOT NULL, state TEXT NOT NULL,
    at TEXT NOT NULL, PRIMARY KEY (cycle, day));
CREATE TABLE IF NOT EXISTS metrics (
    cycle INTEGER NOT NULL, day INTEGER NOT NULL, source TEXT NOT NULL,
    coverage REAL NOT NULL, diversity REAL NOT NULL, normalised TEXT NOT NULL,
    at TEXT NOT NULL, PRIMARY KEY (cycle, day));
CREATE TABLE IF NOT EXISTS tracks (
    cycle INTEGER NOT NULL, day INTEGER NOT NULL, output TEXT NOT NULL, at TEXT NOT NULL,
    PRIMARY KEY (cycle, day));
CREATE TABLE IF NOT EXISTS prunes (
    action_key TEXT PRIMARY KEY, cycle INTEGER NOT NULL, day INTEGER NOT NULL,
    plant TEXT NOT NULL, outcome TEXT NOT NULL, record TEXT NOT NULL, at TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS doses (
    action_key TEXT PRIMARY KEY, cycle INTEGER NOT NULL, day INTEGER NOT NULL,
    plant TEXT NOT NULL, dose_ml REAL NOT NULL, at TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS errors (
    id INTEGER PRIMARY KEY AUTOINCREMENT, at TEXT NOT NULL, cycle INTEGER, day INTEGER,
    source TEXT NOT NULL, message TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS images (
    id INTEGER PRIMARY KEY AUTOINCREMENT, at TEXT NOT NULL, cycle INTEGER NOT NULL,
    day INTEGER NOT NULL, path TEXT, status TEXT NOT NULL, reason TEXT, taken_at TEXT);
CREATE TABLE IF NOT EXISTS cut_steps (
    id INTEGER PRIMARY KEY AUTOINCREMENT, action_key TEXT NOT NULL, cycle INTEGER NOT NULL,
    day INTEGER NOT NULL, attempt INTEGER NOT NULL, step TEXT NOT NULL, phase TEXT NOT NULL,
    ok INTEGER, detail TEXT, at TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS mounts (
    id INTEGER PRIMARY KEY AUTOINCREMENT, at TEXT NOT NULL, cycle INTEGER NOT NULL,
    event TEXT NOT NULL, tool TEXT);
"""


def manual_stamp(now: dt.datetime) -> str:
    """What makes a commanded action's key its own: the time and a random part (two
    commands in the same second, or on a stopped simulated clock, are two actions)."""
    return f"{now:%H%M%S}-{secrets.token_hex(3)}"


def action_key(cycle: int, day: int, plant: str, action: str) -> str:
    """The idempotency key of `action` on `plant` on cycle day `day` (plant "-" for none)."""
    return f"c{cycle}/d{day}/{plant}/{action}"


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")


def _json(value: Any) -> str | None:
    return None if value is None else json.dumps(value, sort_keys=True, default=str)


@dataclass(frozen=True)
class ActionRow:
    """One row of the actions table."""

    key: str
    cycle: int
    day: int
    plant: str
    action: str
    status: str
    plan: dict[str, Any] | None
    result: dict[str, Any] | None
    error: str | None


class Journal:
    """The journal at `path` (created with its folder). Use from one thread at a time (a lock
    guards it); close() is idempotent, use after close raises sqlite3.ProgrammingError.

    `at`: a function giving the time to record (default: the wall clock, UTC ISO 8601).
    """

    def __init__(self, path: str | Path, *, at: Any = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._at = at or _now
        self._lock = threading.RLock()
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        self._db.row_factory = sqlite3.Row
        mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise sqlite3.OperationalError(f"{self.path}: cannot use WAL (got {mode})")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(_SCHEMA)
        self._db.execute(
            "INSERT INTO meta VALUES ('schema', ?1) ON CONFLICT (key) DO UPDATE SET value = ?1"
            " WHERE CAST(value AS INTEGER) < CAST(?1 AS INTEGER)", (str(SCHEMA_VERSION),))
        self.closed = False

    # -- life cycle ------------------------------------------------------------------------

    def close(self) -> None:
        """Checkpoint and close (idempotent)."""
        with self._lock:
            if self.closed:
                return
            try:
                self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            finally:
                self._db.close()
                self.closed = True

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def meta(self, key: str) -> str | None:
        """The journal's own record `key` (e.g. `schema`), None if never set."""
        rows = self._query("SELECT value FROM meta WHERE key=?", (key,))
        return rows[0]["value"] if rows else None

    def set_meta(self, key: str, value: str) -> None:
        """Set the journal's own record `key` (`new_cycle`: started on purpose, when)."""
        with self._tx() as db:
            db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    class _Tx:
        def __init__(self, journal: Journal) -> None:
            self.journal = journal

        def __enter__(self) -> sqlite3.Connection:
            self.journal._lock.acquire()
            self.journal._db.execute("BEGIN IMMEDIATE")
            return self.journal._db

        def __exit__(self, kind: object, *rest: object) -> None:
            try:
                self.journal._db.execute("COMMIT" if kind is None else "ROLLBACK")
            finally:
                self.journal._lock.release()

    def _tx(self) -> Journal._Tx:
        return Journal._Tx(self)

    def _query(self, sql: str, args: Iterable[Any] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, tuple(args)).fetchall()

    # -- scheduled tasks -------------------------------------------------------------------

    def task_status(self, cycle: int, key: str) -> str | None:
        """The recorded status of task `key`, None if never recorded."""
        rows = self._query("SELECT status FROM tasks WHERE cycle=? AND key=?", (cycle, key))
        return rows[0]["status"] if rows else None

    def set_task(self, cycle: int, key: str, day: int, kind: str, due_at: dt.datetime,
                 status: str, reason: str | None = None) -> None:
        """Record task `key` as `status` ("running", "done", "missed", "failed", "skipped")."""
        now = self._at()
        with self._tx() as db:
            db.execute(
                "INSERT INTO tasks VALUES (?,?,?,?,?,?,?,?,?) ON CONFLICT(cycle, key) DO UPDATE "
                "SET status=excluded.status, reason=excluded.reason, "
                "ended_at=excluded.ended_at",
                (cycle, key, day, kind, due_at.isoformat(), status, reason, now,
                 None if status == "running" else now),
            )

    def missed_tasks(self, cycle: int) -> list[sqlite3.Row]:
        """Tasks recorded as missed, in due order."""
        return self._query("SELECT * FROM tasks WHERE cycle=? AND status='missed' "
                           "ORDER BY due_at", (cycle,))

    # -- actions ---------------------------------------------------------------------------

    def plan(self, key: str, cycle: int, day: int, plant: str, action: str,
             plan: dict[str, Any] | None = None) -> str:
        """Record a planned action (kept if it exists already); its current status."""
        with self._tx() as db:
            db.execute("INSERT OR IGNORE INTO actions (key, cycle, day, plant, action, status, "
                       "planned_at, plan) VALUES (?,?,?,?,?,?,?,?)",
                       (key, cycle, day, plant, action, "planned", self._at(), _json(plan)))
            return db.execute("SELECT status FROM actions WHERE key=?", (key,)).fetchone()[0]

    def start(self, key: str) -> None:
        """Mark `key` started (before the hardware moves). ValueError if it is done."""
        with self._tx() as db:
            row = db.execute("SELECT status FROM actions WHERE key=?", (key,)).fetchone()
            if row is None:
                raise KeyError(f"action {key} was never planned")
            if row[0] == "done":
                raise ValueError(f"action {key} is done already: not run again")
            db.execute("UPDATE actions SET status='started', started_at=?, error=NULL "
                       "WHERE key=?", (self._at(), key))

    def finish(self, key: str, status: str, result: dict[str, Any] | None = None,
               error: str | None = None) -> None:
        """Mark `key` ended with `status` (done, failed, cancelled, skipped)."""
        if status not in FINAL:
            raise ValueError(f"not a final status: {status!r}")
        with self._tx() as db:
            db.execute("UPDATE actions SET status=?, ended_at=?, result=?, error=? WHERE key=?",
                       (status, self._at(), _json(result), error, key))

    def action(self, key: str) -> ActionRow | None:
        """The action `key`, None if never planned."""
        rows = self._query("SELECT * FROM actions WHERE key=?", (key,))
        return self._action_row(rows[0]) if rows else None

    def actions(self, cycle: int | None = None, day: int | None = None,
                action: str | None = None) -> list[ActionRow]:
        """Actions, filtered, in planning order."""
        sql, args = "SELECT * FROM actions WHERE 1=1", []
        for column, value in (("cycle", cycle), ("day", day), ("action", action)):
            if value is not None:
                sql += f" AND {column}=?"
                args.append(value)
        return [self._action_row(r) for r in self._query(sql + " ORDER BY rowid", args)]

    def is_done(self, key: str) -> bool:
        """Whether action `key` finished successfully."""
        row = self.action(key)
        return row is not None and row.status == "done"

    def mark_interrupted(self) -> list[str]:
        """Actions left `started` by a dead service become `interrupted`; their keys."""
        with self._tx() as db:
            keys = [r[0] for r in db.execute("SELECT key FROM actions WHERE status='started'")]
            db.execute("UPDATE actions SET status='interrupted', ended_at=?, "
                       "error='the service stopped during the action' WHERE status='started'",
                       (self._at(),))
            db.execute("UPDATE tasks SET status='interrupted', ended_at=? "
                       "WHERE status='running'", (self._at(),))
        return keys

    @staticmethod
    def _action_row(row: sqlite3.Row) -> ActionRow:
        return ActionRow(row["key"], row["cycle"], row["day"], row["plant"], row["action"],
                         row["status"], json.loads(row["plan"]) if row["plan"] else None,
                         json.loads(row["result"]) if row["result"] else None, row["error"])

    # -- garden data -----------------------------------------------------------------------

    def save_state(self, cycle: int, day: int, state: dict[str, Any], source: str) -> None:
        """The GardenState of `day` (JSON document), replacing an earlier one of that day."""
        with self._tx() as db:
            db.execute("INSERT OR REPLACE INTO states VALUES (?,?,?,?,?)",
                       (cycle, day, source, _json(state), self._at()))

    def latest_state(self, cycle: int, before_day: int | None = None
                     ) -> tuple[int, dict[str, Any]] | None:
        """(day, state document) of the latest state (before `before_day` if given)."""
        sql, args = "SELECT day, state FROM states WHERE cycle=?", [cycle]
        if before_day is not None:
            sql += " AND day<?"
            args.append(before_day)
        rows = self._query(sql + " ORDER BY day DESC LIMIT 1", args)
        return (rows[0]["day"], json.loads(rows[0]["state"])) if rows else None

    def save_metrics(self, cycle: int, day: int, coverage: float, diversity: float,
                     normalised: dict[str, float], source: str) -> None:
        """The day's image metrics (fractions 0-1; `normalised`: v_i per type)."""
        with self._tx() as db:
            db.execute("INSERT OR REPLACE INTO metrics VALUES (?, ?, ?, ?, ?, ?, ?)",
                       (cycle, day, source, float(coverage), float(diversity),
                        _json(normalised), self._at()))

    def save_track(self, cycle: int, day: int, output: dict[str, Any]) -> None:
        """The tracker's output of `day`."""
        with self._tx() as db:
            db.execute("INSERT OR REPLACE INTO tracks VALUES (?,?,?,?)",
                       (cycle, day, _json(output), self._at()))

    def save_prune(self, key: str, cycle: int, day: int, plant: str, outcome: str,
                   record: dict[str, Any]) -> None:
        """A prune record (the tool sequence's record) for action `key`."""
        with self._tx() as db:
            db.execute("INSERT OR REPLACE INTO prunes VALUES (?,?,?,?,?,?,?)",
                       (key, cycle, day, plant, outcome, _json(record), self._at()))

    def save_dose(self, key: str, cycle: int, day: int, plant: str, dose_ml: float) -> None:
        """Water given to `plant`, mL."""
        with self._tx() as db:
            db.execute("INSERT OR REPLACE INTO doses VALUES (?,?,?,?,?,?)",
                       (key, cycle, day, plant, float(dose_ml), self._at()))

    def record_error(self, source: str, message: str, cycle: int | None = None,
                     day: int | None = None) -> None:
        """An error the service met (`source`: which part)."""
        with self._tx() as db:
            db.execute("INSERT INTO errors (at, cycle, day, source, message) VALUES (?,?,?,?,?)",
                       (self._at(), cycle, day, source, message))

    def record_image(self, cycle: int, day: int, path: str | None, status: str,
                     reason: str | None = None, taken_at: str | None = None) -> None:
        """A capture: its archived path, `ok` or `refused` with the reason."""
        with self._tx() as db:
            db.execute("INSERT INTO images (at, cycle, day, path, status, reason, taken_at) "
                       "VALUES (?,?,?,?,?,?,?)",
                       (self._at(), cycle, day, path, status, reason, taken_at))

    def latest_image(self, cycle: int, day: int) -> sqlite3.Row | None:
        """The latest capture row of `day` (ok or refused)."""
        rows = self._query("SELECT * FROM images WHERE cycle=? AND day=? ORDER BY id DESC "
                           "LIMIT 1", (cycle, day))
        return rows[0] if rows else None

    # -- how far a cut got, what is on the mount -------------------------------------------

    def record_cut_step(self, key: str, cycle: int, day: int, attempt: int, step: str,
                        phase: str, ok: bool | None = None,
                        detail: dict[str, Any] | None = None) -> None:
        """Step `step` of attempt `attempt` at cut `key` ("start" before it acts, "end"
        with `ok` after)."""
        if phase not in ("start", "end"):
            raise ValueError(f"not a step phase: {phase!r}")
        with self._tx() as db:
            db.execute("INSERT INTO cut_steps (action_key, cycle, day, attempt, step, phase, "
                       "ok, detail, at) VALUES (?,?,?,?,?,?,?,?,?)",
                       (key, cycle, day, attempt, step, phase,
                        None if ok is None else int(ok), _json(detail), self._at()))

    def cut_steps(self, key: str) -> list[dict[str, Any]]:
        """The recorded steps of cut `key`, in order (detail decoded, ok as bool or None)."""
        rows = self._query("SELECT * FROM cut_steps WHERE action_key=? ORDER BY id", (key,))
        return [{**dict(r), "ok": None if r["ok"] is None else bool(r["ok"]),
                 "detail": json.loads(r["detail"]) if r["detail"] else {}} for r in rows]

    def record_mount(self, cycle: int, event: str, tool: str | None) -> None:
        """A mount event: "mounting", "mounted", "unmounting", "unmounted" or "named"."""
        with self._tx() as db:
            db.execute("INSERT INTO mounts (at, cycle, event, tool) VALUES (?,?,?,?)",
                       (self._at(), cycle, event, tool))

    def last_mount(self) -> tuple[str, str | None] | None:
        """(event, tool) of the last mount event, None if there never was one."""
        rows = self._query("SELECT event, tool FROM mounts ORDER BY id DESC LIMIT 1")
        return (rows[0]["event"], rows[0]["tool"]) if rows else None

    # -- listing and export ----------------------------------------------------------------

    def rows(self, table: str, cycle: int | None = None,
             day: int | None = None) -> list[dict[str, Any]]:
        """Every row of `table` (one of TABLES) as a dict, filtered by cycle / day."""
        if table not in TABLES:
            raise ValueError(f"unknown table {table!r} (tables: {', '.join(TABLES)})")
        sql, args = f"SELECT * FROM {table} WHERE 1=1", []
        for column, value in (("cycle", cycle), ("day", day)):
            if value is not None:
                sql += f" AND {column}=?"
                args.append(value)
        return [dict(r) for r in self._query(sql + " ORDER BY rowid", args)]

    def export(self, table: str, fmt: str, cycle: int | None = None,
               day: int | None = None) -> str:
        """`table` as CSV (header line first) or JSON (a list of objects; JSON columns
        decoded)."""
        rows = self.rows(table, cycle, day)
        if fmt == "json":
            return json.dumps([_decoded(r) for r in rows], indent=2) + "\n"
        if fmt == "csv":
            out = io.StringIO()
            columns = [c[1] for c in self._query(f"PRAGMA table_info({table})")]
            writer = csv.DictWriter(out, columns, lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
            return out.getvalue()
        raise ValueError(f"unknown format {fmt!r} (csv or json)")

    def counts(self) -> Iterator[tuple[str, int]]:
        """(table, number of rows) for every table."""
        for table in TABLES:
            yield table, self._query(f"SELECT COUNT(*) AS n FROM {table}")[0]["n"]


_JSON_COLUMNS = ("plan", "result", "state", "output", "record", "normalised")


def _decoded(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (json.loads(v) if k in _JSON_COLUMNS and isinstance(v, str) else v)
            for k, v in row.items()}
