"""The glTF loader: transforms, materials, textures, lights, camera and extras from files written
here (with the scene generator's writer), malformed files each refused with a SceneError naming
the problem, and the bundled scenes with their layer plans (the paper's 7/5/5 and 6 layers)."""

from __future__ import annotations

import io
import json
import math
import struct

import numpy as np
import pytest
from PIL import Image

from app.errors import SceneError
from app.optics import OutputFormat, Rig, VirtualLens, plan_layers
from app.render.layers import scene_depth_range_m
from app.render.scene import load_scene, resolve_scene
from scripts.make_scenes import SCENES, GltfBuilder, box, quad, quaternion_about


def small_scene(**extras) -> GltfBuilder:
    b = GltfBuilder()
    b.camera(translation=(0.0, 0.5, 2.0), rotation=quaternion_about((0, 1, 0), 0.0))
    m = b.material(base=(0.2, 0.4, 0.6, 1.0), roughness=0.5)
    b.node(mesh=b.mesh(*box(1.0, 1.0, 1.0), m, name="cube"), translation=(0.0, 0.0, -3.0), name="cube")
    b.set_extras(**({"background_linear": [0.1, 0.2, 0.3], "focus_m": 3.0, "display_name": "Small"} | extras))
    return b


def write(tmp_path, builder_or_bytes, name="scene.glb"):
    path = tmp_path / name
    data = builder_or_bytes if isinstance(builder_or_bytes, bytes) else builder_or_bytes.glb()
    path.write_bytes(data)
    return path


def glb_json(data: bytes) -> dict:
    length = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20:20 + length])


def with_json(data: bytes, doc: dict) -> bytes:
    """The GLB ``data`` with its JSON chunk replaced by ``doc`` (binary chunk kept)."""
    old = struct.unpack_from("<I", data, 12)[0]
    rest = data[20 + old:]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def test_transforms_hierarchy_trs_and_matrix(tmp_path):
    b = GltfBuilder()
    b.camera(translation=(0, 0, 0))
    m = b.material()
    mesh = b.mesh(*quad(2.0, 2.0), m, name="quad")
    # child: scale 2, rotate 90° about +y, under a parent translated by (1, 0, -5); a matrix node.
    child = b.node(mesh=mesh, rotation=quaternion_about((0, 1, 0), math.pi / 2), scale=(2, 2, 2), root=False)
    b.node(children=[child], translation=(1.0, 0.0, -5.0))
    matrix = np.eye(4)
    matrix[:3, 3] = (0.0, 3.0, -7.0)
    b.node(mesh=mesh, matrix=matrix.T.reshape(-1))          # glTF matrices are column-major
    scene = load_scene(write(tmp_path, b))
    first, second = scene.parts
    # quad corner (-1, 1, 0) -> scaled (-2, 2, 0) -> rotated about y by 90°: (0, 2, 2) -> + (1, 0, -5)
    np.testing.assert_allclose(first.positions[0], (1.0, 2.0, -3.0), atol=1e-6)
    np.testing.assert_allclose(first.normals[0], (1.0, 0.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(second.positions[0], (-1.0, 4.0, -7.0), atol=1e-6)


def test_materials_textures_lights_camera_and_extras(tmp_path):
    b = GltfBuilder()
    b.camera(translation=(0.0, 1.0, 4.0), rotation=quaternion_about((0, 1, 0), 0.5))
    pixels = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3) * 3
    tex = b.image_png(pixels)
    lit = b.material(base=(0.5, 0.25, 1.0, 1.0), texture=tex, metallic=0.2, roughness=0.7, emissive=(0.1, 0.0, 0.0))
    flat = b.material(base=(0.9, 0.8, 0.7, 1.0), unlit=True)
    glow = b.material(base=(0, 0, 0, 1), emissive=(1.0, 0.5, 0.25), emissive_texture=tex)
    for k, material in enumerate((lit, flat, glow)):
        b.node(mesh=b.mesh(*quad(1, 1), material), translation=(k, 0, -2))
    b.doc["materials"][glow]["extensions"] = {"KHR_materials_emissive_strength": {"emissiveStrength": 4.0}}
    sun = b.light("directional", colour=(1.0, 0.9, 0.8), intensity=3.0)
    b.node(light=sun, rotation=quaternion_about((1, 0, 0), -math.pi / 2))       # pointing straight down
    lamp = b.light("point", intensity=7.0, range_m=12.0)
    b.node(light=lamp, translation=(1.0, 2.0, 3.0))
    spot = b.light("spot", intensity=5.0, inner=0.1, outer=0.4)
    b.node(light=spot, translation=(0.0, 3.0, 0.0))
    b.set_extras(background_linear=[0.1, 0.2, 0.3], focus_m=2.5, display_name="Test scene",
                 ambient_linear=[0.01, 0.02, 0.03], exposure=0.5)
    scene = load_scene(write(tmp_path, b))

    m_lit, m_flat, m_glow = (p.material for p in scene.parts)
    assert m_lit.base_colour == (0.5, 0.25, 1.0, 1.0) and not m_lit.unlit
    assert (m_lit.metallic, m_lit.roughness, m_lit.emissive) == (0.2, 0.7, (0.1, 0.0, 0.0))
    np.testing.assert_array_equal(m_lit.base_texture.rgba8[:, :, :3], pixels)      # PNG decoded, top row first
    assert m_lit.base_texture.rgba8[:, :, 3].min() == 255
    assert m_flat.unlit and m_flat.base_texture is None
    assert m_glow.emissive == (4.0, 2.0, 1.0) and m_glow.emissive_texture is not None

    kinds = [light.kind for light in scene.lights]
    assert kinds == ["directional", "point", "spot"]
    sun, lamp, spot = scene.lights
    np.testing.assert_allclose(sun.direction, (0, -1, 0), atol=1e-9)
    assert sun.intensity == 3.0 and sun.colour == (1.0, 0.9, 0.8)
    assert lamp.position == pytest.approx((1.0, 2.0, 3.0)) and lamp.range_m == 12.0
    assert (spot.inner_cone_rad, spot.outer_cone_rad) == (0.1, 0.4)

    np.testing.assert_allclose(scene.camera.position, (0.0, 1.0, 4.0))
    forward = -scene.camera.world_from_camera[:, 2]
    np.testing.assert_allclose(forward, (-math.sin(0.5), 0.0, -math.cos(0.5)), atol=1e-9)
    assert scene.background_linear == (0.1, 0.2, 0.3) and scene.ambient == (0.01, 0.02, 0.03)
    assert (scene.focus_m, scene.display_name, scene.exposure) == (2.5, "Test scene", 0.5)


def test_missing_normals_get_flat_ones_and_strips_are_triangulated(tmp_path):
    b = small_scene()
    prim = b.doc["meshes"][0]["primitives"][0]
    del prim["attributes"]["NORMAL"]
    scene = load_scene(write(tmp_path, b))
    part = scene.parts[0]
    assert part.triangle_count == 12
    np.testing.assert_allclose(np.linalg.norm(part.normals, axis=1), 1.0, atol=1e-6)
    strip = small_scene()
    strip.doc["meshes"][0]["primitives"][0]["mode"] = 5         # 36 indices as a strip: 34 triangles
    assert load_scene(write(tmp_path, strip, "strip.glb")).parts[0].triangle_count == 34


def _broken(kind: str):
    """A valid small scene, broken in one way; returns the GLB bytes."""
    b = small_scene()
    if kind == "no camera":
        b.doc["nodes"] = [n for n in b.doc["nodes"] if "camera" not in n]
        b.doc["scenes"][0]["nodes"] = list(range(len(b.doc["nodes"])))
        del b.doc["cameras"]
    if kind == "no geometry":
        b.doc["scenes"][0]["nodes"] = [0]
    if kind == "unsupported extension":
        b.doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    if kind == "gigantic count":
        b.doc["accessors"][0]["count"] = 10 ** 9
    if kind == "count beyond buffer":
        b.doc["accessors"][0]["count"] = 25
    if kind == "index out of range":
        b.blob[:] = b.blob  # keep
        index_accessor = b.doc["meshes"][0]["primitives"][0]["indices"]
        view = b.doc["bufferViews"][b.doc["accessors"][index_accessor]["bufferView"]]
        struct.pack_into("<I", b.blob, view["byteOffset"], 999)
    if kind == "nan":
        view = b.doc["bufferViews"][b.doc["accessors"][0]["bufferView"]]
        struct.pack_into("<f", b.blob, view["byteOffset"] + 4, float("nan"))
    if kind == "bad reference":
        b.doc["meshes"][0]["primitives"][0]["material"] = 7
    if kind == "cycle":
        b.doc["nodes"][1]["children"] = [1]
    if kind == "short matrix":
        b.doc["nodes"][1]["matrix"] = [1.0] * 15
    if kind == "orthographic":
        b.doc["cameras"][0] = {"type": "orthographic", "orthographic": {"xmag": 1, "ymag": 1, "znear": 0.1, "zfar": 9}}
    data = b.glb()
    if kind == "broken buffer":
        doc = glb_json(data)
        doc["buffers"][0]["byteLength"] += 4096
        data = with_json(data, doc)
    if kind == "truncated":
        data = data[: len(data) // 2]
    return data


@pytest.mark.parametrize("kind, message", [
    ("no geometry", "no geometry"),
    ("unsupported extension", "KHR_draco_mesh_compression"),
    ("gigantic count", "more than 3000000 vertices"),          # counted before anything is read
    ("count beyond buffer", "broken buffer"),
    ("index out of range", "index 999 out of range"),
    ("nan", "NaN"),
    ("bad reference", "materials[7]"),
    ("cycle", "appears twice"),
    ("short matrix", "nodes[1].matrix must be a list of 16"),
    ("orthographic", "only perspective"),
    ("broken buffer", "broken buffer"),
    ("truncated", "truncated"),
])
def test_malformed_files_raise_scene_error_naming_the_problem(tmp_path, kind, message):
    path = write(tmp_path, _broken(kind))
    with pytest.raises(SceneError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_scene(path)


def test_garbage_empty_and_bad_image_files(tmp_path):
    with pytest.raises(SceneError, match="not a valid glTF"):
        load_scene(write(tmp_path, b"{ this is not json", "garbage.gltf"))
    with pytest.raises(SceneError, match="empty"):
        load_scene(write(tmp_path, b"", "empty.glb"))
    b = small_scene()
    tex = b.image_png(np.zeros((4, 4, 3), np.uint8))
    b.doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": tex}
    view = b.doc["bufferViews"][b.doc["images"][0]["bufferView"]]
    b.blob[view["byteOffset"] + 20: view["byteOffset"] + view["byteLength"]] = bytes(view["byteLength"] - 20)
    with pytest.raises(SceneError, match=r"images\[0\] cannot be decoded"):
        load_scene(write(tmp_path, b, "badimage.glb"))
    big = small_scene()
    buf = io.BytesIO()
    Image.new("L", (9000, 8), 0).save(buf, format="PNG")
    big.doc["images"] = []
    big.doc.setdefault("samplers", [])
    tex = big.image_png(np.zeros((2, 2, 3), np.uint8))
    view = big.doc["bufferViews"][big.doc["images"][0]["bufferView"]]
    data = buf.getvalue()
    big.blob[view["byteOffset"]:view["byteOffset"] + view["byteLength"]] = data
    view["byteLength"] = len(data)
    for v in big.doc["bufferViews"]:
        if v["byteOffset"] > view["byteOffset"]:
            v["byteOffset"] += len(data) - view["byteLength"]
    big.doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": tex}
    with pytest.raises(SceneError, match="larger than the limit"):
        load_scene(write(tmp_path, big, "bigimage.glb"))


def test_external_buffer_outside_the_scene_folder_is_refused(tmp_path):
    doc = glb_json(small_scene().glb())
    doc["buffers"][0]["uri"] = "../../etc/passwd"
    (tmp_path / "s.gltf").write_text(json.dumps(doc))
    with pytest.raises(SceneError, match="outside the scene's folder"):
        load_scene(tmp_path / "s.gltf")


def test_resolve_scene_names_bundled_scenes(tmp_path):
    (tmp_path / "alpha.glb").write_bytes(small_scene().glb())
    assert resolve_scene("alpha", directory=tmp_path) == tmp_path / "alpha.glb"
    with pytest.raises(SceneError, match="bundled scenes: alpha"):
        resolve_scene("no-such-scene", directory=tmp_path)


@pytest.fixture(scope="module")
def bundled(tmp_path_factory):
    """The bundled scenes, generated afresh (the generator is deterministic)."""
    out = tmp_path_factory.mktemp("scenes")
    paths = {}
    for name, make in SCENES.items():
        paths[name] = out / f"{name}.glb"
        paths[name].write_bytes(make().glb())
    return paths


def test_generator_is_deterministic():
    for make in SCENES.values():
        assert make().glb() == make().glb()


@pytest.mark.parametrize("name, expected", [
    ("room-spheres", {(50, 1.8): 7, (50, 2.8): 5, (35, 1.4): 5}),   # the paper's Fig. 6 counts
    ("holiday", {(50, 1.8): 6}),                                  # Fig. 7
])
def test_bundled_scene_plans_reproduce_the_paper(gl_context, bundled, name, expected):
    scene = load_scene(bundled[name])
    assert scene.display_name and scene.focus_m
    output = OutputFormat(1203, 800, sigma_px=5.0)
    for (focal, f_number), count in expected.items():
        lens = VirtualLens(focal, f_number, scene.focus_m, 23.7)
        near, far = scene_depth_range_m(scene, lens, output, ctx=gl_context)
        assert far == math.inf
        plan = plan_layers(lens, output, Rig(), near_m=near, far_m=far)
        assert len(plan.layers) == count, (focal, f_number, near, [layer.index for layer in plan.layers])


def test_bundled_scenes_load_with_modest_triangle_counts(bundled):
    for name, path in bundled.items():
        scene = load_scene(path)
        assert 0 < scene.triangle_count < 20000, name
        assert scene.focus_m is not None and scene.display_name, name
    fence = load_scene(bundled["fence"])
    assert any(p.material.base_texture is not None and p.material.unlit for p in fence.parts)   # textured backdrop


def test_the_scenes_worth_a_photo_use_pbr_textures_and_deep_focus_ranges(gl_context, bundled):
    """Still life, night street and bust: glTF PBR textures (normal, metallic-roughness, emissive
    strength, alpha-masked leaves) and a depth range on both sides of the focus (the lens matters)."""
    materials = {name: [p.material for p in load_scene(bundled[name]).parts] for name in ("still-life", "night-street", "bust")}
    assert any(m.normal_texture is not None and m.metallic_roughness_texture is not None for m in materials["still-life"])
    assert any(m.metallic == 1.0 and m.metallic_roughness_texture is not None for m in materials["still-life"])
    assert any(m.emissive_texture is not None and max(m.emissive) > 1.0 for m in materials["night-street"])
    assert any(m.alpha_cutoff is not None and m.base_texture is not None for m in materials["bust"])
    output = OutputFormat(300, 200)
    for name in materials:
        scene = load_scene(bundled[name])
        lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)
        near, far = scene_depth_range_m(scene, lens, output, ctx=gl_context)
        assert near < 0.8 * scene.focus_m and far > 2.5 * scene.focus_m, (name, near, scene.focus_m, far)


def test_night_streets_lamps_shine_from_inside_their_unlit_bulbs(bundled):
    """Each street lamp's point light sits inside its glowing bulb, and the bulb is unlit. The
    renderer casts no shadows: a light just under the bulb (inside the post, where it was) lit the
    surfaces around it from centimetres, small slivers at hundreds of times white that the
    reference's aperture views caught here and there (128 against 256 samples: 39.4 dB, against
    46.5 dB now)."""
    scene = load_scene(bundled["night-street"])
    bulbs = [p for p in scene.parts if p.material.name == "lamp"]
    lamps = [light for light in scene.lights if light.kind == "point"]
    assert len(bulbs) == len(lamps) == 12
    for light in lamps:
        position = np.asarray(light.position)
        # A bulb is a sphere: the light is inside it within its radius of its centre.
        inside = [b for b in bulbs if np.linalg.norm(position - (b.positions.min(0) + b.positions.max(0)) / 2)
                  < np.ptp(b.positions[:, 0]) / 2]
        assert len(inside) == 1, light.position
        assert inside[0].material.unlit and max(inside[0].material.emissive) > 1.0


def test_blender_style_export_carries_every_material_feature(tmp_path):
    from tests.render.blender_style import blender_style_glb

    scene = load_scene(write(tmp_path, blender_style_glb(), "export.glb"))
    ball = next(p for p in scene.parts if p.name.startswith("mesh") and p.material.name == "Everything")
    m = ball.material
    assert m.base_texture is not None and m.metallic_roughness_texture is not None
    assert m.normal_texture is not None and m.normal_scale == pytest.approx(0.8)
    assert m.occlusion_texture.tex_coord == 1 and m.occlusion_strength == pytest.approx(0.9)
    assert m.emissive == pytest.approx((2.0, 1.2, 0.4))                      # × emissiveStrength
    matrix = np.asarray(m.base_texture.uv_transform).reshape(3, 3)
    c, s_ = math.cos(0.3), math.sin(0.3)
    np.testing.assert_allclose(matrix, [[2 * c, 2 * s_, 0.25], [-2 * s_, 2 * c, 0.0], [0, 0, 1]], atol=1e-12)
    # Made tangents: unit, perpendicular to the normals, following +u of the UV map.
    t = ball.tangents
    assert t is not None and t.shape == (len(ball.positions), 4)
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-5)
    assert np.abs(np.sum(t[:, :3] * ball.normals, axis=1)).max() < 1e-4
    assert ball.uvs1 is not None
    leaf = next(p for p in scene.parts if p.material.name == "Leaf")
    assert leaf.material.alpha_cutoff == 0.5
    kinds = sorted(light.kind for light in scene.lights)
    assert kinds == ["directional", "point"] and scene.camera_from_file
    assert scene.ambient == pytest.approx((0.25, 0.25, 0.25))               # no extras: the default studio level


def test_blend_is_refused_naming_the_material(tmp_path):
    from tests.render.blender_style import blender_style_glb

    with pytest.raises(SceneError, match="'Leaf' uses alphaMode BLEND"):
        load_scene(write(tmp_path, blender_style_glb(blend=True), "blend.glb"))


def test_a_scene_without_camera_is_framed_from_the_front(tmp_path, gl_context):
    from app.render.layers import LayerRenderer
    from tests.render.blender_style import blender_style_glb

    scene = load_scene(write(tmp_path, blender_style_glb(camera=False), "no-camera.glb"))
    assert not scene.camera_from_file
    lo, hi = scene.bounds_m()
    centre = (lo + hi) / 2
    pose = scene.camera
    forward = -pose.world_from_camera[:, 2]
    np.testing.assert_allclose(forward @ (centre - pose.position) / np.linalg.norm(centre - pose.position), 1.0)
    assert pose.position[2] > hi[2] and pose.position[1] > centre[1]          # in front, a little above
    # Every corner of the bounds projects inside a 50 mm / 23.7 mm 3:2 frame (camera coordinates).
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    cam = (corners - pose.position) @ pose.world_from_camera
    tan_x = 23.7 / 2 / 50.0
    assert (cam[:, 2] < 0).all()
    assert (np.abs(cam[:, 0] / -cam[:, 2]) < tan_x).all() and (np.abs(cam[:, 1] / -cam[:, 2]) < tan_x / 1.5).all()
    lens, output = VirtualLens(50.0, 1.8, 3.0, 23.7), OutputFormat(150, 100)
    with LayerRenderer(gl_context, scene, output, lens, msaa=0) as r:
        depth = r.render_depth()
    assert np.isfinite(depth[50, 75])                                        # the subject is in the middle
