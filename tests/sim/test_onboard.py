"""The on-board camera: views consistent with the overhead image, as the servoing needs."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drivers.sim import GardenAppearance, OnboardCamera, render_onboard, render_overhead
from edge.garden.state import Bed
from tests.sim.scenes import make_state

PX = 4.0


@pytest.fixture(scope="module")
def low_garden():
    """Plants a few cm tall (little parallax from 70 cm), spread over a bed half."""
    plants = [("k", "kale", (40.0, 40.0), 18.0, 2.0),
              ("l", "green_lettuce", (75.0, 35.0), 10.0, 1.5),
              ("c", "cilantro", (60.0, 75.0), 12.0, 1.8),
              ("b", "borage", (100.0, 70.0), 16.0, 2.5),
              ("r", "radicchio", (35.0, 90.0), 11.0, 1.2),
              ("s", "sorrel", (95.0, 105.0), 7.0, 1.0)]
    state = make_state(plants, bed=Bed(140.0, 130.0))
    return render_overhead(state, GardenAppearance(5), px_per_cm=PX)


def match(overhead: np.ndarray, template: np.ndarray) -> tuple[float, tuple[int, int]]:
    res = cv2.matchTemplate(overhead, template, cv2.TM_CCOEFF_NORMED)
    _, best, _, loc = cv2.minMaxLoc(res)
    return best, loc


def expected_top_left(frame, x_cm: float, y_cm: float, tpl: np.ndarray) -> tuple[float, float]:
    col, row = frame.cm_to_px(x_cm, y_cm)
    return col - (tpl.shape[1] - 1) / 2, row - (tpl.shape[0] - 1) / 2


def test_camera_model_checks_its_values():
    cam = OnboardCamera(fov_deg=60.0, resolution=(200, 100), height_cm=50.0)
    assert cam.focal_px == pytest.approx(100 / math.tan(math.radians(30)))
    assert cam.footprint_cm() == pytest.approx((2 * 50 * math.tan(math.radians(30)),
                                                50 * math.tan(math.radians(30))))
    assert cam.cm_per_px_at(20.0) == pytest.approx(cam.cm_per_px_at(0.0) * 30 / 50)
    for bad in ({"fov_deg": 0.0}, {"resolution": (4, 100)}, {"height_cm": -1.0},
                {"rotation_deg": math.nan}):
        with pytest.raises(ValueError):
            OnboardCamera(**bad)


@pytest.mark.parametrize("parallax", [False, True])
@pytest.mark.parametrize("where_cm", [(60.0, 60.0), (85.0, 70.0)])
def test_an_onboard_view_matches_the_overhead_crop_at_its_place(low_garden, parallax, where_cm):
    cam = OnboardCamera(fov_deg=60.0, resolution=(160, 120), height_cm=70.0)
    view = render_onboard(low_garden, cam, *where_cm, parallax=parallax)
    assert view.image_bgr.shape == (120, 160, 3) and view.center_cm == where_cm
    s = view.overhead_scale(PX, z_cm=1.5 if parallax else 0.0)
    tpl = cv2.resize(view.image_bgr, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    score, loc = match(low_garden.image_bgr, tpl)
    ex, ey = expected_top_left(low_garden, *where_cm, tpl)
    assert score > 0.85
    assert abs(loc[0] - ex) <= 2 and abs(loc[1] - ey) <= 2


@pytest.mark.parametrize("rotation_deg", [30.0, -75.0])
def test_a_rotated_view_turned_back_matches_too(low_garden, rotation_deg):
    cam = OnboardCamera(fov_deg=60.0, resolution=(160, 120), height_cm=70.0,
                        rotation_deg=rotation_deg)
    view = render_onboard(low_garden, cam, 70.0, 65.0, parallax=False)
    straight = render_onboard(low_garden, OnboardCamera(60.0, (160, 120), 70.0), 70.0, 65.0,
                              parallax=False)
    assert np.abs(view.image_bgr.astype(int) - straight.image_bgr).mean() > 10
    centre = view.aligned_image()[30:90, 50:110]  # inside the rotated image for any angle
    s = view.overhead_scale(PX)
    tpl = cv2.resize(centre, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    score, loc = match(low_garden.image_bgr, tpl)
    ex, ey = expected_top_left(low_garden, 70.0, 65.0, tpl)
    assert score > 0.85 and abs(loc[0] - ex) <= 2 and abs(loc[1] - ey) <= 2


def test_multi_scale_search_finds_the_height_of_the_camera(low_garden):
    """The servoing's search: the best template scale says how far the camera is."""
    for height_cm in (45.0, 90.0):
        cam = OnboardCamera(fov_deg=60.0, resolution=(160, 120), height_cm=height_cm)
        view = render_onboard(low_garden, cam, 70.0, 65.0, parallax=False)
        true_scale = view.overhead_scale(PX)
        scores = {}
        for k in np.linspace(0.7, 1.3, 13):
            tpl = cv2.resize(view.image_bgr, None, fx=true_scale * k, fy=true_scale * k,
                             interpolation=cv2.INTER_AREA)
            scores[k] = match(low_garden.image_bgr, tpl)[0]
        best = max(scores, key=scores.get)
        assert abs(best - 1.0) < 0.06, (height_cm, scores)


def test_a_tall_plant_looks_bigger_by_its_nearness():
    r_cm, h_cm = 15.0, 30.0
    state = make_state([("k", "kale", (50.0, 50.0), r_cm, h_cm)], bed=Bed(100.0, 100.0))
    frame = render_overhead(state, GardenAppearance(0), px_per_cm=PX)
    cam = OnboardCamera(fov_deg=70.0, resolution=(200, 200), height_cm=70.0)
    rows, cols = np.indices((200, 200))
    radii = {}
    for parallax in (False, True):
        view = render_onboard(frame, cam, 50.0, 50.0, parallax=parallax)
        mask = view.instances == 1
        radii[parallax] = np.hypot(cols[mask] + 0.5 - 100, rows[mask] + 0.5 - 100).max()
        assert np.array_equal(view.labels > 0, mask)
    assert radii[False] == pytest.approx(r_cm / cam.cm_per_px_at(0.0), rel=0.05)
    assert radii[True] == pytest.approx(r_cm / cam.cm_per_px_at(h_cm), rel=0.05)
    assert radii[True] / radii[False] == pytest.approx(70.0 / 40.0, rel=0.07)


def test_pixels_and_bed_points_map_both_ways(low_garden):
    cam = OnboardCamera(fov_deg=60.0, resolution=(160, 120), height_cm=70.0, rotation_deg=40.0)
    view = render_onboard(low_garden, cam, 70.0, 65.0, parallax=False)
    assert view.pixel_to_bed_cm(79.5, 59.5) == pytest.approx((70.0, 65.0))
    for z_cm in (0.0, 12.0):
        u, v = view.bed_cm_to_pixel(60.0, 58.0, z_cm)
        assert view.pixel_to_bed_cm(u, v, z_cm) == pytest.approx((60.0, 58.0))
    # the ground truth under a few pixels is the overhead ground truth at their bed points
    for u, v in ((10, 10), (80, 60), (150, 100), (40, 90)):
        x_cm, y_cm = view.pixel_to_bed_cm(u, v)
        col, row = math.floor(x_cm * PX), math.floor(y_cm * PX)
        window = low_garden.instances[row - 1 : row + 2, col - 1 : col + 2]
        assert view.instances[v, u] in window
