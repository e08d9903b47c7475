"""Prune points: crops, baseline candidates, heatmap extraction, selection, the ONNX model."""

import math

import cv2
import numpy as np
import pytest

from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage
from edge.perception.prunepoints import (
    DEFAULT_PRUNEPOINT_MODEL,
    PrunePointModel,
    baseline_candidates,
    extract_points,
    plant_crop,
    radius_trend_cm_per_day,
    select_prune_point,
)


def _blob_heatmap(points, size=64, sigma=2.0, amp=(1.0,)):
    yy, xx = np.mgrid[0:size, 0:size]
    h = np.zeros((size, size), np.float32)
    for (x, y), a in zip(points, amp * len(points), strict=False):
        h += a * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))
    return h


def test_extraction_recovers_strong_and_weak_peaks():
    pts = [(10, 10), (40, 12), (30, 45), (52, 52), (12, 50)]
    # three certain leaves, two weak ones below the first round's threshold (0.3)
    h = sum(_blob_heatmap([p], amp=(a,)) for p, a in zip(pts, (1, 1, 1, 0.28, 0.28),
                                                          strict=True))
    once = extract_points(h, np.ones((64, 64), bool), peak_mass=2 * math.pi * 4, max_rounds=1,
                          suppress_px=6)
    assert len(once) == 3
    assert len(extract_points(h, np.ones((64, 64), bool), peak_mass=2 * math.pi * 4,
                              suppress_px=6)) == 3  # the weak ones peak under 0.3 of the first
    found = extract_points(h, np.ones((64, 64), bool), peak_mass=2 * math.pi * 4, suppress_px=6,
                           min_peak=0.1)
    assert len(found) == 4  # the mass says 3.56 leaves: four
    for f in found:
        assert min(math.dist(p, f) for p in pts) < 1.0


def test_extraction_separates_touching_leaves_of_one_cluster():
    # three leaves 7 px apart, drawn as the training heatmaps are (the maximum of their
    # Gaussians): one connected region above the threshold, three peaks
    pts = [(20, 30), (27, 30), (23.5, 36.1)]
    h = np.maximum.reduce([_blob_heatmap([p], sigma=2.5) for p in pts])
    norm = h / h.max()
    count, _ = cv2.connectedComponents((norm > 0.3).astype(np.uint8))
    assert count == 2  # the background and one cluster
    found = extract_points(h, np.ones((64, 64), bool), peak_mass=2 * math.pi * 2.5**2,
                           suppress_px=4)
    assert len(found) == 3
    for p in pts:
        assert min(math.dist(p, f) for f in found) < 0.6


def test_extraction_drops_points_off_the_mask():
    h = _blob_heatmap([(10, 10), (50, 50)])
    mask = np.zeros((64, 64), bool)
    mask[:32, :32] = True
    found = extract_points(h, mask, peak_mass=2 * math.pi * 4, suppress_px=6)
    assert len(found) == 1 and math.dist(found[0], (10, 10)) < 1.0


def test_crop_geometry_and_baseline():
    img = np.zeros((200, 200, 3), np.uint8)
    labels = np.zeros((100, 100), np.uint8)  # at half the image's scale
    yy, xx = np.mgrid[0:100, 0:100]
    labels[np.hypot(xx - 50, yy - 50) <= 20] = 3  # a plant of radius 10 cm at 2 px/cm
    disk = Disk((25.0, 25.0), 10.0)
    crop = plant_crop(img, labels, (4.0, 4.0), disk, 3, 60)
    assert crop.cm_per_px == pytest.approx(0.5)
    assert crop.px_to_cm(*crop.cm_to_px(20, 30)) == pytest.approx((20, 30))
    assert 0.3 < crop.mask.mean() < 0.4  # the disk's share of the 3r x 3r crop: pi / 9
    cands = baseline_candidates(crop, disk.center_cm)
    assert len(cands) == 8
    for c in cands:  # halfway to the edge
        assert math.dist(c, disk.center_cm) == pytest.approx(5.0, abs=0.6)


def _history(shrinking_id: str | None):
    plants = (Plant("a", "kale", (50, 50)), Plant("b", "sorrel", (80, 50)),
              Plant("c", "cilantro", (50, 20)))
    states = []
    for day in range(30, 36):
        radius = {"a": 20.0, "b": 8.0, "c": 8.0}
        if shrinking_id:
            radius[shrinking_id] -= 0.5 * (day - 30)
        states.append(GardenState(day, Placement(Bed(), plants),
                                  {p.id: Disk(p.seed_cm, radius[p.id]) for p in plants},
                                  {p.id: Stage.GROWTH for p in plants}))
    return states


def test_selection_prefers_the_fastest_shrinking_neighbour():
    cands = [(60.0, 50.0), (50.0, 40.0), (40.0, 50.0), (50.0, 69.0)]
    h = _history("b")
    assert radius_trend_cm_per_day(h, "b") == pytest.approx(-0.5)
    choice = select_prune_point("a", cands, h)
    assert choice.point_cm == (60.0, 50.0) and "b" in choice.reason
    choice = select_prune_point("a", cands, _history("c"))
    assert choice.point_cm == (50.0, 40.0)
    # (50, 69) lies within 3 cm of the disk's edge: never chosen
    choice = select_prune_point("a", [(50.0, 69.0), (44.0, 50.0)], _history(None),
                                on_leaf=[True, True])
    assert choice.point_cm == (44.0, 50.0) and "nearest the centre" in choice.reason
    assert select_prune_point("a", [(50.0, 69.5)], _history(None)) is None


def test_selection_keeps_away_from_the_bed_edge_while_it_can():
    # a plant at the bed's edge: the point nearest its centre lies 4 cm from the edge
    plants = (Plant("t", "turnip", (76.0, 20.0)),)
    state = GardenState(40, Placement(Bed(), plants), {"t": Disk((76.0, 20.0), 40.0)},
                        {"t": Stage.GROWTH})
    near_edge, inside = (76.0, 4.0), (90.0, 35.0)
    choice = select_prune_point("t", [near_edge, inside], [state])
    assert choice.point_cm == inside  # farther from the centre, but the camera can see it
    only = select_prune_point("t", [near_edge], [state])
    assert only.point_cm == near_edge  # no other: the edge point rather than no cut
    assert select_prune_point("t", [near_edge, inside], [state],
                              bed_margin_cm=0.0).point_cm == near_edge


def test_learned_model_loads_and_finds_points():
    model = PrunePointModel.load(DEFAULT_PRUNEPOINT_MODEL)
    from tools.pp.data import source_samples

    sample = source_samples(1, model.card.crop_px, np.random.default_rng(3))[0]
    pts = model.candidates(sample.crop)
    assert pts, "no leaf centre found on a lone plant"
    truth = [sample.crop.px_to_cm(c, r) for c, r in sample.leaf_px]
    hits = sum(any(math.dist(t, p) < 2.5 for t in truth) for p in pts)
    assert hits >= len(pts) / 2
