"""The line charts: days on the x axis, undefined values left out, prune days marked."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from edge.garden.report import _COLOURS, Panel, plot_series


def _pixels_of(image: np.ndarray, bgr: tuple[int, int, int]) -> np.ndarray:
    return np.all(np.abs(image.astype(int) - np.array(bgr)) < 40, axis=2)


def test_undefined_days_are_left_out_not_drawn_at_zero(tmp_path: Path) -> None:
    path = tmp_path / "chart.png"
    values = [math.nan] * 10 + [0.5] * 10
    plot_series(path, [Panel("d(t)", "diversity (0-1)", {"a": values})], list(range(31, 51)),
                marks=[40], size_px=(400, 300))
    image = cv2.imread(str(path))
    line = _pixels_of(image[:250], _COLOURS[0])  # the plot area, above the legend
    columns = np.flatnonzero(line.any(axis=0))
    rows = np.flatnonzero(line.any(axis=1))
    assert columns.size and rows.size
    # drawn only from day 41 on (right half of the x axis), at 0.5, never at 0
    left, right = 70, 380
    assert columns.min() >= left + (right - left) * 9 / 19 - 3
    assert rows.max() < 200  # the 0.0 line is at the bottom of the plot (y 250)


def test_no_values_at_all_still_makes_a_chart(tmp_path: Path) -> None:
    path = tmp_path / "empty.png"
    plot_series(path, [Panel("c(t)", "coverage", {"a": [math.nan, math.nan]})], [1, 2])
    assert cv2.imread(str(path)) is not None
