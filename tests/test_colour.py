"""The sRGB curve against values from IEC 61966-2-1 and its own inverse."""

import numpy as np
import pytest

from app.colour import linear_to_srgb, linear_to_srgb8, srgb_to_linear


@pytest.mark.parametrize("encoded, linear", [
    (0.0, 0.0), (1.0, 1.0), (0.04045, 0.04045 / 12.92), (0.5, 0.21404114), (0.75, 0.52252155)])
def test_reference_values(encoded, linear):
    assert float(srgb_to_linear(np.float32(encoded))) == pytest.approx(linear, rel=1e-5, abs=1e-7)
    assert float(linear_to_srgb(np.float32(linear))) == pytest.approx(encoded, rel=1e-5, abs=1e-6)


def test_round_trips():
    x = np.linspace(0, 1, 10001, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=2e-6)
    codes = np.arange(256, dtype=np.uint8)
    np.testing.assert_array_equal(linear_to_srgb8(srgb_to_linear(codes)), codes)
    # The 8-bit decode table is the float curve.
    np.testing.assert_allclose(srgb_to_linear(codes), srgb_to_linear(codes / np.float32(255)), rtol=1e-6)


def test_out_of_range_is_clipped_when_encoding():
    np.testing.assert_array_equal(linear_to_srgb8(np.array([-0.5, 2.0])), [0, 255])
