"""The kiosk's flow machine (app.ui.flow) driven without Qt.

Independent truths: the moves the design draws (ARCHITECTURE and the module's diagram), written
out here by hand rather than read from ``TRANSITIONS``; for "imports without Qt", an interpreter in
which importing PySide6 fails.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from collections import deque
from pathlib import Path

import pytest

from app.errors import BokehBoothError, CameraError, InvalidParameterError
from app.ui.flow import ACTIONS, CALLBACKS, EVENTS, KioskFlow, State

S = State
# The visitor's and the operator's moves as drawn in the design, besides "any state → ATTRACT"
# and "any state → FAILSAFE".
DRAWN_MOVES = {
    (S.ATTRACT, S.SCENE), (S.ATTRACT, S.GALLERY), (S.ATTRACT, S.OPERATOR_LOGIN),
    (S.SCENE, S.LOOK), (S.SCENE, S.GALLERY),
    (S.LOOK, S.SCENE), (S.LOOK, S.FOCUS),
    (S.FOCUS, S.LOOK), (S.FOCUS, S.SHOOTING),
    (S.SHOOTING, S.RESULT), (S.SHOOTING, S.FOCUS),                 # done, or cancelled
    (S.RESULT, S.SCENE), (S.RESULT, S.GALLERY),
    (S.GALLERY, S.RESULT), (S.GALLERY, S.SCENE),
    (S.OPERATOR_LOGIN, S.OPERATOR),
}


def allowed(old: State, new: State) -> bool:
    return (old, new) in DRAWN_MOVES or new in (S.ATTRACT, S.FAILSAFE)


class Booth:
    """A flow with a handler for every event: each handler does what the ``plan`` says for it
    (by default nothing) and is logged; ``goto`` moves the machine (what most real actions do)."""

    def __init__(self):
        self.flow = KioskFlow(wall_clock=lambda: 1234.5)
        self.calls: list = []
        self.plan: dict = {}
        for event in EVENTS:
            self.flow.handle(event, self._handler(event), failed_result=f"{event} failed")
        self.flow.handle("failsafe_timeout", self._handler("failsafe_timeout", lambda: self.flow.go(S.ATTRACT)),
                         failed_result=None)

    def _handler(self, event, default=None):
        def run(*args, **kwargs):
            self.calls.append((event, args))
            action = self.plan.get(event, default)
            return action(*args, **kwargs) if action is not None else "ok"
        return run

    def goto(self, state: State) -> None:
        self.plan["start_visit"] = lambda: self.flow.go(state)
        self.flow.dispatch("start_visit")

    def walk_to(self, state: State) -> None:
        """From ATTRACT along drawn moves (the shortest walk)."""
        if state is S.FAILSAFE:
            self.plan["back"] = lambda: (_ for _ in ()).throw(RuntimeError("to the failsafe"))
            self.flow.dispatch("back")
            return
        previous = {S.ATTRACT: None}
        queue = deque([S.ATTRACT])
        while queue:
            here = queue.popleft()
            for old, new in sorted(DRAWN_MOVES):
                if old is here and new not in previous:
                    previous[new] = here
                    queue.append(new)
        path = []
        while state is not S.ATTRACT:
            path.append(state)
            state = previous[state]
        for step in reversed(path):
            self.goto(step)
            assert self.flow.state is step


def test_the_flow_imports_without_qt():
    code = textwrap.dedent("""
        import importlib.abc, sys

        class NoQt(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("PySide6", "shiboken6"):
                    raise ImportError(f"{name} is unavailable in this test")
                return None

        sys.meta_path.insert(0, NoQt())
        try:
            import PySide6.QtCore
        except ImportError:
            pass
        else:
            raise SystemExit("the blocker did not block PySide6")
        import app.ui.flow
        flow = app.ui.flow.KioskFlow()
        assert not [m for m in sys.modules if m.startswith(("PySide6", "shiboken6"))]
        print("flow imported without Qt:", flow.state.value)
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          cwd=Path(__file__).resolve().parents[2])
    assert done.returncode == 0, done.stderr
    assert "flow imported without Qt: attract" in done.stdout


def test_the_table_is_the_drawn_flow():
    booth = Booth()
    for old in State:
        for new in State:
            if new is old:
                continue
            booth.flow.state = old          # placed directly: this test reads the table only
            if allowed(old, new):
                booth.flow.go(new)
                assert booth.flow.state is new, (old, new)
            else:
                with pytest.raises(InvalidParameterError, match=f"from {old.value} to {new.value}"):
                    booth.flow.go(new)
                assert booth.flow.state is old


@pytest.mark.parametrize("old", [s for s in State if s is not S.FAILSAFE], ids=lambda s: s.value)
def test_every_move_from_a_state_reached_by_walking(old):
    """Reached along drawn moves, every allowed move happens and every other one is a failure
    that lands in FAILSAFE, naming both states."""
    for new in State:
        if new is old:
            continue
        booth = Booth()
        booth.walk_to(old)
        booth.goto(new)
        if allowed(old, new):
            assert booth.flow.state is new and booth.flow.last_failure is None
        else:
            assert booth.flow.state is S.FAILSAFE
            assert f"cannot go from {old.value} to {new.value}" in booth.flow.last_failure.operator_message
            assert booth.flow.last_failure.during == old.value


def test_enter_and_exit_actions_run_in_order_once_per_move():
    booth = Booth()
    seen = []
    for state in State:
        booth.flow.on_enter(state, lambda state=state: seen.append(("enter", state)))
        booth.flow.on_exit(state, lambda state=state: seen.append(("exit", state)))
    booth.flow.on_change(lambda new, old: seen.append(("changed", new, old)))
    booth.goto(S.SCENE)
    booth.goto(S.SCENE)                      # no move: nothing runs
    booth.goto(S.GALLERY)
    assert seen == [("exit", S.ATTRACT), ("enter", S.SCENE), ("changed", S.SCENE, S.ATTRACT),
                    ("exit", S.SCENE), ("enter", S.GALLERY), ("changed", S.GALLERY, S.SCENE)]
    seen.clear()
    booth.plan["open_gallery"] = lambda: 1 / 0
    booth.flow.dispatch("open_gallery")
    assert seen == [("exit", S.GALLERY), ("enter", S.FAILSAFE), ("changed", S.FAILSAFE, S.GALLERY)]
    seen.clear()
    booth.flow.dispatch("failsafe_timeout")
    assert seen == [("exit", S.FAILSAFE), ("enter", S.ATTRACT), ("changed", S.ATTRACT, S.FAILSAFE)]


def test_the_events_are_the_actions_and_the_callbacks():
    assert not ACTIONS & CALLBACKS and EVENTS == ACTIONS | CALLBACKS
    # Every worker signal the kiosk connects has its callback (app.ui.workers).
    assert {"pinhole_ready", "blur_ready", "shot_progress", "shot_partial", "shot_saved", "shot_failed",
            "shot_ended", "sticks_changed", "export_progress", "export_done", "export_failed", "export_ended",
            "calibration_progress", "calibration_done", "calibration_failed", "calibration_ended",
            "plates_done", "plates_ended", "look_ended",
            "scenes_progress", "scenes_inspected", "scenes_imported", "scenes_failed", "scenes_ended"} == CALLBACKS
    with pytest.raises(InvalidParameterError, match="not a kiosk event"):
        KioskFlow().handle("no_such_event", lambda: None)


@pytest.mark.parametrize("event", sorted(EVENTS - {"failsafe_timeout"}))
def test_an_error_in_any_event_lands_in_the_failsafe_state_and_recovers(event):
    for state in (S.ATTRACT, S.FOCUS, S.SHOOTING, S.OPERATOR):
        booth = Booth()
        booth.walk_to(state)
        booth.plan[event] = lambda *args: {}["bug"]
        assert booth.flow.dispatch(event, "argument") == f"{event} failed"
        assert booth.flow.state is S.FAILSAFE
        failure = booth.flow.last_failure
        assert failure.during == state.value and failure.when == 1234.5
        assert failure.operator_message == f"unexpected KeyError in {event}: 'bug'"
        assert booth.flow.failsafe_message == BokehBoothError.visitor_message
        assert booth.calls[-1] == (event, ("argument",))
        # Recovery: the failsafe's timer (or the visitor's OK) goes back to the start, and the
        # machine works again.
        booth.flow.dispatch("failsafe_timeout")
        assert booth.flow.state is S.ATTRACT
        del booth.plan[event]
        booth.goto(S.SCENE)
        assert booth.flow.state is S.SCENE


def test_a_product_error_shows_its_own_visitor_message():
    booth = Booth()
    booth.walk_to(S.SHOOTING)

    def camera_gone(_):
        raise CameraError("the camera did not answer", remedy="check the USB cable")

    booth.plan["shot_saved"] = camera_gone
    booth.flow.dispatch("shot_saved", object())
    assert booth.flow.state is S.FAILSAFE
    assert booth.flow.failsafe_message == CameraError.visitor_message
    assert booth.flow.last_failure.operator_message == "CameraError: the camera did not answer (check the USB cable)"


def test_answers_go_back_to_the_caller_and_other_errors_still_fail_safe():
    booth = Booth()
    booth.walk_to(S.OPERATOR)
    booth.flow.handle("change_pin", lambda pin: (_ for _ in ()).throw(InvalidParameterError(f"bad PIN {pin!r}")),
                      answers=(BokehBoothError,))
    with pytest.raises(InvalidParameterError, match="bad PIN '12'"):
        booth.flow.dispatch("change_pin", "12")
    assert booth.flow.state is S.OPERATOR and booth.flow.last_failure is None
    booth.flow.handle("change_pin", lambda pin: 1 / 0, answers=(BokehBoothError,))
    booth.flow.dispatch("change_pin", "1234")
    assert booth.flow.state is S.FAILSAFE


def test_a_nested_event_fails_the_outer_one_once():
    booth = Booth()
    booth.walk_to(S.RESULT)
    entered = []
    booth.flow.on_enter(S.FAILSAFE, lambda: entered.append(True))
    after_inner = []

    def logout():
        booth.flow.dispatch("go_home")
        after_inner.append(True)

    booth.plan["operator_logout"] = logout
    booth.plan["go_home"] = lambda: 1 / 0
    booth.flow.dispatch("operator_logout")
    assert booth.flow.state is S.FAILSAFE and entered == [True] and after_inner == []
    assert "in operator_logout" in booth.flow.last_failure.operator_message


def test_a_failing_enter_action_is_a_failure_and_a_failing_failsafe_action_is_only_logged(caplog):
    booth = Booth()
    booth.flow.on_enter(S.LOOK, lambda: {}["look screen bug"])
    ran = []
    booth.flow.on_enter(S.FAILSAFE, lambda: 1 / 0)
    booth.flow.on_enter(S.FAILSAFE, lambda: ran.append("second action"))
    booth.goto(S.SCENE)
    booth.goto(S.LOOK)
    assert booth.flow.state is S.FAILSAFE
    assert "look screen bug" in booth.flow.last_failure.operator_message
    assert ran == ["second action"]                           # the failing one did not stop the others
    assert "while entering the failsafe state failed" in caplog.text
    booth.flow.dispatch("failsafe_timeout")
    assert booth.flow.state is S.ATTRACT


def test_an_error_in_the_failsafe_state_keeps_it_and_is_recorded():
    booth = Booth()
    booth.walk_to(S.FAILSAFE)
    first = booth.flow.last_failure
    booth.plan["touch"] = lambda: 1 / 0
    booth.flow.dispatch("touch")
    assert booth.flow.state is S.FAILSAFE and booth.flow.last_failure is not first
    booth.flow.dispatch("failsafe_timeout")
    assert booth.flow.state is S.ATTRACT


def test_an_event_without_a_handler_is_a_failure_not_a_crash():
    flow = KioskFlow()
    assert flow.missing_handlers() == EVENTS
    assert flow.dispatch("take_picture") is None
    assert flow.state is S.FAILSAFE
    assert "no handler for the kiosk event 'take_picture'" in flow.last_failure.operator_message
    assert flow.failsafe_message == BokehBoothError.visitor_message      # a wiring bug: the generic message


def test_a_background_failure_is_recorded_without_leaving_the_screen():
    booth = Booth()
    booth.walk_to(S.GALLERY)
    booth.flow.note_failure("The USB stick was removed.", "StorageError: stick gone", during="export")
    assert booth.flow.state is S.GALLERY
    assert booth.flow.last_failure.during == "export"
