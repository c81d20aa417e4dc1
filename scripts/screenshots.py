"""Render a PNG of every kiosk screen into ``docs/screenshots/`` (for the README).

    python -m scripts.screenshots [--out docs/screenshots] [--width 900 --height 600]
    python -m scripts.screenshots --language de --out docs/screenshots/de

With ``--language`` the visitor's screens are shown in that language (the operator's screen,
which is English, is left out).

Runs the real kiosk (controller, screens, the shot session on the virtual rig, instant clock)
in a 1920×1080 window under Xvfb: when no display is there it starts itself again under
``xvfb-run``. Pictures are taken with ``QWidget.grab()``; the gallery lives in a temporary folder
and a temporary folder stands for the USB stick, so nothing of the user's is touched.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCREEN = (1920, 1080)
PIN = "2468"


def _reexec_under_xvfb(argv: list[str]) -> int:
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        print("screenshots: no display and no xvfb-run (Debian: apt-get install xvfb xauth)", file=sys.stderr)
        return 2
    command = [xvfb, "-a", "-s", f"-screen 0 {SCREEN[0]}x{SCREEN[1]}x24", sys.executable, "-m",
               "scripts.screenshots", *argv]
    return subprocess.call(command, env={**os.environ, "QT_QPA_PLATFORM": "xcb"})


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/screenshots", help="folder for the PNGs")
    parser.add_argument("--width", type=int, default=900, help="output picture width (px)")
    parser.add_argument("--height", type=int, default=600, help="output picture height (px)")
    parser.add_argument("--language", default="en", help="the visitor's language (default en)")
    args = parser.parse_args(argv)
    if not os.environ.get("DISPLAY"):
        return _reexec_under_xvfb(argv)
    os.environ.setdefault("QT_QPA_PLATFORM", "xcb")

    from PySide6.QtCore import Qt
    from PySide6.QtWidgets import QApplication

    from app import config as configuration
    from app.gallery.export import FolderMedia
    from app.gallery.store import GalleryStore
    from app.shoot.station import open_virtual_station
    from app.ui import logbuffer
    from app.ui.controller import KioskController, State
    from app.ui.pin import hash_pin
    from app.ui.style import Metrics
    from app.ui.window import KioskWindow

    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logbuffer.install()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    app = QApplication.instance() or QApplication([sys.argv[0]])
    work = Path(tempfile.mkdtemp(prefix="bokeh-screens-"))
    stick = work / "stick"
    stick.mkdir()
    settings = work / "config.toml"
    settings.write_text("schema_version = 1\n", encoding="utf-8")
    os.environ[configuration.ENV_CONFIG] = str(settings)
    config = (configuration.load([settings])
              .with_overrides("shot", width_px=args.width, height_px=args.height)
              .with_overrides("kiosk", operator_pin_hash=hash_pin(PIN), language=args.language))
    station = open_virtual_station("ideal", sensor_px=(1504, 1000))
    store = GalleryStore(work / "gallery", budget_bytes=None, reserve_bytes=None)
    media = FolderMedia(stick, label="USB STICK")
    from app.scenes.library import SceneLibrary

    controller = KioskController(config, station, store, sticks_provider=lambda: [media],
                                 library=SceneLibrary(work / "scenes"),
                                 settings_path=settings, diagnostics_dir=work / "diagnostics")
    screen = app.primaryScreen()
    metrics = Metrics.for_screen(screen)
    window = KioskWindow(controller, metrics=metrics, development=True)
    window.setGeometry(screen.geometry())
    window.show()
    shots: list[str] = []

    def settle(condition=lambda: True, timeout_s: float = 600.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f"screenshots: gave up waiting in state {controller.state.value}")
            app.processEvents()
            time.sleep(0.01)
        for _ in range(5):
            app.processEvents()
            time.sleep(0.02)

    def grab(name: str) -> None:
        settle()
        # Half size, JPEG: legible in the README and small enough to keep in the repository.
        path = out / f"{name}.jpg"
        picture = window.grab()
        picture.scaledToWidth(picture.width() // 2, Qt.SmoothTransformation).save(str(path), "JPG", 85)
        shots.append(path.name)
        print(f"screenshots: {path}")

    def shoot(scene: str, look: str, tap: tuple[float, float] | None, *, capture_progress: bool) -> None:
        controller.go_home()
        controller.start_visit()
        controller.choose_scene(scene)
        controller.choose_look(look)
        settle(lambda: controller.blur is not None or controller.state is not State.FOCUS)
        if tap is not None:
            controller.focus_at(*tap)
            focus_m = controller.focus.focus_m
            settle(lambda: controller.blur is not None and abs(controller.blur.focus_m - focus_m) < 1e-9)
            window.current_screen().view.set_marker(tap)
        if capture_progress:
            grab("04-focus")
        if not controller.take_picture():
            raise RuntimeError(f"screenshots: the shot of {scene} with {look} could not start: {controller.focus}")
        if capture_progress:
            settle(lambda: controller.last_partial is not None or controller.state is not State.SHOOTING)
            if controller.state is State.SHOOTING:
                grab("05-shooting")
        settle(lambda: controller.state is not State.SHOOTING and not controller.shot_running)
        if controller.state is not State.RESULT:
            raise RuntimeError(f"screenshots: the shot ended in {controller.state.value}: {controller.last_failure}")

    try:
        settle(lambda: bool(controller.sticks), 10)
        grab("01-attract-empty")
        controller.start_visit()
        grab("02-scene")
        controller.choose_scene("room-spheres")
        grab("03-look")
        window.current_screen().expert.click()
        grab("03-look-expert")
        window.current_screen().expert.click()
        controller.back()
        controller.back()
        shoot("room-spheres", "portrait", (0.56, 0.52), capture_progress=True)
        grab("06-result")
        shoot("fence", "classic-50", None, capture_progress=False)
        controller.keep_diagnostics = True      # the operator's "keep the photos", for the last-shot page
        shoot("holiday", "wide-35", None, capture_progress=False)
        controller.keep_diagnostics = False
        controller.go_home()
        grab("01-attract")
        controller.open_gallery()
        grab("07-gallery")
        gallery = window.current_screen()
        gallery.open_picture(store.entries()[-1].id)
        grab("08-gallery-picture")
        controller.go_home()
        controller.request_operator()
        login = window.current_screen()
        login.show_result(controller.submit_pin("1111"))
        for digit in "24":
            login.keypad.press(digit)
        grab("09-operator-pin")
        login.keypad.clear()
        if args.language == "en":     # the operator's screen is in English only
            controller.submit_pin(PIN)
            operator = window.current_screen()
            for index, name in enumerate(("10-operator-status", "11-operator-settings", "12-operator-logs",
                                          "13-operator-last-shot", "14-operator-calibration", "16-operator-numbers")):
                operator.tabs.setCurrentIndex(index)
                grab(name)
            # The curator's scenes: a Blender-style export and a refused file on the stick, inspected,
            # one imported; then it is in the visitor's list.
            from tests.render.blender_style import blender_style_glb

            (stick / "Sculpture garden.glb").write_bytes(blender_style_glb(focus_m=2.0))
            (stick / "glass vitrine.glb").write_bytes(blender_style_glb(blend=True))
            operator.tabs.setCurrentWidget(operator.scenes_tab)
            controller.scene_admin.inspect_stick(media)
            settle(lambda: len(controller.scene_admin.reports) == 2 and not controller.scene_admin.busy)
            grab("17-operator-scenes-stick")
            good = next(r for r in controller.scene_admin.reports if r.ok)
            controller.scene_admin.import_file(good.path)
            settle(lambda: any(s.name == "sculpture-garden" for s in controller.scenes) and not controller.scene_admin.busy)
            grab("18-operator-scenes-imported")
            controller.operator_logout()
            controller.start_visit()
            grab("19-scene-list-with-import")
            controller.go_home()
        else:
            controller.back()
        station.camera.fail_at_capture = station.camera.captures + 3
        controller.start_visit()
        controller.choose_scene("room-spheres")
        controller.choose_look("classic-50")
        settle(lambda: controller.can_take_picture)
        controller.take_picture()
        settle(lambda: controller.state is not State.SHOOTING and not controller.shot_running)
        grab("15-failsafe")
    finally:
        window.shutdown()
        station.close()
        shutil.rmtree(work, ignore_errors=True)
    print(f"screenshots: {len(shots)} pictures in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
