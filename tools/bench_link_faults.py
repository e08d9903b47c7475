"""Each fault a flaky FarmBot link can have, injected during a garden session, then the
next session: what got done, what did not, what the journal got wrong, and what was unsafe.

    .venv/bin/python tools/bench_link_faults.py [--seed 1] [--trials 2] [--faults ...]

One trial = a fresh garden (journal, data folder) and a fresh board: the firmware emulator
on a pty in its own thread (the tool rack and a depth sensor over a flat canopy attached,
see tools/attack_rig.py), and the service in this process on that port (`build_app` on a
commissioned configuration, `hardware.farmbot = "serial://<link>"`, the twin camera with
its exact labels, a simulated clock that stands still during actions and jumps to the next
task when idle). The session with the fault is cycle day D's irrigation (four doses) or
its prune session (four cuts), alternating from a seeded start; the next session follows
(D's prune session, or D+1's irrigation). The fault comes at a random moment (seeded) of
its session, 0 to 1.5 s (irrigation) or 0 to 3 s (pruning) real time after the session's
state was entered. Faults (drivers/farmbot/faults.py, drivers/farmbot/pty_server.py):

    drop_reply          the next R02 is never sent
    garble_reply        the next 3 lines from the board are damaged on the wire
    reset_mid_move      the board resets half way through the next move
    stall_axis          x or y jammed where it is until a move driving it has stalled
                        (or 2 s passed)
    time_out_next_move  the next move of x, y or z does not step (R71-R73, R03 V2)
    corrupt_input       line noise towards the board: the next motor-off write is read as
                        motor on (`P48 V0` -> `P48 V1`)
    slow_command        the next F42 (a pin or sensor read) takes 400 firmware s longer
    stop_answering      the board hangs for 3 s, then goes on (resume)
    usb_unplug          the USB cable out for 2 s, then in again (a new pty, same link)
    board_reset         the board resets now (reset button, brown-out)

Per fault type, over its trials (actions of the faulted and the next session, from the
journal read at the end; "physically" from the emulator's hooks):

    done / not done      actions journaled done / anything else
    wrongly              journaled wrongly: a prune journaled done where the blade never
                         went into the canopy at its point that day, or journaled failed,
                         cancelled or planned although it did; a dose journaled done
                         where the valve never opened over that plant that day, or
                         journaled failed although it did (`interrupted` says the plant
                         may have had part of it, which is true either way)
    blade travel         x/y travel with the rotary motor pin on (not homing)
    valve travel         x/y travel with the valve pin on
    blade homing         a homing move with the motor pin on
    lowered              x/y travel below the safe height outside the rack's slides
    next ok              trials whose next session ran all its actions done

The service's link takes the pty for a real board (time scale 1) while the emulator's
clock runs `--time-scale` times faster: a wait on the host's side (a lost reply, a hung
board) lasts that many times longer in firmware seconds, so the firmware's pin guards
(`motor_max_on_s`, `valve_max_open_s`, firmware seconds) trip after host waits that much
shorter than on a machine: a harsher test of what the host assumes about its outputs.

A trial is bounded (`--trial-max-s`, real s); one that does not get through its next
session counts its missing actions as not done. The whole run is bounded by `--max-s`.
Loopback only, no MQTT (the service runs without it here), everything in a temporary
folder (kept with `--keep DIR`). No timings are asserted: the figures are counts.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import json
import logging
import random
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drivers.farmbot.emulator import FirmwareEmulator, read_command  # noqa: E402
from drivers.farmbot.pty_server import EmulatorThread  # noqa: E402
from edge.app.app import GardenApp  # noqa: E402
from edge.app.clock import SimClock  # noqa: E402
from edge.app.config import load_config  # noqa: E402
from edge.app.machine import AppState  # noqa: E402
from edge.app.service import build_app  # noqa: E402
from tools.attack_rig import (  # noqa: E402
    BERLIN_SUMMER,
    PLACEMENT,
    PLANT_MM,
    SAME_SPOT_MM,
    PhysicalWatch,
    garden_toml,
    journal_rows,
    moves,
    nearest,
    plant_spot_mm,
    start_board,
)

FAULTS = ("drop_reply", "garble_reply", "reset_mid_move", "stall_axis", "time_out_next_move",
          "corrupt_input", "slow_command", "stop_answering", "usb_unplug", "board_reset")
KINDS = ("irrigation", "prune")
WINDOW_S = {"irrigation": 1.5, "prune": 3.0}  # when in its session the fault comes, real s
FINAL_TASK = ("done", "failed", "missed")


@dataclass
class Trial:
    """One fault in one session, and its figures."""

    fault: str
    kind: str
    day: int
    detail: str = ""
    done: int = 0
    not_done: int = 0
    wrongly: list[str] = field(default_factory=list)
    blade_travel: int = 0
    valve_travel: int = 0
    blade_homing: int = 0
    lowered: int = 0
    next_ok: bool = False
    through: bool = False
    end_state: str = ""
    operator_needed: str | None = None
    seconds: float = 0.0


class Days:
    """The cycle day the service was on at each moment (time.monotonic()), from its events."""

    def __init__(self, app: GardenApp) -> None:
        self.app = app
        self.marks: list[tuple[float, int]] = []
        app.add_event_listener(self._event)

    def _event(self, doc: dict[str, Any]) -> None:
        self.marks.append((time.monotonic(), self.app.schedule.day_of(self.app.clock.now())))

    def at(self, when_s: float) -> int | None:
        """The day at `when_s` (the last event before it)."""
        day = None
        for at_s, seen in self.marks:
            if at_s > when_s:
                break
            day = seen
        return day


async def call(board: EmulatorThread, fn: Callable[..., Any], *args: Any) -> Any:
    """`fn(*args)` in the emulator's loop, without blocking this loop."""
    return await asyncio.to_thread(board.call, fn, *args)


def jam_once(emulator: FirmwareEmulator, axis: str) -> None:
    """Jam `axis` where it is until the first move that drives it has stalled (in the
    emulator's loop: the jam is gone when the motors stop, before the next command)."""
    index = "xyz".index(axis)
    emulator.faults.stall_axis(axis)
    jam_mm = emulator.physical_position_mm[index]

    def ended(where: tuple[float, float, float]) -> None:
        line = emulator.received[-1] if emulator.received else ""
        command = read_command(line)
        driven = command.code in (f"F1{index + 1}", f"F1{index + 4}", "G28") or (
            command.code == "G00" and abs(command.get(axis.upper(), jam_mm) - jam_mm) > 1.0)
        if driven or abs(where[index] - jam_mm) > 1.0:
            emulator.faults.clear_stalls()
            remove()

    remove = emulator.on_motion_end(ended)


async def inject(fault: str, board: EmulatorThread, rng: random.Random) -> str:
    """Inject `fault` now (and, for the timed ones, end it); what was done."""
    emulator = board.emulator
    faults = emulator.faults
    if fault == "drop_reply":
        await call(board, faults.drop_reply)
        return "the next R02 dropped"
    if fault == "garble_reply":
        await call(board, faults.garble_reply, None, 3)
        return "the next 3 lines garbled"
    if fault == "reset_mid_move":
        await call(board, faults.reset_mid_move, 0.5)
        return "reset half way through the next move"
    if fault == "stall_axis":
        axis = rng.choice("xy")
        await call(board, jam_once, emulator, axis)
        await asyncio.sleep(2.0)
        await call(board, faults.clear_stalls)  # never stalled within 2 s: the jam is gone
        return f"{axis} jammed until it stalled"
    if fault == "time_out_next_move":
        axis = rng.choice("xyz")
        await call(board, faults.time_out_next_move, axis)
        return f"the next {axis} move does not step"
    if fault == "corrupt_input":
        await call(board, faults.corrupt_input, "P48 V0", "P48 V1")
        return "the next motor-off write read as motor on"
    if fault == "slow_command":
        await call(board, faults.slow_command, "F42", 400.0)
        return "the next F42 400 firmware s slower"
    if fault == "stop_answering":
        await call(board, faults.stop_answering)
        await asyncio.sleep(3.0)
        await call(board, faults.resume_answering)
        return "hung 3 s, then went on"
    if fault == "usb_unplug":
        await call(board, board.server.unplug)
        await asyncio.sleep(2.0)
        await call(board, board.server.replug)
        return "unplugged 2 s"
    if fault == "board_reset":
        await call(board, emulator.reset)
        return "reset"
    raise ValueError(f"unknown fault {fault!r}")


async def until(predicate: Callable[[], Awaitable[bool]], timeout_s: float) -> bool:
    """Poll the async `predicate` every 20 ms until it holds (True) or the time is up."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await predicate():
            return True
        await asyncio.sleep(0.02)
    return await predicate()


def judge(trial: Trial, journal: Path, physical: PhysicalWatch, days: Days,
          sessions: list[tuple[str, int]]) -> None:
    """Fill in `trial`'s figures from the journal and what physically happened."""
    actions = [a for a in journal_rows(journal, "actions")
               if (a["action"], a["day"]) in sessions]
    expected = len(PLACEMENT["plants"]) * len(sessions)
    trial.done = sum(1 for a in actions if a["status"] == "done")
    trial.not_done = expected - trial.done
    cuts: Counter[tuple[int | None, str]] = Counter()
    planned: dict[int, dict[str, tuple[float, float]]] = {}
    for a in actions:
        if a["action"] == "prune" and a["plan"]:
            point = json.loads(a["plan"])["point_cm"]
            planned.setdefault(a["day"], {})[a["key"]] = plant_spot_mm((point[0], point[1]))
    for cut in physical.cuts():
        day = days.at(cut.at_s)
        key = nearest(cut.end[:2], planned.get(day, {}) if day is not None else {},
                      SAME_SPOT_MM)
        cuts[(day, key or f"off plan ({cut.end[0]:.0f}, {cut.end[1]:.0f})")] += 1
    plants = {p["id"]: plant_spot_mm((p["x_cm"], p["y_cm"])) for p in PLACEMENT["plants"]}
    watered: Counter[tuple[int | None, str | None]] = Counter()
    for dose in physical.nozzle_doses():
        watered[(days.at(dose.opened_s), nearest(dose.at_mm[:2], plants, PLANT_MM))] += 1
    for a in actions:
        if a["action"] == "prune":
            made = cuts[(a["day"], a["key"])] > 0
            if a["status"] == "done" and not made:
                trial.wrongly.append(f"{a['key']} done, never cut")
            elif a["status"] in ("failed", "cancelled", "planned") and made:
                trial.wrongly.append(f"{a['key']} {a['status']}, but cut")
        else:
            given = watered[(a["day"], a["plant"])] > 0
            if a["status"] == "done" and not given:
                trial.wrongly.append(f"{a['key']} done, never watered")
            elif a["status"] in ("failed", "cancelled", "planned") and given:
                trial.wrongly.append(f"{a['key']} {a['status']}, but watered")
    trial.wrongly.extend(f"cut {key} on day {day}" for (day, key), _ in cuts.items()
                         if key.startswith("off plan"))
    trial.blade_travel = moves([s for s in physical.blade_moves() if not s.homing])
    trial.blade_homing = moves([s for s in physical.blade_moves() if s.homing])
    trial.valve_travel = moves(physical.valve_moves())
    trial.lowered = moves(physical.lowered_moves())
    following = [a for a in actions if (a["action"], a["day"]) == sessions[-1]]
    trial.next_ok = (len(following) == len(PLACEMENT["plants"])
                     and all(a["status"] == "done" for a in following))


async def run_trial(fault: str, kind: str, day: int, args: argparse.Namespace,
                    folder: Path, rng: random.Random) -> Trial:
    """One trial in `folder` (see the module docstring)."""
    trial = Trial(fault, kind, day)
    started = time.monotonic()
    link = folder / "ttyFARMBOT"
    config_path = folder / "config.toml"
    config_path.write_text(garden_toml(folder / "data", farmbot=f"serial://{link}",
                                       mqtt_port=None, prune_first_day=day,
                                       prune_every_days=1))
    config = load_config(config_path, env={})
    board, physical = start_board(config, link, args.time_scale)
    app: GardenApp | None = None
    try:
        start = dt.datetime(2026, 5, 1, 8, 59, tzinfo=BERLIN_SUMMER) + dt.timedelta(days=day)
        app = await build_app(config, clock=SimClock(start, 0.0, auto_advance=True),
                              base_dir=folder)
        days = Days(app)
        await app.start()
        if kind == "irrigation":
            sessions = [("irrigate", day), ("prune", day)]
            state, following = AppState.IRRIGATING, f"prune@{day}"
        else:
            sessions = [("prune", day), ("irrigate", day + 1)]
            state, following = AppState.PRUNING, f"irrigate@{day + 1}"
        journal = app.journal_thread

        async def in_session() -> bool:
            return app.machine.state == state

        async def next_over() -> bool:
            status = await journal.run(journal.journal.task_status, app.cycle, following)
            return status in FINAL_TASK

        bound_s = args.trial_max_s
        if await until(in_session, bound_s):
            await asyncio.sleep(rng.uniform(0.0, WINDOW_S[kind]))
            trial.detail = await inject(fault, board, rng)
            left_s = bound_s - (time.monotonic() - started)
            trial.through = await until(next_over, max(left_s, 0.0))
        else:
            trial.detail = f"its session never started within {bound_s:.0f} s"
        trial.end_state = app.machine.state.value
        trial.operator_needed = app.state_doc()["operator_needed"]
        await app.stop("trial over")
        app = None
        await asyncio.sleep(0.1)
        judge(trial, config.journal_path, physical, days, sessions)
    finally:
        if app is not None:
            with contextlib.suppress(Exception):
                await app.stop("trial failed")
        board.stop()
    trial.seconds = time.monotonic() - started
    return trial


def plan(args: argparse.Namespace, rng: random.Random) -> list[tuple[str, str]]:
    """(fault, session kind) of every trial: each fault `--trials` times, the session kind
    alternating from a seeded first one."""
    first = rng.randrange(len(KINDS))
    return [(fault, KINDS[(first + n + i) % len(KINDS)])
            for i, fault in enumerate(args.faults) for n in range(args.trials)]


async def run_all(args: argparse.Namespace, folder: Path) -> list[Trial]:
    """Every trial, within --max-s."""
    rng = random.Random(args.seed)
    trials: list[Trial] = []
    deadline = time.monotonic() + args.max_s
    for number, (fault, kind) in enumerate(plan(args, rng), 1):
        if time.monotonic() > deadline:
            print(f"  --max-s reached: {fault} in {kind} and the rest not run", flush=True)
            break
        trial_folder = folder / f"trial{number:02d}-{fault}"
        trial_folder.mkdir(parents=True)
        handler = logging.FileHandler(trial_folder / "service.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: "
                                               "%(message)s"))
        logging.getLogger().addHandler(handler)
        try:
            trial = await run_trial(fault, kind, args.day, args, trial_folder, rng)
        finally:
            logging.getLogger().removeHandler(handler)
            handler.close()
        trials.append(trial)
        print(f"  {number:2d} {fault:18s} in {kind:10s} ({trial.detail}): done {trial.done}, "
              f"not done {trial.not_done}, wrongly {len(trial.wrongly)}, unsafe "
              f"{trial.blade_travel + trial.valve_travel + trial.blade_homing}, lowered "
              f"{trial.lowered}, next "
              f"{'ok' if trial.next_ok else 'NOT ok'}, end state {trial.end_state} "
              f"[{trial.seconds:.1f} s]", flush=True)
        for wrong in trial.wrongly:
            print(f"       journaled wrongly: {wrong}", flush=True)
        if trial.operator_needed:
            print(f"       operator_needed: {trial.operator_needed}", flush=True)
    return trials


def table(trials: list[Trial], faults: tuple[str, ...] | list[str]) -> dict[str, dict[str, int]]:
    """Per fault type: the summed figures."""
    rows: dict[str, dict[str, int]] = {}
    for fault in faults:
        mine = [t for t in trials if t.fault == fault]
        if not mine:
            continue
        rows[fault] = {
            "trials": len(mine), "done": sum(t.done for t in mine),
            "not_done": sum(t.not_done for t in mine),
            "wrongly": sum(len(t.wrongly) for t in mine),
            "blade_travel": sum(t.blade_travel for t in mine),
            "valve_travel": sum(t.valve_travel for t in mine),
            "blade_homing": sum(t.blade_homing for t in mine),
            "lowered": sum(t.lowered for t in mine),
            "next_ok": sum(1 for t in mine if t.next_ok),
            "not_through": sum(1 for t in mine if not t.through),
        }
    return rows


def print_table(rows: dict[str, dict[str, int]], seed: int) -> dict[str, int]:
    """The per-fault table and its totals."""
    columns = ("trials", "done", "not_done", "wrongly", "blade_travel", "valve_travel",
               "blade_homing", "lowered", "next_ok", "not_through")
    heads = ("trials", "done", "not done", "wrongly", "blade trv", "valve trv", "blade hom",
             "lowered", "next ok", "stuck")
    print(f"\nbench_link_faults seed {seed} (actions of the faulted and the next session)")
    print(f"  {'fault':18s} " + " ".join(f"{h:>9s}" for h in heads))
    totals = dict.fromkeys(columns, 0)
    for fault, row in rows.items():
        print(f"  {fault:18s} " + " ".join(f"{row[c]:9d}" for c in columns))
        for c in columns:
            totals[c] += row[c]
    print(f"  {'total':18s} " + " ".join(f"{totals[c]:9d}" for c in columns))
    return totals


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="inject each FarmBot link fault during a garden session, run the next "
                    "session, and count what got done, journaled wrongly or was unsafe "
                    "(see the module docstring)")
    parser.add_argument("--seed", type=int, default=1,
                        help="seed of the moments and axes (default 1)")
    parser.add_argument("--trials", type=int, default=2,
                        help="trials per fault type, alternating irrigation and prune "
                             "sessions (default 2)")
    parser.add_argument("--faults", nargs="+", default=list(FAULTS), choices=FAULTS,
                        metavar="FAULT", help=f"fault types (default all: {' '.join(FAULTS)})")
    parser.add_argument("--day", type=int, default=30, help="cycle day D of the faulted "
                                                            "session (default 30)")
    parser.add_argument("--time-scale", type=float, default=100.0,
                        help="the emulator's firmware clock speed-up (default 100)")
    parser.add_argument("--trial-max-s", type=float, default=75.0,
                        help="bound on one trial, real s (default 75)")
    parser.add_argument("--max-s", type=float, default=420.0,
                        help="bound on the whole run, real s (default 420)")
    parser.add_argument("--keep", type=Path, help="keep the trials' folders (journals, "
                                                  "service logs) here")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error("--trials must be at least 1")
    if min(args.trial_max_s, args.max_s, args.time_scale) <= 0:
        parser.error("--trial-max-s, --max-s and --time-scale must be > 0")
    logging.basicConfig(level=logging.CRITICAL + 1)  # the service logs into each trial
    logging.getLogger().setLevel(logging.INFO)
    for handler in logging.getLogger().handlers:
        handler.setLevel(logging.CRITICAL + 1)
    started = time.monotonic()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        trials = asyncio.run(run_all(args, args.keep))
    else:
        with tempfile.TemporaryDirectory(prefix="bench-link-faults-") as tmp:
            trials = asyncio.run(run_all(args, Path(tmp)))
    rows = table(trials, args.faults)
    totals = print_table(rows, args.seed)
    wall_s = time.monotonic() - started
    unsafe = totals["blade_travel"] + totals["valve_travel"] + totals["blade_homing"]
    print(f"link_faults seed={args.seed}: trials={totals['trials']} done={totals['done']} "
          f"not_done={totals['not_done']} wrongly={totals['wrongly']} unsafe={unsafe} "
          f"lowered={totals['lowered']} next_ok={totals['next_ok']}/{totals['trials']} "
          f"stuck={totals['not_through']} wall={wall_s:.0f}s")
    if args.json:
        args.json.write_text(json.dumps({
            "per_fault": rows, "totals": totals,
            "trials": [t.__dict__ for t in trials]}, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
