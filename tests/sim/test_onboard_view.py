"""The on-board camera rendered from its own pose: the same scene as the overhead camera's,
geometrically, but drawn anew, under its own light, with its own noise and pose error."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.sim import (
    DayLighting,
    GardenAppearance,
    OnboardCamera,
    render_onboard,
    render_overhead,
)
from drivers.sim.onboard import CaptureConditions, leaf_height_cm, render_onboard_view
from tests.sim.scenes import make_state

PX = 6.0
CAM = OnboardCamera(fov_deg=60.0, resolution=(160, 120), height_cm=70.0)


@pytest.fixture(scope="module")
def garden():
    plants = [("k", "kale", (45.0, 45.0), 16.0, 8.0),
              ("l", "green_lettuce", (80.0, 40.0), 10.0, 4.0),
              ("c", "cilantro", (60.0, 80.0), 12.0, 6.0),
              ("b", "borage", (100.0, 75.0), 15.0, 12.0)]
    return make_state(plants), GardenAppearance(5)


def view(garden, x, y, conditions=None, camera=CAM):
    state, appearance = garden
    return render_onboard_view(state, appearance, camera, x, y,
                               conditions=conditions or CaptureConditions.ideal(state.day),
                               soil_px_per_cm=PX)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(((a > 0) & (b > 0)).sum() / max(1, ((a > 0) | (b > 0)).sum()))


def test_bare_soil_is_the_overhead_cameras_soil_in_the_same_place(garden):
    state, appearance = garden
    bare = dataclasses.replace(state, disks={k: dataclasses.replace(d, radius_cm=0.0)
                                             for k, d in state.disks.items()})
    overhead = render_overhead(bare, appearance, px_per_cm=PX, lighting=DayLighting.neutral())
    warped = render_onboard(overhead, CAM, 70.0, 60.0, parallax=False).image_bgr
    drawn = view((bare, appearance), 70.0, 60.0).image_bgr
    assert np.abs(drawn.astype(int) - warped.astype(int)).mean() < 2.0


def test_the_same_scene_as_the_overhead_frame_but_not_a_warp_of_it(garden):
    state, appearance = garden
    overhead = render_overhead(state, appearance, px_per_cm=PX)
    warped = render_onboard(overhead, CAM, 60.0, 55.0)
    drawn = view(garden, 60.0, 55.0, CaptureConditions.draw(1, state.day))
    assert iou(drawn.labels, warped.labels) > 0.8  # the same plants in the same places
    diff = np.abs(drawn.image_bgr.astype(int) - warped.image_bgr.astype(int)).mean()
    assert diff > 8.0  # but other light, texture, noise and heights


def test_the_pose_error_moves_the_camera_and_the_frame_says_where_it_truly_is(garden):
    off = CaptureConditions(DayLighting.neutral(30), pose_error_cm=(2.0, -1.0))
    moved = view(garden, 60.0, 55.0, off)
    there = view(garden, 62.0, 54.0)
    assert moved.center_cm == pytest.approx((62.0, 54.0))
    assert np.array_equal(moved.labels, there.labels)


def test_nearer_leaves_look_bigger(garden):
    """A plant's pixels grow as (H - z)^-2 when the camera comes down."""
    high = view(garden, 100.0, 75.0, camera=dataclasses.replace(CAM, height_cm=90.0))
    low = view(garden, 100.0, 75.0, camera=dataclasses.replace(CAM, height_cm=60.0))
    i = 4  # borage, instance 4, 12 cm tall
    ratio = (low.instances == i).sum() / (high.instances == i).sum()
    z = 12.0 * (1 - 0.5 * 0.35)  # about the mean height of its leaves
    assert ratio == pytest.approx(((90 - z) / (60 - z)) ** 2, rel=0.15)


def test_a_leaf_lies_lower_towards_the_rim():
    assert leaf_height_cm(10.0, 0.0, 8.0) == 10.0
    assert leaf_height_cm(10.0, 8.0, 8.0) == pytest.approx(6.5)
    assert leaf_height_cm(10.0, 20.0, 8.0) == pytest.approx(6.5)
    assert leaf_height_cm(10.0, 3.0, 0.0) == 10.0


def test_captures_are_reproducible_and_differ_from_each_other(garden):
    a = view(garden, 60.0, 55.0, CaptureConditions.draw(3, 30, 0))
    b = view(garden, 60.0, 55.0, CaptureConditions.draw(3, 30, 0))
    c = view(garden, 60.0, 55.0, CaptureConditions.draw(3, 30, 1))
    assert np.array_equal(a.image_bgr, b.image_bgr)
    assert not np.array_equal(a.image_bgr, c.image_bgr)
    assert CaptureConditions.draw(3, 30, 0).lighting != DayLighting.for_day(3, 30)
