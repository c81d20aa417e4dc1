"""Issue 11, class 3 (renderer side): sizes the renderer cannot do are refused before anything is
allocated, from the context's GL limits and the render-target memory estimate; absurd finite lens
and output values are refused where the lens and the output are made."""

from __future__ import annotations

import resource

import pytest

from app.errors import InvalidParameterError
from app.optics import OutputFormat, VirtualLens
from app.render import layers
from app.render.layers import LayerRenderer, check_render_size, max_image_side_px
from app.render.scene import load_scene


def _rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


@pytest.mark.parametrize("size, msaa, words", [
    ((8192, 8192), 4, "MiB of render targets with 4x MSAA"),
    ((8192, 8192), 0, "MiB of render targets"),
    ((2731, 2731), 4, "render targets"),
])
def test_sizes_beyond_the_memory_budget_are_refused_before_allocating(gl_context, size, msaa, words):
    scene = load_scene("room-spheres")
    before = _rss()
    with pytest.raises(InvalidParameterError, match=words) as caught:
        LayerRenderer(gl_context, scene, OutputFormat(*size), VirtualLens(50, 2.8, 2.0, 36.0), msaa=msaa)
    assert "\n" not in str(caught.value)
    assert _rss() - before < 64 * 2**20          # nothing of the ~GB it asked for was allocated


def test_the_largest_side_comes_from_the_gl_limits(gl_context):
    side = max_image_side_px(gl_context)
    assert side == min(gl_context.info["GL_MAX_TEXTURE_SIZE"], gl_context.info["GL_MAX_RENDERBUFFER_SIZE"])
    with pytest.raises(InvalidParameterError, match=f"larger than this GPU can render \\({side} px a side"):
        check_render_size(gl_context, (side + 1, 16), 0)
    check_render_size(gl_context, (2730, 2730), 4)          # at the memory budget: allowed
    assert 2730 * 2730 * layers.TARGET_BYTES_PER_PX[4] <= layers.MAX_TARGET_BYTES


@pytest.mark.parametrize("make, words", [
    (lambda: VirtualLens(1e-300, 2.8, 2.0), "focal_mm"),
    (lambda: VirtualLens(50, 1e308, 2.0), "f_number"),
    (lambda: VirtualLens(50, 2.8, 2.0, sensor_width_mm=1e9), "sensor_width_mm"),
    (lambda: VirtualLens(50, 2.8, 1e300), "focus_m = 1e\\+300 m is beyond"),
    (lambda: OutputFormat(1203, 800, sigma_px=1e308), "sigma_px"),
    (lambda: OutputFormat(1203, 800, sigma_px=1e-9), "sigma_px"),
])
def test_absurd_finite_values_are_refused(make, words):
    with pytest.raises(InvalidParameterError, match=words):
        make()
