"""Development mode (``make run`` where there is a screen): both halves of the station as two
ordinary windows — the touch UI and the layer display showing what the virtual display shows.

The real kiosk runs in a child process on the X server the suite runs under (``make test``:
Xvfb) with Qt's xcb platform; the independent truth is the X server's own window tree
(``xwininfo -root -tree``): titles and sizes.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.appliance.sway import LAYER_WINDOW_TITLE, UI_WINDOW_TITLE

REPO = Path(__file__).resolve().parents[2]


def x_windows() -> dict[str, tuple[int, int]]:
    tree = subprocess.run(["xwininfo", "-root", "-tree"], capture_output=True, text=True, timeout=30).stdout
    return {title: (int(w), int(h)) for title, w, h in re.findall(r'"([^"]+)": \(.*?\)\s+(\d+)x(\d+)\+', tree)}


def test_development_mode_opens_the_layer_display_as_a_second_ordinary_window(tmp_path):
    if not os.environ.get("DISPLAY") or shutil.which("xwininfo") is None:
        pytest.fail("needs an X server (make test runs the suite under xvfb-run) and xwininfo (x11-utils)")
    config = tmp_path / "config.toml"
    config.write_text('schema_version = 1\n[rig]\nscreen_width_px = 640\nscreen_height_px = 400\n')
    env = dict(os.environ, QT_QPA_PLATFORM="xcb", XDG_DATA_HOME=str(tmp_path / "data"), PYTHONPATH=str(REPO))
    log = open(tmp_path / "kiosk.log", "w")
    kiosk = subprocess.Popen([sys.executable, "-m", "app", "kiosk", "--development", "--instant", "--config", str(config)],
                             env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        windows = {}
        while time.monotonic() < deadline and kiosk.poll() is None:
            windows = x_windows()
            if UI_WINDOW_TITLE in windows and LAYER_WINDOW_TITLE in windows and \
                    "kiosk started" in (tmp_path / "kiosk.log").read_text():
                break
            time.sleep(0.5)
        assert UI_WINDOW_TITLE in windows and LAYER_WINDOW_TITLE in windows, \
            (windows, (tmp_path / "kiosk.log").read_text()[-3000:])
        assert windows[LAYER_WINDOW_TITLE] == (640, 400)          # the virtual display's size, 1:1
        root = subprocess.run(["xwininfo", "-root"], capture_output=True, text=True).stdout
        screen = tuple(int(v) for v in re.search(r"-geometry (\d+)x(\d+)", root).groups())
        assert windows[UI_WINDOW_TITLE] != screen, "development: an ordinary window, not full screen"
    finally:
        kiosk.send_signal(signal.SIGTERM)
        try:
            kiosk.wait(30)
        except subprocess.TimeoutExpired:
            kiosk.kill()
            kiosk.wait()
        log.close()
