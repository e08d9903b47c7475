"""The parts of a garden's report that need no garden: finding moved captures, choosing
the overlay days, a journal of the first schema gaining the metrics table, and days
without a canopy, whose diversity is undefined."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from edge.app.garden_report import (
    HalfReport,
    collect_journal,
    csv_value,
    day_figures,
    defined_diversity,
    find_image,
    fmt_figure,
    overlay_days,
)
from edge.app.journal import SCHEMA_VERSION, Journal


def test_a_capture_moved_with_its_archive_is_found_under_images(tmp_path: Path) -> None:
    archive = tmp_path / "restored" / "images"
    (archive / "c2" / "d031").mkdir(parents=True)
    (archive / "c2" / "d031" / "090000.jpg").write_bytes(b"jpeg")
    journaled = "/var/lib/polyprune/images/c2/d031/090000.jpg"
    assert find_image(journaled, 2, 31, archive) == archive / "c2" / "d031" / "090000.jpg"
    assert find_image(journaled, 2, 31, archive / "c2") == archive / "c2" / "d031" / \
        "090000.jpg"
    assert find_image(journaled, 2, 31, None) is None
    assert find_image(journaled, 2, 32, archive) is None


def test_a_day_without_canopy_has_no_diversity_in_the_report(tmp_path: Path) -> None:
    """The entropy of an empty canopy is 0 / 0: the journal's 0.0 of such a day is left out
    of the report (NaN, an empty CSV cell), while a tiny canopy keeps its figure."""
    import math

    empty = day_figures(0.0, 0.0, {"kale": 0.0})
    assert empty["coverage"] == 0.0 and math.isnan(empty["diversity"])
    assert day_figures(0.0001, 0.26, {"kale": 0.0001})["diversity"] == 0.26
    assert math.isnan(defined_diversity(0.0, 0.0)) and defined_diversity(0.5, 0.0) == 0.0
    assert fmt_figure(defined_diversity(0.0, 0.0), digits=2) == "-"
    assert fmt_figure(0.26, digits=2) == "0.26" and fmt_figure(0.26) == "0.260"
    assert [csv_value(v) for v in (None, math.nan, 0.0, 3, "x")] == ["", "", 0.0, 3, "x"]
    with Journal(tmp_path / "j.sqlite") as journal:
        for day, coverage, diversity in ((1, 0.0, 0.0), (2, 0.001, 0.5)):
            journal.save_metrics(1, day, coverage, diversity, {"kale": coverage}, "onnx")
        journal.plan("c1/d2/-/irrigate", 1, 2, "-", "irrigate")  # cycle 1 holds work
    half = collect_journal(tmp_path / "j.sqlite", "garden")
    assert math.isnan(half.pipeline[1]["diversity"]) and half.pipeline[2]["diversity"] == 0.5


def test_overlay_days_are_the_papers_else_spread_over_the_range() -> None:
    half = HalfReport("garden")
    half.states = dict.fromkeys(range(41, 61))
    half.images = {d: Path(f"{d}.png") for d in range(41, 61)}
    assert overlay_days(half) == [41, 51, 60]
    half.states.update(dict.fromkeys((20, 30)))
    half.images.update({20: Path("20.png"), 30: Path("30.png")})
    assert overlay_days(half) == [20, 30]
    assert overlay_days(half, [45]) == [45]


def test_a_journal_of_the_first_schema_gains_the_metrics_table(tmp_path: Path) -> None:
    path = tmp_path / "journal.sqlite"
    db = sqlite3.connect(path)
    db.executescript("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
                     "INSERT INTO meta VALUES ('schema', '1');")
    db.close()
    with Journal(path) as journal:
        assert journal.meta("schema") == str(SCHEMA_VERSION) == "2"
        journal.save_metrics(1, 30, 0.8, 0.9, {"kale": 0.1}, "onnx")
        assert journal.rows("metrics")[0]["diversity"] == 0.9
    with Journal(path) as journal:  # opening again changes nothing
        assert journal.meta("schema") == "2" and len(journal.rows("metrics")) == 1


def test_captures_of_a_calibrated_camera_are_drawn_in_the_beds_frame(tmp_path: Path) -> None:
    import tomllib
    from types import SimpleNamespace

    import numpy as np

    from edge.app.cli import _rectifier
    from edge.app.config import parse_config
    from edge.app.config_edit import set_values

    text = (Path(__file__).resolve().parents[2] / "deploy" / "config.example.toml").read_text()
    config = parse_config(tomllib.loads(text), "example", env={})
    assert _rectifier(config) is None  # no calibration: captures are in the bed's frame
    text = set_values(text, ("camera", "calibration"), {
        "gantry_mm": [[150.0, 0.0], [1650.0, 0.0], [150.0, 1500.0]],
        "overhead_px": [[10.0, 20.0], [1760.0, 20.0], [10.0, 1770.0]]})
    warp = _rectifier(parse_config(tomllib.loads(text), "example", env={}))
    assert warp is not None
    bed = SimpleNamespace(width_cm=150.0, height_cm=150.0)
    image = np.full((1800, 1800, 3), 128, np.uint8)
    drawn = warp(image, SimpleNamespace(placement=SimpleNamespace(bed=bed)))
    assert drawn.shape[:2] == (round(150 * 11.6), round(150 * 11.6))
