"""Debris tracks: consistency of the relative-state filters against independent truth orbits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from hybridorbit.astro.dynamics import ForceModel, propagate
from hybridorbit.estimation import DebrisTrackConfig, DebrisTracker, DebrisTracks, SensorConfig
from hybridorbit.estimation.sensors import DebrisMeasurement
from hybridorbit.estimation.ukf import MEAS_POSITION_SIGMA_FLOOR_M, MEAS_VELOCITY_SIGMA_FLOOR_MPS
from tests.estimation.harness import initial_truth

FM = ForceModel(drag=False)


def _scene(k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    own = initial_truth(1, rng)
    debris = np.repeat(own, k, axis=0)
    debris[:, :3] += rng.normal(0.0, 5e3, (k, 3))  # objects within ~10 km
    debris[:, 3:6] += rng.normal(0.0, 5.0, (k, 3))  # metres per second relative speed
    return own, debris


def test_tracks_are_consistent_and_beat_the_feed_noise() -> None:
    k, steps = 40, 120
    rng = np.random.default_rng(1)
    own, debris = _scene(k, rng)
    tracker = DebrisTracker()
    tracks = DebrisTracks(force_model=FM)
    thrust = np.array([0.0, 20.0, 0.0])  # the own burn must not leak into the relative tracks
    nees = np.zeros((steps, k))
    err = np.zeros((steps, k))
    for step in range(steps):
        if step > 0:
            tracks.predict(own[0], thrust, 30.0)
            own = propagate(own, thrust[None], 30.0, 3, FM)
            # Unmodelled object accelerations as the tracks' Q assumes (DWNA, 1e-4 m/s^2).
            kick = debris[:, 6:7] * 1e-4 * rng.standard_normal((k, 3))
            debris = propagate(debris, kick, 30.0, 3, FM)
        meas = tracker.measure(own[0], debris, np.ones(k, bool), rng)
        tracks.update(30.0 * step, meas)
        e = (debris[:, :6] - own[0, :6]) - tracks.x
        nees[step] = np.einsum("ki,kij,kj->k", e, np.linalg.inv(tracks.P), e)
        err[step] = np.linalg.norm(e[:, :3], axis=1)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * k) / k
    avg = nees.mean(axis=1)
    assert np.mean((avg > lo) & (avg < hi)) > 0.85, avg[::10]
    # Filtering beats the raw 100 m (per axis) feed well after convergence.
    assert float(np.sqrt(np.mean(err[60:] ** 2))) < 0.5 * 100.0 * np.sqrt(3.0)
    assert tracks.counters.gated_measurements <= 2


def test_reported_covariance_includes_own_uncertainty_and_ids_sorted() -> None:
    tracks = DebrisTracks()
    cov = SensorConfig().debris_covariance
    meas = [
        DebrisMeasurement(5, np.ones(3), np.zeros(3), cov),
        DebrisMeasurement(2, np.zeros(3), np.ones(3), cov),
    ]
    tracks.update(0.0, meas)
    own_p = np.diag([1.0, 2, 3, 4, 5, 6])
    ids, rho, _rho_dot, p = tracks.report(own_p)
    assert list(ids) == [2, 5]
    np.testing.assert_array_equal(rho[1], np.ones(3))
    # a new track starts from the fix's covariance with the measurement floor added
    floor = np.diag([MEAS_POSITION_SIGMA_FLOOR_M**2] * 3 + [MEAS_VELOCITY_SIGMA_FLOOR_MPS**2] * 3)
    np.testing.assert_allclose(p[0], cov + floor + own_p)


def test_bad_debris_measurements_rejected_and_stale_tracks_dropped() -> None:
    cfg = DebrisTrackConfig(max_coast_s=60.0)
    tracks = DebrisTracks(cfg)
    cov = SensorConfig().debris_covariance
    bad = [
        DebrisMeasurement(1, np.array([np.nan, 0, 0]), np.zeros(3), cov),
        DebrisMeasurement(2, np.zeros(2), np.zeros(3), cov),
        DebrisMeasurement(3, np.zeros(3), np.zeros(3), -cov),
    ]
    tracks.update(0.0, bad)
    assert tracks.n_tracks == 0 and tracks.counters.rejected_measurements == 3
    tracks.update(0.0, [DebrisMeasurement(4, np.full(3, 1e3), np.zeros(3), cov)])
    own = initial_truth(1, np.random.default_rng(0))[0]
    for t in (30.0, 60.0, 90.0):
        tracks.predict(own, np.zeros(3), 30.0)
        tracks.update(t, [])
    assert tracks.n_tracks == 0 and tracks.counters.dropped_tracks == 1


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="max_coast_s"):
        DebrisTrackConfig(max_coast_s=0.0)
    with pytest.raises(ValueError, match="accel_sigma_mps2"):
        DebrisTrackConfig(accel_sigma_mps2=-1.0)
