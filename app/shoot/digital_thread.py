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

The thread and its context live as long as the process (one worker, :func:`_worker`): a new
thread and context a shot grew the kiosk's resident memory by 87 MB over 10 shots (the soak
test's bound is 50 MB; the C library keeps each new thread's freed memory). Each shot's renderer
and its GL objects are released on it when the shot's layers are made.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import wait as wait_for

from app.errors import CancelledError

log = logging.getLogger(__name__)

_lock = threading.Lock()
_executor: ThreadPoolExecutor | None = None
_context = None         # the worker thread's GL context: made on it, kept


def _worker() -> ThreadPoolExecutor:
    """The process's one digital-layer thread (made on first use)."""
    global _executor
    with _lock:
        if _executor is None:
            _executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="digital layers")
        return _executor


def _worker_context():
    """The worker thread's GL context (on that thread only), made once."""
    global _context
    if _context is None:
        from app.render.gl import create_headless_context

        _context = create_headless_context()
    return _context


def _drop_worker_context() -> None:
    """After a failure on the worker: its context is let go, the next shot makes a fresh one."""
    global _context
    context, _context = _context, None
    if context is not None:
        try:
            context.release()
        except Exception as error:      # a context broken by the failure: nothing more to free
            log.warning("the digital layers' GL context could not be released after a failure: %s", error)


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
    cancelled shot); the shot's GL objects are released on the thread (the context is kept)."""

    def __init__(self, layers, *, make_renderer, make_fill, make_layer, on_made=None):
        self.layers = list(layers)
        self.made = {layer.index: MadeLater() for layer in self.layers}
        self._make_renderer, self._make_fill, self._make_layer = make_renderer, make_fill, make_layer
        self._on_made = on_made
        self._stop = threading.Event()
        self._job = None

    def start(self) -> "DigitalLayerThread":
        self._job = _worker().submit(self._run)
        return self

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> bool:
        """Whether this shot's work on the thread has ended (waiting up to ``timeout``)."""
        if self._job is None:
            return True
        done, _ = wait_for([self._job], timeout)
        return bool(done)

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
        renderer = fill = None
        failed = False
        try:
            renderer = self._make_renderer(_worker_context())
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
            failed = not isinstance(error, CancelledError)
            if failed:
                log.error("making a digital layer failed: %s", error)
            for made in self.made.values():
                made._fail(error)
        finally:
            if fill is not None:
                fill.release()
            if renderer is not None:
                renderer.release()
            if failed:
                _drop_worker_context()
