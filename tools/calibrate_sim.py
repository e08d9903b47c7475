#!/usr/bin/env python3
"""Calibrate the growth simulator to the real garden (seed paper, Table II).

Fits per-type growth constant, maximum radius, germination and maturation (means), one
scale of every type's spreads and the water model's constants so that a no-pruning cycle
of the paper's protocol reproduces Table II's 1L column, averaged over several seeds and
seed placements; then validates on held-out seeds and placements with the analytic policy
against the 1R column. Writes the result as
the named parameter set `calibrated` with the fit's provenance.

By default every final garden is measured as the paper measured Table II, from the overhead
image: the twin's exact label map (`--measure image`); `--measure disks` scores the
simulator's 1 cm disk canopy instead.

    python tools/calibrate_sim.py --generations 60 --workers 2
    python tools/calibrate_sim.py --validate-only           # the table for the shipped set
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import time
from pathlib import Path

from drivers.sim.measure import label_map_metrics, label_map_shares
from edge.garden.calibration import (
    TABLE_II_1L,
    TABLE_II_1L_TOTALS,
    TABLE_II_1R_TOTALS,
    CycleSummary,
    LossWeights,
    Measure,
    apply,
    comparison_table,
    evaluate,
    fit,
    free_parameters,
    protocol_scenarios,
)
from edge.garden.cuts import cut_effect, rotary_cut_effect
from edge.garden.cycle import Shares
from edge.garden.policy import SHARE_BASES, ShareBasis, make_policy
from edge.garden.types import DATA, ParameterSet, load_parameter_set, parameter_set_json

MEASURES: dict[str, Measure | None] = {"image": label_map_metrics, "disks": None}
# what the analytic policy judges over-representation on when gardens are measured so
SHARES: dict[str, Shares | None] = {"image": label_map_shares, "disks": None}


def validate(params: ParameterSet, scenarios: int, seed: int, measure: Measure | None = None,
             shares: Shares | None = None, share_basis: ShareBasis = "canopy"
             ) -> tuple[str, dict[str, CycleSummary]]:
    """The side-by-side table on held-out cycles: no pruning, and the set's analytic policy with
    the rotary pruner's cut (the 1R protocol) and with AlphaGardenSim's ideal cut; and the
    summaries by name. Final gardens measured by `measure` (None: disks); the policy judges
    over-representation on `shares` (None: the disks'), as the service on its image, taken as
    shares of `share_basis` (`edge.garden.policy`)."""
    held_out = protocol_scenarios(scenarios, seed=seed)
    none = evaluate(params, held_out, measure=measure)
    analytic = make_policy("analytic", params, share_basis=share_basis)
    pruned = {f"analytic {c}": evaluate(params, held_out, analytic, cut=cut_effect(c),
                                        measure=measure, shares=shares)
              for c in ("rotary", "ideal")}
    return comparison_table(none, pruned), {"none": none, **pruned}


def summary_doc(summary: CycleSummary) -> dict[str, object]:
    """A summary as the data file records it (rounded)."""
    return {"diversity": round(summary.diversity, 4), "coverage": round(summary.coverage, 4),
            "worst_diversity": round(summary.worst_diversity, 4),
            "worst_coverage": round(summary.worst_coverage, 4),
            "prunes": round(summary.prunes, 1),
            "normalised": {k: round(v, 4) for k, v in summary.normalised.items()}}


def recovery_sweep(params: ParameterSet, scenarios: int, seed: int, days: list[int],
                   measure: Measure | None = None, shares: Shares | None = None) -> str:
    """Day-60 diversity and coverage of the analytic policy on held-out cycles for rotary
    cuts (reach and rates as packaged) with each healing time of a plant that lost a leaf
    (the twin's leaf regrowth time, 10 days; the simulator's cut heals for it times the share
    of cuts that take leaves): how much the 1R comparison rests on that one value."""
    held_out = protocol_scenarios(scenarios, seed=seed)
    lines = [f"{'healing days':>13}{'diversity':>11}{'coverage':>10}{'prunes':>8}"
             f"{'worst div':>11}{'worst cov':>11}"
             f"   (paper 1R: {TABLE_II_1R_TOTALS['diversity']:.3f}"
             f" / {TABLE_II_1R_TOTALS['coverage']:.3f}, {TABLE_II_1R_TOTALS['prunes']})"]
    for d in days:
        cut = rotary_cut_effect(regrow_days=d)
        s = evaluate(params, held_out, make_policy("analytic", params), cut=cut,
                     measure=measure, shares=shares)
        lines.append(f"{d:>13d}{s.diversity:>11.3f}{s.coverage:>10.3f}{s.prunes:>8.1f}"
                     f"{s.worst_diversity:>11.3f}{s.worst_coverage:>11.3f}")
    return "\n".join(lines)


def portable(arg: str) -> str:
    """A command-line argument as the data file records it: a path by its file name only,
    so no machine's folders end up in the repository."""
    return Path(arg).name if "/" in arg or "\\" in arg else arg


def day_list(text: str) -> list[int]:
    try:
        days = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of days: {text!r}") from None
    if not days or min(days) < 0:
        raise argparse.ArgumentTypeError(f"need one or more days >= 0, got {text!r}")
    return days


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--base", default="research", help="parameter set supplying fixed values")
    ap.add_argument("--start", default="research", help="parameter set to start the search from")
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--popsize", type=int, default=None)
    ap.add_argument("--sigma", type=float, default=0.2, help="initial step size (unit box)")
    ap.add_argument("--scenarios", type=int, default=3, help="seeds x placements per evaluation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--totals-weight", type=float, default=0.5,
                    help="weight of the diversity and coverage errors against the per-type sum")
    ap.add_argument("--type-margin", type=float, default=0.0,
                    help="per-type error (v_i) that costs nothing in the loss")
    ap.add_argument("--totals-margin", type=float, default=0.0,
                    help="diversity and coverage error that costs nothing in the loss")
    ap.add_argument("--type-limit", type=float, default=None,
                    help="per-type error beyond which the loss rises 100 times as steeply")
    ap.add_argument("--first-weight", type=float, default=0.0,
                    help="weight of the first cycle's own loss (the paper-20 placement; with"
                         " --seed 1, the demo's garden) added to the mean's")
    ap.add_argument("--measure", choices=sorted(MEASURES), default="image",
                    help="how final gardens are measured: the twin's label map (as the paper's"
                         " images) or the simulator's disks")
    ap.add_argument("--out", type=Path, default=Path(str(DATA / "params_calibrated.json")))
    ap.add_argument("--validate-only", action="store_true")
    ap.add_argument("--record", action="store_true",
                    help="with --validate-only: write the validation into --out's"
                         " fit.validation_held_out (a fit always does)")
    ap.add_argument("--validation-scenarios", type=int, default=6)
    ap.add_argument("--validation-seed", type=int, default=1000,
                    help="first seed of the held-out cycles (the fit's are --seed onwards)")
    ap.add_argument("--over-representation", choices=SHARE_BASES, default="canopy",
                    help="validation: the analytic policy's 17 %% test on raw canopy shares"
                         " (AlphaGardenSim's) or on the size-normalised v_i")
    ap.add_argument("--recovery-sweep", type=day_list, metavar="DAYS",
                    help="also run the rotary protocol with these healing days of a plant that"
                         " lost a leaf (e.g. 0,5,10,15)")
    args = ap.parse_args(argv)
    if min(args.type_margin, args.totals_margin, args.totals_weight, args.first_weight) < 0:
        ap.error("--type-margin, --totals-margin, --totals-weight and --first-weight must be"
                 " >= 0")
    if args.type_limit is not None and args.type_limit <= args.type_margin:
        ap.error(f"--type-limit ({args.type_limit}) must exceed --type-margin"
                 f" ({args.type_margin})")

    measure = MEASURES[args.measure]
    if not args.validate_only:
        base, start = load_parameter_set(args.base), load_parameter_set(args.start)
        scenarios = protocol_scenarios(args.scenarios, seed=args.seed)
        t0 = time.perf_counter()

        def progress(gen: int, best: float, sigma: float) -> None:
            print(f"generation {gen:3d}/{args.generations}: best loss {best:.5f},"
                  f" step {sigma:.3f}, {time.perf_counter() - t0:5.0f} s", file=sys.stderr,
                  flush=True)

        weights = LossWeights(args.totals_weight, args.type_margin, args.totals_margin,
                              args.type_limit, args.first_weight)
        result = fit(base, start, scenarios, args.generations, seed=args.seed,
                     workers=args.workers, popsize=args.popsize, sigma0=args.sigma,
                     progress=progress, weights=weights, measure=measure)
        space = free_parameters(base)
        fitted = apply(base, space, result.values)
        achieved = evaluate(fitted, scenarios, measure=measure)
        provenance = (
            "Fitted by tools/calibrate_sim.py to the seed paper's Table II, cycle 1L (no"
            " pruning, day 60): per-type normalised coverage, diversity 0.856 and coverage"
            f" 0.924, averaged over {len(scenarios)} cycles (the paper-20 placement and random"
            " placements of its protocol: two plants of each of ten types on 1.5 x 1.5 m,"
            " 200 mL per plant each morning), each final garden measured from"
            + (" the twin's overhead label map, as the paper measured its images."
               if measure is not None else " the simulator's disk canopy.")
            + " Separable CMA-ES over per-type c1, max radius,"
            " germination and maturation means, one scale of every type's spreads (the sd of"
            " max radius, germination and maturation) and the watered cells' evaporation,"
            f" starting from the {start.name!r} set; fixed values from the {base.name!r} set."
        )
        # the fitted set keeps the base's mechanics but prunes on the paper's days, as the
        # protocol it was fitted and validated on
        final = apply(base, space, result.values, name="calibrated",
                      provenance=provenance).replace(prune_protocol="paper")
        fit_doc = {
            "method": "separable CMA-ES (numpy)",
            "generations": args.generations,
            "evaluations": result.evaluations,
            "scenarios": [{"placement": p.name, "seed": s} for p, s in scenarios],
            "seed": args.seed,
            "measure": args.measure,
            "loss": round(result.loss, 6),
            "totals_weight": args.totals_weight,
            "type_margin": args.type_margin,
            "totals_margin": args.totals_margin,
            "type_limit": args.type_limit,
            "first_weight": args.first_weight,
            "loss_history": [round(v, 6) for v in result.history],
            "target_1L": {**TABLE_II_1L, **TABLE_II_1L_TOTALS},
            "achieved": {**{k: round(v, 4) for k, v in achieved.normalised.items()},
                         "diversity": round(achieved.diversity, 4),
                         "coverage": round(achieved.coverage, 4)},
            "free_parameters": [{"name": p.name, "low": p.low, "high": p.high,
                                 "value": round(v, 5)}
                                for p, v in zip(space, result.values, strict=True)],
            "fitted_on": dt.date.today().isoformat(),
            "seconds": round(time.perf_counter() - t0, 1),
            # the chain of fits this one continues, oldest first, then this one
            "runs": [*(start.fit or {}).get("runs", []),
                     " ".join(["calibrate_sim.py", *map(portable, argv or sys.argv[1:])])],
        }
        params = final.replace(fit=fit_doc)
        args.out.write_text(parameter_set_json(params))  # kept even if the validation fails
        print(f"wrote {args.out} (loss {result.loss:.5f} after {result.evaluations} evaluations)")
        print(f"{'type':<15}{'target v_i':>11}{'fit v_i':>9}{'error':>8}")
        for n, v in TABLE_II_1L.items():
            print(f"{n:<15}{v:>11.3f}{achieved.normalised[n]:>9.3f}"
                  f"{achieved.normalised[n] - v:>+8.3f}")
        print(f"{'diversity':<15}{0.856:>11.3f}{achieved.diversity:>9.3f}")
        print(f"{'coverage':<15}{0.924:>11.3f}{achieved.coverage:>9.3f}")
    else:
        params = load_parameter_set(str(args.out) if args.out.exists() else "calibrated")

    print("\nvalidation on held-out seeds and placements"
          f" ({args.validation_scenarios} cycles each):")
    shares = SHARES[args.measure]
    table, summaries = validate(params, args.validation_scenarios, args.validation_seed, measure,
                                shares, args.over_representation)
    print(table)
    if not args.validate_only or args.record:
        # the held-out figures go into the fit's provenance
        record = {"cycles": args.validation_scenarios, "first_seed": args.validation_seed,
                  "measure": args.measure,
                  "policy_judges": "label map" if shares is not None else "disks",
                  "over_representation": args.over_representation,
                  **{k: summary_doc(v) for k, v in summaries.items()}}
        params = params.replace(fit={**(params.fit or {}), "validation_held_out": record})
        args.out.write_text(parameter_set_json(params))
        print(f"recorded the validation in {args.out}")
    if args.recovery_sweep:
        print("\nrotary protocol by recovery days (same held-out cycles):")
        print(recovery_sweep(params, args.validation_scenarios, args.validation_seed,
                             args.recovery_sweep, measure, shares))
    return 0


if __name__ == "__main__":
    sys.exit(main())
