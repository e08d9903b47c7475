"""Per-plant looks: deterministic, inside the disk, growing consistently, cut for good."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.appearance import (
    COTYLEDON_ID_BASE,
    WILT_RGB,
    YOUNG_RADIUS_CM,
    DrawnLeaf,
    GardenAppearance,
    PlantAppearance,
)
from edge.garden.state import Disk, Plant, Stage
from edge.garden.types import plant_catalog
from tests.sim.scenes import make_state

TYPES = plant_catalog().names
RADII_CM = (0.3, 1.0, 1.6, 3.0, 4.9, 5.0, 8.0, 15.0, 30.0)


def all_points(leaf: DrawnLeaf) -> np.ndarray:
    parts = [*leaf.blades, *leaf.mains, *leaf.highlights, *leaf.veins, *leaf.petioles,
             np.array([leaf.center_cm])]
    return np.concatenate(parts)


def test_same_seed_and_id_give_the_same_leaves_others_differ():
    a = PlantAppearance("kale_1", "kale", seed=3)
    b = PlantAppearance("kale_1", "kale", seed=3)
    assert a.leaves == b.leaves and a.cotyledons == b.cotyledons
    assert PlantAppearance("kale_2", "kale", seed=3).leaves != a.leaves
    assert PlantAppearance("kale_1", "kale", seed=4).leaves != a.leaves
    disk = Disk((10.0, 10.0), 12.0)
    la, lb = a.drawn_leaves(disk, Stage.GROWTH), b.drawn_leaves(disk, Stage.GROWTH)
    assert [x.center_cm for x in la] == [x.center_cm for x in lb]
    assert all(np.array_equal(p, q) for x, y in zip(la, lb, strict=True)
               for p, q in zip(x.blades, y.blades, strict=True))


def test_garden_appearance_does_not_depend_on_the_order_plants_are_met():
    p1, p2 = Plant("a", "borage", (0, 0)), Plant("b", "sorrel", (5, 5))
    g1, g2 = GardenAppearance(7), GardenAppearance(7)
    g1.plant(p1)
    g1.plant(p2)
    g2.plant(p2)
    g2.plant(p1)
    assert g1.plant(p1).leaves == g2.plant(p1).leaves
    with pytest.raises(ValueError, match="was 'borage'"):
        g1.plant(Plant("a", "kale", (0, 0)))


@pytest.mark.parametrize("type_name", TYPES)
def test_everything_drawn_lies_in_the_disk_and_reaches_its_edge(type_name):
    look = PlantAppearance(f"{type_name}_1", type_name, seed=1)
    for r_cm in RADII_CM:
        disk = Disk((40.0, 30.0), r_cm)
        for stage in (Stage.GROWTH, Stage.WILTING):
            leaves = look.drawn_leaves(disk, stage)
            assert leaves, (type_name, r_cm)
            pts = np.concatenate([all_points(leaf) for leaf in leaves])
            dist = np.hypot(pts[:, 0] - 40.0, pts[:, 1] - 30.0)
            assert dist.max() <= r_cm * (1 + 1e-9), (type_name, r_cm)
            outline = np.concatenate([b for leaf in leaves for b in leaf.blades])
            reach = np.hypot(outline[:, 0] - 40.0, outline[:, 1] - 30.0).max()
            assert reach >= 0.9 * r_cm, (type_name, r_cm, reach)


@pytest.mark.parametrize("type_name", ["kale", "green_lettuce", "cilantro", "sorrel"])
def test_leaf_positions_scale_with_the_radius(type_name):
    look = PlantAppearance("p", type_name, seed=2)
    big = 2 * look.full_size_radius_cm
    a = look.drawn_leaves(Disk((0.0, 0.0), big), Stage.GROWTH)
    b = look.drawn_leaves(Disk((0.0, 0.0), 2 * big), Stage.GROWTH)
    assert [x.leaf_id for x in a] == [x.leaf_id for x in b]
    ca, cb = np.array([x.center_cm for x in a]), np.array([x.center_cm for x in b])
    np.testing.assert_allclose(cb, 2 * ca, rtol=1e-9, atol=1e-9)


def test_a_growing_plant_keeps_its_leaves_and_adds_inner_ones():
    look = PlantAppearance("lettuce", "green_lettuce", seed=5)
    counts = [look.visible_count(r) for r in (1.0, 2.0, 4.0, 6.0, 9.0, 30.0)]
    assert counts == sorted(counts) and counts[0] == 0 and counts[-1] == len(look.leaves)
    small = {leaf.leaf_id for leaf in look.leaves_at(6.0)}
    large = {leaf.leaf_id for leaf in look.leaves_at(9.0)}
    assert small < large
    angles_small = {leaf.leaf_id: leaf.angle_rad for leaf in look.leaves_at(6.0)}
    angles_large = {leaf.leaf_id: leaf.angle_rad for leaf in look.leaves_at(9.0)}
    assert all(angles_large[i] == a for i, a in angles_small.items())


def test_seedlings_show_pale_cotyledons_and_mature_plants_their_type_colours():
    for type_name in TYPES:
        look = PlantAppearance("p", type_name, seed=0)
        young = look.drawn_leaves(Disk((0, 0), 3.0), Stage.GROWTH)
        old = look.drawn_leaves(Disk((0, 0), 25.0), Stage.GROWTH)
        assert {x.leaf_id for x in young if x.leaf_id >= COTYLEDON_ID_BASE} == {
            COTYLEDON_ID_BASE, COTYLEDON_ID_BASE + 1}
        assert all(x.leaf_id < COTYLEDON_ID_BASE for x in old)
        young_main = np.mean([x.main_bgr for x in young], axis=0)
        old_main = np.mean([x.main_bgr for x in old], axis=0)
        assert np.abs(young_main - old_main).sum() > 30, type_name
    # radicchio turns from green to burgundy: red above green once mature (BGR order)
    look = PlantAppearance("r", "radicchio", seed=0)
    young = look.drawn_leaves(Disk((0, 0), 2.5), Stage.GROWTH)
    old = look.drawn_leaves(Disk((0, 0), 20.0), Stage.GROWTH)
    assert all(x.main_bgr[1] > x.main_bgr[2] for x in young)
    assert all(x.main_bgr[2] > x.main_bgr[1] for x in old)
    assert YOUNG_RADIUS_CM == 5.0


def test_wilting_moves_colours_towards_brown():
    look = PlantAppearance("k", "kale", seed=0)
    disk = Disk((0, 0), 20.0)
    wilt_bgr = np.array(WILT_RGB[::-1], float)
    fresh = look.drawn_leaves(disk, Stage.GROWTH)
    wilted = look.drawn_leaves(disk, Stage.WILTING)
    for f, w in zip(fresh, wilted, strict=True):
        assert (np.linalg.norm(np.array(w.main_bgr) - wilt_bgr)
                < np.linalg.norm(np.array(f.main_bgr) - wilt_bgr))


@pytest.mark.parametrize("stage,radius_cm", [(Stage.GERMINATION, 2.0), (Stage.DEAD, 5.0),
                                             (Stage.GROWTH, 0.0)])
def test_plants_without_a_canopy_draw_nothing(stage, radius_cm):
    look = PlantAppearance("k", "kale", seed=0)
    assert look.drawn_leaves(Disk((0, 0), radius_cm), stage) == []


def test_a_cut_removes_exactly_the_leaves_with_centres_in_the_circle():
    state = make_state([("k", "kale", (50.0, 50.0), 20.0, 8.0)])
    app = GardenAppearance(0)
    before = app.drawn_leaves(state, "k")
    target = before[len(before) // 2]
    radius_cm = 1.5
    expected = {x.leaf_id for x in before if math.dist(x.center_cm, target.center_cm) <= 1.5}
    removed = app.cut(state, "k", target.center_cm, radius_cm)
    assert set(removed) == expected and target.leaf_id in removed
    after = app.drawn_leaves(state, "k")
    assert {x.leaf_id for x in after} == {x.leaf_id for x in before} - expected
    # also on later days, larger: the cut leaves stay gone
    grown = state.with_disks({"k": Disk((50.0, 50.0), 24.0)}, day=31)
    assert not set(removed) & {x.leaf_id for x in app.drawn_leaves(grown, "k")}
    assert app.cuts[-1].leaf_ids == removed and app.cuts[-1].day == 30
    assert app.removed_leaf_ids("k") == frozenset(removed)
    # a cut that misses removes nothing and is still recorded
    assert app.cut(state, "k", (0.0, 0.0), 1.0) == ()
    assert len(app.cuts) == 2
    with pytest.raises(ValueError):
        app.cut(state, "k", (50.0, 50.0), -1.0)


def test_a_copy_keeps_its_own_cuts():
    state = make_state([("k", "kale", (50.0, 50.0), 20.0, 8.0)])
    app = GardenAppearance(0)
    fork = app.copy()
    leaf = app.drawn_leaves(state, "k")[0]
    app.cut(state, "k", leaf.center_cm, 0.5)
    assert leaf.leaf_id in {x.leaf_id for x in fork.drawn_leaves(state, "k")}
    assert leaf.leaf_id not in {x.leaf_id for x in app.drawn_leaves(state, "k")}
