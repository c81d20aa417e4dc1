"""One look for every screen: sizes from the screen's physical size, one style sheet.

Sizes are computed, not guessed: a touch target is at least :data:`MIN_TOUCH_MM` (9 mm) on the
glass, converted to pixels with the screen's physical DPI (``QScreen.physicalDotsPerInch``). A
screen that reports nonsense (Xvfb, some HDMI panels report 0 or absurd sizes) gets
:data:`FALLBACK_DPI`. Text is sized from the screen height so that body text stays legible from a
few metres (about 1/36 of the height: 30 px on a 1080-line screen) and never below 4 mm.

Widgets pick their look with the dynamic property ``role`` (``primary``, ``secondary``, ``quiet``,
``danger``, ``language`` buttons; ``title``, ``subtitle``, ``muted``, ``huge``, ``panel`` labels/frames); nothing
sets colours or fonts of its own.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

log = logging.getLogger(__name__)

MIN_TOUCH_MM = 9.0
FALLBACK_DPI = 96.0
SANE_DPI_RANGE = (50.0, 600.0)
MIN_TEXT_MM = 4.0

COLOURS = {
    "background": "#14161a",
    "panel": "#21252c",
    "panel_border": "#343a44",
    "text": "#f4f1ea",
    "muted": "#a3a9b2",
    "accent": "#f2a33a",
    "accent_pressed": "#c98422",
    "accent_text": "#1b1406",
    "danger": "#e0574f",
    "disabled": "#4a4f58",
}


def px_for_mm(mm: float, dpi: float) -> int:
    """Pixels covering at least ``mm`` millimetres at ``dpi`` dots per inch (rounded up)."""
    return int(math.ceil(mm / 25.4 * dpi - 1e-9))


def sane_dpi(reported: float | None) -> float:
    """``reported`` if it is a believable physical DPI, else :data:`FALLBACK_DPI`."""
    if reported is not None and math.isfinite(reported) and SANE_DPI_RANGE[0] <= reported <= SANE_DPI_RANGE[1]:
        return float(reported)
    log.info("screen reports %r physical DPI; using %g for touch sizes", reported, FALLBACK_DPI)
    return FALLBACK_DPI


@dataclass(frozen=True)
class Metrics:
    """Pixel sizes for one screen."""

    dpi: float
    screen_width_px: int
    screen_height_px: int

    @property
    def touch_px(self) -> int:
        """The smallest side any touch target may have (9 mm)."""
        return px_for_mm(MIN_TOUCH_MM, self.dpi)

    @property
    def body_px(self) -> int:
        return max(px_for_mm(MIN_TEXT_MM, self.dpi), round(self.screen_height_px / 36))

    @property
    def small_px(self) -> int:
        return max(px_for_mm(3.0, self.dpi), round(self.body_px * 0.7))

    @property
    def title_px(self) -> int:
        return round(self.body_px * 1.9)

    @property
    def huge_px(self) -> int:
        return round(self.body_px * 2.6)

    @property
    def button_px(self) -> int:
        """Height of an ordinary button: well above the minimum, for a standing visitor's finger."""
        return max(self.touch_px, round(self.body_px * 2.4))

    @property
    def big_button_px(self) -> int:
        return max(self.touch_px, round(self.body_px * 3.4))

    @property
    def gap_px(self) -> int:
        return max(8, round(self.body_px * 0.6))

    @classmethod
    def for_screen(cls, screen) -> "Metrics":
        """Metrics of a ``QScreen`` (None: a 1920×1080 screen at the fallback DPI)."""
        if screen is None:
            return cls(FALLBACK_DPI, 1920, 1080)
        size = screen.size()
        return cls(sane_dpi(screen.physicalDotsPerInch()), size.width(), size.height())


def style_sheet(m: Metrics) -> str:
    c = COLOURS
    radius = max(6, m.gap_px)
    return f"""
* {{
    font-family: "DejaVu Sans", "Noto Sans", sans-serif;
    font-size: {m.body_px}px;
    color: {c['text']};
}}
QWidget#kiosk, QStackedWidget, QWidget[role="screen"] {{
    background: {c['background']};
}}
QLabel {{ background: transparent; }}
QLabel[role="title"] {{ font-size: {m.title_px}px; font-weight: bold; }}
QLabel[role="huge"] {{ font-size: {m.huge_px}px; font-weight: bold; color: {c['accent']}; }}
QLabel[role="subtitle"] {{ font-size: {round(m.body_px * 1.2)}px; }}
QLabel[role="muted"] {{ color: {c['muted']}; font-size: {m.small_px}px; }}
QLabel[role="error"] {{ color: {c['danger']}; }}
QFrame[role="panel"], QLabel[role="panel"] {{
    background: {c['panel']};
    border: 2px solid {c['panel_border']};
    border-radius: {radius}px;
}}
QPushButton {{
    min-height: {m.button_px}px;
    min-width: {m.button_px}px;
    padding: 0 {m.gap_px * 2}px;
    border-radius: {radius}px;
    border: 2px solid {c['panel_border']};
    background: {c['panel']};
    font-weight: bold;
}}
QPushButton:pressed {{ background: {c['panel_border']}; }}
QPushButton:checked {{ border: 4px solid {c['accent']}; }}
QPushButton:disabled {{ color: {c['disabled']}; border-color: {c['disabled']}; }}
QPushButton[role="primary"] {{
    background: {c['accent']};
    color: {c['accent_text']};
    border: none;
    min-height: {m.big_button_px}px;
    font-size: {round(m.body_px * 1.35)}px;
}}
QPushButton[role="primary"]:pressed {{ background: {c['accent_pressed']}; }}
QPushButton[role="primary"]:disabled {{ background: {c['disabled']}; color: {c['muted']}; }}
QPushButton[role="danger"] {{ border: 3px solid {c['danger']}; }}
QPushButton[objectName^="key-"] {{ font-size: {round(m.body_px * 1.4)}px; }}
QPushButton[role="quiet"] {{
    background: transparent;
    border: none;
    color: {c['muted']};
    font-weight: normal;
    font-size: {m.small_px}px;
}}
/* No font change on :checked: the button's width is laid out for one font (a bolder one is clipped). */
QPushButton[role="language"] {{
    background: transparent;
    border: none;
    color: {c['muted']};
    font-weight: normal;
}}
QPushButton[role="language"]:checked {{
    color: {c['text']};
    border-bottom: 4px solid {c['accent']};
    border-radius: 0;
}}
QPushButton[role="tile"] {{
    padding: {m.gap_px}px;
    font-size: {round(m.body_px * 1.1)}px;
}}
QProgressBar {{
    min-height: {m.touch_px}px;
    border: 2px solid {c['panel_border']};
    border-radius: {radius}px;
    background: {c['panel']};
    text-align: center;
    color: {c['text']};
}}
QProgressBar::chunk {{ background: {c['accent']}; border-radius: {radius - 2}px; }}
QScrollArea {{ border: none; background: transparent; }}
QScrollArea > QWidget > QWidget {{ background: transparent; }}
QScrollBar:vertical {{ width: {m.touch_px}px; background: {c['panel']}; }}
QScrollBar::handle:vertical {{ background: {c['panel_border']}; min-height: {m.touch_px * 2}px;
                               border-radius: {radius}px; }}
QScrollBar::add-line, QScrollBar::sub-line {{ height: 0; }}
QTabBar::tab {{
    min-height: {m.button_px}px;
    min-width: {m.button_px * 2}px;
    padding: 0 {m.gap_px * 2}px;
    background: {c['panel']};
    border: 2px solid {c['panel_border']};
}}
QTabBar::tab:selected {{ border-bottom: 5px solid {c['accent']}; }}
QTabWidget::pane {{ border: 2px solid {c['panel_border']}; }}
QPlainTextEdit, QTextEdit {{
    background: {c['panel']};
    font-family: "DejaVu Sans Mono", monospace;
    font-size: {m.small_px}px;
    border: 2px solid {c['panel_border']};
}}
QLineEdit, QComboBox {{
    min-height: {m.button_px}px;
    background: {c['panel']};
    border: 2px solid {c['panel_border']};
    border-radius: {radius}px;
    padding: 0 {m.gap_px}px;
}}
QComboBox QAbstractItemView {{ background: {c['panel']}; }}
QComboBox QAbstractItemView::item {{ min-height: {m.button_px}px; }}
"""
