"""Scene-aware seams between layers (beyond the paper; issue 12).

Eq 4–6 put the seam between discrete layers ``l`` and ``l + 1`` at the continuous layer
``b = l + 0.5`` and dissolve the range ``[b, b + l̇)`` into both layers. Content in that range is
drawn twice (faded in the front layer, opaque in the back one): right for a wide surface that
crosses the seam (the two blurred copies cross-fade), wrong for a thin or small object that merely
lies there (its two blurred copies add up: too opaque; EQUATIONS.md §1).

Here each seam is chosen from the pin-hole view of the scene, given as the continuous layer
``l(u)`` (eq 4) of every visible pixel:

1. the seam may move to any ``b'`` with ``|b' − b| ≤ tolerance`` (layers). A pixel at continuous
   layer ``x`` is then drawn in a layer whose centre is at most ``0.5 + tolerance`` layers away,
   i.e. its COC error is at most ``(0.5 + tolerance) σ`` (eq 6 alone: ``0.5 σ``, plus the
   dissolve). The default tolerance, 0.25 layer, bounds it by ``0.75 σ``;
2. a *surface crosses* ``b'`` where two 4-neighbouring pixels lie on either side of it with
   continuous depth (their layers differ by less than :data:`CONTINUOUS_JUMP_LAYERS`): a floor,
   a wall. A thin object in front of a far background does not cross: its pixels' neighbours are
   far behind it;
3. among the candidates (steps of :data:`STEP_LAYERS`) that no surface crosses, the seam goes
   where the fewest pixels lie within :data:`GUARD_LAYERS` of it (a gap in the depth
   histogram), then nearest to ``b``; it is a clean cut there (no dissolve: nothing is drawn
   twice, and no surface needs a cross-fade);
4. where a surface crosses every candidate (a floor or wall spanning the whole tolerance), the
   seam stays at ``b``: with ``dissolve`` (the default) with eq 6's dissolve ``[b, b + l̇)``,
   the cross-fade made for that case; without it a clean cut there too, whose crack the shot's
   seam fill closes (:func:`app.shoot.fidelity.seam_fill_mask`: the front slice's surface drawn
   again in the back layer behind the front slice's blurred edge). The dissolve's two copies add
   up at the crossing surface's silhouettes (too opaque a rim: bust's slanted background leaves);
   the seam fill alone leaves a wide surface's seam worse (room-spheres' walls and spheres). So
   with ``wide_only_sigma_px`` the dissolve is kept only where most of the crossing lies on wide
   surfaces (farther from a silhouette than half the blurs' reach, :func:`wide_crossing_share`),
   and a seam crossed mostly near silhouettes is cut cleanly. The issue-12 note has the figures.

numpy, numba and OpenCV's distance transform; units are continuous layers (eq 4) throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from app.errors import InvalidParameterError

STEP_LAYERS = 0.01
GUARD_LAYERS = 0.02
CONTINUOUS_JUMP_LAYERS = 0.5
#: ... and, with the plan's layer of infinity known, by less than this share of the nearer pixel's
#: distance, unless the step continues a neighbouring pair's (a plane's inverse depth, and so its
#: layer, is affine in the image: a floor seen at a grazing angle steps by more than this a pixel
#: far away, but by the same amount pixel after pixel). Far from the lens half a layer is metres:
#: holiday's bulbs at 7.7 m before its backdrop at 12 m differ by 0.3 layers only; counted as one
#: surface with it they were "crossing" its seam, and the seam fill drew them again in the layer
#: behind (+27 % light).
CONTINUOUS_DEPTH_RATIO = 0.1
#: A step continues its neighbour's when they differ by at most this share of it.
CONTINUED_STEP_SHARE = 0.5


@dataclass(frozen=True)
class Seam:
    """The boundary behind discrete layer ``index`` (between it and ``index + 1``)."""

    index: int
    nominal: float           # index + 0.5 (eq 6)
    position: float          # the chosen boundary, continuous layers
    dissolve: float          # dissolve width behind it, layers (0: a clean cut)
    crossing_pairs: int      # 4-neighbour pairs of continuous surface across the chosen boundary
    pixels_near: int         # pixels within GUARD_LAYERS of it
    reason: str

    def to_json(self) -> dict:
        return {"index": self.index, "nominal": self.nominal, "position": round(self.position, 4),
                "dissolve": self.dissolve, "crossing_pairs": self.crossing_pairs, "pixels_near": self.pixels_near,
                "reason": self.reason}


def surface_continuity(layer_map: np.ndarray, layer_of_infinity: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which 4-neighbour pairs of a layer map lie on one continuous surface (layers differing by
    less than :data:`CONTINUOUS_JUMP_LAYERS`; never where either is inf or NaN): ``(down, right)``,
    bool maps of the vertical and horizontal pairs. Independent of any boundary: made once per
    map, tested against each seam.

    With ``layer_of_infinity`` ``L`` (eq 4: the layer is linear in ``1/u``, so ``1/u ∝ L − l``),
    the pair's distances must also differ by less than :data:`CONTINUOUS_DEPTH_RATIO` of the
    nearer one (``u_far / u_near − 1 = |l₁ − l₂| / (L − max(l₁, l₂))``), or its step continue the
    step of the pair before or after it on the same line (:data:`CONTINUED_STEP_SHARE`).

    One pass over the map in compiled code (:func:`_continuity_kernel`), in the map's own float
    type: the same answer as the array expressions it replaced (kept in the tests as the
    reference), which made a dozen full-size temporaries (0.25 s a call at the display's size, three
    calls a shot)."""
    layer_map = np.asarray(layer_map)
    if layer_map.ndim != 2:
        raise InvalidParameterError(f"the layer map must be H×W, got shape {layer_map.shape}")
    if layer_map.dtype not in (np.float32, np.float64):
        layer_map = layer_map.astype(np.float64)
    kind = layer_map.dtype.type
    h, w = layer_map.shape
    down = np.empty((max(h - 1, 0), w), bool)
    right = np.empty((h, max(w - 1, 0)), bool)
    use_depth = layer_of_infinity is not None
    # Constants in the map's type, as NumPy takes a Python float beside a float32 array (NEP 50).
    infinity = kind(layer_of_infinity if use_depth else 0.0)
    _continuity_kernel(np.ascontiguousarray(layer_map), down, right, use_depth, infinity,
                       kind(CONTINUOUS_JUMP_LAYERS), kind(CONTINUOUS_DEPTH_RATIO), kind(CONTINUED_STEP_SHARE))
    return down, right


@numba.njit(inline="always", nogil=True, cache=True)
def _pair_continuous(step, far, before, after, use_depth, infinity, jump_limit, ratio, share):
    """One pair: ``step`` its layer difference, ``far`` the larger layer (NaN if either is),
    ``before``/``after`` the steps of the pairs on either side along the line (NaN where none)."""
    jump = abs(step)
    if not jump < jump_limit:           # NaN and inf fail too
        return False
    if not use_depth:
        return True
    if jump < ratio * (infinity - far):
        return True
    # The nearer of the neighbours' steps (one missing or NaN: the other; both: none, as fmin).
    a = abs(step - before)
    b = abs(after - step)
    nearest = a if b != b else (b if a != a else min(a, b))
    return nearest <= share * jump


@numba.njit(parallel=True, nogil=True, cache=True)
def _continuity_kernel(layer_map, down, right, use_depth, infinity, jump_limit, ratio, share):
    h, w = layer_map.shape
    nan = layer_map.dtype.type(np.nan)
    for i in numba.prange(h):
        for j in range(w):
            here = layer_map[i, j]
            if i < h - 1:
                below = layer_map[i + 1, j]
                step = below - here
                before = layer_map[i, j] - layer_map[i - 1, j] if i > 0 else nan
                after = layer_map[i + 2, j] - below if i < h - 2 else nan
                far = max(here, below) if here == here and below == below else nan
                down[i, j] = _pair_continuous(step, far, before, after, use_depth, infinity, jump_limit, ratio, share)
            if j < w - 1:
                nxt = layer_map[i, j + 1]
                step = nxt - here
                before = here - layer_map[i, j - 1] if j > 0 else nan
                after = layer_map[i, j + 2] - nxt if j < w - 2 else nan
                far = max(here, nxt) if here == here and nxt == nxt else nan
                right[i, j] = _pair_continuous(step, far, before, after, use_depth, infinity, jump_limit, ratio, share)


def _pair_ends(layer_map: np.ndarray, continuity) -> tuple[np.ndarray, np.ndarray]:
    """The lower and the higher layer of every pair of continuous surface
    (:func:`surface_continuity`): made once, counted against every candidate boundary."""
    lows, highs = [], []
    for (a, b), ok in zip(((layer_map[:-1, :], layer_map[1:, :]), (layer_map[:, :-1], layer_map[:, 1:])), continuity):
        a, b = a[ok], b[ok]
        lows.append(np.minimum(a, b))
        highs.append(np.maximum(a, b))
    return np.concatenate(lows), np.concatenate(highs)


def _counts_below(data: np.ndarray, thresholds: np.ndarray, *, inclusive: bool = False) -> np.ndarray:
    """For each threshold ``t``: how many of ``data`` are ``< t`` (``<= t`` when ``inclusive``).
    Each datum is placed among the few sorted thresholds (not the data sorted: a million values
    against a few dozen thresholds); ``d < t_j`` exactly when ``j`` is at least the number of
    thresholds ``<= d``, so a cumulative count of those places is the answer, exactly."""
    thresholds = np.asarray(thresholds, np.float64)
    order = np.argsort(thresholds, kind="stable")
    ordered = thresholds[order]
    places = np.searchsorted(ordered, data, side="left" if inclusive else "right")
    counts = np.cumsum(np.bincount(places, minlength=ordered.size + 1))[:ordered.size]
    out = np.empty(ordered.size, np.int64)
    out[order] = counts
    return out


def choose_seams(layer_map: np.ndarray, indices, *, ldot: float, tolerance: float,
                 layer_of_infinity: float | None = None, dissolve: bool = True,
                 wide_only_sigma_px: float | None = None, joined: bool = False) -> list[Seam]:
    """Seams behind each of ``indices`` but the last (the farthest layer has none).
    ``dissolve``: eq 6's dissolve at seams that a surface crosses everywhere (step 4);
    ``wide_only_sigma_px`` (the plan's σ, output px = the layer map's pixels): only where the
    crossing is mostly on wide surfaces (:func:`wide_crossing_share`), a clean cut elsewhere.
    ``joined``: the slices of a crossing surface are added in the blend (``surface_join``): every
    crossed seam is a clean cut.

    ``layer_map``: the continuous layer (eq 4) of every pin-hole pixel, H×W (``inf``/NaN where
    no geometry: the background at infinity, which belongs to the farthest layer anyway).
    ``layer_of_infinity``: what one surface is (:func:`surface_continuity`).
    """
    layer_map = np.asarray(layer_map, np.float64)
    if layer_map.ndim != 2 or layer_map.size == 0:
        raise InvalidParameterError(f"the layer map must be a non-empty H×W array, got shape {layer_map.shape}")
    if not 0.0 <= tolerance <= 0.5:
        raise InvalidParameterError(f"seam tolerance must be 0..0.5 layers, got {tolerance!r}")
    indices = list(indices)
    values = layer_map[np.isfinite(layer_map)]
    continuity = surface_continuity(layer_map, layer_of_infinity)
    low, high = _pair_ends(layer_map, continuity)
    wide_only = dissolve and wide_only_sigma_px is not None
    to_silhouette = silhouette_distance(layer_map, continuity) if wide_only else None
    steps = int(round(tolerance / STEP_LAYERS))
    offsets = np.arange(-steps, steps + 1) * STEP_LAYERS
    every = np.concatenate([index + 0.5 + offsets for index in indices[:-1]]) if len(indices) > 1 else np.empty(0)
    # Every seam's candidates counted at once: a pair straddles c when low < c <= high, i.e.
    # #(low < c) - #(high < c); the pixels near c are #(value <= c + guard) - #(value < c - guard).
    crossing_all = _counts_below(low, every) - _counts_below(high, every)
    near_all = (_counts_below(values, every + GUARD_LAYERS, inclusive=True)
                - _counts_below(values, every - GUARD_LAYERS))
    seams = []
    for k, index in enumerate(indices[:-1]):
        nominal = index + 0.5
        candidates = every[k * offsets.size:(k + 1) * offsets.size]
        crossing = crossing_all[k * offsets.size:(k + 1) * offsets.size]
        near = near_all[k * offsets.size:(k + 1) * offsets.size]
        gaps = np.flatnonzero(crossing == 0)
        if gaps.size:
            best = int(gaps[np.lexsort((np.abs(offsets[gaps]), near[gaps]))[0]])
        else:
            # A surface crosses every candidate: eq 6's own boundary, whose cross-fade is made for it.
            best = steps
        position, cross, pixels = float(candidates[best]), int(crossing[best]), int(near[best])
        if abs(position - nominal) < 1e-9:
            position = nominal
        if cross == 0:
            width = 0.0
            reason = ("no surface crosses it" if position == nominal else
                      f"moved {position - nominal:+.2f} layer into a depth gap; no surface crosses it") + ": clean cut"
        else:
            crossed = f"a surface crosses it ({cross} neighbour pairs) everywhere within ±{tolerance:g} layer: "
            wide = None if not wide_only or joined else wide_crossing_share(
                layer_map, position, _seam_reach_px(index, wide_only_sigma_px, layer_of_infinity),
                continuity=continuity, to_silhouette=to_silhouette)
            if joined:
                width = 0.0
                reason = crossed + "eq 6's boundary, a clean cut (the surface's slices are added in the blend)"
            elif dissolve and (wide is None or wide >= WIDE_CROSSING_SHARE):
                width = float(ldot)
                reason = crossed + "eq 6's boundary and dissolve kept" + (
                    "" if wide is None else f" ({100 * wide:.0f} % of the crossing on wide surfaces)")
            else:
                width = 0.0
                reason = crossed + "eq 6's boundary, a clean cut (the seam fill closes its crack)" + (
                    "" if wide is None else f"; {100 * (1 - wide):.0f} % of the crossing near silhouettes")
        seams.append(Seam(index=index, nominal=nominal, position=position, dissolve=width, crossing_pairs=cross,
                          pixels_near=pixels, reason=reason))
    return seams


#: A seam that a surface crosses everywhere keeps eq 6's dissolve (with ``wide_only_sigma_px``)
#: where at least this share of its crossing pixels lie farther than
#: :data:`SOLID_SHARE_OF_REACH` × the blur's reach from a silhouette: a wall, a floor, a sphere,
#: whose two slices the cross-fade joins. Where most of it lies nearer (slanted leaves, small
#: objects), the dissolve's two copies add up at the silhouettes, and a clean cut is better.
WIDE_CROSSING_SHARE = 0.5
SOLID_SHARE_OF_REACH = 0.5


def _seam_reach_px(index: int, sigma_px: float, layer_of_infinity: float | None) -> float:
    """How far the two layers' blurs reach across the seam behind ``index`` (output px)."""
    far = index + 1 if layer_of_infinity is None else min(index + 1, layer_of_infinity)
    return (abs(index) + abs(far)) * float(sigma_px) + 1.0


def wide_crossing_share(layer_map: np.ndarray, boundary: float, reach_px: float, *, continuity=None,
                        to_silhouette: np.ndarray | None = None) -> float:
    """The share of the pixels where a surface crosses ``boundary`` that lie farther than
    :data:`SOLID_SHARE_OF_REACH` × ``reach_px`` from a silhouette (1 where nothing crosses)."""
    crossing = crossing_pixels(layer_map, boundary, continuity=continuity)
    if not crossing.any():
        return 1.0
    if to_silhouette is None:
        to_silhouette = silhouette_distance(layer_map, continuity)
    return float(np.mean(to_silhouette[crossing] > SOLID_SHARE_OF_REACH * float(reach_px)))


def silhouette_distance(layer_map: np.ndarray, continuity=None) -> np.ndarray:
    """Each pixel's distance (px, float32) to the nearest silhouette of a layer map: a jump in
    depth of :data:`CONTINUOUS_JUMP_LAYERS` or more between 4-neighbours, or the background at
    infinity (``continuity``: the map's :func:`surface_continuity`, where it is already made)."""
    import cv2

    layer_map = np.asarray(layer_map)
    continuous_down, continuous_right = surface_continuity(layer_map) if continuity is None else continuity
    silhouette = ~np.isfinite(layer_map)
    silhouette[1:, :] |= ~continuous_down
    silhouette[:-1, :] |= ~continuous_down
    silhouette[:, 1:] |= ~continuous_right
    silhouette[:, :-1] |= ~continuous_right
    return cv2.distanceTransform(np.where(silhouette, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)


def crossing_pixels(layer_map: np.ndarray, boundary: float, *, continuity=None) -> np.ndarray:
    """Pixels (H×W bool) of the 4-neighbour pairs of continuous surface (layers differing by less
    than :data:`CONTINUOUS_JUMP_LAYERS`) that straddle ``boundary`` (``low < boundary <= high``,
    as :func:`choose_seams` counts them): where one surface is cut into two layers. ``continuity``:
    the map's :func:`surface_continuity`, where it is already made."""
    layer_map = np.asarray(layer_map)
    if layer_map.ndim != 2:
        raise InvalidParameterError(f"the layer map must be H×W, got shape {layer_map.shape}")
    continuous_down, continuous_right = surface_continuity(layer_map) if continuity is None else continuity
    # A pair straddles the boundary when exactly one of the two lies in front of it.
    with np.errstate(invalid="ignore"):
        front = layer_map < boundary
    out = np.zeros(layer_map.shape, bool)
    down = (front[1:, :] != front[:-1, :]) & continuous_down
    out[:-1, :] |= down
    out[1:, :] |= down
    right = (front[:, 1:] != front[:, :-1]) & continuous_right
    out[:, :-1] |= right
    out[:, 1:] |= right
    return out


def max_coc_error_layers(layer_map: np.ndarray, seams: list[Seam], indices) -> float:
    """The largest distance (layers) between a pixel's continuous layer and the centre of the layer
    it is drawn in with full opacity, given the seams (for the tests and the plan's record)."""
    values = np.asarray(layer_map, np.float64)
    values = values[np.isfinite(values)]
    indices = list(indices)
    bounds = np.array([s.position for s in seams])
    which = np.searchsorted(bounds, values, side="right")      # layer k holds [b_{k-1}, b_k)
    centres = np.array(indices, np.float64)[which]
    return float(np.max(np.abs(values - centres))) if values.size else 0.0


__all__ = ["Seam", "choose_seams", "crossing_pixels", "max_coc_error_layers", "STEP_LAYERS", "GUARD_LAYERS"]
