"""The operator's scene list: what is on a USB stick (each file inspected, with the product's
thumbnail), import into the data partition, rename, hide and remove — and the visitor's scene
list kept in step (:attr:`KioskController.scenes`, ``scenes_changed``).

Inspection and import run in a worker thread with its own headless GL context (the thumbnail is
rendered there); results come back through queued signals to the GUI thread. Nothing reaches the
visitor's list until the library has the scene whole (:class:`app.scenes.library.SceneLibrary`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from PySide6.QtCore import QObject, Signal

from app.errors import BokehBoothError
from app.ui.workers import _Threaded

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SceneInfo:
    name: str
    display_name: str
    thumbnail: Path | None
    scene: object = field(repr=False)       # the loaded app.render.scene.Scene
    picture: Path | None = None             # a picture the station made of it (the attract loop)
    # A bundled scene's own name is a UI text (translated in the "scenes" context, app/ui/i18n.py);
    # a name the curator gave (an imported scene, or a bundled one renamed) is data, shown as it is.
    translated: bool = True

    @property
    def text_context(self) -> str | None:
        return "scenes" if self.translated else None

    @property
    def recommended_focus_m(self) -> float | None:
        return getattr(self.scene, "focus_m", None)


def scene_infos(library) -> list:
    """The visitor's scenes (:class:`app.ui.controller.SceneInfo`), loaded, hidden ones left out;
    a scene that no longer loads is logged and skipped."""
    from app.render.scene import load_scene

    infos = []
    for entry in library.visitor_entries():
        try:
            scene = load_scene(entry.path)
        except BokehBoothError as e:
            log.error("scene %s cannot be used: %s", entry.name, e)
            continue
        display_name = entry.display_name or scene.display_name or entry.name
        translated = entry.bundled and display_name == scene.display_name      # not renamed by the curator
        infos.append(SceneInfo(entry.name, display_name, entry.thumbnail, scene, entry.picture, translated))
    return infos


class _SceneJob(_Threaded):
    """One job off the GUI thread: inspect every scene file on a stick, or import one file."""

    progress = Signal(str)
    inspected = Signal(object)      # list[SceneReport]
    imported = Signal(object)       # LibraryEntry
    failed = Signal(object)         # BokehBoothError

    def __init__(self, kind: str, *, library, stick=None, path: Path | None = None, name: str | None = None,
                 parent: QObject | None = None):
        super().__init__(f"scenes-{kind}", parent)
        self.kind, self.library, self.stick, self.path, self.name = kind, library, stick, path, name

    def _run(self) -> None:
        from app.render.gl import create_headless_context

        try:
            ctx = create_headless_context()
            try:
                if self.kind == "inspect":
                    from app.scenes.inspect import inspect_scene
                    from app.scenes.library import scene_files_on

                    folder = self.stick.mount()
                    reports = []
                    files = scene_files_on(folder)
                    for k, path in enumerate(files):
                        if self._stop.is_set():
                            break
                        self.progress.emit(f"Checking {path.name} ({k + 1} of {len(files)})…")
                        reports.append(inspect_scene(path, ctx=ctx))
                    self.inspected.emit(reports)
                else:
                    self.imported.emit(self.library.add(self.path, name=self.name, ctx=ctx, progress=self.progress.emit))
            finally:
                ctx.release()
        except BokehBoothError as e:
            log.error("scene %s failed: %s", self.kind, e)
            self.failed.emit(e)
        except Exception as e:  # the thread's top: a bug must reach the screen, not vanish
            log.exception("scene %s failed unexpectedly", self.kind)
            self.failed.emit(BokehBoothError(f"unexpected {type(e).__name__}: {e}"))


class SceneAdmin(QObject):
    """The controller's scene administration (see the module docstring)."""

    reports_changed = Signal(list)          # SceneReports of the stick's files
    busy_changed = Signal(bool)
    message = Signal(str, bool)             # for the operator, success

    def __init__(self, controller, library, parent: QObject | None = None):
        super().__init__(parent or controller)
        self.controller = controller
        self.library = library
        self.reports: list = []
        self.stick = None
        self._job: _SceneJob | None = None

    # ---------------------------------------------------------------- list
    def entries(self) -> list:
        return self.library.entries() if self.library is not None else []

    def reload(self) -> None:
        """Rebuild the visitor's list from the library and tell the screens."""
        if self.library is None:
            return
        self.controller.scenes = scene_infos(self.library)
        self.controller.scenes_changed.emit()

    def _change(self, action, *args, done: str) -> bool:
        try:
            action(*args)
        except BokehBoothError as e:
            self.message.emit(str(e), False)
            return False
        self.reload()
        self.message.emit(done, True)
        return True

    def rename(self, name: str, display_name: str) -> bool:
        return self._change(self.library.rename, name, display_name, done=f"Renamed to “{display_name.strip()}”.")

    def set_hidden(self, name: str, hidden: bool) -> bool:
        return self._change(self.library.set_hidden, name, hidden,
                            done=f"{name} is {'hidden from' if hidden else 'shown to'} visitors.")

    def remove(self, name: str) -> bool:
        return self._change(self.library.remove, name, done=f"{name} removed.")

    # ---------------------------------------------------------------- stick
    @property
    def busy(self) -> bool:
        return self._job is not None

    def inspect_stick(self, stick) -> bool:
        """Look at the scene files on ``stick`` (a RemovableMedia); ``reports_changed`` follows."""
        if self._job is not None or self.library is None:
            return False
        self.stick = stick
        self.reports = []
        self.reports_changed.emit([])
        return self._start(_SceneJob("inspect", library=self.library, stick=stick, parent=self))

    def import_file(self, path: Path, name: str | None = None) -> bool:
        if self._job is not None or self.library is None:
            return False
        return self._start(_SceneJob("import", library=self.library, path=Path(path), name=name, parent=self))

    def eject(self) -> None:
        """Unmount the stick the list came from (the operator takes it out)."""
        stick, self.stick = self.stick, None
        self.reports = []
        self.reports_changed.emit([])
        if stick is not None:
            try:
                stick.unmount()
            except BokehBoothError as e:
                self.message.emit(f"The stick could not be released: {e}", False)

    def _start(self, job: _SceneJob) -> bool:
        # The job's callbacks go through the controller's flow dispatch (``@routed`` there, like
        # every other worker's), so a bug in a handler lands in FAILSAFE, not in Qt's dispatcher.
        c = self.controller
        job.progress.connect(c._on_scenes_progress)
        job.inspected.connect(c._on_scenes_inspected)
        job.imported.connect(c._on_scenes_imported)
        job.failed.connect(c._on_scenes_failed)
        job.ended.connect(c._on_scenes_ended)
        self._job = job
        self.busy_changed.emit(True)
        job.start()
        return True

    def handle_progress(self, text: str) -> None:
        self.message.emit(text, True)

    def handle_inspected(self, reports) -> None:
        self.reports = list(reports)
        self.reports_changed.emit(self.reports)
        good = sum(r.ok for r in reports)
        self.message.emit(f"{len(reports)} scene file(s) on the stick, {good} can be imported." if reports
                          else "No .glb or .gltf files on the stick.", True)

    def handle_imported(self, entry) -> None:
        self.reload()
        self.message.emit(f"“{entry.display_name}” imported: visitors can choose it now.", True)

    def handle_failed(self, error) -> None:
        self.message.emit(str(error), False)

    def handle_ended(self) -> None:
        job, self._job = self._job, None
        if job is not None:
            job.join(5.0)
        self.busy_changed.emit(False)

    def stop(self) -> None:
        if self._job is not None:
            self._job.stop()
            self._job.join(30.0)
