"""What a glTF file must pass before anything in it is decoded: the shapes of its JSON, the files
it may open, and a budget of the work and memory it asks for.

A scene is hostile input (a visitor's USB stick, a download): the station must accept or refuse
any file within :data:`LOAD_SECONDS` and :data:`LOAD_BYTES`. Three checks, in this order, keep it
so; each raises :class:`app.errors.SceneError` naming the problem:

1. :func:`validate_document` — every object the loader reads has the type the glTF 2.0 schema
   gives it (an index is a non-negative integer, ``baseColorFactor`` four finite numbers, every
   extension an object, …) and the scene's ``extras`` have the types this product defines. After
   it, the loader can read fields without guarding each one.
2. :func:`scene_budget` — walks the node hierarchy of the default scene on the plain JSON and adds
   up what loading and rendering it would cost: primitive instances (one per node × primitive:
   the loader bakes each into world space), vertices and triangles after baking (flat-shaded
   primitives are split to three vertices a triangle), draw calls (the renderer batches every
   part of one material into one draw) and decoded texture pixels (read from the PNG/JPEG
   headers, never decoded). Anything over a limit is refused before the first array is built.
3. :func:`read_scene_file` — files are opened only if they are regular files inside the scene's
   folder (after resolving ``..`` and symbolic links); FIFOs, devices, sockets and directories
   are refused from ``stat`` before ``open``, and the open itself neither follows a link nor waits.

The limits, and why (measured on llvmpipe, 2 cores; see the issue-11 note):

- :data:`MAX_PRIMITIVE_INSTANCES` = 5 000: the loader spends ~0.26 ms of Python per instance
  (transform, normals, checks; measured with 5 000 on a loaded 2-core machine), and the whole
  ``plan`` of 10 000 small instances took 7.1 s there: half that leaves room for a busier machine.
- :data:`MAX_DRAW_CALLS` = 1 000 materials in use: a draw costs ~0.1 ms per pass on llvmpipe and a
  shot makes tens of passes; a thousand keeps a layer pass under a second.
- :data:`MAX_TEXTURE_PIXELS` = 2²³ (8.4 Mpx, one 4096×2048 image or eight 1024² ones) in all:
  each pixel costs 4 bytes in the scene, 16 bytes linear float while uploading and 11–21 bytes
  with mipmaps on the GPU (llvmpipe's GPU memory is process memory). One 4096² image (2²⁴) took
  7.7 s and 896 MiB to load and plan on the loaded 2-core machine: too near the bound; half of it
  keeps both well inside.
- vertices and triangles: the loader's existing limits (3 M, 2 M), now counted before decoding
  and over instances (a mesh used by 1 000 nodes costs 1 000 times).
"""

from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

from app.errors import SceneError

LOAD_SECONDS = 10.0
LOAD_BYTES = 1536 * 1024 * 1024

MAX_PRIMITIVE_INSTANCES = 5_000
MAX_DRAW_CALLS = 1_000
MAX_TEXTURE_PIXELS = 1 << 23
MAX_PRIMITIVES_DECLARED = 50_000      # primitives in all meshes, counted before the shape check
MAX_JSON_OBJECTS_PARSED = 1_000_000   # '{' in the JSON text (an upper bound of its objects)

_MODE_TRIANGLES, _MODE_STRIP, _MODE_FAN = 4, 5, 6


# ------------------------------------------------------------------------------------ JSON shapes
# A schema node is a callable check(value, path) raising SceneError. The table follows the glTF 2.0
# JSON schema's types for the properties this loader reads (and a few it only passes through).

class _Refused(Exception):
    """Internal: a shape check failed at ``path``; turned into SceneError with the file's name."""

    def __init__(self, path: str, expected: str, value):
        text = repr(value)
        super().__init__(f"{path or 'the glTF JSON'} must be {expected}, "
                         f"got {text if len(text) <= 60 else text[:57] + '...'}")


def _index(value, path):
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise _Refused(path, "a non-negative integer", value)


def _number(value, path):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Refused(path, "a number", value)
    try:
        finite = math.isfinite(value)
    except OverflowError:               # an integer too large for a float
        finite = False
    if not finite:
        raise _Refused(path, "a finite number", value)


def _string(value, path):
    if not isinstance(value, str):
        raise _Refused(path, "a string", value)


def _boolean(value, path):
    if not isinstance(value, bool):
        raise _Refused(path, "true or false", value)


def _anything(value, path):
    return None


def _list_of(item, length: int | None = None, *, min_length: int = 0):
    def check(value, path):
        if not isinstance(value, list):
            raise _Refused(path, "a list" if length is None else f"a list of {length}", value)
        if length is not None and len(value) != length:
            raise _Refused(path, f"a list of {length}", value)
        if len(value) < min_length:
            raise _Refused(path, f"a list of at least {min_length}", value)
        for k, v in enumerate(value):
            item(v, f"{path}[{k}]")
    return check


def _object(fields: dict | None = None, *, required=(), extensions: dict | None = None, extras=_anything,
            values=None):
    """An object whose listed ``fields`` have their checks; ``extensions`` maps an extension's name
    to the check of its object (any other extension must still be an object); ``values`` checks
    every value of a map-like object (``attributes``)."""
    fields = fields or {}

    def check(value, path):
        if not isinstance(value, dict):
            raise _Refused(path, "an object", value)
        for key in required:
            if key not in value:
                raise _Refused(path, f"an object with '{key}'", value)
        for key, v in value.items():
            where = f"{path}.{key}" if path else key
            if key == "extensions":
                if not isinstance(v, dict):
                    raise _Refused(where, "an object", v)
                for name, ext in v.items():
                    (extensions or {}).get(name, _object())(ext, f"{where}.{name}")
            elif key == "extras":
                extras(v, where)
            elif key in fields:
                fields[key](v, where)
            elif values is not None:
                values(v, where)
    return check


_NAMED = {"name": _string}
_TEXTURE_TRANSFORM = _object({"offset": _list_of(_number, 2), "rotation": _number, "scale": _list_of(_number, 2),
                              "texCoord": _index})
_TEXTURE_INFO = _object({**_NAMED, "index": _index, "texCoord": _index, "scale": _number, "strength": _number},
                        required=("index",), extensions={"KHR_texture_transform": _TEXTURE_TRANSFORM})
_SCENE_EXTRAS = _object({"background_linear": _list_of(_number, 3), "ambient_linear": _list_of(_number, 3),
                         "exposure": _number, "focus_m": _number, "display_name": _string, "environment": _string})
_LIGHT = _object({**_NAMED, "type": _string, "color": _list_of(_number, 3), "intensity": _number, "range": _number,
                  "spot": _object({"innerConeAngle": _number, "outerConeAngle": _number})}, required=("type",))

_COLLECTIONS = {
    "accessors": _object({**_NAMED, "bufferView": _index, "byteOffset": _index, "componentType": _index,
                          "normalized": _boolean, "count": _index, "type": _string,
                          "max": _list_of(_number), "min": _list_of(_number), "sparse": _object()},
                         required=("componentType", "count", "type")),
    "animations": _object(),
    "buffers": _object({**_NAMED, "uri": _string, "byteLength": _index}, required=("byteLength",)),
    "bufferViews": _object({**_NAMED, "buffer": _index, "byteOffset": _index, "byteLength": _index,
                            "byteStride": _index, "target": _index}, required=("buffer", "byteLength")),
    "cameras": _object({**_NAMED, "type": _string,
                        "perspective": _object({"aspectRatio": _number, "yfov": _number, "zfar": _number,
                                                "znear": _number}),
                        "orthographic": _object({"xmag": _number, "ymag": _number, "zfar": _number,
                                                 "znear": _number})}, required=("type",)),
    "images": _object({**_NAMED, "uri": _string, "mimeType": _string, "bufferView": _index}),
    "materials": _object(
        {**_NAMED, "pbrMetallicRoughness": _object({"baseColorFactor": _list_of(_number, 4),
                                                    "baseColorTexture": _TEXTURE_INFO, "metallicFactor": _number,
                                                    "roughnessFactor": _number,
                                                    "metallicRoughnessTexture": _TEXTURE_INFO}),
         "normalTexture": _TEXTURE_INFO, "occlusionTexture": _TEXTURE_INFO, "emissiveTexture": _TEXTURE_INFO,
         "emissiveFactor": _list_of(_number, 3), "alphaMode": _string, "alphaCutoff": _number,
         "doubleSided": _boolean},
        extensions={"KHR_materials_emissive_strength": _object({"emissiveStrength": _number}),
                    "KHR_materials_unlit": _object()}),
    "meshes": _object({**_NAMED, "weights": _list_of(_number),
                       "primitives": _list_of(_object({"attributes": _object(values=_index), "indices": _index,
                                                       "material": _index, "mode": _index,
                                                       "targets": _list_of(_object(values=_index))},
                                                      required=("attributes",)), min_length=1)},
                      required=("primitives",)),
    "nodes": _object({**_NAMED, "camera": _index, "children": _list_of(_index), "skin": _index,
                      "matrix": _list_of(_number, 16), "mesh": _index, "rotation": _list_of(_number, 4),
                      "scale": _list_of(_number, 3), "translation": _list_of(_number, 3), "weights": _list_of(_number)},
                     extensions={"KHR_lights_punctual": _object({"light": _index}, required=("light",))}),
    "samplers": _object({**_NAMED, "magFilter": _index, "minFilter": _index, "wrapS": _index, "wrapT": _index}),
    "scenes": _object({**_NAMED, "nodes": _list_of(_index)}, extras=_SCENE_EXTRAS),
    "skins": _object(),
    "textures": _object({**_NAMED, "sampler": _index, "source": _index}),
}

_DOCUMENT = _object(
    {"asset": _object({"version": _string, "minVersion": _string, "generator": _string, "copyright": _string},
                      required=("version",)),
     "scene": _index, "extensionsUsed": _list_of(_string), "extensionsRequired": _list_of(_string),
     **{name: _list_of(check) for name, check in _COLLECTIONS.items()}},
    required=("asset",),
    extensions={"KHR_lights_punctual": _object({"lights": _list_of(_LIGHT)}, required=("lights",))})


def check_json_text(text: str, where: str) -> None:
    """Counts on the raw JSON text, before it is parsed (parsing builds a Python object per JSON
    object: ~3 µs each, seconds for a file of a million): every primitive has an ``"attributes"``
    key and every object a ``{``, so their counts bound what the file declares."""
    primitives = text.count('"attributes"')
    if primitives > MAX_PRIMITIVES_DECLARED:
        raise SceneError(f"{where}: {primitives} mesh primitives declared, more than the limit {MAX_PRIMITIVES_DECLARED}")
    objects = text.count("{")
    if objects > MAX_JSON_OBJECTS_PARSED:
        raise SceneError(f"{where}: {objects} JSON objects, more than the limit {MAX_JSON_OBJECTS_PARSED}")


def validate_document(document, where: str) -> None:
    """Refuse a glTF JSON document whose objects do not have the glTF 2.0 schema's shapes (or
    that is not glTF 2)."""
    _check_declared_primitives(document, where)
    try:
        _DOCUMENT(document, "")
    except _Refused as e:
        raise SceneError(f"{where}: {e}") from None
    version = document["asset"]["version"]
    if not version.startswith("2."):
        raise SceneError(f"{where}: glTF version {version!r} is not supported (need 2.x)")


def _check_declared_primitives(document, where: str) -> None:
    """Primitives hide inside meshes, out of reach of the top-level counts: count them first so a
    file of 300 000 cannot spend seconds in the shape check."""
    meshes = document.get("meshes") if isinstance(document, dict) else None
    if not isinstance(meshes, list):
        return
    total = sum(len(m["primitives"]) for m in meshes if isinstance(m, dict) and isinstance(m.get("primitives"), list))
    if total > MAX_PRIMITIVES_DECLARED:
        raise SceneError(f"{where}: {total} mesh primitives declared, more than the limit {MAX_PRIMITIVES_DECLARED}")


# ----------------------------------------------------------------------------------------- budget

@dataclass(frozen=True)
class SceneBudget:
    """What loading the default scene costs, counted on the JSON: see the module docstring."""

    primitive_instances: int
    vertices: int
    triangles: int
    draw_calls: int
    texture_pixels: int


def _triangle_count(n_indices: int, mode: int) -> int:
    if mode == _MODE_TRIANGLES:
        return n_indices // 3
    return max(n_indices - 2, 0)


def scene_budget(document: dict, where: str, *, image_size, max_vertices: int, max_triangles: int,
                 max_node_depth: int) -> SceneBudget:
    """Count the default scene's cost on a document that passed :func:`validate_document`; refuse
    it (SceneError) as soon as a count passes its limit. ``image_size(index) -> (width, height)``
    reads an image's header without decoding it."""
    def fail(message):
        raise SceneError(f"{where}: {message}")

    def item(collection, index, what):
        items = document.get(collection) or []
        if not index < len(items):
            fail(f"{what} refers to {collection}[{index}], which does not exist ({len(items)} present)")
        return items[index]

    scenes = document.get("scenes") or []
    if not scenes:
        fail("no scene defined (no geometry)")
    root = item("scenes", document.get("scene", 0), "the default scene")
    instances = vertices = triangles = 0
    materials: set = set()
    visited: set[int] = set()
    stack = [(index, 0) for index in root.get("nodes", [])]
    while stack:
        index, depth = stack.pop()
        if index in visited:
            fail(f"node {index} appears twice in the hierarchy (a cycle or shared child)")
        if depth > max_node_depth:
            fail(f"node hierarchy deeper than {max_node_depth}")
        visited.add(index)
        node = item("nodes", index, "the node hierarchy")
        stack.extend((child, depth + 1) for child in node.get("children", []))
        if "mesh" not in node:
            continue
        mesh = item("meshes", node["mesh"], f"node {index}'s mesh")
        for k, prim in enumerate(mesh["primitives"]):
            instances += 1
            if instances > MAX_PRIMITIVE_INSTANCES:
                fail(f"more than {MAX_PRIMITIVE_INSTANCES} mesh primitives placed in the scene "
                     f"(node × primitive; each is a separate piece of geometry)")
            attributes = prim["attributes"]
            if "POSITION" not in attributes:
                fail(f"meshes[{node['mesh']}].primitives[{k}]: no POSITION attribute")
            n_positions = item("accessors", attributes["POSITION"], f"meshes[{node['mesh']}].primitives[{k}]")["count"]
            n_indices = (item("accessors", prim["indices"], f"meshes[{node['mesh']}].primitives[{k}] indices")["count"]
                         if "indices" in prim else n_positions)
            tris = _triangle_count(n_indices, prim.get("mode", _MODE_TRIANGLES))
            triangles += tris
            vertices += n_positions if "NORMAL" in attributes else 3 * tris + n_positions
            if triangles > max_triangles:
                fail(f"more than {max_triangles} triangles in the scene (counting every node that places a mesh)")
            if vertices > max_vertices:
                fail(f"more than {max_vertices} vertices in the scene (counting every node that places a mesh)")
            materials.add(prim.get("material"))
    if len(materials) > MAX_DRAW_CALLS:
        fail(f"{len(materials)} materials in use, more than the limit {MAX_DRAW_CALLS} (one draw call each)")

    # Textures the renderer uploads: every texture of the materials in use (base colour, emissive,
    # metallic-roughness, normal, occlusion: app/render/shading.py reads them all).
    images: set[int] = set()
    for index in materials - {None}:
        m = item("materials", index, "a primitive's material")
        pbr = m.get("pbrMetallicRoughness") or {}
        for info in (pbr.get("baseColorTexture"), pbr.get("metallicRoughnessTexture"), m.get("emissiveTexture"),
                     m.get("normalTexture"), m.get("occlusionTexture")):
            if info is not None:
                texture = item("textures", info["index"], f"materials[{index}]")
                if "source" in texture:
                    item("images", texture["source"], f"textures[{info['index']}]")
                    images.add(texture["source"])
    pixels = 0
    for index in sorted(images):
        w, h = image_size(index)
        pixels += w * h
        if pixels > MAX_TEXTURE_PIXELS:
            fail(f"textures of {pixels} pixels or more in all (decoded), more than the limit {MAX_TEXTURE_PIXELS} "
                 f"(~{MAX_TEXTURE_PIXELS >> 20} Mpx, e.g. one 4096x2048 image)")
    return SceneBudget(instances, vertices, triangles, len(materials), pixels)


# ------------------------------------------------------------------------------------------ files

def read_scene_file(path: Path, *, max_bytes: int, folder: Path | None = None, what: str = "scene file",
                    shown: str | None = None) -> bytes:
    """The bytes of ``path`` if it is a regular file (of at most ``max_bytes``) and, when
    ``folder`` is given, inside that folder once ``..`` and links are resolved. Anything else,
    a FIFO, a device, a socket, a directory, a link out of the folder, is refused before it is
    opened; the open neither follows a link swapped in since nor blocks. ``shown`` is how the
    errors name the file (default: the path)."""
    shown = repr(shown if shown is not None else str(path))
    try:
        resolved = Path(path).resolve()
        if folder is not None:
            base = Path(folder).resolve()
            if base not in resolved.parents:
                raise SceneError(f"{what} {shown} is outside the scene's folder")
        info = os.stat(resolved)
        if not stat.S_ISREG(info.st_mode):
            raise SceneError(f"{what} {shown} is not a regular file ({_file_kind(info.st_mode)})")
        if info.st_size > max_bytes:
            raise SceneError(f"{what} {shown} is {info.st_size} bytes, more than the limit {max_bytes}")
        fd = os.open(resolved, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except SceneError:
        raise
    except (OSError, ValueError, RuntimeError) as e:     # ValueError: NUL byte; RuntimeError: link loop
        raise SceneError(f"{what} {shown} cannot be read: {e}") from e
    try:
        info2 = os.fstat(fd)
        if not stat.S_ISREG(info2.st_mode) or (info2.st_dev, info2.st_ino) != (info.st_dev, info.st_ino):
            raise SceneError(f"{what} {shown} changed while it was opened")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise SceneError(f"{what} {shown} cannot be read: {e}") from e
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise SceneError(f"{what} {shown} is larger than the limit {max_bytes} bytes")
    return data


def read_referenced_file(folder: Path, uri: str, *, what: str, max_bytes: int) -> bytes:
    """A buffer or image a glTF ``uri`` names: a relative path (percent-encoded, RFC 3986) inside
    the scene's folder. NUL bytes, absolute paths, other URI schemes and traversal are refused."""
    name = unquote(uri)
    if "\x00" in name:
        raise SceneError(f"{what} uri {uri!r} contains a NUL byte")
    scheme = uri.split(":", 1)[0] if ":" in uri.split("/", 1)[0] else None
    if scheme is not None:
        raise SceneError(f"{what} uri {uri!r} is not a relative file path (a {scheme}: URI); "
                         "only files inside the scene's folder are read")
    if name.startswith("/"):
        raise SceneError(f"{what} uri {uri!r} is an absolute path, outside the scene's folder")
    return read_scene_file(Path(folder) / name, max_bytes=max_bytes, folder=folder, what=f"{what} file", shown=uri)


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a plain file"
