"""LQR station keeping: one day under drag inside the corridor at about the drag make-up Delta-v."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.maneuvers import drag_makeup_dv
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.base import Policy
from hybridorbit.policies.classic.lqr import LQRConfig, LQRStationKeeper, lqr_gain
from hybridorbit.policies.classic.relative_motion import discretise, mean_motion, roe_model
from hybridorbit.policies.classic.smc import SlidingModeKeeper
from tests.policies._closed_loop import DEG, mean_state, run

A0 = 6878e3
I0 = 98.0


def test_gain_stabilises_the_model_with_hours_long_time_constants():
    k = lqr_gain(A0, 30.0, LQRConfig())
    ad, bd = discretise(*roe_model(mean_motion(A0)), 30.0)
    rho = np.abs(np.linalg.eigvals(ad - bd @ k))
    assert np.all(rho < 1.0)
    tau_h = -30.0 / np.log(rho) / 3600.0
    # The a loop (fastest) about 2 h: slow against the orbit, fast against a day's decay.
    assert 1.0 < tau_h.min() < 4.0


def test_one_day_under_drag_stays_in_corridor_at_drag_makeup_dv():
    pol = LQRStationKeeper()
    assert isinstance(pol, Policy)
    pol.reset(None)
    out = run(pol.act, mean_state(A0, I0), 86400.0)
    da = out["mean"][:, 0] - A0
    di = out["mean"][:, 3] - I0 * DEG
    assert np.max(np.abs(da)) < 1000.0
    assert np.max(np.abs(di)) < 0.01 * DEG
    bound = float(drag_makeup_dv(A0, 86400.0, 2.2 * 2.0 / 500.0))
    assert abs(out["dv"][-1] / bound - 1.0) < 0.2, (out["dv"][-1], bound)


def test_without_control_the_orbit_decays_so_the_day_is_not_trivial():
    # The same day with no thrust loses mean a: the controller above does real work.
    out = run(lambda est: np.zeros(3), mean_state(A0, I0), 86400.0, dt_s=60.0)
    orbit = int(5677 / 60)
    decay = np.mean(out["mean"][-orbit:, 0]) - np.mean(out["mean"][:orbit, 0])
    assert -45.0 < decay < -15.0  # ~31 m/day at 500 km (ASTRO_API.md)


def test_corrects_a_handover_error_in_a_and_i():
    pol = LQRStationKeeper()
    pol.reset(None)
    pol.set_reference(A0 + 800.0, (I0 + 0.008) * DEG)
    out = run(pol.act, mean_state(A0, I0), 6 * 3 * 3600.0 / 3, dt_s=60.0, substeps=6)
    assert abs(out["mean"][-1, 0] - (A0 + 800.0)) < 150.0
    assert abs(out["mean"][-1, 3] - (I0 + 0.008) * DEG) < 0.002 * DEG


def test_bad_config_errors():
    with pytest.raises(ValueError, match="u_scale_m_s2"):
        LQRConfig(u_scale_m_s2=0.0)
    with pytest.raises(ValueError, match="deadband_a_m"):
        LQRConfig(deadband_a_m=-1.0)


@pytest.mark.parametrize("keeper", [LQRStationKeeper, SlidingModeKeeper])
def test_keepers_refuse_a_bad_reference_and_state(keeper):
    # The keeping interface the classic planners use (the SMC is a drop-in for the LQR).
    pol = keeper()
    with pytest.raises(ValueError, match="a_ref"):
        pol.set_reference(1e6, 1.0)
    pol.reset(None)
    bad = NavigationEstimate(t_s=0.0, state=np.full(7, np.nan), covariance=np.eye(6))
    with pytest.raises(ValueError, match=r"estimate\.state"):
        pol.act(bad)


def test_output_is_clipped_for_a_huge_error():
    pol = LQRStationKeeper()
    pol.reset(None)
    pol.set_reference(A0 + 1500e3, I0 * DEG + math.radians(0.5))
    est = NavigationEstimate(t_s=0.0, state=mean_state(A0, I0), covariance=np.eye(6))
    cmd = pol.act(est)
    assert cmd.shape == (3,) and np.all(np.abs(cmd) <= 1.0) and np.max(np.abs(cmd)) == 1.0


# -- the linear models the LQR and MPC stand on (hybridorbit.policies.classic.relative_motion)
# ----------------------


def test_cw_closed_form_stm_equals_matrix_exponential():
    from scipy.linalg import expm

    from hybridorbit.policies.classic.relative_motion import cw_matrices, cw_stm

    n = mean_motion(A0)
    a, _ = cw_matrices(n)
    for t in (10.0, 1000.0, 4321.0):
        np.testing.assert_allclose(cw_stm(n, t), expm(a * t), rtol=1e-9, atol=1e-9)


def test_schweighart_sedwick_reduces_to_cw_without_j2():
    from hybridorbit.policies.classic.relative_motion import cw_matrices, ss_matrices

    a_ss, b_ss = ss_matrices(A0, I0 * DEG, j2=0.0)
    a_cw, b_cw = cw_matrices(mean_motion(A0))
    np.testing.assert_allclose(a_ss, a_cw, rtol=1e-12)
    np.testing.assert_allclose(b_ss, b_cw)
    # With J2 the in-plane frequency shifts by O(J2) only.
    a_j2, _ = ss_matrices(A0, I0 * DEG)
    assert 0 < abs(a_j2[3, 0] - a_cw[3, 0]) < 1e-2 * abs(a_cw[3, 0])


@pytest.mark.parametrize("u", [0.3, 1.9, 4.0])
def test_roe_input_matrix_matches_two_body_impulse_response(u):
    # Impulse dv in RTN on a circular two-body orbit: element changes from rv_to_coe (an
    # independent path) against X = B dv of the rotated mean-ROE model (Gauss's equations).
    from hybridorbit.astro.elements import coe_to_rv, rv_to_coe
    from hybridorbit.astro.frames import rtn_basis
    from hybridorbit.policies.classic.relative_motion import roe_error

    n = mean_motion(A0)
    _, b = roe_model(n)
    r, v = coe_to_rv(np.array([A0, 0.0, I0 * DEG, 0.5, 0.0, u]))
    dv_rtn = np.array([0.05, 0.08, -0.06])
    v2 = v + rtn_basis(r, v).T @ dv_rtn
    a2, e2, i2, raan2, argp2, nu2 = rv_to_coe(r, v2)
    u2 = argp2 + nu2
    mean2 = np.array([a2, e2 * np.cos(argp2), e2 * np.sin(argp2), i2, raan2, u2])
    x = roe_error(mean2, A0, I0 * DEG)
    # roe_error leaves RAAN unsteered (its error defined as 0); the model's B carries the full
    # inclination vector (di, sin i dRAAN), so rebuild those two components here.
    dix, diy = i2 - I0 * DEG, np.sin(I0 * DEG) * (raan2 - 0.5)
    c, s = np.cos(u2), np.sin(u2)
    x[3:] = A0 * np.array([c * dix + s * diy, -s * dix + c * diy])
    np.testing.assert_allclose(x, b @ dv_rtn, rtol=2e-3, atol=0.05)


def test_discretise_matches_euler_for_small_steps_and_rejects_bad_input():
    from hybridorbit.policies.classic.relative_motion import cw_matrices

    a, b = cw_matrices(mean_motion(A0))
    ad, bd = discretise(a, b, 1e-3)
    np.testing.assert_allclose(ad, np.eye(6) + a * 1e-3, atol=1e-8)
    # ZOH to second order: Bd = B dt + A B dt^2 / 2 (position rows get the dt^2/2 term).
    np.testing.assert_allclose(bd, b * 1e-3 + a @ b * 0.5e-6, rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match="dt"):
        discretise(a, b, 0.0)
    with pytest.raises(ValueError, match="B"):
        discretise(a, b[:3], 1.0)
    with pytest.raises(ValueError, match="n"):
        roe_model(-1.0)
