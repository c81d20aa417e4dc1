"""The product's exception hierarchy: one root, subclasses that say what went wrong.

Every error carries two messages: ``str(error)`` is precise, for the operator and the logs;
``error.visitor_message`` is what a walk-up visitor is shown. ``error.remedy`` says what the
operator can do about it.
"""

from __future__ import annotations


def QT_TRANSLATE_NOOP(context: str, text: str) -> str:
    """Marks ``text`` for Qt's translation tools (``pyside6-lupdate`` knows this name) without
    importing Qt here: it returns ``text`` unchanged; the kiosk translates it when it shows it
    (:mod:`app.ui.i18n`, context ``"messages"`` for the visitor messages)."""
    return text


class BokehBoothError(Exception):
    """Root of every error the product raises on purpose."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "Something went wrong. Please ask a member of staff.")
    remedy = ""

    def __init__(self, message: str, *, remedy: str | None = None, visitor_message: str | None = None):
        super().__init__(message)
        if remedy is not None:
            self.remedy = remedy
        if visitor_message is not None:
            self.visitor_message = visitor_message

    def __str__(self) -> str:
        text = super().__str__()
        return f"{text} ({self.remedy})" if self.remedy else text


class InvalidParameterError(BokehBoothError, ValueError):
    """A value given to the product (flag, configuration, function argument) is out of range."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "That setting can't be used. Please choose another.")


class StationBusyError(InvalidParameterError):
    """The station is already shooting (or calibrating): one thing at a time. A subclass of
    :class:`InvalidParameterError`, as which it was raised before, so its callers still catch it."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "The booth is busy with another picture. Please wait a moment.")


class InfeasibleError(BokehBoothError):
    """The rig cannot physically produce what was asked (a blur beyond the lens's focus range)."""

    visitor_message = QT_TRANSLATE_NOOP(
        "messages", "This look can't be made on this station. Please choose another look.")


class SceneError(BokehBoothError):
    """A scene file is missing, malformed, unsupported or absurd."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "This scene can't be shown right now. Please choose another.")


class ConfigError(BokehBoothError):
    """The configuration is malformed or names a bad value."""


class HardwareError(BokehBoothError):
    """A device failed. Subclasses name the device."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "The camera station needs a moment. Please try again.")


class CameraError(HardwareError):
    """The camera failed: not found, disconnected, capture failed, bad image."""


class FocusError(HardwareError):
    """The focus motor failed: not found, stalled, error status, limit reached."""


class DisplayError(HardwareError):
    """The secondary display failed or is missing."""


class DeviceTimeoutError(HardwareError):
    """A device action did not finish within its timeout (the device is slow or stuck)."""


class CancelledError(BokehBoothError):
    """The caller stopped waiting: the visitor or the operator cancelled."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "Cancelled.")


class CalibrationError(BokehBoothError):
    """Calibration is missing, stale, or does not match this rig."""

    visitor_message = QT_TRANSLATE_NOOP(
        "messages", "The station needs to be calibrated. Please ask a member of staff.")


class StorageError(BokehBoothError):
    """The gallery or an export could not be written (disk full, stick pulled, permissions)."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "The picture couldn't be saved. Please ask a member of staff.")
