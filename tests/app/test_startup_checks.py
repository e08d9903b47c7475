"""`polyprune run` refuses what would make a start go wrong, in one line naming the key, with
exit status 2, before the FarmBot's port is opened; `check-config` says the same. A lost or
damaged journal beside an existing garden is refused with what to do, and `journal
new-cycle` moves it aside (nothing deleted). Real files, real SQLite, the firmware emulator
on a pty standing in for a commissioned FarmBot's port (an open would reset the board)."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.pty_server import EmulatorThread
from edge.app.commissioning import missing_measurements
from edge.app.config import load_config
from edge.app.journal import Journal
from edge.cli import main
from tests.app.conftest import PLACEMENT, ROOT_DIR, config_toml, free_port

CALIBRATED_DIR_CAMERA = """source = "dir:{folder}"
px_per_cm = 2.0
[camera.calibration]
gantry_mm = [[0, 0], [1000, 0], [0, 1000]]
overhead_px = [[0, 0], [500, 0], [0, 500]]"""


def commissioned_toml(data_dir: Path, farmbot: str, **kwargs: object) -> str:
    """The fast test configuration with every placeholder measured and marked, so `run`
    opens `farmbot` (as on a commissioned machine)."""
    text = config_toml(data_dir, free_port(), farmbot=farmbot, **kwargs)  # type: ignore[arg-type]
    text = text.replace("pull_out_dx_mm = 60.0 }", "pull_out_dx_mm = 60.0, measured = true }")
    text = text.replace("[tools.nozzle]\n", "[tools.nozzle]\nflow_measured = true\n")
    text = text.replace("[tools.depth]\n", "[tools.depth]\ncalibration_measured = true\n")
    return text + "[tools.halves.left]\norigin_x_mm = 150.0\norigin_y_mm = 0.0\nmeasured = true\n"


def write_config(tmp_path: Path, text: str) -> Path:
    """`text` as tmp_path/config.toml, checked to be a commissioned machine's."""
    path = tmp_path / "config.toml"
    path.write_text(text)
    assert missing_measurements(load_config(path, env={})) == []
    return path


@pytest.fixture
def board(tmp_path: Path) -> Iterator[EmulatorThread]:
    """A FarmBot on a pty (the emulator, booted, resetting on every open of the port)."""
    with EmulatorThread(FirmwareEmulator(time_scale=100.0, reset_on_open=True),
                        link_path=tmp_path / "ttyACM0") as made:
        deadline = time.monotonic() + 10
        while not made.emulator.booted and time.monotonic() < deadline:
            time.sleep(0.01)
        assert made.emulator.booted
        yield made


def never_opened(board: EmulatorThread) -> bool:
    """Nothing opened the port (an open resets the board) and nothing was sent."""
    return board.emulator.boots == 1 and board.emulator.received == []


def refused(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """The one line `polyprune argv` exits 2 with."""
    assert main(argv) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def existing_garden(data_dir: Path) -> Path:
    """An archived capture, as the service leaves in data_dir after a day; the image."""
    image = data_dir / "images" / "c1" / "d031" / "120000.png"
    image.parent.mkdir(parents=True)
    image.write_bytes(b"\x89PNG\r\n\x1a\n")
    return image


def journal_with_rows(path: Path, rows: int = 40) -> Journal:
    """A journal at `path` with `rows` doses done, left open (as a running service has it)."""
    journal = Journal(path)
    for day in range(rows):
        key = f"c1/d{day}/kale_1/irrigate"
        journal.plan(key, 1, day, "kale_1", "irrigate", {"dose_ml": 200.0})
        journal.start(key)
        journal.save_dose(key, 1, day, "kale_1", 200.0)
        journal.finish(key, "done")
    return journal


def killed_journal(path: Path) -> None:
    """The journal as a kill -9 leaves it: the rows in its write-ahead log, not checkpointed
    (copied while the service still has it open)."""
    live = path.parent / "live" / path.name
    live.parent.mkdir()
    journal = journal_with_rows(live)
    shutil.copyfile(live, path)
    shutil.copyfile(live.with_name(live.name + "-wal"), path.with_name(path.name + "-wal"))
    journal.close()
    shutil.rmtree(live.parent)


def zero_bytes(data_dir: Path) -> None:
    existing_garden(data_dir)
    (data_dir / "journal.sqlite").write_bytes(b"")


def not_a_database(data_dir: Path) -> None:
    existing_garden(data_dir)
    (data_dir / "journal.sqlite").write_bytes(b"MZ\x90\x00" * 300)


def corrupt_wal_header(data_dir: Path) -> None:
    """A killed journal whose write-ahead log header was overwritten."""
    killed_journal(data_dir / "journal.sqlite")
    wal = data_dir / "journal.sqlite-wal"
    data = bytearray(wal.read_bytes())
    data[8:16] = b"\xde\xad\xbe\xef" * 2
    wal.write_bytes(bytes(data))


def truncated_journal(data_dir: Path) -> None:
    """A closed journal cut to half its length."""
    journal_with_rows(data_dir / "journal.sqlite", rows=200).close()
    path = data_dir / "journal.sqlite"
    with path.open("r+b") as f:
        f.truncate(path.stat().st_size // 2)


# (name, damage(data_dir), camera folder or None, the line's start)
CASES: list[tuple[str, Callable[[Path], None], str | None, str]] = [
    ("zero-byte journal", zero_bytes, None,
     "service.journal: {data}/journal.sqlite is empty (0 bytes) but the data folder "
     "shows an existing garden (1 archived image under {data}/images)"),
    ("not a database", not_a_database, None,
     "service.journal: {data}/journal.sqlite is damaged (not a SQLite database)"),
    ("truncated", truncated_journal, None,
     "service.journal: {data}/journal.sqlite is damaged (truncated ("),
    ("corrupt WAL", corrupt_wal_header, None,
     "service.journal: {data}/journal.sqlite is damaged (its write-ahead log "
     "{data}/journal.sqlite-wal has no valid header)"),
    ("camera folder", lambda data: None, "no-such-folder",
     "camera.source: the folder {tmp}/no-such-folder does not exist"),
]


@pytest.mark.parametrize(("name", "damage", "folder", "expected"), CASES,
                         ids=[c[0] for c in CASES])
def test_refused_in_one_line_before_the_farmbot_is_opened(
    tmp_path: Path, board: EmulatorThread, capsys: pytest.CaptureFixture[str], name: str,
    damage: Callable[[Path], None], folder: str | None, expected: str,
) -> None:
    data = tmp_path / "data"
    kwargs: dict[str, object] = {}
    if folder is not None:
        kwargs = {"camera": CALIBRATED_DIR_CAMERA.format(folder=tmp_path / folder),
                  "segmentation": "onnx"}
    config = write_config(tmp_path, commissioned_toml(data, f"serial://{board.path}", **kwargs))
    damage(data)
    before = {p: p.read_bytes() for p in data.rglob("*") if p.is_file()}
    line = refused(capsys, ["run", "--config", str(config)])
    problem = expected.format(data=data, tmp=tmp_path)
    assert line.startswith(f"polyprune: {problem}"), line
    if name != "camera folder":
        assert "restore it from a backup" in line
        assert f"polyprune journal new-cycle --config {config}" in line
    assert never_opened(board)
    assert main(["check-config", str(config)]) == 2
    assert line.removeprefix("polyprune: ") in capsys.readouterr().err
    # nothing recorded was changed, and no -shm was made beside the journal
    assert {p: p.read_bytes() for p in data.rglob("*") if p.is_file()} == before


def test_a_missing_tls_ca_file_is_refused_before_the_farmbot(
    tmp_path: Path, board: EmulatorThread, capsys: pytest.CaptureFixture[str]
) -> None:
    ca = tmp_path / "etc" / "ca.crt"
    config = write_config(tmp_path, commissioned_toml(
        tmp_path / "data", f"serial://{board.path}", extra=f'[mqtt.tls]\nca_file = "{ca}"\n'))
    line = refused(capsys, ["run", "--config", str(config)])
    assert line == f"polyprune: mqtt.tls.ca_file: {ca} does not exist"
    assert never_opened(board)
    assert refused(capsys, ["check-config", str(config)]) == \
        f"polyprune: {config}: mqtt.tls.ca_file: {ca} does not exist"
    ca.parent.mkdir()
    ca.write_text("not a certificate\n")
    assert refused(capsys, ["check-config", str(config)]).startswith(
        f"polyprune: {config}: mqtt.tls.ca_file: {ca} holds no certificate that loads")


def test_a_serial_port_that_does_not_exist_is_named_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write_config(tmp_path, commissioned_toml(tmp_path / "data",
                                                      "serial:///dev/does-not-exist"))
    expected = "hardware.farmbot: /dev/does-not-exist does not exist (is the FarmBot " \
               "plugged in, and is this its port?)"
    assert refused(capsys, ["run", "--config", str(config)]) == f"polyprune: {expected}"
    assert refused(capsys, ["check-config", str(config)]) == f"polyprune: {config}: {expected}"
    assert not (tmp_path / "data" / "journal.sqlite").exists()  # nothing was started


def test_a_port_missing_on_a_machine_not_commissioned_is_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """run never opens the port of a machine not commissioned, so it is not a problem."""
    config = tmp_path / "config.toml"
    config.write_text(config_toml(tmp_path / "data", free_port(),
                                  farmbot="serial:///dev/does-not-exist"))
    assert main(["check-config", str(config)]) == 0
    assert "hardware.farmbot: /dev/does-not-exist does not exist now" in capsys.readouterr().out


def test_a_data_dir_that_is_a_file(tmp_path: Path, board: EmulatorThread,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    config = write_config(tmp_path, commissioned_toml(
        data, f"serial://{board.path}", placement=str(tmp_path / "placement.json")))
    (tmp_path / "placement.json").write_text(json.dumps(PLACEMENT))
    data.write_text("a file where the data folder should be\n")
    expected = f"service.data_dir: {data} is a file, not a folder"
    assert refused(capsys, ["run", "--config", str(config)]) == f"polyprune: {expected}"
    assert never_opened(board)
    assert refused(capsys, ["check-config", str(config)]) == f"polyprune: {config}: {expected}"


def _without_root_overrides() -> list[str]:
    """The command prefix that makes a root process subject to file permissions (tests
    run as root in containers), none for another user."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    assert setpriv is not None, "util-linux setpriv is needed to drop root's overrides"
    return [setpriv, "--bounding-set=-dac_override,-dac_read_search", "--"]


def test_a_data_dir_that_is_not_writable(tmp_path: Path, board: EmulatorThread) -> None:
    data = tmp_path / "data"
    config = write_config(tmp_path, commissioned_toml(data, f"serial://{board.path}"))
    data.chmod(0o555)
    try:
        for argv in (["run", "--config", str(config)], ["check-config", str(config)]):
            done = subprocess.run([*_without_root_overrides(), sys.executable, "-m", "edge.cli",
                                   *argv], cwd=ROOT_DIR, capture_output=True, text=True,
                                  timeout=60)
            assert done.returncode == 2, done.stderr
            lines = done.stderr.splitlines()
            assert len(lines) == 1, lines
            assert f"service.data_dir: the folder {data} is not writable by this user" \
                in lines[0]
    finally:
        data.chmod(0o755)
    assert never_opened(board)


def test_check_config_and_run_on_a_binary_file(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "config.toml"
    path.write_bytes(b"\x7fELF\x02\x01\x01\x00\xff\xfe" + bytes(range(256)))
    expected = f"polyprune: {path}: not a TOML text file (byte 0xff at offset 8 is not UTF-8)"
    assert refused(capsys, ["check-config", str(path)]) == expected
    assert refused(capsys, ["run", "--config", str(path)]) == expected


def test_new_cycle_moves_a_damaged_journal_aside(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """Refused; `journal new-cycle` renames journal and WAL (their bytes kept, SQLite still
    reads what it can of them); then run and check-config take the new, marked journal."""
    data = tmp_path / "data"
    config = tmp_path / "config.toml"
    config.write_text(config_toml(data, free_port()))
    existing_garden(data)
    corrupt_wal_header(data)
    journal, wal = data / "journal.sqlite", data / "journal.sqlite-wal"
    kept = (journal.read_bytes(), wal.read_bytes())
    refused(capsys, ["check-config", str(config)])
    assert refused(capsys, ["journal", "list", "--config", str(config)]).startswith(
        f"polyprune: {journal} is damaged (its write-ahead log {wal} has no valid header)")
    assert (journal.read_bytes(), wal.read_bytes()) == kept  # listing changed nothing

    assert main(["journal", "new-cycle", "--config", str(config)]) == 0
    out = capsys.readouterr().out
    (aside,) = [p for p in data.iterdir() if p.name.startswith("journal.sqlite.damaged-")
                and not p.name.endswith("-wal")]
    assert f"moved the journal aside (nothing deleted): {aside}" in out
    assert (aside.read_bytes(), aside.with_name(aside.name + "-wal").read_bytes()) == kept
    assert main(["check-config", str(config)]) == 0
    capsys.readouterr()
    with Journal(journal) as fresh:
        assert sum(n for _, n in fresh.counts()) == 0
        assert aside.name in (fresh.meta("new_cycle") or "")
    # the new journal is taken as it is: asking again moves nothing
    assert main(["journal", "new-cycle", "--config", str(config)]) == 0
    assert "nothing moved" in capsys.readouterr().out
    # a zero-byte journal now: the earlier journal moved aside shows the garden too
    (data / "images").rename(tmp_path / "images-elsewhere")
    journal.unlink()
    journal.write_bytes(b"")
    assert "an earlier journal" in refused(capsys, ["check-config", str(config)])


def test_new_cycle_leaves_a_sound_journal_alone(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    config = tmp_path / "config.toml"
    config.write_text(config_toml(data, free_port()))
    killed_journal(data / "journal.sqlite")  # a kill -9: its rows only in the WAL
    existing_garden(data)
    assert main(["check-config", str(config)]) == 0
    capsys.readouterr()
    line = refused(capsys, ["journal", "new-cycle", "--config", str(config)])
    assert line.startswith(f"polyprune: service.journal: {data / 'journal.sqlite'} is sound "
                           "(80 rows): nothing is moved aside")
    assert sorted(p.name for p in data.iterdir()) == ["images", "journal.sqlite",
                                                      "journal.sqlite-wal", "placement.json"]


def test_a_first_start_takes_an_empty_data_folder(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """No journal and no garden yet (or a journal with no rows and no images): nothing is
    refused, so a new garden starts without an operator."""
    data = tmp_path / "data"
    config = tmp_path / "config.toml"
    config.write_text(config_toml(data, free_port()))
    assert main(["check-config", str(config)]) == 0
    sqlite3.connect(data / "journal.sqlite").close()  # a zero-byte file, no images
    assert main(["check-config", str(config)]) == 0
