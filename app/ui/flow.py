"""The kiosk's flow as a state machine that owns the failsafe (pibooth's states), with no Qt.

States, one at a time; :data:`TRANSITIONS` lists the allowed moves::

    ATTRACT → SCENE → LOOK → FOCUS → SHOOTING → RESULT → (SCENE | GALLERY | ATTRACT)
    ATTRACT → GALLERY;  ATTRACT → OPERATOR_LOGIN → OPERATOR → ATTRACT
    any state → ATTRACT (idle, "home", logout) and → FAILSAFE (something failed)
    FAILSAFE → ATTRACT (a touch, or by itself)

Everything that happens to the kiosk is an *event* with a name from :data:`EVENTS`: a visitor's or
the operator's action, a timer, a worker's callback (its errors included). :meth:`KioskFlow.dispatch`
is the one door every event goes through: it runs the event's handler and, whatever the handler
raises (a product error or a bug), records the failure and enters FAILSAFE, so that an exception
never reaches the toolkit's signal dispatcher and never leaves a visitor on a screen that waits for
something that will not come. The handlers (the Qt adapter, :mod:`app.ui.controller`) and
enter/exit actions (timers, screens) are registered; this module knows nothing of Qt, so the flow
is tested without it.

A handler that dispatches another event runs it inline: a failure aborts the outermost event,
once. Entering FAILSAFE itself cannot fail (its actions' errors are logged), so there is no loop.
"""

from __future__ import annotations

import enum
import logging
import time
from dataclasses import dataclass
from typing import Any, Callable

from app.errors import BokehBoothError, InvalidParameterError

log = logging.getLogger(__name__)


class State(str, enum.Enum):
    ATTRACT = "attract"
    SCENE = "scene"
    LOOK = "look"
    FOCUS = "focus"
    SHOOTING = "shooting"
    RESULT = "result"
    GALLERY = "gallery"
    OPERATOR_LOGIN = "operator_login"
    OPERATOR = "operator"
    FAILSAFE = "failsafe"


S = State
TRANSITIONS: dict[State, frozenset[State]] = {
    S.ATTRACT: frozenset({S.SCENE, S.GALLERY, S.OPERATOR_LOGIN}),
    S.SCENE: frozenset({S.LOOK, S.GALLERY}),
    S.LOOK: frozenset({S.SCENE, S.FOCUS}),
    S.FOCUS: frozenset({S.LOOK, S.SHOOTING}),
    S.SHOOTING: frozenset({S.RESULT, S.FOCUS}),
    S.RESULT: frozenset({S.SCENE, S.GALLERY}),
    S.GALLERY: frozenset({S.RESULT, S.SCENE}),
    S.OPERATOR_LOGIN: frozenset({S.OPERATOR}),
    S.OPERATOR: frozenset(),
    S.FAILSAFE: frozenset(),
}
# Always allowed: back to the start (idle, "home", logout) and into the failsafe state.
ALWAYS = frozenset({S.ATTRACT, S.FAILSAFE})

# The screens' "Back" button (the gallery's depends on where it was opened from).
BACK: dict[State, State] = {S.SCENE: S.ATTRACT, S.LOOK: S.SCENE, S.FOCUS: S.LOOK, S.RESULT: S.ATTRACT,
                            S.OPERATOR_LOGIN: S.ATTRACT}

# Actions: what a visitor, the operator or a timer asks for.
ACTIONS = frozenset({
    "touch", "idle_timer", "idle_timeout", "failsafe_timeout", "go_home", "start_visit", "back",
    "choose_scene", "choose_look", "focus_at", "take_picture", "cancel_shot", "new_picture",
    "open_gallery", "export_pictures", "refresh_sticks", "run_calibration", "request_operator",
    "submit_pin", "operator_logout", "change_pin", "save_settings", "request_quit", "plates_timer",
})
# Callbacks: what the workers report (on the GUI thread), failures included.
CALLBACKS = frozenset({
    "pinhole_ready", "blur_ready",
    "shot_progress", "shot_partial", "shot_saved", "shot_failed", "shot_ended",
    "sticks_changed",
    "export_progress", "export_done", "export_failed", "export_ended",
    "calibration_progress", "calibration_done", "calibration_failed", "calibration_ended",
    "plates_done", "plates_ended",
    "look_ended",
    "scenes_progress", "scenes_inspected", "scenes_imported", "scenes_failed", "scenes_ended",
})
EVENTS = ACTIONS | CALLBACKS


@dataclass(frozen=True)
class Failure:
    """The last thing that went wrong, for the operator screen."""

    visitor_message: str
    operator_message: str
    when: float                # time.time()
    during: str                # the state (or background job) it happened in


@dataclass(frozen=True)
class _Handler:
    run: Callable[..., Any]
    failed_result: Any
    answers: tuple[type[BaseException], ...]


class KioskFlow:
    """The machine: the current :attr:`state`, the allowed moves, the failsafe.

    ``wall_clock`` stamps failures (``time.time``: the operator reads the time of day).
    """

    def __init__(self, *, wall_clock: Callable[[], float] = time.time):
        self.state = State.ATTRACT
        self.last_failure: Failure | None = None
        self.failsafe_message = ""
        self._wall_clock = wall_clock
        self._handlers: dict[str, _Handler] = {}
        self._enter_actions: dict[State, list[Callable[[], None]]] = {s: [] for s in State}
        self._exit_actions: dict[State, list[Callable[[], None]]] = {s: [] for s in State}
        self._listeners: list[Callable[[State, State], None]] = []
        self._depth = 0

    # -------------------------------------------------------------------- registration
    def handle(self, event: str, run: Callable[..., Any], *, failed_result: Any = None,
               answers: tuple[type[BaseException], ...] = ()) -> None:
        """``run`` handles ``event``. When it fails, :meth:`dispatch` returns ``failed_result``.
        Errors of the ``answers`` types are the caller's answer (a form that says "not saved: …")
        and go back to it instead of to the failsafe."""
        if event not in EVENTS:
            raise InvalidParameterError(f"{event!r} is not a kiosk event; the flow knows {', '.join(sorted(EVENTS))}")
        self._handlers[event] = _Handler(run, failed_result, tuple(answers))

    def missing_handlers(self) -> frozenset[str]:
        return EVENTS - self._handlers.keys()

    def on_enter(self, state: State, action: Callable[[], None]) -> None:
        self._enter_actions[state].append(action)

    def on_exit(self, state: State, action: Callable[[], None]) -> None:
        self._exit_actions[state].append(action)

    def on_change(self, listener: Callable[[State, State], None]) -> None:
        """``listener(new, old)`` after every change of state (after the enter actions)."""
        self._listeners.append(listener)

    # ------------------------------------------------------------------------ dispatch
    def dispatch(self, event: str, *args, **kwargs):
        """Run ``event``'s handler; any error lands in FAILSAFE and returns its ``failed_result``."""
        handler = self._handlers.get(event)
        if self._depth:
            # Inside another event: its dispatch owns the failure (one failsafe entry, the
            # outermost event named).
            return self._run(event, handler, args, kwargs)
        self._depth += 1
        try:
            return self._run(event, handler, args, kwargs)
        except BokehBoothError as e:
            if handler is not None and isinstance(e, handler.answers):
                raise
            self.fail(e.visitor_message, f"{type(e).__name__}: {e}")
        except Exception as e:  # a bug must not leave a visitor stuck on a frozen screen
            if handler is not None and isinstance(e, handler.answers):
                raise
            log.exception("unexpected error in the kiosk event %s", event)
            self.fail(BokehBoothError.visitor_message, f"unexpected {type(e).__name__} in {event}: {e}")
        finally:
            self._depth -= 1
        return None if handler is None else handler.failed_result

    @staticmethod
    def _run(event: str, handler: _Handler | None, args, kwargs):
        if handler is None:     # a wiring bug, not something the visitor chose: the generic message
            raise LookupError(f"no handler for the kiosk event {event!r}")
        return handler.run(*args, **kwargs)

    # -------------------------------------------------------------------------- states
    def go(self, new: State) -> None:
        """Move to ``new`` (no-op if there already): exit actions of the old state, enter actions
        of the new one, then the listeners. A move the table does not allow is an error."""
        old = self.state
        if new is old:
            return
        if new not in TRANSITIONS[old] and new not in ALWAYS:
            raise InvalidParameterError(f"the kiosk cannot go from {old.value} to {new.value}")
        if new is State.FAILSAFE:
            self._enter_failsafe()
            return
        for action in self._exit_actions[old]:
            action()
        self.state = new
        log.info("kiosk: %s -> %s", old.value, new.value)
        for action in self._enter_actions[new]:
            action()
        for listener in self._listeners:
            listener(new, old)

    def fail(self, visitor_message: str, operator_message: str, *, during: str | None = None) -> None:
        """Record the failure and enter FAILSAFE with ``visitor_message`` on the screen."""
        during = during or self.state.value
        log.error("failure in %s: %s", during, operator_message)
        self.note_failure(visitor_message, operator_message, during=during)
        self.failsafe_message = visitor_message
        self._enter_failsafe()

    def note_failure(self, visitor_message: str, operator_message: str, *, during: str) -> None:
        """Record a failure for the operator without changing state (a background job's)."""
        self.last_failure = Failure(visitor_message, operator_message, self._wall_clock(), during)

    def _enter_failsafe(self) -> None:
        old = self.state
        if old is State.FAILSAFE:
            return
        # The state changes first: whatever fails below, the visitor is in FAILSAFE, and the
        # failsafe's own actions are logged, never raised (raising here would have nowhere to go).
        self.state = State.FAILSAFE
        log.info("kiosk: %s -> %s", old.value, State.FAILSAFE.value)
        actions = [*self._exit_actions[old], *self._enter_actions[State.FAILSAFE],
                   *(lambda listener=listener: listener(State.FAILSAFE, old) for listener in self._listeners)]
        for action in actions:
            try:
                action()
            except Exception:
                log.exception("an action while entering the failsafe state failed")


__all__ = ["ACTIONS", "ALWAYS", "BACK", "CALLBACKS", "EVENTS", "Failure", "KioskFlow", "State", "TRANSITIONS"]
