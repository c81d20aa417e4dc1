"""The operator's side: the PIN keypad, and the operator screen (status, settings, logs, the last
shot's diagnostics, calibration). Nothing here is reachable without the PIN."""

from __future__ import annotations

import logging
import math
from pathlib import Path

from PySide6.QtCore import QT_TRANSLATE_NOOP, QSize, Qt, QTimer
from PySide6.QtWidgets import (
    QButtonGroup,
    QGridLayout,
    QHBoxLayout,
    QLineEdit,
    QPlainTextEdit,
    QStackedWidget,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.errors import BokehBoothError
from app.ui.i18n import plural_source, set_text
from app.ui.pin import PinOutcome
from app.ui.settings_form import EditableSetting, editable_settings
from app.ui.widgets import Keypad, PictureTile, Screen, button, label, pixmap_from_file, touch_scroll_area

log = logging.getLogger(__name__)


class OperatorLoginScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout(QT_TRANSLATE_NOOP("kiosk", "Staff only"))
        body = QHBoxLayout()
        left = QVBoxLayout()
        left.addWidget(label(QT_TRANSLATE_NOOP("kiosk", "Enter the operator PIN."), "subtitle"))
        self.message = label("", "error")
        left.addWidget(self.message)
        left.addStretch(1)
        cancel_row = QHBoxLayout()
        cancel_row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Cancel"), controller.back, name="pin-cancel"))
        cancel_row.addStretch(1)
        left.addLayout(cancel_row)
        body.addLayout(left, 1)
        self.keypad = Keypad(metrics, masked=True, max_length=12, ok_text=QT_TRANSLATE_NOOP("kiosk", "Enter"))
        self.keypad.setMaximumWidth(round(metrics.screen_width_px * 0.4))
        self.keypad.submitted.connect(self._submit)
        body.addWidget(self.keypad, 1)
        layout.addLayout(body, 1)

    def on_enter(self) -> None:
        self.keypad.clear()
        wait = self.controller.pin_gate.locked_for_s()
        if wait > 0:
            set_text(self.message, QT_TRANSLATE_NOOP("kiosk", "Locked after wrong PINs: try again in {seconds} s."),
                     seconds=math.ceil(wait))
        else:
            set_text(self.message, "", context=None)

    def _submit(self, pin: str) -> None:
        result = self.controller.submit_pin(pin)
        self.keypad.clear()
        if result.outcome is not PinOutcome.ACCEPTED:
            self.show_result(result)

    def show_result(self, result) -> None:
        """The keypad's answer, in the visitor's language (the PIN screen is reachable by anyone)."""
        if result.outcome is PinOutcome.NOT_SET:
            set_text(self.message, QT_TRANSLATE_NOOP("kiosk", "No operator PIN is set on this station."))
        elif result.retry_in_s > 0:
            seconds = max(1, round(result.retry_in_s))
            if seconds < 90:
                set_text(self.message, QT_TRANSLATE_NOOP("kiosk", "Wrong PIN. Locked: try again in {seconds} s."),
                         seconds=seconds)
            else:
                set_text(self.message, QT_TRANSLATE_NOOP("kiosk", "Wrong PIN. Locked: try again in {minutes} min."),
                         minutes=round(seconds / 60))
        elif result.outcome is PinOutcome.WRONG:
            set_text(self.message, plural_source("kiosk", "Wrong PIN. %n more tries before a lockout.", None,
                                                 result.attempts_left),
                     n=result.attempts_left)
        else:
            set_text(self.message, "", context=None)


def format_status(status: dict) -> str:
    """The operator's status page as plain text lines."""
    lines = []
    station = status.get("station", {})
    if "error" in station:
        lines.append(f"Station: ERROR {station['error']}")
    else:
        size = station.get("display_size", ["?", "?"])
        lines += [f"Station: {station.get('kind', '?')}",
                  f"  camera:  {station.get('camera', '?')}",
                  f"  focus:   {station.get('focus', '?')}",
                  f"  display: {station.get('display', '?')} ({size[0]}x{size[1]})"]
        calibration = station.get("calibration", {})
        if calibration:
            lines.append(f"  calibration: {calibration.get('source', '?')} (id {calibration.get('id', '?')})"
                         + (f", made {calibration['created']}" if calibration.get("created") else ""))
        rig = station.get("rig", {})
        if rig:
            lines.append("  rig: " + ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                                               for k, v in rig.items()))
    gallery = status.get("gallery", {})
    used_mb = gallery.get("used_bytes", 0) / 1e6
    budget = gallery.get("budget_bytes")
    lines.append(f"Gallery: {gallery.get('pictures', 0)} pictures, {used_mb:.1f} MB"
                 + (f" of {budget / 1e6:.0f} MB" if budget else "") + f" in {gallery.get('folder', '?')}")
    sticks = status.get("usb_sticks") or []
    lines.append("USB sticks: " + (", ".join(sticks) if sticks else "none"))
    for problem in status.get("settings_problems") or []:
        lines.append(f"Settings: {problem}")
    lines.append("Shot running: " + ("yes" if status.get("shot_running") else "no"))
    failure = status.get("last_failure")
    if failure:
        lines.append(f"Last failure ({failure['at']}, during {failure['during']}):")
        lines.append(f"  {failure['operator_message']}")
    else:
        lines.append("Last failure: none since start")
    return "\n".join(lines)


class _SettingRow:
    """One generated editor: how it shows the current value and reads the edited one."""

    def __init__(self, item: EditableSetting, value, open_keypad):
        self.item = item
        self.widget = QWidget()
        row = QHBoxLayout(self.widget)
        row.setContentsMargins(0, 0, 0, 0)
        texts = QVBoxLayout()
        texts.addWidget(label(item.setting.doc, None))
        hint = f"{item.section}.{item.key}"
        if item.range_text():
            hint += f" · {item.range_text()}"
        if not item.live:
            hint += " · applies after a restart"
        texts.addWidget(label(hint, "muted"))
        row.addLayout(texts, 1)
        self.buttons: QButtonGroup | None = None
        self.toggle = None
        self.line: QLineEdit | None = None
        kind = item.editor
        if kind == "toggle":
            self.toggle = button("", self._toggle_text, checkable=True, name=f"setting-{item.section}-{item.key}")
            self.toggle.setChecked(bool(value))
            self._toggle_text()
            row.addWidget(self.toggle)
        elif kind == "choice":
            self.buttons = QButtonGroup(self.widget)
            self.buttons.setExclusive(True)
            for choice in item.setting.choices:
                choice_button = button(str(choice), checkable=True,
                                       name=f"setting-{item.section}-{item.key}-{choice}")
                choice_button.setChecked(choice == value)
                self.buttons.addButton(choice_button)
                row.addWidget(choice_button)
        else:
            self.line = QLineEdit(item.format(value))
            self.line.setObjectName(f"setting-{item.section}-{item.key}")
            self.line.setMaximumWidth(360)
            row.addWidget(self.line)
            row.addWidget(button("Edit", lambda: open_keypad(self), name=f"edit-{item.section}-{item.key}"))

    def _toggle_text(self) -> None:
        self.toggle.setText("On" if self.toggle.isChecked() else "Off")

    def value(self):
        if self.toggle is not None:
            return self.toggle.isChecked()
        if self.buttons is not None:
            checked = self.buttons.checkedButton()
            return None if checked is None else type(self.item.setting.default)(checked.text())
        if self.item.editor == "number":
            return self.item.parse(self.line.text())
        return self.item.setting.check(self.line.text().strip(), "settings screen")


class OperatorScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout("Operator")
        self.tabs = QTabWidget()
        self.tabs.setObjectName("operator-tabs")
        layout.addWidget(self.tabs, 1)
        self.tabs.addTab(self._status_tab(), "Status")
        self.tabs.addTab(self._settings_tab(), "Settings")
        self.tabs.addTab(self._logs_tab(), "Logs")
        self.tabs.addTab(self._last_shot_tab(), "Last shot")
        self.tabs.addTab(self._calibration_tab(), "Calibration")
        from app.ui.stats import StatsPanel

        self.stats = StatsPanel(controller, metrics)
        self.tabs.addTab(self.stats, "Numbers")
        from app.ui.screens.operator_scenes import ScenesTab

        self.scenes_tab = ScenesTab(controller, metrics)
        self.tabs.addTab(self.scenes_tab, "Scenes")
        row = QHBoxLayout()
        row.addWidget(button("Log out", controller.operator_logout, "primary", name="logout"))
        row.addStretch(1)
        row.addWidget(button("Restart the kiosk", controller.request_quit, "danger", name="quit"))
        layout.addLayout(row)
        controller.log_line.connect(self._log_line)
        self.refresh_timer = QTimer(self)
        self.refresh_timer.setInterval(2000)
        self.refresh_timer.timeout.connect(self.refresh_status)

    def on_enter(self) -> None:
        self.tabs.setCurrentIndex(0)
        self.refresh_status()
        self.refresh_settings()
        self.refresh_logs()
        self.refresh_last_shot()
        self.refresh_calibration()
        self.stats.refresh()
        self.scenes_tab.refresh()
        self.refresh_timer.start()

    def shutdown(self) -> None:
        self.stats.stop()

    def on_leave(self) -> None:
        self.refresh_timer.stop()
        self.settings_pages.setCurrentIndex(0)
        self.status_pages.setCurrentIndex(0)

    # --------------------------------------------------------------------------- status
    def _status_tab(self) -> QWidget:
        self.status_pages = QStackedWidget()
        page = QWidget()
        layout = QVBoxLayout(page)
        self.status_text = QPlainTextEdit()
        self.status_text.setReadOnly(True)
        self.status_text.setObjectName("status-text")
        layout.addWidget(self.status_text, 1)
        row = QHBoxLayout()
        row.addWidget(button("Refresh", self.refresh_status, name="refresh"))
        row.addWidget(button("Change the PIN", self._start_pin_change, name="change-pin"))
        self.keep = button("Keep the next shots' photos: off", self._toggle_keep, checkable=True, name="keep-photos")
        row.addWidget(self.keep)
        row.addStretch(1)
        layout.addLayout(row)
        self.status_pages.addWidget(page)

        pin_page = QWidget()
        pin_layout = QHBoxLayout(pin_page)
        left = QVBoxLayout()
        self.pin_prompt = label("", "subtitle")
        self.pin_message = label("", "error")
        left.addWidget(self.pin_prompt)
        left.addWidget(self.pin_message)
        left.addStretch(1)
        left.addWidget(button("Cancel", lambda: self.status_pages.setCurrentIndex(0), name="pin-change-cancel"))
        pin_layout.addLayout(left, 1)
        self.new_pin = Keypad(self.metrics, masked=True, ok_text="Next")
        self.new_pin.setMaximumWidth(round(self.metrics.screen_width_px * 0.35))
        self.new_pin.submitted.connect(self._pin_entered)
        pin_layout.addWidget(self.new_pin, 1)
        self.status_pages.addWidget(pin_page)
        self._first_pin: str | None = None
        return self.status_pages

    def refresh_status(self) -> None:
        self.status_text.setPlainText(format_status(self.controller.station_status()))

    def _toggle_keep(self) -> None:
        self.controller.keep_diagnostics = self.keep.isChecked()
        self.keep.setText(f"Keep the next shots' photos: {'on' if self.keep.isChecked() else 'off'}")

    def _start_pin_change(self) -> None:
        self._first_pin = None
        self.new_pin.clear()
        self.pin_prompt.setText("Type the new PIN (4 to 12 digits).")
        self.pin_message.setText("")
        self.status_pages.setCurrentIndex(1)

    def _pin_entered(self, pin: str) -> None:
        self.new_pin.clear()
        if self._first_pin is None:
            self._first_pin = pin
            self.pin_prompt.setText("Type the new PIN again.")
            return
        first, self._first_pin = self._first_pin, None
        if pin != first:
            self.pin_prompt.setText("Type the new PIN (4 to 12 digits).")
            self.pin_message.setText("The two PINs differ. Start again.")
            return
        try:
            path = self.controller.change_pin(pin)
        except BokehBoothError as e:
            self.pin_prompt.setText("Type the new PIN (4 to 12 digits).")
            self.pin_message.setText(str(e))
            return
        self.status_pages.setCurrentIndex(0)
        self.settings_message.setText("")
        self.status_text.appendPlainText(f"\nThe PIN was changed (salted hash stored in {path}).")

    # ------------------------------------------------------------------------- settings
    def _settings_tab(self) -> QWidget:
        self.settings_pages = QStackedWidget()
        page = QWidget()
        layout = QVBoxLayout(page)
        self.settings_host = QWidget()
        self.settings_layout = QVBoxLayout(self.settings_host)
        self.settings_layout.setSpacing(self.metrics.gap_px)
        layout.addWidget(touch_scroll_area(self.settings_host), 1)
        self.settings_message = label("", None)
        layout.addWidget(self.settings_message)
        row = QHBoxLayout()
        row.addStretch(1)
        row.addWidget(button("Save settings", self.save_settings, "primary", name="save-settings"))
        layout.addLayout(row)
        self.settings_pages.addWidget(page)

        keypad_page = QWidget()
        keypad_layout = QHBoxLayout(keypad_page)
        left = QVBoxLayout()
        self.keypad_title = label("", "subtitle")
        left.addWidget(self.keypad_title)
        left.addStretch(1)
        left.addWidget(button("Cancel", lambda: self.settings_pages.setCurrentIndex(0), name="keypad-cancel"))
        keypad_layout.addLayout(left, 1)
        self.number_pad = Keypad(self.metrics, masked=False, decimal=True, max_length=16)
        self.number_pad.setMaximumWidth(round(self.metrics.screen_width_px * 0.35))
        self.number_pad.submitted.connect(self._number_entered)
        keypad_layout.addWidget(self.number_pad, 1)
        self.settings_pages.addWidget(keypad_page)
        self.rows: list[_SettingRow] = []
        self._editing: _SettingRow | None = None
        return self.settings_pages

    def refresh_settings(self) -> None:
        while self.settings_layout.count():
            item = self.settings_layout.takeAt(0)
            if item.widget() is not None:
                item.widget().deleteLater()
        self.rows = []
        config = self.controller.config
        section = None
        for item in editable_settings():
            if item.section != section:
                section = item.section
                self.settings_layout.addWidget(label(f"[{section}]", "subtitle"))
            row = _SettingRow(item, config.get(item.section, item.key), self._open_keypad)
            self.rows.append(row)
            self.settings_layout.addWidget(row.widget)
        self.settings_message.setText("")

    def _open_keypad(self, row: _SettingRow) -> None:
        self._editing = row
        self.keypad_title.setText(f"{row.item.setting.doc}\n({row.item.range_text() or 'any value'})")
        self.number_pad.set_text(row.line.text())
        self.settings_pages.setCurrentIndex(1)

    def _number_entered(self, text: str) -> None:
        if self._editing is not None:
            self._editing.line.setText(text)
        self._editing = None
        self.settings_pages.setCurrentIndex(0)

    def save_settings(self) -> None:
        config = self.controller.config
        changes: dict[str, dict] = {}
        try:
            for row in self.rows:
                value = row.value()
                if value is not None and value != config.get(row.item.section, row.item.key):
                    changes.setdefault(row.item.section, {})[row.item.key] = value
            if not changes:
                self.settings_message.setText("Nothing changed.")
                return
            path, restart = self.controller.save_settings(changes)
        except BokehBoothError as e:
            self.settings_message.setProperty("role", "error")
            self.settings_message.setText(f"Not saved: {e}")
            self.settings_message.style().polish(self.settings_message)
            return
        self.settings_message.setProperty("role", None)
        self.settings_message.style().polish(self.settings_message)
        count = sum(len(v) for v in changes.values())
        self.settings_message.setText(f"Saved {count} setting{'s' if count != 1 else ''} to {path}."
                                      + (" Restart the kiosk to apply them." if restart else ""))

    # ----------------------------------------------------------------------------- logs
    def _logs_tab(self) -> QWidget:
        page = QWidget()
        layout = QVBoxLayout(page)
        self.logs = QPlainTextEdit()
        self.logs.setReadOnly(True)
        self.logs.setObjectName("logs")
        self.logs.setMaximumBlockCount(2000)
        layout.addWidget(self.logs, 1)
        return page

    def refresh_logs(self) -> None:
        from app.ui import logbuffer

        self.logs.setPlainText("\n".join(logbuffer.install().lines()))
        self.logs.verticalScrollBar().setValue(self.logs.verticalScrollBar().maximum())

    def _log_line(self, line: str) -> None:
        if self.isVisible():
            self.logs.appendPlainText(line)

    # ---------------------------------------------------------------------- calibration
    def _calibration_tab(self) -> QWidget:
        page = QWidget()
        layout = QVBoxLayout(page)
        self.calibration_text = label("", None)
        layout.addWidget(self.calibration_text)
        self.calibrate_button = button("Calibrate the rig", self._calibrate, name="calibrate")
        layout.addWidget(self.calibrate_button, 0, Qt.AlignmentFlag.AlignLeft)
        layout.addWidget(label("Sweeps the focus motor over its range showing test patterns on the display "
                               "(keep the camera still; a few minutes). The result is stored and used at once.",
                               "muted"))
        self.calibration_status = label("", None)
        layout.addWidget(self.calibration_status)
        layout.addStretch(1)
        self.controller.calibration_progress.connect(self.calibration_status.setText)
        self.controller.calibration_finished.connect(self._calibration_finished)
        return page

    def _calibrate(self) -> None:
        if self.controller.run_calibration():
            self.calibrate_button.setEnabled(False)
            self.calibration_status.setText("Calibrating…")
        else:
            self.calibration_status.setText("Not now: a picture or a calibration is in progress.")

    def _calibration_finished(self, message: str, ok: bool) -> None:
        self.calibrate_button.setEnabled(True)
        self.calibration_status.setText(message)
        self.refresh_calibration()

    def refresh_calibration(self) -> None:
        station = self.controller.station_status().get("station", {})
        calibration = station.get("calibration", {})
        self.calibration_text.setText(
            "Calibration in use: " + (", ".join(f"{k} {v}" for k, v in calibration.items()) or "unknown"))

    # ------------------------------------------------------------------------ last shot
    def _last_shot_tab(self) -> QWidget:
        page = QWidget()
        layout = QVBoxLayout(page)
        self.shot_summary = label("", None)
        layout.addWidget(self.shot_summary)
        self.diagnostics_host = QWidget()
        self.diagnostics_grid = QGridLayout(self.diagnostics_host)
        layout.addWidget(touch_scroll_area(self.diagnostics_host), 1)
        return page

    def refresh_last_shot(self) -> None:
        while self.diagnostics_grid.count():
            item = self.diagnostics_grid.takeAt(0)
            if item.widget() is not None:
                item.widget().deleteLater()
        record = self.controller.last_record
        if record is None:
            self.shot_summary.setText("No shot since the kiosk started.")
        else:
            plan = record.get("plan", {})
            lens = record.get("lens", {})
            layers = plan.get("layers", [])
            self.shot_summary.setText(
                f"Scene {record.get('scene_name', record.get('scene', '?'))}, look "
                f"{record.get('look', {}).get('name', '?')}: {lens.get('focal_mm', '?')} mm f/{lens.get('f_number', '?')} "
                f"at {lens.get('focus_m', 0):.2f} m; {len(layers)} layers, {record.get('photos', '?')} photos, "
                f"{record.get('device_time_s', '?')} s device time, {record.get('wall_time_s', '?')} s wall time."
                + _plates_sentence(record.get("plates") or {}))
        folder = self.controller.last_diagnostics_dir
        files = sorted(Path(folder).glob("*.png")) if folder is not None and Path(folder).is_dir() else []
        if not files:
            hint = label("Photos and alpha maps are kept when “Keep the next shots' photos” is on "
                         "(Status tab).", "muted")
            self.diagnostics_grid.addWidget(hint, 0, 0)
            return
        side = round(self.metrics.screen_width_px / 7)
        for index, path in enumerate(files):
            tile = PictureTile(pixmap_from_file(path, max_side=side * 2), path.stem, QSize(side, round(side * 0.66)))
            tile.setObjectName(f"diagnostic-{path.stem}")
            self.diagnostics_grid.addWidget(tile, index // 5, index % 5)


def _plates_sentence(plates: dict) -> str:
    """Where the shot's clean plates came from and, when it photographed its own, why."""
    source = plates.get("source")
    if source == "stored":
        return f" Clean plates: stored (check photo within {100 * plates.get('check_deviation', 0):.1f} %)."
    if source == "photographed":
        return f" Clean plates photographed in the shot: {plates.get('reason') or 'no reason recorded'}."
    return ""
