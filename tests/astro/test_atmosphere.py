"""Exponential atmosphere: table values at table altitudes (km/m slips), bands, scale, wind."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.atmosphere import (
    BASE_ALTITUDE_M,
    NOMINAL_DENSITY_KG_M3,
    SCALE_HEIGHT_M,
    density,
    relative_wind,
)
from hybridorbit.astro.constants import OMEGA_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, accel_drag, state_derivative

# A few rows of Vallado (2013) table 8-4, typed in from the book (km, kg/m^3, km).
VALLADO_ROWS = [
    (0.0, 1.225, 7.249),
    (100.0, 5.297e-7, 5.877),
    (150.0, 2.070e-9, 22.523),
    (300.0, 2.418e-11, 53.628),
    (400.0, 3.725e-12, 58.515),
    (450.0, 1.585e-12, 60.828),
    (500.0, 6.967e-13, 63.822),
    (600.0, 1.454e-13, 71.835),
    (1000.0, 3.019e-15, 268.00),
]


@pytest.mark.parametrize(("h_km", "rho0", "scale_km"), VALLADO_ROWS)
def test_density_at_table_altitude_equals_table(h_km: float, rho0: float, scale_km: float) -> None:
    assert density(h_km * 1e3) == pytest.approx(rho0, rel=1e-14)
    # One scale height up inside the same band: rho0 / e (catches km/m and H slips).
    h_up = h_km + 0.5 * scale_km if h_km < 1000 else h_km + scale_km
    want = rho0 * np.exp(-(h_up - h_km) / scale_km)
    assert density(h_up * 1e3) == pytest.approx(want, rel=1e-12)


def test_every_band_base_returns_its_nominal_density() -> None:
    rho = density(BASE_ALTITUDE_M)
    np.testing.assert_allclose(rho, NOMINAL_DENSITY_KG_M3, rtol=1e-14)
    assert BASE_ALTITUDE_M[22] == 500e3 and SCALE_HEIGHT_M[22] == 63.822e3


def test_density_hand_value_550_km() -> None:
    # 550 km lies in the 500 km band: 6.967e-13 exp(-50 / 63.822) = 3.1836e-13 kg/m^3.
    assert density(550e3) == pytest.approx(3.1836e-13, rel=1e-4)


def test_density_decreases_with_altitude_and_scales() -> None:
    h = np.linspace(100e3, 1200e3, 2001)
    rho = density(h)
    assert np.all(np.diff(rho) < 0)
    np.testing.assert_allclose(density(h, 1.5), 1.5 * rho, rtol=1e-15)
    per_member = density(np.array([400e3, 500e3]), np.array([1.0, 2.0]))
    np.testing.assert_allclose(per_member, [3.725e-12, 2 * 6.967e-13], rtol=1e-14)


def test_density_rejects_bad_altitude() -> None:
    with pytest.raises(ValueError, match="altitude_m"):
        density(-1.0)
    with pytest.raises(ValueError, match="altitude_m"):
        density(np.nan)


def test_relative_wind_of_co_rotating_object_is_zero() -> None:
    r = np.array([[R_EARTH + 500e3, 0.0, 0.0], [0.0, 7e6, 1e6]])
    v_corot = np.cross([0.0, 0.0, OMEGA_EARTH], r)
    np.testing.assert_allclose(relative_wind(r, v_corot), 0.0, atol=1e-12)
    # a still object sees the wind omega x r
    np.testing.assert_allclose(relative_wind(r, np.zeros_like(r)), -v_corot, atol=1e-12)


def test_drag_kernels_use_the_table_density() -> None:
    """accel_drag and the fused propagator kernel both give 1/2 rho B v_rel^2 with the table rho."""
    rng = np.random.default_rng(7)
    alt = rng.uniform(150e3, 1100e3, 64)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = dirs * (R_EARTH + alt)[:, None]
    v = np.cross(rng.normal(size=(64, 3)), r)
    v *= 7.5e3 / np.linalg.norm(v, axis=1, keepdims=True)
    ballistic = 2.2 * 2.0 / 500.0
    v_rel = relative_wind(r, v)
    want = -0.5 * density(alt)[:, None] * ballistic * np.linalg.norm(v_rel, axis=1)[:, None] * v_rel
    np.testing.assert_allclose(accel_drag(r, v, ballistic), want, rtol=1e-13)
    # Fused kernel with gravity switched off (mu = 0) leaves drag alone.
    state = np.concatenate([r, v, np.full((64, 1), 500.0)], axis=1)
    fused = state_derivative(state, np.zeros((64, 3)), ForceModel(mu=0.0), Spacecraft())
    np.testing.assert_allclose(fused[:, 3:6], want, rtol=1e-12)
