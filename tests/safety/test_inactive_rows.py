"""Inactive barrier rows are inert in the QP: zero gradient as well as an open bound.

The recorded instance is one decision of the shipped SAC on the new-threat set (five objects,
propagated crossing prediction) at which the filter used to fall back to a full-thrust box
vertex: a crossing row computed and then dropped kept gradient entries of 1e11 in OSQP's
matrix, OSQP hit its iteration limit warm and cold, and the fallback command (+-1 on every
axis) raised a by 2 km in one decision. The fixed filter must solve it, and its command must
equal the same QP solved by Clarabel (through cvxpy), an independent interior-point solver.
"""

from pathlib import Path

import numpy as np
import pytest

from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig
from tests.safety.qp_reference import INF, solve_with_clarabel

cp = pytest.importorskip("cvxpy")

CASE = Path(__file__).resolve().parents[1] / "data" / "safety" / "fallback_new_threat.npz"


def _case():
    z = np.load(CASE)
    obstacles = Obstacles(
        z["rel_position"], z["rel_velocity"], z["radius"], covariance=z["covariance"],
        kind=z["kind"],
    )  # fmt: skip
    return z, obstacles


def test_recorded_new_threat_decision_is_solved_not_a_fallback() -> None:
    z, obstacles = _case()
    flt = CBFSafetyFilter(SafetyConfig(dt_s=float(z["dt"]), crossing_prediction="propagated"))
    a, rec = flt.filter(z["u"], z["r"], z["v"], float(z["mass"]), obstacles, dt=float(z["dt"]))
    assert not rec.fallback and rec.status in ("solved", "solved_cold", "relaxed")
    np.testing.assert_array_equal(np.abs(z["old_command"]), 1.0)  # what the bug produced
    qp = flt.qp_data()
    np.testing.assert_allclose(a, solve_with_clarabel(qp)[:3], atol=1e-5)
    assert np.max(np.abs(a)) < 0.5


def test_rows_with_an_open_bound_have_zero_coefficients() -> None:
    z, obstacles = _case()
    flt = CBFSafetyFilter(SafetyConfig(dt_s=30.0, crossing_prediction="propagated"))
    flt.filter(z["u"], z["r"], z["v"], float(z["mass"]), obstacles, dt=30.0)
    qp = flt.qp_data()
    a_mat = qp.A.toarray() if hasattr(qp.A, "toarray") else np.asarray(qp.A)
    open_rows = (qp.l <= -INF) & (qp.u >= INF)
    assert open_rows.any()
    assert np.all(a_mat[open_rows, :3] == 0.0)  # the command's columns (slacks may stay)
