"""Scene-aware seams (issue 12, item 1) on synthetic layer maps with known answers: a thin object
just behind the default seam, a continuous floor across it, a depth gap within the tolerance, the
COC-error bound, and the plan built from a depth map."""

from __future__ import annotations

import numpy as np
import pytest

from app.errors import InvalidParameterError
from app.optics import OutputFormat, Rig, VirtualLens, distance_of_layer_mm, plan_layers
from app.optics.seams import GUARD_LAYERS, choose_seams, max_coc_error_layers

LDOT = 0.25


def thin_bars_over_background(bar_layer=0.55, background_layer=2.0, shape=(60, 80)):
    """Vertical bars one pixel wide at ``bar_layer`` in front of a far background."""
    layer_map = np.full(shape, background_layer)
    layer_map[:, 10::12] = bar_layer
    return layer_map


def test_a_thin_object_behind_the_seam_gets_a_clean_cut_off_it():
    seams = choose_seams(thin_bars_over_background(0.55), [0, 1, 2], ldot=LDOT, tolerance=0.25)
    first = seams[0]
    # Eq 6 would dissolve the bars into layers 0 and 1 (0.55 is in [0.5, 0.75)): drawn twice.
    assert first.dissolve == 0.0 and first.crossing_pairs == 0
    assert abs(first.position - 0.55) > GUARD_LAYERS            # not through the bars
    assert abs(first.position - 0.5) <= 0.25
    assert "clean cut" in first.reason


def test_a_floor_crossing_the_seam_keeps_the_dissolve_or_is_cut_cleanly_when_asked():
    rows = np.linspace(-1.0, 2.0, 90)[:, None] * np.ones((1, 40))   # continuous in depth
    cut = choose_seams(rows, [-1, 0, 1, 2], ldot=LDOT, tolerance=0.25, dissolve=False)
    dissolved = choose_seams(rows, [-1, 0, 1, 2], ldot=LDOT, tolerance=0.25)
    for clean, seam in zip(cut, dissolved):
        assert seam.dissolve == LDOT and seam.crossing_pairs > 0
        assert "dissolve kept" in seam.reason
        # Uniform density: no candidate is better than eq 6's own boundary.
        assert seam.position == pytest.approx(seam.nominal, abs=0.011)
        # Without the dissolve the same boundary, cut cleanly: the shot's seam fill closes the crack.
        assert clean.position == seam.position and clean.crossing_pairs == seam.crossing_pairs
        assert clean.dissolve == 0.0 and "clean cut (the seam fill closes its crack)" in clean.reason
    # Where the shot adds the slices of crossing surfaces (surface_join), every crossed seam is a
    # clean cut, and the plan says why, even with the dissolve asked for (ldot as eq 6's).
    for joined in choose_seams(rows, [-1, 0, 1, 2], ldot=LDOT, tolerance=0.25, joined=True):
        assert joined.dissolve == 0.0 and joined.crossing_pairs > 0
        assert "slices are added in the blend" in joined.reason and "dissolve kept" not in joined.reason


def test_a_bulb_before_a_far_wall_is_not_one_surface_with_it():
    """Far from the lens half a layer is metres: a bulb at 7.7 m before a wall at 12 m (holiday's
    lights) differ by 0.34 layers only. In layer units alone they are one surface "crossing" the
    seam between them; with the layer of infinity the pair's depths differ by 56 % (eq 4: 1/u is
    linear in the layer), and the bulb is a silhouette: the seam is a clean cut, and the seam fill
    has nothing to repeat there. A floor receding to the same depths stays one surface."""
    from app.optics.seams import crossing_pixels, surface_continuity

    infinity = 3.28                                     # holiday's layer of infinity (50 mm f/1.8)

    def layer_at(u_m):                                  # eq 4 with 1/u ∝ L − l: l = L − c / u
        return infinity - (infinity - 2.34) * 7.7 / u_m

    wall = np.full((40, 60), layer_at(12.0))
    wall[18:21, 28:31] = layer_at(7.7)                  # a 3 px bulb
    assert layer_at(12.0) - layer_at(7.7) == pytest.approx(0.34, abs=0.01)
    by_layers = choose_seams(wall, [2, 3], ldot=LDOT, tolerance=0.0)[0]
    by_depth = choose_seams(wall, [2, 3], ldot=LDOT, tolerance=0.0, layer_of_infinity=infinity)[0]
    assert by_layers.crossing_pairs == 12 and by_layers.dissolve == LDOT
    assert by_depth.crossing_pairs == 0 and by_depth.dissolve == 0.0
    assert not crossing_pixels(wall, 2.5, continuity=surface_continuity(wall, infinity)).any()
    # A floor from 7 m to 12 m over 40 rows (at most 1.5 % a row): continuous, crossing at 2.5.
    floor = np.repeat(layer_at(np.linspace(7.0, 12.0, 40))[:, None], 20, axis=1)
    down, right = surface_continuity(floor, infinity)
    assert down.all() and right.all()
    assert choose_seams(floor, [2, 3], ldot=LDOT, tolerance=0.0, layer_of_infinity=infinity)[0].crossing_pairs > 0
    # A floor seen at a grazing angle up to its horizon: near it a row's step is most of the
    # distance (100 % to 10 % here), but the layer is affine in the image (a plane), step after
    # step the same: one surface still.
    grazing = np.repeat((infinity - 0.02 * np.arange(20, 0, -1))[:, None], 10, axis=1)
    down, right = surface_continuity(grazing, infinity)
    assert down.all() and right.all()


def _continuity_by_arrays(layer_map, layer_of_infinity=None):
    """The array-expression form of :func:`app.optics.seams.surface_continuity` (what the compiled
    kernel replaced), as the independent reference."""
    from app.optics.seams import CONTINUED_STEP_SHARE, CONTINUOUS_DEPTH_RATIO, CONTINUOUS_JUMP_LAYERS

    def continuous(steps, far, axis):
        jump = np.abs(steps)
        ok = jump < CONTINUOUS_JUMP_LAYERS
        if layer_of_infinity is None:
            return ok
        relative = jump < CONTINUOUS_DEPTH_RATIO * (float(layer_of_infinity) - far)
        before, after = np.full(steps.shape, np.inf), np.full(steps.shape, np.inf)
        lead, trail = [slice(None)] * 2, [slice(None)] * 2
        lead[axis], trail[axis] = slice(1, None), slice(None, -1)
        before[tuple(lead)] = np.abs(np.diff(steps, axis=axis))
        after[tuple(trail)] = np.abs(np.diff(steps, axis=axis))
        return ok & (relative | (np.fmin(before, after) <= CONTINUED_STEP_SHARE * jump))

    with np.errstate(invalid="ignore"):
        return (continuous(layer_map[1:, :] - layer_map[:-1, :], np.maximum(layer_map[1:, :], layer_map[:-1, :]), 0),
                continuous(layer_map[:, 1:] - layer_map[:, :-1], np.maximum(layer_map[:, 1:], layer_map[:, :-1]), 1))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("infinity", [None, 3.28])
def test_surface_continuity_is_the_array_expressions_answer(dtype, infinity):
    """On maps with planes (steps repeated along a line), jumps, NaN and inf, in both float types
    and down to 1- and 2-pixel lines, the compiled kernel says what the array expressions say."""
    from app.optics.seams import surface_continuity

    rng = np.random.default_rng(11)
    planes = np.add.outer(np.linspace(-1.0, 3.2, 70), np.linspace(0.0, 0.3, 90))
    noisy = planes + rng.normal(0.0, 0.05, planes.shape) * (rng.uniform(size=planes.shape) < 0.3)
    noisy[rng.uniform(size=planes.shape) < 0.05] += rng.uniform(-1.0, 1.0)
    noisy[rng.uniform(size=planes.shape) < 0.03] = np.nan
    noisy[rng.uniform(size=planes.shape) < 0.03] = np.inf
    for layer_map in (noisy, planes, noisy[:1], noisy[:, :1], noisy[:2, :2], noisy[:3]):
        layer_map = np.ascontiguousarray(layer_map, dtype)
        got = surface_continuity(layer_map, infinity)
        want = _continuity_by_arrays(layer_map, infinity)
        for g, e in zip(got, want):
            assert g.shape == e.shape and g.dtype == bool
            assert np.array_equal(g, e)
    assert want[0].any() and not want[0].all()          # the test map has both kinds of pair


def test_the_seam_moves_into_a_depth_gap_within_the_tolerance():
    # A continuous surface from layer 0.0 to 0.62, then a depth jump to one from 1.2 to 1.4: at
    # 0.5 the first surface crosses; in the gap (0.62, 1.2) nothing does (the jump is an edge).
    top = np.linspace(0.0, 0.62, 30)[:, None] * np.ones((1, 20))
    bottom = np.linspace(1.2, 1.4, 30)[:, None] * np.ones((1, 20))
    layer_map = np.vstack([top, bottom])
    wide = choose_seams(layer_map, [0, 1], ldot=LDOT, tolerance=0.25)[0]
    assert 0.62 + GUARD_LAYERS <= wide.position <= 0.75 and wide.dissolve == 0.0
    # With no tolerance the seam stays where eq 6 puts it, dissolve and all.
    fixed = choose_seams(layer_map, [0, 1], ldot=LDOT, tolerance=0.0)[0]
    assert fixed.position == 0.5 and fixed.dissolve == LDOT


@pytest.mark.parametrize("tolerance", [0.0, 0.1, 0.25, 0.5])
def test_the_coc_error_stays_within_the_stated_bound(tolerance):
    rng = np.random.default_rng(3)
    layer_map = rng.uniform(-2.5, 3.49, size=(50, 50))
    layer_map[rng.uniform(size=layer_map.shape) < 0.3] = 0.62    # clutter near a seam
    indices = [-2, -1, 0, 1, 2, 3]
    seams = choose_seams(layer_map, indices, ldot=LDOT, tolerance=tolerance)
    assert max_coc_error_layers(layer_map, seams, indices) <= 0.5 + tolerance + 1e-9


def test_bad_inputs_are_named():
    with pytest.raises(InvalidParameterError, match="tolerance"):
        choose_seams(np.zeros((4, 4)), [0, 1], ldot=LDOT, tolerance=0.7)
    with pytest.raises(InvalidParameterError, match="H×W"):
        choose_seams(np.zeros(4), [0, 1], ldot=LDOT, tolerance=0.2)


def test_the_plan_takes_its_boundaries_from_the_depth_map():
    lens = VirtualLens(50.0, 1.8, 1.45, 23.7)
    output = OutputFormat(160, 120, sigma_px=1.0, ldot=LDOT)
    eq6 = plan_layers(lens, output, Rig(), near_m=1.2, far_m=3.0)
    optics = dict(focal_mm=lens.focal_mm, aperture_mm=lens.aperture_mm, focus_mm=lens.focus_mm, sigma_mm=eq6.sigma_mm)
    # Thin bars at continuous layer 0.51, right at eq 6's seam, before a wall at layer 2.0.
    layer_map = thin_bars_over_background(0.51, 2.0, (120, 160))
    depth = distance_of_layer_mm(layer_map, **optics)
    aware = plan_layers(lens, output, Rig(), near_m=1.2, far_m=3.0, depth_mm=depth)
    by_index = {layer.index: layer for layer in aware.layers}
    seam = by_index[0]
    assert seam.dissolve_layers == 0.0 and abs(seam.back_layer - 0.51) > GUARD_LAYERS
    assert seam.back_mm == pytest.approx(float(distance_of_layer_mm(seam.back_layer, **optics)))
    assert seam.transitive_end_mm == seam.back_mm
    assert by_index[1].front_mm == seam.back_mm                     # no gap, no overlap
    as_json = aware.to_json()["layers"]
    assert any("clean cut" in (layer["seam"] or "") for layer in as_json)
    # Without a depth map: eq 6 exactly.
    plain = {layer.index: layer for layer in eq6.layers}[0]
    assert plain.back_layer == 0.5 and plain.dissolve_layers == LDOT


def test_only_a_seam_crossed_on_wide_surfaces_keeps_the_dissolve():
    """With the plan's σ, a crossed seam keeps eq 6's dissolve where most of the crossing lies far
    from silhouettes (a floor: its crossing row is far from its edges), and is cut where most of it
    lies near one (small slanted patches before a far wall, each crossing the seam)."""
    from app.optics.seams import silhouette_distance, wide_crossing_share

    floor = np.linspace(-1.0, 2.0, 90)[:, None] * np.ones((1, 120))
    patches = np.full((90, 120), 4.0)                    # a far wall
    for x0 in range(5, 115, 14):                         # 6 px wide patches from layer 0.2 to 0.8
        patches[30:60, x0:x0 + 6] = np.linspace(0.2, 0.8, 30)[:, None]
    sigma = 2.0                                          # output px a layer: reach (0 + 1) σ + 1 = 3 px
    assert wide_crossing_share(floor, 0.5, 3.0) > 0.9
    assert wide_crossing_share(patches, 0.5, 3.0) < 0.5
    assert wide_crossing_share(np.full((10, 10), 4.0), 0.5, 3.0) == 1.0          # nothing crosses
    wide = choose_seams(floor, [0, 1], ldot=LDOT, tolerance=0.25, wide_only_sigma_px=sigma)[0]
    narrow = choose_seams(patches, [0, 1], ldot=LDOT, tolerance=0.25, wide_only_sigma_px=sigma)[0]
    assert wide.dissolve == LDOT and "on wide surfaces" in wide.reason
    assert narrow.crossing_pairs > 0 and narrow.dissolve == 0.0 and "near silhouettes" in narrow.reason
    # Without σ (or with the dissolve off) the rule does not apply.
    assert choose_seams(patches, [0, 1], ldot=LDOT, tolerance=0.25)[0].dissolve == LDOT
    # The silhouettes: the patches' edges (a jump to the wall), not their slope.
    distance = silhouette_distance(patches)
    assert distance[45, 7] <= 3.0 and distance[10, 60] > 10.0
