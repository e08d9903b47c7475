"""The `polyprune` command: one subcommand per job, each registered by the module that owns it."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from edge.errors import UserError
from edge.logs import configure as configure_logging

# Modules that add subcommands, with the subcommands each adds: each has
# `register(subparsers)`; the parser stores the handler in `func`, which takes the parsed
# namespace and returns an exit status. A run of one subcommand imports only its modules
# (start-up time: simulating a garden needs neither the service nor the hardware).
REGISTRARS: dict[str, tuple[str, ...]] = {
    "edge.garden.cli": ("sim",),
    "drivers.farmbot.cli": ("farmbot", "hw"),
    "drivers.tools.cli": ("hw",),
    "edge.tracking.cli": ("track",),
    "edge.perception.cli": ("segment",),
    "edge.app.cli": ("run", "demo", "check-config", "commission", "report", "journal"),
    "edge.farm.cli": ("farm",),
}


class _DefaultsFormatter(argparse.HelpFormatter):
    """Help that ends each option's text with its default, where it has a telling one and
    the text does not say it already."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (not action.option_strings or "default" in text or default is None
                or default is argparse.SUPPRESS or isinstance(default, bool)
                or default == []
                or isinstance(action, argparse._CountAction)):
            return text
        shown = default.name if isinstance(default, Path) and default.is_absolute() else default
        return f"{text} (default {shown})".lstrip() if text else f"default {shown}"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def error(self, message: str) -> None:  # one line, status 2, as for every bad input
        self.exit(2, f"polyprune: {message}\n")


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in `argv` (the first word that is not an option), if any."""
    for word in argv:
        if not word.startswith("-"):
            return word
    return None


def _version() -> str:
    """The installed package's version ("unknown" when run from a bare source tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("polyprune")
    except PackageNotFoundError:
        return "unknown"


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The polyprune parser: with `argv`, only the subcommand it names when that is known
    (REGISTRARS), otherwise every subcommand."""
    parser = _Parser(prog="polyprune", description=__doc__)
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-vv: debug)")
    parser.add_argument("--version", action="version", version=f"polyprune {_version()}")
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    command = _command_of(argv) if argv is not None else None
    modules = [m for m, commands in REGISTRARS.items() if command in commands] or REGISTRARS
    for name in modules:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    configure_logging(level)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UserError as exc:
        print(f"polyprune: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `polyprune journal list | head`: the reader has had enough
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the exit's flush does not fail again
        return 0


if __name__ == "__main__":
    sys.exit(main())
