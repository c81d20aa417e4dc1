"""``python -m app`` (no command) or ``python -m app kiosk``: the touchscreen kiosk."""

from __future__ import annotations

import argparse

from app.cli.args import add_config_argument, add_virtual_rig_argument, config_from_args

HELP = "start the touchscreen kiosk (the default without a command)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--development", action="store_true",
                        help="an ordinary window instead of full screen (both windows on one screen)")
    parser.add_argument("--usb-folder", help="a folder that stands for an inserted USB stick (development)")
    add_virtual_rig_argument(parser, default="ideal",
                             help="which virtual rig to simulate when the devices are virtual (default ideal)")
    parser.add_argument("--instant", action="store_true",
                        help="virtual rig: do not wait the modelled device times (shots finish as fast as "
                             "the simulation computes)")


def run(args) -> int:
    """Also the handler of plain ``python -m app``, whose namespace has none of the flags above."""
    from app.ui.main import run_kiosk

    # A broken operator settings file must not keep the kiosk down: it is set aside and logged.
    config = config_from_args(args, set_aside_broken_overrides=True)
    return run_kiosk(config, development=getattr(args, "development", False),
                     usb_folder=getattr(args, "usb_folder", None), virtual_rig=getattr(args, "virtual_rig", "ideal"),
                     realtime=not getattr(args, "instant", False))
