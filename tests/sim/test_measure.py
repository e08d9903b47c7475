"""What the overhead camera measures: the twin's label map, the way Table II was measured."""

from __future__ import annotations

import functools

import pytest

from drivers.sim.measure import label_map_metrics
from drivers.sim.world import GardenWorld
from edge.garden.calibration import evaluate, protocol_scenarios
from edge.garden.metrics import metrics_from_labels
from edge.garden.types import load_parameter_set


def test_the_measure_is_what_the_twin_camera_sees_of_the_same_garden():
    placement, seed = protocol_scenarios(2, seed=41)[1]
    world = GardenWorld(placement, load_parameter_set("calibrated"), seed=seed, px_per_cm=3.0,
                        watering="protocol")
    state = world.grow_to(45)
    _, labels = world.render()
    seen = metrics_from_labels(labels, placement.type_names)
    measured = label_map_metrics(state, seed, px_per_cm=3.0)
    assert measured.diversity == pytest.approx(seen.diversity, abs=1e-12)
    assert measured.coverage == pytest.approx(seen.coverage, abs=1e-12)
    assert dict(measured.normalised) == pytest.approx(dict(seen.normalised), abs=1e-12)
    # leaves leave gaps that disks do not: the image reads less canopy than the disks
    assert measured.coverage < world.metrics().coverage


def test_evaluate_scores_the_final_gardens_with_the_measure_given():
    params = load_parameter_set("calibrated")
    scenarios = protocol_scenarios(2, seed=7)
    measure = functools.partial(label_map_metrics, px_per_cm=2.0)
    disks = evaluate(params, scenarios, days=40)
    image = evaluate(params, scenarios, days=40, measure=measure)
    from edge.garden.cycle import run_cycle
    from edge.garden.policy import Policy, PruningSchedule

    by_hand = [measure(run_cycle(pl, params, Policy(), seed=s, days=40,
                                 schedule=PruningSchedule(30, 5, 40)).final_state, s)
               for pl, s in scenarios]
    assert image.diversity == pytest.approx(sum(m.diversity for m in by_hand) / 2)
    assert image.coverage == pytest.approx(sum(m.coverage for m in by_hand) / 2)
    assert image.coverage != pytest.approx(disks.coverage, abs=1e-3)
