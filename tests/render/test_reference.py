"""The accumulation reference against the thin lens: a fronto-parallel textured plane out of focus
must come out as its sharp image convolved with a disc of eq 3's radius (computed independently
with OpenCV's filter2D and a supersampled disc kernel), and a sharp edge's profile must give that
radius back within 0.3 px."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares

from app.errors import InvalidParameterError
from app.optics import OutputFormat, VirtualLens, coc_radius_mm
from app.optics.units import output_px_from_virtual_mm
from app.render.layers import LayerRenderer, pixel_focal_length_px
from app.render.reference import aperture_samples_mm, pixel_jitter, render_reference
from app.render.scene import Light, Material, Scene, Texture, quad_part
from scripts.make_scenes import smooth_noise

LENS = VirtualLens(50.0, 1.8, 0.8, 23.7)       # focused near, the plane far behind
OUTPUT = OutputFormat(320, 240)
PLANE_M = 3.0
SAMPLES = 256


def expected_radius_px() -> float:
    r_mm = coc_radius_mm(PLANE_M * 1000.0, focal_mm=LENS.focal_mm, aperture_mm=LENS.aperture_mm, focus_mm=LENS.focus_mm)
    return float(output_px_from_virtual_mm(r_mm, LENS, OUTPUT))


def disc_kernel(radius: float, supersample: int = 16) -> np.ndarray:
    """A disc of ``radius`` px, each kernel pixel weighted by the fraction of it inside the disc."""
    half = int(math.ceil(radius)) + 1
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    centres = np.arange(-half, half + 1)
    fine = (centres[:, None] + offsets[None, :]).reshape(-1)
    inside = (fine[:, None] ** 2 + fine[None, :] ** 2) <= radius ** 2
    n = 2 * half + 1
    kernel = inside.reshape(n, supersample, n, supersample).mean(axis=(1, 3))
    return (kernel / kernel.sum()).astype(np.float32)


def psnr(a, b, peak=1.0) -> float:
    return 10.0 * math.log10(peak ** 2 / float(np.mean((np.asarray(a, np.float64) - b) ** 2)))


def textured_plane_scene() -> Scene:
    noise = smooth_noise((256, 256), seed=42, octaves=((8, 1.0), (24, 0.5)))
    rgb = np.stack([noise, noise[::-1], noise[:, ::-1]], axis=-1)
    rgba = np.concatenate([np.round(rgb * 255), np.full((256, 256, 1), 255)], axis=2).astype(np.uint8)
    plane = quad_part((0.0, 0.0, -PLANE_M), 1.2, 1.2,
                      material=Material(unlit=True, base_texture=Texture(rgba, "clamp", "clamp")))
    return Scene.from_meshes([plane], name="textured plane")


def test_radius_is_large_enough_to_measure():
    assert 8.0 < expected_radius_px() < 12.0


def test_out_of_focus_plane_is_the_sharp_image_convolved_with_the_eq3_disc(gl_context):
    scene = textured_plane_scene()
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as renderer:
        sharp, _ = renderer.render_pinhole(depth=False)
        blurred = render_reference(gl_context, scene, LENS, OUTPUT, samples=SAMPLES, renderer=renderer)
    radius = expected_radius_px()
    predicted = cv2.filter2D(sharp, -1, disc_kernel(radius), borderType=cv2.BORDER_REFLECT)
    m = int(math.ceil(radius)) + 3
    interior = (slice(m, -m), slice(m, -m))
    assert psnr(blurred[interior], predicted[interior]) > 60.0          # measured 77.8 dB
    # A wrong radius is clearly worse: the test can tell 0.5 px apart.
    for wrong in (radius - 0.5, radius + 0.5):
        off = cv2.filter2D(sharp, -1, disc_kernel(wrong), borderType=cv2.BORDER_REFLECT)
        assert psnr(blurred[interior], off[interior]) < psnr(blurred[interior], predicted[interior]) - 10.0


def edge_profile(x, x0, radius):
    """Fraction of a disc of ``radius`` centred at ``x`` that lies right of ``x0`` (a blurred step)."""
    d = np.clip((x - x0) / radius, -1.0, 1.0)
    return 0.5 + (d * np.sqrt(1.0 - d * d) + np.arcsin(d)) / math.pi


def test_edge_profile_gives_the_eq3_radius(gl_context):
    black = Material(base_colour=(0.0, 0.0, 0.0, 1.0), unlit=True)
    white = Material(base_colour=(1.0, 1.0, 1.0, 1.0), unlit=True)
    scene = Scene.from_meshes([quad_part((-2.0, 0.0, -PLANE_M), 2.0, 2.0, material=black),
                               quad_part((2.0, 0.0, -PLANE_M), 2.0, 2.0, material=white)], name="edge")
    image = render_reference(gl_context, scene, LENS, OUTPUT, samples=SAMPLES, msaa=0)
    profile = image[60:180, :, 1].mean(axis=0)
    x = np.arange(OUTPUT.width_px) + 0.5
    fit = least_squares(lambda p: edge_profile(x, p[0], p[1]) - profile, x0=(150.0, 5.0))
    x0, radius = fit.x
    assert abs(x0 - OUTPUT.width_px / 2) < 0.2          # the edge sits on the principal point
    assert abs(radius - expected_radius_px()) < 0.3


def test_in_focus_plane_stays_sharp(gl_context):
    scene = textured_plane_scene()
    lens = VirtualLens(50.0, 1.8, PLANE_M, 23.7)
    with LayerRenderer(gl_context, scene, OUTPUT, lens, msaa=0) as renderer:
        sharp, _ = renderer.render_pinhole(depth=False)
        image = render_reference(gl_context, scene, lens, OUTPUT, samples=32, renderer=renderer)
    assert psnr(image, sharp) > 50.0


def test_a_supersampled_reference_integrates_detail_finer_than_a_pixel(gl_context):
    """Unlit stripes one texel wide (nearest filtering: no mip level averages them), 1.37 texels
    to an output pixel, on the in-focus plane (every aperture view sees them alike). A pixel's
    light is the mean over its area: between 0.27 and 0.73 of white here, 0.5 on average. One
    shading sample per pixel gives only black or white; 4 × 4 per pixel gives the area means."""
    stripes = np.zeros((4, 256, 4), np.uint8)
    stripes[:, 1::2, :3] = 255
    stripes[..., 3] = 255
    output = OutputFormat(64, 48)
    lens = VirtualLens(50.0, 1.8, PLANE_M, 23.7)
    half_width_m = 256 / 1.37 / pixel_focal_length_px(lens, output) * PLANE_M / 2
    plane = quad_part((0.0, 0.0, -PLANE_M), half_width_m, half_width_m,
                      material=Material(unlit=True, base_texture=Texture(stripes, "clamp", "clamp", nearest=True)))
    scene = Scene.from_meshes([plane], name="stripes")
    one = render_reference(gl_context, scene, lens, output, samples=4)[8:40, 8:56, 1]
    fine = render_reference(gl_context, scene, lens, output, samples=4, supersample=4)
    assert fine.shape == (48, 64, 3) and fine.dtype == np.float32
    fine = fine[8:40, 8:56, 1]
    assert np.mean(np.abs(one - 0.5) > 0.45) > 0.9                  # black or white
    assert np.abs(fine - 0.5).max() < 0.3                            # measured 0.25
    assert abs(float(fine.mean()) - 0.5) < 0.02
    with pytest.raises(InvalidParameterError):
        render_reference(gl_context, scene, lens, output, samples=4, supersample=0)
    with pytest.raises(InvalidParameterError):
        render_reference(gl_context, scene, lens, output, samples=4, supersample=2, margin=0.1)


def rough_stripes_scene(lens: VirtualLens, output: OutputFormat) -> Scene:
    """A metal plane in focus whose roughness alternates 0.3 / 0.9 in stripes one texel wide,
    1.37 texels to an output pixel, lit by a point light at the lens: its highlight is the mean of
    a narrow and a wide lobe over each pixel, which no single lobe of a mip level's averaged
    roughness gives (the nonlinearity that made night-street's reference depend on its
    resolution)."""
    mr = np.zeros((64, 256, 4), np.uint8)
    mr[..., 1] = round(0.3 * 255)
    mr[:, 1::2, 1] = round(0.9 * 255)
    mr[..., 2:] = 255                                   # metallic, opaque
    half_width_m = 256 / 1.37 / pixel_focal_length_px(lens, output) * PLANE_M / 2
    plane = quad_part((0.0, 0.0, -PLANE_M), half_width_m, half_width_m,
                      material=Material(metallic=1.0, roughness=1.0, metallic_roughness_texture=Texture(mr, "clamp", "clamp")))
    return Scene.from_meshes([plane], lights=[Light("point", intensity=20.0)], ambient_linear=(0, 0, 0),
                             environment="uniform", name="rough stripes")


def test_a_jittered_reference_averages_shading_over_each_pixel(gl_context):
    """Against the same plane rendered at 32 × the pixels (isotropic filtering, one view: f/22
    makes the aperture irrelevant) and area-averaged down, computed independently of the jitter:
    256 jittered views agree within 1 % RMS of the highlight's mean (measured 0.4 %), where one
    sample per pixel, shaded from the mip level's averaged roughness, is off by half (measured
    56 %). The plain render does not gain from more views (they sample the same point)."""
    lens, output = VirtualLens(50.0, 22.0, PLANE_M, 23.7), OutputFormat(64, 48)
    scene = rough_stripes_scene(lens, output)
    fine = OutputFormat(64 * 32, 48 * 32)
    with LayerRenderer(gl_context, scene, fine, lens, anisotropic=False) as renderer:
        truth = render_reference(gl_context, scene, lens, fine, samples=1, renderer=renderer)
    truth = cv2.resize(truth, (64, 48), interpolation=cv2.INTER_AREA)[4:44, 4:60]
    jittered = render_reference(gl_context, scene, lens, output, samples=256, jitter=True)
    assert jittered.shape == (48, 64, 3) and jittered.dtype == np.float32
    plain = render_reference(gl_context, scene, lens, output, samples=4)

    def rms_relative(image):
        return float(np.sqrt(np.mean((image[4:44, 4:60] - truth) ** 2)) / truth.mean())

    assert truth.max() > 10.0                                       # a highlight well above white
    assert rms_relative(jittered) < 0.01
    assert rms_relative(plain) > 0.3
    with pytest.raises(InvalidParameterError):
        with LayerRenderer(gl_context, scene, output, lens) as renderer:
            render_reference(gl_context, scene, lens, output, samples=4, jitter=True, renderer=renderer)
    with pytest.raises(InvalidParameterError):
        render_reference(gl_context, scene, lens, output, samples=4, jitter=True, supersample=2)


def test_a_finer_texture_footprint_needs_isotropic_filtering(gl_context):
    """The mip bias that ``texture_footprint`` sets shows only without anisotropic filtering
    (llvmpipe ignores it where it filters this elongated footprint anisotropically: the jittered
    reference turns anisotropy off for that reason)."""
    lens, output = VirtualLens(50.0, 22.0, PLANE_M, 23.7), OutputFormat(64, 48)
    scene = rough_stripes_scene(lens, output)

    def render(**kwargs):
        with LayerRenderer(gl_context, scene, output, lens, **kwargs) as renderer:
            return render_reference(gl_context, scene, lens, output, samples=1, renderer=renderer)

    coarse, fine = render(anisotropic=False), render(anisotropic=False, texture_footprint=1 / 8)
    assert abs(float(fine.mean()) / float(coarse.mean()) - 1.0) > 0.05          # measured 11.6 %
    with pytest.raises(InvalidParameterError):
        render(texture_footprint=1 / 128)


def test_pixel_jitter_is_deterministic_and_spread_over_the_pixel():
    offsets = pixel_jitter(256)
    np.testing.assert_array_equal(offsets, pixel_jitter(256))
    assert offsets.shape == (256, 2) and offsets.min() >= -0.5 and offsets.max() < 0.5
    # Low discrepancy: every cell of an 8 × 8 grid over the pixel holds 4 ± 1 of the 256 points.
    counts = np.histogram2d(offsets[:, 0], offsets[:, 1], bins=8, range=[[-0.5, 0.5], [-0.5, 0.5]])[0]
    assert counts.min() >= 3 and counts.max() <= 5
    assert np.abs(offsets.mean(axis=0)).max() < 0.01
    assert not np.array_equal(pixel_jitter(64, seed=3), pixel_jitter(64))
    with pytest.raises(InvalidParameterError):
        pixel_jitter(0)


def test_aperture_samples_are_deterministic_and_fill_the_disc():
    a = aperture_samples_mm(13.9, 512)
    np.testing.assert_array_equal(a, aperture_samples_mm(13.9, 512))
    r = np.hypot(a[:, 0], a[:, 1])
    assert r.max() <= 13.9 and r.max() > 13.8
    # Equal-area strata: the mean of a uniform disc is its centre, mean r^2 is R^2 / 2.
    assert np.abs(a.mean(axis=0)).max() < 0.05
    assert np.mean(r ** 2) == pytest.approx(13.9 ** 2 / 2, rel=1e-3)
    assert not np.array_equal(aperture_samples_mm(13.9, 64, seed=3), aperture_samples_mm(13.9, 64))
    with pytest.raises(InvalidParameterError):
        aperture_samples_mm(13.9, 0)


def test_progress_is_reported(gl_context):
    calls = []
    render_reference(gl_context, textured_plane_scene(), LENS, OutputFormat(32, 24), samples=5, msaa=0,
                     progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k, 5) for k in range(1, 6)]
