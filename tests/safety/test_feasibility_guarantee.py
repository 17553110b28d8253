"""The filter relaxes only when no command in the thrust box keeps every barrier.

Three checks from outside the QP solve:

* property: over random states, objects, deviation weights in [0.1, 100] per axis and
  nominals, whenever some command of a 21^3 grid over the box satisfies every barrier row in
  force (the rows evaluated directly on the grid), or cvxpy with hard constraints finds one,
  the filter's command satisfies every row and its status is neither 'relaxed' nor 'fallback';
* idempotence: the filter's command, filtered again on the same state, is 'nominal_safe'
  unless it was 'relaxed';
* a hostile controller (full thrust straight at an object on every step) flown through the
  J2 + drag simulator: the truth distance never enters the keep-out sphere unless the record
  says 'relaxed' and no command of the box could have kept the barriers.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig
from hybridorbit.safety.barriers import rtn_basis
from tests.safety.common import R_REF, V_REF, property_settings

MASS = 500.0
RELAX_TOL = SafetyConfig().relax_tol
GRID = np.stack(np.meshgrid(*[np.linspace(-1.0, 1.0, 21)] * 3, indexing="ij"), -1).reshape(-1, 3)

HYP = property_settings(120)


def _rows_in_force(flt: CBFSafetyFilter) -> tuple[np.ndarray, np.ndarray]:
    """The barrier rows g . a >= b of the filter's last call (the command part of A, the
    lower bounds), those in force only."""
    qp = flt.qp_data()
    nb = (qp.A.shape[1]) - 3
    g, b = qp.A[3 : 3 + nb, :3], qp.l[3 : 3 + nb]
    on = b > -1e29
    return g[on], b[on]


def _swept_distance(a: np.ndarray, rho: np.ndarray, nu: np.ndarray, dt: float) -> np.ndarray:
    """Smallest |rho(t)| [m] over the hold, sampled every 0.1 s, for each command a (M, 3):
    rho(t) = rho + nu t - F t^2 / (2 m), the thrust in ECI (RTN = ECI axes at R_REF, V_REF)."""
    t = np.linspace(0.0, dt, int(dt / 0.1) + 1)
    acc = -(20.0 / MASS) * a  # (M, 3): the object relative to a thrusting spacecraft
    p = rho[None, None, :] + nu[None, None, :] * t[None, :, None]
    p = p + 0.5 * acc[:, None, :] * (t * t)[None, :, None]
    return np.min(np.linalg.norm(p, axis=-1), axis=1)


def _some_command_keeps_all(
    g: np.ndarray, b: np.ndarray, obstacles: Obstacles, dt: float = 30.0
) -> bool:
    """Independent feasibility: a command of the grid (or cvxpy's with hard constraints) that
    satisfies every row in force and keeps every keep-out sphere (200 m + radius) clear over
    the whole hold, by sampling the relative motion."""
    cands = GRID[np.all(GRID @ g.T >= b, axis=1)] if g.shape[0] else GRID
    if g.shape[0]:
        a = cp.Variable(3)
        prob = cp.Problem(cp.Minimize(0), [g @ a >= b + 1e-6, a <= 1, a >= -1])
        prob.solve(solver=cp.CLARABEL)
        if prob.status == cp.OPTIMAL:
            cands = np.vstack((cands, np.clip(a.value, -1, 1)[None]))
    ok = np.ones(cands.shape[0], dtype=bool)
    for rho, nu, rad in zip(
        obstacles.rel_position, obstacles.rel_velocity, obstacles.radius, strict=True
    ):
        if not ok.any():
            break
        ok[ok] = _swept_distance(cands[ok], rho, nu, dt) >= 200.0 + rad
    return bool(ok.any())


def _object(kind: int, dist: float, speed: float, az: float, el: float, miss: float):
    """(rho (3,), nu (3,)): a proximity object at ``dist`` closing at ``speed`` along a line of
    sight (az, el), or a crossing one (speed x 100) with a planned miss ``miss`` ahead."""
    e = np.array([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
    if kind == 0:
        return e * dist, -e * speed
    nu = -e * 100.0 * speed
    side = np.cross(e, [0.0, 0.0, 1.0] if abs(e[2]) < 0.9 else [1.0, 0.0, 0.0])
    side *= miss / np.linalg.norm(side)
    return side + e * 10.0 * dist, nu


def _filtered(objs, w, u_nom):  # type: ignore[no-untyped-def]
    """(filter, obstacles, command, record) of one call on drawn objects, weights, nominal."""
    pos, vel = zip(*(_object(*o) for o in objs), strict=True)
    obstacles = Obstacles(np.array(pos), np.array(vel), np.full(len(objs), 5.0))
    flt = CBFSafetyFilter(SafetyConfig(dt_s=30.0, deviation_weights_rtn=w))
    a, rec = flt.filter(np.array(u_nom), R_REF, V_REF, MASS, obstacles)
    return flt, obstacles, a, rec


objects = st.tuples(
    st.integers(0, 1),
    st.floats(150.0, 900.0),
    st.floats(0.0, 6.0),
    st.floats(-np.pi, np.pi),
    st.floats(-1.2, 1.2),
    st.floats(0.0, 1500.0),
)
weights = st.tuples(*[st.floats(0.1, 100.0)] * 3)
nominals = st.tuples(*[st.floats(-1.5, 1.5)] * 3)


@HYP
@given(st.lists(objects, min_size=1, max_size=4), weights, nominals)
def test_filter_relaxes_only_when_no_command_keeps_every_barrier(objs, w, u_nom) -> None:
    flt, obstacles, a, rec = _filtered(objs, w, u_nom)
    pos, vel = obstacles.rel_position, obstacles.rel_velocity
    g, b = _rows_in_force(flt)
    if not _some_command_keeps_all(g, b, obstacles):
        return
    assert rec.status not in ("relaxed", "fallback"), (rec.status, w, u_nom)
    assert np.all(g @ a >= b - RELAX_TOL)
    assert np.all(np.abs(a) <= 1.0)
    for rho, nu, rad in zip(pos, vel, obstacles.radius, strict=True):
        assert _swept_distance(a[None], rho, nu, 30.0)[0] >= 200.0 + rad - 1e-6


def test_the_reported_case_keeps_the_barrier_whatever_the_weights() -> None:
    """450 m ahead closing at 2 m/s, full along-track thrust towards it: T = -0.2 keeps the
    barrier, so no weighting may give it up."""
    obstacles = Obstacles([[0.0, 450.0, 0.0]], [[0.0, -2.0, 0.0]], [5.0])
    for w in [(1, 10, 1), (1, 1, 1), (3, 30, 3), (10, 10, 10), (0.1, 100, 0.1), (100, 0.1, 100)]:
        flt = CBFSafetyFilter(SafetyConfig(dt_s=30.0, deviation_weights_rtn=w))
        _, safe = flt.filter(np.array([0.0, -0.2, 0.0]), R_REF, V_REF, MASS, obstacles)
        assert safe.status == "nominal_safe"
        a, rec = flt.filter(np.array([0.0, 1.0, 0.0]), R_REF, V_REF, MASS, obstacles)
        assert rec.status == "solved", w
        g, b = _rows_in_force(flt)
        assert np.all(g @ a >= b - RELAX_TOL)


@HYP
@given(st.lists(objects, min_size=1, max_size=4), weights, nominals)
def test_filtering_the_filtered_command_changes_nothing(objs, w, u_nom) -> None:
    flt, obstacles, a, rec = _filtered(objs, w, u_nom)
    a2, rec2 = flt.filter(a, R_REF, V_REF, MASS, obstacles)
    if rec.status != "relaxed":
        assert rec2.status == "nominal_safe", (rec.status, rec2.status)
        np.testing.assert_array_equal(a2, a)


# --- a hostile controller through the simulator ----------------------------------------------

FORCES = ForceModel()
CRAFT = Spacecraft()
SUBSTEPS = 10  # truth distance sampled every 3 s of each 30 s hold


def _fly_at_object(w: tuple[float, float, float], rho0, nu0, steps: int = 40):
    """Spacecraft and object on the J2 + drag truth dynamics; every step the nominal is full
    thrust straight at the object. Returns (minimum truth distance [m], steps reported
    'relaxed' although a command of the box kept every barrier, whether some step was
    'relaxed' with no such command before the sphere was first entered)."""
    flt = CBFSafetyFilter(SafetyConfig(dt_s=30.0, deviation_weights_rtn=w))
    sc = np.concatenate((R_REF, V_REF, [MASS]))
    obj = np.concatenate((R_REF + rho0, V_REF + nu0, [MASS]))
    d_min, needless, unavoidable = np.inf, 0, False
    for _ in range(steps):
        rho, nu = obj[:3] - sc[:3], obj[3:6] - sc[3:6]
        toward = rtn_basis(sc[:3], sc[3:6]) @ rho
        u_nom = toward / np.max(np.abs(toward))
        obstacles = Obstacles(rho[None], nu[None], [5.0])
        a, rec = flt.filter(u_nom, sc[:3], sc[3:6], sc[6], obstacles)
        if rec.status in ("relaxed", "fallback"):
            if _some_command_keeps_all(*_rows_in_force(flt), obstacles):
                needless += 1
            elif d_min >= 205.0:
                unavoidable = True
        thrust = np.stack((a * CRAFT.f_max_n, np.zeros(3)))
        both = np.stack((sc, obj))
        for _ in range(SUBSTEPS):
            both = propagate(both, thrust, 30.0 / SUBSTEPS, 1, FORCES, CRAFT)
            d_min = min(d_min, float(np.linalg.norm(both[1, :3] - both[0, :3])))
        sc, obj = both[0], both[1]
    return d_min, needless, unavoidable


GEOMETRIES = {
    "ahead_closing": (np.array([0.0, 450.0, 0.0]), np.array([0.0, -2.0, 0.0])),
    "radial_closing": (np.array([400.0, 0.0, 0.0]), np.array([-1.5, 0.0, 0.0])),
    "oblique_fast": (np.array([300.0, 300.0, 200.0]), np.array([-3.0, -3.0, -2.0])),
    # out of plane at 400 m/s, 150 m planned miss about 150 s ahead
    "crossing": (np.array([0.0, 150.0, 60000.0]), np.array([0.0, 0.0, -400.0])),
}


@pytest.mark.parametrize("geometry", sorted(GEOMETRIES))
@pytest.mark.parametrize("w", [(1, 10, 1), (1, 1, 1), (3, 30, 3), (10, 10, 10), (0.1, 100, 0.1)])
def test_hostile_controller_never_enters_the_sphere(geometry: str, w) -> None:
    rho0, nu0 = GEOMETRIES[geometry]
    d_min, needless, unavoidable = _fly_at_object(w, rho0, nu0)
    assert needless == 0, f"{geometry} {w}: {needless} steps relaxed with a safe command"
    assert d_min >= 205.0 or unavoidable, f"{geometry} {w}: truth distance {d_min:.1f} m"
