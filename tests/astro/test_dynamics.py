"""Truth dynamics against conservation laws, an independent integrator and textbook formulas.

* two-body: specific energy and angular momentum conserved to 1e-9 over 10 orbits at 10 s;
* RK4 within 1 m of scipy's DOP853 (rtol 1e-12, atol 1e-6) after one orbit at 500 km with J2,
  and with drag and thrust too;
* drag: decay rate of the mean a within 10% of da/dt = -rho sqrt(mu a) Cd A / m;
* thrust: mass flow F / (Isp g0), and a one-orbit tangential burn lowers the circular speed by
  the rocket-equation Delta-v Isp g0 ln(m0/m1) (Edelbaum's coplanar spiral);
* the kernel's derivative equals the textbook terms written out here (two-body, Vallado eq. 8-30
  J2, eq. 8-28 drag with the table density, thrust rotated by ``rtn_to_eci``).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hybridorbit.astro.atmosphere import density, relative_wind
from hybridorbit.astro.constants import G0, J2_EARTH, MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import (
    ForceModel,
    Propagator,
    Spacecraft,
    accel_j2,
    accel_two_body,
    propagate,
    rk4_step,
    state_derivative,
    thrust_rtn_newtons,
    validate_states,
)
from hybridorbit.astro.elements import coe_to_rv, mean_elements, mean_to_rv, rv_to_coe
from hybridorbit.astro.frames import rtn_to_eci

DEG = np.pi / 180.0
A0 = R_EARTH + 500e3
PERIOD = 2 * np.pi * np.sqrt(A0**3 / MU_EARTH)
TWO_BODY = ForceModel(j2_scale=0.0, drag=False)


def _state(coe: list[float], mass: float = 500.0) -> np.ndarray:
    r, v = coe_to_rv(np.array(coe))
    return np.concatenate([r, v, [mass]])[None, :]


def _textbook_gravity(r: np.ndarray, mu: float = MU_EARTH, j2=J2_EARTH) -> np.ndarray:
    """-mu r / |r|^3 plus J2 (Vallado 2013 eq. 8-30, Curtis eq. 12.30):
    -3/2 J2 mu R^2 / r^5 [x (1 - 5 z^2/r^2), y (1 - 5 z^2/r^2), z (3 - 5 z^2/r^2)]."""
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    z2_r2 = (r[..., 2:3] / rn) ** 2
    shape = np.concatenate([1.0 - 5.0 * z2_r2, 1.0 - 5.0 * z2_r2, 3.0 - 5.0 * z2_r2], axis=-1)
    factor = -1.5 * np.asarray(j2)[..., None] * mu * R_EARTH**2 / rn**5
    return -mu * r / rn**3 + factor * r * shape


def _textbook_drag(r: np.ndarray, v: np.ndarray, ballistic, density_scale=1.0) -> np.ndarray:
    """-1/2 rho (Cd A / m) |v_rel| v_rel (Vallado eq. 8-28), rho from the table's density()."""
    rho = density(np.linalg.norm(r, axis=-1) - R_EARTH, density_scale)
    v_rel = relative_wind(r, v)
    return (-0.5 * rho * ballistic * np.linalg.norm(v_rel, axis=-1))[..., None] * v_rel


def _reference_rhs(fm: ForceModel, sc: Spacecraft, thrust_rtn: np.ndarray):
    """Right-hand side built from the textbook terms above, for scipy."""

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        r, v, m = y[None, :3], y[None, 3:6], y[6]
        acc = _textbook_gravity(r, fm.mu, fm.j2 * fm.j2_scale)
        if fm.drag:
            acc = acc + _textbook_drag(r, v, sc.cd * sc.area_m2 / m, fm.density_scale)
        acc = acc + rtn_to_eci(r, v, thrust_rtn[None, :]) / m
        mdot = -np.linalg.norm(thrust_rtn) / (sc.isp_s * G0)
        return np.concatenate([v[0], acc[0], [mdot]])

    return rhs


# --- two-body conservation -----------------------------------------------------------------------


def test_two_body_conserves_energy_and_angular_momentum_10_orbits() -> None:
    s0 = _state([A0, 0.01, 98 * DEG, 0.3, 0.5, 0.0])
    n_steps = round(10 * PERIOD / 10.0)
    s1 = propagate(s0, None, n_steps * 10.0, n_steps, TWO_BODY, Spacecraft())

    def invariants(s: np.ndarray) -> tuple[float, np.ndarray]:
        r, v = s[0, :3], s[0, 3:6]
        return 0.5 * v @ v - MU_EARTH / np.linalg.norm(r), np.cross(r, v)

    e0, h0 = invariants(s0)
    e1, h1 = invariants(s1)
    assert abs(e1 - e0) / abs(e0) < 1e-9
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 1e-9
    assert s1[0, 6] == 500.0  # no thrust, no mass flow


def test_two_body_returns_to_start_after_one_period() -> None:
    s0 = _state([A0, 0.0, 98 * DEG, 0.0, 0.0, 0.0])
    n = 600
    s1 = propagate(s0, None, PERIOD, n, TWO_BODY, Spacecraft())
    assert np.linalg.norm(s1[0, :3] - s0[0, :3]) < 0.05  # 5 cm after 40 000 km


# --- against scipy DOP853 ------------------------------------------------------------------------


def _compare_with_dop853(fm: ForceModel, thrust: np.ndarray, step_s: float) -> float:
    sc = Spacecraft()
    s0 = _state([A0, 0.001, 98 * DEG, 0.3, 0.5, 0.2])
    n_steps = round(PERIOD / step_s)
    t_end = n_steps * step_s
    ours = propagate(s0, thrust, t_end, n_steps, fm, sc)[0]
    ref = solve_ivp(
        _reference_rhs(fm, sc, thrust),
        (0.0, t_end),
        s0[0],
        method="DOP853",
        rtol=1e-12,
        atol=1e-6,
    )
    assert ref.success
    return float(np.linalg.norm(ours[:3] - ref.y[:3, -1]))


def test_rk4_matches_dop853_one_orbit_with_j2() -> None:
    err = _compare_with_dop853(ForceModel(drag=False), np.zeros(3), 10.0)
    assert err < 1.0


def test_rk4_matches_dop853_one_orbit_with_j2_drag_and_thrust() -> None:
    fm = ForceModel(density_scale=1.5, j2_scale=1.2)
    err = _compare_with_dop853(fm, np.array([3.0, 15.0, -6.0]), 10.0)
    assert err < 1.0


# --- the fused derivative ------------------------------------------------------------------------


def test_derivative_equals_sum_of_textbook_terms() -> None:
    rng = np.random.default_rng(11)
    n = 200
    r = rng.normal(size=(n, 3))
    r *= rng.uniform(R_EARTH + 150e3, R_EARTH + 1500e3, (n, 1)) / np.linalg.norm(
        r, axis=1, keepdims=True
    )
    v = rng.normal(size=(n, 3)) * 5e3
    m = rng.uniform(400.0, 500.0, n)
    thrust = rng.uniform(-20.0, 20.0, (n, 3))
    thrust[:20] = 0.0  # some members coast
    j2_scale = rng.uniform(0.8, 1.2, n)
    density_scale = rng.uniform(0.5, 1.5, n)
    cd = rng.uniform(2.0, 2.4, n)
    fm = ForceModel(j2_scale=j2_scale, density_scale=density_scale)
    sc = Spacecraft(cd=cd)
    state = np.concatenate([r, v, m[:, None]], axis=1)
    got = state_derivative(state, thrust, fm, sc)
    acc = (
        _textbook_gravity(r, j2=J2_EARTH * j2_scale)
        + _textbook_drag(r, v, cd * sc.area_m2 / m, density_scale)
        + rtn_to_eci(r, v, thrust) / m[:, None]
    )
    np.testing.assert_array_equal(got[:, :3], v)
    scale = np.linalg.norm(acc, axis=1, keepdims=True)
    np.testing.assert_allclose((got[:, 3:6] - acc) / scale, 0.0, atol=2e-15)
    np.testing.assert_allclose(
        got[:, 6], -np.linalg.norm(thrust, axis=1) / (220.0 * G0), rtol=1e-15
    )
    # Drag and thrust separately (gravity off): catches a term hidden under two-body.
    fm0 = ForceModel(mu=0.0, density_scale=density_scale)
    got0 = state_derivative(state, thrust, fm0, sc)[:, 3:6]
    want0 = (
        _textbook_drag(r, v, cd * sc.area_m2 / m, density_scale)
        + rtn_to_eci(r, v, thrust) / m[:, None]
    )
    np.testing.assert_allclose(got0, want0, rtol=1e-12, atol=1e-18)


def test_gravity_terms_alone_equal_textbook() -> None:
    """accel_two_body and accel_j2 (the kernel with the other terms off) are the textbook terms."""
    rng = np.random.default_rng(12)
    r = rng.normal(size=(50, 3))
    r *= (R_EARTH + 500e3) / np.linalg.norm(r, axis=1, keepdims=True)
    two_body = _textbook_gravity(r, j2=0.0)
    np.testing.assert_allclose(accel_two_body(r), two_body, rtol=1e-15)
    j2 = _textbook_gravity(r) - two_body
    scale = np.linalg.norm(j2, axis=1, keepdims=True)
    np.testing.assert_allclose((accel_j2(r) - j2) / scale, 0.0, atol=1e-11)  # cancellation


def test_j2_kernel_textbook_value() -> None:
    # From the potential -mu/r [1 - J2 (R/r)^2 P2(sin lat)]: g_r = -mu/r^2 [1 - 3 J2 (R/r)^2 P2].
    # Over the pole (P2 = 1) gravity is weaker: a_z = -mu/r^2 (1 - 3 J2 (R/r)^2).
    def gravity(r: list[float]) -> np.ndarray:
        state = np.array([[*r, 0.0, 0.0, 0.0, 500.0]])
        return state_derivative(state, np.zeros(3), ForceModel(drag=False), Spacecraft())[0, 3:6]

    az = gravity([0.0, 0.0, 7e6])[2]
    assert az == pytest.approx(-MU_EARTH / 7e6**2 * (1 - 3 * J2_EARTH * (R_EARTH / 7e6) ** 2))
    # On the equator (P2 = -1/2): a_r = -mu/r^2 (1 + 3/2 J2 (R/r)^2).
    ax = gravity([7e6, 0.0, 0.0])[0]
    assert ax == pytest.approx(-MU_EARTH / 7e6**2 * (1 + 1.5 * J2_EARTH * (R_EARTH / 7e6) ** 2))


def test_rk4_step_matches_propagate_and_batch_independence() -> None:
    rng = np.random.default_rng(2)
    s0 = np.concatenate(
        [_state([A0 + d, 0.001, 98 * DEG, 0.1, 0.2, u]) for d, u in rng.uniform(0, 1e4, (5, 2))]
    )
    thrust = rng.uniform(-20, 20, (5, 3))
    fm, sc = ForceModel(), Spacecraft()
    one = rk4_step(rk4_step(s0, thrust, 10.0, fm, sc), thrust, 10.0, fm, sc)
    np.testing.assert_allclose(propagate(s0, thrust, 20.0, 2, fm, sc), one, rtol=1e-15, atol=1e-9)
    # Each member evolves as if alone (no cross-talk between batch members).
    alone = np.concatenate([propagate(s0[i : i + 1], thrust[i], 20.0, 2, fm, sc) for i in range(5)])
    np.testing.assert_allclose(alone, one, rtol=1e-15, atol=1e-9)


def test_single_state_path_agrees_with_batched_path() -> None:
    """propagate on one state runs the kernel on plain floats (N = 1 speed): same as the batch."""
    rng = np.random.default_rng(9)
    s0 = np.concatenate(
        [_state([A0 + d, 0.001, 98 * DEG, 0.1, 0.2, u]) for d, u in rng.uniform(-2e4, 2e4, (4, 2))]
    )
    thrust = rng.uniform(-4, 4, (4, 3))  # gentle: one orbit of 20 N retro-thrust would reenter
    thrust[0] = 0.0
    for fm in (ForceModel(), ForceModel(drag=False), ForceModel(density_scale=1.5, j2_scale=1.2)):
        sc = Spacecraft(cd=2.1)
        batch = propagate(s0, thrust, PERIOD, 600, fm, sc)  # one orbit: crosses the 500 km band
        for i in range(4):
            alone = propagate(s0[i], thrust[i], PERIOD, 600, fm, sc)
            np.testing.assert_allclose(alone[0, :3], batch[i, :3], rtol=0, atol=1e-6)
            np.testing.assert_allclose(alone[0, 3:], batch[i, 3:], rtol=1e-12, atol=1e-9)


# --- drag decay ----------------------------------------------------------------------------------


def test_drag_decay_rate_matches_king_hele() -> None:
    """Mean a decays at -rho sqrt(mu a) Cd A / m (King-Hele 1987; Vallado eq. 9-52) within 10%."""
    scale = 20.0  # x20 density: ~0.6 km/day, so the mean-a short-period residual is negligible
    fm = ForceModel(density_scale=scale)
    sc = Spacecraft()
    r, v = mean_to_rv(np.array([A0, 0.0, 0.0, 98 * DEG, 0.3, 0.0]))
    s = np.concatenate([r, v, [500.0]])[None, :]
    step, n_steps = 60.0, 1440
    a_mean = np.empty(n_steps + 1)
    a_mean[0] = mean_elements(s[0, :3], s[0, 3:6])[0]
    for k in range(n_steps):
        s = propagate(s, None, step, 4, fm, sc, check=False)
        a_mean[k + 1] = mean_elements(s[0, :3], s[0, 3:6])[0]
    t = np.arange(n_steps + 1) * step
    slope = np.polyfit(t, a_mean, 1)[0]
    a_mid = float(np.mean(a_mean))
    ballistic = sc.cd * sc.area_m2 / sc.wet_mass_kg
    want = -density(a_mid - R_EARTH, scale) * np.sqrt(MU_EARTH * a_mid) * ballistic
    assert slope == pytest.approx(want, rel=0.10)


# --- thrust and mass flow ------------------------------------------------------------------------


def test_transverse_burn_obeys_rocket_equation_and_mass_flow() -> None:
    """A constant 20 N transverse burn for one orbit (two-body).

    Mass flow is F/(Isp g0) exactly; the circular speed drops by the rocket-equation Delta-v
    Isp g0 ln(m0/m1) (a slow tangential spiral keeps the orbit circular: v0 - v1 = Delta-v).
    """
    sc = Spacecraft(dry_mass_kg=100.0)
    s0 = _state([A0, 0.0, 98 * DEG, 0.0, 0.0, 0.0])
    burn = PERIOD
    s1 = propagate(s0, np.array([0.0, 20.0, 0.0]), burn, round(burn / 5), TWO_BODY, sc)
    m1 = s1[0, 6]
    assert 500.0 - m1 == pytest.approx(20.0 * burn / (220.0 * G0), rel=1e-12)
    dv_rocket = 220.0 * G0 * np.log(500.0 / m1)
    a1 = rv_to_coe(s1[0, :3], s1[0, 3:6])[0]
    dv_orbit = np.sqrt(MU_EARTH / A0) - np.sqrt(MU_EARTH / a1)  # the circular speed drops
    assert dv_rocket == pytest.approx(240.0, abs=1.0)
    assert dv_orbit == pytest.approx(dv_rocket, rel=0.005)


def test_thrust_stops_at_dry_mass() -> None:
    sc = Spacecraft()
    s0 = _state([A0, 0.0, 98 * DEG, 0.0, 0.0, 0.0], mass=sc.dry_mass_kg)
    coast = propagate(s0, None, 60.0, 6, ForceModel(), sc)
    burn = propagate(s0, np.array([0.0, 20.0, 0.0]), 60.0, 6, ForceModel(), sc)
    np.testing.assert_array_equal(burn, coast)


def test_thrust_command_conversion() -> None:
    np.testing.assert_allclose(thrust_rtn_newtons([1.0, -0.5, 0.0]), [20.0, -10.0, 0.0])
    with pytest.raises(ValueError, match="command"):
        thrust_rtn_newtons([1.5, 0.0, 0.0])
    with pytest.raises(ValueError, match="command"):
        thrust_rtn_newtons([np.nan, 0.0, 0.0])


def test_propagator_and_force_model_records() -> None:
    p = Propagator()
    assert p.dt_s / p.substeps == 10.0
    fm = ForceModel().scaled(density_scale=1.5, j2_scale=1.2)
    assert fm.density_scale == 1.5 and fm.j2_scale == 1.2 and fm.drag
    with pytest.raises(ValueError, match="wet_mass_kg"):
        Spacecraft(wet_mass_kg=300.0, dry_mass_kg=400.0)
    with pytest.raises(ValueError, match="isp_s"):
        Spacecraft(isp_s=0.0)


# --- bad input -----------------------------------------------------------------------------------


def test_propagate_rejects_non_finite_state() -> None:
    s = _state([A0, 0.0, 1.0, 0.0, 0.0, 0.0])
    s[0, 4] = np.nan
    with pytest.raises(ValueError, match="state: must be finite, got nan"):
        propagate(s, None, 10.0)
    s[0, 4] = np.inf
    with pytest.raises(ValueError, match="state: must be finite, got inf"):
        validate_states(s)


def test_propagate_rejects_negative_mass() -> None:
    s = _state([A0, 0.0, 1.0, 0.0, 0.0, 0.0], mass=-5.0)
    with pytest.raises(ValueError, match=r"mass: must be > 0 kg, got -5\.0"):
        propagate(s, None, 10.0)
    with pytest.raises(ValueError, match="mass"):
        validate_states(s)


def test_propagate_rejects_altitude_below_100_km() -> None:
    s = _state([R_EARTH + 80e3, 0.0, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"altitude: 80\.0 km is below the 100 km floor"):
        propagate(s, None, 10.0)
    with pytest.raises(ValueError, match=r"80\.0 km"):
        validate_states(s)


def test_propagate_rejects_bad_shape_and_duration() -> None:
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        validate_states(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="duration_s"):
        propagate(_state([A0, 0.0, 1.0, 0.0, 0.0, 0.0]), None, -1.0)


def test_propagate_flags_decay_below_floor_in_output() -> None:
    # A state 101 km up falling inward at 1 km/s crosses the 100 km floor within 10 s.
    r = np.array([R_EARTH + 101e3, 0.0, 0.0])
    s = np.concatenate([r, [-1000.0, 7.8e3, 0.0, 500.0]])[None, :]
    with pytest.raises(ValueError, match="altitude"):
        propagate(s, None, 10.0)
