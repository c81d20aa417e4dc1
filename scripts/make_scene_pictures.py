"""Pictures of the bundled scenes made the way the station makes pictures — a shot on the ideal
virtual rig with the classic 50 mm f/1.8 look at each scene's focus — for the attract loop while
the gallery is still empty (``assets/scenes/pictures/<name>.jpg``). Run by ``make setup`` after
the scenes; generated, not committed."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2

from app.io.atomic import write_bytes_atomic
from app.optics import OutputFormat
from app.optics.presets import load_looks
from app.render.gl import create_headless_context
from app.render.scene import BUNDLED_SCENES_DIR, bundled_scene_names, load_scene
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station
from scripts.make_look_examples import SMALL_RIG

PICTURES_DIR = BUNDLED_SCENES_DIR / "pictures"
LOOK = "classic-50"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=PICTURES_DIR)
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--scene", action="append", help="only these scenes (default: every bundled one)")
    args = parser.parse_args(argv)
    look = load_looks()[LOOK]
    output = OutputFormat(width_px=args.width, height_px=round(args.width * 2 / 3), sigma_px=2.0)
    args.out.mkdir(parents=True, exist_ok=True)
    ctx = create_headless_context()
    try:
        for name in args.scene or bundled_scene_names():
            t0 = time.perf_counter()
            scene = load_scene(name)
            with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=(960, 640)) as station:
                # Clean plates on, as the station shoots by default: dark scenes need them (without,
                # the second matting background leaks green into the night).
                request = ShotRequest(scene=scene, lens=look.lens(scene.focus_m or 2.0), output=output,
                                      clean_plates=True)
                result = ShotSession(station, request, gl_context=ctx).run()
            ok, data = cv2.imencode(".jpg", cv2.cvtColor(result.image, cv2.COLOR_RGB2BGR),
                                    [cv2.IMWRITE_JPEG_QUALITY, 90])
            write_bytes_atomic(args.out / f"{name}.jpg", data.tobytes())
            print(f"{name}: {args.out / (name + '.jpg')} ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    finally:
        ctx.release()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
