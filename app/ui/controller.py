"""The kiosk's model with no widgets: the Qt adapter of the flow machine (:mod:`app.ui.flow`).

The states, their moves and the failsafe are :class:`app.ui.flow.KioskFlow`'s. This class binds
them to Qt: every public action and every worker callback (the ``_on_*`` slots) is a ``@routed``
method, whose body is the handler of one flow event and whose call goes through
:meth:`KioskFlow.dispatch`, so an error anywhere lands in FAILSAFE, never in Qt's slot dispatcher.
The idle and failsafe timers are the states' enter/exit actions. Any state returns to ATTRACT
after ``kiosk.idle_return_s`` without a touch.

Rules the controller keeps, whatever the widgets do:

- **One shot at a time.** :meth:`take_picture` refuses while a shot runs (the button is also
  disabled); the station's own lock is the last guard.
- **A shot is never lost.** Going idle during a shot returns to ATTRACT but the shot continues
  in its worker; its picture lands in the gallery (and so in the attract loop).
- **Failures are friendly and precise.** Any error in an action or a worker lands in FAILSAFE
  with the error's ``visitor_message``; the precise message goes to the log and to
  :attr:`last_failure` for the operator screen. The shot session leaves the station safe
  (``Station.make_safe``: display dark, focus re-homed at the next shot after a focus fault),
  so the next shot starts normally.
- **The operator screen is behind the PIN** (:class:`app.ui.pin.PinGate`, with its lockout) and
  leaves to ATTRACT when idle.

Everything here runs on the GUI thread; workers (:mod:`app.ui.workers`) report through queued
signals to the ``_on_*`` slots. Times for the idle rule are ``time.monotonic`` seconds.
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass
from functools import wraps
from pathlib import Path
from typing import Callable

from PySide6.QtCore import QObject, QTimer, Signal, Slot

from app import assembly
from app.errors import QT_TRANSLATE_NOOP, BokehBoothError, DisplayError, InvalidParameterError
from app.optics.lens import OutputFormat, VirtualLens
from app.optics.presets import Look
from app.shoot.events import ShotFailed
from app.ui import focus_preview
from app.ui.flow import ALWAYS, BACK, TRANSITIONS, Failure, KioskFlow, State  # noqa: F401 (re-exported)
from app.ui.scene_admin import SceneAdmin, SceneInfo, scene_infos
from app.ui.pin import PinGate, PinOutcome, PinResult, hash_pin, store_pin_hash
from app.ui.workers import ExportWorker, LookWorker, PlateWorker, PreviewWorker, ShotWorker, StickWatcher

log = logging.getLogger(__name__)

FAILSAFE_RETURN_S = 12.0
# The attract loop is the station's idle time: after this long in it, the stored clean plates are
# rebuilt if they need it (app.shoot.plates), interrupted as soon as a visitor starts.
PLATE_REFRESH_DELAY_S = 5.0




def bundled_scenes() -> list[SceneInfo]:
    """The bundled scenes with their thumbnails (``assets/scenes/NAME.png``), loaded."""
    from app.render.scene import BUNDLED_SCENES_DIR, bundled_scene_names, load_scene

    scenes = []
    for name in bundled_scene_names():
        try:
            scene = load_scene(name)
        except BokehBoothError as e:
            log.error("bundled scene %s cannot be used: %s", name, e)
            continue
        thumb = BUNDLED_SCENES_DIR / f"{name}.png"
        picture = BUNDLED_SCENES_DIR / "pictures" / f"{name}.jpg"
        scenes.append(SceneInfo(name, scene.display_name or name.replace("-", " ").capitalize(),
                                thumb if thumb.is_file() else None, scene, picture if picture.is_file() else None))
    return scenes


@dataclass(frozen=True)
class FocusChoice:
    """Where the lens is focused and whether the rig can make the picture there."""

    focus_m: float
    feasible: bool
    layer_count: int = 0
    message: str = ""          # for the visitor, when not feasible


def routed(event: str, *, failed_result=None, answers: tuple = ()):
    """The method's body handles the flow event ``event``; calling the method dispatches it
    (:meth:`KioskFlow.dispatch`: errors land in FAILSAFE, then ``failed_result`` is returned;
    errors of the ``answers`` types go back to the caller, the operator screen's forms)."""
    def decorate(method):
        @wraps(method)
        def dispatch(self, *args, **kwargs):
            return self.flow.dispatch(event, *args, **kwargs)
        dispatch.flow_event = (event, method, failed_result, tuple(answers))
        return dispatch
    return decorate


class KioskController(QObject):
    """The visitor flow and the operator's actions. ``store`` is a GalleryStore; ``station`` an
    open :class:`app.shoot.station.Station`; ``sticks_provider`` lists removable media."""

    state_changed = Signal(str, str)            # new, old
    preview_changed = Signal()                  # pin-hole preview ready (or failed)
    blur_changed = Signal()                     # blur preview ready
    focus_changed = Signal(object)              # FocusChoice
    shot_running_changed = Signal(bool)
    shot_progress = Signal(object)              # ShotProgress
    shot_partial = Signal(object)               # PartialResult
    shot_saved = Signal(object)                 # GalleryEntry (also when it finished in the background)
    shot_failed = Signal(object)                # ShotFailed
    gallery_changed = Signal()
    scenes_changed = Signal()                   # the visitor's scene list changed (import, hide, …)
    sticks_changed = Signal(list)
    export_running_changed = Signal(bool)
    export_progress = Signal(object)
    export_finished = Signal(str, bool)         # message for the screen, success
    calibration_progress = Signal(str)
    calibration_finished = Signal(str, bool)    # message for the operator, success
    log_line = Signal(str)
    quit_requested = Signal()
    idle_returned = Signal()                    # back to ATTRACT because nobody touched the screen

    def __init__(self, config, station, store, *, looks: dict[str, Look] | None = None,
                 scenes: list[SceneInfo] | None = None, library=None,
                 sticks_provider: Callable[[], list] | None = None,
                 settings_path: Path | None = None, diagnostics_dir: Path | None = None,
                 pin_clock: Callable[[], float] = time.monotonic, start_workers: bool = True,
                 counters=None, parent: QObject | None = None):
        super().__init__(parent)
        from app.optics.presets import load_looks

        self.config = config
        self.station = station
        self.store = store
        self.looks = looks if looks is not None else load_looks()
        # The scene list (bundled and imported, app.scenes.library): the visitor's scenes come from
        # it unless ``scenes`` is given; the operator's Scenes tab changes it.
        self.scene_admin = SceneAdmin(self, library)
        self.scenes = scenes if scenes is not None else (scene_infos(library) if library is not None
                                                         else bundled_scenes())
        self.settings_path = settings_path
        self.diagnostics_dir = diagnostics_dir
        self.development = bool(config.get("kiosk", "development"))
        self.idle_return_s = float(config.get("kiosk", "idle_return_s"))
        self.pin_gate = PinGate(config.get("kiosk", "operator_pin_hash"), clock=pin_clock)
        from app.stats.counters import DailyCounters
        from app.ui.stats import StatsRecorder

        # The museum's numbers (app.stats); None: counted in memory only (tests, screenshots).
        self.counters = counters if counters is not None else DailyCounters(None)
        self._stats_recorder = StatsRecorder(self, self.counters)

        self.flow = KioskFlow()
        self.scene: SceneInfo | None = None
        self.look: Look | None = None
        self.focus: FocusChoice | None = None
        self.preview = None                      # workers.PinholePreview
        self.blur = None                         # workers.BlurPreview
        self._preview_token = 0
        self._depth_range_m: tuple[float, float] | None = None

        self._shot: ShotWorker | None = None
        self.last_progress = None
        self.last_partial = None
        self.last_entry = None                   # GalleryEntry of the newest picture
        self.result_entry = None                 # the picture the RESULT screen shows
        self.last_record: dict | None = None
        self.keep_diagnostics = False             # operator: keep the next shots' photos and alpha maps
        self.last_diagnostics_dir: Path | None = None

        self.sticks: list = []
        self.last_export_report = None
        self._export: ExportWorker | None = None
        self._calibration = None
        self._old_workers: list = []

        self._idle_deadline = 0.0
        self._idle_timer = QTimer(self)
        self._idle_timer.setSingleShot(True)
        self._idle_timer.timeout.connect(self._on_idle_timer)
        self._failsafe_timer = QTimer(self)
        self._failsafe_timer.setSingleShot(True)
        self._failsafe_timer.timeout.connect(self._leave_failsafe)
        self._plates: PlateWorker | None = None
        self.last_plates_outcome = ""
        # The look the visitor is choosing, prepared while they look at the focus preview
        # (LookWorker); ``_look_again``: the focus changed while one ran, prepare the new one next.
        self._look_prep: LookWorker | None = None
        self._look_again = False
        self._plate_timer = QTimer(self)
        self._plate_timer.setSingleShot(True)
        self._plate_timer.timeout.connect(self._refresh_plates)
        self._bind_flow()

        self._preview_worker = PreviewWorker(parent=self)
        self._preview_worker.pinhole_ready.connect(self._on_pinhole)
        self._preview_worker.blur_ready.connect(self._on_blur)
        self._sticks_provider = sticks_provider
        self._stick_watcher = StickWatcher(sticks_provider, parent=self) if sticks_provider else None
        if self._stick_watcher is not None:
            self._stick_watcher.changed.connect(self._on_sticks)
        from app.ui import logbuffer

        self._log_handler = logbuffer.install()
        self._log_handler.listeners.append(self._forward_log_line)
        self._started = False
        if start_workers:
            self.start()

    # ------------------------------------------------------------------------------ flow
    def _bind_flow(self) -> None:
        for cls in reversed(type(self).__mro__):
            for attribute in vars(cls).values():
                spec = getattr(attribute, "flow_event", None)
                if spec is not None:
                    event, method, failed_result, answers = spec
                    self.flow.handle(event, method.__get__(self), failed_result=failed_result, answers=answers)
        missing = self.flow.missing_handlers()
        if missing:
            raise InvalidParameterError(f"the kiosk has no handler for {', '.join(sorted(missing))}")
        self.flow.on_enter(State.FAILSAFE, lambda: self._failsafe_timer.start(int(FAILSAFE_RETURN_S * 1000)))
        self.flow.on_exit(State.FAILSAFE, self._failsafe_timer.stop)
        self.flow.on_enter(State.ATTRACT, self._arm_plate_refresh)
        self.flow.on_exit(State.ATTRACT, self._stop_plate_refresh)
        self.flow.on_change(self._state_changed)

    def _state_changed(self, new: State, old: State) -> None:
        self._note_activity()
        self.state_changed.emit(new.value, old.value)

    @property
    def state(self) -> State:
        return self.flow.state

    @property
    def last_failure(self) -> Failure | None:
        return self.flow.last_failure

    @property
    def failsafe_message(self) -> str:
        return self.flow.failsafe_message

    # ------------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        if self._started:
            return
        self._started = True
        self._preview_worker.start()
        if self._stick_watcher is not None:
            self._stick_watcher.start()
        if self.state is State.ATTRACT:
            self._plate_timer.start(int(PLATE_REFRESH_DELAY_S * 1000))

    def _forward_log_line(self, line: str) -> None:
        # Called from whichever thread logged; the signal is queued to the GUI thread's receivers.
        self.log_line.emit(line)

    def shutdown(self, *, timeout_s: float = 30.0) -> None:
        """Stop every worker and timer (a shot in progress is cancelled). Safe to call twice."""
        if self._forward_log_line in self._log_handler.listeners:
            self._log_handler.listeners.remove(self._forward_log_line)
        self._idle_timer.stop()
        self._failsafe_timer.stop()
        self.scene_admin.stop()
        self._plate_timer.stop()
        workers = [w for w in (self._shot, self._export, self._calibration, self._plates, self._look_prep,
                               self._preview_worker, self._stick_watcher) if w is not None]
        for worker in workers + self._old_workers:
            worker.stop()
        for worker in workers + self._old_workers:
            if not worker.join(timeout_s):
                log.error("the %s worker did not stop within %g s", worker._name, timeout_s)

    # ---------------------------------------------------------------------------- states
    def _enter(self, new: State) -> None:
        self.flow.go(new)

    def report_station_problem(self, visitor_message: str, operator_message: str) -> None:
        """A problem found outside an action (the start-up checks of the monitors): the failsafe
        screen for the visitor, the precise message for the operator screen and the log."""
        self._fail(visitor_message, operator_message)

    def _fail(self, visitor_message: str, operator_message: str) -> None:
        self.flow.fail(visitor_message, operator_message)

    @Slot()
    @routed("failsafe_timeout")
    def _leave_failsafe(self) -> None:
        if self.state is State.FAILSAFE:
            self.go_home()

    # ------------------------------------------------------------------------------ idle
    @Slot()
    @routed("touch")
    def note_activity(self) -> None:
        """A touch (the window's event filter calls this): the idle clock starts again."""
        self._note_activity()

    def _note_activity(self) -> None:
        self._idle_deadline = time.monotonic() + self.idle_return_s
        self._arm_idle()

    def _extend_idle(self, seconds_from_now: float) -> None:
        self._idle_deadline = max(self._idle_deadline, time.monotonic() + seconds_from_now)
        self._arm_idle()

    def _arm_idle(self) -> None:
        if self.state is State.ATTRACT:
            self._idle_timer.stop()
            return
        self._idle_timer.start(max(0, int((self._idle_deadline - time.monotonic()) * 1000)))

    @Slot()
    @routed("idle_timer")
    def _on_idle_timer(self) -> None:
        if time.monotonic() < self._idle_deadline - 0.05:
            self._arm_idle()
        else:
            self.idle_timeout()

    @Slot()
    @routed("idle_timeout")
    def idle_timeout(self) -> None:
        """Nobody touched the screen for ``idle_return_s``: back to the attract loop. A running
        shot goes on; its picture will be in the gallery."""
        if self.state is State.ATTRACT:
            return
        if self.shot_running:
            log.info("idle during a shot: it continues in the background and will land in the gallery")
        self.go_home()
        self.idle_returned.emit()

    # ------------------------------------------------------------------------ visitor flow
    @routed("go_home")
    def go_home(self) -> None:
        self.scene = self.look = self.focus = None
        self.preview = self.blur = None
        self._preview_token += 1
        self._enter(State.ATTRACT)

    @routed("start_visit")
    def start_visit(self) -> None:
        self._enter(State.SCENE)

    @routed("back")
    def back(self) -> None:
        """One step back in the flow (the screens' "Back" button)."""
        if self.state is State.GALLERY:
            self._enter(State.RESULT if self.result_entry is not None and self._gallery_from_result else State.ATTRACT)
        elif self.state in BACK:
            self._enter(BACK[self.state])

    @routed("choose_scene")
    def choose_scene(self, name: str) -> None:
        if self.state is not State.SCENE:
            raise InvalidParameterError(f"a scene is chosen on the scene screen, not in {self.state.value}")
        matches = [s for s in self.scenes if s.name == name]
        if not matches:
            raise InvalidParameterError(f"no scene {name!r}; the kiosk offers {', '.join(s.name for s in self.scenes)}")
        self.scene = matches[0]
        self._enter(State.LOOK)

    @routed("choose_look")
    def choose_look(self, look_id: str) -> None:
        if self.state is not State.LOOK or self.scene is None:
            raise InvalidParameterError(f"a look is chosen on the look screen, not in {self.state.value}")
        if look_id not in self.looks:
            raise InvalidParameterError(f"no look {look_id!r}; the kiosk offers {', '.join(self.looks)}")
        self.look = self.looks[look_id]
        self.preview = self.blur = None
        self._depth_range_m = None
        self._preview_token += 1
        first_focus = self.scene.recommended_focus_m or 2.0
        lens = focus_preview.lens_with_focus(self.look.lens(first_focus), first_focus)
        self.focus = FocusChoice(lens.focus_m, False, message="Preparing the preview…")
        self._enter(State.FOCUS)
        self._preview_worker.request_scene(self._preview_token, self.scene.scene, lens, self.preview_format)
        self.focus_changed.emit(self.focus)

    @property
    def output_format(self) -> OutputFormat:
        return assembly.output_format(self.config)

    @property
    def preview_format(self) -> OutputFormat:
        return focus_preview.preview_format(self.output_format)

    def current_lens(self) -> VirtualLens | None:
        if self.look is None or self.focus is None:
            return None
        return focus_preview.lens_with_focus(self.look.lens(self.focus.focus_m), self.focus.focus_m)

    @Slot(object)
    @routed("pinhole_ready")
    def _on_pinhole(self, preview) -> None:
        if preview.token != self._preview_token or self.state is not State.FOCUS:
            return
        self.preview = preview
        if preview.image is None:
            self._fail(QT_TRANSLATE_NOOP("messages", "This scene can't be shown right now. Please choose another."),
                       f"the preview could not be rendered: {preview.error}")
            return
        self._depth_range_m = focus_preview.visible_depth_range_m(preview.depth_mm)
        self.preview_changed.emit()
        self._set_focus(self.focus.focus_m if self.scene.recommended_focus_m else
                        focus_preview.focus_from_tap_m(preview.depth_mm, 0.5, 0.5))

    @Slot(object)
    @routed("blur_ready")
    def _on_blur(self, blur) -> None:
        if blur.token != self._preview_token or self.state is not State.FOCUS:
            return
        self.blur = blur
        self.blur_changed.emit()
        # The preview is on the screen: while the visitor looks at it, the station prepares the
        # shot's scene-only work for this focus (its plan, digital layers, seam-fill masks).
        self._prepare_look()

    def _prepare_look(self) -> None:
        if not self.can_take_picture:     # the focus screen, a feasible focus, its preview, no shot
            return
        request = assembly.shot_request(self.config, scene=self.scene.scene, lens=self.current_lens())
        if not request.performance.keep_look:
            return
        running = self._look_prep
        if running is not None:
            if running.request.lens != request.lens:
                running.stop()              # another focus: that one stops between layers, this one follows
                self._look_again = True
            return
        self._look_again = False
        worker = LookWorker(self.station, request, parent=self)
        worker.ended.connect(self._on_look_ended)
        self._look_prep = worker
        worker.start()

    @Slot()
    @routed("look_ended")
    def _on_look_ended(self) -> None:
        worker, self._look_prep = self._look_prep, None
        if worker is not None:
            worker.join(5.0)
            worker.deleteLater()
        if self._look_again:
            self._prepare_look()

    @routed("focus_at")
    def focus_at(self, x_fraction: float, y_fraction: float) -> FocusChoice | None:
        """A tap on the preview at (x, y) as fractions of its width and height."""
        if self.state is not State.FOCUS or self.preview is None or self.preview.depth_mm is None:
            return None
        return self._set_focus(focus_preview.focus_from_tap_m(self.preview.depth_mm, x_fraction, y_fraction))

    def _set_focus(self, focus_m: float) -> FocusChoice:
        lens = focus_preview.lens_with_focus(self.look.lens(focus_m), focus_m)
        check = focus_preview.check_feasible(lens, self.output_format, self.station.rig, self._depth_range_m)
        if check.feasible:
            choice = FocusChoice(lens.focus_m, True, check.layer_count)
            self.focus = choice
            self._preview_worker.request_blur(self._preview_token, lens,
                                              seamless=bool(self.config.get("fidelity", "seamless_preview")))
        else:
            log.info("focus %.2f m with look %s is not feasible on this rig: %s", lens.focus_m, self.look.id,
                     "; ".join(check.reasons))
            choice = FocusChoice(lens.focus_m, False, check.layer_count,
                                 QT_TRANSLATE_NOOP("messages", "This station can't make that picture with this look. "
                                                               "Tap something farther away, or choose another look."))
            if self.focus is None or not self.focus.feasible:
                self.focus = choice
        self.focus_changed.emit(choice)
        return choice

    @property
    def shot_running(self) -> bool:
        return self._shot is not None

    @property
    def can_take_picture(self) -> bool:
        return (self.state is State.FOCUS and not self.shot_running and self.focus is not None
                and self.focus.feasible and self.preview is not None)

    @routed("take_picture", failed_result=False)
    def take_picture(self) -> bool:
        """Start the shot. False (and nothing happens) while another shot runs or nothing is ready."""
        if self.shot_running:
            log.warning("take the picture pressed while a shot is running: ignored")
            return False
        if not self.can_take_picture:
            log.warning("take the picture pressed in %s before the focus is set: ignored", self.state.value)
            return False
        unavailable = getattr(self.station.display, "unavailable_reason", None)
        if unavailable:  # the layer display is unplugged: refuse rather than shoot a blank screen
            raise DisplayError(unavailable, visitor_message="The picture screen is not connected. "
                               "Please ask a member of staff.", remedy="connect the layer display and switch it on")
        lens = self.current_lens()
        layers_dir = None
        if self.keep_diagnostics and self.diagnostics_dir is not None:
            layers_dir = Path(self.diagnostics_dir) / "last-shot"
            shutil.rmtree(layers_dir, ignore_errors=True)
            layers_dir.mkdir(parents=True, exist_ok=True)
        self.last_diagnostics_dir = layers_dir
        request = assembly.shot_request(self.config, scene=self.scene.scene, lens=lens, layers_dir=layers_dir)
        extra = {"look": {"id": self.look.id, "name": self.look.name}, "scene_name": self.scene.name,
                 "kiosk": {"focus_m": lens.focus_m}}
        self._wait_for_plates()
        # A look being prepared: the shot waits for it in its own thread if it is this look (and
        # reuses it), or stops it first if it was for another focus.
        preparing, self._look_again = self._look_prep, False
        if preparing is not None and preparing.request.lens != lens:
            preparing.stop()
        worker = ShotWorker(self.station, request, self.store, extra_record=extra, after=preparing, parent=self)
        worker.progress.connect(self._on_shot_progress)
        worker.partial.connect(self._on_shot_partial)
        worker.saved.connect(self._on_shot_saved)
        worker.failed.connect(self._on_shot_failed)
        worker.ended.connect(self._on_shot_ended)
        self._shot = worker
        self.last_progress = self.last_partial = None
        self.result_entry = None
        self._enter(State.SHOOTING)
        self.shot_running_changed.emit(True)
        worker.start()
        return True

    @Slot()
    @routed("cancel_shot")
    def cancel_shot(self) -> None:
        if self._shot is not None:
            log.info("the visitor cancelled the shot")
            self._shot.stop()

    @Slot(object)
    @routed("shot_progress")
    def _on_shot_progress(self, progress) -> None:
        self.last_progress = progress
        if self.state is State.SHOOTING:
            # A visitor watching the progress is not idle: keep the screen until the shot should be done.
            self._extend_idle(progress.remaining_s + self.idle_return_s)
        self.shot_progress.emit(progress)

    @Slot(object)
    @routed("shot_partial")
    def _on_shot_partial(self, partial) -> None:
        self.last_partial = partial
        self.shot_partial.emit(partial)

    @Slot(object)
    @routed("shot_saved")
    def _on_shot_saved(self, entry) -> None:
        self.last_entry = entry
        self.last_record = dict(entry.record)
        self.gallery_changed.emit()
        self.shot_saved.emit(entry)
        if self.state is State.SHOOTING:
            self.result_entry = entry
            self._enter(State.RESULT)
        else:
            log.info("picture %s finished in the background; it is in the gallery", entry.id)

    @Slot(object)
    @routed("shot_failed")
    def _on_shot_failed(self, failure: ShotFailed) -> None:
        self.shot_failed.emit(failure)
        if failure.cancelled:
            if self.state is State.SHOOTING:
                self._enter(State.FOCUS)
            return
        precise = failure.operator_message
        if failure.error is not None and not precise.startswith(type(failure.error).__name__):
            precise = f"{type(failure.error).__name__}: {precise}"
        if self.state is State.SHOOTING:
            self.flow.fail(failure.visitor_message, precise, during="shooting")
        else:
            self.flow.note_failure(failure.visitor_message, precise, during="shooting")

    @Slot()
    @routed("shot_ended")
    def _on_shot_ended(self) -> None:
        worker, self._shot = self._shot, None
        if worker is not None:
            worker.join(5.0)
            worker.deleteLater()
        self.shot_running_changed.emit(False)

    @routed("new_picture")
    def new_picture(self) -> None:
        self.scene = self.look = self.focus = None
        self._enter(State.SCENE)

    @routed("open_gallery")
    def open_gallery(self) -> None:
        self._gallery_from_result = self.state is State.RESULT
        self._enter(State.GALLERY)

    _gallery_from_result = False

    def gallery_entries(self) -> list:
        return self.store.entries()

    # --------------------------------------------------------------------------- export
    @Slot(list)
    @routed("sticks_changed")
    def _on_sticks(self, sticks: list) -> None:
        self.sticks = list(sticks)
        log.info("USB sticks: %s", ", ".join(getattr(s, "label", str(s)) for s in sticks) or "none")
        self.sticks_changed.emit(self.sticks)

    @routed("refresh_sticks")
    def refresh_sticks(self) -> None:
        if self._stick_watcher is not None:
            self._stick_watcher.poll_now()

    @property
    def export_running(self) -> bool:
        return self._export is not None

    @routed("export_pictures", failed_result=False)
    def export_pictures(self, entry_ids: list[str] | None = None) -> bool:
        """Copy these pictures (None: all) to the first USB stick. False if none or busy."""
        if self._export is not None or not self.sticks:
            return False
        entries = self.store.entries() if entry_ids is None else [self.store.get(i) for i in entry_ids]
        if not entries:
            return False
        worker = ExportWorker(entries, self.sticks[0], self.store, parent=self)
        worker.progress.connect(self._on_export_progress)
        worker.done.connect(self._on_export_done)
        worker.failed.connect(self._on_export_failed)
        worker.ended.connect(self._on_export_ended)
        self._export = worker
        self.export_running_changed.emit(True)
        worker.start()
        return True

    @Slot(object)
    @routed("export_progress")
    def _on_export_progress(self, progress) -> None:
        self.export_progress.emit(progress)

    @Slot(object)
    @routed("export_done")
    def _on_export_done(self, report) -> None:
        self.last_export_report = report         # the screens word the message in their language
        self.gallery_changed.emit()
        self.export_finished.emit(report.message, True)

    @Slot(object)
    @routed("export_failed")
    def _on_export_failed(self, error) -> None:
        self.flow.note_failure(error.visitor_message, f"{type(error).__name__}: {error}", during="export")
        self.export_finished.emit(error.visitor_message, False)

    @Slot()
    @routed("export_ended")
    def _on_export_ended(self) -> None:
        worker, self._export = self._export, None
        if worker is not None:
            worker.join(5.0)
            worker.deleteLater()
        self.export_running_changed.emit(False)
        self.refresh_sticks()

    # ---------------------------------------------------------------------- clean plates
    def _arm_plate_refresh(self) -> None:
        if self._started:
            self._plate_timer.start(int(PLATE_REFRESH_DELAY_S * 1000))

    def _stop_plate_refresh(self) -> None:
        self._plate_timer.stop()
        if self._plates is not None:
            self._plates.stop()         # a visitor: the plates wait for the next idle time

    @Slot()
    @routed("plates_timer")
    def _refresh_plates(self) -> None:
        """The idle hook: rebuild the stored clean plates in a worker if they need it."""
        if self.state is not State.ATTRACT or self._plates is not None or self._shot is not None \
                or self._calibration is not None:
            return
        backgrounds = assembly.shot_request(self.config, scene=None).background_colours()
        keeper = getattr(self.station, "plates", None)
        if keeper is None or keeper.needs_refresh(self.station, backgrounds) is None:
            return
        worker = PlateWorker(self.station, backgrounds, parent=self)
        worker.done.connect(self._on_plates_done)
        worker.ended.connect(self._on_plates_ended)
        self._plates = worker
        worker.start()

    def _wait_for_plates(self, timeout_s: float = 10.0) -> None:
        """Before a shot or a calibration: the plate worker holds the station; it stops between photos."""
        if self._plates is not None:
            self._plates.stop()
            if not self._plates.join(timeout_s):
                log.error("the clean-plate worker did not stop within %g s", timeout_s)

    @Slot(str)
    @routed("plates_done")
    def _on_plates_done(self, outcome: str) -> None:
        self.last_plates_outcome = outcome

    @Slot()
    @routed("plates_ended")
    def _on_plates_ended(self) -> None:
        worker, self._plates = self._plates, None
        if worker is not None:
            worker.join(5.0)
            worker.deleteLater()

    # ---------------------------------------------------------------------- calibration
    def calibration_running(self) -> bool:
        return self._calibration is not None

    @routed("run_calibration", failed_result=False)
    def run_calibration(self) -> bool:
        """Calibrate the station in a worker (operator screen). False if a shot or one is running."""
        from app.ui.workers import CalibrationWorker

        if self._calibration is not None or self._shot is not None:
            return False
        self._wait_for_plates()
        worker = CalibrationWorker(self.station, parent=self)
        worker.progress.connect(self._on_calibration_progress)
        worker.done.connect(self._on_calibration_done)
        worker.failed.connect(self._on_calibration_failed)
        worker.ended.connect(self._on_calibration_ended)
        self._calibration = worker
        worker.start()
        return True

    @Slot(str)
    @routed("calibration_progress")
    def _on_calibration_progress(self, message: str) -> None:
        self.calibration_progress.emit(message)

    @Slot(object)
    @routed("calibration_done")
    def _on_calibration_done(self, report) -> None:
        self.calibration_finished.emit(
            f"Calibrated: homography RMS {report.get('standard_reprojection_rms_px', float('nan')):.3f} px, "
            f"backlash {report.get('backlash_steps', float('nan')):.1f} steps. The new calibration is in use.", True)

    @Slot(object)
    @routed("calibration_failed")
    def _on_calibration_failed(self, error) -> None:
        self.flow.note_failure(error.visitor_message, f"{type(error).__name__}: {error}", during="calibration")
        self.calibration_finished.emit(f"Calibration failed: {error}", False)

    @Slot()
    @routed("calibration_ended")
    def _on_calibration_ended(self) -> None:
        worker, self._calibration = self._calibration, None
        if worker is not None:
            worker.join(5.0)
            worker.deleteLater()

    # The Scenes tab's job (app.ui.scene_admin): its callbacks go through the flow like the others.
    @Slot(str)
    @routed("scenes_progress")
    def _on_scenes_progress(self, text: str) -> None:
        self.scene_admin.handle_progress(text)

    @Slot(object)
    @routed("scenes_inspected")
    def _on_scenes_inspected(self, reports) -> None:
        self.scene_admin.handle_inspected(reports)

    @Slot(object)
    @routed("scenes_imported")
    def _on_scenes_imported(self, entry) -> None:
        self.scene_admin.handle_imported(entry)

    @Slot(object)
    @routed("scenes_failed")
    def _on_scenes_failed(self, error) -> None:
        self.scene_admin.handle_failed(error)

    @Slot()
    @routed("scenes_ended")
    def _on_scenes_ended(self) -> None:
        self.scene_admin.handle_ended()

    # ------------------------------------------------------------------------- operator
    @routed("request_operator")
    def request_operator(self) -> None:
        self._enter(State.OPERATOR_LOGIN)

    @routed("submit_pin", failed_result=PinResult(PinOutcome.WRONG))
    def submit_pin(self, pin: str) -> PinResult:
        if self.state is not State.OPERATOR_LOGIN:
            return PinResult(PinOutcome.WRONG)
        result = self.pin_gate.attempt(pin)
        if result.outcome is PinOutcome.NOT_SET and self.development:
            log.warning("no operator PIN is set; development mode lets the operator in without one")
            result = PinResult(PinOutcome.ACCEPTED)
        if result.accepted:
            log.info("operator logged in")
            self._enter(State.OPERATOR)
        return result

    @routed("operator_logout")
    def operator_logout(self) -> None:
        if self.state is State.OPERATOR:
            log.info("operator logged out")
        self.go_home()

    @routed("change_pin", answers=(BokehBoothError,))
    def change_pin(self, new_pin: str) -> Path:
        """Store a new PIN's salted hash (operator only); the old PIN stops working at once."""
        if self.state is not State.OPERATOR:
            raise InvalidParameterError("the PIN can only be changed on the operator screen")
        stored = hash_pin(new_pin)
        path = store_pin_hash(stored, self.settings_path)
        self.pin_gate.set_stored_hash(stored)
        log.info("operator PIN changed (hash stored in %s)", path)
        return path

    @routed("save_settings", answers=(BokehBoothError,))
    def save_settings(self, changes: dict[str, dict]) -> tuple[Path, bool]:
        """Write the operator's changes; returns (file, whether a restart is needed)."""
        if self.state is not State.OPERATOR:
            raise InvalidParameterError("settings can only be changed on the operator screen")
        from app.ui.settings_form import LIVE_SETTINGS, write_overrides

        path = write_overrides(changes, self.settings_path)
        restart = False
        for section, items in changes.items():
            for key, value in items.items():
                if (section, key) not in LIVE_SETTINGS:
                    restart = True
        live = changes.get("kiosk", {})
        if "idle_return_s" in live:
            self.idle_return_s = float(live["idle_return_s"])
        for section, items in changes.items():
            self.config = self.config.with_overrides(section, **items)
        log.info("operator saved settings %s to %s%s", changes, path, " (restart needed)" if restart else "")
        return path, restart

    def station_status(self) -> dict:
        """What the operator screen shows about the rig and the kiosk."""
        try:
            station = self.station.describe()
        except BokehBoothError as e:
            station = {"error": str(e)}
        used = self.store.used_bytes()
        return {"station": station, "gallery": {"pictures": len(self.store.entries()), "used_bytes": used,
                                                 "budget_bytes": self.store.budget_bytes,
                                                 "folder": str(self.store.root)},
                "settings_problems": list(self.config.problems),
                "shot_running": self.shot_running, "usb_sticks": [getattr(s, "label", str(s)) for s in self.sticks],
                "last_failure": None if self.last_failure is None else {
                    "operator_message": self.last_failure.operator_message, "during": self.last_failure.during,
                    "at": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.last_failure.when))}}

    @Slot()
    @routed("request_quit")
    def request_quit(self) -> None:
        """The operator's "restart the kiosk": the application exits (systemd starts it again)."""
        if self.state is State.OPERATOR:
            log.info("operator asked the kiosk to quit")
            self.quit_requested.emit()
