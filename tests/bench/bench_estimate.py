"""The shooting screen's remaining-time estimate in real-time mode (issue 13, item 4).

The virtual rig in real-time mode waits on the host for every modelled device time (as the kiosk
demonstrates it), and the host's own work (rendering the next layer, the camera simulation,
compositing) runs meanwhile or in between. The visitor sees ``elapsed + remaining`` as the
promised end; this measures it against the shot's real end on the host's clock:

- for each progress event from the first capture on (before it, the file size and the plates'
  source are guesses): predicted end = the host time of the event + its ``remaining_s``;
- the error of each against the real end, as a share of the shot's real duration; the worst and
  the one at the first capture are reported (the target: within 10 %).

Shots: room-spheres 50 mm f/1.8 with the product's defaults: a fresh station's first shot (its
own plates), then one with stored plates (the grid built in between), on the small rig
(``--quick``) or the default rig at 1203 × 800 with its 3008 × 2000 camera.
"""

from __future__ import annotations

import os
import time

from tests.bench.quality_tools import LOOKS

TARGET_ERROR = 0.10


def _realtime_shot(ctx, station, scene, lens, output):
    from app.shoot.events import ShotProgress
    from app.shoot.session import ShotRequest, ShotSession

    events: list[tuple[float, ShotProgress]] = []

    def seen(event):
        if isinstance(event, ShotProgress):
            events.append((time.monotonic(), event))

    session = ShotSession(station, ShotRequest(scene=scene, lens=lens, output=output), on_event=seen, gl_context=ctx)
    started = time.monotonic()
    result = session.run()
    ended = time.monotonic()
    duration = ended - started
    first = next(i for i, (_, e) in enumerate(events) if e.photo_number >= 1)
    errors = [(at + e.remaining_s - ended) / duration for at, e in events[first:]]
    worst = max(errors, key=abs)
    return {"photos": result.record["photos"], "plates": result.record["plates"]["source"],
            "wall": duration, "modelled": result.record["device_time_s"],
            "after_last": session.composite_after_last_capture_s,
            "at_first": errors[0], "worst": worst, "events": len(errors)}


def run(bench) -> None:
    from app.shoot.plates import refresh_plates_when_idle
    from app.shoot.session import ShotRequest
    from app.shoot.station import open_virtual_station
    from tests.bench.quality_tools import shot_bench_case

    ctx, scene, lens, output, rig, sensor_px = shot_bench_case(bench.quick)
    rows = []
    with open_virtual_station("ideal", rig=rig, sensor_px=sensor_px, realtime=True) as station:
        load = os.getloadavg()[0]
        fresh = _realtime_shot(ctx, station, scene, lens, output)
        rows.append(["fresh station (own plates)", load, *_cells(fresh)])
        refresh_plates_when_idle(station, ShotRequest(scene=None).background_colours())
        load = os.getloadavg()[0]
        stored = _realtime_shot(ctx, station, scene, lens, output)
        rows.append(["stored plates", load, *_cells(stored)])
    camera = f"{sensor_px[0]} × {sensor_px[1]}" if sensor_px else "3008 × 2000"
    bench.section(f"Remaining-time estimate in real-time mode: room-spheres, {LOOKS[0][0]}, {output.width_px} × "
                  f"{output.height_px}, camera {camera}, ideal rig, product defaults")
    bench.text("Error = (host time of a progress event + its remaining_s − the shot's real end) / the shot's real "
               "duration, from the first capture on; + means the screen promised too late an end.")
    bench.table(["shot", "load", "photos", "plates", "wall s", "modelled s", "events", "error at first capture",
                 "worst error", "target ≤ 10 %", "after last capture s (target ≤ 0.1 s)"], rows)
    bench.text("After last capture here: the compositor's work from the last photo's download to the picture with "
               "the host paced by the devices, as on a real station (the shot bench's figure is taken with the "
               "camera simulation competing for the same two cores).")
    ctx.release()


def _cells(shot: dict) -> list:
    verdict = "met" if abs(shot["worst"]) <= TARGET_ERROR else f"MISSED by {100 * (abs(shot['worst']) - TARGET_ERROR):.1f} points"
    return [shot["photos"], shot["plates"], shot["wall"], shot["modelled"], shot["events"],
            f"{100 * shot['at_first']:+.1f} %", f"{100 * shot['worst']:+.1f} %", verdict,
            f"{shot['after_last']:.3f} ({'met' if shot['after_last'] <= 0.1 else 'MISSED'})"]
