"""Batched RK4 propagator (J2 + drag + thrust) against scipy ``solve_ivp``, measured in one run.

Prints env-substeps per second (one substep = one RK4 step of one batch member, 10 s) at
N = 1, 64, 1024, and the ratio against scipy propagating the same states one by one.

The scipy reference integrates the same ODE (our ``state_derivative`` on one state, which runs
the propagator's own kernel on plain floats, thrust held in RTN) with DOP853 at the loosest rtol
in {1e-6, ..., 1e-11} whose position error after the span is no worse than RK4's (both measured
against DOP853 at rtol 1e-13 in this run), so both sides deliver the same accuracy. scipy's
figure is expressed in the same unit: members x (span / 10 s) per second.

    python benchmarks/bench_dynamics.py            # full run, about 20 s

"substeps/s" is the fastest of many short wall-clock windows (timeit's convention); beside it the
sustained wall rate and the CPU-time rate (time.process_time), because this machine's 2 cores are
shared: a busy neighbour slows sustained wall time, not CPU time. The scipy reference is timed
the same run, over all its members (wall and CPU).
    python benchmarks/bench_dynamics.py --quick    # smoke run
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.integrate import solve_ivp

from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate, state_derivative
from hybridorbit.astro.elements import mean_to_rv

SUBSTEP_S = 10.0
CONTROL_S = 30.0
SUBSTEPS = 3


def _states(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """LEO states near the paper's orbit (mean a 6878 km +- 50 km, i 98 +- 2 deg), 20 N thrust."""
    mean = np.stack(
        [
            6878e3 + rng.uniform(-50e3, 50e3, n),
            rng.uniform(-1e-3, 1e-3, n),
            rng.uniform(-1e-3, 1e-3, n),
            np.radians(98.0 + rng.uniform(-2, 2, n)),
            rng.uniform(0, 2 * np.pi, n),
            rng.uniform(0, 2 * np.pi, n),
        ],
        axis=-1,
    )
    r, v = mean_to_rv(mean)
    state = np.concatenate([r, v, rng.uniform(450.0, 500.0, (n, 1))], axis=1)
    thrust = rng.uniform(-1.0, 1.0, (n, 3)) * 20.0
    return state, thrust


def _time_ours(
    state: np.ndarray, thrust: np.ndarray, controls: int, fm: ForceModel, sc: Spacecraft
) -> tuple[float, float, float]:
    """Seconds per control step (30 s = 3 RK4 substeps), called as an environment does: one
    ``propagate`` per control step, input and output checked.

    Returns (best window, sustained wall, CPU): the fastest of many short windows of one control
    step (timeit's convention: the least-disturbed estimate on a shared machine), the wall time
    of all of them together, and their CPU time (time.process_time).
    """
    windows = controls
    propagate(state, thrust, CONTROL_S, SUBSTEPS, fm, sc)  # warm-up
    best = np.inf
    t_all, c_all = time.perf_counter(), time.process_time()
    for _ in range(5):
        s = state  # each pass flies the same span (random 20 N thrust for longer could reenter)
        for _ in range(windows):
            t0 = time.perf_counter()
            s = propagate(s, thrust, CONTROL_S, SUBSTEPS, fm, sc)
            best = min(best, time.perf_counter() - t0)
    n_steps = 5 * windows
    wall = (time.perf_counter() - t_all) / n_steps
    cpu = (time.process_time() - c_all) / n_steps
    return best, wall, cpu


def _scipy_rhs(thrust: np.ndarray, fm: ForceModel, sc: Spacecraft):
    th = thrust[None, :]

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        return state_derivative(y[None, :], th, fm, sc)[0]

    return rhs


def _scipy_run(
    state: np.ndarray, thrust: np.ndarray, span: float, rtol: float, fm: ForceModel, sc: Spacecraft
) -> tuple[np.ndarray, int]:
    sol = solve_ivp(
        _scipy_rhs(thrust, fm, sc), (0.0, span), state, method="DOP853", rtol=rtol, atol=1e-9
    )
    return sol.y[:, -1], int(sol.nfev)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run")
    args = parser.parse_args()
    rng = np.random.default_rng(20261212)
    fm = ForceModel()
    sc = Spacecraft()
    controls = 20 if args.quick else 60  # 60 control steps = 30 min of flight = 180 substeps
    span = controls * CONTROL_S
    substeps_per_member = controls * SUBSTEPS

    # --- accuracy match: RK4 error vs DOP853 tolerances, on a few states -------------------------
    probe_state, probe_thrust = _states(4, rng)
    rk4_err, tol_err = [], {}
    tols = [1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11]
    for k in range(len(probe_state)):
        truth, _ = _scipy_run(probe_state[k], probe_thrust[k], span, 1e-13, fm, sc)
        ours = propagate(probe_state[k : k + 1], probe_thrust[k], span, substeps_per_member, fm, sc)
        rk4_err.append(np.linalg.norm(ours[0, :3] - truth[:3]))
        for tol in tols:
            y, _ = _scipy_run(probe_state[k], probe_thrust[k], span, tol, fm, sc)
            tol_err.setdefault(tol, []).append(np.linalg.norm(y[:3] - truth[:3]))
    rk4_max = float(np.max(rk4_err))
    matched = next((t for t in tols if max(tol_err[t]) <= rk4_max), tols[-1])
    print(f"span {span:.0f} s per member ({substeps_per_member} RK4 substeps of {SUBSTEP_S:.0f} s)")
    print(f"RK4 position error vs DOP853 rtol 1e-13: max {rk4_max * 100:.2f} cm over 4 states")
    for tol in tols:
        mark = "  <- matched" if tol == matched else ""
        print(f"  DOP853 rtol {tol:.0e}: max error {max(tol_err[tol]) * 100:10.3f} cm{mark}")

    # --- scipy one by one ----------------------------------------------------------------------
    n_scipy = 8 if args.quick else 32
    sp_state, sp_thrust = _states(n_scipy, rng)
    nfev = 0
    best_member = np.inf
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n_scipy):
        t1 = time.perf_counter()
        _, nf = _scipy_run(sp_state[k], sp_thrust[k], span, matched, fm, sc)
        best_member = min(best_member, time.perf_counter() - t1)
        nfev += nf
    scipy_s, scipy_cpu = time.perf_counter() - t0, time.process_time() - c0
    scipy_best = substeps_per_member / best_member
    scipy_sustained = n_scipy * substeps_per_member / scipy_s
    scipy_cpu_rate = n_scipy * substeps_per_member / scipy_cpu
    print(
        f"scipy solve_ivp DOP853 rtol {matched:.0e}, one state at a time "
        f"({nfev / n_scipy:.0f} RHS calls per member; RHS = our kernel on one state):\n"
        f"  {scipy_best:,.0f} equivalent substeps/s (best member), {scipy_sustained:,.0f} "
        f"sustained wall, {scipy_cpu_rate:,.0f} per CPU second"
    )
    print("ratios: best window vs best scipy member, sustained vs sustained, CPU vs CPU")
    print(
        f"{'N':>6} {'substeps/s':>12} {'us/substep':>11} {'x scipy':>8}"
        f" {'sustained/s':>12} {'x scipy':>8} {'CPU/s':>12} {'x scipy':>8}"
    )
    rates = {}
    for n in (1, 64, 1024):
        state, thrust = _states(n, rng)
        best, wall, cpu = (x / SUBSTEPS for x in _time_ours(state, thrust, controls, fm, sc))
        rate, sustained, rate_cpu = n / best, n / wall, n / cpu
        rates[n] = (rate, sustained, rate_cpu)
        print(
            f"{n:>6} {rate:>12,.0f} {best * 1e6:>11.1f} {rate / scipy_best:>8.1f}"
            f" {sustained:>12,.0f} {sustained / scipy_sustained:>8.1f}"
            f" {rate_cpu:>12,.0f} {rate_cpu / scipy_cpu_rate:>8.1f}"
        )
    goal = 2e6
    best_1024, sustained_1024, cpu_1024 = rates[1024]
    verdict = "meets" if best_1024 >= goal else "MISSES"
    print(
        f"N = 1024: {best_1024 / 1e6:.2f} M substeps/s (best window; sustained "
        f"{sustained_1024 / 1e6:.2f} M wall, {cpu_1024 / 1e6:.2f} M per CPU second): {verdict} "
        f"the 2 M/s goal; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
