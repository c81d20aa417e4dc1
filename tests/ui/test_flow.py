"""The visitor flow on the virtual rig, driven through the widgets as a finger would.

Independent truths used: the gallery's files on disk (and their SHA-256) for "saved" and
"exported"; a separate render's depth (``LayerRenderer.depth_at``) for tap-to-focus; the virtual
camera's fault injection for a failure mid-shot.
"""

from __future__ import annotations

import hashlib
import time

import pytest
from PySide6.QtCore import QPoint, Qt
from PySide6.QtGui import QKeyEvent
from PySide6.QtWidgets import QApplication, QPushButton

from app.errors import CameraError
from app.ui.controller import State
from tests.ui.conftest import SHOT_TIMEOUT_MS


def press(qtbot, window, name: str) -> None:
    """Tap the visible button called ``name`` on the current screen."""
    found = window.current_screen().findChildren(QPushButton, name)
    assert found, f"no button {name!r} on {window.current_screen().objectName()}"
    shown = [w for w in found if w.isVisible()]
    assert shown, f"button {name!r} is hidden"
    widget = shown[0]
    assert widget.isEnabled(), f"button {name!r} is disabled"
    qtbot.mouseClick(widget, Qt.MouseButton.LeftButton)


def tap_image(qtbot, view, x: float, y: float) -> None:
    rect = view.image_rect()
    point = QPoint(round(rect.left() + x * rect.width()), round(rect.top() + y * rect.height()))
    qtbot.mouseClick(view, Qt.MouseButton.LeftButton, pos=point)


def wait_for_state(qtbot, controller, state: State, timeout: int = SHOT_TIMEOUT_MS) -> None:
    qtbot.waitUntil(lambda: controller.state is state, timeout=timeout)


def walk_to_focus(qtbot, window, scene="room-spheres", look="portrait"):
    controller = window.controller
    qtbot.mouseClick(window.current_screen(), Qt.MouseButton.LeftButton)     # "Touch to start"
    assert controller.state is State.SCENE
    press(qtbot, window, f"scene-{scene}")
    assert controller.state is State.LOOK
    press(qtbot, window, f"look-{look}")
    assert controller.state is State.FOCUS
    qtbot.waitUntil(lambda: controller.focus is not None and controller.focus.feasible, timeout=20_000)
    qtbot.waitUntil(lambda: controller.blur is not None, timeout=20_000)
    return window.current_screen()


def sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_whole_visitor_flow_saves_and_exports(qtbot, kiosk, store, stick, gl_context):
    from app.render.layers import LayerRenderer

    controller = kiosk.controller
    focus_screen = walk_to_focus(qtbot, kiosk)

    # Tap the blue sphere (right of centre in room-spheres): the focus is the depth there, as the
    # renderer itself reports it for that pixel.
    tap_image(qtbot, focus_screen.view, 0.55, 0.52)
    preview = controller.preview
    px, py = int(0.55 * preview.preview_format.width_px), int(0.52 * preview.preview_format.height_px)
    with LayerRenderer(gl_context, controller.scene.scene, preview.preview_format,
                       controller.current_lens(), msaa=0) as renderer:
        truth_m = renderer.depth_at(px, py) / 1000.0
    assert controller.focus.focus_m == pytest.approx(truth_m, rel=0.03)
    assert controller.focus.focus_m != pytest.approx(controller.scene.recommended_focus_m, rel=0.01)
    qtbot.waitUntil(lambda: controller.blur.focus_m == pytest.approx(controller.focus.focus_m), timeout=20_000)

    press(qtbot, kiosk, "take")
    assert controller.state is State.SHOOTING
    wait_for_state(qtbot, controller, State.RESULT)
    assert controller.last_progress is not None and controller.last_progress.layer_count >= 1
    assert controller.last_partial is not None

    entries = store.entries()
    assert len(entries) == 1
    entry = entries[0]
    assert entry.image_path.is_file() and entry.record["look"]["id"] == "portrait"
    assert entry.record["lens"]["focus_m"] == pytest.approx(controller.result_entry.record["kiosk"]["focus_m"])
    assert kiosk.current_screen().view.has_image()

    # No stick yet: no export button. Insert the (folder-backed) stick.
    result_screen = kiosk.current_screen()
    assert not result_screen.export.isVisible()
    stick.mkdir()
    controller.refresh_sticks()
    qtbot.waitUntil(lambda: result_screen.export.isVisible(), timeout=5_000)
    press(qtbot, kiosk, "export")
    qtbot.waitUntil(lambda: "remove the stick" in result_screen.export_text.text(), timeout=10_000)
    # The worker reports "done" before it has ended; the buttons are enabled again only then.
    qtbot.waitUntil(lambda: not controller.export_running, timeout=10_000)
    copied = list((stick / "BokehBooth").glob("*.png"))
    assert [sha256(p) for p in copied] == [entry.image_sha256]
    assert store.get(entry.id).exported

    # The gallery: the picture is in the grid, opens large, and "copy all" copies it again.
    press(qtbot, kiosk, "result-gallery")
    assert controller.state is State.GALLERY
    gallery = kiosk.current_screen()
    assert list(gallery.tiles) == [entry.id]
    qtbot.mouseClick(gallery.tiles[entry.id], Qt.MouseButton.LeftButton)
    assert gallery.open_id == entry.id and gallery.large.has_image()
    press(qtbot, kiosk, "gallery-grid")
    press(qtbot, kiosk, "select")
    qtbot.mouseClick(gallery.tiles[entry.id], Qt.MouseButton.LeftButton)
    assert gallery.selected_ids() == [entry.id]
    press(qtbot, kiosk, "export-selected")
    qtbot.waitUntil(lambda: "remove the stick" in gallery.status.text(), timeout=10_000)
    assert len(list((stick / "BokehBooth").glob("*.png"))) == 2
    press(qtbot, kiosk, "gallery-done")
    assert controller.state is State.RESULT
    press(qtbot, kiosk, "new-picture")
    assert controller.state is State.SCENE


def test_a_second_take_is_refused_while_a_shot_runs(qtbot, kiosk, store):
    controller = kiosk.controller
    focus_screen = walk_to_focus(qtbot, kiosk, look="classic-50")
    assert controller.take_picture() is True
    assert controller.state is State.SHOOTING
    assert controller.take_picture() is False          # the controller's guard
    controller.cancel_shot()
    wait_for_state(qtbot, controller, State.FOCUS)
    # Back on the focus screen while the first shot's thread may still be ending: the button
    # says so and stays disabled until it has.
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=SHOT_TIMEOUT_MS)
    assert focus_screen.take.isEnabled()
    assert store.entries() == []


def test_cancel_returns_to_focus_and_saves_nothing(qtbot, kiosk, store, station):
    controller = kiosk.controller
    walk_to_focus(qtbot, kiosk)
    press(qtbot, kiosk, "take")
    qtbot.waitUntil(lambda: controller.last_progress is not None, timeout=20_000)
    press(qtbot, kiosk, "cancel")
    wait_for_state(qtbot, controller, State.FOCUS)
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=SHOT_TIMEOUT_MS)
    assert store.entries() == []
    assert controller.last_failure is None                # a cancel is not a failure
    assert not station.lock.locked()


def test_idle_during_a_shot_returns_to_attract_and_the_picture_lands_in_the_gallery(qtbot, kiosk, store):
    controller = kiosk.controller
    walk_to_focus(qtbot, kiosk, look="wide-35")
    press(qtbot, kiosk, "take")
    controller.idle_timeout()                             # what the idle timer calls
    assert controller.state is State.ATTRACT
    assert controller.shot_running
    qtbot.waitUntil(lambda: len(store.entries()) == 1, timeout=SHOT_TIMEOUT_MS)
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=10_000)
    assert controller.state is State.ATTRACT              # the visitor left: no result screen
    attract = kiosk.current_screen()
    qtbot.waitUntil(lambda: len(attract._slides) == 1, timeout=5_000)
    assert attract._slides[0][0] == store.thumbnail(store.entries()[0].id, 1024)


def test_idle_clock_runs_from_the_last_touch_and_clears_the_visit(qtbot, kiosk):
    controller = kiosk.controller
    qtbot.mouseClick(kiosk.current_screen(), Qt.MouseButton.LeftButton)
    before = time.monotonic()
    press(qtbot, kiosk, "scene-fence")
    after = time.monotonic()
    assert controller.state is State.LOOK
    # Armed by the last touch for idle_return_s (less whatever time passed while it was handled).
    assert controller._idle_timer.isActive()
    interval_ms = controller._idle_timer.interval()
    idle_ms = controller.idle_return_s * 1000
    assert idle_ms - (after - before) * 1000 - 1 <= interval_ms <= idle_ms
    controller.idle_timeout()
    assert controller.state is State.ATTRACT and controller.scene is None
    assert not controller._idle_timer.isActive()          # nothing to return from


def test_camera_failing_mid_shot_shows_a_friendly_screen_and_recovers(qtbot, kiosk, store, station):
    controller = kiosk.controller
    station.camera.fail_at_capture = station.camera.captures + 2
    walk_to_focus(qtbot, kiosk, look="wide-35")
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.FAILSAFE)
    screen = kiosk.current_screen()
    assert screen.message.text() == CameraError.visitor_message
    assert "did not answer" in controller.last_failure.operator_message
    assert "CameraError" in controller.last_failure.operator_message
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=10_000)
    assert store.entries() == []

    press(qtbot, kiosk, "failsafe-ok")
    assert controller.state is State.ATTRACT
    # The station recovers by itself: the next visitor's shot works.
    walk_to_focus(qtbot, kiosk, look="wide-35")
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.RESULT)
    assert len(store.entries()) == 1


def test_an_error_in_any_action_lands_in_the_failsafe_state(qtbot, kiosk):
    controller = kiosk.controller
    controller.start_visit()
    controller.choose_scene("no-such-scene")
    assert controller.state is State.FAILSAFE
    assert "no-such-scene" in controller.last_failure.operator_message
    assert controller._failsafe_timer.isActive()          # it also goes back by itself


def test_a_visitor_cannot_close_the_kiosk(qtbot, kiosk):
    kiosk.close()
    assert kiosk.isVisible()
    escape = QKeyEvent(QKeyEvent.Type.KeyPress, Qt.Key.Key_Escape, Qt.KeyboardModifier.NoModifier)
    assert kiosk._guard.eventFilter(kiosk, escape) is True
    quit_keys = QKeyEvent(QKeyEvent.Type.KeyPress, Qt.Key.Key_Q, Qt.KeyboardModifier.ControlModifier)
    assert kiosk._guard.eventFilter(kiosk, quit_keys) is True
    QApplication.processEvents()
    assert kiosk.isVisible()


def test_the_look_is_prepared_while_the_visitor_looks_at_the_preview(qtbot, kiosk, store, station):
    """The focus preview on the screen, the station makes the shot's scene-only work for that
    focus (app.shoot.looks) with no device; a new tap stops it and prepares the new focus; the
    shot then reuses the look of the focus it takes, and photographs nothing more for it."""
    controller = kiosk.controller
    focus_screen = walk_to_focus(qtbot, kiosk)
    qtbot.waitUntil(lambda: controller._look_prep is None and station.looks.misses >= 1, timeout=20_000)
    captures = station.virtual.camera.captures
    assert captures == 0                          # preparing used no device
    tap_image(qtbot, focus_screen.view, 0.55, 0.52)
    qtbot.waitUntil(lambda: controller.blur.focus_m == pytest.approx(controller.focus.focus_m), timeout=20_000)
    qtbot.waitUntil(lambda: controller._look_prep is None and station.looks.misses >= 2, timeout=20_000)
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.RESULT)
    record = store.entries()[0].record
    assert record["look_reused"] is True
    assert record["lens"]["focus_m"] == pytest.approx(controller.focus.focus_m)


def test_a_shot_waits_for_its_look_preparation_and_a_cancel_stops_both(qapp):
    """The shot waits for the preparation of its own look (it is making the shot's own work)
    rather than computing beside it, and a visitor's cancel during that wait stops the
    preparation too."""
    import threading

    from app.ui.workers import ShotWorker

    class Preparation:
        """Stands in for a running LookWorker: its join/stop contract, ending only when stopped."""

        def __init__(self):
            self.stopped = threading.Event()

        def join(self, timeout_s=None):
            return self.stopped.wait(timeout_s)

        def stop(self):
            self.stopped.set()

    preparation = Preparation()
    worker = ShotWorker(station=None, request=None, store=None, after=preparation)
    waiting = threading.Thread(target=worker._wait_for_look)
    waiting.start()
    time.sleep(0.4)
    assert waiting.is_alive() and not preparation.stopped.is_set()
    worker.stop()                                 # the visitor cancels
    waiting.join(5.0)
    assert not waiting.is_alive() and preparation.stopped.is_set()
