"""Switches for how a shot spends memory and time (issue 13), each off-able for comparison; none
changes the picture beyond float rounding.

- ``digital_render_bands``: a digital in-focus layer (:mod:`app.shoot.fidelity`) is rendered at
  twice the output's pixels with 4× multisampling, whose render targets are 0.6 GB at 1203 × 800;
  drawn in this many horizontal bands, one after another, the targets are that much smaller
  (:class:`app.render.layers.LayerRenderer` ``bands``). 1 draws the whole image at once.
- ``free_render_targets``: the photographed layers' render targets are freed as soon as a
  layer's frames are read back (made again for the next layer's render), so they are not held
  through the photos nor beside the digital layers' renderer, which is freed as soon as the last
  digital layer is done.

Defaults are what measured best (see the issue-13 note in the shot benchmark).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from app.errors import InvalidParameterError


@dataclass(frozen=True)
class PerformanceOptions:
    digital_render_bands: int = 4
    free_render_targets: bool = True

    def __post_init__(self):
        bands = self.digital_render_bands
        if isinstance(bands, bool) or not isinstance(bands, int) or not 1 <= bands <= 64:
            raise InvalidParameterError(f"digital_render_bands must be an integer from 1 to 64, got {bands!r}")

    @classmethod
    def off(cls) -> "PerformanceOptions":
        """As before issue 13's memory work (for comparison)."""
        return cls(digital_render_bands=1, free_render_targets=False)

    @classmethod
    def from_config(cls, config) -> "PerformanceOptions":
        return cls(**{f.name: config.get("performance", f.name) for f in dataclasses.fields(cls)})


__all__ = ["PerformanceOptions"]
