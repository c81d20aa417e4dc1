"""The one place where output-image pixels, virtual-sensor millimetres, display pixels and
display-plane millimetres are converted into each other (EQUATIONS.md §2).

- The virtual camera's sensor is ``sensor_width_mm`` wide and maps onto the output image's
  ``width_px``: ``px_per_mm = width_px / sensor_width_mm``. The paper's sigma = 5 is in output px.
- The output image is shown on the display at ``screen_px_per_output_px`` display pixels per
  output pixel, each ``screen_pitch_mm`` wide. A virtual COC of r output pixels must become a blur
  of radius ``r * screen_px_per_output_px * screen_pitch_mm`` *in the display plane*: that is
  what the real camera must produce, whatever the magnification it photographs with (the photos
  are rescaled to the standard magnification afterwards, eq 18).
"""

from __future__ import annotations

from app.optics.lens import OutputFormat, Rig, VirtualLens


def output_px_per_virtual_mm(lens: VirtualLens, output: OutputFormat) -> float:
    """Output pixels per millimetre of the virtual sensor."""
    return output.width_px / lens.sensor_width_mm


def virtual_mm_from_output_px(value_px, lens: VirtualLens, output: OutputFormat):
    return value_px / output_px_per_virtual_mm(lens, output)


def output_px_from_virtual_mm(value_mm, lens: VirtualLens, output: OutputFormat):
    return value_mm * output_px_per_virtual_mm(lens, output)


def screen_mm_from_output_px(value_px, rig: Rig):
    """A length of ``value_px`` output pixels, in millimetres on the display's glass."""
    return value_px * rig.screen_px_per_output_px * rig.screen_pitch_mm
