"""Input checks shared by the astro kernels: clear ValueErrors instead of silent NaN."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.constants import R_EARTH

MIN_ALTITUDE_M: float = 100e3
"""Lowest altitude the models accept [m]; below it the exponential table and the physics stop."""


def as_vectors(name: str, x: ArrayLike, last: int) -> NDArray[np.float64]:
    """Return ``x`` as a float64 array whose last axis has length ``last``; reject non-finite."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != last:
        raise ValueError(f"{name}: expected shape (..., {last}), got {arr.shape}")
    check_finite(name, arr)
    return arr


def check_finite(name: str, arr: NDArray[np.float64]) -> None:
    """Raise ValueError naming ``name`` and the first offending value when ``arr`` has NaN/inf."""
    if not np.all(np.isfinite(arr)):
        bad = arr[~np.isfinite(arr)].ravel()[0]
        raise ValueError(f"{name}: must be finite, got {bad}")


def check_positive(name: str, arr: ArrayLike) -> None:
    """Raise ValueError when any element of ``arr`` is not strictly positive."""
    values = np.asarray(arr, dtype=np.float64)
    if not np.all(values > 0.0):
        bad = values[~(values > 0.0)].ravel()[0]
        raise ValueError(f"{name}: must be > 0, got {bad}")


def check_altitude(r_norm: NDArray[np.float64]) -> None:
    """Raise ValueError when a radius lies below ``R_EARTH + MIN_ALTITUDE_M``."""
    floor = R_EARTH + MIN_ALTITUDE_M
    if np.any(r_norm < floor):
        alt_km = (np.min(r_norm) - R_EARTH) / 1e3
        raise ValueError(
            f"altitude: {alt_km:.1f} km is below the {MIN_ALTITUDE_M / 1e3:.0f} km floor "
            "of the force model (allowed: >= 100 km)"
        )
