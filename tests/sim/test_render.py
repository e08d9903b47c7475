"""The overhead renderer: deterministic, and its ground truth matches what it draws."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drivers.sim import (
    DayLighting,
    GardenAppearance,
    combine_halves,
    label_palette_rgb,
    labels_to_rgb,
    render_overhead,
    rgb_to_labels,
)
from edge.garden.state import Bed, Disk
from edge.garden.types import plant_catalog
from tests.sim.scenes import make_state

PX = 3.0  # px/cm: 450 x 450 px for a bed half


def test_same_inputs_give_identical_frames_other_seeds_do_not(garden):
    a = render_overhead(garden, GardenAppearance(11), px_per_cm=PX)
    b = render_overhead(garden, GardenAppearance(11), px_per_cm=PX)
    for name in ("image_bgr", "labels", "instances", "background_bgr"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.leaves == b.leaves
    c = render_overhead(garden, GardenAppearance(12), px_per_cm=PX)
    assert np.abs(c.image_bgr.astype(int) - a.image_bgr).mean() > 5
    assert not np.array_equal(c.instances, a.instances)
    assert a.image_bgr.shape == (450, 450, 3) and a.image_bgr.dtype == np.uint8
    assert a.labels.dtype == np.uint8 and a.instances.dtype == np.int32


def test_labels_follow_the_instances(garden):
    f = render_overhead(garden, GardenAppearance(0), px_per_cm=PX)
    cat = plant_catalog()
    lut = np.array([0] + [cat.label_id(t) for t in f.type_names], np.uint8)
    assert np.array_equal(f.labels, lut[f.instances])
    # every visible plant is in the image, the germinating and the dead are not
    present = set(np.unique(f.instances).tolist()) - {0}
    for pid in f.plant_ids:
        seen = f.instance_id(pid) in present
        assert seen == (garden.stages[pid].visible and garden.disks[pid].radius_cm > 0), pid


def test_image_shows_plants_exactly_where_the_labels_say(garden):
    f = render_overhead(garden, GardenAppearance(0), px_per_cm=PX)
    diff = np.abs(f.image_bgr.astype(int) - f.background_bgr.astype(int)).sum(axis=2)
    plant = (f.labels > 0).astype(np.uint8)
    near = cv2.dilate(plant, np.ones((5, 5), np.uint8))
    core = cv2.erode(plant, np.ones((3, 3), np.uint8)).astype(bool)
    assert (diff[near == 0] == 0).all()  # bare soil is the soil, untouched
    assert (diff[core] > 15).mean() > 0.99  # leaves are not soil-coloured
    assert plant.mean() > 0.3  # a dense garden


def test_drawn_plants_stay_in_their_disks(garden):
    f = render_overhead(garden, GardenAppearance(0), px_per_cm=PX)
    rows, cols = np.indices(f.instances.shape)
    for pid, disk in f.disks.items():
        mask = f.instances == f.instance_id(pid)
        assert f.drawn_radius_cm[pid] <= disk.radius_cm + 1e-9
        if not mask.any():
            continue
        x_cm, y_cm = (cols[mask] + 0.5) / PX, (rows[mask] + 0.5) / PX
        d_cm = np.hypot(x_cm - disk.center_cm[0], y_cm - disk.center_cm[1])
        assert d_cm.max() <= disk.radius_cm + 1.0 / PX, pid


@pytest.mark.parametrize("type_name", plant_catalog().names)
def test_a_lone_plant_fills_its_disk(type_name):
    r_cm, px = 15.0, 4.0
    state = make_state([("p", type_name, (20.0, 20.0), r_cm, 6.0)], bed=Bed(40.0, 40.0))
    f = render_overhead(state, GardenAppearance(3), px_per_cm=px)
    rows, cols = np.indices(f.instances.shape)
    d_cm = np.hypot((cols + 0.5) / px - 20.0, (rows + 0.5) / px - 20.0)
    mask = f.instances == 1
    assert d_cm[mask].max() >= 0.9 * r_cm
    inside = d_cm <= r_cm
    assert mask[inside].mean() >= 0.4, mask[inside].mean()
    rim = inside & (d_cm >= 0.75 * r_cm)
    assert mask[rim].mean() >= 0.15, mask[rim].mean()
    # every leaf centre of a lone plant is on the plant
    assert all(leaf.visible for leaf in f.leaves["p"]) and len(f.leaves["p"]) >= 6


def test_leaf_centres_are_on_their_plant_unless_flagged(garden):
    f = render_overhead(garden, GardenAppearance(0), px_per_cm=PX)
    flags = []
    for pid, leaves in f.leaves.items():
        for leaf in leaves:
            col, row = math.floor(leaf.center_cm[0] * PX), math.floor(leaf.center_cm[1] * PX)
            inside = 0 <= row < f.instances.shape[0] and 0 <= col < f.instances.shape[1]
            on = inside and f.instances[row, col] == f.instance_id(pid)
            assert on == leaf.visible
            assert garden.disks[pid].contains(*leaf.center_cm)
            flags.append(leaf.visible)
    assert len(flags) > 150 and np.mean(flags) > 0.6
    assert f.leaf_centres["kale_1"] == [leaf.center_cm for leaf in f.leaves["kale_1"]]


@pytest.mark.parametrize("taller", ["a", "b"])
def test_taller_plants_occlude_lower_ones(taller):
    plants = {"a": ("a", "kale", (30.0, 30.0), 18.0), "b": ("b", "borage", (48.0, 34.0), 16.0)}
    bed = Bed(80.0, 70.0)

    def with_heights(ha, hb):
        return make_state([(*plants["a"], ha), (*plants["b"], hb)], bed=bed)

    heights = (20.0, 5.0) if taller == "a" else (5.0, 20.0)
    both = render_overhead(with_heights(*heights), GardenAppearance(0), px_per_cm=PX)
    top_id = both.instance_id(taller)
    alone = make_state([(*plants[taller], 20.0)], bed=bed)
    top_alone = render_overhead(alone, GardenAppearance(0), px_per_cm=PX).instances == 1
    assert top_alone.any()
    # the taller plant keeps every pixel it has alone; the lower one loses the overlap
    assert (both.instances[top_alone] == top_id).all()
    lower = "b" if taller == "a" else "a"
    low_alone = render_overhead(make_state([(*plants[lower], 5.0)], bed=bed),
                                GardenAppearance(0), px_per_cm=PX).instances == 1
    low_both = both.instances == both.instance_id(lower)
    assert low_both.sum() < low_alone.sum()
    assert not (low_both & top_alone).any()


def test_a_cut_removes_the_leaves_from_later_renders():
    state = make_state([("k", "kale", (40.0, 40.0), 20.0, 8.0),
                        ("s", "sorrel", (70.0, 40.0), 6.0, 3.0)], bed=Bed(90.0, 80.0))
    app = GardenAppearance(4)
    before = render_overhead(state, app, px_per_cm=PX)
    leaf = max(before.leaves["k"], key=lambda x: math.dist(x.center_cm, (40.0, 40.0)))
    removed = app.cut(state, "k", leaf.center_cm, 1.0)
    assert leaf.leaf_id in removed
    after = render_overhead(state, app, px_per_cm=PX)
    assert leaf.leaf_id not in {x.leaf_id for x in after.leaves["k"]}
    assert len(after.leaves["k"]) == len(before.leaves["k"]) - len(removed)
    k_before, k_after = before.instances == 1, after.instances == 1
    assert k_after.sum() < k_before.sum() and not (k_after & ~k_before).any()
    # the label map shows soil where the cut leaf was drawn alone
    gone = k_before & ~k_after
    assert (after.labels[gone] == 0).all()
    assert np.array_equal(after.instances == 2, before.instances == 2)  # sorrel untouched
    # a later, larger state still lacks the leaf
    later = state.with_disks({"k": Disk((40.0, 40.0), 21.0)}, day=31)
    assert leaf.leaf_id not in {x.leaf_id for x in render_overhead(later, app,
                                                                   px_per_cm=PX).leaves["k"]}


def test_lighting_changes_between_days_but_labels_do_not(garden):
    app = GardenAppearance(0)
    d1 = render_overhead(garden, app, px_per_cm=PX, day=40)
    d2 = render_overhead(garden, app, px_per_cm=PX, day=41)
    assert np.array_equal(d1.labels, d2.labels) and np.array_equal(d1.instances, d2.instances)
    assert d1.leaves == d2.leaves
    assert d1.lighting != d2.lighting
    assert np.abs(d1.image_bgr.astype(int) - d2.image_bgr).mean() > 2
    again = render_overhead(garden, app, px_per_cm=PX, day=40)
    assert np.array_equal(again.image_bgr, d1.image_bgr)


def test_shadows_fall_away_from_the_sun():
    state = make_state([("k", "kale", (40.0, 40.0), 12.0, 15.0)], bed=Bed(80.0, 80.0))
    sun_west = DayLighting(day=0, gain=1.0, tint_bgr=(1.0, 1.0, 1.0), soil_gain=1.0,
                           field_amp=0.0, sun_azimuth_deg=180.0, sun_elevation_deg=45.0,
                           shadow_strength=0.5, field_seed=0)
    lit = render_overhead(state, GardenAppearance(0), px_per_cm=PX, lighting=sun_west)
    flat = render_overhead(state, GardenAppearance(0), px_per_cm=PX,
                           lighting=DayLighting.neutral())
    ratio = lit.background_bgr.astype(float).sum(2) / np.maximum(
        flat.background_bgr.astype(float).sum(2), 1)
    band = slice(round(35 * PX), round(45 * PX))
    east = ratio[band, round(55 * PX):round(62 * PX)].mean()  # sun in the west: shadow east
    west = ratio[band, round(18 * PX):round(25 * PX)].mean()
    assert east < 0.8 < 0.98 < west


def test_label_colours_are_the_papers_and_round_trip(garden):
    f = render_overhead(garden, GardenAppearance(0), px_per_cm=PX)
    rgb = labels_to_rgb(f.labels)
    assert np.array_equal(rgb_to_labels(rgb), f.labels)
    cat = plant_catalog()
    kale = f.labels == cat.label_id("kale")
    assert kale.any() and (rgb[kale] == (50, 50, 226)).all()
    assert (rgb[f.labels == 0] == (0, 0, 0)).all()
    assert label_palette_rgb().shape == (len(cat.types) + 1, 3)
    bad = rgb.copy()
    bad[0, 0] = (1, 2, 3)
    with pytest.raises(ValueError, match="no label"):
        rgb_to_labels(bad)


def test_full_bed_from_two_halves_at_the_papers_aspect(garden):
    full = combine_halves(garden, garden)
    assert full.placement.bed == Bed(300.0, 150.0)
    assert full.disks["R.kale_1"].center_cm[0] == garden.disks["kale_1"].center_cm[0] + 150.0
    f = render_overhead(full, GardenAppearance(0), size_px=(348, 163))
    assert f.image_bgr.shape == (163, 348, 3)
    assert f.px_per_cm_x == pytest.approx(1.16) and f.px_per_cm_y == pytest.approx(163 / 150)
    with pytest.raises(ValueError, match="px_per_cm_x"):
        _ = f.px_per_cm
    for pid in ("L.kale_1", "R.kale_1"):
        col, row = (round(v) for v in f.cm_to_px(*full.disks[pid].center_cm))
        assert f.instances[row, col] == f.instance_id(pid)
    # the two halves look different (their own looks), with the same layout
    left, right = f.instances[:, :174], f.instances[:, 174:]
    assert (left > 0).mean() == pytest.approx((right > 0).mean(), abs=0.1)
    assert not np.array_equal(f.image_bgr[:, :174], f.image_bgr[:, 174:348])
