"""The layer renderer (paper Sec. 3, eq 6): one depth layer of a scene against two constant
backgrounds, and the pin-hole (all-in-focus) image with its depth map.

Conventions:

- Images are numpy arrays, **top row first**, H×W×3: ``float32`` linear light, or ``uint8``
  encoded for the display (sRGB by default, or a gamma exponent). Depths are ``float32``
  millimetres along the view axis (eye-space z: the axial distance u of eq 3 for a thin lens,
  measured from the lens, i.e. the camera position), ``inf`` where no geometry is.
- Camera geometry is the virtual thin lens focused at ``u_f``: its sensor (``sensor_width_mm``
  across ``width_px``) sits ``v_f = f u_f / (u_f − f)`` behind the lens (eq 1), so the focal length
  in output pixels is ``width_px · v_f / sensor_width_mm`` (:func:`pixel_focal_length_px`) and
  the horizontal field of view is ``2 atan(sensor_width / (2 v_f))``. This is the geometry in which
  eq 3's COC, converted with ``px_per_mm = width_px / sensor_width_mm``, is exactly the blur a
  thin lens makes (it is what the reference renderer simulates); it is ``2 atan(sw / 2f)`` at
  infinity focus and a few percent narrower close up (focus breathing: 3.6 % at 50 mm, 1.45 m).
- Margin (EQUATIONS.md §2): ``margin = m`` widens the view by the fraction ``m`` in both
  directions **at the same pixel size**: the image grows by ``pad = margin_padding_px(output, m)``
  pixels on each side, ``pad_x = round(m · width_px / 2)``, ``pad_y = round(m · height_px / 2)``.
  The projection keeps the same focal length in pixels and principal point, so output pixel
  ``(x, y)`` of the unwidened image is exactly pixel ``(x + pad_x, y + pad_y)`` of the widened one
  (an integer crop registers them).

Eq 6 per fragment, from its axial depth ``u`` (mm) and the plan's layer ``l̂`` (bounds from eq 5):
the near clipping plane is the layer's front end (nearer geometry neither shows nor occludes); the
first surface beyond it gives the weight ``α = 1`` for ``u < back``, ``α = (l̇ − l(u) + l̂ + 0.5)/l̇``
for ``back ≤ u < transitive_end`` (l(u) from eq 4), and ``α = 0`` beyond. The geometry pass writes
the premultiplied pair ``(α c_s, α)`` to a float target (RGBA32F); a cheap full-screen pass then
mixes ``c = α c_s + (1 − α) c_k`` for both backgrounds at once (two render targets) in linear
light and encodes. The farthest layer of a plan (``back_mm = inf``) starts from the scene's
background at infinity with ``α = 1`` instead of nothing, so the sky belongs to that layer only.

Speed on a software rasteriser (llvmpipe, the virtual rig's), the picture unchanged: a layer's far
clipping plane is its transitive end (what lies beyond has ``α = 0`` and can hide only more of the
same, so it need not be rasterised, let alone shaded), the depth and facing passes use a program
compiled without the shading, and each material's program is compiled for the texture slots it
fills and, for an unlit material, without the lighting (llvmpipe runs every branch of a shader
for the whole pixel block: code behind an early return, a discard or a uniform's test costs as
much as code that runs).

Antialiasing: ``msaa`` = 0 (one sample per pixel) or 4 (4× multisampling: coverage and depth per
sample, shading per pixel); the multisampled premultiplied target is box-resolved, which is exact
for the mix above because it is linear in ``(α c_s, α)``. The reference renderer uses the same
setting for a fair comparison. Depth maps always come from a single-sampled pass (a pixel's depth
is that of its centre, never an average across an edge).
"""

from __future__ import annotations

import contextlib
import math

import cv2
import moderngl
import numpy as np

from app.colour import srgb_to_linear
from app.errors import InvalidParameterError, SceneError
from app.optics.lens import OutputFormat, VirtualLens
from app.optics.plan import Layer, LayerPlan
from app.optics.thin_lens import image_distance_mm
from app.render import shading
from app.render.scene import MAX_LIGHTS, Scene, Texture

_BIG = 3.0e38          # stands for infinity in shader uniforms
_FILL_MASK_UNIT = max(shading.TEXTURE_UNITS.values()) + 1      # the seam fill's mask (after the material's)
_MODE_LAYER, _MODE_PINHOLE, _MODE_DEPTH, _MODE_FACING = 0, 1, 2, 3

DEFAULT_MSAA = 4

# How many times over a scene's surfaces may cover the picture. The fragment shader writes
# gl_FragDepth (linear depth), so no early depth test saves a hidden fragment: every covering
# surface is shaded, ~80 ns a fragment on llvmpipe on a loaded 2-core machine (3 000 full-frame
# quads at 1203x800: 226 s for one depth pass). 32 times over keeps a pass near 2-3 s at 1 Mpx;
# the bundled scenes estimate 0.6-2.2 from 24 to 200 mm (see estimated_overdraw).
MAX_OVERDRAW = 32.0

# Render targets of one image size (_Targets), bytes per pixel: premultiplied RGBA32F 16, depth 4,
# depth texture 4, two linear RGBA32F 32, two RGBA8 8; with 4x MSAA a 4-sample RGBA32F colour 64
# and depth 16 more. Mesa allocates them in process memory (llvmpipe); 1 GiB of them leaves the
# shot's own arrays room on a 4 GiB single-board computer: about 7.4 Mpx with MSAA (2730x2730),
# 16.7 Mpx without (the configuration's 8192x8192 would need ~9.7 GB with MSAA). Beyond, the GL
# driver fails with "framebuffer is not complete" or the kernel kills the process; refusing
# first names the problem. (A jittered mean's view sum, RGBA32F 16 more, is made by the digital
# layers' banded renderers, whose targets hold one band.)
TARGET_BYTES_PER_PX = {0: 16 + 4 + 4 + 32 + 8, 4: 16 + 4 + 4 + 32 + 8 + 64 + 16}
MAX_TARGET_BYTES = 1 << 30


def max_image_side_px(ctx) -> int:
    """The largest image side this GL context can render to: the least of its texture,
    renderbuffer and viewport limits."""
    info = ctx.info
    limits = [int(info.get("GL_MAX_TEXTURE_SIZE", 0)), int(info.get("GL_MAX_RENDERBUFFER_SIZE", 0))]
    viewport = info.get("GL_MAX_VIEWPORT_DIMS")
    if viewport:
        limits += [int(v) for v in viewport]
    return min(v for v in limits if v > 0)


def check_render_size(ctx, size: tuple[int, int], msaa: int) -> None:
    """InvalidParameterError, before anything is allocated, if ``size`` (w, h px, margin included)
    is beyond the context's limits or the render-target memory budget."""
    w, h = size
    side = max_image_side_px(ctx)
    if w > side or h > side:
        raise InvalidParameterError(f"an image of {w}x{h} px (margin included) is larger than this GPU can render "
                                    f"({side} px a side, from GL_MAX_TEXTURE_SIZE/GL_MAX_RENDERBUFFER_SIZE)")
    need = w * h * TARGET_BYTES_PER_PX[msaa]
    if need > MAX_TARGET_BYTES:
        largest = int(math.sqrt(MAX_TARGET_BYTES / TARGET_BYTES_PER_PX[msaa]))
        raise InvalidParameterError(f"an image of {w}x{h} px (margin included) needs {need / 2**20:.0f} MiB of "
                                    f"render targets{' with 4x MSAA' if msaa else ''}, more than the "
                                    f"{MAX_TARGET_BYTES >> 20} MiB limit (about {largest}x{largest} px)")

_SCENE_VERTEX = """
#version 330
uniform mat4 u_view;
uniform mat4 u_proj;
in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
in vec2 in_uv1;
in vec4 in_tangent;
out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
out vec2 v_uv1;
out vec4 v_tangent;
out float v_depth_m;
void main() {
    vec4 eye = u_view * vec4(in_position, 1.0);
    v_depth_m = -eye.z;
    v_world = in_position;
    v_normal = in_normal;
    v_uv = in_uv;
    v_uv1 = in_uv1;
    v_tangent = in_tangent;
    gl_Position = u_proj * eye;
}
"""

_SCENE_FRAGMENT = """
#version 330
#define MAX_LIGHTS %(max_lights)d
#define SHADED %(shaded)d              // 1: modes 0 and 1 (colour); 0: modes 2 and 3 (no shading)
uniform int u_mode;                 // 0 layer (eq 6), 1 pin-hole colour, 2 depth (mm), 3 facing
uniform float u_front_mm;
uniform float u_back_mm;
uniform float u_transitive_end_mm;
uniform float u_back_layer;          // continuous layer of the back end (eq 6: index + 0.5)
uniform float u_ldot;
uniform float u_coc_scale;          // A f u_f / ((u_f - f) sigma): l(u) = scale (1/u_f - 1/u), eq 3-4
uniform float u_inv_focus_mm;
uniform float u_far_m;              // linear depth buffer: gl_FragDepth = depth / far
uniform float u_alpha_cutoff;       // < 0: opaque
uniform int u_fill;                 // 1: seam fill and hidden interiors (see render_layer)
uniform int u_fill_punch;           // 1: the seam fill draws the previous layer's surface transparent
uniform float u_fill_front_mm;      // the previous layer's front end
uniform sampler2D u_fill_mask;      // r: 1 where the previous layer's surface continues into this one;
                                    // g: the draw (1 + index mod 255) whose outside the pin-hole sees, 0 none
uniform int u_draw_id;              // this draw's index (one draw per material)
uniform int u_band_y0;              // a banded render: this band's first row in the whole image

uniform vec3 u_eye;
%(shading)s
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
in vec2 v_uv1;
in vec4 v_tangent;
in float v_depth_m;
out vec4 out_colour;

void main() {
    float u = v_depth_m * 1000.0;
    bool fill = false;
    if (u < u_front_mm) {                   // eq 6: nearer than the front end: clipped
        // ... except the previous layer's own surface where it continues across the seam into
        // this layer (u_fill_mask): drawn opaque behind the previous layer's blurred edge.
        if (u_fill == 0 || u < u_fill_front_mm || texelFetch(u_fill_mask, ivec2(gl_FragCoord.xy) + ivec2(0, u_band_y0), 0).r < 0.5)
            discard;
        fill = true;
    }
    if (u_mode == 0 && u_fill == 1 && dot(v_normal, u_eye - v_world) < 0.0
            && int(texelFetch(u_fill_mask, ivec2(gl_FragCoord.xy) + ivec2(0, u_band_y0), 0).g * 255.0 + 0.5) == 1 + u_draw_id %% 255)
        discard;   // the inside of an object whose outside the pin-hole sees here: uncovered only by clipping
    vec4 base = material_base(v_uv, v_uv1);
    if (u_alpha_cutoff >= 0.0 && base.a < u_alpha_cutoff) discard;
    gl_FragDepth = clamp(v_depth_m / u_far_m, 0.0, 1.0);
#if !SHADED
    if (u_mode == 2) { out_colour = vec4(u, 0.0, 0.0, 1.0); return; }
    out_colour = vec4(dot(v_normal, u_eye - v_world) < 0.0 ? 0.0 : float(1 + u_draw_id %% 255), 0.0, 0.0, 1.0);
#else
    // A punched fill hides what lies behind the previous layer's surface, and shows nothing itself.
    if (fill && u_fill_punch == 1) { out_colour = vec4(0.0); return; }
    float alpha = 1.0;
    if (u_mode == 0 && !fill) {
        if (u >= u_transitive_end_mm) alpha = 0.0;
        else if (u >= u_back_mm) {
            float l = u_coc_scale * (u_inv_focus_mm - 1.0 / u);
            alpha = clamp((u_ldot - l + u_back_layer) / u_ldot, 0.0, 1.0);
        }
    }
    out_colour = vec4(shade(base, v_normal, v_tangent, v_world, u_eye, v_uv, v_uv1) * alpha, alpha);
#endif
}
"""

_FULLSCREEN_VERTEX = """
#version 330
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

# One view of a jittered mean (render_layer_mean): its resolved premultiplied light weighted 1/N,
# added into one target by the blend (the first view writes it). The two backgrounds' composite
# is linear in the premultiplied light, so it is made once from the mean, not once a view.
# (Reading the multisample colour here instead of resolving it first was slower on llvmpipe:
# its texelFetch of 4 samples took 0.43 s of an 8-view 2406 x 1600 layer, the blit 0.28 s.)
_VIEW_SUM_FRAGMENT = """
#version 330
uniform sampler2D u_view;
uniform float u_weight;
out vec4 out_sum;
void main() {
    out_sum = texelFetch(u_view, ivec2(gl_FragCoord.xy), 0) * u_weight;
}
"""

_COMPOSITE_FRAGMENT = """
#version 330
uniform sampler2D u_premultiplied;
uniform vec3 u_background_1;
uniform vec3 u_background_2;
uniform float u_gain;    // scales the scene's light, not the backgrounds (display headroom)
uniform int u_encode;               // 0 linear, 1 sRGB (IEC 61966-2-1 piecewise), 2 gamma
uniform float u_gamma;
uniform float u_dither;             // amplitude in 8-bit code values (0: plain rounding, 1: one code)
uniform vec2 u_origin;              // this band's first pixel in the whole image (banded renders)
uniform float u_flag_over;          // > 0: out_1's alpha is 1 where a linear value exceeds it, else 0
layout(location = 0) out vec4 out_1;
layout(location = 1) out vec4 out_2;

vec3 encode(vec3 x) {
    if (u_encode == 0) return x;
    x = clamp(x, 0.0, 1.0);
    if (u_encode == 2) return pow(x, vec3(1.0 / u_gamma));
    return mix(1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, x * 12.92, lessThanEqual(x, vec3(0.0031308)));
}

// Interleaved gradient noise (Jimenez 2014): a deterministic per-pixel value in [0, 1) whose
// energy sits at high spatial frequencies, so the camera's blur (or the output's resampling)
// averages it away. The same value for both backgrounds: the two photos of a layer differ only
// where the background shows, so matting (eq 21) still cancels the pattern.
float dither_offset() {
    float n = fract(52.9829189 * fract(dot(gl_FragCoord.xy + u_origin, vec2(0.06711056, 0.00583715))));
    return u_dither * (n - 0.5) / 255.0;
}

void main() {
    vec4 p = texelFetch(u_premultiplied, ivec2(gl_FragCoord.xy), 0);
    vec3 l1 = u_gain * p.rgb + (1.0 - p.a) * u_background_1;
    vec3 l2 = u_gain * p.rgb + (1.0 - p.a) * u_background_2;
    vec3 brightest = max(l1, l2);
    float over = max(max(brightest.r, brightest.g), brightest.b) > u_flag_over ? 1.0 : 0.0;
    vec3 c1 = encode(l1);
    vec3 c2 = encode(l2);
    if (u_encode != 0 && u_dither > 0.0) {
        // Rectangular dither of one code before the 8-bit target rounds: the mean of many pixels
        // is the unquantised value, where plain rounding leaves flat bands (contour rings).
        float d = dither_offset();
        c1 = clamp(c1 + d, 0.0, 1.0);
        c2 = clamp(c2 + d, 0.0, 1.0);
    }
    out_1 = vec4(c1, u_flag_over > 0.0 ? over : 1.0);
    out_2 = vec4(c2, 1.0);
}
"""


def pixel_focal_length_px(lens: VirtualLens, output: OutputFormat) -> float:
    """The virtual camera's focal length in output pixels: ``width_px · v_f / sensor_width_mm``
    (the sensor sits at the image distance ``v_f`` of the focus distance, eq 1)."""
    v_f = float(image_distance_mm(lens.focus_mm, focal_mm=lens.focal_mm))
    return output.width_px * v_f / lens.sensor_width_mm


def margin_padding_px(output: OutputFormat, margin: float) -> tuple[int, int]:
    """Pixels added on each side for a view widened by the fraction ``margin`` (see module doc)."""
    try:
        m = float(margin)
    except (TypeError, ValueError) as e:
        raise InvalidParameterError(f"margin must be a number, got {margin!r}") from e
    if not (math.isfinite(m) and 0.0 <= m <= 1.0):
        raise InvalidParameterError(f"margin must be a fraction between 0 and 1, got {margin!r}")
    pad = (math.floor(m * output.width_px / 2.0 + 0.5), math.floor(m * output.height_px / 2.0 + 0.5))
    if output.width_px + 2 * pad[0] > 16384 or output.height_px + 2 * pad[1] > 16384:
        raise InvalidParameterError(f"margin {m:g} makes the image larger than 16384 px on a side")
    return pad


def _check_gain_and_dither(gain: float, dither: float) -> None:
    if not (math.isfinite(gain) and gain > 0):
        raise InvalidParameterError(f"gain must be a positive number, got {gain!r}")
    if not (math.isfinite(dither) and 0.0 <= dither <= 4.0):
        raise InvalidParameterError(f"dither must be between 0 and 4 code values, got {dither!r}")


def _footprint(value, what: str) -> float:
    """A texture footprint (image pixels across), refused outside 1/64 to 16."""
    if not (isinstance(value, (int, float)) and 1.0 / 64.0 <= value <= 16.0):
        raise InvalidParameterError(f"{what} must be a number from 1/64 to 16, got {value!r}")
    return float(value)


def _background(value, what: str) -> tuple[float, float, float]:
    try:
        c = tuple(float(v) for v in value)
    except (TypeError, ValueError) as e:
        raise InvalidParameterError(f"{what} must be three numbers (linear RGB), got {value!r}") from e
    if len(c) != 3 or not all(math.isfinite(v) and v >= 0 for v in c):
        raise InvalidParameterError(f"{what} must be three finite non-negative numbers, got {value!r}")
    return c


def _transfer(transfer) -> tuple[int, float]:
    if transfer == "srgb":
        return 1, 1.0
    try:
        gamma = float(transfer)
    except (TypeError, ValueError) as e:
        raise InvalidParameterError(f"transfer must be 'srgb' or a gamma exponent, got {transfer!r}") from e
    if not (math.isfinite(gamma) and 0.2 <= gamma <= 5.0):
        raise InvalidParameterError(f"transfer gamma must be between 0.2 and 5, got {transfer!r}")
    return 2, gamma


def _matrix_bytes(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(np.asarray(m, dtype=np.float32).T).tobytes()   # GLSL is column-major


class _Targets:
    """The framebuffers of one image size (of one band of it, in a banded renderer). Only the
    geometry pass's are made at once; the depth pass's, the linear and the 8-bit composites'
    when first used: a software GL zeroes every target it makes (about 0.1 s for a 4-sample
    float target at 1800 × 1250), and a layer's render for the display needs neither depth nor
    linear frames."""

    def __init__(self, ctx, size: tuple[int, int], msaa: int, light_dtype: str = "f4"):
        self.ctx = ctx
        self.size = size
        self.light_dtype = light_dtype
        self.premultiplied = ctx.texture(size, 4, dtype=light_dtype)
        self.premultiplied.filter = (moderngl.NEAREST, moderngl.NEAREST)    # NEAREST: read with texelFetch anyway
        self._depth_buffer = self._depth = self._linear = self._encoded = self._view_sum = None
        self.made: list = [self.premultiplied]
        if msaa:
            self.ms_colour = ctx.renderbuffer(size, 4, samples=msaa, dtype=light_dtype)
            self.ms_depth = ctx.depth_renderbuffer(size, samples=msaa)
            self.scene = ctx.framebuffer([self.ms_colour], self.ms_depth)
            self.resolved = ctx.framebuffer([self.premultiplied])
            self.made += [self.ms_colour, self.ms_depth, self.scene, self.resolved]
        else:
            self.scene = ctx.framebuffer([self.premultiplied], self.depth_buffer)
            self.made.append(self.scene)

    @property
    def depth_buffer(self):
        if self._depth_buffer is None:
            self._depth_buffer = self.ctx.depth_renderbuffer(self.size)
            self.made.append(self._depth_buffer)
        return self._depth_buffer

    @property
    def depth(self):
        """Single-sampled depth (and facing) passes: one float per pixel centre."""
        if self._depth is None:
            texture = self.ctx.texture(self.size, 1, dtype="f4")
            self._depth = self.ctx.framebuffer([texture], self.depth_buffer)
            self.made += [texture, self._depth]
        return self._depth

    @property
    def view_sum(self):
        """A jittered mean's premultiplied light, summed over its views (RGBA32F): (texture, framebuffer)."""
        if self._view_sum is None:
            texture = self.ctx.texture(self.size, 4, dtype="f4")
            texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._view_sum = (texture, self.ctx.framebuffer([texture]))
            self.made += list(self._view_sum)
        return self._view_sum

    @property
    def composite_linear(self):
        """The two backgrounds' composites in linear light (RGBA32F)."""
        if self._linear is None:
            self._linear = self._composite_pair(self.light_dtype)
        return self._linear

    @property
    def composite_encoded(self):
        """The two backgrounds' composites in 8-bit codes (RGBA8; alpha: the over-white flag)."""
        if self._encoded is None:
            self._encoded = self._composite_pair("f1")
        return self._encoded

    def _composite_pair(self, dtype: str):
        textures = [self.ctx.texture(self.size, 4, dtype=dtype) for _ in range(2)]
        framebuffer = self.ctx.framebuffer(textures)
        self.made += [*textures, framebuffer]
        return framebuffer

    def release(self):
        # Framebuffers before their attachments, the reverse of making.
        for obj in reversed(self.made):
            obj.release()
        self.made.clear()


class LayerRenderer:
    """Renders a scene's layers (eq 6) and pin-hole images with moderngl, on the context's thread.

    ``msaa`` is 0 or 4 (see module doc); ``transfer`` is ``"srgb"`` or a gamma exponent for the
    8-bit encoding; ``clip_beyond_layer`` (default on; off for comparison): a layer's geometry
    beyond its transitive end is clipped away, not drawn at α = 0 (the same picture to float
    rounding, without shading what eq 6 makes transparent). ``texture_footprint``: textures are
    filtered (their mip level chosen) for a pixel this many of this image's pixels across; a render
    at ``n``× a picture's pixels, box-averaged down to it, passes ``n`` so that its textures come
    out as the picture's own render shows them (only the coverage of edges gains from the
    supersampling); a jittered reference passes a fraction (its views sample finer mip levels at
    points spread over each pixel). ``anisotropic`` (default on): mipmapped textures are filtered
    with 8× anisotropy; llvmpipe (Mesa 22.3) then ignores the mip bias that ``texture_footprint``
    sets wherever a pixel's footprint on the texture is longer one way than the other (measured:
    a plane whose texels map 4:1 gives the same mean light to 4 digits at footprints 1/16 to 4;
    a square footprint takes the bias), so a fraction needs it off. ``data_texture_footprint``:
    the metallic-roughness and normal textures filtered for that footprint instead, isotropically
    (the colour ones as ``texture_footprint`` and ``anisotropic`` say): a display frame reads the
    textures whose mip levels do not give the shading's mean finely, and its blur averages them
    (:func:`app.shoot.fidelity.display_texture_filter`). ``half_float_light``: the
    light's targets (the multisampled colour, its resolve, the linear composites) hold 16-bit
    floats, half the memory (a shot's display frames: 2406 × 1600 with its margin, 0.2 GB less);
    their 11-bit mantissa is finer than a code of the 8-bit frames made from them, so for
    frames that are shown, not for linear light that is kept. ``skip_empty_bands`` (default on;
    off for comparison): a banded jittered mean (:meth:`render_layer_mean`) does not draw the
    bands in which no triangle of the layer's depth range can be rasterised (judged from the
    triangles' vertices, conservatively): the same pair. ``texture_variants`` (default on; off
    for comparison): each material is drawn by a program compiled for the texture slots it fills
    and mirrors (:func:`app.render.shading.texture_variant`), and for an unlit one without the
    lighting, not by one that samples all five and lights everything: the same light, bit for
    bit, for less work (llvmpipe runs every branch of a shader). Use as a context manager or call
    :meth:`release`.
    """

    def __init__(self, ctx, scene: Scene, output: OutputFormat, lens: VirtualLens, *, msaa: int = DEFAULT_MSAA,
                 transfer="srgb", bands: int = 1, clip_beyond_layer: bool = True, texture_footprint: float = 1.0,
                 anisotropic: bool = True, half_float_light: bool = False, skip_empty_bands: bool = True,
                 data_texture_footprint: float | None = None, texture_variants: bool = True):
        if not isinstance(scene, Scene):
            raise InvalidParameterError(f"scene must be an app.render.scene.Scene, got {type(scene).__name__}")
        if msaa not in (0, 4):
            raise InvalidParameterError(f"msaa must be 0 or 4, got {msaa!r}")
        if msaa and ctx.max_samples < msaa:
            raise InvalidParameterError(f"msaa {msaa} asked, the GL context offers at most {ctx.max_samples} samples")
        if len(scene.lights) > MAX_LIGHTS:
            raise SceneError(f"scene {scene.name}: {len(scene.lights)} lights, the renderer takes at most {MAX_LIGHTS}")
        if isinstance(bands, bool) or not isinstance(bands, int) or not 1 <= bands <= 64:
            raise InvalidParameterError(f"bands must be an integer from 1 to 64, got {bands!r}")
        self.texture_footprint = _footprint(texture_footprint, "texture_footprint")
        # None: the data textures as the colour ones; else theirs, isotropic (the bias must apply).
        self.data_texture_footprint = (None if data_texture_footprint is None
                                       else _footprint(data_texture_footprint, "data_texture_footprint"))
        self.anisotropic = bool(anisotropic)
        self.half_float_light = bool(half_float_light)
        self.ctx, self.scene, self.output, self.lens, self.msaa = ctx, scene, output, lens, msaa
        # Render targets one horizontal band of the image tall, the bands drawn one after another
        # through a viewport shifted by whole pixels (the same rasterisation, the same pixels):
        # the targets' memory divided by ``bands`` for the geometry drawn ``bands`` times.
        self.bands = bands
        # A layer's pass clips at its transitive end (see _draw); off only for comparison.
        self.clip_beyond_layer = clip_beyond_layer
        self._encode_mode, self._gamma = _transfer(transfer)
        self._targets: dict[tuple[int, int], _Targets] = {}
        self._depth_cache: np.ndarray | None = None
        self._extents = None        # per-triangle depths and rows (_triangle_extents)
        self.skip_empty_bands = bool(skip_empty_bands)
        self.texture_variants = bool(texture_variants)
        self._facing_cache: dict = {}
        self._released = False
        self._objects = []
        # The framebuffer bound before us (a Qt widget's, or none): bound again after each public
        # call and at release, so that no released framebuffer of ours stays bound.
        self._outer_fbo = ctx.fbo
        self._last_for_display = None       # (size, backgrounds) of the last render_layer_for_display
        check_render_size(ctx, (output.width_px, output.height_px), msaa)
        self.focal_px = pixel_focal_length_px(lens, output)
        overdraw = estimated_overdraw(scene, self.focal_px, (output.width_px, output.height_px))
        if overdraw > MAX_OVERDRAW:
            raise SceneError(f"scene {scene.name}: its surfaces would cover the picture about {overdraw:.0f} times "
                             f"over (limit {MAX_OVERDRAW:g}): too slow to render; simplify the scene")
        lo, hi = scene.bounds_m()
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        self.far_m = float(np.linalg.norm(corners - scene.camera.position, axis=1).max()) * 1.01 + 1.0

        # Programs of one source, each compiled for what it runs: shaded (layers, pin-hole) or
        # not (depth, facing), and for the texture slots its materials fill (_program_for).
        # llvmpipe runs every branch of a fragment shader for the whole block of pixels: one
        # program with the modes as a uniform made a depth pass cost as much as a shaded one (0.4 s
        # against 0.015 s at 1680 × 1118), and a material without textures paid for the fetches
        # of all five slots (room-spheres' pin-hole: 0.56 s against 0.82 s compiled for its slots).
        self._programs: dict[tuple, object] = {}
        self.composite = ctx.program(vertex_shader=_FULLSCREEN_VERTEX, fragment_shader=_COMPOSITE_FRAGMENT)
        self.fullscreen = ctx.vertex_array(self.composite, [])
        self.view_sum_program = ctx.program(vertex_shader=_FULLSCREEN_VERTEX,
                                            fragment_shader=_VIEW_SUM_FRAGMENT)
        self._view_sum_quad = ctx.vertex_array(self.view_sum_program, [])
        self._objects += [self.composite, self.fullscreen, self.view_sum_program, self._view_sum_quad]
        self._white = ctx.texture((1, 1), 4, bytes([255, 255, 255, 255]))
        self._objects.append(self._white)
        self._gpu_textures: dict[tuple[int, bool], object] = {}
        self._environment_textures()
        self._draws = []
        # One draw per material, not per part: a scene that places one mesh with 10 000 nodes is
        # 10 000 parts of one material (the loader shares a Material among its users), and a draw
        # call costs far more than its vertices on llvmpipe (issue 11).
        batches: dict[int, list] = {}
        for part in scene.parts:
            batches.setdefault(id(part.material), []).append(part)
        names = ("in_position", "in_normal", "in_uv", "in_uv1", "in_tangent")
        for parts in batches.values():
            m = parts[0].material
            # The depth program reads the base colour only for its alpha cutoff (see _draw).
            programs = (self._program_for(shading.texture_variant(m), shaded=True, unlit=m.unlit),
                        self._program_for(shading.texture_variant(m, base_only=True) if m.alpha_cutoff is not None
                                          else shading.NO_TEXTURES, shaded=False))
            interleaved, indices, base = [], [], 0
            for part in parts:
                n = len(part.positions)
                zeros2 = np.zeros((n, 2), np.float32)
                columns = [part.positions, part.normals, zeros2 if part.uvs is None else part.uvs,
                           zeros2 if part.uvs1 is None else part.uvs1,
                           np.zeros((n, 4), np.float32) if part.tangents is None else part.tangents]
                interleaved.append(np.hstack(columns).astype(np.float32))
                indices.append(np.asarray(part.indices, dtype=np.uint32) + np.uint32(base))
                base += n
            vbo = ctx.buffer(np.concatenate(interleaved).tobytes())
            ibo = ctx.buffer(np.ascontiguousarray(np.concatenate(indices), dtype=np.uint32).tobytes())
            vaos = {}
            for program in programs:
                # An attribute the compiler optimised away is skipped in the layout (moderngl's "x" pad).
                layout = " ".join(f if name in program else f"{f[0]}x4" for f, name in
                                  zip(("3f", "3f", "2f", "2f", "4f"), names))
                vaos[program] = ctx.vertex_array(program, [(vbo, layout, *[name for name in names if name in program])],
                                                 index_buffer=ibo, index_element_size=4)
            self._objects += [*vaos.values(), vbo, ibo]
            textures = {slot: self._texture(t, srgb=slot in ("base", "emissive"),
                                            data=slot in ("metallic_roughness", "normal"))
                        for slot, t in m.textures().items()}
            self._draws.append((vaos, m, textures, *programs))
        self._set_lights()

    def _program_for(self, variant, *, shaded: bool, unlit: bool = False):
        """The scene program for a texture variant (:func:`app.render.shading.texture_variant`),
        shaded or not, for unlit materials or not (shaded only); one a variant, shared by the
        materials that have it."""
        variant = variant if self.texture_variants else shading.ANY_TEXTURES
        unlit = bool(unlit and shaded and self.texture_variants)
        key = (variant, bool(shaded), unlit)
        if key not in self._programs:
            program = self.ctx.program(vertex_shader=_SCENE_VERTEX, fragment_shader=_SCENE_FRAGMENT % {
                "max_lights": MAX_LIGHTS, "shading": shading.program_defines(variant, unlit=unlit) + shading.SHADING_GLSL,
                "shaded": int(shaded)})
            self._programs[key] = program
            self._objects.append(program)
        return self._programs[key]

    # ------------------------------------------------------------------ resources
    def _environment_textures(self) -> None:
        """The prefiltered studio environment and the split-sum table (:mod:`app.render.shading`)."""
        env = shading.prefiltered_environment(self.scene.environment)
        lut = shading.brdf_lut()
        irradiance = env["irradiance"]
        grey = np.repeat(irradiance[..., None], 3, axis=2)
        self._env_irradiance = self.ctx.texture(irradiance.shape[::-1], 3, grey.astype(np.float32).tobytes(), dtype="f4")
        levels, h, w = env["specular"].shape
        specular = np.repeat(env["specular"][..., None], 3, axis=3)
        self._env_specular = self.ctx.texture_array((w, h, levels), 3, specular.astype(np.float32).tobytes(), dtype="f4")
        self._brdf_lut = self.ctx.texture(lut.shape[:2][::-1], 2, lut.astype(np.float32).tobytes(), dtype="f4")
        for tex in (self._env_irradiance, self._env_specular):
            tex.repeat_x, tex.repeat_y = True, False        # equirect: wraps around, clamps at the poles
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self._brdf_lut.repeat_x = self._brdf_lut.repeat_y = False
        self._brdf_lut.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self._objects += [self._env_irradiance, self._env_specular, self._brdf_lut]

    def _texture(self, texture: Texture | None, *, srgb: bool = True, data: bool = False):
        """The GL texture of ``texture`` (uploaded once per image and colour space): colour
        textures (``srgb``) decoded from sRGB to linear light on the CPU with
        :func:`app.colour.srgb_to_linear` (exact; llvmpipe's own ``GL_SRGB8`` decode is off
        by up to 2 %), data textures (metallic-roughness, normal, occlusion) taken as they are; as
        float32 (float16 above 4 Mpx), filtered in linear light. ``data``: a metallic-roughness
        or normal texture, filtered isotropically where ``data_texture_footprint`` is set."""
        if texture is None:
            return None
        isotropic = not self.anisotropic or (data and self.data_texture_footprint is not None)
        key = (id(texture.rgba8), texture.wrap_s, texture.wrap_t, texture.nearest, srgb, isotropic)
        if key not in self._gpu_textures:
            h, w = texture.rgba8.shape[:2]
            linear = np.empty((h, w, 4), np.float32)
            linear[:, :, :3] = (srgb_to_linear(texture.rgba8[:, :, :3]) if srgb
                                else texture.rgba8[:, :, :3] / np.float32(255.0))
            linear[:, :, 3] = texture.rgba8[:, :, 3] / np.float32(255.0)
            dtype = "f4" if w * h <= 4 * 1024 * 1024 else "f2"
            tex = self.ctx.texture((w, h), 4, linear.astype(dtype).tobytes(), dtype=dtype)
            # moderngl offers repeat or clamp-to-edge; "mirror" is done in the shader over a repeat.
            tex.repeat_x = texture.wrap_s != "clamp"
            tex.repeat_y = texture.wrap_t != "clamp"
            if texture.nearest:
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            else:
                tex.build_mipmaps()
                tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
                tex.anisotropy = 1.0 if isotropic else 8.0
            self._gpu_textures[key] = tex
            self._objects.append(tex)
        return self._gpu_textures[key]

    def _set_lights(self):
        n = len(self.scene.lights)
        pos = np.zeros((MAX_LIGHTS, 4), np.float32)
        direction = np.zeros((MAX_LIGHTS, 4), np.float32)
        radiance = np.zeros((MAX_LIGHTS, 4), np.float32)
        cone = np.zeros((MAX_LIGHTS, 4), np.float32)
        kinds = {"point": 0.0, "directional": 1.0, "spot": 2.0}
        for i, light in enumerate(self.scene.lights):
            pos[i] = (*light.position, kinds[light.kind])
            direction[i] = (*light.direction, light.range_m or 0.0)
            radiance[i, :3] = np.asarray(light.colour) * light.intensity * self.scene.exposure
            cos_outer, cos_inner = math.cos(light.outer_cone_rad), math.cos(light.inner_cone_rad)
            scale = 1.0 / max(1e-3, cos_inner - cos_outer)
            cone[i, :2] = (scale, -cos_outer * scale)
        for p in self._programs.values():
            for name, array in (("u_light_position_kind", pos), ("u_light_direction_range", direction),
                                ("u_light_radiance", radiance), ("u_light_cone", cone)):
                if name in p:
                    p[name].write(array.tobytes())
            for name, value in (("u_light_count", n), ("u_ambient", tuple(float(v) for v in self.scene.ambient)),
                                ("u_far_m", self.far_m), ("u_env_levels", float(len(shading.SPECULAR_ROUGHNESS_LEVELS))),
                                ("u_texture_footprint", self.texture_footprint),
                                ("u_data_texture_footprint", self.texture_footprint if self.data_texture_footprint is None
                                 else self.data_texture_footprint), *shading.TEXTURE_UNITS.items()):
                if name in p:
                    p[name].value = value

    def _fill_texture(self, size: tuple[int, int]):
        """The seam fill's two-channel 8-bit mask texture of an image size (kept, reused)."""
        key = ("fill", size)
        if key not in self._gpu_textures:
            texture = self.ctx.texture(size, 2, dtype="f1")
            texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._gpu_textures[key] = texture
            self._objects.append(texture)
        return self._gpu_textures[key]

    def _targets_for(self, size: tuple[int, int]) -> _Targets:
        if size not in self._targets:
            check_render_size(self.ctx, size, self.msaa)
            self._targets[size] = _Targets(self.ctx, (size[0], self._band_height(size[1])), self.msaa,
                                           "f2" if self.half_float_light else "f4")
        return self._targets[size]

    def _band_height(self, height: int) -> int:
        # A whole number of 8-row blocks: bands then start on even rows, where the rasteriser's
        # 2×2 pixel quads (the screen-space derivatives: texture level of detail) start anyway.
        if self.bands == 1:
            return height
        return min(height, -(-height // (8 * self.bands)) * 8)

    def _bands(self, size: tuple[int, int]):
        """(first row from the bottom, rows) of each band of an image of ``size`` (GL's rows)."""
        band = self._band_height(size[1])
        return [(y0, min(band, size[1] - y0)) for y0 in range(0, size[1], band)]

    def release_targets(self) -> None:
        """Free the render targets (kept between renders of one size otherwise); the next render
        makes them again. The shaders, geometry and textures stay."""
        self._last_for_display = None
        self.restore_framebuffer()
        for t in self._targets.values():
            t.release()
        self._targets.clear()

    def release(self) -> None:
        """Free the GPU objects; safe to call twice."""
        if self._released:
            return
        self._released = True
        self.restore_framebuffer()
        for t in self._targets.values():
            t.release()
        for obj in reversed(self._objects):
            obj.release()
        self._targets.clear()
        self._objects.clear()

    def restore_framebuffer(self) -> None:
        """Bind the framebuffer that was bound when this renderer was made (or framebuffer 0)."""
        outer = self._outer_fbo
        if outer is None or getattr(outer, "mglo", None) is None or type(outer.mglo).__name__ == "InvalidObject":
            outer = self._outer_fbo = self.ctx.detect_framebuffer(0)
        outer.use()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    # ------------------------------------------------------------------ geometry
    def image_size(self, margin: float = 0.0) -> tuple[int, int]:
        """(width, height) in pixels of an image rendered with ``margin``."""
        px, py = margin_padding_px(self.output, margin)
        return self.output.width_px + 2 * px, self.output.height_px + 2 * py

    def projection(self, near_m: float, *, margin: float = 0.0, lens_offset_m=(0.0, 0.0),
                   far_m: float | None = None, pixel_offset=(0.0, 0.0)) -> np.ndarray:
        """The off-axis projection (row-major 4×4) for a near plane at ``near_m`` (and a far plane
        at ``far_m``, by default beyond all geometry).

        ``lens_offset_m`` shifts the eye in the lens plane (camera x, y, metres); the window is
        sheared so that the focus plane ``z = −u_f`` projects where it does from the lens centre
        (the accumulation reference; Haeberli & Akeley 1990). ``pixel_offset`` (x right, y up, in
        this image's pixels) moves the point each pixel samples away from its centre (a jittered
        reference integrates the pixel's area over its views).
        """
        w, h = self.image_size(margin)
        n, far = float(near_m), self.far_m if far_m is None else float(far_m)
        if not (0 < n < far):
            raise InvalidParameterError(f"near plane {n:g} m must lie between 0 and the far plane {far:g} m")
        half_w, half_h = w / 2.0 / self.focal_px * n, h / 2.0 / self.focal_px * n
        focus_m = self.lens.focus_m
        cx = -n * lens_offset_m[0] / focus_m + n * float(pixel_offset[0]) / self.focal_px
        cy = -n * lens_offset_m[1] / focus_m + n * float(pixel_offset[1]) / self.focal_px
        left, right, bottom, top = cx - half_w, cx + half_w, cy - half_h, cy + half_h
        return np.array([
            [2 * n / (right - left), 0, (right + left) / (right - left), 0],
            [0, 2 * n / (top - bottom), (top + bottom) / (top - bottom), 0],
            [0, 0, -(far + n) / (far - n), -2 * far * n / (far - n)],
            [0, 0, -1, 0]])

    def _clip_planes(self, mode: int, near_mm: float, layer_uniforms, fill) -> tuple[float, float | None]:
        """The near and far planes (m) of a pass: the far one None where it lies beyond all geometry."""
        near_m = max(near_mm if fill is None else min(near_mm, fill[0]), 1.0) / 1000.0
        u = layer_uniforms or {}
        if self.clip_beyond_layer and mode == _MODE_LAYER and u.get("u_transitive_end_mm", _BIG) < _BIG:
            # Eq 6 gives everything beyond the layer's transitive end α = 0: it can hide only what
            # lies still farther (α = 0 too), so the picture is the same without it. Clipped there
            # by the far plane, it is never rasterised, and a software rasteriser spends its time
            # shading fragments (a near layer's pass shaded the whole room behind it).
            # The margin keeps rounding from clipping fragments just before the end.
            return near_m, min(self.far_m, max(u["u_transitive_end_mm"] * (1.0 + 1e-4) / 1000.0, near_m * (1.0 + 1e-4)))
        return near_m, None

    def _triangle_extents(self):
        """Per triangle of the scene, from the lens centre: its nearest and farthest vertex's eye
        depth (m), its vertices' lowest and highest window row offset from the image's centre (GL
        rows, up), and whether a vertex lies at or behind the eye (cached)."""
        if self._extents is None:
            view = self.scene.camera.camera_from_world()
            near, far, low, high, behind = [], [], [], [], []
            for part in self.scene.parts:
                if not len(part.indices):
                    continue
                eye = np.asarray(part.positions, np.float64) @ view[:3, :3].T + view[:3, 3]
                depth = -eye[:, 2]
                row = self.focal_px * eye[:, 1] / np.where(depth > 1e-9, depth, 1.0)
                corners = np.asarray(part.indices, np.int64).reshape(-1, 3)
                d, r = depth[corners], row[corners]
                near.append(d.min(axis=1))
                far.append(d.max(axis=1))
                low.append(r.min(axis=1))
                high.append(r.max(axis=1))
                behind.append(d.min(axis=1) <= 1e-9)
            self._extents = tuple(np.concatenate(a) if a else np.zeros(0, dtype)
                                  for a, dtype in zip((near, far, low, high, behind), (float,) * 4 + (bool,)))
        return self._extents

    def _bands_with_geometry(self, bands, height: int, near_m: float, far_m: float | None) -> list[bool]:
        """For each band, whether some triangle with a point between the pass's near and far planes
        can be rasterised in it. A triangle in front of the eye projects onto the triangle of its
        vertices' projections, so its rows lie between theirs; widened by 2 px for the views'
        pixel offsets (under half a pixel), the multisamples and the rasteriser's rounding; one
        reaching behind the eye counts in every band. Conservative: a band left out has nothing to
        draw (:meth:`_render_layer` skips a jittered mean's empty bands)."""
        near, far, low, high, behind = self._triangle_extents()
        far_m = self.far_m if far_m is None else far_m
        drawn = (far >= near_m) & (near <= far_m)
        if bool((drawn & behind).any()):
            return [True] * len(bands)
        low, high = low[drawn] + height / 2.0 - 2.0, high[drawn] + height / 2.0 + 2.0
        return [bool(((low < y0 + rows) & (high >= y0)).any()) for y0, rows in bands]

    def _draw(self, *, mode: int, near_mm: float, margin: float, fbo, clear, lens_offset_m=(0.0, 0.0),
              layer_uniforms=None, fill=None, band_y0: int = 0, pixel_offset=(0.0, 0.0)) -> None:
        """``fill``: ``(fill_front_mm, mask_texture, punch)`` of a seam fill (:meth:`render_layer`), or None;
        ``band_y0``: the band's first row (from the bottom) in a banded renderer."""
        if self._released:
            raise InvalidParameterError("the renderer has been released")
        ctx = self.ctx
        shaded = mode in (_MODE_LAYER, _MODE_PINHOLE)
        cam = self.scene.camera
        offset_world = cam.world_from_camera @ np.array([lens_offset_m[0], lens_offset_m[1], 0.0])
        eye = np.asarray(cam.position, np.float64) + offset_world
        view = cam.camera_from_world()
        view[:3, 3] -= view[:3, :3] @ offset_world
        near_m, far_m = self._clip_planes(mode, near_mm, layer_uniforms, fill)
        if near_m >= self.far_m:
            # The layer starts beyond all geometry (a far layer holding only the background at
            # infinity): nothing to draw, only the clear colour.
            fbo.use()
            fbo.clear(*clear, depth=1.0)
            return
        u = layer_uniforms or {}
        view_bytes = _matrix_bytes(view)
        proj_bytes = _matrix_bytes(self.projection(near_m, margin=margin, lens_offset_m=lens_offset_m,
                                                   far_m=far_m, pixel_offset=pixel_offset))
        eye_value = tuple(float(v) for v in eye)

        def set_pass(p) -> None:
            """This pass's uniforms, on each program it draws with (before its first draw)."""
            p["u_view"].write(view_bytes)
            p["u_proj"].write(proj_bytes)
            p["u_eye"].value = eye_value
            p["u_mode"].value = mode
            p["u_front_mm"].value = float(near_mm)
            if "u_band_y0" in p:
                p["u_band_y0"].value = int(band_y0)
            if "u_fill" in p:
                p["u_fill"].value = 0 if fill is None else 1
                p["u_fill_front_mm"].value = float(near_mm if fill is None else fill[0])
                p["u_fill_mask"].value = _FILL_MASK_UNIT
                if "u_fill_punch" in p:
                    p["u_fill_punch"].value = 1 if fill is not None and fill[2] else 0
            for name in ("u_back_mm", "u_transitive_end_mm", "u_back_layer", "u_ldot", "u_coc_scale", "u_inv_focus_mm"):
                if name in p:
                    p[name].value = float(u.get(name, _BIG if "mm" in name and "inv" not in name else 1.0))

        (self._white if fill is None else fill[1]).use(_FILL_MASK_UNIT)
        fbo.use()
        # The whole image's viewport, shifted down by the band's first row: the band's pixels are
        # rasterised exactly as in an unbanded target (an integer shift of window coordinates).
        ctx.viewport = (0, -band_y0, *self.image_size(margin)) if self.bands > 1 else (0, 0, *fbo.size)
        fbo.clear(*clear, depth=1.0)
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        self._env_irradiance.use(shading.TEXTURE_UNITS["u_env_irradiance"])
        self._env_specular.use(shading.TEXTURE_UNITS["u_env_specular"])
        self._brdf_lut.use(shading.TEXTURE_UNITS["u_brdf_lut"])
        prepared = set()
        for draw_id, (vaos, m, textures, shaded_program, geometry_program) in enumerate(self._draws):
            p = shaded_program if shaded else geometry_program
            if id(p) not in prepared:
                set_pass(p)
                prepared.add(id(p))
            if "u_draw_id" in p:
                p["u_draw_id"].value = draw_id
            # The depth program reads the base colour only for its alpha cutoff; without one, the
            # 1×1 white texture saves llvmpipe the filtered (anisotropic) lookups.
            shading.bind_material(p, m, textures if shaded or m.alpha_cutoff is not None else {}, self._white)
            vaos[p].render()
        ctx.disable(moderngl.DEPTH_TEST)

    def _premultiplied_pass(self, targets: _Targets, **kwargs) -> None:
        """Geometry into the (multisampled) scene target, resolved into ``targets.premultiplied``."""
        self._last_for_display = None       # the kept light is overwritten
        self._draw(fbo=targets.scene, **kwargs)
        if self.msaa:
            self.ctx.copy_framebuffer(targets.resolved, targets.scene)

    def _add_view(self, targets: _Targets, *, weight: float, first: bool) -> None:
        """The view just drawn and resolved (``targets.premultiplied``), weighted, into
        ``targets.view_sum`` (written by the first view, added to by the others)."""
        texture, framebuffer = targets.view_sum
        framebuffer.use()
        self.ctx.viewport = (0, 0, *framebuffer.size)
        if first:
            self.ctx.disable(moderngl.BLEND)
        else:
            self.ctx.enable(moderngl.BLEND)
            self.ctx.blend_func = (moderngl.ONE, moderngl.ONE)
        targets.premultiplied.use(0)
        self.view_sum_program["u_view"].value = 0
        self.view_sum_program["u_weight"].value = float(weight)
        self._view_sum_quad.render(mode=moderngl.TRIANGLES, vertices=3)
        self.ctx.disable(moderngl.BLEND)

    def _composite(self, targets: _Targets, backgrounds, *, encode: bool, fbo=None, blend_add: bool = False,
                   gain: float = 1.0, dither: float = 0.0, band_y0: int = 0, flag_over: float = 0.0,
                   source=None):
        c = self.composite
        if "u_flag_over" in c:
            c["u_flag_over"].value = float(flag_over)
        if "u_origin" in c:
            c["u_origin"].value = (0.0, float(band_y0))
        c["u_premultiplied"].value = 0
        c["u_gain"].value = float(gain)
        c["u_dither"].value = float(dither)
        c["u_background_1"].value = backgrounds[0]
        c["u_background_2"].value = backgrounds[1]
        c["u_encode"].value = self._encode_mode if encode else 0
        c["u_gamma"].value = self._gamma
        target = fbo or (targets.composite_encoded if encode else targets.composite_linear)
        target.use()
        self.ctx.viewport = (0, 0, *target.size)
        if blend_add:
            self.ctx.enable(moderngl.BLEND)
            self.ctx.blend_func = (moderngl.ONE, moderngl.ONE)      # accumulate
        else:
            self.ctx.disable(moderngl.BLEND)
        (targets.premultiplied if source is None else source).use(0)
        self.fullscreen.render(mode=moderngl.TRIANGLES, vertices=3)
        self.ctx.disable(moderngl.BLEND)

    @staticmethod
    def _read(fbo, attachment: int, components: int, dtype: str, rows: int | None = None,
              out: np.ndarray | None = None) -> np.ndarray:
        """The bottom ``rows`` of an attachment, top row first (into ``out`` where given)."""
        w, h = fbo.size
        h = h if rows is None else rows
        # Into a numpy array, not a bytes object: numpy's large arrays come in huge pages, where
        # Python's bytes fault in every 4 KiB page (a 22 MB frame: 5 500 faults, which cost real
        # time on a virtual machine).
        a = np.empty((h, w, components), np.float32 if dtype == "f4" else np.uint8)
        fbo.read_into(a, viewport=(0, 0, w, h), components=components, attachment=attachment, dtype=dtype)
        if out is None:
            return np.ascontiguousarray(a[::-1])
        out[...] = a[::-1]
        return out

    # ------------------------------------------------------------------ public
    def layer_uniforms(self, plan: LayerPlan, layer: Layer) -> dict:
        """Check that ``layer`` belongs to ``plan`` for this renderer's lens and output; the eq 6 uniforms."""
        if plan.lens != self.lens:
            raise InvalidParameterError(f"the plan is for lens {plan.lens}, the renderer for {self.lens}")
        # The plan's pixel size may differ from the renderer's: a shot renders its layers at the
        # display's resolution (several display px per output px); eq 6 depends on depths only.
        if layer not in plan.layers:
            raise InvalidParameterError(f"layer {layer.index} is not one of the plan's layers")
        lens = plan.lens
        f, a, uf = lens.focal_mm, lens.aperture_mm, lens.focus_mm
        return {
            "u_back_mm": min(layer.back_mm, _BIG), "u_transitive_end_mm": min(layer.transitive_end_mm, _BIG),
            # Eq 6's back end l + 0.5 and dissolve l̇, or where scene-aware seams put them.
            "u_back_layer": float(layer.back_boundary),
            "u_ldot": max(plan.output.ldot if layer.dissolve_layers is None else layer.dissolve_layers, 1e-9),
            "u_coc_scale": a * f * uf / ((uf - f) * plan.sigma_mm), "u_inv_focus_mm": 1.0 / uf,
        }

    def render_layer(self, plan: LayerPlan, layer: Layer, backgrounds=((0.0, 0.0, 0.05), (0.0, 0.05, 0.0)), *,
                     margin: float = 0.0, encode: bool = True, gain: float = 1.0,
                     dither: float = 0.0, fill_mask: np.ndarray | None = None,
                     hide_interiors: bool = False, fill_punch: bool = False,
                     pixel_offset=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """Eq 6 for ``layer`` against ``backgrounds`` (two linear RGB triples), from one geometry pass.

        Returns two H×W×3 images (``uint8`` encoded, or ``float32`` linear when ``encode=False``),
        of size :meth:`image_size` ``(margin)``. ``gain`` scales the scene's light but not the
        backgrounds: a scene brighter than the display's white is shown dimmer, and the compositor
        divides the gain out again. ``dither`` (8-bit code values, 0 off) adds the same
        high-frequency pattern to both encoded images before they are rounded to 8 bits.

        ``fill_mask`` (H×W bool of that size, or None) is a *seam fill* (beyond the paper): where it
        is set, the previous layer's surface (depths from its front end to this layer's) is drawn
        here too, opaque, in front of this layer's own content. Two slices of one continuous
        surface (a floor, a sphere cut by a seam) blurred and blended "over" each other leave a
        crack ``α_front α_back`` wide at the seam, through which whatever lies behind the surface
        shows; the copy behind the front slice's blurred edge closes it
        (:func:`app.shoot.fidelity.seam_fill_mask` says where).

        ``hide_interiors`` (beyond the paper): a surface facing away from the lens is not drawn
        where the pin-hole view sees a surface facing it. Clipping a closed object's front (a
        sphere, a rail) at the front end uncovers its inside, which no ray of the real lens ever
        reaches; drawn, it stands in front of what really lies behind the object and shows through
        the object's blurred edge and the cracks between its slices. Where the pin-hole itself
        sees a back side (an open surface seen from behind), such surfaces stay.

        ``fill_punch`` (with ``fill_mask``): the previous layer's surface is drawn there fully
        transparent instead of opaque: it still hides what lies behind it (the room behind a
        floor's front slice, the background at infinity), and adds nothing. For slices that are
        joined additively (:mod:`app.compose.surface_join`), where this layer must hold its own
        slice only.

        ``pixel_offset`` moves each pixel's sampling point by that much (:meth:`projection`): views
        averaged over offsets spread across the pixel integrate its area (a jittered digital layer).
        """
        return self._render_layer(plan, layer, backgrounds, margin=margin, encode=encode, gain=gain, dither=dither,
                                  fill_mask=fill_mask, hide_interiors=hide_interiors, fill_punch=fill_punch,
                                  pixel_offsets=(pixel_offset,))[0]

    def render_layer_mean(self, plan: LayerPlan, layer: Layer, backgrounds, pixel_offsets, *, margin: float = 0.0,
                          gain: float = 1.0, fill_mask: np.ndarray | None = None, hide_interiors: bool = False,
                          fill_punch: bool = False, reduce: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The mean of :meth:`render_layer`'s linear pair (``encode=False``) over ``pixel_offsets``
        (a sequence of ``(x, y)``; a jittered digital layer's views), summed on the GPU: each
        view's premultiplied light is added into one float target, the pair composited from
        their mean (it is linear in the light) and read back once (a 2406 × 1600 pair is 92 MB;
        read per view, the read-backs and the sums on the CPU took a third of an 8-view layer's
        time on llvmpipe). The fill mask is uploaded once. ``reduce``:
        the pair comes box-averaged over blocks of that many pixels across (a supersampled
        render's output pixels), each band as it is read: exact for eq 6's premultiplied pair,
        which is linear in coverage."""
        offsets = [tuple(float(v) for v in o) for o in pixel_offsets]
        if not offsets or any(len(o) != 2 for o in offsets):
            raise InvalidParameterError(f"pixel_offsets must be one or more (x, y) pairs, got {pixel_offsets!r}")
        return self._render_layer(plan, layer, backgrounds, margin=margin, encode=False, gain=gain, dither=0.0,
                                  fill_mask=fill_mask, hide_interiors=hide_interiors, fill_punch=fill_punch,
                                  pixel_offsets=offsets, reduce=reduce)[0]

    def render_layer_for_display(self, plan: LayerPlan, layer: Layer, backgrounds, *, over_white: float,
                                 margin: float = 0.0, dither: float = 0.0, fill_mask: np.ndarray | None = None,
                                 hide_interiors: bool = False, fill_punch: bool = False):
        """:meth:`render_layer`'s 8-bit frames, and its linear frames too where some pixel of either
        is brighter than ``over_white`` (the display's white, 1, plus a rounding allowance): light
        the display cannot show, which highlight brackets split off (:mod:`app.shoot.highlights`).
        Returns ``(frames, linear frames or None)``. The test is made as the frames are encoded (a
        flag in the first 8-bit target's alpha), so a layer within the display's range is read
        back once, in 8 bits, and encoded by the GPU: no 32-byte-a-pixel linear read-back and no
        encoding on the CPU (about 0.2 s a layer at 1800 × 1250 on llvmpipe)."""
        if not (math.isfinite(over_white) and over_white > 0):
            raise InvalidParameterError(f"over_white must be a positive level, got {over_white!r}")
        return self._render_layer(plan, layer, backgrounds, margin=margin, encode=True, gain=1.0, dither=dither,
                                  fill_mask=fill_mask, hide_interiors=hide_interiors, fill_punch=fill_punch,
                                  over_white=over_white)

    def frames_again_at_gain(self, gain: float, *, dither: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The last :meth:`render_layer_for_display`'s 8-bit frames again with the layer's own light
        scaled by ``gain`` (the backgrounds not), from its premultiplied light still in the render
        target: no geometry pass, no linear read-back, the encoding on the GPU. A layer a little
        brighter than white is shown so (:func:`app.shoot.highlights.layer_gain_to_fit`). Only
        until the next render or :meth:`release_targets`, and for an unbanded renderer."""
        last = self._last_for_display
        if last is None or last[0] not in self._targets or self.bands != 1:
            raise InvalidParameterError("no layer's light is kept to show again (render_layer_for_display first, "
                                        "on an unbanded renderer, before its targets are released)")
        _check_gain_and_dither(gain, dither)
        size, bgs = last
        targets = self._targets[size]
        self._composite(targets, bgs, encode=True, gain=gain, dither=dither)
        frames = tuple(self._read(targets.composite_encoded, k, 3, "f1") for k in range(2))
        self.restore_framebuffer()
        return frames

    def _render_layer(self, plan, layer, backgrounds, *, margin, encode, gain, dither, fill_mask, hide_interiors,
                      fill_punch, over_white: float | None = None, pixel_offsets=((0.0, 0.0),), reduce: int = 1):
        """``pixel_offsets``: one render per offset; several give the pair of their mean light (linear
        only: the mean is made in float targets). ``reduce``: the linear pair box-averaged over
        blocks of that many pixels across, as each band is read."""
        _check_gain_and_dither(gain, dither)
        if len(pixel_offsets) > 1 and (encode or over_white is not None):
            raise InvalidParameterError("several pixel offsets are summed in linear light only (encode=False)")
        uniforms = self.layer_uniforms(plan, layer)
        bgs = (_background(backgrounds[0], "backgrounds[0]"), _background(backgrounds[1], "backgrounds[1]")) \
            if len(backgrounds) == 2 else None
        if bgs is None:
            raise InvalidParameterError(f"backgrounds must be two RGB triples, got {backgrounds!r}")
        size = self.image_size(margin)
        targets = self._targets_for(size)
        is_farthest = math.isinf(layer.back_mm)
        clear = (*self.scene.background_linear, 1.0) if is_farthest else (0.0, 0.0, 0.0, 0.0)
        fill = None
        index = plan.layers.index(layer)
        mask = None
        if fill_mask is not None:
            mask = np.asarray(fill_mask, bool)
            if mask.shape != size[::-1]:
                raise InvalidParameterError(f"fill_mask must be {size[1]}x{size[0]} (the image with its "
                                            f"margin), got shape {mask.shape}")
            mask = mask if index > 0 and mask.any() else None
        if mask is not None or hide_interiors:
            # The whole image's mask, read at the whole image's pixel in every band (u_band_y0).
            channels = np.zeros((*size[::-1], 2), np.uint8)
            if mask is not None:
                channels[..., 0] = mask * np.uint8(255)
            if hide_interiors:
                channels[..., 1] = self._pinhole_outside_of(margin)
            texture = self._fill_texture(size)
            texture.write(np.ascontiguousarray(channels[::-1]))     # GL rows run bottom-up
            # Without a fill mask the fill range is empty (front end to front end).
            fill = (plan.layers[index - 1].front_mm if mask is not None else layer.front_mm, texture,
                    bool(fill_punch))
        fbo = targets.composite_encoded if encode else targets.composite_linear
        dtype = "f1" if encode else "f4"
        w, h = size
        r = int(reduce)
        bands = self._bands(size)
        if r > 1 and (encode or over_white is not None or w % r or h % r
                      or any(y0 % r or rows % r for y0, rows in bands)):
            raise InvalidParameterError(f"a render is reduced {r}x only in linear light, its size and bands "
                                        f"multiples of {r} (got {w}x{h})")
        images = tuple(np.empty((h // r, w // r, 3), np.uint8 if encode else np.float32) for _ in range(2))
        flagged = False
        views = len(pixel_offsets)
        if views > 1 and self.skip_empty_bands and not is_farthest:
            # A band where no triangle of the layer's depth range can be drawn is its clear
            # premultiplied light (zero), composited: each background as it is. Its views are
            # not drawn (a jittered layer draws each band once a view: 3 of room-spheres' 8 bands
            # were empty, 0.1 s each).
            near_m, far_m = self._clip_planes(_MODE_LAYER, layer.front_mm, uniforms, fill)
            with_geometry = self._bands_with_geometry(bands, h, near_m, far_m)
        else:
            with_geometry = [True] * len(bands)
        for (y0, rows), drawn in zip(bands, with_geometry):
            if not drawn:
                for image, background in zip(images, bgs):
                    image[(h - y0 - rows) // r:(h - y0) // r] = np.asarray(background, np.float32)
                continue
            if views == 1:
                self._premultiplied_pass(targets, mode=_MODE_LAYER, near_mm=layer.front_mm, margin=margin,
                                         clear=clear, layer_uniforms=uniforms, fill=fill, band_y0=y0,
                                         pixel_offset=pixel_offsets[0])
                self._composite(targets, bgs, encode=encode, gain=gain, dither=dither, band_y0=y0,
                                flag_over=over_white or 0.0)
            else:
                for n, offset in enumerate(pixel_offsets):
                    self._premultiplied_pass(targets, mode=_MODE_LAYER, near_mm=layer.front_mm, margin=margin,
                                             clear=clear, layer_uniforms=uniforms, fill=fill, band_y0=y0,
                                             pixel_offset=offset)
                    self._add_view(targets, weight=1.0 / views, first=n == 0)
                self._composite(targets, bgs, encode=False, gain=gain, band_y0=y0, source=targets.view_sum[0])
            for k, image in enumerate(images):
                if r > 1:
                    # Box-averaged band by band: the whole render is never held (92 MB at 2406 × 1600).
                    # OpenCV's area resize at a whole factor is that mean (the same floats as numpy's
                    # mean over the blocks, measured: 0.8 against 18 ms a 2406 × 200 band).
                    band = self._read(fbo, k, 3, dtype, rows)
                    image[(h - y0 - rows) // r:(h - y0) // r] = cv2.resize(band, (w // r, rows // r),
                                                                           interpolation=cv2.INTER_AREA)
                elif k == 0 and over_white is not None:
                    rgba = self._read(fbo, 0, 4, dtype, rows)
                    image[h - y0 - rows:h - y0] = rgba[:, :, :3]
                    flagged = flagged or bool(rgba[:, :, 3].any())
                else:
                    self._read(fbo, k, 3, dtype, rows, out=image[h - y0 - rows:h - y0])
        linear = None
        self._last_for_display = (size, bgs) if over_white is not None else None
        if flagged and len(bands) == 1:
            # The layer's premultiplied light is still in its target: composited again, linear.
            self._composite(targets, bgs, encode=False, gain=gain)
            linear = tuple(self._read(targets.composite_linear, k, 3, "f4") for k in range(2))
        elif flagged:
            linear = self._render_layer(plan, layer, backgrounds, margin=margin, encode=False, gain=gain,
                                        dither=0.0, fill_mask=fill_mask, hide_interiors=hide_interiors,
                                        fill_punch=fill_punch, pixel_offsets=pixel_offsets)[0]
        self.restore_framebuffer()
        return images, linear

    def prepare(self, *, margin: float = 0.0, hide_interiors: bool = False) -> None:
        """Make now what the first :meth:`render_layer` of this image size makes before drawing:
        its render targets and, for ``hide_interiors``, the pin-hole view's facing map."""
        targets = self._targets_for(self.image_size(margin))
        targets.composite_encoded        # noqa: B018 (made on first use)
        if hide_interiors:
            self._pinhole_outside_of(margin)
        self.restore_framebuffer()

    def render_pinhole(self, *, margin: float = 0.0, depth: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The all-in-focus image (``float32`` linear H×W×3, background at infinity where no geometry)
        and, with ``depth``, the axial depth map (``float32`` mm, ``inf`` where no geometry)."""
        size = self.image_size(margin)
        targets = self._targets_for(size)
        w, h = size
        rgb = np.empty((h, w, 3), np.float32)
        zero = (0.0, 0.0, 0.0)
        for y0, rows in self._bands(size):
            self._premultiplied_pass(targets, mode=_MODE_PINHOLE, near_mm=1.0, margin=margin,
                                     clear=(*self.scene.background_linear, 1.0), band_y0=y0)
            self._composite(targets, (zero, zero), encode=False, band_y0=y0)
            rgb[h - y0 - rows:h - y0] = self._read(targets.composite_linear, 0, 3, "f4", rows)
        self.restore_framebuffer()
        return rgb, (self.render_depth(margin=margin) if depth else None)

    def _pinhole_outside_of(self, margin: float) -> np.ndarray:
        """Per pixel, which draw's outside (a surface facing the lens) the pin-hole view's first
        surface is: ``1 + draw index mod 255``, 0 where it faces away or nothing is there (H×W
        uint8; cached)."""
        key = self.image_size(margin)
        if key not in self._facing_cache:
            targets = self._targets_for(key)
            w, h = key
            facing = np.empty((h, w), np.float32)
            for y0, rows in self._bands(key):
                self._draw(mode=_MODE_FACING, near_mm=1.0, margin=margin, fbo=targets.depth,
                           clear=(0.0, 0.0, 0.0, 0.0), band_y0=y0)
                facing[h - y0 - rows:h - y0] = self._read(targets.depth, 0, 1, "f4", rows)[:, :, 0]
            self._facing_cache[key] = np.rint(facing).astype(np.uint8)
            self.restore_framebuffer()
        return self._facing_cache[key]

    def render_depth(self, *, margin: float = 0.0, near_mm: float = 1.0) -> np.ndarray:
        """Axial depth (mm, ``float32``, ``inf`` where no geometry), one sample per pixel centre;
        geometry nearer than ``near_mm`` is clipped (a layer's front end: the depth of what the
        layer shows)."""
        size = self.image_size(margin)
        targets = self._targets_for(size)
        w, h = size
        d = np.empty((h, w), np.float32)
        for y0, rows in self._bands(size):
            self._draw(mode=_MODE_DEPTH, near_mm=float(near_mm), margin=margin, fbo=targets.depth,
                       clear=(0.0, 0.0, 0.0, 0.0), band_y0=y0)
            d[h - y0 - rows:h - y0] = self._read(targets.depth, 0, 1, "f4", rows)[:, :, 0]
        self.restore_framebuffer()
        return np.where(d > 0, d, np.float32(np.inf)).astype(np.float32)

    def depth_at(self, x: float, y: float) -> float:
        """Axial depth (mm; ``inf`` for the background) at output pixel ``(x, y)`` (top-left origin)."""
        w, h = self.output.width_px, self.output.height_px
        if not (0 <= x < w and 0 <= y < h):
            raise InvalidParameterError(f"pixel ({x}, {y}) is outside the {w}x{h} image")
        if self._depth_cache is None:
            self._depth_cache = self.render_depth()
        return float(self._depth_cache[int(y), int(x)])


def estimated_overdraw(scene: Scene, focal_px: float, size_px: tuple[int, int]) -> float:
    """An upper estimate of how many times over the scene's parts cover a ``size_px`` picture from
    its camera (pin-hole, focal length ``focal_px``, principal point at the centre): the sum of the
    parts' screen-space bounding boxes, clipped to the picture, over its area. A part reaching
    behind the camera counts as covering it all. Cheap (8 corners a part), made before any draw."""
    if not scene.parts:
        return 0.0
    w, h = size_px
    lo = np.array([p.positions.min(axis=0) if len(p.positions) else np.zeros(3) for p in scene.parts], np.float64)
    hi = np.array([p.positions.max(axis=0) if len(p.positions) else np.zeros(3) for p in scene.parts], np.float64)
    corners = np.stack([np.stack([np.where(k & 1, hi[:, 0], lo[:, 0]), np.where(k & 2, hi[:, 1], lo[:, 1]),
                                  np.where(k & 4, hi[:, 2], lo[:, 2])], axis=1) for k in range(8)], axis=1)
    view = scene.camera.camera_from_world()
    eye = corners @ view[:3, :3].T + view[:3, 3]                 # parts × 8 × 3, camera looks along −z
    depth = -eye[:, :, 2]
    behind = (depth <= 1e-6).any(axis=1)
    safe = np.where(depth > 1e-6, depth, 1.0)
    x = focal_px * eye[:, :, 0] / safe + w / 2
    y = focal_px * eye[:, :, 1] / safe + h / 2
    width = np.clip(x.max(axis=1), 0, w) - np.clip(x.min(axis=1), 0, w)
    height = np.clip(y.max(axis=1), 0, h) - np.clip(y.min(axis=1), 0, h)
    area = np.where(behind & ~(depth <= 1e-6).all(axis=1), 1.0, width * height / float(w * h))
    return float(area.sum())


def scene_depth_range_m(scene: Scene, lens: VirtualLens, output: OutputFormat, *, ctx=None) -> tuple[float, float]:
    """Nearest and farthest visible axial depth (metres) in the pin-hole view of ``scene`` through
    ``lens`` at ``output``'s size; ``far = inf`` where the background at infinity shows anywhere.

    Made from a depth render (what is *visible*, not the geometry's bounds). ``ctx`` defaults to a
    fresh headless context, released afterwards.
    """
    return depth_range_m_of(scene_depth_map_mm(scene, lens, output, ctx=ctx), scene.name)


@contextlib.contextmanager
def _context_or_own(ctx):
    """``ctx``, or a fresh headless context released afterwards."""
    if ctx is not None:
        yield ctx
        return
    from app.render.gl import create_headless_context

    own = create_headless_context()
    try:
        yield own
    finally:
        own.release()


def scene_depth_map_mm(scene: Scene, lens: VirtualLens, output: OutputFormat, *, ctx=None) -> np.ndarray:
    """The pin-hole axial depth map (mm, ``inf`` where no geometry) at ``output``'s size."""
    with _context_or_own(ctx) as context, LayerRenderer(context, scene, output, lens, msaa=0) as renderer:
        return renderer.render_depth()


def scene_pinhole(scene: Scene, lens: VirtualLens, output: OutputFormat, *, ctx=None) -> tuple[np.ndarray, np.ndarray]:
    """The pin-hole image (linear) and its depth map (mm) at ``output``'s size, as a shot renders
    them for its plan, its brackets and its digital layers (:meth:`LayerRenderer.render_pinhole`)."""
    with _context_or_own(ctx) as context, LayerRenderer(context, scene, output, lens) as renderer:
        return renderer.render_pinhole(depth=True)


def depth_range_m_of(depth: np.ndarray, scene_name: str = "scene") -> tuple[float, float]:
    """(nearest, farthest) visible depth in metres of a depth map; farthest ``inf`` where the
    background at infinity shows anywhere."""
    finite = depth[np.isfinite(depth)]
    if finite.size == 0:
        raise SceneError(f"scene {scene_name}: no geometry is visible from its camera")
    far = math.inf if finite.size < depth.size else float(finite.max()) / 1000.0
    return float(finite.min()) / 1000.0, far
