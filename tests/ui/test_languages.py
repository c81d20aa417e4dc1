"""Languages: the translation files are complete and current, a visitor's language switch changes
every text they see (walking the widget tree: no English left on a German screen), the choice
lasts one visit and the idle return gives the next visitor the operator's default.

Independent truths: the ``.ts`` files are re-extracted from the sources by ``pyside6-lupdate``
here (a text added without its translation fails); the English sources are read from the ``.ts``
XML, not from the code under test.
"""

from __future__ import annotations

import re
import shutil
import xml.etree.ElementTree as ET

import pytest
from PySide6.QtCore import Qt

from app.errors import CameraError, ConfigError
from app.ui import i18n
from app.ui.controller import State
from tests.ui.test_flow import press, wait_for_state, walk_to_focus
from tests.ui.texts import catalogue_sources, describe, visible_texts

PLACEHOLDER = re.compile(r"\{[a-z_]+\}|%n")
# Shown as they are in every language: the name of the exhibit, digits, masked PIN dots, "OK".
SAME_IN_EVERY_LANGUAGE = {"Bokeh Booth", "OK"}


def messages(ts) -> dict[tuple[str, str], ET.Element]:
    return {(c.find("name").text, m.find("source").text): m
            for c in ET.parse(ts).iter("context") for m in c.iter("message")}


def test_german_is_complete_with_the_same_placeholders():
    ts = i18n.translations_dir() / "bokeh_booth_de.ts"
    found = messages(ts)
    assert len(found) >= 90
    for (context, source), message in found.items():
        translation = message.find("translation")
        assert translation.get("type") is None, f"{context}: {source!r} is {translation.get('type')}"
        forms = [f.text for f in translation.findall("numerusform")] if message.get("numerus") else [translation.text]
        for form in forms:
            assert form and form.strip(), f"{context}: {source!r} has an empty translation"
            assert sorted(PLACEHOLDER.findall(form)) == sorted(PLACEHOLDER.findall(source)), (
                f"{context}: {source!r} -> {form!r}: the placeholders differ")


def test_english_has_its_plural_forms():
    found = messages(i18n.translations_dir() / "bokeh_booth_en.ts")
    assert found and all(m.get("numerus") == "yes" for m in found.values())
    for (context, source), message in found.items():
        forms = [f.text for f in message.find("translation").findall("numerusform")]
        assert len(forms) == 2 and all(forms) and "(s)" not in "".join(forms), source


def test_the_translation_files_hold_every_text_of_the_sources(tmp_path):
    """lupdate over today's sources finds nothing new: every marked text is translated."""
    from scripts.update_translations import extract

    for name in ("bokeh_booth_de.ts", "bokeh_booth_en.ts"):
        committed = i18n.translations_dir() / name
        fresh = tmp_path / name
        shutil.copy(committed, fresh)
        extract([fresh], quiet=True)
        assert fresh.read_bytes() == committed.read_bytes(), (
            f"{name} is not current: run python -m scripts.update_translations and translate the new texts")


def test_the_compiled_translations_are_current():
    for ts in i18n.translations_dir().glob("*.ts"):
        qm = ts.with_suffix(".qm")
        assert qm.is_file() and qm.stat().st_mtime >= ts.stat().st_mtime, f"{qm.name} is stale: run make setup"


def test_every_failure_message_look_and_scene_is_translated(scenes):
    import app.gallery.export  # noqa: F401  (the modules defining visitor messages)
    import app.gallery.udisks  # noqa: F401
    from app.errors import BokehBoothError
    from app.optics.presets import load_looks

    found = messages(i18n.translations_dir() / "bokeh_booth_de.ts")

    def subclasses(cls):
        for sub in cls.__subclasses__():
            yield sub
            yield from subclasses(sub)

    for cls in [BokehBoothError, *subclasses(BokehBoothError)]:
        assert (i18n.MESSAGES, cls.visitor_message) in found, f"{cls.__name__}.visitor_message"
    for look in load_looks().values():
        assert (i18n.LOOKS, look.name) in found and (i18n.LOOKS, look.description) in found, look.id
    for scene in scenes:
        assert (i18n.SCENES, scene.display_name) in found, scene.name


def test_plural_forms_in_english_and_german(qapp):
    languages = i18n.Languages("en")
    source = "%n picture(s). Tap one to see it large."
    try:
        assert i18n.tr(i18n.KIOSK, source, 1) == "1 picture. Tap it to see it large."
        assert i18n.tr(i18n.KIOSK, source, 3) == "3 pictures. Tap one to see it large."
        languages.set_language("de")
        assert i18n.tr(i18n.KIOSK, source, 1) == "1 Bild. Tippen Sie es an, um es groß zu sehen."
        assert i18n.tr(i18n.KIOSK, source, 3) == "3 Bilder. Tippen Sie eines an, um es groß zu sehen."
    finally:
        languages.close()


def test_a_dropped_translation_is_a_new_language(tmp_path, qapp):
    """A .ts dropped in the folder and compiled is offered, named in its own language."""
    from scripts.update_translations import compile_all

    tree = ET.parse(i18n.translations_dir() / "bokeh_booth_de.ts")
    for context in tree.iter("context"):
        for message in context.iter("message"):
            if (context.find("name").text, message.find("source").text) == ("language", "English"):
                message.find("translation").text = "Français"
            elif (context.find("name").text, message.find("source").text) == ("kiosk", "Touch to start"):
                message.find("translation").text = "Touchez pour commencer"
    tree.getroot().set("language", "fr")
    tree.write(tmp_path / "bokeh_booth_fr.ts", encoding="utf-8", xml_declaration=True)
    shutil.copy(i18n.translations_dir() / "bokeh_booth_en.ts", tmp_path)
    compile_all(tmp_path)
    languages = i18n.Languages("fr", directory=tmp_path)
    try:
        assert languages.codes == ("en", "fr") and languages.current == "fr"
        assert languages.name("fr") == "Français" and languages.name("en") == "English"
        assert i18n.tr(i18n.KIOSK, "Touch to start") == "Touchez pour commencer"
        languages.reset()
        languages.set_language("en")
        assert i18n.tr(i18n.KIOSK, "Touch to start") == "Touch to start"
        with pytest.raises(ValueError, match="no language 'de'"):
            languages.set_language("de")
    finally:
        languages.close()


# ------------------------------------------------------------------------------ the kiosk
def texts_now(window) -> dict[int, tuple[str, str]]:
    return {id(widget): (describe(widget), text) for widget, text in visible_texts(window.current_screen())}


def assert_no_english(window, where: str, english: set[str], data: set[str] = frozenset()) -> int:
    """Every visible text on the current screen is German (or the same in every language).
    ``data``: texts that are data, shown as they are (a curator's own scene names, context ""),
    not UI texts, even where one reads like an English source text."""
    shown = visible_texts(window.current_screen())
    left = [(describe(w), t) for w, t in shown
            if t in english and t not in SAME_IN_EVERY_LANGUAGE and not w.objectName().startswith("language-")
            and not (t in data and i18n.source_of(w) == ("", t))]
    untranslated = [(describe(w), t) for w, t in shown
                    if i18n.source_of(w) is None and not t.isdigit() and t not in SAME_IN_EVERY_LANGUAGE
                    and set(t) - set("●⌫. ") and not w.objectName().startswith("language-")]
    assert not left, f"{where}: English left on the German screen: {left}"
    assert not untranslated, f"{where}: texts not from the translation system: {untranslated}"
    return len(shown)


def test_switching_language_changes_every_visible_string(qtbot, kiosk, store, stick):
    controller, languages = kiosk.controller, kiosk.languages
    english = catalogue_sources()
    assert languages.codes == ("de", "en") or languages.codes == ("en", "de")
    assert {languages.name(c) for c in languages.codes} == {"English", "Deutsch"}
    before = texts_now(kiosk)
    press(qtbot, kiosk, "language-de")
    assert languages.current == "de"
    after = texts_now(kiosk)
    changed = [k for k in before if before[k][1] != after.get(k, ("", ""))[1]]
    same = [before[k] for k in before if k not in changed and before[k][1] not in SAME_IN_EVERY_LANGUAGE
            and not before[k][0].startswith("QPushButton language-")]
    assert changed and not same, f"unchanged after the switch: {same}"
    checked = assert_no_english(kiosk, "attract", english)

    # The whole visit in German, screen by screen.
    walk_to_focus(qtbot, kiosk)
    checked += assert_no_english(kiosk, "focus", english)
    controller.back()
    checked += assert_no_english(kiosk, "look", english)
    press(qtbot, kiosk, "expert")
    checked += assert_no_english(kiosk, "look with the lens numbers", english)
    controller.back()
    checked += assert_no_english(kiosk, "scene", english)
    press(qtbot, kiosk, "scene-room-spheres")
    press(qtbot, kiosk, "look-portrait")
    qtbot.waitUntil(lambda: controller.can_take_picture, timeout=20_000)
    press(qtbot, kiosk, "take")
    qtbot.waitUntil(lambda: controller.last_progress is not None or controller.state is not State.SHOOTING,
                    timeout=20_000)
    if controller.state is State.SHOOTING:
        checked += assert_no_english(kiosk, "shooting", english)
    wait_for_state(qtbot, controller, State.RESULT)
    stick.mkdir()
    controller.refresh_sticks()
    result = kiosk.current_screen()
    qtbot.waitUntil(lambda: result.export.isVisible(), timeout=5_000)
    press(qtbot, kiosk, "export")
    qtbot.waitUntil(lambda: "Stick abziehen" in result.export_text.text(), timeout=10_000)
    assert result.export_text.text() == "1 Bild kopiert. Sie können den Stick abziehen."
    checked += assert_no_english(kiosk, "result", english)
    press(qtbot, kiosk, "result-gallery")
    checked += assert_no_english(kiosk, "gallery", english)
    assert kiosk.current_screen().hint.text().startswith("1 Bild.")
    controller.go_home()
    assert languages.current == "de"                 # kept through the visit (no idle return)
    controller.request_operator()
    checked += assert_no_english(kiosk, "staff PIN", english)
    controller.back()
    controller.start_visit()
    controller._fail(CameraError.visitor_message, "CameraError: stands for a camera that stopped answering")
    checked += assert_no_english(kiosk, "failsafe", english)
    assert kiosk.current_screen().message.text() == ("Die Kamerastation braucht einen Moment. "
                                                      "Bitte versuchen Sie es noch einmal.")
    controller.go_home()

    # And back: every text English again, as the sources say.
    press(qtbot, kiosk, "language-en")
    for widget, text in visible_texts(kiosk.current_screen()):
        source = i18n.source_of(widget)
        if source is not None and source[0] and "{" not in source[1] and "%n" not in source[1]:
            assert text == source[1], describe(widget)
    assert checked > 60


def test_the_idle_return_gives_the_next_visitor_the_default_language(qtbot, kiosk):
    controller, languages = kiosk.controller, kiosk.languages
    press(qtbot, kiosk, "language-de")
    qtbot.mouseClick(kiosk.current_screen(), Qt.MouseButton.LeftButton)        # "Zum Starten berühren"
    assert controller.state is State.SCENE and languages.current == "de"
    controller.back()                                   # back to the attract screen: still the same visitor
    assert languages.current == "de"
    controller.start_visit()
    controller.idle_timeout()                           # nobody touched the screen for idle_return_s
    assert controller.state is State.ATTRACT and languages.current == "en"
    assert kiosk.current_screen().invite.text() == "Touch to start"
    assert kiosk.screens[State.ATTRACT].language_buttons["en"].isChecked()


def test_a_language_chosen_on_the_attract_screen_resets_after_the_idle_time(qtbot, kiosk):
    kiosk.controller.idle_return_s = 0.3
    press(qtbot, kiosk, "language-de")
    assert kiosk.current_screen().invite.text() == "Zum Starten berühren"
    qtbot.waitUntil(lambda: kiosk.languages.current == "en", timeout=3_000)
    assert kiosk.current_screen().invite.text() == "Touch to start"


def test_the_operator_chooses_the_default_language(qtbot, kiosk_config, station, store, scenes, caplog, tmp_path):
    from app.ui.controller import KioskController
    from app.ui.style import Metrics
    from app.ui.window import KioskWindow

    config = kiosk_config.with_overrides("kiosk", language="de")
    controller = KioskController(config, station, store, scenes=scenes, start_workers=False)
    window = KioskWindow(controller, metrics=Metrics(96.0, 1280, 800), development=True)
    qtbot.addWidget(window)
    try:
        assert window.languages.current == "de"
        assert window.current_screen().invite.text() == "Zum Starten berühren"
        window.languages.set_language("en")
        controller.start_visit()
        controller.idle_timeout()
        assert window.languages.current == "de"
    finally:
        window.shutdown()
    # Only the languages there are translation files for can be configured (the operator's
    # settings page offers them as choices) …
    from app.config import SCHEMA

    assert SCHEMA["kiosk"]["language"].choices == ("en", "de")
    with pytest.raises(ConfigError, match="language = 'xx' is not one of en, de"):
        kiosk_config.with_overrides("kiosk", language="xx")
    # … and one whose file is not compiled falls back to English, with a log line.
    languages = i18n.Languages("de", directory=tmp_path)
    try:
        assert languages.codes == ("en",) and languages.current == "en"
        assert "'de' is not available" in caplog.text
    finally:
        languages.close()
