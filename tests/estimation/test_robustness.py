"""Hostile measurement streams: all-zero fixes, 1e6 m outliers, a zero-noise sensor.

Facts from outside the code: a LEO orbit lies between the Earth's surface and a few Earth radii
and moves at about the circular speed sqrt(mu / r); a fix 1000 km off is an outlier, not a
state; a noise-free sensor reports a zero covariance.
"""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.dynamics import propagate
from hybridorbit.estimation import (
    DebrisMeasurement,
    DebrisTracker,
    GnssSensor,
    Navigator,
    OrbitUKF,
    SensorConfig,
    UKFConfig,
)
from hybridorbit.estimation.ukf import (
    MEAS_POSITION_SIGMA_FLOOR_M,
    MEAS_VELOCITY_SIGMA_FLOOR_MPS,
    plausible_orbit_state,
)
from tests.estimation.harness import P0, initial_truth

COV = SensorConfig().own_covariance


def _truth_stream(seed: int, steps: int):
    rng = np.random.default_rng(seed)
    truth = initial_truth(1, rng)
    out = []
    for _ in range(steps):
        truth = propagate(truth, None, 30.0, 3)
        out.append(truth[0].copy())
    return initial_truth(1, np.random.default_rng(seed))[0], out, rng


def test_all_zero_fixes_are_rejected_counted_and_never_a_reinit_target() -> None:
    """50 all-zero fixes: before, the filter re-initialised at r = 0 and the next predict
    raised ZeroDivisionError. Now each is implausible (radius 0 m), rejected and counted."""
    x0, truths, _ = _truth_stream(1, 50)
    nav = Navigator()
    nav.reset(x0, P0)
    for k, _truth in enumerate(truths):
        est = nav.step(30.0 * (k + 1), None, (np.zeros(6), COV))
    c = nav.counters
    assert c["rejected_measurements"] == 50 and c["reinitialisations"] == 0
    assert c["updates"] == 0 and c["gated_measurements"] == 0
    assert np.linalg.norm(est.state[:3] - truths[-1][:3]) < 1e3  # coasting on the model


@pytest.mark.parametrize(
    ("z", "why"),
    [
        (np.zeros(6), "radius"),
        (np.r_[6.0e6, 0, 0, 0, 7.6e3, 0], "radius"),  # below the Earth's surface
        (np.r_[1.0e9, 0, 0, 0, 1.0, 0], "radius"),  # beyond the bound
        (np.r_[6.878e6, 0, 0, 0, 0.0, 0], "speed"),  # at rest at 500 km
        (np.r_[6.878e6, 0, 0, 0, 2.0e4, 0], "speed"),  # far above escape speed
    ],
)
def test_implausible_fixes_are_rejected(z: np.ndarray, why: str) -> None:
    reason = plausible_orbit_state(z)
    assert isinstance(reason, str) and why in reason
    x0, _, _ = _truth_stream(2, 1)
    ukf = OrbitUKF()
    ukf.reset(x0, P0)
    ukf.predict(30.0)
    assert ukf.update(z, COV) == "rejected"
    assert ukf.counters.rejected_measurements == 1


def test_plausible_states_pass() -> None:
    x0, _, _ = _truth_stream(3, 1)
    assert plausible_orbit_state(x0[:6]) is None
    r = 4.2164e7  # GEO
    assert plausible_orbit_state(np.r_[r, 0, 0, 0, np.sqrt(3.986004418e14 / r), 0]) is None


def test_outliers_never_become_the_reinitialisation_target() -> None:
    """Fixes 1e6 m off in random directions, 70 % of the epochs: before, runs of gated
    outliers re-initialised the filter onto the latest outlier (10 times in 50 fixes, 765 km
    error). Now the target must be a consistent majority of the recent fixes: outliers in
    random directions never are, and the good fixes keep the filter where it belongs."""
    x0, truths, rng = _truth_stream(4, 50)
    nav = Navigator()
    nav.reset(x0, P0)
    worst = 0.0
    for k, truth in enumerate(truths):
        z = truth[:6] + np.r_[10.0 * rng.standard_normal(3), 0.05 * rng.standard_normal(3)]
        if rng.random() < 0.7:
            d = rng.normal(size=3)
            z[:3] += 1.0e6 * d / np.linalg.norm(d)
        est = nav.step(30.0 * (k + 1), None, (z, COV))
        worst = max(worst, float(np.linalg.norm(est.state[:3] - truth[:3])))
    c = nav.counters
    assert c["reinitialisations"] == 0, c
    # outliers below the Earth's surface are implausible (rejected), the others gated
    assert c["gated_measurements"] + c["rejected_measurements"] > 25
    assert c["gated_measurements"] > 15
    assert worst < 200.0, worst


def test_real_divergence_still_reinitialises_from_the_consistent_fixes() -> None:
    """Consistent fixes from another orbit 20 km away (the filter, not the sensor, is wrong),
    with one 1e6 m outlier inside the run: the filter re-initialises onto the consistent
    fixes, not onto the outlier."""
    x0, _, _ = _truth_stream(6, 1)
    nav = Navigator()
    nav.reset(x0, P0)
    other = x0[None].copy()
    other[0, :3] += 20e3 * x0[:3] / np.linalg.norm(x0[:3])
    n_gate = UKFConfig().divergence_gated_steps
    for k in range(n_gate):
        other = propagate(other, None, 30.0, 3)
        z = other[0, :6].copy()
        if k == n_gate - 1:
            z[:3] += np.array([1.0e6, 0.0, 0.0])  # the run's last fix, the one used before
        nav.step(30.0 * (k + 1), None, (z, COV))
    c = nav.counters
    assert c["reinitialisations"] == 1, c
    assert np.linalg.norm(nav.estimate().state[:3] - other[0, :3]) < 100.0


def test_zero_noise_sensor_keeps_navigation_on() -> None:
    """--noise 0: the sensors report a zero covariance. Before, every fix was rejected (not
    positive definite) and navigation was off; now the measurement model floors the covariance
    at 0.1 m / 1e-4 m/s and the filter follows the truth."""
    assert MEAS_POSITION_SIGMA_FLOOR_M == 0.1 and MEAS_VELOCITY_SIGMA_FLOOR_MPS == 1e-4
    sensors = SensorConfig.perfect()
    x0, truths, rng = _truth_stream(7, 40)
    nav = Navigator()
    nav.reset(x0, P0)
    gnss, tracker = GnssSensor(sensors), DebrisTracker(sensors)
    debris = x0[None].copy()
    debris[0, :3] += 2e3 * x0[:3] / np.linalg.norm(x0[:3])  # 2 km above, on its own orbit
    for k, truth in enumerate(truths):
        debris = propagate(debris, None, 30.0, 3)
        deb = tracker.measure(truth, debris, [True], rng, object_ids=[5])
        est = nav.step(30.0 * (k + 1), None, gnss.measure(truth, rng), deb)
    c = nav.counters
    assert c["rejected_measurements"] == 0 and c["debris_rejected_measurements"] == 0
    assert c["updates"] == 40 and c["debris_updates"] > 0
    assert np.linalg.norm(est.state[:3] - truths[-1][:3]) < 1.0
    assert c["debris_gated_measurements"] == 0 and c["debris_reinitialisations"] == 0
    assert list(est.debris_ids) == [5]
    np.testing.assert_allclose(est.debris_rel_position[0], debris[0, :3] - truths[-1][:3], atol=1.0)


def test_floor_leaves_a_non_psd_covariance_rejected() -> None:
    x0, _, _ = _truth_stream(8, 1)
    ukf = OrbitUKF()
    ukf.reset(x0, P0)
    assert ukf.update(x0[:6], -np.eye(6)) == "rejected"
    bad = DebrisMeasurement(1, np.ones(3), np.ones(3), -np.eye(6))
    nav = Navigator()
    nav.reset(x0, P0)
    nav.step(0.0, None, None, [bad])
    assert nav.counters["debris_rejected_measurements"] == 1
