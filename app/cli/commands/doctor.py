"""``python -m app doctor``: what this station has, and what to do about what is missing."""

from __future__ import annotations

import argparse
import json

from app.cli.args import add_config_argument, config_from_args

HELP = "report the cameras, focus controller, screens, OpenGL, storage and calibration this station has"


def add_arguments(parser) -> None:
    add_config_argument(parser)
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    # The bundle's own screen probe (see app.doctor.screen_probe_command): not for people.
    parser.add_argument("--list-screens-json", action="store_true", help=argparse.SUPPRESS)


def run(args) -> int:
    if getattr(args, "list_screens_json", False):
        from app.hardware.display.qt_display import main as qt_display_main

        return qt_display_main(["--list-screens"])
    from app.doctor import run_doctor

    report = run_doctor(config_from_args(args))
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        print(report.format())
    return 0 if report.ok else 1
