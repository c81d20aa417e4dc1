"""Clean plates kept with the calibration: photographed while the station is idle, reused by shots.

A clean plate is a photo of a plain matting background (eq 21's ``C_k`` as the camera sees it). It
depends on the background colour, the focus position, the display and the camera, never on the
scene: so the station photographs plates over a grid of motor positions when nobody is waiting
(the kiosk's attract state calls :func:`refresh_plates_when_idle`), and a shot interpolates
between the two grid positions around each layer's position instead of photographing two plates
per layer (half a shot's photos).

What is stored: per background and grid position the camera frame in linear light (the
calibration's response undone), area-averaged over ``factor`` × ``factor`` camera pixels. A plate
only carries slow variations (vignetting, screen non-uniformity, black level): the compositor
low-passes every plate, photographed or stored, by ``PLATE_SMOOTHING_PX`` before matting, far
coarser than the stored sampling. The grid spacing was measured (``make bench``, the shot bench's
plate-grid table): on the realistic virtual rig, linear interpolation between positions
``GRID_SPACING_STEPS`` apart stays far below one plate's camera noise.

When stored plates may no longer describe the rig, the shot photographs its own:

- no grid yet (a fresh station), or one made for another calibration, camera size or
  backgrounds;
- the grid is older than ``max_age_s`` (the display ages and warms up);
- the check at the start of every shot that uses the grid differs from the stored plate there
  by more than ``DRIFT_TOLERANCE`` in any block of the frame (display brightness, warm-up,
  ambient light). The check is the first photographed layer's own photo over background 1,
  compared where the layer shows nothing but the background (beyond its content's blur,
  :func:`empty_area_for_check`): no photo is taken for it. Only where that area is too small
  (a layer that fills the frame) is a check photo of the plain background taken first; it then
  serves as that layer's first plate if the check fails, and in either case falling back costs
  no photo beyond the plates themselves.

Each reason is a sentence for the operator screen and the shot record; the grid is then rebuilt
the next time the station is idle. Files: ``plates.json`` and ``plates-<sha256 prefix>.npz`` in
the calibration folder, written atomically (the ``.npz`` first under its content's name, then the
JSON that refers to it), checked on load (format, version, fingerprint, hash, shapes).
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.compose import kernels
from app.errors import CalibrationError, CancelledError, InvalidParameterError

log = logging.getLogger(__name__)

FORMAT = "bokeh-booth plates"
VERSION = 1
PLATES_FILE = "plates.json"
PLATES_PREFIX = "plates-"
STORE_FACTOR = 8                 # camera px per stored px, each way (area average)
GRID_SPACING_STEPS = 600         # measured (module docstring): interpolation error << camera noise
DRIFT_TOLERANCE = 0.01           # largest relative block difference of a check photo vs the grid
CHECK_BLOCKS = (4, 3)            # the check compares block means over the picture (x, y): each averages
                                 # so many pixels that camera noise stays far below the tolerance
DEFAULT_MAX_AGE_S = 4 * 3600.0
# Checking on a layer's own photo (no check photo): its empty area must cover so much of the
# picture, and so many of the blocks at least so much of each (a drift of the display or the light
# is broad: a few well-covered blocks see it; noise in a block's mean stays far under the tolerance).
MIN_EMPTY_SHARE = 0.1
MIN_BLOCK_SHARE = 0.25
MIN_CHECK_BLOCKS = 3


def reduce_plate(linear: np.ndarray, factor: int = STORE_FACTOR) -> np.ndarray:
    """A linear camera frame (H×W×3 float32) area-averaged over ``factor`` × ``factor`` pixels."""
    height, width = linear.shape[:2]
    return cv2.resize(np.ascontiguousarray(linear, np.float32), (max(1, width // factor), max(1, height // factor)),
                      interpolation=cv2.INTER_AREA)


def linearised_plate(response, pixels: np.ndarray, factor: int = STORE_FACTOR) -> np.ndarray:
    """A camera photo (H×W×3 ``uint8``) linearised by ``response`` and area-averaged over
    ``factor`` × ``factor`` pixels in one pass (:func:`app.compose.kernels.linearise_reduced`):
    :func:`reduce_plate` of the linear frame without making it (a 3008 × 2000 frame's float copy
    took 0.2-0.46 s of the shot's first layer, in numpy)."""
    pixels = np.asarray(pixels)
    if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3:
        raise InvalidParameterError(f"camera pixels must be uint8 H×W×3, got {pixels.dtype} {pixels.shape}")
    height, width = pixels.shape[:2]
    return kernels.linearise_reduced(np.ascontiguousarray(pixels), response.lut,
                                     (max(1, width // factor), max(1, height // factor)))


def camera_from_stored(factor: int, camera_size: tuple[int, int], stored_shape: tuple[int, int]) -> np.ndarray:
    """Homography from stored-plate pixel coordinates to camera pixel coordinates (pixel centres:
    ``x_camera = (x_stored + 0.5) * W / w - 0.5``)."""
    sx = camera_size[0] / stored_shape[1]
    sy = camera_size[1] / stored_shape[0]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class PlateGrid:
    """Stored plates: ``plates[b, g]`` is background ``b``'s plate at ``positions_steps[g]``."""

    positions_steps: np.ndarray          # (G,) increasing motor positions, each approached from below
    backgrounds: tuple                   # the two linear display colours
    plates: np.ndarray                   # (2, G, h, w, 3) float32, linear camera values
    factor: int
    camera_size: tuple[int, int]         # (width, height) of the camera's photos
    calibration_id: str
    created: float                       # Unix time

    def __post_init__(self):
        positions = np.asarray(self.positions_steps, np.float64)
        plates = np.asarray(self.plates, np.float32)
        if positions.ndim != 1 or positions.size < 2 or (np.diff(positions) <= 0).any():
            raise InvalidParameterError(f"plate positions must be at least 2 increasing steps, got {positions.tolist()}")
        if plates.ndim != 5 or plates.shape[:2] != (2, positions.size) or plates.shape[4] != 3:
            raise InvalidParameterError(f"plates must be (2, {positions.size}, h, w, 3), got shape {plates.shape}")
        if not np.isfinite(plates).all():
            raise InvalidParameterError("plates contain NaN or infinity")
        object.__setattr__(self, "positions_steps", positions)
        object.__setattr__(self, "plates", plates)
        object.__setattr__(self, "backgrounds", tuple(tuple(float(v) for v in b) for b in self.backgrounds))
        object.__setattr__(self, "camera_size", (int(self.camera_size[0]), int(self.camera_size[1])))

    def plate_at(self, background_index: int, steps: float) -> np.ndarray:
        """Background ``background_index``'s plate at motor position ``steps``: linear
        interpolation between the neighbouring grid positions (clamped at the grid's ends)."""
        positions = self.positions_steps
        s = float(np.clip(steps, positions[0], positions[-1]))
        upper = int(np.clip(np.searchsorted(positions, s), 1, positions.size - 1))
        lower = upper - 1
        t = np.float32((s - positions[lower]) / (positions[upper] - positions[lower]))
        a, b = self.plates[background_index, lower], self.plates[background_index, upper]
        return a + t * (b - a)

    def unsuitable_because(self, *, backgrounds, calibration_id: str, camera_size, now: float,
                           max_age_s: float) -> str | None:
        """Why this grid cannot serve a shot, or None."""
        wanted = tuple(tuple(round(float(v), 6) for v in b) for b in backgrounds)
        if tuple(tuple(round(v, 6) for v in b) for b in self.backgrounds) != wanted:
            return "the stored clean plates are for other matting backgrounds"
        if self.calibration_id != calibration_id:
            return "the stored clean plates were made before the last calibration"
        if tuple(camera_size) != self.camera_size:
            return (f"the stored clean plates are for {self.camera_size[0]}x{self.camera_size[1]} photos, the camera "
                    f"now gives {camera_size[0]}x{camera_size[1]}")
        age = now - self.created
        if age > max_age_s:
            return f"the stored clean plates are {age / 3600:.1f} h old (at most {max_age_s / 3600:.1f} h)"
        return None


def grid_positions(max_steps: int, *, spacing_steps: int = GRID_SPACING_STEPS) -> np.ndarray:
    """Grid positions over the whole focus travel ``0..max_steps``, at most ``spacing_steps`` apart."""
    if max_steps <= 0 or spacing_steps <= 0:
        raise InvalidParameterError(f"need a positive travel and spacing, got {max_steps}, {spacing_steps}")
    count = max(2, int(np.ceil(max_steps / spacing_steps)) + 1)
    return np.round(np.linspace(0, max_steps, count)).astype(np.int64)


def drift(check: np.ndarray, stored: np.ndarray, *, output_from_stored: np.ndarray,
          output_size: tuple[int, int], where: np.ndarray | None = None) -> float:
    """The largest relative difference between block means of a check plate and the stored plate
    (both reduced as stored) over the part of the frame the picture covers (``output_from_stored``
    maps it onto the output frame of ``output_size``): the channel sum, since a dark channel of
    a background is mostly black level and quantisation.

    ``where`` (output frame, bool): compare only there (a layer's photo where it shows nothing but
    the background, :func:`empty_area_for_check`); blocks with less than
    :data:`MIN_BLOCK_SHARE` of it are left out."""
    from app.compose.registration import warp_to_output

    if check.shape != stored.shape:
        raise InvalidParameterError(f"check plate {check.shape} and stored plate {stored.shape} differ in shape")
    width, height = output_size
    small = (max(CHECK_BLOCKS[0], width // 4), max(CHECK_BLOCKS[1], height // 4))
    # Warped at a quarter of the output's size: the blocks average far more than that anyway.
    quarter = np.diag([small[0] / width, small[1] / height, 1.0]) @ np.asarray(output_from_stored, np.float64)
    a, b = (warp_to_output(np.ascontiguousarray(p.sum(axis=2), np.float32), quarter, small) for p in (check, stored))
    if where is None:
        use = np.ones(CHECK_BLOCKS[::-1], bool)
    else:
        if where.shape != (height, width):
            raise InvalidParameterError(f"the check area {where.shape} is not the output frame's ({height}, {width})")
        # A quarter pixel counts only if all of it is in the area.
        inside = (cv2.resize(where.astype(np.float32), small, interpolation=cv2.INTER_AREA) > 1.0 - 1e-6).astype(np.float32)
        a, b = a * inside, b * inside
        use = cv2.resize(inside, CHECK_BLOCKS, interpolation=cv2.INTER_AREA) >= MIN_BLOCK_SHARE
        if not use.any():
            return float("inf")
    a, b = (cv2.resize(p, CHECK_BLOCKS, interpolation=cv2.INTER_AREA) for p in (a, b))
    if not (b[use] > 0).all():
        return float("inf")
    return float(np.max(np.abs(a[use] / b[use] - 1.0)))


def empty_area_for_check(support: np.ndarray, *, camera_px_per_output_px: float,
                         factor: int = STORE_FACTOR) -> np.ndarray | None:
    """Where a layer's photo shows only its background, far enough from the layer's content
    (``support``: output frame, nonzero where the layer can have light, its blur included,
    :func:`app.shoot.fidelity.layer_support_mask`) that the stored plates' area average over
    ``factor`` camera pixels and the check's warp do not reach it: a bool mask, or None where it
    covers less than :data:`MIN_EMPTY_SHARE` of the picture or fewer than
    :data:`MIN_CHECK_BLOCKS` blocks (a check photo is then needed)."""
    height, width = support.shape
    # The reduction spreads content by half its block (factor camera px), the quarter-size warp
    # by 4 output px: both, and a pixel more, away from anything the layer shows.
    margin = int(np.ceil(factor / max(camera_px_per_output_px, 1e-6) + 4 + 1))
    content = (np.asarray(support) > 0).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1,) * 2)
    empty = cv2.dilate(content, kernel) == 0
    if empty.mean() < MIN_EMPTY_SHARE:
        return None
    small = (max(CHECK_BLOCKS[0], width // 4), max(CHECK_BLOCKS[1], height // 4))
    inside = (cv2.resize(empty.astype(np.float32), small, interpolation=cv2.INTER_AREA) > 1.0 - 1e-6).astype(np.float32)
    blocks = cv2.resize(inside, CHECK_BLOCKS, interpolation=cv2.INTER_AREA) >= MIN_BLOCK_SHARE
    return empty if int(blocks.sum()) >= MIN_CHECK_BLOCKS else None


# --------------------------------------------------------------------------- persistence

def _fingerprint(calibration_id: str, camera_size) -> str:
    return f"{calibration_id}:{int(camera_size[0])}x{int(camera_size[1])}"


def save_grid(folder: Path | str, grid: PlateGrid) -> Path:
    """Write ``grid`` into ``folder`` atomically; returns the JSON file's path."""
    from app.io.atomic import storage_error_from_os_error, write_bytes_atomic, write_json_atomic

    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise storage_error_from_os_error(e, action="create the calibration folder", path=folder) from e
    buffer = io.BytesIO()
    np.savez_compressed(buffer, plates=grid.plates, positions_steps=grid.positions_steps)
    data = buffer.getvalue()
    digest = hashlib.sha256(data).hexdigest()
    name = f"{PLATES_PREFIX}{digest[:16]}.npz"
    write_bytes_atomic(folder / name, data)
    document = {"format": FORMAT, "version": VERSION, "created": grid.created,
                "fingerprint": _fingerprint(grid.calibration_id, grid.camera_size),
                "calibration_id": grid.calibration_id, "camera_size": list(grid.camera_size),
                "factor": grid.factor, "backgrounds": [list(b) for b in grid.backgrounds],
                "positions_steps": grid.positions_steps.tolist(), "shape": list(grid.plates.shape),
                "file": name, "sha256": digest}
    path = folder / PLATES_FILE
    write_json_atomic(path, document)
    for stale in folder.glob(f"{PLATES_PREFIX}*.npz"):
        if stale.name != name:
            try:
                stale.unlink()
            except OSError:
                pass   # never referenced again: harmless
    return path


def load_grid(folder: Path | str) -> PlateGrid | None:
    """The stored grid in ``folder``; None if there is none. A damaged or foreign file is a
    :class:`~app.errors.CalibrationError` naming it (the caller then rebuilds)."""
    folder = Path(folder)
    path = folder / PLATES_FILE
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError) as e:
        raise CalibrationError(f"the clean-plate file {path} is damaged: {e}", remedy="it is rebuilt when idle") from e
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise CalibrationError(f"{path} is not a Bokeh Booth clean-plate file", remedy="it is rebuilt when idle")
    if document.get("version") != VERSION:
        raise CalibrationError(f"{path}: clean-plate version {document.get('version')!r}, this software reads {VERSION}",
                               remedy="it is rebuilt when idle")
    try:
        name = str(document["file"])
        if "/" in name or name.startswith("."):
            raise CalibrationError(f"{path} refers to a file outside its folder: {name!r}", remedy="it is rebuilt when idle")
        data = (folder / name).read_bytes()
        if hashlib.sha256(data).hexdigest() != document["sha256"]:
            raise CalibrationError(f"the clean plates {folder / name} are damaged (checksum differs)",
                                   remedy="they are rebuilt when idle")
        with np.load(io.BytesIO(data)) as archive:
            plates = np.asarray(archive["plates"], np.float32)
            positions = np.asarray(archive["positions_steps"], np.float64)
        if list(plates.shape) != list(document["shape"]) or positions.tolist() != list(document["positions_steps"]):
            raise CalibrationError(f"the clean plates in {folder / name} do not match {path}", remedy="rebuilt when idle")
        grid = PlateGrid(positions, tuple(tuple(b) for b in document["backgrounds"]), plates, int(document["factor"]),
                         tuple(document["camera_size"]), str(document["calibration_id"]), float(document["created"]))
    except CalibrationError:
        raise
    except (OSError, KeyError, TypeError, ValueError, InvalidParameterError) as e:
        raise CalibrationError(f"the clean-plate file {path} is damaged: {e}", remedy="it is rebuilt when idle") from e
    if document.get("fingerprint") != _fingerprint(grid.calibration_id, grid.camera_size):
        raise CalibrationError(f"{path}: fingerprint does not match its content", remedy="it is rebuilt when idle")
    return grid


# --------------------------------------------------------------------------- the station's keeper

class PlateKeeper:
    """A station's stored plates: which grid there is, whether it may serve a shot, rebuilding it.

    ``folder`` None keeps the grid in memory only (a virtual station made for one run).
    ``wall_clock`` gives the Unix time the age is measured on.
    """

    def __init__(self, folder: Path | str | None = None, *, max_age_s: float = DEFAULT_MAX_AGE_S,
                 spacing_steps: int = GRID_SPACING_STEPS, enabled: bool = True, wall_clock=time.time):
        if not max_age_s > 0:
            raise InvalidParameterError(f"the plates' maximum age must be positive, got {max_age_s!r}")
        self.folder = None if folder is None else Path(folder)
        self.max_age_s = float(max_age_s)
        self.spacing_steps = int(spacing_steps)
        self.enabled = enabled
        self.wall_clock = wall_clock
        self.grid: PlateGrid | None = None
        self.stale_reason: str | None = None     # set by a failed check: rebuild when idle
        self.last_problem = "no clean plates have been photographed on this station yet"
        self._lock = threading.Lock()
        if self.folder is not None:
            try:
                self.grid = load_grid(self.folder)
            except CalibrationError as e:
                log.warning("%s; the shots photograph their own until it is rebuilt", e)
                self.last_problem = str(e)

    def usable_grid(self, station, backgrounds) -> tuple[PlateGrid | None, str | None]:
        """(the grid, None) if it may serve a shot (subject to the check photo), else (None, why)."""
        if not self.enabled:
            return None, "reusing clean plates is turned off ([shot] reuse_plates)"
        with self._lock:
            grid, stale = self.grid, self.stale_reason
        if stale:
            return None, stale
        if grid is None:
            return None, self.last_problem
        reason = grid.unsuitable_because(backgrounds=backgrounds, calibration_id=station.calibration.calibration_id,
                                         camera_size=station.camera_size(), now=self.wall_clock(),
                                         max_age_s=self.max_age_s)
        return (None, reason) if reason else (grid, None)

    def mark_stale(self, reason: str) -> None:
        with self._lock:
            self.stale_reason = reason
        log.warning("clean plates: %s; they are rebuilt when the station is idle", reason)

    def needs_refresh(self, station, backgrounds) -> str | None:
        if not self.enabled:
            return None
        return self.usable_grid(station, backgrounds)[1]

    def refresh(self, station, backgrounds, *, cancel: threading.Event | None = None, on_progress=None) -> PlateGrid:
        """Photograph the grid now (the caller holds ``station.lock``) and keep it (and store it,
        with a folder). ``on_progress(done, total)`` after each photo; ``cancel`` stops between
        photos (a :class:`~app.errors.CancelledError`; the old grid stays)."""
        grid = photograph_grid(station, backgrounds, spacing_steps=self.spacing_steps, cancel=cancel,
                               on_progress=on_progress, created=self.wall_clock())
        if self.folder is not None:
            save_grid(self.folder, grid)
        with self._lock:
            self.grid, self.stale_reason = grid, None
        log.info("clean plates: %d positions x 2 backgrounds photographed", grid.positions_steps.size)
        return grid


def plain_frame(display_size: tuple[int, int], background_linear) -> np.ndarray:
    """A whole display frame of one linear colour, encoded for the display (a new array)."""
    return _plain_frame(tuple(int(v) for v in display_size), tuple(float(v) for v in np.ravel(background_linear))).copy()


@functools.lru_cache(maxsize=4)
def _plain_frame(display_size: tuple[int, int], background_linear: tuple[float, ...]) -> np.ndarray:
    # Made once per colour (a shot shows two, on every layer's frames): filling a frame by
    # broadcasting a pixel costs ten times a copy of it (20 ms against 2 ms at 1920 × 1080).
    from app.colour import linear_to_srgb8

    dw, dh = display_size
    frame = np.empty((dh, dw, 3), np.uint8)
    frame[:] = linear_to_srgb8(np.asarray(background_linear, np.float32))
    frame.setflags(write=False)
    return frame


def photograph_plate(station, background_linear) -> np.ndarray:
    """One plain-background photo at the current focus: linear, reduced as stored."""
    station.display.show(plain_frame(station.display.size, background_linear))
    return linearised_plate(station.calibration.response, station.camera.capture().pixels)


def photograph_grid(station, backgrounds, *, spacing_steps: int = GRID_SPACING_STEPS,
                    cancel: threading.Event | None = None, on_progress=None, created: float | None = None) -> PlateGrid:
    """Photograph both backgrounds at every grid position, each approached from below (as a shot
    approaches its layers: the backlash is taken up the same way)."""
    focus_map = station.calibration.focus_map
    max_steps = int(getattr(focus_map, "max_steps", station.focus.limits.max_steps))
    positions = grid_positions(max_steps, spacing_steps=spacing_steps)
    station.prepare(cancel=cancel)
    start = max(0, int(positions[0]) - focus_map.approach_margin_steps)
    if station.focus.position > start:
        station.focus.move_and_wait(start, cancel=cancel)
    plates = None
    total = 2 * positions.size
    done = 0
    try:
        for g, steps in enumerate(positions):
            station.focus.move_and_wait(int(steps), cancel=cancel)
            for b, background in enumerate(backgrounds):
                if cancel is not None and cancel.is_set():
                    raise CancelledError("photographing the clean plates was interrupted")
                reduced = photograph_plate(station, background)
                if plates is None:
                    plates = np.empty((2, positions.size, *reduced.shape), np.float32)
                plates[b, g] = reduced
                done += 1
                if on_progress is not None:
                    on_progress(done, total)
    except BaseException as error:
        station.make_safe(error)
        raise
    station.make_safe()
    return PlateGrid(positions, tuple(backgrounds), plates, STORE_FACTOR, station.camera_size(),
                     station.calibration.calibration_id, time.time() if created is None else created)


def refresh_plates_when_idle(station, backgrounds, *, cancel: threading.Event | None = None, on_progress=None) -> str:
    """The idle hook (the kiosk calls it in its attract state, in a worker thread): rebuild the
    station's plate grid if it needs it and no shot is running. Returns what it did, for the log:
    ``"refreshed: <why>"``, ``"up to date"``, ``"busy"`` (a shot holds the station) or
    ``"disabled"``."""
    keeper = getattr(station, "plates", None)
    if keeper is None or not keeper.enabled:
        return "disabled"
    reason = keeper.needs_refresh(station, backgrounds)
    if reason is None:
        return "up to date"
    if not station.lock.acquire(blocking=False):
        return "busy"
    try:
        keeper.refresh(station, backgrounds, cancel=cancel, on_progress=on_progress)
    finally:
        station.lock.release()
    return f"refreshed: {reason}"


__all__ = ["PlateGrid", "PlateKeeper", "refresh_plates_when_idle", "photograph_grid", "save_grid", "load_grid",
           "drift", "empty_area_for_check", "reduce_plate", "linearised_plate", "grid_positions", "DRIFT_TOLERANCE", "GRID_SPACING_STEPS", "STORE_FACTOR"]
