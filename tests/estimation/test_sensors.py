"""Sensor models: validation, noise statistics, dropouts, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.estimation import DebrisTracker, GnssSensor, SensorConfig

TRUTH = np.array([6878e3, 0.0, 0.0, 0.0, -1064.0, 7537.0, 500.0])


@pytest.mark.parametrize(
    "field",
    [
        "own_position_sigma_m",
        "own_velocity_sigma_mps",
        "debris_position_sigma_m",
        "debris_velocity_sigma_mps",
    ],
)
def test_negative_noise_names_the_field(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        SensorConfig(**{field: -1.0})  # type: ignore[arg-type]


def test_bad_probability_and_bias_rejected() -> None:
    with pytest.raises(ValueError, match="own_dropout_probability"):
        SensorConfig(own_dropout_probability=1.5)
    with pytest.raises(ValueError, match="own_position_bias_m"):
        SensorConfig(own_position_bias_m=(0.0, float("nan"), 0.0))


def test_gnss_noise_matches_configured_sigma() -> None:
    sensor = GnssSensor(SensorConfig(own_position_sigma_m=10.0, own_velocity_sigma_mps=0.05))
    z, valid = sensor.measure_batch(np.tile(TRUTH, (20000, 1)), np.random.default_rng(1))
    err = z - TRUTH[:6]
    # Sample std of 20000 normals: relative standard error 0.5%; 3% is > 5 sigma.
    np.testing.assert_allclose(err.std(axis=0), [10.0] * 3 + [0.05] * 3, rtol=0.03)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * np.array([10.0] * 3 + [0.05] * 3) / 141)
    assert valid.all()


def test_gnss_bias_and_dropouts() -> None:
    cfg = SensorConfig(own_position_bias_m=(50.0, 0.0, 0.0), own_dropout_probability=0.2)
    sensor = GnssSensor(cfg)
    rng = np.random.default_rng(2)
    fixes = [sensor.measure(TRUTH, rng) for _ in range(4000)]
    kept = [f for f in fixes if f is not None]
    # Binomial(4000, 0.8): sd 25, so +-125 is 5 sigma.
    assert abs(len(kept) - 3200) < 125
    dx = np.array([f.position[0] - TRUTH[0] for f in kept])
    assert abs(dx.mean() - 50.0) < 5 * 10.0 / np.sqrt(len(kept))
    np.testing.assert_array_equal(kept[0].covariance, cfg.own_covariance)


def test_same_seed_same_measurements() -> None:
    sensor = GnssSensor()
    a = sensor.measure(TRUTH, np.random.default_rng(5))
    b = sensor.measure(TRUTH, np.random.default_rng(5))
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.z, b.z)


def test_debris_tracker_relative_state_and_mask() -> None:
    debris = np.tile(TRUTH, (3, 1))
    debris[:, 0] += [1000.0, 2000.0, 3000.0]
    debris[:, 4] += [1.0, 2.0, 3.0]
    tracker = DebrisTracker(SensorConfig.perfect())
    meas = tracker.measure(
        TRUTH, debris, [True, False, True], np.random.default_rng(0), object_ids=[7, 8, 9]
    )
    assert [m.object_id for m in meas] == [7, 9]
    np.testing.assert_allclose(meas[1].rel_position, [3000.0, 0.0, 0.0])
    np.testing.assert_allclose(meas[1].rel_velocity, [0.0, 3.0, 0.0])
    noisy = DebrisTracker().measure(TRUTH, debris, [True] * 3, np.random.default_rng(0))
    np.testing.assert_allclose(np.diag(noisy[0].covariance), [1e4] * 3 + [0.01] * 3)
    with pytest.raises(ValueError, match="visible_mask"):
        tracker.measure(TRUTH, debris, [True], np.random.default_rng(0))
