"""Decision time per step of each classic baseline, in the closed loop of the typical mission.

    python benchmarks/bench_baselines.py [--scenario typical] [--index 0] [--repeats 1]

Each baseline ("lqr", "traditional", "classic", "mpc") flies the mission through
`hybridorbit.closedloop.loop.run_episode` with perfect navigation and no safety filter, so the time
per
`act()` is the policy's own. Printed: p50 / p99 / max decision time, the ratio of each p50 to
the LQR p50 measured in the same run (the reference), the one-off planning costs (Lambert
transfer plan, avoidance plan), the MPC's solve time alone and its J2-scale fit's update
(against the solve), and the mission outcome (Delta-v,
ratio to the impulsive bound, success) so that speed is never read without quality.
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np

from hybridorbit.closedloop.loop import LoopConfig, run_episode
from hybridorbit.estimation.navigator import PerfectNavigator
from hybridorbit.estimation.sensors import DebrisTracker, GnssSensor, SensorConfig
from hybridorbit.mission.orbit_average import orbital_period_s
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.policies.classic.j2_ripple import J2RippleCorrector
from hybridorbit.policies.classic.lqr import LQRStationKeeper
from hybridorbit.policies.classic.mpc import MPCPolicy
from hybridorbit.policies.classic.pulse import OptimisedClassicPolicy, TraditionalPulsePolicy
from hybridorbit.policies.classic.transfer_planner import plan_transfer

METHODS = {
    "lqr": LQRStationKeeper,
    "traditional": TraditionalPulsePolicy,
    "classic": OptimisedClassicPolicy,
    "mpc": MPCPolicy,
}


class _PassThrough:
    def filter(self, u, r, v, mass, obstacles=None, **kw):  # type: ignore[no-untyped-def]
        return np.asarray(u), None


def _episode(policy, mission):  # type: ignore[no-untyped-def]
    sc = SensorConfig.perfect()
    cfg = LoopConfig(initial_position_sigma_m=0.0, initial_velocity_sigma_m_s=0.0)
    return run_episode(
        mission, policy, PerfectNavigator(), _PassThrough(), GnssSensor(sc), DebrisTracker(sc),
        np.random.default_rng(0), cfg,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="typical")
    p.add_argument("--index", type=int, default=0)
    p.add_argument("--repeats", type=int, default=1, help="episodes per method")
    args = p.parse_args(argv)
    mission = get_scenario_set(args.scenario)[args.index]
    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}"
    )
    print(f"mission: {args.scenario}[{args.index}], dt 30 s, perfect navigation, no filter\n")

    rows = {}
    for name, cls in METHODS.items():
        times: list[float] = []
        for _ in range(args.repeats):
            pol = cls()
            res = _episode(pol, mission)
            times.extend(res.series["time_policy_s"].tolist())
        t = np.asarray(times) * 1e3
        rows[name] = (t, res.metrics, pol)
    ref = float(np.percentile(rows["lqr"][0], 50))
    print(f"{'method':12s} {'steps':>6s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} "
          f"{'p50/lqr':>8s} {'dv m/s':>8s} {'dv/bound':>8s} {'success':>8s}")  # fmt: skip
    for name, (t, m, _) in rows.items():
        p50, p99 = np.percentile(t, [50, 99])
        print(
            f"{name:12s} {t.size:6d} {p50:8.2f} {p99:8.2f} {t.max():8.1f} {p50 / ref:8.2f} "
            f"{m['dv_total_m_s']:8.2f} {m['dv_ratio_to_bound']:8.4f} {m['success']!s:>8s}"
        )
    mpc = rows["mpc"][2]
    st = np.asarray(mpc.solve_times_s) * 1e3
    print(f"\nMPC solve alone (Clarabel, {mpc.config.horizon} steps x {mpc.config.step_s:.0f} s): "
          f"p50 {np.percentile(st, 50):.1f} ms, p99 {np.percentile(st, 99):.1f} ms")  # fmt: skip

    # The MPC's J2-scale fit, per decision, against one MPC solve of the same run.
    fit = J2RippleCorrector()
    s0 = mission.initial_state
    period_s = float(orbital_period_s(np.array([np.linalg.norm(s0[:3])]))[0])
    for k in range(round(period_s / 30.0)):  # a full window
        fit.update(30.0 * k, s0[:3], s0[3:6])
    reps = 500
    t0 = time.perf_counter()
    for k in range(reps):
        fit.update(period_s + 30.0 * k, s0[:3], s0[3:6])
    fit_ms = (time.perf_counter() - t0) / reps * 1e3
    print(f"MPC J2-scale fit update (one orbit of samples): {fit_ms:.2f} ms, "
          f"{fit_ms / np.percentile(st, 50):.3f} x the solve's p50")  # fmt: skip

    # One-off planning costs.
    task = next((t for t in mission.tasks if hasattr(t, "a_target_m")), None)
    if task is not None:
        reps = 3
        t0 = time.perf_counter()
        for _ in range(reps):
            plan = plan_transfer(s0, 0.0, task.a_target_m, task.inc_target_rad, 0.0, 6000.0)
        dt = (time.perf_counter() - t0) / reps
        print(f"Lambert transfer plan (grid 48x9x9 + Nelder-Mead): {dt * 1e3:.0f} ms, "
              f"{plan.dv_total:.2f} m/s impulsive")  # fmt: skip
    trad = rows["traditional"][2]
    if trad.avoider.plans:
        pl = trad.avoider.plans[0]
        lead = pl.t_ca_s - pl.t_burn_s
        print(
            f"avoidance plan: dv {np.linalg.norm(pl.dv_rtn):.3f} m/s, lead {lead:.0f} s, "
            f"planned miss {pl.planned_miss_m:.0f} m"
        )
    if not math.isfinite(ref):
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
