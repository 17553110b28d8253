"""Sensor models and the orbital unscented Kalman filter (filterpy).

Build a navigator from a config and step it once per control period::

    nav = build_navigator(NavigatorConfig())
    est = nav.reset(x0_estimate, p0, t0_s=0.0)
    est = nav.step(t_s, applied_thrust_rtn_n, gnss.measure(truth, rng), tracker.measure(...))
"""

from hybridorbit.estimation.batch_navigator import BatchNavigator
from hybridorbit.estimation.batch_ukf import BatchOrbitUKF, stack_own_measurements
from hybridorbit.estimation.debris_tracks import DebrisTrackConfig, DebrisTracks
from hybridorbit.estimation.navigator import (
    NavigationFilter,
    Navigator,
    NavigatorConfig,
    PerfectNavigator,
    StepTiming,
    build_navigator,
)
from hybridorbit.estimation.sensors import (
    DebrisMeasurement,
    DebrisTracker,
    GnssSensor,
    OwnMeasurement,
    SensorConfig,
)
from hybridorbit.estimation.ukf import (
    BatchedUnscentedKalmanFilter,
    OrbitUKF,
    UKFConfig,
    UKFCounters,
)

__all__ = [
    "BatchNavigator",
    "BatchOrbitUKF",
    "BatchedUnscentedKalmanFilter",
    "DebrisMeasurement",
    "DebrisTrackConfig",
    "DebrisTracker",
    "DebrisTracks",
    "GnssSensor",
    "NavigationFilter",
    "Navigator",
    "NavigatorConfig",
    "OrbitUKF",
    "OwnMeasurement",
    "PerfectNavigator",
    "SensorConfig",
    "StepTiming",
    "UKFConfig",
    "UKFCounters",
    "build_navigator",
    "stack_own_measurements",
]
