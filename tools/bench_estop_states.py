"""E-stop latency in each state of the machine: from `emergency_stop()` on the link to the
moment the firmware emulator is e-stopped, and to the moment the link has the firmware's
own word for it (`R87`).

    .venv/bin/python tools/bench_estop_states.py [--trials 12] [--seed 7] [--json OUT]

The emulator (firmware 6.6.23 as its source behaves: input read only between commands and
in the movement loop) runs at real time (time scale 1) on a pty in its own thread, the
link in this process's event loop. States:

- idle          nothing in flight
- moving        a long G00, the carriage stepping
- move end      a G00 in its last 0.2 s: the carriage has stopped, the firmware prints its
                final reports and reads no input (the E is lost; the link sends it again
                after the R02)
- homing        F11 with encoders (a Genesis), at a random moment of the whole homing;
                split into its moves (the firmware reads its input) and the firmware's
                pauses between them (it does not: the E waits for the next move)
- dosing        a 3.5 s dose as the nozzle gives it: an on write, a wait, an off write
- reading       back-to-back F42 pin reads (the E lands during a command or between)
- dosing (F44)  for comparison: the dose as one 3.5 s F44 pulse, as before (the firmware
                loses an E sent meanwhile; the link sends it again after the R02)

Prints, per state, the trials and the median / p95 / max latency in ms, both to the e-stop
taking effect and to its confirmation. Figures on this shared machine vary with its load.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import functools
import json
import logging
import random
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drivers.farmbot import params as P  # noqa: E402
from drivers.farmbot.codec import Command, Report  # noqa: E402
from drivers.farmbot.emulator import FirmwareEmulator  # noqa: E402
from drivers.farmbot.errors import FarmbotError  # noqa: E402
from drivers.farmbot.gantry import Gantry, GantryLimits  # noqa: E402
from drivers.farmbot.link import FarmbotLink, LinkConfig  # noqa: E402
from drivers.farmbot.pty_server import EmulatorThread  # noqa: E402
from drivers.tools.config import FirmwareOutput, NozzleConfig  # noqa: E402
from drivers.tools.outputs import FirmwareSwitch  # noqa: E402
from drivers.tools.parts import Nozzle  # noqa: E402

LIMITS = GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-500)
VALVE_PIN = 8
DOSE_ML = 200.0  # 3.5 s at the default flow


@dataclass
class Trials:
    """Latencies of one state, ms."""

    effect_ms: list[float] = field(default_factory=list)
    confirm_ms: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, float | int]:
        def stats(values: list[float], name: str) -> dict[str, float]:
            ordered = sorted(values)
            p95 = ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]
            return {f"{name}_median_ms": statistics.median(ordered), f"{name}_p95_ms": p95,
                    f"{name}_max_ms": ordered[-1], f"{name}_mean_ms": statistics.fmean(ordered)}

        return {"trials": len(self.effect_ms), **stats(self.effect_ms, "effect"),
                **stats(self.confirm_ms, "confirm")}


class Bench:
    """The emulator in its thread and a started link to it."""

    def __init__(self, board: EmulatorThread, link: FarmbotLink) -> None:
        self.board = board
        self.link = link
        self.gantry = Gantry(link, LIMITS, require_known_position=False)
        valve = FirmwareSwitch("water valve", FirmwareOutput(pin=VALVE_PIN), self.gantry)
        self.nozzle = Nozzle(valve, NozzleConfig())

    def estops(self) -> int:
        return int(self.board.call(lambda: len(self.board.emulator.estop_times_s)))

    def last_estop_t(self) -> float:
        return float(self.board.call(lambda: self.board.emulator.estop_times_s[-1]))

    def moving(self) -> bool:
        return bool(self.board.call(lambda: self.board.emulator.moving))

    def reads_input(self) -> bool:
        return bool(self.board.call(lambda: self.board.emulator.reads_input))

    def busy(self) -> bool:
        return bool(self.board.call(lambda: self.board.emulator.busy))

    async def until(self, predicate: Callable[[], bool], timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError("the bench did not reach the state it waits for")
            await asyncio.sleep(0.0005)

    async def stop_and_time(self, activity: asyncio.Task[object] | None, trials: Trials) -> bool:
        """emergency_stop() now; record its latencies; let `activity` end; unlock. Whether
        the firmware was reading its input at that moment."""
        reading = self.reads_input()
        before = self.estops()
        asked = time.monotonic()
        self.link.emergency_stop()
        await self.until(lambda: self.estops() > before, timeout_s=30.0)
        trials.effect_ms.append((self.last_estop_t() - asked) * 1000)
        await self.until(lambda: self.link.estop_confirmed, timeout_s=30.0)
        trials.confirm_ms.append((time.monotonic() - asked) * 1000)
        if activity is not None:
            with contextlib.suppress(FarmbotError):
                await activity
        await self.link.unlock()
        return reading


HOMING_START_MM = 300.0


def _on_stopped(stopped: asyncio.Event, report: Report) -> None:
    if report.format() == "R99 stopped":  # the carriage's last step: the move's end begins
        stopped.set()


async def homing_duration_s(bench: Bench) -> float:
    """How long a homing of X from HOMING_START_MM takes on this emulator, s."""
    await bench.gantry.move_to(HOMING_START_MM, 0, 0)
    started = time.monotonic()
    await bench.link.find_home("x")
    return time.monotonic() - started


async def run_state(bench: Bench, state: str, trials: int, rng: random.Random
                    ) -> dict[str, Trials]:
    """Trials of `state`; homing's are split by whether the firmware read its input."""
    result = Trials()
    between = Trials()
    homing_s = await homing_duration_s(bench) if state == "homing" else 0.0
    for _ in range(trials):
        activity: asyncio.Task[object] | None = None
        if state == "idle":
            await asyncio.sleep(rng.uniform(0.0, 0.3))
        elif state == "moving":
            here = (await bench.gantry.position()).x_mm
            target = 100.0 if here > 800 else 1500.0
            activity = asyncio.create_task(bench.gantry.move_to(target, 0, 0))
            await bench.until(bench.moving)
            await asyncio.sleep(rng.uniform(0.0, 3.0))
        elif state == "move end":
            stopped = asyncio.Event()
            remove = bench.link.add_report_listener(functools.partial(_on_stopped, stopped))
            here = (await bench.gantry.position()).x_mm
            activity = asyncio.create_task(bench.gantry.move_to(
                here - 100.0 if here > 800 else here + 100.0, 0, 0))
            await stopped.wait()
            remove()
            await asyncio.sleep(rng.uniform(0.0, 0.15))
        elif state == "homing":
            await bench.gantry.move_to(HOMING_START_MM, 0, 0)
            activity = asyncio.create_task(bench.link.find_home("x"))
            await asyncio.sleep(rng.uniform(0.0, homing_s))
        elif state == "dosing":
            activity = asyncio.create_task(bench.nozzle.dose(DOSE_ML))
            await asyncio.sleep(rng.uniform(0.0, 3.4))
        elif state == "dosing (F44)":
            command = Command.make("F44", P=VALVE_PIN, V=1, W=0, T=3500, M=0)
            activity = asyncio.create_task(bench.link._run(command, kind="pulse",
                                                           timeout_s=6.0))
            await bench.until(bench.busy)
            await asyncio.sleep(rng.uniform(0.0, 3.4))
        elif state == "reading":
            async def reads() -> None:
                while True:
                    await bench.link.read_pin(63)

            activity = asyncio.create_task(reads())
            await asyncio.sleep(rng.uniform(0.05, 0.5))
        else:
            raise ValueError(state)
        if state == "homing" and activity.done():
            await activity  # it finished first (the moment drawn was its very end)
            continue
        reading = await bench.stop_and_time(activity, result)
        if activity is not None and not activity.done():
            activity.cancel()
        if state == "homing" and not reading:
            between.effect_ms.append(result.effect_ms.pop())
            between.confirm_ms.append(result.confirm_ms.pop())
    if state == "homing":
        return {"homing (its moves)": result, "homing (between its moves)": between}
    return {state: result}


STATES = ("idle", "moving", "move end", "homing", "dosing", "reading", "dosing (F44)")


async def main_async(args: argparse.Namespace) -> dict[str, dict[str, float | int]]:
    rng = random.Random(args.seed)
    emulator = FirmwareEmulator(time_scale=1.0)
    with EmulatorThread(emulator) as board:
        link = FarmbotLink(LinkConfig(
            f"serial://{board.path}", parameters=dict(P.GENESIS_ENCODERS),
            home_at_start=("z", "y", "x"), estop_retry_s=0.05, stop_timeout_s=2.0))
        await link.start(timeout_s=120.0)
        bench = Bench(board, link)
        await bench.nozzle.prepare(bench.gantry)
        results: dict[str, dict[str, float | int]] = {}
        for state in args.states:
            for name, trials in (await run_state(bench, state, args.trials, rng)).items():
                if not trials.effect_ms:
                    print(f"{name:27s} n=  0", flush=True)
                    continue
                results[name] = row = trials.summary()
                print(f"{name:27s} n={row['trials']:3d}  in effect: median "
                      f"{row['effect_median_ms']:7.1f}  p95 {row['effect_p95_ms']:7.1f}  max "
                      f"{row['effect_max_ms']:7.1f} ms;  confirmed (R87): median "
                      f"{row['confirm_median_ms']:6.1f}  max {row['confirm_max_ms']:6.1f} ms",
                      flush=True)
        await link.close()
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=12, help="e-stops per state (default 12)")
    parser.add_argument("--seed", type=int, default=7, help="seed of the random moments")
    parser.add_argument("--states", nargs="+", default=list(STATES), choices=STATES,
                        metavar="STATE", help=f"states to measure (default all: {STATES})")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error("--trials must be at least 1")
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    results = asyncio.run(main_async(args))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
