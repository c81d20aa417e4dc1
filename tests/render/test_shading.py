"""glTF metallic-roughness shading on the GPU against analytic cases and the numpy twin.

Independent truths: the normal of a sphere at each pixel from a ray-sphere intersection in
float64 (not the mesh); Lambert's law; the BRDF's albedo by brute-force quadrature over the
hemisphere (not the split-sum table it is checked against); the procedural environment evaluated
in the exact mirror direction (not the prefiltered texture the shader samples).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.errors import InvalidParameterError
from app.optics import OutputFormat, Rig, VirtualLens, plan_layers
from app.render import shading
from app.render.layers import LayerRenderer, pixel_focal_length_px
from app.render.scene import Light, Material, MeshPart, Scene, Texture, quad_part, vertex_tangents
from scripts.make_scenes import uv_sphere

LENS = VirtualLens(50.0, 1.8, 3.0, 23.7)
OUTPUT = OutputFormat(160, 120, sigma_px=1.0)
CENTRE, RADIUS = np.array([0.0, 0.0, -3.0]), 0.3


def sphere_part(material: Material) -> MeshPart:
    p, n, uv, idx = uv_sphere(RADIUS, 256, 128)
    return MeshPart((p + CENTRE).astype(np.float32), n.astype(np.float32), idx, material, uv.astype(np.float32))


def pixel_rays() -> np.ndarray:
    """Unit view rays (H×W×3, world = camera space) through every pixel centre, top row first."""
    f = pixel_focal_length_px(LENS, OUTPUT)
    y, x = np.mgrid[0:OUTPUT.height_px, 0:OUTPUT.width_px] + 0.5
    d = np.stack([(x - OUTPUT.width_px / 2) / f, -(y - OUTPUT.height_px / 2) / f, -np.ones_like(x)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def sphere_normals() -> tuple[np.ndarray, np.ndarray]:
    """Analytic normals where each pixel's ray hits the sphere, and the hit mask."""
    d = pixel_rays()
    b = d @ CENTRE
    disc = b * b - (CENTRE @ CENTRE - RADIUS ** 2)
    hit = disc > 0
    t = b - np.sqrt(np.where(hit, disc, 0))
    n = (d * t[..., None] - CENTRE) / RADIUS
    return n, hit


def render(gl_context, scene: Scene) -> np.ndarray:
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        rgb, _ = r.render_pinhole(depth=False)
    return rgb.astype(np.float64)


def interior(n: np.ndarray, hit: np.ndarray, *, min_cos: float = 0.3) -> np.ndarray:
    """Pixels well inside the silhouette (the mesh's facets and the pixel grid agree there)."""
    v = -pixel_rays()
    return hit & (np.sum(n * v, axis=-1) > min_cos)


def test_rough_dielectric_sphere_under_one_directional_light_is_lambert(gl_context):
    base = np.array([0.7, 0.5, 0.3])
    travel = np.array([-0.4, -0.5, -0.7])
    travel /= np.linalg.norm(travel)
    sphere = sphere_part(Material(base_colour=(*base, 1.0), roughness=1.0, metallic=0.0))
    scene = Scene.from_meshes([sphere], lights=[Light("directional", intensity=2.0, direction=tuple(travel))],
                              ambient_linear=(0, 0, 0), name="lambert")
    rgb = render(gl_context, scene)
    n, hit = sphere_normals()
    mask = interior(n, hit)
    lambert = 2.0 * base * np.maximum(n @ -travel, 0.0)[..., None]
    twin = shading.direct_light(n, -pixel_rays(), np.broadcast_to(-travel, n.shape), 2.0,
                                base=base, metallic=0.0, roughness=1.0)
    # The GPU is the numpy twin of appendix B, pixel by pixel ...
    np.testing.assert_allclose(rgb[mask], twin[mask], rtol=0.02, atol=2e-3)
    # ... and a rough dielectric is Lambert's law, up to its 4 % specular layer.
    lit = mask & (n @ -travel > 0.3)
    assert lit.sum() > 2000
    np.testing.assert_allclose(rgb[lit], lambert[lit], rtol=0.06)
    assert np.abs(rgb[mask & (n @ -travel < -0.05)]).max() < 1e-3      # the far side: no ambient, black


def test_light_units_lux_and_candela(gl_context):
    """1 lux at normal incidence on a white rough dielectric gives π f E = the twin's value (0.97
    for a Lambertian 1.0); a point light falls off as intensity / d² (candela, metres)."""
    material = Material(base_colour=(1.0, 1.0, 1.0, 1.0), roughness=1.0, metallic=0.0)
    plane = quad_part((0, 0, -2.0), 5.0, 5.0, material=material)
    z = np.array([0.0, 0.0, 1.0])
    expected = shading.direct_light(z, z, z, 1.0, base=np.ones(3), metallic=0.0, roughness=1.0)
    assert 0.95 < expected[0] <= 1.0
    for light, scale in ((Light("directional", intensity=0.5, direction=(0, 0, -1)), 0.5),
                         (Light("point", intensity=2.0, position=(0, 0, -1.0)), 2.0 / 1.0 ** 2)):
        scene = Scene.from_meshes([plane], lights=[light], ambient_linear=(0, 0, 0), name="units")
        centre = render(gl_context, scene)[59:61, 79:81].mean(axis=(0, 1))
        np.testing.assert_allclose(centre, scale * expected, rtol=3e-3)


@pytest.mark.parametrize("metallic", [0.0, 1.0])
def test_white_furnace_conserves_energy(gl_context, metallic):
    """A white sphere in a uniform white environment (no lights) shows the environment's
    radiance at every pixel, whatever its roughness: nothing is created or lost."""
    values = []
    for roughness in (0.0, 0.3, 0.6, 1.0):
        sphere = sphere_part(Material(base_colour=(1, 1, 1, 1), roughness=roughness, metallic=metallic))
        scene = Scene.from_meshes([sphere], ambient_linear=(1.0, 1.0, 1.0), environment="uniform", name="furnace")
        rgb = render(gl_context, scene)
        n, hit = sphere_normals()
        values.append(rgb[interior(n, hit, min_cos=0.15)])
    for v in values:
        np.testing.assert_allclose(v, 1.0, atol=0.02)


def test_brdf_albedo_by_quadrature():
    """The numpy BRDF integrated over the hemisphere by brute force: white materials reflect all
    the light (the multiple-scattering factor and the diffuse weight at work), and without the
    factor the GGX lobe's albedo equals the split-sum table's ``A + B``."""
    d, omega = shading.equirect_directions(2048, 1024)
    n = np.array([0.0, 1.0, 0.0])
    cos = np.maximum(d[..., 1], 0.0)
    for roughness in (0.3, 0.6, 1.0):
        for n_dot_v in (1.0, 0.5, 0.15):
            v = np.array([math.sqrt(1 - n_dot_v ** 2), n_dot_v, 0.0])
            for metallic in (0.0, 1.0):
                f = shading.brdf(n, v, d, base=np.ones(3), metallic=metallic, roughness=roughness)
                albedo = float(np.sum(f[..., 0] * cos * omega))
                assert albedo == pytest.approx(1.0, abs=0.02), (roughness, n_dot_v, metallic)
            single = shading.brdf(n, v, d, base=np.ones(3), metallic=1.0, roughness=roughness,
                                  multiple_scattering=False)
            e_ss = float(np.sum(single[..., 0] * cos * omega))
            assert float(shading.specular_albedo(n_dot_v, roughness)) == pytest.approx(e_ss, rel=0.02)


def test_metallic_sphere_reflects_the_environment(gl_context):
    """A mirror sphere shows the studio environment in the mirror direction of each pixel."""
    sphere = sphere_part(Material(base_colour=(1, 1, 1, 1), roughness=0.0, metallic=1.0))
    scene = Scene.from_meshes([sphere], ambient_linear=(1.0, 1.0, 1.0), name="mirror")
    rgb = render(gl_context, scene)[..., 0]
    n, hit = sphere_normals()
    mask = interior(n, hit, min_cos=0.4)
    d = pixel_rays()
    r = d - 2 * np.sum(d * n, axis=-1, keepdims=True) * n
    expected = shading.studio_radiance(r)
    error = np.abs(rgb[mask] - expected[mask]) / expected[mask]
    # The prefiltered map is 128 × 64: exact on the smooth room, a texel of blur at the boxes' rims.
    assert np.median(error) < 0.01
    assert np.mean(error < 0.05) > 0.9
    bright = mask & (expected > 3.0)
    assert bright.sum() > 20 and rgb[bright].min() > 2.0        # the soft box is where optics puts it
    # Rougher metal: the reflection blurs, its mean stays (energy), its contrast drops.
    rough = render(gl_context, Scene.from_meshes([sphere_part(Material(roughness=0.6, metallic=1.0))],
                                                 ambient_linear=(1, 1, 1), name="rough"))[..., 0]
    assert rough[mask].std() < 0.5 * rgb[mask].std()


def _flat_texture(rgb, alpha=255, **kwargs) -> Texture:
    a = np.zeros((4, 4, 4), np.uint8)
    a[..., :3] = rgb
    a[..., 3] = alpha
    return Texture(a, **kwargs)


def _plane_render(gl_context, material, *, lights=(), ambient=(0, 0, 0), uvs1=None, tangents=True):
    plane = quad_part((0, 0, -2.0), 5.0, 5.0, material=material)
    tan = vertex_tangents(plane.positions, plane.normals, plane.uvs, plane.indices) if tangents else None
    plane = MeshPart(plane.positions, plane.normals, plane.indices, material, plane.uvs, "plane",
                     uvs1=uvs1, tangents=tan)
    scene = Scene.from_meshes([plane], lights=lights, ambient_linear=ambient, name="plane")
    return render(gl_context, scene)


def test_normal_texture_tilts_the_shading_normal(gl_context):
    """A constant tangent-space normal (sin 30°, 0, cos 30°) lights the plane like a plane turned
    by 30° about the tangent frame's bitangent (the twin's value), and scale 0 leaves it flat."""
    tilt = math.radians(30)
    m = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    texel = np.round((m * 0.5 + 0.5) * 255).astype(np.uint8)
    light = Light("directional", intensity=1.0, direction=(0, 0, -1))
    material = Material(base_colour=(0.8, 0.8, 0.8, 1), roughness=1.0, normal_texture=_flat_texture(texel))
    rgb = _plane_render(gl_context, material, lights=[light])
    # quad_part: +u along +x (tangent), +v downwards: the bitangent is −y, handedness from the UVs.
    plane = quad_part((0, 0, -2.0), 5.0, 5.0)
    t = vertex_tangents(plane.positions, plane.normals, plane.uvs, plane.indices)[0]
    decoded = texel / 255.0 * 2 - 1
    b = np.cross([0, 0, 1.0], t[:3]) * t[3]
    normal = decoded[0] * t[:3] + decoded[1] * b + decoded[2] * np.array([0, 0, 1.0])
    z = np.array([0, 0, 1.0])
    centre = rgb[59:61, 79:81].mean(axis=(0, 1))
    expected = shading.direct_light(normal, z, z, 1.0, base=np.full(3, 0.8), metallic=0.0, roughness=1.0)
    np.testing.assert_allclose(centre, expected, rtol=0.01)
    assert centre[0] < 0.9 * _plane_render(gl_context, Material(base_colour=(0.8, 0.8, 0.8, 1), roughness=1.0),
                                           lights=[light])[60, 80, 0]
    # glTF's convention: the texture's +Y points to the top of the image, here world +y (v runs down).
    up = np.round((np.array([0.0, math.sin(tilt), math.cos(tilt)]) * 0.5 + 0.5) * 255).astype(np.uint8)
    from_above = Light("directional", intensity=1.0, direction=(0, -math.sin(tilt), -math.cos(tilt)))
    tilted = _plane_render(gl_context, Material(base_colour=(0.8, 0.8, 0.8, 1), roughness=1.0,
                                                normal_texture=_flat_texture(up)), lights=[from_above])
    facing = shading.direct_light(np.array([0, math.sin(tilt), math.cos(tilt)]), z,
                                  np.array([0, math.sin(tilt), math.cos(tilt)]), 1.0,
                                  base=np.full(3, 0.8), metallic=0.0, roughness=1.0)
    np.testing.assert_allclose(tilted[60, 80], facing, rtol=0.02)
    flat = _plane_render(gl_context, Material(base_colour=(0.8, 0.8, 0.8, 1), roughness=1.0, normal_scale=0.0,
                                              normal_texture=_flat_texture((255, 0, 128))), lights=[light])
    np.testing.assert_allclose(flat[60, 80], shading.direct_light(
        z, z, z, 1.0, base=np.full(3, 0.8), metallic=0.0, roughness=1.0), rtol=0.01)


def test_metallic_roughness_texture_multiplies_the_factors(gl_context):
    """B = metallic, G = roughness, multiplying the factors: a texel (·, 0, 255) on factors
    (1, 1) is a mirror metal, shading exactly like the factors (metallic 1, roughness 0)."""
    light = Light("directional", intensity=1.0, direction=(0.3, 0.0, -1.0))
    textured = Material(base_colour=(0.9, 0.6, 0.3, 1), metallic=1.0, roughness=1.0,
                        metallic_roughness_texture=_flat_texture((0, 0, 255)))
    plain = Material(base_colour=(0.9, 0.6, 0.3, 1), metallic=1.0, roughness=0.0)
    a = _plane_render(gl_context, textured, lights=[light], ambient=(0.5, 0.5, 0.5))
    b = _plane_render(gl_context, plain, lights=[light], ambient=(0.5, 0.5, 0.5))
    np.testing.assert_allclose(a, b, atol=1e-5)
    dielectric = _plane_render(gl_context, Material(base_colour=(0.9, 0.6, 0.3, 1), metallic=1.0, roughness=1.0,
                                                    metallic_roughness_texture=_flat_texture((0, 255, 0))),
                               lights=[light], ambient=(0.5, 0.5, 0.5))
    reference = _plane_render(gl_context, Material(base_colour=(0.9, 0.6, 0.3, 1), metallic=0.0, roughness=1.0),
                              lights=[light], ambient=(0.5, 0.5, 0.5))
    np.testing.assert_allclose(dielectric, reference, atol=1e-5)


def test_occlusion_darkens_indirect_light_only(gl_context):
    ao = _flat_texture((128, 0, 0))
    light = Light("directional", intensity=1.0, direction=(0, 0, -1))
    base = Material(base_colour=(0.6, 0.6, 0.6, 1), roughness=0.8)
    indirect = _plane_render(gl_context, base, ambient=(0.4, 0.4, 0.4))
    occluded = _plane_render(gl_context, Material(base_colour=(0.6, 0.6, 0.6, 1), roughness=0.8,
                                                  occlusion_texture=ao), ambient=(0.4, 0.4, 0.4))
    np.testing.assert_allclose(occluded, indirect * 128 / 255, rtol=1e-3)
    half = _plane_render(gl_context, Material(base_colour=(0.6, 0.6, 0.6, 1), roughness=0.8, occlusion_texture=ao,
                                              occlusion_strength=0.5), ambient=(0.4, 0.4, 0.4))
    np.testing.assert_allclose(half, indirect * (1 + 0.5 * (128 / 255 - 1)), rtol=1e-3)
    direct = _plane_render(gl_context, base, lights=[light])
    direct_occluded = _plane_render(gl_context, Material(base_colour=(0.6, 0.6, 0.6, 1), roughness=0.8,
                                                         occlusion_texture=ao), lights=[light])
    np.testing.assert_allclose(direct_occluded, direct, atol=1e-6)


def test_texture_transform_and_second_uv_set(gl_context):
    """KHR_texture_transform (offset, rotation, scale) moves the lookup as its matrix says, and a
    texture may read TEXCOORD_1: an unlit plane shows the texel the transformed UV lands on."""
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[..., 3] = 255
    rgba[0, 0, :3], rgba[0, 1, :3], rgba[1, 0, :3], rgba[1, 1, :3] = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 255)
    matrix = shading.uv_transform_matrix((0.5, 0.0), 0.0, (1.0, 1.0))
    shifted = Texture(rgba, "repeat", "repeat", True, 0, tuple(matrix.ravel()))
    plain = Texture(rgba, "repeat", "repeat", True)
    # The plane's UVs span one repeat; a 0.5 offset in u swaps the left and right halves.
    a = _plane_render(gl_context, Material(unlit=True, base_texture=plain), tangents=False)
    b = _plane_render(gl_context, Material(unlit=True, base_texture=shifted), tangents=False)
    w = a.shape[1]
    left_a, right_a = a[30, 10], a[30, w - 10]
    left_b, right_b = b[30, 10], b[30, w - 10]
    np.testing.assert_allclose(left_b, right_a, atol=1e-6)
    np.testing.assert_allclose(right_b, left_a, atol=1e-6)
    # Rotation by 90° and scale 2 on the matrix the extension defines, checked at one pixel.
    rot = shading.uv_transform_matrix((0.0, 0.0), math.pi / 2, (2.0, 2.0))
    np.testing.assert_allclose(rot @ [0.25, 0.1, 1.0], [0.2, -0.5, 1.0], atol=1e-12)
    # TEXCOORD_1: the second set, here the first mirrored in u.
    plane = quad_part((0, 0, -2.0), 5.0, 5.0)
    second = Texture(rgba, "repeat", "repeat", True, 1)
    c = _plane_render(gl_context, Material(unlit=True, base_texture=second), tangents=False,
                      uvs1=np.column_stack([1.0 - plane.uvs[:, 0], plane.uvs[:, 1]]).astype(np.float32))
    np.testing.assert_allclose(c[30, 10], right_a, atol=1e-6)
    np.testing.assert_allclose(c[30, w - 10], left_a, atol=1e-6)


def test_mask_discards_below_the_cutoff_and_emissive_strength_scales(gl_context):
    cut = Material(base_colour=(1, 0, 0, 1), unlit=True, alpha_cutoff=0.5,
                   base_texture=_flat_texture((255, 255, 255), alpha=100))
    plane = quad_part((0, 0, -2.0), 5.0, 5.0, material=cut)
    scene = Scene.from_meshes([plane], background_linear=(0.1, 0.2, 0.3), name="mask")
    np.testing.assert_allclose(render(gl_context, scene)[60, 80], (0.1, 0.2, 0.3), atol=1e-6)
    kept = Material(base_colour=(1, 0, 0, 1), unlit=True, alpha_cutoff=0.3,
                    base_texture=_flat_texture((255, 255, 255), alpha=100))
    scene = Scene.from_meshes([quad_part((0, 0, -2.0), 5.0, 5.0, material=kept)], name="mask")
    np.testing.assert_allclose(render(gl_context, scene)[60, 80], (1, 0, 0), atol=1e-6)


def test_a_mirror_reflecting_straight_up_stays_finite(gl_context):
    """A mirror at 45° sends the centre pixels' reflections straight up, where the environment's
    longitude is atan(0, 0), undefined in GLSL; a light behind the eye puts v·h at 1 in Schlick's
    pow. The shader guards both since a night-street reference (35 mm f/1.4, 480 × 319, 128
    samples) came out with 3 NaN pixels (0 with the guards); this case stays finite on llvmpipe
    even without them (the exact zero is rare), so it checks the guarded values, not the NaN."""
    up = np.array([0.0, 1.0, 1.0]) / math.sqrt(2.0)         # the mirror's normal
    mirror = quad_part((0, 0, -2.0), 1.0, 1.0, axes=((1.0, 0, 0), np.cross(up, (1.0, 0, 0))),
                       material=Material(base_colour=(1, 1, 1, 1), roughness=0.0, metallic=1.0))
    assert np.allclose(mirror.normals[0], up, atol=1e-6)
    light = Light("directional", (1.0, 1.0, 1.0), 3.0, direction=(0.0, 0.0, -1.0))
    rgb = render(gl_context, Scene.from_meshes([mirror], lights=[light], ambient_linear=(1.0, 1.0, 1.0), name="45"))
    assert np.isfinite(rgb).all()
    # The centre column sees the zenith of the studio environment (its reflection is (0, 1, 0)).
    zenith = shading.studio_radiance(np.array([[0.0, 1.0, 0.0]]))[0]
    centre = rgb[OUTPUT.height_px // 2, OUTPUT.width_px // 2, 0]
    assert centre == pytest.approx(zenith, rel=0.1)


def _noise_texture(seed, **kwargs) -> Texture:
    rgba = np.random.default_rng(seed).integers(0, 256, (8, 8, 4), dtype=np.uint8)
    rgba[..., 3] = np.where(rgba[..., 3] > 60, 255, 20)       # a mask's cutoff falls inside it
    return Texture(rgba, **kwargs)


def test_texture_variants_name_the_slots_a_material_fills_and_mirrors():
    plain = Material(base_colour=(0.5, 0.5, 0.5, 1))
    assert shading.texture_variant(plain) == shading.NO_TEXTURES
    mixed = Material(base_texture=_noise_texture(1, wrap_s="mirror"), normal_texture=_noise_texture(2))
    assert shading.texture_variant(mixed) == ((True, True), (False, False), (False, False), (True, False),
                                              (False, False))
    assert shading.texture_variant(mixed, base_only=True) == ((True, True),) + ((False, False),) * 4
    defines = shading.program_defines(shading.texture_variant(mixed))
    assert "#define HAS_TEXTURE_0 1\n#define MIRRORED_0 1\n" in defines
    assert "#define HAS_TEXTURE_1 0\n" in defines and "#define MIRRORED_3 0\n" in defines
    assert "#define UNLIT 0\n" in defines
    assert "#define UNLIT 1\n" in shading.program_defines(shading.NO_TEXTURES, unlit=True)
    with pytest.raises(InvalidParameterError, match="5 slots"):
        shading.program_defines(((True, False),))


def test_programs_compiled_for_their_materials_textures_render_bit_for_bit_as_one_for_all(gl_context):
    """Each material drawn by a program compiled for the texture slots it fills (the default) gives
    the same pin-hole light and the same layer as one program that samples every slot and lights
    every material, on a scene with every kind of slot: none, all five (mirrored), a mask's cutoff,
    a base colour alone, lit and unlit. The programs' work differs (llvmpipe runs every branch),
    their light must not."""
    full = Material(base_colour=(0.9, 0.8, 0.7, 1), metallic=0.6, roughness=0.7, emissive=(0.2, 0.1, 0.0),
                    base_texture=_noise_texture(1, wrap_s="mirror", wrap_t="mirror"),
                    emissive_texture=_noise_texture(2), metallic_roughness_texture=_noise_texture(3),
                    normal_texture=_noise_texture(4), occlusion_texture=_noise_texture(5, wrap_t="mirror"))
    parts = [sphere_part(Material(base_colour=(0.3, 0.5, 0.8, 1), roughness=0.3))]
    for x, material in ((-0.9, full), (0.0, Material(base_texture=_noise_texture(6), alpha_cutoff=0.5)),
                        (0.9, Material(base_texture=_noise_texture(7, wrap_s="clamp"))),
                        (0.0, Material(base_texture=_noise_texture(8), emissive=(0.5, 0.5, 0.5), unlit=True))):
        plane = quad_part((x, -0.5 if not material.unlit else 0.6, -4.0), 0.4, 0.4, material=material)
        tangents = vertex_tangents(plane.positions, plane.normals, plane.uvs, plane.indices)
        parts.append(MeshPart(plane.positions, plane.normals, plane.indices, material, plane.uvs, "plane",
                              tangents=tangents))
    light = Light("point", intensity=5.0, position=(1.0, 1.0, -1.0))
    scene = Scene.from_meshes(parts, lights=[light], ambient_linear=(0.3, 0.3, 0.3), name="slots")
    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=2.0)
    layer = plan.layers[len(plan.layers) // 2]
    made = {}
    for variants in (True, False):
        with LayerRenderer(gl_context, scene, OUTPUT, LENS, texture_variants=variants) as r:
            made[variants] = (r.render_pinhole()[0], *r.render_layer(plan, layer, encode=False),
                              len(r._programs))
    for a, b in zip(made[True][:3], made[False][:3]):
        np.testing.assert_array_equal(a, b)
    assert made[True][0].std() > 0.05          # the textures show
    # One program a variant, shaded and not: four shaded ones (none, all five mirrored, the base
    # colour alone: the mask's and the clamped plane's; the base colour alone, unlit) and two depth
    # ones (the mask's base colour, none) against one of each.
    assert made[True][3] == 6 and made[False][3] == 2
