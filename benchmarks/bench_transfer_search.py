"""The transfer planner's refinement: the batched Newton search against scipy's Nelder-Mead
from the same grid point, on the same random transfers, in the same run.

    python benchmarks/bench_transfer_search.py [--cases 10]

Each case is a raise or lower of 30-250 km with a plane change of up to 1 deg from a random
phase (as tests/policies/test_transfer_planner.py draws them). Printed per case: the plan's
Delta-v by both refinements and their CPU times; then the totals and the ratio.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.optimize import minimize

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.elements import coe_to_rv, mean_elements
from hybridorbit.policies.classic.transfer_planner import (
    TransferPlannerConfig,
    _cost_grid,
    plan_transfer,
)

DEG = math.pi / 180.0


def _state(a: float, inc_deg: float, u: float) -> np.ndarray:
    r, v = coe_to_rv(np.array([a, 0.0, inc_deg * DEG, 0.3, 0.0, u]))
    return np.concatenate([r, v, [500.0]])


def _nelder_mead(state: np.ndarray, a_t: float, i_t: float, lo: float, hi: float) -> float:
    """Nelder-Mead from the best grid point (the refinement the batched search replaced)."""
    coarse = plan_transfer(state, 0.0, a_t, i_t, lo, hi, TransferPlannerConfig(refine=False))
    mean0 = mean_elements(state[:3], state[3:6])
    period = 2 * math.pi * math.sqrt(mean0[0] ** 3 / MU_EARTH)
    scale = np.array([period / 20.0, period / 20.0, 0.1])
    half = math.radians(TransferPlannerConfig().theta_half_deg)
    thetas = math.pi + np.linspace(-half, half, TransferPlannerConfig().n_theta)
    tof = coarse.t2_s - coarse.t1_s
    costs = _cost_grid(mean0, 0.0, np.full(len(thetas), coarse.t1_s), np.full(len(thetas), tof),
                       thetas, a_t, i_t)[0]  # fmt: skip
    x0 = np.array([coarse.t1_s, tof, thetas[int(np.argmin(costs))]])

    def f(z: np.ndarray) -> float:
        x = x0 + z * scale
        if not (lo <= x[0] <= hi) or x[1] <= 0:
            return 1e9
        return float(_cost_grid(mean0, 0.0, x[0:1], x[1:2], x[2:3], a_t, i_t)[0][0])

    res = minimize(f, np.zeros(3), method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6})
    return min(float(res.fun), coarse.dv_total)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cases", type=int, default=10)
    args = p.parse_args()
    t_newton = t_nm = 0.0
    print("case   Newton dv [m/s]   NM dv [m/s]   Newton - NM   Newton CPU [ms]   NM CPU [ms]")
    for seed in range(args.cases):
        rng = np.random.default_rng(seed)
        a0, i0 = rng.uniform(6778e3, 7178e3), rng.uniform(40.0, 100.0)
        a_t = a0 + rng.choice([-1, 1]) * rng.uniform(30e3, 250e3)
        i_t = (i0 + rng.uniform(-1.0, 1.0)) * DEG
        state = _state(a0, i0, rng.uniform(0, 2 * math.pi))
        c0 = time.process_time()
        newton = plan_transfer(state, 0.0, a_t, i_t, 600.0, 12000.0).dv_total
        c1 = time.process_time()
        nm = _nelder_mead(state, a_t, i_t, 600.0, 12000.0)
        c2 = time.process_time()
        t_newton, t_nm = t_newton + c1 - c0, t_nm + c2 - c1
        print(f"{seed:4d}   {newton:15.4f}   {nm:11.4f}   {newton - nm:+11.4f}   "
              f"{(c1 - c0) * 1e3:15.0f}   {(c2 - c1) * 1e3:11.0f}")  # fmt: skip
    ratio = t_nm / t_newton
    print(f"total CPU (each with its coarse grid): Newton {t_newton:.2f} s, Nelder-Mead "
          f"{t_nm:.2f} s; NM / Newton = {ratio:.2f}x")  # fmt: skip


if __name__ == "__main__":
    main()
