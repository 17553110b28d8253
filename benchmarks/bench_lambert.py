"""Lambert solves per second: batched numpy solver vs the scalar solver looped vs lamberthub.

The workload looks like the transfer planner's grid search: LEO departure points on a 6878 km
orbit, arrival points on a 7078 km orbit 0.5 deg inclined to it, times of flight from 0.3 to
1.5 orbits, zero and one revolution, so that a fraction of the grid is infeasible.

    python benchmarks/bench_lambert.py [--n-batch 20000] [--n-loop 2000] [--repeat 3]

lamberthub (GPL-3.0) is used only here and in a slow test, never by the library; its numba
compile time is measured separately and excluded from its rate.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.lambert import solve_lambert, solve_lambert_batch


def make_grid(n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Departure/arrival positions [m], tof [s], revs for n planner-like problems."""
    r_a, r_b = 6878e3, 7078e3
    inc = math.radians(0.5)
    nu1 = rng.uniform(0.0, 2.0 * math.pi, n)
    period = 2.0 * math.pi * math.sqrt(r_a**3 / MU_EARTH)
    tof = rng.uniform(0.3, 1.5, n) * period
    revs = (tof > 1.05 * period).astype(np.int64)
    nu2 = nu1 + 2.0 * math.pi * tof / period * rng.uniform(0.9, 1.1, n)
    r1 = r_a * np.stack([np.cos(nu1), np.sin(nu1), np.zeros(n)], axis=1)
    r2 = r_b * np.stack(
        [np.cos(nu2), np.sin(nu2) * math.cos(inc), np.sin(nu2) * math.sin(inc)], axis=1
    )
    return r1, r2, tof, revs


def best_of(repeat: int, fn) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-batch", type=int, default=20000)
    p.add_argument("--n-loop", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    r1, r2, tof, revs = make_grid(args.n_batch, rng)
    nl = min(args.n_loop, args.n_batch)

    t_batch = best_of(
        args.repeat, lambda: solve_lambert_batch(r1, r2, tof, revs=revs, strict=False)
    )
    v1b, _ = solve_lambert_batch(r1, r2, tof, revs=revs, strict=False)
    feasible = np.isfinite(v1b[:, 0])

    def loop_scalar() -> None:
        for i in range(nl):
            try:
                solve_lambert(r1[i], r2[i], tof[i], revs=int(revs[i]))
            except ValueError:
                pass

    t_loop = best_of(args.repeat, loop_scalar)
    rate_batch = args.n_batch / t_batch
    rate_loop = nl / t_loop
    print(f"problems: batch {args.n_batch}, loops {nl}; feasible {feasible.mean():.1%}")
    print(f"batched numpy    : {rate_batch:12.0f} solves/s")
    for n_small in (10, 100, 1000):
        sl = slice(0, n_small)
        t_small = best_of(
            args.repeat,
            lambda sl=sl: solve_lambert_batch(r1[sl], r2[sl], tof[sl], revs=revs[sl], strict=False),
        )
        print(f"  batch of {n_small:5d} : {n_small / t_small:12.0f} solves/s")
    print(
        f"scalar, looped   : {rate_loop:12.0f} solves/s   "
        f"batched/scalar = {rate_batch / rate_loop:.1f}x"
    )

    try:
        from lamberthub import izzo2015  # test/benchmark only (GPL-3.0)
    except ImportError:
        print("lamberthub       : not installed (pip install lamberthub to compare)")
        return 0
    t0 = time.perf_counter()
    izzo2015(MU_EARTH, r1[0], r2[0], float(tof[0]), M=int(revs[0]))
    t_compile = time.perf_counter() - t0

    def loop_lh() -> None:
        for i in range(nl):
            try:
                izzo2015(MU_EARTH, r1[i], r2[i], float(tof[i]), M=int(revs[i]))
            except (ValueError, RuntimeError):
                pass

    t_lh = best_of(args.repeat, loop_lh)
    rate_lh = nl / t_lh
    errs = []
    for i in np.flatnonzero(feasible[:nl])[:500]:
        a1, _ = izzo2015(
            MU_EARTH, r1[i], r2[i], float(tof[i]), M=int(revs[i]), rtol=1e-12, atol=1e-13
        )
        errs.append(np.max(np.abs(v1b[i] - a1)))
    print(
        f"lamberthub izzo  : {rate_lh:12.0f} solves/s   batched/lamberthub = "
        f"{rate_batch / rate_lh:.1f}x   scalar/lamberthub = {rate_loop / rate_lh:.2f}x"
    )
    print(f"lamberthub first call (numba compile): {t_compile:.2f} s")
    print(f"max |v1 batched - v1 lamberthub| over {len(errs)} feasible cases: {max(errs):.2e} m/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
