"""Pruning policies and the schedule."""

import numpy as np

from edge.garden.cycle import run_cycle
from edge.garden.policy import AnalyticPolicy, PruningSchedule, SearchPolicy, make_policy
from edge.garden.sim import GardenSimulator
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage, load_placement
from edge.garden.types import load_parameter_set


def test_schedule_defaults_are_the_papers():
    s = PruningSchedule()
    assert [d for d in range(1, 61) if s.is_prune_day(d)] == [30, 35, 40, 45, 50, 55]


def _dominated_state() -> GardenState:
    plants = (Plant("big", "kale", (20, 20)), Plant("small", "sorrel", (60, 60)),
              Plant("mid", "cilantro", (60, 20)))
    return GardenState(
        35, Placement(Bed(80, 80), plants),
        {"big": Disk((20, 20), 18), "small": Disk((60, 60), 4), "mid": Disk((60, 20), 5)},
        {p.id: Stage.GROWTH for p in plants}, {"big": 9, "small": 2, "mid": 2},
    )


def test_analytic_prunes_the_over_represented_type_with_a_reason():
    decisions = AnalyticPolicy().decide(_dominated_state(), rng=np.random.default_rng(0))
    assert [d.plant_id for d in decisions] == ["big"]
    assert decisions[0].rate == 0.15
    assert "kale holds" in decisions[0].reason and "over 17%" in decisions[0].reason


def test_over_representation_is_judged_on_the_measured_shares_when_given():
    """The disks say kale holds most of the canopy; the overhead image, whose diversity is
    the goal, says it holds 10 %: nothing is cut. And the other way round."""
    from edge.garden.policy import AlphaGardenAnalyticPolicy
    from edge.garden.types import plant_catalog

    state = _dominated_state()
    seen = dict.fromkeys(plant_catalog().names, 0.1)  # ten types, none over 17 %
    for policy in (AnalyticPolicy(), AlphaGardenAnalyticPolicy()):
        rng = np.random.default_rng(0)
        assert policy.decide(state, rng=rng, shares=seen) == [], policy
        assert policy.decide(state, rng=rng), policy  # by the disks: kale is cut
    decisions = AnalyticPolicy().decide(state, rng=np.random.default_rng(0),
                                        shares={**seen, "kale": 0.5})
    assert [d.plant_id for d in decisions] == ["big"] and "kale holds 50%" in \
        decisions[0].reason


def test_the_planner_passes_the_days_label_map_shares_to_the_policy():
    from edge.app.planner import Sensing, image_shares, plan_session
    from edge.garden.types import plant_catalog

    state = _dominated_state()
    labels = np.zeros((80, 80), np.uint8)  # 1 px per cm: kale a small patch in the image
    labels[15:25, 15:25] = plant_catalog().label_id("kale")
    labels[40:80, 40:80] = plant_catalog().label_id("sorrel")
    labels[0:30, 40:80] = plant_catalog().label_id("cilantro")
    shares = image_shares(labels, state)
    assert shares is not None and shares["kale"] < 0.17 < shares["sorrel"]
    image = np.zeros((80, 80, 3), np.uint8)
    seen = Sensing(state.day, image, labels, (1.0, 1.0))
    params = load_parameter_set("calibrated")
    assert "big" not in {p.plant for p in plan_session(state, "analytic", params,
                                                       sensing=seen)}
    # without the day's image the disks decide: kale's disk holds most of the canopy
    assert "big" in {p.plant for p in plan_session(state, "analytic", params)}


def test_none_prunes_nothing_and_unknown_policy_is_refused():
    assert make_policy("none").decide(_dominated_state()) == []
    try:
        make_policy("random")
    except Exception as exc:
        assert "unknown policy 'random'" in str(exc)
    else:
        raise AssertionError("an unknown policy must be refused")


def test_search_picks_a_rate_from_its_list():
    params = load_parameter_set("research")
    state = _dominated_state()
    sim = GardenSimulator.from_state(state, params)
    decisions = SearchPolicy().decide(state, sim, np.random.default_rng(1))
    assert [d.plant_id for d in decisions] == ["big"]
    assert decisions[0].rate in SearchPolicy().rates


def test_pruning_raises_diversity_and_costs_coverage_over_a_cycle():
    params = load_parameter_set("calibrated")  # the product's set, fitted to the real garden
    p = load_placement("paper-20")
    free = run_cycle(p, params, make_policy("none"), seed=0, days=60)
    pruned = run_cycle(p, params, make_policy("analytic", params), seed=0, days=60)
    assert pruned.prunes and {r.day for r in pruned.prunes} <= {30, 35, 40, 45, 50, 55}
    assert pruned.final.coverage < free.final.coverage
    assert pruned.final.diversity > free.final.diversity


def test_search_looks_ahead_with_the_tools_cut():
    from edge.app.planner import plan_session
    from edge.garden.cuts import cut_effect

    params = load_parameter_set("research")
    state = _dominated_state()
    assert make_policy("search", params, cut_effect("rotary")).cut.recovery_days == 8
    assert make_policy("search", params).cut.recovery_days == 0
    reasons = {}
    for tool in ("ideal", "rotary"):
        planned = plan_session(state, "search", params, seed=1, cut=cut_effect(tool))
        assert [p.plant for p in planned] == ["big"]
        reasons[tool] = planned[0].reason.split("scored ")[1].split(";")[0]
    # a healing plant does not regrow in the look-ahead: the same rate scores differently
    assert reasons["ideal"] != reasons["rotary"]


def test_a_cycle_judges_over_representation_on_the_shares_it_is_given():
    from drivers.sim.measure import label_map_shares

    params = load_parameter_set("calibrated")
    placement = load_placement("paper-20")
    calls: list[tuple[int, int]] = []

    def image(state: GardenState, seed: int) -> dict[str, float]:
        calls.append((state.day, seed))
        return label_map_shares(state, seed, px_per_cm=2.0)

    schedule = PruningSchedule(30, 10, 50)
    policy = make_policy("analytic", params)
    judged = run_cycle(placement, params, policy, seed=1, days=50, schedule=schedule,
                       shares=image)
    assert calls == [(30, 1), (40, 1)]  # once each prune day (30, 40), with the cycle's seed
    by_disks = run_cycle(placement, params, policy, seed=1, days=50, schedule=schedule)
    assert judged.prunes and by_disks.prunes
    assert ({(r.day, r.decision.plant_id) for r in judged.prunes}
            != {(r.day, r.decision.plant_id) for r in by_disks.prunes})
    # only the type the shares call over-represented is cut; with no canopy, nothing is
    only_kale = run_cycle(placement, params, policy, seed=1, days=50, schedule=schedule,
                          shares=lambda state, seed: {"kale": 1.0})
    assert only_kale.prunes and all(r.decision.reason.startswith("kale over")
                                    for r in only_kale.prunes)
    empty = run_cycle(placement, params, policy, seed=1, days=50, schedule=schedule,
                      shares=lambda state, seed: {})
    assert empty.prunes == []


def test_the_share_basis_decides_whether_a_big_type_is_over_represented():
    """Kale holds 30 % of the canopy's cells, but its r_max (37 cm) is the biggest: of the
    size-normalised coverage v_i that the diversity measures it holds 5 %, so the
    normalised test leaves it and cuts sorrel, whose 35 % of the cells are 75 % of v."""
    import math

    import pytest

    from edge.errors import UserError
    from edge.garden.policy import (
        AlphaGardenAnalyticPolicy,
        AnalyticConfig,
        size_normalised_shares,
    )

    seen = {"kale": 0.30, "sorrel": 0.35, "cilantro": 0.35}
    v = size_normalised_shares(seen)
    assert math.isclose(sum(v.values()), 1.0)
    mean_r = (37 + 10 + 19) / 3
    assert math.isclose(v["kale"] / v["sorrel"], 0.30 * (mean_r / 37) ** 2
                        / (0.35 * (mean_r / 10) ** 2))
    assert v["kale"] < 0.17 < v["sorrel"]
    assert size_normalised_shares({"kale": 0.0}) == {}
    state = _dominated_state()
    for policy_type in (AnalyticPolicy, AlphaGardenAnalyticPolicy):
        raw = policy_type().decide(state, rng=np.random.default_rng(0), shares=seen)
        assert "big" in {d.plant_id for d in raw}, policy_type
        normalised = policy_type(config=AnalyticConfig(share_basis="normalised")).decide(
            state, rng=np.random.default_rng(0), shares=seen)
        assert "big" not in {d.plant_id for d in normalised}, policy_type
        assert all("size-normalised canopy" in d.reason for d in normalised)
    made = make_policy("analytic", load_parameter_set("calibrated"), share_basis="normalised")
    assert isinstance(made, AlphaGardenAnalyticPolicy)
    assert made.config.share_basis == "normalised"
    with pytest.raises(UserError, match="unknown share basis 'cells'"):
        AnalyticConfig(share_basis="cells")  # type: ignore[arg-type]
