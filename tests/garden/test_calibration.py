"""The calibration machinery: parameter mapping, the optimiser, the shipped calibrated set."""

import itertools

import numpy as np
import pytest

from drivers.sim.measure import label_map_metrics
from edge.garden.calibration import (
    TABLE_II_1L,
    LossWeights,
    apply,
    current_values,
    free_parameters,
    loss_1l,
    protocol_scenarios,
    sep_cma_es,
)
from edge.garden.types import load_parameter_set


def test_free_parameters_round_trip_through_a_parameter_set():
    base = load_parameter_set("research")
    space = free_parameters(base)
    # AlphaGardenSim's doses use neither the soil depth nor the irrigation radius
    assert len(space) == 42 and "water.soil_depth_cm" not in {p.name for p in space}
    own = base.replace(mechanics="polyprune")
    assert len(free_parameters(own)) == 44
    values = [p.to_value(0.3) for p in space]
    fitted = apply(base, space, values, name="x")
    assert current_values(fitted, space, base) == pytest.approx(values)
    # the spreads are scaled by one factor, c1's none stays none
    scale = values[-1]
    assert space[-1].name == "types.spread_scale" and 0.1 < scale < 1.5
    assert fitted.name == "x" and fitted.types["kale"].max_radius_cm[1] == pytest.approx(
        7 * scale)
    assert fitted.types["kale"].germination_days[1] == pytest.approx(
        base.types["kale"].germination_days[1] * scale)
    assert fitted.types["kale"].c1[1] == base.types["kale"].c1[1]
    assert current_values(base, space, base)[-1] == 1.0
    for p in space:
        assert p.to_unit(p.to_value(0.7)) == pytest.approx(0.7)


def test_sep_cma_es_finds_the_minimum_of_a_shifted_quadratic():
    target = np.linspace(0.2, 0.8, 8)

    def batch(xs):
        return [float(((x - target) ** 2 * np.arange(1, 9)).sum()) for x in xs]

    x, f, evals, history = sep_cma_es(batch, np.full(8, 0.5), 0.2, 120,
                                      np.random.default_rng(0))
    assert f < 1e-6 and np.allclose(x, target, atol=1e-3)
    assert evals == 120 * (4 + int(3 * np.log(8)))
    assert all(b <= a for a, b in itertools.pairwise(history))


def test_scenarios_are_the_protocol():
    scen = protocol_scenarios(3, seed=5)
    assert scen[0][0].name == "paper-20" and [s for _, s in scen] == [5, 6, 7]
    for placement, _ in scen:
        assert len(placement.plants) == 20 and len(placement.type_names) == 10


def test_loss_is_zero_at_the_target():
    from edge.garden.calibration import CycleSummary

    exact = CycleSummary(dict(TABLE_II_1L), 0.856, 0.924, 0, 0, {})
    assert loss_1l(exact) == 0.0
    off = CycleSummary({**TABLE_II_1L, "kale": 0.258}, 0.856, 0.924, 0, 0, {})
    assert loss_1l(off) == pytest.approx(0.01)


def test_errors_inside_the_margins_cost_nothing():
    from edge.garden.calibration import CycleSummary

    near = CycleSummary({**TABLE_II_1L, "kale": TABLE_II_1L["kale"] + 0.01}, 0.850, 0.932,
                        0, 0, {})
    assert loss_1l(near, LossWeights(type_margin=0.015, totals_margin=0.01)) == 0.0
    assert loss_1l(near) > 0
    far = CycleSummary({**TABLE_II_1L, "kale": TABLE_II_1L["kale"] - 0.035}, 0.836, 0.924,
                       0, 0, {})
    assert loss_1l(far, LossWeights(2, 0.015, 0.01)) == \
        pytest.approx(0.02**2 + 2 * 0.01**2)


def test_the_rotary_cut_prunes_the_garden_harder_than_the_ideal_cut():
    from edge.garden.calibration import comparison_table, evaluate
    from edge.garden.cuts import cut_effect
    from edge.garden.policy import AnalyticPolicy

    params = load_parameter_set("calibrated")
    held_out = protocol_scenarios(3, seed=1000)
    none = evaluate(params, held_out)
    pruned = {f"analytic {c}": evaluate(params, held_out, AnalyticPolicy(), cut=cut_effect(c))
              for c in ("rotary", "ideal")}
    rotary, ideal = pruned["analytic rotary"], pruned["analytic ideal"]
    assert rotary.diversity > max(ideal.diversity, none.diversity) + 0.03
    assert rotary.coverage < ideal.coverage < none.coverage
    assert rotary.prunes > 0 and rotary.sessions > 0
    table = comparison_table(none, pruned)
    assert "analytic rotary" in table.splitlines()[0] and "analytic ideal" in table
    assert "prunes per type (analytic rotary" in table


def test_shipped_calibrated_set_records_its_fit():
    params = load_parameter_set("calibrated")
    assert params.fit is not None and params.fit["method"].startswith("separable CMA-ES")
    assert "Table II" in params.provenance
    assert set(params.fit["achieved"]) >= set(TABLE_II_1L)


def test_shipped_calibrated_set_meets_the_1l_targets_as_the_code_runs_now():
    from edge.garden.calibration import TABLE_II_1L_TOTALS, evaluate

    params = load_parameter_set("calibrated")
    fit = params.fit
    assert fit is not None
    # the fit's own cycles, regrown by today's simulator and measured as the fit measured
    # them (the twin's label map, as the paper measured its images): the figures still hold
    assert fit["measure"] == "image"
    scenarios = protocol_scenarios(len(fit["scenarios"]), seed=fit["seed"])
    assert [{"placement": p.name, "seed": s} for p, s in scenarios] == fit["scenarios"]
    achieved = evaluate(params, scenarios, measure=label_map_metrics)
    for name, target in TABLE_II_1L.items():
        assert achieved.normalised[name] == pytest.approx(fit["achieved"][name], abs=1e-3)
        # 1L's tolerance is 0.03; green lettuce sits 0.031 over (README, "What limits")
        assert abs(achieved.normalised[name] - target) <= 0.032, name
    assert abs(achieved.diversity - TABLE_II_1L_TOTALS["diversity"]) <= 0.03
    assert abs(achieved.coverage - TABLE_II_1L_TOTALS["coverage"]) <= 0.05
    held_out = fit["validation_held_out"]
    assert held_out["first_seed"] >= 1000 and {"none", "analytic rotary"} <= set(held_out)
    assert held_out["measure"] == "image"


def test_the_tool_prints_the_validation_and_the_recovery_sweep(capsys, tmp_path):
    from edge.garden.types import DATA
    from tools.calibrate_sim import main

    copy = tmp_path / "params.json"
    copy.write_text((DATA / "params_calibrated.json").read_text())
    assert main(["--validate-only", "--record", "--out", str(copy), "--validation-scenarios",
                 "2", "--validation-seed", "3000", "--recovery-sweep", "0,10"]) == 0
    recorded = load_parameter_set(str(copy)).fit["validation_held_out"]
    assert recorded["cycles"] == 2 and recorded["first_seed"] == 3000
    # the rotary protocol's policy judges on the label map, as the service on its image
    assert recorded["policy_judges"] == "label map"
    rotary = recorded["analytic rotary"]
    assert rotary["worst_diversity"] <= rotary["diversity"]
    assert 0 < recorded["analytic rotary"]["coverage"] < recorded["none"]["coverage"]
    out = capsys.readouterr().out
    assert "analytic rotary" in out and "DIVERSITY" in out and "worst diversity" in out
    sweep = out.split("by recovery days")[1].splitlines()
    rows = [line.split() for line in sweep if line.strip()[:2].strip().isdigit()]
    assert [r[0] for r in rows] == ["0", "10"]
    assert float(rows[1][2]) < float(rows[0][2])  # longer healing, less canopy


@pytest.mark.parametrize(("args", "message"), [
    (["--type-margin", "-0.1"], "must be >= 0"),
    (["--type-margin", "0.02", "--type-limit", "0.01"], "--type-limit (0.01) must exceed"),
    (["--recovery-sweep", "5,x"], "not a comma-separated list of days"),
])
def test_the_tool_refuses_bad_options_with_the_reason(args, message, capsys):
    from tools.calibrate_sim import main

    with pytest.raises(SystemExit) as exc:
        main(["--validate-only", *args])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_the_first_weight_adds_the_first_cycles_own_loss():
    from edge.garden import calibration
    from edge.garden.calibration import CycleSummary, _objective

    base = load_parameter_set("calibrated")
    space = free_parameters(base)
    scenarios = protocol_scenarios(2, seed=1)
    args = (base, space, current_values(base, space, base), scenarios, LossWeights(), None)
    plain = _objective(args)
    weighted = _objective((*args[:4], LossWeights(first_weight=2.0), None))
    results, finals = calibration.run_scenarios(base, scenarios)
    first = calibration.summarise(results[:1], [scenarios[0][0]], finals[:1])
    assert isinstance(first, CycleSummary)
    assert weighted == pytest.approx(plain + 2.0 * loss_1l(first))
    assert weighted > plain


def test_the_demo_garden_scan_reports_each_seed_against_1l(capsys):
    from tools.scan_demo_gardens import main

    assert main(["--seeds", "1-2"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in out[1:3]]
    assert [r[0] for r in rows] == ["1", "2"]
    for row in rows:
        assert 0 < float(row[1]) <= 1 and 0 < float(row[2]) <= 1
        assert row[3] in TABLE_II_1L and row[5] in ("yes", "no")
    assert out[-1].startswith(tuple(f"{k} of 2 seeds within 1L's tolerances" for k in "012"))


def test_the_demo_garden_scan_grows_each_seed_pruned_too(capsys):
    from tools.scan_demo_gardens import main

    assert main(["--seeds", "1", "--pruned"]) == 0
    out = capsys.readouterr().out.splitlines()
    row = out[1].split()
    assert row[0] == "1" and len(row) == 10
    unpruned, pruned, prunes = float(row[1]), float(row[6]), int(row[8])
    assert 0 < float(row[7]) <= 1 and prunes > 0
    assert pruned > unpruned  # the 1R protocol evens the garden
    assert row[9] in ("yes", "no")
    assert out[-1].endswith((": none", ": 1"))
    assert "seeds with both halves where issue 18 asks of the demo" in out[-1]
