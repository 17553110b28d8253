"""Exponential atmosphere with Vallado's table and the co-rotating relative wind. Batched.

rho(h) = rho0_k exp(-(h - h0_k) / H_k) on the band k with h0_k <= h < h0_{k+1}
(Vallado 2013, table 8-4 and eq. 8-33). Altitudes are geometric, above a spherical Earth of
radius R_EARTH.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.constants import OMEGA_EARTH

Array = NDArray[np.float64]

# Vallado 2013, table 8-4: base altitude [km], nominal density [kg/m^3], scale height [km].
_VALLADO_TABLE = np.array(
    [
        (0.0, 1.225, 7.249),
        (25.0, 3.899e-2, 6.349),
        (30.0, 1.774e-2, 6.682),
        (40.0, 3.972e-3, 7.554),
        (50.0, 1.057e-3, 8.382),
        (60.0, 3.206e-4, 7.714),
        (70.0, 8.770e-5, 6.549),
        (80.0, 1.905e-5, 5.799),
        (90.0, 3.396e-6, 5.382),
        (100.0, 5.297e-7, 5.877),
        (110.0, 9.661e-8, 7.263),
        (120.0, 2.438e-8, 9.473),
        (130.0, 8.484e-9, 12.636),
        (140.0, 3.845e-9, 16.149),
        (150.0, 2.070e-9, 22.523),
        (180.0, 5.464e-10, 29.740),
        (200.0, 2.789e-10, 37.105),
        (250.0, 7.248e-11, 45.546),
        (300.0, 2.418e-11, 53.628),
        (350.0, 9.518e-12, 53.298),
        (400.0, 3.725e-12, 58.515),
        (450.0, 1.585e-12, 60.828),
        (500.0, 6.967e-13, 63.822),
        (600.0, 1.454e-13, 71.835),
        (700.0, 3.614e-14, 88.667),
        (800.0, 1.170e-14, 124.64),
        (900.0, 5.245e-15, 181.05),
        (1000.0, 3.019e-15, 268.00),
    ]
)

BASE_ALTITUDE_M: Array = _VALLADO_TABLE[:, 0] * 1e3
"""Band base altitudes h0 [m]."""
NOMINAL_DENSITY_KG_M3: Array = _VALLADO_TABLE[:, 1].copy()
"""Band nominal densities rho0 [kg/m^3]."""
SCALE_HEIGHT_M: Array = _VALLADO_TABLE[:, 2] * 1e3
"""Band scale heights H [m]."""


def density(altitude_m: ArrayLike, density_scale: ArrayLike = 1.0) -> Array:
    """Atmospheric density [kg/m^3] at geometric altitude [m], times ``density_scale``.

    Shapes: altitude (...) -> (...). Altitudes above 1000 km use the last band (Vallado's
    convention); negative altitudes raise ValueError.
    """
    h = np.asarray(altitude_m, dtype=np.float64)
    if np.any(h < 0) or not np.all(np.isfinite(h)):
        raise ValueError(f"altitude_m: must be finite and >= 0 m, got min {np.min(h)}")
    return _density_unchecked(h, density_scale)


def _density_unchecked(h: Array, density_scale: ArrayLike = 1.0) -> Array:
    band = np.searchsorted(BASE_ALTITUDE_M, h, side="right") - 1
    band = np.clip(band, 0, len(BASE_ALTITUDE_M) - 1)
    rho = NOMINAL_DENSITY_KG_M3[band] * np.exp(-(h - BASE_ALTITUDE_M[band]) / SCALE_HEIGHT_M[band])
    return np.asarray(rho * np.asarray(density_scale, dtype=np.float64))


def relative_wind(r: Array, v: Array, omega_earth: float = OMEGA_EARTH) -> Array:
    """Velocity relative to an atmosphere co-rotating with Earth: v - omega x r.

    Shapes: r, v (..., 3) -> (..., 3) m/s (Vallado 2013 eq. 8-30).
    """
    v_rel = v.copy()
    v_rel[..., 0] += omega_earth * r[..., 1]
    v_rel[..., 1] -= omega_earth * r[..., 0]
    return v_rel
