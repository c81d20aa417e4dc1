"""``python -m app set-pin``: set the operator PIN from a terminal (stored only as its hash)."""

from __future__ import annotations

import argparse
import getpass
import sys
from pathlib import Path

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
        pin = getpass.getpass("New operator PIN (4-12 digits): ")
        if getpass.getpass("Again: ") != pin:
            print("The two PINs differ; nothing changed.", file=sys.stderr)
            return 1
    check_pin_format(pin)
    path = store_pin_hash(hash_pin(pin), Path(args.file) if args.file else None)
    print(f"Operator PIN set (hash stored in {path}).")
    return 0
