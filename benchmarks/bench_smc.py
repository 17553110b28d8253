"""Batched sliding-mode kernel against N single-member calls (N = 1, 64, 1024).

Run: ``python benchmarks/bench_smc.py``. Prints, per N, the time of one batched call, of N
calls with one member each, and their ratio (how much the array code saves per decision of a
vectorised environment or sweep).
"""

from __future__ import annotations

import math
import time

import numpy as np

from hybridorbit.policies.classic.smc import SMCConfig, sliding_mode_accel

DEG = math.pi / 180.0


def _inputs(n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    err = np.column_stack(
        [
            rng.normal(0, 3000, n),
            rng.normal(0, 5e-4, n),
            rng.normal(0, 5e-4, n),
            rng.normal(0, 0.02 * DEG, n),
        ]
    )
    u = rng.uniform(0, 2 * math.pi, n)
    a = 6878e3 + rng.normal(0, 50e3, n)
    amax = np.full(n, 0.04)
    ff = np.zeros((n, 3))
    ff[:, 1] = 3e-7
    return err, u, a, amax, ff


def _best(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    rng = np.random.default_rng(0)
    k, phi, db = SMCConfig().keeping_gains()
    print(f"{'N':>6} {'batched [us]':>13} {'N singles [us]':>15} {'ratio':>7}")
    for n in (1, 64, 1024):
        err, u, a, amax, ff = _inputs(n, rng)

        def batched(err=err, u=u, a=a, amax=amax, ff=ff) -> None:
            sliding_mode_accel(err, u, a, amax, k, phi, db, feedforward=ff)

        def singles(err=err, u=u, a=a, amax=amax, ff=ff, n=n) -> None:
            for i in range(n):
                s = slice(i, i + 1)
                sliding_mode_accel(err[s], u[s], a[s], amax[s], k, phi, db, feedforward=ff[s])

        reps = 20 if n < 1024 else 5
        tb = _best(batched, reps)
        ts = _best(singles, max(2, reps // 4))
        print(f"{n:>6} {tb * 1e6:>13.1f} {ts * 1e6:>15.1f} {ts / tb:>7.1f}")


if __name__ == "__main__":
    main()
