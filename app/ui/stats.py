"""The kiosk's side of the museum's numbers: what feeds :class:`app.stats.counters.DailyCounters`
from the controller's signals, and the operator's page that shows the last 30 days and exports
them as CSV to a USB stick.

:class:`StatsRecorder` only listens (the controller does not know what is counted):

- a session starts when the attract screen is left for the scene or gallery screen;
- a finished picture counts for its scene and look, with the wait from the start of its shot;
- a failed shot counts by its error's class name, a cancelled one as cancelled;
- a finished export counts with the pictures it copied;
- time on the failure screen is measured from entering to leaving it (wall clock, split by day).
"""

from __future__ import annotations

import logging
import time
from typing import Callable

from PySide6.QtCore import QObject, QRectF, Qt, Signal, Slot
from PySide6.QtGui import QColor, QPainter, QPen
from PySide6.QtWidgets import QHBoxLayout, QSizePolicy, QVBoxLayout, QWidget

from app.errors import BokehBoothError
from app.stats.counters import DailyCounters, DayCounts, csv_text
from app.ui.style import COLOURS
from app.ui.widgets import button, label
from app.ui.workers import _Threaded

log = logging.getLogger(__name__)

CHART_DAYS = 30


class StatsRecorder(QObject):
    """Counts the controller's events into ``counters``. ``clock``: wall-clock seconds."""

    def __init__(self, controller, counters: DailyCounters, *, clock: Callable[[], float] = time.time,
                 parent: QObject | None = None):
        super().__init__(parent if parent is not None else controller)
        self.controller = controller
        self.counters = counters
        self.clock = clock
        self._shot_started: float | None = None
        self._failsafe_since: float | None = None
        controller.state_changed.connect(self._on_state)
        controller.shot_running_changed.connect(self._on_shot_running)
        controller.shot_saved.connect(self._on_saved)
        controller.shot_failed.connect(self._on_failed)
        controller.export_finished.connect(self._on_export)

    @Slot(str, str)
    def _on_state(self, new: str, old: str) -> None:
        if old == "attract" and new in ("scene", "gallery"):
            self.counters.record_session()
        if new == "failsafe":
            self._failsafe_since = self.clock()
        elif old == "failsafe" and self._failsafe_since is not None:
            self.counters.record_failsafe(self._failsafe_since, self.clock())
            self._failsafe_since = None

    @Slot(bool)
    def _on_shot_running(self, running: bool) -> None:
        if running:
            self._shot_started = self.clock()

    @Slot(object)
    def _on_saved(self, entry) -> None:
        record = entry.record or {}
        look = record.get("look") if isinstance(record.get("look"), dict) else {}
        wait = None if self._shot_started is None else self.clock() - self._shot_started
        self.counters.record_picture(str(record.get("scene_name") or "unknown"), str(look.get("id") or "unknown"),
                                     wait_s=wait)

    @Slot(object)
    def _on_failed(self, failure) -> None:
        if failure.cancelled:
            self.counters.record_cancelled()
        else:
            self.counters.record_failed(type(failure.error).__name__ if failure.error is not None else "unknown")

    @Slot(str, bool)
    def _on_export(self, _message: str, ok: bool) -> None:
        report = getattr(self.controller, "last_export_report", None)
        if ok:
            self.counters.record_export(len(report.exported_ids) if report is not None else 0)


class DailyChart(QWidget):
    """Bars of the pictures per day (accent) with the sessions per day behind them (muted);
    the newest day on the right, a date under every fifth day."""

    def __init__(self, parent: QWidget | None = None):
        super().__init__(parent)
        self.days: list[DayCounts] = []
        self.setMinimumHeight(220)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)

    def set_days(self, days: list[DayCounts]) -> None:
        self.days = list(days)
        self.update()

    def bar_heights(self, height: float) -> list[tuple[float, float]]:
        """(sessions, pictures) bar heights in pixels for a plot ``height`` pixels high."""
        top = max([1] + [max(d.sessions, d.pictures_total) for d in self.days])
        return [(height * d.sessions / top, height * d.pictures_total / top) for d in self.days]

    def paintEvent(self, _event) -> None:
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        metrics = painter.fontMetrics()
        text_h = metrics.height()
        plot = QRectF(metrics.horizontalAdvance("0000") + 8, text_h, self.width() - metrics.horizontalAdvance("0000") - 16,
                      self.height() - 3 * text_h - 8)
        if not self.days or plot.width() <= 0 or plot.height() <= 0:
            return
        top = max([1] + [max(d.sessions, d.pictures_total) for d in self.days])
        painter.setPen(QPen(QColor(COLOURS["panel_border"]), 1))
        painter.drawLine(plot.bottomLeft(), plot.bottomRight())
        painter.setPen(QColor(COLOURS["muted"]))
        painter.drawText(QRectF(0, plot.top() - text_h / 2, plot.left() - 4, text_h),
                         Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter, str(top))
        painter.drawText(QRectF(0, plot.bottom() - text_h / 2, plot.left() - 4, text_h),
                         Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter, "0")
        slot = plot.width() / len(self.days)
        for index, (day, (sessions_h, pictures_h)) in enumerate(zip(self.days, self.bar_heights(plot.height()))):
            left = plot.left() + index * slot
            painter.fillRect(QRectF(left + slot * 0.1, plot.bottom() - sessions_h, slot * 0.8, sessions_h),
                             QColor(COLOURS["disabled"]))
            painter.fillRect(QRectF(left + slot * 0.25, plot.bottom() - pictures_h, slot * 0.5, pictures_h),
                             QColor(COLOURS["accent"]))
            if (len(self.days) - 1 - index) % 5 == 0:
                painter.setPen(QColor(COLOURS["muted"]))
                text = day.day.strftime("%d.%m")
                box_w = metrics.horizontalAdvance(text) + 4.0
                # Centred under its bar, moved inward only as far as the widget's edge needs.
                box_left = min(max(0.0, left + slot / 2 - box_w / 2), self.width() - box_w)
                painter.drawText(QRectF(box_left, plot.bottom() + 4, box_w, text_h), Qt.AlignmentFlag.AlignHCenter,
                                 text)
        painter.setPen(QColor(COLOURS["text"]))
        painter.drawText(QRectF(plot.left(), self.height() - text_h - 2, plot.width(), text_h),
                         Qt.AlignmentFlag.AlignLeft, "grey: sessions started · orange: pictures made")


def summary_text(days: list[DayCounts]) -> str:
    """The days' totals in a few lines for the operator."""
    sessions = sum(d.sessions for d in days)
    pictures = sum(d.pictures_total for d in days)
    waits = sum(d.waits for d in days)
    wait = sum(d.wait_s_total for d in days) / waits if waits else None
    by_picture: dict[str, int] = {}
    failed: dict[str, int] = {}
    for d in days:
        for key, n in d.pictures.items():
            by_picture[key] = by_picture.get(key, 0) + n
        for key, n in d.failed.items():
            failed[key] = failed.get(key, 0) + n
    lines = [f"Last {len(days)} days: {sessions} sessions, {pictures} pictures, "
             f"{sum(d.cancelled for d in days)} cancelled, {sum(failed.values())} failed, "
             f"{sum(d.exports for d in days)} exports ({sum(d.exported_pictures for d in days)} pictures), "
             f"average wait {'-' if wait is None else f'{wait:.0f} s'}, "
             f"{sum(d.failsafe_s for d in days) / 60:.1f} min on the failure screen."]
    if by_picture:
        lines.append("Pictures by scene/look: " + ", ".join(f"{k} {n}" for k, n in
                                                          sorted(by_picture.items(), key=lambda kv: (-kv[1], kv[0]))))
    if failed:
        lines.append("Failures by kind: " + ", ".join(f"{k} {n}" for k, n in sorted(failed.items())))
    return "\n".join(lines)


class CsvExportWorker(_Threaded):
    """Writes one CSV document to a USB stick (:func:`app.gallery.export.export_document`)."""

    done = Signal(str)          # the name written on the stick
    failed = Signal(object)     # the BokehBoothError

    def __init__(self, media, name: str, text: str, parent: QObject | None = None):
        super().__init__("counters-export", parent)
        self.media, self.name, self.text = media, name, text

    def _run(self) -> None:
        from app.gallery.export import export_document

        try:
            self.done.emit(export_document(self.media, self.name, self.text.encode("utf-8")))
        except BokehBoothError as e:
            log.error("the counters could not be exported to %s: %s", getattr(self.media, "label", self.media), e)
            self.failed.emit(e)
        except Exception as e:  # the thread's top (see ShotWorker)
            log.exception("unexpected error in the counters export")
            self.failed.emit(BokehBoothError(f"unexpected {type(e).__name__}: {e}"))


class StatsPanel(QWidget):
    """The operator's "Numbers" tab: the chart, the totals, "Export CSV to USB stick"."""

    def __init__(self, controller, metrics, parent: QWidget | None = None):
        super().__init__(parent)
        self.controller = controller
        layout = QVBoxLayout(self)
        self.chart = DailyChart()
        self.chart.setObjectName("stats-chart")
        layout.addWidget(self.chart, 1)
        self.summary = label("", None, context=None)
        self.summary.setObjectName("stats-summary")
        layout.addWidget(self.summary)
        row = QHBoxLayout()
        self.export_button = button("Export the last 30 days as CSV to the USB stick", self.export_csv,
                                    name="stats-export", context=None)
        row.addWidget(self.export_button)
        row.addStretch(1)
        layout.addLayout(row)
        self.message = label("", None, context=None)
        self.message.setObjectName("stats-message")
        layout.addWidget(self.message)
        self._worker: CsvExportWorker | None = None
        controller.sticks_changed.connect(lambda _s: self._update_button())

    def days(self) -> list[DayCounts]:
        return self.controller.counters.last_days(CHART_DAYS)

    def refresh(self) -> None:
        days = self.days()
        self.chart.set_days(days)
        problem = self.controller.counters.problem
        self.summary.setText(summary_text(days) + (f"\n{problem}" if problem else ""))
        self._update_button()

    def _update_button(self) -> None:
        self.export_button.setEnabled(bool(self.controller.sticks) and self._worker is None)

    def csv_name(self) -> str:
        days = self.days()
        return f"bokeh-booth-numbers-{days[0].day.isoformat()}-to-{days[-1].day.isoformat()}.csv"

    def export_csv(self) -> bool:
        if self._worker is not None:
            return False
        if not self.controller.sticks:
            self.message.setText("Insert a USB stick first.")
            return False
        worker = CsvExportWorker(self.controller.sticks[0], self.csv_name(), csv_text(self.days()), parent=self)
        worker.done.connect(self._done)
        worker.failed.connect(self._failed)
        worker.ended.connect(self._ended)
        self._worker = worker
        self.message.setText("Writing the CSV file…")
        self._update_button()
        worker.start()
        return True

    @Slot(str)
    def _done(self, name: str) -> None:
        self.message.setText(f"Written: {name} in the BokehBooth folder of the stick. You can remove the stick.")

    @Slot(object)
    def _failed(self, error) -> None:
        self.message.setText(f"Not written: {error}")

    @Slot()
    def _ended(self) -> None:
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.join(5.0)
            worker.deleteLater()
        self._update_button()
        self.controller.refresh_sticks()

    def stop(self, timeout_s: float = 10.0) -> None:
        if self._worker is not None:
            self._worker.stop()
            self._worker.join(timeout_s)
