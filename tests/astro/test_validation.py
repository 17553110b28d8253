"""Input checks: a clear ValueError naming the field and the offending value, never silent NaN."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import R_EARTH
from hybridorbit.astro.validation import (
    MIN_ALTITUDE_M,
    as_vectors,
    check_altitude,
    check_finite,
    check_positive,
)


def test_as_vectors_accepts_batches_and_checks_shape() -> None:
    out = as_vectors("r", [[1, 2, 3], [4, 5, 6]], 3)
    assert out.dtype == np.float64 and out.shape == (2, 3)
    with pytest.raises(ValueError, match=r"r: expected shape \(\.\.\., 3\), got \(2, 2\)"):
        as_vectors("r", np.zeros((2, 2)), 3)
    with pytest.raises(ValueError, match=r"expected shape"):
        as_vectors("r", 1.0, 3)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_check_finite_names_field_and_value(bad: float) -> None:
    arr = np.array([[1.0, 2.0], [3.0, bad]])
    with pytest.raises(ValueError, match=rf"velocity: must be finite, got {bad}"):
        check_finite("velocity", arr)
    with pytest.raises(ValueError, match="state"):
        as_vectors("state", [1.0, bad, 2.0], 3)


def test_check_positive() -> None:
    check_positive("mass", [1.0, 2.0])
    with pytest.raises(ValueError, match=r"mass: must be > 0, got -3\.0"):
        check_positive("mass", [1.0, -3.0])
    with pytest.raises(ValueError, match=r"mass: must be > 0, got 0\.0"):
        check_positive("mass", 0.0)
    with pytest.raises(ValueError, match="mass"):
        check_positive("mass", np.nan)  # NaN is not > 0


def test_check_altitude_floor() -> None:
    assert MIN_ALTITUDE_M == 100e3
    check_altitude(np.array([R_EARTH + 100e3, R_EARTH + 500e3]))
    with pytest.raises(ValueError, match=r"altitude: 99\.0 km is below the 100 km floor"):
        check_altitude(np.array([R_EARTH + 500e3, R_EARTH + 99e3]))
