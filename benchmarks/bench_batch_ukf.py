"""BatchOrbitUKF per-member-step time against a loop of N OrbitUKFs, same inputs, same run.

Each of N members flies its own 500 km orbit (random RAAN / argument of latitude); per 30 s
step every member predicts (J2 + drag nominal model, 1 RK4 step, n = 8 filter: r, v, density
and J2 scales, 17 sigma points) and updates with one GNSS fix (10 % dropouts, a 5 N burn on a
quarter of the members). ``BatchOrbitUKF`` does the N members in one predict + one update
call; the reference is the per-member ``OrbitUKF`` (filterpy) loop over the same inputs.

Time per member-step = time of a step of the whole batch / N. CPU time (process_time) is the
steadier figure on the shared machine; wall time (perf_counter) is printed too. Best of
``--repeats`` interleaved repeats (batch, loop, batch, loop, ...). The last column checks that
both give the same estimate (max |r_batch - r_loop| over members after the run).

    python benchmarks/bench_batch_ukf.py              # N = 1, 16, 64, 256; 20 steps, best of 3
    python benchmarks/bench_batch_ukf.py --quick      # smoke run
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np

from hybridorbit.astro.dynamics import propagate
from hybridorbit.astro.elements import mean_to_rv
from hybridorbit.estimation import BatchOrbitUKF, OrbitUKF, SensorConfig

DT_S = 30.0
P0 = np.diag([100.0**2] * 3 + [0.1**2] * 3)


def _scenario(n: int, steps: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    mean = np.zeros((n, 6))
    mean[:, 0] = 6878e3
    mean[:, 3] = np.radians(98.0)
    mean[:, 4:] = rng.uniform(0.0, 2.0 * np.pi, (n, 2))
    r, v = mean_to_rv(mean)
    truth = np.concatenate([r, v, np.full((n, 1), 500.0)], axis=1)
    x0 = truth.copy()
    x0[:, :6] += rng.multivariate_normal(np.zeros(6), P0, n)
    thrust = np.zeros((steps, n, 3))
    thrust[:, : n // 4, 1] = 5.0
    z = np.empty((steps, n, 6))
    for k in range(steps):
        truth = propagate(truth, thrust[k], DT_S, 3)
        z[k] = truth[:, :6] + np.r_[[10.0] * 3, [0.05] * 3] * rng.standard_normal((n, 6))
    has = rng.random((steps, n)) >= 0.1
    return {"x0": x0, "thrust": thrust, "z": z, "has": has}


def _batch(sc: dict[str, np.ndarray]) -> tuple[float, float, np.ndarray]:
    n = sc["x0"].shape[0]
    cov = SensorConfig().own_covariance
    ukf = BatchOrbitUKF(n)
    ukf.reset(sc["x0"], P0)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(sc["z"].shape[0]):
        ukf.predict(DT_S, sc["thrust"][k])
        ukf.update(sc["z"][k], cov, sc["has"][k])
    return time.perf_counter() - t0, time.process_time() - c0, ukf.state


def _loop(sc: dict[str, np.ndarray]) -> tuple[float, float, np.ndarray]:
    n = sc["x0"].shape[0]
    cov = SensorConfig().own_covariance
    ukfs = [OrbitUKF() for _ in range(n)]
    for i, u in enumerate(ukfs):
        u.reset(sc["x0"][i], P0)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(sc["z"].shape[0]):
        for i, u in enumerate(ukfs):
            u.predict(DT_S, sc["thrust"][k, i])
            u.update(sc["z"][k, i] if sc["has"][k, i] else None, cov)
    return time.perf_counter() - t0, time.process_time() - c0, np.array([u.state for u in ukfs])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 1, 16; 5 steps; 1 repeat")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 64, 256])
    args = parser.parse_args(argv)
    logging.disable(logging.WARNING)
    sizes, steps, repeats = (
        ([1, 16], 5, 1) if args.quick else (args.sizes, args.steps, args.repeats)
    )
    load = os.getloadavg()[0]
    print(
        f"{steps} steps of 30 s per member, one GNSS fix each (10 % dropouts), n = 8; best of "
        f"{repeats} interleaved; load average before {load:.2f} on {os.cpu_count()} cores"
    )
    print()
    print(
        "| N | batch CPU [us / member-step] | loop CPU [us / member-step] | CPU ratio loop / batch "
        "| batch wall [us] | loop wall [us] | wall ratio | max abs r_batch - r_loop [m] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for n in sizes:
        sc = _scenario(n, steps)
        best_b, best_l = (np.inf, np.inf), (np.inf, np.inf)
        for _ in range(repeats):
            wall, cpu, sb = _batch(sc)
            best_b = min(best_b, (cpu, wall))
            wall, cpu, sl = _loop(sc)
            best_l = min(best_l, (cpu, wall))
        per = 1e6 / (n * steps)
        diff = float(np.max(np.abs(sb[:, :3] - sl[:, :3])))
        print(
            f"| {n} | {best_b[0] * per:.1f} | {best_l[0] * per:.1f} | "
            f"{best_l[0] / best_b[0]:.1f}x | {best_b[1] * per:.1f} | {best_l[1] * per:.1f} | "
            f"{best_l[1] / best_b[1]:.1f}x | {diff:.1e} |"
        )
    print()
    print(f"load average after {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
