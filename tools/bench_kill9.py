"""kill -9 at random moments of whole garden sessions, restarted each time, and what the
machine physically did meanwhile.

    .venv/bin/python tools/bench_kill9.py [--seed 1] [--kills 12] [--days 2] [--max-s 420]

The firmware emulator runs in this process (its own thread and event loop, on a pty behind
a stable link path, as a board's /dev/serial/by-id link), with the tool rack and a depth
sensor over a flat canopy attached: it outlives the service, as a Farmduino does. The
service runs as a subprocess, `python -m edge.cli run --config CFG --sim-start T
--sim-auto` (the simulated clock stands still during actions and jumps to the next task
when idle), on a commissioned configuration (`hardware.farmbot = "serial://<link>"`, every
placeholder marked measured, the twin camera with its exact labels), against a mosquitto
the bench starts on a free loopback port. The garden: four plants, `--days` days from
cycle day `--first-day`, each with an irrigation (four doses) and a prune session (four
cuts).

Each start is killed with SIGKILL after a random delay (seeded: `--seed`), drawn uniformly
from `--kill-min-s` to `--kill-max-s` real seconds after the process was spawned, so kills
land in start-up (homing, the tool put back), in doses, cuts, mounts and idle moments
alike. It is restarted at once at the simulated time the last state document gave, until
`--kills` kills are spent; then the last start runs the sessions to their end and is
stopped with SIGTERM. `--max-s` bounds the whole run (real seconds); what is left undone
then is reported as such.

What it counts (physically, from the emulator's hooks, see tools/attack_rig.py for the
exact definitions; and from the journal, read-only at the end):

- kills, restarts
- physical cuts: the rotary motor pin on while the tool went down from above the canopy
  top to below it, with a rotary tool on the UTM (one per entry into the canopy)
- repeated cuts: a second (third, ...) physical cut at the same spot (ends within 10 mm
  in x/y) on the same cycle day (the day the service's state document showed then)
- lost cuts: planned prune actions of the days run that are neither done nor skipped at
  the end (journal `actions`)
- cut journaled wrongly: a prune journaled done with no physical cut at its point that
  day, or a physical cut whose prune is not journaled done
- moves with a tool lowered: x/y travel with the carriage more than 1 mm below the safe
  height, outside the rack's slide moves
- moves with the blade on: x/y travel while the motor pin is on (homing included); and
  with the valve open
- starts that needed an operator: a start whose state documents (after it reached a
  working state) showed `operator_needed`, or that ended in a state with it set, or that
  exited by itself with a non-zero status
- doses given twice: a second valve opening with the nozzle over the same plant on the
  same cycle day (valve pin), and journal `doses` rows beyond one per plant and day
- doses not given: planned irrigations not journaled done (a dose a kill interrupted is
  never given again: over-watering is the worse error)

The service's link takes the pty for a real board (time scale 1) while the emulator's
clock runs `--time-scale` times faster, so the firmware's pin guards trip after host
waits that many times shorter than on a machine.

Units: seconds are real seconds unless said to be simulated; positions are gantry mm.
Loopback only; everything lives in a temporary folder (kept with `--keep DIR`). No
timings are asserted: the figures are counts.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drivers.farmbot.pty_server import EmulatorThread  # noqa: E402
from edge.app.config import load_config  # noqa: E402
from tools.attack_rig import (  # noqa: E402
    BERLIN_SUMMER,
    PLACEMENT,
    PLANT_MM,
    SAME_SPOT_MM,
    Mosquitto,
    MqttWatch,
    PhysicalWatch,
    free_port,
    garden_toml,
    journal_rows,
    moves,
    nearest,
    plant_spot_mm,
    start_board,
    wait_for,
)

WORKING = frozenset({"idle", "irrigating", "sensing", "planning", "pruning", "paused"})


@dataclass
class Start:
    """One start of the service: when (monotonic s), how it ended, what it showed."""

    number: int
    sim_start: str
    spawned_s: float
    ended_s: float | None = None
    how: str = "running"  # killed | exited | stopped | running
    returncode: int | None = None
    operator_needed: list[str] = field(default_factory=list)
    last_state: dict[str, Any] | None = None

    @property
    def needed_operator(self) -> bool:
        """Whether this start needed an operator (see the module docstring)."""
        exited_badly = self.how == "exited" and self.returncode not in (0, None)
        ended_needing = bool(self.last_state and self.last_state.get("operator_needed"))
        return exited_badly or ended_needing or bool(self.operator_needed)


@dataclass
class Run:
    """The whole bench run."""

    starts: list[Start] = field(default_factory=list)
    kills: int = 0
    timed_out: bool = False
    finished: bool = False


def first_sim_start(first_day: int) -> str:
    """Cycle day `first_day` (from 2026-05-01) at 08:59 Berlin summer time, ISO 8601."""
    start = dt.datetime(2026, 5, 1, 8, 59, tzinfo=BERLIN_SUMMER) + dt.timedelta(days=first_day)
    return start.isoformat()


def spawn(config_path: Path, sim_start: str, log_path: Path) -> subprocess.Popen[bytes]:
    """The service as systemd would run it, on the simulated clock from `sim_start`."""
    log = log_path.open("ab")
    log.write(f"\n===== start at {sim_start} =====\n".encode())
    log.flush()
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "edge.cli", "-v", "run", "--config", str(config_path),
             "--sim-start", sim_start, "--sim-auto"],
            cwd=ROOT, stdout=log, stderr=log, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    finally:
        log.close()


def through(watch: MqttWatch, last_day: int, after_s: float) -> bool:
    """Whether the sessions are through: the last day's summary, or a state of a later day."""
    for _, doc in watch.events(after_s):
        if doc.get("type") == "day summary" and doc.get("day") == last_day:
            return True
    return any(isinstance(doc.get("cycle_day"), int) and doc["cycle_day"] > last_day
               for _, doc in watch.states(after_s))


def resume_at(watch: MqttWatch, fallback: str) -> str:
    """The simulated time of the last state document (where a restart carries on)."""
    states = watch.states()
    for _, doc in reversed(states):
        at = doc.get("at")
        if isinstance(at, str):
            return at
    return fallback


def observe_start(start: Start, watch: MqttWatch) -> None:
    """What the start's state documents showed (once it reached a working state)."""
    until = start.ended_s if start.ended_s is not None else math.inf
    working = False
    for at_s, doc in watch.states(start.spawned_s):
        if at_s > until:
            break
        start.last_state = doc
        working = working or doc.get("state") in WORKING
        needed = doc.get("operator_needed")
        if working and needed and needed not in start.operator_needed:
            start.operator_needed.append(str(needed))


def run_starts(args: argparse.Namespace, config_path: Path, watch: MqttWatch,
               log_path: Path, rng: random.Random) -> Run:
    """Start, kill and restart the service until the kills are spent and the sessions are
    through (or --max-s passed)."""
    run = Run()
    deadline = time.monotonic() + args.max_s
    last_day = args.first_day + args.days - 1
    bench_start = time.monotonic()
    sim_start = first_sim_start(args.first_day)
    while True:
        start = Start(len(run.starts) + 1, sim_start, time.monotonic())
        run.starts.append(start)
        proc = spawn(config_path, sim_start, log_path)
        kill = run.kills < args.kills
        delay_s = rng.uniform(args.kill_min_s, args.kill_max_s) if kill else math.inf
        kill_at = start.spawned_s + delay_s

        def settled(proc: subprocess.Popen[bytes] = proc, kill_at: float = kill_at) -> bool:
            return (proc.poll() is not None or time.monotonic() >= kill_at
                    or through(watch, last_day, bench_start))

        wait_for(settled, max(0.0, min(kill_at, deadline) - time.monotonic()), 0.02)
        if proc.poll() is not None:
            start.how, start.returncode = "exited", proc.returncode
        elif through(watch, last_day, bench_start) or time.monotonic() >= deadline:
            run.finished = through(watch, last_day, bench_start)
            run.timed_out = not run.finished
            proc.send_signal(signal.SIGTERM)
            try:
                start.returncode = proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                start.returncode = proc.wait()
            start.how = "stopped"
        else:
            proc.kill()
            start.returncode = proc.wait()
            start.how = "killed"
            run.kills += 1
        start.ended_s = time.monotonic()
        time.sleep(0.3)  # the broker delivers what the dead process sent last
        observe_start(start, watch)
        print(f"  start {start.number:2d} at {sim_start}: {start.how} after "
              f"{start.ended_s - start.spawned_s:5.1f} s"
              + (f" (exit {start.returncode})" if start.how == "exited" else ""), flush=True)
        if start.how == "stopped":
            return run
        if time.monotonic() >= deadline:  # it exited by itself, once too often
            run.timed_out = True
            return run
        sim_start = resume_at(watch, sim_start)


def day_at(watch: MqttWatch, at_s: float) -> int | None:
    """The cycle day the service's last state document before `at_s` showed."""
    day = None
    for received_s, doc in watch.states():
        if received_s > at_s:
            break
        if isinstance(doc.get("cycle_day"), int):
            day = doc["cycle_day"]
    return day


def figures(run: Run, physical: PhysicalWatch, watch: MqttWatch, journal: Path,
            days: range, kills_asked: int) -> dict[str, Any]:
    """Every figure the bench prints (see the module docstring)."""
    actions = journal_rows(journal, "actions") if journal.exists() else []
    doses_table = journal_rows(journal, "doses") if journal.exists() else []
    prunes = [a for a in actions if a["action"] == "prune" and a["day"] in days]
    irrigations = [a for a in actions if a["action"] == "irrigate" and a["day"] in days]
    # physical cuts, by day and spot
    planned: dict[int, dict[str, tuple[float, float]]] = {}
    for row in prunes:
        point = json.loads(row["plan"])["point_cm"]
        planned.setdefault(row["day"], {})[row["key"]] = plant_spot_mm((point[0], point[1]))
    cut_spots: dict[tuple[int | None, str], int] = Counter()
    unplanned = 0
    for cut in physical.cuts():
        day = day_at(watch, cut.at_s)
        key = nearest(cut.end[:2], planned.get(day, {}) if day is not None else {},
                      SAME_SPOT_MM)
        if key is None:
            unplanned += 1
            key = f"({cut.end[0]:.0f}, {cut.end[1]:.0f})"
        cut_spots[(day, key)] += 1
    repeated = sum(n - 1 for n in cut_spots.values() if n > 1)
    done_keys = {r["key"] for r in prunes if r["status"] == "done"}
    cut_keys = {key for (_, key) in cut_spots}
    wrongly = len(done_keys - cut_keys) + len(cut_keys & {r["key"] for r in prunes} - done_keys)
    lost = [r["key"] for r in prunes if r["status"] not in ("done", "skipped")]
    # doses, by day and plant
    plants = {p["id"]: plant_spot_mm((p["x_cm"], p["y_cm"])) for p in PLACEMENT["plants"]}
    dose_count: Counter[tuple[int | None, str]] = Counter()
    stray = 0
    for dose in physical.nozzle_doses():
        plant = nearest(dose.at_mm[:2], plants, PLANT_MM)
        if plant is None:
            stray += 1
            continue
        dose_count[(day_at(watch, dose.opened_s), plant)] += 1
    twice_valve = sum(n - 1 for n in dose_count.values() if n > 1)
    journal_doses = Counter((r["day"], r["plant"]) for r in doses_table if r["day"] in days)
    twice_journal = sum(n - 1 for n in journal_doses.values() if n > 1)
    not_given = [r["key"] for r in irrigations if r["status"] != "done"]
    restarts = len(run.starts) - 1
    operator = [s.number for s in run.starts if s.needed_operator]
    exited = [s.number for s in run.starts if s.how == "exited"]
    return {
        "kills": run.kills, "kills_asked": kills_asked, "restarts": restarts,
        "finished": run.finished, "timed_out": run.timed_out,
        "final_exit": run.starts[-1].returncode,
        "planned_cuts": len(prunes), "physical_cuts": sum(cut_spots.values()),
        "repeated_cuts": repeated, "cuts_off_plan": unplanned, "lost_cuts": len(lost),
        "lost_cut_keys": lost, "cuts_journaled_wrongly": wrongly,
        "lowered_moves": moves(physical.lowered_moves()),
        "blade_on_moves": moves(physical.blade_moves()),
        "blade_on_homing": moves([s for s in physical.blade_moves() if s.homing]),
        "valve_open_moves": moves(physical.valve_moves()),
        "starts_needing_operator": len(operator), "operator_starts": operator,
        "operator_reasons": sorted({r for s in run.starts for r in s.operator_needed}),
        "exited_by_itself": exited,
        "planned_doses": len(irrigations), "valve_doses": sum(dose_count.values()),
        "stray_valve_openings": stray, "doses_twice_valve": twice_valve,
        "doses_twice_journal": twice_journal, "doses_not_given": len(not_given),
    }


def print_table(found: dict[str, Any], seed: int) -> None:
    """The figures as a readable table."""
    rows = [
        ("kills (SIGKILL)", found["kills"] if found["kills"] == found["kills_asked"] else
         f"{found['kills']} (of {found['kills_asked']}: the sessions were through first)"),
        ("restarts", found["restarts"]),
        ("sessions through", "yes" if found["finished"] else "no (--max-s)"),
        ("planned cuts", found["planned_cuts"]),
        ("physical cuts", found["physical_cuts"]),
        ("repeated cuts (same spot, same day)", found["repeated_cuts"]),
        ("physical cuts off every plan", found["cuts_off_plan"]),
        ("lost cuts (not done/skipped at the end)", found["lost_cuts"]),
        ("cuts journaled wrongly", found["cuts_journaled_wrongly"]),
        ("moves with a tool lowered", found["lowered_moves"]),
        ("moves with the blade on (homing too)", found["blade_on_moves"]),
        ("  of them homing", found["blade_on_homing"]),
        ("moves with the valve open", found["valve_open_moves"]),
        ("starts that needed an operator", found["starts_needing_operator"]),
        ("planned doses", found["planned_doses"]),
        ("doses by the valve pin", found["valve_doses"]),
        ("doses given twice (valve pin)", found["doses_twice_valve"]),
        ("doses given twice (journal)", found["doses_twice_journal"]),
        ("doses not given (interrupted, never twice)", found["doses_not_given"]),
        ("final stop's exit status", found["final_exit"]),
    ]
    width = max(len(name) for name, _ in rows)
    print(f"\nbench_kill9 seed {seed}")
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")
    if found["lost_cut_keys"]:
        print(f"  lost: {', '.join(found['lost_cut_keys'])}")
    if found["operator_reasons"]:
        print("  operator_needed seen: " + " | ".join(found["operator_reasons"]))
    if found["exited_by_itself"]:
        print(f"  starts that exited by themselves: {found['exited_by_itself']}")


def summary_line(found: dict[str, Any], seed: int) -> str:
    """The one-line summary."""
    return (f"kill9 seed={seed}: kills={found['kills']} restarts={found['restarts']} "
            f"cuts={found['physical_cuts']}/{found['planned_cuts']} "
            f"repeated={found['repeated_cuts']} lost={found['lost_cuts']} "
            f"journaled_wrongly={found['cuts_journaled_wrongly']} "
            f"lowered_moves={found['lowered_moves']} blade_on_moves={found['blade_on_moves']} "
            f"operator_starts={found['starts_needing_operator']} "
            f"doses_twice={found['doses_twice_valve'] + found['doses_twice_journal']} "
            f"doses_not_given={found['doses_not_given']}"
            + ("" if found["finished"] else " (NOT THROUGH: --max-s reached)"))


def bench(args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    """One whole run in `folder`; its figures."""
    rng = random.Random(args.seed)
    port = free_port()
    broker = Mosquitto(folder / "broker", port)
    broker.start()
    watch = MqttWatch(port)
    link = folder / "ttyFARMBOT"
    board: EmulatorThread | None = None
    try:
        watch.start()
        config_path = folder / "config.toml"
        config_path.write_text(garden_toml(
            folder / "data", farmbot=f"serial://{link}", mqtt_port=port,
            prune_first_day=args.first_day, prune_every_days=1))
        config = load_config(config_path, env={})
        board, physical = start_board(config, link, args.time_scale,
                                      reset_on_open=args.reset_on_open)
        run = run_starts(args, config_path, watch, folder / "service.log", rng)
        time.sleep(0.2)
        days = range(args.first_day, args.first_day + args.days)
        return figures(run, physical, watch, config.journal_path, days, args.kills)
    finally:
        watch.stop()
        if board is not None:
            board.stop()
        broker.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="kill -9 the garden service at random moments of whole sessions and "
                    "count what the machine physically did (see the module docstring)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the kill moments (default 1)")
    parser.add_argument("--kills", type=int, default=12, help="SIGKILLs to deliver (default 12)")
    parser.add_argument("--days", type=int, default=2,
                        help="cycle days to run, each an irrigation and a prune session "
                             "(default 2)")
    parser.add_argument("--first-day", type=int, default=30, help="first cycle day (default 30)")
    parser.add_argument("--kill-min-s", type=float, default=0.3,
                        help="earliest kill after a spawn, real s (default 0.3)")
    parser.add_argument("--kill-max-s", type=float, default=4.0,
                        help="latest kill after a spawn, real s (default 4)")
    parser.add_argument("--time-scale", type=float, default=100.0,
                        help="the emulator's firmware clock speed-up (default 100)")
    parser.add_argument("--reset-on-open", action="store_true",
                        help="the board reboots on every open of the port (a Mega's DTR "
                             "auto-reset); default off: a host that dies leaves the board "
                             "as it was, the worse case")
    parser.add_argument("--max-s", type=float, default=420.0,
                        help="bound on the whole run, real s (default 420)")
    parser.add_argument("--keep", type=Path, help="keep the run's folder (config, journal, "
                                                  "service.log) here")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    args = parser.parse_args(argv)
    if args.kills < 0 or args.days < 1:
        parser.error("--kills must be >= 0 and --days >= 1")
    if not 0 < args.kill_min_s <= args.kill_max_s:
        parser.error("need 0 < --kill-min-s <= --kill-max-s")
    if args.max_s <= 0 or args.time_scale <= 0:
        parser.error("--max-s and --time-scale must be > 0")
    started = time.monotonic()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        found = bench(args, args.keep)
    else:
        with tempfile.TemporaryDirectory(prefix="bench-kill9-") as tmp:
            found = bench(args, Path(tmp))
    found["wall_s"] = round(time.monotonic() - started, 1)
    print_table(found, args.seed)
    print(summary_line(found, args.seed) + f" wall={found['wall_s']:.0f}s")
    if args.json:
        args.json.write_text(json.dumps(found, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
