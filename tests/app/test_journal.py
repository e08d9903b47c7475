"""The SQLite journal: WAL, idempotency keys, interrupted actions, export and the CLI."""

from __future__ import annotations

import csv
import io
import json
import sqlite3
from pathlib import Path

import pytest

from edge.app.journal import Journal, action_key
from edge.cli import main


def test_wal_and_idempotent_actions(tmp_path: Path) -> None:
    path = tmp_path / "j" / "journal.sqlite"
    with Journal(path) as journal:
        assert journal._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        key = action_key(1, 30, "kale_1", "prune")
        assert key == "c1/d30/kale_1/prune"
        assert journal.plan(key, 1, 30, "kale_1", "prune", {"rate": 0.15}) == "planned"
        assert journal.plan(key, 1, 30, "kale_1", "prune", {"rate": 0.5}) == "planned"
        journal.start(key)
        journal.finish(key, "done", {"depth_cm": 12.0})
        assert journal.is_done(key)
        with pytest.raises(ValueError, match="done already"):
            journal.start(key)
        row = journal.action(key)
        assert row is not None and row.plan == {"rate": 0.15} and row.result == {"depth_cm": 12.0}
        with pytest.raises(ValueError, match="final status"):
            journal.finish(key, "started")


def test_an_action_left_started_is_interrupted_after_a_restart(tmp_path: Path) -> None:
    path = tmp_path / "journal.sqlite"
    journal = Journal(path)
    done, cut = action_key(1, 30, "a", "prune"), action_key(1, 30, "b", "prune")
    for key in (done, cut):
        journal.plan(key, 1, 30, key.split("/")[2], "prune")
        journal.start(key)
    journal.finish(done, "done")
    journal._db.close()  # as a power cut would: no checkpoint, no clean close
    journal.closed = True
    again = Journal(path)
    assert again.mark_interrupted() == [cut]
    assert [r.status for r in again.actions(1, 30)] == ["done", "interrupted"]
    again.close()
    again.close()  # closing twice is harmless
    with pytest.raises(sqlite3.ProgrammingError):
        again.actions()


def test_export_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "journal.sqlite"
    with Journal(path) as journal:
        journal.save_dose("k1", 1, 3, "kale_1", 200.0)
        journal.save_dose("k2", 1, 3, "borage_1", 150.0)
        journal.save_state(1, 3, {"day": 3, "plants": {}}, "twin-truth")
        journal.record_error("camera", "corrupt image", 1, 3)
        rows = list(csv.DictReader(io.StringIO(journal.export("doses", "csv"))))
        assert [(r["plant"], float(r["dose_ml"])) for r in rows] == [("kale_1", 200.0),
                                                                      ("borage_1", 150.0)]
        states = json.loads(journal.export("states", "json"))
        assert states[0]["state"] == {"day": 3, "plants": {}}
        with pytest.raises(ValueError, match="unknown table"):
            journal.rows("nope")
    out = tmp_path / "doses.json"
    assert main(["journal", "export", "--db", str(path), "--table", "doses", "--format",
                 "json", "-o", str(out)]) == 0
    assert [d["dose_ml"] for d in json.loads(out.read_text())] == [200.0, 150.0]
    assert main(["journal", "list", "--db", str(path)]) == 0
    listing = capsys.readouterr().out
    assert "doses    2" in listing and "errors   1" in listing
    assert main(["journal", "list", "--db", str(path), "--table", "errors"]) == 0
    assert "corrupt image" in capsys.readouterr().out
    assert main(["journal", "list", "--db", str(tmp_path / "none.sqlite")]) == 2
