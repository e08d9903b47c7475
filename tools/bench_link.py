#!/usr/bin/env python3
"""Benchmark the FarmBot link: command round-trip overhead over a pty, against the emulator.

Starts `polyprune farmbot emulate` (a separate process, as a board would be; or a thread of
this process with --emulator thread), connects a FarmbotLink to its pty, and times, from
the call to its return:

- `F82` position queries (R08, R01, R82, R02 back);
- short moves (1 mm on X, alternating) at a large time scale.

Each round trip is also split at the R01 and R02 lines as the link received them: R01..R02
is the firmware's side (for a move, its speed profile run by the emulator), the rest
("overhead") is the host's: writing the line, the pty both ways, the echo and the
parsing, and waking the caller. Prints the median, p99 and maximum in milliseconds.

    python tools/bench_link.py [--queries 500] [--moves 200] [--time-scale 1000]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable

from drivers.farmbot import params as P
from drivers.farmbot.codec import R_DONE, R_STARTED, Report
from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import FarmbotLink, LinkConfig
from drivers.farmbot.motion import axis_profile, move_duration_s
from drivers.farmbot.pty_server import EmulatorThread

WARM_UP = 10


def percentile(values: list[float], fraction: float) -> float:
    """The nearest-rank percentile of `values` (fraction 0..1)."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(fraction * len(ordered)) - 1)]


def summary(name: str, samples_s: list[float]) -> str:
    ms = [s * 1000 for s in samples_s]
    return (f"{name:<32} n={len(ms):<4} median {statistics.median(ms):7.3f} ms   "
            f"p99 {percentile(ms, 0.99):7.3f} ms   max {max(ms):7.3f} ms")


class Timeline:
    """Arrival times (perf_counter s) of the last R01 and R02 seen by the link."""

    def __init__(self) -> None:
        self.started_s = 0.0
        self.done_s = 0.0

    def __call__(self, report: Report) -> None:
        if report.code == R_STARTED:
            self.started_s = time.perf_counter()
        elif report.code == R_DONE:
            self.done_s = time.perf_counter()


async def timed(call: Callable[[], Awaitable[object]], timeline: Timeline) -> tuple[float, float]:
    """(round trip s, firmware-side s from R01 to R02 as the host saw them) of one command."""
    start = time.perf_counter()
    await call()
    total = time.perf_counter() - start
    return total, timeline.done_s - timeline.started_s


async def bench(port: str, time_scale: float, queries: int, moves: int) -> None:
    link = FarmbotLink(LinkConfig(port, parameters=P.GENESIS_ENCODERS,
                                  home_at_start=("z", "y", "x"), time_scale=time_scale))
    timeline = Timeline()
    link.add_report_listener(timeline)
    await link.start(timeout_s=30)
    try:
        gantry = Gantry(link, GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-500))
        await gantry.move_to(10, 10, -10)
        runs = [("F82 position query", queries, lambda n: link.get_position()),
                ("G00 1 mm move", moves,
                 lambda n: gantry.move_to(11.0 if n % 2 == 0 else 10.0, 10, -10))]
        for name, count, make in runs:
            totals, inside = [], []
            for n in range(count + WARM_UP):
                total, firmware = await timed(lambda n=n, make=make: make(n), timeline)
                if n >= WARM_UP:
                    totals.append(total)
                    inside.append(firmware)
            print(summary(name + ", round trip", totals))
            print(summary(name + ", R01..R02", inside))
            print(summary(name + ", overhead", [t - f for t, f in zip(totals, inside,
                                                                        strict=True)]))
        firmware_s = move_duration_s([axis_profile(link.parameters, "x", 5)]) / time_scale
        print(f"(the 1 mm move's firmware time is {firmware_s * 1000:.3f} ms at this scale; "
              f"R01..R02 is longer because asyncio's selector waits at least 1 ms per timer)")
        print(f"lost replies {link.stats.lost_replies}, garbled lines {link.stats.garbled_lines}")
    finally:
        await link.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--queries", type=int, default=500, help="F82 round trips to time")
    ap.add_argument("--moves", type=int, default=200, help="1 mm moves to time")
    ap.add_argument("--time-scale", type=float, default=1000.0,
                    help="the emulator's firmware clock speed-up (default 1000)")
    ap.add_argument("--emulator", choices=("process", "thread"), default="process",
                    help="run the emulator as its own process (default) or in a thread")
    args = ap.parse_args()
    print(f"emulator: {args.emulator}, time scale {args.time_scale:g}, "
          f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs")
    if args.emulator == "thread":
        with EmulatorThread(FirmwareEmulator(time_scale=args.time_scale)) as board:
            asyncio.run(bench(board.path, args.time_scale, args.queries, args.moves))
        return
    process = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "farmbot", "emulate",
         "--time-scale", str(args.time_scale)],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert process.stdout is not None
        port = process.stdout.readline().strip()
        if not port:
            raise SystemExit("bench_link: the emulator did not start")
        asyncio.run(bench(port, args.time_scale, args.queries, args.moves))
    finally:
        with contextlib.suppress(ProcessLookupError):
            process.send_signal(signal.SIGTERM)
        process.wait(timeout=10)


if __name__ == "__main__":
    main()
