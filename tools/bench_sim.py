#!/usr/bin/env python3
"""Benchmark the growth simulator: seconds per simulated day, peak memory, and the whole
`polyprune sim` process.

Runs 60-day cycles of the paper's 20-plant placement (150 x 150 cm, 1 cm grid) with the
policies given and prints the median seconds per simulated day over the repeats, the peak
Python heap during one cycle (tracemalloc) and the process's peak resident set size. Then
it runs the whole command `polyprune sim --days 60 --policy none --json` (start-up, the
cycle, the JSON) `--processes` times in fresh interpreters and prints the median and the
worst wall time, seconds: with the bytecode cached, as an installed package runs, and
without (PYTHONDONTWRITEBYTECODE=1 in a source checkout: every start compiles
polyprune's own modules).

    python tools/bench_sim.py [--params calibrated|research] [--repeats 3] [--processes 9]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

from edge.garden.cycle import run_cycle
from edge.garden.policy import make_policy
from edge.garden.state import load_placement
from edge.garden.types import load_parameter_set


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", default="calibrated",
                    help="parameter set (default calibrated, the product's)")
    ap.add_argument("--placement", default="paper-20")
    ap.add_argument("--days", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--policies", default="none,analytic,search")
    ap.add_argument("--processes", type=int, default=9,
                    help="runs of the whole `polyprune sim` process (default 9, 0: none)")
    args = ap.parse_args()
    placement = load_placement(args.placement)
    params = load_parameter_set(args.params)
    print(f"placement {args.placement} ({len(placement.plants)} plants), params {params.name},"
          f" {args.days} days, {args.repeats} repeats")
    for name in args.policies.split(","):
        policy = make_policy(name, params)
        per_day = []
        for seed in range(args.repeats):
            t0 = time.perf_counter()
            run_cycle(placement, params, policy, seed=seed, days=args.days)
            per_day.append((time.perf_counter() - t0) / args.days)
        tracemalloc.start()
        run_cycle(placement, params, policy, seed=0, days=args.days)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"{name:>9}: {statistics.median(per_day) * 1000:7.2f} ms per simulated day"
              f" (min {min(per_day) * 1000:.2f}), peak heap {peak / 2**20:6.1f} MiB")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident set size of the process: {rss:.0f} MiB")
    if args.processes > 0:
        whole_process(args)


def whole_process(args: argparse.Namespace) -> None:
    """Wall time of the whole `polyprune sim ... --json` command in fresh interpreters, with
    the bytecode cached as an installed package has it (pip compiles it at install), and
    without polyprune's (each start compiles its modules; PYTHONDONTWRITEBYTECODE=1)."""
    command = [sys.executable, "-m", "edge.cli", "sim", "--days", str(args.days), "--policy",
               "none", "--params", args.params, "--placement", args.placement, "--json"]
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as cached:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        runs = {"bytecode cached": {**env, "PYTHONPYCACHEPREFIX": cached},
                "polyprune's bytecode not cached": {**env, "PYTHONDONTWRITEBYTECODE": "1"}}
        subprocess.run(command, cwd=root, check=True, stdout=subprocess.DEVNULL,
                       env=runs["bytecode cached"])  # writes the cache
        walls: dict[str, list[float]] = {name: [] for name in runs}
        for _ in range(args.processes):  # interleaved: the machine's load hits both alike
            for name, run_env in runs.items():
                t0 = time.perf_counter()
                subprocess.run(command, cwd=root, check=True, stdout=subprocess.DEVNULL,
                               env=run_env)
                walls[name].append(time.perf_counter() - t0)
    for name, times in walls.items():
        print(f"whole process `polyprune sim --days {args.days} --policy none --json`, {name}:"
              f" median {statistics.median(times):.3f} s, worst {max(times):.3f} s,"
              f" best {min(times):.3f} s over {len(times)} runs")

if __name__ == "__main__":
    main()
