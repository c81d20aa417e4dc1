"""The visitor's screens: attract loop, scene, look, focus, shooting, result, and the failsafe page."""

from __future__ import annotations

import logging
import math
from pathlib import Path

from PySide6.QtCore import QSize, Qt, QTimer
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QProgressBar, QVBoxLayout, QWidget

from app.errors import BokehBoothError
from app.optics.presets import LOOKS_FILE, Look
from app.ui.widgets import (
    ImageView,
    PictureTile,
    Screen,
    button,
    card_button,
    label,
    pixmap_from_file,
    touch_scroll_area,
)

log = logging.getLogger(__name__)

ATTRACT_SLIDE_S = 6.0
ATTRACT_PICTURES = 24


def _distance_text(metres: float) -> str:
    if math.isinf(metres):
        return "far away"
    return f"{metres:.1f} m" if metres < 10 else f"{metres:.0f} m"


def _seconds_text(seconds: float) -> str:
    seconds = max(0, round(seconds))
    if seconds < 5:
        return "almost done"
    if seconds < 90:
        return f"about {seconds} s left"
    return f"about {round(seconds / 60)} min left"


class AttractScreen(Screen):
    """Finished pictures, cycling, and one big invitation to touch."""

    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout()
        self.picture = ImageView()
        self.picture.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        layout.addWidget(label("Bokeh Booth", "title", wrap=False, align=Qt.AlignmentFlag.AlignCenter))
        layout.addWidget(label("Photographs of 3D worlds through a real lens", "subtitle",
                               align=Qt.AlignmentFlag.AlignCenter))
        layout.addWidget(self.picture, 1)
        self.caption = label("", "muted", align=Qt.AlignmentFlag.AlignCenter)
        self.caption.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        layout.addWidget(self.caption)
        self.invite = label("Touch to start", "huge", wrap=False, align=Qt.AlignmentFlag.AlignCenter)
        self.invite.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        layout.addWidget(self.invite)
        row = QHBoxLayout()
        row.addWidget(button("Staff", controller.request_operator, "quiet", name="staff"))
        row.addStretch(1)
        row.addWidget(button("See the gallery", controller.open_gallery, "secondary", name="attract-gallery"))
        layout.addLayout(row)
        self._slides: list = []
        self._index = 0
        self.timer = QTimer(self)
        self.timer.setInterval(int(ATTRACT_SLIDE_S * 1000))
        self.timer.timeout.connect(self.next_slide)
        controller.gallery_changed.connect(self._reload_if_shown)

    def mousePressEvent(self, event) -> None:
        self.controller.start_visit()

    def on_enter(self) -> None:
        self.reload()
        self.timer.start()

    def on_leave(self) -> None:
        self.timer.stop()

    def _reload_if_shown(self) -> None:
        if self.isVisible():
            self.reload()

    def reload(self) -> None:
        """The newest finished pictures; while the gallery is empty, the pictures the station made
        of its scenes at setup (scripts/make_scene_pictures.py), else the scenes' thumbnails."""
        slides = []
        store = self.controller.store
        for entry in self.controller.gallery_entries()[:ATTRACT_PICTURES]:
            try:
                slides.append((store.thumbnail(entry.id, 1024), "A picture made here"))
            except (BokehBoothError, OSError) as e:  # a damaged entry must not stop the loop
                log.warning("attract loop skips %s: %s", entry.id, e)
        if not slides:
            slides = [(s.picture, s.display_name) for s in self.controller.scenes if s.picture]
        if not slides:
            slides = [(s.thumbnail, s.display_name) for s in self.controller.scenes if s.thumbnail]
        self._slides = slides
        self._index = -1
        self.next_slide()

    def next_slide(self) -> None:
        if not self._slides:
            self.picture.set_image(None)
            self.caption.setText("")
            return
        self._index = (self._index + 1) % len(self._slides)
        path, caption = self._slides[self._index]
        self.picture.set_image(pixmap_from_file(path))
        self.caption.setText(caption)


class SceneScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout("Choose a scene")
        layout.addWidget(label("Which world would you like to photograph?", "subtitle"))
        self.grid_host = QWidget()
        self.tiles = {}
        self._build_tiles()
        self.scroll = touch_scroll_area(self.grid_host)
        layout.addWidget(self.scroll, 1)
        row = QHBoxLayout()
        row.addWidget(button("Back", controller.back, name="back"))
        row.addStretch(1)
        layout.addLayout(row)
        controller.scenes_changed.connect(self._rebuild)

    def _build_tiles(self) -> None:
        controller, metrics = self.controller, self.metrics
        grid = QGridLayout(self.grid_host)
        grid.setSpacing(metrics.gap_px * 2)
        columns = 3 if len(controller.scenes) > 4 or len(controller.scenes) == 3 else 2
        tile_w = (metrics.screen_width_px - metrics.gap_px * 10) // columns
        size = QSize(tile_w - metrics.gap_px * 2, round((tile_w - metrics.gap_px * 2) * 0.62))
        self.tiles = {}
        for index, scene in enumerate(controller.scenes):
            tile = PictureTile(pixmap_from_file(scene.thumbnail), scene.display_name, size)
            tile.setObjectName(f"scene-{scene.name}")
            tile.clicked.connect(lambda _c=False, n=scene.name: controller.choose_scene(n))
            grid.addWidget(tile, index // columns, index % columns)
            self.tiles[scene.name] = tile
        grid.setRowStretch(grid.rowCount(), 1)

    def _rebuild(self) -> None:
        """The scene list changed (an import, a hidden or removed scene): new tiles, at once."""
        old_host = self.grid_host
        self.grid_host = QWidget()
        self._build_tiles()
        self.scroll.setWidget(self.grid_host)       # the scroll area deletes the old content
        del old_host


def look_example_path(look: Look) -> Path | None:
    """The example picture of a look: its ``example`` key, relative to the looks file's folder."""
    if not look.example:
        return None
    path = (LOOKS_FILE.parent / look.example).resolve()
    if not path.is_file():
        log.warning("look %s names the example picture %s, which does not exist", look.id, path)
        return None
    return path


class LookScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout("Choose a look")
        layout.addWidget(label("Each look is a different lens. Pick the feeling you like.", "subtitle"))
        host = QWidget()
        grid = QGridLayout(host)
        grid.setSpacing(metrics.gap_px * 2)
        self.cards = {}
        self.expert_labels = []
        columns = 2
        picture_w = round(metrics.screen_width_px * 0.17)
        for index, look in enumerate(controller.looks.values()):
            card = card_button(lambda lid=look.id: controller.choose_look(lid), name=f"look-{look.id}")
            inner = QHBoxLayout(card)
            inner.setContentsMargins(metrics.gap_px, metrics.gap_px, metrics.gap_px, metrics.gap_px)
            inner.setSpacing(metrics.gap_px * 2)
            example = pixmap_from_file(look_example_path(look))
            if example is not None:
                picture = ImageView()
                picture.set_image(example)
                picture.setFixedSize(picture_w, round(picture_w * 0.66))
                picture.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
                inner.addWidget(picture)
            texts = QVBoxLayout()
            name = label(look.name, "subtitle")
            description = label(look.description, "muted")
            expert = label(f"{look.focal_mm:g} mm lens · f/{look.f_number:g} · {look.sensor_width_mm:g} mm sensor",
                           "muted")
            expert.setVisible(False)
            self.expert_labels.append(expert)
            for widget in (name, description, expert):
                widget.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
                texts.addWidget(widget)
            inner.addLayout(texts, 1)
            grid.addWidget(card, index // columns, index % columns)
            self.cards[look.id] = card
        grid.setRowStretch(grid.rowCount(), 1)
        layout.addWidget(touch_scroll_area(host), 1)
        row = QHBoxLayout()
        row.addWidget(button("Back", controller.back, name="back"))
        row.addStretch(1)
        self.expert = button("Show the lens numbers", self._toggle_expert, name="expert", checkable=True)
        row.addWidget(self.expert)
        layout.addLayout(row)

    def _toggle_expert(self) -> None:
        shown = self.expert.isChecked()
        for widget in self.expert_labels:
            widget.setVisible(shown)
        self.expert.setText("Hide the lens numbers" if shown else "Show the lens numbers")

    def on_enter(self) -> None:
        if self.expert.isChecked():
            self.expert.setChecked(False)
            self._toggle_expert()


class FocusScreen(Screen):
    """The preview; a tap focuses; the blur preview follows; one big button takes the picture."""

    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout("Tap what should be sharp")
        body = QHBoxLayout()
        body.setSpacing(metrics.gap_px * 2)
        self.view = ImageView(placeholder="Preparing the preview…")
        self.view.setObjectName("focus-preview")
        self.view.tapped.connect(self._tapped)
        body.addWidget(self.view, 5)
        side = QVBoxLayout()
        side.setSpacing(metrics.gap_px)
        self.look_name = label("", "subtitle")
        self.focus_text = label("", None)
        self.status = label("", "muted")
        self.problem = label("", "error")
        self.take = button("Take the picture", controller.take_picture, "primary", name="take")
        self.take.setMinimumHeight(metrics.big_button_px * 2)
        for widget in (self.look_name, self.focus_text, self.status, self.problem):
            side.addWidget(widget)
        side.addStretch(1)
        side.addWidget(self.take)
        side.addWidget(button("Back", controller.back, name="back"))
        host = QWidget()
        host.setLayout(side)
        host.setMinimumWidth(metrics.body_px * 14)
        body.addWidget(host, 2)
        layout.addLayout(body, 1)
        self._marker = None
        controller.preview_changed.connect(self._preview)
        controller.blur_changed.connect(self._blur)
        controller.focus_changed.connect(self._focus)
        controller.shot_running_changed.connect(lambda _r: self._update_button())

    def on_enter(self) -> None:
        c = self.controller
        self.look_name.setText(f"{c.look.name}" if c.look else "")
        self._marker = None
        self.view.set_marker(None)
        if c.blur is not None and c.blur.image is not None:
            self.view.set_image(c.blur.image)
        elif c.preview is not None and c.preview.image is not None:
            self.view.set_image(c.preview.image)
        else:
            self.view.set_image(None)
        if c.focus is not None:
            self._focus(c.focus)
        self._update_button()

    def _tapped(self, x: float, y: float) -> None:
        self._marker = (x, y)
        self.view.set_marker(self._marker)
        self.controller.focus_at(x, y)

    def _preview(self) -> None:
        preview = self.controller.preview
        if preview is not None and preview.image is not None:
            self.view.set_image(preview.image)
            self.status.setText("Making the blur preview…")
        self._update_button()

    def _blur(self) -> None:
        blur = self.controller.blur
        if blur is None:
            return
        if blur.image is not None:
            self.view.set_image(blur.image)
            self.status.setText("Preview (approximate). The real lens makes the final picture.")
        else:
            self.status.setText("No blur preview for this focus; the picture will show it.")

    def _focus(self, choice) -> None:
        self.focus_text.setText(f"Focus: {_distance_text(choice.focus_m)}")
        self.problem.setText("" if choice.feasible else choice.message)
        if choice.feasible and self.controller.preview is not None:
            self.status.setText("Making the blur preview…")
        self._update_button()

    def _update_button(self) -> None:
        c = self.controller
        self.take.setEnabled(c.can_take_picture)
        if c.shot_running:
            self.take.setText("Finishing the previous picture…")
        else:
            self.take.setText("Take the picture")


class ShootingScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout("Taking your picture…")
        self.explain = label("The station shows your scene layer by layer to a real camera, "
                             "and adds each photo to your picture.", "subtitle")
        layout.addWidget(self.explain)
        self.view = ImageView(placeholder="The first layer is on its way…")
        layout.addWidget(self.view, 1)
        self.layer_text = label("Getting ready", "subtitle", wrap=False)
        self.time_text = label("", "muted", wrap=False)
        row = QHBoxLayout()
        row.addWidget(self.layer_text, 1)
        row.addWidget(self.time_text)
        layout.addLayout(row)
        self.bar = QProgressBar()
        self.bar.setRange(0, 1000)
        self.bar.setTextVisible(False)
        layout.addWidget(self.bar)
        buttons = QHBoxLayout()
        buttons.addStretch(1)
        self.cancel = button("Cancel", self._cancel, "danger", name="cancel")
        buttons.addWidget(self.cancel)
        layout.addLayout(buttons)
        controller.shot_progress.connect(self._progress)
        controller.shot_partial.connect(self._partial)

    def on_enter(self) -> None:
        self.view.set_image(None)
        self.layer_text.setText("Getting ready")
        self.time_text.setText("")
        self.bar.setValue(0)
        self.cancel.setEnabled(True)
        self.cancel.setText("Cancel")

    def _cancel(self) -> None:
        self.cancel.setEnabled(False)
        self.cancel.setText("Stopping…")
        self.controller.cancel_shot()

    def _progress(self, progress) -> None:
        if progress.layer_count:
            shown = max(1, min(progress.layer_number, progress.layer_count))
            self.layer_text.setText(f"Layer {shown} of {progress.layer_count}")
        elif progress.phase == "planning":
            self.layer_text.setText("Planning the layers")
        if progress.phase == "compositing":
            self.layer_text.setText("Finishing your picture")
        self.time_text.setText(_seconds_text(progress.remaining_s))
        self.bar.setValue(round(progress.fraction * 1000))

    def _partial(self, partial) -> None:
        self.view.set_image(partial.image)


class ResultScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout("Your picture")
        self.view = ImageView()
        layout.addWidget(self.view, 1)
        self.saved = label("Saved in the gallery.", "subtitle")
        self.export_text = label("", None)
        layout.addWidget(self.saved)
        layout.addWidget(self.export_text)
        row = QHBoxLayout()
        row.addWidget(button("Done", controller.go_home, name="done"))
        row.addWidget(button("Gallery", controller.open_gallery, name="result-gallery"))
        self.export = button("Copy to USB stick", self._export, name="export")
        row.addWidget(self.export)
        row.addStretch(1)
        row.addWidget(button("New picture", controller.new_picture, "primary", name="new-picture"))
        layout.addLayout(row)
        controller.sticks_changed.connect(lambda _s: self._update_export())
        controller.export_running_changed.connect(lambda _r: self._update_export())
        controller.export_finished.connect(self._export_finished)

    def on_enter(self) -> None:
        entry = self.controller.result_entry
        self.view.set_image(pixmap_from_file(entry.image_path) if entry is not None else None)
        self.export_text.setText("")
        self._update_export()

    def _update_export(self) -> None:
        c = self.controller
        self.export.setVisible(bool(c.sticks))
        self.export.setEnabled(not c.export_running)

    def _export(self) -> None:
        entry = self.controller.result_entry
        if entry is not None and self.controller.export_pictures([entry.id]):
            self.export_text.setText("Copying to the USB stick… Please don't remove it.")

    def _export_finished(self, message: str, _ok: bool) -> None:
        if self.isVisible():
            self.export_text.setText(message)


class FailsafeScreen(Screen):
    """Something went wrong: a kind sentence, and the way back."""

    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout()
        layout.addStretch(1)
        layout.addWidget(label("Sorry!", "huge", align=Qt.AlignmentFlag.AlignCenter))
        self.message = label("", "title", align=Qt.AlignmentFlag.AlignCenter)
        layout.addWidget(self.message)
        layout.addWidget(label("The staff can see what happened on their screen.", "subtitle",
                               align=Qt.AlignmentFlag.AlignCenter))
        layout.addStretch(1)
        row = QHBoxLayout()
        row.addStretch(1)
        row.addWidget(button("OK", controller.go_home, "primary", name="failsafe-ok"))
        row.addStretch(1)
        layout.addLayout(row)

    def on_enter(self) -> None:
        self.message.setText(self.controller.failsafe_message)
