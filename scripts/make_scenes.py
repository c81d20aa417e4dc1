"""Generate the bundled scenes: ``python -m scripts.make_scenes --out assets/scenes``.

Each scene is a deterministic function of this file (procedural geometry and textures, no
randomness beyond fixed seeds), written as ``NAME.glb`` plus a ``NAME.png`` thumbnail (pin-hole,
320×213, sRGB) rendered with :class:`app.render.layers.LayerRenderer`. Scene extras follow
:mod:`app.render.scene`: ``display_name``, ``focus_m``, ``background_linear``, ``ambient_linear``.

Scenes (metres; the camera looks along −Z from the origin of its node):

- ``room-spheres`` (after the paper's Fig. 6): spheres from 1.20 m (nearest surface) and 1.45 m
  (the focus) out to 12 m over a long checkered floor, open sky behind. With near = 1.20 m and an
  open background the plan gives 7 / 5 / 5 layers for 50/1.8, 50/2.8, 35/1.4 at 1.45 m
  (23.7 mm sensor, 1203 px, σ = 5 px).
- ``holiday`` (after Fig. 7): a dog-like figure at 2.2 m behind leafy occluders at about 1.4 m,
  with many small emissive fairy lights from 3 to 8 m against an open night sky.
- ``fence``: a picket fence, two wires and twigs 0.7–1.0 m from the camera, a textured crate in
  focus at 3 m and a far textured backdrop at 25 m: strong blur on both sides of the focus.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import struct
import sys
import time
from pathlib import Path

import numpy as np

from app.errors import QT_TRANSLATE_NOOP  # the scene names are visitor texts (app/ui/i18n.py)

THUMBNAIL_SIZE = (320, 213)


# ------------------------------------------------------------------------------------------ writer

class GltfBuilder:
    """A small glTF 2.0 writer: geometry, materials, PNG textures, nodes, lights, one camera."""

    def __init__(self):
        self.blob = bytearray()
        self.doc = {"asset": {"version": "2.0", "generator": "bokeh-booth make_scenes"},
                    "buffers": [], "bufferViews": [], "accessors": [], "meshes": [], "materials": [],
                    "nodes": [], "scenes": [{"nodes": []}], "scene": 0}
        self._lights: list[dict] = []

    def _view(self, data: bytes, target: int | None = None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.blob += data
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, array: np.ndarray, *, kind: str, indices: bool = False) -> int:
        array = np.ascontiguousarray(array, dtype=np.uint32 if indices else np.float32)
        view = self._view(array.tobytes(), 34963 if indices else 34962)
        acc = {"bufferView": view, "componentType": 5125 if indices else 5126,
               "count": int(array.shape[0] if not indices else array.size), "type": kind}
        if kind == "VEC3" and not indices:
            acc["min"] = [float(v) for v in array.min(axis=0)]
            acc["max"] = [float(v) for v in array.max(axis=0)]
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def image_png(self, rgb: np.ndarray) -> int:
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format="PNG", optimize=False)
        view = self._view(buf.getvalue())
        self.doc.setdefault("images", []).append({"bufferView": view, "mimeType": "image/png"})
        self.doc.setdefault("samplers", []).append({"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497})
        self.doc.setdefault("textures", []).append({"source": len(self.doc["images"]) - 1,
                                                    "sampler": len(self.doc["samplers"]) - 1})
        return len(self.doc["textures"]) - 1

    def material(self, *, base=(1, 1, 1, 1), texture: int | None = None, emissive=(0, 0, 0),
                 emissive_texture: int | None = None, metallic=0.0, roughness=0.6, unlit=False, name="") -> int:
        pbr = {"baseColorFactor": [float(v) for v in base], "metallicFactor": metallic, "roughnessFactor": roughness}
        if texture is not None:
            pbr["baseColorTexture"] = {"index": texture}
        m = {"name": name, "pbrMetallicRoughness": pbr, "emissiveFactor": [float(v) for v in emissive]}
        if emissive_texture is not None:
            m["emissiveTexture"] = {"index": emissive_texture}
        if unlit:
            m["extensions"] = {"KHR_materials_unlit": {}}
            self._use("KHR_materials_unlit")
        self.doc["materials"].append(m)
        return len(self.doc["materials"]) - 1

    def mesh(self, positions, normals, uvs, indices, material: int, name="") -> int:
        attributes = {"POSITION": self.accessor(positions, kind="VEC3"),
                      "NORMAL": self.accessor(normals, kind="VEC3")}
        if uvs is not None:
            attributes["TEXCOORD_0"] = self.accessor(uvs, kind="VEC2")
        prim = {"attributes": attributes, "indices": self.accessor(indices, kind="SCALAR", indices=True),
                "material": material, "mode": 4}
        self.doc["meshes"].append({"name": name, "primitives": [prim]})
        return len(self.doc["meshes"]) - 1

    def node(self, *, mesh=None, translation=None, rotation=None, scale=None, matrix=None, children=None,
             camera=None, light=None, name="", root=True) -> int:
        n = {"name": name}
        for key, value in (("mesh", mesh), ("camera", camera), ("children", children)):
            if value is not None:
                n[key] = value
        for key, value in (("translation", translation), ("rotation", rotation), ("scale", scale), ("matrix", matrix)):
            if value is not None:
                n[key] = [float(v) for v in value]
        if light is not None:
            n["extensions"] = {"KHR_lights_punctual": {"light": light}}
        self.doc["nodes"].append(n)
        index = len(self.doc["nodes"]) - 1
        if root:
            self.doc["scenes"][0]["nodes"].append(index)
        return index

    def light(self, kind: str, *, colour=(1, 1, 1), intensity=1.0, range_m=None, inner=None, outer=None) -> int:
        d = {"type": kind, "color": [float(v) for v in colour], "intensity": float(intensity)}
        if range_m is not None:
            d["range"] = float(range_m)
        if kind == "spot":
            d["spot"] = {"innerConeAngle": float(inner or 0.0), "outerConeAngle": float(outer or math.pi / 4)}
        self._lights.append(d)
        self._use("KHR_lights_punctual")
        return len(self._lights) - 1

    def camera(self, *, translation=(0, 0, 0), rotation=None, yfov=0.5) -> int:
        self.doc.setdefault("cameras", []).append(
            {"type": "perspective", "perspective": {"yfov": yfov, "znear": 0.05, "zfar": 1000.0}})
        return self.node(camera=len(self.doc["cameras"]) - 1, translation=translation, rotation=rotation, name="camera")

    def _use(self, extension: str) -> None:
        used = self.doc.setdefault("extensionsUsed", [])
        if extension not in used:
            used.append(extension)

    def set_extras(self, **extras) -> None:
        self.doc["scenes"][0]["extras"] = extras

    def glb(self) -> bytes:
        doc = json.loads(json.dumps(self.doc))
        if self._lights:
            doc.setdefault("extensions", {})["KHR_lights_punctual"] = {"lights": self._lights}
        while len(self.blob) % 4:
            self.blob.append(0)
        doc["buffers"] = [{"byteLength": len(self.blob)}]
        text = json.dumps(doc, sort_keys=True, separators=(",", ":")).encode("utf-8")
        text += b" " * (-len(text) % 4)
        body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(self.blob), 0x004E4942) + bytes(self.blob)
        return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


# ---------------------------------------------------------------------------------------- geometry

def uv_sphere(radius: float = 1.0, segments: int = 32, rings: int = 16):
    """Positions, unit normals, UVs and triangle indices of a UV sphere centred at the origin."""
    theta = np.linspace(0.0, math.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    normals = np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)], axis=-1).reshape(-1, 3)
    uvs = np.stack([p / (2 * math.pi), t / math.pi], axis=-1).reshape(-1, 2)
    idx = []
    for r in range(rings):
        for s in range(segments):
            a, b = r * (segments + 1) + s, (r + 1) * (segments + 1) + s
            idx += [[a, b, a + 1], [a + 1, b, b + 1]]
    return normals * radius, normals, uvs, np.asarray(idx, dtype=np.uint32)


def box(sx: float, sy: float, sz: float):
    """An axis-aligned box with the given full sizes, centred at the origin (flat faces, UVs per face)."""
    positions, normals, uvs, indices = [], [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            u_axis, v_axis = [a for a in range(3) if a != axis]
            corners = []
            for du, dv in ((-1, 1), (1, 1), (1, -1), (-1, -1)):
                c = np.zeros(3)
                c[axis] = sign * 0.5
                c[u_axis], c[v_axis] = du * 0.5 * sign, dv * 0.5
                corners.append(c)
            base = len(positions)
            positions += corners
            normals += [n] * 4
            uvs += [(0, 0), (1, 0), (1, 1), (0, 1)]
            indices += [[base, base + 3, base + 2], [base, base + 2, base + 1]]
    p = np.asarray(positions) * np.array([sx, sy, sz])
    return p, np.asarray(normals), np.asarray(uvs, dtype=np.float32), np.asarray(indices, dtype=np.uint32)


def quad(width: float, height: float, *, uv_repeat=(1.0, 1.0)):
    """A rectangle in the z = 0 plane facing +z, UV (0, 0) at its top-left."""
    w, h = width / 2, height / 2
    p = np.array([[-w, h, 0], [w, h, 0], [w, -h, 0], [-w, -h, 0]], dtype=np.float64)
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    ru, rv = uv_repeat
    uv = np.array([[0, 0], [ru, 0], [ru, rv], [0, rv]], dtype=np.float32)
    return p, n, uv, np.array([[0, 3, 2], [0, 2, 1]], dtype=np.uint32)


def quaternion_about(axis, angle_rad: float):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    s = math.sin(angle_rad / 2)
    return [axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle_rad / 2)]


# ---------------------------------------------------------------------------------------- textures

def checker_texture(size: int = 256, cells: int = 8, a=(200, 200, 190), b=(60, 64, 70)) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size] * cells // size
    mask = ((x + y) % 2 == 0)[..., None]
    return np.where(mask, np.array(a, np.uint8), np.array(b, np.uint8)).astype(np.uint8)


def smooth_noise(shape, *, seed: int, octaves=((8, 1.0), (32, 0.5), (128, 0.25))) -> np.ndarray:
    """Deterministic value noise in [0, 1]: bilinear upsampling of seeded random grids."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    h, w = shape
    total = np.zeros(shape, np.float64)
    weight = 0.0
    for cells, amplitude in octaves:
        grid = rng.random((max(2, cells * h // w), cells)).astype(np.float32)
        up = np.asarray(Image.fromarray(grid).resize((w, h), Image.BILINEAR), dtype=np.float64)
        total += amplitude * up
        weight += amplitude
    total /= weight
    return (total - total.min()) / max(total.max() - total.min(), 1e-9)


def backdrop_texture(width: int = 1024, height: int = 512) -> np.ndarray:
    """A far 'treeline and buildings' backdrop: noise-coloured blocks with windows, sky band above."""
    n = smooth_noise((height, width), seed=7)
    y, x = np.mgrid[0:height, 0:width]
    rng = np.random.default_rng(11)
    skyline = np.zeros(width)
    pos = 0
    while pos < width:
        w = int(rng.integers(30, 90))
        skyline[pos:pos + w] = rng.uniform(0.25, 0.6) * height
        pos += w
    building = y > (height - skyline[None, :])
    windows = building & ((x // 6) % 3 == 0) & ((y // 8) % 2 == 0)
    img = np.empty((height, width, 3), np.float64)
    sky = np.stack([0.55 + 0.2 * n, 0.65 + 0.15 * n, 0.85 + 0.1 * n], axis=-1)
    facade = np.stack([0.35 + 0.4 * n, 0.3 + 0.3 * n, 0.28 + 0.2 * n], axis=-1)
    img[:] = sky
    img[building] = facade[building]
    img[windows] = (0.95, 0.9, 0.6)
    trees = y > height * (0.8 - 0.12 * smooth_noise((1, width), seed=3, octaves=((16, 1.0), (64, 0.4)))[0][None, :])
    img[trees] = np.stack([0.1 + 0.2 * n, 0.3 + 0.3 * n, 0.08 + 0.1 * n], axis=-1)[trees]
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def poster_texture(size: int = 256) -> np.ndarray:
    """Concentric rings, a grid and a diagonal band: fine detail to show the in-focus plane is sharp."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size - 0.5
    r = np.hypot(x, y)
    rings = 0.5 + 0.5 * np.cos(2 * math.pi * r * 18)
    grid = ((np.abs(((x * 16) % 1) - 0.5) < 0.06) | (np.abs(((y * 16) % 1) - 0.5) < 0.06))
    img = np.stack([0.9 * rings, 0.35 + 0.3 * rings, 0.2 + 0.0 * rings], axis=-1)
    img[grid] = (0.05, 0.05, 0.08)
    band = np.abs(x + y) < 0.05
    img[band] = (0.95, 0.95, 0.95)
    return np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)


def fur_texture(size: int = 128) -> np.ndarray:
    n = smooth_noise((size, size), seed=5, octaves=((16, 1.0), (64, 0.6)))
    img = np.stack([0.55 + 0.25 * n, 0.35 + 0.18 * n, 0.18 + 0.1 * n], axis=-1)
    return np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------ scenes

def _add(builder: GltfBuilder, geometry, material: int, *, name: str, **transform) -> int:
    p, n, uv, idx = geometry
    mesh = builder.mesh(p, n, uv, idx, material, name=name)
    return builder.node(mesh=mesh, name=name, **transform)


def room_spheres() -> GltfBuilder:
    b = GltfBuilder()
    b.camera(translation=(0.0, 0.5, 0.0))
    floor_tex = b.image_png(checker_texture())
    floor = b.material(base=(1, 1, 1, 1), texture=floor_tex, roughness=0.8, name="floor")
    _add(b, quad(40.0, 40.0, uv_repeat=(40, 40)), floor, name="floor",
         translation=(0.0, 0.0, -20.5), rotation=quaternion_about((1, 0, 0), -math.pi / 2))
    # (centre x, y, axial depth of the nearest surface, radius, colour, roughness)
    spheres = [(-0.12, 0.50, 1.20, 0.10, (0.80, 0.08, 0.06), 0.35),
               (0.10, 0.48, 1.45, 0.12, (0.10, 0.35, 0.85), 0.25),
               (0.45, 0.50, 2.40, 0.20, (0.85, 0.65, 0.10), 0.4),
               (-0.90, 0.55, 3.65, 0.35, (0.20, 0.70, 0.25), 0.5),
               (1.40, 0.80, 6.40, 0.60, (0.75, 0.75, 0.78), 0.2),
               (-2.50, 1.20, 11.0, 1.00, (0.60, 0.20, 0.55), 0.5)]
    geometry = uv_sphere(1.0, 40, 20)
    for k, (x, y, front, r, colour, roughness) in enumerate(spheres):
        m = b.material(base=(*colour, 1), roughness=roughness, name=f"sphere {k}")
        _add(b, geometry, m, name=f"sphere {k}", translation=(x, y, -(front + r)), scale=(r, r, r))
    sun = b.light("directional", colour=(1.0, 0.96, 0.9), intensity=2.2)
    b.node(light=sun, rotation=quaternion_about((1, 0.6, 0), -0.9), name="sun")
    lamp = b.light("point", colour=(1.0, 0.9, 0.8), intensity=0.6, range_m=20.0)
    b.node(light=lamp, translation=(0.6, 1.4, -0.6), name="lamp")
    b.set_extras(display_name=QT_TRANSLATE_NOOP("scenes", "Room with spheres"), focus_m=1.45, background_linear=[0.45, 0.55, 0.75],
                 ambient_linear=[0.12, 0.13, 0.15])
    return b


def holiday() -> GltfBuilder:
    b = GltfBuilder()
    b.camera(translation=(0.0, 0.6, 0.0))
    fur = b.material(base=(1, 1, 1, 1), texture=b.image_png(fur_texture()), roughness=0.9, name="fur")
    dark = b.material(base=(0.05, 0.03, 0.02, 1), roughness=0.3, name="nose")
    sphere = uv_sphere(1.0, 24, 12)
    # The dog faces the camera: the front of its head at 2.2 m (the focus).
    head_z = -(2.2 + 0.11)
    _add(b, sphere, fur, name="head", translation=(0.05, 0.62, head_z), scale=(0.11, 0.10, 0.11))
    _add(b, sphere, dark, name="nose", translation=(0.05, 0.60, head_z + 0.11), scale=(0.025, 0.02, 0.02))
    for side in (-1, 1):
        _add(b, sphere, fur, name="ear", translation=(0.05 + side * 0.09, 0.70, head_z),
             rotation=quaternion_about((0, 0, 1), side * 0.5), scale=(0.03, 0.08, 0.03))
        _add(b, sphere, dark, name="eye", translation=(0.05 + side * 0.045, 0.66, head_z + 0.095),
             scale=(0.015, 0.015, 0.01))
    _add(b, sphere, fur, name="body", translation=(0.0, 0.45, -2.55), scale=(0.16, 0.14, 0.3))
    for dx in (-0.09, 0.09):
        for dz in (-2.35, -2.75):
            _add(b, box(0.05, 0.3, 0.05), fur, name="leg", translation=(dx, 0.18, dz))
    ground = b.material(base=(0.9, 0.92, 0.95, 1), roughness=0.9, name="snow")
    _add(b, quad(30.0, 30.0), ground, name="snow", translation=(0.0, 0.02, -15.0),
         rotation=quaternion_about((1, 0, 0), -math.pi / 2))
    # Leaves: flattened spheres at 1.35-1.55 m around the frame's edges.
    rng = np.random.default_rng(2024)
    leaf_geometry = uv_sphere(1.0, 10, 5)
    leaf_materials = [b.material(base=(g * 0.3, g, g * 0.25, 1), roughness=0.5, name=f"leaf {i}")
                      for i, g in enumerate((0.12, 0.2, 0.3))]
    placed = 0
    while placed < 36:
        x, y = rng.uniform(-0.42, 0.42), rng.uniform(0.25, 0.95)
        if abs(x) < 0.17 and 0.4 < y < 0.85:     # keep the dog's face clear
            continue
        depth = rng.uniform(1.40, 1.55)
        size = rng.uniform(0.025, 0.045)
        _add(b, leaf_geometry, leaf_materials[placed % 3], name="leaf", translation=(x, y, -(depth + 0.008)),
             rotation=quaternion_about((rng.uniform(-1, 1), rng.uniform(-1, 1), 1), rng.uniform(0, math.pi)),
             scale=(size, size * 0.45, 0.008))
        placed += 1
    # Fairy lights: small unlit emissive spheres, 3-8 m.
    bulb = uv_sphere(1.0, 8, 4)
    colours = [(1.0, 0.78, 0.45), (1.0, 0.55, 0.3), (0.95, 0.9, 0.8), (1.0, 0.3, 0.25), (0.4, 1.0, 0.5)]
    bulbs = [b.material(base=(0, 0, 0, 1), emissive=c, unlit=True, name=f"bulb {i}") for i, c in enumerate(colours)]
    for k in range(72):
        depth = rng.uniform(3.0, 8.0)
        spread = depth * 0.3
        x, y = rng.uniform(-spread, spread), 0.6 + rng.uniform(-0.45, 0.8) * depth * 0.2
        _add(b, bulb, bulbs[k % len(bulbs)], name="bulb", translation=(x, y, -depth), scale=(0.015,) * 3)
    key = b.light("spot", colour=(1.0, 0.85, 0.7), intensity=6.0, inner=0.2, outer=0.5)
    b.node(light=key, translation=(0.8, 1.6, -1.0),
           rotation=quaternion_about((1.0, 0.8, 0.0), -0.7), name="key light")
    fill = b.light("point", colour=(0.6, 0.7, 1.0), intensity=0.5)
    b.node(light=fill, translation=(-0.6, 1.0, 0.0), name="fill light")
    b.set_extras(display_name=QT_TRANSLATE_NOOP("scenes", "Holiday lights"), focus_m=2.2, background_linear=[0.01, 0.012, 0.03],
                 ambient_linear=[0.03, 0.03, 0.04])
    return b


def fence() -> GltfBuilder:
    b = GltfBuilder()
    b.camera(translation=(0.0, 1.0, 0.0))
    wood = b.material(base=(0.55, 0.42, 0.3, 1), roughness=0.85, name="pickets")
    wire = b.material(base=(0.3, 0.3, 0.32, 1), metallic=1.0, roughness=0.3, name="wire")
    twig = b.material(base=(0.25, 0.17, 0.1, 1), roughness=0.9, name="twig")
    picket = box(0.035, 0.7, 0.015)
    for k in range(-6, 7):
        _add(b, picket, wood, name="picket", translation=(k * 0.09, 0.72, -1.0))
    _add(b, box(1.3, 0.04, 0.015), wood, name="rail", translation=(0.0, 0.88, -1.01))
    for y in (1.08, 1.22):
        _add(b, box(2.0, 0.004, 0.004), wire, name="wire", translation=(0.0, y, -0.9))
    for x, y, angle, length in ((-0.3, 1.25, 0.7, 0.5), (0.25, 1.3, -0.4, 0.45), (0.12, 1.18, 1.2, 0.3)):
        _add(b, box(length, 0.006, 0.006), twig, name="twig", translation=(x, y, -0.72),
             rotation=quaternion_about((0, 0, 1), angle))
    crate = b.material(base=(1, 1, 1, 1), texture=b.image_png(poster_texture()), roughness=0.6, name="crate")
    # The crate's front face at 3.0 m (the focus), turned slightly.
    _add(b, box(0.5, 0.5, 0.5), crate, name="crate", translation=(0.15, 1.0, -3.25),
         rotation=quaternion_about((0, 1, 0), 0.25))
    backdrop = b.material(base=(1, 1, 1, 1), texture=b.image_png(backdrop_texture()), unlit=True, name="backdrop")
    _add(b, quad(40.0, 20.0), backdrop, name="backdrop", translation=(0.0, 5.0, -25.0))
    sun = b.light("directional", colour=(1.0, 0.97, 0.92), intensity=2.0)
    b.node(light=sun, rotation=quaternion_about((1, -0.5, 0), -0.8), name="sun")
    b.set_extras(display_name=QT_TRANSLATE_NOOP("scenes", "Fence and crate"), focus_m=3.0, background_linear=[0.5, 0.6, 0.8],
                 ambient_linear=[0.15, 0.16, 0.18])
    return b


SCENES = {"room-spheres": room_spheres, "holiday": holiday, "fence": fence}


def write_thumbnail(scene_path: Path, png_path: Path) -> None:
    from PIL import Image

    from app.colour import linear_to_srgb8
    from app.io.atomic import write_bytes_atomic
    from app.optics.lens import OutputFormat, VirtualLens
    from app.render.gl import create_headless_context
    from app.render.layers import LayerRenderer
    from app.render.scene import load_scene

    scene = load_scene(scene_path)
    lens = VirtualLens(50.0, 1.8, scene.focus_m or 2.0, 23.7)
    output = OutputFormat(*THUMBNAIL_SIZE)
    ctx = create_headless_context()
    try:
        with LayerRenderer(ctx, scene, output, lens) as renderer:
            rgb, _ = renderer.render_pinhole(depth=False)
    finally:
        ctx.release()
    buf = io.BytesIO()
    Image.fromarray(linear_to_srgb8(rgb)).save(buf, format="PNG", optimize=False)
    write_bytes_atomic(png_path, buf.getvalue())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scripts.make_scenes", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("assets/scenes"))
    parser.add_argument("--no-thumbnails", action="store_true")
    args = parser.parse_args(argv)
    from app.io.atomic import write_bytes_atomic

    args.out.mkdir(parents=True, exist_ok=True)
    for name, make in SCENES.items():
        t0 = time.perf_counter()
        path = args.out / f"{name}.glb"
        write_bytes_atomic(path, make().glb())
        if not args.no_thumbnails:
            write_thumbnail(path, args.out / f"{name}.png")
        print(f"{path} ({path.stat().st_size} bytes, {time.perf_counter() - t0:.2f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
