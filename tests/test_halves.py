"""Row-wise work in two halves at once (app/halves.py): every row once, the helper's error raised
in the caller, and a numpy pass the same as on the whole array."""

import numpy as np
import pytest

from app.halves import in_two_halves


def test_every_row_is_worked_once():
    seen = []
    in_two_halves(lambda y0, y1: seen.extend(range(y0, y1)), 7)
    assert sorted(seen) == list(range(7))


def test_the_helpers_error_is_raised_in_the_caller():
    def failing(y0, y1):
        if y0 > 0:
            raise ValueError("the second half failed")

    with pytest.raises(ValueError, match="second half"):
        in_two_halves(failing, 10)


def test_a_numpy_pass_in_halves_is_the_whole_pass():
    values = np.random.default_rng(2).random((301, 40), dtype=np.float32)
    out = np.empty_like(values)

    def rows(y0, y1):
        out[y0:y1] = np.sqrt(values[y0:y1]) * np.float32(3.0)

    in_two_halves(rows, values.shape[0])
    np.testing.assert_array_equal(out, np.sqrt(values) * np.float32(3.0))
