"""`polyprune run | demo | check-config | journal`: the service and its companions.

    polyprune run --config FILE [--sim-start ISO (--sim-rate R | --sim-auto)]
    polyprune demo [--days 60] [--tool rotary|shears] [--out DIR]   the twin, both halves
    polyprune check-config FILE                  exit 0 when valid, else the errors, exit 2
    polyprune commission FILE [--step S ...]     measure and write what a first start needs
    polyprune report (--config FILE | --db FILE) --out DIR [--images DIR] [--cycle N]
                     [--from-day A] [--to-day B]  a garden's report (Table II, Fig. 4, Fig. 1)
    polyprune journal list (--config FILE | --db FILE) [--table T] [--day N]
    polyprune journal export (--config FILE | --db FILE) --table T --format csv|json [-o OUT]
    polyprune journal new-cycle --config FILE    a damaged or empty journal moved aside

`run` and `check-config` refuse a damaged journal, and an empty one where the data folder
shows an existing garden (archived images): restore it from a backup, or start a new cycle
on purpose with `journal new-cycle` (the journal is renamed, never deleted).

`--sim-start` / `--sim-rate` run the service on a simulated clock (from that time, R
simulated seconds per real second); `--sim-auto` makes it jump from task to task (the
digital-twin demo runs a 60-day cycle that way); the tests use them.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import sqlite3
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from edge.app.clock import SimClock
from edge.app.commissioning import COMMISSION_STEPS
from edge.app.config import AppConfig, load_config
from edge.app.journal import TABLES, Journal
from edge.app.journal_check import inspect_journal, start_new_cycle, what_to_do
from edge.errors import UserError

if TYPE_CHECKING:
    from edge.app.garden_report import Rectifier


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add run, check-config and journal."""
    run = subparsers.add_parser("run", help="run the garden service",
                                description="run the garden service (systemd: Type=notify)")
    run.add_argument("--config", required=True, type=Path, help="the TOML configuration")
    run.add_argument("--sim-start", help="simulated clock start (ISO 8601 with a zone)")
    run.add_argument("--sim-rate", type=float, default=1.0,
                     help="simulated seconds per real second (with --sim-start)")
    run.add_argument("--sim-auto", action="store_true",
                     help="with --sim-start: time stands still during actions and jumps to "
                          "the next scheduled task when idle (a whole cycle in minutes)")
    run.set_defaults(func=_run)

    demo = subparsers.add_parser(
        "demo", help="a garden cycle on the digital twin, unpruned beside pruned, with a report",
        description="Two identical bed halves from the paper's seed placement run through the "
                    "real application on the twin (firmware emulator, mock GPIO, twin cameras, "
                    "a simulated garden the tools water and cut); writes a report folder.")
    demo.add_argument("--days", type=int, default=60, help="last day of the cycle to run")
    demo.add_argument("--start-day", type=int, default=1,
                      help="first day the service runs (the garden grows by the protocol "
                           "before it)")
    demo.add_argument("--tool", choices=("rotary", "shears"), default="rotary",
                      help="the pruning tool of the pruned half")
    demo.add_argument("--out", type=Path, default=Path("out/demo"), help="report folder")
    demo.add_argument("--first-prune-day", type=int, default=30,
                      help="the first day the pruned half prunes")
    demo.add_argument("--prune-every", type=int, default=5, help="days between prune sessions")
    demo.add_argument("--no-servo", action="store_true", help="cut at the planned points")
    demo.add_argument("--seed", type=int, default=1, help="the garden's seed (cycle number)")
    demo.add_argument("--tracker", choices=("bfs", "kmeans", "mixed"), default="kmeans",
                      help="bounding-disk tracker of the pipeline (default kmeans)")
    demo.add_argument("--cuts-per-plant", choices=("one", "per-window"), default="one",
                      help="a plant named in several sector windows on a prune day: cut once"
                           " (default) or once per window")
    demo.add_argument("--over-representation", choices=("canopy", "normalised"),
                      default="canopy",
                      help="the policy's 17 %% test on raw canopy shares (default) or on the"
                           " size-normalised v_i")
    demo.add_argument("--reach-cm", type=float,
                      help="how far from its tip the tool takes leaves in the world "
                           "(default: rotary 4, shears 2)")
    demo.add_argument("--take-probability", type=float,
                      help="chance that a reached leaf is cut (default: rotary 0.8, "
                           "shears 0.7)")
    demo.add_argument("--recovery-days", type=int,
                      help="days a plant that lost a leaf does not grow (default: rotary 10, "
                           "shears 0)")
    demo.set_defaults(func=_demo)

    check = subparsers.add_parser(
        "check-config", help="validate a configuration file as `run` would",
        description="Check a configuration as `polyprune run` would, without opening any "
                    "hardware: the file's keys and values, the placement and parameter set, "
                    "the model files and their cards, the cameras and the FarmBot port. "
                    "Lists what is still to be measured before the machine may move (not "
                    "commissioned). Exit 0 when `run` can start, else 2 with every problem.")
    check.add_argument("file", type=Path, help="the TOML configuration")
    check.set_defaults(func=_check)

    commission = subparsers.add_parser(
        "commission", help="measure what a first start needs and write it into the config",
        description="Guided steps on the machine (stop the service first: the FarmBot's "
                    "port is opened exclusively): the bed halves' origins and the tool slots "
                    "(jog the gantry, confirm, record), the overhead camera's marks, the "
                    "depth sensor's curve (measured pairs) and the nozzle's flow (a dose "
                    "into a measuring cup). Each step writes into the file when done (a "
                    "backup beside it first); `polyprune check-config` then says what is "
                    "left.")
    commission.add_argument("config", type=Path, help="the TOML configuration to write into")
    commission.add_argument("--step", action="append", choices=COMMISSION_STEPS,
                            dest="steps",
                            help="run this step (repeat for more; default: the steps still "
                                 "missing, all of them on the emulator)")
    commission.add_argument("--captures", type=Path, default=Path("commission-captures"),
                            help="folder for the overhead captures of the camera step "
                                 "(default commission-captures)")
    commission.set_defaults(func=_commission)

    report = subparsers.add_parser(
        "report", help="a garden's report from its journal and archived captures",
        description="The paper's figures for a real garden, as the demo writes them: Table "
                    "II (the last day's share per type beside the paper's 1L and 1R), "
                    "coverage and diversity over the cycle (Fig. 4) with the prune days and "
                    "the water given, overhead captures with the tracked disks and the cut "
                    "points (Fig. 1), and every prune and dose, for one cycle and any range "
                    "of days. The service may be running meanwhile.")
    where = report.add_mutually_exclusive_group(required=True)
    where.add_argument("--config", type=Path,
                       help="the service's configuration: its journal, its image archive "
                            "and its camera calibration (captures drawn in the bed's frame)")
    where.add_argument("--db", type=Path, help="the journal file (a copy will do)")
    report.add_argument("--images", type=Path,
                        help="the archived captures' folder, when they are no longer where "
                             "the journal says (default: the config's camera.archive_dir)")
    report.add_argument("--out", type=Path, required=True, help="report folder")
    report.add_argument("--cycle", type=int, help="the cycle (default: the latest)")
    report.add_argument("--from-day", type=int, help="first day (default: the cycle's first)")
    report.add_argument("--to-day", type=int, help="last day (default: the cycle's last)")
    report.add_argument("--overlay-day", type=int, action="append", dest="overlay_days",
                        help="draw this day's capture (repeat; default: days 20, 30 and 40, "
                             "or three days spread over the range)")
    report.set_defaults(func=_report)

    journal = subparsers.add_parser("journal", help="list and export the garden journal")
    sub = journal.add_subparsers(dest="journal_command", required=True,
                                 parser_class=type(journal))
    for name in ("list", "export"):
        p = sub.add_parser(name, help=f"{name} journal rows")
        where = p.add_mutually_exclusive_group(required=True)
        where.add_argument("--config", type=Path, help="find the journal from the config")
        where.add_argument("--db", type=Path, help="the journal file")
        p.add_argument("--table", choices=TABLES, required=name == "export",
                       help="the journal table" + (" (default: each table's row count)"
                                                   if name == "list" else ""))
        p.add_argument("--cycle", type=int, help="only this cycle (default: all)")
        p.add_argument("--day", type=int, help="only this cycle day (default: all)")
        if name == "export":
            p.add_argument("--format", choices=("csv", "json"), default="csv",
                           help="output format")
            p.add_argument("-o", "--output", type=Path, help="file (default: stdout)")
        p.set_defaults(func=_journal)
    fresh = sub.add_parser(
        "new-cycle", help="move a damaged or empty journal aside, start an empty one",
        description="With the service stopped: rename the journal (and its -wal / -shm) "
                    "to <name>.damaged-<UTC time>, nothing deleted, and start an empty "
                    "journal that `run` accepts beside the images of an existing garden. "
                    "The days already done are then unknown to the service: today's tasks "
                    "run again. A sound journal with rows is left alone.")
    fresh.add_argument("--config", type=Path, required=True, help="the TOML configuration")
    fresh.set_defaults(func=_new_cycle)


def _run(args: argparse.Namespace) -> int:
    from edge.app.service import run_service

    config = load_config(args.config)
    if args.sim_start:
        try:
            start = dt.datetime.fromisoformat(args.sim_start)
        except ValueError:
            raise UserError(f"--sim-start: not an ISO 8601 time: {args.sim_start!r}") from None
        if start.tzinfo is None:
            raise UserError("--sim-start needs a time zone (e.g. 2026-05-01T08:59:00+02:00)")
        if args.sim_rate < 0:
            raise UserError("--sim-rate must be >= 0")

        async def main() -> int:
            clock = SimClock(start, 0.0, auto_advance=True) if args.sim_auto else \
                SimClock(start, args.sim_rate)
            return await run_service(config, clock=clock, base_dir=args.config.parent,
                                     config_file=args.config)

        return asyncio.run(main())
    return asyncio.run(run_service(config, base_dir=args.config.parent,
                                   config_file=args.config))


def _demo(args: argparse.Namespace) -> int:
    import time

    from edge.app.demo import DemoOptions, run_demo
    from edge.app.demo_report import write_report
    from edge.app.garden_report import defined_diversity, fmt_figure

    try:
        args.out.mkdir(parents=True, exist_ok=True)
        probe = args.out / ".polyprune-write-check"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"--out {args.out}: cannot write the report there"
                        f" ({exc.strerror or exc})") from None
    options = DemoOptions(days=args.days, start_day=args.start_day, tool=args.tool,
                          out=args.out, first_prune_day=args.first_prune_day,
                          prune_every_days=args.prune_every, servo=not args.no_servo,
                          seed=args.seed, tracker=args.tracker, reach_cm=args.reach_cm,
                          take_probability=args.take_probability,
                          recovery_days=args.recovery_days,
                          cuts_per_plant=args.cuts_per_plant,
                          over_representation=args.over_representation)
    t0 = time.perf_counter()

    def progress(runs: list) -> None:
        parts = []
        for run in runs:
            last = next((e for e in reversed(run.events) if e["type"] == "state estimated"),
                        None)
            cuts = sum(1 for e in run.events if e["type"] == "pruned")
            figures = "no estimate yet"
            if last:
                diversity = fmt_figure(defined_diversity(last["coverage"], last["diversity"]),
                                       digits=2)
                figures = f"coverage {last['coverage']:.2f} diversity {diversity}"
            parts.append(f"{run.name}: {figures}" + (f", {cuts} cuts" if cuts else ""))
        day = min(r.done_day for r in runs)
        print(f"[{time.perf_counter() - t0:5.0f} s] day {day:2d}/{args.days}  "
              + " | ".join(parts), file=sys.stderr, flush=True)

    run = asyncio.run(run_demo(options, progress))
    summary = write_report(run)
    print(f"demo done in {run.seconds:.0f} s: {summary}")
    return 0


def _commission(args: argparse.Namespace) -> int:
    from drivers.camera.sources import open_camera
    from edge.app.commission import ConfigFile, ConsolePrompt, commission, default_steps
    from edge.app.commissioning import missing_measurements

    file = ConfigFile(args.config)
    steps = args.steps or default_steps(file.config)
    if not steps:
        print(f"{args.config}: commissioned already (name a --step to measure again)")
        return 0
    camera = None
    if "camera" in steps and file.config.camera.source != "twin":
        settings = file.config.camera
        auth = (settings.username, settings.password or "") if settings.username else None
        camera = open_camera(settings.source, timeout_s=settings.timeout_s,
                             max_age_s=settings.max_age_s, auth=auth)
    written = asyncio.run(commission(file, steps, ConsolePrompt(), captures_dir=args.captures,
                                     camera=camera))
    if file.backup is not None:
        print(f"the file as it was: {file.backup}")
    print(f"written: {', '.join(written) or 'nothing'}")
    missing = missing_measurements(file.config)
    if missing:
        print("still to measure:\n" + "\n".join(f"  {line}" for line in missing))
        return 1
    print(f"{args.config}: commissioned; `polyprune check-config {args.config}`, then "
          "start the service")
    return 0


def _report(args: argparse.Namespace) -> int:
    from edge.app.garden_report import collect_journal, write_garden_report

    images, rectify, title = args.images, None, "polyprune: a garden's cycle"
    if args.config is not None:
        config = load_config(args.config)
        path = config.journal_path
        images = images or config.data_path(config.camera.archive_dir)
        title = f"polyprune: garden {config.garden.id}"
        rectify = _rectifier(config)
    else:
        path = args.db
    _check_journal(path, args.config)
    try:
        half = collect_journal(path, "garden", cycle=args.cycle, first_day=args.from_day,
                               last_day=args.to_day, images_dir=images)
    except sqlite3.DatabaseError as exc:
        raise UserError(f"{path}: {exc}") from None
    try:
        summary = write_garden_report(half, args.out, title=title,
                                      overlay_on=args.overlay_days, rectify=rectify)
    except OSError as exc:
        raise UserError(f"--out {args.out}: cannot write the report there "
                        f"({exc.strerror or exc})") from None
    print(f"report of cycle {half.cycle}, days {min(half.disks | half.pipeline)}-"
          f"{half.last_day()}: {summary}")
    return 0


def _rectifier(config: AppConfig) -> Rectifier | None:
    """Captures warped into the bed half's frame, as the pipeline saw them (None when the
    camera has no calibration: its captures are in that frame already)."""
    calibration = config.camera.calibration
    if calibration is None:
        return None
    from edge.perception.rectify import rectify

    fitted = calibration.fitted()
    half = config.tools.halves[config.garden.half]
    px_per_cm = config.camera.px_per_cm

    def warp(image: Any, state: Any) -> Any:
        bed = state.placement.bed
        return rectify(image, fitted, (half.origin_x_mm, half.origin_y_mm),
                       (bed.width_cm, bed.height_cm), px_per_cm)

    return warp


def _check(args: argparse.Namespace) -> int:
    from edge.app.preflight import preflight

    config = load_config(args.file)
    problems, notes = preflight(config, args.file.parent, args.file)
    if problems:
        raise UserError("\n".join(f"{args.file}: {problem}" for problem in problems))
    for note in notes:
        print(f"{args.file}: {note}")
    commissioned = not any(note.startswith("not commissioned") for note in notes)
    print(f"{args.file}: ok (garden {config.garden.id}, cycle {config.garden.cycle} from "
          f"{config.garden.cycle_start}, farmbot {config.hardware.farmbot} "
          f"({config.hardware.firmware.preset}), camera {config.camera.source}"
          f"{'' if commissioned else '; not commissioned: the service will not move it'})")
    return 0


def _journal(args: argparse.Namespace) -> int:
    path = args.db if args.db is not None else load_config(args.config).journal_path
    _check_journal(path, args.config)
    try:
        return _list_or_export(args, path)
    except sqlite3.DatabaseError as exc:
        raise UserError(f"{path}: {exc}") from None


def _check_journal(path: Path, config_file: Path | None) -> None:
    """UserError when there is no journal at `path`, or a damaged one (opening it, which
    writes, could drop what SQLite skips)."""
    if not path.is_file():
        raise UserError(f"no journal at {path}")
    health = inspect_journal(path)
    if health.state == "damaged":
        way_out = what_to_do(config_file) if config_file is not None else \
            "nothing was read or changed"
        raise UserError(f"{path} is damaged ({health.reason}): {way_out}")


def _list_or_export(args: argparse.Namespace, path: Path) -> int:
    with Journal(path) as journal:
        if args.journal_command == "list":
            if args.table is None:
                for table, count in journal.counts():
                    print(f"{table:8s} {count}")
                return 0
            for row in journal.rows(args.table, args.cycle, args.day):
                print(json.dumps(row, default=str))
            return 0
        text = journal.export(args.table, args.format, args.cycle, args.day)
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
    return 0


def _new_cycle(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    done = start_new_cycle(config)
    path = config.journal_path
    if not done.started:
        print(f"{path}: `run` takes this journal as it is (empty, and nothing in the data "
              "folder shows an earlier garden, or started on purpose already): nothing moved")
        return 0
    if done.aside is not None:
        print(f"moved the journal aside (nothing deleted): {done.aside}")
    print(f"started an empty journal {path}, marked as a new cycle on purpose: `run` will "
          f"take it (garden.cycle is {config.garden.cycle}; raise it in {args.config} if the "
          "bed was sown again)")
    return 0
