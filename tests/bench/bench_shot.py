"""A whole shot's speed and memory (issues 4 and 13). ``make bench BENCH_ARGS="--only shot"`` runs
this benchmark alone (``--quick`` for the small rig).

1. The shot before and after issue 13, room-spheres, 50 mm f/1.8 at its 1.45 m focus, σ = 5 px,
   1203 × 800, the default rig and its 3008 × 2000 virtual camera, ideal rig: *before* is the old
   sequence (every layer photographs its own two plates; display settle, motor motion, exposure
   and download one after another), *after* the new one (stored plates, checked on the first
   layer's own photo where it shows only the background, or by one check photo where it has too
   little such area; motor and display work while the last photo downloads), with the first shot
   of a fresh station between them (its own plates, overlapped devices). Per step group: count,
   wall time, modelled device time; photos per picture, modelled station time, wall time,
   compositing after the last capture. The *after* shot is a look's first (it makes the look's
   scene-only work, :mod:`app.shoot.looks`); the same look is then shot three times more, reusing
   that work, and once more with nothing kept (``keep_look`` off); each shot is compared with its
   own modelled time (the verdicts: the medians of the kept and of the first shots). Then the highlight and
   plate-check policies (issue 12 item 4 with issue 13 item 1) on the same station: photos and
   modelled time of each.
2. The compositor's kernels as a further *after* shot called them (its last call of each, same
   arrays; recorded in an untimed shot, since copying the arguments slows it),
   against a numpy copy of every array each reads or writes, interleaved, median of 7 rounds.
3. How fine the stored plate grid must be: linear interpolation between grid positions against
   the plate each position photographs without noise, beside one plate's camera noise, on the
   realistic rig, in the output frame after the compositor's low-pass (what the matte sees).
4. Quality with stored plates against plates photographed in the shot, realistic rig, against a
   converged thin-lens reference (PSNR, sRGB 8-bit).
5. The camera timing model beside what gphoto2 users report, and what each predicts for the shot.
6. Peak resident memory of ``python -m app shoot`` (``ru_maxrss`` of a child), beside a tiny
   shot's (the interpreter's, numpy's, OpenCV's, numba's and Mesa's fixed cost).

Wall times depend on what else runs on this 2-core machine: the load average is printed with them.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from app.optics import OutputFormat
from app.render.scene import load_scene
from tests.bench.quality_tools import (LOOKS, SMALL_RIG, SMALL_SENSOR_PX, ReferenceCache, converged_reference,
                                       look_lens, psnr_db, srgb8)

TARGET_COMPOSITE_S = 0.1
TARGET_STATION_S = 9.0
TARGET_PLATE_DB = 0.2
TARGET_BLEND_RATIO = 2.0
TARGET_MATTE_RATIO = 3.0
TARGET_PEAK_BYTES = 1 << 30
#: Stored-plates shots of a look kept from the shot before (the wall-time verdict is their median),
#: and further first shots of a look (nothing kept: ``keep_look`` off) beside the first.
AFTER_REPEATS = 3
FIRST_OF_LOOK_REPEATS = 1
REPO_ROOT = Path(__file__).resolve().parents[2]

# Runs the command given after it and prints the peak RSS (KiB) of that child alone.
_PEAK_RSS_WRAPPER = ("import resource, subprocess, sys\n"
                     "done = subprocess.run(sys.argv[1:])\n"
                     "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
                     "sys.exit(done.returncode)\n")

#: What gphoto2 users report for tethered capture (sources in the report; figures, not text).
REPORTED_TIMINGS = [
    ("Nikon D300 on a Raspberry Pi, python-gphoto2 capture + file_get, JPEG",
     "1.74 s for the first photo, rising to 3.3 s by the ninth", 1.74,
     "https://github.com/jim-easterbrook/python-gphoto2/issues/32"),
    ("Nikon D5300, gphoto2 CLI --capture-image-and-download, RAW",
     "3.5 s (gphoto2 2.5.5), 4.4 s (2.5.6), each including the CLI's 3 s wait for a second file", 3.5 - 3.0,
     "https://github.com/gphoto/gphoto2/issues/32 ; wait: https://github.com/gphoto/gphoto2/issues/190"),
    ("Canon EOS 1100D, gphoto2 CLI --capture-image-and-download, JPEG S1",
     "4.4 s (2.5.5), 6.3 s (2.5.6), including the CLI's 3 s wait", 4.4 - 3.0,
     "https://github.com/gphoto/gphoto2/issues/32"),
    ("Nikon (maintainer's figure), capture target SDRAM: every capture is downloaded",
     "about 2 s per download", 2.0, "https://github.com/gphoto/gphoto2/issues/8"),
    ("Canon EOS 100D, from the capture call to the exposure", "about 0.3 s (shutter lag over PTP)", None,
     "https://github.com/gphoto/libgphoto2/issues/82"),
    ("Canon EOS 1100D, gphoto2 shell, capture to card or SDRAM", "about 7 s per capture either way", 7.0 - 3.0,
     "https://github.com/gphoto/gphoto2/issues/70"),
]


def _step_group(step: str) -> str:
    if step.endswith("(own thread)"):
        return "render digital, on its own thread beside the photos (not in the wall time's sum)"
    for prefix, group in (("render", "render"), ("focus", "focus"), ("approach", "focus"), ("homing", "homing"),
                          ("show", "show"), ("capture", "capture (camera simulation; device: waits + exposure)"),
                          ("download", "last download"), ("composite", "composite after last capture")):
        if step.startswith(prefix):
            return group
    return step


def _peak_rss_kib(args: list[str]) -> tuple[int, float]:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _PEAK_RSS_WRAPPER, sys.executable, "-m", "app", "shoot", *args],
                          cwd=REPO_ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise RuntimeError(f"python -m app shoot {' '.join(args)} failed ({done.returncode}): {done.stderr[-2000:]}")
    return int(done.stdout.strip().splitlines()[-1]), wall


def _shoot(ctx, station, scene, lens, output, **request):
    from app.shoot.session import ShotRequest, ShotSession

    session = ShotSession(station, ShotRequest(scene=scene, lens=lens, output=output, **request), gl_context=ctx)
    cpu, started = _cpu_s(), time.perf_counter()
    result = session.run()
    wall = time.perf_counter() - started
    # The process's CPU seconds (every thread, llvmpipe's too): the work, apart from how much of
    # the shared machine's two cores the shot got meanwhile.
    session.bench_cpu_s = _cpu_s() - cpu
    return result, session, wall


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _build_plates(station) -> tuple[float, float, int]:
    from app.shoot.plates import refresh_plates_when_idle
    from app.shoot.session import ShotRequest

    device0, wall0 = station.clock.now(), time.perf_counter()
    refresh_plates_when_idle(station, ShotRequest(scene=None).background_colours())
    return station.clock.now() - device0, time.perf_counter() - wall0, 2 * station.plates.grid.positions_steps.size


def _verdict(value: float, target: float, unit: str = "s", *, fmt: str = ".2f") -> str:
    return "met" if value <= target else f"MISSED by {value - target:{fmt}} {unit}"


def run(bench) -> None:
    from app.shoot.station import open_virtual_station
    from tests.bench.quality_tools import shot_bench_case

    quick = bench.quick
    ctx, scene, lens, output, rig, sensor_px = shot_bench_case(quick)

    camera = f"{sensor_px[0]} × {sensor_px[1]}" if sensor_px else "3008 × 2000"
    loads = []
    runs = {}
    from app.shoot.performance import PerformanceOptions

    # The shots before the plate grid, as a fresh station takes them: nothing kept of the look either.
    nothing_kept = PerformanceOptions(keep_look=False)
    with open_virtual_station("ideal", rig=rig, sensor_px=sensor_px) as station:
        loads.append(os.getloadavg()[0])
        runs["before"] = _shoot(ctx, station, scene, lens, output, reuse_plates=False, overlap_devices=False,
                                performance=nothing_kept)
        loads.append(os.getloadavg()[0])
        runs["fresh"] = _shoot(ctx, station, scene, lens, output, performance=nothing_kept)
        grid_device, grid_wall, grid_photos = _build_plates(station)
        loads.append(os.getloadavg()[0])
        # A look's first shot with stored plates (it makes the look's scene-only work and keeps it,
        # app.shoot.looks), then the same look again: what the next visitors of that look wait.
        # One shot's wall time varies by a second on this shared machine: several of each. The
        # timed shots run as the product does; the kernels' arguments are recorded (copied at every
        # call, which slows a shot) in a further shot of their own.
        runs["after"] = _shoot(ctx, station, scene, lens, output)
        repeats = [_shoot(ctx, station, scene, lens, output) for _ in range(AFTER_REPEATS)]
        first_of_look = [runs["after"], *[_shoot(ctx, station, scene, lens, output, performance=nothing_kept)
                                          for _ in range(FIRST_OF_LOOK_REPEATS)]]
        runs["kept"] = repeats[0]
        # The kiosk's case for a visitor's own focus: the look prepared while they looked at the
        # focus preview (no device used), then the shot.
        from app.shoot.session import ShotRequest, ShotSession

        station.looks.clear()
        prepare_started = time.perf_counter()
        ShotSession(station, ShotRequest(scene=scene, lens=lens, output=output), gl_context=ctx).prepare_look()
        prepare_s = time.perf_counter() - prepare_started
        prepared = _shoot(ctx, station, scene, lens, output)
        from tests.bench.kernel_ratios import recording

        with recording() as kernel_calls:
            recorded_wall = _shoot(ctx, station, scene, lens, output)[2]
        policies = _run_policies(ctx, station, scene, lens, output, runs["after"])
    labels = {"before": "before: plates in every shot, devices one after another",
              "fresh": "after, a fresh station's first shot: its own plates, devices overlapped",
              "after": "after: stored plates (checked on the first layer's photo), devices overlapped; a look's first shot",
              "kept": "after, the same look again: its plan, digital layer and seam-fill masks kept"}
    layers = len(runs["after"][1].plan.layers)
    bench.section(f"A whole virtual shot, before and after: room-spheres, {LOOKS[0][0]}, {output.width_px} × "
                  f"{output.height_px}, {layers} layers, camera {camera}, ideal rig")
    bench.text(f"Load average at the three shots: {', '.join(f'{v:.1f}' for v in loads)} (2 cores). 'device' is the "
               "modelled time on the real station (display settle, motor motion, exposure, download, with the "
               "overlap where the devices allow it); 'wall' is this machine's. The issue's figures for the old code: "
               "28 photos, 20.2 s modelled, 27.4 s wall, 0.240 s after the last capture (load about 1).")
    rows = []
    for key, (result, session, wall) in runs.items():
        record = result.record
        rows.append([labels[key], record["photos"], record["device_time_s"], wall, session.composite_after_last_capture_s,
                     record["plates"]["source"]])
    bench.table(["sequence", "photos", "station s (modelled)", "wall s", "after last capture s", "plates"], rows)
    bench.text(f"Building the plate grid when idle: {grid_photos} photos, {grid_device:.1f} s modelled, {grid_wall:.1f} s "
               f"wall (the kiosk's attract state; interrupted by a visitor).")
    for key in ("before", "after", "kept"):
        result, session, wall = runs[key]
        groups: dict[str, list[float]] = {}
        for timing in result.record["timings"]:
            entry = groups.setdefault(_step_group(timing["step"]), [0, 0.0, 0.0])
            entry[0] += 1
            entry[1] += timing["wall_s"]
            entry[2] += timing["device_s"]
        table = [[group, count, wall_s, device_s] for group, (count, wall_s, device_s) in groups.items()]
        accounted = sum(r[2] for r in table if "own thread" not in r[0])
        table.append(["planning, scene gain, set-up (the rest)", 1, result.record["wall_time_s"] - accounted, 0.0])
        table.append(["whole shot", "", result.record["wall_time_s"], result.record["device_time_s"]])
        bench.text(f"Breakdown, {labels[key]}:")
        bench.table(["step", "count", "wall s", "device s (modelled)"], table)
    after, after_session, after_wall = runs["after"]
    photos = after.record["photos"]
    station_s = after.record["device_time_s"]
    composite = after_session.composite_after_last_capture_s
    target_photos = 2 * layers          # the 14 for 7 layers: the layer photos alone
    bench.text(f"Photos per picture: {photos} = {_photo_composition(after.record, layers)} (target {target_photos}: "
               f"{'met' if photos <= target_photos else f'MISSED by {photos - target_photos}'}).")
    bench.text(f"Modelled station time: {station_s:.2f} s (target ≤ {TARGET_STATION_S:g} s: "
               f"{_verdict(station_s, TARGET_STATION_S)}); before {runs['before'][0].record['device_time_s']:.2f} s.")
    bench.text(f"Compositing after the last capture: {composite:.3f} s (target ≤ {TARGET_COMPOSITE_S} s: "
               f"{_verdict(composite, TARGET_COMPOSITE_S, fmt='.3f')}) at load {loads[-1]:.1f}.")
    # Each shot against its own modelled time: a repeat starts where the last one left the motor.
    for shots, what in ((repeats, "the same look again (its scene-only work kept)"),
                        (first_of_look, "a look's first shot (nothing of it kept)")):
        excess = sorted(wall - result.record["device_time_s"] for result, _, wall in shots)
        median = excess[len(excess) // 2]
        listing = ", ".join(f"{wall:.2f} vs {result.record['device_time_s']:.2f}" for result, _, wall in shots)
        cpu = sorted(session.bench_cpu_s for _, session, _ in shots)
        reused = sum(bool(result.record.get("look_reused")) for result, _, _ in shots)
        bench.text(f"Virtual shot wall time vs its modelled station time, stored plates, {what}, {len(shots)} shots "
                   f"({reused} reusing a kept look): {listing} s; median wall − modelled {median:+.2f} s (target: wall "
                   f"≤ modelled: {_verdict(median, 0.0, fmt='.2f')}) at load {os.getloadavg()[0]:.1f}. CPU time (all "
                   f"threads): {', '.join(f'{c:.2f}' for c in cpu)} s; half the median ({cpu[len(cpu) // 2] / 2:.2f} s) "
                   f"is the least wall time two cores allow for that work, so a wall time well above it is the shared "
                   f"machine's load, not the shot's work.")
    result, _, wall = prepared
    bench.text(f"A look prepared while the visitor looked at the focus preview (ShotSession.prepare_look, "
               f"{prepare_s:.2f} s wall before the shot, no device), then its shot: {wall:.2f} s wall vs "
               f"{result.record['device_time_s']:.2f} s modelled ({wall - result.record['device_time_s']:+.2f} s; "
               f"look reused: {result.record.get('look_reused')}).")
    bench.text(f"The kernel-recording shot (its arrays copied at every kernel call, for the ratios below; not a "
               f"product figure): {recorded_wall:.2f} s.")

    _report_policies(bench, policies, layers)
    _report_kernels(bench, kernel_calls)
    _report_grid_spacing(bench, ctx, quick)
    _report_plate_quality(bench, ctx, quick)
    _report_camera_timing(bench, runs["after"])
    _report_memory(bench, output, quick)
    ctx.release()


def _photo_composition(record: dict, layers: int) -> str:
    """What a shot's photos were (issue 12's fidelity: a digital layer takes none, a bracketed one
    its highlight frames; stored plates: a check photo only where the first layer had too little
    empty area)."""
    digital = len(record["digital_layers"])
    frames = sum(h.get("frames", 2) for h in record["highlight_layers"])
    bracketed = len(record["highlight_layers"])
    plates = record["plates"]
    check = int(plates.get("checked_on") == "check photo")
    own = 2 * (layers - digital) if plates.get("source") == "photographed" and record["clean_plates"] else 0
    gained = len(record.get("layer_gains", []))
    return (f"{2 * (layers - digital)} layer photos ({layers} layers, {digital} digital) + {frames} highlight frames "
            f"({bracketed} bracketed layers; {gained} more at their own gain) + {check} check photo"
            + (f" + {own} plates" if own else ""))


#: Highlight and plate-check policies compared on the same station and grid (issue 12 item 4 with
#: issue 13 item 1): label, FidelityOptions overrides, ShotRequest overrides.
POLICIES = [
    ("issue 12's brackets: 2 frames per layer, check photo",
     {"shared_highlight": False, "highlight_gain_max_excess": 0.0}, {"check_plates_in_layer": False}),
    ("1 shared frame per layer, check photo", {"highlight_gain_max_excess": 0.0}, {"check_plates_in_layer": False}),
    ("1 shared frame per layer, plates checked on the first layer", {"highlight_gain_max_excess": 0.0}, {}),
    ("shared frame; excess ≤ 2 at its own gain; layer check", {"highlight_gain_max_excess": 2.0}, {}),
    ("no brackets: every bright layer at its own gain; layer check", {"highlight_gain_max_excess": 64.0}, {}),
    ("brackets off: the whole scene dimmed; layer check", {"highlight_brackets": False}, {}),
]


def _run_policies(ctx, station, scene, lens, output, after) -> list:
    from app.shoot.fidelity import FidelityOptions

    rows = [("defaults (shared frame; excess ≤ "
             f"{FidelityOptions().highlight_gain_max_excess:g} at its own gain; layer check)", after)]
    for label, fidelity, request in POLICIES:
        rows.append((label, _shoot(ctx, station, scene, lens, output,
                                   fidelity=dataclasses.replace(FidelityOptions(), **fidelity), **request)))
    return rows


def _report_policies(bench, policies, layers: int) -> None:
    bench.section("Highlight and plate-check policies, stored plates, devices overlapped (same station and grid)")
    bench.text("Photos and modelled station time of the same shot with each policy ([fidelity] shared_highlight, "
               "highlight_gain_max_excess, highlight_brackets; [shot] plate_check_in_layer). Their quality: "
               "tests/bench/bench_fidelity.py with the same --set overrides.")
    rows = [[label, result.record["photos"], result.record["device_time_s"], round(wall, 1),
             _photo_composition(result.record, layers),
             ", ".join(f"{h['layer']:+d}: E {h['excess_scale']:.2f}, T {h['exposure']:.2f}"
                       for h in result.record["highlight_layers"]) or "–",
             ", ".join(f"{g['layer']:+d}: {g['gain']:.3f}" for g in result.record.get("layer_gains", [])) or "–"]
            for label, (result, session, wall) in policies]
    bench.table(["policy", "photos", "station s (modelled)", "wall s", "photos are", "bracketed layers",
                 "layers at own gain"], rows)


#: What each kernel is in the shot, and its target (issue 13: blend ≤ 2×, matting ≤ 3× a copy).
KERNEL_ROLES = {
    "matte_scene_under": ("matte (eq 21) + scene colour + blend under (eq 22): a photographed layer's last step",
                          TARGET_MATTE_RATIO),
    "accumulate_under": ("blend under (eq 22): a digital layer", TARGET_BLEND_RATIO),
    "picture": ("eq 23 + sRGB codes: after every layer (the partial result and the picture)", None),
    "linearise": ("the camera's response undone: every photo, camera-sized", None),
}


def _report_kernels(bench, calls) -> None:
    from tests.bench.kernel_ratios import ratios

    bench.section("The compositor's kernels as the shot ran them, against a copy of the same bytes")
    if not calls:
        bench.text("No kernel calls were recorded.")
        return
    measured = ratios(calls, rounds=3 if bench.quick else 7)
    rows, verdicts = [], []
    for name, (role, target) in KERNEL_ROLES.items():
        if name not in measured:
            continue
        m = measured[name]
        verdict = "" if target is None else _verdict(m["ratio"], target, "×")
        if target is not None:
            verdicts.append(f"{name} {m['ratio']:.2f}× (target ≤ {target:g}: {verdict})")
        rows.append([name, role, f"{m['mb']:.0f}", m["kernel_ms"], m["copy_ms"], m["ratio"],
                     ", ".join(f"{r:.2f}" for r in m["ratios"]), m["ratio_layer_copy"], verdict or "–"])
    bench.text(f"Load average {os.getloadavg()[0]:.1f} (2 cores). Each kernel on the arrays of its last call in the "
               "*after* shot; the copy is np.copyto of every array it reads or writes into a scratch array of its "
               "size (the same bytes through memory), timed in the same round; ratio = median over rounds. 'per "
               "layer copy' is the ratio against copying one output-sized colour and alpha only (the issue's first "
               "reference, under which a kernel touching more arrays cannot reach 1). Kernels single-threaded "
               "([performance] parallel_kernels = false).")
    bench.table(["kernel", "what", "MB touched", "kernel ms", "copy ms", "kernel / copy", "rounds",
                 "kernel / per-layer copy", "target"], rows)
    bench.text("Kernel ratios: " + "; ".join(verdicts) + ".")


def _report_grid_spacing(bench, ctx, quick: bool) -> None:
    """Interpolation error of the stored plates against spacing, beside a plate's camera noise."""
    from app.compose.shot_compositor import PLATE_SMOOTHING_PX, ShotCompositor
    from app.compose.registration import warp_to_output
    from app.optics.plan import fit_screen_px_per_output_px, margin_output_px
    from app.shoot import plates as plates_module
    from app.shoot.plates import camera_from_stored
    from app.shoot.session import DisplayLayout, ShotRequest
    from app.shoot.station import open_virtual_station

    output = OutputFormat(300, 200) if quick else OutputFormat(1203, 800)
    rig, sensor_px = (SMALL_RIG, SMALL_SENSOR_PX) if quick else (None, None)
    background = ShotRequest(scene=None).background_colours()[0]
    dense_step = 300 if quick else 150
    with open_virtual_station("realistic", rig=rig, sensor_px=sensor_px) as station:
        # The rig as a shot fits it to this picture (screen pixels per output pixel), with the
        # margin of the look's largest blur.
        margin = margin_output_px(40)
        fitted = dataclasses.replace(station.rig, screen_px_per_output_px=fit_screen_px_per_output_px(
            station.rig, output, margin)) if station.rig.screen_px_per_output_px == 0 else station.rig
        layout = DisplayLayout(output, fitted, station.display.size, margin)
        compositor = ShotCompositor(output_size=(output.width_px, output.height_px),
                                    output_from_display=np.linalg.inv(layout.display_from_output()),
                                    calibration=station.calibration, backgrounds=ShotRequest(scene=None).background_colours(),
                                    use_plates=True, camera_size=station.camera_size())
        max_steps = station.calibration.focus_map.max_steps
        positions = np.arange(0, max_steps + 1, dense_step)
        station.prepare()

        def as_matted(stored):
            """What the matte sees of a stored plate: registered and low-passed."""
            h = compositor.output_from_camera(1.0) @ camera_from_stored(plates_module.STORE_FACTOR, station.camera_size(),
                                                                       stored.shape[:2])
            registered = warp_to_output(stored, h, (output.width_px, output.height_px))
            return cv2.GaussianBlur(registered, (0, 0), PLATE_SMOOTHING_PX)

        # Noise of one plate as a shot would photograph it (full resolution, registered, low-passed).
        station.focus.move_and_wait(int(positions[len(positions) // 2]))
        station.display.show(_plain(station, background))
        noisy = [cv2.GaussianBlur(compositor.register(station.camera.capture().pixels, 1.0), (0, 0), PLATE_SMOOTHING_PX)
                 for _ in range(2)]
        level = float(np.mean(noisy[0][..., 2]))
        noise = float(np.sqrt(np.mean((noisy[0][..., 2] - noisy[1][..., 2]) ** 2) / 2)) / level
        # The truth: the camera's mean signal (irradiance times exposure), before noise and the
        # 8-bit quantisation (a noiseless 8-bit plate is a staircase of codes, blind to slow change).
        exposure = np.float32(station.virtual.model.sensor.exposure)
        station.display.show(_plain(station, background))
        truth = {}
        station.focus.move_and_wait(0)
        for p in positions:
            station.focus.move_and_wait(int(p))
            truth[int(p)] = plates_module.reduce_plate(station.virtual.irradiance()[0] * exposure)
        matted = {p: as_matted(v)[..., 2] for p, v in truth.items()}
    rows, chosen = [], None
    for multiple in (1, 2, 4, 8, 16, 32, 64):
        spacing = multiple * dense_step
        nodes = positions[::multiple]
        if nodes[-1] != positions[-1]:
            nodes = np.append(nodes, positions[-1])     # the grid always ends at the travel's end
        if nodes.size < 2 or (rows and rows[-1][1] == nodes.size):
            break                                        # the travel's two ends: no coarser grid
        worst = 0.0
        for p in positions:
            upper = int(np.clip(np.searchsorted(nodes, p), 1, nodes.size - 1))
            a, b = int(nodes[upper - 1]), int(nodes[upper])
            t = (p - a) / (b - a)
            interpolated = as_matted(truth[a] + np.float32(t) * (truth[b] - truth[a]))[..., 2]
            worst = max(worst, float(np.sqrt(np.mean((interpolated - matted[int(p)]) ** 2))) / level)
        rows.append([spacing, nodes.size, 100 * worst, 100 * noise, worst / noise])
        if worst <= noise / 3:
            chosen = spacing
    bench.section("How fine the stored plate grid must be (realistic rig, dark-blue plate, blue channel)")
    bench.text(f"The camera's mean signal for a plate (before noise and 8-bit quantisation) every {dense_step} motor "
               f"steps over the travel 0..{max_steps}; each position interpolated linearly from grid nodes 'spacing' "
               "apart and compared, registered and low-passed as the matte sees them (σ = "
               f"{PLATE_SMOOTHING_PX:g} output px), with the mean signal there; beside the RMS camera noise of one plate "
               "photographed in a shot, treated the same way (from two photos at the middle of the travel).")
    bench.table(["spacing steps", "grid positions", "worst RMS interpolation error % of level", "plate noise %",
                 "error / noise"], rows)
    bench.text(f"Largest spacing with the interpolation error under a third of the noise: {chosen} steps; the product "
               f"uses {plates_module.GRID_SPACING_STEPS} steps "
               f"({'consistent' if chosen is not None and plates_module.GRID_SPACING_STEPS <= chosen else 'TOO COARSE'}).")


def _plain(station, background):
    from app.shoot.plates import plain_frame

    return plain_frame(station.display.size, background)


def _report_plate_quality(bench, ctx, quick: bool) -> None:
    from app.shoot.station import open_virtual_station

    output = OutputFormat(300, 200, sigma_px=2.5) if quick else OutputFormat(600, 400, sigma_px=2.5)
    rig, sensor_px = (SMALL_RIG, SMALL_SENSOR_PX) if quick else (None, None)
    cache = ReferenceCache(ctx, bench.out_dir / "cache")
    rows, deltas = [], []
    cases = [("room-spheres", LOOKS[0])] if quick else [("room-spheres", LOOKS[0]), ("fence", LOOKS[1])]
    for name, look in cases:
        scene = load_scene(name)
        lens = look_lens(look, scene.focus_m)
        reference = converged_reference(cache, name, scene, lens, output, first=32, cap=256 if quick else 512,
                                        threshold_db=45.0)
        reference8 = srgb8(reference.image)
        with open_virtual_station("realistic", rig=rig, sensor_px=sensor_px) as station:
            own_1 = _shoot(ctx, station, scene, lens, output, reuse_plates=False)[0]
            own_2 = _shoot(ctx, station, scene, lens, output, reuse_plates=False)[0]
            _build_plates(station)
            stored = _shoot(ctx, station, scene, lens, output)[0]
        db = [psnr_db(r.image, reference8) for r in (own_1, own_2, stored)]
        delta = db[2] - (db[0] + db[1]) / 2
        deltas.append(delta)
        rows.append([name, look[0], stored.record["photos"], own_1.record["photos"], db[0], db[1], db[2], delta,
                     f"{reference.samples} ({'converged' if reference.converged else 'cap'})"])
    bench.section(f"Stored plates against plates photographed in the shot (realistic rig, {output.width_px} × "
                  f"{output.height_px}, σ = {output.sigma_px:g} px)")
    bench.text("Two shots photographing their own plates (their difference is the camera noise's), then the grid, then "
               "a shot with stored plates; PSNR against the converged thin-lens reference (sRGB 8-bit).")
    bench.table(["scene", "look", "photos (stored)", "photos (own)", "own 1 dB", "own 2 dB", "stored dB",
                 "stored − mean(own) dB", "reference samples"], rows)
    worst = min(deltas)
    bench.text(f"Stored plates change PSNR by {', '.join(f'{d:+.2f}' for d in deltas)} dB (target: within "
               f"{TARGET_PLATE_DB} dB: {'met' if worst >= -TARGET_PLATE_DB else f'MISSED by {-TARGET_PLATE_DB - worst:.2f} dB'}).")


def _report_camera_timing(bench, after) -> None:
    from app.hardware.camera.base import CameraTiming
    from app.shoot.timing import ShotTimer

    result, session, _ = after
    station = session.station
    file_bytes = float(station.typical_file_bytes or 0.3e6)
    exposure = station.virtual.model.sensor.shutter_s
    model = CameraTiming()
    bench.section("The camera timing model beside what gphoto2 users report")
    bench.text(f"The model (configuration [devices] camera_*): shutter lag {model.shutter_lag_s:g} s, then the exposure "
               f"({exposure:.3f} s), then the download {model.download_overhead_s:g} s + size / "
               f"{model.download_bytes_per_s / 1e6:g} MB/s; a buffered body downloads while the motor and display work. "
               f"Per photo, one after another: {model.shutter_lag_s + exposure + model.download_s(file_bytes):.2f} s for "
               f"this shot's {file_bytes / 1e6:.2f} MB files, {model.shutter_lag_s + exposure + model.download_s(6e6):.2f} s "
               "for a 6 MB full-size JPEG.")
    rows = [[what, figure, source] for what, figure, _, source in REPORTED_TIMINGS]
    bench.table(["body and method", "reported", "source"], rows)
    # What the shot would take with the reported per-photo times (not buffered: the reports are
    # sequential capture-and-download loops), predicted by the same model the screen uses.
    plan_steps = session._photo_steps
    rows = []
    for what, _, per_photo_s, _ in REPORTED_TIMINGS:
        if per_photo_s is None:
            continue
        timing = CameraTiming(shutter_lag_s=0.3, download_overhead_s=max(0.0, per_photo_s - 0.3 - exposure),
                              download_bytes_per_s=1e12, buffered=False)
        timer = ShotTimer(dataclasses.replace(station, camera_timing=timing), overlap=False)
        timer.file_bytes = file_bytes
        rows.append([what, per_photo_s, timer.remaining_s(list(plan_steps), download_pending=False)])
    timer = ShotTimer(station, overlap=True)
    timer.file_bytes = file_bytes
    rows.append(["the virtual camera's model, buffered (this bench)", "",
                 timer.remaining_s(list(plan_steps), download_pending=False)])
    bench.table(["timing", "per photo s (capture to file, CLI wait removed)", "predicted shot s (after homing and the backlash approach)"], rows)
    bench.text("Reading: the model's download is optimistic against every report for a real DSLR over USB 2 (1.7–4 s per "
               "photo against about 0.5 s); a real station's times follow from setting [devices] camera_* to the body's "
               "measured figures, which the shooting screen's estimate then uses.")


def _report_memory(bench, output, quick: bool) -> None:
    bench.section("Peak memory of a shot (child process, ru_maxrss)")
    with tempfile.TemporaryDirectory() as tmp:
        common = ["--scene", "room-spheres", "--lens-mm", "50", "--f-number", "1.8", "--sensor-width-mm", "23.7",
                  "--rig", "virtual", "--quiet"]
        big_px = "600x400" if quick else "3008x2000"
        big = [*common, "--width", str(output.width_px), "--height", str(output.height_px), "--sensor-px", big_px,
               "--out", str(Path(tmp) / "shot.png")]
        tiny = [*common, "--width", "120", "--height", "80", "--sensor-px", "300x200", "--out", str(Path(tmp) / "tiny.png")]
        # The [performance] measures off (issue 13's memory work undone), for comparison.
        off = Path(tmp) / "performance-off.toml"
        off.write_text("schema_version = 1\n[performance]\ndigital_render_bands = 1\nfree_render_targets = false\n"
                       "allocator_mmap_threshold_mb = 0.0\nparallel_kernels = true\n"
                       "threaded_after_last_capture = false\n")
        peak_tiny, wall_tiny = _peak_rss_kib(tiny)
        peak_off, wall_off = _peak_rss_kib([*big, "--config", str(off), "--out", str(Path(tmp) / "off.png")])
        peak_big, wall_big = _peak_rss_kib(big)
    rows = [["120 × 80, camera 300 × 200 (fixed cost)", peak_tiny / 1024, wall_tiny],
            [f"{output.width_px} × {output.height_px}, camera {big_px.replace('x', ' × ')}, [performance] off",
             peak_off / 1024, wall_off],
            [f"{output.width_px} × {output.height_px}, camera {big_px.replace('x', ' × ')}", peak_big / 1024, wall_big]]
    bench.table(["shot (python -m app shoot, default rig)", "peak RSS MiB", "wall s"], rows)
    peak_bytes = peak_big * 1024
    verdict = "met" if peak_bytes < TARGET_PEAK_BYTES else f"MISSED by {(peak_bytes - TARGET_PEAK_BYTES) / 2**20:.0f} MiB"
    bench.text(f"Peak memory with {big_px} photos: {peak_big / 1024:.0f} MiB, of which {(peak_big - peak_tiny) / 1024:.0f} "
               f"MiB above the tiny shot's (target < 1 GiB: {verdict}); {peak_off / 1024:.0f} MiB with the [performance] "
               f"measures off. Load average {os.getloadavg()[0]:.1f}.")
