"""The operator screen's Scenes tab: the station's scene list (rename, hide, remove) and the scene
files on an inserted USB stick, each with the product's thumbnail and its validation result, to
import. The work is done by :class:`app.ui.scene_admin.SceneAdmin`; this only binds widgets."""

from __future__ import annotations

from PySide6.QtCore import QByteArray, QSize, Qt
from PySide6.QtGui import QPixmap
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QLabel, QLineEdit, QVBoxLayout, QWidget

from app.ui.widgets import button, label, pixmap_from_file, touch_scroll_area

THUMB = QSize(150, 100)


def _thumb(pixmap: QPixmap | None) -> QLabel:
    widget = QLabel()
    widget.setFixedSize(THUMB)
    if pixmap is not None and not pixmap.isNull():
        widget.setPixmap(pixmap.scaled(THUMB, Qt.AspectRatioMode.KeepAspectRatio,
                                       Qt.TransformationMode.SmoothTransformation))
    return widget


def _pixmap_from_png(data: bytes) -> QPixmap | None:
    pixmap = QPixmap()
    return pixmap if data and pixmap.loadFromData(QByteArray(data), "PNG") else None


class ScenesTab(QWidget):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.admin = controller.scene_admin
        layout = QVBoxLayout(self)
        layout.addWidget(label("Scenes visitors can choose", "subtitle"))
        self.list_host = QWidget()
        self.list_grid = QGridLayout(self.list_host)
        layout.addWidget(touch_scroll_area(self.list_host), 3)

        stick_row = QHBoxLayout()
        stick_row.addWidget(label("USB stick:", None, wrap=False))
        self.stick_buttons = QHBoxLayout()
        stick_row.addLayout(self.stick_buttons)
        stick_row.addStretch(1)
        self.eject_button = button("Done with the stick", self.admin.eject, name="scenes-eject")
        stick_row.addWidget(self.eject_button)
        layout.addLayout(stick_row)
        self.stick_host = QWidget()
        self.stick_grid = QGridLayout(self.stick_host)
        layout.addWidget(touch_scroll_area(self.stick_host), 2)
        self.status = label("", None)
        self.status.setObjectName("scenes-status")
        layout.addWidget(self.status)

        self.admin.message.connect(self._message)
        self.admin.reports_changed.connect(lambda _r: self.refresh_stick())
        self.admin.busy_changed.connect(lambda _b: self.refresh_stick())
        controller.scenes_changed.connect(self.refresh)
        controller.sticks_changed.connect(lambda _s: self.refresh_sticks())
        self._confirm_remove: str | None = None
        self.name_edits: dict[str, QLineEdit] = {}

    # ------------------------------------------------------------------ the list
    def refresh(self) -> None:
        _clear(self.list_grid)
        self.name_edits = {}
        for row, entry in enumerate(self.admin.entries()):
            self.list_grid.addWidget(_thumb(pixmap_from_file(entry.thumbnail, max_side=320)), row, 0)
            edit = QLineEdit(entry.display_name or entry.name)
            edit.setObjectName(f"scene-name-{entry.name}")
            self.name_edits[entry.name] = edit
            kind = "bundled" if entry.bundled else "imported"
            info = entry.info
            detail = (f"{entry.name} · {kind}" + (f" · focus {info['focus_m']:.2f} m" if info.get("focus_m") else ""))
            text = QVBoxLayout()
            text.addWidget(edit)
            text.addWidget(label(detail + (" · hidden from visitors" if entry.hidden else ""), "muted"))
            host = QWidget()
            host.setLayout(text)
            self.list_grid.addWidget(host, row, 1)
            self.list_grid.addWidget(button("Rename", lambda n=entry.name: self._rename(n),
                                            name=f"scene-rename-{entry.name}"), row, 2)
            self.list_grid.addWidget(button("Show" if entry.hidden else "Hide",
                                            lambda n=entry.name, h=not entry.hidden: self.admin.set_hidden(n, h),
                                            name=f"scene-hide-{entry.name}"), row, 3)
            if not entry.bundled:
                confirm = self._confirm_remove == entry.name
                self.list_grid.addWidget(button("Tap again to remove" if confirm else "Remove",
                                                lambda n=entry.name: self._remove(n), "danger" if confirm else None,
                                                name=f"scene-remove-{entry.name}"), row, 4)
        self.list_grid.setRowStretch(self.list_grid.rowCount(), 1)
        self.refresh_sticks()
        self.refresh_stick()

    def _rename(self, name: str) -> None:
        self.admin.rename(name, self.name_edits[name].text())

    def _remove(self, name: str) -> None:
        if self._confirm_remove != name:
            self._confirm_remove = name
            self.refresh()
            return
        self._confirm_remove = None
        self.admin.remove(name)

    # ------------------------------------------------------------------ the stick
    def refresh_sticks(self) -> None:
        _clear(self.stick_buttons)
        sticks = self.controller.sticks
        if not sticks:
            self.stick_buttons.addWidget(label("none inserted", "muted", wrap=False))
        for k, stick in enumerate(sticks):
            self.stick_buttons.addWidget(button(f"Look at {getattr(stick, 'label', 'stick')}",
                                                lambda s=stick: self.admin.inspect_stick(s), name=f"scenes-stick-{k}"))

    def refresh_stick(self) -> None:
        _clear(self.stick_grid)
        busy = self.admin.busy
        for row, report in enumerate(self.admin.reports):
            self.stick_grid.addWidget(_thumb(_pixmap_from_png(report.thumbnail_png)), row, 0)
            self.stick_grid.addWidget(label(f"{report.path.name}: {report.summary()}",
                                            None if report.ok else "error"), row, 1)
            if report.ok:
                b = button("Import", lambda p=report.path: self.admin.import_file(p), "primary",
                           name=f"scenes-import-{row}")
                b.setEnabled(not busy)
                self.stick_grid.addWidget(b, row, 2)
        self.stick_grid.setColumnStretch(1, 1)
        self.eject_button.setEnabled(self.admin.stick is not None and not busy)

    def _message(self, text: str, ok: bool) -> None:
        self.status.setProperty("role", None if ok else "error")
        self.status.style().polish(self.status)
        self.status.setText(text)


def _clear(layout) -> None:
    while layout.count():
        item = layout.takeAt(0)
        widget = item.widget()
        if widget is not None:
            widget.setParent(None)          # out of the tab at once (findChildren, painting)
            widget.deleteLater()
