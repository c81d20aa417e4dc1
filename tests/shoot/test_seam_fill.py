"""Issue 12 (σ halving): what each extra layer added, on synthetic cases with known answers.

An ideal layered render (the renderer's exact layers, a disc blur of each layer's centre COC, eq 22
blending; no camera) against the thin-lens accumulation reference:

- a closed box cut by a seam in front of a far wall (``hide_interiors``): clipping the box's front
  at the back layer's front end uncovers its inside, which then stands in front of the wall and
  shows through the box's blurred edge (the wall behind the box is what the lens sees there);
- a floor crossing many seams in front of a bright sky (``seam_fill``): the "over" of two blurred
  slices of one surface leaves a crack ``α_front α_back`` at each seam, which the sky fills;
- thin bars near a seam in front of a wall (nothing crosses the seam): the seam fill draws
  nothing, so it cannot double-count them;
- the masks themselves against an analytic ramp;
- a striped floor whose slices are narrower than the blur (σ a quarter pixel, ``surface_join``):
  "over" lets each front slice weigh more than its share of the disc, the join adds the slices;
- the punched fill: the back layer shows nothing where the front slice is, not even the sky.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.colour import linear_to_srgb8
from app.errors import InvalidParameterError
from app.optics import OutputFormat, Rig, VirtualLens, distance_of_layer_mm, plan_layers
from app.optics.seams import crossing_pixels
from app.render.layers import LayerRenderer
from app.render.reference import render_reference
from app.render.scene import Material, Scene, quad_part
from tests.shoot.layer_exact import ideal_layered
from app.shoot.fidelity import FidelityOptions, SeamFill, plan_for_scene, seam_fill_mask

LENS = VirtualLens(50.0, 1.8, 1.45, 23.7)
OUTPUT = OutputFormat(200, 140, sigma_px=1.0, ldot=0.25)


def psnr8(a, b):
    d = linear_to_srgb8(np.clip(a, 0, 1)).astype(float) - linear_to_srgb8(np.clip(b, 0, 1)).astype(float)
    return 10 * math.log10(255 ** 2 / np.mean(d ** 2))


def metres_of_layer(layer: float, sigma_mm: float) -> float:
    optics = dict(focal_mm=LENS.focal_mm, aperture_mm=LENS.aperture_mm, focus_mm=LENS.focus_mm, sigma_mm=sigma_mm)
    return float(distance_of_layer_mm(layer, **optics)) / 1000.0


def box_parts(centre, half, material):
    """A closed box: six quads, normals outward."""
    c = np.asarray(centre, float)
    x, y, z = np.eye(3)
    faces = []
    for axis, (a, b) in ((x, (y, z)), (y, (z, x)), (z, (x, y))):
        k = int(np.argmax(axis))
        for sign in (1.0, -1.0):
            u, v = (a, b) if sign > 0 else (b, a)       # cross(u, v) = sign · axis: outward
            centre_face = c + sign * half[k] * axis
            faces.append(quad_part(centre_face, half[int(np.argmax(u))], half[int(np.argmax(v))], material=material,
                                   axes=(u, v)))
    return faces


def test_box_faces_point_outward():
    parts = box_parts((0.0, 0.0, -2.0), (0.1, 0.2, 0.3), Material())
    for part in parts:
        outward = part.positions.mean(axis=0) - np.array([0.0, 0.0, -2.0])
        assert float(part.normals[0] @ outward) > 0


@pytest.fixture
def plan_sigma_mm():
    return plan_layers(LENS, OUTPUT, Rig(), near_m=1.0).sigma_mm


def test_a_box_cut_by_a_seam_shows_the_wall_behind_it_not_its_inside(gl_context, plan_sigma_mm):
    # Front face at layer -4.3, back face at -2.8 (seams at -3.5 in between); wall at layer 3.
    front_m, back_m = metres_of_layer(-4.3, plan_sigma_mm), metres_of_layer(-2.8, plan_sigma_mm)
    wall_m = metres_of_layer(3.0, plan_sigma_mm)
    box = Material(base_colour=(0.9, 0.8, 0.3, 1.0), unlit=True)
    wall = Material(base_colour=(0.05, 0.1, 0.4, 1.0), unlit=True)
    half_depth = (back_m - front_m) / 2
    parts = box_parts((0.0, 0.0, -(front_m + half_depth)), (0.04, 0.04, half_depth), box)
    parts.append(quad_part((0.0, 0.0, -wall_m), 20.0, 20.0, material=wall))
    scene = Scene.from_meshes(parts, name="box at a seam")
    plan = plan_for_scene(scene, LENS, OUTPUT, Rig(), FidelityOptions(), ctx=gl_context)
    reference = render_reference(gl_context, scene, LENS, OUTPUT, samples=128)
    before = psnr8(ideal_layered(gl_context, scene, plan, LENS, fill=False, hide=False), reference)
    after = psnr8(ideal_layered(gl_context, scene, plan, LENS, fill=False, hide=True), reference)
    # Measured 46.9 -> 55.2 dB.
    assert after > before + 5.0, (before, after)


def test_a_floor_crossing_seams_has_no_cracks(gl_context, plan_sigma_mm):
    # A dark floor from layer -6 to layer 4 below the lens, under a bright sky: every seam crosses it.
    near_m, far_m = metres_of_layer(-6.0, plan_sigma_mm), metres_of_layer(4.0, plan_sigma_mm)
    floor = Material(base_colour=(0.15, 0.12, 0.1, 1.0), unlit=True)
    depth = (far_m - near_m) / 2
    parts = [quad_part((0.0, -0.12, -(near_m + depth)), 1.0, depth, material=floor,
                       axes=((1.0, 0.0, 0.0), (0.0, 0.0, -1.0)))]
    scene = Scene.from_meshes(parts, background_linear=(0.9, 0.9, 0.95), name="floor")
    plan = plan_for_scene(scene, LENS, OUTPUT, Rig(), FidelityOptions(), near_m=near_m * 0.98, far_m=math.inf,
                          ctx=gl_context)
    assert len(plan.layers) >= 8
    reference = render_reference(gl_context, scene, LENS, OUTPUT, samples=128)
    before = psnr8(ideal_layered(gl_context, scene, plan, LENS, fill=False, hide=True), reference)
    after = psnr8(ideal_layered(gl_context, scene, plan, LENS, fill=True, hide=True), reference)
    # Measured 27.5 -> 39.3 dB.
    assert after > before + 6.0, (before, after)


def test_thin_bars_near_a_seam_get_no_fill(gl_context, plan_sigma_mm):
    bar_m, wall_m = metres_of_layer(2.4, plan_sigma_mm), metres_of_layer(3.9, plan_sigma_mm)
    bar = Material(base_colour=(0.9, 0.85, 0.8, 1.0), unlit=True)
    wall = Material(base_colour=(0.05, 0.08, 0.12, 1.0), unlit=True)
    parts = [quad_part((x, 0.0, -bar_m), 0.002, 0.5, material=bar) for x in np.linspace(-0.12, 0.12, 7)]
    parts.append(quad_part((0.0, 0.0, -wall_m), 20.0, 20.0, material=wall))
    scene = Scene.from_meshes(parts, name="thin bars")
    plan = plan_for_scene(scene, LENS, OUTPUT, Rig(), FidelityOptions(), near_m=1.0, far_m=math.inf, ctx=gl_context)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
        masks = SeamFill(renderer, plan)
        assert all(masks.mask_for(layer) is None for layer in plan.layers)
        # Nothing hidden either: open quads whose fronts the pin-hole sees.
        for layer in plan.layers:
            plain = renderer.render_layer(plan, layer, encode=False)
            hidden = renderer.render_layer(plan, layer, encode=False, hide_interiors=True)
            np.testing.assert_array_equal(plain[0], hidden[0])


def test_crossing_pixels_and_the_fill_mask_on_a_ramp():
    # Continuous layer rising 0.1 per column: the boundary 2.5 lies between columns 25 and 26.
    layer_map = np.tile(np.arange(60) * 0.1, (20, 1))
    crossing = crossing_pixels(layer_map, 2.5)
    assert set(np.flatnonzero(crossing.any(axis=0))) == {24, 25} or set(np.flatnonzero(crossing.any(axis=0))) == {25, 26}
    mask = seam_fill_mask(layer_map, 2.5, reach_px=5.0)
    columns = np.flatnonzero(mask.all(axis=0))
    assert columns.min() >= 18 and columns.max() <= 33 and columns.size >= 10
    # A jump (a thin object before a far wall) is not a crossing.
    step = np.where(np.arange(60) < 30, 2.3, 4.0)[None, :].repeat(20, axis=0)
    assert not crossing_pixels(step, 2.5).any()
    assert not seam_fill_mask(step, 2.5, reach_px=5.0).any()


def test_a_fill_mask_of_the_wrong_size_is_refused(gl_context):
    scene = Scene.from_meshes([quad_part((0.0, 0.0, -2.0), 1.0, 1.0)], name="quad")
    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=1.0)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
        with pytest.raises(InvalidParameterError, match="fill_mask must be 140x200"):
            renderer.render_layer(plan, plan.layers[1], fill_mask=np.ones((10, 10), bool))


def striped_floor(near_m, far_m, stripes):
    """A floor from ``near_m`` to ``far_m`` below the lens in ``stripes`` bands of alternating
    light and dark (one continuous surface, textured along its depth), under a bright sky."""
    light = Material(base_colour=(0.6, 0.5, 0.35, 1.0), unlit=True)
    dark = Material(base_colour=(0.08, 0.07, 0.06, 1.0), unlit=True)
    edges = np.geomspace(near_m, far_m, stripes + 1)
    parts = [quad_part((0.0, -0.12, -(a + b) / 2), 1.0, (b - a) / 2, material=light if n % 2 else dark,
                       axes=((1.0, 0.0, 0.0), (0.0, 0.0, -1.0)))
             for n, (a, b) in enumerate(zip(edges[:-1], edges[1:]))]
    return Scene.from_meshes(parts, background_linear=(0.9, 0.9, 0.95), name="striped floor")


#: σ a quarter pixel: a floor's slices (a quarter layer each) are a few rows high, narrower than
#: the blur of the layers around them (2-4 px).
FINE_OUTPUT = OutputFormat(200, 140, sigma_px=0.25, ldot=0.25)


def test_a_floor_whose_slices_are_narrower_than_the_blur_joins_them(gl_context):
    sigma_mm = plan_layers(LENS, FINE_OUTPUT, Rig(), near_m=1.0).sigma_mm
    near_m = metres_of_layer(-14.0, sigma_mm)
    far_m = metres_of_layer(14.0, sigma_mm)
    scene = striped_floor(near_m, far_m, stripes=8)
    reference = render_reference(gl_context, scene, LENS, FINE_OUTPUT, samples=128)
    # σ 0.25 px at 200 px wide is 1.5 px at 1203: joined by default; the fill only with the rule off.
    assert FidelityOptions().joins_surfaces(FINE_OUTPUT)
    fill_only = FidelityOptions(surface_join=False, surface_join_below_sigma_px=0.0)
    filled = plan_for_scene(scene, LENS, FINE_OUTPUT, Rig(), fill_only, near_m=near_m * 0.98,
                            far_m=math.inf, ctx=gl_context)
    joined = plan_for_scene(scene, LENS, FINE_OUTPUT, Rig(), FidelityOptions(surface_join=True), near_m=near_m * 0.98,
                            far_m=math.inf, ctx=gl_context)
    assert len(joined.layers) >= 20
    assert all(layer.dissolve_layers in (None, 0.0) for layer in joined.layers)     # clean cuts
    over = psnr8(ideal_layered(gl_context, scene, filled, LENS, fill=True, hide=True), reference)
    added = psnr8(ideal_layered(gl_context, scene, joined, LENS, join=True, hide=True), reference)
    # Measured 31.3 (fill, "over") -> 35.3 dB (join).
    assert added > over + 3.0, (over, added)


def test_a_punched_fill_hides_what_lies_behind_the_front_slice_and_adds_nothing(gl_context, plan_sigma_mm):
    near_m, far_m = metres_of_layer(-6.0, plan_sigma_mm), metres_of_layer(4.0, plan_sigma_mm)
    scene = striped_floor(near_m, far_m, stripes=10)
    plan = plan_for_scene(scene, LENS, OUTPUT, Rig(), FidelityOptions(surface_join=True), near_m=near_m * 0.98,
                          far_m=math.inf, ctx=gl_context)
    farthest = plan.layers[-1]
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
        mask = SeamFill(renderer, plan).mask_for(farthest)
        assert mask is not None
        plain = renderer.render_layer(plan, farthest, ((0, 0, 0), (1, 1, 1)), encode=False)
        punched = renderer.render_layer(plan, farthest, ((0, 0, 0), (1, 1, 1)), encode=False, fill_mask=mask,
                                        fill_punch=True)
        depth = renderer.render_depth()
    alpha = 1.0 - (punched[1] - punched[0]).mean(axis=2)
    # The previous layer's floor (the fill draws that layer's depths only), the sky behind it.
    # Pixels cut by an edge (4× multisampling) left out: a pixel away from them by one.
    front = mask & (depth < farthest.front_mm) & (depth >= plan.layers[-2].front_mm)
    front = cv2.erode(front.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert front.sum() > 50
    np.testing.assert_allclose(alpha[front], 0.0, atol=1e-6)
    np.testing.assert_allclose(punched[0][front], 0.0, atol=1e-6)
    # Without the sky behind it the plain layer is opaque there; elsewhere nothing changed.
    assert float(np.min(1.0 - (plain[1] - plain[0]).mean(axis=2)[front])) > 0.99
    np.testing.assert_array_equal(punched[0][~mask], plain[0][~mask])
