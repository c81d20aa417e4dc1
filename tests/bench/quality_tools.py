"""Shared pieces of the quality and shot benchmarks (issue 4): looks, image metrics, the
occlusion-boundary mask, a disk cache of thin-lens references, virtual-rig shots and the
side-by-side picture.

Conventions: images are H×W×3, top row first; ``linear`` arrays are ``float32`` linear light and
``srgb8`` arrays ``uint8`` sRGB (:func:`app.colour.linear_to_srgb8`). Every metric is
taken on sRGB 8-bit images (PSNR with a peak of 255; scikit-image SSIM, 7×7 window,
``channel_axis=2``, ``data_range=255``). COC radii are signed output pixels (eq 3,
:func:`app.render.peers.coc_px_from_depth`).
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from skimage.metrics import structural_similarity

from app.colour import linear_to_srgb8
from app.optics import OutputFormat, Rig, VirtualLens
from app.render.peers import coc_px_from_depth
from app.render.reference import render_reference
from app.render.scene import resolve_scene

SENSOR_WIDTH_MM = 23.7

#: The three looks of the paper: (label, focal length mm, f-number), on a 23.7 mm sensor.
LOOKS = (("50 mm f/1.8", 50.0, 1.8), ("50 mm f/2.8", 50.0, 2.8), ("35 mm f/1.4", 35.0, 1.4))

#: The quick bench's rig, as the session tests use it: a screen of the same physical size with a
#: quarter of the pixels across (4× the pitch), photographed by a 600 × 400 camera. Same optics,
#: a simulation about 30× cheaper.
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
SMALL_SENSOR_PX = (600, 400)


def look_lens(look, focus_m: float) -> VirtualLens:
    _, focal_mm, f_number = look
    return VirtualLens(focal_mm, f_number, focus_m, SENSOR_WIDTH_MM)


def look_slug(look) -> str:
    _, focal_mm, f_number = look
    return f"{focal_mm:g}mm-f{f_number:g}"


# --------------------------------------------------------------------------- metrics

def srgb8(linear: np.ndarray) -> np.ndarray:
    return linear_to_srgb8(np.clip(linear, 0.0, 1.0))


def psnr_db(a8: np.ndarray, b8: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR (dB, peak 255) of two sRGB 8-bit images, over ``mask`` (H×W bool) if given."""
    difference = a8.astype(np.float64) - b8.astype(np.float64)
    if mask is not None:
        difference = difference[mask]
    mse = float(np.mean(difference ** 2)) if difference.size else 0.0
    return math.inf if mse == 0.0 else 10.0 * math.log10(255.0 ** 2 / mse)


def ssim(a8: np.ndarray, b8: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float]:
    """(whole-image SSIM, mean of the SSIM map inside ``mask``; NaN without a mask)."""
    whole, local = structural_similarity(a8, b8, channel_axis=2, data_range=255, full=True)
    inside = float(local[mask].mean()) if mask is not None and mask.any() else float("nan")
    return float(whole), inside


@dataclass(frozen=True)
class Scores:
    psnr: float
    ssim: float
    psnr_boundary: float
    ssim_boundary: float


def scores(image8: np.ndarray, reference8: np.ndarray, mask: np.ndarray) -> Scores:
    whole, inside = ssim(image8, reference8, mask)
    return Scores(psnr_db(image8, reference8), whole, psnr_db(image8, reference8, mask), inside)


# --------------------------------------------------------------------------- occlusion boundaries

#: Neighbouring pixels whose COC radii differ by more than this (output px) lie on two sides of a
#: depth discontinuity that the blur makes visible.
BOUNDARY_JUMP_PX = 1.0


def occlusion_boundary_mask(depth_mm: np.ndarray, lens: VirtualLens, output: OutputFormat,
                            *, jump_px: float = BOUNDARY_JUMP_PX) -> np.ndarray:
    """Pixels whose colour in the thin-lens image depends on an occlusion (H×W bool).

    From the pin-hole depth map (pixel centres, never averaged across an edge): a pair of
    4-neighbours is an *edge* where their signed COC radii (eq 3) differ by more than ``jump_px``
    — the two sides are different layers of the blur, one partly hiding the other. An edge reaches
    ``ceil(max(|r_a|, |r_b|)) + 1`` px: the larger of the two discs there, plus a pixel for
    antialiasing. A pixel is in the mask where it lies within the reach of some edge (Euclidean
    distance), i.e. where a COC disc from either side straddles the discontinuity: there light from
    the far side is partly occluded and the near side's blur spills over it, exactly what
    image-space methods cannot know and what a layered method gets from its layers.
    """
    radius = coc_px_from_depth(depth_mm, lens, output)
    magnitude = np.abs(radius)
    reach = np.zeros(radius.shape, np.float32)
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        jump = np.abs(radius[a] - radius[b]) > jump_px
        pair_reach = np.where(jump, np.maximum(magnitude[a], magnitude[b]), 0.0)
        reach[a] = np.maximum(reach[a], pair_reach)
        reach[b] = np.maximum(reach[b], pair_reach)
    on_edge = reach > 0
    mask = np.zeros(radius.shape, bool)
    if not on_edge.any():
        return mask
    reach_px = np.where(on_edge, np.ceil(reach) + 1.0, 0.0).astype(np.int32)
    for r in np.unique(reach_px[on_edge]):
        seeds = (reach_px == r)
        distance = cv2.distanceTransform(np.where(seeds, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)
        mask |= distance <= r
    return mask


# --------------------------------------------------------------------------- references, cached

def _code_hash() -> str:
    """A short hash of the renderer's source: a change to it re-renders the cached references."""
    import app.render.layers
    import app.render.reference
    import app.render.scene

    digest = hashlib.sha1()
    for module in (app.render.layers, app.render.reference, app.render.scene):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()[:8]


def _save_npy_atomic(path: Path, array: np.ndarray) -> None:
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        np.save(f, array, allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class ReferenceCache:
    """Thin-lens references by accumulation (``render_reference``, seed 0), kept as ``.npy``
    under ``directory`` and keyed by scene (name and file hash), look, size, σ-independent
    samples and the renderer's source hash. ``render_s`` adds up the seconds spent rendering in
    this run; ``per_sample_s`` is the last measured cost of one sample."""

    def __init__(self, ctx, directory: Path, *, supersample: int = 1, jitter: bool = False):
        self.ctx = ctx
        self.supersample = supersample      # render_reference's: views at S × the output's pixels
        self.jitter = jitter                # render_reference's: views jittered over the pixel
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.code = _code_hash()
        self.render_s = 0.0
        self.rendered = 0
        self.loaded = 0
        self._scene_hashes: dict[str, str] = {}

    def _scene_hash(self, name: str) -> str:
        if name not in self._scene_hashes:
            self._scene_hashes[name] = hashlib.sha1(resolve_scene(name).read_bytes()).hexdigest()[:8]
        return self._scene_hashes[name]

    def path(self, name: str, lens: VirtualLens, output: OutputFormat, samples: int) -> Path:
        look = f"{lens.focal_mm:g}mm-f{lens.f_number:g}-u{lens.focus_m:g}m-s{lens.sensor_width_mm:g}"
        return self.directory / (f"ref-{name}-{self._scene_hash(name)}-{look}-{output.width_px}x{output.height_px}"
                                 f"-n{samples}{f'-ss{self.supersample}' if self.supersample > 1 else ''}"
                                 f"{'-jit' if self.jitter else ''}-{self.code}.npy")

    def get(self, name: str, scene, lens: VirtualLens, output: OutputFormat, samples: int) -> np.ndarray:
        path = self.path(name, lens, output, samples)
        if path.is_file():
            self.loaded += 1
            return np.load(path)
        started = time.perf_counter()
        image = render_reference(self.ctx, scene, lens, output, samples=samples, supersample=self.supersample,
                                 jitter=self.jitter)
        self.render_s += time.perf_counter() - started
        self.rendered += samples
        _save_npy_atomic(path, image)
        return image


@dataclass
class Converged:
    samples: int                 # R: the reference's sample count
    image: np.ndarray            # linear, R samples
    check_db: float              # PSNR (sRGB 8-bit) of R/2 samples against R
    converged: bool


def converged_reference(cache: ReferenceCache, name: str, scene, lens: VirtualLens, output: OutputFormat, *,
                        first: int, cap: int, threshold_db: float) -> Converged:
    """The smallest power-of-two ``R ≥ 2·first`` with PSNR(R/2 vs R) > ``threshold_db`` (sRGB
    8-bit), at most ``cap``. The Vogel spirals of R/2 and R samples are different point sets
    (not nested), so their agreement measures the sampling error, not a shared prefix."""
    half = cache.get(name, scene, lens, output, first)
    samples = 2 * first
    while True:
        full = cache.get(name, scene, lens, output, samples)
        check = psnr_db(srgb8(half), srgb8(full))
        if check > threshold_db or 2 * samples > cap:
            return Converged(samples, full, check, check > threshold_db)
        half, samples = full, 2 * samples


def samples_to_match(cache: ReferenceCache, name: str, scene, lens: VirtualLens, output: OutputFormat,
                     reference: Converged, target_db: float) -> dict:
    """How many accumulation samples reach ``target_db`` against the converged reference.

    ``render_reference`` stratifies its samples for the count asked (the points are not a prefix
    of a longer run), so there are no partial sums to bisect over: N runs over 1, 2, 4, … up to the
    first N whose PSNR reaches the target, and the crossing is interpolated linearly in dB against
    log2 N between that N and N/2. Above R/2 the reference's own noise dominates: the result is
    then a lower bound ``> R/2``.
    """
    reference8 = srgb8(reference.image)
    series: list[tuple[int, float]] = []
    n = 1
    while n < reference.samples:
        db = psnr_db(srgb8(cache.get(name, scene, lens, output, n)), reference8)
        series.append((n, db))
        if db >= target_db:
            break
        n *= 2
    last_n, last_db = series[-1]
    if last_db < target_db:
        return {"series": series, "estimate": None, "lower_bound": last_n}
    if len(series) == 1:
        return {"series": series, "estimate": 1.0, "lower_bound": None}
    prev_n, prev_db = series[-2]
    t = (target_db - prev_db) / (last_db - prev_db) if last_db > prev_db else 1.0
    estimate = 2.0 ** (math.log2(prev_n) + t * (math.log2(last_n) - math.log2(prev_n)))
    return {"series": series, "estimate": estimate, "lower_bound": None}


# --------------------------------------------------------------------------- shots

def shot_bench_case(quick: bool):
    """The shot benchmarks' case, warmed up: room-spheres at 50 mm f/1.8, 1203 × 800 on the default
    rig (``quick``: 300 × 200 on the small rig). Returns ``(ctx, scene, lens, output, rig,
    sensor_px)``; the warm-up shot pays shader compilation and numba's first calls, as the
    long-lived kiosk does once."""
    from app.render.gl import create_headless_context
    from app.render.scene import load_scene

    output = OutputFormat(300, 200) if quick else OutputFormat(1203, 800)
    rig, sensor_px = (SMALL_RIG, SMALL_SENSOR_PX) if quick else (None, None)
    scene = load_scene("room-spheres")
    lens = look_lens(LOOKS[0], scene.focus_m)
    ctx = create_headless_context()
    run_shot(ctx, scene, lens, OutputFormat(120, 80), rig=SMALL_RIG, sensor_px=SMALL_SENSOR_PX)
    return ctx, scene, lens, output, rig, sensor_px


def run_shot(ctx, scene, lens: VirtualLens, output: OutputFormat, *, preset: str = "ideal",
             rig: Rig | None = None, sensor_px=None, seed: int = 0, **request):
    """One whole shot on a fresh virtual station; returns (ShotFinished, session, wall seconds)."""
    from app.shoot.session import ShotRequest, ShotSession
    from app.shoot.station import open_virtual_station

    with open_virtual_station(preset, rig=rig, sensor_px=sensor_px, seed=seed) as station:
        session = ShotSession(station, ShotRequest(scene=scene, lens=lens, output=output, **request), gl_context=ctx)
        started = time.perf_counter()
        result = session.run()
        wall = time.perf_counter() - started
    return result, session, wall


# --------------------------------------------------------------------------- pictures

def _labelled(image8: np.ndarray, label: str) -> np.ndarray:
    height, width = image8.shape[:2]
    scale = max(0.5, width / 1600.0)
    bar = np.full((int(34 * scale) + 8, width, 3), 255, np.uint8)
    cv2.putText(bar, label, (8, bar.shape[0] - int(10 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.8 * scale, (0, 0, 0),
                max(1, int(round(2 * scale))), cv2.LINE_AA)
    return np.vstack([bar, image8])


def crop_box(weight: np.ndarray, fraction: float = 0.25) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of the ``fraction``-sized window of the largest summed ``weight`` (H×W)."""
    height, width = weight.shape
    ch, cw = max(8, int(height * fraction)), max(8, int(width * fraction))
    density = cv2.boxFilter(weight.astype(np.float32), -1, (cw, ch), normalize=False,
                            borderType=cv2.BORDER_CONSTANT)
    density[:ch // 2, :] = density[height - (ch - ch // 2):, :] = -1
    density[:, :cw // 2] = density[:, width - (cw - cw // 2):] = -1
    cy, cx = np.unravel_index(int(np.argmax(density)), density.shape)
    y0, x0 = max(0, cy - ch // 2), max(0, cx - cw // 2)
    return y0, min(height, y0 + ch), x0, min(width, x0 + cw)


def write_side_by_side(path: Path, panels: list[tuple[str, np.ndarray]], mask: np.ndarray) -> None:
    """Row 1: the labelled panels (the first is the reference); row 2: the same crop of each,
    the quarter-size window with the largest squared error of the other panels against the
    reference inside the occlusion-boundary ``mask``, enlarged to the panel width with
    nearest-neighbour so the pixels stay visible. Written atomically as PNG."""
    reference = panels[0][1].astype(np.float32)
    error = sum(((image.astype(np.float32) - reference) ** 2).sum(axis=2) for _, image in panels[1:])
    y0, y1, x0, x1 = crop_box(error * mask)
    top = np.hstack([_labelled(image, label) for label, image in panels])
    crops = []
    for index, (label, image) in enumerate(panels):
        crop = image[y0:y1, x0:x1]
        factor = image.shape[1] / crop.shape[1]
        crop = cv2.resize(crop, (image.shape[1], int(round(crop.shape[0] * factor))), interpolation=cv2.INTER_NEAREST)
        crops.append(_labelled(crop, f"x {x0}-{x1}, y {y0}-{y1}" if index == 0 else "same window"))
    picture = np.vstack([top, np.hstack(crops)])
    ok, data = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data.tobytes())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
