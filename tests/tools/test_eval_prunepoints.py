"""Prune points on a held-out garden: the baseline and the learned model scored alike."""

from __future__ import annotations

from edge.perception.prunepoints import (
    DEFAULT_PRUNEPOINT_MODEL,
    PrunePointModel,
    baseline_candidates,
    on_mask,
)
from tools.eval_prunepoints import gain, score
from tools.heldout import held_out_gardens
from tools.pp.data import samples_of_gardens


def test_both_methods_are_filtered_the_same_way_on_a_held_out_garden():
    model = PrunePointModel.load(DEFAULT_PRUNEPOINT_MODEL)
    garden = held_out_gardens(1)[0]
    samples = samples_of_gardens([(garden.placement, garden.seed)], [40], model.card.crop_px)
    assert len(samples) >= 5
    base_points, learned_points = [], []
    for s in samples:
        learned = model.candidates(s.crop)
        assert on_mask(s.crop, learned) == learned  # its extraction already keeps these only
        baseline = baseline_candidates(s.crop, s.center_cm)
        kept = on_mask(s.crop, baseline)
        assert set(kept) <= set(baseline)
        base_points.append(kept)
        learned_points.append(learned)
    base = score(samples, base_points, 2.5)
    ours = score(samples, learned_points, 2.5)
    for figures in (base, ours):
        # on the mask means on the plant's own pixels: nothing on soil
        assert figures["off_plant_fraction"] == 0.0
        assert figures["true_leaf_centres"] == base["true_leaf_centres"] > 0
        assert 0 < figures["leaf_centres_found"] <= figures["true_leaf_centres"]
    more, closer = gain(base, ours)
    assert more >= 0.5  # issue 19: at least 50 % more leaf centres than the baseline
    assert ours["on_neighbour_fraction"] < base["on_neighbour_fraction"]
    assert more == ours["leaf_centres_found"] / base["leaf_centres_found"] - 1
    assert closer == 1 - ours["centroid_distance_r"] / base["centroid_distance_r"]
