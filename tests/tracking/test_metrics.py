"""ACU, PPI and circle IoU on cases with known answers."""

import math

import numpy as np
import pytest

from edge.garden.state import Disk
from edge.tracking.geometry import circle_intersection_area, circle_iou, disk_union_mask
from edge.tracking.metrics import acu_ppi, score_day
from tests.tracking.conftest import disk_frame, two_plant_state


def test_circle_iou_known_cases():
    a = Disk((0.0, 0.0), 2.0)
    assert circle_iou(a, a) == pytest.approx(1.0)
    assert circle_iou(a, Disk((5.0, 0.0), 2.0)) == 0.0
    assert circle_iou(a, Disk((0.5, 0.0), 1.0)) == pytest.approx(0.25)
    assert math.isnan(circle_iou(Disk((0, 0), 0.0), Disk((1, 1), 0.0)))
    assert circle_iou(a, Disk((1, 1), 0.0)) == 0.0


def test_lens_area_matches_a_fine_raster():
    a, b = Disk((0.0, 0.0), 3.0), Disk((2.5, 1.0), 2.0)
    xs = np.linspace(-4, 6, 2001)
    xx, yy = np.meshgrid(xs, xs)
    cell = (xs[1] - xs[0]) ** 2
    inside = ((xx**2 + yy**2) <= 9) & (((xx - 2.5) ** 2 + (yy - 1) ** 2) <= 4)
    assert circle_intersection_area(a, b) == pytest.approx(inside.sum() * cell, rel=5e-3)


def test_union_mask_area_is_the_disk_area():
    state = two_plant_state(5, (10.0, 6.0))
    frame = disk_frame(state, 4.0)
    mask = disk_union_mask(frame, [state.disks["a"]])
    assert mask.sum() / 16.0 == pytest.approx(math.pi * 100, rel=0.01)


def test_acu_ppi_exact_disks_and_too_large_disks():
    state = two_plant_state(5, (10.0, 6.0), centers_cm=((20.0, 20.0), (45.0, 20.0)))
    frame = disk_frame(state, 4.0)
    exact = acu_ppi(frame, state)
    assert exact["kale"] == pytest.approx((1.0, 1.0), abs=0.01)
    assert exact["cilantro"] == pytest.approx((1.0, 1.0), abs=0.01)
    big = state.with_disks({"b": Disk((45.0, 20.0), 12.0)})
    acu, ppi = acu_ppi(frame, big)["cilantro"]
    assert ppi == pytest.approx(1.0) and acu == pytest.approx(0.25, abs=0.01)
    small = state.with_disks({"a": Disk((20.0, 20.0), 5.0)})
    acu, ppi = acu_ppi(frame, small)["kale"]
    assert acu == pytest.approx(1.0) and ppi == pytest.approx(0.25, abs=0.01)


def test_undefined_metrics_are_nan_and_scores_carry_iou():
    state = two_plant_state(5, (10.0, 0.0))
    frame = disk_frame(state, 2.0)
    acu, ppi = acu_ppi(frame, state)["cilantro"]
    assert math.isnan(acu) and math.isnan(ppi)
    ref = {"a": Disk((20.0, 20.0), 10.0), "b": Disk((45.0, 20.0), 0.0)}
    scores = score_day(frame, state, ref)
    assert scores["kale"].iou == pytest.approx(1.0) and math.isnan(scores["cilantro"].iou)
