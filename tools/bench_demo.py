#!/usr/bin/env python3
"""Benchmark the digital-twin demo: a whole 60-day cycle of both bed halves through the
real application (what `tools/dev demo` runs), its wall time, seconds per simulated day,
and the day-60 figures beside the paper's Table II.

    python tools/bench_demo.py [--days 60] [--tool rotary|shears] [--out out/bench_demo]
"""

from __future__ import annotations

import argparse
import asyncio
import resource
import sys
import time
from pathlib import Path

from edge.app.demo import DemoOptions, run_demo
from edge.app.demo_report import collect, write_report
from edge.garden.calibration import TABLE_II_1L_TOTALS, TABLE_II_1R_TOTALS


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--days", type=int, default=60)
    ap.add_argument("--start-day", type=int, default=1)
    ap.add_argument("--tool", choices=("rotary", "shears"), default="rotary")
    ap.add_argument("--out", type=Path, default=Path("out/bench_demo"))
    ap.add_argument("--tracker", choices=("bfs", "kmeans", "mixed"), default="kmeans")
    ap.add_argument("--seed", type=int, default=DemoOptions.seed,
                    help="the garden's seed (cycle number), as `polyprune demo --seed`")
    ap.add_argument("--cuts-per-plant", choices=("one", "per-window"), default="one")
    ap.add_argument("--over-representation", choices=("canopy", "normalised"),
                    default="canopy")
    args = ap.parse_args()
    options = DemoOptions(days=args.days, start_day=args.start_day, tool=args.tool, out=args.out,
                          tracker=args.tracker, seed=args.seed,
                          cuts_per_plant=args.cuts_per_plant,
                          over_representation=args.over_representation)
    t0 = time.perf_counter()
    run = asyncio.run(run_demo(options))
    ran_s = time.perf_counter() - t0
    summary = write_report(run)
    total_s = time.perf_counter() - t0
    days = args.days - args.start_day + 1
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{days} days of garden seed {args.seed}, both halves, tool {args.tool}:"
          f" {ran_s:.1f} s run + {total_s - ran_s:.1f} s report = {total_s:.1f} s"
          f" ({ran_s / days:.2f} s per day);"
          f" peak RSS {peak_mib:.0f} MiB")
    print(f"{'':<22}{'diversity':>10}{'coverage':>10}")
    for half in run.halves:
        report = collect(half, args.out / half.name / "journal.sqlite")
        d = report.last_day()
        p, t = report.pipeline.get(d, {}), report.truth.get(d, {})
        print(f"{half.name + ' (pipeline)':<22}{p.get('diversity', float('nan')):>10.3f}"
              f"{p.get('coverage', float('nan')):>10.3f}")
        print(f"{half.name + ' (truth)':<22}{t.get('diversity', float('nan')):>10.3f}"
              f"{t.get('coverage', float('nan')):>10.3f}")
        if half.name == "pruned":
            done = sum(1 for x in report.prunes if x["status"] == "done")
            print(f"{'':<22}{len(report.prunes)} cuts planned, {done} done, "
                  f"{report.sessions} sessions")
    print(f"{'paper 1L (no pruning)':<22}{TABLE_II_1L_TOTALS['diversity']:>10.3f}"
          f"{TABLE_II_1L_TOTALS['coverage']:>10.3f}")
    print(f"{'paper 1R (rotary)':<22}{TABLE_II_1R_TOTALS['diversity']:>10.3f}"
          f"{TABLE_II_1R_TOTALS['coverage']:>10.3f}   ({TABLE_II_1R_TOTALS['prunes']} prunes,"
          f" {TABLE_II_1R_TOTALS['sessions']} sessions)")
    print(f"{'paper 2L/2R (shears)':<22}{0.94:>10.3f}{0.84:>10.3f}")
    print(f"report: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
