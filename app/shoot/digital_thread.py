"""A shot's digital in-focus layers made on a thread of their own, beside the photos.

A digital layer (:func:`app.shoot.fidelity.digital_layer`) needs no device: it is the renderer's
own layer, blurred by each pixel's COC. Made in line, between two layers' photos, it stopped the
camera for its whole render (room-spheres at 1203 × 800 with 8 jittered views: 4.9 s in which
no photo was taken; the visitor waited that much longer). Here it is made on its own thread with
a GL context of its own (a context belongs to the thread that makes it, and the session's is busy
with the photographed layers), while the camera works; the compositor holds its place
(:meth:`app.compose.shot_compositor.ShotCompositor.reserve_layer`) and blends it in when it comes.
On a real station the host is idle while the camera exposes and downloads, so the render is
hidden there; on the virtual rig the camera's simulation competes with it for the same cores.

A context costs little once the process has compiled the shaders (measured on llvmpipe: 0.01 s
for the context, 0.1 s for the renderer, against 0.75 s for the process's first renderer).
"""

from __future__ import annotations

import logging
import threading
import time

from app.errors import CancelledError

log = logging.getLogger(__name__)


class MadeLater:
    """One digital layer's colour and coverage, made on the thread (:meth:`result` waits)."""

    def __init__(self):
        self._done = threading.Event()
        self._value = None
        self._error: BaseException | None = None
        self.started: float | None = None       # time.perf_counter() when the thread began it
        self.wall_s: float | None = None        # the layer's render on the thread

    def done(self) -> bool:
        return self._done.is_set()

    def result(self, timeout: float | None = None):
        if not self._done.wait(timeout):
            raise TimeoutError("the digital layer is not made yet")
        if self._error is not None:
            raise self._error
        return self._value

    def _set(self, value, wall_s: float) -> None:
        self._value, self.wall_s = value, wall_s
        self._done.set()

    def _fail(self, error: BaseException) -> None:
        if not self._done.is_set():
            self._error = error
            self._done.set()


class DigitalLayerThread:
    """Makes ``layers`` (digital, in front-to-back order) one after another on a thread that owns a
    headless GL context: ``make_renderer(ctx)`` gives the renderer, ``make_fill(renderer)`` its
    seam fill (or None), ``make_layer(renderer, fill, layer)`` one layer's ``(colour, alpha)``.
    ``made[layer.index]`` is each layer's :class:`MadeLater`; ``on_made(layer, made_later)`` is
    called on the thread after each. :meth:`stop` ends it before the next layer (a failed or
    cancelled shot); everything of the thread's GL is released on the thread."""

    def __init__(self, layers, *, make_renderer, make_fill, make_layer, on_made=None):
        self.layers = list(layers)
        self.made = {layer.index: MadeLater() for layer in self.layers}
        self._make_renderer, self._make_fill, self._make_layer = make_renderer, make_fill, make_layer
        self._on_made = on_made
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="digital layers", daemon=True)

    def start(self) -> "DigitalLayerThread":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def left_s(self, layer_s: float) -> float:
        """The host time the thread still needs, at ``layer_s`` a layer (its current one counted
        from when it started)."""
        left = 0.0
        for layer in self.layers:
            made = self.made[layer.index]
            if made.done():
                continue
            left += layer_s if made.started is None else max(0.0, layer_s - (time.perf_counter() - made.started))
        return left

    def _run(self) -> None:
        from app.render.gl import create_headless_context

        ctx = renderer = fill = None
        try:
            ctx = create_headless_context()
            renderer = self._make_renderer(ctx)
            fill = self._make_fill(renderer)
            for layer in self.layers:
                if self._stop.is_set():
                    raise CancelledError("the shot ended before its digital layers were made")
                made = self.made[layer.index]
                made.started = time.perf_counter()
                value = self._make_layer(renderer, fill, layer)
                made._set(value, time.perf_counter() - made.started)
                log.info("digital layer %+d made on its own thread in %.1f s", layer.index, made.wall_s)
                if self._on_made is not None:
                    self._on_made(layer, made)
        except BaseException as error:     # handed to whoever waits for a layer
            if not isinstance(error, CancelledError):
                log.error("making a digital layer failed: %s", error)
            for made in self.made.values():
                made._fail(error)
        finally:
            if fill is not None:
                fill.release()
            if renderer is not None:
                renderer.release()
            if ctx is not None:
                ctx.release()
