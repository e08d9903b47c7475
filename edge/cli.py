"""The `polyprune` command: one subcommand per job, each registered by the module that owns it."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable, Sequence

from edge.errors import UserError

# Modules that add subcommands: each has `register(subparsers)`; the parser stores the handler
# in `func`, which takes the parsed namespace and returns an exit status.
REGISTRARS: tuple[str, ...] = (
    "edge.garden.cli",
    "drivers.farmbot.cli",
    "drivers.tools.cli",
    "edge.tracking.cli",
    "edge.perception.cli",
    "edge.app.cli",
)
# the modules each subcommand needs: a run of one imports only those (start-up time: the
# service's and the hardware's modules are not needed to simulate a garden)
COMMAND_REGISTRARS: dict[str, tuple[str, ...]] = {
    "sim": ("edge.garden.cli",),
    "farmbot": ("drivers.farmbot.cli",),
    "hw": ("drivers.farmbot.cli", "drivers.tools.cli"),
    "track": ("edge.tracking.cli",),
    "segment": ("edge.perception.cli",),
    "run": ("edge.app.cli",),
    "demo": ("edge.app.cli",),
    "check-config": ("edge.app.cli",),
    "journal": ("edge.app.cli",),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, as for every bad input
        self.exit(2, f"polyprune: {message}\n")


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in `argv` (the first word that is not an option), if any."""
    for word in argv:
        if not word.startswith("-"):
            return word
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The polyprune parser: with `argv`, only the subcommand it names when that is known
    (COMMAND_REGISTRARS), otherwise every subcommand."""
    parser = _Parser(prog="polyprune", description=__doc__)
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-vv: debug)")
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    command = _command_of(argv) if argv is not None else None
    for name in COMMAND_REGISTRARS.get(command or "", REGISTRARS):
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UserError as exc:
        print(f"polyprune: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
