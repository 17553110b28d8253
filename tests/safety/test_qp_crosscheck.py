"""The OSQP command equals the same QP solved by cvxpy (Clarabel) and by qpsolvers.

Random instances: a spacecraft on a random circular LEO orbit, up to five objects (slow
proximity objects within a few hundred metres, fast crossings with planned misses under the
requirement), covariances, a norm limit and the corridor on some filters. For each instance the
filter's assembled QP (``qp_data``) is solved independently; the commands must agree to 1e-5,
and the command must satisfy every hard constraint (box, norm) recomputed here from physics.
"""

import numpy as np
import pytest

from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig, rtn_basis
from tests.safety.qp_reference import INF, solve_with_clarabel

cp = pytest.importorskip("cvxpy")
qpsolvers = pytest.importorskip("qpsolvers")

MU = 3.986004418e14
R_E = 6378137.0

FILTERS = (
    SafetyConfig(dt_s=10.0),
    SafetyConfig(dt_s=30.0, norm_limit_n=25.0),
    SafetyConfig(dt_s=60.0, corridor_alt_min_m=480e3, corridor_alt_max_m=530e3),
)


def _instance(rng):
    alt = rng.uniform(490e3, 520e3)
    r = rng.normal(size=3)
    r *= (R_E + alt) / np.linalg.norm(r)
    t = np.cross(r, rng.normal(size=3))
    v = t / np.linalg.norm(t) * np.sqrt(MU / np.linalg.norm(r)) + rng.normal(size=3) * 2.0
    k = int(rng.integers(0, 6))
    pos, vel = np.zeros((k, 3)), np.zeros((k, 3))
    for i in range(k):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        if rng.random() < 0.5:  # proximity: a few hundred metres, metres per second
            pos[i] = d * rng.uniform(260.0, 900.0)
            vel[i] = -d * rng.uniform(0.0, 1.5) + rng.normal(size=3) * 0.3
        else:  # crossing: km/s, miss under the 1 km requirement, 100-5000 s to go
            nu = rng.normal(size=3)
            nu *= rng.uniform(50.0, 2000.0) / np.linalg.norm(nu)
            m = np.cross(nu, rng.normal(size=3))
            m *= rng.uniform(0.0, 1000.0) / np.linalg.norm(m)
            pos[i] = m - nu * rng.uniform(100.0, 5000.0)
            vel[i] = nu
    cov = None
    if k and rng.random() < 0.5:
        q = rng.normal(size=(k, 3, 3)) * rng.uniform(1.0, 30.0)
        cov = q @ np.transpose(q, (0, 2, 1))
    obs = Obstacles(pos, vel, rng.uniform(0.0, 10.0, k), covariance=cov)
    u = rng.uniform(-1.3, 1.3, 3)
    mass = rng.uniform(300.0, 600.0)
    return u, r, v, mass, obs


def _qpsolvers(qp):
    lo, hi = qp.l > -INF, qp.u < INF
    g = np.vstack((-qp.A[lo], qp.A[hi]))
    h = np.concatenate((-qp.l[lo], qp.u[hi]))
    x = qpsolvers.solve_qp(
        qp.P, qp.q, g, h, solver="clarabel", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11
    )
    assert x is not None
    return np.asarray(x)


def _run(n, seed):
    rng = np.random.default_rng(seed)
    filters = [CBFSafetyFilter(c) for c in FILTERS]
    solved = feasible = 0
    for i in range(n):
        flt = filters[i % len(filters)]
        u, r, v, mass, obs = _instance(rng)
        a, rec = flt.filter(u, r, v, mass, obs)
        qp = flt.qp_data()
        x_ref = solve_with_clarabel(qp)
        x_qps = _qpsolvers(qp)
        # "feasible instance": the reference needs no slack
        if np.max(x_ref[3:]) > 1e-7:
            continue
        feasible += 1
        solved += rec.status != "nominal_safe"
        np.testing.assert_allclose(a, x_ref[:3], atol=1e-5, err_msg=f"instance {i} cvxpy")
        np.testing.assert_allclose(a, x_qps[:3], atol=1e-5, err_msg=f"instance {i} qpsolvers")
        assert not rec.relaxed and not rec.fallback
        # hard constraints from physics: per-axis box in RTN, norm limit in newtons, and
        # every barrier row of the QP (with zero slack) at 1e-6
        c = rtn_basis(r, v)
        f_eci = flt.config.f_max_n * c.T @ a
        assert np.all(np.abs(c @ f_eci) <= flt.config.f_max_n * (1 + 1e-9))
        if flt.config.norm_limit_n is not None:
            assert np.linalg.norm(f_eci) <= flt.config.norm_limit_n + 1e-6
        x = np.concatenate((a, np.zeros(qp.q.size - 3)))
        ax = qp.A @ x
        assert np.all(ax >= qp.l - 1e-6) and np.all(ax <= qp.u + 1e-6)
        # nominal already safe -> returned unchanged (bit for bit)
        if rec.status == "nominal_safe":
            np.testing.assert_array_equal(a, np.clip(u, -1, 1))
    return feasible, solved


def test_random_instances_match_cvxpy_and_qpsolvers_fast():
    feasible, solved = _run(240, seed=2024)
    assert feasible >= 200 and solved >= 50


@pytest.mark.slow
def test_random_instances_match_cvxpy_and_qpsolvers_1000():
    feasible, solved = _run(1150, seed=7)
    assert feasible >= 1000 and solved >= 250
