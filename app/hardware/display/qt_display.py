"""The secondary display on a real screen: a full-screen Qt OpenGL window, pixel for pixel.

Conventions:

- A frame is H×W×3 ``uint8`` (row 0 at the top), already encoded for the display (the renderer
  does that): it is put on the glass as it is — no scaling, no filtering, no colour management,
  no dithering. Every window pixel is exactly one frame pixel: the shader fetches texel
  ``(x, H - 1 - y)`` for the device pixel at ``gl_FragCoord (x, y)`` (GL's origin is bottom
  left), so there is no sampling at all; the texture's NEAREST filter only states the intent.
- Sizes are in *device* pixels (the panel's own): a window of ``w × h`` logical pixels on a screen
  with device-pixel ratio ``r`` covers ``w·r × h·r`` panel pixels. :attr:`QtSecondaryDisplay.size`
  is the screen's native size in full-screen mode and the given window size in development.
- "Presented" means: Qt painted the frame into the window at the right size, the window's
  buffer swap returned (``QOpenGLWidget.frameSwapped``), and then ``settle_s`` passed (the
  panel's response and its input lag). :meth:`QtSecondaryDisplay.show` returns only then, so a
  capture triggered after it sees the frame. Times here are real (wall-clock) seconds: the swap
  and the panel happen in real time, a virtual clock could not make them faster.

Threads: the window belongs to the Qt GUI thread (the thread of the ``QApplication``), and so
does its OpenGL context (ARCHITECTURE.md). Create the display on that thread. ``show`` may be
called from any thread: from a worker it hands the frame to the GUI thread with a queued signal
and blocks until the frame was presented (the GUI thread must be running its event loop, or a
``DeviceTimeoutError`` follows); on the GUI thread it runs a local event loop until then, so it
cannot deadlock. One ``show`` at a time: a second one from a worker waits its turn, one on the
GUI thread while another is in progress is a :class:`DisplayError` (waiting would block the
event loop the first one needs). ``read_back``, ``read_screen`` and ``close`` are marshalled to
the GUI thread the same way.

Qt and moderngl are import-guarded: importing this module never needs a display server, and
:func:`qt_display_available` says why the backend cannot be used. ``QOpenGLWidget`` needs a
platform with OpenGL windows (xcb, wayland, eglfs); Qt's ``offscreen`` platform has none (see
HARDWARE-NOTES.md), which the constructor reports as a :class:`DisplayError`.

``python -m app.hardware.display.qt_display --list-screens`` prints the screens Qt sees as JSON;
``python -m app doctor`` runs it in a child process, so a missing display server (which makes Qt
abort the process) cannot take the doctor down.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np

from app.errors import DeviceTimeoutError, DisplayError, InvalidParameterError
from app.hardware.display.base import Display

log = logging.getLogger(__name__)

try:
    from PySide6 import QtCore, QtGui, QtWidgets
    from PySide6.QtOpenGLWidgets import QOpenGLWidget
except ImportError as _error:  # Qt, or a library it links (libEGL, libxkbcommon...), is missing
    QtCore = QtGui = QtWidgets = QOpenGLWidget = None
    _QT_IMPORT_ERROR: Exception | None = _error
else:
    _QT_IMPORT_ERROR = None

try:
    import moderngl
except ImportError as _error:
    moderngl = None
    _MODERNGL_IMPORT_ERROR: Exception | None = _error
else:
    _MODERNGL_IMPORT_ERROR = None

# OpenGL enums that moderngl does not wrap (set through Qt's QOpenGLFunctions).
_GL_DITHER = 0x0BD0
_GL_FRAMEBUFFER_SRGB = 0x8DB9

_STARTUP_TIMEOUT_S = 10.0
_GUI_CALL_TIMEOUT_S = 10.0

_VERTEX_SHADER = """
#version 330
in vec2 in_position;
void main() {
    gl_Position = vec4(in_position, 0.0, 1.0);
}
"""

# One device pixel = one texel, fetched by integer coordinates: no sampling, no scaling.
_FRAGMENT_SHADER = """
#version 330
uniform sampler2D frame;
uniform int frame_height;
out vec4 colour;
void main() {
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    colour = vec4(texelFetch(frame, ivec2(pixel.x, frame_height - 1 - pixel.y), 0).rgb, 1.0);
}
"""

# A full-screen quad as a triangle strip, in clip coordinates.
_QUAD = np.array([-1.0, -1.0, 1.0, -1.0, -1.0, 1.0, 1.0, 1.0], dtype="f4")


def qt_display_available() -> tuple[bool, str]:
    """(True, "") when Qt and moderngl import; else (False, why) — a display server is not checked."""
    if _QT_IMPORT_ERROR is not None:
        return False, f"PySide6 cannot be imported: {_QT_IMPORT_ERROR}"
    if _MODERNGL_IMPORT_ERROR is not None:
        return False, f"moderngl cannot be imported: {_MODERNGL_IMPORT_ERROR}"
    return True, ""


# ------------------------------------------------------------------------------------ screens
@dataclass(frozen=True)
class ScreenInfo:
    """One screen as Qt sees it. Geometry in logical pixels; ``native_*`` in device pixels."""

    index: int
    name: str
    x: int
    y: int
    width: int
    height: int
    device_pixel_ratio: float
    physical_width_mm: float
    physical_height_mm: float
    dpi: float
    manufacturer: str = ""
    model: str = ""
    refresh_hz: float = 0.0      # the output mode's refresh rate; 0: unknown

    @property
    def native_width(self) -> int:
        return round(self.width * self.device_pixel_ratio)

    @property
    def native_height(self) -> int:
        return round(self.height * self.device_pixel_ratio)

    def describe(self) -> str:
        scale = f", scale {self.device_pixel_ratio:g}" if self.device_pixel_ratio != 1 else ""
        maker = " ".join(part for part in (self.manufacturer, self.model) if part)
        return (f"{self.index}: {self.name or '(unnamed)'} {self.native_width}x{self.native_height} px "
                f"at ({self.x}, {self.y}){scale}, {self.physical_width_mm:g}x{self.physical_height_mm:g} mm, "
                f"{self.dpi:.0f} dpi" + (f" ({maker})" if maker else ""))

    def to_json(self) -> dict:
        return {**asdict(self), "native_width": self.native_width, "native_height": self.native_height}


def describe_screens(screens: Sequence[ScreenInfo]) -> str:
    return "; ".join(screen.describe() for screen in screens) if screens else "no screens"


def select_screen(screens: Sequence[ScreenInfo], spec: str, *, development: bool = False) -> ScreenInfo:
    """The screen named by ``spec``: a screen name (``"HDMI-A-1"``), an index (``"1"``), or ``""``.

    ``""`` means the second screen (the first one shows the touch UI); in development, with a
    single screen, it means that screen. Raises :class:`DisplayError` listing the screens when the
    named one is absent.
    """
    spec = spec.strip()
    listing = describe_screens(screens)
    if not screens:
        raise DisplayError("Qt sees no screens at all",
                           remedy="connect the displays and check that the window system is running")
    if spec == "":
        if len(screens) >= 2:
            return screens[1]
        if development:
            return screens[0]
        raise DisplayError(f"there is no second screen for the secondary display; found {listing}",
                           remedy="connect the secondary display (and switch it on), or set "
                                  "devices.display_screen to a screen name or index, or use kiosk.development")
    if spec.isdigit():
        index = int(spec)
        if index < len(screens):
            return screens[index]
        raise DisplayError(f"devices.display_screen = {spec!r}: there is no screen {index}; found {listing}",
                           remedy="set devices.display_screen to one of the screens listed")
    for screen in screens:
        if screen.name == spec:
            return screen
    raise DisplayError(f"devices.display_screen = {spec!r}: no screen has that name; found {listing}",
                       remedy="connect that display, or set devices.display_screen to one of the screens listed")


def _screen_info(index: int, screen) -> ScreenInfo:
    geometry = screen.geometry()
    physical = screen.physicalSize()
    return ScreenInfo(index=index, name=screen.name(), x=geometry.x(), y=geometry.y(),
                      width=geometry.width(), height=geometry.height(),
                      device_pixel_ratio=float(screen.devicePixelRatio()),
                      physical_width_mm=float(physical.width()), physical_height_mm=float(physical.height()),
                      dpi=float(screen.physicalDotsPerInch()), manufacturer=screen.manufacturer(),
                      model=screen.model(), refresh_hz=float(screen.refreshRate()))


def list_screens() -> list[ScreenInfo]:
    """The screens of the running ``QGuiApplication``, in Qt's order (index 0 = Qt's first)."""
    _require_qt()
    if QtGui.QGuiApplication.instance() is None:
        raise DisplayError("list_screens() needs a running QGuiApplication")
    return [_screen_info(i, s) for i, s in enumerate(QtGui.QGuiApplication.screens())]


def eight_bit_surface_format(base=None):
    """A ``QSurfaceFormat`` (a copy of ``base``, or the default) asking for 8-bit red, green and blue."""
    _require_qt()
    surface = QtGui.QSurfaceFormat(base) if base is not None else QtGui.QSurfaceFormat.defaultFormat()
    surface.setRedBufferSize(8)
    surface.setGreenBufferSize(8)
    surface.setBlueBufferSize(8)
    return surface


# ------------------------------------------------------------------------------- test pattern
def pixel_pattern(width: int, height: int, *, seed: int = 0) -> np.ndarray:
    """A frame that any scaling, filtering, flip, shift or colour change would alter.

    Seeded uniform noise in every channel, with a 1-pixel black/white checkerboard over the top
    quarter and a pure red, green and blue pixel in three corners (orientation).
    """
    if width < 2 or height < 2:
        raise InvalidParameterError(f"a test pattern needs at least 2x2 pixels, got {width}x{height}")
    frame = np.random.default_rng(seed).integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    band = max(1, height // 4)
    yy, xx = np.mgrid[0:band, 0:width]
    frame[:band] = (((xx + yy) % 2) * 255).astype(np.uint8)[..., None]
    frame[0, 0] = (255, 0, 0)
    frame[0, -1] = (0, 255, 0)
    frame[-1, 0] = (0, 0, 255)
    return frame


def check_frame(frame, size: tuple[int, int], where: str) -> np.ndarray:
    """``frame`` as a C-contiguous uint8 H×W×3 array of exactly ``size`` (width, height)."""
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise InvalidParameterError(f"a display frame must be uint8 of shape (height, width, 3), "
                                    f"got {frame.dtype} {frame.shape}")
    width, height = size
    if frame.shape[:2] != (height, width):
        raise InvalidParameterError(
            f"the frame is {frame.shape[1]}x{frame.shape[0]} px but {where} is {width}x{height} device px "
            "(frames are shown pixel for pixel: render at the display's size)")
    return np.ascontiguousarray(frame)


# ----------------------------------------------------------------------- the Qt machinery
def _require_qt() -> None:
    available, why = qt_display_available()
    if not available:
        raise DisplayError(f"the Qt display backend is unavailable: {why}",
                           remedy="run `make setup` (PySide6-Essentials, moderngl, Mesa's libGL/EGL)")


def _on_gui_thread() -> bool:
    app = QtCore.QCoreApplication.instance()
    return app is not None and QtCore.QThread.currentThread() == app.thread()


class _PresentState:
    """What the GUI thread and the callers of ``show`` share, under one condition variable.

    Sequence numbers count submitted frames: a frame is presented once ``swapped_seq`` reaches its
    number. ``lost`` (why the window is gone) and ``failure`` (why frames cannot be drawn) end
    every wait.
    """

    def __init__(self):
        self.condition = threading.Condition()
        self.submitted_seq = 0
        self.painted_seq = 0
        self.swapped_seq = 0
        self.lost: tuple[str, str] | None = None  # (what happened, what to do)
        self.failure: str | None = None
        self.gl_errors: list[str] = []
        self.last_device_size: tuple[int, int] | None = None


def _context_for_current_gl(*, require: int):
    """A moderngl Context on the GL context current on this thread (Qt's, in ``initializeGL``).

    Not ``moderngl.create_context()``: once any context exists in the process (the renderer's
    headless ones) it "detects" through glcontext's GLX backend, which finds no context under
    Wayland or eglfs (Qt's context there is EGL) — a layer window reopened after its output came
    back failed that way. moderngl's own ``init_context`` uses the loader below, which works
    with any current context, but it also replaces the process's default context; this is the
    same construction without that.
    """
    from _moderngl import DefaultLoader

    ctx = moderngl.Context.__new__(moderngl.Context)
    ctx.mglo, ctx.version_code = moderngl.mgl.create_context(context=DefaultLoader())
    ctx._info = None
    ctx._extensions = None
    ctx.extra = None
    ctx._gc_mode = None
    ctx._objects = __import__("collections").deque()
    ctx._screen = ctx.detect_framebuffer(0)
    ctx.fbo = ctx.detect_framebuffer()
    ctx.mglo.fbo = ctx.fbo.mglo
    if ctx.version_code < require:
        raise DisplayError(f"OpenGL {require / 100:.1f} is needed, the window's context has {ctx.version_code / 100:.1f}")
    return ctx


if QtCore is not None:

    class _GuiInvoker(QtCore.QObject):
        """Runs callables on the thread it lives on (the GUI thread), through a queued signal."""

        call = QtCore.Signal(object)

        def __init__(self):
            super().__init__()
            self.call.connect(self._run, QtCore.Qt.ConnectionType.QueuedConnection)

        @QtCore.Slot(object)
        def _run(self, function):
            function()

    class _PresenterWidget(QOpenGLWidget):
        """The window: draws the current frame 1:1 with moderngl into its own framebuffer."""

        def __init__(self, state: _PresentState, expected_size: tuple[int, int]):
            super().__init__()
            # 8 bits per channel on the window's surface: left unspecified, EGL may pick RGB565
            # (seen with Mesa's llvmpipe under sway), which rounds every code value on the glass.
            self.setFormat(eight_bit_surface_format(self.format()))
            self._state = state
            self._expected_size = expected_size  # device pixels (width, height)
            self.ctx = None
            self._program = self._vao = self._vbo = self._texture = None
            self._frame: np.ndarray | None = None
            self._frame_seq = 0
            self._uploaded_seq = -1
            self.initialized = False
            self.closing_on_purpose = False
            self.input_events = 0
            self.frameSwapped.connect(self._on_frame_swapped)

        # GUI thread only ---------------------------------------------------------------
        def device_size(self) -> tuple[int, int]:
            ratio = self.devicePixelRatioF()
            return round(self.width() * ratio), round(self.height() * ratio)

        def set_frame(self, seq: int, frame: np.ndarray) -> None:
            if seq < self._frame_seq:  # queued by a show() that timed out: a newer frame is here
                return
            self._frame, self._frame_seq = frame, seq
            self.update()

        def initializeGL(self):
            try:
                functions = self.context().functions()
                # No dithering and no sRGB encoding on write: the code values reach the panel as given.
                functions.glDisable(_GL_DITHER)
                functions.glDisable(_GL_FRAMEBUFFER_SRGB)
                self.ctx = _context_for_current_gl(require=330)
                self.ctx.gc_mode = "context_gc"  # Qt owns the GL context: release objects in gc()
                self._program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
                self._program["frame"].value = 0
                self._vbo = self.ctx.buffer(_QUAD.tobytes())
                self._vao = self.ctx.vertex_array(self._program, [(self._vbo, "2f", "in_position")])
                self._record_gl_error("initialisation")
            except Exception as e:  # moderngl and glcontext raise plain Exceptions
                with self._state.condition:
                    self._state.failure = f"OpenGL initialisation failed: {e}"
                    self._state.condition.notify_all()
                log.error("secondary display: OpenGL initialisation failed: %s", e)
                return
            self.initialized = True
            with self._state.condition:
                self._state.condition.notify_all()

        def paintGL(self):
            if self.ctx is None:
                return
            ctx = self.ctx
            self._record_gl_error("before painting (Qt)")
            framebuffer = ctx.detect_framebuffer(self.defaultFramebufferObject())
            framebuffer.use()
            width, height = self.device_size()
            ctx.viewport = (0, 0, width, height)
            ctx.disable(moderngl.BLEND | moderngl.DEPTH_TEST | moderngl.CULL_FACE)
            frame = self._frame
            painted = 0
            if frame is not None and (frame.shape[1], frame.shape[0]) == (width, height):
                if self._uploaded_seq != self._frame_seq:
                    self._upload(frame)
                    self._uploaded_seq = self._frame_seq
                self._texture.use(0)
                self._program["frame_height"].value = height
                self._vao.render(moderngl.TRIANGLE_STRIP)
                painted = self._frame_seq
            else:
                ctx.clear(0.0, 0.0, 0.0, 1.0)  # not (yet) at the frame's size: show nothing wrong
            self._record_gl_error("painting")
            ctx.gc()
            with self._state.condition:
                self._state.painted_seq = painted
                self._state.last_device_size = (width, height)

        def _upload(self, frame: np.ndarray) -> None:
            height, width = frame.shape[:2]
            if self._texture is None or self._texture.size != (width, height):
                if self._texture is not None:
                    self._texture.release()
                self._texture = self.ctx.texture((width, height), 3, dtype="f1", alignment=1)
                self._texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
                self._texture.repeat_x = self._texture.repeat_y = False
            self._texture.write(frame, alignment=1)

        def _record_gl_error(self, when: str) -> None:
            error = self.ctx.error
            if error != "GL_NO_ERROR":
                log.error("secondary display: OpenGL error %s %s", error, when)
                with self._state.condition:
                    self._state.gl_errors.append(f"{error} {when}")

        def _on_frame_swapped(self):
            with self._state.condition:
                self._state.swapped_seq = max(self._state.swapped_seq, self._state.painted_seq)
                self._state.condition.notify_all()

        def read_framebuffer(self) -> np.ndarray:
            """What this widget drew last, as H×W×3 uint8 (top row first)."""
            width, height = self.device_size()
            self.makeCurrent()
            try:
                framebuffer = self.ctx.detect_framebuffer(self.defaultFramebufferObject())
                data = framebuffer.read(viewport=(0, 0, width, height), components=3, alignment=1)
                self._record_gl_error("reading back")
                self.ctx.gc()
            finally:
                self.doneCurrent()
            return np.frombuffer(data, np.uint8).reshape(height, width, 3)[::-1].copy()

        def release_gl(self) -> None:
            if self.ctx is None:
                return
            self.makeCurrent()
            try:
                for resource in (self._vao, self._vbo, self._texture, self._program):
                    if resource is not None:
                        resource.release()
                self.ctx.gc()
            finally:
                self._vao = self._vbo = self._texture = self._program = None
                self.ctx = None
                self.doneCurrent()

        _INPUT_EVENTS = frozenset(getattr(QtCore.QEvent.Type, name) for name in (
            "MouseButtonPress", "MouseButtonRelease", "MouseButtonDblClick", "TouchBegin", "TouchUpdate", "TouchEnd",
            "TabletPress", "TabletRelease", "Wheel"))

        def event(self, event):
            # Nothing should ever reach the layer window (sway maps touch and pointers to the UI's
            # output; the window is transparent for input): a tap here means a wrong mapping.
            if event.type() in self._INPUT_EVENTS:
                self.input_events += 1
                log.warning("layer display window received input (%s): touch/pointer mapping is wrong",
                            event.type().name)
            return super().event(event)

        def closeEvent(self, event):
            if not self.closing_on_purpose:
                with self._state.condition:
                    self._state.lost = ("the secondary display window was closed",
                                        "it must stay open while the station runs: restart the station")
                    self._state.condition.notify_all()
            super().closeEvent(event)


# ----------------------------------------------------------------------------- the display
class QtSecondaryDisplay(Display):
    """A full-screen window on the configured screen that shows frames pixel for pixel.

    ``screen``: a screen name or index, or ``""`` for the second screen (see
    :func:`select_screen`). ``development=True``: an ordinary window of ``window_size`` (device
    pixels, default the chosen screen's size) on that screen, so both windows fit on one screen.
    ``settle_s``: the wait after the swap (the panel's response and input lag).
    Create it on the Qt GUI thread; a ``QApplication`` is created if none exists.
    """

    name = "qt display"

    def __init__(self, *, screen: str = "", development: bool = False,
                 window_size: tuple[int, int] | None = None, settle_s: float = 0.1,
                 title: str = "Bokeh Booth — layers"):  # sway's rules find it by this title (app/appliance/sway.py)
        _require_qt()
        if not (isinstance(settle_s, (int, float)) and 0 <= settle_s < math.inf):
            raise InvalidParameterError(f"settle_s must be a finite number of seconds >= 0, got {settle_s!r}")
        self.settle_s = float(settle_s)
        self._app = QtWidgets.QApplication.instance()
        if self._app is None:
            self._app = QtWidgets.QApplication([sys.argv[0] if sys.argv and sys.argv[0] else "bokeh-booth"])
        elif not isinstance(self._app, QtWidgets.QApplication):
            raise DisplayError(f"the running {type(self._app).__name__} is not a QApplication; "
                               "the secondary display's QOpenGLWidget needs one")
        if not _on_gui_thread():
            raise DisplayError("QtSecondaryDisplay must be created on the Qt GUI thread "
                               "(the thread of the QApplication)")
        probe = QtGui.QOpenGLContext()
        if not probe.create():  # e.g. Qt's offscreen platform: QOpenGLWidget would never initialise
            raise DisplayError(
                f"the secondary display cannot start: Qt platform {QtGui.QGuiApplication.platformName()!r} "
                "gives no OpenGL context",
                remedy="run on a platform with OpenGL windows (xcb, wayland, eglfs; not offscreen) with "
                       "Mesa's libGL installed")
        del probe
        self._state = _PresentState()
        self._show_lock = threading.Lock()
        self._closed = False
        self._invoker = _GuiInvoker()

        qscreens = QtGui.QGuiApplication.screens()
        self.screen = select_screen([_screen_info(i, s) for i, s in enumerate(qscreens)], screen,
                                    development=development)
        self._qscreen = qscreens[self.screen.index]
        self.development = development
        if development:
            size = window_size or (self.screen.native_width, self.screen.native_height)
        else:
            if window_size is not None and tuple(window_size) != (self.screen.native_width, self.screen.native_height):
                raise InvalidParameterError(
                    f"window_size {window_size[0]}x{window_size[1]} given, but full screen on "
                    f"{self.screen.describe()} is {self.screen.native_width}x{self.screen.native_height}")
            size = (self.screen.native_width, self.screen.native_height)
        width, height = (int(v) for v in size)
        if width <= 0 or height <= 0:
            raise InvalidParameterError(f"window size must be positive, got {width}x{height}")
        self._size = (width, height)
        ratio = self.screen.device_pixel_ratio
        logical = (width / ratio, height / ratio)
        if not all(abs(v - round(v)) < 1e-6 for v in logical):
            raise DisplayError(
                f"{width}x{height} device px is not a whole number of logical pixels at the screen's "
                f"scale {ratio:g} ({logical[0]:g}x{logical[1]:g}): the window could not be 1:1",
                remedy="set the screen's scale to 1 (or QT_SCALE_FACTOR_ROUNDING_POLICY=Round)")

        widget = _PresenterWidget(self._state, self._size)
        self._widget = widget
        widget.setWindowTitle(title)
        widget.setScreen(self._qscreen)
        widget.setAttribute(QtCore.Qt.WidgetAttribute.WA_DeleteOnClose, False)
        geometry = self._qscreen.geometry()
        if development:
            widget.setFixedSize(round(logical[0]), round(logical[1]))
            widget.move(geometry.x(), geometry.y())
            widget.show()
        else:
            widget.setCursor(QtCore.Qt.CursorShape.BlankCursor)
            # Touches and clicks pass through (Wayland: an empty input region): they are the UI's.
            widget.setWindowFlag(QtCore.Qt.WindowType.WindowTransparentForInput, True)
            widget.setGeometry(geometry)
            widget.showFullScreen()
        QtGui.QGuiApplication.instance().screenRemoved.connect(self._on_screen_removed)
        self._wait_on_gui(lambda: widget.initialized or self._state.failure is not None,
                          timeout_s=_STARTUP_TIMEOUT_S)
        if not widget.initialized:
            reason = self._state.failure or (
                f"the window got no OpenGL context within {_STARTUP_TIMEOUT_S:g} s on Qt platform "
                f"{QtGui.QGuiApplication.platformName()!r}")
            self._teardown()
            raise DisplayError(f"the secondary display cannot start: {reason}",
                               remedy="run on a platform with OpenGL windows (xcb, wayland, eglfs; not "
                                      "offscreen) with Mesa's libGL installed")
        log.info("secondary display on %s (%s)", self.screen.describe(),
                 "development window" if development else "full screen")

    @classmethod
    def from_config(cls, config, *, window_size: tuple[int, int] | None = None) -> "QtSecondaryDisplay":
        """The display that ``config``'s ``devices.display_screen`` and ``kiosk.development`` name."""
        return cls(screen=config.get("devices", "display_screen"),
                   development=config.get("kiosk", "development"),
                   settle_s=config.get("devices", "display_settle_s"), window_size=window_size)

    # ----------------------------------------------------------------------- interface
    @property
    def size(self) -> tuple[int, int]:
        return self._size

    def window_device_size(self) -> tuple[int, int] | None:
        """The window's framebuffer size in device pixels now (None once it is closed); GUI thread."""
        widget = self._widget
        return None if widget is None else widget.device_size()

    @property
    def gl_errors(self) -> list[str]:
        """OpenGL errors seen so far (each also fails the ``show`` during which it happened)."""
        with self._state.condition:
            return list(self._state.gl_errors)

    def show(self, frame: np.ndarray, *, timeout_s: float = 5.0) -> None:
        """Present ``frame``; return after its swap plus ``settle_s``.

        Raises :class:`InvalidParameterError` for a frame that is not uint8 H×W×3 of :attr:`size`,
        :class:`DeviceTimeoutError` when it is not presented within ``timeout_s``, and
        :class:`DisplayError` when the window is closed or lost, or OpenGL fails.
        """
        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0):
            raise InvalidParameterError(f"timeout_s must be positive, got {timeout_s!r}")
        self._raise_if_unusable()
        frame = check_frame(frame, self._size, f"the secondary display ({self.screen.name})").copy()
        if _on_gui_thread():
            # Waiting here would block the event loop that the other show() needs to finish.
            if not self._show_lock.acquire(blocking=False):
                raise DisplayError("show() on the GUI thread while another show() is in progress "
                                   "(re-entered from an event handler, or a worker is showing a frame)")
        elif not self._show_lock.acquire(timeout=timeout_s):
            raise DeviceTimeoutError(f"another show() kept the secondary display busy for {timeout_s:g} s")
        try:
            with self._state.condition:
                self._state.submitted_seq += 1
                seq = self._state.submitted_seq
                errors_before = len(self._state.gl_errors)
            widget = self._widget
            submit = lambda: self._submit(widget, seq, frame)  # noqa: E731
            if _on_gui_thread():
                submit()
            else:
                self._invoker.call.emit(submit)
            presented = self._wait(lambda: self._state.swapped_seq >= seq, timeout_s=timeout_s)
            self._raise_if_unusable()
            with self._state.condition:
                new_errors = self._state.gl_errors[errors_before:]
                device_size = self._state.last_device_size
            if new_errors:
                raise DisplayError(f"OpenGL error while presenting the frame: {'; '.join(new_errors)}")
            if not presented:
                shown = f"{device_size[0]}x{device_size[1]}" if device_size else "not yet painted"
                raise DeviceTimeoutError(
                    f"the secondary display did not present the frame within {timeout_s:g} s "
                    f"(window {shown} device px, frame {self._size[0]}x{self._size[1]})",
                    remedy="check that the display is on and the window is not covered or minimised")
            self._settle()
        finally:
            self._show_lock.release()

    def read_back(self, *, timeout_s: float = _GUI_CALL_TIMEOUT_S) -> np.ndarray:
        """The window's framebuffer as H×W×3 uint8, top row first (what was drawn last)."""
        self._raise_if_unusable()
        return self._call_on_gui(self._widget.read_framebuffer, timeout_s=timeout_s)

    def read_screen(self, *, timeout_s: float = _GUI_CALL_TIMEOUT_S) -> np.ndarray | None:
        """What the window system has on the screen where the window is (H×W×3 uint8), or None.

        This is the frame after Qt's composition and the swap: on X11 it is the X server's own
        framebuffer. Wayland compositors do not let a client read the screen: None there.
        """
        self._raise_if_unusable()

        def grab():
            if QtGui.QGuiApplication.platformName() != "xcb":
                return None
            top_left = self._widget.mapToGlobal(QtCore.QPoint(0, 0))
            image = self._qscreen.grabWindow(0, top_left.x(), top_left.y(),
                                             self._widget.width(), self._widget.height()).toImage()
            if image.isNull():
                return None
            return _qimage_to_rgb(image)

        return self._call_on_gui(grab, timeout_s=timeout_s)

    def self_check(self, *, seed: int = 0, timeout_s: float = 5.0) -> dict:
        """Show a test pattern and verify that it arrived pixel for pixel; raise DisplayError if not.

        Returns ``{"framebuffer": True, "screen": True | None}`` (None: the platform cannot read
        the screen back).
        """
        pattern = pixel_pattern(*self._size, seed=seed)
        self.show(pattern, timeout_s=timeout_s)
        result = {}
        for where, image in (("framebuffer", self.read_back()), ("screen", self.read_screen())):
            if image is None:
                result[where] = None
                continue
            if image.shape != pattern.shape:
                raise DisplayError(f"self-check: the {where} reads back {image.shape[1]}x{image.shape[0]}, "
                                   f"the pattern is {pattern.shape[1]}x{pattern.shape[0]}")
            wrong = int(np.count_nonzero(np.any(image != pattern, axis=2)))
            if wrong:
                raise DisplayError(
                    f"self-check: {wrong} of {pattern.shape[0] * pattern.shape[1]} pixels differ in the "
                    f"{where} (the display scales, filters or colour-manages frames)",
                    remedy="set the screen's scale to 1 and turn off colour management and night light")
            result[where] = True
        return result

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._call_on_gui(self._teardown, timeout_s=_GUI_CALL_TIMEOUT_S)
        except (DeviceTimeoutError, DisplayError) as e:
            log.warning("secondary display: could not close the window cleanly: %s", e)
        with self._state.condition:
            self._state.lost = self._state.lost or ("the secondary display is closed", "")
            self._state.condition.notify_all()

    # ------------------------------------------------------------------------ internals
    def _teardown(self) -> None:
        widget = self._widget
        if widget is None:
            return
        self._widget = None
        try:
            QtGui.QGuiApplication.instance().screenRemoved.disconnect(self._on_screen_removed)
        except (RuntimeError, TypeError):  # never connected (startup failed early)
            pass
        widget.closing_on_purpose = True
        widget.release_gl()
        widget.close()
        widget.deleteLater()

    @staticmethod
    def _submit(widget, seq: int, frame: np.ndarray) -> None:
        """On the GUI thread: give the widget its next frame (a stale one is skipped)."""
        if widget is not None and not widget.closing_on_purpose:
            widget.set_frame(seq, frame)

    def _on_screen_removed(self, qscreen) -> None:
        if qscreen == self._qscreen:
            with self._state.condition:
                self._state.lost = (f"screen {self.screen.name} was disconnected",
                                    "check the display's cable and power, then restart the station")
                self._state.condition.notify_all()

    def _raise_if_unusable(self) -> None:
        with self._state.condition:
            lost, failure = self._state.lost, self._state.failure
        if self._closed:
            raise DisplayError("the secondary display is closed")
        if lost:
            raise DisplayError(lost[0], remedy=lost[1])
        if failure:
            raise DisplayError(failure)

    def _settle(self) -> None:
        if self.settle_s <= 0:
            return
        if _on_gui_thread():
            deadline = time.monotonic() + self.settle_s
            self._wait_on_gui(lambda: time.monotonic() >= deadline, timeout_s=self.settle_s + 1.0)
        else:
            time.sleep(self.settle_s)

    def _ended(self) -> bool:
        return self._state.lost is not None or self._state.failure is not None

    def _wait(self, done: Callable[[], bool], *, timeout_s: float) -> bool:
        """Wait until ``done()`` (or the window is lost); True if ``done()`` holds at the end."""
        if _on_gui_thread():
            return self._wait_on_gui(done, timeout_s=timeout_s)
        with self._state.condition:
            self._state.condition.wait_for(lambda: done() or self._ended(), timeout=timeout_s)
            return done()

    def _wait_on_gui(self, done: Callable[[], bool], *, timeout_s: float) -> bool:
        """On the GUI thread: run a local event loop (painting, swapping) until ``done()`` or timeout."""
        deadline = time.monotonic() + timeout_s

        def finished() -> bool:
            with self._state.condition:
                return done() or self._ended() or time.monotonic() >= deadline

        if not finished():
            loop = QtCore.QEventLoop()
            poll = QtCore.QTimer()
            poll.setInterval(2)  # ms; the swap is noticed within one interval
            poll.timeout.connect(lambda: finished() and loop.quit())
            poll.start()
            loop.exec()
            poll.stop()
        with self._state.condition:
            return done()

    def _call_on_gui(self, function: Callable, *, timeout_s: float):
        """Run ``function`` on the GUI thread and return its result (re-raising its exception)."""
        if _on_gui_thread():
            return function()
        done = threading.Event()
        box: dict = {}

        def run():
            try:
                box["result"] = function()
            except BaseException as e:  # handed back to the calling thread, re-raised there
                box["error"] = e
            finally:
                done.set()

        self._invoker.call.emit(run)
        if not done.wait(timeout_s):
            raise DeviceTimeoutError(f"the Qt GUI thread did not answer within {timeout_s:g} s")
        if "error" in box:
            raise box["error"]
        return box["result"]


def _qimage_to_rgb(image) -> np.ndarray:
    image = image.convertToFormat(QtGui.QImage.Format.Format_RGB888)
    width, height, stride = image.width(), image.height(), image.bytesPerLine()
    data = np.frombuffer(image.constBits(), np.uint8, count=stride * height).reshape(height, stride)
    return data[:, :width * 3].reshape(height, width, 3).copy()


# --------------------------------------------------------------------------- command line
def _list_screens_main() -> int:
    """Print ``{"platform": ..., "screens": [...]}``: run in a child process by the doctor."""
    _require_qt()
    application = QtGui.QGuiApplication.instance() or QtGui.QGuiApplication([sys.argv[0]])
    print(json.dumps({"platform": application.platformName(),
                      "screens": [screen.to_json() for screen in list_screens()]}))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.hardware.display.qt_display")
    parser.add_argument("--list-screens", action="store_true", help="print the screens Qt sees as JSON")
    args = parser.parse_args(argv)
    if args.list_screens:
        try:
            return _list_screens_main()
        except DisplayError as e:
            print(f"{parser.prog}: {e}", file=sys.stderr)
            return 1
    parser.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
