"""Warping a camera's overhead image into the bed half's frame with the stored calibration."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.sim import GardenAppearance, render_overhead
from edge.garden.sim import GardenSimulator
from edge.garden.state import load_placement
from edge.garden.types import load_parameter_set
from edge.perception.rectify import bed_to_image, rectify
from edge.perception.servo import OverheadCalibration

ORIGIN_MM = (150.0, 0.0)  # the left half
PX_PER_CM = 4.0


def test_a_tilted_camera_view_comes_back_to_the_bed_frame() -> None:
    sim = GardenSimulator(load_placement("paper-20"), load_parameter_set("calibrated"), 0)
    sim.run(35)
    bed = render_overhead(sim.state(), GardenAppearance(0), px_per_cm=PX_PER_CM).image_bgr
    # a camera turned by 3 degrees, 0.5 px per mm, looking at the bed from an offset
    angle = np.radians(3.0)
    linear = 0.5 * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    camera = OverheadCalibration(((linear[0, 0], linear[0, 1], -40.0),
                                  (linear[1, 0], linear[1, 1], 60.0)))
    shot = cv2.warpAffine(bed, bed_to_image(camera, ORIGIN_MM, PX_PER_CM), (900, 900),
                          flags=cv2.INTER_LINEAR)
    # the installer's marks: four gantry positions and where they show in the image
    marks_mm = [(200.0, 50.0), (1500.0, 80.0), (250.0, 1400.0), (1550.0, 1450.0)]
    marks_px = [camera.to_px(*m) for m in marks_mm]
    fitted = OverheadCalibration.fit(marks_mm, marks_px)
    back = rectify(shot, fitted, ORIGIN_MM, (150.0, 150.0), PX_PER_CM)
    assert back.shape == bed.shape
    inner = (slice(20, -20), slice(20, -20))
    diff = np.abs(back[inner].astype(int) - bed[inner].astype(int)).mean()
    assert diff < 12.0  # two bilinear resamplings of a textured image


def test_bad_input_is_refused() -> None:
    cal = OverheadCalibration(((0.5, 0.0, 0.0), (0.0, 0.5, 0.0)))
    with pytest.raises(ValueError, match="8-bit colour"):
        rectify(np.zeros((10, 10), np.uint8), cal, ORIGIN_MM, (150.0, 150.0), 4.0)
    with pytest.raises(ValueError, match="px_per_cm"):
        bed_to_image(cal, ORIGIN_MM, 0.0)
