"""Switches for how a shot spends memory and time (issue 13), each off-able for comparison; none
changes the picture beyond float rounding.

- ``digital_render_bands``: a digital in-focus layer (:mod:`app.shoot.fidelity`) is rendered at
  twice the output's pixels with 4× multisampling, whose render targets are 0.6 GB at 1203 × 800;
  drawn in this many horizontal bands, one after another, the targets are that much smaller
  (:class:`app.render.layers.LayerRenderer` ``bands``). 1 draws the whole image at once. 8
  measured no slower than 4 (3.3-3.7 s against 3.1-3.6 s for room-spheres' 8-view layer at
  1203 × 800) and 62 MB lower at its peak, which now falls beside the photographed layers'
  renders (the layer is made on its own thread: ``digital_on_own_thread``).
- ``free_render_targets``: the photographed layers' render targets are freed once a layer's
  frames are read back where the next layer is digital or there is none, so they are not held
  beside the digital layers' renderer (freed as soon as the last digital layer is done) nor
  through the last photos; between two photographed layers they are kept (a software GL zeroes
  every target it makes: 0.05-0.1 s a layer, and the shot's peak is at a layer's render, when
  they exist anyway: measured +21 MiB of peak against freeing them after every layer).
- ``allocator_mmap_threshold_mb``: glibc's malloc serves blocks at least this large from their
  own memory maps, returned to the system when freed. Its default raises that threshold up to
  32 MB as blocks are freed, after which a shot's many 6-30 MB frames come from the heap, whose
  free holes it keeps: measured, 0.25-0.3 GB of the shot's peak was heap holding no live array.
  0 leaves glibc's dynamic threshold. Process-wide, set when a shot starts; without glibc
  (``mallopt`` missing) nothing is done.
- ``parallel_kernels``: the compositor's fused kernels (:mod:`app.compose.kernels`) run with
  numba's threads instead of in the compositor's own thread (measured slower here: see there).
- ``threaded_after_last_capture``: the work left after the last photo (its layer's matte and
  blend, the picture) runs with numba's threads: then nothing else of the shot needs the cores.
- ``render_ahead``: the next layer's host work (its render and frames, and any digital layer
  before it) is made before this layer's last photo, while the previous photo downloads and the
  camera makes its file, instead of after the last photo: the render then overlaps a download it
  used to follow. The photos, and the picture, are the same.
- ``keep_look``: the station keeps the last look's scene-only work (the plan, the digital layers,
  the seam-fill masks: :mod:`app.shoot.looks`) and the next shot of the same look reuses it.
- ``digital_on_own_thread``: a shot's digital layers still to make are made on a thread of their
  own with a GL context of its own, beside the photos (:mod:`app.shoot.digital_thread`), instead
  of between two layers' photos, where the camera waited for them. The compositor holds their
  place and blends the layers after them meanwhile; the picture is the same to float rounding.
- ``half_float_display``: the photographed layers' frames are rendered through 16-bit float
  targets (:class:`app.render.layers.LayerRenderer` ``half_float_light``): 0.2 GB less at
  2406 × 1600 with the margin, where the shot's peak is. The one exception to the rule above:
  the light's 11-bit mantissa (5e-4 of the value) is a twentieth of the finest step of the
  8-bit frames shown, so a frame's code moves by one only where its value lies that close to a
  rounding edge, well under the dither of one code the frames get anyway.

Defaults are what measured best (see the issue-13 note in the shot benchmark).
"""

from __future__ import annotations

import ctypes
import dataclasses
import logging
from dataclasses import dataclass

from app.errors import InvalidParameterError

log = logging.getLogger(__name__)

_M_MMAP_THRESHOLD = -3          # glibc's malloc.h
MAX_MMAP_THRESHOLD_MB = 32.0    # glibc's upper limit on 64-bit (HEAP_MAX_SIZE / 2)


@dataclass(frozen=True)
class PerformanceOptions:
    digital_render_bands: int = 8
    free_render_targets: bool = True
    allocator_mmap_threshold_mb: float = 4.0
    parallel_kernels: bool = False
    threaded_after_last_capture: bool = True
    render_ahead: bool = True
    keep_look: bool = True
    digital_on_own_thread: bool = True
    half_float_display: bool = True

    def __post_init__(self):
        bands = self.digital_render_bands
        if isinstance(bands, bool) or not isinstance(bands, int) or not 1 <= bands <= 64:
            raise InvalidParameterError(f"digital_render_bands must be an integer from 1 to 64, got {bands!r}")
        if not 0.0 <= self.allocator_mmap_threshold_mb <= MAX_MMAP_THRESHOLD_MB:
            raise InvalidParameterError(f"allocator_mmap_threshold_mb must be 0 (glibc's default) to "
                                        f"{MAX_MMAP_THRESHOLD_MB:g} MB, got {self.allocator_mmap_threshold_mb!r}")

    @classmethod
    def off(cls) -> "PerformanceOptions":
        """As before issue 13's memory work (for comparison)."""
        return cls(digital_render_bands=1, free_render_targets=False, allocator_mmap_threshold_mb=0.0,
                   parallel_kernels=True, threaded_after_last_capture=False, render_ahead=False,
                   keep_look=False, digital_on_own_thread=False, half_float_display=False)

    @classmethod
    def from_config(cls, config) -> "PerformanceOptions":
        return cls(**{f.name: config.get("performance", f.name) for f in dataclasses.fields(cls)})


_applied_threshold: int | None = None


def apply_allocator_policy(options: PerformanceOptions) -> bool:
    """Set malloc's mmap threshold (``allocator_mmap_threshold_mb``); whether it is in force.
    Once set in a process it stays (glibc has no call to restore the dynamic threshold)."""
    global _applied_threshold
    if options.allocator_mmap_threshold_mb <= 0:
        return _applied_threshold is not None
    threshold = int(options.allocator_mmap_threshold_mb * 2**20)
    if _applied_threshold == threshold:
        return True
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        log.info("malloc's mmap threshold left alone: this C library has no mallopt")
        return False
    if not mallopt(ctypes.c_int(_M_MMAP_THRESHOLD), ctypes.c_int(threshold)):
        log.warning("mallopt(M_MMAP_THRESHOLD, %d) refused", threshold)
        return False
    _applied_threshold = threshold
    return True


__all__ = ["PerformanceOptions", "apply_allocator_policy"]
