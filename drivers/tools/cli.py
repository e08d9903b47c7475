"""`polyprune hw rotary|shears|nozzle|depth`: exercise one part during bring-up.

    polyprune hw rotary --port PORT [--variant NAME] [--run-s S]
                        [--center-cm X Y --point-cm X Y]
        mount the variant, run the motor S seconds at the safe height, stop, return it;
        with a centre and a point: the whole prune sequence
    polyprune hw shears --port PORT [--cut-angle-deg A] [--center-cm X Y --point-cm X Y]
        orient, tilt vertical, close, reopen, stow where the gantry is; or a whole prune
    polyprune hw nozzle --port PORT [--dose-ml ML] [--at-cm X Y]
        open the valve for one dose where the gantry is (nothing mounted: hold a measuring
        jug under the nozzle to check flow_ml_per_s), or water the plant at (X, Y)
    polyprune hw depth --port PORT [--at-cm X Y]
        measure the distance to the canopy (raw reading and cm), over (X, Y) if given
    polyprune hw tool --port PORT [--mounted NAME|none] [--return]
        what the tool verification pin says is on the UTM; `--mounted` names the tool that
        is there (checked with the pin), `--return` then puts it back in its slot

PORT is serial:///dev/serial/by-id/..., a device path, or `emulator` (a firmware emulator
started in-process, with an emulated tool rack and depth sensor: `--emulated-depth-cm`).
`--config FILE` reads a ToolsConfig from TOML (its `[tools]` table, or the whole file);
`--gpio` overrides its gpiozero pin factory. Each prints a line per step as it goes and a
short record at the end (`--json`: the whole record as JSON on stdout, the steps on
stderr), and exits 0, or 1 when the hardware fails (the error on stderr).

These register into the `hw` group that drivers.farmbot.cli creates (`hw gantry`), or
create it when they come first.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import tomllib
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from drivers.farmbot import params as P
from drivers.farmbot.cli import add_machine_arguments, check_port, limits_of
from drivers.farmbot.emulator import EmulatorOptions, Geometry
from drivers.farmbot.errors import FarmbotError, LimitError
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import FarmbotLink, LinkConfig
from drivers.farmbot.pty_server import PtyServer
from drivers.tools.config import ToolsConfig
from drivers.tools.emulation import RackTwin, attach_depth_sensor
from drivers.tools.errors import SequenceFailed, ToolConfigError, ToolError
from drivers.tools.records import STEP_OBSERVER, PartRecord, StepLog, StepRecord
from drivers.tools.toolkit import ToolKit, firmware_parameters, safe_outputs
from edge.errors import UserError

PARTS = ("rotary", "shears", "nozzle", "depth", "tool")
log = logging.getLogger(__name__)


def hw_group(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """The subcommands of `hw`: found when another module made the group, else created."""
    parser = subparsers.choices.get("hw")
    if parser is None:
        text = "exercise hardware during bring-up"
        parser = subparsers.add_parser("hw", help=text, description=text)
        return parser.add_subparsers(dest="hw_command", required=True, parser_class=type(parser))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return parser.add_subparsers(dest="hw_command", required=True, parser_class=type(parser))


def _point(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _positive(text: str) -> float:
    value = _point(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `hw rotary`, `hw shears`, `hw nozzle` and `hw depth` to the polyprune command."""
    hw = hw_group(subparsers)
    helps = {
        "rotary": "mount a rotary pruner, run its motor, return it (or a whole prune)",
        "shears": "orient, tilt, close, reopen and stow the shears (or a whole prune)",
        "nozzle": "give one dose of water (here, nothing mounted; or at a plant with --at-cm)",
        "depth": "measure the distance to the canopy",
        "tool": "say what is on the tool mount; name it, return it to its slot",
    }
    for part in PARTS:
        sub = hw.add_parser(part, help=helps[part], description=helps[part])
        _common(sub)
        if part == "rotary":
            sub.add_argument("--variant", help="rotary variant (default: the x-cutter)")
            sub.add_argument("--run-s", type=_positive, default=1.0,
                             help="motor run time, s (default 1)")
        if part == "shears":
            sub.add_argument("--cut-angle-deg", type=_point, default=90.0,
                             help="blade line, degrees from +x towards +y (default 90)")
        if part in ("rotary", "shears"):
            sub.add_argument("--center-cm", type=_point, nargs=2, metavar=("X", "Y"),
                             help="plant centre in the bed half, cm (with --point-cm: prune)")
            sub.add_argument("--point-cm", type=_point, nargs=2, metavar=("X", "Y"),
                             help="prune point in the bed half, cm")
        if part == "nozzle":
            sub.add_argument("--dose-ml", type=_positive, help="dose, mL (default: configured)")
        if part in ("nozzle", "depth"):
            sub.add_argument("--at-cm", type=_point, nargs=2, metavar=("X", "Y"),
                             help="where in the bed half, cm (default: where the gantry is)")
        if part == "tool":
            sub.add_argument("--mounted", metavar="NAME",
                             help="the tool that is on the mount (a rack tool's name, or "
                                  "'none'); checked with the verification pin")
            sub.add_argument("--return", dest="return_tool", action="store_true",
                             help="then put the named tool back in its slot")
        sub.set_defaults(func=run_hw_part, hw_part=part)
    wiring = hw.add_parser("wiring", help="print which part goes to which pin (markdown)",
                           description="The wiring of the tools, the nozzle and the depth "
                                       "sensor as the configuration gives it; no hardware "
                                       "is opened.")
    wiring.add_argument("--config", type=Path,
                        help="TOML file with a ToolsConfig ([tools] table; default: the "
                             "built-in defaults)")
    wiring.set_defaults(func=run_hw_wiring)


def run_hw_wiring(args: argparse.Namespace) -> int:
    from drivers.tools.wiring import wiring_table_md

    print(wiring_table_md(load_config(args.config, None)))
    return 0


def _common(sub: argparse.ArgumentParser) -> None:
    sub.add_argument("--port", required=True,
                     help="serial:///dev/serial/by-id/..., a device path, or 'emulator'")
    sub.add_argument("--config", type=Path, help="TOML file with a ToolsConfig ([tools] table)")
    sub.add_argument("--gpio", choices=["mock", "lgpio", "rpigpio", "pigpio", "native"],
                     help="gpiozero pin factory for GPIO parts (overrides the config)")
    sub.add_argument("--half", default="left",
                     help="bed half of the cm coordinates (default left)")
    add_machine_arguments(sub)
    sub.add_argument("--emulated-depth-cm", type=_positive, default=20.0,
                     help="with --port emulator: the canopy distance the sensor sees "
                          "(default 20)")


def load_config(path: Path | None, gpio: str | None) -> ToolsConfig:
    """The ToolsConfig from `path` (TOML; `[tools]` or the whole file), defaults without one;
    UserError naming the file and the key at fault."""
    data: dict[str, Any] = {}
    if path is not None:
        try:
            parsed = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise UserError(f"--config {path}: {exc}") from None
        data = parsed.get("tools", parsed)
    if gpio is not None:
        data = {**data, "gpio_factory": gpio}
    try:
        return ToolsConfig.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '(top)'}: {err['msg']}"
            for err in exc.errors()
        )
        raise UserError(f"{path or 'tools config'}: {problems}") from None


def run_hw_part(args: argparse.Namespace) -> int:
    """`hw rotary|shears|nozzle|depth`: 0 on success, 1 when the hardware fails."""
    config = load_config(args.config, args.gpio)
    limits = limits_of(args)
    if args.half not in config.halves:
        raise UserError(f"--half {args.half}: not a configured bed half "
                        f"({sorted(config.halves)})")
    center, point = getattr(args, "center_cm", None), getattr(args, "point_cm", None)
    if (center is None) != (point is None):
        raise UserError("give both --center-cm and --point-cm, or neither")
    variant = getattr(args, "variant", None)
    if variant is not None and variant not in config.rotary.variants:
        raise UserError(f"--variant {variant}: unknown ({sorted(config.rotary.variants)})")
    run_s = getattr(args, "run_s", None)
    if run_s is not None and run_s > config.rotary.motor_max_on_s:
        raise UserError(f"--run-s {run_s:g}: longer than tools.rotary.motor_max_on_s "
                        f"{config.rotary.motor_max_on_s:g} (the motor's pin guard would stop it)")
    mounted = getattr(args, "mounted", None)
    if mounted is not None and mounted != "none" and mounted not in config.slots():
        raise UserError(f"--mounted {mounted}: not a tool of the rack ({sorted(config.slots())}"
                        " or none)")
    if getattr(args, "return_tool", False) and mounted in (None, "none"):
        raise UserError("--return needs --mounted NAME: which tool to put back")
    check_port(args.port)
    parameters = {**P.PRESETS[args.preset], **firmware_parameters(config)}
    out = sys.stderr if args.json else sys.stdout

    def show(what: str, step: StepRecord) -> None:
        print(step_line(step), file=out, flush=True)

    token = STEP_OBSERVER.set(show)
    try:
        record = _run_cancellable(_hw_part(args, config, limits, parameters))
    except SequenceFailed as exc:
        report(args, exc.record.to_dict())
        print(f"polyprune hw {args.hw_part}: {exc}", file=sys.stderr)
        return 1
    except (ToolConfigError, LimitError) as exc:
        raise UserError(str(exc)) from None
    except (FarmbotError, ToolError) as exc:
        print(f"polyprune hw {args.hw_part}: {exc}", file=sys.stderr)
        return 1
    finally:
        STEP_OBSERVER.reset(token)
    report(args, record)
    return 0


def step_line(step: StepRecord) -> str:
    """One printed line for a step: name, ok, duration and its plain details."""
    plain = {k: v for k, v in step.detail.items() if isinstance(v, str | int | float | bool)}
    details = "".join(f" {k}={v:.4g}" if isinstance(v, float) else f" {k}={v}"
                      for k, v in plain.items())
    actions = step.detail.get("actions")
    if actions:
        details += " (" + ", ".join(map(str, actions)) + ")"
    status = "ok" if step.ok else f"FAILED: {step.error}"
    return f"  {step.name}: {status} in {step.duration_s:.2f} s{details}"


def report(args: argparse.Namespace, record: dict[str, Any]) -> None:
    """The record: all of it as JSON with --json, else one short line."""
    if args.json:
        print(json.dumps(record, indent=2))
        return
    what = record.get("part") or record.get("tool") or args.hw_part
    extra = ""
    for key in ("depth_cm", "total_ml", "mounted"):
        if record.get(key) is not None:
            extra += f", {key} {record[key]}"
    error = f": {record['error']}" if record.get("error") else ""
    print(f"hw {args.hw_part} ({what}): {record.get('outcome', 'done')} in "
          f"{record.get('duration_s', 0.0):.1f} s, {len(record.get('steps', ()))} steps"
          f"{extra}{error}")


def _run_cancellable(coroutine: Awaitable[dict[str, Any]]) -> dict[str, Any]:
    """Run `coroutine`; SIGINT / SIGTERM cancel it (so every output is made safe first)."""

    async def main() -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        task = asyncio.ensure_future(coroutine)
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, task.cancel)
        try:
            return await task
        finally:
            for signum in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(signum)

    try:
        return asyncio.run(main())
    except asyncio.CancelledError:
        raise KeyboardInterrupt from None


async def _hw_part(args: argparse.Namespace, config: ToolsConfig, limits: GantryLimits,
                   parameters: dict[int, int]) -> dict[str, Any]:
    async with contextlib.AsyncExitStack() as stack:
        port = args.port
        emulated = port == "emulator"
        server = None
        if emulated:
            geometry = Geometry.for_limits(limits.x_max_mm, limits.y_max_mm, limits.z_soil_mm)
            server = PtyServer(EmulatorOptions(time_scale=args.time_scale,
                                               geometry=geometry).build())
            port = await server.start()
            stack.push_async_callback(server.stop)
        safe_pins, safe_servos = safe_outputs(config)
        link = FarmbotLink(LinkConfig(port, parameters=parameters, time_scale=args.time_scale,
                                      home_at_start=("z", "y", "x"), safe_pins=safe_pins,
                                      safe_servos=safe_servos))
        stack.push_async_callback(link.close)
        out = sys.stderr if args.json else sys.stdout
        print(f"  connect {port}: ...", file=out, flush=True)
        await link.start(timeout_s=args.timeout_s)
        print(f"  connect: firmware {link.version}, homed "
              f"{''.join(sorted(link.known_axes)) or 'nothing'}", file=out, flush=True)
        gantry = Gantry(link, limits)
        tools = ToolKit(gantry, config)
        stack.push_async_callback(tools.shutdown)
        if server is not None:
            twin = RackTwin(server.emulator, config.slots(),
                            verification_pin=config.tool_verification_pin)
            stack.callback(twin.close)
            if config.depth.input.kind == "firmware":
                stack.callback(attach_depth_sensor(
                    server.emulator, config.depth.input.pin, tools.depth.calibration,
                    lambda _position: args.emulated_depth_cm))
        await tools.prepare()
        record = await _EXERCISES[args.hw_part](tools, args)
    return record


async def _exercise(name: str, tools: ToolKit,
                    body: Callable[[StepLog], Awaitable[None]]) -> dict[str, Any]:
    """Run `body` as a recorded sequence with the ToolKit's safety on failure."""
    steps = StepLog(log, f"hw {name}")
    try:
        await body(steps)
        async with steps.step("make safe") as detail:
            detail["failures"] = await tools.make_safe()
    except BaseException as exc:
        outcome = await tools.recover(steps, exc)
        record = PartRecord(name, steps.started_at, steps.elapsed_s(), outcome,
                            tuple(steps.steps), f"{type(exc).__name__}: {exc}")
        if isinstance(exc, Exception):
            raise SequenceFailed(f"{name} {outcome}: {exc}", record) from exc
        raise
    return PartRecord(name, steps.started_at, steps.elapsed_s(), "done",
                      tuple(steps.steps)).to_dict()


async def _rotary(tools: ToolKit, args: argparse.Namespace) -> dict[str, Any]:
    if args.center_cm is not None:
        return (await tools.prune(args.center_cm, args.point_cm, "rotary",
                                  half=args.half)).to_dict()
    variant = args.variant or next(
        n for n, v in tools.config.rotary.variants.items() if v.cut_axis == "x")

    async def body(steps: StepLog) -> None:
        async with steps.step("mount", tool=variant) as detail:
            detail["actions"] = await tools.rack.ensure(variant)
        async with steps.step("motor on", run_s=args.run_s):
            await tools.rotary.spin(True)
            await tools.pause(args.run_s)
        async with steps.step("motor off"):
            await tools.rotary.spin(False)
        async with steps.step("return tool", tool=variant):
            await tools.rack.unmount()

    return await _exercise("rotary", tools, body)


async def _shears(tools: ToolKit, args: argparse.Namespace) -> dict[str, Any]:
    if args.center_cm is not None:
        return (await tools.prune(args.center_cm, args.point_cm, "shears",
                                  half=args.half)).to_dict()

    async def body(steps: StepLog) -> None:
        async with steps.step("orient", cut_angle_deg=args.cut_angle_deg) as detail:
            detail["servo_angle_deg"] = await tools.shears.orient(args.cut_angle_deg % 180.0)
        async with steps.step("tilt", tilt_deg=tools.config.shears.tilt_cutting_deg):
            await tools.shears.tilt_to_cut()
        async with steps.step("close and reopen") as detail:
            detail["close_s"], detail["reopen_s"] = await tools.shears.close_and_reopen()
        async with steps.step("stow"):
            await tools.shears.stow()

    return await _exercise("shears", tools, body)


async def _nozzle(tools: ToolKit, args: argparse.Namespace) -> dict[str, Any]:
    dose = args.dose_ml if args.dose_ml is not None else tools.config.nozzle.dose_ml
    if args.at_cm is not None:
        return (await tools.irrigate({"plant": tuple(args.at_cm)}, dose,
                                     half=args.half)).to_dict()

    async def body(steps: StepLog) -> None:
        async with steps.step("dose", dose_ml=dose) as detail:
            given = await tools.nozzle.dose(dose)
            detail["open_s"] = given.open_s

    return await _exercise("nozzle", tools, body)


async def _tool(tools: ToolKit, args: argparse.Namespace) -> dict[str, Any]:
    found: dict[str, Any] = {}

    async def body(steps: StepLog) -> None:
        async with steps.step("read the tool pin") as detail:
            detail["tool_present"] = await tools.rack.tool_present()
            detail["known_as"] = str(tools.tool_on_mount)
        if args.mounted is not None:
            name = None if args.mounted == "none" else args.mounted
            async with steps.step("name the tool", mounted=args.mounted):
                await tools.name_tool(name)
        if args.return_tool:
            async with steps.step("return tool", tool=args.mounted):
                await tools.rack.unmount()
        found["mounted"] = str(tools.tool_on_mount)

    record = await _exercise("tool", tools, body)
    return {**record, **found}


async def _depth(tools: ToolKit, args: argparse.Namespace) -> dict[str, Any]:
    async def body(steps: StepLog) -> None:
        if args.at_cm is not None:
            x_mm, y_mm = tools.transform(args.half).to_gantry_mm(args.at_cm)
            depth = tools.config.depth
            async with steps.step("travel to measure"):
                await tools.motion.travel_xy(x_mm - depth.sensor_dx_mm, y_mm - depth.sensor_dy_mm)
        async with steps.step("measure depth") as detail:
            reading = await tools.depth.measure()
            detail.update(depth_cm=reading.cm, raw=reading.raw, samples=list(reading.samples))

    return await _exercise("depth", tools, body)


_EXERCISES: dict[str, Callable[[ToolKit, argparse.Namespace], Awaitable[dict[str, Any]]]] = {
    "rotary": _rotary, "shears": _shears, "nozzle": _nozzle, "depth": _depth, "tool": _tool,
}
