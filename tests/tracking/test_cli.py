"""`polyprune track` over a folder of label PNGs, and its errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from edge.cli import main
from edge.garden.metrics import label_map_from_state
from edge.garden.state import save_placement
from edge.tracking.labels import write_label_png
from tests.tracking.conftest import two_plant_state


@pytest.fixture
def cycle_dir(tmp_path: Path) -> tuple[Path, Path]:
    labels = tmp_path / "labels"
    labels.mkdir()
    for day in range(1, 7):
        state = two_plant_state(day, (1.5 * day, 0.8 * day))
        write_label_png(labels / f"day_{day:03d}.png", label_map_from_state(state, 2.0))
    placement = tmp_path / "placement.json"
    save_placement(two_plant_state(0, (0.0, 0.0)).placement, placement)
    return labels, placement


def test_track_writes_every_day(cycle_dir, tmp_path, capsys):
    labels, placement = cycle_dir
    out = tmp_path / "tracked.json"
    assert main(["track", "--labels", str(labels), "--placement", str(placement),
                 "--tracker", "bfs", "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].split()[:2] == ["day", "with_disk"] and len(printed) == 7
    doc = json.loads(out.read_text())
    assert [d["day"] for d in doc] == [1, 2, 3, 4, 5, 6]
    last = doc[-1]["plants"]["a"]
    assert last["tracker"] == "bfs" and 0 <= last["confidence"] <= 1
    assert last["radius_cm"] == pytest.approx(9.0, abs=1.0)


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "edge.cli", "track", *args],
                          capture_output=True, text=True)


def test_corrupt_label_image_is_named(cycle_dir):
    labels, placement = cycle_dir
    (labels / "day_004.png").write_bytes(b"not a png")
    proc = _run("--labels", str(labels), "--placement", str(placement))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "day_004.png cannot be read" in proc.stderr


@pytest.mark.parametrize(("extra", "message"), [
    (["--tracker", "magic"], "argument --tracker: invalid choice: 'magic'"),
    (["--labels", "nowhere"], "label folder nowhere does not exist"),
])
def test_bad_arguments_one_line(cycle_dir, extra, message):
    labels, placement = cycle_dir
    args = ["--labels", str(labels), "--placement", str(placement), *extra]
    proc = _run(*args)
    assert proc.returncode == 2 and message in proc.stderr
    assert proc.stderr.strip().count("\n") == 0
