"""Visitor texts in several languages, through Qt's translation system.

- Texts are marked in the source with ``QT_TRANSLATE_NOOP(context, text)`` (Qt-free modules use
  the twin in :mod:`app.errors`), extracted with ``pyside6-lupdate`` into
  ``assets/translations/bokeh_booth_<lang>.ts`` (``python -m scripts.update_translations``) and
  compiled to ``.qm`` with ``pyside6-lrelease`` at set-up and for the bundle (the ``.qm`` are
  generated, never committed). Contexts: ``kiosk`` (the screens), ``messages`` (failure texts of
  the errors), ``looks`` and ``scenes`` (names and descriptions from the looks file and the
  scenes), ``language`` (each language's own name: the translation of "English").
- Texts with a count are marked with :func:`plural_source` and get Qt's plural forms (``%n``).
- The source language is English; its ``.ts`` holds only the plural forms. A language is added by
  dropping its ``.ts`` in the folder and running ``make setup``.
- Widgets keep the *source* text and its context in dynamic properties (:func:`set_text`), so
  :func:`retranslate` can give every text of a window the new language at once; fields in
  ``{braces}`` are filled after translation (numbers in the language's own notation).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from PySide6.QtCore import QT_TRANSLATE_NOOP, QCoreApplication, QLocale, QObject, QTranslator, Signal
from PySide6.QtWidgets import QAbstractButton, QLabel, QWidget

from app.resources import assets_dir

log = logging.getLogger(__name__)

SOURCE_LANGUAGE = "en"
CATALOGUE = "bokeh_booth"
KIOSK = "kiosk"
MESSAGES = "messages"
LOOKS = "looks"
SCENES = "scenes"

# Each translation names its language in that language ("Deutsch") as its translation of this.
LANGUAGE_NAME_SOURCE = QT_TRANSLATE_NOOP("language", "English")

_SOURCE = "i18n_source"
_CONTEXT = "i18n_context"
_COUNT = "i18n_n"
_FIELDS = "i18n_fields"


def translations_dir() -> Path:
    return assets_dir() / "translations"


def plural_source(context: str, source: str, disambiguation: None = None, n: int = 0) -> str:
    """Marks a text with plural forms (``%n``) for lupdate and returns it unchanged; pass the count
    to :func:`set_text` as ``n``. (lupdate is told that this is ``translate``:
    ``-tr-function-alias translate+=plural_source``, see scripts/update_translations.py.)"""
    return source


def tr(context: str, source: str, n: int = -1) -> str:
    """``source`` in the current language (``n``: the count for plural forms, ``%n`` in the text)."""
    return QCoreApplication.translate(context, source, None, n)


class Number:
    """A number field, written in the current language's notation (``1,5`` in German)."""

    def __init__(self, value: float, decimals: int = 0):
        self.value, self.decimals = float(value), int(decimals)


def _field_json(value) -> object:
    if isinstance(value, Number):
        return {"number": [value.value, value.decimals]}
    return str(value)


def _field_value(data) -> str:
    if isinstance(data, dict) and "number" in data:
        value, decimals = data["number"]
        return QLocale().toString(float(value), "f", int(decimals))
    return str(data)


def set_text(widget: QWidget, source: str, *, context: str | None = KIOSK, n: int | None = None, **fields) -> None:
    """Show ``source`` (translated in ``context``; None: shown as it is, e.g. a number) on a label,
    a button or an :class:`~app.ui.widgets.ImageView` placeholder, and keep it for
    :func:`retranslate`. ``fields`` fill ``{name}`` placeholders after translation."""
    widget.setProperty(_SOURCE, source)
    widget.setProperty(_CONTEXT, context or "")
    widget.setProperty(_COUNT, -1 if n is None else int(n))
    widget.setProperty(_FIELDS, json.dumps({k: _field_json(v) for k, v in fields.items()}) if fields else "")
    _apply(widget)


def source_of(widget: QWidget) -> tuple[str, str] | None:
    """(context, source text) of a widget's text set by :func:`set_text`, or None."""
    source = widget.property(_SOURCE)
    if source is None:
        return None
    return widget.property(_CONTEXT) or "", source


def _apply(widget: QWidget) -> None:
    source = widget.property(_SOURCE)
    if source is None:
        return
    context = widget.property(_CONTEXT) or ""
    count = widget.property(_COUNT)
    count = -1 if count is None else int(count)
    text = tr(context, source, count) if context and source else source
    fields = widget.property(_FIELDS)
    if fields:
        values = {k: _field_value(v) for k, v in json.loads(fields).items()}
        try:
            text = text.format(**values)
        except (KeyError, IndexError, ValueError) as e:
            # A translation with a wrong placeholder must not crash a visitor's screen.
            log.error("translation of %r in %s has bad placeholders (%s); using the source text", source, context, e)
            text = source.format(**values)
    if isinstance(widget, (QLabel, QAbstractButton)):
        widget.setText(text)
    elif hasattr(widget, "set_placeholder"):
        widget.set_placeholder(text)


def retranslate(root: QWidget) -> None:
    """Every text set by :func:`set_text` in ``root`` and its children, in the current language."""
    for widget in [root, *root.findChildren(QWidget)]:
        _apply(widget)


def _language_of(path: Path) -> str:
    return path.stem.removeprefix(CATALOGUE + "_")


class Languages(QObject):
    """The languages the kiosk speaks and the one in use; ``changed(code)`` after a switch.

    Languages are English (the source) and every compiled ``bokeh_booth_<code>.qm`` in
    :func:`translations_dir`. ``default`` is the operator's choice (``kiosk.language``); an
    unknown one falls back to English with a log line.
    """

    changed = Signal(str)

    def __init__(self, default: str = SOURCE_LANGUAGE, *, directory: Path | None = None,
                 parent: QObject | None = None):
        super().__init__(parent)
        self.directory = Path(directory) if directory is not None else translations_dir()
        self._translators: dict[str, QTranslator] = {}
        for path in sorted(self.directory.glob(f"{CATALOGUE}_*.qm")):
            translator = QTranslator(self)
            if translator.load(str(path)):
                self._translators[_language_of(path)] = translator
            else:
                log.error("translation %s cannot be loaded; that language is not offered", path)
        for path in sorted(self.directory.glob(f"{CATALOGUE}_*.ts")):
            if _language_of(path) not in self._translators:
                log.warning("translation %s is not compiled (run make setup); that language is not offered", path)
        codes = [SOURCE_LANGUAGE] + sorted(c for c in self._translators if c != SOURCE_LANGUAGE)
        self.codes: tuple[str, ...] = tuple(codes)
        if default not in self.codes:
            log.warning("the default language %r is not available (have %s); using %s",
                        default, ", ".join(self.codes), SOURCE_LANGUAGE)
            default = SOURCE_LANGUAGE
        self.default = default
        self.current = ""
        self._installed: QTranslator | None = None
        self.set_language(default)

    def name(self, code: str) -> str:
        """The language's name in that language ("Deutsch"): its translation of "English"."""
        translator = self._translators.get(code)
        name = translator.translate("language", LANGUAGE_NAME_SOURCE) if translator is not None else ""
        if not name:
            name = "English" if code == SOURCE_LANGUAGE else QLocale(code).nativeLanguageName()
        return name or code

    def set_language(self, code: str) -> None:
        if code not in self.codes:
            raise ValueError(f"no language {code!r}; the kiosk has {', '.join(self.codes)}")
        if code == self.current:
            return
        app = QCoreApplication.instance()
        if self._installed is not None and app is not None:
            app.removeTranslator(self._installed)
        self._installed = self._translators.get(code)
        if self._installed is not None and app is not None:
            app.installTranslator(self._installed)
        QLocale.setDefault(QLocale(code))
        self.current = code
        log.info("language: %s", code)
        self.changed.emit(code)

    def reset(self) -> None:
        """Back to the operator's default (a new visitor)."""
        self.set_language(self.default)

    def close(self) -> None:
        """Remove the installed translator (tests make many kiosks in one application)."""
        app = QCoreApplication.instance()
        if self._installed is not None and app is not None:
            app.removeTranslator(self._installed)
        self._installed = None
        QLocale.setDefault(QLocale(SOURCE_LANGUAGE))
