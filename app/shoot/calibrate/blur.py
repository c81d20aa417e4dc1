"""The edge fits of the focus sweep: a disc's edge-spread function convolved with a small Gaussian,
fitted across the white rectangle's edges; blur radius and edge position in display pixels."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.compose.registration import apply_homography, scale_about
from app.errors import CalibrationError
from app.shoot.calibrate.targets import Targets

_GH_NODES, _GH_WEIGHTS = np.polynomial.hermite_e.hermegauss(15)


_GH_WEIGHTS = _GH_WEIGHTS / _GH_WEIGHTS.sum()


def disc_edge(x: np.ndarray, radius: float) -> np.ndarray:
    """Edge-spread function of a uniform disc of ``radius``: the fraction of the disc at
    coordinates below ``x`` (0 → 1 as x goes from -R to R)."""
    x = np.asarray(x, np.float64)
    if radius < 1e-3:
        return (x > 0).astype(np.float64) + 0.5 * (x == 0)
    u = np.clip(x / radius, -1.0, 1.0)
    return 0.5 + (u * np.sqrt(1.0 - u * u) + np.arcsin(u)) / math.pi


def blurred_edge(x: np.ndarray, radius: float, sigma: float) -> np.ndarray:
    """The disc's edge-spread function convolved with a Gaussian of ``sigma`` (same unit)."""
    x = np.asarray(x, np.float64)
    shifted = x[None, :] - sigma * _GH_NODES[:, None]
    return _GH_WEIGHTS @ disc_edge(shifted, radius)


@dataclass(frozen=True)
class EdgeFit:
    radius_px: float
    offset_px: float      # where the edge is, along the outward normal, against where it was expected
    sigma_px: float
    low: float
    high: float
    rms: float


def _edge_start(t: np.ndarray, profile: np.ndarray) -> tuple[float, float]:
    """Where an edge is and how wide: the centroid and variance of the profile's slope (the
    line-spread function). A symmetric PSF puts the centroid on the edge."""
    slope = -np.gradient(profile, t)
    slope = np.clip(slope - np.median(slope[:5].tolist() + slope[-5:].tolist()), 0.0, None)
    total = slope.sum()
    if not total > 0:
        return float(t.mean()), 1.0
    centre = float((t * slope).sum() / total)
    variance = float(((t - centre) ** 2 * slope).sum() / total)
    return centre, variance


def fit_edge_profile(t: np.ndarray, profile: np.ndarray) -> EdgeFit:
    """Fit ``low + (high - low) (1 - ESF(t - t0))`` (bright inside, t < 0; dark outside) to a profile
    across an edge, with ``ESF`` a disc of radius R blurred by a Gaussian sigma. Returns R, t0, ..."""
    from scipy.optimize import least_squares

    ok = np.isfinite(profile)
    t, profile = t[ok], profile[ok]
    if t.size < 20:
        raise CalibrationError("an edge profile is (almost) outside the photo")
    span = float(t.max() - t.min())
    mean_p = profile.mean()
    centred_p = profile - mean_p

    def model(params):
        t0, radius, sigma = params
        shape = 1.0 - blurred_edge(t - t0, radius, sigma)
        centred = shape - shape.mean()
        gain = float(centred @ centred_p / max(centred @ centred, 1e-12))
        offset = mean_p - gain * shape.mean()
        return offset + gain * shape, (offset, gain)

    def residual(params):
        return model(params)[0] - profile

    centre, variance = _edge_start(t, profile)
    # A disc's slope has variance R²/4; the Gaussian adds sigma².
    r0 = 2.0 * math.sqrt(max(variance - 0.25, 0.04))
    starts = [(centre, min(r0, span / 2.2), 0.5)]
    if r0 < 4.0:
        starts.append((centre, 0.3, 0.8))
    best = None
    for start in starts:
        fit = least_squares(residual, np.array(start), bounds=([t.min(), 0.0, 0.1], [t.max(), span / 2.0, 3.0]),
                            x_scale=[1.0, 1.0, 0.3], xtol=1e-7, ftol=1e-9)
        if best is None or fit.cost < best.cost:
            best = fit
    values, (low, gain) = model(best.x)
    t0, radius, sigma = best.x
    return EdgeFit(float(radius), float(t0), float(sigma), float(low), float(low + gain),
                   float(np.sqrt(np.mean((values - profile) ** 2))))


@dataclass
class EdgeMeasurement:
    radius_px: float          # unsigned, mean over the edges
    scale: float              # magnification relative to the homography it was measured against
    shift_px: tuple[float, float]
    edges: list[EdgeFit]
    spread_px: float


def measure_edges(linear: np.ndarray, targets: Targets, reference: np.ndarray, scale_guess: float,
                  camera_size: tuple[int, int], iterations: int = 3) -> EdgeMeasurement:
    """Blur radius and magnification from the sweep frame's rectangle (see the module docstring).

    ``linear`` is the flat-fielded linear photo (one channel), ``reference`` the homography that
    scale 1 means, ``scale_guess`` where to start.
    """
    x0, y0, x1, y1 = targets.rectangle
    # Edges in display coordinates (integer centres): the rectangle covers pixels x0..x1-1.
    left, right, top, bottom = x0 - 0.5, x1 - 0.5, y0 - 0.5, y1 - 0.5
    reach = targets.blur_margin_px - 1
    t = np.arange(-reach, reach + 1e-9, 0.25)
    inset = targets.blur_margin_px
    along_x = np.arange(x0 + inset, x1 - inset, 1.0)
    along_y = np.arange(y0 + inset, y1 - inset, 1.0)
    # (position of the edge, outward normal, the along-edge samples, horizontal?)
    edges = [(left, (-1.0, 0.0), along_y), (right, (1.0, 0.0), along_y), (top, (0.0, -1.0), along_x),
             (bottom, (0.0, 1.0), along_x)]
    cw, ch = camera_size
    centre = (cw / 2.0 - 0.5, ch / 2.0 - 0.5)
    image = np.ascontiguousarray(linear, np.float32)
    scale = float(scale_guess)
    fits: list[EdgeFit | None] = []
    for iteration in range(iterations):
        h = scale_about(scale, centre) @ reference
        fits = []
        for position, (nx, ny), along in edges:
            tt, ss = np.meshgrid(t, along)
            if nx:
                xs, ys = position + nx * tt, ss
            else:
                xs, ys = ss, position + ny * tt
            pts = apply_homography(h, np.stack([xs.ravel(), ys.ravel()], axis=1))
            mx = pts[:, 0].reshape(xs.shape).astype(np.float32)
            my = pts[:, 1].reshape(xs.shape).astype(np.float32)
            samples = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
            inside = (mx >= 0) & (mx <= cw - 1) & (my >= 0) & (my <= ch - 1)
            samples = np.where(inside, samples, np.nan)
            counts = inside.sum(axis=0)
            with np.errstate(invalid="ignore"):
                profile = np.where(counts > 0.5 * len(along), np.nansum(samples, axis=0) / np.maximum(counts, 1), np.nan)
            last = iteration == iterations - 1
            try:
                if last:
                    fits.append(fit_edge_profile(t, profile))
                else:
                    ok = np.isfinite(profile)
                    if ok.sum() < 20:
                        raise CalibrationError("an edge profile is (almost) outside the photo")
                    edge_at, _ = _edge_start(t[ok], profile[ok])
                    fits.append(EdgeFit(math.nan, edge_at, math.nan, math.nan, math.nan, math.nan))
            except CalibrationError:
                fits.append(None)
        lr, tb = fits[0] and fits[1], fits[2] and fits[3]
        ratios, weights = [], []
        if lr:
            ratios.append((right - left + fits[0].offset_px + fits[1].offset_px) / (right - left))
            weights.append(right - left)
        if tb:
            ratios.append((bottom - top + fits[2].offset_px + fits[3].offset_px) / (bottom - top))
            weights.append(bottom - top)
        if not ratios:
            raise CalibrationError("the sweep target's edges are not in the photo")
        scale *= float(np.average(ratios, weights=weights))
    good = [f for f in fits if f is not None]
    radii = np.array([f.radius_px for f in good])
    shift = ((fits[1].offset_px - fits[0].offset_px) / 2 if lr else 0.0,
             (fits[3].offset_px - fits[2].offset_px) / 2 if tb else 0.0)
    return EdgeMeasurement(float(np.median(radii) if radii.size > 2 else radii.mean()), scale, shift, good,
                           float(radii.max() - radii.min()))
