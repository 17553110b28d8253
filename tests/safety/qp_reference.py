"""An independent solve of the filter's assembled QP (``qp_data``): Clarabel through cvxpy."""

import numpy as np

INF = 1e29
"""Bounds at or beyond this magnitude are open (OSQP's infinity is 1e30)."""


def solve_with_clarabel(qp):  # type: ignore[no-untyped-def]
    """The minimiser of 0.5 x'Px + q'x subject to l <= Ax <= u (open bounds dropped)."""
    import cvxpy as cp

    x = cp.Variable(qp.q.size)
    lo, hi = qp.l > -INF, qp.u < INF
    cons = [qp.A[lo] @ x >= qp.l[lo], qp.A[hi] @ x <= qp.u[hi]]
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(qp.P)) + qp.q @ x), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    assert prob.status == cp.OPTIMAL
    return np.asarray(x.value)
