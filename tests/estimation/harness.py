"""Monte Carlo harness for the navigation tests: vectorised truth, one navigator per run."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.dynamics import ForceModel, propagate
from hybridorbit.astro.elements import mean_to_rv
from hybridorbit.estimation import (
    GnssSensor,
    Navigator,
    NavigatorConfig,
    OwnMeasurement,
    SensorConfig,
)

Array = NDArray[np.float64]

DT_S = 30.0
ORBIT_S = 2.0 * np.pi * np.sqrt(6878e3**3 / 3.986004418e14)
P0 = np.diag([100.0**2] * 3 + [0.1**2] * 3)


@dataclass
class MonteCarloResult:
    nees: Array  # (runs, steps)
    pos_err_m: Array  # (runs, steps) |r_true - r_est|
    vel_err_mps: Array
    min_eig: Array  # (runs, steps) smallest eigenvalue of the filter's r, v covariance
    counters: list[dict[str, int]] = field(default_factory=list)
    step_s: float = 0.0


def initial_truth(n_runs: int, rng: np.random.Generator) -> Array:
    """500 km, 98 deg near-circular orbits at random arguments of latitude and RAAN, 500 kg."""
    mean = np.zeros((n_runs, 6))
    mean[:, 0] = 6878e3
    mean[:, 3] = np.deg2rad(98.0)
    mean[:, 4] = rng.uniform(0, 2 * np.pi, n_runs)
    mean[:, 5] = rng.uniform(0, 2 * np.pi, n_runs)
    r, v = mean_to_rv(mean)
    return np.concatenate([r, v, np.full((n_runs, 1), 500.0)], axis=1)


def run_monte_carlo(
    n_runs: int,
    n_steps: int,
    seed: int,
    truth_model: ForceModel | None = None,
    nav_config: NavigatorConfig | None = None,
    sensors: SensorConfig | None = None,
    thrust_n: Callable[[int], Array] | None = None,
    thrust_error_frac: float = 0.0,
    accel_noise_mps2: float = 0.0,
    corrupt: Callable[[int, OwnMeasurement | None], object] | None = None,
) -> MonteCarloResult:
    """Truth (vectorised over runs) + GNSS + one Navigator per run, dt = 30 s, 3 substeps."""
    rng = np.random.default_rng(seed)
    fm_truth = truth_model or ForceModel()
    cfg = nav_config or NavigatorConfig()
    sensor = GnssSensor(sensors or SensorConfig())
    truth = initial_truth(n_runs, rng)
    navs = [Navigator(cfg) for _ in range(n_runs)]
    for j, nav in enumerate(navs):
        x0 = truth[j].copy()
        x0[:6] += rng.multivariate_normal(np.zeros(6), P0)
        nav.reset(x0, P0, 0.0)
    cov_r = sensor.config.own_covariance
    shape = (n_runs, n_steps)
    out = MonteCarloResult(np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape))
    for k in range(n_steps):
        command = np.zeros(3) if thrust_n is None else np.asarray(thrust_n(k), dtype=np.float64)
        applied = np.broadcast_to(command, (n_runs, 3)).copy()
        if thrust_error_frac > 0:
            applied += (
                thrust_error_frac * np.linalg.norm(command) * rng.standard_normal((n_runs, 3))
            )
        if accel_noise_mps2 > 0:
            # Unmodelled acceleration held over the step, what the filter's DWNA Q assumes.
            applied += truth[:, 6:7] * accel_noise_mps2 * rng.standard_normal((n_runs, 3))
        truth = propagate(truth, applied, DT_S, 3, fm_truth)
        z, valid = sensor.measure_batch(truth, rng)
        t = (k + 1) * DT_S
        for j, nav in enumerate(navs):
            meas: object = OwnMeasurement(z[j, :3], z[j, 3:], cov_r) if valid[j] else None
            if corrupt is not None:
                meas = corrupt(k, meas)  # type: ignore[arg-type]
            est = nav.step(t, command, meas)  # type: ignore[arg-type]
            e = truth[j, :6] - est.state[:6]
            p = est.covariance
            out.nees[j, k] = e @ np.linalg.solve(p, e)
            out.pos_err_m[j, k] = np.linalg.norm(e[:3])
            out.vel_err_mps[j, k] = np.linalg.norm(e[3:])
            out.min_eig[j, k] = np.linalg.eigvalsh(p)[0]
    out.counters = [nav.counters for nav in navs]
    out.step_s = float(np.mean([nav.mean_timing().total_s for nav in navs]))
    return out
