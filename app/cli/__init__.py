"""The command line, ``python -m app …`` (a contract: tests and benchmarks use it).

Each command is a module of :mod:`app.cli.commands` with ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``; the flags several commands share are in :mod:`app.cli.args`. A bad flag or
value is a clear message on stderr and exit status 2; a device or scene failure exit 1.
"""

from __future__ import annotations

import argparse
import logging
import sys

import app
from app.cli.commands import COMMANDS
from app.errors import BokehBoothError, ConfigError, InvalidParameterError

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m app", description="Bokeh Booth: photographs of virtual 3D scenes with real-lens bokeh. "
        "Without a command it starts the kiosk.")
    parser.add_argument("--version", action="version", version=f"bokeh-booth {app.__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module in COMMANDS.items():
        sub = commands.add_parser(name, help=module.HELP)
        module.add_arguments(sub)
        sub.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    handler = getattr(args, "handler", None)
    if handler is None:
        handler = COMMANDS["kiosk"].run
    try:
        return handler(args)
    except (InvalidParameterError, ConfigError) as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BokehBoothError as e:
        print(f"{parser.prog}: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILURE


__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE"]
