"""Whether the journal can be trusted before the service starts, and moving a bad one aside.

    health = inspect_journal(path)          missing | empty | ok | damaged, with the reason
    found = garden_evidence(config)         what in the data folder shows an existing garden
    problem = journal_problem(config, cfg)  the one line `run` and `check-config` stop at
    done = start_new_cycle(config)          `polyprune journal new-cycle`

SQLite takes a damaged write-ahead log (WAL) silently: it uses the frames up to the first
one whose checksum fails and ignores the rest, and a zero-byte file is an empty database.
Either way a journal that held the garden's history can come up empty, and the service
would give today's dose again. So before anything opens the journal for writing:

- the main file must be a SQLite database no shorter than its header says, and pass
  `PRAGMA quick_check`;
- the WAL's header must be valid, and no committed transaction may lie after a frame that
  fails its checksum (a torn last transaction from a power cut is not damage: it never
  committed);
- an empty journal (no file, zero bytes, or no rows) is accepted only where the data folder
  shows no garden yet (no archived image, no journal moved aside before), or where it was
  started on purpose by `polyprune journal new-cycle`.

The checks read a copy of the journal (in a temporary folder), so they change nothing next
to it: no `-shm` file is created, no WAL is checkpointed away. Nothing here deletes a
journal: `start_new_cycle` renames the journal and its `-wal` / `-shm` files to
`<name>.damaged-<UTC time>` (SQLite still opens the renamed pair), then creates an empty
journal marked as started on purpose.
"""

from __future__ import annotations

import datetime as dt
import shutil
import sqlite3
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from edge.app.config import AppConfig
from edge.app.journal import Journal
from edge.errors import UserError

SQLITE_MAGIC = b"SQLite format 3\x00"
SQLITE_HEADER_BYTES = 100
WAL_MAGIC_LE = 0x377F0682  # frame checksums over little-endian words
WAL_MAGIC_BE = 0x377F0683  # over big-endian words
WAL_VERSION = 3007000
WAL_HEADER_BYTES = 32
WAL_FRAME_HEADER_BYTES = 24
NEW_CYCLE_KEY = "new_cycle"  # the meta row of a journal started on purpose
ASIDE_INFIX = ".damaged-"

State = Literal["missing", "empty", "ok", "damaged"]


@dataclass(frozen=True)
class JournalHealth:
    """What `inspect_journal` found: the state; why (for `damaged` what is wrong, for
    `missing` and `empty` what the journal is: "is empty (0 bytes)"); the number of rows in
    the journal's tables; and whether `journal new-cycle` started it."""

    state: State
    reason: str = ""
    rows: int = 0
    new_cycle: bool = False


def sidecar(path: Path, suffix: str) -> Path:
    """SQLite's file beside the journal `path`: `-wal` or `-shm`."""
    return path.with_name(path.name + suffix)


# -- the write-ahead log ---------------------------------------------------------------------


def _checksum(data: bytes, big_endian: bool, seed: tuple[int, int]) -> tuple[int, int]:
    """SQLite's WAL checksum of `data` (a multiple of 8 bytes) continued from `seed`."""
    words = struct.unpack(f"{'>' if big_endian else '<'}{len(data) // 4}I", data)
    s0, s1 = seed
    for i in range(0, len(words), 2):
        s0 = (s0 + words[i] + s1) & 0xFFFFFFFF
        s1 = (s1 + words[i + 1] + s0) & 0xFFFFFFFF
    return s0, s1


@dataclass(frozen=True)
class _Frame:
    """One WAL frame: where it starts in the file, its header fields, its page."""

    offset: int
    commit: bool  # the last frame of a transaction (its header holds the database size)
    salts: tuple[int, int]
    stored: tuple[int, int]  # the checksum written in its header
    body: bytes  # the first 8 header bytes and the page: what the checksum covers


def _frames(data: bytes, page_size: int) -> list[_Frame]:
    """Every whole frame in the WAL bytes `data` (its header excluded)."""
    size = WAL_FRAME_HEADER_BYTES + page_size
    frames = []
    for offset in range(WAL_HEADER_BYTES, len(data) - size + 1, size):
        _, db_pages, salt1, salt2, c1, c2 = struct.unpack_from(">6I", data, offset)
        body = data[offset:offset + 8] + data[offset + WAL_FRAME_HEADER_BYTES:offset + size]
        frames.append(_Frame(offset, db_pages != 0, (salt1, salt2), (c1, c2), body))
    return frames


def wal_problem(path: Path) -> str | None:
    """What is wrong with the WAL file `path` (None when it is absent, empty or sound).

    Damage is a header that is not a WAL header, or a frame that fails its checksum with a
    committed transaction and a later frame of the same log after it (SQLite would drop
    them all). A bad frame with no commit after it is the tail a power cut tears off a
    transaction that never committed: not damage."""
    if not path.is_file() or path.stat().st_size == 0:
        return None
    data = path.read_bytes()
    if len(data) < WAL_HEADER_BYTES:
        return f"its write-ahead log {path} is truncated ({len(data)} bytes)"
    magic, version, page_size, _, salt1, salt2, c1, c2 = struct.unpack_from(">8I", data)
    if magic not in (WAL_MAGIC_LE, WAL_MAGIC_BE) or version != WAL_VERSION or \
            page_size < 512 or page_size & (page_size - 1):
        return f"its write-ahead log {path} has no valid header"
    big_endian = magic == WAL_MAGIC_BE
    checksum = _checksum(data[:24], big_endian, (0, 0))
    if checksum != (c1, c2):
        return f"its write-ahead log {path} has a header that fails its checksum"
    frames = [f for f in _frames(data, page_size) if f.salts == (salt1, salt2)]
    bad = _first_bad_frame(frames, big_endian, checksum)
    if bad is None or not _committed_after(frames, bad, big_endian):
        return None
    return (f"its write-ahead log {path} fails its checksum at byte {frames[bad].offset}, "
            "before transactions that were committed")


def _first_bad_frame(frames: list[_Frame], big_endian: bool, seed: tuple[int, int]
                     ) -> int | None:
    """The index of the first frame whose checksum chain breaks, None if none does."""
    for index, frame in enumerate(frames):
        seed = _checksum(frame.body, big_endian, seed)
        if seed != frame.stored:
            return index
    return None


def _committed_after(frames: list[_Frame], bad: int, big_endian: bool) -> bool:
    """Whether a commit frame after `bad` checks against its predecessor's checksum and is
    followed by another frame: that transaction was written, synced and committed (the
    next one starts only after the commit's sync), so the bad frame is damage."""
    for index in range(bad + 1, len(frames) - 1):
        frame = frames[index]
        if frame.commit and \
                _checksum(frame.body, big_endian, frames[index - 1].stored) == frame.stored:
            return True
    return False


# -- the database ----------------------------------------------------------------------------


def _header_problem(path: Path) -> str | None:
    """What is wrong with the main file's SQLite header and length, None if nothing."""
    size = path.stat().st_size
    with path.open("rb") as f:
        header = f.read(SQLITE_HEADER_BYTES)
    magic = header[:len(SQLITE_MAGIC)]
    if magic != SQLITE_MAGIC[:len(magic)]:
        return "not a SQLite database"
    if size < SQLITE_HEADER_BYTES:
        return f"truncated ({size} bytes)"
    page_size = struct.unpack_from(">H", header, 16)[0]
    page_size = 65536 if page_size == 1 else page_size
    change_counter, db_pages = struct.unpack_from(">II", header, 24)
    valid_for = struct.unpack_from(">I", header, 92)[0]
    if valid_for == change_counter and size < db_pages * page_size:
        return f"truncated ({size} bytes, its header says {db_pages * page_size})"
    return None


def _read_copy(path: Path) -> JournalHealth:
    """quick_check and row counts of a copy of the journal and its WAL."""
    with tempfile.TemporaryDirectory(prefix="polyprune-journal-") as folder:
        copy = Path(folder) / "journal.sqlite"
        shutil.copyfile(path, copy)
        if sidecar(path, "-wal").is_file():
            shutil.copyfile(sidecar(path, "-wal"), sidecar(copy, "-wal"))
        db = sqlite3.connect(copy)
        try:
            return _read(db)
        except sqlite3.DatabaseError as exc:
            return JournalHealth("damaged", str(exc))
        finally:
            db.close()


def _read(db: sqlite3.Connection) -> JournalHealth:
    """The health of the open journal `db`."""
    check = [row[0] for row in db.execute("PRAGMA quick_check").fetchall()]
    if check != ["ok"]:
        return JournalHealth("damaged", f"quick_check: {check[0]}")
    tables = [row[0] for row in db.execute(
        "SELECT name FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%'")]
    rows = sum(db.execute(f'SELECT COUNT(*) FROM "{name}"').fetchone()[0]
               for name in tables if name != "meta")
    new_cycle = "meta" in tables and db.execute(
        "SELECT 1 FROM meta WHERE key=?", (NEW_CYCLE_KEY,)).fetchone() is not None
    if rows == 0:
        return JournalHealth("empty", "holds no rows", 0, new_cycle)
    return JournalHealth("ok", "", rows, new_cycle)


def inspect_journal(path: Path) -> JournalHealth:
    """The health of the journal at `path` (its `-wal` beside it); changes nothing there."""
    wal = sidecar(path, "-wal")
    wal_size = wal.stat().st_size if wal.is_file() else 0
    if not path.exists():
        if wal_size:
            return JournalHealth("damaged", f"it is missing, but its write-ahead log {wal} "
                                            f"({wal_size} bytes) is there")
        return JournalHealth("missing", "does not exist")
    if not path.is_file():
        return JournalHealth("damaged", "it is not a file")
    if path.stat().st_size == 0:
        if wal_size:
            return JournalHealth("damaged", f"it is 0 bytes, but its write-ahead log {wal} "
                                            f"holds {wal_size}")
        return JournalHealth("empty", "is empty (0 bytes)")
    problem = _header_problem(path) or wal_problem(wal)
    if problem is not None:
        return JournalHealth("damaged", problem)
    return _read_copy(path)


# -- the data folder -------------------------------------------------------------------------


def _files_under(folder: Path) -> int:
    """The number of files anywhere under `folder` (0 if it is not a folder)."""
    if not folder.is_dir():
        return 0
    return sum(1 for p in folder.rglob("*") if p.is_file())


def moved_aside(path: Path) -> list[Path]:
    """Journals moved aside from `path` before (`<name>.damaged-*`, not their sidecars)."""
    if not path.parent.is_dir():
        return []
    return sorted(p for p in path.parent.glob(f"{path.name}{ASIDE_INFIX}*")
                  if not p.name.endswith(("-wal", "-shm")))


def garden_evidence(config: AppConfig) -> list[str]:
    """What the service wrote into the data folder that shows a garden ran here already:
    archived captures (camera.archive_dir) and journals moved aside earlier."""
    found = []
    archive = config.data_path(config.camera.archive_dir)
    images = _files_under(archive)
    if images:
        found.append(f"{images} archived image{'s' if images != 1 else ''} under {archive}")
    aside = moved_aside(config.journal_path)
    if aside:
        found.append(f"an earlier journal {aside[-1]}")
    return found


def what_to_do(config_file: Path | str | None) -> str:
    """The way out of a refused journal, for the message."""
    config = config_file if config_file is not None else "CONFIG"
    return ("restore it from a backup (with the service stopped), or start a new cycle on "
            f"purpose: polyprune journal new-cycle --config {config} (moves it aside, "
            "deletes nothing)")


def journal_problem(config: AppConfig, config_file: Path | str | None = None) -> str | None:
    """The one line `run` refuses to start with, None when the journal can be used: a
    damaged journal, or an empty one where the data folder shows an existing garden."""
    path = config.journal_path
    health = inspect_journal(path)
    if health.state == "damaged":
        return f"service.journal: {path} is damaged ({health.reason}): " \
               f"{what_to_do(config_file)}"
    if health.state in ("missing", "empty") and not health.new_cycle:
        evidence = garden_evidence(config)
        if evidence:
            return (f"service.journal: {path} {health.reason} but the data folder shows an "
                    f"existing garden ({'; '.join(evidence)}), so the days already done "
                    f"would be done again: {what_to_do(config_file)}")
    return None


# -- a new cycle on purpose ------------------------------------------------------------------


def _aside_name(path: Path, stamp: str) -> Path:
    """`<name>.damaged-<stamp>`, with a counter if that name is taken."""
    candidate = path.with_name(f"{path.name}{ASIDE_INFIX}{stamp}")
    number = 1
    while any(sidecar(candidate, s).exists() for s in ("", "-wal", "-shm")):
        number += 1
        candidate = path.with_name(f"{path.name}{ASIDE_INFIX}{stamp}-{number}")
    return candidate


def move_aside(path: Path, now: dt.datetime | None = None) -> Path | None:
    """Rename the journal `path` and its `-wal` / `-shm` to `<name>.damaged-<UTC time>`
    (with the same suffixes); the new name, None when there was nothing to move."""
    present = [s for s in ("", "-wal", "-shm") if sidecar(path, s).exists()]
    if not present:
        return None
    stamp = f"{(now or dt.datetime.now(dt.UTC)).astimezone(dt.UTC):%Y%m%dT%H%M%SZ}"
    target = _aside_name(path, stamp)
    for suffix in present:
        sidecar(path, suffix).rename(sidecar(target, suffix))
    return target


@dataclass(frozen=True)
class NewCycle:
    """What `start_new_cycle` did: the journal it moved aside (None if there was none to
    move), and whether it started a new one (False: the journal was taken as it is)."""

    aside: Path | None
    started: bool


def start_new_cycle(config: AppConfig, now: dt.datetime | None = None) -> NewCycle:
    """Where `run` refuses the journal (see journal_problem): move it aside and start an
    empty one, marked as started on purpose, so that `run` takes it beside an existing
    garden's images. A journal `run` takes already is left alone. UserError when the
    journal is sound and holds rows: that is the garden's record (a new cycle of the garden
    is `garden.cycle` in the configuration)."""
    path = config.journal_path
    health = inspect_journal(path)
    if health.state == "ok":
        raise UserError(f"service.journal: {path} is sound ({health.rows} rows): nothing is "
                        "moved aside (for a new cycle of the garden, raise garden.cycle in "
                        "the configuration)")
    if health.state != "damaged" and (health.new_cycle or not garden_evidence(config)):
        return NewCycle(None, False)
    when = now or dt.datetime.now(dt.UTC)
    try:
        aside = move_aside(path, when)
    except OSError as exc:
        raise UserError(f"service.journal: cannot move {path} aside: {exc}") from None
    with Journal(path) as journal:
        journal.set_meta(NEW_CYCLE_KEY, when.astimezone(dt.UTC).isoformat(timespec="seconds")
                         + (f" (the previous journal: {aside})" if aside else ""))
    return NewCycle(aside, True)
