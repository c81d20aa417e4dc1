"""The kiosk on two screens under the real compositor: headless sway, the real session and kiosk.

``python -m app session`` (the appliance unit's main process) generates sway's configuration,
starts sway on wlroots' headless backend with two outputs of different sizes (the UI's at the
backend's default mode, the layer display's at the configured 640×400) and the kiosk in it on
the virtual rig. Independent truths:

- placement: sway's own tree (``swaymsg -t get_tree``): each window's output, rectangle and
  fullscreen mode, against ``swaymsg -t get_outputs``;
- pixels: ``grim -o`` (the compositor's copy of the output) against the frame the kiosk was
  given, recomputed here (the pixel test pattern, ``devices.layer_idle_frame``);
- input: a virtual pointer created in the compositor (tests/appliance/wayland_pointer.py) and
  sway's seat cursor commands; what reached whom is read from the kiosk's log (the controller's
  state changes; the layer window logs any input it receives);
- a whole shot: the visit clicked through (button positions from the same widgets at the same
  size, tests/appliance/ui_map.py), the picture in the gallery folder on disk;
- hot-plug: ``swaymsg create_output`` (sway 1.7's headless backend cannot remove an output:
  no ``unplug`` command, and ``output … disable`` fails to commit there).

sway refuses to run as root: as root, the test runs sway as the user ``bokeh-sway-test`` (created
here if missing), the kiosk as the caller. About 3 s of compositor start-up; the kiosk's start
(Qt, GL, the virtual rig) is most of the rest.
"""

from __future__ import annotations

import json
import os
import pwd
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from app.appliance.sway import LAYER_WINDOW_TITLE, UI_WINDOW_TITLE
from tests.appliance.wayland_pointer import VirtualPointer, wayland_socket

REPO = Path(__file__).resolve().parents[2]
TEST_USER = "bokeh-sway-test"
LAYER_SIZE = (640, 400)
START_TIMEOUT_S = 180.0
SHOT_TIMEOUT_S = 240.0


def _require_tools() -> None:
    missing = [tool for tool in ("sway", "swaymsg", "grim") if shutil.which(tool) is None]
    if missing:
        pytest.fail(f"{', '.join(missing)} not installed: `make setup` installs sway, grim, jq and libwayland-egl1 "
                    "(the Makefile's DEB_PACKAGES)")


def _sway_user() -> str | None:
    """The user sway runs as: None (the caller) unless the caller is root."""
    if os.geteuid() != 0:
        return None
    try:
        pwd.getpwnam(TEST_USER)
    except KeyError:
        subprocess.run(["useradd", "--system", "--no-create-home", "--home-dir", "/nonexistent",
                        "--shell", "/usr/sbin/nologin", TEST_USER], check=True)
    return TEST_USER


class SwaySession:
    """One ``python -m app session`` under headless sway, with helpers to look at it."""

    def __init__(self, config_text: str, *, outputs: int = 2):
        _require_tools()
        user = _sway_user()
        self.base = Path(tempfile.mkdtemp(prefix="bokeh-sway-"))
        os.chmod(self.base, 0o711)
        self.runtime = self.base / "run"
        self.runtime.mkdir(mode=0o700)
        if user is not None:
            os.chown(self.runtime, pwd.getpwnam(user).pw_uid, pwd.getpwnam(user).pw_gid)
        self.data = self.base / "data"
        self.config_path = self.base / "config.toml"
        self.config_path.write_text(config_text)
        os.chmod(self.config_path, 0o644)
        self.log_path = self.base / "session.log"
        sway = "sway" if user is None else f"runuser -u {user} -- sway"
        env = {key: value for key, value in os.environ.items()
               if key not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM", "XAUTHORITY")}
        env.update(PYTHONPATH=str(REPO), XDG_DATA_HOME=str(self.data), XDG_CONFIG_HOME=str(self.base / "xdg-config"),
                   WLR_BACKENDS="headless", WLR_HEADLESS_OUTPUTS=str(outputs), WLR_LIBINPUT_NO_DEVICES="1",
                   WLR_RENDERER="pixman")
        self._log = open(self.log_path, "w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app", "session", "--runtime-dir", str(self.runtime), "--config",
             str(self.config_path), "--instant", "--sway", sway],
            env=env, stdout=self._log, stderr=subprocess.STDOUT, cwd=self.base)
        self.started = time.monotonic()

    # ------------------------------------------------------------------------ looking
    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for_log(self, pattern: str, timeout_s: float = START_TIMEOUT_S, *, after: int = 0) -> re.Match:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            match = re.compile(pattern).search(self.log(), after)
            if match:
                return match
            if self.process.poll() is not None:
                break
            time.sleep(0.2)
        raise AssertionError(f"no {pattern!r} in the session's log within {timeout_s:g} s "
                             f"(session {'exited ' + str(self.process.returncode) if self.process.poll() is not None else 'running'}):\n"
                             + self.log()[-4000:])

    def swaymsg(self, *args: str, raw: bool = True):
        sockets = sorted(self.runtime.glob("sway-ipc.*.sock"))
        assert sockets, f"no sway IPC socket in {self.runtime}"
        done = subprocess.run(["swaymsg", "-s", str(sockets[-1]), *(["-r"] if raw else []), *args],
                              capture_output=True, text=True, timeout=30)
        assert done.returncode == 0, f"swaymsg {args}: {done.stderr or done.stdout}"
        return json.loads(done.stdout) if raw and done.stdout.strip() else done.stdout

    def outputs(self) -> dict[str, dict]:
        return {o["name"]: o for o in self.swaymsg("-t", "get_outputs") if o.get("active", True)}

    def windows(self) -> dict[str, dict]:
        """Title → {"output", "rect", "fullscreen_mode"} from sway's tree."""
        found = {}

        def walk(node, output):
            if node.get("type") == "output":
                output = node["name"]
            if node.get("type") in ("con", "floating_con") and node.get("pid"):
                found[node["name"]] = {"output": output, "rect": node["rect"],
                                       "fullscreen_mode": node.get("fullscreen_mode")}
            for child in node.get("nodes", []) + node.get("floating_nodes", []):
                walk(child, output)

        walk(self.swaymsg("-t", "get_tree"), None)
        return found

    def grab(self, output: str) -> np.ndarray:
        from PIL import Image

        path = self.base / f"grab-{output}-{time.monotonic_ns()}.png"
        env = dict(os.environ, WAYLAND_DISPLAY=wayland_socket(str(self.runtime)))
        done = subprocess.run(["grim", "-o", output, str(path)], env=env, capture_output=True, text=True, timeout=30)
        assert done.returncode == 0, f"grim -o {output}: {done.stderr}"
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB")).copy()

    def pointer(self) -> VirtualPointer:
        return VirtualPointer(wayland_socket(str(self.runtime)))

    def gallery_pictures(self) -> list[Path]:
        return sorted((self.data / "bokeh-booth" / "gallery").glob("*.png"))  # not thumbs/

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()
        shutil.rmtree(self.base, ignore_errors=True)


def config_text(*, layer_output: str = "HEADLESS-2") -> str:
    return f"""schema_version = 1
[rig]
screen_width_px = {LAYER_SIZE[0]}
screen_height_px = {LAYER_SIZE[1]}
[devices]
ui_output = "HEADLESS-1"
layer_output = "{layer_output}"
layer_idle_frame = "test-pattern"
[shot]
width_px = 160
height_px = 106
clean_plates = false
"""


@pytest.fixture(scope="module")
def session():
    running = SwaySession(config_text())
    try:
        running.wait_for_log(r"start-up check: ")
        yield running
    finally:
        running.close()


def idle_pattern() -> np.ndarray:
    from app.hardware.display.qt_display import pixel_pattern

    return pixel_pattern(*LAYER_SIZE, seed=0)


def wait_until(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"{what}: not within {timeout_s:g} s")


def test_each_window_is_full_screen_on_its_own_output(session):
    assert "start-up check: the layer display is pixel for pixel on its output" in session.log()
    outputs = session.outputs()
    assert {"HEADLESS-1", "HEADLESS-2"} <= set(outputs)
    ui_mode = outputs["HEADLESS-1"]["current_mode"]
    assert (outputs["HEADLESS-2"]["current_mode"]["width"], outputs["HEADLESS-2"]["current_mode"]["height"]) == LAYER_SIZE
    assert (ui_mode["width"], ui_mode["height"]) != LAYER_SIZE, "the two outputs should differ in size"
    windows = session.windows()
    assert set(windows) == {UI_WINDOW_TITLE, LAYER_WINDOW_TITLE}, windows
    for title, output in ((UI_WINDOW_TITLE, "HEADLESS-1"), (LAYER_WINDOW_TITLE, "HEADLESS-2")):
        window = windows[title]
        assert window["output"] == output, (title, window)
        assert window["fullscreen_mode"] == 1, (title, window)
        assert window["rect"] == outputs[output]["rect"], (title, window, outputs[output]["rect"])


def test_the_layer_output_shows_the_frame_pixel_for_pixel(session):
    grabbed = session.grab("HEADLESS-2")
    expected = idle_pattern()
    assert grabbed.shape == expected.shape
    wrong = int(np.count_nonzero(np.any(grabbed != expected, axis=2)))
    assert wrong == 0, f"{wrong} of {expected.shape[0] * expected.shape[1]} pixels differ on the layer output"
    # The UI output shows the UI, not the frame and not sway's empty black.
    ui = session.grab("HEADLESS-1")
    assert ui.std() > 5 and ui.shape[:2] != expected.shape[:2]


def test_a_click_on_the_ui_reaches_the_ui_and_nothing_reaches_the_layer_window(session):
    before = len(session.log())
    ui = session.outputs()["HEADLESS-1"]["rect"]
    pointer = session.pointer()
    try:
        # An absolute pointer over the whole extent: mapped to the UI's output by the session's
        # configuration, so even its right edge is on the UI, not on the layer display.
        pointer.click(ui["width"] - 1, ui["height"] // 2, (ui["width"], ui["height"]))
        session.wait_for_log(r"kiosk: attract -> scene", 30, after=before)
        seat = session.swaymsg("-t", "get_seats")[0]
        assert any(device["type"] == "pointer" for device in seat["devices"]), seat
        # The seat's cursor moved onto the layer output and clicked there: the layer window is
        # transparent for input, so it must not see the click.
        layer = session.outputs()["HEADLESS-2"]["rect"]
        session.swaymsg(f"seat seat0 cursor set {layer['x'] + layer['width'] // 2} {layer['y'] + layer['height'] // 2}",
                        raw=False)
        session.swaymsg("seat seat0 cursor press button1", raw=False)
        session.swaymsg("seat seat0 cursor release button1", raw=False)
        time.sleep(1.0)
    finally:
        pointer.close()
    assert "layer display window received input" not in session.log()[before:]
    # Back to the start for the next test: the scene screen's idle return is long, so press "home".
    session.swaymsg("seat seat0 cursor set 0 0", raw=False)


def test_a_whole_shot_clicked_through_the_compositor(session, qapp):
    from app import config as configuration
    from tests.appliance.ui_map import metrics_from_log, visit_button_centres

    width, height, dpi = metrics_from_log(session.log())
    ui = session.outputs()["HEADLESS-1"]["rect"]
    assert (width, height) == (ui["width"], ui["height"])
    centres = visit_button_centres(configuration.load([session.config_path]), width, height, dpi)
    before_pictures = len(session.gallery_pictures())
    pointer = session.pointer()
    extent = (width, height)
    try:
        before = len(session.log())
        if "-> scene" not in session.log()[session.log().rfind("kiosk: "):]:
            pointer.click(width // 2, height // 2, extent)                       # "Touch to start"
            session.wait_for_log(r"-> scene", 30, after=before)
        pointer.click(*centres["scene"], extent)
        session.wait_for_log(r"scene -> look", 30, after=before)
        pointer.click(*centres["look"], extent)
        session.wait_for_log(r"look -> focus", 30, after=before)

        def take():   # the button is enabled once the focus preview is ready
            pointer.click(*centres["take"], extent)
            return "focus -> shooting" in session.log()[before:]

        wait_until(take, 120, "the take-the-picture button starting the shot")
        session.wait_for_log(r"shooting -> (result|failsafe)", SHOT_TIMEOUT_S, after=before)
    finally:
        pointer.close()
    assert "shooting -> result" in session.log()[before:], session.log()[before:][-3000:]
    pictures = session.gallery_pictures()
    assert len(pictures) == before_pictures + 1
    # After the shot the layer output is back on the idle frame, pixel for pixel.
    wait_until(lambda: np.array_equal(session.grab("HEADLESS-2"), idle_pattern()), 30,
               "the idle frame back on the layer output")
    assert "layer display window received input" not in session.log()


def test_a_layer_output_connected_after_start_gets_its_window(qapp):
    # The layer display is on HEADLESS-3, which does not exist at start.
    late = SwaySession(config_text(layer_output="HEADLESS-3"))
    try:
        late.wait_for_log(r"start-up check: ")
        assert "layer display devices.layer_output = 'HEADLESS-3' is not connected" in late.log()
        assert "kiosk: attract -> failsafe" in late.log()
        assert set(late.windows()) == {UI_WINDOW_TITLE}
        before = len(late.log())
        late.swaymsg("create_output", raw=False)
        late.wait_for_log(r"layer display open on HEADLESS-3", 60, after=before)
        windows = wait_until(lambda: (w := late.windows()).get(LAYER_WINDOW_TITLE, {}).get("output") == "HEADLESS-3"
                             and w, 30, "the layer window on HEADLESS-3")
        outputs = late.outputs()
        assert windows[LAYER_WINDOW_TITLE]["fullscreen_mode"] == 1
        assert windows[LAYER_WINDOW_TITLE]["rect"] == outputs["HEADLESS-3"]["rect"]
        assert windows[UI_WINDOW_TITLE]["output"] == "HEADLESS-1"
        # Pixel for pixel on the new output: the reopened window shows the idle frame.
        wait_until(lambda: np.array_equal(late.grab("HEADLESS-3"), idle_pattern()), 30,
                   "the idle frame on the new layer output")
    finally:
        late.close()
