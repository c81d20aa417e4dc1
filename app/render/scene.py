"""Scenes: glTF 2.0 files (.glb / .gltf) loaded into plain numpy data, and the bundled scene names.

Conventions (fixed here for the whole render package):

- World units are **metres** (glTF's). Every node transform (TRS or matrix, whole hierarchy) is baked
  into the vertex data at load, so a :class:`MeshPart` holds world-space positions and unit normals.
- The virtual camera is the first glTF camera (``cameras[0]``) placed by a node of the scene; like
  any glTF camera it looks along its local −Z with +Y up. Its ``yfov``/``aspectRatio`` are ignored:
  the field of view follows from the chosen lens (see :func:`app.render.layers.pixel_focal_length_px`).
- Colours are **linear** light. ``baseColorFactor`` and ``emissiveFactor`` are linear by the glTF
  spec; colour textures are sRGB-encoded and kept as 8-bit RGBA (top row first); the renderer
  decodes them exactly to linear light (:func:`app.colour.srgb_to_linear`) before the GPU
  filters them. Alpha is linear.
- glTF UV ``(0, 0)`` is the image's top-left corner; images are stored top row first, so UVs are
  used as they are.

Shading: glTF's metallic-roughness model (appendix B), lights in ``KHR_lights_punctual``'s
physical units and an image-based ambient, all in :mod:`app.render.shading` (one source for the
layer renderer, the reference and the peers). What the scene data carries for it:

- Material: base colour factor × texture (sRGB), metallic and roughness factors × the
  metallic-roughness texture (linear; B metal, G roughness), the normal texture (tangent space,
  ``scale``), the occlusion texture (R, ``strength``; indirect light only), emissive factor ×
  texture (sRGB) × ``KHR_materials_emissive_strength``, ``KHR_materials_unlit``. Every texture
  reference may carry ``KHR_texture_transform`` (offset, rotation, scale, texCoord) and use
  ``TEXCOORD_0`` or ``TEXCOORD_1``. Tangents: the file's ``TANGENT`` attribute, or per-vertex
  tangents from the UV gradients (Lengyel's method; the spec asks for MikkTSpace, which gives the
  same frame on smooth, consistently mapped meshes) where a normal texture needs them.
- ``alphaMode``: OPAQUE, or MASK (fragments with alpha below ``alphaCutoff`` are discarded).
  BLEND is refused with the material's name: a layer holds one surface per pixel, so a
  semi-transparent surface cannot be matted correctly (export it with alpha clip instead).
- The scene's ``extras.exposure`` (default 1) multiplies every light's intensity.
- ``ambient`` (the brightness of the studio environment's indirect light, linear RGB: what a
  white matte surface in it shows) is ``extras.ambient_linear``, else the background colour when
  ``extras.background_linear`` is given (the open sky lights the scene), else
  :data:`DEFAULT_AMBIENT_LINEAR` (a file from another tool: its unlit sides are not black).
  ``extras.environment`` names the environment: ``studio`` (default) or ``uniform`` (tests).
- Faces are never culled and normals face the viewer (every material is treated as double-sided:
  the layer passes need the first surface hit, whichever way it faces).

Scene-level ``extras`` (on the glTF scene object): ``background_linear: [r, g, b]`` — the colour
of the background at infinity (what shows where no geometry is; default black);
``focus_m`` — the recommended focus distance (metres, along the view axis); ``display_name``;
optional ``ambient_linear``, ``exposure`` and ``environment`` as above.

A scene without a camera gets one that frames its bounds (:func:`framing_camera`) and
:attr:`Scene.camera_from_file` is then false.

Anything malformed, unsupported or absurd raises :class:`app.errors.SceneError` naming the problem.
Before anything is decoded, :mod:`app.render.gltf_checks` checks the JSON's shapes against the glTF
schema, counts the scene's cost (primitive instances, vertices, triangles, draw calls, decoded
texture pixels from the image headers) against its budget, and opens only regular files inside the
scene's folder.
"""

from __future__ import annotations

import base64
import io
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.errors import SceneError
from app.render import gltf_checks

BUNDLED_SCENES_DIR = Path(__file__).resolve().parents[2] / "assets" / "scenes"

SUPPORTED_EXTENSIONS = frozenset({"KHR_materials_unlit", "KHR_lights_punctual", "KHR_materials_emissive_strength",
                                  "KHR_texture_transform"})
DEFAULT_AMBIENT_LINEAR = (0.25, 0.25, 0.25)
# The lens a camera is framed for when a file has none: the bundled looks' 50 mm on a 23.7 mm
# sensor, 3:2 (horizontal field 26.6°), with 10 % room around the bounds.
FRAMING_FOCAL_MM, FRAMING_SENSOR_MM, FRAMING_ASPECT, FRAMING_ROOM = 50.0, 23.7, 1.5, 1.1

# Limits that keep an absurd file from exhausting memory or time (llvmpipe renders on 2 cores).
MAX_FILE_BYTES = 256 * 1024 * 1024
MAX_TRIANGLES = 2_000_000
MAX_VERTICES = 3_000_000
MAX_NODES = 100_000
MAX_NODE_DEPTH = 256
MAX_LIGHTS = 64
MAX_IMAGE_SIDE = 8192
MAX_IMAGE_PIXELS = 4096 * 4096
MAX_COORDINATE_M = 1.0e6
# Objects of each top-level kind a scene may declare, checked on the plain JSON before anything
# else walks it (the shape check costs ~1 µs a field).
MAX_JSON_OBJECTS = {"nodes": MAX_NODES, "accessors": 50_000, "bufferViews": 50_000, "buffers": 1_000,
                    "meshes": 20_000, "materials": 10_000, "textures": 10_000, "images": 1_000,
                    "samplers": 1_000, "cameras": 1_000, "scenes": 100, "skins": 0, "animations": 1_000}
MAX_JSON_OBJECTS_TOTAL = 150_000

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_COMPONENTS_PER_TYPE = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_WRAP = {33071: "clamp", 33648: "mirror", 10497: "repeat"}
_MODE_TRIANGLES, _MODE_STRIP, _MODE_FAN = 4, 5, 6


# --------------------------------------------------------------------------------------------- data

@dataclass(frozen=True, eq=False)
class Texture:
    """An sRGB-encoded colour image, ``uint8`` H×W×4 (RGBA, top row first), and its wrap modes."""

    rgba8: np.ndarray
    wrap_s: str = "repeat"
    wrap_t: str = "repeat"
    nearest: bool = False
    # How the material reads it: which UV set, and KHR_texture_transform as a 3×3 on (u, v, 1).
    tex_coord: int = 0
    uv_transform: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)

    def __post_init__(self):
        a = self.rgba8
        if not (isinstance(a, np.ndarray) and a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 4):
            raise SceneError(f"a texture must be uint8 H×W×4, got {getattr(a, 'dtype', type(a))} "
                             f"shape {getattr(a, 'shape', None)}")
        for w in (self.wrap_s, self.wrap_t):
            if w not in ("repeat", "clamp", "mirror"):
                raise SceneError(f"texture wrap mode must be repeat, clamp or mirror, got {w!r}")
        if self.tex_coord not in (0, 1):
            raise SceneError(f"a texture reads TEXCOORD_0 or TEXCOORD_1, got TEXCOORD_{self.tex_coord}")
        if len(self.uv_transform) != 9 or not all(math.isfinite(v) for v in self.uv_transform):
            raise SceneError(f"a texture's UV transform must be 9 finite numbers, got {self.uv_transform!r}")


@dataclass(frozen=True, eq=False)
class Material:
    """A glTF metallic-roughness material, reduced to what the renderer uses. Colours linear."""

    name: str = ""
    base_colour: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    base_texture: Texture | None = None
    emissive: tuple[float, float, float] = (0.0, 0.0, 0.0)
    emissive_texture: Texture | None = None
    metallic: float = 0.0
    roughness: float = 1.0
    unlit: bool = False
    alpha_cutoff: float | None = None     # None: opaque; else discard where alpha < cutoff
    metallic_roughness_texture: Texture | None = None     # linear: B metallic, G roughness
    normal_texture: Texture | None = None                 # linear, tangent space
    normal_scale: float = 1.0
    occlusion_texture: Texture | None = None              # linear, R
    occlusion_strength: float = 1.0

    def textures(self) -> dict[str, Texture | None]:
        """Every texture slot (:data:`app.render.shading.TEXTURE_SLOTS` order) and what it holds."""
        return {"base": self.base_texture, "emissive": self.emissive_texture,
                "metallic_roughness": self.metallic_roughness_texture, "normal": self.normal_texture,
                "occlusion": self.occlusion_texture}


@dataclass(frozen=True, eq=False)
class MeshPart:
    """One glTF primitive in world space: float32 positions (m) and unit normals N×3, optional
    UVs N×2 (``uvs``: TEXCOORD_0, ``uvs1``: TEXCOORD_1), optional world-space tangents N×4
    (xyz unit, w ±1: the bitangent's handedness), uint32 triangle indices M×3, and its material."""

    positions: np.ndarray
    normals: np.ndarray
    indices: np.ndarray
    material: Material = field(default_factory=Material)
    uvs: np.ndarray | None = None
    name: str = ""
    uvs1: np.ndarray | None = None
    tangents: np.ndarray | None = None

    def __post_init__(self):
        p, n, i = self.positions, self.normals, self.indices
        if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
            raise SceneError(f"mesh part {self.name!r}: positions and normals must be N×3, got {p.shape} and {n.shape}")
        if i.ndim != 2 or i.shape[1] != 3:
            raise SceneError(f"mesh part {self.name!r}: indices must be M×3, got {i.shape}")
        if self.uvs is not None and self.uvs.shape != (p.shape[0], 2):
            raise SceneError(f"mesh part {self.name!r}: uvs must be N×2 = ({p.shape[0]}, 2), got {self.uvs.shape}")
        if self.uvs1 is not None and self.uvs1.shape != (p.shape[0], 2):
            raise SceneError(f"mesh part {self.name!r}: uvs1 must be N×2 = ({p.shape[0]}, 2), got {self.uvs1.shape}")
        if self.tangents is not None and self.tangents.shape != (p.shape[0], 4):
            raise SceneError(f"mesh part {self.name!r}: tangents must be N×4 = ({p.shape[0]}, 4), "
                             f"got {self.tangents.shape}")
        if i.size and (int(i.max()) >= p.shape[0]):
            raise SceneError(f"mesh part {self.name!r}: index {int(i.max())} out of range for {p.shape[0]} vertices")
        for what, a in (("positions", p), ("normals", n), ("uvs", self.uvs), ("uvs1", self.uvs1),
                        ("tangents", self.tangents)):
            if a is not None and not np.isfinite(a).all():
                raise SceneError(f"mesh part {self.name!r}: {what} contain NaN or infinity")

    @property
    def triangle_count(self) -> int:
        return int(self.indices.shape[0])


@dataclass(frozen=True, eq=False)
class Light:
    """A ``KHR_lights_punctual`` light in world space. ``direction`` is where the light travels
    (the node's −Z); ``intensity`` is candela (point, spot) or lux (directional)."""

    kind: str
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    range_m: float | None = None
    inner_cone_rad: float = 0.0
    outer_cone_rad: float = math.pi / 4.0

    def __post_init__(self):
        if self.kind not in ("point", "directional", "spot"):
            raise SceneError(f"light type must be point, directional or spot, got {self.kind!r}")
        values = (*self.colour, self.intensity, *self.position, *self.direction, self.inner_cone_rad, self.outer_cone_rad)
        if not all(math.isfinite(v) for v in values) or (self.range_m is not None and not self.range_m > 0):
            raise SceneError(f"light {self.kind}: values must be finite (and range positive), got {self!r}")
        if self.intensity < 0 or min(self.colour) < 0:
            raise SceneError(f"light {self.kind}: colour and intensity must not be negative")


@dataclass(frozen=True, eq=False)
class CameraPose:
    """Where the virtual camera is: ``position`` (m) and ``world_from_camera`` (3×3 rotation whose
    columns are the camera's x (right), y (up) and z (backwards) axes in world coordinates)."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    world_from_camera: np.ndarray = field(default_factory=lambda: np.eye(3))

    def camera_from_world(self) -> np.ndarray:
        """4×4 view matrix (float64) taking world points (m) to camera coordinates (m)."""
        r = np.asarray(self.world_from_camera, dtype=np.float64)
        m = np.eye(4)
        m[:3, :3] = r.T
        m[:3, 3] = -r.T @ np.asarray(self.position, dtype=np.float64)
        return m

    @staticmethod
    def looking_at(eye, target, up=(0.0, 1.0, 0.0)) -> "CameraPose":
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
        back = eye - target
        if not np.linalg.norm(back) > 0:
            raise SceneError("camera target equals the camera position")
        back /= np.linalg.norm(back)
        right = np.cross(up, back)
        if not np.linalg.norm(right) > 1e-9:
            raise SceneError("camera up vector is parallel to the view direction")
        right /= np.linalg.norm(right)
        return CameraPose(eye, np.column_stack([right, np.cross(back, right), back]))


@dataclass(frozen=True, eq=False)
class Scene:
    """A loaded scene: world-space mesh parts, lights, the camera pose, the background at infinity."""

    parts: tuple[MeshPart, ...]
    camera: CameraPose
    lights: tuple[Light, ...] = ()
    background_linear: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ambient_linear: tuple[float, float, float] | None = None
    exposure: float = 1.0
    focus_m: float | None = None
    display_name: str = ""
    name: str = ""
    source: Path | None = None
    environment: str = "studio"
    camera_from_file: bool = True

    def __post_init__(self):
        if not self.parts or sum(p.triangle_count for p in self.parts) == 0:
            raise SceneError(f"scene {self.name or self.source}: no geometry (no triangles)")
        if len(self.background_linear) != 3 or not all(math.isfinite(v) and v >= 0 for v in self.background_linear):
            raise SceneError(f"background_linear must be three finite non-negative numbers, got {self.background_linear!r}")
        if self.environment not in ("studio", "uniform"):
            raise SceneError(f"environment must be studio or uniform, got {self.environment!r}")

    @classmethod
    def from_meshes(cls, parts, *, camera: CameraPose | None = None, lights=(), background_linear=(0.0, 0.0, 0.0),
                    ambient_linear=None, focus_m=None, name: str = "in-memory", environment: str = "studio") -> "Scene":
        """A scene built in memory (tests, generators); camera defaults to the origin looking down −Z."""
        return cls(parts=tuple(parts), camera=camera or CameraPose(), lights=tuple(lights),
                   background_linear=tuple(float(v) for v in background_linear),
                   ambient_linear=None if ambient_linear is None else tuple(float(v) for v in ambient_linear),
                   focus_m=focus_m, display_name=name, name=name, environment=environment)

    @property
    def ambient(self) -> tuple[float, float, float]:
        return self.background_linear if self.ambient_linear is None else self.ambient_linear

    @property
    def triangle_count(self) -> int:
        return sum(p.triangle_count for p in self.parts)

    def bounds_m(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.min([p.positions.min(axis=0) for p in self.parts if len(p.positions)], axis=0)
        hi = np.max([p.positions.max(axis=0) for p in self.parts if len(p.positions)], axis=0)
        return lo.astype(np.float64), hi.astype(np.float64)


# -------------------------------------------------------------------------------- building helpers

def flat_part(positions, indices, *, material: Material | None = None, uvs=None, name: str = "") -> MeshPart:
    """A mesh part with per-face (flat) normals: vertices are split so each triangle has its own."""
    p = np.asarray(positions, dtype=np.float32)
    i = np.asarray(indices, dtype=np.int64).reshape(-1, 3)
    if i.size and (i.min() < 0 or i.max() >= len(p)):
        raise SceneError(f"mesh part {name!r}: index out of range for {len(p)} vertices")
    corners = p[i]                                            # M×3×3
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1), np.array([0, 0, 1], np.float32))
    normals = np.repeat(n[:, None, :], 3, axis=1).reshape(-1, 3).astype(np.float32)
    uv = None if uvs is None else np.asarray(uvs, dtype=np.float32)[i].reshape(-1, 2)
    return MeshPart(corners.reshape(-1, 3), normals, np.arange(3 * len(i), dtype=np.uint32).reshape(-1, 3),
                    material or Material(), uv, name)


def quad_part(centre, half_width, half_height, *, material: Material | None = None, axes=None,
              uv_repeat=(1.0, 1.0), name: str = "") -> MeshPart:
    """A rectangle centred at ``centre`` (m) spanning ``±half_width`` along ``axes[0]`` (default +x)
    and ``±half_height`` along ``axes[1]`` (default +y); UV (0, 0) at its top-left corner."""
    c = np.asarray(centre, dtype=np.float64)
    ax, ay = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])) if axes is None else (np.asarray(a, float) for a in axes)
    corners = [c - half_width * ax + half_height * ay, c + half_width * ax + half_height * ay,
               c + half_width * ax - half_height * ay, c - half_width * ax - half_height * ay]
    ru, rv = uv_repeat
    uvs = [(0, 0), (ru, 0), (ru, rv), (0, rv)]
    normal = np.cross(ax, ay)
    normal /= np.linalg.norm(normal)
    return MeshPart(np.asarray(corners, np.float32), np.tile(normal.astype(np.float32), (4, 1)),
                    np.array([[0, 3, 2], [0, 2, 1]], np.uint32), material or Material(),
                    np.asarray(uvs, np.float32), name)


def framing_camera(lo, hi, *, focal_mm: float = FRAMING_FOCAL_MM, sensor_width_mm: float = FRAMING_SENSOR_MM,
                   aspect: float = FRAMING_ASPECT, room: float = FRAMING_ROOM,
                   elevation_rad: float = math.radians(15.0)) -> CameraPose:
    """A camera for a scene that has none: in front of the bounds ``lo``..``hi`` (m) on the +Z
    side (glTF's front view, +Y up), raised by ``elevation_rad`` and looking at their centre, just
    far enough that the bounds' sphere fits the lens's narrower field with ``room`` to spare (so
    every corner of the bounds is in the picture)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = (lo + hi) / 2.0
    radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-3)
    half_fov = math.atan(sensor_width_mm / (2.0 * focal_mm) / aspect)       # vertical: the narrower
    distance = room * radius / math.sin(half_fov)
    direction = np.array([0.0, math.sin(elevation_rad), math.cos(elevation_rad)])
    return CameraPose.looking_at(centre + distance * direction, centre)


def vertex_tangents(positions, normals, uvs, indices) -> np.ndarray:
    """Per-vertex tangents (N×4: xyz unit along +u, w the handedness: the bitangent
    ``cross(n, t) w`` points towards −v, the image's top) from the UV gradients of the triangles
    around each vertex (Lengyel 2001), orthogonalised against the normal. Where the UVs are
    degenerate the tangent is any unit vector perpendicular to the normal."""
    p = np.asarray(positions, np.float64)
    n = np.asarray(normals, np.float64)
    uv = np.asarray(uvs, np.float64)
    tri = np.asarray(indices, np.int64).reshape(-1, 3)
    e1, e2 = p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]]
    d1, d2 = uv[tri[:, 1]] - uv[tri[:, 0]], uv[tri[:, 2]] - uv[tri[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    r = np.where(np.abs(det) > 1e-20, 1.0 / np.where(np.abs(det) > 1e-20, det, 1.0), 0.0)[:, None]
    sdir = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * r
    tdir = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * r
    t_acc, b_acc = np.zeros_like(p), np.zeros_like(p)
    for k in range(3):
        np.add.at(t_acc, tri[:, k], sdir)
        np.add.at(b_acc, tri[:, k], tdir)
    t = t_acc - n * np.sum(n * t_acc, axis=1, keepdims=True)
    length = np.linalg.norm(t, axis=1, keepdims=True)
    fallback = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    fallback /= np.maximum(np.linalg.norm(fallback, axis=1, keepdims=True), 1e-12)
    t = np.where(length > 1e-12, t / np.maximum(length, 1e-12), fallback)
    # glTF's normal textures have +Y towards the top of the image (decreasing v, as glTF's v runs
    # down the image): the bitangent points against the UV gradient of v.
    w = np.where(np.sum(np.cross(n, t) * b_acc, axis=1) > 0.0, -1.0, 1.0)
    return np.column_stack([t, w]).astype(np.float32)


# ------------------------------------------------------------------------------------ bundled names

def bundled_scene_names(directory: Path = BUNDLED_SCENES_DIR) -> list[str]:
    return sorted(p.stem for p in Path(directory).glob("*.glb"))


def resolve_scene(name_or_path, *, directory: Path = BUNDLED_SCENES_DIR) -> Path:
    """A bundled scene's name (``room-spheres``) → ``assets/scenes/NAME.glb``; a path to an existing
    .glb/.gltf file → that path. Anything else: :class:`SceneError` listing the bundled names."""
    text = str(name_or_path)
    candidate = Path(text).expanduser()
    if candidate.suffix.lower() in (".glb", ".gltf") and candidate.is_file():
        return candidate
    bundled = Path(directory) / f"{text}.glb"
    if "/" not in text and bundled.is_file():
        return bundled
    names = bundled_scene_names(directory)
    listing = ", ".join(names) if names else "none (run `python -m scripts.make_scenes --out assets/scenes`)"
    raise SceneError(f"no scene {text!r}: not a .glb/.gltf file and not a bundled scene; bundled scenes: {listing}")


# ------------------------------------------------------------------------------------------ loading

def load_scene(name_or_path) -> Scene:
    """Load a glTF 2.0 scene (bundled name or path). Raises :class:`SceneError` naming any problem."""
    path = resolve_scene(name_or_path)
    try:
        size = path.stat().st_size
    except OSError as e:
        raise SceneError(f"cannot read scene file {path}: {e}") from e
    if size > MAX_FILE_BYTES:
        raise SceneError(f"scene file {path} is {size} bytes, more than the limit {MAX_FILE_BYTES}")
    if size == 0:
        raise SceneError(f"scene file {path} is empty")
    data = gltf_checks.read_scene_file(path, max_bytes=MAX_FILE_BYTES)
    reader = _GltfReader(path, data)
    try:
        return reader.scene()
    except SceneError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError, ZeroDivisionError,
            RecursionError, MemoryError, struct.error, np.linalg.LinAlgError) as e:
        # The shape check lets the decoder assume types; what still goes wrong while decoding is
        # the file's fault all the same, and the station must go on.
        raise SceneError(f"{path.name}: cannot be decoded ({type(e).__name__}: {e})") from e


class _GltfObject(dict):
    """A glTF JSON object whose properties also read as attributes (``node.mesh``; None when absent)."""

    __slots__ = ()

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return self.get(name)


def _parse_json(json_text: str, where: str) -> dict:
    import json

    gltf_checks.check_json_text(json_text, where)
    try:
        document = json.loads(json_text, object_hook=_GltfObject)
    except (ValueError, RecursionError) as e:
        raise SceneError(f"{where}: not a valid glTF 2.0 file: not valid JSON ({type(e).__name__}: {e})") from e
    _check_json_counts(document, where)
    return document


def _check_json_counts(document, where: str) -> None:
    """Refuse absurd declared counts before anything walks the document."""
    if not isinstance(document, dict):
        raise SceneError(f"{where}: not a valid glTF 2.0 file: the JSON is a {type(document).__name__}, not an object")
    total = 0
    for key, value in document.items():
        if isinstance(value, list):
            limit = MAX_JSON_OBJECTS.get(key, MAX_JSON_OBJECTS_TOTAL)
            if len(value) > limit:
                raise SceneError(f"{where}: {len(value)} {key}, more than the limit {limit}")
            total += len(value)
    if total > MAX_JSON_OBJECTS_TOTAL:
        raise SceneError(f"{where}: {total} objects in all, more than the limit {MAX_JSON_OBJECTS_TOTAL}")


class _GltfReader:
    """Reads one glTF file: the JSON is shape-checked and budgeted (:mod:`gltf_checks`) here, in
    the constructor, before :meth:`scene` decodes anything."""

    def __init__(self, path: Path, data: bytes):
        self.path = path
        self.where = path.name
        binary = None
        if data[:4] == b"glTF":
            json_text, binary = _split_glb(data, self.where)
        else:
            try:
                json_text = data.decode("utf-8")
            except UnicodeDecodeError as e:
                raise SceneError(f"{self.where}: not a valid glTF 2.0 file: not UTF-8 JSON ({e})") from e
        self.gltf = _parse_json(json_text, self.where)
        gltf_checks.validate_document(self.gltf, self.where)
        self.glb_binary = binary
        self._buffers: dict[int, bytes] = {}
        self._encoded_images: dict[int, bytes] = {}
        self._accessors: dict[int, np.ndarray] = {}
        self._materials: dict[int, Material] = {}
        self._textures: dict[tuple, Texture] = {}
        self.budget = gltf_checks.scene_budget(self.gltf, self.where, image_size=self._image_size,
                                               max_vertices=MAX_VERTICES, max_triangles=MAX_TRIANGLES,
                                               max_node_depth=MAX_NODE_DEPTH)
        self._images: dict[int, np.ndarray] = {}

    # -- helpers
    def _fail(self, message: str):
        raise SceneError(f"{self.where}: {message}")

    def _list(self, name: str) -> list:
        value = getattr(self.gltf, name, None) or []
        if not isinstance(value, list):
            self._fail(f"'{name}' must be a list")
        return value

    def _item(self, collection: str, index, what: str):
        items = self._list(collection)
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(items):
            self._fail(f"{what} refers to {collection}[{index!r}], which does not exist ({len(items)} present)")
        return items[index]

    # -- top level
    def scene(self) -> Scene:
        g = self.gltf
        asset = getattr(g, "asset", None)
        version = str(getattr(asset, "version", "") or "")
        if not version.startswith("2."):
            self._fail(f"glTF version {version!r} is not supported (need 2.x)")
        required = set(getattr(g, "extensionsRequired", None) or [])
        unsupported = sorted(required - SUPPORTED_EXTENSIONS)
        if unsupported:
            self._fail(f"requires unsupported extension(s) {', '.join(unsupported)} "
                       f"(supported: {', '.join(sorted(SUPPORTED_EXTENSIONS))})")
        scenes = self._list("scenes")
        if not scenes:
            self._fail("no scene defined (no geometry)")
        scene_index = g.scene if isinstance(g.scene, int) else 0
        gscene = self._item("scenes", scene_index, "the default scene")
        nodes = self._list("nodes")
        if len(nodes) > MAX_NODES:
            self._fail(f"{len(nodes)} nodes, more than the limit {MAX_NODES}")

        lights_def = self._light_definitions()
        parts: list[MeshPart] = []
        lights: list[Light] = []
        camera: CameraPose | None = None
        counts = {"triangles": 0, "vertices": 0}
        visited: set[int] = set()
        stack = [(root, np.eye(4), 0) for root in reversed(list(gscene.nodes or []))]
        while stack:
            index, parent, depth = stack.pop()
            if index in visited:
                self._fail(f"node {index} appears twice in the hierarchy (a cycle or shared child)")
            visited.add(index)
            if depth > MAX_NODE_DEPTH:
                self._fail(f"node hierarchy deeper than {MAX_NODE_DEPTH}")
            node = self._item("nodes", index, "the node hierarchy")
            world = parent @ self._local_matrix(node, index)
            if node.mesh is not None:
                for part in self._mesh_parts(node.mesh, world, counts):
                    parts.append(part)
            if node.camera is not None and camera is None and node.camera == 0:
                camera = self._camera(node.camera, world)
            ext = (node.extensions or {}).get("KHR_lights_punctual")
            if ext is not None:
                lights.append(self._light(ext, lights_def, world, index))
            for child in reversed(list(node.children or [])):
                stack.append((child, world, depth + 1))

        if not parts:
            self._fail("no geometry: the scene has no mesh with triangles")
        camera_from_file = camera is not None
        if camera is None:
            # No camera placed (a model exported without one): frame its bounds from the front.
            lo = np.min([q.positions.min(axis=0) for q in parts], axis=0)
            hi = np.max([q.positions.max(axis=0) for q in parts], axis=0)
            camera = framing_camera(lo, hi)
        if len(lights) > MAX_LIGHTS:
            self._fail(f"{len(lights)} lights, more than the limit {MAX_LIGHTS}")
        extras = gscene.extras if isinstance(gscene.extras, dict) else {}
        environment = extras.get("environment", "studio")
        if environment not in ("studio", "uniform"):
            self._fail(f"extras.environment must be 'studio' or 'uniform', got {environment!r}")
        if extras.get("ambient_linear") is not None:
            ambient = self._colour(extras["ambient_linear"], 3, "extras.ambient_linear")
        else:
            ambient = None if "background_linear" in extras else DEFAULT_AMBIENT_LINEAR
        return Scene(
            parts=tuple(parts), camera=camera, lights=tuple(lights),
            background_linear=self._colour(extras.get("background_linear", (0.0, 0.0, 0.0)), 3, "extras.background_linear"),
            ambient_linear=ambient,
            exposure=self._non_negative(extras.get("exposure", 1.0), "extras.exposure"),
            focus_m=(None if extras.get("focus_m") is None else self._positive(extras["focus_m"], "extras.focus_m")),
            display_name=str(extras.get("display_name") or _own_name(gscene.name) or _title(self.path.stem)),
            name=self.path.stem, source=self.path, environment=environment, camera_from_file=camera_from_file)

    # -- numbers
    def _colour(self, value, n: int, what: str) -> tuple:
        try:
            values = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            self._fail(f"{what} must be {n} numbers, got {value!r}")
        if len(values) != n or not all(math.isfinite(v) and v >= 0 for v in values):
            self._fail(f"{what} must be {n} finite non-negative numbers, got {value!r}")
        return values

    def _positive(self, value, what: str) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            self._fail(f"{what} must be a number, got {value!r}")
        if not (math.isfinite(v) and v > 0):
            self._fail(f"{what} must be a finite positive number, got {value!r}")
        return v

    def _non_negative(self, value, what: str) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            self._fail(f"{what} must be a number, got {value!r}")
        if not (math.isfinite(v) and v >= 0):
            self._fail(f"{what} must be a finite non-negative number, got {value!r}")
        return v

    # -- transforms
    def _local_matrix(self, node, index: int) -> np.ndarray:
        try:
            if node.matrix is not None:
                m = np.asarray(node.matrix, dtype=np.float64)
                if m.shape != (16,):
                    self._fail(f"node {index}: matrix must have 16 numbers, got {m.size}")
                m = m.reshape(4, 4).T            # glTF matrices are column-major
                if not np.isfinite(m).all():
                    self._fail(f"node {index}: matrix contains NaN or infinity")
                return m
            t = np.asarray(node.translation if node.translation is not None else (0, 0, 0), dtype=np.float64)
            q = np.asarray(node.rotation if node.rotation is not None else (0, 0, 0, 1), dtype=np.float64)
            s = np.asarray(node.scale if node.scale is not None else (1, 1, 1), dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise SceneError(f"{self.where}: node {index}: transform is not numeric ({e})") from e
        if t.shape != (3,) or q.shape != (4,) or s.shape != (3,):
            self._fail(f"node {index}: translation/rotation/scale need 3/4/3 numbers")
        if not (np.isfinite(t).all() and np.isfinite(q).all() and np.isfinite(s).all()):
            self._fail(f"node {index}: transform contains NaN or infinity")
        norm = np.linalg.norm(q)
        if not norm > 0:
            self._fail(f"node {index}: rotation quaternion is zero")
        x, y, z, w = q / norm
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        m = np.eye(4)
        m[:3, :3] = r * s[None, :]
        m[:3, 3] = t
        return m

    # -- camera and lights
    def _camera(self, index: int, world: np.ndarray) -> CameraPose:
        cam = self._item("cameras", index, "a node's camera")
        if getattr(cam, "type", "perspective") not in ("perspective", None):
            self._fail(f"cameras[{index}] is {cam.type!r}: only perspective cameras are supported")
        axes = world[:3, :3]
        lengths = np.linalg.norm(axes, axis=0)
        if not (lengths > 1e-12).all():
            self._fail(f"cameras[{index}]: its node's transform is degenerate (zero scale)")
        # Strip scale; re-orthonormalise (a glTF camera's node may carry harmless rounding).
        u, _, vt = np.linalg.svd(axes / lengths)
        rotation = u @ vt
        if np.linalg.det(rotation) < 0:
            self._fail(f"cameras[{index}]: its node's transform mirrors the view")
        return CameraPose(world[:3, 3].copy(), rotation)

    def _light_definitions(self) -> list:
        ext = (getattr(self.gltf, "extensions", None) or {}).get("KHR_lights_punctual")
        if ext is None:
            return []
        lights = ext.get("lights") if isinstance(ext, dict) else None
        if not isinstance(lights, list):
            self._fail("extensions.KHR_lights_punctual.lights must be a list")
        return lights

    def _light(self, ext, definitions: list, world: np.ndarray, node_index: int) -> Light:
        index = ext.get("light") if isinstance(ext, dict) else None
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(definitions):
            self._fail(f"node {node_index}: KHR_lights_punctual.light {index!r} does not exist")
        d = definitions[index]
        if not isinstance(d, dict):
            self._fail(f"KHR_lights_punctual.lights[{index}] must be an object")
        kind = d.get("type")
        spot = d.get("spot") or {}
        direction = -world[:3, 2]
        norm = np.linalg.norm(direction)
        if kind in ("directional", "spot") and not norm > 0:
            self._fail(f"light {index}: its node's transform has no direction (zero scale)")
        try:
            return Light(
                kind=kind,
                colour=self._colour(d.get("color", (1.0, 1.0, 1.0)), 3, f"light {index} color"),
                intensity=self._non_negative(d.get("intensity", 1.0), f"light {index} intensity"),
                position=tuple(float(v) for v in world[:3, 3]),
                direction=tuple(float(v) for v in direction / (norm if norm > 0 else 1.0)),
                range_m=None if d.get("range") is None else self._positive(d["range"], f"light {index} range"),
                inner_cone_rad=self._non_negative(spot.get("innerConeAngle", 0.0), f"light {index} innerConeAngle"),
                outer_cone_rad=self._non_negative(spot.get("outerConeAngle", math.pi / 4), f"light {index} outerConeAngle"))
        except SceneError as e:
            raise SceneError(f"{self.where}: light {index}: {e}") from e

    # -- buffers and accessors
    def _buffer(self, index: int) -> bytes:
        if index in self._buffers:
            return self._buffers[index]
        buf = self._item("buffers", index, "a bufferView")
        length = buf.byteLength
        if isinstance(length, bool) or not isinstance(length, int) or length < 0:
            self._fail(f"buffers[{index}].byteLength must be a non-negative integer, got {length!r}")
        uri = buf.uri
        if uri is None:
            if index != 0 or self.glb_binary is None:
                self._fail(f"buffers[{index}] has no uri and there is no GLB binary chunk")
            data = self.glb_binary
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1], validate=False)
            except (IndexError, ValueError) as e:
                raise SceneError(f"{self.where}: buffers[{index}] has a broken data URI") from e
        else:
            data = self._external(uri, f"buffers[{index}]")
        if len(data) < length:
            self._fail(f"buffers[{index}] holds {len(data)} bytes, less than its byteLength {length} (broken buffer)")
        self._buffers[index] = data
        return data

    def _external(self, uri: str, what: str) -> bytes:
        try:
            return gltf_checks.read_referenced_file(self.path.parent, uri, what=what, max_bytes=MAX_FILE_BYTES)
        except SceneError as e:
            raise SceneError(f"{self.where}: {e}") from None

    def _buffer_view_bytes(self, index: int, what: str) -> tuple[bytes, int, int, int | None]:
        view = self._item("bufferViews", index, what)
        data = self._buffer(view.buffer if view.buffer is not None else -1)
        offset, length = view.byteOffset or 0, view.byteLength
        if isinstance(length, bool) or not isinstance(length, int) or length < 0 or not isinstance(offset, int) or offset < 0:
            self._fail(f"bufferViews[{index}]: bad byteOffset/byteLength {offset!r}/{length!r}")
        if offset + length > len(data):
            self._fail(f"bufferViews[{index}] ends at byte {offset + length}, past the end of its buffer ({len(data)} bytes)")
        return data, offset, length, view.byteStride

    def _accessor(self, index, what: str, *, max_count: int) -> np.ndarray:
        """The accessor's elements (decoded once: a mesh placed by many nodes reads them again)."""
        acc = self._item("accessors", index, what)
        if acc.count is not None and isinstance(acc.count, int) and acc.count > max_count:
            self._fail(f"accessors[{index}] ({what}): count {acc.count} is more than the limit {max_count}")
        if index not in self._accessors:
            self._accessors[index] = self._decode_accessor(index, acc, what, max_count=max_count)
        return self._accessors[index]

    def _decode_accessor(self, index, acc, what: str, *, max_count: int) -> np.ndarray:
        if acc.sparse is not None:
            self._fail(f"accessors[{index}] ({what}) is sparse: sparse accessors are not supported")
        dtype = _COMPONENT.get(acc.componentType)
        width = _COMPONENTS_PER_TYPE.get(acc.type)
        if dtype is None or width is None:
            self._fail(f"accessors[{index}] ({what}): unknown componentType/type {acc.componentType!r}/{acc.type!r}")
        count = acc.count
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            self._fail(f"accessors[{index}] ({what}): count must be a non-negative integer, got {count!r}")
        if count > max_count:
            self._fail(f"accessors[{index}] ({what}): count {count} is more than the limit {max_count}")
        if acc.bufferView is None:
            return np.zeros((count, width), dtype=dtype)
        data, view_offset, view_length, stride = self._buffer_view_bytes(acc.bufferView, f"accessors[{index}]")
        item = np.dtype(dtype).itemsize * width
        stride = stride or item
        if stride < item:
            self._fail(f"accessors[{index}] ({what}): byteStride {stride} is smaller than an element ({item} bytes)")
        offset = acc.byteOffset or 0
        needed = offset + (stride * (count - 1) + item if count else 0)
        if needed > view_length:
            self._fail(f"accessors[{index}] ({what}) needs {needed} bytes, its bufferView has {view_length} (broken buffer)")
        start = view_offset + offset
        if count == 0:
            return np.zeros((0, width), dtype=dtype)
        rows = np.ndarray((count, width), dtype=np.dtype(dtype).newbyteorder("<"),
                          buffer=data, offset=start, strides=(stride, np.dtype(dtype).itemsize))
        out = np.array(rows, dtype=dtype)
        if acc.normalized and dtype != np.float32:
            info = np.iinfo(dtype)
            out = np.maximum(out.astype(np.float32) / info.max, -1.0)
        return out

    # -- meshes
    def _mesh_parts(self, mesh_index, world: np.ndarray, counts: dict) -> list[MeshPart]:
        mesh = self._item("meshes", mesh_index, "a node's mesh")
        normal_matrix = np.linalg.inv(world[:3, :3]).T if abs(np.linalg.det(world[:3, :3])) > 1e-300 else None
        parts = []
        for k, prim in enumerate(mesh.primitives or []):
            where = f"meshes[{mesh_index}].primitives[{k}]"
            mode = _MODE_TRIANGLES if prim.mode is None else prim.mode
            if mode not in (_MODE_TRIANGLES, _MODE_STRIP, _MODE_FAN):
                self._fail(f"{where}: primitive mode {mode!r} is not supported (only triangles, strips and fans)")
            attrs = prim.attributes
            if getattr(attrs, "POSITION", None) is None:
                self._fail(f"{where}: no POSITION attribute")
            positions = self._accessor(attrs.POSITION, f"{where} POSITION", max_count=MAX_VERTICES - counts["vertices"])
            if positions.shape[1] != 3 or positions.dtype != np.float32:
                self._fail(f"{where}: POSITION must be float VEC3")
            n_vertices = len(positions)
            counts["vertices"] += n_vertices
            if prim.indices is not None:
                raw = self._accessor(prim.indices, f"{where} indices", max_count=3 * MAX_TRIANGLES)
                if raw.shape[1] != 1 or raw.dtype not in (np.uint8, np.uint16, np.uint32):
                    self._fail(f"{where}: indices must be unsigned integer SCALARs")
                indices = raw[:, 0].astype(np.int64)
            else:
                indices = np.arange(n_vertices, dtype=np.int64)
            if indices.size and (indices.max() >= n_vertices):
                self._fail(f"{where}: index {int(indices.max())} out of range for {n_vertices} vertices")
            triangles = _triangles(indices, mode)
            counts["triangles"] += len(triangles)
            if counts["triangles"] > MAX_TRIANGLES:
                self._fail(f"more than {MAX_TRIANGLES} triangles in the scene")
            if not np.isfinite(positions).all():
                self._fail(f"{where}: POSITION contains NaN or infinity")
            p_world = positions.astype(np.float64) @ world[:3, :3].T + world[:3, 3]
            if not (np.isfinite(p_world).all() and np.abs(p_world).max(initial=0) < MAX_COORDINATE_M):
                self._fail(f"{where}: vertex positions are beyond ±{MAX_COORDINATE_M:g} m after the node transforms")
            normals = None
            if getattr(attrs, "NORMAL", None) is not None and normal_matrix is not None:
                n = self._accessor(attrs.NORMAL, f"{where} NORMAL", max_count=n_vertices)
                if n.shape != (n_vertices, 3):
                    self._fail(f"{where}: NORMAL must be VEC3 with one per vertex")
                if not np.isfinite(n).all():
                    self._fail(f"{where}: NORMAL contains NaN or infinity")
                n = n.astype(np.float64) @ normal_matrix.T
                length = np.linalg.norm(n, axis=1, keepdims=True)
                normals = np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)
            uv_sets = []
            for attribute in ("TEXCOORD_0", "TEXCOORD_1"):
                uv_sets.append(None)
                if getattr(attrs, attribute, None) is not None:
                    uv = self._accessor(getattr(attrs, attribute), f"{where} {attribute}", max_count=n_vertices)
                    if uv.shape != (n_vertices, 2):
                        self._fail(f"{where}: {attribute} must be VEC2 with one per vertex")
                    if not np.isfinite(uv).all():
                        self._fail(f"{where}: {attribute} contains NaN or infinity")
                    uv_sets[-1] = uv.astype(np.float32)
            uvs, uvs1 = uv_sets
            material = self._material(prim.material) if prim.material is not None else Material()
            if len(triangles) == 0:
                continue
            name = f"{mesh.name or 'mesh'}[{k}]"
            if normals is None:
                part = flat_part(p_world, triangles, material=material, uvs=uvs, name=name)
                if uvs1 is not None:
                    part = MeshPart(part.positions, part.normals, part.indices, material, part.uvs, name,
                                    uvs1=uvs1[triangles.reshape(-1)].reshape(-1, 2))
            else:
                part = MeshPart(p_world.astype(np.float32), normals.astype(np.float32),
                                triangles.astype(np.uint32), material, uvs, name, uvs1=uvs1)
            if material.normal_texture is not None:
                part = self._with_tangents(part, attrs, world, where, n_vertices, normals is None, triangles)
            parts.append(part)
        return parts

    def _with_tangents(self, part: MeshPart, attrs, world, where: str, n_vertices: int, flat: bool,
                       triangles) -> MeshPart:
        """The part with world-space tangents: the file's TANGENT, else made from the normal
        texture's UV set."""
        tangents = None
        if getattr(attrs, "TANGENT", None) is not None:
            t = self._accessor(attrs.TANGENT, f"{where} TANGENT", max_count=n_vertices)
            if t.shape != (n_vertices, 4) or not np.isfinite(t).all():
                self._fail(f"{where}: TANGENT must be finite VEC4 with one per vertex")
            xyz = t[:, :3].astype(np.float64) @ world[:3, :3].T
            xyz /= np.maximum(np.linalg.norm(xyz, axis=1, keepdims=True), 1e-12)
            handedness = np.where(t[:, 3] < 0, -1.0, 1.0) * (1.0 if np.linalg.det(world[:3, :3]) >= 0 else -1.0)
            tangents = np.column_stack([xyz, handedness]).astype(np.float32)
            if flat:
                tangents = tangents[triangles.reshape(-1)]
        else:
            uv = part.uvs1 if part.material.normal_texture.tex_coord == 1 else part.uvs
            if uv is None:       # no UVs to orient a normal texture by: it is ignored (as the texture
                return part      # reads its one texel 0, like every texture of a primitive without UVs)
            tangents = vertex_tangents(part.positions, part.normals, uv, part.indices)
        return MeshPart(part.positions, part.normals, part.indices, part.material, part.uvs, part.name,
                        uvs1=part.uvs1, tangents=tangents)

    # -- materials and textures
    def _material(self, index) -> Material:
        """The material (built once, so that the renderer can batch every part that shares it)."""
        if index not in self._materials:
            self._materials[index] = self._build_material(index)
        return self._materials[index]

    def _build_material(self, index) -> Material:
        m = self._item("materials", index, "a primitive's material")
        pbr = m.pbrMetallicRoughness
        ext = m.extensions or {}
        strength = 1.0
        if "KHR_materials_emissive_strength" in ext:
            strength = self._non_negative((ext["KHR_materials_emissive_strength"] or {}).get("emissiveStrength", 1.0),
                                          f"materials[{index}] emissiveStrength")
        base = self._colour(pbr.baseColorFactor if pbr and pbr.baseColorFactor is not None else (1, 1, 1, 1),
                            4, f"materials[{index}] baseColorFactor")
        emissive = self._colour(m.emissiveFactor if m.emissiveFactor is not None else (0, 0, 0),
                                3, f"materials[{index}] emissiveFactor")
        mode = m.alphaMode or "OPAQUE"
        if mode not in ("OPAQUE", "MASK", "BLEND"):
            self._fail(f"materials[{index}]: alphaMode {mode!r} is not OPAQUE, MASK or BLEND")
        if mode == "BLEND":
            self._fail(f"material {m.name or index!r} uses alphaMode BLEND (semi-transparent), which the layer "
                       f"shots cannot show (one surface per pixel): export it as OPAQUE or alpha clip (MASK)")
        cutoff = None if mode == "OPAQUE" else self._non_negative(
            m.alphaCutoff if m.alphaCutoff is not None else 0.5, f"materials[{index}] alphaCutoff")
        metallic = self._non_negative(pbr.metallicFactor if pbr and pbr.metallicFactor is not None else 1.0,
                                      f"materials[{index}] metallicFactor")
        roughness = self._non_negative(pbr.roughnessFactor if pbr and pbr.roughnessFactor is not None else 1.0,
                                       f"materials[{index}] roughnessFactor")
        normal_info, occlusion_info = m.normalTexture, m.occlusionTexture
        return Material(
            name=m.name or f"material {index}",
            base_colour=base,
            base_texture=self._texture(pbr.baseColorTexture, f"materials[{index}] baseColorTexture") if pbr else None,
            emissive=tuple(v * strength for v in emissive),
            emissive_texture=self._texture(m.emissiveTexture, f"materials[{index}] emissiveTexture"),
            metallic=min(metallic, 1.0), roughness=min(roughness, 1.0),
            unlit="KHR_materials_unlit" in ext, alpha_cutoff=cutoff,
            metallic_roughness_texture=(self._texture(pbr.metallicRoughnessTexture,
                                                      f"materials[{index}] metallicRoughnessTexture") if pbr else None),
            normal_texture=self._texture(normal_info, f"materials[{index}] normalTexture"),
            normal_scale=self._finite(getattr(normal_info, "scale", None), 1.0, f"materials[{index}] normalTexture.scale"),
            occlusion_texture=self._texture(occlusion_info, f"materials[{index}] occlusionTexture"),
            occlusion_strength=min(1.0, self._non_negative(
                1.0 if getattr(occlusion_info, "strength", None) is None else occlusion_info.strength,
                f"materials[{index}] occlusionTexture.strength")))

    def _finite(self, value, default: float, what: str) -> float:
        if value is None:
            return default
        try:
            v = float(value)
        except (TypeError, ValueError):
            self._fail(f"{what} must be a number, got {value!r}")
        if not math.isfinite(v):
            self._fail(f"{what} must be finite, got {value!r}")
        return v

    def _uv_transform(self, info, what: str) -> tuple[int, tuple[float, ...]]:
        """The UV set and ``KHR_texture_transform`` matrix of a texture reference."""
        from app.render.shading import uv_transform_matrix

        tex_coord = info.texCoord or 0
        ext = (getattr(info, "extensions", None) or {}).get("KHR_texture_transform")
        if ext is None:
            return tex_coord, Texture.__dataclass_fields__["uv_transform"].default
        if not isinstance(ext, dict):
            self._fail(f"{what}: KHR_texture_transform must be an object")
        try:
            offset = tuple(float(v) for v in ext.get("offset", (0.0, 0.0)))
            scale = tuple(float(v) for v in ext.get("scale", (1.0, 1.0)))
            rotation = float(ext.get("rotation", 0.0))
        except (TypeError, ValueError):
            self._fail(f"{what}: KHR_texture_transform offset/rotation/scale must be numbers, got {ext!r}")
        if len(offset) != 2 or len(scale) != 2 or not all(math.isfinite(v) for v in (*offset, *scale, rotation)):
            self._fail(f"{what}: KHR_texture_transform needs a finite 2-vector offset and scale, got {ext!r}")
        if ext.get("texCoord") is not None:
            tex_coord = ext["texCoord"]
        matrix = uv_transform_matrix(offset, rotation, scale)
        return tex_coord, tuple(float(v) for v in matrix.ravel())

    def _texture(self, info, what: str) -> Texture | None:
        if info is None:
            return None
        tex_coord, uv_transform = self._uv_transform(info, what)
        if tex_coord not in (0, 1):
            self._fail(f"{what} uses TEXCOORD_{tex_coord!r}: only TEXCOORD_0 and TEXCOORD_1 are supported")
        tex = self._item("textures", info.index, what)
        if tex.source is None:
            self._fail(f"{what}: textures[{info.index}] has no image source")
        wrap_s = wrap_t = "repeat"
        nearest = False
        if tex.sampler is not None:
            s = self._item("samplers", tex.sampler, what)
            wrap_s = _WRAP.get(s.wrapS if s.wrapS is not None else 10497)
            wrap_t = _WRAP.get(s.wrapT if s.wrapT is not None else 10497)
            if wrap_s is None or wrap_t is None:
                self._fail(f"{what}: sampler wrap mode {s.wrapS!r}/{s.wrapT!r} is not a glTF wrap mode")
            nearest = s.magFilter == 9728
        key = (tex.source, wrap_s, wrap_t, nearest, tex_coord, uv_transform)
        if key not in self._textures:
            if tex.source not in self._images:       # one decoded array per image, however it is read
                self._images[tex.source] = self._image(tex.source, what)
            self._textures[key] = Texture(self._images[tex.source], wrap_s, wrap_t, nearest, tex_coord, uv_transform)
        return self._textures[key]

    def _encoded(self, index: int, what: str) -> bytes:
        """An image's encoded bytes (PNG/JPEG), read once."""
        if index in self._encoded_images:
            return self._encoded_images[index]
        img = self._item("images", index, what)
        if img.bufferView is not None:
            data, offset, length, _ = self._buffer_view_bytes(img.bufferView, f"images[{index}]")
            encoded = data[offset:offset + length]
        elif img.uri and img.uri.startswith("data:"):
            try:
                encoded = base64.b64decode(img.uri.split(",", 1)[1])
            except (IndexError, ValueError) as e:
                raise SceneError(f"{self.where}: images[{index}] has a broken data URI") from e
        elif img.uri:
            encoded = self._external(img.uri, f"images[{index}]")
        else:
            self._fail(f"images[{index}] has neither a bufferView nor a uri")
        self._encoded_images[index] = encoded
        return encoded

    def _open_image(self, index: int, what: str):
        """A Pillow image of ``images[index]`` with only its header read, its size checked."""
        from PIL import Image

        im = Image.open(io.BytesIO(self._encoded(index, what)))
        if im.format not in ("PNG", "JPEG"):
            im.close()
            self._fail(f"images[{index}] is {im.format}, not PNG or JPEG")
        w, h = im.size
        if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
            im.close()
            self._fail(f"images[{index}] is {w}x{h} px, larger than the limit "
                       f"({MAX_IMAGE_SIDE} a side, {MAX_IMAGE_PIXELS} px in all)")
        return im

    def _image_size(self, index: int) -> tuple[int, int]:
        """Width and height from the image's header (nothing decoded): the texture budget."""
        try:
            with self._open_image(index, f"images[{index}]") as im:
                return im.size
        except SceneError:
            raise
        except Exception as e:  # Pillow raises several kinds on a corrupt header
            raise SceneError(f"{self.where}: images[{index}] cannot be decoded ({type(e).__name__}: {e})") from e

    def _image(self, index: int, what: str) -> np.ndarray:
        try:
            with self._open_image(index, what) as im:
                rgba = np.array(im.convert("RGBA"), dtype=np.uint8)
        except SceneError:
            raise
        except Exception as e:  # Pillow raises several kinds on a corrupt image
            raise SceneError(f"{self.where}: images[{index}] cannot be decoded ({type(e).__name__}: {e})") from e
        return np.ascontiguousarray(rgba)


def _own_name(name) -> str:
    """A glTF scene's name unless it is an exporter's default (Blender calls every scene "Scene")."""
    text = str(name or "").strip()
    return "" if text.lower() in ("scene", "root", "") else text


def _title(stem: str) -> str:
    return " ".join(stem.replace("_", " ").replace("-", " ").split()).capitalize() or stem


def _split_glb(data: bytes, where: str) -> tuple[str, bytes | None]:
    """The JSON text and the BIN chunk of a GLB container, with every length checked."""
    if len(data) < 20:
        raise SceneError(f"{where}: GLB file too short ({len(data)} bytes) (broken header)")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise SceneError(f"{where}: GLB version {version} is not supported (need 2)")
    if length > len(data):
        raise SceneError(f"{where}: GLB header says {length} bytes, the file has {len(data)} (truncated)")
    offset, json_text, binary = 12, None, None
    while offset + 8 <= length:
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        offset += 8
        if offset + chunk_length > length:
            raise SceneError(f"{where}: GLB chunk of {chunk_length} bytes runs past the end of the file (broken buffer)")
        chunk = data[offset:offset + chunk_length]
        if chunk_type == 0x4E4F534A and json_text is None:
            try:
                json_text = chunk.decode("utf-8")
            except UnicodeDecodeError as e:
                raise SceneError(f"{where}: GLB JSON chunk is not UTF-8") from e
        elif chunk_type == 0x004E4942 and binary is None:
            binary = bytes(chunk)
        offset += (chunk_length + 3) & ~3
    if json_text is None:
        raise SceneError(f"{where}: GLB file has no JSON chunk")
    return json_text, binary


def _triangles(indices: np.ndarray, mode: int) -> np.ndarray:
    if mode == _MODE_TRIANGLES:
        n = len(indices) // 3
        return indices[:3 * n].reshape(n, 3)
    if len(indices) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    k = np.arange(len(indices) - 2)
    if mode == _MODE_STRIP:
        # Odd triangles of a strip swap two vertices to keep a consistent winding.
        a = indices[k]
        b = np.where(k % 2 == 0, indices[k + 1], indices[k + 2])
        c = np.where(k % 2 == 0, indices[k + 2], indices[k + 1])
        return np.stack([a, b, c], axis=1)
    return np.stack([np.full_like(k, indices[0]), indices[k + 1], indices[k + 2]], axis=1)
