"""Calibrating a station: what the shot needs beyond the rig description, measured with the
station's own camera, display and focus motor (EQUATIONS.md §2; the paper's Sec. 4).

Units and conventions:

- Display and camera coordinates are pixels with pixel *centres* at integers (OpenCV's
  convention, as in :mod:`app.compose.registration`); ``camera_from_display`` maps the former to
  the latter.
- Motor positions are drive steps (0 = home, the infinity stop); every table position is
  approached from below, as the shot approaches its layers.
- Blur is the signed radius of the defocus disc *in the plane of the screen*, in display pixels
  (> 0 background-like: focused in front of the screen; < 0 foreground-like), the quantity the
  planner asks for (:func:`app.optics.physical.physical_focus_for_screen_blur`).
- Scale ``k = m / m_s`` is the screen's magnification relative to the standard focus (eq 17);
  refocusing scales the image about the optical centre (the sensor's centre) by ``k``.
- Light is linear, relative to the camera's full scale (``response.lut[:, 255] = 1``).

The procedure (:func:`calibrate`):

1. **Reference geometry.** Near the nominal standard focus, a ChArUco board fills the display;
   its corners give a first camera-from-display homography (``cv2.findHomography``).
2. **Light.** A frame of grey patches is photographed at several shutter times (exposure
   bracketing). A camera response and a display transfer curve are only jointly determined up
   to a power law (``T⁻¹ → (T⁻¹)^γ`` and ``L → L^γ`` explain the same photos); known exposure
   *ratios* break that: ``T⁻¹(y[k, j]) = t_j Q_k`` for patch k at shutter time t_j is linear
   in the unknown table ``T⁻¹`` (a cubic B-spline over the codes) and the patch values ``Q_k``,
   with ``T⁻¹(0) = 0`` (no light, no signal) and ``T⁻¹(255) = 1`` (the scale). Per channel. The
   patches' radiances relative to white then give the display's black level and transfer curve;
   a white frame, linearised, is the gain map (exposure times vignetting), smoothed by a
   low-order polynomial. The exposure is checked to use the sensor's range (white at 70–92 % of
   full scale at the brightest, else the shutter time is changed) and white balance stays as
   the camera is set (locked: the calibration is valid for these settings only).
3. **Focus sweep.** Over the motor's range, a frame with a large white rectangle (a ChArUco
   board inside it) is photographed at each position. Across each of the rectangle's four
   edges the linearised, flat-fielded photo is sampled in display coordinates and averaged
   along the edge; the profile is fitted by a disc's edge-spread function (the virtual and a
   real lens's defocus PSF is close to a disc) convolved with a small Gaussian (display pixels,
   sensor pixels, resampling): that gives the blur radius at any defocus. The positions of the
   opposite edges give the magnification, also where the board is unreadable. Where the board
   is readable its corners give a homography per position. The blur's sign follows from where
   its minimum lies (eq 17's magnification grows monotonically through it, which is checked).
   Smooth models fitted over the sweep — ``R(p) = (a0 + a1 p + a2 p²) / (1 + b p)`` and
   ``k(p) = (c0 + c1 p) / (1 + d p)``, the forms a thin lens on a linear helicoid gives — give
   the standard focus (R = 0) and a dense table.
4. **Backlash.** The board at a position near the standard focus, approached from below and
   from above: the magnification ratio over the sweep's slope of ``ln k`` is the backlash.
5. **Standard geometry.** The board at the standard focus: ``camera_from_display`` (with the
   reprojection RMS of the fit), corrected for the fraction of a step between the nearest motor
   position and the measured standard focus.

:func:`quick_check` (two photos) compares a station with a stored calibration;
:func:`focus_map_from_distance_pairs` is the paper's procedure (a focus table from autofocus at
measured distances), :func:`virtual_autofocus_pairs` simulates it on the virtual rig.

The package, one concern a module: :mod:`~app.shoot.calibrate.targets` (the frames shown and the
board detection), :mod:`~app.shoot.calibrate.light` (step 2), :mod:`~app.shoot.calibrate.blur`
(the edge fits of step 3), :mod:`~app.shoot.calibrate.focus_sweep` (step 3),
:mod:`~app.shoot.calibrate.backlash` (step 4), :mod:`~app.shoot.calibrate.routine` (the whole
procedure, with steps 1 and 5), :mod:`~app.shoot.calibrate.quick_check`,
:mod:`~app.shoot.calibrate.autofocus` (the paper's procedure) and
:mod:`~app.shoot.calibrate.moves` (motor moves and photos shared by all). The rig fingerprint is
with the calibration data (:func:`app.shoot.calibration.rig_fingerprint`), the homography helpers
in :mod:`app.compose.registration`.
"""

from __future__ import annotations

from app.shoot.calibrate.autofocus import focus_map_from_distance_pairs, virtual_autofocus_pairs
from app.shoot.calibrate.quick_check import QuickCheck, quick_check
from app.shoot.calibrate.routine import CalibrationResult, calibrate
from app.shoot.calibrate.targets import display_grid

__all__ = ["calibrate", "quick_check", "focus_map_from_distance_pairs", "virtual_autofocus_pairs", "display_grid",
           "CalibrationResult", "QuickCheck"]
