"""Classical elements, anomalies, Kepler's equation and J2 mean elements against outside truths.

Truths: Curtis (2014) Examples 3.2, 4.3 and 4.7 and Vallado (2013) Example 2-1 to their printed
precision; round trips over random orbits (hypothesis), including the circular and equatorial
conventions documented in ``hybridorbit.astro.elements``; J2 physics (secular RAAN rate,
sun-synchronous inclination, mean elements that stay constant while the osculating ones swing).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from hybridorbit.astro.constants import J2_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.astro.elements import (
    coe_to_rv,
    eccentric_to_mean,
    eccentric_to_true,
    mean_elements,
    mean_to_rv,
    mean_to_true,
    raan_rate_j2,
    rv_to_coe,
    solve_kepler,
    sun_synchronous_inclination,
    true_to_eccentric,
    true_to_mean,
)

MU_CURTIS = 398600e9  # Curtis uses mu = 398 600 km^3/s^2
DEG = np.pi / 180.0


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


# --- textbook examples ---------------------------------------------------------------------------


def test_rv_to_coe_curtis_example_4_3() -> None:
    """Curtis Example 4.3: r = (-6045, -3490, 2500) km, v = (-3.457, 6.618, 2.533) km/s."""
    r = np.array([-6045.0, -3490.0, 2500.0]) * 1e3
    v = np.array([-3.457, 6.618, 2.533]) * 1e3
    a, ecc, inc, raan, argp, nu = rv_to_coe(r, v, MU_CURTIS)
    h = np.linalg.norm(np.cross(r, v))
    assert h / 1e6 == pytest.approx(58310, abs=5)  # km^2/s, printed to 4 figures
    assert a / 1e3 == pytest.approx(8788, abs=0.5)
    assert ecc == pytest.approx(0.1712, abs=5e-5)
    assert inc / DEG == pytest.approx(153.2, abs=0.05)
    assert raan / DEG == pytest.approx(255.3, abs=0.05)
    assert argp / DEG == pytest.approx(20.07, abs=0.005)
    assert nu / DEG == pytest.approx(28.45, abs=0.005)


def test_coe_to_rv_curtis_example_4_7_hyperbolic() -> None:
    """Curtis Example 4.7: h = 80 000 km^2/s, e = 1.4, i = 30, RAAN = 40, argp = 60, nu = 30 deg."""
    h, ecc = 80000e6, 1.4
    a = h**2 / MU_CURTIS / (1 - ecc**2)  # negative: hyperbola
    coe = np.array([a, ecc, 30 * DEG, 40 * DEG, 60 * DEG, 30 * DEG])
    r, v = coe_to_rv(coe, MU_CURTIS)
    np.testing.assert_allclose(r / 1e3, [-4040, 4815, 3629], atol=0.5)
    assert v[0] / 1e3 == pytest.approx(-10.39, abs=0.005)
    np.testing.assert_allclose(v[1:] / 1e3, [-4.772, 1.744], atol=0.0005)
    # and back: the same elements (a < 0 for the hyperbola)
    back = rv_to_coe(r, v, MU_CURTIS)
    np.testing.assert_allclose(back[:2], [a, ecc], rtol=1e-12)
    np.testing.assert_allclose(back[2:], coe[2:], atol=1e-12)


def test_coe_to_rv_inverts_curtis_example_4_3() -> None:
    r = np.array([-6045.0, -3490.0, 2500.0]) * 1e3
    v = np.array([-3.457, 6.618, 2.533]) * 1e3
    r2, v2 = coe_to_rv(rv_to_coe(r, v, MU_CURTIS), MU_CURTIS)
    np.testing.assert_allclose(r2, r, rtol=1e-12)
    np.testing.assert_allclose(v2, v, rtol=1e-12)


def test_kepler_vallado_example_2_1() -> None:
    """Vallado Example 2-1: M = 235.4 deg, e = 0.4 -> E = 220.512 074 767 522 deg."""
    big_e = solve_kepler(235.4 * DEG, 0.4)
    assert big_e / DEG == pytest.approx(220.512074767522, abs=1e-10)


def test_kepler_curtis_example_3_2() -> None:
    """Curtis Example 3.2: e = 0.37255, M = 3.6029 rad -> E = 3.4794 rad."""
    assert solve_kepler(3.6029, 0.37255) == pytest.approx(3.4794, abs=5e-5)


def test_kepler_against_brentq_batched() -> None:
    rng = np.random.default_rng(3)
    m = rng.uniform(0, 2 * np.pi, 200)
    e = np.concatenate([rng.uniform(0, 0.99, 190), [0.0, 0.999, 0.9999, 0.5, 0.5, 0, 0, 0, 0, 0]])
    big_e = solve_kepler(m, e)
    for mi, ei, got in zip(m, e, big_e, strict=True):
        want = brentq(lambda x, mi=mi, ei=ei: x - ei * np.sin(x) - mi, 0.0, 2 * np.pi, xtol=1e-15)
        assert got == pytest.approx(want, abs=1e-11)


def test_kepler_rejects_bad_eccentricity() -> None:
    with pytest.raises(ValueError, match="ecc"):
        solve_kepler(1.0, 1.0)
    with pytest.raises(ValueError, match="ecc"):
        solve_kepler(1.0, -0.1)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 0.99), st.floats(0.0, 2 * np.pi, exclude_max=True))
def test_anomaly_round_trips(ecc: float, nu: float) -> None:
    big_e = true_to_eccentric(nu, ecc)
    assert _angle_diff(eccentric_to_true(big_e, ecc), nu) < 1e-9
    m = true_to_mean(nu, ecc)
    assert _angle_diff(eccentric_to_mean(big_e, ecc), m) < 1e-12
    assert _angle_diff(mean_to_true(m, ecc), nu) < 1e-8


def test_anomalies_at_apses() -> None:
    # Periapsis and apoapsis: all three anomalies coincide (0 and pi), for any e.
    for ecc in (0.1, 0.7):
        assert true_to_mean(0.0, ecc) == pytest.approx(0.0, abs=1e-15)
        assert true_to_mean(np.pi, ecc) == pytest.approx(np.pi, abs=1e-12)
        assert mean_to_true(np.pi, ecc) == pytest.approx(np.pi, abs=1e-12)


# --- round trips (hypothesis) --------------------------------------------------------------------

a_st = st.floats(6.6e6, 5e7)
angle_st = st.floats(0.0, 2 * np.pi, exclude_max=True)


def _check_state_round_trip(coe: np.ndarray) -> np.ndarray:
    r, v = coe_to_rv(coe)
    back = rv_to_coe(r, v)
    r2, v2 = coe_to_rv(back)
    scale_r = np.linalg.norm(r)
    np.testing.assert_allclose(r2, r, atol=1e-9 * scale_r)
    np.testing.assert_allclose(v2, v, atol=1e-9 * np.linalg.norm(v))
    return back


@settings(max_examples=80, deadline=None)
@given(a_st, st.floats(1e-6, 0.9), st.floats(1e-6, np.pi - 1e-6), angle_st, angle_st, angle_st)
def test_round_trip_general_elliptic(
    a: float, ecc: float, inc: float, raan: float, argp: float, nu: float
) -> None:
    coe = np.array([a, ecc, inc, raan, argp, nu])
    back = _check_state_round_trip(coe)
    np.testing.assert_allclose(back[:2], coe[:2], rtol=1e-8, atol=1e-9)
    assert back[2] == pytest.approx(inc, abs=1e-9)
    # Elements themselves (the singular ones are only defined up to the element conditioning).
    assert _angle_diff(back[3], raan) < 1e-9 / min(1.0, np.sin(inc))
    assert _angle_diff(back[4] + back[5], argp + nu) < 1e-7 / min(1.0, np.sin(inc))


@settings(max_examples=40, deadline=None)
@given(a_st, st.floats(1e-3, np.pi - 1e-3), angle_st, angle_st)
def test_round_trip_circular_convention(a: float, inc: float, raan: float, u: float) -> None:
    """Circular: argp = 0 and nu is the argument of latitude u (from the ascending node)."""
    coe = np.array([a, 0.0, inc, raan, 0.0, u])
    back = _check_state_round_trip(coe)
    assert back[1] < 1e-10
    assert back[4] == 0.0
    assert _angle_diff(back[5], u) < 1e-9
    assert _angle_diff(back[3], raan) < 1e-9


@settings(max_examples=40, deadline=None)
@given(a_st, st.floats(1e-4, 0.9), angle_st, angle_st, st.booleans())
def test_round_trip_equatorial_convention(
    a: float, ecc: float, lon_peri: float, nu: float, retrograde: bool
) -> None:
    """Equatorial: raan = 0 and argp is the longitude of periapsis from the x axis."""
    inc = np.pi if retrograde else 0.0
    coe = np.array([a, ecc, inc, 0.0, lon_peri, nu])
    back = _check_state_round_trip(coe)
    assert back[3] == 0.0
    assert back[2] == pytest.approx(inc, abs=1e-12)
    # Prograde: longitude of periapsis measured eastward from x; retrograde: the in-plane angle
    # measured in the orbit's own sense (atan2 about h), as rv_to_coe documents.
    peri_dir = np.array([np.cos(lon_peri), np.sin(lon_peri) * (1 if not retrograde else -1)])
    got_dir = np.array([np.cos(back[4]), np.sin(back[4]) * (1 if not retrograde else -1)])
    np.testing.assert_allclose(got_dir, peri_dir, atol=1e-7)
    assert _angle_diff(back[5], nu) < 1e-7


@settings(max_examples=30, deadline=None)
@given(a_st, angle_st, st.booleans())
def test_round_trip_circular_equatorial_convention(
    a: float, true_lon: float, retrograde: bool
) -> None:
    """Circular and equatorial: raan = argp = 0 and nu is the true longitude."""
    inc = np.pi if retrograde else 0.0
    coe = np.array([a, 0.0, inc, 0.0, 0.0, true_lon])
    back = _check_state_round_trip(coe)
    assert back[3] == 0.0 and back[4] == 0.0
    r, _ = coe_to_rv(coe)
    assert r[2] == pytest.approx(0.0, abs=1e-6)
    if not retrograde:
        # True longitude is the angle of r from the x axis, eastward.
        assert _angle_diff(np.arctan2(r[1], r[0]), true_lon) < 1e-12
    assert _angle_diff(back[5], true_lon) < 1e-9


def test_round_trip_batched_shapes() -> None:
    rng = np.random.default_rng(0)
    coe = np.stack(
        [
            rng.uniform(6.7e6, 8e6, (4, 5)),
            rng.uniform(0, 0.3, (4, 5)),
            rng.uniform(0.01, 3.1, (4, 5)),
            rng.uniform(0, 6.28, (4, 5)),
            rng.uniform(0, 6.28, (4, 5)),
            rng.uniform(0, 6.28, (4, 5)),
        ],
        axis=-1,
    )
    r, v = coe_to_rv(coe)
    assert r.shape == v.shape == (4, 5, 3)
    back = rv_to_coe(r, v)
    assert back.shape == (4, 5, 6)
    np.testing.assert_allclose(back, coe, rtol=1e-9, atol=1e-9)


# --- bad input -----------------------------------------------------------------------------------


def test_rv_to_coe_rejects_non_finite() -> None:
    with pytest.raises(ValueError, match="r: must be finite, got nan"):
        rv_to_coe([np.nan, 7e6, 0.0], [0.0, 0.0, 7.5e3])
    with pytest.raises(ValueError, match="v: must be finite, got inf"):
        rv_to_coe([7e6, 0.0, 0.0], [0.0, np.inf, 0.0])


def test_rv_to_coe_rejects_rectilinear() -> None:
    with pytest.raises(ValueError, match="r x v"):
        rv_to_coe([7e6, 0.0, 0.0], [1e3, 0.0, 0.0])


def test_coe_to_rv_rejects_bad_elements() -> None:
    with pytest.raises(ValueError, match="coe: must be finite, got nan"):
        coe_to_rv([7e6, 0.0, np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"ecc: must be >= 0, got -0\.1"):
        coe_to_rv([7e6, -0.1, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="a: must be > 0"):
        coe_to_rv([-7e6, 0.1, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 6\)"):
        coe_to_rv([7e6, 0.1, 0.0])


# --- J2 secular theory ---------------------------------------------------------------------------


def test_sun_synchronous_inclination_500_km() -> None:
    """Sun-synchronous inclination at 500 km altitude is about 97.4 deg (Vallado fig. 11-14)."""
    inc = sun_synchronous_inclination(R_EARTH + 500e3)
    assert inc / DEG == pytest.approx(97.4, abs=0.05)
    # Its RAAN rate is the Sun's mean motion, 0.9856 deg/day.
    rate = raan_rate_j2(R_EARTH + 500e3, 0.0, inc) * 86400 / DEG
    assert rate == pytest.approx(360 / 365.2422, rel=1e-9)


def test_sun_synchronous_inclination_impossible_orbit() -> None:
    with pytest.raises(ValueError, match="sun-synchronous"):
        sun_synchronous_inclination(5 * R_EARTH)


def _propagate_history(
    state0: np.ndarray, step_s: float, n_steps: int, substeps: int, fm: ForceModel
) -> np.ndarray:
    states = np.empty((n_steps + 1, *state0.shape))
    states[0] = state0
    s = state0
    for k in range(n_steps):
        s = propagate(s, None, step_s, substeps, fm, Spacecraft(), check=False)
        states[k + 1] = s
    return states


def _circular_mean_state(a: float, inc: float, raan: float = 0.3, u: float = 0.0) -> np.ndarray:
    r, v = mean_to_rv(np.array([a, 0.0, 0.0, inc, raan, u]))
    return np.concatenate([r, v, [500.0]])[None, :]


def _fit_raan_rate(days: float, step_s: float, substeps: int) -> tuple[float, float]:
    a, inc = 6878e3, 98 * DEG
    fm = ForceModel(drag=False)
    n_steps = round(days * 86400 / step_s)
    hist = _propagate_history(_circular_mean_state(a, inc), step_s, n_steps, substeps, fm)
    mean = mean_elements(hist[:, 0, :3], hist[:, 0, 3:6])
    t = np.arange(n_steps + 1) * step_s
    raan = np.unwrap(mean[:, 4])
    slope = np.polyfit(t, raan, 1)[0]
    return float(slope), float(raan_rate_j2(a, 0.0, inc))


def test_j2_raan_drift_ten_days() -> None:
    """Issue 2: linear fit over 10 days within 1% of the analytic secular rate (a 6878 km, 98 deg).

    RK4 with 2 x 30 s substeps per 60 s sample (about 3 s): the step error is far below what a
    1% rate check can see.
    """
    slope, want = _fit_raan_rate(10.0, 60.0, 2)
    assert slope == pytest.approx(want, rel=0.01)


# --- mean elements -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def j2_day() -> tuple[np.ndarray, np.ndarray]:
    """One day of J2-only propagation from a circular 6878 km / 98 deg mean orbit, every 60 s."""
    hist = _propagate_history(
        _circular_mean_state(6878e3, 98 * DEG), 60.0, 1440, 4, ForceModel(drag=False)
    )
    r, v = hist[:, 0, :3], hist[:, 0, 3:6]
    return rv_to_coe(r, v), mean_elements(r, v)


def test_mean_a_constant_while_osculating_swings(j2_day: tuple[np.ndarray, np.ndarray]) -> None:
    osc, mean = j2_day
    osc_swing = np.ptp(osc[:, 0])
    # Osculating a swings by 2 k a sin^2 i = 3 J2 R^2/a sin^2 i, about 19 km.
    k_swing = 3 * J2_EARTH * R_EARTH**2 / 6878e3 * np.sin(98 * DEG) ** 2
    assert osc_swing == pytest.approx(k_swing, rel=0.05)
    assert 17e3 < osc_swing < 21e3
    assert np.ptp(mean[:, 0]) < 100.0
    assert abs(np.mean(mean[:, 0]) - 6878e3) < 100.0


def test_mean_inclination_constant_while_osculating_swings(
    j2_day: tuple[np.ndarray, np.ndarray],
) -> None:
    osc, mean = j2_day
    osc_swing_deg = np.ptp(osc[:, 2]) / DEG
    # di = k/4 sin 2i cos 2u: peak-to-peak k/2 |sin 2i|, about 0.011 deg here.
    assert osc_swing_deg == pytest.approx(0.011, abs=0.002)
    assert np.ptp(mean[:, 3]) / DEG < 1e-3


def test_mean_eccentricity_stays_small(j2_day: tuple[np.ndarray, np.ndarray]) -> None:
    osc, mean = j2_day
    # The osculating e of a mean-circular orbit is ~k (about 1e-3); the mean e-vector stays ~0.
    assert np.max(osc[:, 1]) > 5e-4
    assert np.max(np.hypot(mean[:, 1], mean[:, 2])) < 2e-4


@settings(max_examples=30, deadline=None)
@given(
    st.floats(6.65e6, 7.6e6),
    st.floats(-1e-3, 1e-3),
    st.floats(-1e-3, 1e-3),
    st.floats(0.2, 2.9),
    angle_st,
    angle_st,
)
def test_mean_to_rv_inverts_mean_elements(
    a: float, ex: float, ey: float, inc: float, raan: float, u: float
) -> None:
    target = np.array([a, ex, ey, inc, raan, u])
    r, v = mean_to_rv(target)
    got = mean_elements(r, v)
    assert got[0] == pytest.approx(a, abs=1e-3)  # 1 mm
    np.testing.assert_allclose(got[1:3], target[1:3], atol=1e-9)
    assert got[3] == pytest.approx(inc, abs=1e-10)
    assert _angle_diff(got[4], raan) < 1e-10
    assert _angle_diff(got[5], u) < 1e-8


def test_osculating_circular_state_sits_below_in_mean_a() -> None:
    """At u = 0 an osculating-circular state has mean a = a - k a sin^2 i (about 9.4 km less)."""
    a, inc = 6878e3, 98 * DEG
    r, v = coe_to_rv(np.array([a, 0.0, inc, 0.0, 0.0, 0.0]))
    mean = mean_elements(r, v)
    k = 1.5 * J2_EARTH * (R_EARTH / a) ** 2
    assert a - mean[0] == pytest.approx(k * a * np.sin(inc) ** 2, rel=1e-12)
    assert 9.0e3 < a - mean[0] < 9.8e3
