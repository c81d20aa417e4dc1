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
from app.compose import kernels
from app.compose.brackets import HighlightMerge
from app.compose.shot_compositor import ShotCompositor
from app.hardware.camera.base import PendingFrame
from app.errors import BokehBoothError, CancelledError, InfeasibleError, InvalidParameterError, StationBusyError
from app.optics.lens import OutputFormat, VirtualLens
from app.io.images import write_image
from app.optics.plan import LayerPlan, margin_output_px
from app.shoot.digital_thread import DigitalLayerThread, MadeLater
from app.shoot.plates import plain_frame
from app.shoot.events import PartialResult, ShotFailed, ShotFinished, ShotProgress
from app.shoot.fidelity import FidelityOptions
from app.shoot.performance import PerformanceOptions, apply_allocator_policy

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
    reuse_plates: bool = True                 # the station's stored plates (app.shoot.plates) where they are fresh
    check_plates_in_layer: bool = True        # stored plates checked on the first layer's empty area (no check photo)
    overlap_devices: bool = True              # motor and display work while the last photo downloads
    near_m: float | None = None              # None: from the scene
    far_m: float | None = None
    layers_dir: Path | None = None           # write every photo, alpha map and partial result
    antimoire: bool = True
    max_headroom: float = 8.0                # at most this much dimmer than the scene, to fit the display's white
    fidelity: FidelityOptions = field(default_factory=FidelityOptions)   # issue 12's measures (app.shoot.fidelity)
    performance: PerformanceOptions = field(default_factory=PerformanceOptions)   # memory and time (issue 13)

    @property
    def joins_surfaces(self) -> bool:
        """Whether this shot adds the slices of surfaces its seams cut (:meth:`FidelityOptions.joins_surfaces`)."""
        return self.fidelity.joins_surfaces(self.output)

    def background_colours(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        try:
            return BACKGROUNDS[self.backgrounds[0]], BACKGROUNDS[self.backgrounds[1]]
        except KeyError as e:
            raise InvalidParameterError(
                f"unknown background {e.args[0]!r}; choose from {', '.join(BACKGROUNDS)}") from None


@dataclass
class _LayerFrames:
    """A photographed layer's host work, ready for its photos: its frames (role, display frame) in
    order, its stored-plate check area, highlight merges and exposures, support and gain."""

    frames: list = field(default_factory=list)
    support: np.ndarray | None = None
    empty: np.ndarray | None = None          # stored plates checked on this layer's empty area (its first shot)
    highlight: tuple | None = None
    exposures: dict = field(default_factory=dict)
    gain: float = 1.0
    stored_plates: bool = False              # the stored plates serve it (handed over at its first photo)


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
        frame = plain_frame(self.display_size, background_linear)
        x, y = self.offset
        frame[y:y + image.shape[0], x:x + image.shape[1]] = image
        return frame

    def plain(self, background_linear) -> np.ndarray:
        return plain_frame(self.display_size, background_linear)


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
        # Layers with highlight frames: a photo more per frame (sequential where T is not 1), each at its T.
        self._bracket_exposures: dict[int, tuple[float, ...]] = {}   # layer number: its highlight photos' T
        self.layer_gains: list[dict] = []
        # Stored plates: whether the first photographed layer takes a check photo (None: not yet known,
        # assumed not: its empty area serves, app.shoot.plates.empty_area_for_check).
        self._check_photo: bool | None = None
        # Before a layer is rendered: the layers expected to take highlight frames (time estimate only).
        self._expected_brackets: set[int] = set()
        self._rendered_layers: set[int] = set()   # photographed layers rendered, digital ones composited
        self._render_s: dict[int, float] = {}     # photographed layer number: its host time (render, frames)
        # The pin-hole colour and depth at the output's size (planning), kept for the digital layers'
        # interiors (FidelityOptions.digital_pinhole_interior) until the last of them is made.
        self._picture: tuple[np.ndarray, np.ndarray] | None = None
        # The scene-only work of this look (app.shoot.looks): the station's from a shot before
        # (``look_reused``), or this shot's, handed to the station once whole.
        self._look = None
        self.look_reused = False
        # Virtual rig in real time: host time, modelled time, photos and steps at the first photo.
        self._host_anchor: tuple[float, float, int, int] | None = None
        self.plates_info: dict = {}
        self._timer = None
        self._photo_steps = None
        self._photos_taken = 0
        self._last_photo: PendingFrame | None = None
        self._moved_to_layer = 0
        # PerformanceOptions.digital_on_own_thread: the digital layers made beside the photos.
        self._digital_thread = None

    # -- the state machine ------------------------------------------------------------------
    def run(self) -> ShotFinished:
        if not self.station.lock.acquire(blocking=False):
            raise StationBusyError("a shot is already running on this station")
        worker = None
        try:
            self._started_device = self.station.clock.now()
            self._started_wall = time.perf_counter()
            apply_allocator_policy(self.request.performance)
            kernels.set_parallel(self.request.performance.parallel_kernels)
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
        lens = request.lens
        if lens is None:
            raise InvalidParameterError("the shot request needs a lens (a look at a focus)")
        fidelity = request.fidelity
        look, key = self._kept_look()
        pinhole = depth = None
        if look is not None:
            # The same scene and look as a shot before: its plan and what the pin-hole image said.
            scene, plan = look.scene, look.plan
        else:
            scene = request.scene if isinstance(request.scene, Scene) else load_scene(request.scene)
            if (fidelity.highlight_brackets or (fidelity.digital_in_focus and fidelity.digital_pinhole_interior)
                    or (fidelity.content_coc and fidelity.scene_seams)):
                # One pin-hole render at the output's size for the plan (its depth map, its light for
                # content COCs), for the brackets the time estimate expects and the scene gain (its
                # light), and for the digital layers' interiors.
                from app.render.layers import scene_pinhole

                pinhole, depth = scene_pinhole(scene, lens, request.output, ctx=ctx)
            plan = plan_for_shot(ctx, scene, lens, request, self.station.rig, request.fidelity, depth_mm=depth,
                                 pinhole=pinhole)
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
        if look is None:
            from app.shoot.looks import PreparedLook

            expected = (self._expect_brackets(pinhole, depth, plan)
                        if fidelity.highlight_brackets and pinhole is not None and depth is not None else None)
            look = PreparedLook(key, scene, plan, expected_brackets=None if expected is None else frozenset(expected))
            if fidelity.digital_pinhole_interior and pinhole is not None and any(layer.digital for layer in plan.layers):
                self._picture = (pinhole, depth)
        if self._bracket_shutter_s is not None:
            self.scene_gain = 1.0
        else:
            if look.brightest is None:
                look.brightest = self._scene_brightest(ctx, scene, request, pinhole=pinhole)
            self.scene_gain = float(np.clip(1.0 / max(look.brightest, 1e-6), 1.0 / request.max_headroom, 1.0))
        if self._bracket_shutter_s is not None and look.shot_brackets is not None:
            # The look's last shot took these (its renders are this shot's, bit for bit).
            self._expected_brackets = {number for number, exposures in look.shot_brackets.items() if exposures}
        elif self._bracket_shutter_s is not None and look.expected_brackets is not None:
            self._expected_brackets = set(look.expected_brackets)
        if look.render_s:
            self._timer_for().layer_render_s = dict(look.render_s)
        self._look = look if key is not None else None
        self._keep_look_if_whole()
        return scene, plan

    def _layout(self, plan: LayerPlan) -> DisplayLayout:
        return DisplayLayout(self.request.output, plan.rig, self.station.display.size,
                             margin_output_px(max(abs(layer.centre_coc) for layer in plan.layers)))

    def prepare_look(self) -> bool:
        """Make this request's look's scene-only work now (:mod:`app.shoot.looks`: the plan, the
        seam-fill masks, the digital layers), using no device, and hand it to the station: the
        shot of the same request that follows reuses it. The kiosk calls this while the visitor
        looks at the focus preview, so a look of their own (their focus) costs its shot nothing
        of it. False where looks are not kept or the station holds this one already. Not while a
        shot runs on the station: the two would make the same work twice (the kiosk waits for
        it before a shot starts); ``cancel`` stops it between layers."""
        if not self.request.performance.keep_look or getattr(self.station, "looks", None) is None:
            return False
        ctx, owns_ctx = self._context()
        try:
            scene, plan = self._plan(ctx)
            look = self._look
            layout = self._layout(plan)
            fidelity = self.request.fidelity
            masks_wanted = fidelity.seam_fill or self.request.joins_surfaces
            missing_masks = masks_wanted and _masks_missing(look, plan, layout)
            if self.look_reused and not missing_masks:
                return False
            from app.render.layers import LayerRenderer
            from app.shoot.fidelity import SeamFill

            if missing_masks:
                with LayerRenderer(ctx, scene, layout.render_output, plan.lens) as renderer:
                    fill = SeamFill(renderer, plan, layout.margin)
                    for layer in plan.layers:
                        self._check_cancel()
                        if not layer.digital:
                            self._fill_mask(fill, layer, layout)
                    fill.release()
            to_make = [layer for layer in plan.layers if layer.digital and layer.index not in look.digital]
            if to_make:
                renderer = self._digital_renderer(ctx, scene, plan)
                try:
                    fill = SeamFill(renderer, plan) if masks_wanted else None
                    for layer in to_make:
                        self._check_cancel()
                        look.keep_digital(layer, *self._digital_layer(renderer, fill, plan, layer))
                finally:
                    renderer.release()
            self._picture = None
            self._keep_look_if_whole()
            return True
        finally:
            if owns_ctx:
                ctx.release()

    def _digital_renderer(self, ctx, scene, plan: LayerPlan):
        """The renderer of this shot's digital layers (:func:`app.shoot.fidelity.digital_renderer`)."""
        from app.shoot.fidelity import digital_renderer

        return digital_renderer(ctx, scene, self.request.output, plan.lens,
                                bands=self.request.performance.digital_render_bands,
                                output_texture_filter=self.request.fidelity.digital_texture_filter,
                                jittered=self.request.fidelity.digital_views > 1)

    def _digital_layer(self, renderer, fill, plan: LayerPlan, layer) -> tuple[np.ndarray, np.ndarray]:
        """A digital layer's colour and coverage (:func:`app.shoot.fidelity.digital_layer`), with the
        request's interiors and join, and the pin-hole picture planning kept for it."""
        from app.shoot.fidelity import digital_layer

        fidelity = self.request.fidelity
        last = layer is [other for other in plan.layers if other.digital][-1]
        return digital_layer(renderer, plan, layer, fill=fill, hide_interiors=fidelity.hide_interiors,
                             fill_punch=self.request.joins_surfaces, picture=self._picture,
                             views=fidelity.digital_views, last_fill=last)

    def _kept_look(self):
        """The station's kept work for this shot's scene and look (:mod:`app.shoot.looks`), or None,
        and the look's key (None where looks are not kept)."""
        looks = getattr(self.station, "looks", None)
        if looks is None or not self.request.performance.keep_look:
            return None, None
        from app.shoot.looks import look_key

        key = look_key(self.request, self.station)
        look = looks.get(key)
        self.look_reused = look is not None
        if look is None:
            # Another look's work is let go now, not when this one's is whole: the two are never
            # held at once, so a shot's peak memory is what it is with nothing kept.
            looks.clear()
        return look, key

    def _keep_look_if_whole(self) -> None:
        """Hand the look to the station once every digital layer is made (a failed shot keeps none)."""
        look = self._look
        if look is not None and look.complete():
            self.station.looks.put(look)

    def _expect_brackets(self, pinhole: np.ndarray, depth: np.ndarray, plan: LayerPlan) -> set[int]:
        """The layer numbers (from 1) that will likely take highlight frames, for the time estimate
        until each is rendered (:func:`app.shoot.highlights.layers_expected_to_bracket`), from the
        scene's pin-hole image and depth at the output's size."""
        from app.shoot.highlights import layers_expected_to_bracket

        expected = layers_expected_to_bracket(pinhole, depth, [(layer.front_mm, layer.transitive_end_mm)
                                                               for layer in plan.layers],
                                              min_excess=self.request.fidelity.highlight_gain_max_excess)
        return {number for number, (layer, bright) in enumerate(zip(plan.layers, expected), start=1)
                if bright and not layer.digital}

    @staticmethod
    def _scene_brightest(ctx, scene, request, *, pinhole: np.ndarray | None = None) -> float:
        """The scene's brightest light (the 99.99th percentile of the pin-hole image's peak channel,
        at the output's size; ``pinhole``, where planning rendered it): the layers are shown that
        much dimmer, up to the request's ``max_headroom``, so its highlights fit under the
        display's white (the display clips at 1, and a clipped highlight loses its bokeh's energy)."""
        if pinhole is None:
            from app.render.layers import LayerRenderer

            with LayerRenderer(ctx, scene, request.output, request.lens) as renderer:
                pinhole, _ = renderer.render_pinhole(depth=False)
        return float(np.percentile(pinhole.max(axis=2), 99.99))

    def _shoot(self, ctx, scene, plan: LayerPlan, worker: "_CompositorWorker") -> ShotFinished:
        from app.render.layers import LayerRenderer

        request, station = self.request, self.station
        backgrounds = request.background_colours()
        layout = self._layout(plan)
        focus_map = station.calibration.focus_map
        targets = [focus_map.steps_for_focus_mm(layer.focus.focus_mm) for layer in plan.layers]
        if targets != sorted(targets):
            raise InvalidParameterError(f"layer focus positions are not monotonic front to back: {targets}")
        worker.start(layout)
        grid = self._choose_plates(backgrounds)      # while still planning: the progress says which plates
        self._schedule(targets, station.focus.position, self._photos_per_layer(grid is not None))
        self._timed(None, "homing", lambda: station.prepare(cancel=self.cancel), phase="homing")
        # Take up the backlash once: come to the first position from below.
        first = max(0, targets[0] - focus_map.approach_margin_steps)
        if station.focus.position > first:
            self._timed(None, "approach", lambda: station.focus.move_and_wait(first, cancel=self.cancel), phase="focusing")

        start_steps = station.focus.position
        self._schedule(targets, start_steps, self._photos_per_layer(grid is not None))
        from app.shoot.fidelity import display_texture_filter

        least_blur_px = min((abs(layer.coc_px) for layer in plan.layers if not layer.digital), default=0.0)
        renderer = LayerRenderer(ctx, scene, layout.render_output, plan.lens,
                                 half_float_light=request.performance.half_float_display,
                                 **display_texture_filter(request.fidelity, layout.k, least_blur_px))
        lean = request.performance
        kept_digital = self._look.digital if self._look is not None else {}
        digital_to_make = [layer for layer in plan.layers if layer.digital and layer.index not in kept_digital]
        dither = 1.0 if request.fidelity.dither else 0.0
        from app.shoot.fidelity import SeamFill

        # Where surfaces are joined the fill's masks punch the front slice out of the back layer instead.
        join = request.joins_surfaces
        masks_wanted = request.fidelity.seam_fill or join
        if digital_to_make and lean.digital_on_own_thread:
            # Beside the photos, on a GL context of its own (app.shoot.digital_thread).
            self._digital_thread = DigitalLayerThread(
                digital_to_make, make_renderer=lambda own_ctx: self._digital_renderer(own_ctx, scene, plan),
                make_fill=lambda own: SeamFill(own, plan) if masks_wanted else None,
                make_layer=lambda own, own_fill, layer: self._digital_layer(own, own_fill, plan, layer),
                on_made=lambda layer, made: self._timer_for().saw_digital_render(made.wall_s)).start()
            digital_to_make = []
        digital_renderer = self._digital_renderer(ctx, scene, plan) if digital_to_make else None
        last_digital = max((n for n, layer in enumerate(plan.layers, start=1) if layer.digital), default=0)
        fill = SeamFill(renderer, plan, layout.margin) if masks_wanted else None
        digital_fill = SeamFill(digital_renderer, plan) if masks_wanted and digital_renderer else None
        self._layer_extras = lambda layer: dict(fill_mask=self._fill_mask(fill, layer, layout),
                                                hide_interiors=request.fidelity.hide_interiors, fill_punch=join)
        if join:
            worker.joins = self._surface_join_masks(ctx, scene, plan, layout)

        def make_digital(number: int, layer):
            """A digital layer's colour and coverage: kept with the look, or rendered now."""
            nonlocal digital_renderer, digital_fill
            if layer.index in kept_digital:
                # Made by a shot of the same look before (app.shoot.looks).
                made = self._timed(layer.index, "digital layer kept", lambda: kept_digital[layer.index],
                                   phase="rendering")
            elif self._digital_thread is not None and layer.index in self._digital_thread.made:
                # Being made on its own thread: the compositor holds its place until it comes.
                made = self._digital_thread.made[layer.index]
            else:
                made = self._timed(layer.index, "render digital", lambda: self._digital_layer(
                    digital_renderer, digital_fill, plan, layer), phase="rendering")
                self._timer_for().saw_digital_render(self.timings[-1].wall_s)
                if self._look is not None:
                    made = self._look.keep_digital(layer, *made)
                    self._keep_look_if_whole()
            self._rendered_layers.add(number)
            if number == last_digital and self._digital_thread is None:
                self._picture = None
                if lean.free_render_targets and digital_renderer is not None:
                    digital_renderer.release()
                    digital_renderer = None
                    if digital_fill is not None:
                        digital_fill.release()
            return made

        def make_frames(number: int, layer) -> _LayerFrames:
            """A photographed layer's host work before its first frame goes up: its render, and
            after it its highlight split, support and frames ("render frames"); the estimate
            counts it per layer to come."""
            if number == first_photographed:
                # What the first render would make for every layer after it too, made apart
                # so that each layer's render time is its own (the estimate learns from them).
                self._timed(layer.index, "render set-up", lambda: self._render_set_up(renderer, fill, layout),
                            phase="rendering")
            layer_started = time.perf_counter()
            brackets = self._brackets(renderer, plan, layer, layout, backgrounds)
            self._rendered_layers.add(number)
            images = brackets.base if brackets is not None else self._timed(
                layer.index, "render", lambda: self._render(
                    renderer, plan, layer, backgrounds, margin=layout.margin, gain=self.scene_gain, dither=dither,
                    **self._layer_extras(layer)),
                phase="rendering")
            render_s = self.timings[-1].wall_s
            check_s = 0.0       # the stored plates' check area: a shot's once, not the layer's
            made = _LayerFrames(support=self._support(images, layer, layout, backgrounds))
            if request.clean_plates and grid is None:
                # Plates first: their low-pass is then done while the shots are taken, and only
                # the last shot's work is left after the last capture.
                made.frames += [("plate_1", layout.plain(backgrounds[0])), ("plate_2", layout.plain(backgrounds[1]))]
            elif grid is not None and number == first_photographed:
                if request.check_plates_in_layer:
                    made.empty = self._timed(layer.index, "check area", lambda: self._empty_area(
                        images, layer, layout, backgrounds, worker.compositor, made.support), phase="rendering")
                    check_s = self.timings[-1].wall_s
                self._check_photo = made.empty is None
                if made.empty is None:
                    made.frames.append(("check", layout.plain(backgrounds[0])))
                self._photo_count = sum(self._photos_per_layer(True))
                self._schedule(targets, start_steps, self._photos_per_layer(True))
            elif grid is not None:
                made.stored_plates = True      # handed to the compositor when the layer's photos start
            made.frames += [("shot_1", layout.canvas(images[0], backgrounds[0])),
                            ("shot_2", layout.canvas(images[1], backgrounds[1]))]
            made.gain = brackets.gain if brackets is not None else 1.0
            if made.gain != 1.0:
                self.layer_gains.append({"layer": layer.index, "gain": round(made.gain, 5)})
            if brackets is not None and brackets.highlight is not None:
                black = (0.0, 0.0, 0.0)    # no excess around the layer
                wanted = brackets.photos()
                made.frames += [(photo.role, layout.canvas(photo.frame, black)) for photo in wanted]
                made.exposures = {photo.role: photo.exposure for photo in wanted}
                made.highlight = tuple(HighlightMerge(p.role, p.weight, p.exposure, p.serves, reach) for p, reach
                                       in zip(wanted, self._highlight_reaches(brackets, wanted, layer, layout)))
                # One photo more for this layer per highlight frame: the count and the time
                # estimate follow.
                self._bracket_exposures[number] = tuple(float(p.exposure) for p in wanted)
                self._photo_count = sum(self._photos_per_layer(grid is not None))
                self._schedule(targets, start_steps, self._photos_per_layer(grid is not None))
            elif number in self._expected_brackets:
                # Expected highlight frames that the render did not need: the estimate follows.
                self._schedule(targets, start_steps, self._photos_per_layer(grid is not None))
            layer_s = time.perf_counter() - layer_started - check_s
            self.timings.append(StepTiming(layer.index, "render frames", 0.0, max(0.0, layer_s - render_s)))
            self._timer_for().saw_render(layer_s)
            self._render_s[number] = layer_s
            return made

        def make(number: int):
            layer = plan.layers[number - 1]
            return make_digital(number, layer) if layer.digital else make_frames(number, layer)

        def make_ahead(number: int) -> None:
            """Before layer ``number``'s last photo: the host work of the layers up to the next
            photographed one, while the camera makes this layer's files and the display settles
            (the visitor waits for the longer of the two, not their sum)."""
            for following in range(number + 1, len(plan.layers) + 1):
                ahead[following] = make(following)
                if not plan.layers[following - 1].digital:
                    return

        first_photographed = self._first_photographed_layer()
        ahead: dict[int, object] = {}      # layer number: its host work, made during the previous layer's photos
        try:
            for number, (layer, steps) in enumerate(zip(plan.layers, targets), start=1):
                self._layer_number = number
                made = ahead.pop(number) if number in ahead else make(number)
                if layer.digital:
                    # Under a pixel of blur: the renderer's own layer is what the lens would make.
                    worker.put(layer, "digital", made, final=number == len(plan.layers))
                    continue
                frames, empty, highlight, exposures = made.frames, made.empty, made.highlight, made.exposures
                support, gain = made.support, made.gain
                if made.stored_plates:
                    worker.put(layer, "stored plates", (grid.plate_at(0, steps), grid.plate_at(1, steps), grid))
                # The first frame goes up while the motor turns (the display needs no focus).
                settled_at = self._show(layer, frames[0])
                self._timed(layer.index, "focus", lambda: station.focus.move_and_wait(steps, cancel=self.cancel),
                            phase="focusing")
                self._moved_to_layer = number
                index = 0
                while index < len(frames):
                    role, frame = frames[index]
                    if index > 0:
                        settled_at = self._show(layer, (role, frame))
                    if lean.render_ahead and index == len(frames) - 1 and number < len(plan.layers):
                        make_ahead(number)
                    self._photo_number += 1
                    if role.startswith("highlight") and exposures[role] != 1.0:
                        photo, used = self._timed(layer.index, f"capture {role}", lambda: self._capture_bracket(
                            settled_at, exposures[role]), phase="capturing")
                        # Merged at the exposure the camera used (a real one picks the nearest it offers).
                        highlight = tuple(dataclasses.replace(merge, weight=merge.weight * merge.exposure / used,
                                                              exposure=used) if merge.role == role else merge
                                          for merge in highlight)
                    else:
                        # A highlight frame at the shot's own exposure (a large bright area: T = 1)
                        # changes no setting: an ordinary, overlapped photo.
                        photo = self._timed(layer.index, f"capture {role}", lambda: self._capture(settled_at),
                                            phase="capturing")
                    self._photos_taken += 1
                    self._saw_photo(photo)
                    self._measure_host_excess()
                    if role == "check":
                        if self._check_plates(grid, photo.result().pixels, steps, worker.compositor, layer.focus.scale):
                            worker.put(layer, "stored plates", (grid.plate_at(0, steps), grid.plate_at(1, steps), grid))
                        else:
                            # The check photo is this layer's first plate: falling back costs no photo.
                            grid = None
                            role = "plate_1"
                            frames.insert(index + 1, ("plate_2", layout.plain(backgrounds[1])))
                            self._photo_count = sum(self._photos_per_layer(False))
                            self._schedule(targets, start_steps, self._photos_per_layer(False))
                    elif role == "shot_1" and empty is not None:
                        if self._check_plates(grid, photo.result().pixels, steps, worker.compositor, layer.focus.scale,
                                              empty=empty):
                            worker.put(layer, "stored plates", (grid.plate_at(0, steps), grid.plate_at(1, steps), grid))
                        else:
                            # This layer's plates are photographed after its shots (before its
                            # highlight frames, which the schedule costs last), and every later
                            # layer's with them.
                            grid = None
                            at = next((i for i, (r, _) in enumerate(frames) if r.startswith("highlight")), len(frames))
                            frames[at:at] = [("plate_1", layout.plain(backgrounds[0])),
                                             ("plate_2", layout.plain(backgrounds[1]))]
                            self._photo_count = sum(self._photos_per_layer(False))
                            self._schedule(targets, start_steps, self._photos_per_layer(False))
                    if role != "check":
                        worker.put(layer, role, photo, (highlight, support, gain),
                                   final=number == len(plan.layers) and index == len(frames) - 1)
                    worker.raise_if_failed()
                    index += 1
        except BaseException:
            if self._digital_thread is not None:
                self._digital_thread.stop()       # a failed or cancelled shot: no more of them
            raise
        finally:
            renderer.release()
            if digital_renderer is not None:
                digital_renderer.release()
        if self._look is not None:
            # For the estimate of the look's next shot: what its layers took and which took highlight frames.
            self._look.remember_shot(self._render_s, {number: self._bracket_exposures.get(number, ())
                                                       for number in self._render_s})
        # The last photo is usable only once it has downloaded.
        self._timed(None, "download", lambda: station.camera.wait_idle() if hasattr(station.camera, "wait_idle") else None,
                    phase="capturing")
        self._enter("compositing", len(plan.layers))
        wall = time.perf_counter()
        worker.finish()
        self.composite_after_last_capture_s = time.perf_counter() - wall
        self.timings.append(StepTiming(None, "composite after last capture", 0.0, self.composite_after_last_capture_s))
        self._digital_thread_made()
        linear, image = worker.compositor.picture()      # already made for the last partial result
        record = self._record(plan, layout)
        return ShotFinished(image=image, linear=linear, record=record)

    def _digital_thread_made(self) -> None:
        """After the compositor has blended every layer: the digital layers made on their own
        thread, timed (beside the photos: not a step of the photos' sequence) and kept with the look."""
        thread, self._digital_thread = self._digital_thread, None
        if thread is None:
            return
        thread.join()
        self._picture = None
        for layer in thread.layers:
            made = thread.made[layer.index]
            self.timings.append(StepTiming(layer.index, "render digital (own thread)", 0.0, made.wall_s or 0.0))
            if self._look is not None:
                self._look.keep_digital(layer, *made.result())
        self._keep_look_if_whole()

    def _render_set_up(self, renderer, fill, layout: DisplayLayout) -> None:
        """Before the first photographed layer's render: the renderer's targets and its pin-hole
        facing map (hidden interiors), the seam fill's maps where some layer's mask is not kept,
        the highlight pass's compiled code and the frames' dither pattern."""
        renderer.prepare(margin=layout.margin, hide_interiors=self.request.fidelity.hide_interiors)
        if self._bracket_shutter_s is not None:
            from app.shoot.highlights import dither_pattern, load_kernels

            load_kernels()
            if self.request.fidelity.dither:
                dither_pattern(layout.render_size[1], layout.render_size[0])     # made once a size, kept
        if fill is not None and _masks_missing(self._look, self.plan, layout):
            fill.prepare()

    def _fill_mask(self, fill, layer, layout: DisplayLayout):
        """A photographed layer's seam-fill mask at the display's resolution (None: no fill): the
        look's kept one, or made (:class:`app.shoot.fidelity.SeamFill`) and kept with the look."""
        if fill is None:
            return None
        look = self._look
        key = _fill_mask_key(layer, layout)
        if look is not None and key in look.fill_masks:
            return look.fill_masks[key]
        mask = fill.mask_for(layer)
        return look.keep_fill_mask(key, mask) if look is not None else mask

    # -- devices, overlapped where they allow it ------------------------------------------
    def _show(self, layer, role_frame) -> float | None:
        """Put a frame up; returns when it will have settled (station clock) where the display can
        say so without waiting, else None (``show`` waited)."""
        role, frame = role_frame
        display = self.station.display
        if self.request.overlap_devices and hasattr(display, "show_nowait"):
            return self._timed(layer.index, f"show {role}", lambda: display.show_nowait(frame), phase="showing")
        self._timed(layer.index, f"show {role}", lambda: display.show(frame), phase="showing")
        return None

    def _capture(self, settled_at: float | None):
        clock, camera = self.station.clock, self.station.camera
        if settled_at is not None:
            clock.wait_until(settled_at)
        if self.request.overlap_devices:
            # The exposure now; the file is made and decoded behind the host's next work (the
            # compositor's thread decodes it): :meth:`app.hardware.camera.base.Camera.capture_pending`.
            return camera.capture_pending()
        return PendingFrame.complete(camera.capture())

    # -- clean plates ---------------------------------------------------------------------
    def _choose_plates(self, backgrounds):
        """The stored plate grid if it may serve this shot (a check photo then confirms it), else
        None: the shot photographs its own, and the record and the progress say why."""
        from app.shoot.plates import STORE_FACTOR

        request = self.request
        if not request.clean_plates:
            self.plates_info = {"source": "none", "reason": "clean plates are turned off"}
            self._photo_count = sum(self._photos_per_layer(False))
            return None
        keeper = getattr(self.station, "plates", None)
        grid, reason = (None, "reusing stored clean plates is off for this shot") if not request.reuse_plates else (
            (None, "this station keeps no clean plates") if keeper is None else keeper.usable_grid(self.station, backgrounds))
        if grid is None:
            self.plates_info = {"source": "photographed", "reason": reason}
            self._photo_count = sum(self._photos_per_layer(False))
            log.info("clean plates photographed in this shot: %s", reason)
            self._enter("planning", 0, f"clean plates photographed in this shot: {reason}")
            return None
        self.plates_info = {"source": "stored", "reason": None, "grid_positions": int(grid.positions_steps.size),
                            "grid_created": grid.created, "factor": STORE_FACTOR}
        self._photo_count = sum(self._photos_per_layer(True))
        return grid

    def _photos_per_layer(self, stored_plates: bool) -> list[int]:
        """Photos at each layer: none at a digital layer; two shots, and two plates where the shot
        photographs them (stored plates: one check photo at the first photographed layer, unless
        its own empty area checks them: assumed so until it is rendered); its highlight frames
        (one per background, or one shared per rung) at a layer known to have them (known once it
        is rendered)."""
        first = self._first_photographed_layer()
        counts = []
        for number, layer in enumerate(self.plan.layers, start=1):
            if layer.digital:
                counts.append(0)
                continue
            check = number == first and (self._check_photo or (self._check_photo is None
                                                               and not self.request.check_plates_in_layer))
            plates = 0 if not self.request.clean_plates else (int(check) if stored_plates else 2)
            counts.append(2 + plates + len(self._bracket_exposures.get(number, ())))
        return counts

    def _first_photographed_layer(self) -> int:
        """The number (from 1) of the first layer the camera photographs (0 if none is)."""
        return next((number for number, layer in enumerate(self.plan.layers, start=1) if not layer.digital), 0)

    def _saw_photo(self, photo: PendingFrame) -> None:
        """The timer learns the file size of the photo before this one: its file is made by now
        (this capture waited for its download), where asking this one's would wait for the
        camera's simulation."""
        previous, self._last_photo = self._last_photo, photo
        if previous is not None:
            self._timer_for().saw_photo(previous)

    def _capture_bracket(self, settled_at: float | None, exposure: float):
        """A highlight frame at a longer exposure: sequential (the previous download finished and
        the frame settled before the exposure changes; the camera set back after it)."""
        from app.shoot.highlights import capture_with_exposure

        clock, camera = self.station.clock, self.station.camera
        if settled_at is not None:
            clock.wait_until(settled_at)
        if hasattr(camera, "wait_idle"):
            camera.wait_idle()
        photo, used = capture_with_exposure(camera, self._bracket_shutter_s, exposure)
        return PendingFrame.complete(photo), used

    def _timer_for(self):
        from app.shoot.timing import ShotTimer

        if self._timer is None:
            self._timer = ShotTimer(self.station, overlap=self.request.overlap_devices,
                                    render_ahead=self.request.performance.render_ahead,
                                    digital_views=self.request.fidelity.digital_views)
        return self._timer

    def _check_plates(self, grid, pixels: np.ndarray, steps: int, compositor, scale: float, *,
                      empty: np.ndarray | None = None) -> bool:
        """Whether the stored plates still hold: a check photo of the plain background 1 (``empty``
        None), or the first layer's photo over background 1 where ``empty`` (output frame) says
        it shows nothing but the background."""
        from app.shoot.plates import DRIFT_TOLERANCE, camera_from_stored, drift, linearised_plate

        check = linearised_plate(self.station.calibration.response, pixels, grid.factor)
        stored = grid.plate_at(0, steps)
        output_from_stored = compositor.output_from_camera(scale) @ camera_from_stored(
            grid.factor, grid.camera_size, stored.shape[:2])
        deviation = drift(check, stored, output_from_stored=output_from_stored,
                          output_size=(compositor.width, compositor.height), where=empty)
        self.plates_info["check_deviation"] = round(deviation, 5)
        self.plates_info["checked_on"] = "check photo" if empty is None else "first layer's empty area"
        if deviation <= DRIFT_TOLERANCE:
            return True
        seen = "the check photo" if empty is None else "the first layer's photo, where it shows only the background,"
        reason = (f"{seen} differs from the stored clean plate by {100 * deviation:.1f} % (more than "
                  f"{100 * DRIFT_TOLERANCE:g} %: the display or the light has changed)")
        self.plates_info.update(source="photographed", reason=reason)
        keeper = getattr(self.station, "plates", None)
        if keeper is not None:
            keeper.mark_stale(reason)
        self._enter("capturing", self._layer_number, f"clean plates photographed in this shot: {reason}")
        return False

    def _empty_area(self, images, layer, layout, backgrounds, compositor, support=None) -> np.ndarray | None:
        """Where the layer's photo over background 1 shows only that background (output frame,
        bool), grown away from its content by the stored plates' sampling; None where that is too
        little to check the plates on (:func:`app.shoot.plates.empty_area_for_check`)."""
        from app.shoot.plates import empty_area_for_check

        if support is None:
            support = self._support(images, layer, layout, backgrounds, always=True)
        output_from_camera = compositor.output_from_camera(layer.focus.scale)
        output_px_per_camera_px = math.sqrt(abs(np.linalg.det(output_from_camera[:2, :2] / output_from_camera[2, 2])))
        return empty_area_for_check(support, camera_px_per_output_px=1.0 / max(output_px_per_camera_px, 1e-6))

    def _highlight_reaches(self, brackets, photos, layer, layout) -> list:
        """Where each highlight photo can carry light (its merge elsewhere would only add noise;
        None everywhere with ``highlight_support`` off): a shared rung its own frame's reach,
        per-background frames one reach, as the layer's content is one."""
        if not self.request.fidelity.highlight_support:
            return [None] * len(photos)
        black = [(0.0, 0.0, 0.0)]
        if brackets.shared:
            return [self._support([photo.frame], layer, layout, black, always=True) for photo in photos]
        return [self._support([photo.frame for photo in photos], layer, layout, black * len(photos), always=True)] \
            * len(photos)

    def _support(self, images, layer, layout, backgrounds, *, always: bool = False):
        """Where the layer can have content in the output frame (None where that is off)."""
        if not (always or self.request.fidelity.layer_support):
            return None
        from app.shoot.fidelity import layer_support_mask

        pad = ((layout.render_size[0] - layout.render_output.width_px) // 2,
               (layout.render_size[1] - layout.render_output.height_px) // 2)
        fills = [linear_to_srgb8(np.asarray(b, np.float32)) for b in backgrounds]
        return layer_support_mask(images, fills, display_px_per_output_px=layout.k, pad_px=pad,
                                  output_size=(self.request.output.width_px, self.request.output.height_px),
                                  blur_px=abs(layer.screen_blur_mm) / self.plan.rig.screen_pitch_mm / layout.k)

    @staticmethod
    def _surface_join_masks(ctx, scene, plan: LayerPlan, layout: DisplayLayout):
        """The layers' surface-join masks in the output frame (``surface_join``), from a pin-hole
        depth map at the output's size with the layers' margin (a surface crossing a seam just
        outside the picture joins inside it too)."""
        from app.render.layers import LayerRenderer, margin_padding_px
        from app.shoot.fidelity import SurfaceJoinMasks

        output = layout.output
        with LayerRenderer(ctx, scene, output, plan.lens, msaa=0) as depth_renderer:
            depth = depth_renderer.render_depth(margin=layout.margin)
        return SurfaceJoinMasks(plan, depth, margin_padding_px(output, layout.margin))

    def _render(self, renderer, plan, layer, backgrounds, **options):
        """A photographed layer's frames; with ``free_render_targets`` the renderer's targets (a
        few hundred MB on a software GL) are freed once they are read back (:meth:`_release_after`),
        so they are not held through the frames' preparation and the photos."""
        images = renderer.render_layer(plan, layer, backgrounds, **options)
        self._release_after(renderer, plan, layer)
        return images

    def _release_after(self, renderer, plan, layer) -> None:
        if self.request.performance.free_render_targets and not self._next_renders_here(plan, layer):
            renderer.release_targets()

    @staticmethod
    def _next_renders_here(plan, layer) -> bool:
        """Whether the layer after ``layer`` is photographed too (rendered by the same renderer):
        its targets are then kept for it. A software GL zeroes each target it makes (about 0.1 s
        a layer at 1431 × 951); the shot's peak memory is at a layer's render, when they exist
        anyway. Before a digital layer (whose renderer is larger) and after the last render they
        are freed."""
        following = plan.layers[plan.layers.index(layer) + 1:]
        return bool(following) and not following[0].digital

    def _brackets(self, renderer, plan, layer, layout, backgrounds):
        """The layer's frames with highlight brackets (None where brackets are off)."""
        if self._bracket_shutter_s is None:
            return None
        from app.shoot.highlights import EXCESS_THRESHOLD, Brackets, bracket_frames

        fidelity = self.request.fidelity
        # The frames for the display at once; the linear renders only where the layer has light
        # beyond the display's white. The targets are freed once the layer's light in them has
        # served (a layer at its own gain is encoded again from it).
        dither = 1.0 if fidelity.dither else 0.0
        frames, over = self._timed(layer.index, "render", lambda: renderer.render_layer_for_display(
            plan, layer, backgrounds, over_white=1.0 + EXCESS_THRESHOLD, margin=layout.margin, dither=dither,
            **self._layer_extras(layer)), phase="rendering")
        try:
            if over is None:
                return Brackets(base=frames, highlight=None, excess_scale=0.0, exposure=1.0)
            blur_display_px = abs(layer.screen_blur_mm) / plan.rig.screen_pitch_mm
            brackets = bracket_frames(
                *over, blur_radius_px=blur_display_px, max_exposure=fidelity.max_highlight_exposure,
                dither=fidelity.dither, backgrounds=backgrounds, shared=fidelity.shared_highlight,
                gain_max_excess=fidelity.highlight_gain_max_excess, ladder_weight=fidelity.highlight_ladder_weight,
                # A layer shown at its own gain: its frames encoded again by the GPU from its light.
                frames_at_gain=lambda gain: renderer.frames_again_at_gain(gain, dither=dither))
        finally:
            self._release_after(renderer, plan, layer)
        if brackets.highlight is not None:
            self.highlight_layers.append({
                "layer": layer.index, "excess_scale": round(brackets.excess_scale, 4),
                "exposure": round(brackets.exposure, 4), "frames": len(brackets.photos()),
                "peak_excess": round(brackets.peak_excess, 4),
                "rungs": [{"floor": round(r.floor, 4), "scale": round(r.scale, 4), "exposure": round(r.exposure, 4)}
                          for r in brackets.rungs]})
        return brackets

    # -- bookkeeping --------------------------------------------------------------------
    _layer_number = 0

    def _check_cancel(self):
        if self.cancel.is_set():
            raise CancelledError("the shot was cancelled")

    def _host_lags_model(self) -> bool:
        """The virtual rig in real time: the visitor waits for the host too, not just the model."""
        clock = self.station.clock
        return not getattr(clock, "host_time", True) and bool(getattr(clock, "realtime", False))

    def _measure_host_excess(self) -> None:
        """After each photo, on a virtual rig in real time: how much longer than modelled the photos
        since the first took on the host, less the layers' rendering (the estimate adds that per
        layer, :meth:`app.shoot.timing.ShotTimer.saw_render`):
        :meth:`app.shoot.timing.ShotTimer.saw_host_excess`."""
        if not self._host_lags_model():
            return
        host_now, modelled_now = time.perf_counter(), self.station.clock.now()
        if self._host_anchor is None:
            self._host_anchor = (host_now, modelled_now, self._photos_taken, len(self.timings))
            return
        host0, modelled0, photos0, steps0 = self._host_anchor
        rendering = sum(t.wall_s for t in self.timings[steps0:] if t.step.startswith("render"))
        plain = sum(step.plain for step in self._photo_steps[photos0:self._photos_taken])
        self._timer_for().saw_host_excess(host_now - host0 - rendering, modelled_now - modelled0,
                                          self._photos_taken - photos0, plain)

    def _enter(self, phase: str, layer_number: int, message: str = ""):
        self._check_cancel()
        plan = self.plan
        count = len(plan.layers) if plan else 0
        # What the visitor has waited: the host's time on a virtual rig in real time.
        elapsed = (time.perf_counter() - self._started_wall if self._host_lags_model()
                   else self.station.clock.now() - self._started_device)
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
        """The devices' timing model over the photos still to take (:mod:`app.shoot.timing`);
        before the plates are decided, as if the shot photographs its own."""
        plan = self.plan
        if not plan:
            return 0.0
        from app.shoot.timing import PhotoStep

        timer = self._timer_for()
        kept = self._look.digital if self._look is not None else {}
        thread = self._digital_thread
        digital_numbers = tuple(number for number, layer in enumerate(plan.layers, start=1)
                                if layer.digital and number not in self._rendered_layers and layer.index not in kept
                                and (thread is None or layer.index not in thread.made))
        digital_left = len(digital_numbers)
        if self._photo_steps is None:
            per_layer = 4 if self.request.clean_plates else 2
            return timer.remaining_s(
                [PhotoStep(i, k == 0, 0.0) for i, layer in enumerate(plan.layers) if not layer.digital
                 for k in range(per_layer)],
                download_pending=False, homing=not getattr(self.station, "_homed", True),
                digital_layers=digital_left, digital_thread=thread)
        # A layer rendered already (the next one, made during this layer's photos) costs no more.
        steps = [dataclasses.replace(step, rendered=True) if step.first_of_layer and step.layer_number
                 in self._rendered_layers else step for step in self._photo_steps[self._photos_taken:]]
        if steps and steps[0].first_of_layer and self._moved_to_layer >= steps[0].layer_number:
            # The next layer's focus move and its first frame's settle (the frame goes up while
            # the motor turns) may be behind us already.
            steps = [dataclasses.replace(steps[0], move_steps=0.0, settled=True), *steps[1:]]
        # Homing is part of what is left until the station has homed (the schedule made before it
        # starts from the motor's position then; the approach is the move to the first layer).
        # A download is pending after an overlapped photo only: a highlight frame waits for its own.
        taken = self._photo_steps[self._photos_taken - 1] if 0 < self._photos_taken <= len(self._photo_steps) else None
        pending = self._photos_taken > 0 and (taken is None or taken.overlapped)
        return timer.remaining_s(steps, download_pending=pending, homing=not getattr(self.station, "_homed", True),
                                 digital_layers=digital_left, digital_numbers=digital_numbers, digital_thread=thread)

    def _schedule(self, targets: list[int], start_steps: float, photos_per_layer: list[int]) -> None:
        from app.shoot.timing import PhotoStep

        steps, previous = [], start_steps
        for number, (target, count) in enumerate(zip(targets, photos_per_layer), start=1):
            if count == 0:
                continue     # a digital layer: the motor does not stop there
            # A bracketed layer's last photos are its highlight frames: longer and sequential.
            exposures = self._bracket_exposures.get(number, ())
            # Beyond its two shots and its highlight frames, a layer's photos are plain (its plates
            # or the check photo), taken first.
            plain = max(0, count - 2 - len(exposures))
            # A frame at the shot's own exposure (T = 1) is an ordinary photo: no setting changes.
            sequential = [exposure != 1.0 for exposure in exposures]
            expected = not exposures and number in self._expected_brackets and number not in self._rendered_layers
            if expected:
                # Expected, not yet rendered: its frames more, at the exposures the look's last
                # shot took, else at the base exposure until T is known.
                known = (self._look.shot_brackets or {}).get(number) if self._look is not None else None
                exposures = known or (1.0,) * (1 if self.request.fidelity.shared_highlight else 2)
                # A known frame at T = 1 overlaps as any photo; an unknown T is counted sequential.
                sequential = [exposure != 1.0 for exposure in exposures] if known else [True] * len(exposures)
                count += len(exposures)
            first_highlight = count - len(exposures)
            steps += [PhotoStep(number, k == 0, (target - previous) if k == 0 else 0.0,
                                exposure_factor=exposures[k - first_highlight] if k >= first_highlight else 1.0,
                                overlapped=not (k >= first_highlight and sequential[k - first_highlight]),
                                plain=k < plain, brackets_expected=expected and k == 0)
                      for k in range(count)]
            previous = target
        self._photo_steps = steps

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
            "plates": dict(self.plates_info), "overlap_devices": self.request.overlap_devices,
            "scene_gain": self.scene_gain,
            "fidelity": dataclasses.asdict(self.request.fidelity),
            "surfaces_joined": self.request.joins_surfaces,
            "performance": dataclasses.asdict(self.request.performance),
            "look_reused": self.look_reused,
            "highlight_layers": self.highlight_layers, "layer_gains": self.layer_gains,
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
        # surface_join: the plan's SurfaceJoinMasks (set before the first layer is put) and each
        # layer's masks, made on this thread when the layer's first photo comes.
        self.joins = None
        self._join_of: dict[int, object] = {}
        self._reserved = None      # (layer, MadeLater): a digital layer whose place the compositor holds

    def start(self, layout: DisplayLayout):
        station = self.session.station
        request = self.session.request
        camera_size = station.camera_size()
        self.compositor = ShotCompositor(
            output_size=(request.output.width_px, request.output.height_px),
            output_from_display=np.linalg.inv(layout.display_from_output()), calibration=station.calibration,
            backgrounds=request.background_colours(), use_plates=request.clean_plates, camera_size=camera_size,
            scene_gain=self.session.scene_gain, surface_join=request.joins_surfaces)
        _check_camera_sees_picture(self.compositor, request.output)
        self.thread = threading.Thread(target=self._run, name="compositor", daemon=True)
        self.thread.start()

    def put(self, layer, role: str, pixels, highlight=None, *, final: bool = False):
        """``final``: the shot's last item (after it, only the picture is left to make)."""
        while True:
            self.raise_if_failed()
            try:
                self.queue.put((layer, role, pixels, highlight, final), timeout=0.5)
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
                    with kernels.threaded(self.session.request.performance.threaded_after_last_capture):
                        self._fill_reserved(wait=True)
                    return
                self._fill_reserved(wait=False)
                layer, role, pixels, extra, final = item
                # After the last capture nothing else of the shot runs: its work may take both cores.
                with kernels.threaded(final and self.session.request.performance.threaded_after_last_capture):
                    self._take(layer, role, pixels, extra, layers_dir)
        except BaseException as error:   # handed to the capture thread, which fails the shot with it
            self.error = error

    def _fill_reserved(self, *, wait: bool) -> None:
        """The digital layer whose place the compositor holds, blended in once it is made (or
        waited for: ``wait``), with the picture so far shown."""
        if self._reserved is None or not (wait or self._reserved[1].done()):
            return
        layer, made = self._reserved
        self._reserved = None
        self._layer_done(layer, self.compositor.add_reserved_layer(*made.result()),
                         self.session.request.layers_dir)

    def _take(self, layer, role, pixels, extra, layers_dir):
        """One item: a photo, a digital layer or a layer's stored plates; a completed layer is
        blended and its partial result emitted."""
        if role == "digital":
            if isinstance(pixels, MadeLater):
                # Made on its own thread (app.shoot.digital_thread): the compositor holds its place
                # and blends the layers after it meanwhile, whether it is made yet or not (the
                # same grouping of eq 22 either way: the same picture bit for bit).
                if self.compositor.can_reserve:
                    self.compositor.reserve_layer()
                    self._reserved = (layer, pixels)
                    self._fill_reserved(wait=False)
                    return
                self._fill_reserved(wait=True)          # one place held a shot: this one in its turn
                pixels = pixels.result()
            done = self.compositor.add_layer(*pixels, join=self._join_for(layer))
        elif role == "stored plates":
            from app.shoot.plates import camera_from_stored

            plate_1, plate_2, grid = pixels
            self.compositor.add_stored_plates(layer.index, plate_1, plate_2,
                                              camera_from_stored(grid.factor, grid.camera_size, plate_1.shape[:2]),
                                              layer.focus.scale)
            return
        else:
            pixels = pixels.result().pixels       # a PendingFrame: decoded here, off the capture thread
            if layers_dir is not None:
                write_image(Path(layers_dir) / f"layer{layer.index:+d}-{role}.png", pixels)
            highlight, support, gain = extra or (None, None, 1.0)
            done = self.compositor.add_photo(layer.index, role, pixels, layer.focus.scale, highlight=highlight,
                                             support=support, layer_gain=gain, join=self._join_for(layer))
        if done is not None:
            self._layer_done(layer, done, layers_dir)

    def _layer_done(self, layer, done, layers_dir) -> None:
        """A layer blended: its partial picture shown (and its files written where asked)."""
        self._join_of.pop(layer.index, None)      # two output-sized maps a layer: not kept
        self._layers_done += 1
        image = self.compositor.srgb_image()
        if layers_dir is not None:
            write_image(Path(layers_dir) / f"layer{layer.index:+d}-alpha.png",
                        np.round(done[1] * 65535).astype(np.uint16))
            write_image(Path(layers_dir) / f"partial-{self._layers_done:02d}.png", image)
        self.session.on_event(PartialResult(layers_done=self._layers_done, layer_count=len(self.plan.layers),
                                            image=image))

    def _join_for(self, layer):
        if self.joins is None:
            return None
        if layer.index not in self._join_of:
            self._join_of[layer.index] = self.joins.mask_for(layer)
        return self._join_of[layer.index]


def _masks_missing(look, plan: LayerPlan, layout: DisplayLayout) -> bool:
    """Whether some photographed layer's seam-fill mask is not kept with ``look`` (None: none is)."""
    return any(not layer.digital and (look is None or _fill_mask_key(layer, layout) not in look.fill_masks)
               for layer in plan.layers)


def _fill_mask_key(layer, layout: DisplayLayout) -> tuple:
    """A seam-fill mask's place in a kept look: its layer at the display layout's size and margin."""
    return (layer.index, layout.render_size, layout.margin)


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
