"""Label maps for tracking: arrays of label ids with their scale, and PNG files in label colours.

A label map is a uint8 rows x cols array: 0 soil/background, else the catalog label id of the
plant type (`plant_catalog().label_id(name)`, 1..n). Pixel (row, col) is centred at
((col + 0.5) / px_per_cm_x, (row + 0.5) / px_per_cm_y) cm from the bed's origin corner.
On disk a label map is an RGB PNG in the paper's label colours (`PlantType.label_rgb`,
background 0,0,0), one file per day named `day_NNN.png`.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from edge.errors import UserError
from edge.garden.state import Bed
from edge.garden.types import plant_catalog

DAY_FILE = re.compile(r"^day_(\d+)\.png$", re.IGNORECASE)
"""File names of per-day label maps: day_030.png is day 30."""


@dataclass(frozen=True, eq=False)
class LabelFrame:
    """One day's label map and its scale: labels uint8 rows x cols, px/cm along x and y."""

    labels: np.ndarray
    px_per_cm_x: float
    px_per_cm_y: float
    day: int

    def __post_init__(self) -> None:
        if self.labels.ndim != 2 or self.labels.size == 0:
            raise ValueError(f"a label map must be a non-empty 2-D array, got {self.labels.shape}")
        if self.labels.dtype != np.uint8:
            object.__setattr__(self, "labels", self.labels.astype(np.uint8))
        for name in ("px_per_cm_x", "px_per_cm_y"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")

    @classmethod
    def for_bed(cls, labels: np.ndarray, bed: Bed, day: int) -> LabelFrame:
        """A frame whose image spans the bed: the scale is image size over bed size."""
        rows, cols = labels.shape[:2]
        return cls(labels, cols / bed.width_cm, rows / bed.height_cm, day)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.labels.shape[0]), int(self.labels.shape[1]))

    @property
    def pixel_area_cm2(self) -> float:
        """Area of one pixel in cm^2."""
        return 1.0 / (self.px_per_cm_x * self.px_per_cm_y)


def label_palette_rgb() -> np.ndarray:
    """(n types + 1) x 3 uint8 RGB colours, row = label id (row 0 the background)."""
    cat = plant_catalog()
    return np.array([cat.background_rgb, *(t.label_rgb for t in cat.types)], dtype=np.uint8)


def ids_to_rgb(labels: np.ndarray) -> np.ndarray:
    """Label ids to the paper's RGB colours (rows x cols x 3 uint8); ValueError for unknown ids."""
    palette = label_palette_rgb()
    if labels.size and int(labels.max()) >= len(palette):
        raise ValueError(f"label id {int(labels.max())} is not in the catalog"
                         f" (0..{len(palette) - 1})")
    return palette[labels]


@functools.cache
def _colour_tables() -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Per channel, a 256-entry uint16 table giving each palette value of that channel a
    code (0: no palette colour has it), shifted into its own bits; and the label id of each
    combined code (255: no palette colour)."""
    palette = label_palette_rgb()
    tables, shift = [], 0
    for ch in range(3):
        values = sorted({int(v) for v in palette[:, ch]})
        table = np.zeros(256, np.uint16)
        table[values] = (np.arange(len(values), dtype=np.uint16) + 1) << shift
        tables.append(table)
        shift += max(1, len(values)).bit_length()
    if shift > 16:
        raise ValueError(f"the label palette needs {shift} code bits, more than 16")
    ids = np.full(1 << shift, 255, np.uint8)
    # the lowest id wins where two labels share a colour, as ids_to_rgb would write it
    for label_id in range(len(palette) - 1, -1, -1):
        r, g, b = (int(v) for v in palette[label_id])
        ids[tables[0][r] | tables[1][g] | tables[2][b]] = label_id
    return tuple(tables), ids


def rgb_to_ids(rgb: np.ndarray) -> np.ndarray:
    """RGB label colours (rows x cols x 3 uint8) to label ids; ValueError naming a foreign
    colour."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"an RGB label image must be rows x cols x 3, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"label colours are uint8, got dtype {rgb.dtype}")
    tables, code_ids = _colour_tables()
    channels = cv2.split(np.ascontiguousarray(rgb))
    code = cv2.LUT(channels[0], tables[0])
    cv2.bitwise_or(code, cv2.LUT(channels[1], tables[1]), dst=code)
    cv2.bitwise_or(code, cv2.LUT(channels[2], tables[2]), dst=code)
    ids = np.take(code_ids, code)
    if (ids == 255).any():
        bad = np.argwhere(ids == 255)
        r, c = bad[0]
        raise ValueError(f"{len(bad)} pixels have colours that are no label colour,"
                         f" e.g. RGB {tuple(int(v) for v in rgb[r, c])} at row {r}, col {c}")
    return ids


def write_label_png(path: str | Path, labels: np.ndarray) -> None:
    """Write a label map as an RGB PNG in label colours."""
    bgr = cv2.cvtColor(ids_to_rgb(labels), cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), bgr):
        raise OSError(f"could not write {path}")


def read_label_png(path: str | Path) -> np.ndarray:
    """A label map from an RGB PNG in label colours; UserError naming the file if unusable."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"label image {path} does not exist")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError(f"label image {path} cannot be read (corrupt or not an image)")
    try:
        return rgb_to_ids(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    except ValueError as exc:
        raise UserError(f"label image {path}: {exc}") from None


def day_files(folder: str | Path) -> list[tuple[int, Path]]:
    """(day, path) of every day_NNN.png in a folder, by day; UserError if there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"label folder {folder} does not exist")
    found: dict[int, Path] = {}
    for p in sorted(folder.iterdir()):
        m = DAY_FILE.match(p.name)
        if m:
            day = int(m.group(1))
            if day in found:
                raise UserError(f"label folder {folder}: two files for day {day}:"
                                f" {found[day].name} and {p.name}")
            found[day] = p
    if not found:
        raise UserError(f"label folder {folder} has no label images named day_NNN.png")
    return sorted(found.items())
