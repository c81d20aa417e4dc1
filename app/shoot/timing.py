"""How long the rest of a shot will take: the devices' timing model, step by step.

The shooting screen's "about N s left" comes from here. A shot is a sequence of photos; each
costs (HARDWARE-NOTES, :class:`~app.hardware.camera.base.CameraTiming`)

- without overlap: display settle + shutter lag + exposure + download, plus each layer's
  focus move;
- with overlap (a buffered camera body, a display that says when it has settled, the focus
  motor independent of both): shutter lag + exposure + the longest of the previous photo's
  download, the display's settle and, at a layer's first photo, the focus move; the last photo's
  download is waited for at the end;
- a highlight bracket frame (issue 12, :mod:`app.shoot.highlights`) is taken at ``T`` times the
  exposure and sequentially: it waits for the previous download and its frame's settle, then
  costs shutter lag + ``T`` x exposure + its own download, so nothing overlaps it. Each scheduled
  :class:`PhotoStep` carries that exposure factor and whether it overlaps.

Focus moves are the Tic's trapezoidal profile (its configured speed and acceleration) over the
known distances between the layers' positions; the download is the configured overhead plus the
file size over the rate, the size being the last photo's (or the previous shot's, or an estimate
per pixel before any). On a clock that runs in real time the host's rendering between layers is
added where it is not hidden behind the download.

On the virtual rig in real time the visitor waits for the host as well as for the modelled devices:
where the host's work (the camera simulation, rendering) takes longer than the device time it runs
behind, the shot takes longer than modelled (69 s instead of 21 s at full size on a loaded 2-core
machine). The session then measures, from the photos taken so far, how much longer than modelled
each photo took on the host beyond its layer's rendering (:meth:`ShotTimer.saw_host_excess`: the
camera simulation, compositing beside it) and the estimate adds that to every photo still to take,
the rendering per layer as before, and the render of each digital in-focus layer still to come
(issue 12: at twice the output's size and the mean of several jittered views, several times a
photographed layer's render; :data:`DIGITAL_RENDER_FACTOR` and :data:`DIGITAL_VIEW_FACTOR` until
one is measured); the next shot starts from the last one's figures.

A layer's host time is its render and the frames made from it before its first frame goes up
(the highlight split, the support mask, the canvases); the first photographed layer's one-time
set-up (render targets, the facing and seam maps, compiled code) is timed apart, so the mean of
the layers so far is not inflated by it. A shot of a look the station kept
(:mod:`app.shoot.looks`) knows more: each layer's host time and highlight frames from the look's
last shot, which it takes for the layers still to come instead of that mean (a far layer, which
draws the room behind everything, takes several times a near one's) and of the pin-hole image's
guess at the brackets. Without them, a layer the pin-hole image expects to take highlight frames
counts :data:`BRACKET_HOST_FACTOR` of that mean more until it is rendered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DEFAULT_BYTES_PER_PX = 0.08      # a JPEG of the dark, blurred layer photos, before any is measured
DEFAULT_SETTLE_S = 0.117         # a frame at 60 Hz and 0.1 s of panel response
DEFAULT_MOVE_S = 0.25            # a focus drive without a motion model (the libcamera lens)
HOMING_ESTIMATE_S = 0.6          # homing depends on where the motor stood: a typical figure
PRIOR_PHOTOS = 4                 # the last shot's host lag counts as this many of this shot's photos
#: A digital in-focus layer's render against a photographed layer's host time, until one is
#: measured: DIGITAL_RENDER_FACTOR for its first view and DIGITAL_VIEW_FACTOR for each further
#: jittered view (``digital_jitter_views``; the views are summed on the GPU, the depth, blur and
#: set-up are paid once). Measured on a fresh station's first shot in real time, room-spheres at
#: 1203 × 800, two shots each: 3.2 and 3.4 at 1 view, 7.2 and 8.1 at 8 views.
DIGITAL_RENDER_FACTOR = 3.3
DIGITAL_VIEW_FACTOR = 0.6
#: A layer expected to take highlight frames, until it is rendered: its host time is a plain layer's
#: and this many more, for its highlight split and frames (and bracketed layers lie far, where
#: renders cost more). Measured against the mean of a shot's plain layers at 1203 × 800: 1.65
#: (room-spheres), 1.8, 2.1 and 2.6 (still-life), 6.6 (night-street's ladder of frames).
BRACKET_HOST_FACTOR = 1.7


def trapezoid_move_s(distance_steps: float, *, max_speed_steps_s: float, max_accel_steps_s2: float,
                     poll_interval_s: float = 0.0) -> float:
    """Time of a rest-to-rest move with a trapezoidal (or triangular) speed profile, plus half a
    poll interval on average for the driver to see that it arrived."""
    d = abs(float(distance_steps))
    if d == 0:
        return 0.0
    v, a = float(max_speed_steps_s), float(max_accel_steps_s2)
    if d < v * v / a:
        t = 2.0 * math.sqrt(d / a)
    else:
        t = d / v + v / a
    return t + 0.5 * poll_interval_s


@dataclass
class PhotoStep:
    layer_number: int
    first_of_layer: bool
    move_steps: float            # the focus move before it (first of a layer)
    exposure_factor: float = 1.0  # times the shot's exposure (a highlight bracket's T)
    overlapped: bool = True       # False: taken after the previous download, its own download waited for
    rendered: bool = False        # the layer's render is done (the host's time for it is spent)
    settled: bool = False         # its frame went up during the focus move, which is done: no settle left
    plain: bool = False           # a plain frame (a clean plate, a check photo): its host lag is plain_share's
    brackets_expected: bool = False  # (first of a layer) expected to take highlight frames, not yet rendered


class ShotTimer:
    """Predicts the remaining time of a shot from the photos still to take."""

    def __init__(self, station, *, overlap: bool, render_ahead: bool = False, digital_views: int = 1):
        self.station = station
        self.digital_factor = DIGITAL_RENDER_FACTOR + DIGITAL_VIEW_FACTOR * max(0, int(digital_views) - 1)
        timing = getattr(station, "camera_timing", None)
        from app.hardware.camera.base import CameraTiming

        self.timing = timing or CameraTiming()
        # Overlap only where the devices do it: a camera that implements the buffered capture
        # (the virtual one; the gphoto2 and libcamera backends capture one after another) and a
        # display that says when it will have settled without waiting.
        from app.hardware.camera.base import Camera
        from app.hardware.display.base import Display

        camera_overlaps = type(station.camera).capture_overlapped is not Camera.capture_overlapped
        display_overlaps = type(station.display).show_nowait is not Display.show_nowait
        self.overlap = overlap and self.timing.buffered and camera_overlaps and display_overlaps
        display = station.display
        model = getattr(display, "model", None)
        self.settle_s = (model.frame_s + model.settle_s) if model is not None else float(
            getattr(display, "settle_s", DEFAULT_SETTLE_S))
        virtual = getattr(station, "virtual", None)
        self.exposure_s = virtual.model.sensor.shutter_s if virtual is not None else 1.0 / 30.0
        self.file_bytes = getattr(station, "typical_file_bytes", None)
        self.realtime = getattr(station.clock, "realtime", True)
        self.host_render_s: list[float] = []
        # A kept look's layers (app.shoot.looks): what each layer's render took in the look's last
        # shot, by layer number. Layers are rendered front to back and a far one, which draws the
        # room behind everything, takes several times a near one's: the mean of the layers rendered
        # so far would promise too early an end (by 10 % on the shot benchmark's look).
        self.layer_render_s: dict[int, float] = {}
        # Until this shot has measured its own, the last shot's (virtual rig in real time only).
        self.host_excess_per_photo: float | None = getattr(station, "host_excess_per_photo", None)
        self._prior_excess = self.host_excess_per_photo
        # The virtual camera simulates a plain frame faster than one with content (no
        # convolution, a small file): its share of the excess (measured when the station opened).
        self.plain_share: float = float(getattr(station, "host_plain_share", 1.0) or 1.0)
        self.digital_render_s: float | None = getattr(station, "digital_render_s", None)
        # The session makes the next layer before a layer's last photo (PerformanceOptions.render_ahead).
        self.render_ahead = render_ahead

    # -- what is measured along the way ---------------------------------------------------
    def saw_photo(self, frame) -> None:
        size = frame.metadata.get("file_bytes") if getattr(frame, "metadata", None) else None
        if size:
            self.file_bytes = float(size)
            self.station.typical_file_bytes = float(size)

    def saw_render(self, wall_s: float) -> None:
        self.host_render_s.append(wall_s)

    def saw_digital_render(self, wall_s: float) -> None:
        self.digital_render_s = wall_s
        self.station.digital_render_s = wall_s

    def saw_host_excess(self, host_s: float, modelled_s: float, photos: int, plain: int = 0) -> None:
        """A virtual rig in real time took ``host_s`` on the host (its rendering left out) for
        ``photos`` photos (``plain`` of them plain) that the model says take ``modelled_s``: the
        excess per photo with content (a plain one counts as ``plain_share`` of one) is added to
        those still to take."""
        if photos > 0:
            # One photo's lag swings with the load; the last shot's figure steadies the first few.
            excess, weight = host_s - modelled_s, float(photos - plain) + self.plain_share * plain
            if self._prior_excess is not None:
                excess, weight = excess + PRIOR_PHOTOS * self._prior_excess, weight + PRIOR_PHOTOS
            self.host_excess_per_photo = max(0.0, excess / weight)
            self.station.host_excess_per_photo = self.host_excess_per_photo

    # -- the model ------------------------------------------------------------------------
    def _layer_s(self, photo: PhotoStep, host: float) -> float:
        """A layer's host time before its first frame (real time only): the look's last shot's
        figure for it, else the mean of this shot's layers so far (:data:`BRACKET_HOST_FACTOR` more
        for a layer expected to take highlight frames)."""
        if not self.realtime:
            return 0.0
        known = self.layer_render_s.get(photo.layer_number)
        if known is not None:
            return known
        return host * (1.0 + BRACKET_HOST_FACTOR) if photo.brackets_expected else host

    def download_s(self) -> float:
        size = self.file_bytes
        if size is None:
            width, height = self.station.camera_size()
            size = DEFAULT_BYTES_PER_PX * width * height
        return self.timing.download_s(size)

    def move_s(self, distance_steps: float) -> float:
        motion = getattr(self.station.focus, "motion", None)
        if motion is None:
            return DEFAULT_MOVE_S if distance_steps else 0.0
        return trapezoid_move_s(distance_steps, max_speed_steps_s=motion.max_speed_steps_s,
                                max_accel_steps_s2=motion.max_accel_steps_s2,
                                poll_interval_s=getattr(self.station.focus, "_poll_interval_s", 0.0))

    def remaining_s(self, photos: list[PhotoStep], *, download_pending: bool, homing: bool = False,
                    approach_steps: float = 0.0, digital_layers: int = 0,
                    digital_numbers: tuple[int, ...] | None = None, digital_thread=None) -> float:
        """The time from now to the end of the last download, for ``photos`` still to take and
        ``digital_layers`` still to render (host time, counted on a clock that runs in real time).
        ``download_pending``: the previous photo is still downloading (its time is counted once).

        With ``render_ahead`` (the session's, :class:`app.shoot.performance.PerformanceOptions`)
        the host work of the next layer, and of the digital layers before it (``digital_numbers``:
        their layer numbers, where known), is made before a layer's last photo: it overlaps that
        photo's settle and the previous photo's download. Only the first layer still to render
        (the host makes it before any photo left) and the digital layers before it are waited
        for apart. ``digital_thread``: the :class:`app.shoot.digital_thread.DigitalLayerThread`
        making this shot's other digital layers beside the photos (not counted in
        ``digital_layers``): the shot ends no earlier than it does."""
        lag = self.timing.shutter_lag_s
        download = self.download_s()
        host = (sum(self.host_render_s) / len(self.host_render_s)) if (self.realtime and self.host_render_s) else 0.0
        total = (HOMING_ESTIMATE_S if homing else 0.0) + self.move_s(approach_steps)
        if self.host_excess_per_photo is not None:
            total += self.host_excess_per_photo * sum(self.plain_share if photo.plain else 1.0 for photo in photos)
        # A digital layer's render: the last one measured, else the prior from a photographed layer's.
        digital = self.digital_render_s if self.digital_render_s is not None else self.digital_factor * host
        ahead = self.render_ahead and digital_numbers is not None and self.realtime
        if self.realtime and digital_layers and not ahead:
            total += digital_layers * digital
        pending = download_pending and self.overlap
        for i, photo in enumerate(photos):
            move = self.move_s(photo.move_steps) if photo.first_of_layer else 0.0
            render = self._layer_s(photo, host) if photo.first_of_layer and not photo.rendered else 0.0
            if ahead:
                following = photos[i + 1] if i + 1 < len(photos) else None
                if i == 0:
                    # The digital layers before this photo's layer are made before it.
                    total += digital * sum(1 for n in digital_numbers if n < photo.layer_number)
                if i > 0 and photo.first_of_layer:
                    render = 0.0        # made before the previous layer's last photo
                if following is None:
                    # The last photo: the digital layers after it are made before it.
                    render_next = digital * sum(1 for n in digital_numbers if n > photo.layer_number)
                elif following.first_of_layer:
                    render_next = self._layer_s(following, host) if not following.rendered else 0.0
                    render_next += digital * sum(1 for n in digital_numbers
                                                 if photo.layer_number < n < following.layer_number)
                else:
                    render_next = 0.0
            else:
                render_next = 0.0
            settle = 0.0 if photo.settled else self.settle_s
            exposure = lag + photo.exposure_factor * self.exposure_s
            if self.overlap and not photo.overlapped:
                # Sequential (a highlight bracket): the previous download and the frame's settle
                # (and a layer's focus move) first, then the exposure and its own download.
                waits = [settle + render, move + render, render_next]
                if pending:
                    waits.append(download)
                total += max(waits) + exposure + download
                pending = False
            elif self.overlap:
                waits = [settle + render, move + render, render_next]
                if pending:
                    waits.append(download)
                total += exposure + max(waits)
                pending = True
            else:
                total += render + render_next + move + settle + exposure + download
        if pending:
            total += download
        if self.realtime and digital_thread is not None:
            total = max(total, digital_thread.left_s(digital))
        return total


__all__ = ["ShotTimer", "PhotoStep", "trapezoid_move_s"]
