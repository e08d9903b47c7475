"""Real photos with corrected masks become training tiles of the twin samples' size."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.sim import GardenAppearance, render_overhead
from edge.errors import UserError
from edge.garden.sim import GardenSimulator
from edge.garden.state import load_placement
from edge.garden.types import load_parameter_set
from edge.perception.cli import colour_mask
from tools.photo_dataset import HALF_BED_CM, main, tile_origins
from tools.seg.data import Sample, load_samples, sample_garden_seeds


@pytest.fixture(scope="module")
def photo(tmp_path_factory) -> Path:
    """A 'photo' of a bed half (a render saved as JPEG, as a camera gives it) and its mask."""
    folder = tmp_path_factory.mktemp("photos")
    sim = GardenSimulator(load_placement("paper-20"), load_parameter_set("calibrated"), 4)
    sim.run(30)
    frame = render_overhead(sim.state(), GardenAppearance(4), px_per_cm=6.0)
    cv2.imwrite(str(folder / "day30.jpg"), frame.image_bgr)
    cv2.imwrite(str(folder / "day30_mask.png"), colour_mask(frame.labels))
    np.save(folder / "labels.npy", frame.labels)
    return folder


def write_manifest(folder: Path, **entry) -> Path:
    doc = {"photos": [{"image": "day30.jpg", "mask": "day30_mask.png", "px_per_cm": 6.0,
                       "day": 30, "garden": "bed-a", **entry}]}
    path = folder / "manifest.json"
    path.write_text(json.dumps(doc))
    return path


def test_tiles_cover_the_photo_with_the_last_flush():
    assert tile_origins(1000, 435) == [0, 435, 565]
    assert tile_origins(435, 435) == [0]
    assert tile_origins(400, 435) == []


def _tile_px() -> int:
    """A bed half at the shipped segmentation model's scale (its training samples' size)."""
    from edge.perception.segmentation import DEFAULT_MODEL, SegmentationModel

    return round(HALF_BED_CM * SegmentationModel.load(DEFAULT_MODEL).card.px_per_cm)


def test_a_photo_becomes_tiles_at_the_models_scale(photo: Path, tmp_path: Path):
    out = tmp_path / "photos.npz"
    assert main([str(write_manifest(photo)), "--out", str(out)]) == 0
    samples = load_samples(out)
    assert len(samples) == 1  # a 150 cm half is one tile at the model's scale
    s, tile = samples[0], _tile_px()
    assert s.image_rgb.shape == (tile, tile, 3) and s.labels.shape == (tile, tile)
    assert s.cycle == "photo-bed-a" and s.day == 30
    truth = cv2.resize(np.load(photo / "labels.npy"), (tile, tile),
                       interpolation=cv2.INTER_NEAREST)
    assert (s.labels == truth).mean() > 0.99  # the corrected mask's labels, at model scale
    # photos carry no twin garden seed: the held-out guard skips them, not the others
    twin = Sample(s.image_rgb, s.labels, 30, "train-1-0-s1000")
    assert sample_garden_seeds([s, twin]) == [1000]


def test_bad_manifests_and_masks_are_refused_by_name(photo: Path, tmp_path: Path):
    with pytest.raises(UserError, match="has no 'day'"):
        main([str(_without(photo, "day")), "--out", str(tmp_path / "x.npz")])
    with pytest.raises(UserError, match=f"smaller than one {_tile_px()} px tile"):
        main([str(write_manifest(photo, px_per_cm=12.0)), "--out", str(tmp_path / "x.npz")])
    bad = cv2.imread(str(photo / "day30_mask.png"))
    bad[5, 7] = (1, 2, 3)
    cv2.imwrite(str(photo / "bad_mask.png"), bad)
    with pytest.raises(UserError, match=r"mask pixel \(7, 5\) has colour"):
        main([str(write_manifest(photo, mask="bad_mask.png")), "--out", str(tmp_path / "x.npz")])


def _without(folder: Path, key: str) -> Path:
    path = write_manifest(folder)
    doc = json.loads(path.read_text())
    del doc["photos"][0][key]
    path.write_text(json.dumps(doc))
    return path
