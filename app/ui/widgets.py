"""Small widgets every screen uses: picture views, buttons and labels with a style role, the keypad.

Widgets only bind: they show what the controller holds and call its actions; no state of the flow
lives here. Touch sizes come from :class:`app.ui.style.Metrics`. Texts given to :func:`label`,
:func:`button` and :class:`ImageView` are source texts, translated in their ``context``
(:mod:`app.ui.i18n`; ``context=None`` for a text shown as it is, e.g. a digit or a log line).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
from PySide6.QtCore import QT_TRANSLATE_NOOP, QPointF, QRectF, QSize, Qt, Signal
from PySide6.QtGui import QColor, QImage, QImageReader, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QScrollArea,
    QScroller,
    QSizePolicy,
    QVBoxLayout,
    QWidget,
)

from app.ui import i18n
from app.ui.style import COLOURS, Metrics


def qimage_from_rgb8(image: np.ndarray) -> QImage:
    """A QImage holding a copy of an H×W×3 uint8 RGB array."""
    array = np.ascontiguousarray(image)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(f"expected an H×W×3 uint8 image, got shape {array.shape} dtype {array.dtype}")
    height, width = array.shape[:2]
    return QImage(array.data, width, height, 3 * width, QImage.Format.Format_RGB888).copy()


def pixmap_from_file(path: Path | str | None, *, max_side: int | None = None) -> QPixmap | None:
    """The picture in ``path`` (None if missing or unreadable), scaled down to ``max_side`` if given."""
    if path is None:
        return None
    reader = QImageReader(str(path))
    if max_side is not None:
        size = reader.size()
        if size.isValid() and max(size.width(), size.height()) > max_side:
            reader.setScaledSize(size.scaled(max_side, max_side, Qt.AspectRatioMode.KeepAspectRatio))
    image = reader.read()
    return None if image.isNull() else QPixmap.fromImage(image)


def styled(widget: QWidget, role: str | None) -> QWidget:
    if role:
        widget.setProperty("role", role)
    return widget


def label(text: str = "", role: str | None = None, *, wrap: bool = True,
          align: Qt.AlignmentFlag | None = None, context: str | None = i18n.KIOSK) -> QLabel:
    widget = QLabel()
    if text and context:
        i18n.set_text(widget, text, context=context)
    else:
        widget.setText(text)
    widget.setWordWrap(wrap)
    if align is not None:
        widget.setAlignment(align)
    return styled(widget, role)


def button(text: str, on_click: Callable | None = None, role: str | None = None, *,
           name: str | None = None, checkable: bool = False, context: str | None = i18n.KIOSK) -> QPushButton:
    widget = QPushButton()
    if text and context:
        i18n.set_text(widget, text, context=context)
    else:
        widget.setText(text)
    widget.setCheckable(checkable)
    widget.setFocusPolicy(Qt.FocusPolicy.NoFocus)   # touch only: no keyboard focus to steer
    if name:
        widget.setObjectName(name)
    if on_click is not None:
        widget.clicked.connect(lambda _checked=False: on_click())
    return styled(widget, role)


class Screen(QWidget):
    """One page of the kiosk. ``on_enter``/``on_leave`` are called as the controller changes state."""

    def __init__(self, controller, metrics: Metrics, parent: QWidget | None = None):
        super().__init__(parent)
        self.controller = controller
        self.metrics = metrics
        self.setProperty("role", "screen")
        self.setAttribute(Qt.WidgetAttribute.WA_StyledBackground, True)

    def on_enter(self) -> None:
        pass

    def on_leave(self) -> None:
        pass

    def page_layout(self, title: str | None = None) -> QVBoxLayout:
        layout = QVBoxLayout(self)
        gap = self.metrics.gap_px
        layout.setContentsMargins(gap * 2, gap * 2, gap * 2, gap * 2)
        layout.setSpacing(gap)
        if title:
            layout.addWidget(label(title, "title", wrap=False))
        return layout


class ImageView(QWidget):
    """A picture scaled to fit, centred, never distorted; optional tap reporting and a marker.

    ``tapped(x, y)`` gives the tap as fractions of the picture's width and height (taps on the
    letterbox bars are ignored).
    """

    tapped = Signal(float, float)

    def __init__(self, parent: QWidget | None = None, *, placeholder: str = ""):
        super().__init__(parent)
        self._pixmap: QPixmap | None = None
        self._marker: tuple[float, float] | None = None
        self._placeholder = ""
        if placeholder:
            i18n.set_text(self, placeholder)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setMinimumSize(64, 64)

    def set_image(self, image: np.ndarray | QImage | QPixmap | None) -> None:
        if image is None:
            self._pixmap = None
        elif isinstance(image, QPixmap):
            self._pixmap = image
        elif isinstance(image, QImage):
            self._pixmap = QPixmap.fromImage(image)
        else:
            self._pixmap = QPixmap.fromImage(qimage_from_rgb8(image))
        self.update()

    def set_placeholder(self, text: str) -> None:
        self._placeholder = text
        self.update()

    @property
    def placeholder(self) -> str:
        return self._placeholder

    def has_image(self) -> bool:
        return self._pixmap is not None

    def set_marker(self, fraction: tuple[float, float] | None) -> None:
        self._marker = fraction
        self.update()

    def image_rect(self) -> QRectF:
        if self._pixmap is None or self._pixmap.width() == 0:
            return QRectF()
        scale = min(self.width() / self._pixmap.width(), self.height() / self._pixmap.height())
        w, h = self._pixmap.width() * scale, self._pixmap.height() * scale
        return QRectF((self.width() - w) / 2, (self.height() - h) / 2, w, h)

    def paintEvent(self, _event) -> None:
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform)
        rect = self.image_rect()
        if self._pixmap is None:
            if self._placeholder:
                painter.setPen(QColor(COLOURS["muted"]))
                painter.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap,
                                 self._placeholder)
            return
        painter.drawPixmap(rect, self._pixmap, QRectF(self._pixmap.rect()))
        if self._marker is not None:
            x = rect.left() + self._marker[0] * rect.width()
            y = rect.top() + self._marker[1] * rect.height()
            radius = max(12.0, rect.width() * 0.03)
            for colour, width in ((QColor(0, 0, 0, 160), 7), (QColor(COLOURS["accent"]), 3)):
                painter.setPen(QPen(colour, width))
                painter.drawEllipse(QPointF(x, y), radius, radius)
                painter.drawLine(QPointF(x - radius * 1.6, y), QPointF(x - radius * 0.6, y))
                painter.drawLine(QPointF(x + radius * 0.6, y), QPointF(x + radius * 1.6, y))

    def mousePressEvent(self, event) -> None:
        rect = self.image_rect()
        point = event.position()
        if rect.isEmpty() or not rect.contains(point):
            return
        self.tapped.emit((point.x() - rect.left()) / rect.width(), (point.y() - rect.top()) / rect.height())


def touch_scroll_area(content: QWidget) -> QScrollArea:
    """A scroll area that scrolls by dragging a finger (kinetic); the scroll bar stays for a mouse.

    The gesture is the *touch* one: Qt's mouse-button gesture delays and replays presses, which
    loses quick clicks on the buttons inside (and synthetic ones in tests)."""
    area = QScrollArea()
    area.setWidgetResizable(True)
    area.setWidget(content)
    area.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
    QScroller.grabGesture(area.viewport(), QScroller.ScrollerGestureType.TouchGesture)
    return area


class LayoutButton(QPushButton):
    """A button whose content is a layout of widgets (a card): it is as large as that content.

    Its height follows its width where the content wraps (a longer translation takes another
    line): a push button's fixed vertical policy would hold it at the height of its size hint."""

    def __init__(self, parent: QWidget | None = None):
        super().__init__(parent)
        policy = QSizePolicy(QSizePolicy.Policy.Preferred, QSizePolicy.Policy.Minimum)
        policy.setHeightForWidth(True)
        self.setSizePolicy(policy)

    def sizeHint(self) -> QSize:
        layout = self.layout()
        hint = super().sizeHint()
        return hint if layout is None else layout.sizeHint().expandedTo(hint)

    def minimumSizeHint(self) -> QSize:
        layout = self.layout()
        hint = super().minimumSizeHint()
        return hint if layout is None else layout.totalMinimumSize().expandedTo(hint)

    def hasHeightForWidth(self) -> bool:
        layout = self.layout()
        return layout is not None and layout.hasHeightForWidth()

    def heightForWidth(self, width: int) -> int:
        layout = self.layout()
        return layout.totalHeightForWidth(width) if layout is not None else super().heightForWidth(width)


def card_button(on_click: Callable | None = None, role: str | None = "tile", *, name: str | None = None,
                checkable: bool = False) -> LayoutButton:
    widget = LayoutButton()
    widget.setCheckable(checkable)
    widget.setFocusPolicy(Qt.FocusPolicy.NoFocus)
    if name:
        widget.setObjectName(name)
    if on_click is not None:
        widget.clicked.connect(lambda _checked=False: on_click())
    return styled(widget, role)


class PictureTile(LayoutButton):
    """A big button showing a picture with a caption under it."""

    def __init__(self, pixmap: QPixmap | None, caption: str, size: QSize, *, checkable: bool = False,
                 context: str | None = i18n.KIOSK):
        super().__init__()
        self.setProperty("role", "tile")
        self.setCheckable(checkable)
        self.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(8, 8, 8, 8)
        self.picture = ImageView()
        self.picture.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        self.picture.set_image(pixmap)
        self.picture.setMinimumSize(size)
        layout.addWidget(self.picture, 1)
        if caption:
            text = label("", None, align=Qt.AlignmentFlag.AlignCenter)
            # Through set_text even without a context: a caption that is data (a curator's scene
            # name, shown as it is) is then marked as such, not mistaken for a forgotten UI text.
            i18n.set_text(text, caption, context=context)
            text.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
            layout.addWidget(text)


class Keypad(QWidget):
    """An on-screen keypad: digits, optional decimal point, delete, OK. ``submitted(text)`` on OK."""

    submitted = Signal(str)
    changed = Signal(str)

    def __init__(self, metrics: Metrics, *, masked: bool, decimal: bool = False, max_length: int = 12,
                 ok_text: str = QT_TRANSLATE_NOOP("kiosk", "OK"), parent: QWidget | None = None):
        super().__init__(parent)
        self.masked = masked
        self.max_length = max_length
        self._text = ""
        layout = QVBoxLayout(self)
        layout.setSpacing(metrics.gap_px)
        self.display = label("", "title", wrap=False, align=Qt.AlignmentFlag.AlignCenter, context=None)
        self.display.setFixedHeight(metrics.big_button_px)
        self.display.setProperty("role", "panel")
        layout.addWidget(self.display)
        grid = QGridLayout()
        grid.setSpacing(metrics.gap_px)
        side = max(metrics.big_button_px, metrics.touch_px)
        keys = ["1", "2", "3", "4", "5", "6", "7", "8", "9", "." if decimal else "", "0", "⌫"]
        self.keys: dict[str, QPushButton] = {}
        for index, key in enumerate(keys):
            if not key:
                continue
            widget = button(key, lambda k=key: self.press(k), name=f"key-{key}", context=None)
            widget.setMinimumSize(side, side)
            widget.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
            grid.addWidget(widget, index // 3, index % 3)
            self.keys[key] = widget
        layout.addLayout(grid, 1)
        row = QHBoxLayout()
        self.ok = button(ok_text, lambda: self.submitted.emit(self._text), "primary", name="key-ok")
        row.addWidget(self.ok)
        layout.addLayout(row)
        self._refresh()

    @property
    def text(self) -> str:
        return self._text

    def clear(self) -> None:
        self._text = ""
        self._refresh()

    def set_text(self, text: str) -> None:
        self._text = text[: self.max_length]
        self._refresh()

    def press(self, key: str) -> None:
        if key == "⌫":
            self._text = self._text[:-1]
        elif len(self._text) < self.max_length and not (key == "." and "." in self._text):
            self._text += key
        self._refresh()

    def _refresh(self) -> None:
        shown = "●" * len(self._text) if self.masked else self._text
        self.display.setText(shown or " ")
        self.changed.emit(self._text)
