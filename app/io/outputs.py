"""The files one command writes (``--out``, ``--out-linear``, the shot record beside ``--out``):
checked before the work starts, written all or none.

:meth:`OutputSet.check` runs before a shot (or a reference render) starts and refuses, with
:class:`~app.errors.InvalidParameterError` naming the path:

- a wrong extension for what the flag writes;
- a path that is a folder, or whose folder is a file, or lies in ``/proc``, ``/sys`` or ``/dev``,
  or whose folder cannot be created or written (read-only file system, permissions);
- two outputs on the same file;
- a folder for many files (``--layers-out``) that is a file, or already holds files (they would be
  mixed with or replaced by this shot's) unless ``--force`` is given; its files are written while
  the shot runs, each atomically, not as part of the set;
- replacing a file that the command was not asked for by name: the shot record
  ``<out>.json`` replaces only an earlier shot record (a JSON file whose ``software.name`` is this
  product) unless ``--force`` is given. Files named by a flag are the user's to replace.

:meth:`OutputSet.write` then creates the missing folders, writes every file to a temporary file in
its folder (fsynced, with the writer's lock of :mod:`app.io.atomic`), and only when all are
written renames them into place. If any write or rename fails (disk full, the folder removed under
it) every temporary file is removed and every target already renamed is put back as it was (its
earlier content kept under a hard link until the end), so the command leaves all of its outputs or
none, and :class:`~app.errors.StorageError` says why.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from app.errors import InvalidParameterError

PRODUCT_NAME = "bokeh-booth"
_FORBIDDEN_ROOTS = ("/proc", "/sys", "/dev")


@dataclass(frozen=True)
class Output:
    flag: str
    path: Path
    named: bool          # named by the user (a flag), or derived (the record beside --out)


class OutputSet:
    """See the module docstring. ``force``: derived outputs may replace any file."""

    def __init__(self, *, force: bool = False):
        self.force = force
        self.outputs: list[Output] = []
        self.folders: list[Output] = []

    def add_folder(self, flag: str, path: str | os.PathLike | None) -> Path | None:
        """Register a folder the command fills (None: the flag was not given)."""
        if path is None or path == "":
            return None
        text = os.fspath(path)
        if "\x00" in text:
            raise InvalidParameterError(f"{flag} {text!r}: a path may not contain a NUL character")
        self.folders.append(Output(flag, Path(text), True))
        return Path(text)

    def add(self, flag: str, path: str | os.PathLike | None, *, suffixes: tuple[str, ...], named: bool = True,
            what: str = "") -> Path | None:
        """Register an output (None: the flag was not given); its extension is checked now."""
        if path is None or path == "":
            return None
        text = os.fspath(path)
        if "\x00" in text:
            raise InvalidParameterError(f"{flag} {text!r}: a path may not contain a NUL character")
        target = Path(text)
        if target.suffix.lower() not in suffixes:
            raise InvalidParameterError(f"{flag} {text}: write {' or '.join(suffixes)}" + (f" ({what})" if what else ""))
        self.outputs.append(Output(flag, target, named))
        return target

    # ------------------------------------------------------------------------------ check
    def check(self) -> None:
        """Refuse, before any work, every output that could not be written (module docstring)."""
        seen: dict[str, Output] = {}
        for out in self.outputs:
            key = os.path.realpath(out.path)
            if key in seen:
                raise InvalidParameterError(f"{out.flag} {out.path} and {seen[key].flag} {seen[key].path} "
                                            "are the same file")
            seen[key] = out
            self._check_one(out, key)
        for folder in self.folders:
            self._check_folder(folder)

    def _check_folder(self, out: Output) -> None:
        where = f"{out.flag} {out.path}"
        real = os.path.realpath(out.path)
        for root in _FORBIDDEN_ROOTS:
            if real == root or real.startswith(root + "/"):
                raise InvalidParameterError(f"{where}: {root} is not a place for pictures")
        path = Path(real)
        if path.exists():
            if not path.is_dir():
                raise InvalidParameterError(f"{where} is not a folder")
            try:
                holds_files = any(path.iterdir())
            except OSError as e:
                raise InvalidParameterError(f"{where} cannot be read: {e.strerror}") from e
            if holds_files and not self.force:
                raise InvalidParameterError(f"{where} already holds files; this shot's would be mixed with them "
                                            "(or replace them): give an empty or new folder, or --force")
        self._check_parent_writable(where, path / "x")

    def _check_one(self, out: Output, real: str) -> None:
        where = f"{out.flag} {out.path}"
        for root in _FORBIDDEN_ROOTS:
            if real == root or real.startswith(root + "/"):
                raise InvalidParameterError(f"{where}: {root} is not a place for pictures")
        path = Path(real)
        if path.is_dir():
            raise InvalidParameterError(f"{where} is a folder, not a file")
        if path.exists() or path.is_symlink():
            if not path.is_file():
                raise InvalidParameterError(f"{where} exists and is not a regular file")
            if not out.named and not self.force and not _is_our_record(path):
                raise InvalidParameterError(f"{where} exists and is not a shot record of this program: "
                                            "it would be replaced; move it, or give --force")
        self._check_parent_writable(where, path)

    @staticmethod
    def _check_parent_writable(where: str, path: Path) -> None:
        """The nearest existing folder of ``path`` must be a folder we may write in (we create the rest)."""
        folder = path.parent
        while not folder.exists():
            folder = folder.parent
        if not folder.is_dir():
            raise InvalidParameterError(f"{where}: {folder} is a file, not a folder")
        if not os.access(folder, os.W_OK | os.X_OK):
            reason = "on a read-only file system" if _read_only(folder) else "not writable"
            raise InvalidParameterError(f"{where}: the folder {folder} is {reason}")

    # ------------------------------------------------------------------------------ write
    def write(self, contents: dict[Path, bytes]) -> None:
        """Write ``contents`` (a path of :meth:`add` → its bytes) all or none (module docstring)."""
        from app.io.atomic import fsync_directory, storage_error_from_os_error, write_all

        import fcntl

        staged: list[tuple[Path, Path, int]] = []        # (target, temporary, fd)
        renamed: list[tuple[Path, Path | None]] = []     # (target, backup of its earlier content)
        pending: list[Path] = []                         # a backup whose target is not replaced yet
        current = None
        try:
            for target, data in contents.items():
                current = target
                target.parent.mkdir(parents=True, exist_ok=True)
                temporary = target.with_name(f".{target.name}.{secrets.token_hex(8)}.tmp")
                fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
                staged.append((target, temporary, fd))
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                write_all(fd, data)
                os.fsync(fd)
            for target, temporary, _ in staged:
                current = target
                backup = None
                if target.exists():
                    backup = target.with_name(f".{target.name}.{secrets.token_hex(8)}.was")
                    os.link(target, backup)
                    pending.append(backup)
                os.replace(temporary, target)
                pending.clear()
                renamed.append((target, backup))
            for folder in {target.parent for target, _, _ in staged}:
                fsync_directory(folder)
        except OSError as e:
            self._roll_back(staged, renamed, pending)
            raise storage_error_from_os_error(e, action="write", path=current) from e
        except BaseException:
            self._roll_back(staged, renamed, pending)
            raise
        finally:
            for _, _, fd in staged:
                try:
                    os.close(fd)
                except OSError:
                    pass
        for _, backup in renamed:
            if backup is not None:
                try:
                    os.unlink(backup)
                except OSError:
                    pass

    @staticmethod
    def _roll_back(staged, renamed, pending) -> None:
        for backup in pending:              # its target was not replaced: the link goes
            try:
                os.unlink(backup)
            except OSError:
                pass
        for target, backup in reversed(renamed):
            try:
                if backup is not None:
                    os.replace(backup, target)       # its earlier content, as it was
                else:
                    os.unlink(target)
            except OSError:
                pass
        for _, temporary, _ in staged:
            try:
                os.unlink(temporary)
            except OSError:
                pass


def _is_our_record(path: Path) -> bool:
    try:
        if path.stat().st_size > 16 * 2**20:
            return False
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return False
    software = data.get("software") if isinstance(data, dict) else None
    return isinstance(software, dict) and software.get("name") == PRODUCT_NAME


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return False

