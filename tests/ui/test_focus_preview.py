"""Tap-to-focus and the feasibility check, against depth maps and plans made independently."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.errors import InvalidParameterError
from app.optics.lens import OutputFormat, Rig, VirtualLens
from app.optics.plan import plan_layers
from app.ui.focus_preview import check_feasible, focus_from_tap_m, preview_format, visible_depth_range_m


def two_planes(width=200, height=100, near_mm=1000.0, far_mm=3000.0):
    depth = np.full((height, width), far_mm, np.float32)
    depth[:, : width // 2] = near_mm
    return depth


def test_tap_focuses_on_the_surface_under_the_finger():
    depth = two_planes()
    assert focus_from_tap_m(depth, 0.2, 0.5) == pytest.approx(1.0)
    assert focus_from_tap_m(depth, 0.8, 0.5) == pytest.approx(3.0)


def test_tap_on_an_edge_takes_the_majority_not_one_pixel():
    depth = two_planes()
    # Just right of the edge (x = 100): the disc around the finger is mostly the far plane.
    assert focus_from_tap_m(depth, 0.51, 0.5) == pytest.approx(3.0)


def test_tap_on_the_open_sky_focuses_on_the_farthest_surface():
    depth = two_planes()
    depth[:40, :] = np.inf
    assert focus_from_tap_m(depth, 0.3, 0.05) == pytest.approx(3.0)


def test_tap_outside_the_picture_is_refused():
    with pytest.raises(InvalidParameterError):
        focus_from_tap_m(two_planes(), 1.2, 0.5)


def test_visible_range_says_inf_where_the_background_shows():
    depth = two_planes()
    assert visible_depth_range_m(depth) == (1.0, 3.0)
    depth[0, 0] = np.inf
    near, far = visible_depth_range_m(depth)
    assert near == 1.0 and math.isinf(far)


def test_preview_format_keeps_aspect_and_scales_sigma():
    preview = preview_format(OutputFormat(1203, 800, sigma_px=5.0), width_px=480)
    assert preview.width_px == 480 and preview.height_px == round(800 * 480 / 1203)
    assert preview.sigma_px == pytest.approx(5.0 * 480 / 1203)


def test_feasibility_is_the_layer_plan_verdict():
    rig = Rig()
    lens = VirtualLens(85.0, 1.8, 3.0, 36.0)
    for output in (OutputFormat(160, 106), OutputFormat(1203, 800)):
        plan = plan_layers(lens, output, rig, near_m=0.72, far_m=25.0)
        check = check_feasible(lens, output, rig, (0.72, 25.0))
        assert check.feasible == plan.feasible
        assert check.layer_count == len(plan.layers)
    # A long lens wide open with a very near foreground needs more blur than the rig's lens gives.
    assert not check_feasible(lens, OutputFormat(1203, 800), rig, (0.72, 25.0)).feasible


# ------------------------------------------------------------------ the blur preview's rings (issue 12)

def _sphere_before_a_far_wall(size=160, radius_px=60.0, sphere_mm=300.0, front_mm=1000.0):
    """A red sphere (constant colour, depth rising smoothly from ``front_mm`` at its centre to
    ``front_mm + sphere_mm`` at its rim) in front of a light wall at 20 m: the shape on which a
    layered gather rings (the sphere spans several radius nodes)."""
    y, x = np.mgrid[0:size, 0:size] + 0.5
    r = np.hypot(x - size / 2, y - size / 2)
    inside = r < radius_px
    depth = np.full((size, size), 20000.0, np.float32)
    depth[inside] = front_mm + sphere_mm * (1.0 - np.sqrt(1.0 - (r[inside] / radius_px) ** 2))
    red = (0.6, 0.05, 0.03)
    image = np.empty((size, size, 3), np.float32)
    image[:] = (0.9, 0.9, 0.95)
    image[inside] = red
    return image, depth, r, red


@pytest.mark.parametrize("focus_m", [0.8, 0.7, 1.6])   # the sphere behind focus, further behind, in front
def test_blur_preview_keeps_a_smooth_surface_smooth(focus_m):
    from app.colour import linear_to_srgb8
    from app.render.peers import coc_px_from_depth
    from app.ui.focus_preview import blur_preview_srgb8

    image, depth, r, red = _sphere_before_a_far_wall()
    lens = VirtualLens(50.0, 1.8, focus_m, 36.0)
    output = OutputFormat(160, 160, sigma_px=2.0)
    coc = np.abs(coc_px_from_depth(depth, lens, output))
    inside = r < 60.0
    assert coc[inside].max() - coc[inside].min() > 0.7        # the sphere spans several radius nodes
    # Well inside the sphere (beyond the largest disc from its rim) a constant colour blurred by
    # any discs of its own is that colour: the known answer.
    core = r < 60.0 - 6.0
    red8 = linear_to_srgb8(np.array([[red]], np.float32))[0, 0].astype(int)
    # 0–1 code behind focus; up to 3 in front, where the rim is within half a pixel of focus
    # (no blur) and the centre blurred: a blurred and an unblurred disc of one surface meet there.
    seamless = blur_preview_srgb8(image, depth, lens, output).astype(int)
    assert np.abs(seamless[core] - red8).max() <= 3
    # The plain gather (the switch's other side) rings there: light contours of the wall (70–80
    # codes off where it was written; each of its two causes alone leaves 13–25).
    plain = blur_preview_srgb8(image, depth, lens, output, seamless=False).astype(int)
    assert np.abs(plain[core] - red8).max() > 20
