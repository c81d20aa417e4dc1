"""Hostile glTF scenes, built at test time (issue 11, classes 1 and 2): each a function writing a
scene into a folder and returning its path. Nothing here is committed as a binary.

The base is a minimal valid scene (one quad 3 m before a camera, an external ``scene.bin``); each
case breaks it in one way, as an outside tester did: files that are not files, budgets that
exhaust the station, values of the wrong type.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np
from PIL import Image

QUAD = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], np.float32)
NORMALS = np.array([[0, 0, 1]] * 4, np.float32)
QUAD_INDICES = np.array([0, 3, 2, 0, 2, 1], np.uint32)


def base_scene() -> tuple[dict, bytearray]:
    blob = bytearray(QUAD.tobytes() + QUAD_INDICES.tobytes() + NORMALS.tobytes())
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1], "extras": {"focus_m": 3.0}}],
        "nodes": [{"mesh": 0, "translation": [0.0, 0.0, -3.0]}, {"camera": 0}],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.5, "znear": 0.05, "zfar": 100.0}}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 2}, "indices": 1, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1.0]}}],
        "buffers": [{"uri": "scene.bin", "byteLength": len(blob)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                        {"buffer": 0, "byteOffset": 48, "byteLength": 24},
                        {"buffer": 0, "byteOffset": 72, "byteLength": 48}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"},
                      {"bufferView": 1, "componentType": 5125, "count": 6, "type": "SCALAR"},
                      {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC3"}],
    }
    return doc, blob


def write(folder: Path, doc: dict | str, blob: bytes | None = None, name: str = "scene.gltf") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if blob is not None:
        (folder / "scene.bin").write_bytes(bytes(blob))
    path = folder / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def png_bytes(width: int, height: int) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height), (90, 120, 150)).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def with_textures(folder: Path, count: int, side: int) -> Path:
    """``count`` distinct images of ``side``² px (one file each), each on its own material."""
    doc, blob = base_scene()
    data = png_bytes(side, side)
    doc["images"], doc["textures"], doc["materials"], doc["nodes"] = [], [], [], [{"camera": 0}]
    doc["scenes"][0]["nodes"] = [0]
    doc["meshes"] = []
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(count):
        (folder / f"tex{k}.png").write_bytes(data)
        doc["images"].append({"uri": f"tex{k}.png"})
        doc["textures"].append({"source": k})
        doc["materials"].append({"pbrMetallicRoughness": {"baseColorTexture": {"index": k}}})
        doc["meshes"].append({"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 2}, "indices": 1,
                                              "material": k}]})
        doc["nodes"].append({"mesh": k, "translation": [0.0, 0.0, -3.0 - k]})
        doc["scenes"][0]["nodes"].append(k + 1)
    return write(folder, doc, blob)


def with_instances(folder: Path, instances: int, *, scale: float = 0.004) -> Path:
    """One quad mesh placed by ``instances`` nodes (within the node limit), each ``2 scale`` m
    wide, on a grid 1 cm apart 3 m away; ``scale=1`` makes each cover most of the picture."""
    doc, blob = base_scene()
    doc["nodes"] = [{"camera": 0}] + [{"mesh": 0, "scale": [scale] * 3,
                                       "translation": [0.01 * (k % 100 - 50), 0.01 * (k // 100 - 50), -3.0]}
                                      for k in range(instances)]
    doc["scenes"][0]["nodes"] = list(range(instances + 1))
    return write(folder, doc, blob)


def with_primitives(folder: Path, primitives: int, meshes: int = 3) -> Path:
    """``primitives`` primitives spread over a few meshes (the top-level counts look harmless)."""
    doc, blob = base_scene()
    prim = doc["meshes"][0]["primitives"][0]
    per = primitives // meshes
    doc["meshes"] = [{"primitives": [dict(prim) for _ in range(per)]} for _ in range(meshes)]
    doc["nodes"] = [{"camera": 0}] + [{"mesh": k, "translation": [0.0, 0.0, -3.0]} for k in range(meshes)]
    doc["scenes"][0]["nodes"] = list(range(meshes + 1))
    return write(folder, doc, blob)


def not_a_file(folder: Path, kind: str, *, field: str = "buffer") -> Path:
    """The buffer (or an image) names a FIFO, a directory, a device node, or a link out."""
    doc, blob = base_scene()
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / "data.bin"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "directory":
        target.mkdir()
    elif kind == "device":
        os.mknod(target, 0o600 | 0o020000, os.makedev(1, 5))       # S_IFCHR: /dev/zero's numbers
    elif kind == "link out":
        os.symlink("/dev/zero", target)
    if field == "buffer":
        doc["buffers"][0]["uri"] = "data.bin"
        return write(folder, doc, None)
    (folder / "scene.bin").write_bytes(bytes(blob))
    doc["images"] = [{"uri": "data.bin"}]
    doc["textures"] = [{"source": 0}]
    doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    return write(folder, doc, None)


def deep_json(folder: Path, depth: int = 100_000) -> Path:
    doc, blob = base_scene()
    text = json.dumps(doc)
    text = text[:-1] + ', "extras": ' + "[" * depth + "]" * depth + "}"
    return write(folder, text, blob)


# Class 2: one malformed value each; (description, change to the document, words the error names).
def _set(path: list, value):
    def change(doc):
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return change


def _delete(key):
    def change(doc):
        del doc[key]
    return change


MALFORMED = [
    ("negative accessor byteOffset", _set(["accessors", 0, "byteOffset"], -48), "accessors[0].byteOffset"),
    ("negative bufferView byteOffset", _set(["bufferViews", 0, "byteOffset"], -4), "bufferViews[0].byteOffset"),
    ("NUL in a uri", _set(["buffers", 0, "uri"], "scene.bin%00.png"), "NUL"),
    ("traversal in a uri", _set(["buffers", 0, "uri"], "../../../../etc/passwd"), "outside the scene's folder"),
    ("encoded traversal", _set(["buffers", 0, "uri"], "%2e%2e/%2e%2e/etc/passwd"), "outside the scene's folder"),
    ("absolute uri", _set(["buffers", 0, "uri"], "/etc/passwd"), "absolute path, outside the scene's folder"),
    ("file: uri", _set(["buffers", 0, "uri"], "file:///etc/passwd"), "not a relative file path"),
    ("missing buffer file", _set(["buffers", 0, "uri"], "nothere.bin"), "cannot be read"),
    ("extension is a list", _set(["materials", 0, "extensions"], {"KHR_materials_emissive_strength": [1]}),
     "KHR_materials_emissive_strength must be an object"),
    ("unknown extension is a number", _set(["materials", 0, "extensions"], {"EXT_whatever": 3}),
     "EXT_whatever must be an object"),
    ("spot is a list", lambda d: d.setdefault("extensions", {}).update(
        {"KHR_lights_punctual": {"lights": [{"type": "spot", "spot": [1]}]}}), "spot must be an object"),
    ("lights is an object", lambda d: d.setdefault("extensions", {}).update(
        {"KHR_lights_punctual": {"lights": {"type": "point"}}}), "lights must be a list"),
    ("count is a string", _set(["accessors", 0, "count"], "4"), "accessors[0].count"),
    ("index is a float", _set(["nodes", 0, "mesh"], 0.5), "nodes[0].mesh"),
    ("index is true", _set(["scene"], True), "scene must be a non-negative integer"),
    ("componentType is a float", _set(["accessors", 1, "componentType"], 5125.0), "accessors[1].componentType"),
    ("focus_m is true", _set(["scenes", 0, "extras", "focus_m"], True), "focus_m must be a number"),
    ("focus_m is a string", _set(["scenes", 0, "extras", "focus_m"], "3"), "focus_m must be a number"),
    ("background is 2 numbers", _set(["scenes", 0, "extras", "background_linear"], [0, 0]), "background_linear"),
    ("missing asset", _delete("asset"), "with 'asset'"),
    ("asset version a number", _set(["asset"], {"version": 2.0}), "asset.version must be a string"),
    ("infinite colour", _set(["materials", 0, "pbrMetallicRoughness", "baseColorFactor"],
                             [float("inf"), 0, 0, 1]), "baseColorFactor[0] must be a finite number"),
    ("integer too large for a float", _set(["nodes", 0, "translation"], [10 ** 400, 0, 0]),
     "translation[0] must be a finite number"),
    ("children is a string", _set(["nodes", 0, "children"], "1"), "children must be a list"),
    ("no primitives", _set(["meshes", 0, "primitives"], []), "primitives must be a list of at least 1"),
    ("negative attribute", _set(["meshes", 0, "primitives", 0, "attributes", "POSITION"], -1), "POSITION"),
    ("node is a list", _set(["nodes", 0], [1, 2]), "nodes[0] must be an object"),
    ("matrix of strings", _set(["nodes", 0, "matrix"], ["1"] * 16), "matrix[0] must be a number"),
    ("extras.exposure is null", _set(["scenes", 0, "extras", "exposure"], None), "exposure must be a number"),
    ("texCoord negative", lambda d: d["materials"][0]["pbrMetallicRoughness"].update(
        {"baseColorTexture": {"index": 0, "texCoord": -1}}), "texCoord"),
    ("accessor count 1e9 without a bufferView", lambda d: d["accessors"].append(
        {"componentType": 5126, "count": 10 ** 9, "type": "VEC3"}) or d["meshes"][0]["primitives"][0][
        "attributes"].update(POSITION=3), "vertices"),
    ("JSON root is a list", lambda d: None, "not an object"),
]


def malformed(folder: Path, index: int) -> Path:
    description, change, _ = MALFORMED[index]
    doc, blob = base_scene()
    change(doc)
    if description == "JSON root is a list":
        return write(folder, json.dumps([doc]), blob)
    return write(folder, doc, blob)
