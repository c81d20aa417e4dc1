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

Scenes a visitor would take home, with glTF PBR materials and procedural textures (base colour,
normal and metallic-roughness maps, emissive strength, alpha-masked leaves, texture transforms):

- ``still-life``: glaze, brass, apples and a bottle on an oak table at 0.9 m, fairy lights on the
  wall behind (2.8–3 m), a jug close to the lens at the frame's edge.
- ``night-street``: wet asphalt, house fronts with lit windows and street lamps to 75 m, a sign in
  focus at 4 m, a railing beside the lens.
- ``bust``: a marble bust at 1.75 m before foliage (3–6.5 m) with bright sky through the leaves,
  backlit by the sun, three leaves close to the lens.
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
        """A texture from an RGB (or RGBA) uint8 image, repeated, trilinear."""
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
                 emissive_texture: int | None = None, metallic=0.0, roughness=0.6, unlit=False, name="",
                 metallic_roughness: int | None = None, normal: int | None = None, normal_scale: float = 1.0,
                 occlusion: int | None = None, emissive_strength: float | None = None, mask_cutoff: float | None = None,
                 uv_scale: float | None = None) -> int:
        """A metallic-roughness material; texture arguments are indices from :meth:`image_png`.
        ``uv_scale`` repeats every texture that many times (``KHR_texture_transform``)."""
        def ref(index: int, **more) -> dict:
            r = {"index": index, **more}
            if uv_scale is not None:
                r["extensions"] = {"KHR_texture_transform": {"scale": [uv_scale, uv_scale]}}
                self._use("KHR_texture_transform")
            return r

        pbr = {"baseColorFactor": [float(v) for v in base], "metallicFactor": metallic, "roughnessFactor": roughness}
        if texture is not None:
            pbr["baseColorTexture"] = ref(texture)
        if metallic_roughness is not None:
            pbr["metallicRoughnessTexture"] = ref(metallic_roughness)
        m = {"name": name, "pbrMetallicRoughness": pbr, "emissiveFactor": [float(v) for v in emissive]}
        if emissive_texture is not None:
            m["emissiveTexture"] = ref(emissive_texture)
        if normal is not None:
            m["normalTexture"] = ref(normal, scale=normal_scale)
        if occlusion is not None:
            m["occlusionTexture"] = ref(occlusion)
        if mask_cutoff is not None:
            m["alphaMode"], m["alphaCutoff"] = "MASK", mask_cutoff
        extensions = {}
        if unlit:
            extensions["KHR_materials_unlit"] = {}
            self._use("KHR_materials_unlit")
        if emissive_strength is not None:
            extensions["KHR_materials_emissive_strength"] = {"emissiveStrength": float(emissive_strength)}
            self._use("KHR_materials_emissive_strength")
        if extensions:
            m["extensions"] = extensions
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


# ------------------------------------------------------------------------- scenes worth a photo

def lathe(profile, segments: int = 48):
    """A surface of revolution about +Y: ``profile`` is a list of (radius, y) from bottom to top.
    Smooth normals from the profile's slope; u around, v along the profile (0 at the top)."""
    prof = np.asarray(profile, dtype=np.float64)
    r, y = prof[:, 0], prof[:, 1]
    dr, dy = np.gradient(r), np.gradient(y)
    length = np.hypot(dr, dy)
    nr, ny = dy / np.maximum(length, 1e-12), -dr / np.maximum(length, 1e-12)     # outward
    phi = np.linspace(0.0, 2 * math.pi, segments + 1)
    c, s = np.cos(phi)[None, :], -np.sin(phi)[None, :]
    positions = np.stack([r[:, None] * c, np.repeat(y[:, None], len(phi), 1), r[:, None] * s], -1).reshape(-1, 3)
    normals = np.stack([nr[:, None] * c, np.repeat(ny[:, None], len(phi), 1), nr[:, None] * s], -1).reshape(-1, 3)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r), np.diff(y)))])
    v = 1.0 - arc / max(arc[-1], 1e-9)
    uvs = np.stack([np.repeat((phi / (2 * math.pi))[None, :], len(prof), 0), np.repeat(v[:, None], len(phi), 1)],
                   -1).reshape(-1, 2)
    idx = []
    w = len(phi)
    for i in range(len(prof) - 1):
        for j in range(segments):
            a, b = i * w + j, (i + 1) * w + j
            idx += [[a, a + 1, b], [a + 1, b + 1, b]]
    return positions, normals, uvs.astype(np.float32), np.asarray(idx, dtype=np.uint32)


def normal_from_height(height: np.ndarray, strength: float) -> np.ndarray:
    """A tangent-space normal texture (glTF: +X right, +Y towards the image's top) of a height map."""
    gy, gx = np.gradient(height.astype(np.float64))
    n = np.stack([-gx * strength, gy * strength, np.ones_like(gx)], axis=-1)     # rows run down: +Y = −row
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return np.clip((n * 0.5 + 0.5) * 255 + 0.5, 0, 255).astype(np.uint8)


def packed_metallic_roughness(roughness: np.ndarray, metallic: np.ndarray | float = 0.0) -> np.ndarray:
    """glTF's packing: G roughness, B metallic (R unused)."""
    r = np.clip(roughness, 0, 1)
    m = np.broadcast_to(np.clip(metallic, 0, 1), r.shape)
    return np.clip(np.stack([np.zeros_like(r), r, m], -1) * 255 + 0.5, 0, 255).astype(np.uint8)


def _u8(rgb) -> np.ndarray:
    return np.clip(np.asarray(rgb) * 255 + 0.5, 0, 255).astype(np.uint8)


def wood_textures(size: int = 512):
    """Oak-like planks: base colour, height (grain) for a normal map, roughness (worn varnish)."""
    y, x = np.mgrid[0:size, 0:size] / size
    n = smooth_noise((size, size), seed=21, octaves=((4, 1.0), (16, 0.5), (64, 0.25)))
    grain = 0.5 + 0.5 * np.sin(2 * math.pi * (x * 3 + 0.8 * n) * 6)
    plank = np.floor(y * 4)
    seam = np.abs((y * 4) % 1 - 0.5) > 0.485
    tone = 0.75 + 0.25 * np.cos(plank * 2.3)
    base = np.stack([0.42 + 0.18 * grain, 0.26 + 0.10 * grain, 0.13 + 0.05 * grain], -1) * tone[..., None]
    base[seam] *= 0.35
    height = 0.3 * grain - 1.5 * seam
    roughness = 0.35 + 0.3 * smooth_noise((size, size), seed=22, octaves=((8, 1.0), (32, 0.5)))
    return _u8(base), normal_from_height(height, 6.0), packed_metallic_roughness(roughness)


def plaster_textures(size: int = 256, colour=(0.55, 0.5, 0.45)):
    n = smooth_noise((size, size), seed=31, octaves=((16, 1.0), (64, 0.6), (128, 0.3)))
    base = np.asarray(colour)[None, None, :] * (0.85 + 0.3 * n[..., None])
    return _u8(base), normal_from_height(n, 8.0)


def marble_textures(size: int = 512):
    y, x = np.mgrid[0:size, 0:size] / size
    n = smooth_noise((size, size), seed=41, octaves=((4, 1.0), (16, 0.6), (64, 0.3)))
    veins = np.abs(np.sin(2 * math.pi * (x * 2 + y + 2.5 * n)))
    veins = 1 - (1 - veins) ** 8
    base = np.stack([0.86 + 0.06 * n, 0.84 + 0.05 * n, 0.8 + 0.05 * n], -1) * (0.55 + 0.45 * veins[..., None])
    roughness = 0.25 + 0.2 * (1 - veins)
    return _u8(base), normal_from_height(veins, 1.5), packed_metallic_roughness(roughness)


def leaf_texture(size: int = 128, *, seed: int = 0) -> np.ndarray:
    """RGBA: a pointed leaf with a midrib and veins; alpha 0 outside (for alpha MASK)."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    u, v = x - 0.5, y                                        # v from the tip (0) to the stalk (1)
    half_width = 0.42 * np.sin(math.pi * np.clip(v, 0, 1)) ** 0.8
    inside = np.abs(u) < half_width * (1 - 0.15 * v)
    rng = np.random.default_rng(seed)
    hue = rng.uniform(0.8, 1.2)
    vein = (np.abs(u) < 0.012) | (np.abs(np.sin((v + 2.5 * np.abs(u)) * 30)) < 0.08)
    n = smooth_noise((size, size), seed=50 + seed, octaves=((8, 1.0), (32, 0.4)))
    rgb = np.stack([0.10 * hue + 0.05 * n, 0.30 + 0.12 * n, 0.06 + 0.03 * n], -1)
    rgb[vein] *= 1.5
    out = np.zeros((size, size, 4), np.uint8)
    out[..., :3] = _u8(rgb)
    out[..., 3] = np.where(inside, 255, 0)
    return out


def facade_textures(width: int = 256, height: int = 256, *, seed: int):
    """A house front at night: base colour (render, window frames) and emissive (lit windows).
    256 px: 18 fronts × 2 textures stay well inside the scene budget's decoded pixels."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width] / np.array([height, width])[:, None, None]
    n = smooth_noise((height, width), seed=60 + seed, octaves=((8, 1.0), (32, 0.5)))
    wall = np.asarray(rng.choice([(0.45, 0.38, 0.3), (0.5, 0.48, 0.42), (0.35, 0.3, 0.3)]))
    base = wall[None, None, :] * (0.8 + 0.4 * n[..., None])
    cols, rows = 4, 4
    cx, cy = (x * cols) % 1, (y * rows) % 1
    window = (np.abs(cx - 0.5) < 0.28) & (np.abs(cy - 0.55) < 0.3)
    lit_cells = rng.random((rows, cols)) < 0.55
    cell_lit = lit_cells[np.minimum((y * rows).astype(int), rows - 1), np.minimum((x * cols).astype(int), cols - 1)]
    base[window] = (0.05, 0.05, 0.06)
    warmth = rng.uniform(0.6, 1.0, (rows, cols))[np.minimum((y * rows).astype(int), rows - 1),
                                                  np.minimum((x * cols).astype(int), cols - 1)]
    emissive = np.zeros((height, width, 3))
    lit = window & cell_lit
    emissive[lit] = np.stack([np.ones_like(warmth), 0.72 * warmth, 0.38 * warmth], -1)[lit]
    emissive[lit] *= (0.7 + 0.3 * (1 - np.abs(cy - 0.55) / 0.3))[lit, None]
    return _u8(base), _u8(emissive)


def asphalt_textures(size: int = 512):
    """Wet asphalt: dark, puddles glossy (low roughness) — the lamps' highlights land in them."""
    fine = smooth_noise((size, size), seed=71, octaves=((64, 1.0), (128, 1.0)))
    puddles = smooth_noise((size, size), seed=72, octaves=((4, 1.0), (8, 0.5)))
    wet = puddles > 0.55
    base = np.stack([0.05 + 0.04 * fine] * 3, -1)
    base[wet] *= 0.6
    roughness = np.where(wet, 0.06, 0.55 + 0.3 * fine)
    return _u8(base), normal_from_height(fine * (~wet), 3.0), packed_metallic_roughness(roughness)


def still_life() -> GltfBuilder:
    """A still life on a wooden table at 0.9 m, strings of fairy lights on the wall behind
    (2.8–3 m: bokeh balls), a jug close to the lens at the frame's edge (partial occlusion)."""
    b = GltfBuilder()
    b.camera(translation=(0.0, 0.26, 0.0), rotation=quaternion_about((1, 0, 0), -0.05))
    wood_base, wood_normal, wood_mr = wood_textures()
    table = b.material(texture=b.image_png(wood_base), normal=b.image_png(wood_normal),
                       metallic_roughness=b.image_png(wood_mr), roughness=1.0, uv_scale=2.0, name="oak table")
    _add(b, box(2.0, 0.04, 1.6), table, name="table", translation=(0.0, 0.0, -1.2))
    plaster_base, plaster_normal = plaster_textures(colour=(0.32, 0.26, 0.22))
    wall = b.material(texture=b.image_png(plaster_base), normal=b.image_png(plaster_normal), roughness=0.9,
                      uv_scale=3.0, name="plaster wall")
    _add(b, quad(8.0, 4.0), wall, name="wall", translation=(0.0, 1.0, -3.1))
    glaze = b.material(base=(0.12, 0.25, 0.5, 1), roughness=0.18, name="glazed vase")
    vase = lathe([(0.0, 0.0), (0.05, 0.0), (0.075, 0.05), (0.085, 0.11), (0.06, 0.19), (0.03, 0.24),
                  (0.032, 0.27), (0.04, 0.285)], 64)
    _add(b, vase, glaze, name="vase", translation=(0.07, 0.02, -0.9), scale=(0.75, 0.75, 0.75))
    brass_mr = packed_metallic_roughness(0.2 + 0.25 * smooth_noise((256, 256), seed=81), 1.0)
    brass = b.material(base=(0.95, 0.72, 0.38, 1), metallic=1.0, roughness=1.0,
                       metallic_roughness=b.image_png(brass_mr), name="brass bowl")
    bowl = lathe([(0.0, 0.0), (0.05, 0.0), (0.09, 0.02), (0.12, 0.06), (0.125, 0.065)], 64)
    _add(b, bowl, brass, name="bowl", translation=(-0.17, 0.02, -1.05), scale=(0.8, 0.8, 0.8))
    sphere = uv_sphere(1.0, 48, 24)
    apple_tex = np.stack([0.55 + 0.3 * smooth_noise((128, 128), seed=82), 0.06 + 0.1 * smooth_noise((128, 128), seed=83),
                          np.full((128, 128), 0.04)], -1)
    apple = b.material(texture=b.image_png(_u8(apple_tex)), roughness=0.35, name="apple")
    for x, z, r in ((-0.19, -1.05, 0.034), (-0.14, -1.02, 0.032), (0.17, -0.85, 0.03)):
        _add(b, sphere, apple, name="apple", translation=(x, 0.02 + r * 0.95, z), scale=(r, r * 0.92, r))
    # A jug close to the lens at the frame's right edge: strongly blurred, partly hiding the vase.
    jug_glaze = b.material(base=(0.45, 0.22, 0.1, 1), roughness=0.3, name="jug")
    jug = lathe([(0.0, 0.0), (0.045, 0.0), (0.06, 0.08), (0.055, 0.2), (0.04, 0.28), (0.045, 0.3)], 48)
    _add(b, jug, jug_glaze, name="near jug", translation=(0.13, 0.02, -0.5), scale=(0.7, 0.7, 0.7))
    bottle_glass = b.material(base=(0.02, 0.12, 0.05, 1), roughness=0.08, name="bottle")
    bottle = lathe([(0.0, 0.0), (0.035, 0.0), (0.037, 0.01), (0.037, 0.2), (0.03, 0.24), (0.013, 0.28),
                    (0.013, 0.33), (0.015, 0.335)], 48)
    _add(b, bottle, bottle_glass, name="bottle", translation=(-0.02, 0.02, -1.3), scale=(0.9, 0.9, 0.9))
    # Fairy lights: warm bulbs along three sagging strings on the wall.
    bulb_glow = [b.material(base=(0, 0, 0, 1), emissive=c, emissive_strength=6.0, name=f"fairy light {i}")
                 for i, c in enumerate(((1.0, 0.7, 0.35), (1.0, 0.6, 0.3), (1.0, 0.82, 0.5)))]
    bulb = uv_sphere(1.0, 10, 5)
    k = 0
    for row, (height, depth) in enumerate(((0.5, -3.0), (0.32, -2.8), (0.66, -3.05))):
        for t in np.linspace(-1.0, 1.0, 25):
            x = t * 0.9 + 0.05 * row
            y = height - 0.1 * (1 - t * t)
            _add(b, bulb, bulb_glow[k % 3], name="fairy light", translation=(x, y, depth), scale=(0.007,) * 3)
            k += 1
    lamp = b.light("point", colour=(1.0, 0.85, 0.65), intensity=1.4)
    b.node(light=lamp, translation=(-0.6, 0.9, -0.3), name="window light")
    fill = b.light("point", colour=(0.7, 0.75, 1.0), intensity=0.25)
    b.node(light=fill, translation=(0.8, 0.5, 0.2), name="fill")
    b.set_extras(display_name=QT_TRANSLATE_NOOP("scenes", "Still life with fairy lights"), focus_m=0.9, background_linear=[0.01, 0.008, 0.008],
                 ambient_linear=[0.05, 0.045, 0.04])
    return b


def night_street() -> GltfBuilder:
    """A street at night: wet asphalt, house fronts with lit windows, street lamps receding to
    60 m, a sign post in focus at 4 m and a railing close to the lens."""
    b = GltfBuilder()
    b.camera(translation=(0.6, 1.5, 0.0), rotation=quaternion_about((1, 0.4, 0), 0.05))
    asphalt_base, asphalt_normal, asphalt_mr = asphalt_textures()
    road = b.material(texture=b.image_png(asphalt_base), normal=b.image_png(asphalt_normal),
                      metallic_roughness=b.image_png(asphalt_mr), roughness=1.0, uv_scale=2.0, name="wet asphalt")
    _add(b, quad(12.0, 90.0, uv_repeat=(1.0, 7.5)), road, name="road", translation=(0.0, 0.0, -45.0),
         rotation=quaternion_about((1, 0, 0), -math.pi / 2))
    for side in (-1, 1):
        for k, z in enumerate(np.arange(-4.0, -80.0, -9.0)):
            base, emissive = facade_textures(seed=int(k * 2 + (side > 0)))
            facade = b.material(texture=b.image_png(base), emissive_texture=b.image_png(emissive),
                                emissive=(1.0, 1.0, 1.0), emissive_strength=2.5, roughness=0.85,
                                name=f"house {k}")
            height = 7.0 + 3.0 * ((k * 7 + (side > 0) * 3) % 4)
            _add(b, box(1.0, height, 8.6), facade, name="house", translation=(side * 5.0, height / 2, z - 4.3))
    steel = b.material(base=(0.25, 0.26, 0.28, 1), metallic=1.0, roughness=0.45, name="lamp post")
    glow = b.material(base=(0, 0, 0, 1), emissive=(1.0, 0.78, 0.45), emissive_strength=25.0, unlit=True, name="lamp")
    post = lathe([(0.0, 0.0), (0.07, 0.0), (0.06, 0.3), (0.045, 0.35), (0.04, 3.5), (0.0, 3.5)], 16)
    bulb = uv_sphere(1.0, 16, 8)
    for side in (-1, 1):
        for z in np.arange(-6.0 if side < 0 else -10.0, -75.0, -12.0):
            x = side * 3.8
            _add(b, post, steel, name="lamp post", translation=(x, 0.0, z))
            _add(b, bulb, glow, name="lamp", translation=(x, 3.6, z), scale=(0.13, 0.13, 0.13))
            # The lamp's light is in its bulb, and the bulb is unlit (its glow is its emission). The
            # renderer casts no shadows: a light just under the bulb (inside the post, where it
            # was) lit the surfaces around it from centimetres, slivers under a pixel at hundreds
            # of times white that the reference's aperture views caught here and there.
            light = b.light("point", colour=(1.0, 0.8, 0.55), intensity=25.0, range_m=25.0)
            b.node(light=light, translation=(x, 3.6, z), name="street lamp")
    sign_mr = packed_metallic_roughness(0.3 + 0.2 * smooth_noise((128, 128), seed=91), 0.0)
    sign_paint = b.material(texture=b.image_png(poster_texture()), metallic=0.0, roughness=1.0,
                            metallic_roughness=b.image_png(sign_mr), name="sign")
    _add(b, box(0.04, 1.8, 0.04), steel, name="sign post", translation=(1.05, 0.9, -4.0))
    _add(b, box(0.45, 0.45, 0.02), sign_paint, name="sign", translation=(1.05, 1.55, -3.98))
    near_post = lathe([(0.0, 0.0), (0.035, 0.0), (0.035, 3.0), (0.0, 3.0)], 16)
    _add(b, near_post, steel, name="near post", translation=(0.42, 0.0, -1.1))
    b.set_extras(display_name=QT_TRANSLATE_NOOP("scenes", "A street at night"), focus_m=4.0, background_linear=[0.004, 0.006, 0.016],
                 ambient_linear=[0.015, 0.017, 0.025])
    return b


def bust_before_foliage() -> GltfBuilder:
    """A marble bust at 1.6 m in front of foliage (3–6 m) with bright sky between the leaves
    (highlights for bokeh), the sun behind it, a few leaves close to the lens."""
    b = GltfBuilder()
    b.camera(translation=(0.0, 1.45, 0.0))
    marble_base, marble_normal, marble_mr = marble_textures()
    marble = b.material(texture=b.image_png(marble_base), normal=b.image_png(marble_normal), normal_scale=0.6,
                        metallic_roughness=b.image_png(marble_mr), roughness=1.0, name="marble")
    sphere = uv_sphere(1.0, 32, 16)
    z0 = -1.75
    turn = quaternion_about((0, 1, 0), 0.45)             # a three-quarter view
    features = [("head", (0.0, 0.0, 0.0), (0.085, 0.115, 0.1)), ("brow", (0.0, 0.03, 0.062), (0.062, 0.016, 0.03)),
                ("nose", (0.0, -0.005, 0.095), (0.016, 0.035, 0.025)), ("chin", (0.0, -0.085, 0.06), (0.04, 0.03, 0.035)),
                ("cheek", (-0.035, -0.03, 0.06), (0.025, 0.025, 0.025)), ("cheek", (0.035, -0.03, 0.06), (0.025, 0.025, 0.025)),
                ("lips", (0.0, -0.055, 0.085), (0.025, 0.01, 0.012)), ("hair", (0.0, 0.05, -0.015), (0.09, 0.09, 0.1)),
                ("ear", (-0.085, 0.0, -0.005), (0.012, 0.03, 0.02)), ("ear", (0.085, 0.0, -0.005), (0.012, 0.03, 0.02))]
    c, s_ = math.cos(0.45), math.sin(0.45)
    for name, (dx, dy, dz), scale in features:
        offset = (c * dx + s_ * dz, dy, -s_ * dx + c * dz)     # the turn applied to the feature's place
        _add(b, sphere, marble, name=name, translation=(offset[0], 1.47 + offset[1], z0 + offset[2]), scale=scale,
             rotation=turn)
    neck_and_chest = lathe([(0.0, 0.9), (0.2, 0.9), (0.23, 1.02), (0.22, 1.12), (0.14, 1.22), (0.06, 1.3),
                            (0.05, 1.38), (0.0, 1.4)], 64)
    _add(b, neck_and_chest, marble, name="bust", translation=(0.0, 0.0, z0), scale=(1.0, 1.0, 0.6))
    plinth = b.material(base=(0.12, 0.12, 0.13, 1), roughness=0.3, name="plinth")
    _add(b, box(0.5, 0.9, 0.4), plinth, name="plinth", translation=(0.0, 0.45, z0))
    leaves = [b.material(texture=b.image_png(leaf_texture(seed=k)), roughness=0.55, mask_cutoff=0.5,
                         name=f"leaf {k}") for k in range(4)]
    card = quad(0.16, 0.24)
    rng = np.random.default_rng(7)
    for k in range(260):
        depth = rng.uniform(3.0, 6.5)
        spread = depth * 0.28
        x, y = rng.uniform(-spread, spread), 1.45 + rng.uniform(-0.8, 1.0) * depth * 0.2
        axis = (rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0)
        _add(b, card, leaves[k % 4], name="leaf", translation=(x, y, -depth),
             rotation=quaternion_about(axis, rng.uniform(0, 2 * math.pi)), scale=(0.9, 0.9, 0.9))
    for x, y, angle in ((-0.17, 1.55, 0.6), (0.18, 1.36, -0.9), (-0.16, 1.33, 2.4)):
        _add(b, card, leaves[1], name="near leaf", translation=(x, y, -0.6),
             rotation=quaternion_about((0, 0, 1), angle))
    sky = np.clip(0.6 + 0.4 * smooth_noise((256, 512), seed=95, octaves=((4, 1.0), (16, 0.5))), 0, 1)
    sky_rgb = np.stack([0.75 * sky, 0.88 * sky, np.ones_like(sky)], -1)
    bright = b.material(base=(1, 1, 1, 1), texture=b.image_png(_u8(sky_rgb)), unlit=True, name="sky")
    _add(b, quad(30.0, 15.0), bright, name="sky", translation=(0.0, 4.0, -12.0))
    sun = b.light("directional", colour=(1.0, 0.93, 0.8), intensity=2.5)
    b.node(light=sun, rotation=quaternion_about((1, 0.3, 0), -0.6), name="sun")
    key = b.light("spot", colour=(1.0, 0.97, 0.9), intensity=4.0, inner=0.2, outer=0.5)
    b.node(light=key, translation=(-0.9, 2.2, -0.4), rotation=quaternion_about((1.0, -1.2, 0.0), -0.6), name="key")
    b.set_extras(display_name=QT_TRANSLATE_NOOP("scenes", "Bust before foliage"), focus_m=1.65, background_linear=[0.9, 1.0, 1.1],
                 ambient_linear=[0.12, 0.14, 0.12])
    return b


# The first scene is the calibration / test pattern the tests and benchmarks use.
SCENES = {"room-spheres": room_spheres, "holiday": holiday, "fence": fence, "still-life": still_life,
          "night-street": night_street, "bust": bust_before_foliage}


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
