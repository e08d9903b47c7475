"""`polyprune sim`: run garden cycles on the simulator and compare pruning policies."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from edge.errors import UserError
from edge.garden.cuts import CUT_EFFECTS, cut_effect
from edge.garden.cycle import CycleResult, run_cycle
from edge.garden.policy import POLICIES, SHARE_BASES, PruningSchedule, make_policy
from edge.garden.report import plot_cycles, results_json, table_ii, write_daily_csv
from edge.garden.state import PLACEMENTS, load_placement
from edge.garden.types import PARAMETER_SETS, load_parameter_set

DEFAULT_PARAMS = "calibrated"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sim", help="run garden cycles on the growth simulator",
                              description=__doc__)
    p.add_argument("--placement", default="paper-20",
                   help=f"seed placement JSON file or packaged name ({', '.join(PLACEMENTS)})")
    p.add_argument("--days", type=int, default=60, help="cycle length in days (default 60)")
    p.add_argument("--policy", default="none,analytic", type=_policies,
                   help=f"policy or comma-separated policies to compare ({', '.join(POLICIES)};"
                        " default none,analytic)")
    p.add_argument("--params", default=DEFAULT_PARAMS,
                   help=f"parameter set ({', '.join(PARAMETER_SETS)}) or a JSON file")
    p.add_argument("--seed", type=int, default=0, help="random seed of the garden")
    p.add_argument("--cut", default="ideal", choices=tuple(CUT_EFFECTS),
                   help="what a cut does beyond the prune rate:"
                        " ideal is AlphaGardenSim's, rotary also stops the plant's growth"
                        " for 10 days (default ideal)")
    p.add_argument("--over-representation", default="canopy", choices=SHARE_BASES,
                   help="what the analytic policy's 17 %% test takes a type's share of:"
                        " canopy cells (AlphaGardenSim's, default) or the size-normalised"
                        " coverage v_i the diversity is measured on")
    p.add_argument("--first-prune-day", type=int, default=None,
                   help="first prune day (default: 30; 21 with the research set)")
    p.add_argument("--prune-every", type=int, default=None,
                   help="days between pruning sessions (default: 5; 1 with the research set)")
    p.add_argument("--out", type=Path, help="folder for a CSV per policy and a PNG plot")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=run_sim)


def _policies(text: str) -> list[str]:
    """--policy: one or more known policy names, comma-separated."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("needs at least one policy name")
    unknown = [n for n in names if n not in POLICIES]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown policy {unknown[0]!r} (choose from {', '.join(POLICIES)})")
    return names


def run_sim(args: argparse.Namespace) -> int:
    if args.days < 1:
        raise UserError(f"--days must be a positive number of days, got {args.days}")
    names = args.policy
    placement = load_placement(args.placement)
    params = load_parameter_set(args.params)
    cut = cut_effect(args.cut)
    policies = [make_policy(n, params, cut, share_basis=args.over_representation)
                for n in names]
    default = PruningSchedule.for_params(params, args.days)
    first = default.first_day if args.first_prune_day is None else args.first_prune_day
    every = default.every_days if args.prune_every is None else args.prune_every
    schedule = PruningSchedule(first, every, max(args.days, first, 1))
    results: list[CycleResult] = [
        run_cycle(placement, params, pol, seed=args.seed, days=args.days, schedule=schedule,
                  cut=cut)
        for pol in policies
    ]
    types = placement.type_names
    if args.out:
        try:
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create output folder {args.out}: {exc.strerror}") from None
        for r in results:
            write_daily_csv(r, types, args.out / f"daily_{r.policy}.csv")
        plot_cycles(results, args.out / "coverage_diversity.png")
        (args.out / "results.json").write_text(results_json(results))
    if args.json:
        print(results_json(results))
    else:
        print(f"day {args.days}, placement {placement.name or args.placement},"
              f" parameters {params.name}, seed {args.seed}, {cut.tool} cut")
        print(table_ii(results, types))
        if args.out:
            print(f"wrote {args.out}/daily_*.csv, coverage_diversity.png, results.json",
                  file=sys.stderr)
    return 0
