"""An exception in any of the kiosk's callbacks lands the visitor on the failsafe screen, then the
kiosk goes back to the attract loop (pytest-qt on the virtual rig).

These are the callbacks the old per-slot decorator did not cover: before the flow machine, an
exception in them reached Qt's slot dispatcher (pytest-qt fails a test for that) and left the
visitor on the screen they were on ("Preparing the preview…"). Each fault is injected where the
real code would fail, and each stand-in says what it stands for.
"""

from __future__ import annotations

import dataclasses

from PySide6.QtCore import Qt

from app.errors import BokehBoothError
from app.ui import controller as controller_module
from app.ui.controller import State
from tests.ui.conftest import SHOT_TIMEOUT_MS
from tests.ui.test_flow import press, walk_to_focus, wait_for_state
from tests.ui.test_operator import log_in, type_pin


def assert_on_failsafe_screen_then_back_to_attract(qtbot, window, event: str, detail: str) -> None:
    controller = window.controller
    wait_for_state(qtbot, controller, State.FAILSAFE, timeout=SHOT_TIMEOUT_MS)
    screen = window.current_screen()
    assert screen.objectName() == "screen-failsafe"
    assert screen.message.text() == BokehBoothError.visitor_message
    assert f"in {event}" in controller.last_failure.operator_message
    assert detail in controller.last_failure.operator_message
    press(qtbot, window, "failsafe-ok")
    assert controller.state is State.ATTRACT
    assert window.current_screen().objectName() == "screen-attract"


def test_an_error_while_the_preview_arrives(qtbot, kiosk, monkeypatch):
    def depth_analysis_bug(depth_mm):        # stands for a bug in reading the preview's depth
        raise RuntimeError("depth analysis bug")

    monkeypatch.setattr(controller_module.focus_preview, "visible_depth_range_m", depth_analysis_bug)
    controller = kiosk.controller
    qtbot.mouseClick(kiosk.current_screen(), Qt.MouseButton.LeftButton)          # "Touch to start"
    press(qtbot, kiosk, "scene-room-spheres")
    press(qtbot, kiosk, "look-portrait")
    assert controller.state is State.FOCUS
    assert_on_failsafe_screen_then_back_to_attract(qtbot, kiosk, "pinhole_ready", "depth analysis bug")


def test_an_error_when_the_picture_is_saved(qtbot, kiosk, store, monkeypatch):
    add = store.add

    def add_returning_a_damaged_entry(*args, **kwargs):  # stands for a gallery entry without its record
        return dataclasses.replace(add(*args, **kwargs), record=None)

    monkeypatch.setattr(store, "add", add_returning_a_damaged_entry)
    controller = kiosk.controller
    walk_to_focus(qtbot, kiosk, look="wide-35")
    press(qtbot, kiosk, "take")
    assert controller.state is State.SHOOTING
    assert_on_failsafe_screen_then_back_to_attract(qtbot, kiosk, "shot_saved", "TypeError")
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=10_000)
    assert len(store.entries()) == 1                  # the picture itself was saved


def test_an_error_when_the_operator_starts_a_calibration(qtbot, kiosk, monkeypatch):
    import app.ui.workers

    class WorkerThatCannotStart:                      # stands for a worker whose thread cannot start
        def __init__(self, *args, **kwargs):
            raise RuntimeError("can't start new thread")

    monkeypatch.setattr(app.ui.workers, "CalibrationWorker", WorkerThatCannotStart)
    log_in(qtbot, kiosk)
    operator = kiosk.current_screen()
    assert kiosk.controller.run_calibration() is False
    assert operator is not kiosk.current_screen()
    assert_on_failsafe_screen_then_back_to_attract(qtbot, kiosk, "run_calibration", "can't start new thread")


def test_an_error_while_checking_the_pin(qtbot, kiosk, monkeypatch):
    controller = kiosk.controller

    def damaged_gate(pin):                            # stands for a damaged stored PIN hash
        raise ValueError("invalid salt")

    monkeypatch.setattr(controller.pin_gate, "attempt", damaged_gate)
    press(qtbot, kiosk, "staff")
    assert controller.state is State.OPERATOR_LOGIN
    type_pin(qtbot, kiosk, "2468")
    assert_on_failsafe_screen_then_back_to_attract(qtbot, kiosk, "submit_pin", "invalid salt")


def test_the_failsafe_screen_goes_back_by_itself(qtbot, kiosk, monkeypatch):
    monkeypatch.setattr(controller_module, "FAILSAFE_RETURN_S", 0.2)
    monkeypatch.setattr(controller_module.focus_preview, "visible_depth_range_m",
                        lambda depth_mm: 1 / 0)      # stands for a bug in reading the preview's depth
    controller = kiosk.controller
    controller.start_visit()
    controller.choose_scene("fence")
    controller.choose_look("portrait")
    wait_for_state(qtbot, controller, State.FAILSAFE)
    wait_for_state(qtbot, controller, State.ATTRACT, timeout=5_000)
    assert kiosk.current_screen().objectName() == "screen-attract"


def test_every_event_of_the_flow_has_a_handler_in_the_kiosk(kiosk):
    assert kiosk.controller.flow.missing_handlers() == frozenset()


def test_every_worker_callback_and_visitor_action_is_routed_through_the_flow():
    cls = controller_module.KioskController
    callbacks = [name for name in dir(cls) if name.startswith("_on_")]
    assert len(callbacks) == 25     # with the clean-plate worker's two (issue 13), the look preparation's one and the Scenes tab's job's five
    actions = ["go_home", "start_visit", "back", "choose_scene", "choose_look", "focus_at", "take_picture",
               "cancel_shot", "new_picture", "open_gallery", "export_pictures", "refresh_sticks", "run_calibration",
               "request_operator", "submit_pin", "operator_logout", "change_pin", "save_settings", "request_quit",
               "idle_timeout", "note_activity", "_leave_failsafe", "_refresh_plates"]
    unrouted = [name for name in callbacks + actions if not hasattr(getattr(cls, name), "flow_event")]
    assert unrouted == []
