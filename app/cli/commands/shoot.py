"""``python -m app shoot``: the whole shot on the virtual rig or the configured station."""

from __future__ import annotations

import sys
from pathlib import Path

from app.cli.args import (add_look_arguments, add_sensor_px_argument, add_virtual_rig_argument, rig_from_args,
                          scene_and_lens_from_args)
from app.cli.output import add_output_arguments, check_outputs, seed, write_outputs

HELP = "take a picture: the whole shot on the virtual rig (or the configured station)"


def add_arguments(parser):
    from app.compose.backgrounds import BACKGROUNDS

    add_look_arguments(parser)
    add_output_arguments(parser)
    parser.add_argument("--layers-out", help="folder for every photo, alpha map and partial result")
    parser.add_argument("--rig", default="virtual", choices=("virtual", "config"),
                        help="virtual: the virtual rig; config: the devices the configuration names")
    add_virtual_rig_argument(parser, default="ideal", help="which virtual rig (default ideal)")
    add_sensor_px_argument(parser)
    parser.add_argument("--backgrounds", nargs=2, metavar=("FIRST", "SECOND"), choices=tuple(BACKGROUNDS),
                        help="matting backgrounds (default from the configuration)")
    plates = parser.add_mutually_exclusive_group()
    plates.add_argument("--plates", dest="plates", action="store_true", default=None,
                        help="photograph clean background plates at each focus")
    plates.add_argument("--no-plates", dest="plates", action="store_false")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the virtual camera's noise")
    parser.add_argument("--realtime", action="store_true", help="the virtual rig takes real time (demos)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args) -> int:
    from app.shoot.events import PartialResult, ShotProgress
    from app import assembly
    from app.shoot.session import ShotSession

    outputs = check_outputs(args, record=True)
    scene, lens, output, config = scene_and_lens_from_args(args)
    rig = rig_from_args(args, config)
    if args.rig == "virtual":
        station = assembly.open_virtual_station(args.virtual_rig, rig=rig, realtime=args.realtime, sensor_px=args.sensor_px,
                                       seed=args.seed)
    else:
        station = assembly.open_station(config, realtime=args.realtime)
    request = assembly.shot_request(config, scene=scene, lens=lens, output=output, backgrounds=args.backgrounds,
                                    clean_plates=args.plates, near_m=args.near_m, far_m=args.far_m,
                                    layers_dir=Path(args.layers_out) if args.layers_out else None)

    def report(event):
        if args.quiet:
            return
        if isinstance(event, ShotProgress) and event.phase in ("rendering", "compositing"):
            print(f"layer {event.layer_number}/{event.layer_count} {event.phase}: photo {event.photo_number}/"
                  f"{event.photo_count}, about {event.remaining_s:.0f} s left", file=sys.stderr)
        elif isinstance(event, PartialResult):
            print(f"composited {event.layers_done}/{event.layer_count}", file=sys.stderr)

    with station:
        result = ShotSession(station, request, on_event=report).run()
    write_outputs(outputs, args, result.image, result.linear, result.record)
    record = result.record
    if not args.quiet:
        print(f"{len(record['plan']['layers'])} layers, {record['photos']} photos; modelled station time "
              f"{record['device_time_s']:.1f} s, wall {record['wall_time_s']:.1f} s", file=sys.stderr)
    return 0
