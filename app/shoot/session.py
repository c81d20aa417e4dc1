"""One shot, as an explicit state machine: plan → (render → focus → show → capture)×layers →
composite → done, or a clean failure from any state.

The capture loop runs in the calling thread (which also owns the headless GL context the layers
are rendered with); the compositor runs in a worker thread beside it and takes each photo as it
arrives (:class:`app.compose.shot_compositor.ShotCompositor`), so only the last photo's work is
left after the last capture. Layers are shot front to back, which is also the order of rising
focus-motor positions: every position is approached from the same side (backlash) and focus
travel is one sweep.

Events (``app.shoot.events``) go to ``on_event`` from both threads; ``cancel`` stops the shot at
the next step (a motor move in progress is halted). A failure leaves the station usable
(:meth:`Station.make_safe`) and nothing half-written.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import app
from app.colour import linear_to_srgb8
from app.compose.backgrounds import BACKGROUNDS, CLEAN_PLATES_BY_DEFAULT, DEFAULT_BACKGROUNDS
from app.compose.shot_compositor import ShotCompositor
from app.errors import BokehBoothError, CancelledError, InfeasibleError, InvalidParameterError, StationBusyError
from app.optics.lens import OutputFormat, VirtualLens
from app.io.images import write_image
from app.optics.plan import LayerPlan, margin_output_px
from app.shoot.events import PartialResult, ShotFailed, ShotFinished, ShotProgress
from app.shoot.fidelity import FidelityOptions

if TYPE_CHECKING:
    from app.render.scene import Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShotRequest:
    """What to shoot. ``scene`` is a bundled name, a path, or a loaded :class:`Scene`."""

    scene: str | Path | Scene
    lens: VirtualLens | None = None          # None: a look's lens at the scene's recommended focus
    output: OutputFormat = field(default_factory=OutputFormat)
    backgrounds: tuple[str, str] = DEFAULT_BACKGROUNDS
    clean_plates: bool = CLEAN_PLATES_BY_DEFAULT   # measured: the mattes need them (see the issue-4 note)
    near_m: float | None = None              # None: from the scene
    far_m: float | None = None
    layers_dir: Path | None = None           # write every photo, alpha map and partial result
    antimoire: bool = True
    max_headroom: float = 8.0                # at most this much dimmer than the scene, to fit the display's white
    fidelity: FidelityOptions = field(default_factory=FidelityOptions)   # issue 12's measures (app.shoot.fidelity)

    def background_colours(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        try:
            return BACKGROUNDS[self.backgrounds[0]], BACKGROUNDS[self.backgrounds[1]]
        except KeyError as e:
            raise InvalidParameterError(
                f"unknown background {e.args[0]!r}; choose from {', '.join(BACKGROUNDS)}") from None


@dataclass
class StepTiming:
    layer: int | None
    step: str
    device_s: float      # on the station's clock: the modelled (virtual) or real device time
    wall_s: float        # host wall time, including the simulation's own computing

    def to_json(self) -> dict:
        return {"layer": self.layer, "step": self.step, "device_s": round(self.device_s, 4), "wall_s": round(self.wall_s, 4)}


class DisplayLayout:
    """Where a layer image goes on the display: rendered at ``k`` display pixels per output pixel
    (``rig.screen_px_per_output_px``) with a margin, centred; the rest shows the background."""

    def __init__(self, output: OutputFormat, rig, display_size: tuple[int, int], margin_output_px: int):
        self.output = output
        self.render_output = OutputFormat(width_px=max(1, round(output.width_px * rig.screen_px_per_output_px)),
                                          height_px=max(1, round(output.height_px * rig.screen_px_per_output_px)),
                                          sigma_px=output.sigma_px, ldot=output.ldot)
        self.k = self.render_output.width_px / output.width_px
        self.margin = min(1.0, 2.0 * margin_output_px / output.width_px)
        pad_x = math.floor(self.margin * self.render_output.width_px / 2.0 + 0.5)
        pad_y = math.floor(self.margin * self.render_output.height_px / 2.0 + 0.5)
        self.render_size = (self.render_output.width_px + 2 * pad_x, self.render_output.height_px + 2 * pad_y)
        self.display_size = display_size
        dw, dh = display_size
        if self.render_size[0] > dw or self.render_size[1] > dh:
            raise InfeasibleError(
                f"a layer of {self.render_size[0]}x{self.render_size[1]} display px (output {output.width_px}x"
                f"{output.height_px} at {self.k:.3g} display px per output px, with a margin for the blur) does not "
                f"fit the {dw}x{dh} display", remedy="lower rig.screen_px_per_output_px or the output size")
        self.offset = ((dw - self.render_size[0]) // 2, (dh - self.render_size[1]) // 2)

    def display_from_output(self) -> np.ndarray:
        """x_d = k (x_o + 0.5 - W/2) + W_r/2 - 0.5 + offset (both images centred on the axis)."""
        k = self.k
        tx = k * (0.5 - self.output.width_px / 2.0) + self.render_size[0] / 2.0 - 0.5 + self.offset[0]
        ty = k * (0.5 - self.output.height_px / 2.0) + self.render_size[1] / 2.0 - 0.5 + self.offset[1]
        return np.array([[k, 0.0, tx], [0.0, k, ty], [0.0, 0.0, 1.0]])

    def canvas(self, image: np.ndarray, background_linear) -> np.ndarray:
        """The full display frame: the layer image centred on the background colour."""
        dw, dh = self.display_size
        fill = linear_to_srgb8(np.asarray(background_linear, np.float32))
        frame = np.empty((dh, dw, 3), np.uint8)
        frame[:] = fill
        x, y = self.offset
        frame[y:y + image.shape[0], x:x + image.shape[1]] = image
        return frame

    def plain(self, background_linear) -> np.ndarray:
        dw, dh = self.display_size
        frame = np.empty((dh, dw, 3), np.uint8)
        frame[:] = linear_to_srgb8(np.asarray(background_linear, np.float32))
        return frame


class ShotSession:
    """Runs one shot on a station. ``run()`` blocks; call it in a worker thread."""

    def __init__(self, station, request: ShotRequest, *, on_event=None, cancel: threading.Event | None = None,
                 gl_context=None):
        self.station = station
        self.request = request
        self.on_event = on_event or (lambda event: None)
        self.cancel = cancel or threading.Event()
        self._gl_context = gl_context
        self.timings: list[StepTiming] = []
        self.plan: LayerPlan | None = None
        self._photo_number = 0
        self._photo_count = 0
        self._started_device = 0.0
        self._started_wall = 0.0
        self.scene_gain = 1.0
        self.highlight_layers: list[dict] = []
        self._bracket_shutter_s = None

    # -- the state machine ------------------------------------------------------------------
    def run(self) -> ShotFinished:
        if not self.station.lock.acquire(blocking=False):
            raise StationBusyError("a shot is already running on this station")
        worker = None
        try:
            self._started_device = self.station.clock.now()
            self._started_wall = time.perf_counter()
            ctx, owns_ctx = self._context()
            try:
                scene, plan = self._plan(ctx)
                worker = _CompositorWorker(self, plan)
                result = self._shoot(ctx, scene, plan, worker)
            finally:
                if owns_ctx:
                    ctx.release()
            self.on_event(result)
            return result
        except BaseException as error:
            if worker is not None:
                worker.abandon()
            self.station.make_safe(error)
            cancelled = isinstance(error, CancelledError)
            if isinstance(error, BokehBoothError):
                visitor, operator = error.visitor_message, str(error)
            else:
                log.exception("unexpected error during a shot")
                visitor = BokehBoothError.visitor_message
                operator = f"unexpected {type(error).__name__}: {error}"
            self.on_event(ShotFailed(visitor_message=visitor, operator_message=operator, cancelled=cancelled, error=error))
            raise
        finally:
            self.station.lock.release()

    def _context(self):
        if self._gl_context is not None:
            return self._gl_context, False
        from app.render.gl import create_headless_context

        return create_headless_context(), True

    def _plan(self, ctx):
        from app.render.scene import Scene, load_scene
        from app.shoot.fidelity import plan_for_shot

        self._enter("planning", 0)
        if self.station.calibration.source.startswith("nominal"):
            from app.errors import CalibrationError

            raise CalibrationError("this station is not calibrated", remedy="run `python -m app calibrate`")
        request = self.request
        scene = request.scene if isinstance(request.scene, Scene) else load_scene(request.scene)
        lens = request.lens
        if lens is None:
            raise InvalidParameterError("the shot request needs a lens (a look at a focus)")
        plan = plan_for_shot(ctx, scene, lens, request, self.station.rig, request.fidelity)
        if not plan.feasible:
            raise InfeasibleError("this look cannot be made on this rig: " + "; ".join(plan.infeasible_reasons()))
        self.plan = plan
        self._photo_count = sum(not layer.digital for layer in plan.layers) * (4 if request.clean_plates else 2)
        from app.shoot.highlights import base_shutter_s

        # Highlight brackets replace the dimmed scene (app.shoot.highlights); they need the shot's
        # exposure time, to lengthen it.
        self._bracket_shutter_s = base_shutter_s(self.station.camera) if request.fidelity.highlight_brackets else None
        if request.fidelity.highlight_brackets and self._bracket_shutter_s is None:
            log.warning("highlight brackets off: the camera's exposure time is not known; the scene is dimmed instead")
        self.scene_gain = 1.0 if self._bracket_shutter_s is not None else self._scene_gain(ctx, scene, lens, request)
        return scene, plan

    @staticmethod
    def _scene_gain(ctx, scene, lens, request) -> float:
        """How much dimmer than the scene the layers are shown so its highlights fit under the
        display's white (the display clips at 1, and a clipped highlight loses its bokeh's energy)."""
        from app.render.layers import LayerRenderer

        with LayerRenderer(ctx, scene, request.output, lens) as renderer:
            pinhole, _ = renderer.render_pinhole(depth=False)
        brightest = float(np.percentile(pinhole.max(axis=2), 99.99))
        return float(np.clip(1.0 / max(brightest, 1e-6), 1.0 / request.max_headroom, 1.0))

    def _shoot(self, ctx, scene, plan: LayerPlan, worker: "_CompositorWorker") -> ShotFinished:
        from app.render.layers import LayerRenderer

        request, station = self.request, self.station
        backgrounds = request.background_colours()
        layout = DisplayLayout(request.output, plan.rig, station.display.size,
                               margin_output_px(max(abs(layer.coc_px) for layer in plan.layers)))
        focus_map = station.calibration.focus_map
        targets = [focus_map.steps_for_focus_mm(layer.focus.focus_mm) for layer in plan.layers]
        if targets != sorted(targets):
            raise InvalidParameterError(f"layer focus positions are not monotonic front to back: {targets}")
        worker.start(layout)
        self._timed(None, "homing", lambda: station.prepare(cancel=self.cancel), phase="homing")
        # Take up the backlash once: come to the first position from below.
        first = max(0, targets[0] - focus_map.approach_margin_steps)
        if station.focus.position > first:
            self._timed(None, "approach", lambda: station.focus.move_and_wait(first, cancel=self.cancel), phase="focusing")

        renderer = LayerRenderer(ctx, scene, layout.render_output, plan.lens)
        from app.shoot.fidelity import digital_renderer as make_digital_renderer

        digital_renderer = make_digital_renderer(ctx, scene, request.output, plan.lens) \
            if any(layer.digital for layer in plan.layers) else None
        dither = 1.0 if request.fidelity.dither else 0.0
        try:
            for number, (layer, steps) in enumerate(zip(plan.layers, targets), start=1):
                self._layer_number = number
                if layer.digital:
                    # Under a pixel of blur: the renderer's own layer is what the lens would make.
                    from app.shoot.fidelity import digital_layer

                    colour, alpha = self._timed(layer.index, "render digital", lambda: digital_layer(
                        digital_renderer, plan, layer), phase="rendering")
                    worker.put(layer, "digital", (colour, alpha))
                    continue
                brackets = self._brackets(renderer, plan, layer, layout, backgrounds)
                images = brackets.base if brackets is not None else self._timed(
                    layer.index, "render", lambda: renderer.render_layer(
                        plan, layer, backgrounds, margin=layout.margin, gain=self.scene_gain, dither=dither),
                    phase="rendering")
                self._timed(layer.index, "focus", lambda: station.focus.move_and_wait(steps, cancel=self.cancel),
                            phase="focusing")
                # Plates first: their low-pass is then done while the shots are taken, and only the
                # last shot's work is left after the last capture.
                frames = [("plate_1", layout.plain(backgrounds[0])), ("plate_2", layout.plain(backgrounds[1]))] \
                    if request.clean_plates else []
                frames += [("shot_1", layout.canvas(images[0], backgrounds[0])),
                           ("shot_2", layout.canvas(images[1], backgrounds[1]))]
                support = self._support(images, layer, layout, backgrounds)
                highlight = None
                if brackets is not None and brackets.highlight is not None:
                    black = (0.0, 0.0, 0.0)    # no excess around the layer
                    frames += [("highlight_1", layout.canvas(brackets.highlight[0], black)),
                               ("highlight_2", layout.canvas(brackets.highlight[1], black))]
                    highlight = (brackets.weight, brackets.exposure)
                    self._photo_count += 2
                for role, frame in frames:
                    self._timed(layer.index, f"show {role}", lambda: station.display.show(frame), phase="showing")
                    self._photo_number += 1
                    if role.startswith("highlight"):
                        from app.shoot.highlights import capture_with_exposure

                        photo, used = self._timed(layer.index, f"capture {role}", lambda: capture_with_exposure(
                            station.camera, self._bracket_shutter_s, brackets.exposure), phase="capturing")
                        highlight = (brackets.excess_scale / used, used)
                    else:
                        photo = self._timed(layer.index, f"capture {role}", lambda: station.camera.capture(),
                                            phase="capturing")
                    worker.put(layer, role, photo.pixels, (highlight, support))
                    worker.raise_if_failed()
        finally:
            renderer.release()
            if digital_renderer is not None:
                digital_renderer.release()
        self._enter("compositing", len(plan.layers))
        wall = time.perf_counter()
        worker.finish()
        self.composite_after_last_capture_s = time.perf_counter() - wall
        self.timings.append(StepTiming(None, "composite after last capture", 0.0, self.composite_after_last_capture_s))
        linear = np.clip(worker.compositor.linear_image(), 0.0, None)
        image = linear_to_srgb8(linear)
        record = self._record(plan, layout)
        return ShotFinished(image=image, linear=linear.astype(np.float32), record=record)

    def _support(self, images, layer, layout, backgrounds):
        """Where the layer can have content in the output frame (None where that is off)."""
        if not self.request.fidelity.layer_support:
            return None
        from app.shoot.fidelity import layer_support_mask

        pad = ((layout.render_size[0] - layout.render_output.width_px) // 2,
               (layout.render_size[1] - layout.render_output.height_px) // 2)
        fills = [linear_to_srgb8(np.asarray(b, np.float32)) for b in backgrounds]
        return layer_support_mask(images, fills, display_px_per_output_px=layout.k, pad_px=pad,
                                  output_size=(self.request.output.width_px, self.request.output.height_px),
                                  blur_px=abs(layer.screen_blur_mm) / self.plan.rig.screen_pitch_mm / layout.k)

    def _brackets(self, renderer, plan, layer, layout, backgrounds):
        """The layer's frames with highlight brackets (None where brackets are off)."""
        if self._bracket_shutter_s is None:
            return None
        from app.shoot.highlights import bracket_frames

        over = self._timed(layer.index, "render", lambda: renderer.render_layer(
            plan, layer, backgrounds, margin=layout.margin, encode=False), phase="rendering")
        blur_display_px = abs(layer.screen_blur_mm) / plan.rig.screen_pitch_mm
        brackets = bracket_frames(*over, blur_radius_px=blur_display_px,
                                  max_exposure=self.request.fidelity.max_highlight_exposure,
                                  dither=self.request.fidelity.dither)
        if brackets.highlight is not None:
            self.highlight_layers.append({"layer": layer.index, "excess_scale": round(brackets.excess_scale, 4),
                                          "exposure": round(brackets.exposure, 4)})
        return brackets

    # -- bookkeeping --------------------------------------------------------------------
    _layer_number = 0

    def _check_cancel(self):
        if self.cancel.is_set():
            raise CancelledError("the shot was cancelled")

    def _enter(self, phase: str, layer_number: int, message: str = ""):
        self._check_cancel()
        plan = self.plan
        count = len(plan.layers) if plan else 0
        elapsed = self.station.clock.now() - self._started_device
        self.on_event(ShotProgress(phase=phase, layer_number=layer_number, layer_count=count,
                                   photo_number=self._photo_number, photo_count=self._photo_count,
                                   elapsed_s=elapsed, remaining_s=self._remaining_s(), message=message))

    def _timed(self, layer, step: str, action, *, phase: str):
        self._enter(phase, self._layer_number, step)
        device0, wall0 = self.station.clock.now(), time.perf_counter()
        result = action()
        self.timings.append(StepTiming(layer, step, self.station.clock.now() - device0, time.perf_counter() - wall0))
        return result

    def _remaining_s(self) -> float:
        """Photos left × the time a photo has taken so far (show + capture), plus layers left × a
        layer's overhead so far (render + focus); the defaults before there is any."""
        if not self.plan:
            return 0.0
        photos_done, layers_done = self._photo_number, max(0, self._layer_number - 1)
        # A step takes the longer of its device time and its host time: on real hardware the two
        # agree; on the instant virtual clock the device time is the modelled one and rendering
        # is host time only.
        photo_time = sum(max(t.device_s, t.wall_s) for t in self.timings if t.step.startswith(("show", "capture")))
        layer_time = sum(max(t.device_s, t.wall_s) for t in self.timings if t.step in ("focus", "render"))
        photo_s = photo_time / photos_done if photos_done else DEFAULT_PHOTO_S
        layer_s = layer_time / layers_done if layers_done else DEFAULT_LAYER_OVERHEAD_S
        return (self._photo_count - photos_done) * photo_s + (len(self.plan.layers) - layers_done) * layer_s

    def _record(self, plan: LayerPlan, layout: DisplayLayout) -> dict:
        station = self.station
        device_total = station.clock.now() - self._started_device
        wall_total = time.perf_counter() - self._started_wall
        return {
            "software": {"name": "bokeh-booth", "version": app.__version__},
            "scene": getattr(self.request.scene, "name", str(self.request.scene)),
            "lens": plan.lens.to_dict(), "output": plan.output.to_dict(),
            "plan": plan.to_json(),
            "backgrounds": list(self.request.backgrounds), "clean_plates": self.request.clean_plates,
            "scene_gain": self.scene_gain,
            "fidelity": dataclasses.asdict(self.request.fidelity),
            "highlight_layers": self.highlight_layers,
            "digital_layers": [layer.index for layer in plan.layers if layer.digital],
            "station": station.describe(),
            "calibration_id": station.calibration.calibration_id,
            "display_layout": {"render_size": list(layout.render_size), "offset": list(layout.offset),
                               "display_px_per_output_px": layout.k, "margin": layout.margin},
            "timings": [t.to_json() for t in self.timings],
            "device_time_s": round(device_total, 3), "wall_time_s": round(wall_total, 3),
            "photos": self._photo_number,
        }


DEFAULT_PHOTO_S = 1.3
DEFAULT_LAYER_OVERHEAD_S = 0.8


class _CompositorWorker:
    """The compositor's thread: registered, matted and blended photo by photo, partials emitted."""

    _DONE = object()

    def __init__(self, session: ShotSession, plan: LayerPlan):
        self.session = session
        self.plan = plan
        self.queue: queue.Queue = queue.Queue(maxsize=4)   # bounds memory: photos are consumed as they arrive
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None
        self.compositor: ShotCompositor | None = None
        self._layers_done = 0

    def start(self, layout: DisplayLayout):
        station = self.session.station
        request = self.session.request
        camera_size = station.camera_size()
        self.compositor = ShotCompositor(
            output_size=(request.output.width_px, request.output.height_px),
            output_from_display=np.linalg.inv(layout.display_from_output()), calibration=station.calibration,
            backgrounds=request.background_colours(), use_plates=request.clean_plates, camera_size=camera_size,
            scene_gain=self.session.scene_gain)
        _check_camera_sees_picture(self.compositor, request.output)
        self.thread = threading.Thread(target=self._run, name="compositor", daemon=True)
        self.thread.start()

    def put(self, layer, role: str, pixels, highlight=None):
        while True:
            self.raise_if_failed()
            try:
                self.queue.put((layer, role, pixels, highlight), timeout=0.5)
                return
            except queue.Full:
                continue

    def raise_if_failed(self):
        if self.error is not None:
            raise self.error

    def finish(self):
        self.queue.put(self._DONE)
        self.thread.join()
        self.raise_if_failed()

    def abandon(self):
        if self.thread is not None and self.thread.is_alive():
            try:
                while True:
                    self.queue.get_nowait()
            except queue.Empty:
                pass
            self.queue.put(self._DONE)
            self.thread.join(timeout=30)

    def _run(self):
        layers_dir = self.session.request.layers_dir
        try:
            while True:
                item = self.queue.get()
                if item is self._DONE:
                    return
                layer, role, pixels, extra = item
                if role == "digital":
                    done = self.compositor.add_layer(*pixels)
                else:
                    if layers_dir is not None:
                        write_image(Path(layers_dir) / f"layer{layer.index:+d}-{role}.png", pixels)
                    highlight, support = extra or (None, None)
                    done = self.compositor.add_photo(layer.index, role, pixels, layer.focus.scale, highlight=highlight,
                                                     support=support)
                if done is None:
                    continue
                self._layers_done += 1
                image = linear_to_srgb8(self.compositor.linear_image())
                if layers_dir is not None:
                    write_image(Path(layers_dir) / f"layer{layer.index:+d}-alpha.png",
                               np.round(done[1] * 65535).astype(np.uint16))
                    write_image(Path(layers_dir) / f"partial-{self._layers_done:02d}.png", image)
                self.session.on_event(PartialResult(layers_done=self._layers_done, layer_count=len(self.plan.layers),
                                                    image=image))
        except BaseException as error:   # handed to the capture thread, which fails the shot with it
            self.error = error


def _check_camera_sees_picture(compositor: ShotCompositor, output: OutputFormat) -> None:
    """Every output pixel must be on the camera's sensor at every focus of the shot."""
    for scale in (0.95, 1.0, 1.05):
        camera_from_output = np.linalg.inv(compositor.output_from_camera(scale))
        corners = np.array([[0, 0, 1], [output.width_px - 1, 0, 1], [0, output.height_px - 1, 1],
                            [output.width_px - 1, output.height_px - 1, 1]], np.float64).T
        mapped = camera_from_output @ corners
        xs, ys = mapped[0] / mapped[2], mapped[1] / mapped[2]
        if xs.min() < 0 or ys.min() < 0 or xs.max() > compositor.camera_width - 1 or ys.max() > compositor.camera_height - 1:
            raise InfeasibleError(
                "the camera does not see the whole picture on the display",
                remedy="move the camera back from the screen, or lower rig.screen_px_per_output_px")


def estimate_shot_s(plan: LayerPlan, *, clean_plates: bool = True) -> float:
    """A first estimate of a shot's duration before it starts (the UI shows it)."""
    photos = sum(not layer.digital for layer in plan.layers) * (4 if clean_plates else 2)
    return photos * DEFAULT_PHOTO_S + len(plan.layers) * DEFAULT_LAYER_OVERHEAD_S


__all__ = ["ShotRequest", "ShotSession", "BACKGROUNDS", "estimate_shot_s"]
