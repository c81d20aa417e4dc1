"""Atomic file writes: a reader, a crash or a power cut sees the old content or the new, never a mix.

The one way the product writes a file it cares about (gallery pictures and sidecars, calibration,
configuration, counters):

1. write the data to a temporary file in the *same folder* as the target (``os.replace`` is only
   atomic within one filesystem), created with ``O_CREAT | O_EXCL | O_NOFOLLOW`` so it can neither
   clobber nor be redirected through a symlink;
2. ``fsync`` the temporary file, so its data is on the medium before its name is;
3. ``os.replace`` it onto the target (atomic on POSIX filesystems);
4. ``fsync`` the folder, so the rename itself survives a power cut.

If anything fails before step 3 the temporary file is removed and the target is untouched. A
process killed between steps 1 and 3 leaves a temporary file behind: its name matches
:func:`is_temporary_name` and :func:`remove_stale_temporaries` deletes such leftovers (the
gallery store calls it when it opens a folder). The writer holds an ``flock`` on its temporary
file from just after creating it until after the rename, and the lock goes with the writer's
death, so a leftover is told from a write in progress (of another process, or another store in
this one) by whether its lock can be taken: only temporaries whose owner is gone are deleted.

Every ``OSError`` becomes a :class:`~app.errors.StorageError` that names the file and says what
went wrong in words (disk full, read-only, permission); the ``OSError`` is kept as ``__cause__``.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import secrets
from pathlib import Path
from typing import Any, Callable

from app.errors import StorageError

__all__ = [
    "write_bytes_atomic",
    "write_text_atomic",
    "write_json_atomic",
    "fsync_directory",
    "is_temporary_name",
    "remove_stale_temporaries",
    "storage_error_from_os_error",
    "write_all",
    "json_bytes",
]

# ".<target name>.<16 hex>.tmp": hidden, recognisable, and unique per write.
_TEMPORARY_SUFFIX = ".tmp"
_TEMPORARY_PATTERN = re.compile(r"^\..+\.[0-9a-f]{16}\.tmp$")

_DISK_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT}

# The one low-level write every atomic write goes through. Tests replace it with a stand-in for a
# full disk (writes what fits, then ENOSPC) or for a crash (the process kills itself mid-write).
_os_write = os.write


def storage_error_from_os_error(error: OSError, *, action: str, path: Path | str) -> StorageError:
    """A :class:`StorageError` that says in words what ``error`` means for ``action`` on ``path``.

    ``action`` is a verb phrase such as ``"write"`` or ``"copy to the USB stick"``. Raise the
    result ``from error`` so the cause stays attached.
    """
    code = error.errno
    if code in _DISK_FULL_ERRNOS:
        return StorageError(
            f"could not {action} {path}: the disk is full ({os.strerror(code)})",
            remedy="free space: export and delete old pictures, or enlarge the storage",
        )
    if code == errno.EROFS:
        return StorageError(
            f"could not {action} {path}: the filesystem is read-only",
            remedy="check the storage for errors; it may have been remounted read-only",
        )
    if code in (errno.EACCES, errno.EPERM):
        return StorageError(
            f"could not {action} {path}: permission denied",
            remedy="check that the kiosk user owns the folder",
        )
    reason = os.strerror(code) if code is not None else str(error)
    return StorageError(f"could not {action} {path}: {reason} (errno {code})")


def write_all(fd: int, data: bytes | bytearray | memoryview) -> None:
    """Write every byte of ``data`` to ``fd``, looping over short writes.

    ``os.write`` may write fewer bytes than asked (a full disk writes what fits, then fails on the
    next call); this helper turns that into either a complete write or an ``OSError``.
    """
    view = memoryview(data).cast("B")
    while view:
        written = _os_write(fd, view)
        if written <= 0:  # never seen from a regular file, but would otherwise loop forever
            raise OSError(errno.EIO, "write returned 0 bytes")
        view = view[written:]


def fsync_directory(path: Path | str) -> None:
    """``fsync`` a folder so that names created, renamed or removed in it survive a power cut."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def is_temporary_name(name: str) -> bool:
    """Whether ``name`` is a temporary file of :func:`write_bytes_atomic` (a leftover if present)."""
    return bool(_TEMPORARY_PATTERN.match(name))


def _owner_is_gone(path: Path) -> bool:
    """Whether nobody holds the writer's lock on temporary file ``path`` (see the module doc)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    finally:
        os.close(fd)       # releases the probe's own lock
    return True


def remove_stale_temporaries(folder: Path | str) -> list[Path]:
    """Delete leftover temporary files in ``folder`` (not recursive) whose writer is gone; return
    what was deleted. A temporary file whose writer still holds its lock is left alone."""
    folder = Path(folder)
    removed: list[Path] = []
    try:
        names = os.listdir(folder)
    except FileNotFoundError:
        return removed
    for name in sorted(names):
        candidate = folder / name
        if (is_temporary_name(name) and candidate.is_file() and not candidate.is_symlink()
                and _owner_is_gone(candidate)):
            try:
                candidate.unlink()
            except FileNotFoundError:
                continue
            removed.append(candidate)
    if removed:
        fsync_directory(folder)
    return removed


def _temporary_path_for(target: Path) -> Path:
    return target.with_name(f".{target.name}.{secrets.token_hex(8)}{_TEMPORARY_SUFFIX}")


def write_bytes_atomic(path: Path | str, data: bytes | bytearray | memoryview, *, mode: int = 0o644) -> None:
    """Replace the file at ``path`` with ``data`` atomically and durably (see the module docstring).

    ``mode`` is the permission of the new file (before the umask). The target's folder must exist.
    Raises :class:`StorageError` (disk full, read-only, permission …) with the ``OSError`` as cause;
    then the target is unchanged and no temporary file is left.
    """
    target = Path(path)
    temporary = _temporary_path_for(target)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(temporary, flags, mode)
    except OSError as e:
        raise storage_error_from_os_error(e, action="write", path=target) from e
    try:
        # Held until the rename (the name is gone then): marks the temporary file as in use.
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        write_all(fd, data)
        os.fsync(fd)
        os.replace(temporary, target)
    except BaseException as e:
        # Any failure (also KeyboardInterrupt) before the rename: the target is untouched; remove
        # the partial temporary file so nothing half-written stays behind.
        try:
            os.unlink(temporary)
        except FileNotFoundError:
            pass
        except OSError:
            pass  # the folder went away or became read-only: nothing more can be done here
        os.close(fd)
        if isinstance(e, OSError):
            raise storage_error_from_os_error(e, action="write", path=target) from e
        raise
    os.close(fd)
    try:
        fsync_directory(target.parent)
    except OSError as e:
        raise storage_error_from_os_error(e, action="sync the folder of", path=target) from e


def write_text_atomic(path: Path | str, text: str, *, encoding: str = "utf-8", mode: int = 0o644) -> None:
    """:func:`write_bytes_atomic` for text (UTF-8 by default; newlines are written as given)."""
    write_bytes_atomic(path, text.encode(encoding), mode=mode)


def _json_default(value: Any) -> Any:
    # numpy scalars and arrays appear in shot records; convert without importing numpy here.
    if hasattr(value, "tolist") and callable(value.tolist):
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable (got {value!r})")


def json_bytes(obj: Any, *, indent: int | None = 2, sort_keys: bool = True,
               default: Callable[[Any], Any] | None = None) -> bytes:
    """``obj`` as UTF-8 JSON with a final newline; NaN and infinities are refused (not JSON).

    numpy scalars and arrays, sets and paths are converted; anything else unknown raises
    ``TypeError``/``ValueError`` naming the value.
    """
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, ensure_ascii=False,
                      allow_nan=False, default=default or _json_default)
    return (text + "\n").encode("utf-8")


def write_json_atomic(path: Path | str, obj: Any, *, indent: int | None = 2, sort_keys: bool = True,
                      mode: int = 0o644) -> None:
    """Write ``obj`` as JSON atomically (see :func:`json_bytes` for what is accepted).

    The object is serialised completely before anything is written, so an unserialisable value
    raises ``TypeError``/``ValueError`` and leaves the target untouched.
    """
    write_bytes_atomic(path, json_bytes(obj, indent=indent, sort_keys=sort_keys), mode=mode)
