"""One writer per gallery folder: an ``flock`` on ``<folder>/.lock``, held while a store is open.

A second process that opens the same gallery waits up to its timeout for the first to close it,
then gets a :class:`~app.errors.StorageError` saying the gallery is in use. The lock file stays
empty (its content never changes, so a gallery's files hash the same whoever opened it). The kernel drops the lock when its holder dies, however it dies,
so a crashed kiosk never leaves the gallery locked.

Within one process the lock is shared: stores opened on the same folder (a test reopening it, the
UI and an export) take one lock, counted, and one re-entrant thread lock, so that their changes and
the recovery at open are serialised as if they were one store.
"""

from __future__ import annotations

import errno
import fcntl
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from app.errors import StorageError

LOCK_NAME = ".lock"
DEFAULT_LOCK_TIMEOUT_S = 10.0
_POLL_S = 0.05

_registry_lock = threading.Lock()
_held: dict[tuple[int, int], "FolderLock"] = {}


@dataclass(eq=False)
class FolderLock:
    """The held lock of one folder in this process (see the module docstring)."""

    key: tuple[int, int]
    fd: int
    path: Path
    users: int = 0
    mutex: threading.RLock = field(default_factory=threading.RLock)


def acquire(folder: Path, *, timeout_s: float = DEFAULT_LOCK_TIMEOUT_S) -> FolderLock:
    """Take (or share, within this process) the writer's lock of ``folder``; StorageError if
    another process holds it for longer than ``timeout_s`` or the lock file cannot be made."""
    path = Path(folder) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as e:
        from app.io.atomic import storage_error_from_os_error

        raise storage_error_from_os_error(e, action="create the gallery's lock file", path=path) from e
    info = os.fstat(fd)
    key = (info.st_dev, info.st_ino)
    deadline = time.monotonic() + max(timeout_s, 0.0)
    while True:
        with _registry_lock:
            # Checked and taken in one critical section: two threads of this process share one lock.
            held = _held.get(key)
            if held is not None:
                os.close(fd)
                held.users += 1
                return held
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                    os.close(fd)
                    raise StorageError(f"cannot lock the gallery {folder}: {os.strerror(e.errno)}") from e
            else:
                held = _held[key] = FolderLock(key, fd, path, users=1)
                return held
        if time.monotonic() >= deadline:
            os.close(fd)
            raise StorageError(
                f"the gallery {folder} is in use by another process; waited {timeout_s:g} s",
                remedy="stop the other kiosk or command using this gallery, or give each its own folder")
        time.sleep(_POLL_S)


def release(lock: FolderLock) -> None:
    """Give back one use of ``lock``; the last one closes it (and the kernel drops the flock)."""
    with _registry_lock:
        lock.users -= 1
        if lock.users > 0:
            return
        _held.pop(lock.key, None)
        os.close(lock.fd)
