"""Helpers of the language and layout tests: the visible texts of a screen and whether they fit."""

from __future__ import annotations

from PySide6.QtCore import QRect, Qt
from PySide6.QtWidgets import QAbstractButton, QAbstractScrollArea, QLabel, QWidget

from app.ui import i18n
from app.ui.widgets import ImageView


def shown_text(widget: QWidget) -> str:
    if isinstance(widget, (QLabel, QAbstractButton)):
        return widget.text()
    if isinstance(widget, ImageView) and not widget.has_image():
        return widget.placeholder
    return ""


def visible_texts(root: QWidget) -> list[tuple[QWidget, str]]:
    """Every label, button and picture placeholder of ``root`` that shows a text now."""
    found = []
    for widget in root.findChildren(QWidget):
        if not widget.isVisible():
            continue
        text = shown_text(widget)
        if text.strip():
            found.append((widget, text))
    return found


def describe(widget: QWidget) -> str:
    return f"{type(widget).__name__} {widget.objectName() or ''}".strip()


def _inside_scroll_area(widget: QWidget) -> bool:
    parent = widget.parentWidget()
    while parent is not None:
        if isinstance(parent, QAbstractScrollArea):
            return True
        parent = parent.parentWidget()
    return False


def fit_problem(widget: QWidget, window: QWidget) -> str | None:
    """Why the text of ``widget`` does not fit (None when it does).

    - the widget must lie inside the window (a layout that outgrows the screen pushes texts off
      it), except in a scroll area, where the visitor scrolls to it;
    - a button's text needs its style's size hint (text plus padding) in width;
    - a label without word wrap needs its widest line; a wrapping label needs the height of its
      text at its width, and its longest word must fit its width;
    - a picture's placeholder, wrapped in the picture's rectangle, must fit it.
    """
    text = shown_text(widget)
    if not _inside_scroll_area(widget):
        rect = QRect(widget.mapTo(window, widget.rect().topLeft()), widget.size())
        if not window.rect().contains(rect):
            return f"lies outside the window ({rect.x()},{rect.y()} {rect.width()}x{rect.height()})"
    metrics = widget.fontMetrics()
    if isinstance(widget, QAbstractButton):
        needed = widget.sizeHint().width()
        if needed > widget.width():
            return f"needs {needed} px, has {widget.width()} px"
        return None
    if isinstance(widget, QLabel):
        room = widget.contentsRect()
        widest_word = max(metrics.horizontalAdvance(word) for word in text.split())
        if widest_word > room.width():
            return f"the word needs {widest_word} px, the label has {room.width()} px"
        if not widget.wordWrap():
            widest = max(metrics.horizontalAdvance(line) for line in text.splitlines())
            if widest > room.width():
                return f"needs {widest} px, has {room.width()} px"
            if metrics.height() * len(text.splitlines()) > room.height() + 1:
                return f"needs {metrics.height() * len(text.splitlines())} px height, has {room.height()} px"
            return None
        needed = widget.heightForWidth(widget.width())
        if needed > widget.height() + 1:
            return f"needs {needed} px height at {widget.width()} px width, has {widget.height()} px"
        return None
    if isinstance(widget, ImageView):
        bound = metrics.boundingRect(widget.rect(), int(Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap), text)
        if bound.width() > widget.width() or bound.height() > widget.height():
            return f"needs {bound.width()}x{bound.height()} px, has {widget.width()}x{widget.height()} px"
    return None


def catalogue_sources() -> set[str]:
    """Every English source text of the translation files (what must not be left on a German screen)."""
    import xml.etree.ElementTree as ET

    sources = set()
    for ts in i18n.translations_dir().glob("bokeh_booth_de.ts"):
        for message in ET.parse(ts).iter("message"):
            sources.add(message.find("source").text)
    return sources
