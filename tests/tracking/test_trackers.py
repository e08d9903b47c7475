"""BFS, K-Means and mixed trackers on label maps whose true disks are known."""

import math

import numpy as np
import pytest

from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage
from edge.tracking import (
    HIDDEN,
    PRIOR,
    WILTING,
    BFSTracker,
    KMeansConfig,
    KMeansTracker,
    LabelFrame,
    MixedRule,
    MixedTracker,
    TrackingLimits,
    circle_iou,
    make_tracker,
    track_cycle,
    wilted_radius_cm,
)
from edge.tracking.base import Measurement, SearchBounds, own_fill
from edge.tracking.kmeans import kmeans_measure
from tests.tracking.conftest import blank_like, disk_frame, two_plant_state


@pytest.mark.parametrize("name", ["bfs", "kmeans", "mixed"])
def test_filled_disks_of_a_simulated_garden_are_recovered(name, paper20, params,
                                                          simulated_days):
    tracker = make_tracker(name, paper20, params)
    frames = [disk_frame(s, 1.5) for s in simulated_days]
    states = track_cycle(tracker, frames)
    assert [s.day for s in states] == list(range(1, 21))
    final, truth, frame = states[-1], simulated_days[-1], frames[-1]
    # plants mostly in view (at least 70 % of their true disk shows their type) are found
    shown = [p for p in truth.plants
             if own_fill(frame, truth.disks[p.id], tracker.label_ids[p.id]) >= 0.7]
    assert len(shown) >= 6  # by day 20 the calibrated garden's big plants cover some others
    ious = [circle_iou(final.garden.disks[p.id], truth.disks[p.id]) for p in shown]
    assert float(np.mean(ious)) > 0.8 and min(ious) > 0.6
    assert set(final.tracker.values()) <= {name, "bfs", "kmeans", PRIOR, WILTING, HIDDEN}
    assert all(0.0 <= c <= 1.0 for c in final.confidence.values())
    doc = final.to_dict()
    assert {"tracker", "confidence", "radius_cm"} <= set(doc["plants"]["kale_1"])


def test_a_seed_not_yet_up_stays_at_its_seed_with_radius_0(params):
    state = two_plant_state(1, (3.0, 0.0))
    tracker = BFSTracker(state.placement, params)
    out = tracker.update(disk_frame(state, 3.0))
    assert out.garden.disks["b"] == Disk((45.0, 20.0), 0.0)
    assert out.garden.stages["b"] == Stage.GERMINATION and out.tracker["b"] == PRIOR
    assert out.garden.disks["a"].radius_cm == pytest.approx(3.0, abs=0.6)
    assert out.garden.stages["a"] == Stage.GROWTH and out.tracker["a"] == "bfs"


@pytest.mark.parametrize("cls", [BFSTracker, KMeansTracker, MixedTracker])
def test_a_fully_occluded_plant_wilts_and_comes_back(cls, params):
    tracker = cls(two_plant_state(0, (0.0, 0.0)).placement, params)
    for day in range(1, 6):
        tracker.update(disk_frame(two_plant_state(day, (2.0 * day, 1.2 * day)), 3.0))
    seen = tracker.state.garden.disks["b"].radius_cm
    assert seen == pytest.approx(6.0, abs=1.0)
    hidden = two_plant_state(6, (10.0, 0.0))
    radii = []
    for day in range(6, 10):
        out = tracker.update(disk_frame(hidden.with_disks({}, day=day), 3.0))
        assert out.garden.stages["b"] == Stage.WILTING and out.tracker["b"] == WILTING
        assert out.confidence["b"] < 0.5
        radii.append(out.garden.disks["b"].radius_cm)
    expected = [wilted_radius_cm(seen, k, params) for k in range(1, 5)]
    assert radii == pytest.approx(expected)
    assert all(r > 0 for r in radii) and radii == sorted(radii, reverse=True)
    back = tracker.update(disk_frame(two_plant_state(10, (10.0, 6.0)), 3.0))
    assert back.garden.stages["b"] == Stage.GROWTH and back.tracker["b"] != WILTING


def test_wilting_model_reaches_the_final_radius_and_stays(params):
    c = params.constants
    onset = 12.0
    final = min(onset / 2, c.wilt_final_radius_cm)
    days = round(c.wilting_days[0])
    assert wilted_radius_cm(onset, days, params) == pytest.approx(final)
    assert wilted_radius_cm(onset, days + 30, params) == pytest.approx(final)
    assert wilted_radius_cm(onset, 0, params) == onset


def test_radius_clamps_hold_a_day(params):
    limits = TrackingLimits(min_shrink_ratio=0.9, max_growth_ratio=1.1)
    placement = two_plant_state(0, (0.0, 0.0)).placement
    tracker = BFSTracker(placement, params, limits)
    for day, r in enumerate((3.0, 6.0, 9.0, 10.0, 10.0), start=1):
        tracker.update(disk_frame(two_plant_state(day, (r, 5.0)), 3.0))
    r0 = tracker.state.garden.disks["a"].radius_cm
    # it follows the 10 cm disk as fast as the simulator lets kale grow
    assert 7.0 / 0.9 < r0 <= 10.6
    shrunk = tracker.update(disk_frame(two_plant_state(6, (7.0, 5.0)), 3.0))
    assert shrunk.garden.disks["a"].radius_cm == pytest.approx(0.9 * r0)
    assert shrunk.confidence["a"] <= 0.5
    r1 = shrunk.garden.disks["a"].radius_cm
    grown = tracker.update(disk_frame(two_plant_state(7, (25.0, 5.0)), 3.0))
    assert grown.garden.disks["a"].radius_cm <= 1.1 * r1 + limits.slack_cm + 1e-6


def test_centre_moves_at_most_the_step_limit(params):
    limits = TrackingLimits(max_center_step_cm=0.6, max_seed_offset_fraction=None)
    tracker = BFSTracker(two_plant_state(0, (0.0, 0.0)).placement, params, limits)
    tracker.update(disk_frame(two_plant_state(1, (8.0, 0.0)), 3.0))
    moved = two_plant_state(2, (8.0, 0.0), centers_cm=((24.0, 20.0), (45.0, 20.0)))
    out = tracker.update(disk_frame(moved, 3.0))
    step = math.dist(out.garden.disks["a"].center_cm, (20.0, 20.0))
    assert 0.3 < step <= 0.6 + 1e-6


def test_anisotropic_pixels_give_the_same_disks_in_cm(params):
    bed = Bed(60.0, 40.0)
    state = two_plant_state(3, (9.0, 5.0), bed=bed)
    iso = disk_frame(state, 4.0)
    squashed = iso.labels[::2, :]
    aniso = LabelFrame(squashed, 4.0, 2.0, 3)
    for cls in (BFSTracker, KMeansTracker):
        a = cls(state.placement, params).update(iso).garden.disks["a"]
        b = cls(state.placement, params).update(aniso).garden.disks["a"]
        assert b.radius_cm == pytest.approx(a.radius_cm, abs=0.6)
        assert math.dist(a.center_cm, b.center_cm) < 0.5


def test_size_aware_kmeans_copes_with_very_different_cluster_sizes(params):
    bed = Bed(80.0, 50.0)
    plants = (Plant("big", "kale", (30.0, 25.0)), Plant("small", "kale", (52.0, 25.0)))
    placement = Placement(bed, plants)
    truth = GardenState(20, placement, {"big": Disk((30.0, 25.0), 18.0),
                                        "small": Disk((52.0, 25.0), 4.0)},
                        dict.fromkeys(("big", "small"), Stage.GROWTH))
    frame = disk_frame(truth, 2.0)
    prior = truth.with_disks({"big": Disk((30.0, 25.0), 16.0),
                              "small": Disk((52.0, 25.0), 3.5)}, day=19)
    bounds = SearchBounds({"big": 20.0, "small": 6.0}, {"big": 14.0, "small": 3.0},
                          {"big": 40.0, "small": 40.0})
    ids = {"big": 1, "small": 1}

    def err(cfg: KMeansConfig) -> float:
        m: dict[str, Measurement] = kmeans_measure(frame, prior, bounds, ids, cfg)
        return abs(m["big"].radius_cm - 18.0) + abs(m["small"].radius_cm - 4.0)

    aware = err(KMeansConfig(size_aware=True, radius_quantile=1.0))
    plain = err(KMeansConfig(size_aware=False, radius_quantile=1.0))
    assert aware < 1.5 and plain > 3 * aware


def test_mixed_rule_and_the_trackers_it_names(params):
    rule = MixedRule(kmeans_until_day=5, kmeans_min_radius_cm=4.0,
                     kmeans_min_type_r_max_cm=25.0, kmeans_max_occlusion=0.3)
    assert rule.use_kmeans(10.0, 5, 0.9, 0.5)
    assert rule.use_kmeans(37.0, 10, 0.1, 6.0)
    assert not rule.use_kmeans(37.0, 10, 0.1, 3.0)
    assert not rule.use_kmeans(19.0, 10, 0.1, 6.0)
    assert not rule.use_kmeans(37.0, 10, 0.5, 6.0)
    placement = two_plant_state(0, (0.0, 0.0)).placement
    tracker = MixedTracker(placement, params, rule=rule)
    for day in range(1, 6):
        early = tracker.update(disk_frame(two_plant_state(day, (1.2 * day, 0.8 * day)), 3.0))
        assert early.tracker == {"a": "kmeans", "b": "kmeans"}
    later = tracker.update(disk_frame(two_plant_state(6, (7.0, 5.0)), 3.0))
    assert later.tracker == {"a": "kmeans", "b": "bfs"}


def test_days_must_increase(params):
    state = two_plant_state(3, (5.0, 2.0))
    tracker = BFSTracker(state.placement, params)
    frame = disk_frame(state, 2.0)
    tracker.update(frame)
    with pytest.raises(ValueError, match="not after the tracked day 3"):
        tracker.update(blank_like(frame, 3))


def test_a_gap_of_days_widens_the_bounds(params):
    state = two_plant_state(0, (0.0, 0.0))
    tracker = BFSTracker(state.placement, params)
    tracker.update(disk_frame(two_plant_state(1, (5.0, 2.0)), 2.0))
    prior = tracker.state.garden
    one, five = tracker.bounds(prior, 1), tracker.bounds(prior, 5)
    assert five.upper_cm["a"] > one.upper_cm["a"] and five.lower_cm["a"] < one.lower_cm["a"]


def test_resume_from_a_stored_state_continues_the_track(params):
    placement = two_plant_state(0, (0.0, 0.0)).placement
    first = BFSTracker(placement, params)
    for day in range(1, 5):
        first.update(disk_frame(two_plant_state(day, (2.0 * day, 1.0 * day)), 3.0))
    stored = GardenState.from_dict(first.state.garden.to_dict())
    second = BFSTracker(placement, params)
    second.resume(stored)
    frame = disk_frame(two_plant_state(5, (10.0, 5.0)), 3.0)
    a, b = first.update(frame), second.update(frame)
    for pid in ("a", "b"):
        assert b.garden.disks[pid].radius_cm == pytest.approx(a.garden.disks[pid].radius_cm,
                                                              abs=1e-3)
    one_plant = Placement(placement.bed, placement.plants[:1])
    with pytest.raises(ValueError, match="other plants"):
        BFSTracker(one_plant, params).resume(stored)


@pytest.mark.parametrize("cls", [BFSTracker, KMeansTracker])
def test_a_plant_hidden_under_a_neighbour_grows_by_its_share_of_the_prediction(cls, params):
    centers = ((20.0, 20.0), (32.0, 20.0))
    tracker = cls(two_plant_state(0, (0.0, 0.0), centers_cm=centers).placement, params)
    for day in range(1, 6):  # both in view
        tracker.update(disk_frame(two_plant_state(day, (1.5 * day, 1.0 * day),
                                                  centers_cm=centers), 3.0))
    radii = [tracker.state.garden.disks["b"].radius_cm]
    for day in range(6, 10):  # the kale's leaves (taller) cover the cilantro entirely
        prior = tracker.state.garden
        predicted = tracker.bounds(prior, 1).predicted_cm["b"]
        out = tracker.update(disk_frame(two_plant_state(day, (22.0, 4.0), centers_cm=centers),
                                        3.0))
        assert out.tracker["b"] == HIDDEN and out.garden.stages["b"] == Stage.GROWTH
        old = prior.disks["b"].radius_cm
        assert out.garden.disks["b"].radius_cm == pytest.approx(
            old + 0.5 * max(0.0, predicted - old))
        radii.append(out.garden.disks["b"].radius_cm)
    assert radii == sorted(radii) and radii[-1] > radii[0]
    kept = cls(tracker.placement, params, TrackingLimits(hidden_growth_share=0.0))
    kept.resume(tracker.state)
    out = kept.update(disk_frame(two_plant_state(10, (22.0, 4.0), centers_cm=centers), 3.0))
    assert out.garden.disks["b"].radius_cm == pytest.approx(radii[-1])


def test_a_seed_under_a_neighbour_germinates_unseen(params):
    centers = ((20.0, 20.0), (30.0, 20.0))
    state = two_plant_state(16, (18.0, 0.0), centers_cm=centers)
    tracker = KMeansTracker(state.placement, params)
    predicted = tracker.bounds(tracker.state.garden, 16).predicted_cm["b"]
    assert predicted > 0  # 16 days on, the simulator has the cilantro up (13 days)
    out = tracker.update(disk_frame(state, 3.0))
    assert out.tracker["b"] == HIDDEN and out.garden.stages["b"] == Stage.GROWTH
    assert out.garden.disks["b"].center_cm == (30.0, 20.0)
    assert out.garden.disks["b"].radius_cm == pytest.approx(predicted)
    off = KMeansTracker(state.placement, params, TrackingLimits(unseen_cover_radius_cm=None))
    out = off.update(disk_frame(state, 3.0))
    assert out.tracker["b"] == PRIOR and out.garden.disks["b"].radius_cm == 0.0
    with pytest.raises(ValueError, match="hidden_growth_share"):
        TrackingLimits(hidden_growth_share=1.5)
