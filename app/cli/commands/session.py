"""``python -m app session``: the appliance's kiosk session (the systemd unit's main process).

sway's configuration generated from the settings, sway, and the kiosk in it
(:mod:`app.appliance.session`). ``--print-config`` shows what sway would be given.
"""

from __future__ import annotations

import argparse
import logging

from app.cli.args import add_config_argument, add_virtual_rig_argument, config_from_args

HELP = "the appliance's kiosk session: sway's configuration from the settings, sway, and the kiosk in it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--runtime-dir", help="where sway's configuration and sockets go "
                        "(default $RUNTIME_DIRECTORY, else $XDG_RUNTIME_DIR)")
    parser.add_argument("--sway", default="sway",
                        help="the sway command, split like a shell's (default: sway on PATH; the tests wrap it "
                             "in runuser, since sway refuses to run as root)")
    parser.add_argument("--print-config", action="store_true", help="print sway's configuration and exit")
    add_virtual_rig_argument(parser, default="ideal", help="passed on to the kiosk")
    parser.add_argument("--instant", action="store_true", help="passed on to the kiosk (virtual rig: no modelled waits)")


def run(args) -> int:
    from app.appliance.session import run_session
    from app.appliance.sway import SessionOutputs, sway_config

    config = config_from_args(args, set_aside_broken_overrides=True)
    if args.print_config:
        print(sway_config(SessionOutputs.from_config(config)), end="")
        return 0
    logging.getLogger().setLevel(logging.INFO)
    kiosk_args = ["--virtual-rig", args.virtual_rig] + (["--config", args.config] if args.config else []) \
        + (["--instant"] if args.instant else [])
    return run_session(config, runtime_dir=args.runtime_dir, sway=args.sway, kiosk_args=kiosk_args)
