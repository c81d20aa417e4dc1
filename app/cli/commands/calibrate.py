"""``python -m app calibrate``: calibrate the station, or check it against its calibration."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.cli.args import add_config_argument, add_sensor_px_argument, add_virtual_rig_argument, config_from_args

HELP = "calibrate the station (focus table, geometry, light) or check it against its calibration"


def _steps(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 8:
        raise argparse.ArgumentTypeError(f"the sweep needs at least 8 positions, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_virtual_rig_argument(parser, default=None,
                             help="calibrate this virtual rig (default: the devices the configuration names)")
    add_sensor_px_argument(parser)
    parser.add_argument("--seed", type=int, default=0, help="seed of the virtual camera's noise")
    add_config_argument(parser)
    parser.add_argument("--out", help="calibration folder (default: the data directory's calibration/)")
    parser.add_argument("--check", action="store_true",
                        help="only the quick check (two photos) against the stored calibration")
    parser.add_argument("--steps", type=_steps, default=48, help="focus sweep positions (default 48)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def _open_station(args):
    from app.shoot.station import open_station, open_virtual_station

    config = config_from_args(args)
    if args.virtual_rig:
        return open_virtual_station(args.virtual_rig, rig=config.rig(), sensor_px=args.sensor_px, seed=args.seed)
    # Calibrating is what an uncalibrated station is opened for.
    return open_station(config, require_calibration=False)


def run(args) -> int:
    from app.config import calibration_directory
    from app.errors import CalibrationError
    from app.shoot import calibration_store
    from app.shoot.calibrate import calibrate, quick_check

    folder = Path(args.out) if args.out else calibration_directory()

    def progress(message: str) -> None:
        if not args.json:
            print(message, file=sys.stderr)

    with _open_station(args) as station:
        if args.check:
            stored = calibration_store.load_calibration(folder)
            try:
                result = quick_check(station, stored.calibration, fingerprint=stored.fingerprint, raise_on_failure=False)
            except CalibrationError as e:
                result = None
                problem = str(e)
            if args.json:
                print(json.dumps(result.to_json() if result else {"ok": False, "problems": [problem]}, indent=2,
                                 allow_nan=True))
            elif result is not None and result.ok:
                print(f"calibration OK: screen within {result.homography_difference_px:.2f} px, blur "
                      f"{result.blur_px_measured:.2f} px (calibrated {result.blur_px_expected:.2f} px)")
            else:
                for line in (result.problems if result else [problem]):
                    print(f"calibration check failed: {line}", file=sys.stderr)
                print("run `python -m app calibrate` to recalibrate", file=sys.stderr)
            return 0 if result is not None and result.ok else 1
        result = calibrate(station, steps=args.steps, progress=progress)
        path = calibration_store.save_calibration(folder, result.calibration, fingerprint=result.fingerprint,
                                                  report=result.report)
    if args.json:
        print(json.dumps({"path": str(path), "fingerprint": result.fingerprint, "report": result.report}, indent=2))
    else:
        r = result.report
        print(f"calibration written to {path}")
        print(f"standard focus at {r['standard_steps']:.1f} steps; backlash {r['backlash_steps']:.1f} steps; "
              f"homography RMS {r['standard_reprojection_rms_px']:.3f} px; black level {r['light']['black_level']:.4f}; "
              f"blur model RMS {r['focus']['blur_model_rms_px']:.3f} px")
    return 0
