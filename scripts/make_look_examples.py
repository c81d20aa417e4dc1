"""Example pictures of the looks (``assets/presets/examples/<id>.png``), made the way the station
makes pictures: a shot of ``room-spheres`` on the ideal virtual rig, small. Run by ``make setup``;
the pictures are generated, not committed."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2

from app.io.atomic import write_bytes_atomic
from app.optics import OutputFormat, Rig
from app.optics.presets import LOOKS_FILE, load_looks
from app.render.gl import create_headless_context
from app.render.scene import load_scene
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station

# A quarter-resolution screen of the same physical size: the same optics, a quicker simulation.
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=LOOKS_FILE.parent / "examples")
    parser.add_argument("--scene", default="room-spheres")
    parser.add_argument("--width", type=int, default=320)
    args = parser.parse_args()
    scene = load_scene(args.scene)
    output = OutputFormat(width_px=args.width, height_px=round(args.width * 2 / 3), sigma_px=2.0)
    ctx = create_headless_context()
    try:
        for look in load_looks().values():
            with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=(800, 533)) as station:
                request = ShotRequest(scene=scene, lens=look.lens(scene.focus_m), output=output, clean_plates=False)
                result = ShotSession(station, request, gl_context=ctx).run()
            ok, data = cv2.imencode(".png", cv2.cvtColor(result.image, cv2.COLOR_RGB2BGR))
            args.out.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(args.out / f"{look.id}.png", data.tobytes())
            print(f"{look.id}: {args.out / (look.id + '.png')}")
    finally:
        ctx.release()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
