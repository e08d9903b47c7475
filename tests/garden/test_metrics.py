"""Metrics on hand-computed cases and on the paper's Table II."""

import math

import numpy as np
import pytest

from edge.garden.metrics import (
    label_map_from_state,
    metrics_from_labels,
    metrics_from_state,
    metrics_from_type_coverage,
    normalised_entropy,
)
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage
from edge.garden.types import plant_catalog

TABLE_II_1L = {"kale": 0.158, "turnip": 0.085, "borage": 0.122, "swiss_chard": 0.105,
               "arugula": 0.098, "radicchio": 0.034, "red_lettuce": 0.000, "cilantro": 0.062,
               "green_lettuce": 0.028, "sorrel": 0.002}
TABLE_II_1R = {"kale": 0.102, "turnip": 0.043, "borage": 0.076, "swiss_chard": 0.102,
               "arugula": 0.121, "radicchio": 0.059, "red_lettuce": 0.057, "cilantro": 0.078,
               "green_lettuce": 0.095, "sorrel": 0.031}


def test_table_ii_diversity_rows_follow_from_its_columns():
    assert normalised_entropy(list(TABLE_II_1L.values())) == pytest.approx(0.856, abs=5e-4)
    assert normalised_entropy(list(TABLE_II_1R.values())) == pytest.approx(0.971, abs=5e-4)


def test_entropy_edge_cases():
    assert normalised_entropy([0.0, 0.0]) == 0.0
    assert normalised_entropy([1.0]) == 0.0
    assert normalised_entropy([0.2, 0.2, 0.2]) == pytest.approx(1.0)
    # one type only, others absent: no diversity
    assert normalised_entropy([0.5, 0.0, 0.0]) == 0.0
    assert str(normalised_entropy([0.5, 0.0, 0.0])) == "0.0"  # not -0.0 in a report's CSV


def test_label_map_metrics_by_hand():
    cat = plant_catalog()
    labels = np.zeros((10, 10), np.uint8)
    labels[:5, :4] = cat.label_id("kale")      # 20 px
    labels[5:, :2] = cat.label_id("sorrel")    # 10 px
    m = metrics_from_labels(labels, ["kale", "sorrel"])
    assert m.coverage == pytest.approx(0.30)
    assert m.per_type == {"kale": pytest.approx(0.20), "sorrel": pytest.approx(0.10)}
    mean_r = (37 + 10) / 2
    v_kale, v_sorrel = 0.2 * (mean_r / 37) ** 2, 0.1 * (mean_r / 10) ** 2
    assert m.normalised["kale"] == pytest.approx(v_kale)
    assert m.normalised["sorrel"] == pytest.approx(v_sorrel)
    p = np.array([v_kale, v_sorrel]) / (v_kale + v_sorrel)
    assert m.diversity == pytest.approx(float(-(p * np.log(p)).sum() / math.log(2)))


def test_type_coverage_normalisation_uses_mean_r_max_of_given_types():
    m = metrics_from_type_coverage({"kale": 0.1, "turnip": 0.1}, 0.2)
    assert m.normalised["kale"] == pytest.approx(0.1 * (35 / 37) ** 2)
    assert m.normalised["turnip"] == pytest.approx(0.1 * (35 / 33) ** 2)


def _two_plant_state(h_a: float, h_b: float) -> GardenState:
    placement = Placement(Bed(20, 10), (Plant("a", "kale", (5, 5)), Plant("b", "sorrel", (9, 5))))
    return GardenState(
        day=10, placement=placement,
        disks={"a": Disk((5, 5), 3.0), "b": Disk((9, 5), 3.0)},
        stages={"a": Stage.GROWTH, "b": Stage.GROWTH},
        heights_cm={"a": h_a, "b": h_b},
    )


def test_rasterised_disks_tallest_owns_overlap():
    cat = plant_catalog()
    tall_a = label_map_from_state(_two_plant_state(10, 1))
    tall_b = label_map_from_state(_two_plant_state(1, 10))
    # the cell at x = 7.5 cm lies in both disks
    assert tall_a[5, 7] == cat.label_id("kale")
    assert tall_b[5, 7] == cat.label_id("sorrel")
    # a disk of radius 3 centred on a grid corner holds 32 cell centres (8 a quadrant)
    assert (tall_a > 0).sum() == (tall_b > 0).sum()
    m = metrics_from_state(_two_plant_state(10, 1))
    assert m.coverage == pytest.approx((tall_a > 0).sum() / 200)
    assert m.per_type["kale"] == pytest.approx(32 / 200)


def test_dead_and_unsprouted_plants_cover_nothing():
    s = _two_plant_state(10, 1)
    s = GardenState(s.day, s.placement, s.disks, {"a": Stage.DEAD, "b": Stage.GERMINATION})
    assert metrics_from_state(s).coverage == 0.0
