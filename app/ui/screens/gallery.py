"""The gallery: every finished picture as a grid; a tap opens one large; select and export."""

from __future__ import annotations

import logging

from PySide6.QtCore import QT_TRANSLATE_NOOP, QSize
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QStackedWidget, QVBoxLayout, QWidget

from app.errors import BokehBoothError
from app.ui.i18n import plural_source, set_text
from app.ui.widgets import ImageView, PictureTile, Screen, button, label, pixmap_from_file, touch_scroll_area

log = logging.getLogger(__name__)

COLUMNS = 4
THUMBNAIL_PX = 320


class GalleryScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout(QT_TRANSLATE_NOOP("kiosk", "Gallery"))
        self.pages = QStackedWidget()
        layout.addWidget(self.pages, 1)

        # The grid page.
        grid_page = QWidget()
        grid_layout = QVBoxLayout(grid_page)
        grid_layout.setContentsMargins(0, 0, 0, 0)
        self.hint = label("", "subtitle")
        grid_layout.addWidget(self.hint)
        self.grid_host = QWidget()
        self.grid = QGridLayout(self.grid_host)
        self.grid.setSpacing(metrics.gap_px)
        grid_layout.addWidget(touch_scroll_area(self.grid_host), 1)
        self.pages.addWidget(grid_page)

        # The single-picture page.
        view_page = QWidget()
        view_layout = QVBoxLayout(view_page)
        view_layout.setContentsMargins(0, 0, 0, 0)
        self.large = ImageView()
        view_layout.addWidget(self.large, 1)
        view_row = QHBoxLayout()
        view_row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Back to all pictures"), self.show_grid, name="gallery-grid"))
        view_row.addStretch(1)
        self.export_one = button(QT_TRANSLATE_NOOP("kiosk", "Copy this one to USB"), self._export_open, name="export-one")
        view_row.addWidget(self.export_one)
        view_layout.addLayout(view_row)
        self.pages.addWidget(view_page)

        self.status = label("", None)
        layout.addWidget(self.status)
        row = QHBoxLayout()
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Done"), controller.back, name="gallery-done"))
        self.select = button(QT_TRANSLATE_NOOP("kiosk", "Select"), self._toggle_select, name="select", checkable=True)
        row.addWidget(self.select)
        row.addStretch(1)
        self.export_selected = button(QT_TRANSLATE_NOOP("kiosk", "Copy selected to USB"), self._export_selected, name="export-selected")
        self.export_all = button(QT_TRANSLATE_NOOP("kiosk", "Copy all to USB"), self._export_all, name="export-all")
        row.addWidget(self.export_selected)
        row.addWidget(self.export_all)
        layout.addLayout(row)

        self.tiles: dict[str, PictureTile] = {}
        self.open_id: str | None = None
        tile_w = (metrics.screen_width_px - metrics.gap_px * (COLUMNS + 6)) // COLUMNS
        self._tile_size = QSize(tile_w - 24, round((tile_w - 24) * 0.66))
        controller.gallery_changed.connect(self._reload_if_shown)
        controller.sticks_changed.connect(lambda _s: self._update_buttons())
        controller.export_running_changed.connect(lambda _r: self._update_buttons())
        controller.export_finished.connect(self._export_finished)

    # -------------------------------------------------------------------------- content
    def on_enter(self) -> None:
        self.select.setChecked(False)
        set_text(self.status, "", context=None)
        self.reload()
        self.show_grid()

    def _reload_if_shown(self) -> None:
        if self.isVisible():
            self.reload()

    def reload(self) -> None:
        while self.grid.count():
            item = self.grid.takeAt(0)
            if item.widget() is not None:
                item.widget().deleteLater()
        self.tiles.clear()
        for row in range(self.grid.rowCount()):
            self.grid.setRowStretch(row, 0)
        entries = self.controller.gallery_entries()
        store = self.controller.store
        for index, entry in enumerate(entries):
            try:
                pixmap = pixmap_from_file(store.thumbnail(entry.id, THUMBNAIL_PX))
            except (BokehBoothError, OSError) as e:
                log.warning("gallery skips %s: %s", entry.id, e)
                continue
            tile = PictureTile(pixmap, "", self._tile_size, checkable=True)
            tile.setObjectName(f"picture-{entry.id}")
            tile.setChecked(False)
            tile.clicked.connect(lambda _c=False, i=entry.id: self._tile_clicked(i))
            self.grid.addWidget(tile, index // COLUMNS, index % COLUMNS)
            self.tiles[entry.id] = tile
        self.grid.setRowStretch(self.grid.rowCount(), 1)
        self._set_hint(len(entries))
        self._update_buttons()

    def _set_hint(self, pictures: int) -> None:
        if pictures:
            set_text(self.hint, plural_source("kiosk", "%n picture(s). Tap one to see it large.", None, pictures),
                     n=pictures)
        else:
            set_text(self.hint, QT_TRANSLATE_NOOP("kiosk", "No pictures yet."))

    def selected_ids(self) -> list[str]:
        return [entry_id for entry_id, tile in self.tiles.items() if tile.isChecked()]

    def _tile_clicked(self, entry_id: str) -> None:
        if self.select.isChecked():
            self._update_buttons()   # the tile toggled its own checked state
            return
        self.tiles[entry_id].setChecked(False)
        self.open_picture(entry_id)

    def open_picture(self, entry_id: str) -> None:
        entry = self.controller.store.get(entry_id)
        self.open_id = entry_id
        self.large.set_image(pixmap_from_file(entry.image_path))
        self.pages.setCurrentIndex(1)
        self._update_buttons()

    def show_grid(self) -> None:
        self.open_id = None
        self.pages.setCurrentIndex(0)
        self._update_buttons()

    def _toggle_select(self) -> None:
        selecting = self.select.isChecked()
        if not selecting:
            for tile in self.tiles.values():
                tile.setChecked(False)
        set_text(self.select, QT_TRANSLATE_NOOP("kiosk", "Stop selecting") if selecting else
                 QT_TRANSLATE_NOOP("kiosk", "Select"))
        if selecting:
            set_text(self.hint, QT_TRANSLATE_NOOP("kiosk", "Tap pictures to select them."))
        else:
            self._set_hint(len(self.tiles))
        self._update_buttons()

    # --------------------------------------------------------------------------- export
    def _update_buttons(self) -> None:
        c = self.controller
        have_stick = bool(c.sticks)
        idle = not c.export_running
        on_grid = self.pages.currentIndex() == 0
        self.export_all.setVisible(have_stick and on_grid)
        self.export_all.setEnabled(idle and bool(self.tiles))
        self.export_selected.setVisible(have_stick and on_grid and self.select.isChecked())
        self.export_selected.setEnabled(idle and bool(self.selected_ids()))
        self.export_one.setVisible(have_stick)
        self.export_one.setEnabled(idle)
        self.select.setVisible(on_grid)

    def _start_export(self, ids: list[str] | None) -> None:
        if self.controller.export_pictures(ids):
            set_text(self.status, QT_TRANSLATE_NOOP("kiosk", "Copying to the USB stick… Please don't remove it."))

    def _export_open(self) -> None:
        if self.open_id is not None:
            self._start_export([self.open_id])

    def _export_selected(self) -> None:
        ids = self.selected_ids()
        if ids:
            self._start_export(ids)

    def _export_all(self) -> None:
        self._start_export(None)

    def _export_finished(self, message: str, ok: bool) -> None:
        from app.ui.screens.visitor import set_export_message

        if self.isVisible():
            set_export_message(self.status, self.controller, message, ok)
