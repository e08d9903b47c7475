"""Label colours <-> ids, label PNGs on disk and their errors."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from edge.errors import UserError
from edge.garden.state import Bed
from edge.garden.types import plant_catalog
from edge.tracking.labels import (
    LabelFrame,
    day_files,
    ids_to_rgb,
    read_label_png,
    rgb_to_ids,
    write_label_png,
)


def test_colours_are_the_catalog_colours_and_round_trip():
    cat = plant_catalog()
    ids = np.arange(len(cat.types) + 1, dtype=np.uint8).reshape(1, -1)
    rgb = ids_to_rgb(ids)
    assert tuple(rgb[0, 0]) == cat.background_rgb
    assert tuple(rgb[0, cat.label_id("kale")]) == cat.get("kale").label_rgb
    assert np.array_equal(rgb_to_ids(rgb), ids)


def test_unknown_colour_and_id_are_refused():
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[1, 2] = (1, 2, 3)
    with pytest.raises(ValueError, match=r"RGB \(1, 2, 3\) at row 1, col 2"):
        rgb_to_ids(rgb)
    with pytest.raises(ValueError, match="not in the catalog"):
        ids_to_rgb(np.full((1, 1), 99, np.uint8))
    # every channel a palette value, the triple none: kale's red with another type's green
    palette = ids_to_rgb(np.arange(len(plant_catalog().types) + 1, dtype=np.uint8)[None])[0]
    mixed = (palette[1][0], palette[2][1], palette[0][2])
    assert not any(tuple(c) == mixed for c in palette)
    rgb[1, 2] = mixed
    with pytest.raises(ValueError, match="1 pixels have colours that are no label colour"):
        rgb_to_ids(rgb)
    with pytest.raises(ValueError, match="uint8"):
        rgb_to_ids(rgb.astype(np.int32))


def test_a_random_label_image_round_trips_exactly():
    ids = np.random.default_rng(5).integers(0, len(plant_catalog().types) + 1, (64, 96))
    ids = ids.astype(np.uint8)
    assert np.array_equal(rgb_to_ids(ids_to_rgb(ids)), ids)


def test_png_round_trip(tmp_path: Path):
    labels = np.random.default_rng(0).integers(0, 11, (17, 23)).astype(np.uint8)
    write_label_png(tmp_path / "day_007.png", labels)
    assert np.array_equal(read_label_png(tmp_path / "day_007.png"), labels)


def test_missing_and_corrupt_files_name_the_file(tmp_path: Path):
    with pytest.raises(UserError, match=r"day_001\.png does not exist"):
        read_label_png(tmp_path / "day_001.png")
    bad = tmp_path / "day_002.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(UserError, match=r"day_002.png cannot be read"):
        read_label_png(bad)
    odd = tmp_path / "day_003.png"
    cv2.imwrite(str(odd), np.full((4, 4, 3), 7, np.uint8))
    with pytest.raises(UserError, match=r"day_003.png: .*no label colour"):
        read_label_png(odd)


def test_day_files_sorted_by_day(tmp_path: Path):
    for name in ("day_010.png", "day_2.png", "notes.txt", "day_001.png"):
        (tmp_path / name).write_bytes(b"")
    assert [d for d, _ in day_files(tmp_path)] == [1, 2, 10]
    (tmp_path / "day_02.png").write_bytes(b"")
    with pytest.raises(UserError, match="two files for day 2"):
        day_files(tmp_path)
    with pytest.raises(UserError, match="does not exist"):
        day_files(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UserError, match="no label images"):
        day_files(empty)


def test_frame_scale_from_bed():
    f = LabelFrame.for_bed(np.zeros((30, 120), np.uint8), Bed(60.0, 20.0), 5)
    assert (f.px_per_cm_x, f.px_per_cm_y) == (2.0, 1.5)
    assert f.pixel_area_cm2 == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="px_per_cm_x must be > 0"):
        LabelFrame(np.zeros((2, 2), np.uint8), 0.0, 1.0, 1)
