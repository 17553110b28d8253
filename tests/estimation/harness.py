"""Monte Carlo harness for the navigation tests: vectorised truth, one navigator per run (or
one ``BatchNavigator`` over all runs, ``batched=True``, fed the same draws)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from hybridorbit.astro.dynamics import ForceModel, propagate
from hybridorbit.astro.elements import mean_to_rv
from hybridorbit.estimation import (
    BatchNavigator,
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
MEAS_POS_RMS_3D = 10.0 * np.sqrt(3.0)  # 3-D RMS of the GNSS position noise [m]


@dataclass
class MonteCarloResult:
    nees: Array  # (runs, steps)
    pos_err_m: Array  # (runs, steps) |r_true - r_est|
    vel_err_mps: Array
    min_eig: Array  # (runs, steps) smallest eigenvalue of the filter's r, v covariance
    counters: list[dict[str, int]] = field(default_factory=list)
    step_s: float = 0.0


def nees_band(n_runs: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square band of the run-averaged NEES (6 dof) of n_runs consistent runs
    (Bar-Shalom et al. 2001 sec. 5.4.2)."""
    lo, hi = chi2.ppf([(1.0 - p) / 2.0, (1.0 + p) / 2.0], 6 * n_runs) / n_runs
    return float(lo), float(hi)


def assert_consistent(res: MonteCarloResult, max_gated: int = 1) -> None:
    """The NEES checks of a consistent filter over a truth run (tests/estimation/test_ukf.py):
    the run-averaged NEES inside its 95% band on > 85% of the steps (successive steps are
    correlated), its time average inside the 99.9% band of all samples (10% slack), the
    converged position error well below the GNSS noise, no reinitialisation."""
    n_runs, n_steps = res.nees.shape
    avg = res.nees.mean(axis=0)
    lo, hi = nees_band(n_runs)
    inside = np.mean((avg > lo) & (avg < hi))
    assert inside > 0.85, (inside, avg.min(), avg.max())
    lo_all, hi_all = chi2.ppf([0.0005, 0.9995], 6 * n_runs * n_steps) / (n_runs * n_steps)
    assert 0.9 * lo_all < avg.mean() < 1.1 * hi_all
    converged = res.pos_err_m[:, n_steps // 2 :]
    rms = float(np.sqrt(np.mean(converged**2)))
    assert rms < 0.35 * MEAS_POS_RMS_3D, rms
    assert all(
        c["reinitialisations"] == 0 and c["gated_measurements"] <= max_gated for c in res.counters
    )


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
    batched: bool = False,
) -> MonteCarloResult:
    """Truth (vectorised over runs) + GNSS + one Navigator per run, dt = 30 s, 3 substeps;
    with ``batched`` one BatchNavigator over the runs instead (same truth and draws)."""
    rng = np.random.default_rng(seed)
    fm_truth = truth_model or ForceModel()
    cfg = nav_config or NavigatorConfig()
    sensor = GnssSensor(sensors or SensorConfig())
    truth = initial_truth(n_runs, rng)
    navs = [] if batched else [Navigator(cfg) for _ in range(n_runs)]
    x0 = truth.copy()
    for j in range(n_runs):
        x0[j, :6] += rng.multivariate_normal(np.zeros(6), P0)
    for j, nav in enumerate(navs):
        nav.reset(x0[j], P0, 0.0)
    batch = BatchNavigator(n_runs, cfg) if batched else None
    if batch is not None:
        batch.reset(x0, P0, 0.0)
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
        meas_k: list[object] = []
        for j in range(n_runs):
            meas: object = OwnMeasurement(z[j, :3], z[j, 3:], cov_r) if valid[j] else None
            if corrupt is not None:
                meas = corrupt(k, meas)  # type: ignore[arg-type]
            meas_k.append(meas)
        if batch is not None:
            batch.step_measurements(t, command, meas_k)
            ests = batch.estimates()
        else:
            ests = [nav.step(t, command, m) for nav, m in zip(navs, meas_k, strict=True)]  # type: ignore[arg-type]
        for j, est in enumerate(ests):
            e = truth[j, :6] - est.state[:6]
            p = est.covariance
            out.nees[j, k] = e @ np.linalg.solve(p, e)
            out.pos_err_m[j, k] = np.linalg.norm(e[:3])
            out.vel_err_mps[j, k] = np.linalg.norm(e[3:])
            out.min_eig[j, k] = np.linalg.eigvalsh(p)[0]
    if batch is not None:
        out.counters = [batch.counters_of(j) for j in range(n_runs)]
    else:
        out.counters = [nav.counters for nav in navs]
        out.step_s = float(np.mean([nav.mean_timing().total_s for nav in navs]))
    return out
