"""Own-state UKF step time: batched sigma-point propagation against stock filterpy, one run.

Per control step (30 s, 3 RK4 substeps) the filter predicts with the nominal J2 + drag model and
updates with one GNSS fix. These filters see the same measurement stream:

- ``OrbitUKF`` as shipped (n = 8: r, v, density scale, J2 scale; 17 sigma points),
- ``OrbitUKF`` without augmentation (n = 6; 13 sigma points),
- the reference: stock filterpy ``UnscentedKalmanFilter`` with the same points, units, Q and R,
  whose ``predict`` calls the process model once per sigma point (one (1, 7) ``propagate``
  each) and whose update loops over the sigma points in Python.

The process model takes one RK4 step per 30 s period by default (UKFConfig.max_substep_s; see
estimation/ukf.py for why); the 3-substep variants are shown too, each compared with the stock
filter at the same substeps. The force model's share is the time inside the dynamics call.

    python benchmarks/bench_estimation.py            # 400 steps per filter, best of 5
    python benchmarks/bench_estimation.py --quick    # smoke run
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from estimation import OrbitUKF, SensorConfig, UKFConfig
from estimation.ukf import DU_M, VU_MPS
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.astro.elements import mean_to_rv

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
    t0 = time.perf_counter()
    for k in range(z.shape[0]):
        ukf.predict(DT_S, thrust)
        ukf.update(z[k], r)
    wall = time.perf_counter() - t0
    n = z.shape[0]
    err = float(np.linalg.norm(ukf.state[:3] - truth[-1, :3]))
    _FINAL[cfg.n_states] = ukf.state[:3]
    return {
        "step_ms": 1e3 * wall / n,
        "force_ms": 1e3 * ukf.timing.force_model_s / n,
        "predict_ms": 1e3 * ukf.timing.predict_s / n,
        "update_ms": 1e3 * ukf.timing.update_s / n,
        "err_m": err,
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
    t0 = time.perf_counter()
    for k in range(z.shape[0]):
        kf.predict()
        kf.update(z[k] / SCALE)
    wall = time.perf_counter() - t0
    n = z.shape[0]
    return {
        "step_ms": 1e3 * wall / n,
        "force_ms": 1e3 * force_s[0] / n,
        "predict_ms": float("nan"),
        "update_ms": float("nan"),
        "err_m": float(np.linalg.norm(kf.x[:3] * DU_M - truth[-1, :3])),
        "diff_m": float(np.linalg.norm(kf.x[:3] * DU_M - _FINAL[6])) if substeps == 1 else 0.0,
    }


def _best(fn, repeats: int) -> dict[str, float]:  # type: ignore[no-untyped-def]
    runs = [fn() for _ in range(repeats)]
    return min(runs, key=lambda r: r["step_ms"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="60 steps, one repeat")
    args = parser.parse_args(argv)
    steps, repeats = (60, 1) if args.quick else (400, 5)
    truth, z = _scenario(steps)
    load = os.getloadavg()
    rows = {
        "OrbitUKF n=8 (default, batched)": _best(
            lambda: _run_orbit_ukf(UKFConfig(), truth, z), repeats
        ),
        "OrbitUKF n=8, 3 substeps of 10 s": _best(
            lambda: _run_orbit_ukf(UKFConfig(max_substep_s=10.0), truth, z), repeats
        ),
        "OrbitUKF n=6 (batched)": _best(
            lambda: _run_orbit_ukf(
                UKFConfig(estimate_drag_scale=False, estimate_j2_scale=False), truth, z
            ),
            repeats,
        ),
        "stock filterpy n=6 (fx per sigma point)": _best(lambda: _run_stock(truth, z), repeats),
        "stock filterpy n=6, 3 substeps": _best(lambda: _run_stock(truth, z, 3), repeats),
    }
    stock1 = rows["stock filterpy n=6 (fx per sigma point)"]["step_ms"]
    stock3 = rows["stock filterpy n=6, 3 substeps"]["step_ms"]
    print(
        f"{steps} steps of 30 s (3 RK4 substeps, J2 + drag), one GNSS fix per step; best of "
        f"{repeats}; load average before {load[0]:.2f}, after {os.getloadavg()[0]:.2f} "
        f"on {os.cpu_count()} cores"
    )
    print()
    print(
        "| filter | step [ms] | force model [ms] | predict [ms] | update [ms] | "
        "speed-up vs stock (same substeps) | final pos err [m] |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        ref = stock3 if "3 substeps" in name else stock1
        print(
            f"| {name} | {r['step_ms']:.3f} | {r['force_ms']:.3f} | {r['predict_ms']:.3f} | "
            f"{r['update_ms']:.3f} | {ref / r['step_ms']:.2f}x | {r['err_m']:.2f} |"
        )
    diff = rows["stock filterpy n=6 (fx per sigma point)"]["diff_m"]
    print()
    print(f"same filter check: |r_stock - r_batched(n=6)| after {steps} steps = {diff:.2e} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
