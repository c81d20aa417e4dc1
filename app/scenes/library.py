"""The station's scene list: the bundled scenes plus the curator's own, imported from a USB stick
into the data partition.

On disk (``<data>/scenes/``, :func:`default_library_root`)::

    <name>/<name>.glb | <name>.gltf (+ the files a .gltf refers to, same relative paths)
    <name>/thumbnail.png          rendered by the product at import
    <name>/scene.json             display name, hidden, what the inspection found, where it came from
    bundled.json                  names and hidden flags the operator set for bundled scenes

An import is atomic: everything is copied into a hidden temporary folder next to the others
(``.<name>.<16 hex>.import``), every file fsynced and compared with what was read, the copy is
loaded again, and only then is the folder renamed into place (one ``rename``, then the parent
folder is fsynced). A stick pulled mid-copy, a full disk or a file that fails to load leaves the
list as it was; leftovers of a crash are removed when the library opens. Removing renames the
folder away before deleting it, so a scene is either listed whole or not at all.

Names are short slugs (``[a-z0-9-]``, :func:`slug`) and unique across bundled and imported scenes.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import shutil
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable
from urllib.parse import unquote

from app.errors import InvalidParameterError, SceneError, StorageError
from app.io.atomic import fsync_directory, storage_error_from_os_error, write_all, write_bytes_atomic, write_json_atomic

SCENE_SUFFIXES = (".glb", ".gltf")
MAX_NAME_LENGTH = 40
MAX_DISPLAY_NAME_LENGTH = 60
_IMPORT_PATTERN = re.compile(r"^\..+\.[0-9a-f]{16}\.(import|remove)$")
_CHUNK = 1 << 20


def default_library_root() -> Path:
    from app.config import data_directory

    return data_directory() / "scenes"


def slug(text: str) -> str:
    """A scene name from any text: lower case ASCII letters, digits and single hyphens."""
    s = re.sub(r"[^a-z0-9]+", "-", str(text).lower()).strip("-")
    return s[:MAX_NAME_LENGTH].strip("-")


@dataclass(frozen=True)
class LibraryEntry:
    name: str
    display_name: str
    path: Path
    thumbnail: Path | None
    hidden: bool = False
    bundled: bool = False
    info: dict = field(default_factory=dict, repr=False)     # scene.json of an imported scene
    picture: Path | None = None     # a picture the station made of it (scripts/make_scene_pictures.py)


class SceneLibrary:
    """The scene list (see the module docstring). ``root`` is created when missing."""

    def __init__(self, root: Path | str | None = None, *, bundled_dir: Path | None = None):
        from app.render.scene import BUNDLED_SCENES_DIR

        self.root = Path(root) if root is not None else default_library_root()
        self.bundled_dir = Path(bundled_dir) if bundled_dir is not None else BUNDLED_SCENES_DIR
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise storage_error_from_os_error(e, action="create the scene folder", path=self.root) from e
        self._remove_leftovers()

    # ------------------------------------------------------------------ reading
    def entries(self, *, include_hidden: bool = True) -> list[LibraryEntry]:
        """The curator's imported scenes first (by display name), then the bundled ones (file order)."""
        overrides = self._bundled_overrides()
        bundled = []
        for path in sorted(self.bundled_dir.glob("*.glb")):
            name = path.stem
            thumb = path.with_suffix(".png")
            picture = self.bundled_dir / "pictures" / f"{name}.jpg"
            bundled.append(LibraryEntry(name, overrides["names"].get(name) or _bundled_display_name(path), path,
                                    thumb if thumb.is_file() else None, name in overrides["hidden"], True,
                                    picture=picture if picture.is_file() else None))
        imported = []
        for folder in sorted(self.root.iterdir()) if self.root.is_dir() else []:
            entry = self._imported(folder)
            if entry is not None:
                imported.append(entry)
        out = sorted(imported, key=lambda e: e.display_name.lower()) + bundled
        return [e for e in out if include_hidden or not e.hidden]

    def visitor_entries(self) -> list[LibraryEntry]:
        return self.entries(include_hidden=False)

    def find(self, name: str) -> LibraryEntry:
        for e in self.entries():
            if e.name == name:
                return e
        names = ", ".join(e.name for e in self.entries()) or "none"
        raise SceneError(f"no scene named {name!r} in the list (scenes: {names})")

    def _imported(self, folder: Path) -> LibraryEntry | None:
        if folder.name.startswith(".") or not folder.is_dir() or folder.is_symlink():
            return None
        try:
            info = json.loads((folder / "scene.json").read_text(encoding="utf-8"))
            path = folder / info["file"]
        except (OSError, ValueError, KeyError, TypeError):
            return None            # not a complete import: never listed
        if path.parent != folder or not path.is_file():
            return None
        thumb = folder / "thumbnail.png"
        return LibraryEntry(folder.name, str(info.get("display_name") or folder.name), path,
                            thumb if thumb.is_file() else None, bool(info.get("hidden", False)), False, info)

    # ------------------------------------------------------------------ changing
    def add(self, source: Path | str, *, name: str | None = None, display_name: str | None = None, ctx=None,
            progress: Callable[[str], None] | None = None) -> LibraryEntry:
        """Import a .glb/.gltf file (from a stick): inspect it, copy it atomically, list it.

        Raises :class:`SceneError` for a refused file or a taken name, :class:`StorageError` for a
        pulled stick or a full disk; the list is unchanged then.
        """
        from app.scenes.inspect import inspect_scene

        source = Path(source)
        say = progress or (lambda _message: None)
        if source.suffix.lower() not in SCENE_SUFFIXES:
            raise SceneError(f"{source.name}: not a glTF scene (.glb or .gltf)")
        name = slug(name if name is not None else source.stem)
        if not name:
            raise InvalidParameterError(f"no usable scene name in {source.stem!r}: give one with letters or digits")
        self._check_name_free(name)
        say(f"checking {source.name}")
        report = inspect_scene(source, ctx=ctx)
        if not report.ok:
            raise SceneError(f"{source.name} refused: {report.message}")
        files = _files_of(source)
        folder = self.root / name
        temporary = self.root / f".{name}.{secrets.token_hex(8)}.import"
        try:
            temporary.mkdir()
        except OSError as e:
            raise storage_error_from_os_error(e, action="create", path=temporary) from e
        try:
            digest = ""
            for k, relative in enumerate(files):
                say(f"copying {relative} ({k + 1}/{len(files)})")
                target_name = f"{name}{source.suffix.lower()}" if k == 0 else relative
                d = _copy_file(source.parent / relative, temporary / target_name)
                digest = digest or d
            copied = temporary / f"{name}{source.suffix.lower()}"
            say("checking the copy")
            from app.render.scene import load_scene

            scene = load_scene(copied)      # the bytes that arrived, not the ones on the stick
            info = {"name": name, "display_name": _display_name(display_name or report.display_name or name),
                    "hidden": False, "file": copied.name, "source_name": source.name, "sha256": digest,
                    "imported_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "bytes": report.file_bytes,
                    "triangles": scene.triangle_count, "draw_calls": report.draw_calls, "textures": report.textures,
                    "near_m": report.near_m, "far_m": None if report.far_m == float("inf") else report.far_m,
                    "focus_m": report.focus_m, "focus_from_file": report.focus_from_file,
                    "camera_from_file": report.camera_from_file}
            write_bytes_atomic(temporary / "thumbnail.png", report.thumbnail_png)
            write_json_atomic(temporary / "scene.json", info)
            fsync_directory(temporary)
            self._check_name_free(name)
            try:
                os.rename(temporary, folder)
            except OSError as e:
                raise storage_error_from_os_error(e, action="move the imported scene into", path=folder) from e
            fsync_directory(self.root)
        except BaseException:
            shutil.rmtree(temporary, ignore_errors=True)
            raise
        say(f"imported {source.name} as {name}")
        return self.find(name)

    def rename(self, name: str, display_name: str) -> LibraryEntry:
        """Change the name visitors see (the scene's id stays)."""
        entry = self.find(name)
        text = _display_name(display_name)
        if entry.bundled:
            overrides = self._bundled_overrides()
            overrides["names"][name] = text
            self._write_bundled_overrides(overrides)
        else:
            write_json_atomic(entry.path.parent / "scene.json", entry.info | {"display_name": text})
        return self.find(name)

    def set_hidden(self, name: str, hidden: bool) -> LibraryEntry:
        """Hide a scene from visitors (or show it again); it stays in the operator's list."""
        entry = self.find(name)
        if entry.bundled:
            overrides = self._bundled_overrides()
            overrides["hidden"] = sorted(set(overrides["hidden"]) - {name} | ({name} if hidden else set()))
            self._write_bundled_overrides(overrides)
        else:
            write_json_atomic(entry.path.parent / "scene.json", entry.info | {"hidden": bool(hidden)})
        return self.find(name)

    def remove(self, name: str) -> None:
        """Delete an imported scene (bundled scenes can only be hidden)."""
        entry = self.find(name)
        if entry.bundled:
            raise SceneError(f"{name} is a bundled scene: it can be hidden, not removed")
        folder = entry.path.parent
        doomed = self.root / f".{name}.{secrets.token_hex(8)}.remove"
        try:
            os.rename(folder, doomed)
            fsync_directory(self.root)
        except OSError as e:
            raise storage_error_from_os_error(e, action="remove", path=folder) from e
        shutil.rmtree(doomed, ignore_errors=True)

    # ------------------------------------------------------------------ helpers
    def _check_name_free(self, name: str) -> None:
        if any(e.name == name for e in self.entries()) or (self.root / name).exists():
            raise SceneError(f"a scene named {name!r} is already in the list: choose another name or remove the old one")

    def _bundled_overrides(self) -> dict:
        try:
            data = json.loads((self.root / "bundled.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = {}
        names = data.get("names") if isinstance(data.get("names"), dict) else {}
        hidden = data.get("hidden") if isinstance(data.get("hidden"), list) else []
        return {"names": {str(k): str(v) for k, v in names.items()}, "hidden": [str(h) for h in hidden]}

    def _write_bundled_overrides(self, overrides: dict) -> None:
        write_json_atomic(self.root / "bundled.json", overrides)

    def _remove_leftovers(self) -> None:
        for child in self.root.iterdir():
            if _IMPORT_PATTERN.match(child.name) and child.is_dir() and not child.is_symlink():
                shutil.rmtree(child, ignore_errors=True)


def scene_files_on(folder: Path | str, *, depth: int = 1) -> list[Path]:
    """The .glb/.gltf files on a mounted stick: its top folder and ``depth`` folders below, hidden
    folders and symbolic links skipped, sorted."""
    found = []
    folder = Path(folder)

    def walk(d: Path, level: int):
        try:
            children = sorted(d.iterdir())
        except OSError:
            return
        for child in children:
            if child.name.startswith(".") or child.is_symlink():
                continue
            if child.is_dir() and level < depth:
                walk(child, level + 1)
            elif child.is_file() and child.suffix.lower() in SCENE_SUFFIXES:
                found.append(child)

    walk(folder, 0)
    return found


def _bundled_display_name(path: Path) -> str:
    """``extras.display_name`` of a bundled GLB, read from its JSON chunk alone (no full load)."""
    import struct

    try:
        with open(path, "rb") as f:
            header = f.read(20)
            length = struct.unpack_from("<I", header, 12)[0]
            doc = json.loads(f.read(min(length, 1 << 22)))
        scene = doc["scenes"][doc.get("scene", 0)]
        return str((scene.get("extras") or {}).get("display_name") or path.stem)
    except (OSError, ValueError, KeyError, IndexError, TypeError, struct.error):
        return path.stem


def _display_name(text: str) -> str:
    t = " ".join(str(text).split())
    if not t:
        raise InvalidParameterError("a scene's name must not be empty")
    return t[:MAX_DISPLAY_NAME_LENGTH]


def _files_of(source: Path) -> list[str]:
    """The scene file and, for a .gltf, every external file it names (relative paths inside its
    folder); the scene file first."""
    if source.suffix.lower() != ".gltf":
        return [source.name]
    try:
        doc = json.loads(source.read_bytes())
    except (OSError, ValueError) as e:
        raise SceneError(f"{source.name} cannot be read as glTF JSON: {e}") from e
    files = [source.name]
    for kind in ("buffers", "images"):
        for item in doc.get(kind) or []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if not uri or uri.startswith("data:"):
                continue
            relative = unquote(uri)
            if relative.startswith(("/", "\\")) or ".." in Path(relative).parts:
                raise SceneError(f"{source.name}: {kind} refer to {uri!r}, outside the scene's folder")
            if relative not in files:
                files.append(relative)
    return files


def _copy_file(source: Path, target: Path) -> str:
    """Copy ``source`` to the new file ``target`` (fsynced), read in chunks; return its sha256.

    A read that fails (the stick pulled) or a source that changes size while it is read is a
    :class:`StorageError` saying the stick went away; a failed write says why (disk full …).
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256()
    try:
        src = os.open(source, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
    except OSError as e:
        raise StorageError(f"cannot read {source.name} from the USB stick ({e.strerror}): was it removed?",
                           remedy="insert the stick again and repeat the import") from e
    try:
        expected = os.fstat(src).st_size
        if not stat.S_ISREG(os.fstat(src).st_mode):
            raise SceneError(f"{source.name} is not a regular file")
        try:
            dst = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as e:
            raise storage_error_from_os_error(e, action="write", path=target) from e
        try:
            total = 0
            while True:
                try:
                    chunk = os.read(src, _CHUNK)
                except OSError as e:
                    raise StorageError(f"the USB stick went away while {source.name} was copied ({e.strerror}); "
                                       f"nothing was imported", remedy="insert the stick again and repeat the import") from e
                if not chunk:
                    break
                digest.update(chunk)
                total += len(chunk)
                try:
                    write_all(dst, chunk)
                except OSError as e:
                    raise storage_error_from_os_error(e, action="write", path=target) from e
            if total != expected:
                raise StorageError(f"{source.name} changed size while it was copied ({total} of {expected} bytes): "
                                   f"the stick went away? Nothing was imported",
                                   remedy="insert the stick again and repeat the import")
            try:
                os.fsync(dst)
            except OSError as e:
                raise storage_error_from_os_error(e, action="write", path=target) from e
        finally:
            os.close(dst)
    finally:
        os.close(src)
    written = hashlib.sha256()
    with open(target, "rb") as f:
        for chunk in iter(lambda: f.read(_CHUNK), b""):
            written.update(chunk)
    if written.hexdigest() != digest.hexdigest():
        raise StorageError(f"the copy of {source.name} differs from what was read: the data partition may be failing",
                           remedy="check the storage; repeat the import")
    return digest.hexdigest()
