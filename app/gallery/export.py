"""Export gallery pictures to a USB stick: mount, copy, verify, sync, unmount, "you can remove it".

The stick is **write-only** for the product:

- nothing on it is executed (udisks mounts it ``nosuid,nodev,noexec``; the product opens no file
  on it except the ones below);
- nothing on it is read, except that each file the product has just written is read back once to
  verify it (after ``fsync`` and ``posix_fadvise(DONTNEED)``, so the read comes from the stick,
  not from the page cache, where the kernel honours the hint); the folder listing is never read;
  ``stat`` is used to notice a stick that was pulled or a folder that was swapped;
- names on it are made by :func:`safe_file_name` (ASCII, no separators, no leading dots, no
  reserved FAT/Windows names, bounded length), every file is created with
  ``O_CREAT | O_EXCL | O_NOFOLLOW`` relative to a descriptor of the export folder (no symlink is
  followed, nothing is overwritten: a clash gets a ``-2``, ``-3`` … suffix), and a target folder
  that is a symlink is refused.

What is checked: the bytes written to the stick are the bytes read from the gallery and hashed
while copying; that hash must equal the SHA-256 in the gallery's sidecar (a damaged gallery file is
not exported, and reported) and the read-back from the stick must give it again.

A stick pulled mid-export (the folder vanishing, or ``EIO``/``ENOENT``/``ENODEV``… while copying)
raises :class:`StickRemovedError`, which lists the files already verified and the partial file that
may be left on the stick. The gallery is only ever read, so it is intact; entries are marked
exported only after an export finished and was synced, so a pulled stick marks nothing.

FAT32 holds no file of 4 GiB or more: such a file is refused with a message (pictures are far
smaller; the check guards the limit all the same). Media implementations say which filesystem
they are; an unknown one is treated as FAT32, the most restrictive that sticks come with.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import re
import stat
import unicodedata
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

from app.errors import QT_TRANSLATE_NOOP, InvalidParameterError, StorageError
from app.io.atomic import storage_error_from_os_error, write_all
from app.gallery.store import GalleryEntry, GalleryStore
from app.gallery.udisks import (
    StickDescription,
    UdisksClient,
    UdisksError,
    UsbExportUnavailable,
)

__all__ = [
    "RemovableMedia",
    "FolderMedia",
    "UdisksMedia",
    "find_usb_sticks",
    "export",
    "export_document",
    "ExportReport",
    "ExportProgress",
    "ExportedFile",
    "RefusedFile",
    "StickRemovedError",
    "StickFullError",
    "safe_file_name",
    "export_file_name",
    "FAT32_MAX_FILE_BYTES",
]

log = logging.getLogger(__name__)

FAT32_MAX_FILE_BYTES = 2**32 - 1
DEFAULT_EXPORT_FOLDER = "BokehBooth"
MAX_NAME_LENGTH = 96  # well under FAT's 255, leaves room for the folder in Windows' 260-char paths
_COPY_CHUNK_BYTES = 1 << 20
_MAX_NAME_CLASHES = 10_000

# errno values that mean "the device or its filesystem went away" during a copy.
_PULLED_ERRNOS = {errno.EIO, errno.ENOENT, errno.ENODEV, errno.ENXIO, errno.ESTALE, errno.ENOTCONN,
                  errno.ESHUTDOWN, errno.EBADF}
_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}

_RESERVED_WINDOWS_NAMES = {"CON", "PRN", "AUX", "NUL", "CONIN$", "CONOUT$",
                           *(f"COM{i}" for i in range(10)), *(f"LPT{i}" for i in range(10))}
_NOT_ALLOWED = re.compile(r"[^A-Za-z0-9._-]+")


class StickRemovedError(StorageError):
    """The USB stick went away during an export. The gallery is intact.

    ``copied``: names (in the export folder) written and verified before the stick went;
    ``partial``: names that may be left incomplete on the stick.
    """

    visitor_message = QT_TRANSLATE_NOOP(
        "messages", "The USB stick was removed too early. Your pictures are safe: please insert it and try again.")

    def __init__(self, message: str, *, copied: Sequence[str] = (), partial: Sequence[str] = ()):
        super().__init__(message, remedy="insert the stick again and repeat the export")
        self.copied = tuple(copied)
        self.partial = tuple(partial)


class StickFullError(StorageError):
    """The USB stick has no room for the export (nothing partial is left on it)."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "The USB stick is full. Please use another stick.")

    def __init__(self, message: str, *, copied: Sequence[str] = ()):
        super().__init__(message, remedy="use a stick with more free space, or export fewer pictures")
        self.copied = tuple(copied)


# ------------------------------------------------------------------------------------ names
def safe_file_name(name: str, *, max_length: int = MAX_NAME_LENGTH, fallback: str = "picture") -> str:
    """A file name that is safe on FAT32/exFAT/NTFS and cannot leave its folder.

    Unicode is decomposed and reduced to ASCII ("é" → "e"; characters without an ASCII form are
    dropped); anything but letters, digits, ``.``, ``_`` and ``-`` becomes ``_``; runs of dots
    collapse; leading dots, dashes and underscores and trailing dots are removed (no hidden
    files, no ``..``, no option-like names); reserved device names (``CON``, ``COM1`` …, also
    with an extension) get a ``_`` prefix; the result is at most ``max_length`` characters,
    keeping the extension. An empty result becomes ``fallback`` (itself made safe).
    """
    if not isinstance(name, str):
        raise InvalidParameterError(f"file name must be a string, got {name!r}")
    if max_length < 8:
        raise InvalidParameterError(f"max_length must be at least 8, got {max_length}")
    ascii_name = unicodedata.normalize("NFKD", name).encode("ascii", "ignore").decode("ascii")
    cleaned = _NOT_ALLOWED.sub("_", ascii_name)
    cleaned = re.sub(r"\.{2,}", ".", cleaned)
    cleaned = re.sub(r"_{2,}", "_", cleaned)
    stem, dot, extension = cleaned.rpartition(".")
    if not dot or not re.fullmatch(r"[A-Za-z0-9]{1,10}", extension):
        stem, extension = cleaned, ""
    suffix = f".{extension}" if extension else ""
    stem = stem.lstrip("._-")[: max_length - len(suffix)].rstrip("._-")
    if not stem:
        stem = _NOT_ALLOWED.sub("_", fallback).strip("._-")[: max_length - len(suffix)] or "picture"
    if stem.split(".")[0].upper() in _RESERVED_WINDOWS_NAMES:
        stem = ("_" + stem)[: max_length - len(suffix)]
    return stem + suffix


def export_file_name(entry: GalleryEntry, extension: str) -> str:
    """The name a picture gets on the stick: ``BokehBooth-<id>[-<title>].<extension>``.

    The title comes from the shot record's ``"title"`` (if a string), e.g. the scene and look
    the visitor chose; it is made safe by :func:`safe_file_name`.
    """
    title = entry.record.get("title") if isinstance(entry.record, dict) else None
    base = f"BokehBooth-{entry.id}"
    if isinstance(title, str) and title.strip():
        base = f"{base}-{title}"
    return safe_file_name(f"{base}.{extension}")


def _name_with_counter(name: str, counter: int, max_length: int = MAX_NAME_LENGTH) -> str:
    stem, dot, extension = name.rpartition(".")
    if not dot:
        stem, extension = name, ""
    tail = f"-{counter}" + (f".{extension}" if extension else "")
    return stem[: max_length - len(tail)] + tail


# ------------------------------------------------------------------------------------ media
class RemovableMedia(ABC):
    """A removable medium the gallery exports to, as the export sees it.

    ``label``: what the operator is shown; ``fs_type``: "vfat", "exfat", "ntfs" … or None if
    unknown. ``mount()`` makes it writable and returns the folder to write in; ``unmount()``
    flushes and releases it (after which it may be pulled); ``present()`` says whether it is
    still attached.
    """

    label: str = ""
    fs_type: str | None = None

    @property
    def max_file_bytes(self) -> int | None:
        """The largest file the medium holds (FAT32 unless known to be something else)."""
        if self.fs_type in (None, "", "vfat", "msdos", "fat"):
            return FAT32_MAX_FILE_BYTES
        return None

    @abstractmethod
    def mount(self) -> Path:
        ...

    @abstractmethod
    def unmount(self) -> None:
        ...

    @abstractmethod
    def present(self) -> bool:
        ...


class FolderMedia(RemovableMedia):
    """A real folder standing for a mounted stick (tests, and the development mode).

    The folder must exist (it is the "mount point"); removing it is what pulling the stick
    looks like. ``fs_type`` defaults to "vfat", so the FAT32 size limit applies.
    """

    def __init__(self, path: Path | str, *, label: str | None = None, fs_type: str | None = "vfat"):
        self.path = Path(path)
        self.label = label if label is not None else self.path.name
        self.fs_type = fs_type
        self.mounted = False

    def present(self) -> bool:
        try:
            return stat.S_ISDIR(os.lstat(self.path).st_mode)
        except OSError:
            return False

    def mount(self) -> Path:
        if not self.present():
            raise StorageError(f"no USB stick: the folder {self.path} does not exist",
                               remedy="insert a USB stick")
        self.mounted = True
        return self.path

    def unmount(self) -> None:
        # The export has fsynced every file and folder it wrote; there is nothing to release.
        self.mounted = False

    def __repr__(self) -> str:
        return f"FolderMedia({str(self.path)!r}, label={self.label!r})"


class UdisksMedia(RemovableMedia):
    """A USB stick mounted through udisks2 (the appliance).

    ``power_off_after_unmount``: also power the drive off where udisks allows it, so its light
    goes out before the visitor pulls it.
    """

    def __init__(self, stick: StickDescription, *, bus: str = "SYSTEM", power_off_after_unmount: bool = True,
                 client_factory: Callable[[str], UdisksClient] = UdisksClient):
        if not stick.usable:
            raise StorageError(f"the USB stick {stick.display_name} cannot be used: {stick.reason}")
        self.stick = stick
        self.label = stick.display_name
        self.fs_type = stick.fs_type
        self.bus = bus
        self.power_off_after_unmount = power_off_after_unmount
        self._client_factory = client_factory

    def present(self) -> bool:
        try:
            with self._client_factory(self.bus) as client:
                return client.find(self.stick.object_path) is not None
        except (UsbExportUnavailable, UdisksError):
            return False

    def mount(self) -> Path:
        with self._client_factory(self.bus) as client:
            return client.mount(self.stick.object_path)

    def unmount(self) -> None:
        with self._client_factory(self.bus) as client:
            client.unmount(self.stick.object_path)
            if self.power_off_after_unmount and self.stick.can_power_off:
                try:
                    client.power_off(self.stick.drive_object_path)
                except UdisksError as e:  # unmounted is enough to pull it safely
                    log.info("could not power off %s: %s", self.stick.drive_object_path, e)

    def __repr__(self) -> str:
        return f"UdisksMedia({self.stick.object_path!r}, label={self.label!r})"


def find_usb_sticks(*, bus: str = "SYSTEM") -> list[UdisksMedia]:
    """The usable USB sticks attached now. Raises :class:`UsbExportUnavailable` without udisks2."""
    with UdisksClient(bus) as client:
        sticks = client.list_sticks()
    for stick in sticks:
        if not stick.usable:
            log.info("ignoring %s (%s): %s", stick.device, stick.display_name, stick.reason)
    return [UdisksMedia(stick, bus=bus) for stick in sticks if stick.usable]


# ----------------------------------------------------------------------------------- report
@dataclass(frozen=True)
class ExportProgress:
    """Where an export is. ``stage``: mounting, copying, verifying, syncing, unmounting, done."""

    stage: str
    files_done: int
    files_total: int
    bytes_done: int
    bytes_total: int
    current_name: str = ""


@dataclass(frozen=True)
class ExportedFile:
    """One file written to the stick and verified: its gallery entry, name there, size, SHA-256."""

    entry_id: str
    name: str
    bytes: int
    sha256: str


@dataclass(frozen=True)
class RefusedFile:
    """A picture that was not exported, and why (too large for FAT32, damaged in the gallery)."""

    entry_id: str
    reason: str


@dataclass(frozen=True)
class ExportReport:
    """What an export did. ``unmounted``: the stick was released and may be pulled now."""

    media_label: str
    folder: str
    copied: tuple[ExportedFile, ...]
    refused: tuple[RefusedFile, ...]
    exported_ids: tuple[str, ...]
    unmounted: bool
    unmount_error: str = ""

    @property
    def safe_to_remove(self) -> bool:
        return self.unmounted

    @property
    def message(self) -> str:
        """The sentence for the screen."""
        pictures = len(self.exported_ids)
        text = f"{pictures} picture{'s' if pictures != 1 else ''} copied to {self.folder} on {self.media_label}."
        if self.refused:
            text += f" {len(self.refused)} not copied: " + "; ".join(r.reason for r in self.refused) + "."
        if self.unmounted:
            text += " You can remove the stick."
        else:
            text += f" Do not remove the stick yet: it could not be released ({self.unmount_error})."
        return text


@dataclass(frozen=True)
class _PlannedFile:
    entry: GalleryEntry
    source: Path
    base_name: str
    size: int
    expected_sha256: str | None  # from the sidecar; None for the sidecar itself


# ----------------------------------------------------------------------------------- export
class _StickGone(Exception):
    """Internal: the stick or its folder disappeared (detected by stat, not by an OSError)."""


def export(
    entries: Iterable[GalleryEntry],
    media: RemovableMedia,
    *,
    store: GalleryStore | None,
    folder: str = DEFAULT_EXPORT_FOLDER,
    include_sidecars: bool = False,
    progress: Callable[[ExportProgress], None] | None = None,
) -> ExportReport:
    """Copy ``entries`` to ``folder`` on ``media``, verify, sync, unmount; mark them exported in ``store``.

    ``store=None`` exports without marking (e.g. a second copy for the operator); pass the
    store the entries came from to let the size budget free them later. ``include_sidecars``
    also writes each shot record as ``<name>.json``. ``progress`` is called at every stage and
    file; an exception it raises (e.g. :class:`~app.errors.CancelledError`) stops the export,
    removes the partial file and still unmounts.

    Raises :class:`StickRemovedError`, :class:`StickFullError`, or :class:`StorageError`
    (no stick, symlinked folder, verification failed, …); in every case the gallery is intact
    and the stick is unmounted where it is still there.
    """
    entries = list(entries)
    for entry in entries:
        if not isinstance(entry, GalleryEntry):
            raise InvalidParameterError(f"export takes gallery entries, got {type(entry).__name__}")
    folder_name = safe_file_name(folder, fallback=DEFAULT_EXPORT_FOLDER)
    notify = progress or (lambda _p: None)

    planned, refused = _plan(entries, media, include_sidecars=include_sidecars)
    files_total = len(planned)
    bytes_total = sum(p.size for p in planned)
    notify(ExportProgress("mounting", 0, files_total, 0, bytes_total))
    if not media.present():
        raise StorageError(f"no USB stick is inserted ({media.label})", remedy="insert a USB stick")
    mount_point = media.mount()

    copied: list[ExportedFile] = []
    refused = list(refused)
    unmounted = False
    unmount_error = ""
    mount_fd = folder_fd = -1
    current: str | None = None  # a name created on the stick and not yet verified
    try:
        try:
            mount_fd = os.open(mount_point, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
            folder_fd = _open_export_folder(mount_fd, folder_name, mount_point)
            _check_room(folder_fd, bytes_total, mount_point)
            bytes_done = 0
            for index, item in enumerate(planned):
                notify(ExportProgress("copying", index, files_total, bytes_done, bytes_total, item.base_name))
                _check_still_there(media, mount_fd, folder_fd, folder_name)
                fd, current = _create_exclusive(folder_fd, item.base_name)
                try:
                    written_sha256, written_bytes = _copy_into(item, fd)
                    os.fsync(fd)
                    _drop_cached_pages(fd)
                finally:
                    os.close(fd)
                if item.expected_sha256 is not None and written_sha256 != item.expected_sha256:
                    _unlink_quietly(folder_fd, current)
                    current = None
                    refused.append(RefusedFile(item.entry.id, f"{item.source.name} is damaged in the gallery "
                                                              f"(SHA-256 differs from its sidecar)"))
                    continue
                os.fsync(folder_fd)
                notify(ExportProgress("verifying", index, files_total, bytes_done, bytes_total, current))
                _check_still_there(media, mount_fd, folder_fd, folder_name)
                _verify_written(folder_fd, current, written_bytes, written_sha256, mount_point / folder_name)
                copied.append(ExportedFile(item.entry.id, current, written_bytes, written_sha256))
                current = None
                bytes_done += item.size
            notify(ExportProgress("syncing", files_total, files_total, bytes_total, bytes_total))
            _check_still_there(media, mount_fd, folder_fd, folder_name)
            os.fsync(folder_fd)
            os.fsync(mount_fd)
        except _StickGone as e:
            raise _removed_error(media, copied, current, detail=str(e)) from None
        except OSError as e:
            if e.errno in _PULLED_ERRNOS or not media.present():
                raise _removed_error(media, copied, current, detail=os.strerror(e.errno or 0)) from e
            if current is not None:
                _unlink_quietly(folder_fd, current)
                current = None
            if e.errno in _FULL_ERRNOS:
                raise StickFullError(
                    f"the USB stick {media.label} is full: {len(copied)} of {files_total} files were copied "
                    f"before it ran out of space", copied=[c.name for c in copied]) from e
            raise storage_error_from_os_error(e, action="copy to the USB stick", path=mount_point / folder_name) from e
        except BaseException:
            if current is not None and media.present():
                _unlink_quietly(folder_fd, current)
            raise
        finally:
            _close_quietly(folder_fd, mount_fd)

        notify(ExportProgress("unmounting", files_total, files_total, bytes_total, bytes_total))
        try:
            media.unmount()
            unmounted = True
        except StorageError as e:
            unmount_error = str(e)
            log.warning("could not unmount %s after export: %s", media.label, e)
    finally:
        if not unmounted and not unmount_error:
            # The export failed: release the stick anyway where it is still there.
            try:
                if media.present():
                    media.unmount()
            except StorageError as e:
                log.warning("could not unmount %s after a failed export: %s", media.label, e)

    exported_ids = _fully_exported(planned, copied, refused)
    if store is not None:
        for entry_id in exported_ids:
            store.mark_exported(entry_id, media.label)
    notify(ExportProgress("done", files_total, files_total, bytes_total, bytes_total))
    return ExportReport(
        media_label=media.label,
        folder=folder_name,
        copied=tuple(copied),
        refused=tuple(refused),
        exported_ids=exported_ids,
        unmounted=unmounted,
        unmount_error=unmount_error,
    )


def export_document(media: RemovableMedia, name: str, data: bytes, *, folder: str = DEFAULT_EXPORT_FOLDER) -> str:
    """Write one document the station made (e.g. the operator's counters as CSV) to ``folder`` on
    ``media``, with the same rules as :func:`export`: a safe name, never overwriting (a clash gets
    ``-2``, ``-3`` …), fsync, read-back check, unmount. Returns the name written on the stick.

    Raises :class:`StickRemovedError`, :class:`StickFullError` or :class:`StorageError`; the stick
    is unmounted where it is still there.
    """
    folder_name = safe_file_name(folder, fallback=DEFAULT_EXPORT_FOLDER)
    base_name = safe_file_name(name, fallback="document")
    data = bytes(data)
    if not media.present():
        raise StorageError(f"no USB stick is inserted ({media.label})", remedy="insert a USB stick")
    mount_point = media.mount()
    released = False
    mount_fd = folder_fd = -1
    current: str | None = None
    try:
        try:
            mount_fd = os.open(mount_point, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
            folder_fd = _open_export_folder(mount_fd, folder_name, mount_point)
            _check_room(folder_fd, len(data), mount_point)
            fd, current = _create_exclusive(folder_fd, base_name)
            try:
                write_all(fd, data)
                os.fsync(fd)
                _drop_cached_pages(fd)
            finally:
                os.close(fd)
            os.fsync(folder_fd)
            _check_still_there(media, mount_fd, folder_fd, folder_name)
            _verify_written(folder_fd, current, len(data), hashlib.sha256(data).hexdigest(), mount_point / folder_name)
            written, current = current, None
            os.fsync(mount_fd)
        except _StickGone as e:
            raise _removed_error(media, [], current, detail=str(e)) from None
        except OSError as e:
            if e.errno in _PULLED_ERRNOS or not media.present():
                raise _removed_error(media, [], current, detail=os.strerror(e.errno or 0)) from e
            if current is not None:
                _unlink_quietly(folder_fd, current)
                current = None
            if e.errno in _FULL_ERRNOS:
                raise StickFullError(f"the USB stick {media.label} is full: {base_name} was not copied") from e
            raise storage_error_from_os_error(e, action="copy to the USB stick", path=mount_point / folder_name) from e
        except BaseException:
            if current is not None and media.present():
                _unlink_quietly(folder_fd, current)
            raise
        finally:
            _close_quietly(folder_fd, mount_fd)
        media.unmount()
        released = True
    finally:
        if not released:
            try:
                if media.present():
                    media.unmount()
            except StorageError as e:
                log.warning("could not unmount %s after a failed export: %s", media.label, e)
    return written


def _plan(entries: list[GalleryEntry], media: RemovableMedia, *, include_sidecars: bool
          ) -> tuple[list[_PlannedFile], list[RefusedFile]]:
    planned: list[_PlannedFile] = []
    refused: list[RefusedFile] = []
    limit = media.max_file_bytes
    for entry in entries:
        files = [(entry.image_path, export_file_name(entry, "png"), entry.image_sha256)]
        if include_sidecars:
            files.append((entry.sidecar_path, export_file_name(entry, "json"), None))
        items: list[_PlannedFile] = []
        problem = ""
        for source, name, expected in files:
            try:
                size = os.stat(source).st_size
            except OSError as e:
                problem = f"{source.name} cannot be read from the gallery ({os.strerror(e.errno or 0)})"
                break
            if limit is not None and size > limit:
                problem = (f"{source.name} is {size} bytes, larger than the {limit}-byte limit of "
                           f"{media.fs_type or 'FAT32'} (use an exFAT stick)")
                break
            items.append(_PlannedFile(entry, source, name, size, expected))
        if problem:
            refused.append(RefusedFile(entry.id, problem))
        else:
            planned.extend(items)
    return planned, refused


def _open_export_folder(mount_fd: int, folder_name: str, mount_point: Path) -> int:
    try:
        os.mkdir(folder_name, 0o755, dir_fd=mount_fd)
    except FileExistsError:
        pass
    try:
        return os.open(folder_name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=mount_fd)
    except OSError as e:
        if e.errno in (errno.ELOOP, errno.ENOTDIR):
            raise StorageError(
                f"refusing to export: {mount_point / folder_name} on the USB stick is a symlink or not a folder",
                remedy="use another stick, or remove that entry from it on a computer") from e
        raise


def _check_room(folder_fd: int, bytes_needed: int, mount_point: Path) -> None:
    stats = os.fstatvfs(folder_fd)
    free = stats.f_bavail * stats.f_frsize
    if bytes_needed > free:
        raise StickFullError(f"the USB stick at {mount_point} has {free} bytes free, the export needs {bytes_needed}")


def _check_still_there(media: RemovableMedia, mount_fd: int, folder_fd: int, folder_name: str) -> None:
    """Raise _StickGone if the export folder is no longer the one being written (pulled or swapped)."""
    try:
        by_name = os.stat(folder_name, dir_fd=mount_fd, follow_symlinks=False)
        held = os.fstat(folder_fd)
    except OSError as e:
        raise _StickGone(f"the export folder went away ({os.strerror(e.errno or 0)})") from e
    if (by_name.st_dev, by_name.st_ino) != (held.st_dev, held.st_ino):
        raise _StickGone("the export folder was replaced")
    if not media.present():
        raise _StickGone("the stick is no longer attached")


def _create_exclusive(folder_fd: int, base_name: str) -> tuple[int, str]:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    name = base_name
    for counter in range(2, _MAX_NAME_CLASHES + 2):
        try:
            return os.open(name, flags, 0o644, dir_fd=folder_fd), name
        except FileExistsError:
            name = _name_with_counter(base_name, counter)
    raise StorageError(f"too many files named like {base_name} on the USB stick")


def _copy_into(item: _PlannedFile, fd: int) -> tuple[str, int]:
    """Copy the gallery file to ``fd``; return SHA-256 and size of exactly the bytes written."""
    digest = hashlib.sha256()
    total = 0
    try:
        source = open(item.source, "rb")
    except OSError as e:
        raise storage_error_from_os_error(e, action="read from the gallery", path=item.source) from e
    with source:
        while True:
            try:
                chunk = source.read(_COPY_CHUNK_BYTES)
            except OSError as e:
                raise storage_error_from_os_error(e, action="read from the gallery", path=item.source) from e
            if not chunk:
                break
            digest.update(chunk)
            write_all(fd, chunk)  # OSError here is the stick's
            total += len(chunk)
    return digest.hexdigest(), total


def _drop_cached_pages(fd: int) -> None:
    # After fsync the pages are clean; dropping them makes the verification read hit the device.
    if hasattr(os, "posix_fadvise"):
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        except OSError:
            pass  # only a hint


def _verify_written(folder_fd: int, name: str, expected_bytes: int, expected_sha256: str, where: Path) -> None:
    """Read back the file just written (and only it) and compare size and SHA-256."""
    fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=folder_fd)
    try:
        size = os.fstat(fd).st_size
        digest = hashlib.sha256()
        while chunk := os.read(fd, _COPY_CHUNK_BYTES):
            digest.update(chunk)
    finally:
        os.close(fd)
    if size != expected_bytes or digest.hexdigest() != expected_sha256:
        raise StorageError(
            f"verification failed for {where / name}: read back {size} bytes with SHA-256 {digest.hexdigest()}, "
            f"wrote {expected_bytes} bytes with SHA-256 {expected_sha256}",
            remedy="the stick may be faulty or fake; use another one")


def _close_quietly(*fds: int) -> None:
    """Close the descriptors that were opened (-1: not opened); a failure here must not hide the
    error that is already on its way out."""
    for fd in fds:
        if fd >= 0:
            try:
                os.close(fd)
            except OSError:
                pass


def _unlink_quietly(folder_fd: int, name: str) -> None:
    try:
        os.unlink(name, dir_fd=folder_fd)
    except OSError:
        pass


def _removed_error(media: RemovableMedia, copied: list[ExportedFile], current: str | None, *, detail: str
                   ) -> StickRemovedError:
    partial = [current] if current is not None else []
    text = (f"the USB stick {media.label} was removed during export ({detail}): "
            f"{len(copied)} file(s) were copied and checked before that")
    if partial:
        text += f"; a partial file may be left on the stick: {', '.join(partial)}"
    text += "; the gallery is intact"
    return StickRemovedError(text, copied=[c.name for c in copied], partial=partial)


def _fully_exported(planned: list[_PlannedFile], copied: list[ExportedFile], refused: list[RefusedFile]
                    ) -> tuple[str, ...]:
    """Ids of entries all of whose planned files were copied and none refused, in export order."""
    refused_ids = {r.entry_id for r in refused}
    copied_count: dict[str, int] = {}
    for item in copied:
        copied_count[item.entry_id] = copied_count.get(item.entry_id, 0) + 1
    needed: dict[str, int] = {}
    order: list[str] = []
    for item in planned:
        if item.entry.id not in needed:
            order.append(item.entry.id)
        needed[item.entry.id] = needed.get(item.entry.id, 0) + 1
    return tuple(i for i in order if i not in refused_ids and copied_count.get(i, 0) == needed[i])
