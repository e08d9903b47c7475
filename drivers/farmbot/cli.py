"""`polyprune farmbot emulate` and `polyprune hw gantry`.

    polyprune farmbot emulate [--time-scale N] [--link PATH] [--rack] [--config FILE]
        serve a firmware 6.6 emulator on a pseudo-terminal; prints the device path on
        stdout and runs until SIGINT / SIGTERM. `--rack` adds the tool rack (the slots of
        the ToolsConfig in FILE, or the defaults) and the depth sensor, so that the
        `hw rotary | nozzle | tool` bring-up commands work against it
    polyprune hw gantry --port PORT [--x MM --y MM --z MM]
        bring-up: print the firmware version, home Z, Y and X, travel to a point at the safe
        height, report the position. PORT is serial:///dev/serial/by-id/..., a device path
        (an emulator's pty too), or `emulator` for one started in-process. A line per
        step as it goes, the full record as JSON with `--json`
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

from drivers.farmbot import params as P
from drivers.farmbot.emulator import DEFAULT_VERSION, EmulatorOptions, FirmwareEmulator, Geometry
from drivers.farmbot.errors import FarmbotError, LimitError
from drivers.farmbot.gantry import DEFAULT_LIMITS, Gantry, GantryLimits
from drivers.farmbot.link import FarmbotLink, LinkConfig, port_path
from drivers.farmbot.pty_server import PtyServer
from edge.errors import UserError


def check_port(port: str) -> None:
    """Refuse a `--port` that is neither `emulator` nor an existing serial device."""
    if port == "emulator":
        return
    try:
        path = port_path(port)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if not os.path.exists(path):
        raise UserError(f"--port {port}: {path} does not exist")

def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return value


def _param(text: str) -> tuple[int, int]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected ID=VALUE or NAME=VALUE, got {text!r}")
    try:
        pid = P.param_id(int(key)) if key.strip().isdigit() else P.param_id(key.strip())
        return pid, int(value)
    except (KeyError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc).strip("'\"")) from None


def _subcommands(subparsers: argparse._SubParsersAction, name: str, help_text: str,
                 dest: str) -> argparse._SubParsersAction:
    """The subcommand group `name` (created, or found when another module made it)."""
    parser = subparsers.choices.get(name)
    if parser is None:
        parser = subparsers.add_parser(name, help=help_text, description=help_text)
        return parser.add_subparsers(dest=dest, required=True, parser_class=type(parser))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return parser.add_subparsers(dest=dest, required=True, parser_class=type(parser))


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `farmbot emulate` and `hw gantry` to the polyprune command."""
    farmbot = _subcommands(subparsers, "farmbot", "FarmBot firmware tools", "farmbot_command")
    emulate = farmbot.add_parser(
        "emulate",
        help="serve a firmware 6.6 emulator on a pseudo-terminal",
        description="Serve a FarmBot firmware 6.6.x emulator on a pseudo-terminal. Prints the "
        "device path, then runs until stopped (Ctrl-C or SIGTERM).",
    )
    emulate.add_argument("--time-scale", type=_positive, default=1.0, metavar="N",
                         help="run the firmware clock N times faster than real time (default 1)")
    emulate.add_argument("--link", metavar="PATH",
                         help="also make PATH a symlink to the pty (a stable port name)")
    emulate.add_argument("--x-length-mm", type=_positive, default=3000.0,
                         help="the emulated gantry's x travel (along the bed), mm")
    emulate.add_argument("--y-length-mm", type=_positive, default=1500.0,
                         help="the emulated gantry's y travel (across the bed), mm")
    emulate.add_argument("--z-length-mm", type=_positive, default=600.0,
                         help="the emulated gantry's z travel (up and down), mm")
    emulate.add_argument("--firmware-version", default=DEFAULT_VERSION,
                         help=f"what R83 reports (default {DEFAULT_VERSION})")
    emulate.add_argument("--reset-on-open", action="store_true",
                         help="reboot on every open of the port, as a Mega's DTR does")
    emulate.add_argument("--rack", action="store_true",
                         help="emulate the tool rack and the depth sensor too")
    emulate.add_argument("--config", type=Path,
                         help="with --rack: the TOML file whose [tools] gives the slots")
    emulate.add_argument("--depth-cm", type=_positive, default=20.0,
                         help="with --rack: the canopy distance the depth sensor sees "
                              "(default 20)")
    emulate.set_defaults(func=run_emulate)

    hw = _subcommands(subparsers, "hw", "exercise hardware during bring-up", "hw_command")
    gantry = hw.add_parser(
        "gantry",
        help="print the version, home, move to a point, report the position",
        description="Bring-up of the FarmBot gantry: print the firmware version, home Z, Y "
        "and X, travel to (--x, --y, --z) through the safe height, report the position.",
    )
    gantry.add_argument("--port", required=True,
                        help="serial:///dev/serial/by-id/..., a device path, or 'emulator'")
    gantry.add_argument("--x", type=float, default=100.0, help="target x, mm (default 100)")
    gantry.add_argument("--y", type=float, default=100.0, help="target y, mm (default 100)")
    gantry.add_argument("--z", type=float, default=-50.0,
                        help="target z, mm, 0 at the top, negative below (default -50)")
    gantry.add_argument("--speed-pct", type=_positive, default=100.0,
                        help="of each axis's maximum speed (default 100)")
    add_machine_arguments(gantry)
    gantry.add_argument("--param", type=_param, action="append", default=[], metavar="ID=VALUE",
                        help="a firmware parameter to upload on top of the preset (repeatable)")
    gantry.set_defaults(func=run_hw_gantry)


def add_machine_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every bring-up command shares: the gantry's soft limits (defaults:
    gantry.DEFAULT_LIMITS, as the service's configuration), the firmware preset, the time
    scale, the ready timeout and --json."""
    limits = DEFAULT_LIMITS
    parser.add_argument("--x-max-mm", type=float, default=limits.x_max_mm,
                        help=f"x travel, mm (default {limits.x_max_mm:g})")
    parser.add_argument("--y-max-mm", type=float, default=limits.y_max_mm,
                        help=f"y travel, mm (default {limits.y_max_mm:g})")
    parser.add_argument("--z-safe-mm", type=float, default=limits.z_safe_mm,
                        help=f"safe travel height, mm (default {limits.z_safe_mm:g})")
    parser.add_argument("--z-soil-mm", type=float, default=limits.z_soil_mm,
                        help=f"the soil: no z below it, mm (default {limits.z_soil_mm:g})")
    parser.add_argument("--preset", choices=sorted(P.PRESETS), default=P.DEFAULT_PRESET,
                        help=f"firmware parameters to upload (default {P.DEFAULT_PRESET}: "
                             "encoders; express: stall detection; defaults: none)")
    parser.add_argument("--time-scale", type=_positive, default=1.0, metavar="N",
                        help="the firmware clock's speed-up (an emulator's --time-scale; "
                             "default 1)")
    parser.add_argument("--timeout-s", type=_positive, default=30.0,
                        help="how long to wait for the firmware to be ready (default 30)")
    parser.add_argument("--json", action="store_true",
                        help="print the whole record as JSON (the steps go to stderr)")


def limits_of(args: argparse.Namespace) -> GantryLimits:
    """The soft limits the machine options give; UserError when they are inconsistent."""
    try:
        return GantryLimits(x_max_mm=args.x_max_mm, y_max_mm=args.y_max_mm,
                            z_soil_mm=args.z_soil_mm, z_safe_mm=args.z_safe_mm)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def run_emulate(args: argparse.Namespace) -> int:
    """`farmbot emulate`: serve until SIGINT / SIGTERM."""
    options = EmulatorOptions(
        time_scale=args.time_scale,
        version=args.firmware_version,
        geometry=Geometry(args.x_length_mm, args.y_length_mm, args.z_length_mm),
        reset_on_open=args.reset_on_open,
    )
    if args.link and os.path.lexists(args.link) and not os.path.islink(args.link):
        raise UserError(f"--link {args.link}: exists and is not a symlink")
    if args.config is not None and not args.rack:
        raise UserError("--config goes with --rack (it gives the rack's slots)")
    if args.link:
        folder = Path(args.link).parent
        if not folder.is_dir():
            raise UserError(f"--link {args.link}: the folder {folder} does not exist")
    attach = _rack_attacher(args) if args.rack else None
    asyncio.run(_emulate(options, args.link, attach))
    return 0


def _rack_attacher(args: argparse.Namespace) -> Callable[[FirmwareEmulator], None]:
    """What `--rack` wires to the emulator: the tool rack and the depth sensor."""
    # the tools sit above the FarmBot link: imported only when asked for
    from drivers.tools.cli import load_config as load_tools_config
    from drivers.tools.depth import DepthCalibration
    from drivers.tools.emulation import RackTwin, attach_depth_sensor

    config = load_tools_config(args.config, None)

    def attach(emulator: FirmwareEmulator) -> None:
        RackTwin(emulator, config.slots(), verification_pin=config.tool_verification_pin)
        if config.depth.input.kind == "firmware":
            calibration = DepthCalibration.fit(list(config.depth.calibration))
            attach_depth_sensor(emulator, config.depth.input.pin, calibration,
                                lambda _position: args.depth_cm)
        print(f"tool rack: {', '.join(sorted(config.slots()))}", file=sys.stderr, flush=True)

    return attach


async def _emulate(options: EmulatorOptions, link_path: str | None,
                   attach: Callable[[FirmwareEmulator], None] | None = None) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    emulator = options.build()
    async with PtyServer(emulator, link_path=link_path) as server:
        if attach is not None:
            attach(emulator)
        print(server.path, flush=True)
        await stop.wait()


def run_hw_gantry(args: argparse.Namespace) -> int:
    """`hw gantry`: the bring-up sequence; 0 on success, 1 when the hardware fails."""
    limits = limits_of(args)
    try:
        limits.check(args.x, args.y, args.z)
    except LimitError as exc:
        raise UserError(str(exc)) from None
    parameters = {**P.PRESETS[args.preset], **dict(args.param)}
    check_port(args.port)
    try:
        return asyncio.run(_hw_gantry(args, limits, parameters))
    except FarmbotError as exc:
        print(f"polyprune hw gantry: {exc}", file=sys.stderr)
        return 1


async def _hw_gantry(
    args: argparse.Namespace, limits: GantryLimits, parameters: dict[int, int]
) -> int:
    out = sys.stderr if args.json else sys.stdout
    steps: list[dict[str, object]] = []
    record: dict[str, object] = {"port": args.port, "steps": steps}
    started = time.monotonic()

    def step(name: str, **detail: object) -> None:
        steps.append({"name": name, "at_s": round(time.monotonic() - started, 3), **detail})
        shown = " ".join(f"{k}={v}" for k, v in detail.items())
        print(f"  {name}: {shown}", file=out, flush=True)

    async with contextlib.AsyncExitStack() as stack:
        port = args.port
        if port == "emulator":
            geometry = Geometry.for_limits(limits.x_max_mm, limits.y_max_mm, limits.z_soil_mm)
            server = PtyServer(EmulatorOptions(time_scale=args.time_scale,
                                               geometry=geometry).build())
            port = await server.start()
            stack.push_async_callback(server.stop)
            step("emulator", path=port)
        link = FarmbotLink(LinkConfig(port, parameters=parameters, time_scale=args.time_scale))
        stack.push_async_callback(link.close)
        print(f"  connect {port}: uploading {len(parameters)} parameters ...", file=out,
              flush=True)
        await link.start(timeout_s=args.timeout_s)
        step("connect", firmware=link.version, parameters=len(parameters))
        gantry = Gantry(link, limits)
        for axis in "zyx":
            await gantry.link.find_home(axis)
            step(f"home {axis}", position=str(link.position))
        moved = await gantry.travel_to(args.x, args.y, args.z, speed_pct=min(args.speed_pct, 100))
        step("travel", to=str(moved))
        position = await gantry.position()
        step("position", position=str(position))
    record.update(outcome="done", firmware=link.version, position_mm=position.as_tuple(),
                  duration_s=round(time.monotonic() - started, 3))
    if args.json:
        print(json.dumps(record, indent=2))
    else:
        print(f"hw gantry: done in {record['duration_s']:.1f} s: firmware {link.version}, "
              f"at {position}")
    return 0
