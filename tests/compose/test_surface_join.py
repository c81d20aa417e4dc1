"""The additive join of a surface's slices (issue 12, σ halving; app.compose.surface_join), on
cases with analytic answers: a textured surface cut into slices narrower than the blur, each slice
blurred by the same disc, is exactly the blurred surface when joined (blur is linear and the
slices partition the surface), where eq 22's "over" lets the front slices weigh more."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.compose.blending import IncrementalCompositor, normalise
from app.compose.surface_join import SurfaceJoin
from app.errors import InvalidParameterError
from app.shoot.fidelity import disc_kernel

H, W = 60, 90
INNER = (slice(12, -12), slice(12, -12))       # beyond the blur's reach of the image border


def textured_surface(seed=3):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.05, 1.0, size=(H, W, 3)).astype(np.float32)


def blurred(image, radius):
    if radius < 0.5:
        return image
    return cv2.filter2D(image, -1, disc_kernel(radius), borderType=cv2.BORDER_REPLICATE)


def sliced(colour, width_px, radii):
    """(premultiplied colour, alpha) of each horizontal band of ``width_px`` rows, front (top) first,
    band k blurred by ``radii[k]``."""
    layers = []
    for k, y0 in enumerate(range(0, H, width_px)):
        own = np.zeros((H, W), np.float32)
        own[y0:y0 + width_px] = 1.0
        r = radii[min(k, len(radii) - 1)]
        layers.append((blurred(colour * own[..., None], r), blurred(own, r)))
    return layers


def blend(layers, *, join: bool, cover=None):
    out = IncrementalCompositor(H, W)
    joined = SurfaceJoin(H, W)
    for n, (colour, alpha) in enumerate(layers):
        mask = None if n == 0 else np.ones((H, W), np.float32)
        if join:
            joined.before(out.colour, out.alpha, mask, cover)
        out.add(colour, alpha)
        if join:
            joined.after(out.colour, out.alpha, colour, alpha)
    return joined.closed(out.colour, out.alpha) if join else (out.colour, out.alpha)


@pytest.mark.parametrize("width_px", [2, 3, 7])
def test_slices_narrower_than_the_blur_join_into_the_blurred_surface(width_px):
    surface = textured_surface()
    truth = blurred(surface, 4.0)
    layers = sliced(surface, width_px, [4.0])
    colour, alpha = blend(layers, join=True)
    np.testing.assert_allclose(alpha[INNER], 1.0, atol=1e-5)
    np.testing.assert_allclose(colour[INNER], truth[INNER], atol=1e-5)
    # "Over" of the same layers: cracks, and the front slices weigh more.
    over_colour, over_alpha = blend(layers, join=False)
    assert float(np.max(1.0 - over_alpha[INNER])) > 0.05
    assert float(np.max(np.abs(normalise(over_colour, over_alpha) - truth)[INNER])) > 0.02


def test_a_sharp_slice_beside_a_blurred_one_leaves_no_crack_where_the_surface_is_solid():
    # The front band unblurred, the back one blurred by 2 px: their sum falls short of 1 at the
    # seam (a crack); where the surface covers the disc (cover 1) the join closes it.
    surface = np.full((H, W, 3), 0.4, np.float32)
    layers = sliced(surface, 30, [0.0, 2.0])
    _, open_alpha = blend(layers, join=True, cover=np.zeros((H, W), np.float32))
    assert float(np.min(open_alpha[INNER])) < 0.9
    colour, alpha = blend(layers, join=True, cover=np.ones((H, W), np.float32))
    np.testing.assert_allclose(alpha[INNER], 1.0, atol=1e-5)
    np.testing.assert_allclose(normalise(colour, alpha)[INNER], 0.4, atol=1e-5)


def test_an_opaque_front_slice_keeps_its_colour_and_a_nearer_occluder_its_share():
    # An occluder (not joined) of coverage 0.3, then a surface slice opaque here, then a joined
    # slice that would add more: the front slice keeps its share, the occluder its 0.3.
    acc = IncrementalCompositor(1, 1)
    joined = SurfaceJoin(1, 1)
    layers = [((0.3, 0.0, 0.0), 0.3, None), ((0.0, 0.7, 0.0), 1.0, None), ((0.0, 0.0, 0.5), 0.5, np.ones((1, 1)))]
    for colour, alpha, mask in layers:
        joined.before(acc.colour, acc.alpha, mask)
        pair = np.asarray(colour, np.float32).reshape(1, 1, 3), np.full((1, 1), alpha, np.float32)
        acc.add(*pair)
        joined.after(acc.colour, acc.alpha, *pair)
    np.testing.assert_allclose(acc.alpha, 1.0, atol=1e-6)
    np.testing.assert_allclose(acc.colour[0, 0], (0.3, 0.7 * 0.7, 0.0), atol=1e-6)


def test_without_masks_the_join_is_the_plain_blend():
    surface = textured_surface(5)
    layers = sliced(surface, 5, [1.0, 2.0, 3.0])
    out = IncrementalCompositor(H, W)
    joined = SurfaceJoin(H, W)
    for colour, alpha in layers:
        joined.before(out.colour, out.alpha, None)
        out.add(colour, alpha)
        joined.after(out.colour, out.alpha, colour, alpha)
    reference = blend(layers, join=False)
    np.testing.assert_array_equal(out.colour, reference[0])
    np.testing.assert_array_equal(out.alpha, reference[1])


def test_a_mask_of_the_wrong_size_is_refused():
    joined = SurfaceJoin(4, 5)
    with pytest.raises(InvalidParameterError, match="surface-join mask"):
        joined.before(np.zeros((4, 5, 3), np.float32), np.zeros((4, 5), np.float32), np.ones((5, 4)))
