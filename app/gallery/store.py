"""The on-disk gallery: finished pictures with their shot records, safe against crashes and full disks.

Layout of a gallery folder (``root``)::

    <id>.png            the picture: 8-bit sRGB, PNG (lossless; the product never re-encodes a
                        visitor's picture lossily; a JPEG for sharing can be made from it later)
    <id>.linear.npy     optional: the linear-light float32 composite (H, W, 3), for re-processing
    <id>.json           the sidecar: names the files above with their SHA-256 and sizes, holds the
                        shot record and the list of exports; written LAST
    thumbs/<id>-<n>.png cached thumbnails, longest side n pixels; regenerated whenever missing
    orphans/            pictures found without a sidecar at open (a write cut short): kept aside
                        for the operator, never deleted by the product

Rules that make it safe:

- Every file is written with :func:`app.io.atomic.write_bytes_atomic` (temporary file,
  fsync, rename, fsync folder). The sidecar is written after every file it names, so **an entry
  exists exactly when its sidecar exists**; whatever a killed process leaves is either a
  temporary file (deleted at open) or a picture without sidecar (moved to ``orphans/`` at open and
  reported), and the pictures saved before are untouched.
- The sidecar carries the SHA-256 of the picture: :meth:`GalleryStore.verify`,
  :meth:`GalleryStore.load_image` and the USB export detect a damaged file.
- A full disk (``ENOSPC``) while saving raises :class:`~app.errors.StorageError` saying so, after
  removing every file of the unfinished entry; ``reserve_bytes`` makes :meth:`GalleryStore.add`
  refuse *before* writing when the disk would be left with less than that free.
- Deleting renames the sidecar to ``<id>.deleting`` first (the entry is gone at once, atomically);
  a delete cut short is finished at the next open.
- The size budget frees space oldest-first among *exported* pictures only; an unexported picture
  goes only when the operator says so (``operator=True``).

Entry ids are ``YYYYMMDD-HHMMSS-mmm-xxxx``: the UTC time of saving to the millisecond plus four
random hex digits. They sort by time (within one store, ids are made strictly increasing) and are
checked against that pattern wherever one is given, so an id can never name a path outside the
gallery. Times in sidecars are UTC, ISO 8601 with milliseconds and ``Z``.

A :class:`GalleryStore` is safe to share between threads (one lock around every change and scan).
One process at a time owns a gallery folder: opening a store takes the folder's writer lock
(:mod:`app.gallery.lock`, an ``flock`` on ``.lock``); a second process waits up to
``lock_timeout_s`` and then gets a :class:`~app.errors.StorageError` saying the gallery is in use.
Stores of one process on one folder share the lock. Recovery at open deletes only temporary files
whose writer is gone (:mod:`app.io.atomic`). A damaged sidecar, whatever its damage (not
JSON, nested beyond reason, ``Infinity``, wrong types, absurd size), is reported for that picture
alone by :meth:`GalleryStore.scan`.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import secrets
import stat
import threading
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from PIL import Image, PngImagePlugin

from app.errors import InvalidParameterError, StorageError
from app.gallery import lock as folder_lock
from app.io.atomic import (
    fsync_directory,
    is_temporary_name,
    json_bytes,
    remove_stale_temporaries,
    storage_error_from_os_error,
    write_bytes_atomic,
)
from app.io.images import npy_bytes

__all__ = [
    "GalleryStore",
    "GalleryEntry",
    "ExportMark",
    "GalleryProblem",
    "GalleryScan",
    "BudgetReport",
    "GalleryEntryNotFound",
    "ENTRY_ID_PATTERN",
    "is_entry_id",
    "sha256_of_file",
]

log = logging.getLogger(__name__)

ENTRY_ID_PATTERN = re.compile(r"^(\d{8})-(\d{6})-(\d{3})-([0-9a-f]{4})$")
SIDECAR_FORMAT = "bokeh-booth/gallery-entry"
SIDECAR_VERSION = 1
IMAGE_SUFFIX = ".png"
LINEAR_SUFFIX = ".linear.npy"
SIDECAR_SUFFIX = ".json"
DELETING_SUFFIX = ".deleting"
THUMBS_FOLDER = "thumbs"
ORPHANS_FOLDER = "orphans"
DEFAULT_THUMBNAIL_SIZE = 320
DEFAULT_RESERVE_BYTES = 64 * 2**20
# zlib level 3 encodes a multi-megapixel picture several times faster than the default 6 for a
# few per cent more bytes; the kiosk shows the picture as soon as it is saved.
DEFAULT_PNG_COMPRESS_LEVEL = 3

_HASH_CHUNK_BYTES = 1 << 20
# A sidecar holds a shot record (a few kB); anything far larger is damage, not a picture's record.
MAX_SIDECAR_BYTES = 16 * 2**20
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


def is_entry_id(text: object) -> bool:
    """Whether ``text`` has the form of a gallery entry id (and hence is a safe file stem)."""
    return isinstance(text, str) and bool(ENTRY_ID_PATTERN.match(text))


def sha256_of_file(path: Path | str) -> str:
    """Hex SHA-256 of a file's content, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK_BYTES):
            digest.update(chunk)
    return digest.hexdigest()


def _format_utc(moment: datetime) -> str:
    return moment.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.") + f"{moment.microsecond // 1000:03d}Z"


def _parse_utc(text: str) -> datetime:
    if not isinstance(text, str) or not text.endswith("Z"):
        raise ValueError(f"expected a UTC time ending in 'Z', got {text!r}")
    return datetime.strptime(text[:-1], "%Y-%m-%dT%H:%M:%S.%f").replace(tzinfo=timezone.utc)


def _utc_now() -> datetime:
    return datetime.now(timezone.utc)


class GalleryEntryNotFound(StorageError, LookupError):
    """No gallery entry has the given id (deleted, or never saved)."""


@dataclass(frozen=True)
class ExportMark:
    """One completed export of an entry: where to (the medium's label) and when (UTC)."""

    target: str
    at_utc: str


@dataclass(frozen=True)
class GalleryEntry:
    """A saved picture, as its sidecar describes it. Paths are absolute, inside the gallery root."""

    id: str
    created_utc: datetime
    image_path: Path
    sidecar_path: Path
    image_sha256: str
    image_bytes: int
    width: int
    height: int
    record: Mapping[str, Any]
    exports: tuple[ExportMark, ...] = ()
    linear_path: Path | None = None
    linear_sha256: str | None = None
    linear_bytes: int = 0
    sidecar_bytes: int = 0

    @property
    def exported(self) -> bool:
        """Whether the picture has been copied to a USB stick (or other target) at least once."""
        return bool(self.exports)

    @property
    def stored_bytes(self) -> int:
        """Bytes this entry takes in the gallery (picture, linear data, sidecar; not thumbnails)."""
        return self.image_bytes + self.linear_bytes + self.sidecar_bytes


@dataclass(frozen=True)
class GalleryProblem:
    """Something in the gallery folder that is not a complete entry; reported, never fatal.

    ``kind`` is one of: ``"stale-temporary"`` (deleted at open), ``"orphan-image"`` (a picture
    without sidecar: moved to ``orphans/`` at open, or seen during a scan), ``"unfinished-delete"``
    (finished at open), ``"damaged-sidecar"`` (unreadable or inconsistent sidecar: entry skipped),
    ``"missing-image"`` / ``"size-mismatch"`` (the sidecar's picture is absent or has the wrong
    size: entry skipped), ``"unknown-file"`` (something the gallery did not write).
    """

    kind: str
    path: Path
    detail: str


@dataclass(frozen=True)
class GalleryScan:
    """The result of reading the gallery folder: complete entries (newest first) and problems."""

    entries: tuple[GalleryEntry, ...]
    problems: tuple[GalleryProblem, ...]


@dataclass(frozen=True)
class BudgetReport:
    """What :meth:`GalleryStore.enforce_budget` did and what it could not do.

    ``blocked_unexported`` lists the unexported entries (oldest first) that would have had to go
    to get within budget and were kept because the operator did not allow it; ``shortfall_bytes``
    is how far over budget the gallery still is (0 when within budget).
    """

    budget_bytes: int | None
    used_bytes_before: int
    used_bytes_after: int
    deleted: tuple[str, ...]
    freed_bytes: int
    blocked_unexported: tuple[str, ...]
    shortfall_bytes: int

    @property
    def within_budget(self) -> bool:
        return self.shortfall_bytes == 0

    @property
    def message(self) -> str:
        """A sentence for the operator's screen."""
        if self.budget_bytes is None:
            return "The gallery has no size budget."
        done = (f"Deleted {len(self.deleted)} exported picture(s), freeing {self.freed_bytes} bytes. "
                if self.deleted else "")
        if self.within_budget:
            return done + f"The gallery is within its budget ({self.used_bytes_after} of {self.budget_bytes} bytes)."
        return done + (
            f"The gallery is {self.shortfall_bytes} bytes over its budget of {self.budget_bytes} bytes; "
            f"{len(self.blocked_unexported)} picture(s) have not been exported and are kept. "
            "Export them to a USB stick, or delete them as the operator."
        )


def _refuse_json_constant(name: str):
    raise ValueError(f"sidecar holds {name}, which is not JSON")


def _sidecar_field(mapping, key: str, kinds, where: str, *, optional: bool = False):
    if not isinstance(mapping, dict):
        raise ValueError(f"{where} must be an object, got {type(mapping).__name__}")
    if key not in mapping:
        if optional:
            return None
        raise ValueError(f"{where} has no {key!r}")
    value = mapping[key]
    if value is None and optional:
        return None
    if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
        names = "/".join(k.__name__ for k in kinds)
        raise ValueError(f"{where}.{key} must be {names}, got {type(value).__name__}")
    if isinstance(value, int) and value < 0:
        raise ValueError(f"{where}.{key} must not be negative, got {value}")
    return value


def _check_sidecar_shape(data) -> None:
    """Every field the store reads has its type (ValueError naming the first that has not)."""
    _sidecar_field(data, "id", (str,), "sidecar")
    _sidecar_field(data, "created_utc", (str,), "sidecar")
    image = _sidecar_field(data, "image", (dict,), "sidecar")
    for key, kinds in (("file", (str,)), ("sha256", (str,)), ("bytes", (int,)), ("width", (int,)), ("height", (int,))):
        _sidecar_field(image, key, kinds, "sidecar.image")
    if not _SHA256.match(image["sha256"]):
        raise ValueError("sidecar.image.sha256 is not a SHA-256 in hex")
    linear = _sidecar_field(data, "linear", (dict,), "sidecar", optional=True)
    if linear is not None:
        for key, kinds in (("file", (str,)), ("sha256", (str,)), ("bytes", (int,))):
            _sidecar_field(linear, key, kinds, "sidecar.linear")
    _sidecar_field(data, "record", (dict,), "sidecar", optional=True)
    exports = _sidecar_field(data, "exports", (list,), "sidecar", optional=True) or []
    for k, mark in enumerate(exports):
        _sidecar_field(mark, "target", (str,), f"sidecar.exports[{k}]")
        _sidecar_field(mark, "at_utc", (str,), f"sidecar.exports[{k}]")


def _validate_image(image_rgb_uint8: object) -> np.ndarray:
    if not isinstance(image_rgb_uint8, np.ndarray):
        raise InvalidParameterError(f"image must be a numpy array, got {type(image_rgb_uint8).__name__}")
    if image_rgb_uint8.dtype != np.uint8:
        raise InvalidParameterError(f"image must be uint8 sRGB, got dtype {image_rgb_uint8.dtype}")
    shape = image_rgb_uint8.shape
    if image_rgb_uint8.ndim != 3 or shape[2] != 3 or shape[0] < 1 or shape[1] < 1:
        raise InvalidParameterError(f"image must have shape (H, W, 3) with H, W >= 1, got shape {shape}")
    return np.ascontiguousarray(image_rgb_uint8)


def _validate_linear(linear: object, shape: tuple[int, ...]) -> np.ndarray:
    if not isinstance(linear, np.ndarray):
        raise InvalidParameterError(f"linear must be a numpy array, got {type(linear).__name__}")
    if not np.issubdtype(linear.dtype, np.floating):
        raise InvalidParameterError(f"linear must be a float array (linear light), got dtype {linear.dtype}")
    if linear.shape != shape:
        raise InvalidParameterError(f"linear must have the image's shape {shape}, got shape {linear.shape}")
    return np.ascontiguousarray(linear, dtype=np.float32)


def _encode_png(image: np.ndarray, *, entry_id: str, compress_level: int) -> bytes:
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", "Bokeh Booth")
    info.add_text("bokeh-booth-id", entry_id)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", pnginfo=info, compress_level=compress_level)
    return buffer.getvalue()


def _encode_thumbnail(picture: Image.Image, size: int) -> bytes:
    thumb = picture.convert("RGB")
    thumb.thumbnail((size, size), Image.Resampling.LANCZOS)
    buffer = io.BytesIO()
    thumb.save(buffer, format="PNG", compress_level=DEFAULT_PNG_COMPRESS_LEVEL)
    return buffer.getvalue()


class GalleryStore:
    """The gallery in folder ``root`` (created if missing); see the module docstring.

    ``budget_bytes``: the most bytes the entries may take (None: no budget; see
    :meth:`enforce_budget`). ``reserve_bytes``: :meth:`add` refuses with a "disk full"
    :class:`StorageError` when saving would leave less than this free on the gallery's
    filesystem (None: no check before writing; a full disk is then met by ENOSPC alone). ``thumbnail_size``: the default longest side of thumbnails, in pixels.
    ``wall_clock``: returns the current time as an aware datetime (tests pass a fixed one).

    Opening the store recovers from an earlier crash; what it found is in :attr:`recovery`.
    """

    def __init__(
        self,
        root: Path | str,
        *,
        budget_bytes: int | None,
        reserve_bytes: int | None = DEFAULT_RESERVE_BYTES,
        thumbnail_size: int = DEFAULT_THUMBNAIL_SIZE,
        png_compress_level: int = DEFAULT_PNG_COMPRESS_LEVEL,
        wall_clock: Callable[[], datetime] = _utc_now,
        lock_timeout_s: float = folder_lock.DEFAULT_LOCK_TIMEOUT_S,
    ):
        if budget_bytes is not None and (not isinstance(budget_bytes, int) or budget_bytes < 0):
            raise InvalidParameterError(f"budget_bytes must be a non-negative int or None, got {budget_bytes!r}")
        if reserve_bytes is not None and (not isinstance(reserve_bytes, int) or reserve_bytes < 0):
            raise InvalidParameterError(f"reserve_bytes must be a non-negative int or None, got {reserve_bytes!r}")
        if not isinstance(thumbnail_size, int) or thumbnail_size < 1:
            raise InvalidParameterError(f"thumbnail_size must be a positive int, got {thumbnail_size!r}")
        if png_compress_level not in range(10):
            raise InvalidParameterError(f"png_compress_level must be 0..9, got {png_compress_level!r}")
        self.root = Path(root).absolute()
        self.budget_bytes = budget_bytes
        self.reserve_bytes = reserve_bytes
        self.thumbnail_size = thumbnail_size
        self.png_compress_level = png_compress_level
        self._wall_clock = wall_clock
        self._last_id_ms = 0
        self._folder_lock = None
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise storage_error_from_os_error(e, action="create the gallery folder", path=self.root) from e
        self._folder_lock = folder_lock.acquire(self.root, timeout_s=lock_timeout_s)
        self._lock: threading.RLock = self._folder_lock.mutex
        try:
            for folder in (self.root / THUMBS_FOLDER, self.root / ORPHANS_FOLDER):
                folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            self.close()
            raise storage_error_from_os_error(e, action="create the gallery folder", path=self.root) from e
        with self._lock:
            self.recovery: tuple[GalleryProblem, ...] = tuple(self._recover())
        for problem in self.recovery:
            log.warning("gallery recovery: %s %s: %s", problem.kind, problem.path, problem.detail)

    # ------------------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Give back the gallery's writer lock (safe twice); the store must not change it after."""
        lock, self._folder_lock = self._folder_lock, None
        if lock is not None:
            folder_lock.release(lock)

    def __enter__(self) -> "GalleryStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:      # interpreter shutdown: the kernel drops the lock with the process
            pass

    def _require_open(self) -> None:
        if self._folder_lock is None:
            raise StorageError(f"the gallery store of {self.root} was closed")

    # ----------------------------------------------------------------------------- paths
    def _image_path(self, entry_id: str) -> Path:
        return self.root / f"{entry_id}{IMAGE_SUFFIX}"

    def _linear_path(self, entry_id: str) -> Path:
        return self.root / f"{entry_id}{LINEAR_SUFFIX}"

    def _sidecar_path(self, entry_id: str) -> Path:
        return self.root / f"{entry_id}{SIDECAR_SUFFIX}"

    def _deleting_path(self, entry_id: str) -> Path:
        return self.root / f"{entry_id}{DELETING_SUFFIX}"

    def _thumbnail_path(self, entry_id: str, size: int) -> Path:
        return self.root / THUMBS_FOLDER / f"{entry_id}-{size}{IMAGE_SUFFIX}"

    def _thumbnail_paths(self, entry_id: str) -> list[Path]:
        folder = self.root / THUMBS_FOLDER
        pattern = re.compile(rf"^{re.escape(entry_id)}-\d+{re.escape(IMAGE_SUFFIX)}$")
        try:
            return [folder / name for name in os.listdir(folder) if pattern.match(name)]
        except FileNotFoundError:
            return []

    @staticmethod
    def _check_id(entry_id: object) -> str:
        if not is_entry_id(entry_id):
            raise InvalidParameterError(
                f"not a gallery entry id (expected YYYYMMDD-HHMMSS-mmm-xxxx), got {entry_id!r}")
        return entry_id  # type: ignore[return-value]

    # -------------------------------------------------------------------------- recovery
    def _recover(self) -> list[GalleryProblem]:
        problems: list[GalleryProblem] = []
        for folder in (self.root, self.root / THUMBS_FOLDER):
            for path in remove_stale_temporaries(folder):
                problems.append(GalleryProblem("stale-temporary", path, "left by an interrupted write; deleted"))
        for name in sorted(os.listdir(self.root)):
            if name.endswith(DELETING_SUFFIX) and is_entry_id(name[: -len(DELETING_SUFFIX)]):
                entry_id = name[: -len(DELETING_SUFFIX)]
                self._remove_entry_files(entry_id)
                problems.append(GalleryProblem("unfinished-delete", self.root / name,
                                               f"the deletion of {entry_id} was interrupted; finished it"))
        for name in sorted(os.listdir(self.root)):
            entry_id = self._entry_id_of_data_file(name)
            if entry_id is None or self._sidecar_path(entry_id).exists():
                continue
            destination = self._move_to_orphans(self.root / name)
            problems.append(GalleryProblem(
                "orphan-image", destination,
                f"{name} has no sidecar (saving was interrupted); moved to {ORPHANS_FOLDER}/ for the operator"))
        return problems

    @staticmethod
    def _entry_id_of_data_file(name: str) -> str | None:
        for suffix in (LINEAR_SUFFIX, IMAGE_SUFFIX):
            if name.endswith(suffix) and is_entry_id(name[: -len(suffix)]):
                return name[: -len(suffix)]
        return None

    def _move_to_orphans(self, path: Path) -> Path:
        folder = self.root / ORPHANS_FOLDER
        destination = folder / path.name
        counter = 1
        while destination.exists():
            destination = folder / f"{path.name}.{counter}"
            counter += 1
        os.replace(path, destination)
        fsync_directory(folder)
        fsync_directory(self.root)
        return destination

    # ------------------------------------------------------------------------------ ids
    def _new_id(self) -> str:
        now = self._wall_clock()
        if now.tzinfo is None:
            raise InvalidParameterError(f"wall_clock must return an aware datetime, got {now!r}")
        epoch_ms = int(now.timestamp() * 1000)
        # Strictly increasing within this store, so ids sort in saving order even when the clock
        # stands still (tests) or steps back (NTP).
        epoch_ms = max(epoch_ms, self._last_id_ms + 1)
        while True:
            moment = datetime.fromtimestamp(epoch_ms / 1000, tz=timezone.utc)
            entry_id = moment.strftime("%Y%m%d-%H%M%S-") + f"{epoch_ms % 1000:03d}-{secrets.token_hex(2)}"
            if not any(p.exists() for p in (self._image_path(entry_id), self._sidecar_path(entry_id))):
                self._last_id_ms = epoch_ms
                return entry_id
            epoch_ms += 1

    @staticmethod
    def _created_from_id(entry_id: str) -> datetime:
        date, clock, ms, _ = ENTRY_ID_PATTERN.match(entry_id).groups()  # type: ignore[union-attr]
        return datetime.strptime(date + clock, "%Y%m%d%H%M%S").replace(tzinfo=timezone.utc) + timedelta(
            milliseconds=int(ms))

    # ------------------------------------------------------------------------------ add
    def _check_free_space(self, needed_bytes: int) -> None:
        if self.reserve_bytes is None:
            return
        try:
            stats = os.statvfs(self.root)
        except OSError as e:
            raise storage_error_from_os_error(e, action="check free space of", path=self.root) from e
        free = stats.f_bavail * stats.f_frsize
        if free - needed_bytes < self.reserve_bytes:
            raise StorageError(
                f"could not save the picture in {self.root}: the disk is full "
                f"({free} bytes free, {needed_bytes} needed, {self.reserve_bytes} kept in reserve)",
                remedy="free space: export and delete old pictures, or enlarge the storage",
            )

    def add(self, image_rgb_uint8: np.ndarray, record: Mapping[str, Any], *,
            linear: np.ndarray | None = None) -> GalleryEntry:
        """Save a picture (H, W, 3 uint8 sRGB) with its shot record; return the new entry.

        ``record`` must be JSON-serialisable (numpy scalars/arrays are converted; NaN is refused).
        ``linear`` optionally keeps the linear-light composite (float, same shape) as float32.
        Raises :class:`InvalidParameterError` for bad input before anything is written, and
        :class:`StorageError` (disk full, …) with nothing of the new entry left on disk.
        """
        image = _validate_image(image_rgb_uint8)
        linear32 = _validate_linear(linear, image.shape) if linear is not None else None
        if not isinstance(record, Mapping):
            raise InvalidParameterError(f"record must be a mapping (the shot record), got {type(record).__name__}")
        try:
            json_bytes(dict(record))
        except (TypeError, ValueError) as e:
            raise InvalidParameterError(f"record is not JSON-serialisable: {e}") from e

        with self._lock:
            self._require_open()
            entry_id = self._new_id()
            created = self._created_from_id(entry_id)
            png = _encode_png(image, entry_id=entry_id, compress_level=self.png_compress_level)
            npy = npy_bytes(linear32) if linear32 is not None else None
            thumbnail = _encode_thumbnail(Image.fromarray(image), self.thumbnail_size)
            sidecar = {
                "format": SIDECAR_FORMAT,
                "version": SIDECAR_VERSION,
                "id": entry_id,
                "created_utc": _format_utc(created),
                "image": {
                    "file": self._image_path(entry_id).name,
                    "sha256": hashlib.sha256(png).hexdigest(),
                    "bytes": len(png),
                    "width": int(image.shape[1]),
                    "height": int(image.shape[0]),
                    "format": "PNG",
                    "colour": "sRGB, 8 bit",
                },
                "linear": None if npy is None else {
                    "file": self._linear_path(entry_id).name,
                    "sha256": hashlib.sha256(npy).hexdigest(),
                    "bytes": len(npy),
                    "dtype": "float32",
                    "shape": list(image.shape),
                },
                "record": dict(record),
                "exports": [],
            }
            sidecar_data = json_bytes(sidecar)
            self._check_free_space(len(png) + len(npy or b"") + len(thumbnail) + len(sidecar_data))

            written: list[Path] = []
            try:
                # The sidecar goes last: until it exists, nothing of this entry counts as saved.
                for path, data in ((self._image_path(entry_id), png),
                                   (self._linear_path(entry_id), npy),
                                   (self._thumbnail_path(entry_id, self.thumbnail_size), thumbnail),
                                   (self._sidecar_path(entry_id), sidecar_data)):
                    if data is None:
                        continue
                    write_bytes_atomic(path, data)
                    written.append(path)
            except BaseException:
                for path in reversed(written):
                    try:
                        path.unlink()
                    except OSError:
                        log.exception("could not remove %s of an unfinished gallery entry", path)
                raise
            return self._entry_from_sidecar(self._sidecar_path(entry_id))

    # ----------------------------------------------------------------------------- read
    def _entry_from_sidecar(self, sidecar_path: Path) -> GalleryEntry:
        """Parse and check one sidecar; OSError if it cannot be read, ValueError (saying what is
        wrong) for any damage to its content."""
        # Opened without following a link or waiting on a FIFO; only a regular file is read.
        fd = os.open(sidecar_path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise ValueError("sidecar is not a regular file")
            raw = f.read(MAX_SIDECAR_BYTES + 1)
        if len(raw) > MAX_SIDECAR_BYTES:
            raise ValueError(f"sidecar is larger than {MAX_SIDECAR_BYTES} bytes")
        try:
            return self._entry_from_sidecar_bytes(sidecar_path, raw)
        except (KeyError, TypeError, AttributeError, IndexError, OverflowError, RecursionError) as e:
            # Whatever the damage, the caller sees one kind: this picture's sidecar is unusable.
            raise ValueError(f"{type(e).__name__}: {e}" if str(e) else type(e).__name__) from e

    def _entry_from_sidecar_bytes(self, sidecar_path: Path, raw: bytes) -> GalleryEntry:
        data = json.loads(raw.decode("utf-8"), parse_constant=_refuse_json_constant)
        _check_sidecar_shape(data)
        if data.get("format") != SIDECAR_FORMAT or data.get("version") != SIDECAR_VERSION:
            raise ValueError(f"not a version {SIDECAR_VERSION} gallery sidecar (format {data.get('format')!r}, "
                             f"version {data.get('version')!r})")
        entry_id = data["id"]
        if not is_entry_id(entry_id) or sidecar_path.name != f"{entry_id}{SIDECAR_SUFFIX}":
            raise ValueError(f"sidecar id {entry_id!r} does not match its file name {sidecar_path.name!r}")
        image = data["image"]
        if image["file"] != f"{entry_id}{IMAGE_SUFFIX}":
            raise ValueError(f"sidecar names an unexpected picture file {image['file']!r}")
        linear = data.get("linear")
        if linear is not None and linear["file"] != f"{entry_id}{LINEAR_SUFFIX}":
            raise ValueError(f"sidecar names an unexpected linear file {linear['file']!r}")
        exports = tuple(ExportMark(str(m["target"]), str(m["at_utc"])) for m in data.get("exports", []))
        return GalleryEntry(
            id=entry_id,
            created_utc=_parse_utc(data["created_utc"]),
            image_path=self.root / image["file"],
            sidecar_path=sidecar_path,
            image_sha256=str(image["sha256"]),
            image_bytes=int(image["bytes"]),
            width=int(image["width"]),
            height=int(image["height"]),
            record=data.get("record", {}),
            exports=exports,
            linear_path=None if linear is None else self.root / linear["file"],
            linear_sha256=None if linear is None else str(linear["sha256"]),
            linear_bytes=0 if linear is None else int(linear["bytes"]),
            sidecar_bytes=len(raw),
        )

    def scan(self) -> GalleryScan:
        """Read the whole folder: complete entries, newest first, and every problem found.

        Cheap checks only (sidecar readable and consistent, files present with the recorded
        sizes); the SHA-256 is checked by :meth:`verify`, :meth:`load_image` and the export.
        """
        with self._lock:
            entries: list[GalleryEntry] = []
            problems: list[GalleryProblem] = []
            try:
                names = sorted(os.listdir(self.root))
            except OSError as e:
                raise storage_error_from_os_error(e, action="read the gallery folder", path=self.root) from e
            with_sidecar = {name[: -len(SIDECAR_SUFFIX)] for name in names
                            if name.endswith(SIDECAR_SUFFIX) and is_entry_id(name[: -len(SIDECAR_SUFFIX)])}
            for name in names:
                path = self.root / name
                if name in (THUMBS_FOLDER, ORPHANS_FOLDER, folder_lock.LOCK_NAME):
                    continue
                if is_temporary_name(name):
                    # Every write holds the lock, so no write is in progress: a leftover of a
                    # crash of another process; removed at the next open.
                    problems.append(GalleryProblem("stale-temporary", path, "left by an interrupted write"))
                    continue
                if name.endswith(SIDECAR_SUFFIX) and name[: -len(SIDECAR_SUFFIX)] in with_sidecar:
                    try:
                        entry = self._entry_from_sidecar(path)
                    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
                        problems.append(GalleryProblem("damaged-sidecar", path, f"unreadable sidecar: {e}"))
                        continue
                    problem = self._check_files_of(entry)
                    if problem is not None:
                        problems.append(problem)
                        continue
                    entries.append(entry)
                elif (entry_id := self._entry_id_of_data_file(name)) is not None:
                    if entry_id not in with_sidecar:
                        problems.append(GalleryProblem("orphan-image", path, f"{name} has no sidecar"))
                elif not (name.endswith(DELETING_SUFFIX) and is_entry_id(name[: -len(DELETING_SUFFIX)])):
                    problems.append(GalleryProblem("unknown-file", path, f"{name} was not written by the gallery"))
            entries.sort(key=lambda e: (e.created_utc, e.id), reverse=True)
            return GalleryScan(tuple(entries), tuple(problems))

    def _check_files_of(self, entry: GalleryEntry) -> GalleryProblem | None:
        files = [(entry.image_path, entry.image_bytes)]
        if entry.linear_path is not None:
            files.append((entry.linear_path, entry.linear_bytes))
        for path, expected in files:
            try:
                actual = path.stat().st_size
            except FileNotFoundError:
                return GalleryProblem("missing-image", path, f"entry {entry.id}: {path.name} is missing")
            if actual != expected:
                return GalleryProblem("size-mismatch", path,
                                      f"entry {entry.id}: {path.name} has {actual} bytes, the sidecar says {expected}")
        return None

    def entries(self) -> list[GalleryEntry]:
        """Complete entries, newest first; problems are logged (see :meth:`scan` to get them)."""
        result = self.scan()
        for problem in result.problems:
            log.warning("gallery: %s %s: %s", problem.kind, problem.path, problem.detail)
        return list(result.entries)

    def get(self, entry_id: str) -> GalleryEntry:
        """The entry with this id; :class:`GalleryEntryNotFound` if there is none.

        Raises :class:`StorageError` if its sidecar is unreadable or its files are missing or of
        the wrong size (:meth:`delete` still removes such an entry).
        """
        return self._get(entry_id, check_files=True)

    def _get(self, entry_id: str, *, check_files: bool) -> GalleryEntry:
        self._check_id(entry_id)
        with self._lock:
            sidecar = self._sidecar_path(entry_id)
            try:
                entry = self._entry_from_sidecar(sidecar)
            except FileNotFoundError as e:
                raise GalleryEntryNotFound(f"no gallery entry {entry_id!r} in {self.root}") from e
            except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
                raise StorageError(f"the sidecar of gallery entry {entry_id} is damaged: {e}",
                                   remedy="the picture may be in the gallery folder; ask the operator") from e
            problem = self._check_files_of(entry) if check_files else None
            if problem is not None:
                raise StorageError(f"gallery entry {entry_id} is damaged: {problem.detail}")
            return entry

    def verify(self, entry_id: str) -> GalleryEntry:
        """Check the entry's files against the SHA-256 in its sidecar; StorageError if damaged."""
        entry = self.get(entry_id)
        checks = [(entry.image_path, entry.image_sha256)]
        if entry.linear_path is not None and entry.linear_sha256 is not None:
            checks.append((entry.linear_path, entry.linear_sha256))
        for path, expected in checks:
            try:
                actual = sha256_of_file(path)
            except OSError as e:
                raise storage_error_from_os_error(e, action="read", path=path) from e
            if actual != expected:
                raise StorageError(f"gallery entry {entry_id} is damaged: {path.name} has SHA-256 {actual}, "
                                   f"the sidecar says {expected}")
        return entry

    def load_image(self, entry_id: str) -> np.ndarray:
        """The picture as an (H, W, 3) uint8 array, after checking its SHA-256."""
        entry = self.verify(entry_id)
        with Image.open(entry.image_path) as picture:
            return np.asarray(picture.convert("RGB"))

    def load_linear(self, entry_id: str) -> np.ndarray | None:
        """The linear-light float32 composite, if one was saved (checked against its SHA-256)."""
        entry = self.verify(entry_id)
        if entry.linear_path is None:
            return None
        return np.load(entry.linear_path, allow_pickle=False)

    def thumbnail(self, entry_id: str, size: int | None = None) -> Path:
        """Path of a PNG thumbnail (longest side ``size`` px), made and cached if missing or unreadable."""
        size = self.thumbnail_size if size is None else size
        if not isinstance(size, int) or size < 1:
            raise InvalidParameterError(f"thumbnail size must be a positive int, got {size!r}")
        with self._lock:
            entry = self.get(entry_id)
            path = self._thumbnail_path(entry_id, size)
            try:
                with Image.open(path) as cached:
                    cached.verify()  # a truncated or foreign file is regenerated
                return path
            except (OSError, SyntaxError, ValueError):
                pass
            self.verify(entry_id)
            with Image.open(entry.image_path) as picture:
                data = _encode_thumbnail(picture, size)
            write_bytes_atomic(path, data)
            return path

    # --------------------------------------------------------------------------- change
    def mark_exported(self, entry_id: str, target_label: str) -> GalleryEntry:
        """Record that the entry was exported to ``target_label`` now; return the updated entry."""
        if not isinstance(target_label, str):
            raise InvalidParameterError(f"target_label must be a string, got {target_label!r}")
        with self._lock:
            self._require_open()
            entry = self.get(entry_id)
            data = json.loads(entry.sidecar_path.read_bytes().decode("utf-8"))
            data.setdefault("exports", []).append({"target": target_label, "at_utc": _format_utc(self._wall_clock())})
            write_bytes_atomic(entry.sidecar_path, json_bytes(data))
            return self.get(entry_id)

    def _remove_entry_files(self, entry_id: str) -> None:
        for path in [self._image_path(entry_id), self._linear_path(entry_id), *self._thumbnail_paths(entry_id),
                     self._sidecar_path(entry_id), self._deleting_path(entry_id)]:
            try:
                path.unlink()
            except FileNotFoundError:
                pass
        fsync_directory(self.root)

    def delete(self, entry_id: str, *, operator: bool = True) -> int:
        """Delete an entry; return the bytes freed.

        ``operator=True`` (the default: an operator's explicit request) deletes even an unexported
        picture; ``operator=False`` (an automatic clean-up) refuses one with :class:`StorageError`.
        """
        with self._lock:
            self._require_open()
            entry = self._get(entry_id, check_files=False)  # a damaged entry can be deleted too
            if not entry.exported and not operator:
                raise StorageError(f"gallery entry {entry_id} has not been exported; only the operator may delete it")
            files = [entry.image_path, entry.sidecar_path, *self._thumbnail_paths(entry_id)]
            if entry.linear_path is not None:
                files.append(entry.linear_path)
            freed = sum(p.stat().st_size for p in files if p.exists())
            try:
                # The rename removes the entry atomically; the files go after it.
                os.replace(entry.sidecar_path, self._deleting_path(entry_id))
                fsync_directory(self.root)
                self._remove_entry_files(entry_id)
            except OSError as e:
                raise storage_error_from_os_error(e, action="delete", path=entry.image_path) from e
            return freed

    def used_bytes(self, entries: Iterable[GalleryEntry] | None = None) -> int:
        """Bytes taken by the entries (pictures, linear data, sidecars; thumbnails are not counted)."""
        return sum(e.stored_bytes for e in (self.entries() if entries is None else entries))

    def enforce_budget(self, *, operator: bool = False) -> BudgetReport:
        """Get within ``budget_bytes`` by deleting the oldest exported entries first.

        Unexported entries are deleted (oldest first, after all exported ones) only with
        ``operator=True``; otherwise they are kept and listed in the report's
        ``blocked_unexported``. Never raises for being over budget: the report says so.
        """
        with self._lock:
            entries = list(reversed(self.scan().entries))  # oldest first
            used_before = self.used_bytes(entries)
            if self.budget_bytes is None:
                return BudgetReport(None, used_before, used_before, (), 0, (), 0)
            used = used_before
            deleted: list[str] = []
            freed_total = 0
            candidates = [e for e in entries if e.exported] + [e for e in entries if not e.exported]
            blocked: list[str] = []
            for entry in candidates:
                if used <= self.budget_bytes:
                    break
                if not entry.exported and not operator:
                    blocked.append(entry.id)
                    continue
                self.delete(entry.id, operator=operator)
                deleted.append(entry.id)
                used -= entry.stored_bytes
                freed_total += entry.stored_bytes
            if used <= self.budget_bytes:
                blocked = []
            else:
                # list only as many unexported entries as would be needed to get within budget
                needed, kept = used - self.budget_bytes, []
                by_id = {e.id: e for e in entries}
                for entry_id in blocked:
                    if needed <= 0:
                        break
                    kept.append(entry_id)
                    needed -= by_id[entry_id].stored_bytes
                blocked = kept
            return BudgetReport(
                budget_bytes=self.budget_bytes,
                used_bytes_before=used_before,
                used_bytes_after=used,
                deleted=tuple(deleted),
                freed_bytes=freed_total,
                blocked_unexported=tuple(blocked),
                shortfall_bytes=max(0, used - self.budget_bytes),
            )
