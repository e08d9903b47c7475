"""Pixel windows around disks: distances in cm from a centre, for any (anisotropic) scale.

All work is done on the bounding box of one disk at a time with numpy broadcasting, so the
cost is the disk's area in pixels, never a Python loop over pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.garden.state import Disk
from edge.tracking.labels import LabelFrame


@dataclass(frozen=True, eq=False)
class Window:
    """The pixels of a frame around a centre: the slices, the labels there, each pixel's
    distance (cm, float32) from the centre and its x and y (cm, broadcastable)."""

    rows: slice
    cols: slice
    labels: np.ndarray
    dist_cm: np.ndarray
    x_cm: np.ndarray
    y_cm: np.ndarray

    @property
    def empty(self) -> bool:
        return self.labels.size == 0


def window(frame: LabelFrame, center_cm: tuple[float, float], radius_cm: float) -> Window:
    """The pixels whose centres may lie within `radius_cm` of `center_cm` (cm)."""
    sx, sy = frame.px_per_cm_x, frame.px_per_cm_y
    n_rows, n_cols = frame.shape
    cx, cy = center_cm
    r = max(0.0, radius_cm)
    c0 = max(0, math.floor((cx - r) * sx - 0.5))
    c1 = min(n_cols, math.ceil((cx + r) * sx + 0.5))
    r0 = max(0, math.floor((cy - r) * sy - 0.5))
    r1 = min(n_rows, math.ceil((cy + r) * sy + 0.5))
    c1, r1 = max(c0, c1), max(r0, r1)
    x = ((np.arange(c0, c1, dtype=np.float32) + 0.5) / np.float32(sx))[None, :]
    y = ((np.arange(r0, r1, dtype=np.float32) + 0.5) / np.float32(sy))[:, None]
    dx, dy = x - np.float32(cx), y - np.float32(cy)
    dist = np.sqrt(dx * dx + dy * dy)
    return Window(slice(r0, r1), slice(c0, c1), frame.labels[r0:r1, c0:c1], dist, x, y)


def disk_union_mask(frame: LabelFrame, disks: list[Disk]) -> np.ndarray:
    """bool rows x cols: pixels whose centres lie inside at least one of the disks."""
    mask = np.zeros(frame.shape, dtype=bool)
    for d in disks:
        if d.radius_cm <= 0:
            continue
        w = window(frame, d.center_cm, d.radius_cm)
        if not w.empty:
            mask[w.rows, w.cols] |= w.dist_cm <= np.float32(d.radius_cm)
    return mask


def circle_intersection_area(a: Disk, b: Disk) -> float:
    """Area (cm^2) of the intersection of two disks, exactly (the lens formula)."""
    r1, r2 = a.radius_cm, b.radius_cm
    if r1 <= 0 or r2 <= 0:
        return 0.0
    d = math.dist(a.center_cm, b.center_cm)
    if d >= r1 + r2:
        return 0.0
    if d <= abs(r1 - r2):
        return math.pi * min(r1, r2) ** 2
    a1 = r1 * r1 * math.acos(max(-1.0, min(1.0, (d * d + r1 * r1 - r2 * r2) / (2 * d * r1))))
    a2 = r2 * r2 * math.acos(max(-1.0, min(1.0, (d * d + r2 * r2 - r1 * r1) / (2 * d * r2))))
    tri = 0.5 * math.sqrt(max(0.0, (-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)))
    return a1 + a2 - tri


def circle_iou(a: Disk, b: Disk) -> float:
    """Intersection over union of two disks (0..1); NaN when both have radius 0."""
    inter = circle_intersection_area(a, b)
    union = a.area_cm2 + b.area_cm2 - inter
    if union <= 0:
        return math.nan
    return inter / union
