"""Every screen, in every language the kiosk speaks, at two screen sizes: every text fits its widget.

The screens are put in each situation that changes their texts (empty and full gallery, the lens
numbers shown, a focus the rig cannot make, the last layer of a shot, an export's outcome, a
wrong and a locked PIN, each failure message), then every visible label, button and picture
placeholder is measured with its own font (:func:`tests.ui.texts.fit_problem`). German is the
longest language so far; a new ``.ts`` is checked the moment it is compiled.
"""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtWidgets import QApplication

from app.gallery.export import ExportReport, RefusedFile, StickRemovedError
from app.shoot.events import ShotProgress
from app.ui import i18n
from app.ui.controller import FocusChoice, State
from app.ui.pin import PinOutcome, PinResult
from app.ui.style import Metrics
from tests.ui.texts import catalogue_sources, describe, fit_problem, visible_texts


def message_sources() -> list[str]:
    import xml.etree.ElementTree as ET

    ts = i18n.translations_dir() / "bokeh_booth_de.ts"
    return [m.find("source").text for c in ET.parse(ts).iter("context") if c.find("name").text == i18n.MESSAGES
            for m in c.iter("message")]


def situations(window, store, entries):
    """(name, action) pairs: each action puts one screen in one situation."""
    c = window.controller
    screens = window.screens

    def show(state):
        window._show(state)

    def attract_empty():
        show(State.ATTRACT)

    def focus_infeasible():
        show(State.FOCUS)
        screens[State.FOCUS]._focus(FocusChoice(float("inf"), False, 0, message_sources()[-1]))

    class RunningShot:           # stands for a shot still running in its worker (the button says so)
        def stop(self):
            pass

        def join(self, _timeout=None):
            return True

    def focus_busy():
        show(State.FOCUS)
        c._shot = RunningShot()
        screens[State.FOCUS]._update_button()

    def shot_done():
        c._shot = None
        show(State.FOCUS)

    def shooting():
        show(State.SHOOTING)
        screens[State.SHOOTING]._progress(ShotProgress("capturing", 12, 12, 48, 48, 10.0, 100.0))

    def shooting_planning():
        show(State.SHOOTING)
        screens[State.SHOOTING]._progress(ShotProgress("planning", 0, 0, 0, 0, 0.0, 30.0))

    def result_exported():
        c.result_entry = entries[0]
        show(State.RESULT)
        c.last_export_report = ExportReport("STICK", "BokehBooth", (), (RefusedFile(entries[1].id, "damaged"),),
                                            tuple(e.id for e in entries), True)
        screens[State.RESULT]._export_finished("", True)

    def result_stick_pulled():
        c.result_entry = entries[0]
        show(State.RESULT)
        screens[State.RESULT]._export_finished(StickRemovedError.visitor_message, False)

    def look_expert():
        show(State.LOOK)
        screens[State.LOOK].expert.click()

    def gallery_select():
        show(State.GALLERY)
        screens[State.GALLERY].select.click()

    def gallery_picture():
        show(State.GALLERY)
        screens[State.GALLERY].open_picture(entries[0].id)

    def login_wrong():
        show(State.OPERATOR_LOGIN)
        screens[State.OPERATOR_LOGIN].show_result(PinResult(PinOutcome.WRONG, attempts_left=2))

    def login_locked():
        show(State.OPERATOR_LOGIN)
        screens[State.OPERATOR_LOGIN].show_result(PinResult(PinOutcome.LOCKED, retry_in_s=300.0))

    items = [("attract-empty", attract_empty), ("scene", lambda: show(State.SCENE)), ("look", lambda: show(State.LOOK)),
             ("look-expert", look_expert), ("focus", lambda: show(State.FOCUS)), ("focus-infeasible", focus_infeasible),
             ("focus-busy", focus_busy), ("focus-free", shot_done),
             ("shooting", shooting), ("shooting-planning", shooting_planning), ("result-exported", result_exported),
             ("result-stick-pulled", result_stick_pulled), ("gallery-empty", lambda: show(State.GALLERY)),
             ("login", lambda: show(State.OPERATOR_LOGIN)), ("login-wrong", login_wrong), ("login-locked", login_locked)]
    for index, message in enumerate(message_sources()):
        def failsafe(message=message):
            c.flow.failsafe_message = message      # what the flow holds after a failure
            show(State.FAILSAFE)
        items.append((f"failsafe-{index}", failsafe))

    def add_pictures():
        for n in range(6):
            entries.append(store.add(np.full((60, 90, 3), 40 * n, np.uint8), {"scene_name": "fence"}))

    items += [("add-pictures", add_pictures), ("attract", lambda: show(State.ATTRACT)),
              ("gallery", lambda: show(State.GALLERY)), ("gallery-select", gallery_select),
              ("gallery-picture", gallery_picture), ("result", lambda: (setattr(c, "result_entry", entries[0]),
                                                                        show(State.RESULT)))]
    # result-exported and result-stick-pulled need a picture: run them after add-pictures.
    late = {"result-exported", "result-stick-pulled", "gallery-picture"}
    return [i for i in items if i[0] not in late] + [i for i in items if i[0] in late]


@pytest.mark.parametrize("size", [(1280, 800), (1920, 1080)], ids=["1280x800", "1920x1080"])
def test_every_text_fits_on_every_screen_in_every_language(qtbot, kiosk_config, station, store, scenes, size):
    from app.ui.controller import KioskController
    from app.ui.window import KioskWindow

    width, height = size
    controller = KioskController(kiosk_config, station, store, scenes=scenes, start_workers=False)
    window = KioskWindow(controller, metrics=Metrics(96.0, width, height), development=True)
    qtbot.addWidget(window)
    window.resize(width, height)
    window.show()
    entries: list = []
    problems, checked, screens_seen = [], 0, set()
    english = catalogue_sources()
    try:
        assert len(window.languages.codes) >= 2, "no translation is compiled (run make setup)"
        controller.look = controller.looks["portrait"]     # the screens are shown directly, not walked to
        steps = situations(window, store, entries)
        for name, action in steps:
            action()
            for code in window.languages.codes:
                window.languages.set_language(code)
                for _ in range(3):      # layout requests post further ones (a scroll area resizes its content)
                    QApplication.processEvents()
                assert window.size().width() == width and window.size().height() == height, (
                    f"{name} in {code}: the window grew to {window.width()}x{window.height()}")
                screen = window.current_screen()
                screens_seen.add(screen.objectName())
                for widget, text in visible_texts(screen):
                    checked += 1
                    problem = fit_problem(widget, window)
                    if problem:
                        problems.append(f"{name} [{code}] {describe(widget)} {text!r}: {problem}")
                    own_name = widget.objectName().startswith("language-")   # each name in its own language
                    if code == "de" and text in english and text not in ("OK",) and not own_name:
                        problems.append(f"{name} [de] {describe(widget)} shows English {text!r}")
            window.languages.set_language(window.languages.default)
    finally:
        window.shutdown()
    assert not problems, "\n".join(problems)
    visitor_screens = {f"screen-{s.value}" for s in State} - {"screen-operator"}
    assert screens_seen == visitor_screens
    assert checked > 400
