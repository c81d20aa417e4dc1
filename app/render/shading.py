"""glTF 2.0 metallic-roughness shading: one GLSL source for every renderer, its numpy twin, and the
neutral studio environment that lights the scenes indirectly.

The layer renderer (:mod:`app.render.layers`) compiles :data:`SHADING_GLSL` into its fragment
shader; the thin-lens reference (:mod:`app.render.reference`) and the image-space peers
(:mod:`app.render.peers`, which blur the layer renderer's pin-hole image) therefore see exactly
the same surfaces, so comparisons between them stay fair.

Conventions: directions are unit world-space vectors, +Y up (glTF's). ``n`` the shading normal,
``v`` towards the eye, ``l`` towards the light, ``h = normalize(l + v)``. Colours are linear light.

The BRDF is the glTF specification's appendix B, with ``α = roughness²``:

- ``D = α² / (π ((n·h)² (α² − 1) + 1)²)`` (Trowbridge-Reitz / GGX),
- ``V = G / (4 |n·l| |n·v|)`` with the separable Smith term
  ``G = G₁(n·l) G₁(n·v)``, ``G₁(x) = 2x / (x + √(α² + (1 − α²) x²))``,
- Schlick's Fresnel ``F = F₀ + (1 − F₀)(1 − |v·h|)⁵``,
- dielectric ``(1 − E_d) base/π + F_d D V`` with ``F₀ = 0.04`` (ior 1.5), metal ``F_m D V`` with
  ``F₀ = base``, mixed by ``metallic``. Appendix B's ``fresnel_mix`` weights the diffuse base by
  ``1 − F_d(v·h)`` per light direction; here it is weighted by ``1 − E_d(n·v)``, the specular
  layer's directional albedo (``0.04 A + B`` from :func:`brdf_lut`), so that the layer takes from
  the base exactly the light it reflects: the spec's per-direction weight gains up to 10 % of
  energy at grazing view (measured, roughness 0.5, n·v = 0.1), this one conserves it.

One addition to appendix B, so that rough surfaces do not lose light: the single-scattering GGX
lobe misses the energy that bounces more than once between microfacets (a rough white metal in a
white furnace reflects only ~80 %). The specular term is scaled by ``1 + F₀ (1/E_ss − 1)``, where
``E_ss(n·v, α)`` is the lobe's directional albedo with ``F = 1`` (the first column of
:func:`brdf_lut`): this makes the white metal's albedo exactly 1 and is what Blender's
"multiscatter GGX" (its default for glTF exports) aims at.

Light units (``KHR_lights_punctual``): a light's illuminance ``E`` (lux for directional lights;
``intensity / d²`` for point and spot lights, candela and metres, times the spec's range window and
cone factor) is exposed so that **1 lux on a white Lambertian surface at normal incidence gives
linear 1.0**: the shader returns ``π f(l, v) E (n·l)``.

Indirect light (image-based): the scene's ``ambient`` colour times the neutral
:func:`studio_radiance` pattern (a grey room, brighter above, with two soft boxes), normalised so
that its mean over the sphere is 1: a white matte surface in it reads about ``ambient``, as it did
under a uniform ambient. It is prefiltered once per process (:func:`prefiltered_environment`):

- diffuse: the cosine-weighted irradiance map ``E(n) = (1/π) ∫ L(l) max(n·l, 0) dω``;
- specular: the split-sum approximation (Karis 2013) — radiance prefiltered with the GGX lobe for
  ``n = v = r`` at :data:`SPECULAR_ROUGHNESS_LEVELS`, times ``F₀ A + B`` from :func:`brdf_lut`;
- the dielectric's diffuse part is weighted by ``1 − (specular albedo)`` (not by ``1 − F`` of one
  direction), so a white material in a white furnace reflects exactly what arrives;
- the occlusion texture scales the indirect light only (glTF: "occlusion applies to indirect
  lighting").
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from app.errors import InvalidParameterError

# Roughness at each layer of the prefiltered specular environment; the shader interpolates.
SPECULAR_ROUGHNESS_LEVELS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
ENVIRONMENT_SIZE = (128, 64)            # equirectangular (width, height) of every specular level
IRRADIANCE_SIZE = (64, 32)
BRDF_LUT_SIZE = 32                      # (n·v, roughness) table, texel centres at (i + 0.5)/32
ENVIRONMENTS = ("studio", "uniform")
DIELECTRIC_F0 = 0.04

# Texture units the shading binds (the layer renderer uses nothing else).
TEXTURE_UNITS = {"u_base_texture": 0, "u_emissive_texture": 1, "u_mr_texture": 2, "u_normal_texture": 3,
                 "u_occlusion_texture": 4, "u_env_irradiance": 5, "u_env_specular": 6, "u_brdf_lut": 7}
# Index of each material texture in the shader's per-texture arrays (transform, UV set, mirror).
TEXTURE_SLOTS = ("base", "emissive", "metallic_roughness", "normal", "occlusion")

# -------------------------------------------------------------------------------------------- GLSL

SHADING_GLSL = """
// ---- material (app.render.shading)
uniform vec4 u_base;
uniform vec3 u_emissive;
uniform float u_metallic;
uniform float u_roughness;
uniform float u_normal_scale;
uniform float u_occlusion_strength;
uniform bool u_unlit;
uniform bool u_has_texture[5];      // base, emissive, metallic-roughness, normal, occlusion
uniform mat3 u_uv_transform[5];     // KHR_texture_transform (column-major, applied to (u, v, 1))
uniform int u_uv_set[5];            // TEXCOORD_0 or _1
uniform bvec2 u_uv_mirror[5];
uniform float u_texture_footprint;  // image pixels per pixel whose footprint picks the mip level (1: this image's)
uniform float u_data_texture_footprint;   // the same for the metallic-roughness and normal textures
uniform sampler2D u_base_texture;
uniform sampler2D u_emissive_texture;
uniform sampler2D u_mr_texture;
uniform sampler2D u_normal_texture;
uniform sampler2D u_occlusion_texture;
// ---- environment and lights
uniform vec3 u_ambient;
uniform sampler2D u_env_irradiance;
uniform sampler2DArray u_env_specular;
uniform sampler2D u_brdf_lut;
uniform float u_env_levels;         // number of specular levels
uniform int u_light_count;
uniform vec4 u_light_position_kind[MAX_LIGHTS];   // xyz position (m), w: 0 point, 1 directional, 2 spot
uniform vec4 u_light_direction_range[MAX_LIGHTS]; // xyz direction of travel, w range (m, 0 = none)
uniform vec4 u_light_radiance[MAX_LIGHTS];        // rgb: colour x intensity x exposure
uniform vec4 u_light_cone[MAX_LIGHTS];            // x scale, y offset (KHR_lights_punctual spot)

const float PI = 3.14159265358979;

vec2 material_uv(int k, vec2 uv0, vec2 uv1) {
    vec2 uv = u_uv_set[k] == 1 ? uv1 : uv0;
    return (u_uv_transform[k] * vec3(uv, 1.0)).xy;
}

// The mip level is chosen for a pixel u_texture_footprint of this image's pixels across: 1 but
// where the image is rendered finer than the picture and averaged down to it (a supersampled
// render then filters its textures as the picture's own render would). As a bias: llvmpipe
// (Mesa 22.3) ignores textureGrad's gradients on an anisotropic texture (checked: scaling them
// changed nothing), and the bias gives the same level as gradients scaled by the footprint.
// Mirrored repeat folds the coordinate, so there the unfolded derivatives are passed (scaled),
// as the fold's kink would otherwise pick a finer level along it.
// HAS_TEXTURE_k and MIRRORED_k (0 or 1, slot k of TEXTURE_SLOTS) are defined per program, for the
// texture slots its materials fill and mirror (program_defines): llvmpipe runs every branch of
// a shader for every pixel, so a fetch left out only at run time costs as much as one made.
vec4 sample_material(sampler2D t, int k, vec2 uv0, vec2 uv1, bool mirrored) {
    vec2 uv = material_uv(k, uv0, uv1);
    float footprint = (k == 2 || k == 3) ? u_data_texture_footprint : u_texture_footprint;
    if (!mirrored || (!u_uv_mirror[k].x && !u_uv_mirror[k].y)) return texture(t, uv, log2(footprint));
    vec2 folded = 1.0 - abs(mod(uv, 2.0) - 1.0);
    vec2 st = vec2(u_uv_mirror[k].x ? folded.x : uv.x, u_uv_mirror[k].y ? folded.y : uv.y);
    return textureGrad(t, st, dFdx(uv) * footprint, dFdy(uv) * footprint);
}

vec4 material_base(vec2 uv0, vec2 uv1) {
    vec4 base = u_base;
#if HAS_TEXTURE_0
    if (u_has_texture[0]) base *= sample_material(u_base_texture, 0, uv0, uv1, MIRRORED_0 == 1);
#endif
    return base;
}

vec2 equirect(vec3 d) {             // (u, v), v = 0 straight up; see studio_radiance()
    // atan(0, 0) is undefined in GLSL (NaN on llvmpipe): straight up or down, any longitude.
    float longitude = (abs(d.x) + abs(d.z) > 1e-20) ? atan(d.x, -d.z) : 0.0;
    return vec2(longitude / (2.0 * PI) + 0.5, acos(clamp(d.y, -1.0, 1.0)) / PI);
}

float ggx_d(float ndoth, float a2) {
    float k = ndoth * ndoth * (a2 - 1.0) + 1.0;
    return a2 / (PI * k * k);
}

float smith_g1(float x, float a2) {
    return 2.0 * x / (x + sqrt(a2 + (1.0 - a2) * x * x));
}

// pi * f(l, v) * (n.l) for appendix B's BRDF with the multiple-scattering factor (module doc).
vec3 direct_brdf_cos(vec3 n, vec3 v, vec3 l, vec3 base, float metallic, float roughness, float ess,
                     float dielectric_albedo) {
    float ndotl = dot(n, l);
    if (ndotl <= 0.0) return vec3(0.0);
    float ndotv = max(dot(n, v), 1e-4);
    vec3 h = normalize(l + v);
    float a = roughness * roughness;
    float a2 = max(a * a, 1e-7);
    float ndoth = max(dot(n, h), 0.0);
    float vdoth = abs(dot(v, h));
    float schlick = pow(max(1.0 - vdoth, 0.0), 5.0);   // pow of a negative base is undefined (v.h rounds above 1)
    float vis = smith_g1(ndotl, a2) * smith_g1(ndotv, a2) / (4.0 * ndotl * ndotv);
    float spec = ggx_d(ndoth, a2) * vis;
    float f_dielectric = DIELECTRIC_F0 + (1.0 - DIELECTRIC_F0) * schlick;
    vec3 f_metal = base + (1.0 - base) * schlick;
    vec3 f0 = mix(vec3(DIELECTRIC_F0), base, metallic);
    vec3 multiple = 1.0 + f0 * (1.0 / ess - 1.0);
    vec3 diffuse = (1.0 - metallic) * (1.0 - dielectric_albedo) * base / PI;
    vec3 specular = mix(vec3(f_dielectric), f_metal, metallic) * spec * multiple;
    return PI * (diffuse + specular) * ndotl;
}

vec3 shade(vec4 base, vec3 geometric_normal, vec4 tangent, vec3 world, vec3 eye, vec2 uv0, vec2 uv1) {
    vec3 emissive = u_emissive;
#if HAS_TEXTURE_1
    if (u_has_texture[1]) emissive *= sample_material(u_emissive_texture, 1, uv0, uv1, MIRRORED_1 == 1).rgb;
#endif
#if UNLIT
    return base.rgb + emissive;     // a program for unlit materials only: no lighting compiled
#else
    if (u_unlit) return base.rgb + emissive;
    float metallic = u_metallic;
    float roughness = u_roughness;
#if HAS_TEXTURE_2
    if (u_has_texture[2]) {
        vec4 mr = sample_material(u_mr_texture, 2, uv0, uv1, MIRRORED_2 == 1);
        roughness *= mr.g;
        metallic *= mr.b;
    }
#endif
    roughness = clamp(roughness, 0.0, 1.0);
    metallic = clamp(metallic, 0.0, 1.0);
    vec3 to_eye = normalize(eye - world);
    vec3 n = normalize(geometric_normal);
    // Double-sided: the side the eye sees is lit (the layer passes need the first surface hit).
    float side = dot(n, to_eye) < 0.0 ? -1.0 : 1.0;
#if HAS_TEXTURE_3
    if (u_has_texture[3] && dot(tangent.xyz, tangent.xyz) > 1e-12) {
        vec3 t = normalize(tangent.xyz - n * dot(n, tangent.xyz));
        vec3 b = cross(n, t) * (tangent.w < 0.0 ? -1.0 : 1.0);
        vec3 m = sample_material(u_normal_texture, 3, uv0, uv1, MIRRORED_3 == 1).xyz * 2.0 - 1.0;
        m.xy *= u_normal_scale;
        n = normalize(mat3(t, b, n) * m);
    }
#endif
    n *= side;
    float ndotv = max(dot(n, to_eye), 1e-4);
    vec2 lut = texture(u_brdf_lut, (vec2(ndotv, roughness) * (LUT_SIZE - 1.0) + 0.5) / LUT_SIZE).rg;  // F0 A + B
    float ess = max(lut.x + lut.y, 1e-3);
    vec3 f0 = mix(vec3(DIELECTRIC_F0), base.rgb, metallic);
    vec3 multiple = 1.0 + f0 * (1.0 / ess - 1.0);
    float dielectric_albedo = (DIELECTRIC_F0 * lut.x + lut.y) * (1.0 + DIELECTRIC_F0 * (1.0 / ess - 1.0));

    vec3 c = emissive;
    for (int i = 0; i < u_light_count; ++i) {
        vec3 to_light;
        float attenuation = 1.0;
        int kind = int(u_light_position_kind[i].w + 0.5);
        if (kind == 1) {
            to_light = -u_light_direction_range[i].xyz;
        } else {
            vec3 d = u_light_position_kind[i].xyz - world;
            float dist2 = max(dot(d, d), 1e-8);
            to_light = d * inversesqrt(dist2);
            attenuation = 1.0 / dist2;
            float range = u_light_direction_range[i].w;
            if (range > 0.0) {
                float q = dist2 / (range * range);
                attenuation *= pow(clamp(1.0 - q * q, 0.0, 1.0), 2.0);
            }
            if (kind == 2) {
                float cd = dot(u_light_direction_range[i].xyz, -to_light);
                float s = clamp(cd * u_light_cone[i].x + u_light_cone[i].y, 0.0, 1.0);
                attenuation *= s * s;
            }
        }
        if (attenuation <= 0.0) continue;
        c += u_light_radiance[i].rgb * attenuation
             * direct_brdf_cos(n, to_eye, to_light, base.rgb, metallic, roughness, ess, dielectric_albedo);
    }

    // Image-based ambient (split sum); occlusion darkens indirect light only.
    float occlusion = 1.0;
#if HAS_TEXTURE_4
    if (u_has_texture[4])
        occlusion = 1.0 + u_occlusion_strength * (sample_material(u_occlusion_texture, 4, uv0, uv1, MIRRORED_4 == 1).r - 1.0);
#endif
    vec3 r = reflect(-to_eye, n);
    float level = roughness * (u_env_levels - 1.0);
    vec3 prefiltered = mix(texture(u_env_specular, vec3(equirect(r), floor(level))).rgb,
                           texture(u_env_specular, vec3(equirect(r), min(floor(level) + 1.0, u_env_levels - 1.0))).rgb,
                           fract(level));
    vec3 irradiance = texture(u_env_irradiance, equirect(n)).rgb;
    vec3 specular_albedo = (f0 * lut.x + lut.y) * multiple;
    vec3 diffuse = (1.0 - metallic) * (1.0 - dielectric_albedo) * base.rgb;
    c += u_ambient * occlusion * (diffuse * irradiance + specular_albedo * prefiltered);
    return c;
#endif
}
""".replace("DIELECTRIC_F0", f"{DIELECTRIC_F0:.6f}").replace("LUT_SIZE", f"{BRDF_LUT_SIZE:.1f}")


# ------------------------------------------------------------------------------ the numpy twin

def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _normalise(a):
    a = np.asarray(a, dtype=np.float64)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def ggx_d(n_dot_h, alpha):
    """Trowbridge-Reitz distribution (appendix B), ``alpha = roughness²``."""
    a2 = np.maximum(np.asarray(alpha, np.float64) ** 2, 1e-7)
    k = np.asarray(n_dot_h, np.float64) ** 2 * (a2 - 1.0) + 1.0
    return a2 / (math.pi * k * k)


def smith_visibility(n_dot_l, n_dot_v, alpha):
    """Appendix B's ``V = G₁(n·l) G₁(n·v) / (4 |n·l| |n·v|)`` (separable Smith-GGX)."""
    a2 = np.maximum(np.asarray(alpha, np.float64) ** 2, 1e-7)
    nl, nv = np.abs(n_dot_l), np.abs(n_dot_v)

    def g1(x):
        return 2.0 * x / (x + np.sqrt(a2 + (1.0 - a2) * x * x))

    return g1(nl) * g1(nv) / np.maximum(4.0 * nl * nv, 1e-12)


def brdf(n, v, l, *, base, metallic, roughness, multiple_scattering: bool = True):
    """``f(l, v)`` of appendix B (per steradian; RGB last axis), arrays broadcast.

    With ``multiple_scattering`` the specular lobe gets the module docstring's factor.
    """
    n, v, l = _normalise(n), _normalise(v), _normalise(l)
    base = np.asarray(base, np.float64)
    metallic = np.asarray(metallic, np.float64)[..., None]
    h = _normalise(l + v)
    alpha = np.asarray(roughness, np.float64) ** 2
    nl, nv, nh, vh = _dot(n, l), np.maximum(_dot(n, v), 1e-4), np.maximum(_dot(n, h), 0.0), np.abs(_dot(v, h))
    schlick = (1.0 - vh) ** 5
    spec = (ggx_d(nh, alpha) * smith_visibility(nl, nv, alpha))[..., None]
    f_dielectric = (DIELECTRIC_F0 + (1 - DIELECTRIC_F0) * schlick)[..., None]
    f_metal = base + (1.0 - base) * schlick[..., None]
    lut_a, lut_b = lut_lookup(nv, np.asarray(roughness, np.float64))
    ess = np.maximum(lut_a + lut_b, 1e-3)[..., None]
    multiple, dielectric_multiple = 1.0, 1.0
    if multiple_scattering:
        f0 = DIELECTRIC_F0 * (1 - metallic) + base * metallic
        multiple = 1.0 + f0 * (1.0 / ess - 1.0)
        dielectric_multiple = 1.0 + DIELECTRIC_F0 * (1.0 / ess - 1.0)
    dielectric_albedo = (DIELECTRIC_F0 * lut_a + lut_b)[..., None] * dielectric_multiple
    diffuse = (1 - metallic) * (1 - dielectric_albedo) * base / math.pi
    specular = ((1 - metallic) * f_dielectric + metallic * f_metal) * spec * multiple
    return np.where((nl > 0)[..., None], diffuse + specular, 0.0)


def direct_light(n, v, l, illuminance_lux, *, base, metallic, roughness):
    """What the shader returns for one light: ``π f(l, v) E (n·l)`` (linear RGB)."""
    n_dot_l = np.maximum(_dot(_normalise(n), _normalise(l)), 0.0)[..., None]
    return math.pi * brdf(n, v, l, base=base, metallic=metallic, roughness=roughness) * illuminance_lux * n_dot_l


# ---------------------------------------------------------------------------- the split-sum table

@lru_cache(maxsize=1)
def brdf_lut(size: int = BRDF_LUT_SIZE, samples: int = 64) -> np.ndarray:
    """``size × size × 2`` float32 table of ``(A, B)``, rows roughness, columns ``n·v``, both from
    0 to 1 inclusive (the shader samples at ``(x (size − 1) + ½)/size``): the specular directional albedo with Schlick's Fresnel is ``F₀ A + B``.

    Deterministic quadrature over the half vector, distributed as GGX's ``D (n·h)`` (the inverse
    CDF ``θ_h = atan(α √(ξ/(1−ξ)))`` on a ``samples × samples`` midpoint grid), so that ``D``
    cancels: each sample adds ``V · 4 (n·l)(v·h) / (n·h)`` (the Jacobian ``dω_l = 4 (v·h) dω_h``).
    """
    grid = np.linspace(0.0, 1.0, size)
    xi = (np.arange(samples) + 0.5) / samples
    xi1, xi2 = np.meshgrid(xi, xi, indexing="ij")
    phi = 2 * math.pi * xi2.ravel()
    table = np.zeros((size, size, 2), np.float64)
    for row, roughness in enumerate(grid):
        alpha = roughness ** 2
        theta = np.arctan(alpha * np.sqrt(xi1.ravel() / (1 - xi1.ravel())))
        h = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)
        for col, nv in enumerate(np.maximum(grid, 1e-3)):
            v = np.array([math.sqrt(1 - nv * nv), 0.0, nv])
            vh = h @ v
            l = 2 * vh[:, None] * h - v
            nl, nh = l[:, 2], h[:, 2]
            ok = (nl > 0) & (vh > 0)
            g = smith_visibility(nl[ok], nv, alpha) * 4 * nl[ok] * vh[ok] / nh[ok]
            schlick = (1 - vh[ok]) ** 5
            table[row, col] = (np.sum(g * (1 - schlick)) / len(vh), np.sum(g * schlick) / len(vh))
    return table.astype(np.float32)


def specular_albedo(n_dot_v, roughness):
    """``E_ss(n·v, roughness)``: the GGX lobe's directional albedo with ``F = 1`` (``A + B``)."""
    a, b = lut_lookup(n_dot_v, roughness)
    return a + b


def lut_lookup(n_dot_v, roughness) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of :func:`brdf_lut`, bilinear, as the shader samples it."""
    lut = brdf_lut()
    size = lut.shape[0]
    x = np.clip(np.asarray(n_dot_v, np.float64), 0, 1) * (size - 1)
    y = np.clip(np.asarray(roughness, np.float64), 0, 1) * (size - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, size - 1), np.minimum(y0 + 1, size - 1)
    fx, fy = x - x0, y - y0
    fx, fy = fx[..., None], fy[..., None]
    top = lut[y0, x0] * (1 - fx) + lut[y0, x1] * fx
    bottom = lut[y1, x0] * (1 - fx) + lut[y1, x1] * fx
    value = (top * (1 - fy) + bottom * fy).astype(np.float64)
    return value[..., 0], value[..., 1]


# ---------------------------------------------------------------------------- the environment

def equirect_directions(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (H×W×3) at the texel centres of an equirectangular map, row 0 looking up,
    and each texel's solid angle (H×W, sr). ``u = atan2(x, −z)/2π + ½``, ``v = acos(y)/π``: the
    map's centre column looks along −Z (a glTF camera's default view)."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi = (u - 0.5) * 2 * math.pi
    theta = v * math.pi
    t, p = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(t) * np.sin(p), np.cos(t), -np.sin(t) * np.cos(p)], axis=-1)
    solid_angle = np.sin(t) * (math.pi / height) * (2 * math.pi / width)
    return d, solid_angle


def _smoothstep(edge0, edge1, x):
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _studio_raw(d: np.ndarray) -> np.ndarray:
    y = d[..., 1]
    # A grey room: a bright ceiling, walls fading to a darker floor (no tint: neutral).
    room = np.where(y >= 0, 0.7 + 0.5 * y, 0.7 + 0.45 * y)
    boxes = np.zeros_like(y)
    # (direction, angular radius, brightness): a key soft box high at front-left, a rim box behind.
    for direction, radius_deg, brightness in (((-0.55, 0.75, 0.35), 22.0, 7.0), ((0.7, 0.35, -0.6), 15.0, 4.0)):
        c = np.cos(np.radians(radius_deg))
        cos_angle = d @ _normalise(np.asarray(direction))
        boxes += brightness * _smoothstep(c - 0.02, c + 0.02, cos_angle)
    return room + boxes


@lru_cache(maxsize=1)
def _studio_scale() -> float:
    d, omega = equirect_directions(1024, 512)
    return float(4 * math.pi / np.sum(_studio_raw(d) * omega))


def studio_radiance(directions, environment: str = "studio") -> np.ndarray:
    """Radiance (grey, mean 1 over the sphere) of the named environment in world ``directions``
    (…×3, unit): ``studio`` (the neutral studio) or ``uniform`` (1 everywhere: the furnace)."""
    d = np.asarray(directions, np.float64)
    if environment == "uniform":
        return np.ones(d.shape[:-1])
    if environment != "studio":
        raise InvalidParameterError(f"environment must be one of {', '.join(ENVIRONMENTS)}, got {environment!r}")
    return _studio_raw(d) * _studio_scale()


def _prefilter_ggx(environment: str, source_size: tuple[int, int], out_size: tuple[int, int],
                   roughness: float) -> np.ndarray:
    """GGX-prefiltered radiance for ``n = v = r`` (split sum) on an ``out_size`` equirect map: with
    ``n = r`` the weight of a source direction ``l`` depends on ``c = r·l`` alone,
    ``D(√((1 + c)/2)) max(c, 0) dω`` (normalised)."""
    alpha = roughness ** 2
    src_d, omega = equirect_directions(*source_size)
    src = src_d.reshape(-1, 3).astype(np.float32)
    w_src = (studio_radiance(src_d, environment) * omega).reshape(-1).astype(np.float32)
    omega = omega.reshape(-1).astype(np.float32)
    out_d, _ = equirect_directions(*out_size)
    dirs = out_d.reshape(-1, 3).astype(np.float32)
    a2 = np.float32(max(alpha * alpha, 1e-7))
    out = np.empty(len(dirs), np.float32)
    for start in range(0, len(dirs), 256):
        c = dirs[start:start + 256] @ src.T
        k = (np.maximum(c, 0) + 1) * np.float32(0.5) * (a2 - 1) + 1         # (n·h)² = (1 + c)/2
        weight = np.maximum(c, 0) / (k * k)                                  # D up to a constant
        out[start:start + 256] = (weight @ w_src) / (weight @ omega)
    return out.reshape(out_size[1], out_size[0])


def _upsample_equirect(a: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear resampling of an equirect map (wrapping in u, clamped in v) to ``size``."""
    h, w = a.shape
    width, height = size
    v = np.clip((np.arange(height) + 0.5) / height * h - 0.5, 0, h - 1)
    rows = np.stack([np.interp(v, np.arange(h), a[:, j]) for j in range(w)], axis=1)
    u = (np.arange(width) + 0.5) / width * w - 0.5
    padded = np.concatenate([rows[:, -1:], rows, rows[:, :1]], axis=1)
    return np.stack([np.interp(u + 1, np.arange(w + 2), padded[i]) for i in range(height)])


@lru_cache(maxsize=len(ENVIRONMENTS))
def prefiltered_environment(environment: str = "studio") -> dict:
    """The environment prefiltered once per process: ``irradiance`` (H×W, ``E(n)/π`` on an
    :data:`IRRADIANCE_SIZE` equirect map) and ``specular`` (levels×H×W, :data:`ENVIRONMENT_SIZE`,
    one per :data:`SPECULAR_ROUGHNESS_LEVELS`), grey float32 (times the scene's ambient colour).

    Rough lobes are wide, so their levels are filtered at a quarter or half the resolution and
    resampled (about 0.5 s in all on two CPU cores)."""
    studio_radiance(np.zeros((1, 3)) + (0, 1, 0), environment)          # refuse unknown names first
    w, h = ENVIRONMENT_SIZE
    if environment == "uniform":
        return {"irradiance": np.ones(IRRADIANCE_SIZE[::-1], np.float32),
                "specular": np.ones((len(SPECULAR_ROUGHNESS_LEVELS), h, w), np.float32)}
    out_d, _ = equirect_directions(w, h)
    levels = [studio_radiance(out_d, environment)]
    for roughness in SPECULAR_ROUGHNESS_LEVELS[1:]:
        if roughness < 0.3:           # a narrow lobe: the full-resolution source
            small = _prefilter_ggx(environment, (w, h), (w // 2, h // 2), roughness)
        else:
            small = _prefilter_ggx(environment, (w // 2, h // 2), (w // 4, h // 4), roughness)
        levels.append(_upsample_equirect(small, (w, h)))
    # Irradiance: the cosine lobe, normalised by the quadrature's own ∫cos dω (≈ π) so that the
    # uniform case stays exactly 1.
    src_d, omega = equirect_directions(w // 2, h // 2)
    weights = (studio_radiance(src_d, environment) * omega).reshape(-1)
    irr_d, _ = equirect_directions(*IRRADIANCE_SIZE)
    cos = np.maximum(irr_d.reshape(-1, 3) @ src_d.reshape(-1, 3).T, 0.0)
    irradiance = (cos @ weights) / (cos @ omega.reshape(-1))
    return {"irradiance": irradiance.reshape(irr_d.shape[:-1]).astype(np.float32),
            "specular": np.stack(levels).astype(np.float32)}


def uv_transform_matrix(offset=(0.0, 0.0), rotation: float = 0.0, scale=(1.0, 1.0)) -> np.ndarray:
    """``KHR_texture_transform`` as a 3×3 matrix on ``(u, v, 1)``: ``T · R · S`` with the
    extension's rotation convention (counter-clockwise in UV space, about the origin)."""
    c, s = math.cos(rotation), math.sin(rotation)
    t = np.array([[1, 0, offset[0]], [0, 1, offset[1]], [0, 0, 1]], np.float64)
    r = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]], np.float64)
    sc = np.array([[scale[0], 0, 0], [0, scale[1], 0], [0, 0, 1]], np.float64)
    return t @ r @ sc


def _mirrored(texture) -> tuple[bool, bool]:
    """Whether ``texture`` (or None: no texture) repeats mirrored along u and along v."""
    return (texture is not None and texture.wrap_s == "mirror", texture is not None and texture.wrap_t == "mirror")


def texture_variant(material, *, base_only: bool = False) -> tuple[tuple[bool, bool], ...]:
    """Which of :data:`TEXTURE_SLOTS` ``material`` fills and which of those it mirrors: ``(filled,
    mirrored)`` a slot, what :func:`program_defines` compiles a program for. ``base_only``: the
    base colour's slot alone (a program that reads no other, the layer renderer's depth program)."""
    sources = material.textures()
    variant = []
    for k, slot in enumerate(TEXTURE_SLOTS):
        t = sources[slot] if k == 0 or not base_only else None
        variant.append((t is not None, any(_mirrored(t))))
    return tuple(variant)


#: Every slot filled and mirrored: a program that takes any material.
ANY_TEXTURES = ((True, True),) * len(TEXTURE_SLOTS)
#: No slot filled: a program that samples no material texture.
NO_TEXTURES = ((False, False),) * len(TEXTURE_SLOTS)


def program_defines(variant=ANY_TEXTURES, *, unlit: bool = False) -> str:
    """The GLSL ``#define`` lines that :data:`SHADING_GLSL` needs, for a :func:`texture_variant`:
    a program compiled for one samples only the slots it fills and folds only those it mirrors;
    with ``unlit``, one for unlit materials only, with no lighting at all (the same light, bit
    for bit: what is left out is what those materials never take)."""
    if len(variant) != len(TEXTURE_SLOTS):
        raise InvalidParameterError(f"a texture variant has {len(TEXTURE_SLOTS)} slots, got {variant!r}")
    return "".join(f"#define HAS_TEXTURE_{k} {int(bool(filled))}\n#define MIRRORED_{k} {int(bool(filled and mirrored))}\n"
                   for k, (filled, mirrored) in enumerate(variant)) + f"#define UNLIT {int(bool(unlit))}\n"


def bind_material(program, material, gpu_textures: dict, white) -> None:
    """Set :data:`SHADING_GLSL`'s material uniforms of ``program`` for ``material`` and bind its
    textures (``gpu_textures``: slot → moderngl texture or None; ``white``: a 1×1 white texture
    for the empty slots) to :data:`TEXTURE_UNITS`."""
    p = program

    def put(name, value):
        if name in p:
            p[name].value = value

    put("u_base", tuple(float(v) for v in material.base_colour))
    put("u_emissive", tuple(float(v) for v in material.emissive))
    put("u_metallic", float(material.metallic))
    put("u_roughness", float(material.roughness))
    put("u_normal_scale", float(material.normal_scale))
    put("u_occlusion_strength", float(material.occlusion_strength))
    put("u_unlit", bool(material.unlit))
    put("u_alpha_cutoff", -1.0 if material.alpha_cutoff is None else float(material.alpha_cutoff))
    sources = material.textures()
    has, transforms, uv_sets, mirrors = [], [], [], []
    for slot in TEXTURE_SLOTS:
        t = sources[slot]
        has.append(gpu_textures.get(slot) is not None)
        m = np.eye(3) if t is None else np.asarray(t.uv_transform, np.float64).reshape(3, 3)
        transforms.append(np.ascontiguousarray(m.T, np.float32))          # GLSL is column-major
        uv_sets.append(0 if t is None else int(t.tex_coord))
        mirrors.append(_mirrored(t))
    # A program that samples only some slots (the renderer's depth program: the base colour's
    # alpha) keeps only the leading elements of these arrays; a one-element array is a scalar.
    for name, values in (("u_has_texture", has), ("u_uv_set", uv_sets), ("u_uv_mirror", mirrors)):
        if name in p:
            n = p[name].array_length
            p[name].value = values[0] if n == 1 else values[:n]
    if "u_uv_transform" in p:
        p["u_uv_transform"].write(np.stack(transforms[:p["u_uv_transform"].array_length]).tobytes())
    units = ("u_base_texture", "u_emissive_texture", "u_mr_texture", "u_normal_texture", "u_occlusion_texture")
    for slot, unit_name in zip(TEXTURE_SLOTS, units):
        (gpu_textures.get(slot) or white).use(TEXTURE_UNITS[unit_name])
