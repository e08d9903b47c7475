"""Garden overlays: a bed-half image with plants' disks, the true disks and cut points
drawn on it (the demo's report and the overhead image entity over MQTT)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from edge.garden.state import GardenState
from edge.garden.types import plant_catalog

CUT_BGR = (0, 0, 255)


def draw_text(image: np.ndarray, text: str, at: tuple[int, int], scale: float = 0.45,
          colour: tuple[int, int, int] = (255, 255, 255)) -> None:
    """Text with a dark outline, readable on pale leaves and on dark soil."""
    cv2.putText(image, text, at, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, at, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def dashed_circle(image: np.ndarray, centre: tuple[int, int], radius: int,
                   colour: tuple[int, int, int]) -> None:
    for start in range(0, 360, 20):
        cv2.ellipse(image, centre, (radius, radius), 0, start, start + 10, colour, 1,
                    cv2.LINE_AA)


def draw_garden(image: np.ndarray, state: GardenState | None,
                truth: GardenState | None = None,
                cuts_cm: Sequence[tuple[float, float]] = ()) -> np.ndarray:
    """A copy of the bed-half image (BGR) with the true disks (dashed, white), the tracked
    disks (in the type's label colour, with the plant's name) and the cut points (red
    crosses); the image spans the state's bed."""
    image = image.copy()
    reference = state or truth
    if reference is None:
        return image
    bed = reference.placement.bed
    sx, sy = image.shape[1] / bed.width_cm, image.shape[0] / bed.height_cm

    def px(point_cm: tuple[float, float]) -> tuple[int, int]:
        return round(point_cm[0] * sx), round(point_cm[1] * sy)

    if truth is not None:
        for p in truth.plants:
            disk = truth.disks[p.id]
            if disk.radius_cm >= 0.5 and truth.stages[p.id].visible:
                dashed_circle(image, px(disk.center_cm), max(1, round(disk.radius_cm * sx)),
                               (255, 255, 255))
    catalog = plant_catalog()
    if state is not None:
        for p in state.plants:
            disk = state.disks[p.id]
            if disk.radius_cm < 0.5 or not state.stages[p.id].visible:
                continue
            r, g, b = catalog.get(p.type).label_rgb
            centre = px(disk.center_cm)
            cv2.circle(image, centre, max(1, round(disk.radius_cm * sx)), (b, g, r), 2,
                       cv2.LINE_AA)
            cv2.circle(image, centre, 3, (255, 255, 255), -1)
            draw_text(image, p.id, (centre[0] + 5, centre[1] - 5))
    for point in cuts_cm:
        x, y = px(point)
        for colour, width in (((0, 0, 0), 4), (CUT_BGR, 2)):
            cv2.line(image, (x - 7, y - 7), (x + 7, y + 7), colour, width, cv2.LINE_AA)
            cv2.line(image, (x - 7, y + 7), (x + 7, y - 7), colour, width, cv2.LINE_AA)
    return image


