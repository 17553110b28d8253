"""Own-state UKF step time: batched sigma-point propagation against stock filterpy, one run.

Per control step (30 s, 3 RK4 substeps) the filter predicts with the nominal J2 + drag model and
updates with one GNSS fix. These filters see the same measurement stream:

- ``OrbitUKF`` as shipped (n = 8: r, v, density scale, J2 scale; 17 sigma points),
- ``OrbitUKF`` without augmentation (n = 6; 13 sigma points),
- the reference: stock filterpy ``UnscentedKalmanFilter`` with the same points, units, Q and R,
  whose ``predict`` calls the process model once per sigma point (one (1, 7) ``propagate``
  each) and whose update loops over the sigma points in Python.

Wall time (perf_counter) and CPU time (process_time) are both printed: the machine is shared,
so under load the CPU time is the steadier figure; rows run interleaved, best of each (by CPU).
Force model, predict and update columns are wall time inside those calls.

The process model takes one RK4 step per 30 s period by default (UKFConfig.max_substep_s; see
hybridorbit/estimation/ukf.py for why); the 3-substep variants are shown too, each compared with
the stock
filter at the same substeps. The force model's share is the time inside the dynamics call.

    python benchmarks/bench_estimation.py            # 200 steps per filter, best of 9 interleaved
    python benchmarks/bench_estimation.py --quick    # smoke run
    python benchmarks/bench_estimation.py --consistency   # Monte Carlo NEES / error figures
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.astro.elements import mean_to_rv
from hybridorbit.estimation import OrbitUKF, SensorConfig, UKFConfig
from hybridorbit.estimation.ukf import DU_M, VU_MPS

DT_S = 30.0
SCALE = np.array([DU_M] * 3 + [VU_MPS] * 3)
P0 = np.diag([100.0**2] * 3 + [0.1**2] * 3)
_FINAL: dict[int, np.ndarray] = {}


def _scenario(steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    r, v = mean_to_rv(np.array([6878e3, 0.0, 0.0, np.radians(98.0), 0.3, 0.2]))
    x0 = np.concatenate([r, v, [500.0]])
    truth = np.empty((steps + 1, 7))
    truth[0] = x0
    for k in range(steps):
        truth[k + 1] = propagate(truth[k : k + 1], None, DT_S, 3)[0]
    sigma = np.array([10.0] * 3 + [0.05] * 3)
    z = truth[1:, :6] + sigma * rng.standard_normal((steps, 6))
    return truth, z


def _run_orbit_ukf(cfg: UKFConfig, truth: np.ndarray, z: np.ndarray) -> dict[str, float]:
    ukf = OrbitUKF(cfg)
    ukf.reset(truth[0], P0)
    r = SensorConfig().own_covariance
    thrust = np.zeros(3)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(z.shape[0]):
        ukf.predict(DT_S, thrust)
        ukf.update(z[k], r)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = z.shape[0]
    err = float(np.linalg.norm(ukf.state[:3] - truth[-1, :3]))
    if cfg.max_substep_s == 30.0:
        _FINAL[cfg.n_states] = ukf.state[:3]
    return {
        "step_ms": 1e3 * wall / n,
        "cpu_ms": 1e3 * cpu / n,
        "force_ms": 1e3 * ukf.timing.force_model_s / n,
        "predict_ms": 1e3 * ukf.timing.predict_s / n,
        "update_ms": 1e3 * ukf.timing.update_s / n,
        "err_m": err,
    }


def _run_navigator(truth: np.ndarray, z: np.ndarray, k_debris: int) -> dict[str, float]:
    """The whole Navigator.step (UKF + k_debris tracks + the estimate record)."""
    from hybridorbit.estimation import DebrisMeasurement, Navigator

    nav = Navigator()
    nav.reset(truth[0], P0)
    r = SensorConfig().own_covariance
    rd = SensorConfig().debris_covariance
    # Objects 1..k km radially above the spacecraft, propagated beside it (noise-free feed).
    deb_truth = np.repeat(truth[:1], k_debris, axis=0)
    deb_truth[:, :3] *= 1.0 + 1e3 * np.arange(1, k_debris + 1)[:, None] / 6878e3
    rel = np.empty((z.shape[0], k_debris, 6))
    for k in range(z.shape[0]):
        deb_truth = propagate(deb_truth, None, DT_S, 3)
        rel[k] = deb_truth[:, :6] - truth[k + 1, :6]
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(z.shape[0]):
        deb = [DebrisMeasurement(j, rel[k, j, :3], rel[k, j, 3:], rd) for j in range(k_debris)]
        nav.step(DT_S * (k + 1), np.zeros(3), (z[k], r), deb)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = z.shape[0]
    mean = nav.mean_timing()
    return {
        "step_ms": 1e3 * wall / n,
        "cpu_ms": 1e3 * cpu / n,
        "force_ms": 1e3 * mean.force_model_s,
        "predict_ms": 1e3 * mean.predict_s,
        "update_ms": 1e3 * mean.update_s,
        "err_m": float(np.linalg.norm(nav.ukf.state[:3] - truth[-1, :3])),
    }


def _run_stock(truth: np.ndarray, z: np.ndarray, substeps: int = 1) -> dict[str, float]:
    """Stock filterpy: fx per sigma point, same units (canonical), weights, Q and R as n = 6."""
    fm, sc = ForceModel(), Spacecraft()
    force_s = [0.0]

    def fx(x: np.ndarray, dt: float) -> np.ndarray:
        t0 = time.perf_counter()
        s = np.empty((1, 7))
        s[0, :6] = x * SCALE
        s[0, 6] = 500.0
        out = propagate(s, None, dt, substeps, fm, sc, check=False)[0, :6] / SCALE
        force_s[0] += time.perf_counter() - t0
        return out

    points = MerweScaledSigmaPoints(6, alpha=1.0, beta=2.0, kappa=0.0)
    kf = UnscentedKalmanFilter(6, 6, DT_S, hx=lambda x: x, fx=fx, points=points)
    kf.x = truth[0, :6] / SCALE
    kf.P = P0 / np.outer(SCALE, SCALE)
    ref = OrbitUKF(UKFConfig(estimate_drag_scale=False, estimate_j2_scale=False))
    ref.reset(truth[0], P0)
    kf.Q = ref._process_noise(DT_S, np.zeros(3))
    kf.R = SensorConfig().own_covariance / np.outer(SCALE, SCALE)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(z.shape[0]):
        kf.predict()
        kf.update(z[k] / SCALE)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = z.shape[0]
    return {
        "step_ms": 1e3 * wall / n,
        "cpu_ms": 1e3 * cpu / n,
        "force_ms": 1e3 * force_s[0] / n,
        "predict_ms": float("nan"),
        "update_ms": float("nan"),
        "err_m": float(np.linalg.norm(kf.x[:3] * DU_M - truth[-1, :3])),
        "diff_m": float(np.linalg.norm(kf.x[:3] * DU_M - _FINAL[6])) if substeps == 1 else 0.0,
    }


def _consistency() -> None:
    """Monte Carlo figures of the tests (tests/estimation/harness.py), printed as a table."""
    import sys
    from pathlib import Path

    from scipy.stats import chi2

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests package
    from hybridorbit.estimation import NavigatorConfig
    from tests.estimation.harness import ORBIT_S, run_monte_carlo

    steps = int(2 * ORBIT_S / DT_S)
    mismatch = ForceModel(density_scale=1.5, j2_scale=1.2)
    plain = NavigatorConfig(ukf=UKFConfig(estimate_drag_scale=False, estimate_j2_scale=False))
    dropouts = SensorConfig(own_dropout_probability=0.2)

    def burn(k: int) -> np.ndarray:
        return np.array([0.0, 20.0, 0.0]) if 40 <= k < 100 else np.zeros(3)

    cases = [
        (
            "nominal truth + the modelled accel noise",
            50,
            {"accel_noise_mps2": UKFConfig().accel_sigma_mps2},
        ),
        ("nominal truth exactly (Q conservative)", 50, {}),
        (
            "20 N burn 30 min, 1% thrust error",
            50,
            {
                "thrust_n": burn,
                "thrust_error_frac": 0.01,
                "accel_noise_mps2": UKFConfig().accel_sigma_mps2,
            },
        ),
        ("20% dropouts, density x1.5, J2 x1.2", 20, {"truth_model": mismatch, "sensors": dropouts}),
        (
            "same, without scale augmentation",
            20,
            {"truth_model": mismatch, "sensors": dropouts, "nav_config": plain},
        ),
    ]
    print(f"Monte Carlo, {steps} steps of 30 s (2 orbits); truth: propagate with 3 substeps")
    print()
    print(
        "| case | runs | mean NEES (6 dof) | steps with run-average NEES in 95% band | "
        "pos RMS after 1 orbit [m] | vel RMS [m/s] | max pos err [m] | reinits | min eig(P) > 0 |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, n_runs, kw in cases:
        res = run_monte_carlo(n_runs, steps, 12, **kw)  # type: ignore[arg-type]
        avg = res.nees.mean(axis=0)
        lo, hi = chi2.ppf([0.025, 0.975], 6 * n_runs) / n_runs
        half = steps // 2
        pos = float(np.sqrt(np.mean(res.pos_err_m[:, half:] ** 2)))
        vel = float(np.sqrt(np.mean(res.vel_err_mps[:, half:] ** 2)))
        reinit = sum(c["reinitialisations"] for c in res.counters)
        print(
            f"| {name} | {n_runs} | {avg.mean():.2f} | {np.mean((avg > lo) & (avg < hi)):.0%} "
            f"[{lo:.2f}, {hi:.2f}] | {pos:.2f} | {vel:.4f} | {res.pos_err_m[:, 60:].max():.1f} "
            f"| {reinit} | {bool(np.all(res.min_eig > 0))} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="60 steps, one repeat")
    parser.add_argument("--consistency", action="store_true", help="Monte Carlo NEES table")
    args = parser.parse_args(argv)
    if args.consistency:
        logging.disable(logging.WARNING)  # reinitialisation warnings of the mismatch case
        _consistency()
        return 0
    steps, repeats = (60, 1) if args.quick else (200, 9)
    truth, z = _scenario(steps)
    load = os.getloadavg()
    no_aug = {"estimate_drag_scale": False, "estimate_j2_scale": False}
    runners = {
        "OrbitUKF n=8 (default, batched)": lambda: _run_orbit_ukf(UKFConfig(), truth, z),
        "OrbitUKF n=8, 3 substeps of 10 s": lambda: _run_orbit_ukf(
            UKFConfig(max_substep_s=10.0), truth, z
        ),
        "OrbitUKF n=6 (batched)": lambda: _run_orbit_ukf(UKFConfig(**no_aug), truth, z),
        "OrbitUKF n=6, 3 substeps of 10 s": lambda: _run_orbit_ukf(
            UKFConfig(max_substep_s=10.0, **no_aug), truth, z
        ),
        "Navigator.step, n=8, 3 debris tracks": lambda: _run_navigator(truth, z, 3),
        "stock filterpy n=6 (fx per sigma point)": lambda: _run_stock(truth, z),
        "stock filterpy n=6, 3 substeps": lambda: _run_stock(truth, z, 3),
    }
    # Interleaved repeats, best of each: the machine is shared, so load spikes hit every row
    # alike instead of one row's whole block.
    results: dict[str, list[dict[str, float]]] = {name: [] for name in runners}
    for _ in range(repeats):
        for name, fn in runners.items():
            results[name].append(fn())
    rows = {name: min(rs, key=lambda r: r["cpu_ms"]) for name, rs in results.items()}
    stock1 = rows["stock filterpy n=6 (fx per sigma point)"]["cpu_ms"]
    stock3 = rows["stock filterpy n=6, 3 substeps"]["cpu_ms"]
    print(
        f"{steps} steps of 30 s (truth: 3 RK4 substeps, J2 + drag), one GNSS fix per step; best of "
        f"{repeats}; load average before {load[0]:.2f}, after {os.getloadavg()[0]:.2f} "
        f"on {os.cpu_count()} cores"
    )
    print()
    print(
        "| filter | step wall [ms] | step CPU [ms] | force model [ms] | predict [ms] | "
        "update [ms] | CPU speed-up vs stock (same substeps) | final pos err [m] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        ref = stock3 if "3 substeps" in name else stock1  # CPU time ratio
        print(
            f"| {name} | {r['step_ms']:.3f} | {r['cpu_ms']:.3f} | {r['force_ms']:.3f} | "
            f"{r['predict_ms']:.3f} | {r['update_ms']:.3f} | {ref / r['cpu_ms']:.2f}x | "
            f"{r['err_m']:.2f} |"
        )
    diff = rows["stock filterpy n=6 (fx per sigma point)"]["diff_m"]
    print()
    print(f"same filter check: |r_stock - r_batched(n=6)| after {steps} steps = {diff:.2e} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
