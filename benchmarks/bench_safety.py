"""Per-call time of the CBF-QP safety filter against the same QP through cvxpy and qpsolvers.

    PYTHONPATH=. python benchmarks/bench_safety.py [--calls 2000] [--ref-calls 300] [--seed 0]

Scenarios: 0, 1 and 5 objects with a nominal command that violates a barrier (so the QP is
solved on every call; with 0 objects the nominal lies outside the box), and 5 objects with a
safe nominal (the fast path). Each call sees a slightly different state, as in a closed loop.
Our time is the whole ``filter`` call (validation, barrier assembly, OSQP update + warm solve,
checks, record). The references solve the identical QP (``CBFSafetyFilter.qp_data``) and are
timed on the solve only: cvxpy with a parametrised (DPP) problem built once, solved by
Clarabel; qpsolvers with Clarabel and with OSQP (qpsolvers sets OSQP up anew on every call).
Times are wall clock and CPU (thread) time; ratios use CPU time, which a loaded machine
disturbs least.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np

from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig

R0 = np.array([6878.0e3, 0.0, 0.0])
V0 = np.array([0.0, 7612.6, 0.0])
MASS = 500.0
INF = 1e29


def _obstacles(k: int, rng: np.random.Generator, jitter: float) -> Obstacles:
    """k objects: proximity ones ahead along +T closing at 1 m/s, crossings with 800 m miss."""
    pos, vel = [], []
    for i in range(k):
        if i % 5 < 3:
            ang = 0.4 * (i - 1)
            d = np.array([np.sin(ang), np.cos(ang), 0.1 * i])
            d /= np.linalg.norm(d)
            pos.append(d * (450.0 + 60.0 * i + jitter * rng.normal()))
            vel.append(-d * 1.0 + 0.05 * rng.normal(size=3))
        else:
            nu = np.array([0.0, 900.0 + 100 * i, 300.0])
            m = np.cross(nu, [1.0, 0.0, 0.0])
            m *= 800.0 / np.linalg.norm(m)
            pos.append(m - nu * (2500.0 + 10.0 * i) + jitter * rng.normal(size=3))
            vel.append(nu)
    return Obstacles(np.reshape(pos, (k, 3)), np.reshape(vel, (k, 3)), np.full(k, 5.0))


def _cases(k: int, calls: int, safe: bool, rng: np.random.Generator):
    out = []
    for _ in range(calls):
        u = np.array([0.0, -1.0, 0.0]) if safe else np.array([0.3, 1.0, 0.2])
        u = np.clip(u + 0.02 * rng.normal(size=3), -1, 1)
        if k == 0:
            u = 3.0 * u  # outside the box: the box alone binds
        r = R0 + rng.normal(size=3)
        v = V0 + 0.01 * rng.normal(size=3)
        out.append((u, r, v, _obstacles(k, rng, 5.0)))
    return out


def _pct(ts: list[float]) -> tuple[float, float]:
    a = np.asarray(ts) * 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def _bench_ours(flt: CBFSafetyFilter, cases):
    wall, cpu, qps, statuses, cmds = [], [], [], [], []
    for u, r, v, obs in cases:
        t, c = time.perf_counter(), time.thread_time()
        a, rec = flt.filter(u, r, v, MASS, obs)
        cpu.append(time.thread_time() - c)
        wall.append(time.perf_counter() - t)
        statuses.append(rec.status)
        qps.append(flt.qp_data())
        cmds.append(a)
    return wall, cpu, qps, statuses, np.array(cmds)


def _bench_cvxpy(qps):
    import cvxpy as cp

    q0 = qps[0]
    n, m = q0.q.size, q0.l.size
    x = cp.Variable(n)
    a_par = cp.Parameter((m, n))
    l_par = cp.Parameter(m)
    u_par = cp.Parameter(m)
    q_par = cp.Parameter(n)
    # bounds at +-inf become +-1e6 (inert for |a| <= 1 and O(1) slacks); keeps the DPP form
    prob = cp.Problem(
        cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(q0.P)) + q_par @ x),
        [a_par @ x >= l_par, a_par @ x <= u_par],
    )
    ts, sols = [], []
    for qp in qps:
        a_par.value, q_par.value = qp.A, qp.q
        l_par.value = np.maximum(qp.l, -1e6)
        u_par.value = np.minimum(qp.u, 1e6)
        t = time.thread_time()
        prob.solve(solver=cp.CLARABEL)
        ts.append(time.thread_time() - t)
        sols.append(np.asarray(x.value)[:3])
    return ts, np.array(sols)


def _bench_qpsolvers(qps, solver: str):
    import qpsolvers
    import scipy.sparse as sp

    ts = []
    for qp in qps:
        lo, hi = qp.l > -INF, qp.u < INF
        g = sp.csc_matrix(np.vstack((-qp.A[lo], qp.A[hi])))
        h = np.concatenate((-qp.l[lo], qp.u[hi]))
        p = sp.csc_matrix(qp.P)
        t = time.thread_time()
        qpsolvers.solve_qp(p, qp.q, g, h, solver=solver)
        ts.append(time.thread_time() - t)
    return ts


def _bench_osqp_direct(qps):
    """Our QP step alone, on the stored QPs: OSQP built once, update + warm solve per call."""
    import osqp
    import scipy.sparse as sp

    q0 = qps[0]
    s = osqp.OSQP()
    s.setup(
        sp.csc_matrix(q0.P),
        q0.q,
        sp.csc_matrix(q0.A),
        q0.l,
        q0.u,
        verbose=False,
        eps_abs=1e-5,
        eps_rel=1e-5,
        polishing=True,
        warm_starting=True,
    )
    ts = []
    for qp in qps:
        ax = sp.csc_matrix(qp.A)
        t = time.thread_time()
        s.update(q=qp.q, l=qp.l, Ax=ax.data)
        s.solve(raise_error=False)
        ts.append(time.thread_time() - t)
    return ts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="safety filter per-call benchmark")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--ref-calls", type=int, default=300, help="calls timed for the references")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    rng = np.random.default_rng(args.seed)
    rows = []
    for k, safe in ((0, False), (1, False), (5, False), (5, True)):
        flt = CBFSafetyFilter(SafetyConfig(dt_s=30.0))
        cases = _cases(k, args.calls, safe, rng)
        _bench_ours(flt, cases[:200])  # warm-up: first calls pay numpy/osqp first-use costs
        wall, cpu, qps, statuses, cmds = _bench_ours(flt, cases)
        solved = sum(s != "nominal_safe" for s in statuses) / len(statuses)
        row = {"k": k, "safe": safe, "solved": solved, "wall": _pct(wall), "cpu": _pct(cpu)}
        if solved > 0.0:
            sub = qps[: args.ref_calls]
            tc, sc = _bench_cvxpy(sub)
            row["cvxpy"] = _pct(tc)
            row["osqp_direct"] = _pct(_bench_osqp_direct(sub))
            row["qps_clarabel"] = _pct(_bench_qpsolvers(sub, "clarabel"))
            row["qps_osqp"] = _pct(_bench_qpsolvers(sub, "osqp"))
            row["diff"] = float(np.max(np.abs(cmds[: len(sub)] - sc)))  # same QP, same answer
        rows.append(row)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"per-call time [us]; load average {load:.1f} on {os.cpu_count()} cores")
    print("ours: whole filter call, wall and CPU p50/p99; references: CPU p50/p99 of the solve")
    print(
        f"{'objects':>7} {'nominal':>7} {'QP':>4} {'ours wall':>15} {'ours CPU':>15} "
        f"{'cvxpy':>14} {'qps-clarabel':>14} {'qps-osqp':>14} {'cvxpy/ours':>10} "
        f"{'qps-cl/ours':>11} {'ours QP only':>13} {'cvxpy/QP':>8}"
    )
    for row in rows:
        w, c = row["wall"], row["cpu"]
        line = (
            f"{row['k']:>7} {'safe' if row['safe'] else 'unsafe':>7} {row['solved']:>4.0%} "
            f"{w[0]:>6.0f} /{w[1]:>7.0f} {c[0]:>6.0f} /{c[1]:>7.0f}"
        )
        if "cvxpy" in row:
            x, q, o = row["cvxpy"], row["qps_clarabel"], row["qps_osqp"]
            line += (
                f" {x[0]:>6.0f} /{x[1]:>6.0f} {q[0]:>6.0f} /{q[1]:>6.0f} {o[0]:>6.0f} /{o[1]:>6.0f}"
                f" {x[0] / c[0]:>9.1f}x {q[0] / c[0]:>10.1f}x"
                f" {row['osqp_direct'][0]:>5.0f} /{row['osqp_direct'][1]:>5.0f}"
                f" {x[0] / row['osqp_direct'][0]:>7.0f}x  max|a-a_cvxpy| {row['diff']:.0e}"
            )
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
