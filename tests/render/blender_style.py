"""A glTF file as Blender's exporter writes one, built with pygltflib (not the product's own
writer): Y-up, TRS nodes, a sun and a point light in KHR_lights_punctual's units (lux, candela),
and a material carrying every metallic-roughness feature the loader supports — base colour,
metallic-roughness, normal (no TANGENT: the loader makes them), occlusion on TEXCOORD_1, emissive
texture with KHR_materials_emissive_strength, KHR_texture_transform — plus an alpha-clipped
(MASK) leaf card. Optionally without a camera (a model exported on its own)."""

from __future__ import annotations

import io
import math

import numpy as np
import pygltflib
from PIL import Image


def _png(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _sphere(radius: float, segments: int = 48, rings: int = 24):
    theta = np.linspace(0, math.pi, rings + 1)
    phi = np.linspace(0, 2 * math.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    n = np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    uv = np.stack([p / (2 * math.pi), t / math.pi], -1).reshape(-1, 2)
    idx = []
    for r in range(rings):
        for s in range(segments):
            a, b = r * (segments + 1) + s, (r + 1) * (segments + 1) + s
            idx += [a, b, a + 1, a + 1, b, b + 1]
    return (n * radius).astype(np.float32), n.astype(np.float32), uv.astype(np.float32), np.asarray(idx, np.uint32)


def _quad(w: float, h: float):
    p = np.array([[-w / 2, h / 2, 0], [w / 2, h / 2, 0], [w / 2, -h / 2, 0], [-w / 2, -h / 2, 0]], np.float32)
    n = np.tile(np.array([0, 0, 1], np.float32), (4, 1))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    return p, n, uv, np.array([0, 3, 2, 0, 2, 1], np.uint32)


def blender_style_glb(*, camera: bool = True, focus_m: float | None = None, blend: bool = False,
                      big_texture_px: int = 64) -> bytes:
    """The GLB bytes. ``blend`` makes the leaf card alphaMode BLEND (which the loader refuses)."""
    blob = bytearray()
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator="Khronos glTF Blender I/O (test)"))
    gltf.extensionsUsed = ["KHR_materials_emissive_strength", "KHR_texture_transform", "KHR_lights_punctual"]

    def view(data: bytes, target=None) -> int:
        while len(blob) % 4:
            blob.append(0)
        gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        return len(gltf.bufferViews) - 1

    def accessor(array: np.ndarray, kind: str, component=pygltflib.FLOAT, target=pygltflib.ARRAY_BUFFER) -> int:
        array = np.ascontiguousarray(array)
        acc = pygltflib.Accessor(bufferView=view(array.tobytes(), target), componentType=component,
                                 count=int(array.shape[0]) if array.ndim > 1 else int(array.size), type=kind)
        if kind == pygltflib.VEC3:
            acc.min, acc.max = array.min(axis=0).tolist(), array.max(axis=0).tolist()
        gltf.accessors.append(acc)
        return len(gltf.accessors) - 1

    def texture(rgb) -> int:
        gltf.images.append(pygltflib.Image(bufferView=view(_png(rgb)), mimeType="image/png"))
        gltf.samplers.append(pygltflib.Sampler(magFilter=9729, minFilter=9987, wrapS=10497, wrapT=10497))
        gltf.textures.append(pygltflib.Texture(source=len(gltf.images) - 1, sampler=len(gltf.samplers) - 1))
        return len(gltf.textures) - 1

    def mesh(geometry, material: int, *, uv1: bool = False) -> int:
        p, n, uv, idx = geometry
        attributes = pygltflib.Attributes(POSITION=accessor(p, pygltflib.VEC3), NORMAL=accessor(n, pygltflib.VEC3),
                                          TEXCOORD_0=accessor(uv, pygltflib.VEC2))
        if uv1:
            attributes.TEXCOORD_1 = accessor(uv * 0.5, pygltflib.VEC2)
        prim = pygltflib.Primitive(attributes=attributes, material=material,
                                   indices=accessor(idx, pygltflib.SCALAR, pygltflib.UNSIGNED_INT,
                                                    pygltflib.ELEMENT_ARRAY_BUFFER))
        gltf.meshes.append(pygltflib.Mesh(primitives=[prim]))
        return len(gltf.meshes) - 1

    s = big_texture_px
    y, x = np.mgrid[0:s, 0:s] / s
    checker = ((np.floor(x * 8) + np.floor(y * 8)) % 2)[..., None]
    base_tex = texture(np.where(checker > 0, [200, 60, 40], [240, 220, 200]).astype(np.uint8))
    mr = np.zeros((s, s, 3), np.uint8)
    mr[..., 1] = (80 + 150 * x).astype(np.uint8)           # roughness rises to the right
    mr[..., 2] = np.where(y > 0.5, 255, 0)                  # metal in the lower half
    mr_tex = texture(mr)
    bumps = np.stack([0.5 + 0.25 * np.sin(x * 40), 0.5 + 0.25 * np.cos(y * 40), np.ones_like(x)], -1)
    normal_tex = texture((bumps * 255).astype(np.uint8))
    occlusion_tex = texture(np.repeat((255 * (0.4 + 0.6 * x))[..., None], 3, -1).astype(np.uint8))
    emissive_tex = texture(np.where(checker > 0, 255, 0).repeat(3, -1).astype(np.uint8))
    leaf = np.zeros((s, s, 4), np.uint8)
    leaf[..., 1] = 160
    leaf[..., 3] = np.where((x - 0.5) ** 2 + (y - 0.5) ** 2 < 0.2, 255, 0)
    gltf.images.append(pygltflib.Image(bufferView=view(_png(leaf)), mimeType="image/png"))
    gltf.textures.append(pygltflib.Texture(source=len(gltf.images) - 1))
    leaf_tex = len(gltf.textures) - 1

    transform = {"KHR_texture_transform": {"offset": [0.25, 0.0], "rotation": 0.3, "scale": [2.0, 2.0]}}
    gltf.materials.append(pygltflib.Material(
        name="Everything",
        pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
            baseColorFactor=[1.0, 1.0, 1.0, 1.0],
            baseColorTexture=pygltflib.TextureInfo(index=base_tex, extensions=transform),
            metallicFactor=1.0, roughnessFactor=1.0,
            metallicRoughnessTexture=pygltflib.TextureInfo(index=mr_tex)),
        normalTexture=pygltflib.NormalMaterialTexture(index=normal_tex, scale=0.8),
        occlusionTexture=pygltflib.OcclusionTextureInfo(index=occlusion_tex, texCoord=1, strength=0.9),
        emissiveTexture=pygltflib.TextureInfo(index=emissive_tex),
        emissiveFactor=[1.0, 0.6, 0.2],
        extensions={"KHR_materials_emissive_strength": {"emissiveStrength": 2.0}}))
    gltf.materials.append(pygltflib.Material(
        name="Leaf", alphaMode="BLEND" if blend else "MASK", alphaCutoff=None if blend else 0.5, doubleSided=True,
        pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(baseColorTexture=pygltflib.TextureInfo(index=leaf_tex),
                                                            metallicFactor=0.0, roughnessFactor=0.7)))
    gltf.materials.append(pygltflib.Material(
        name="Floor", pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
            baseColorFactor=[0.5, 0.5, 0.5, 1.0], metallicFactor=0.0, roughnessFactor=0.5)))

    nodes = []
    gltf.nodes.append(pygltflib.Node(name="Ball", mesh=mesh(_sphere(0.25), 0, uv1=True), translation=[0.0, 0.25, 0.0]))
    nodes.append(len(gltf.nodes) - 1)
    gltf.nodes.append(pygltflib.Node(name="Leaf", mesh=mesh(_quad(0.3, 0.3), 1), translation=[-0.35, 0.35, 0.5]))
    nodes.append(len(gltf.nodes) - 1)
    floor = _quad(3.0, 3.0)
    gltf.nodes.append(pygltflib.Node(name="Floor", mesh=mesh(floor, 2),
                                     rotation=[-math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)]))
    nodes.append(len(gltf.nodes) - 1)
    gltf.extensions = {"KHR_lights_punctual": {"lights": [
        {"type": "directional", "name": "Sun", "color": [1.0, 0.95, 0.9], "intensity": 1.5},
        {"type": "point", "name": "Lamp", "color": [1.0, 0.8, 0.6], "intensity": 0.8, "range": 20.0}]}}
    gltf.nodes.append(pygltflib.Node(name="Sun", extensions={"KHR_lights_punctual": {"light": 0}},
                                     rotation=[-0.4, 0.3, 0.0, 0.87]))
    nodes.append(len(gltf.nodes) - 1)
    gltf.nodes.append(pygltflib.Node(name="Lamp", extensions={"KHR_lights_punctual": {"light": 1}},
                                     translation=[0.6, 0.8, 0.8]))
    nodes.append(len(gltf.nodes) - 1)
    if camera:
        gltf.cameras.append(pygltflib.Camera(type="perspective", perspective=pygltflib.Perspective(
            yfov=0.6, znear=0.1, zfar=100.0, aspectRatio=1.5)))
        gltf.nodes.append(pygltflib.Node(name="Camera", camera=0, translation=[0.0, 0.35, 2.2]))
        nodes.append(len(gltf.nodes) - 1)
    extras = {} if focus_m is None else {"focus_m": focus_m}
    gltf.scenes.append(pygltflib.Scene(name="Scene", nodes=nodes, extras=extras))
    gltf.scene = 0
    gltf.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
    gltf.set_binary_blob(bytes(blob))
    return b"".join(gltf.save_to_bytes())
