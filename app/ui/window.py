"""The kiosk window: one stacked widget with a screen per controller state, and the touch guard.

- Every press or touch anywhere in the application restarts the controller's idle clock.
- A visitor has no way out: the window has no decorations in kiosk mode, ignores close requests
  (Alt+F4, a compositor's close) and swallows the standard quit/close shortcuts; only the
  operator's "Restart the kiosk" (or SIGTERM from systemd) ends the application.
"""

from __future__ import annotations

import logging

from PySide6.QtCore import QEvent, QObject, Qt, QTimer
from PySide6.QtGui import QKeySequence
from PySide6.QtWidgets import QApplication, QStackedWidget, QVBoxLayout, QWidget

from app.ui import i18n
from app.ui.controller import State
from app.ui.screens.gallery import GalleryScreen
from app.ui.screens.operator import OperatorLoginScreen, OperatorScreen
from app.ui.screens.visitor import (
    AttractScreen,
    FailsafeScreen,
    FocusScreen,
    LookScreen,
    ResultScreen,
    SceneScreen,
    ShootingScreen,
)
from app.ui.style import Metrics, style_sheet

log = logging.getLogger(__name__)

SCREENS = {
    State.ATTRACT: AttractScreen,
    State.SCENE: SceneScreen,
    State.LOOK: LookScreen,
    State.FOCUS: FocusScreen,
    State.SHOOTING: ShootingScreen,
    State.RESULT: ResultScreen,
    State.GALLERY: GalleryScreen,
    State.OPERATOR_LOGIN: OperatorLoginScreen,
    State.OPERATOR: OperatorScreen,
    State.FAILSAFE: FailsafeScreen,
}

_ACTIVITY_EVENTS = {QEvent.Type.MouseButtonPress, QEvent.Type.TouchBegin, QEvent.Type.TouchUpdate}
_BLOCKED_SHORTCUTS = (QKeySequence.StandardKey.Quit, QKeySequence.StandardKey.Close)


class _TouchGuard(QObject):
    """Application-wide event filter: touches feed the idle clock; quit shortcuts are swallowed."""

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller

    def eventFilter(self, watched, event) -> bool:
        kind = event.type()
        if kind in _ACTIVITY_EVENTS:
            self.controller.note_activity()
        elif kind in (QEvent.Type.KeyPress, QEvent.Type.ShortcutOverride):
            return is_escape_key(event)
        return False


def is_escape_key(event) -> bool:
    """Keys that close or quit windows: Escape, Alt+F4, Ctrl+Q, Ctrl+W and the platform's own."""
    key, modifiers = event.key(), event.modifiers()
    ctrl = bool(modifiers & Qt.KeyboardModifier.ControlModifier)
    alt = bool(modifiers & Qt.KeyboardModifier.AltModifier)
    return (key == Qt.Key.Key_Escape or (alt and key == Qt.Key.Key_F4)
            or (ctrl and key in (Qt.Key.Key_Q, Qt.Key.Key_W))
            or any(event.matches(k) for k in _BLOCKED_SHORTCUTS))


class KioskWindow(QWidget):
    def __init__(self, controller, *, metrics: Metrics | None = None, development: bool = False,
                 languages: i18n.Languages | None = None, parent: QWidget | None = None):
        super().__init__(parent)
        app = QApplication.instance()
        self.controller = controller
        self.metrics = metrics or Metrics.for_screen(app.primaryScreen() if app else None)
        self.development = development
        self._closing_allowed = False
        self.setObjectName("kiosk")
        self.setWindowTitle("Bokeh Booth")
        self.setAttribute(Qt.WidgetAttribute.WA_StyledBackground, True)
        self.setStyleSheet(style_sheet(self.metrics))
        # The visitor's language: the operator's default, a visitor's choice on the attract
        # screen, back to the default when the kiosk returns to the attract loop by itself.
        self.languages = languages or i18n.Languages(str(controller.config.get("kiosk", "language")), parent=self)
        self._own_languages = languages is None
        if not development:
            self.setWindowFlags(Qt.WindowType.FramelessWindowHint | Qt.WindowType.WindowStaysOnTopHint)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.stack = QStackedWidget()
        layout.addWidget(self.stack)
        self.screens = {}
        for state, kind in SCREENS.items():
            screen = kind(controller, self.metrics)
            screen.setObjectName(f"screen-{state.value}")
            self.screens[state] = screen
            self.stack.addWidget(screen)
        self._current = None
        self.screens[State.ATTRACT].bind_languages(self.languages)
        self.languages.changed.connect(self._language_changed)
        # A visitor who picked a language on the attract screen and walked away: the next one
        # gets the default again after the idle time.
        self._language_timer = QTimer(self)
        self._language_timer.setObjectName("language-idle")
        self._language_timer.setSingleShot(True)
        self._language_timer.timeout.connect(self._language_idle)
        controller.idle_returned.connect(self.languages.reset)
        controller.state_changed.connect(self._state_changed)
        self._guard = _TouchGuard(controller, self)
        if app is not None:
            app.installEventFilter(self._guard)
        self._show(controller.state)

    def _language_changed(self, _code: str) -> None:
        i18n.retranslate(self)
        self._arm_language_timer()

    def _arm_language_timer(self) -> None:
        if self.controller.state is State.ATTRACT and self.languages.current != self.languages.default:
            self._language_timer.start(int(self.controller.idle_return_s * 1000))
        else:
            self._language_timer.stop()

    def _language_idle(self) -> None:
        if self.controller.state is State.ATTRACT:
            self.languages.reset()

    def current_screen(self):
        return self.stack.currentWidget()

    def _state_changed(self, new: str, _old: str) -> None:
        self._show(State(new))
        self._arm_language_timer()

    def _show(self, state: State) -> None:
        screen = self.screens[state]
        if self._current is not None and self._current is not screen:
            self._current.on_leave()
        self.stack.setCurrentWidget(screen)
        self._current = screen
        screen.on_enter()

    def show_kiosk(self, screen=None) -> None:
        """Show the window: in development an ordinary window, else full screen on ``screen`` (a
        QScreen; the UI's output). The screen is set before ``showFullScreen``: a bare one asks
        the compositor for its primary output, which may be the layer display's."""
        if self.development:
            self.resize(min(1600, self.metrics.screen_width_px), min(1000, self.metrics.screen_height_px))
            self.show()
            return
        if screen is not None:
            self.setScreen(screen)
            self.setGeometry(screen.geometry())
        self.showFullScreen()

    def closeEvent(self, event) -> None:
        if self._closing_allowed:
            event.accept()
        else:
            log.info("close request ignored: only the operator can leave the kiosk")
            event.ignore()

    def shutdown(self) -> None:
        """Stop the controller's workers and every screen's timers, then close. Safe twice."""
        app = QApplication.instance()
        if app is not None:
            app.removeEventFilter(self._guard)
        if self._current is not None:
            self._current.on_leave()
            self._current = None
        self._language_timer.stop()
        for screen in self.screens.values():
            if hasattr(screen, "shutdown"):
                screen.shutdown()
        self.controller.shutdown()
        if self._own_languages:
            self.languages.close()
        self._closing_allowed = True
        self.close()
