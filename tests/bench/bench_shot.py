"""A whole shot's speed and memory (issue 4): the wall-time breakdown of one virtual shot of the
7-layer plan (room-spheres, 50 mm f/1.8 at its 1.45 m focus, σ = 5 px, 1203 × 800, the default
rig and its 3008 × 2000 virtual camera, ideal rig) by step — render, focus, show, capture (the
camera's simulation), compositing after the last capture — next to the modelled real-hardware
time of each step, and the peak resident memory of a child process running that shot through
``python -m app shoot`` (its ``ru_maxrss``), beside a tiny shot's as the fixed cost of the
interpreter, numpy, OpenCV and Mesa.

Targets: compositing after the last capture < 0.2 s; the whole virtual shot < 20 s wall on this
2-core machine; peak memory < 1 GB with 3008 × 2000 photos. Wall times depend on what else runs
on the machine: the load average is printed with them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from app.optics import OutputFormat
from app.render.scene import load_scene
from tests.bench.quality_tools import LOOKS, SMALL_RIG, SMALL_SENSOR_PX, look_lens, run_shot

TARGET_COMPOSITE_S = 0.2
TARGET_SHOT_WALL_S = 20.0
TARGET_PEAK_BYTES = 1 << 30
REPO_ROOT = Path(__file__).resolve().parents[2]

# Runs the command given after it and prints the peak RSS (KiB) of that child alone.
_PEAK_RSS_WRAPPER = ("import resource, subprocess, sys\n"
                     "done = subprocess.run(sys.argv[1:])\n"
                     "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
                     "sys.exit(done.returncode)\n")


def _step_group(step: str) -> str:
    for prefix, group in (("render", "render"), ("focus", "focus"), ("approach", "focus"), ("homing", "homing"),
                          ("show", "show"), ("capture", "capture (camera simulation)"),
                          ("composite", "composite after last capture")):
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


def run(bench) -> None:
    from app.render.gl import create_headless_context

    quick = bench.quick
    output = OutputFormat(300, 200) if quick else OutputFormat(1203, 800)
    rig, sensor_px = (SMALL_RIG, SMALL_SENSOR_PX) if quick else (None, None)
    scene = load_scene("room-spheres")
    lens = look_lens(LOOKS[0], scene.focus_m)
    ctx = create_headless_context()
    # Warm-up: shader compilation and first-use costs, paid once by the long-lived kiosk.
    run_shot(ctx, scene, lens, OutputFormat(120, 80), rig=SMALL_RIG, sensor_px=SMALL_SENSOR_PX)
    load = os.getloadavg()[0]
    shot, session, wall = run_shot(ctx, scene, lens, output, rig=rig, sensor_px=sensor_px)
    ctx.release()
    record = shot.record
    camera = f"{sensor_px[0]} × {sensor_px[1]}" if sensor_px else "3008 × 2000"
    bench.section(f"A whole virtual shot: room-spheres, {LOOKS[0][0]}, {output.width_px} × {output.height_px}, "
                  f"{len(session.plan.layers)} layers, {record['photos']} photos, camera {camera}")
    groups: dict[str, list[float]] = {}
    for timing in record["timings"]:
        entry = groups.setdefault(_step_group(timing["step"]), [0, 0.0, 0.0])
        entry[0] += 1
        entry[1] += timing["wall_s"]
        entry[2] += timing["device_s"]
    rows = [[group, count, wall_s, device_s] for group, (count, wall_s, device_s) in groups.items()]
    accounted = sum(r[2] for r in rows)
    rows.append(["planning, scene gain, set-up (the rest)", 1, record["wall_time_s"] - accounted, 0.0])
    rows.append(["whole shot", "", record["wall_time_s"], record["device_time_s"]])
    bench.text(f"Load average when it started: {load:.1f} (2 cores). 'device' is the modelled time of each step on "
               "the real station (display settle, motor motion, capture, download); 'wall' is this machine's.")
    bench.table(["step", "count", "wall s", "device s (modelled)"], rows)
    composite = session.composite_after_last_capture_s
    verdict = "met" if composite < TARGET_COMPOSITE_S else f"MISSED by {composite - TARGET_COMPOSITE_S:.3f} s"
    bench.text(f"Compositing after the last capture: {composite:.3f} s (target < {TARGET_COMPOSITE_S} s: {verdict}).")
    verdict = "met" if wall < TARGET_SHOT_WALL_S else f"MISSED by {wall - TARGET_SHOT_WALL_S:.1f} s"
    bench.text(f"Whole virtual shot: {wall:.1f} s wall (target < {TARGET_SHOT_WALL_S:g} s: {verdict}); modelled "
               f"real-hardware time {record['device_time_s']:.1f} s.")

    bench.section("Peak memory of a shot (child process, ru_maxrss)")
    with tempfile.TemporaryDirectory() as tmp:
        common = ["--scene", "room-spheres", "--lens-mm", "50", "--f-number", "1.8", "--sensor-width-mm", "23.7",
                  "--rig", "virtual", "--quiet"]
        big_px = "600x400" if quick else "3008x2000"
        big = [*common, "--width", str(output.width_px), "--height", str(output.height_px), "--sensor-px", big_px,
               "--out", str(Path(tmp) / "shot.png")]
        tiny = [*common, "--width", "120", "--height", "80", "--sensor-px", "300x200", "--out", str(Path(tmp) / "tiny.png")]
        peak_tiny, wall_tiny = _peak_rss_kib(tiny)
        peak_big, wall_big = _peak_rss_kib(big)
    rows = [["120 × 80, camera 300 × 200 (fixed cost)", peak_tiny / 1024, wall_tiny],
            [f"{output.width_px} × {output.height_px}, camera {big_px.replace('x', ' × ')}", peak_big / 1024, wall_big]]
    bench.table(["shot (python -m app shoot, default rig)", "peak RSS MiB", "wall s"], rows)
    peak_bytes = peak_big * 1024
    verdict = "met" if peak_bytes < TARGET_PEAK_BYTES else f"MISSED by {(peak_bytes - TARGET_PEAK_BYTES) / 2**20:.0f} MiB"
    bench.text(f"Peak memory with {big_px} photos: {peak_big / 1024:.0f} MiB, of which {(peak_big - peak_tiny) / 1024:.0f} "
               f"MiB above the tiny shot's (target < 1 GiB: {verdict}).")
