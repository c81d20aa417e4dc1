"""Persisting a station's calibration: one JSON file and, for a gain map, one ``.npz`` beside it.

Layout of the calibration folder (the data directory's ``calibration/`` by default):

- ``calibration.json``: ``format``, ``version`` (:data:`VERSION`), ``created`` (UTC, ISO 8601),
  ``fingerprint`` (:func:`app.shoot.calibration.rig_fingerprint`: what the calibration is valid
  for), the homography, the camera response (3×256), black level, the focus map (a measured
  table or the thin-lens model), ``source``, ``extra`` and the calibration's ``report``.
- ``gain-<sha256 prefix>.npz``: the gain map (H×W float32) when it is a map, named by its
  content and referenced from the JSON with its full SHA-256.

Both are written atomically (:mod:`app.io.atomic`); the ``.npz`` first, under a new name,
then the JSON that refers to it, then stale ``gain-*.npz`` files are removed. A crash at any
point leaves either the old calibration or the new one readable, never a mix.

Loading checks the format, the version, the shapes and the gain file's hash; anything wrong is
a :class:`~app.errors.CalibrationError` that names the file and asks for recalibration. With
``fingerprint=``, a calibration made for another rig is refused the same way.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from app.compose.photometry import CameraResponse
from app.errors import BokehBoothError, CalibrationError, InvalidParameterError
from app.io.atomic import storage_error_from_os_error, write_bytes_atomic, write_json_atomic
from app.shoot.calibration import MeasuredFocusMap, RigCalibration, ThinLensFocusMap

FORMAT = "bokeh-booth calibration"
VERSION = 1
CALIBRATION_FILE = "calibration.json"
GAIN_PREFIX = "gain-"
REMEDY = "run `python -m app calibrate`"


@dataclass
class StoredCalibration:
    calibration: RigCalibration
    fingerprint: str
    version: int
    created: str
    path: Path
    report: dict = field(default_factory=dict)


def _focus_map_to_dict(focus_map) -> dict:
    if isinstance(focus_map, MeasuredFocusMap):
        return focus_map.to_dict()
    if isinstance(focus_map, ThinLensFocusMap):
        return {"kind": "thin-lens", **dataclasses.asdict(focus_map)}
    raise InvalidParameterError(f"cannot store a focus map of type {type(focus_map).__name__}")


def _focus_map_from_dict(data: dict):
    kind = data.get("kind")
    if kind == "measured":
        return MeasuredFocusMap.from_dict(data)
    if kind == "thin-lens":
        return ThinLensFocusMap(focal_mm=float(data["focal_mm"]), steps_per_mm=float(data["steps_per_mm"]),
                                backlash_steps=int(data["backlash_steps"]), max_steps=int(data["max_steps"]))
    raise InvalidParameterError(f"unknown focus map kind {kind!r}")


def _npz_bytes(gain: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, gain=np.ascontiguousarray(gain, np.float32))
    return buffer.getvalue()


def save_calibration(folder: Path | str, calibration: RigCalibration, *, fingerprint: str, report: dict | None = None,
                     created: datetime | None = None) -> Path:
    """Write ``calibration`` into ``folder`` (created if needed); returns the JSON file's path."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise storage_error_from_os_error(e, action="create the calibration folder", path=folder) from e
    gain = np.asarray(calibration.gain)
    if gain.ndim == 0:
        gain_entry: dict | float = float(gain)
        gain_name = None
    else:
        gain = gain.astype(np.float32)
        data = _npz_bytes(gain)
        digest = hashlib.sha256(data).hexdigest()
        gain_name = f"{GAIN_PREFIX}{digest[:16]}.npz"
        write_bytes_atomic(folder / gain_name, data)
        gain_entry = {"file": gain_name, "sha256": digest, "shape": list(gain.shape)}
    when = (created or datetime.now(timezone.utc)).astimezone(timezone.utc)
    document = {
        "format": FORMAT, "version": VERSION, "created": when.isoformat(timespec="seconds"),
        "fingerprint": fingerprint,
        "camera_from_display": np.asarray(calibration.camera_from_display, np.float64).tolist(),
        "response_lut": np.asarray(calibration.response.lut, np.float32).tolist(),
        "gain": gain_entry, "black_level": float(calibration.black_level),
        "focus_map": _focus_map_to_dict(calibration.focus_map),
        "source": calibration.source, "extra": _jsonable(calibration.extra),
        "report": _jsonable(report or {}),
    }
    path = folder / CALIBRATION_FILE
    write_json_atomic(path, document)
    # Only now is the old gain file unreferenced.
    for stale in folder.glob(f"{GAIN_PREFIX}*.npz"):
        if stale.name != gain_name:
            try:
                stale.unlink()
            except OSError:
                pass   # a leftover is harmless: it is never referenced
    return path


def _jsonable(value):
    """NaN and infinities are not JSON: stored as null."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def load_calibration(folder: Path | str, *, fingerprint: str | None = None) -> StoredCalibration:
    """Read the calibration in ``folder``; with ``fingerprint``, refuse one made for another rig."""
    folder = Path(folder)
    path = folder / CALIBRATION_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError(f"no calibration in {folder}", remedy=REMEDY) from None
    except OSError as e:
        raise storage_error_from_os_error(e, action="read", path=path) from e
    try:
        document = json.loads(text)
    except json.JSONDecodeError as e:
        raise CalibrationError(f"the calibration file {path} is damaged (not JSON: {e})", remedy=REMEDY) from e
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise CalibrationError(f"{path} is not a Bokeh Booth calibration", remedy=REMEDY)
    version = document.get("version")
    if not isinstance(version, int) or version < 1:
        raise CalibrationError(f"{path}: bad calibration version {version!r}", remedy=REMEDY)
    if version > VERSION:
        raise CalibrationError(f"{path} was written by a newer version (calibration version {version}, this software "
                               f"reads up to {VERSION})", remedy=REMEDY)
    stored_fingerprint = str(document.get("fingerprint", ""))
    if fingerprint is not None and stored_fingerprint != fingerprint:
        raise CalibrationError(
            f"the calibration in {path} was made for another rig (fingerprint {stored_fingerprint}, this rig "
            f"{fingerprint}): the lens, camera, screen or distance has changed", remedy=REMEDY)
    try:
        gain_entry = document["gain"]
        if isinstance(gain_entry, dict):
            gain = _read_gain(folder, gain_entry)
        else:
            gain = float(gain_entry)
        calibration = RigCalibration(
            camera_from_display=np.asarray(document["camera_from_display"], np.float64),
            response=CameraResponse(np.asarray(document["response_lut"], np.float32)),
            gain=gain, black_level=float(document["black_level"]),
            focus_map=_focus_map_from_dict(document["focus_map"]),
            source=str(document.get("source", "measured")), extra=dict(document.get("extra") or {}))
    except CalibrationError:
        raise
    except (KeyError, TypeError, ValueError, BokehBoothError) as e:
        raise CalibrationError(f"the calibration file {path} is damaged: {e}", remedy=REMEDY) from e
    return StoredCalibration(calibration, stored_fingerprint, version, str(document.get("created", "")), path,
                             dict(document.get("report") or {}))


def _read_gain(folder: Path, entry: dict) -> np.ndarray:
    name = str(entry["file"])
    if "/" in name or name.startswith("."):
        raise CalibrationError(f"the calibration refers to a gain file outside its folder: {name!r}", remedy=REMEDY)
    path = folder / name
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CalibrationError(f"the calibration's gain map {path} is missing", remedy=REMEDY) from None
    except OSError as e:
        raise storage_error_from_os_error(e, action="read", path=path) from e
    if hashlib.sha256(data).hexdigest() != entry.get("sha256"):
        raise CalibrationError(f"the calibration's gain map {path} is damaged (checksum differs)", remedy=REMEDY)
    with np.load(io.BytesIO(data)) as archive:
        gain = np.asarray(archive["gain"], np.float32)
    if list(gain.shape) != list(entry.get("shape", gain.shape)) or gain.ndim != 2 or not np.isfinite(gain).all() \
            or (gain <= 0).any():
        raise CalibrationError(f"the calibration's gain map {path} has a bad shape or values", remedy=REMEDY)
    return gain


__all__ = ["save_calibration", "load_calibration", "StoredCalibration", "CALIBRATION_FILE", "VERSION"]
