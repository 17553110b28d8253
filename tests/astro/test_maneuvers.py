"""Delta-v references against textbook values, brute force and independent physics.

Truths: Vallado (2013) Example 6-1 (Hohmann LEO -> GEO, 3.935224 km/s); the paper's transfer
6878 km / 98 deg -> 7078 km / 98.5 deg: 126.8 m/s impulsive with the optimal plane-change split,
149.9 m/s Edelbaum (docs/ARCHITECTURE.md "Fuel reference"); drag make-up against the drag
integrated along a propagated orbit; the avoidance bound against the Jacobian of full two-body
propagation.
"""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, accel_drag, propagate
from hybridorbit.astro.elements import coe_to_rv, mean_to_rv
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.astro.maneuvers import (
    avoidance_dv_lower_bound,
    combined_transfer_dv,
    drag_makeup_dv,
    edelbaum_dv,
    hohmann_dv,
)

DEG = np.pi / 180.0
R_E_VALLADO = 6378.1363e3


def test_hohmann_vallado_example_6_1() -> None:
    """Vallado Example 6-1: r_i = 1.03 ER (191 km), r_f = 6.61 ER (GEO).

    Printed: dv_a = 2.457038 km/s, dv_b = 1.478187 km/s, total 3.935224 km/s.
    """
    dv1, dv2, total = hohmann_dv(1.03 * R_E_VALLADO, 6.61 * R_E_VALLADO, 398600.4418e9)
    assert dv1 / 1e3 == pytest.approx(2.457038, abs=1e-6)
    assert dv2 / 1e3 == pytest.approx(1.478187, abs=1e-6)
    assert total / 1e3 == pytest.approx(3.935224, abs=1e-6)


def test_hohmann_6570_to_42160_km() -> None:
    # The brief's rounding of the same example: 6570 km -> 42160 km, 3.935 km/s.
    _, _, total = hohmann_dv(6570e3, 42160e3)
    assert total / 1e3 == pytest.approx(3.935, abs=5e-4)


def test_hohmann_symmetric_and_batched() -> None:
    r1 = np.array([6878e3, 7000e3, 7078e3])
    r2 = np.array([7078e3, 7000e3, 6878e3])
    _, _, total = hohmann_dv(r1, r2)
    assert total.shape == (3,)
    assert total[0] == pytest.approx(total[2], rel=1e-14)  # down costs what up costs
    assert total[1] == 0.0
    # Small-change limit: dv = (v1 - v2) to first order in da (Vallado eq. 6-9 expansion).
    v1, v2 = np.sqrt(MU_EARTH / r1[0]), np.sqrt(MU_EARTH / r2[0])
    assert total[0] == pytest.approx(v1 - v2, rel=1e-3)


def test_paper_transfer_impulsive_optimal_split() -> None:
    total, split = combined_transfer_dv(6878e3, 98 * DEG, 7078e3, 98.5 * DEG)
    assert total == pytest.approx(126.8, abs=0.1)
    # The optimum puts a bit more than half of the turn on the slower, outer burn.
    assert 0.4 < split < 0.5
    # Brute force over the split (independent of the optimiser).
    v1, v2 = np.sqrt(MU_EARTH / 6878e3), np.sqrt(MU_EARTH / 7078e3)
    a_t = 0.5 * (6878e3 + 7078e3)
    vp = np.sqrt(MU_EARTH * (2 / 6878e3 - 1 / a_t))
    va = np.sqrt(MU_EARTH * (2 / 7078e3 - 1 / a_t))
    s = np.linspace(0, 1, 100001)
    di = 0.5 * DEG
    brute = np.sqrt(v1**2 + vp**2 - 2 * v1 * vp * np.cos(s * di)) + np.sqrt(
        va**2 + v2**2 - 2 * va * v2 * np.cos((1 - s) * di)
    )
    assert total == pytest.approx(brute.min(), abs=1e-6)
    assert split == pytest.approx(s[np.argmin(brute)], abs=1e-4)
    # Worse than the coplanar Hohmann, better than doing the plane change separately.
    hohmann = hohmann_dv(6878e3, 7078e3)[2]
    separate = hohmann + 2 * v2 * np.sin(di / 2)
    assert hohmann < total < separate


def test_combined_transfer_reduces_to_hohmann_and_is_batched() -> None:
    total, split = combined_transfer_dv(
        np.array([6878e3, 7000e3]), np.array([1.0, 1.0]), np.array([7078e3, 7300e3]), 1.0
    )
    assert total.shape == split.shape == (2,)
    np.testing.assert_allclose(total, hohmann_dv([6878e3, 7000e3], [7078e3, 7300e3])[2], rtol=1e-12)
    # Pure plane change at one radius: splitting only costs (sin is concave), so one burn does it
    # all, 2 v sin(di/2) (Curtis eq. 6.20).
    total, split = combined_transfer_dv(7000e3, 0.0, 7000e3, 10 * DEG)
    v = np.sqrt(MU_EARTH / 7000e3)
    assert total == pytest.approx(2 * v * np.sin(5 * DEG), rel=1e-9)
    assert split in (0.0, 1.0)


def test_paper_transfer_edelbaum() -> None:
    assert edelbaum_dv(6878e3, 98 * DEG, 7078e3, 98.5 * DEG) == pytest.approx(149.9, abs=0.1)


def test_edelbaum_limits() -> None:
    # Coplanar: the spiral costs the difference of circular speeds.
    v1, v2 = np.sqrt(MU_EARTH / 6878e3), np.sqrt(MU_EARTH / 7078e3)
    assert edelbaum_dv(6878e3, 0.0, 7078e3, 0.0) == pytest.approx(v1 - v2, rel=1e-12)
    # Same radius: pi/2 v di for a plane change at constant a (Edelbaum's out-of-plane result),
    # small-angle form of 2 v sin(pi/4 di).
    di = 1 * DEG
    assert edelbaum_dv(7e6, 0.0, 7e6, di) == pytest.approx(
        2 * np.sqrt(MU_EARTH / 7e6) * np.sin(np.pi / 4 * di), rel=1e-12
    )
    out = edelbaum_dv(np.array([6878e3, 7e6]), 0.0, 7078e3, np.array([0.0, 0.01]))
    assert out.shape == (2,)
    # continuous thrust never beats the impulsive optimum for the same change
    assert (
        edelbaum_dv(6878e3, 98 * DEG, 7078e3, 98.5 * DEG)
        > combined_transfer_dv(6878e3, 98 * DEG, 7078e3, 98.5 * DEG)[0]
    )


def test_drag_makeup_matches_decay_rehoist() -> None:
    """dv = 1/2 rho v^2 B T equals re-raising the King-Hele decay da = rho sqrt(mu a) B T."""
    a, span, ballistic = R_EARTH + 500e3, 86400.0, 0.0088
    dv = drag_makeup_dv(a, span, ballistic)
    rho = 6.967e-13  # Vallado table 8-4 at 500 km
    da = rho * np.sqrt(MU_EARTH * a) * ballistic * span
    assert dv == pytest.approx(da * np.sqrt(MU_EARTH / a) / (2 * a), rel=1e-12)
    # By hand: 27.7 m/day of decay at 500 km for Cd A/m = 0.0088, about 1.5 cm/s per day.
    assert dv == pytest.approx(0.5 * rho * MU_EARTH / a * ballistic * span, rel=1e-12)
    assert da == pytest.approx(27.74, abs=0.01)
    np.testing.assert_allclose(
        drag_makeup_dv(np.array([a, a]), span, ballistic, np.array([1.0, 1.5])), [dv, 1.5 * dv]
    )


def _drag_integral_one_orbit(fm: ForceModel, r: np.ndarray, v: np.ndarray) -> float:
    """Integral of |a_drag| (co-rotating air) along one propagated orbit (trapezoid, 300 pts)."""
    a = R_EARTH + 500e3
    s = np.concatenate([r, v, [500.0]])[None, :]
    period = 2 * np.pi * np.sqrt(a**3 / MU_EARTH)
    n = 300
    sc = Spacecraft()
    ballistic = sc.cd * sc.area_m2 / sc.wet_mass_kg
    mags = []
    for _ in range(n + 1):
        mags.append(np.linalg.norm(accel_drag(s[:, :3], s[:, 3:6], ballistic)))
        s = propagate(s, None, period / n, 1, fm, sc, check=False)
    return float(np.trapezoid(mags, dx=period / n))


def test_drag_makeup_matches_drag_integrated_along_an_orbit() -> None:
    a, inc = R_EARTH + 500e3, 98 * DEG
    period = 2 * np.pi * np.sqrt(a**3 / MU_EARTH)
    ballistic = 2.2 * 2.0 / 500.0
    want = drag_makeup_dv(a, period, ballistic)
    # Two-body circular orbit: only the co-rotating wind differs (+2% of drag at 98 deg).
    r, v = coe_to_rv(np.array([a, 0.0, inc, 0.0, 0.0, 0.0]))
    two_body = _drag_integral_one_orbit(ForceModel(j2_scale=0.0), r, v)
    assert two_body == pytest.approx(want, rel=0.03)
    assert two_body > want
    # With J2, from MEAN elements at a: within 10% (the docstring's ~5% J2 radius offset).
    r, v = mean_to_rv(np.array([a, 0.0, 0.0, inc, 0.0, 0.0]))
    assert _drag_integral_one_orbit(ForceModel(), r, v) == pytest.approx(want, rel=0.10)


def test_drag_makeup_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="span_s"):
        drag_makeup_dv(7e6, -1.0, 0.01)
    with pytest.raises(ValueError, match="ballistic_m2_kg"):
        drag_makeup_dv(7e6, 10.0, 0.0)
    with pytest.raises(ValueError, match="a: must be finite"):
        drag_makeup_dv(np.nan, 10.0, 0.01)


def _propagated_jacobian(a: float, lead: float) -> np.ndarray:
    """d(position at lead, in the chief's RTN frame)/d(impulse in RTN), by two-body propagation."""
    r, v = coe_to_rv(np.array([a, 0.0, 0.9, 0.2, 0.0, 0.0]))
    chief = np.concatenate([r, v, [500.0]])
    c0 = rtn_basis(r, v)
    dv = 0.01
    states = np.stack([chief] + [chief + np.r_[0, 0, 0, dv * c0[k], 0] for k in range(3)])
    fm = ForceModel(j2_scale=0.0, drag=False)
    out = propagate(states, None, lead, max(1, round(lead / 10)), fm, Spacecraft())
    c1 = rtn_basis(out[0, :3], out[0, 3:6])
    return np.stack([c1 @ (out[k + 1, :3] - out[0, :3]) / dv for k in range(3)], axis=1)


@pytest.mark.parametrize("lead", [300.0, 1500.0, 2800.0, 6000.0])
def test_avoidance_bound_matches_propagated_sensitivity(lead: float) -> None:
    a = R_EARTH + 500e3
    jac = _propagated_jacobian(a, lead)
    sigma = np.linalg.svd(jac, compute_uv=False)[0]
    got = avoidance_dv_lower_bound(200.0, 1000.0, lead, a)
    assert got == pytest.approx(800.0 / sigma, rel=2e-3)


def test_avoidance_bound_properties() -> None:
    a = R_EARTH + 500e3
    assert avoidance_dv_lower_bound(1500.0, 1000.0, 600.0, a) == 0.0  # already safe
    leads = np.array([600.0, 1200.0, 2400.0, 4800.0])
    dv = avoidance_dv_lower_bound(0.0, 1000.0, leads, a)
    assert np.all(np.diff(dv) < 0)  # earlier is cheaper
    # Long lead: along-track drift 3 dv t dominates (Curtis eq. 7.53).
    long = avoidance_dv_lower_bound(0.0, 1000.0, 10 * 5677.0, a)
    assert long == pytest.approx(1000.0 / (3 * 10 * 5677.0), rel=0.05)
    with pytest.raises(ValueError, match="lead_time_s"):
        avoidance_dv_lower_bound(0.0, 1000.0, 0.0, a)
