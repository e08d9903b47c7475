"""edge.app.journal_check on real SQLite files: what a power cut leaves is accepted, damage
to what was committed is found, the check changes nothing beside the journal, and a
journal is moved aside with its write-ahead log, never deleted."""

from __future__ import annotations

import datetime as dt
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from edge.app.journal import Journal
from edge.app.journal_check import (
    WAL_FRAME_HEADER_BYTES,
    WAL_HEADER_BYTES,
    inspect_journal,
    move_aside,
    sidecar,
)


def killed(path: Path, rows: int = 60) -> Path:
    """A journal at `path` as a kill -9 leaves it: `rows` doses done, all of them in the
    write-ahead log (copied while the writer still has it open)."""
    live = path.parent / "live" / path.name
    live.parent.mkdir(parents=True)
    journal = Journal(live)
    for day in range(rows):
        key = f"c1/d{day}/kale_1/irrigate"
        journal.plan(key, 1, day, "kale_1", "irrigate")
        journal.start(key)
        journal.finish(key, "done")
    shutil.copyfile(live, path)
    shutil.copyfile(sidecar(live, "-wal"), sidecar(path, "-wal"))
    journal.close()
    shutil.rmtree(live.parent)
    return path


def frame_size(wal: Path) -> int:
    """The size of one frame of the WAL: its header and a page."""
    page = int.from_bytes(wal.read_bytes()[8:12], "big")
    return WAL_FRAME_HEADER_BYTES + page


def test_a_killed_journal_is_sound_and_the_check_changes_nothing(tmp_path: Path) -> None:
    path = killed(tmp_path / "journal.sqlite")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    health = inspect_journal(path)
    assert (health.state, health.rows) == ("ok", 60)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no -shm made


def test_a_torn_last_write_is_not_damage(tmp_path: Path) -> None:
    """A power cut in the middle of writing a transaction leaves part of a frame: that
    transaction never committed, SQLite drops it, and the journal is sound."""
    path = killed(tmp_path / "journal.sqlite")
    wal = sidecar(path, "-wal")
    data = wal.read_bytes()
    wal.write_bytes(data[:len(data) - frame_size(wal) // 2])
    assert inspect_journal(path).state == "ok"


def test_damage_before_committed_transactions_is_found(tmp_path: Path) -> None:
    path = killed(tmp_path / "journal.sqlite")
    wal = sidecar(path, "-wal")
    data = bytearray(wal.read_bytes())
    frames = (len(data) - WAL_HEADER_BYTES) // frame_size(wal)
    at = WAL_HEADER_BYTES + frames // 2 * frame_size(wal) + WAL_FRAME_HEADER_BYTES + 100
    data[at] ^= 0xFF  # one bit-rotten byte in a page half-way through the log
    wal.write_bytes(bytes(data))
    health = inspect_journal(path)
    assert health.state == "damaged"
    assert health.reason.startswith(f"its write-ahead log {wal} fails its checksum at byte ")
    assert health.reason.endswith("before transactions that were committed")


@pytest.mark.parametrize(("what", "damage", "reason"), [
    ("wal without journal", lambda p: p.unlink(), "it is missing, but its write-ahead log"),
    ("journal cut to 0 bytes", lambda p: p.write_bytes(b""), "it is 0 bytes, but its "
                                                              "write-ahead log"),
    ("short WAL", lambda p: sidecar(p, "-wal").write_bytes(b"\x37\x7f\x06"),
     "its write-ahead log"),
    ("journal header", lambda p: p.write_bytes(b"SQLite format 2\x00" + p.read_bytes()[16:]),
     "not a SQLite database"),
    ("short journal", lambda p: p.write_bytes(b"SQLite format 3\x00"), "truncated (16 bytes)"),
])
def test_damaged_journals(tmp_path: Path, what: str, damage: Callable[[Path], object],
                         reason: str) -> None:
    path = killed(tmp_path / "journal.sqlite")
    damage(path)
    health = inspect_journal(path)
    assert health.state == "damaged", what
    assert health.reason.startswith(reason), health.reason


def test_a_journal_is_moved_aside_with_its_log(tmp_path: Path) -> None:
    path = killed(tmp_path / "journal.sqlite")
    kept = {s: sidecar(path, s).read_bytes() for s in ("", "-wal")}
    when = dt.datetime(2026, 6, 3, 7, 30, tzinfo=dt.UTC)
    aside = move_aside(path, when)
    assert aside == tmp_path / "journal.sqlite.damaged-20260603T073000Z"
    assert {s: sidecar(aside, s).read_bytes() for s in ("", "-wal")} == kept
    assert not path.exists() and not sidecar(path, "-wal").exists()
    assert inspect_journal(aside).rows == 60  # SQLite reads the pair under the new name
    path.write_bytes(b"")
    assert move_aside(path, when) == tmp_path / "journal.sqlite.damaged-20260603T073000Z-2"
    assert move_aside(path, when) is None  # nothing left to move
