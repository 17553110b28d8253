"""Barrier kernels: the float fast path equals the batched numpy kernels, and the rows have
the geometry the derivations say (signs, lever arm, discrete CBF exactness on a line)."""

import numpy as np
import pytest

from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig
from hybridorbit.safety.barriers import (
    braking_barrier,
    braking_rows,
    crossing_rows,
    cw_miss_gradient,
    rtn_basis,
)

from .test_qp_crosscheck import FILTERS, _instance


def test_float_path_builds_the_same_qp_as_the_batched_kernels():
    rng = np.random.default_rng(17)
    fast = [CBFSafetyFilter(c) for c in FILTERS]
    batched = [CBFSafetyFilter(c) for c in FILTERS]
    for f in batched:
        f._scalar_max = 0  # force the numpy kernels
    seen_kinds = set()
    for i in range(300):
        u, r, v, mass, obs = _instance(rng)
        if obs.count and rng.random() < 0.5:  # drift, forced kinds, propagated geometry
            kinds = rng.choice(["auto", "proximity", "crossing"], size=obs.count).tolist()
            geo = {}
            if rng.random() < 0.5:
                nu = obs.rel_velocity
                t_go = -np.einsum("ki,ki->k", obs.rel_position, nu) / np.einsum("ki,ki->k", nu, nu)
                geo = {
                    # next closest approach: never in the past (Obstacles refuses t < 0)
                    "time_to_ca": np.abs(t_go + rng.normal(size=obs.count)),
                    "miss_vector": obs.rel_position
                    + nu * t_go[:, None]
                    + rng.normal(size=(obs.count, 3)),
                }
            obs = Obstacles(
                obs.rel_position,
                obs.rel_velocity,
                obs.radius,
                covariance=obs.covariance,
                accel_drift=rng.normal(size=(obs.count, 3)) * 1e-3,
                kind=kinds,
                **geo,
            )
        j = i % len(FILTERS)
        a1, r1 = fast[j].filter(u, r, v, mass, obs)
        a2, r2 = batched[j].filter(u, r, v, mass, obs)
        q1, q2 = fast[j].qp_data(), batched[j].qp_data()
        np.testing.assert_allclose(q1.A, q2.A, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(np.maximum(q1.l, -1e6), np.maximum(q2.l, -1e6), atol=1e-10)
        np.testing.assert_allclose(a1, a2, atol=1e-9)
        assert (r1.n_proximity, r1.n_crossing) == (r2.n_proximity, r2.n_crossing)
        seen_kinds.add((r1.n_proximity > 0, r1.n_crossing > 0))
    assert (True, True) in seen_kinds


def test_head_on_crossing_uses_a_perpendicular_direction():
    flt = CBFSafetyFilter(SafetyConfig(dt_s=30.0))
    r, v = np.array([6878e3, 0, 0]), np.array([0, 7612.6, 0])
    obs = Obstacles([[0.0, 3.0e6, 0.0]], [[0.0, -1000.0, 0.0]], [0.0])  # exact head-on
    a, rec = flt.filter([0.0, 0.0, 0.0], r, v, 500.0, obs)
    assert rec.active and np.all(np.isfinite(a))
    assert abs(a[1]) < 1e-9  # pushes across the line of approach, not along it
    assert np.linalg.norm(a) > 0.0


def test_braking_barrier_gradient_matches_finite_differences():
    rng = np.random.default_rng(2)
    p, w = rng.normal(size=(6, 3)) * 500, rng.normal(size=(6, 3))
    c, sig, ab, v0 = np.full(6, 200.0), np.array([1, 1, 1, -1, -1, -1.0]), 0.02, 0.3
    p[3:] *= 0.2  # inside-sphere rows for sigma = -1
    h, dp, dw = braking_barrier(p, w, c, sig, ab, v0)
    eps = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        hp, _, _ = braking_barrier(p + e, w, c, sig, ab, v0)
        hw, _, _ = braking_barrier(p, w + e, c, sig, ab, v0)
        np.testing.assert_allclose((hp - h) / eps, dp[:, k], rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose((hw - h) / eps, dw[:, k], rtol=1e-4, atol=1e-7)


def test_braking_row_is_exact_to_first_order_in_the_thrust():
    """h after one period with thrust F equals h_pred + (g . F) up to O(F^2)."""
    rng = np.random.default_rng(3)
    p, w = rng.normal(size=(4, 3)) * 400, rng.normal(size=(4, 3))
    dt, m = 10.0, 500.0
    g, b, h_now = braking_rows(p, w, None, 200.0, 1.0, 0.02, 0.2, dt, 0.3, -1.0, m)
    for scale in (1e-3, 1e-2):
        f = rng.normal(size=(4, 3)) * scale
        acc = -f / m
        p1 = p + w * dt + 0.5 * acc * dt * dt
        w1 = w + acc * dt
        h1, _, _ = braking_barrier(p1, w1, 200.0, 1.0, 0.02, 0.2)
        lin = (1.0 - 0.3) * h_now - b + np.einsum("ki,ki->k", g, f)
        assert np.max(np.abs(h1 - lin)) < 50.0 * scale**2 + 1e-12


def test_crossing_lever_arm_and_direction():
    rho = np.array([[500.0, -3.0e5, 0.0]])
    nu = np.array([[0.0, 1000.0, 0.0]])
    g, b, h, active, t_go, m_hat = crossing_rows(
        rho, nu, None, np.array([1050.0]), np.array([[1.0, 0, 0]]), 30.0, 0.5, 500.0, 6000.0
    )
    assert t_go[0] == pytest.approx(300.0) and active[0]
    np.testing.assert_allclose(m_hat[0], [1.0, 0.0, 0.0])
    # miss grows by dt (t_go - dt/2) F / m when the spacecraft pushes along -m_hat
    np.testing.assert_allclose(g[0], [-30.0 * (300.0 - 15.0) / 500.0, 0.0, 0.0])
    assert h[0] == pytest.approx(-550.0) and b[0] == pytest.approx(275.0)


def test_cw_lever_matches_clohessy_wiltshire_propagation():
    """g . F equals m_hat . (minus the spacecraft's CW displacement at t_go) for a thrust held
    over dt, to the midpoint rule's accuracy; and tends to the straight-line lever as n -> 0."""
    from scipy.linalg import expm

    from .test_closed_loop import _cw_matrix

    n, dt, mass, t_go = 1.1e-3, 30.0, 500.0, 2700.0
    r, v = np.array([7.0e6, 1.0e5, 3.0e5]), np.array([-100.0, 7.5e3, 300.0])
    c = rtn_basis(r, v)
    rng = np.random.default_rng(4)
    m_hat = rng.normal(size=(5, 3))
    m_hat /= np.linalg.norm(m_hat, axis=1)[:, None]
    g = cw_miss_gradient(m_hat, np.full(5, t_go), dt, n, c, mass)
    a = np.zeros((9, 9))
    a[:6, :6] = _cw_matrix(n)
    a[3:6, 6:9] = np.eye(3)
    push = expm(a * dt)
    coast = expm(_cw_matrix(n) * (t_go - dt))
    for k in range(5):
        f_eci = rng.normal(size=3)
        x = push @ np.concatenate((np.zeros(6), c @ f_eci / mass))
        disp_rtn = (coast @ x[:6])[:3]
        expected = -m_hat[k] @ (c.T @ disp_rtn)
        assert g[k] @ f_eci == pytest.approx(expected, rel=2e-3, abs=1e-9)
    g0 = cw_miss_gradient(m_hat, np.full(5, 300.0), dt, 1e-9, c, mass)
    np.testing.assert_allclose(g0, -m_hat * dt * (300.0 - dt / 2) / mass, rtol=1e-5, atol=1e-5)


def _two_body_j2(t, y, mu=3.986004418e14, j2=1.08262668e-3, re=6378137.0):
    out = np.empty_like(y)
    for i in range(0, y.size, 6):
        x = y[i : i + 3]
        r2 = x @ x
        z2 = x[2] ** 2 / r2
        k = 1.5 * j2 * re * re / r2
        base = -mu / r2**1.5
        f = np.array([1 + k * (1 - 5 * z2), 1 + k * (1 - 5 * z2), 1 + k * (3 - 5 * z2)])
        out[i : i + 3] = y[i + 3 : i + 6]
        out[i + 3 : i + 6] = base * f * x  # Curtis eq. 12.30 (J2 perturbation)
    return out


def test_propagated_closest_approach_matches_dop853():
    """An encounter built backwards from its closest approach with scipy's DOP853 (point
    mass + J2): the filter's RK4 search finds the same time and miss vector."""
    from scipy.integrate import solve_ivp

    from hybridorbit.safety.barriers import propagated_closest_approach

    mu = 3.986004418e14
    r_tca = np.array([6878e3, 0.0, 0.0])
    v_sc = np.array([0.0, np.sqrt(mu / 6878e3) * np.cos(0.3), np.sqrt(mu / 6878e3) * np.sin(0.3)])
    v_deb = np.array([0.0, v_sc[1], -v_sc[2]])  # crossing plane: ~4.5 km/s relative
    miss = np.array([0.0, 300.0, 600.0])
    miss -= (miss @ (v_deb - v_sc)) / np.sum((v_deb - v_sc) ** 2) * (v_deb - v_sc)
    y_tca = np.concatenate((r_tca, v_sc, r_tca + miss, v_deb))
    back = solve_ivp(_two_body_j2, (0.0, -1800.0), y_tca, method="DOP853", rtol=1e-12, atol=1e-6)
    y0 = back.y[:, -1]
    args = (
        y0[:3], y0[3:6], (y0[6:9] - y0[:3])[None], (y0[9:] - y0[3:6])[None],
        6000.0, 30.0, mu, 1.08262668e-3, 6378137.0,
    )  # fmt: skip
    t_go, m = propagated_closest_approach(*args, wait_for_approach=True)
    assert t_go[0] == pytest.approx(1800.0, abs=0.01)
    np.testing.assert_allclose(m[0], miss, atol=1.0)
    # 1800 s before this TCA the pair is still separating from the previous node crossing:
    # without waiting for the approach there is no encounter yet
    t_now, _ = propagated_closest_approach(*args)
    assert np.isinf(t_now[0])
    y1 = solve_ivp(_two_body_j2, (0.0, -900.0), y_tca, method="DOP853", rtol=1e-12, atol=1e-6)
    y1 = y1.y[:, -1]
    t1, m1 = propagated_closest_approach(
        y1[:3], y1[3:6], (y1[6:9] - y1[:3])[None], (y1[9:] - y1[3:6])[None],
        6000.0, 30.0, mu, 1.08262668e-3, 6378137.0,
    )  # fmt: skip
    assert t1[0] == pytest.approx(900.0, abs=0.05)
    np.testing.assert_allclose(m1[0], miss, atol=1.0)
    # the straight-line model sees this pair separating (no encounter ahead) or far off
    rho, nu = y0[6:9] - y0[:3], y0[9:] - y0[3:6]
    t_line = -(rho @ nu) / (nu @ nu)
    assert t_line < 0.0 or np.linalg.norm(rho + nu * t_line - miss) > 1e4
