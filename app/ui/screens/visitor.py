"""The visitor's screens: attract loop, scene, look, focus, shooting, result, and the failsafe page."""

from __future__ import annotations

import logging
import math
from pathlib import Path

from PySide6.QtCore import QT_TRANSLATE_NOOP, QSize, Qt, QTimer
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QProgressBar, QVBoxLayout, QWidget

from app.errors import BokehBoothError
from app.optics.presets import LOOKS_FILE, Look
from app.ui import i18n
from app.ui.i18n import Number, plural_source, set_text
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


def _set_focus_distance(widget, metres: float) -> None:
    if math.isinf(metres):
        set_text(widget, QT_TRANSLATE_NOOP("kiosk", "Focus: far away"))
    else:
        set_text(widget, QT_TRANSLATE_NOOP("kiosk", "Focus: {metres} m"), metres=Number(metres, 1 if metres < 10 else 0))


def _set_seconds_left(widget, seconds: float) -> None:
    seconds = max(0, round(seconds))
    if seconds < 5:
        set_text(widget, QT_TRANSLATE_NOOP("kiosk", "almost done"))
    elif seconds < 90:
        set_text(widget, QT_TRANSLATE_NOOP("kiosk", "about {seconds} s left"), seconds=seconds)
    else:
        set_text(widget, QT_TRANSLATE_NOOP("kiosk", "about {minutes} min left"), minutes=round(seconds / 60))


def set_export_message(widget, controller, message: str, ok: bool) -> None:
    """The end of a USB export, worded in the visitor's language: a failure by its error's visitor
    message, a success from the controller's last export report."""
    report = controller.last_export_report
    if not ok or report is None:
        set_text(widget, message, context=i18n.MESSAGES)
        return
    pictures = len(report.exported_ids)
    if report.refused and report.unmounted:
        set_text(widget, plural_source("kiosk", "%n picture(s) copied, {refused} could not be copied. "
                                                "You can remove the stick.", None, pictures),
                 n=pictures, refused=len(report.refused))
    elif report.unmounted:
        set_text(widget, plural_source("kiosk", "%n picture(s) copied. You can remove the stick.", None, pictures),
                 n=pictures)
    else:
        set_text(widget, plural_source("kiosk", "%n picture(s) copied. Please wait before removing the stick: "
                                                "ask a member of staff.", None, pictures), n=pictures)


class AttractScreen(Screen):
    """Finished pictures, cycling, and one big invitation to touch."""

    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout()
        self.picture = ImageView()
        self.picture.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        layout.addWidget(label("Bokeh Booth", "title", wrap=False, align=Qt.AlignmentFlag.AlignCenter, context=None))
        layout.addWidget(label(QT_TRANSLATE_NOOP("kiosk", "Photographs of 3D worlds through a real lens"), "subtitle",
                               align=Qt.AlignmentFlag.AlignCenter))
        layout.addWidget(self.picture, 1)
        self.caption = label("", "muted", align=Qt.AlignmentFlag.AlignCenter)
        self.caption.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        layout.addWidget(self.caption)
        self.invite = label(QT_TRANSLATE_NOOP("kiosk", "Touch to start"), "huge", wrap=False, align=Qt.AlignmentFlag.AlignCenter)
        self.invite.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        layout.addWidget(self.invite)
        row = QHBoxLayout()
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Staff"), controller.request_operator, "quiet", name="staff"))
        row.addStretch(1)
        # The language buttons, each name in its own language (filled by bind_languages).
        self.language_row = QHBoxLayout()
        row.addLayout(self.language_row)
        self.language_buttons: dict[str, object] = {}
        self.languages = None
        row.addStretch(1)
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "See the gallery"), controller.open_gallery, "secondary",
                             name="attract-gallery"))
        layout.addLayout(row)
        self._slides: list = []
        self._index = 0
        self.timer = QTimer(self)
        self.timer.setInterval(int(ATTRACT_SLIDE_S * 1000))
        self.timer.timeout.connect(self.next_slide)
        controller.gallery_changed.connect(self._reload_if_shown)

    def bind_languages(self, languages) -> None:
        """One button per language the kiosk speaks (none when it speaks only one)."""
        self.languages = languages
        if len(languages.codes) < 2:
            return
        for code in languages.codes:
            widget = button(languages.name(code), lambda c=code: languages.set_language(c), "language",
                            name=f"language-{code}", checkable=True, context=None)
            widget.setChecked(code == languages.current)
            self.language_row.addWidget(widget)
            self.language_buttons[code] = widget
        languages.changed.connect(self._language_changed)

    def _language_changed(self, code: str) -> None:
        for other, widget in self.language_buttons.items():
            widget.setChecked(other == code)
        if self.isVisible():
            self.next_slide(advance=False)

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
                slides.append((store.thumbnail(entry.id, 1024), (i18n.KIOSK, QT_TRANSLATE_NOOP("kiosk", "A picture made here"))))
            except (BokehBoothError, OSError) as e:  # a damaged entry must not stop the loop
                log.warning("attract loop skips %s: %s", entry.id, e)
        if not slides:
            slides = [(s.picture, (s.text_context, s.display_name)) for s in self.controller.scenes if s.picture]
        if not slides:
            slides = [(s.thumbnail, (s.text_context, s.display_name)) for s in self.controller.scenes if s.thumbnail]
        self._slides = slides
        self._index = -1
        self.next_slide()

    def next_slide(self, *, advance: bool = True) -> None:
        if not self._slides:
            self.picture.set_image(None)
            set_text(self.caption, "", context=None)
            return
        if advance or self._index < 0:
            self._index = (self._index + 1) % len(self._slides)
        path, (context, caption) = self._slides[self._index]
        self.picture.set_image(pixmap_from_file(path))
        set_text(self.caption, caption, context=context)


class SceneScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout(QT_TRANSLATE_NOOP("kiosk", "Choose a scene"))
        layout.addWidget(label(QT_TRANSLATE_NOOP("kiosk", "Which world would you like to photograph?"), "subtitle"))
        self.grid_host = QWidget()
        self.tiles = {}
        self._build_tiles()
        self.scroll = touch_scroll_area(self.grid_host)
        layout.addWidget(self.scroll, 1)
        row = QHBoxLayout()
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Back"), controller.back, name="back"))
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
            tile = PictureTile(pixmap_from_file(scene.thumbnail), scene.display_name, size, context=scene.text_context)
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
        layout = self.page_layout(QT_TRANSLATE_NOOP("kiosk", "Choose a look"))
        layout.addWidget(label(QT_TRANSLATE_NOOP("kiosk", "Each look is a different lens. Pick the feeling you like."),
                               "subtitle"))
        host = QWidget()
        # Rows of boxes, not a grid: QGridLayout under-sizes rows of height-for-width cards (the
        # wrapped descriptions were clipped); a box layout gives each card its height at its width.
        grid = QVBoxLayout(host)
        grid.setSpacing(metrics.gap_px * 2)
        rows: list[QHBoxLayout] = []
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
            name = label(look.name, "subtitle", context=i18n.LOOKS)
            description = label(look.description, "muted", context=i18n.LOOKS)
            expert = label("", "muted")
            set_text(expert, QT_TRANSLATE_NOOP("kiosk", "{focal} mm lens · f/{f_number} · {sensor} mm sensor"),
                     focal=Number(look.focal_mm, 0 if look.focal_mm == round(look.focal_mm) else 1),
                     f_number=Number(look.f_number, 0 if look.f_number == round(look.f_number) else 1),
                     sensor=Number(look.sensor_width_mm, 0 if look.sensor_width_mm == round(look.sensor_width_mm) else 1))
            expert.setVisible(False)
            self.expert_labels.append(expert)
            for widget in (name, description, expert):
                widget.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
                texts.addWidget(widget)
            inner.addLayout(texts, 1)
            if index % columns == 0:
                rows.append(QHBoxLayout())
                rows[-1].setSpacing(metrics.gap_px * 2)
                grid.addLayout(rows[-1])
            rows[-1].addWidget(card, 1)
            self.cards[look.id] = card
        if len(controller.looks) % columns:
            rows[-1].addStretch(columns - len(controller.looks) % columns)   # a lone last card keeps its width
        grid.addStretch(1)
        layout.addWidget(touch_scroll_area(host), 1)
        row = QHBoxLayout()
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Back"), controller.back, name="back"))
        row.addStretch(1)
        self.expert = button(QT_TRANSLATE_NOOP("kiosk", "Show the lens numbers"), self._toggle_expert, name="expert",
                             checkable=True)
        row.addWidget(self.expert)
        layout.addLayout(row)

    def _toggle_expert(self) -> None:
        shown = self.expert.isChecked()
        for widget in self.expert_labels:
            widget.setVisible(shown)
        set_text(self.expert, QT_TRANSLATE_NOOP("kiosk", "Hide the lens numbers") if shown else
                 QT_TRANSLATE_NOOP("kiosk", "Show the lens numbers"))

    def on_enter(self) -> None:
        if self.expert.isChecked():
            self.expert.setChecked(False)
            self._toggle_expert()


class FocusScreen(Screen):
    """The preview; a tap focuses; the blur preview follows; one big button takes the picture."""

    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout(QT_TRANSLATE_NOOP("kiosk", "Tap what should be sharp"))
        body = QHBoxLayout()
        body.setSpacing(metrics.gap_px * 2)
        self.view = ImageView(placeholder=QT_TRANSLATE_NOOP("kiosk", "Preparing the preview…"))
        self.view.setObjectName("focus-preview")
        self.view.tapped.connect(self._tapped)
        body.addWidget(self.view, 5)
        side = QVBoxLayout()
        side.setContentsMargins(0, 0, 0, 0)
        side.setSpacing(metrics.gap_px)
        self.look_name = label("", "subtitle", context=i18n.LOOKS)
        self.focus_text = label("", None)
        self.status = label("", "muted")
        self.problem = label("", "error")
        self.busy = label("", "muted")
        self.take = button(QT_TRANSLATE_NOOP("kiosk", "Take the picture"), controller.take_picture, "primary", name="take")
        self.take.setMinimumHeight(metrics.big_button_px * 2)
        for widget in (self.look_name, self.focus_text, self.status, self.problem, self.busy):
            side.addWidget(widget)
        side.addStretch(1)
        side.addWidget(self.take)
        side.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Back"), controller.back, name="back"))
        # A strut, not a fixed minimum: the panel grows with a longer button text (German).
        side.addStrut(metrics.body_px * 14)
        host = QWidget()
        host.setLayout(side)
        body.addWidget(host, 2)
        layout.addLayout(body, 1)
        self._marker = None
        controller.preview_changed.connect(self._preview)
        controller.blur_changed.connect(self._blur)
        controller.focus_changed.connect(self._focus)
        controller.shot_running_changed.connect(lambda _r: self._update_button())

    def on_enter(self) -> None:
        c = self.controller
        set_text(self.look_name, c.look.name if c.look else "", context=i18n.LOOKS)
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
            set_text(self.status, QT_TRANSLATE_NOOP("kiosk", "Making the blur preview…"))
        self._update_button()

    def _blur(self) -> None:
        blur = self.controller.blur
        if blur is None:
            return
        if blur.image is not None:
            self.view.set_image(blur.image)
            set_text(self.status, QT_TRANSLATE_NOOP("kiosk", "Preview (approximate). The real lens makes the final picture."))
        else:
            set_text(self.status, QT_TRANSLATE_NOOP("kiosk", "No blur preview for this focus; the picture will show it."))

    def _focus(self, choice) -> None:
        _set_focus_distance(self.focus_text, choice.focus_m)
        set_text(self.problem, "" if choice.feasible else choice.message, context=i18n.MESSAGES)
        if choice.feasible and self.controller.preview is not None:
            set_text(self.status, QT_TRANSLATE_NOOP("kiosk", "Making the blur preview…"))
        self._update_button()

    def _update_button(self) -> None:
        c = self.controller
        self.take.setEnabled(c.can_take_picture)
        # The button's text stays short (a big font, no wrapping); the reason goes in a label.
        if c.shot_running:
            set_text(self.take, QT_TRANSLATE_NOOP("kiosk", "Please wait…"))
            set_text(self.busy, QT_TRANSLATE_NOOP("kiosk", "The previous picture is still being finished."))
        else:
            set_text(self.take, QT_TRANSLATE_NOOP("kiosk", "Take the picture"))
            set_text(self.busy, "", context=None)


class ShootingScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout(QT_TRANSLATE_NOOP("kiosk", "Taking your picture…"))
        self.explain = label(QT_TRANSLATE_NOOP("kiosk", "The station shows your scene layer by layer to a real camera, "
                                                        "and adds each photo to your picture."), "subtitle")
        layout.addWidget(self.explain)
        self.view = ImageView(placeholder=QT_TRANSLATE_NOOP("kiosk", "The first layer is on its way…"))
        layout.addWidget(self.view, 1)
        self.layer_text = label(QT_TRANSLATE_NOOP("kiosk", "Getting ready"), "subtitle", wrap=False)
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
        self.cancel = button(QT_TRANSLATE_NOOP("kiosk", "Cancel"), self._cancel, "danger", name="cancel")
        buttons.addWidget(self.cancel)
        layout.addLayout(buttons)
        controller.shot_progress.connect(self._progress)
        controller.shot_partial.connect(self._partial)

    def on_enter(self) -> None:
        self.view.set_image(None)
        set_text(self.layer_text, QT_TRANSLATE_NOOP("kiosk", "Getting ready"))
        set_text(self.time_text, "", context=None)
        self.bar.setValue(0)
        self.cancel.setEnabled(True)
        set_text(self.cancel, QT_TRANSLATE_NOOP("kiosk", "Cancel"))

    def _cancel(self) -> None:
        self.cancel.setEnabled(False)
        set_text(self.cancel, QT_TRANSLATE_NOOP("kiosk", "Stopping…"))
        self.controller.cancel_shot()

    def _progress(self, progress) -> None:
        if progress.layer_count:
            shown = max(1, min(progress.layer_number, progress.layer_count))
            set_text(self.layer_text, QT_TRANSLATE_NOOP("kiosk", "Layer {number} of {count}"),
                     number=shown, count=progress.layer_count)
        elif progress.phase == "planning":
            set_text(self.layer_text, QT_TRANSLATE_NOOP("kiosk", "Planning the layers"))
        if progress.phase == "compositing":
            set_text(self.layer_text, QT_TRANSLATE_NOOP("kiosk", "Finishing your picture"))
        _set_seconds_left(self.time_text, progress.remaining_s)
        self.bar.setValue(round(progress.fraction * 1000))

    def _partial(self, partial) -> None:
        self.view.set_image(partial.image)


class ResultScreen(Screen):
    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout(QT_TRANSLATE_NOOP("kiosk", "Your picture"))
        self.view = ImageView()
        layout.addWidget(self.view, 1)
        self.saved = label(QT_TRANSLATE_NOOP("kiosk", "Saved in the gallery."), "subtitle")
        self.export_text = label("", None)
        layout.addWidget(self.saved)
        layout.addWidget(self.export_text)
        row = QHBoxLayout()
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Done"), controller.go_home, name="done"))
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "Gallery"), controller.open_gallery, name="result-gallery"))
        self.export = button(QT_TRANSLATE_NOOP("kiosk", "Copy to USB stick"), self._export, name="export")
        row.addWidget(self.export)
        row.addStretch(1)
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "New picture"), controller.new_picture, "primary",
                             name="new-picture"))
        layout.addLayout(row)
        controller.sticks_changed.connect(lambda _s: self._update_export())
        controller.export_running_changed.connect(lambda _r: self._update_export())
        controller.export_finished.connect(self._export_finished)

    def on_enter(self) -> None:
        entry = self.controller.result_entry
        self.view.set_image(pixmap_from_file(entry.image_path) if entry is not None else None)
        set_text(self.export_text, "", context=None)
        self._update_export()

    def _update_export(self) -> None:
        c = self.controller
        self.export.setVisible(bool(c.sticks))
        self.export.setEnabled(not c.export_running)

    def _export(self) -> None:
        entry = self.controller.result_entry
        if entry is not None and self.controller.export_pictures([entry.id]):
            set_text(self.export_text, QT_TRANSLATE_NOOP("kiosk", "Copying to the USB stick… Please don't remove it."))

    def _export_finished(self, message: str, ok: bool) -> None:
        if self.isVisible():
            set_export_message(self.export_text, self.controller, message, ok)


class FailsafeScreen(Screen):
    """Something went wrong: a kind sentence, and the way back."""

    def __init__(self, controller, metrics, parent=None):
        super().__init__(controller, metrics, parent)
        layout = self.page_layout()
        layout.addStretch(1)
        layout.addWidget(label(QT_TRANSLATE_NOOP("kiosk", "Sorry!"), "huge", align=Qt.AlignmentFlag.AlignCenter))
        self.message = label("", "title", align=Qt.AlignmentFlag.AlignCenter, context=i18n.MESSAGES)
        layout.addWidget(self.message)
        layout.addWidget(label(QT_TRANSLATE_NOOP("kiosk", "The staff can see what happened on their screen."), "subtitle",
                               align=Qt.AlignmentFlag.AlignCenter))
        layout.addStretch(1)
        row = QHBoxLayout()
        row.addStretch(1)
        row.addWidget(button(QT_TRANSLATE_NOOP("kiosk", "OK"), controller.go_home, "primary", name="failsafe-ok"))
        row.addStretch(1)
        layout.addLayout(row)

    def on_enter(self) -> None:
        set_text(self.message, self.controller.failsafe_message, context=i18n.MESSAGES)
