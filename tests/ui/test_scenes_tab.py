"""The operator's Scenes tab with a real scene library and a folder standing for a USB stick:
the stick's files are listed with the product's thumbnail and verdict, an import puts the scene
in the visitor's list at once, hiding and removing take it out again."""

from __future__ import annotations

import pytest
from PySide6.QtWidgets import QLabel, QPushButton

from app.gallery.export import FolderMedia
from app.ui.controller import State
from tests.render.blender_style import blender_style_glb
from tests.ui.test_operator import log_in

TIMEOUT_MS = 60_000


@pytest.fixture
def curator_kiosk(qtbot, kiosk_config, station, store, stick, settings_file, pin_clock, tmp_path):
    from app.scenes.library import SceneLibrary
    from app.ui.controller import KioskController
    from app.ui.style import Metrics
    from app.ui.window import KioskWindow

    def sticks():
        return [FolderMedia(stick, label="MUSEUM")] if stick.is_dir() else []

    controller = KioskController(kiosk_config, station, store, library=SceneLibrary(tmp_path / "data" / "scenes"),
                                 sticks_provider=sticks, settings_path=settings_file,
                                 diagnostics_dir=tmp_path / "diagnostics", pin_clock=pin_clock)
    window = KioskWindow(controller, metrics=Metrics(96.0, 1280, 800), development=True)
    qtbot.addWidget(window)
    window.resize(1280, 800)
    window.show()
    yield window
    window.shutdown()


def tap(qtbot, widget_parent, name: str) -> None:
    from PySide6.QtCore import Qt

    def visible():
        return [w for w in widget_parent.findChildren(QPushButton, name) if w.isVisible()]

    qtbot.waitUntil(lambda: bool(visible()), timeout=5_000)      # new rows are shown by the event loop
    found = visible()
    assert found[0].isEnabled(), f"button {name!r} is disabled"
    qtbot.mouseClick(found[0], Qt.MouseButton.LeftButton)


def test_import_from_a_stick_updates_the_visitor_list(qtbot, curator_kiosk, stick):
    window, controller = curator_kiosk, curator_kiosk.controller
    before = [s.name for s in controller.scenes]
    assert {"room-spheres", "fence", "holiday"} <= set(before)
    log_in(qtbot, window)
    screen = window.current_screen()
    tab = screen.scenes_tab
    screen.tabs.setCurrentWidget(tab)
    assert tab.findChildren(QPushButton, "scene-hide-fence")            # the bundled scenes are listed

    stick.mkdir()
    (stick / "Apples.glb").write_bytes(blender_style_glb(focus_m=2.0))
    (stick / "glass.glb").write_bytes(blender_style_glb(blend=True))
    controller.refresh_sticks()
    qtbot.waitUntil(lambda: bool([w for w in tab.findChildren(QPushButton, "scenes-stick-0") if w.isVisible()]),
                    timeout=10_000)
    tap(qtbot, tab, "scenes-stick-0")
    qtbot.waitUntil(lambda: len(controller.scene_admin.reports) == 2 and not controller.scene_admin.busy,
                    timeout=TIMEOUT_MS)
    texts = [w.text() for w in tab.stick_host.findChildren(QLabel)]
    assert any("glass.glb: refused:" in t and "BLEND" in t for t in texts)
    assert any("Apples.glb: ok:" in t and "focus 2.00 m (from the file)" in t for t in texts)
    thumbs = [w for w in tab.stick_host.findChildren(QLabel) if w.pixmap() is not None and not w.pixmap().isNull()]
    assert len(thumbs) == 1                                             # the good file's thumbnail
    assert len([w for w in tab.stick_host.findChildren(QPushButton) if w.objectName().startswith("scenes-import")]) == 1

    import_button = [w for w in tab.stick_host.findChildren(QPushButton) if w.objectName().startswith("scenes-import")][0]
    tap(qtbot, tab.stick_host, import_button.objectName())
    qtbot.waitUntil(lambda: "apples" in [s.name for s in controller.scenes], timeout=TIMEOUT_MS)
    assert "imported" in tab.status.text()
    # The visitor's scene screen has the new tile, with the product's thumbnail.
    visitor = window.screens[State.SCENE]
    assert "apples" in visitor.tiles
    tap(qtbot, tab, "scene-hide-apples")
    assert "apples" not in [s.name for s in controller.scenes] and "apples" not in visitor.tiles
    tap(qtbot, tab, "scene-hide-apples")                          # "Show"
    assert "apples" in visitor.tiles
    tab.name_edits["apples"].setText("Apples")
    tap(qtbot, tab, "scene-rename-apples")
    assert [s.display_name for s in controller.scenes if s.name == "apples"] == ["Apples"]
    tap(qtbot, tab, "scene-remove-apples")
    assert "apples" in visitor.tiles                                # the first tap only asks
    tap(qtbot, tab, "scene-remove-apples")
    assert "apples" not in visitor.tiles and [s.name for s in controller.scenes] == before
    tap(qtbot, tab, "scenes-eject")
    assert controller.scene_admin.stick is None


def test_a_curators_scene_name_is_shown_as_it_is_on_the_german_screen(qtbot, kiosk_config, station, store,
                                                                        settings_file, pin_clock, tmp_path):
    """The bundled scenes' names are UI texts (translated, context "scenes"); a name the curator
    gave is data and stays as it was typed — even one that reads like a bundled scene's English
    name, which the "no English left" check then must not count as English."""
    from app.scenes.library import SceneLibrary
    from app.ui import i18n
    from app.ui.controller import KioskController
    from app.ui.style import Metrics
    from app.ui.window import KioskWindow
    from tests.ui.test_languages import assert_no_english
    from tests.ui.texts import catalogue_sources

    library = SceneLibrary(tmp_path / "data" / "scenes")
    source = tmp_path / "garden.glb"
    source.write_bytes(blender_style_glb(focus_m=2.0))
    library.add(source, name="curators-lights", display_name="Holiday lights")
    controller = KioskController(kiosk_config, station, store, library=library, settings_path=settings_file,
                                 diagnostics_dir=tmp_path / "diagnostics", pin_clock=pin_clock)
    window = KioskWindow(controller, metrics=Metrics(96.0, 1280, 800), development=True)
    qtbot.addWidget(window)
    window.resize(1280, 800)
    window.show()
    try:
        window.languages.set_language("de")
        controller.start_visit()
        tiles = window.screens[State.SCENE].tiles
        curators = [w for w in tiles["curators-lights"].findChildren(QLabel) if w.text() == "Holiday lights"]
        assert curators and all(i18n.source_of(w) == ("", "Holiday lights") for w in curators), [i18n.source_of(w) for w in curators]
        bundled = [w.text() for w in tiles["holiday"].findChildren(QLabel) if i18n.source_of(w) is not None]
        assert bundled and "Holiday lights" not in bundled             # the bundled one in German
        assert_no_english(window, "scene", catalogue_sources(), data={"Holiday lights"})
    finally:
        window.shutdown()
