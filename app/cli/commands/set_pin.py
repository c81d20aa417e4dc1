"""``python -m app set-pin``: set the operator PIN from a terminal (stored only as its hash)."""

from __future__ import annotations

import argparse
import getpass
import sys
from pathlib import Path

from app.errors import InvalidParameterError

HELP = "set the operator PIN of the kiosk (stored as a salted hash)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--file", help="override file to write (default: the operator's configuration file)")
    parser.add_argument("--stdin", action="store_true", help="read the PIN from standard input (one line) "
                        "instead of asking twice on the terminal")


def run(args) -> int:
    from app.ui.pin import check_pin_format, hash_pin, store_pin_hash

    if args.stdin:
        pin = sys.stdin.readline().strip()
    else:
        if not (sys.stdin is not None and sys.stdin.isatty()):
            raise InvalidParameterError("set-pin asks for the PIN on a terminal and there is none here; "
                                        "give it on standard input with --stdin")
        try:
            pin = getpass.getpass("New operator PIN (4-12 digits): ")
            again = getpass.getpass("Again: ")
        except EOFError:
            raise InvalidParameterError("no PIN was typed (end of input); nothing changed") from None
        if again != pin:
            print("The two PINs differ; nothing changed.", file=sys.stderr)
            return 1
    check_pin_format(pin)
    path = store_pin_hash(hash_pin(pin), Path(args.file) if args.file else None)
    print(f"Operator PIN set (hash stored in {path}).")
    return 0
