"""Navigator and PerfectNavigator: the closed-loop interface and the null object."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.dynamics import propagate
from hybridorbit.estimation import (
    DebrisMeasurement,
    DebrisTracker,
    GnssSensor,
    Navigator,
    OwnMeasurement,
    PerfectNavigator,
    SensorConfig,
    build_navigator,
)
from hybridorbit.mission.estimate import NavigationEstimate
from tests.estimation.harness import P0, initial_truth


def _closed_loop(nav: object, sensors: SensorConfig, steps: int = 40) -> tuple:
    rng = np.random.default_rng(3)
    own = initial_truth(1, rng)
    debris = np.repeat(own, 2, axis=0)
    debris[:, 0] += [2e3, -3e3]
    gnss, tracker = GnssSensor(sensors), DebrisTracker(sensors)
    est = nav.reset(own[0], P0, 100.0)  # type: ignore[attr-defined]
    thrust = np.array([0.0, 10.0, 0.0])
    for k in range(steps):
        own = propagate(own, thrust[None], 30.0, 3)
        debris = propagate(debris, None, 30.0, 3)
        visible = np.array([True, k % 2 == 0])
        est = nav.step(  # type: ignore[attr-defined]
            100.0 + 30.0 * (k + 1),
            thrust,
            gnss.measure(own[0], rng),
            tracker.measure(own[0], debris, visible, rng, object_ids=[3, 8]),
        )
    return est, own[0], debris


def test_navigator_step_returns_a_navigation_estimate() -> None:
    nav = Navigator()
    est, own, _debris = _closed_loop(nav, SensorConfig())
    assert isinstance(est, NavigationEstimate)
    assert est.t_s == pytest.approx(100.0 + 30.0 * 40)
    assert est.state.shape == (7,) and est.covariance.shape == (6, 6)
    assert list(est.debris_ids) == [3, 8]
    assert est.debris_covariance.shape == (2, 6, 6)
    assert np.linalg.norm(est.state[:3] - own[:3]) < 30.0
    # Mass from propellant accounting: 10 N for 1200 s at Isp 220 s.
    assert est.state[6] == pytest.approx(own[6], abs=1e-9)
    assert est.state[6] == pytest.approx(500.0 - 10.0 * 1200.0 / (220.0 * 9.80665), rel=1e-9)
    c = nav.counters
    for key in ("rejected_measurements", "cholesky_retries", "reinitialisations", "dropouts"):
        assert key in c
    t = nav.last_timing
    assert 0 < t.force_model_s <= t.predict_s <= t.total_s


def test_perfect_navigator_with_perfect_sensors_is_truth() -> None:
    nav = build_navigator(perfect=True)
    assert isinstance(nav, PerfectNavigator)
    est, own, debris = _closed_loop(nav, SensorConfig.perfect())
    np.testing.assert_allclose(est.state, own, rtol=0, atol=1e-9)
    assert list(est.debris_ids) == [3]  # object 8 is not visible at the last epoch
    np.testing.assert_allclose(est.debris_rel_position[0], debris[0, :3] - own[:3], atol=1e-6)


def test_step_rejects_time_going_backwards_and_bad_thrust() -> None:
    nav = Navigator()
    nav.reset(initial_truth(1, np.random.default_rng(0))[0], P0, 60.0)
    with pytest.raises(ValueError, match="t_s"):
        nav.step(30.0, None, None)
    with pytest.raises(ValueError, match="applied_thrust_rtn_n"):
        nav.step(90.0, np.array([np.nan, 0, 0]), None)
    with pytest.raises(RuntimeError):
        Navigator().step(30.0, None, None)


def test_perfect_navigator_rejects_bad_measurements() -> None:
    truth = initial_truth(1, np.random.default_rng(1))[0]
    nav = PerfectNavigator()
    nav.reset(truth, P0)
    bad_own = OwnMeasurement(np.array([np.nan, 0, 0]), truth[3:6], np.zeros((6, 6)))
    bad_deb = DebrisMeasurement(1, np.zeros(2), np.zeros(3), np.eye(6))
    est = nav.step(30.0, None, bad_own, [bad_deb, "junk"])  # type: ignore[list-item]
    assert nav.counters["rejected_measurements"] == 1
    assert nav.counters["debris_rejected_measurements"] == 2
    assert np.all(np.isfinite(est.state)) and est.n_debris == 0
