"""Own-state UKF: consistency (NEES), robustness, thrusting arcs, bad measurements, numerics.

Facts from outside the code: the chi-square distribution of the NEES of a consistent filter
(Bar-Shalom et al. 2001 sec. 5.4), filterpy's stock per-sigma-point propagation, measurement
noise levels.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
from filterpy.kalman import UnscentedKalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from hybridorbit.astro.dynamics import ForceModel, propagate
from hybridorbit.estimation import (
    Navigator,
    NavigatorConfig,
    OrbitUKF,
    OwnMeasurement,
    SensorConfig,
    UKFConfig,
)
from tests.estimation.harness import (
    MEAS_POS_RMS_3D,
    ORBIT_S,
    P0,
    assert_consistent,
    initial_truth,
    nees_band,
    run_monte_carlo,
)

TWO_ORBITS = int(2 * ORBIT_S / 30.0)
Q_ACCEL = UKFConfig().accel_sigma_mps2  # the truth injects the accelerations the filter models


def _check_consistent(n_runs: int, seed: int) -> None:
    assert_consistent(run_monte_carlo(n_runs, TWO_ORBITS, seed, accel_noise_mps2=Q_ACCEL))


def test_consistency_20_runs_two_orbits() -> None:
    _check_consistent(20, seed=11)


@pytest.mark.slow
def test_consistency_50_runs_two_orbits() -> None:
    _check_consistent(50, seed=12)


def test_robust_to_dropouts_and_model_mismatch() -> None:
    truth = ForceModel(density_scale=1.5, j2_scale=1.2)
    sensors = SensorConfig(own_dropout_probability=0.2)
    res = run_monte_carlo(4, TWO_ORBITS, 21, truth_model=truth, sensors=sensors)
    assert np.all(np.isfinite(res.pos_err_m))
    assert np.all(res.min_eig > 0.0)  # P positive definite at every step of every run
    # The default filter estimates the J2 and density scales, so the mismatch is absorbed.
    rms = float(np.sqrt(np.mean(res.pos_err_m[:, 60:] ** 2)))
    assert rms < 0.35 * MEAS_POS_RMS_3D, rms
    assert all(c["reinitialisations"] == 0 for c in res.counters)
    dropouts = sum(c["dropouts"] for c in res.counters)
    assert abs(dropouts / (4 * TWO_ORBITS) - 0.2) < 0.05


def test_without_augmentation_mismatch_is_caught_not_divergent() -> None:
    """J2 x1.2 is a 2.4e-3 m/s^2 model error: the monitor reinitialises, errors stay bounded."""
    truth = ForceModel(density_scale=1.5, j2_scale=1.2)
    cfg = NavigatorConfig(ukf=UKFConfig(estimate_j2_scale=False, estimate_drag_scale=False))
    sensors = SensorConfig(own_dropout_probability=0.2)
    res = run_monte_carlo(2, TWO_ORBITS, 22, truth_model=truth, nav_config=cfg, sensors=sensors)
    assert np.all(np.isfinite(res.pos_err_m)) and np.all(res.min_eig > 0.0)
    assert all(c["reinitialisations"] > 0 for c in res.counters)
    assert float(np.max(res.pos_err_m[:, 60:])) < 500.0


def test_j2_scale_estimate_converges_to_truth() -> None:
    rng = np.random.default_rng(3)
    truth = initial_truth(1, rng)
    ukf = OrbitUKF(UKFConfig(estimate_j2_scale=True))
    ukf.reset(truth[0], P0)
    fm = ForceModel(j2_scale=1.2)
    for _ in range(TWO_ORBITS // 2):
        truth = propagate(truth, None, 30.0, 3, fm)
        ukf.predict(30.0)
        z = truth[0, :6] + np.r_[10 * rng.standard_normal(3), 0.05 * rng.standard_normal(3)]
        ukf.update(z, SensorConfig().own_covariance)
    est, sigma = ukf.j2_scale
    assert abs(est - 1.2) < max(4 * sigma, 1e-3), (est, sigma)
    assert sigma < 0.01


def _burn(k: int) -> np.ndarray:
    # A 20 N transverse burn for 30 minutes inside the first orbit.
    return np.array([0.0, 20.0, 0.0]) if 40 <= k < 100 else np.zeros(3)


def test_thrusting_arc_stays_consistent() -> None:
    n_runs = 20
    res = run_monte_carlo(
        n_runs, 150, 31, thrust_n=_burn, thrust_error_frac=0.01, accel_noise_mps2=Q_ACCEL
    )
    avg = res.nees.mean(axis=0)
    lo, hi = nees_band(n_runs)
    assert np.mean((avg[40:110] > lo) & (avg[40:110] < hi)) > 0.85
    assert np.mean((avg > lo) & (avg < hi)) > 0.85
    assert float(np.sqrt(np.mean(res.pos_err_m[:, 60:] ** 2))) < 0.35 * MEAS_POS_RMS_3D


def test_thrust_enters_the_model() -> None:
    """The same burn withheld from the filter breaks it: the gate and divergence monitor fire."""

    def withheld(k: int) -> np.ndarray:
        return np.zeros(3)

    rng = np.random.default_rng(4)
    truth = initial_truth(1, rng)
    nav = Navigator()
    nav.reset(truth[0], P0)
    nis = []
    for k in range(100):
        truth = propagate(truth, _burn(k)[None], 30.0, 3)
        z = truth[0, :6] + np.r_[10 * rng.standard_normal(3), 0.05 * rng.standard_normal(3)]
        nav.step(30.0 * (k + 1), withheld(k), (z, SensorConfig().own_covariance))
        nis.append(nav.ukf.last_nis)
    assert np.mean(nis[45:100]) > 3 * 6.0
    assert nav.counters["gated_measurements"] + nav.counters["reinitialisations"] > 0


def test_bad_measurements_rejected_counted_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    truth = initial_truth(1, np.random.default_rng(5))[0]
    cov = SensorConfig().own_covariance
    bad = [
        OwnMeasurement(np.array([np.nan, 0.0, 0.0]), truth[3:6], cov),
        OwnMeasurement(truth[:2], truth[3:6], cov),  # wrong shape
        (truth[:6], np.full((6, 6), np.inf)),
        (truth[:6], -np.eye(6)),  # not positive definite
        (truth[:6], np.eye(5)),
        (truth[:6], None),
        ("garbage", cov),
    ]
    ref, nav = Navigator(), Navigator()
    ref.reset(truth, P0)
    nav.reset(truth, P0)
    with caplog.at_level(logging.WARNING):
        for k, meas in enumerate(bad):
            e_ref = ref.step(30.0 * (k + 1), None, None)
            e_nav = nav.step(30.0 * (k + 1), None, meas)  # type: ignore[arg-type]
            np.testing.assert_array_equal(e_ref.state, e_nav.state)  # never folded in
            np.testing.assert_array_equal(e_ref.covariance, e_nav.covariance)
    assert nav.counters["rejected_measurements"] == len(bad)
    assert nav.counters["updates"] == 0
    assert sum("rejected" in r.getMessage() for r in caplog.records) == len(bad)
    last = nav.estimate().state
    good = OwnMeasurement(last[:3] + 5.0, last[3:6], cov)
    nav.step(30.0 * len(bad), None, good)  # same epoch: update only
    assert nav.counters["updates"] == 1


def test_divergence_detected_and_reinitialised() -> None:
    truth = initial_truth(1, np.random.default_rng(6))
    nav = Navigator()
    nav.reset(truth[0], P0)
    cov = SensorConfig().own_covariance
    # The fixes come from another orbit 20 km away while P says 100 m: a diverged filter.
    other = truth.copy()
    other[0, :3] += 20e3 * truth[0, :3] / np.linalg.norm(truth[0, :3])
    for k in range(10):
        other = propagate(other, None, 30.0, 3)
        nav.step(30.0 * (k + 1), None, (other[0, :6], cov))
    c = nav.counters
    assert c["gated_measurements"] == UKFConfig().divergence_gated_steps
    assert c["reinitialisations"] == 1
    est = nav.estimate()
    assert np.linalg.norm(est.state[:3] - other[0, :3]) < 100.0


def test_one_day_run_stays_well_conditioned() -> None:
    rng = np.random.default_rng(8)
    truth = initial_truth(1, rng)
    ukf = OrbitUKF()
    ukf.reset(truth[0], P0)
    cov = SensorConfig().own_covariance
    for _ in range(2880):
        truth = propagate(truth, None, 30.0, 3)
        ukf.predict(30.0)
        z = truth[0, :6] + np.r_[10 * rng.standard_normal(3), 0.05 * rng.standard_normal(3)]
        ukf.update(z, cov)
    c = ukf.counters
    assert c.cholesky_retries == 0 and c.covariance_repairs == 0 and c.reinitialisations == 0
    assert np.linalg.eigvalsh(ukf.covariance)[0] > 0
    assert np.linalg.norm(ukf.state[:3] - truth[0, :3]) < 20.0


def test_batched_sigma_propagation_equals_stock_filterpy() -> None:
    truth = initial_truth(1, np.random.default_rng(9))[0]
    ukf = OrbitUKF(UKFConfig(estimate_drag_scale=True))
    ukf.reset(truth, P0)
    thrust = np.array([3.0, 20.0, -5.0])
    ukf.kf.compute_process_sigmas(30.0, thrust_rtn_n=thrust)
    batched = ukf.kf.sigmas_f.copy()

    def fx(x: np.ndarray, dt: float, thrust_rtn_n: np.ndarray) -> np.ndarray:
        return ukf._fx_batch(x[None, :], dt, thrust_rtn_n)[0]

    UnscentedKalmanFilter.compute_process_sigmas(ukf.kf, 30.0, fx=fx, thrust_rtn_n=thrust)
    np.testing.assert_allclose(ukf.kf.sigmas_f, batched, rtol=0, atol=1e-13)


def test_sqrt_retries_with_jitter_on_singular_matrix() -> None:
    ukf = OrbitUKF()
    v = np.arange(1.0, 7.0)
    singular = np.outer(v, v) * 1e-12  # rank one: plain Cholesky fails
    u = ukf._sqrt(singular)
    assert ukf.counters.cholesky_retries >= 1
    np.testing.assert_allclose(u.T @ u, singular, atol=1e-15)


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="accel_sigma_mps2"):
        UKFConfig(accel_sigma_mps2=-1.0)
    with pytest.raises(ValueError, match="nis_window"):
        UKFConfig(nis_window=0)


@given(
    st.lists(st.floats(min_value=-1.0, max_value=1.0, allow_nan=False), min_size=36, max_size=36),
    st.integers(min_value=1, max_value=6),
    st.floats(min_value=1e-14, max_value=1.0),
)
@settings(max_examples=40, deadline=None)
def test_sqrt_factors_any_psd_matrix(entries: list[float], rank: int, scale: float) -> None:
    """For any PSD matrix, singular or not, the square root reproduces it to jitter level."""
    a = np.array(entries).reshape(6, 6)[:, :rank] * np.sqrt(scale)
    m = a @ a.T
    u = OrbitUKF()._sqrt(m)
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u.T @ u, m, atol=1e-6 * max(np.trace(m), 1e-300) + 1e-300)
