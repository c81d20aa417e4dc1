"""Where the kiosk's buttons are on its output, for tests that drive it from outside the process.

A test that clicks through sway (or QEMU's input injection) needs screen coordinates. The same
code at the same size lays the same widgets out the same way, so this builds the real
:class:`~app.ui.window.KioskWindow` in the test's own (offscreen) Qt application with the metrics
the kiosk logged ("UI metrics: WxH px at D dpi"), walks its controller through the states of a
visit, and records the centre of each named button in window coordinates.
"""

from __future__ import annotations

import re

UI_METRICS = re.compile(r"UI metrics: (\d+)x(\d+) px at ([\d.]+) dpi")


def metrics_from_log(text: str) -> tuple[int, int, float]:
    found = UI_METRICS.findall(text)
    if not found:
        raise AssertionError("the kiosk logged no 'UI metrics' line")
    width, height, dpi = found[-1]
    return int(width), int(height), float(dpi)


def visit_button_centres(config, width: int, height: int, dpi: float, *, scene: str = "room-spheres",
                         look: str = "portrait") -> dict[str, tuple[int, int]]:
    """{"scene": (x, y), "look": ..., "take": ...} in the UI window's pixels."""
    from PySide6.QtWidgets import QApplication, QPushButton

    from app.ui.controller import KioskController
    from app.ui.style import Metrics
    from app.ui.window import KioskWindow

    class NoStation:  # the layout needs no devices: nothing here shoots (start_workers=False)
        display = None

    class NoStore:
        root = None

        def entries(self):
            return []

    app = QApplication.instance()
    controller = KioskController(config, NoStation(), NoStore(), start_workers=False)
    window = KioskWindow(controller, metrics=Metrics(dpi, width, height))
    window.setFixedSize(width, height)
    window.show()
    centres = {}
    try:
        def centre(name: str) -> tuple[int, int]:
            app.processEvents()
            buttons = [b for b in window.current_screen().findChildren(QPushButton, name) if b.isVisible()]
            assert buttons, f"no visible button {name!r} on {window.current_screen().objectName()}"
            point = buttons[0].mapTo(window, buttons[0].rect().center())
            return point.x(), point.y()

        controller.start_visit()
        centres["scene"] = centre(f"scene-{scene}")
        controller.choose_scene(scene)
        centres["look"] = centre(f"look-{look}")
        controller.choose_look(look)
        centres["take"] = centre("take")
    finally:
        window.shutdown()
        window.deleteLater()
        app.processEvents()
    return centres
