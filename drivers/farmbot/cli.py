"""`polyprune farmbot emulate` and `polyprune hw gantry`.

    polyprune farmbot emulate [--time-scale N] [--link PATH]
        serve a firmware 6.6 emulator on a pseudo-terminal; prints the device path on
        stdout and runs until SIGINT / SIGTERM
    polyprune hw gantry --port PORT [--x MM --y MM --z MM]
        bring-up: print the firmware version, home Z, Y and X, travel to a point at the safe
        height, report the position. PORT is serial:///dev/serial/by-id/..., a device path
        (an emulator's pty too), or `emulator` for one started in-process
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import sys

from drivers.farmbot import params as P
from drivers.farmbot.emulator import DEFAULT_VERSION, EmulatorOptions, Geometry
from drivers.farmbot.errors import FarmbotError, LimitError
from drivers.farmbot.gantry import Gantry, GantryLimits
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
    emulate.add_argument("--x-length-mm", type=_positive, default=3000.0)
    emulate.add_argument("--y-length-mm", type=_positive, default=1500.0)
    emulate.add_argument("--z-length-mm", type=_positive, default=600.0)
    emulate.add_argument("--firmware-version", default=DEFAULT_VERSION,
                         help=f"what R83 reports (default {DEFAULT_VERSION})")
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
    gantry.add_argument("--speed-pct", type=_positive, default=100.0)
    gantry.add_argument("--x-max-mm", type=float, default=2900.0)
    gantry.add_argument("--y-max-mm", type=float, default=1400.0)
    gantry.add_argument("--z-safe-mm", type=float, default=0.0)
    gantry.add_argument("--z-soil-mm", type=float, default=-500.0)
    gantry.add_argument("--preset", choices=sorted(P.PRESETS), default="genesis-encoders",
                        help="firmware parameters to upload (default genesis-encoders)")
    gantry.add_argument("--param", type=_param, action="append", default=[], metavar="ID=VALUE",
                        help="a firmware parameter to upload on top of the preset (repeatable)")
    gantry.add_argument("--time-scale", type=_positive, default=1.0, metavar="N",
                        help="the firmware clock's speed-up (an emulator's --time-scale)")
    gantry.add_argument("--timeout-s", type=_positive, default=30.0,
                        help="how long to wait for the firmware to be ready (default 30)")
    gantry.set_defaults(func=run_hw_gantry)


def run_emulate(args: argparse.Namespace) -> int:
    """`farmbot emulate`: serve until SIGINT / SIGTERM."""
    options = EmulatorOptions(
        time_scale=args.time_scale,
        version=args.firmware_version,
        geometry=Geometry(args.x_length_mm, args.y_length_mm, args.z_length_mm),
    )
    if args.link and os.path.lexists(args.link) and not os.path.islink(args.link):
        raise UserError(f"--link {args.link}: exists and is not a symlink")
    asyncio.run(_emulate(options, args.link))
    return 0


async def _emulate(options: EmulatorOptions, link_path: str | None) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    async with PtyServer(options.build(), link_path=link_path) as server:
        print(server.path, flush=True)
        await stop.wait()


def run_hw_gantry(args: argparse.Namespace) -> int:
    """`hw gantry`: the bring-up sequence; 0 on success, 1 when the hardware fails."""
    try:
        limits = GantryLimits(
            x_max_mm=args.x_max_mm, y_max_mm=args.y_max_mm,
            z_soil_mm=args.z_soil_mm, z_safe_mm=args.z_safe_mm,
        )
        limits.check(args.x, args.y, args.z)
    except (ValueError, LimitError) as exc:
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
    async with contextlib.AsyncExitStack() as stack:
        port = args.port
        if port == "emulator":
            server = PtyServer(EmulatorOptions(time_scale=args.time_scale).build())
            port = await server.start()
            stack.push_async_callback(server.stop)
        link = FarmbotLink(LinkConfig(port, parameters=parameters, time_scale=args.time_scale))
        stack.push_async_callback(link.close)
        await link.start(timeout_s=args.timeout_s)
        print(f"firmware: {link.version}")
        gantry = Gantry(link, limits)
        print(f"homed: {await gantry.home('zyx')}")
        moved = await gantry.travel_to(args.x, args.y, args.z, speed_pct=min(args.speed_pct, 100))
        print(f"moved to: {moved}")
        print(f"position: {await gantry.position()}")
    return 0
