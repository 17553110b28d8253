"""The CBF-QP safety filter (OSQP, built once and updated per call) and its pass-through twin.

The QP, in the normalised RTN command a (F_rtn = f_max a) and one slack s_i >= 0 per barrier:

    minimise   1/2 sum_j w_j (a_j - a_nom_j)^2 + sum_i (rho1 s_i + 1/2 rho2 s_i^2)
    subject to -1 <= a_j <= 1                          (per-axis thrust box, paper eq. 3)
               g_i . a + s_i >= b_i                    (barrier rows, see
               ``hybridorbit.safety.barriers``)
               n_f . a <= L / (R f_max)                (optional polyhedral norm limit)

with a_nom the nominal clipped to the box (keeps the multipliers, hence the slack penalty, O(1)).
The barrier rows are built in ECI newtons (g . F >= b) and mapped to a with the RTN basis
(F_eci = f_max C^T a); each row is scaled to unit norm so that tolerances mean the same
for every row.

Relax only when nothing is feasible: a two-phase solve. A fixed slack penalty is not enough on
its own: the l1 exact-penalty theorem (Nocedal & Wright, Numerical Optimization, thm. 17.3)
gives zero slacks only while rho1 exceeds the largest Lagrange multiplier of the barrier rows,
and that multiplier grows with the deviation weights and with how far the nominal lies from
the safe set (weights (1, 10, 1) and a full-thrust nominal at an object already need more than
the default 10). Rather than a bound on rho1 (it would have to cover every weight and every
nominal, and large penalties wreck ADMM's scaling), the slack QP is kept as the fast path and
checked: when its command breaks a row by more than ``relax_tol``, a phase-1 LP (HiGHS)
maximises the common margin t of all rows over the box; t >= 0 means a command keeps every
barrier, and the QP is solved again with the slacks held at zero (warm from the LP's command,
then moved along the segment to it until every row holds exactly). Only t < 0 leaves the slack
QP's least violation in place, reported 'relaxed'. The extra work is paid only on calls that
would otherwise have relaxed.

Keep-out over the whole period. The barriers are conditions at the control instants; an object
can cross the sphere between two of them (400 m ahead closing at 30 m/s crosses all of it in a
30 s period). So every object that some admissible command could bring inside the sphere
within the period (a cheap certificate: |rho| - |w| dt - (|a_drift| + a_max) dt^2/2 below
d_keep) gets a second row, a sufficient half-space at the time most at risk
(``hybridorbit.safety.barriers.keep_out_rows``), and the command is then checked against the exact
closest
approach of the relative motion under it over [0, dt] (``swept_min_distance``). A breach
re-places the row at the breaching time and re-solves once; a breach that remains means no
command keeps the sphere clear: ``relaxed`` is set, ``keep_out_deficit_m`` says how deep, and
the command is the best push there is (the QP's answer, or a box vertex, edge or face
command that cuts the worst entry by at least 1 cm). Objects are classified by their measured
relative speed (above ``crossing_speed_threshold_mps``: crossing), whatever their label; a
'crossing' label can add the miss-distance barrier to a slow object, a 'proximity' label
cannot take it from a fast one.

``SafetyRecord.status``: one value per call, the first that applies in this order:

    'no_thrust'          a no-thrust window: zero command, barriers not evaluated
    'nonfinite_nominal'  the nominal had NaN/inf: replaced by zero, then filtered (fallback)
    'fallback'           the QP failed its check warm and cold: closed-form command (fallback)
    'relaxed'            some barrier cannot hold (slack used, a row with no authority that is
                         violated, or the sphere entered within the period): best effort
    'solved_cold'        every barrier holds, after the cold re-solve of a failed warm one
    'solved'             every barrier holds, the QP changed the nominal (or found it best)
    'nominal_safe'       the box-clipped nominal satisfies everything: returned unchanged
    'pass_through'       ``PassThroughFilter``: box clipping only, nothing checked

So 'nominal_safe' always comes with active=False, relaxed=False, fallback=False; 'relaxed',
'solved' and 'solved_cold' never with fallback=True; relaxed=True only with 'relaxed',
'fallback' or 'nonfinite_nominal'. The flags stay independent facts
(``hybridorbit.safety.STATUSES``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.optimize import linprog

from . import _scalar as _sc
from .barriers import (
    _rowdot,
    braking_rows,
    crossing_rows,
    fibonacci_directions,
    keep_out_rows,
    polytope_circumradius,
    propagated_closest_approach,
    rtn_basis,
    swept_min_distance,
)
from .config import SafetyConfig
from .obstacles import KIND_CROSSING, Obstacles
from .records import SafetyRecord

__all__ = ["CBFSafetyFilter", "PassThroughFilter", "QPData"]

_LOG = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

_INF = 1.0e30  # OSQP_INFTY: OSQP treats bounds beyond it as infinite
_BOX_NAMES = ("box_R", "box_T", "box_N")
_GROUP_PROX, _GROUP_CROSS, _GROUP_CORR, _GROUP_KEEP = 0, 1, 2, 3
_ROW_SCALE_MIN = 1.0e-12  # a barrier row this small has no control authority
_SCALAR_MAX = 8
_KEEP_TOL_M = 1.0e-9  # predicted entry [m] below which the keep-out sphere counts as clear
_BEST_PUSH_GAIN_M = 0.01  # smallest reduction of the entry [m] worth leaving the QP's answer for
# Candidate commands of the best-effort push when no command keeps a sphere clear: every
# vertex, edge midpoint and face centre of the thrust box (the QP's own answer is added).
_BOX_CANDIDATES = np.array(
    [(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if x or y or z],
    dtype=np.float64,
)


class QPData:
    """The QP of the last call in OSQP form: min 1/2 x'Px + q'x s.t. l <= Ax <= u.

    x = (a (3), s (n_barrier)); dense copies, for cross-checks with other solvers.
    """

    def __init__(self, P: FloatArray, q: FloatArray, A: FloatArray, l: FloatArray, u: FloatArray):
        self.P, self.q, self.A, self.l, self.u = P, q, A, l, u


def _vec3(name: str, value: Any) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} has shape {arr.shape}; expected (3,)")
    return arr


def _check_state(r: FloatArray, v: FloatArray, mass: float) -> float:
    # one reduction: a NaN or inf anywhere makes the sum non-finite
    if not np.isfinite(r @ r + v @ v):
        raise ValueError("r and v must be finite")
    m = float(mass)
    if not (np.isfinite(m) and m > 0.0):
        raise ValueError(f"mass = {mass!r}; must be finite and > 0 kg")
    return m


def _kepler_rk4(r: FloatArray, v: FloatArray, dt: float, mu: float, a_extra: FloatArray):
    """One RK4 step (Butcher tableau, Curtis sec. 1.8) of point-mass gravity plus a constant
    extra acceleration; used for the spacecraft's own drift in the corridor barrier."""

    def acc(x: FloatArray) -> FloatArray:
        return -mu * x / float(x @ x) ** 1.5 + a_extra

    k1r, k1v = v, acc(r)
    k2r, k2v = v + 0.5 * dt * k1v, acc(r + 0.5 * dt * k1r)
    k3r, k3v = v + 0.5 * dt * k2v, acc(r + 0.5 * dt * k2r)
    k4r, k4v = v + dt * k3v, acc(r + dt * k3r)
    r1 = r + dt / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
    v1 = v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return r1, v1


class _BarrierRows(NamedTuple):
    """One call's barrier rows before scaling: g (nb, 3) ECI with g . F >= b (nb,), whether
    each row is in force (nb,), and its group (nb,) (``_GROUP_*``; -1 for an unused row)."""

    g_eci: FloatArray
    b: FloatArray
    act: NDArray[np.bool_]
    group: NDArray[np.int64]

    @staticmethod
    def inert(nb: int) -> _BarrierRows:
        """nb inert rows: g = 0, b = -inf, not in force."""
        return _BarrierRows(
            np.zeros((nb, 3)),
            np.full(nb, -_INF),
            np.zeros(nb, dtype=bool),
            np.full(nb, -1, dtype=np.int64),
        )


def _row_names_by_group(cap: int) -> dict[int, list[str]]:
    """Constraint names of the pattern's rows, by the group of the first block's rows."""
    corr = ["corridor_low", "corridor_high"]
    keep = [f"keep_out[{i}]" for i in range(cap)]
    return {
        grp: [f"{name}[{i}]" for i in range(cap)] + keep + corr
        for grp, name in (
            (_GROUP_PROX, "proximity"),
            (_GROUP_CROSS, "crossing"),
            (_GROUP_CORR, "corridor"),
            (_GROUP_KEEP, "keep_out"),
        )
    }


def _spacecraft_drift(accel_drift: Any) -> FloatArray | None:
    """The caller's spacecraft drift acceleration [m/s^2] (3,), checked; None stays None."""
    if accel_drift is None:
        return None
    a_sc = _vec3("accel_drift", accel_drift)
    if not np.isfinite(a_sc).all():
        raise ValueError("accel_drift must be finite")
    return a_sc


_STATUS_BEFORE_FALLBACK = ("no_thrust", "nonfinite_nominal")
_STATUS_BEFORE_RELAXED = (*_STATUS_BEFORE_FALLBACK, "fallback")


def _safety_record(
    status: str,
    fallback: bool,
    relaxed: bool,
    active: bool,
    dev: float,
    f_max_n: float,
    t0: float,
    iters: int = 0,
    slacks: tuple[float, float, float] = (0.0, 0.0, 0.0),
    names: tuple[str, ...] = (),
    n_prox: int = 0,
    n_cross: int = 0,
    keep_out_deficit: float = 0.0,
) -> SafetyRecord:
    """The record of one call of either filter: ``status`` raised to 'relaxed' or 'fallback' by
    the precedence of the module docstring (the most important fact wins), ``dev`` the
    deviation in normalised units (also given in newtons), ``slacks`` the largest physical
    slack of the (proximity, crossing, corridor) rows, the call's time since ``t0`` [s]."""
    if relaxed and status not in _STATUS_BEFORE_RELAXED:
        status = "relaxed"
    elif fallback and status not in _STATUS_BEFORE_FALLBACK:
        status = "fallback"
    return SafetyRecord(
        active=active,
        deviation=dev,
        deviation_n=dev * f_max_n,
        slack_proximity=slacks[0],
        slack_crossing=slacks[1],
        slack_corridor=slacks[2],
        relaxed=relaxed,
        fallback=fallback,
        status=status,
        iterations=iters,
        solve_time_s=time.perf_counter() - t0,
        active_constraints=names,
        n_proximity=n_prox,
        n_crossing=n_cross,
        keep_out_deficit_m=keep_out_deficit,
    )


class _FilterVerbs:
    """The public verbs of both filters (``hybridorbit.closedloop.loop.SafetyFilterLike``): the
    input
    checks and the map between ECI newtons and the normalised RTN command, once. A filter
    supplies ``_run(a_nom, no_thrust, t0, c, r, v, mass, obstacles, accel_drift, dt)``, the
    call on a checked nominal a_nom (3,) normalised RTN, with c the RTN basis (3, 3) or None
    (not computed yet) and t0 the call's start (``time.perf_counter``)."""

    _run: Callable[..., tuple[FloatArray, SafetyRecord]]
    # The null object has never asked for a valid state (it ignores it): it checks only the
    # shapes that the RTN frame of ``filter_eci`` needs.
    _checks_state = True

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config if config is not None else SafetyConfig()

    def filter(
        self,
        u_nominal_rtn: Any,
        r: Any,
        v: Any,
        mass: float,
        obstacles: Obstacles | None = None,
        *,
        accel_drift: Any = None,
        dt: float | None = None,
        no_thrust: bool = False,
    ) -> tuple[FloatArray, SafetyRecord]:
        """Certify a normalised RTN thrust command.

        :param u_nominal_rtn: controller command a in [-1, 1]^3 (RTN, F = a f_max), (3,).
        :param r: spacecraft ECI position [m], (3,).
        :param v: spacecraft ECI velocity [m/s], (3,).
        :param mass: spacecraft mass [kg].
        :param obstacles: objects relative to the spacecraft, or None.
        :param accel_drift: spacecraft drift acceleration (gravity, J2, drag) [m/s^2], (3,);
            None means point-mass gravity.
        :param dt: hold time of the command [s]; None uses ``config.dt_s``.
        :param no_thrust: a no-thrust window: the command is forced to zero.
        :return: (a_safe (3,) normalised RTN in [-1, 1]^3, record).
        """
        t0 = time.perf_counter()
        if self._checks_state:
            r, v = _vec3("r", r), _vec3("v", v)
            mass = _check_state(r, v, mass)
        a_nom = _vec3("u_nominal_rtn", u_nominal_rtn)
        return self._run(a_nom, no_thrust, t0, None, r, v, mass, obstacles, accel_drift, dt)

    def filter_eci(
        self,
        f_nominal_eci: Any,
        r: Any,
        v: Any,
        mass: float,
        obstacles: Obstacles | None = None,
        *,
        accel_drift: Any = None,
        dt: float | None = None,
        no_thrust: bool = False,
    ) -> tuple[FloatArray, SafetyRecord]:
        """As :meth:`filter`, with the nominal and the result as ECI forces [N], (3,).

        The per-axis limit stays the RTN box of the thrusters, so r and v are still needed.
        """
        t0 = time.perf_counter()
        r_, v_ = _vec3("r", r), _vec3("v", v)
        m = _check_state(r_, v_, mass) if self._checks_state else mass
        f_nom = _vec3("f_nominal_eci", f_nominal_eci)
        c = rtn_basis(r_, v_)
        a_nom = (c @ f_nom) / self.config.f_max_n
        a, rec = self._run(a_nom, no_thrust, t0, c, r_, v_, m, obstacles, accel_drift, dt)
        return self.config.f_max_n * (c.T @ a), rec


class CBFSafetyFilter(_FilterVerbs):
    """Control-barrier-function QP safety filter (OSQP), see the module docstring.

    Barriers (all discrete-time, one linear row each, ``hybridorbit.safety.barriers``):

    * proximity objects: keep-out sphere |rho| >= d_safe_proximity + radius + k sigma,
      through a braking-distance barrier (relative degree 1, feasible under bounded thrust);
    * crossing conjunctions: predicted miss distance at closest approach
      >= d_safe_crossing + radius + k sigma + buffer, while 0 < t_go < horizon;
    * optional altitude corridor (two braking barriers on |r|);
    * keep-out over the period: for every object that could reach the sphere within it, a
      row at the time most at risk and an exact closest-approach check of the command.

    The QP is set up once with a fixed sparsity pattern (``max_obstacles`` rows; unused rows
    get inert bounds) and updated per call with warm start. Each solution is checked against
    the constraints; a failed check is re-solved cold, then replaced by a closed-form
    fallback. The command is always finite and inside the box.
    """

    def __init__(self, config: SafetyConfig | None = None) -> None:
        super().__init__(config)
        cfg = self.config
        self._w = np.asarray(cfg.deviation_weights_rtn, dtype=np.float64)
        if cfg.norm_limit_n is not None:
            dirs = fibonacci_directions(cfg.norm_facets)
            circ = polytope_circumradius(dirs)
            self._norm_dirs: FloatArray = dirs
            self.norm_inner_radius_n: float = cfg.norm_limit_n / circ
            self.norm_conservatism: float = 1.0 - 1.0 / circ
            self._norm_bound = self.norm_inner_radius_n / cfg.f_max_n
        else:
            self._norm_dirs = np.zeros((0, 3))
            self.norm_inner_radius_n = float("inf")
            self.norm_conservatism = 0.0
            self._norm_bound = _INF
        # Thrust acceleration guaranteed in every direction: the box gives f_max along any
        # unit vector e (max of e . a over the box is |e|_1 >= 1), the norm polytope its inradius.
        self._f_guaranteed = min(cfg.f_max_n, self.norm_inner_radius_n)
        # Largest |F| any admissible command gives (box diagonal, or the norm limit): bounds
        # how far thrust can move an object within one period (keep-out certificate).
        self._f_any_max = min(math.sqrt(3.0) * cfg.f_max_n, cfg.norm_limit_n or math.inf)
        # Up to this many objects the rows are built in floats (faster than numpy calls).
        self._scalar_max = _SCALAR_MAX
        self._qpsolver: str | None = (
            cfg.backend.split(":", 1)[1] if cfg.backend.startswith("qpsolvers:") else None
        )
        self._build(cfg.max_obstacles)

    # ------------------------------------------------------------------ QP structure
    def _build(self, cap: int) -> None:
        """Set up the fixed-pattern QP: ``cap`` object barrier rows, ``cap`` keep-out rows (the
        sphere over the whole period, in force only when some command could enter it), two
        corridor rows."""
        cfg = self.config
        nb = 2 * cap + 2
        nf = self._norm_dirs.shape[0]
        n = 3 + nb
        m = 3 + 2 * nb + nf
        self._cap, self._nb, self._nf, self._n, self._m = cap, nb, nf, n, m
        a_csc = self._constraint_pattern()
        p_diag = np.concatenate((self._w, np.full(nb, cfg.slack_penalty_quadratic)))
        self._P = sp.diags(p_diag).tocsc()
        self._q = np.concatenate((np.zeros(3), np.full(nb, cfg.slack_penalty_linear)))
        self._l = np.concatenate(
            (-np.ones(3), np.full(nb, -_INF), np.zeros(nb), np.full(nf, -_INF))
        )
        self._u = np.concatenate(
            (np.ones(3), np.full(nb, _INF), np.full(nb, _INF), np.full(nf, self._norm_bound))
        )
        self._G = np.zeros((nb, 3))
        self._b = np.full(nb, -_INF)
        self._act = np.zeros(nb, dtype=bool)
        self._scale = np.ones(nb)
        self._group = np.full(nb, -1, dtype=np.int64)
        self._uncontrollable = np.zeros(nb)
        self._uncontrollable_any = False
        self._geo: tuple[FloatArray | None, FloatArray | None] = (None, None)
        self._zero_slack = np.zeros(nb)
        self._row_names = _row_names_by_group(cap)
        self._sweep: tuple[Any, ...] | None = None
        self._solver: Any = None
        self._ext: Any = None
        if self._qpsolver is None:
            self._setup_osqp(a_csc)

    def _constraint_pattern(self) -> sp.csc_matrix:
        """A's fixed CSC pattern, rows (box 3, barrier + slack nb, slack >= 0 nb, norm facets):
        sets self._Ax (barrier coefficients are placeholders, filled on every call), its
        indices and the positions ``_g_index`` of the barrier coefficients, column by column."""
        nb, m = self._nb, self._m
        indptr = [0]
        indices: list[int] = []
        data: list[float] = []
        g_slices: list[slice] = []
        for j in range(3):
            indices.append(j)
            data.append(1.0)
            start = len(data)
            indices.extend(range(3, 3 + nb))
            data.extend([1.0] * nb)
            g_slices.append(slice(start, start + nb))
            indices.extend(range(3 + 2 * nb, m))
            data.extend(self._norm_dirs[:, j].tolist())
            indptr.append(len(data))
        for i in range(nb):
            indices.extend((3 + i, 3 + nb + i))
            data.extend((1.0, 1.0))
            indptr.append(len(data))
        self._Ax = np.asarray(data, dtype=np.float64)
        self._g_index = np.concatenate([np.arange(sl.start, sl.stop) for sl in g_slices])
        self._A_indices = np.asarray(indices, dtype=np.int64)
        self._A_indptr = np.asarray(indptr, dtype=np.int64)
        return sp.csc_matrix((self._Ax.copy(), self._A_indices, self._A_indptr), shape=(m, self._n))

    def _setup_osqp(self, a_csc: sp.csc_matrix) -> None:
        """OSQP set up once on the fixed pattern, warm starting on."""
        cfg = self.config
        self._solver = osqp.OSQP()
        self._solver.setup(
            self._P,
            self._q,
            a_csc,
            self._l,
            self._u,
            verbose=False,
            eps_abs=cfg.eps_abs,
            eps_rel=cfg.eps_rel,
            max_iter=cfg.max_iter,
            polishing=cfg.polish,
            warm_starting=True,
        )
        # osqp 1.x's Python wrapper spends ~10 us per call on bookkeeping for derivatives
        # that we never use; go to the extension object when it has the expected verbs.
        ext = getattr(self._solver, "_solver", None)
        verbs = ("update_data_vec", "update_data_mat", "solve")
        self._ext = ext if all(hasattr(ext, k) for k in verbs) else None

    def qp_data(self) -> QPData:
        """The QP assembled by the last call (dense copies), for cross-checks."""
        a = sp.csc_matrix(
            (self._Ax.copy(), self._A_indices, self._A_indptr), shape=(self._m, self._n)
        )
        return QPData(
            self._P.toarray(), self._q.copy(), a.toarray(), self._l.copy(), self._u.copy()
        )

    # ------------------------------------------------------------------ internals
    def _assemble(
        self,
        c: FloatArray,
        r: FloatArray,
        v: FloatArray,
        mass: float,
        obstacles: Obstacles | None,
        accel_drift: Any,
        dt: float,
    ) -> tuple[int, int]:
        """Fill the barrier rows self._G (normalised a units), self._b, self._act; return the
        numbers of proximity and crossing rows in force."""
        cfg = self.config
        k = 0 if obstacles is None else obstacles.count
        if k > self._cap:
            _LOG.info("safety: %d obstacles exceed the QP pattern (%d); rebuilding", k, self._cap)
            self._build(max(k, 2 * self._cap))
        rows = _BarrierRows.inert(self._nb)
        a_sc = _spacecraft_drift(accel_drift)
        a_guar = self._f_guaranteed / mass
        # mean motion of a circular orbit at |r|, for the CW lever of propagated conjunctions
        self._mean_motion = math.sqrt(cfg.mu_m3ps2 / float(r @ r) ** 1.5)
        n_prox = n_cross = 0
        self._sweep = None
        self._ctx = (c, mass, dt)
        if k > 0:
            assert obstacles is not None
            dacc, a_sc = self._relative_drift(obstacles, r, a_sc)
            self._geo = self._crossing_geometry(obstacles, r, v)
            risky: list[int] | NDArray[np.int64]
            if k <= self._scalar_max:
                n_prox, n_cross, risky = self._object_rows_scalar(
                    obstacles, dacc, a_guar, c, mass, dt, rows
                )
            else:
                n_prox, n_cross, risky = self._object_rows_batched(
                    obstacles, dacc, a_guar, c, mass, dt, rows
                )
            if len(risky):
                idx = np.asarray(risky, dtype=np.int64)
                self._keep_out_block(obstacles, idx, dacc, c, mass, dt, rows)
        if cfg.corridor_alt_min_m is not None or cfg.corridor_alt_max_m is not None:
            self._corridor_rows(r, v, a_sc, a_guar, mass, dt, rows)
        self._set_normalised_rows(c, rows)
        return n_prox, n_cross

    def _relative_drift(
        self, obstacles: Obstacles, r: FloatArray, a_sc: FloatArray | None
    ) -> tuple[FloatArray | None, FloatArray | None]:
        """(objects' drift minus the spacecraft's (K, 3) m/s^2, or None when the objects carry
        none; the spacecraft's drift, point-mass gravity when it came without one)."""
        if obstacles.accel_drift is None:
            return None, a_sc
        if a_sc is None:
            a_sc = -self.config.mu_m3ps2 * r / float(r @ r) ** 1.5
        return obstacles.accel_drift - a_sc, a_sc

    def _crossing_geometry(
        self, obstacles: Obstacles, r: FloatArray, v: FloatArray
    ) -> tuple[FloatArray | None, FloatArray | None]:
        """(t_go (K,) s, miss (K, 3) m) the crossing rows use: the objects' own, propagated
        ones when so configured, or (None, None) for the straight-line values."""
        if self.config.crossing_prediction == "propagated" and obstacles.time_to_ca is None:
            return self._propagate_geometry(obstacles, r, v)
        return obstacles.time_to_ca, obstacles.miss_vector

    def _object_rows_batched(
        self,
        obstacles: Obstacles,
        dacc: FloatArray | None,
        a_guar: float,
        c: FloatArray,
        mass: float,
        dt: float,
        rows: _BarrierRows,
    ) -> tuple[int, int, NDArray[np.int64]]:
        """Object rows (first block) by the numpy kernels; returns (proximity rows, crossing
        rows in force, indices of the objects that need a keep-out row)."""
        cfg = self.config
        k = obstacles.count
        nn2 = _rowdot(obstacles.rel_velocity, obstacles.rel_velocity)
        # Measured speed decides: a label can ask for the crossing barrier, never take it
        # away from a fast object (no braking barrier can stop 30 m/s within a sphere).
        crossing = (nn2 > cfg.crossing_speed_threshold_mps**2) | (obstacles.kind == KIND_CROSSING)
        risky = np.flatnonzero(self._keep_out_risk(obstacles, dacc, mass, dt, nn2))
        n_cross_kind = int(np.count_nonzero(crossing))
        n_prox = n_cross = 0
        # Both kernels run on all K rows and the rows are picked by kind afterwards: the
        # cost of numpy calls on K <= 8 rows is per call, not per row, and this avoids
        # gathering and scattering index sets.
        if n_cross_kind < k:
            g_p, b_p = self._proximity_rows_batched(obstacles, dacc, a_guar, mass, dt)
            n_prox = k - n_cross_kind
        if n_cross_kind > 0:
            g_c, b_c, on = self._crossing_rows_batched(obstacles, dacc, c, mass, dt)
            on &= crossing
            n_cross = int(np.count_nonzero(on))
        g_eci, b, act, group = rows
        if n_cross_kind == 0:
            g_eci[:k], b[:k], act[:k], group[:k] = g_p, b_p, True, _GROUP_PROX
        elif n_cross_kind == k:
            g_eci[:k], b[:k], act[:k], group[:k] = g_c, b_c, on, _GROUP_CROSS
        else:
            g_eci[:k] = np.where(crossing[:, None], g_c, g_p)
            b[:k] = np.where(crossing, b_c, b_p)
            act[:k] = on | ~crossing
            group[:k] = np.where(crossing, _GROUP_CROSS, _GROUP_PROX)
        return n_prox, n_cross, risky

    def _proximity_rows_batched(
        self, obstacles: Obstacles, dacc: FloatArray | None, a_guar: float, mass: float, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Braking-barrier rows (g (K, 3) ECI N^-1-scaled, b (K,)) for every object."""
        cfg = self.config
        rho, nu = obstacles.rel_position, obstacles.rel_velocity
        # Inter-sample margin a dt^2 / 8: the largest gap between a constant-acceleration
        # arc and its chord, so the keep-out also holds between control instants.
        d_req = (
            cfg.d_safe_proximity_m
            + cfg.proximity_buffer_m
            + a_guar * dt * dt / 8.0
            + obstacles.radius
        )
        if obstacles.covariance is not None:
            e = rho / np.maximum(np.sqrt(_rowdot(rho, rho)), 1e-12)[:, None]
            var = np.einsum("ki,kij,kj->k", e, obstacles.covariance, e)
            d_req = d_req + cfg.k_sigma * np.sqrt(np.maximum(var, 0.0))
        frac_a = cfg.braking_fraction * a_guar
        if dacc is None:
            a_brake: FloatArray | float = frac_a
        else:
            a_brake = np.maximum(frac_a - np.sqrt(_rowdot(dacc, dacc)), 0.1 * frac_a)
        # v0 >= a dt keeps phi nearly linear over one period's displacement, so the
        # first-order step of the discrete condition stays accurate.
        v0 = np.maximum(cfg.braking_v0_mps, a_brake * dt)
        g_p, b_p, _ = braking_rows(
            rho, nu, dacc, d_req, 1.0, a_brake, v0, dt, cfg.gamma_proximity, -1.0, mass
        )
        return g_p, b_p

    def _crossing_rows_batched(
        self, obstacles: Obstacles, dacc: FloatArray | None, c: FloatArray, mass: float, dt: float
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Miss-distance rows (g (K, 3), b (K,), in force (K,)) for every object."""
        cfg = self.config
        k = obstacles.count
        t_go, miss = self._geo
        d_req = cfg.d_safe_crossing_m + cfg.crossing_buffer_m + obstacles.radius
        g_c, b_c, _, on, _, m_hat = crossing_rows(
            obstacles.rel_position,
            obstacles.rel_velocity,
            dacc,
            d_req,
            np.broadcast_to(c[0], (k, 3)),
            dt,
            cfg.gamma_crossing,
            mass,
            cfg.crossing_horizon_s,
            t_go,
            miss,
            None if t_go is None else (self._mean_motion, c),
        )
        if obstacles.covariance is not None:
            var = np.einsum("ki,kij,kj->k", m_hat, obstacles.covariance, m_hat)
            b_c = b_c + cfg.gamma_crossing * cfg.k_sigma * np.sqrt(np.maximum(var, 0.0))
        return g_c, b_c, on

    def _corridor_rows(
        self,
        r: FloatArray,
        v: FloatArray,
        a_sc: FloatArray | None,
        a_guar: float,
        mass: float,
        dt: float,
        rows: _BarrierRows,
    ) -> None:
        """The two altitude-corridor braking rows (last two of the pattern) on |r|."""
        cfg = self.config
        extra = np.zeros(3)
        grav = -cfg.mu_m3ps2 * r / float(r @ r) ** 1.5
        if a_sc is not None:
            extra = a_sc - grav
        r1, v1 = _kepler_rk4(r, v, dt, cfg.mu_m3ps2, extra)
        for row, alt, sigma in (
            (2 * self._cap, cfg.corridor_alt_min_m, 1.0),
            (2 * self._cap + 1, cfg.corridor_alt_max_m, -1.0),
        ):
            if alt is None:
                continue
            g, bb, _ = braking_rows(
                r[None, :],
                v[None, :],
                (grav + extra)[None, :],
                np.array([cfg.r_earth_m + alt + sigma * a_guar * dt * dt / 8.0]),
                np.array([sigma]),
                np.array([cfg.braking_fraction * a_guar]),
                max(cfg.braking_v0_mps, cfg.braking_fraction * a_guar * dt),
                dt,
                cfg.gamma_corridor,
                1.0,
                mass,
                p_pred=r1[None, :],
                w_pred=v1[None, :],
            )
            rows.g_eci[row], rows.b[row] = g[0], bb[0]
            rows.act[row], rows.group[row] = True, _GROUP_CORR

    def _set_normalised_rows(self, c: FloatArray, rows: _BarrierRows) -> None:
        """Map the rows to the normalised RTN command, g . F = f_max (C g) . a, scaled to unit
        norm, into self._G, self._b, self._act, self._scale, self._group."""
        g_eci, b, act, group = rows
        g_a = g_eci @ (self.config.f_max_n * c.T)
        scale = np.sqrt(_rowdot(g_a, g_a))
        weak = act & (scale < _ROW_SCALE_MIN)
        any_weak = bool(weak.any())
        if any_weak:
            # A row without control authority cannot be helped by thrust: leave it out of
            # the QP (it would only add slack) but keep its deficit for the record.
            self._uncontrollable = np.where(weak & (b > 0.0), b, 0.0)
            act &= ~weak
            g_a[weak] = 0.0
        elif self._uncontrollable_any:
            self._uncontrollable = np.zeros(self._nb)
        # Only a violated row without authority is a relaxation; one that holds anyway is not.
        self._uncontrollable_any = any_weak and bool(self._uncontrollable.any())
        off = ~act
        scale[off] = 1.0
        # Inactive rows have g = 0 and b = -inf: inert bounds in the fixed pattern. Their
        # gradients must be zeroed, not only their bounds: a crossing row computed and then
        # dropped can carry entries of 1e11, which wreck OSQP's scaling of the whole QP (it
        # then hits max_iter and the filter falls back to a full-thrust box vertex).
        g_a[off] = 0.0
        self._G = g_a / scale[:, None]
        b /= scale
        b[off] = -_INF
        self._b = b
        self._act, self._scale, self._group = act, scale, group

    def _keep_out_risk(
        self,
        obstacles: Obstacles,
        dacc: FloatArray | None,
        mass: float,
        dt: float,
        nn2: FloatArray,
    ) -> NDArray[np.bool_]:
        """Objects some admissible command could bring inside the keep-out sphere within this
        period (the batched twin of the certificate in ``_object_rows_scalar``)."""
        cfg = self.config
        rho = obstacles.rel_position
        reach = np.sqrt(nn2) * dt + 0.5 * (self._f_any_max / mass) * dt * dt
        if dacc is not None:
            reach = reach + 0.5 * dt * dt * np.sqrt(_rowdot(dacc, dacc))
        d_keep = cfg.d_safe_proximity_m + cfg.proximity_buffer_m + obstacles.radius
        if obstacles.covariance is not None:
            trace = np.einsum("kii->k", obstacles.covariance)
            d_keep = d_keep + cfg.k_sigma * np.sqrt(np.maximum(trace, 0.0))
        out: NDArray[np.bool_] = np.sqrt(_rowdot(rho, rho)) - reach < d_keep
        return out

    def _keep_out_block(
        self,
        obstacles: Obstacles,
        idx: NDArray[np.int64],
        dacc: FloatArray | None,
        c: FloatArray,
        mass: float,
        dt: float,
        rows: _BarrierRows,
    ) -> None:
        """Keep-out rows (``hybridorbit.safety.barriers.keep_out_rows``) for the objects in
        ``idx``, in the
        second block of the pattern, and what the exact post-solve check needs."""
        cfg = self.config
        p = obstacles.rel_position[idx]
        w = obstacles.rel_velocity[idx]
        acc = None if dacc is None else dacc[idx]
        d_keep = cfg.d_safe_proximity_m + obstacles.radius[idx]
        g, bb, _, e = keep_out_rows(
            p,
            w,
            acc,
            d_keep + cfg.proximity_buffer_m,
            self._f_any_max / mass,
            dt,
            mass,
            np.broadcast_to(c[0], (idx.size, 3)),
        )
        d_row = d_keep + cfg.proximity_buffer_m
        if obstacles.covariance is not None:
            # The rows keep the k-sigma margin; the exact check (what ``relaxed`` reports) is
            # on the sphere itself, like the other barriers whose margins show up as slack.
            var = np.einsum("ki,kij,kj->k", e, obstacles.covariance[idx], e)
            margin = cfg.k_sigma * np.sqrt(np.maximum(var, 0.0))
            d_row = d_row + margin
            bb = bb + margin
        at = self._cap + idx
        rows.g_eci[at], rows.b[at], rows.act[at], rows.group[at] = g, bb, True, _GROUP_KEEP
        self._sweep = (idx, p, w, np.zeros_like(p) if acc is None else acc, d_keep, d_row)

    def _keep_out_deficit(self, a: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Exact entry into each checked keep-out sphere over the period under the normalised
        command a: (deficit d_keep - min |rho(t)| (K_s,) m, time of the minimum (K_s,) s,
        the thrust acceleration acting on the relative motion (3,) m/s^2)."""
        assert self._sweep is not None
        _, p, w, acc, d_keep, _ = self._sweep
        c, mass, dt = self._ctx
        a_rel = -(self.config.f_max_n / mass) * (c.T @ a)  # object minus spacecraft
        d_min, t_min = swept_min_distance(p, w, acc + a_rel, dt)
        return d_keep - d_min, t_min, a_rel

    def _relinearise_keep_out(self, a: FloatArray) -> bool:
        """Move the keep-out rows that ``a`` breaks to the time and direction of its exact
        closest approach (a sufficient half-space again, see ``keep_out_rows``); True when a
        row changed."""
        deficit, t_min, a_rel = self._keep_out_deficit(a)
        bad = deficit > _KEEP_TOL_M
        if not bad.any():
            return False
        cfg = self.config
        idx, p, w, acc, _, d_row = self._sweep  # type: ignore[misc]
        c, mass, _ = self._ctx
        changed = False
        for j in np.flatnonzero(bad):
            t = float(t_min[j])
            q = p[j] + w[j] * t + 0.5 * acc[j] * t * t  # drift only
            qf = q + 0.5 * a_rel * t * t  # under the command a
            n = float(np.sqrt(qf @ qf))
            if t <= 0.0 or n < 1e-9:
                continue  # no lever (now) or no direction: the first placement stands
            e = qf / n
            g_a = (-0.5 * t * t / mass) * (c @ e) * cfg.f_max_n
            scale = float(np.sqrt(g_a @ g_a))
            if scale < _ROW_SCALE_MIN:
                continue
            row = self._cap + int(idx[j])
            self._G[row] = g_a / scale
            self._b[row] = (d_row[j] - float(e @ q)) / scale
            self._scale[row] = scale
            self._act[row] = True
            changed = True
        if changed:
            self._Ax[self._g_index] = self._G.T.ravel()
            self._l[3 : 3 + self._nb] = self._b
        return changed

    def _best_push(self, a_qp: FloatArray) -> FloatArray:
        """When no command keeps every sphere clear: among the QP's answer and the box's
        vertices, edge midpoints and face centres (inside the norm polytope), the command with
        the smallest exact worst entry (the QP's answer unless another one is at least
        ``_BEST_PUSH_GAIN_M`` better), then the one nearest the QP's answer."""
        cand = self._inside_norm_polytope(np.vstack((a_qp[None, :], _BOX_CANDIDATES)))
        assert self._sweep is not None
        _, p, w, acc, d_keep, _ = self._sweep
        c, mass, dt = self._ctx
        ks, m = p.shape[0], cand.shape[0]
        a_rel = -(self.config.f_max_n / mass) * (cand @ c)  # (M, 3) ECI, object minus spacecraft
        d_min, _ = swept_min_distance(
            np.tile(p, (m, 1)),
            np.tile(w, (m, 1)),
            np.tile(acc, (m, 1)) + np.repeat(a_rel, ks, axis=0),
            dt,
        )
        worst_entry = np.max((np.tile(d_keep, m) - d_min).reshape(m, ks), axis=1)
        dev = np.linalg.norm(cand - a_qp, axis=1)
        best = int(np.lexsort((dev, np.round(worst_entry, 9)))[0])
        # The QP's answer also serves the other barriers (braking, corridor): it is replaced
        # only for a real gain, not for the millimetres a sideways push buys on a braking pass.
        if worst_entry[best] > worst_entry[0] - _BEST_PUSH_GAIN_M:
            return a_qp
        return np.asarray(cand[best], dtype=np.float64)

    def _propagate_geometry(
        self, obstacles: Obstacles, r: FloatArray, v: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Propagated (t_go, miss) for the crossing objects (``propagated_closest_approach``);
        other objects keep their straight-line values (their rows do not use them)."""
        cfg = self.config
        rho, nu = obstacles.rel_position, obstacles.rel_velocity
        nn = np.maximum(_rowdot(nu, nu), 1e-12)
        t_go = -_rowdot(rho, nu) / nn
        miss = rho + nu * t_go[:, None]
        crossing = (nn > cfg.crossing_speed_threshold_mps**2) | (obstacles.kind == KIND_CROSSING)
        if crossing.any():
            idx = np.flatnonzero(crossing)
            t_p, m_p = propagated_closest_approach(
                r,
                v,
                rho[idx],
                nu[idx],
                cfg.crossing_horizon_s,
                cfg.prediction_step_s,
                cfg.mu_m3ps2,
                cfg.j2,
                cfg.r_earth_m,
            )
            t_go[idx] = np.minimum(t_p, 1e12)  # inf -> far beyond any horizon (inactive)
            miss[idx] = m_p
        return t_go, miss

    def _object_rows_scalar(
        self,
        obstacles: Obstacles,
        dacc: FloatArray | None,
        a_guar: float,
        c: FloatArray,
        mass: float,
        dt: float,
        rows: _BarrierRows,
    ) -> tuple[int, int, list[int]]:
        """Object rows one by one in floats (``hybridorbit.safety._scalar``): the fast path for few
        objects. Same rows as the batched kernels (tests/safety/test_barriers.py)."""
        cfg = self.config
        k = obstacles.count
        rho = obstacles.rel_position.tolist()
        nu = obstacles.rel_velocity.tolist()
        rad = obstacles.radius.tolist()
        kinds = obstacles.kind.tolist()
        cov = None if obstacles.covariance is None else obstacles.covariance.tolist()
        drift = None if dacc is None else dacc.tolist()
        tca, miss, cw = self._geometry_lists(c)
        fb = c[0].tolist()
        thr2 = cfg.crossing_speed_threshold_mps**2
        d_prox = cfg.d_safe_proximity_m + cfg.proximity_buffer_m + a_guar * dt * dt / 8.0
        d_cross = cfg.d_safe_crossing_m + cfg.crossing_buffer_m
        d_keep0 = cfg.d_safe_proximity_m + cfg.proximity_buffer_m
        frac_a = cfg.braking_fraction * a_guar
        reach_thrust = 0.5 * (self._f_any_max / mass) * dt * dt
        half_dt2 = 0.5 * dt * dt
        k_sigma = cfg.k_sigma
        crossing_row, proximity_row = self._crossing_row_scalar, self._proximity_row_scalar
        g_rows: list[tuple[float, float, float]] = []
        bs: list[float] = []
        acts: list[bool] = []
        groups: list[int] = []
        risky: list[int] = []
        n_prox = n_cross = 0
        for i in range(k):
            ri, vi = rho[i], nu[i]
            ai = None if drift is None else drift[i]
            ci = None if cov is None else cov[i]
            vv = vi[0] * vi[0] + vi[1] * vi[1] + vi[2] * vi[2]
            # Keep-out certificate (inline: this loop is the filter's fast path; the batched
            # twin is _keep_out_risk): |rho(t)| >= |rho| - |w| t - (|acc| + a_max) t^2 / 2 for
            # any admissible command, so above d_keep at t = dt the sphere cannot be reached.
            reach = math.sqrt(vv) * dt + reach_thrust
            if ai is not None:
                reach += half_dt2 * math.sqrt(ai[0] ** 2 + ai[1] ** 2 + ai[2] ** 2)
            d_keep = d_keep0 + rad[i]
            if ci is not None:
                d_keep += k_sigma * math.sqrt(max(ci[0][0] + ci[1][1] + ci[2][2], 0.0))
            if math.sqrt(ri[0] ** 2 + ri[1] ** 2 + ri[2] ** 2) - reach < d_keep:
                risky.append(i)
            # measured speed decides; a 'crossing' label may only add the crossing barrier
            if vv > thr2 or kinds[i] == KIND_CROSSING:
                tca_i = None if tca is None else tca[i]
                miss_i = None if miss is None else miss[i]
                gx, gy, gz, bb, on = crossing_row(
                    ri, vi, ai, ci, d_cross + rad[i], tca_i, miss_i, cw, fb, mass, dt
                )
                groups.append(_GROUP_CROSS)
                n_cross += on
            else:
                gx, gy, gz, bb = proximity_row(ri, vi, ai, ci, d_prox + rad[i], frac_a, mass, dt)
                on = True
                groups.append(_GROUP_PROX)
                n_prox += 1
            g_rows.append((gx, gy, gz))
            bs.append(bb)
            acts.append(on)
        rows.g_eci[:k] = g_rows
        rows.b[:k] = bs
        rows.act[:k] = acts
        rows.group[:k] = groups
        return n_prox, n_cross, risky

    def _geometry_lists(
        self, c: FloatArray
    ) -> tuple[list[float] | None, list[list[float]] | None, tuple[float, Any] | None]:
        """The crossing geometry as floats: (t_go (K,) s, miss (K, 3) m, the CW lever (mean
        motion rad/s, RTN basis)), each None for the straight-line values."""
        tca_a, miss_a = self._geo
        tca = None if tca_a is None else tca_a.tolist()
        miss = None if miss_a is None else miss_a.tolist()
        cw = None if tca is None else (self._mean_motion, c.tolist())
        return tca, miss, cw

    def _crossing_row_scalar(
        self,
        ri: list[float],
        vi: list[float],
        ai: list[float] | None,
        ci: list[list[float]] | None,
        d_req: float,
        tca_i: float | None,
        miss_i: list[float] | None,
        cw: tuple[float, list[list[float]]] | None,
        fb: list[float],
        mass: float,
        dt: float,
    ) -> tuple[float, float, float, float, bool]:
        """One object's miss-distance row in floats: (g_x, g_y, g_z ECI, b, in force)."""
        cfg = self.config
        gx, gy, gz, bb, on, m_hat = _sc.crossing_row(
            ri, vi, ai, d_req, fb, dt, cfg.gamma_crossing, mass, cfg.crossing_horizon_s,
            tca_i, miss_i, cw,
        )  # fmt: skip
        if ci is not None:
            bb += cfg.gamma_crossing * cfg.k_sigma * math.sqrt(max(_sc.quad(m_hat, ci), 0.0))
        return gx, gy, gz, bb, on

    def _proximity_row_scalar(
        self,
        ri: list[float],
        vi: list[float],
        ai: list[float] | None,
        ci: list[list[float]] | None,
        d_req: float,
        frac_a: float,
        mass: float,
        dt: float,
    ) -> tuple[float, float, float, float]:
        """One object's braking row in floats: (g_x, g_y, g_z ECI, b); ``d_req`` without the
        k-sigma margin, ``frac_a`` the braking share of the guaranteed acceleration [m/s^2]."""
        cfg = self.config
        if ci is not None:
            pn = max(math.sqrt(ri[0] ** 2 + ri[1] ** 2 + ri[2] ** 2), 1e-12)
            e = (ri[0] / pn, ri[1] / pn, ri[2] / pn)
            d_req += cfg.k_sigma * math.sqrt(max(_sc.quad(e, ci), 0.0))
        if ai is None:
            a_b = frac_a
        else:
            a_b = max(frac_a - math.sqrt(ai[0] ** 2 + ai[1] ** 2 + ai[2] ** 2), 0.1 * frac_a)
        return _sc.braking_row(
            ri, vi, ai, d_req, a_b, max(cfg.braking_v0_mps, a_b * dt), dt,
            cfg.gamma_proximity, -1.0, mass,
        )  # fmt: skip

    def _run(
        self,
        a_nom: FloatArray,
        no_thrust: bool,
        t0: float,
        c: FloatArray | None,
        r: FloatArray,
        v: FloatArray,
        mass: float,
        obstacles: Obstacles | None,
        accel_drift: Any,
        dt: float | None,
    ) -> tuple[FloatArray, SafetyRecord]:
        """The call on checked inputs (``_FilterVerbs``); c None: the basis of (r, v)."""
        if c is None:
            c = rtn_basis(r, v)
        cfg = self.config
        step = cfg.dt_s if dt is None else float(dt)
        if not (np.isfinite(step) and step > 0.0):
            raise ValueError(f"dt = {dt!r}; must be finite and > 0 s")
        if obstacles is not None and not isinstance(obstacles, Obstacles):
            raise ValueError(
                f"obstacles must be a hybridorbit.safety.Obstacles, got {type(obstacles)!r}"
            )
        finite = bool(np.isfinite(a_nom).all())
        if not finite:
            a_nom = np.zeros(3)
        a_clip = np.minimum(np.maximum(a_nom, -1.0), 1.0)
        if no_thrust:
            dev = float(np.sqrt(a_clip @ a_clip))
            return np.zeros(3), self._record(
                dev > 0.0, dev, None, not finite, "no_thrust", 0, t0, (), 0, 0
            )
        n_prox, n_cross = self._assemble(c, r, v, mass, obstacles, accel_drift, step)
        self._Ax[self._g_index] = self._G.T.ravel()
        self._q[:3] = -self._w * a_clip
        self._l[3 : 3 + self._nb] = self._b

        if self._nominal_safe(a_clip):
            breach = self._sweep is not None and bool(
                (self._keep_out_deficit(a_clip)[0] > _KEEP_TOL_M).any()
            )
            if not breach and not self._uncontrollable_any:
                dev = float(np.sqrt((a_clip - a_nom) @ (a_clip - a_nom)))
                status0 = "nominal_safe" if finite else "nonfinite_nominal"
                return a_clip, self._record(
                    False, dev, self._zero_slack, not finite, status0, 0, t0, (), n_prox, n_cross
                )
            if not (breach and self._relinearise_keep_out(a_clip)):
                # Every row holds, yet a sphere is entered where no row can move (the object
                # is inside now), or a row has no authority (an object at 0 m, a mass so large
                # that thrust moves nothing): nothing to solve, and not safe either.
                a = self._best_push(a_clip) if breach else a_clip
                return self._finish(a, a_nom, a_clip, finite, "solved", 0, t0, n_prox, n_cross)

        a, how, iters = self._solve_two_phase(a_clip)
        if self._sweep is not None and self._relinearise_keep_out(a):
            # The first placement of a keep-out row was not where this command comes closest.
            a2, how2, iters2 = self._solve_two_phase(a_clip)
            iters += iters2
            if how2 != "fallback":
                a, how = a2, how2
        if self._sweep is not None and (self._keep_out_deficit(a)[0] > _KEEP_TOL_M).any():
            a = self._best_push(a)  # no command keeps every sphere clear: the best there is
        return self._finish(a, a_nom, a_clip, finite, how, iters, t0, n_prox, n_cross)

    def _solve_two_phase(self, a_clip: FloatArray) -> tuple[FloatArray, str, int]:
        """The command (3,) in the box, how it was found, OSQP iterations: the slack QP, and
        when it used slack, the hard phase (module docstring, "Relax only when nothing is
        feasible")."""
        x, how, iters = self._solve_checked(a_clip)
        a = np.minimum(np.maximum(x[:3], -1.0), 1.0)
        if self._worst_violation(a) <= self.config.relax_tol:
            return a, how, iters
        # The slack QP gave a barrier up: is there a command in the box that keeps them all?
        a_in = self._most_feasible()
        if a_in is None:
            return a, how, iters  # nothing feasible: the slack QP's least violation stands
        a_hard, iters_hard = self._solve_hard(a_in)
        return self._towards_feasible(a_hard, a_in), "solved", iters + iters_hard

    def _worst_violation(self, a: FloatArray) -> float:
        """Largest violation b - g . a of the rows in force (normalised units; <= 0: all
        hold)."""
        viol = self._b - self._G @ a  # inactive rows: b = -inf
        return float(np.max(viol, initial=-_INF))

    def _most_feasible(self) -> FloatArray | None:
        """Phase 1, the LP  max t  s.t.  g_i . a - t >= b_i, a in the box (and the norm
        polytope), t <= 1 (HiGHS, exact simplex): the command that keeps every row in force
        with the largest common margin t, or None when t < 0 (no command keeps them all; -t
        is then the least worst violation)."""
        act = np.flatnonzero(self._act)
        g = self._G[act]
        a_ub = np.hstack((-g, np.ones((act.size, 1))))
        b_ub = -self._b[act]
        if self._nf:
            a_ub = np.vstack((a_ub, np.hstack((self._norm_dirs, np.zeros((self._nf, 1))))))
            b_ub = np.concatenate((b_ub, np.full(self._nf, self._norm_bound)))
        bounds = [(-1.0, 1.0)] * 3 + [(None, 1.0)]
        res = linprog(
            np.array([0.0, 0.0, 0.0, -1.0]), A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs"
        )
        if res.status != 0 or -res.fun < -0.5 * self.config.relax_tol:
            return None
        return np.minimum(np.maximum(np.asarray(res.x[:3], dtype=np.float64), -1.0), 1.0)

    def _solve_hard(self, a_in: FloatArray) -> tuple[FloatArray, int]:
        """Phase 2, the QP with every slack held at zero (hard barriers), warm started at the
        phase-1 command ``a_in``; returns (command (3,) in the box, iterations), ``a_in``
        itself when the solver fails."""
        if self._qpsolver is not None:
            x_ext, _, iters_ext = self._solve_qpsolvers(hard=True)
            return (a_in if x_ext is None else x_ext[:3]), iters_ext
        nb = self._nb
        slack_rows = slice(3 + nb, 3 + 2 * nb)
        x: FloatArray | None = None
        iters = 0
        try:
            self._u[slack_rows] = 0.0
            self._osqp_update_u()
            self._solver.warm_start(x=np.concatenate((a_in, np.zeros(nb))), y=np.zeros(self._m))
            x, _, iters, _ = self._osqp_once(update=False)
        except Exception as exc:  # a solver error must not take the spacecraft down
            _LOG.warning("safety: OSQP raised %r in the hard phase", exc)
        finally:
            self._u[slack_rows] = _INF
            self._osqp_update_u()
        if x is None:
            return a_in, iters
        return np.minimum(np.maximum(x[:3], -1.0), 1.0), iters

    def _towards_feasible(self, a_hard: FloatArray, a_in: FloatArray) -> FloatArray:
        """The point of the segment from ``a_hard`` to the feasible ``a_in`` nearest
        ``a_hard`` that keeps every row in force (both ends lie in the box and the norm
        polytope, so the whole segment does): OSQP's hard solution is exact to its
        tolerance, this makes it exact."""
        viol_h = self._b - self._G @ a_hard
        bad = viol_h > 0.0
        if not bad.any():
            return a_hard
        viol_in = (self._b - self._G @ a_in)[bad]
        lam = float(np.max(viol_h[bad] / np.maximum(viol_h[bad] - viol_in, 1e-300)))
        return a_hard + min(lam, 1.0) * (a_in - a_hard)

    def _solve_checked(self, a_clip: FloatArray) -> tuple[FloatArray, str, int]:
        """Warm solve, checked; a failed check is re-solved cold, then replaced by the
        closed-form fallback. Returns (x, 'solved' | 'solved_cold' | 'fallback', iterations)."""
        x, status, iters = self._solve(warm=True)
        if x is not None and self._feasible(x[:3], x[3:]):
            return x, "solved", iters
        x, status, iters2 = self._solve(warm=False)
        iters += iters2
        if x is not None and self._feasible(x[:3], x[3:]):
            return x, "solved_cold", iters
        _LOG.warning("safety: QP check failed after cold re-solve (%s); fallback", status)
        return np.concatenate((self._closed_form(a_clip), np.zeros(self._nb))), "fallback", iters

    def _finish(
        self,
        a: FloatArray,
        a_nom: FloatArray,
        a_clip: FloatArray,
        finite: bool,
        how: str,
        iters: int,
        t0: float,
        n_prox: int,
        n_cross: int,
    ) -> tuple[FloatArray, SafetyRecord]:
        """The record of a command that needed more than the nominal check (see the status
        table in the module docstring for the precedence)."""
        G, b = self._G, self._b
        slack = np.maximum(b - G @ a, 0.0)  # inactive rows: b = -inf, slack 0
        deficit = 0.0
        if self._sweep is not None:
            deficit = max(float(np.max(self._keep_out_deficit(a)[0])), 0.0)
        d = a - a_clip
        active = bool(np.sqrt(d @ d) > 1e-9)
        dev = float(np.sqrt((a - a_nom) @ (a - a_nom)))
        names = self._active_names(a, a_nom, slack) if active else ()
        fallback = how == "fallback" or not finite
        status = how if finite else "nonfinite_nominal"
        return a, self._record(
            active, dev, slack, fallback, status, iters, t0, names, n_prox, n_cross, deficit
        )

    def _feasible(self, a: FloatArray, s: FloatArray) -> bool:
        """Constraint check at the scaled tolerance ``check_tol`` (rows are unit-norm;
        inactive rows carry b = -inf and pass)."""
        tol = self.config.check_tol
        if (np.abs(a) > 1.0 + tol).any() or (s < -tol).any():
            return False
        b = self._b
        if (self._G @ a + s < b - tol * np.maximum(1.0, np.abs(b))).any():
            return False
        return not (self._nf and (self._norm_dirs @ a > self._norm_bound + tol).any())

    def _nominal_safe(self, a: FloatArray) -> bool:
        """Check that the box-clipped nominal satisfies every row to ``relax_tol``, the
        tolerance below which a slack is not a relaxation: so a command this filter returned
        unrelaxed is, filtered again, 'nominal_safe' (idempotence)."""
        tol = self.config.relax_tol
        if (self._G @ a < self._b - tol).any():
            return False
        return not (self._nf and (self._norm_dirs @ a > self._norm_bound + tol).any())

    def _solve(self, warm: bool) -> tuple[FloatArray | None, str, int]:
        """Warm solve (the fast path), or a cold one at 1000x tighter tolerances (the retry
        after a failed check). A warm solve whose polishing failed is finished warm at the
        tight tolerances too."""
        if self._qpsolver is not None:
            return self._solve_qpsolvers()
        s = self._solver
        cfg = self.config
        tight = {"eps_abs": cfg.eps_abs * 1e-3, "eps_rel": cfg.eps_rel * 1e-3}
        loose = {"eps_abs": cfg.eps_abs, "eps_rel": cfg.eps_rel}
        try:
            if not warm:
                s.warm_start(x=np.zeros(self._n), y=np.zeros(self._m))
                s.update_settings(**tight)
                try:
                    x, status, iters, _ = self._osqp_once()
                finally:
                    s.update_settings(**loose)
                return x, status, iters
            x, status, iters, polished = self._osqp_once()
            if cfg.polish and not polished and x is not None:
                s.update_settings(**tight)
                try:
                    x, status, iters2, _ = self._osqp_once(update=False)
                finally:
                    s.update_settings(**loose)
                iters += iters2
        except Exception as exc:  # a solver error must not take the spacecraft down
            _LOG.warning("safety: OSQP raised %r", exc)
            return None, "error", 0
        return x, status, iters

    def _osqp_update_u(self) -> None:
        """Hand OSQP the current upper bounds ``self._u`` (the hard phase's slack caps)."""
        if self._ext is not None:
            self._ext.update_data_vec(q=None, l=None, u=self._u)
        else:
            self._solver.update(u=self._u)

    def _osqp_once(self, update: bool = True) -> tuple[FloatArray | None, str, int, bool]:
        s = self._solver
        if self._ext is not None:
            ext = self._ext
            if update:
                ext.update_data_vec(q=self._q, l=self._l, u=None)
                ext.update_data_mat(P_x=None, P_i=None, A_x=self._Ax, A_i=None)
            ext.solve()
            info = ext.info
            x = np.array(ext.solution.x, dtype=np.float64)
        else:
            if update:
                s.update(q=self._q, l=self._l, Ax=self._Ax)
            res = s.solve(raise_error=False)
            info = res.info
            x = np.array(res.x, dtype=np.float64)
        status = str(info.status)
        iters = int(info.iter)
        polished = int(info.status_polish) == 1
        if x.shape != (self._n,) or not np.isfinite(x).all():
            return None, status, iters, polished
        return x, status, iters, polished

    def _solve_qpsolvers(self, hard: bool = False) -> tuple[FloatArray | None, str, int]:
        """The same QP through qpsolvers (lazy import): inactive rows dropped; ``hard`` holds
        every slack at zero (the hard phase)."""
        import qpsolvers

        cfg = self.config
        act = np.flatnonzero(self._act)
        na = act.size
        n = 3 + na
        p = sp.diags(np.concatenate((self._w, np.full(na, cfg.slack_penalty_quadratic)))).tocsc()
        q = np.concatenate((self._q[:3], np.full(na, cfg.slack_penalty_linear)))
        rows = [np.hstack((-self._G[act], -np.eye(na)))]
        h = [-self._b[act]]
        if self._nf:
            rows.append(np.hstack((self._norm_dirs, np.zeros((self._nf, na)))))
            h.append(np.full(self._nf, self._norm_bound))
        g_mat = sp.csc_matrix(np.vstack(rows)) if rows[0].size or self._nf else None
        h_vec = np.concatenate(h) if g_mat is not None else None
        lb = np.concatenate((-np.ones(3), np.zeros(na)))
        ub = np.concatenate((np.ones(3), np.zeros(na) if hard else np.full(na, np.inf)))
        assert self._qpsolver is not None
        try:
            x = qpsolvers.solve_qp(p, q, g_mat, h_vec, lb=lb, ub=ub, solver=self._qpsolver)
        except Exception as exc:
            _LOG.warning("safety: qpsolvers/%s raised %r", self._qpsolver, exc)
            return None, "error", 0
        if x is None or not np.all(np.isfinite(x)):
            return None, "failed", 0
        full = np.zeros(self._n)
        full[:3] = x[:3]
        full[3 + act] = x[3:n]
        return full, "solved", 0

    def _closed_form(self, a_clip: FloatArray) -> FloatArray:
        """Conservative closed-form command: among the nominal, zero thrust, the box vertex
        that best serves each violated barrier, and the one serving their sum, the one with
        the smallest worst violation (then the smallest deviation)."""
        act = self._act
        G, b = self._G[act], self._b[act]
        viol = b - G @ a_clip
        bad = viol > 0.0
        cands = [a_clip, np.zeros(3)]
        if np.any(bad):
            cands.extend(np.sign(G[bad]))
            cands.append(np.sign((viol[bad, None] * G[bad]).sum(axis=0)))
        cand = self._inside_norm_polytope(np.asarray(cands, dtype=np.float64))
        worst_v = np.max(b[None, :] - cand @ G.T, axis=1, initial=0.0)
        dev = np.linalg.norm(cand - a_clip, axis=1)
        best = np.lexsort((dev, np.round(worst_v, 12)))[0]
        return np.asarray(cand[best], dtype=np.float64)

    def _inside_norm_polytope(self, cand: FloatArray) -> FloatArray:
        """Candidate commands (M, 3) outside the norm polytope scaled onto its boundary, the
        others unchanged (no norm limit: all unchanged)."""
        if not self._nf:
            return cand
        worst = np.max(cand @ self._norm_dirs.T, axis=1)
        # worst <= bound gives a ratio >= 1 (inf for worst <= 0): min(1, .) leaves it alone
        return cand * np.minimum(1.0, self._norm_bound / np.maximum(worst, 1e-300))[:, None]

    def _active_names(self, a: FloatArray, a_nom: FloatArray, slack: FloatArray) -> tuple[str, ...]:
        binding = self._act & ((self._G @ a - self._b <= 1e-7) | (slack > self.config.relax_tol))
        names = [self._row_names[self._group[i]][i] for i in np.flatnonzero(binding)]
        for j, (aj, nj) in enumerate(zip(a.tolist(), a_nom.tolist(), strict=True)):
            if abs(aj) >= 1.0 - 1e-9 and aj != nj:  # the filter moved this axis onto its limit
                names.append(_BOX_NAMES[j])
        if self._nf and np.max(self._norm_dirs @ a) >= self._norm_bound - 1e-7:
            names.append("norm")
        return tuple(names)

    def _record(
        self,
        active: bool,
        dev: float,
        slack: FloatArray | None,
        fallback: bool,
        status: str,
        iters: int,
        t0: float,
        names: tuple[str, ...],
        n_prox: int,
        n_cross: int,
        keep_out_deficit: float = 0.0,
    ) -> SafetyRecord:
        relax_tol = self.config.relax_tol
        slacks = (0.0, 0.0, 0.0)
        relaxed = False
        if slack is not None:
            relaxed = bool(
                slack.max() > relax_tol
                or self._uncontrollable_any
                or keep_out_deficit > _KEEP_TOL_M
            )
            if relaxed:
                phys = slack * self._scale + self._uncontrollable
                grp = self._group
                slacks = (
                    float(np.max(phys[grp == _GROUP_PROX], initial=0.0)),
                    float(np.max(phys[grp == _GROUP_CROSS], initial=0.0)),
                    float(np.max(phys[grp == _GROUP_CORR], initial=0.0)),
                )
        return _safety_record(
            status, fallback, relaxed, active, dev, self.config.f_max_n, t0,
            iters, slacks, names, n_prox, n_cross, keep_out_deficit,
        )  # fmt: skip


class PassThroughFilter(_FilterVerbs):
    """Null object with the filter's interface (``--filter off``): clips to the box only.

    The command is the nominal clipped to [-1, 1]^3 (zero in a no-thrust window or when the
    nominal is not finite); the record says inactive, status 'pass_through' (or 'no_thrust',
    'nonfinite_nominal'). The state is not checked (only the shapes of r and v in
    ``filter_eci``, whose RTN frame needs them), the objects not at all.
    """

    _checks_state = False

    def _run(
        self, a_nom: FloatArray, no_thrust: bool, t0: float, *_unused: Any
    ) -> tuple[FloatArray, SafetyRecord]:
        finite = bool(np.all(np.isfinite(a_nom)))
        a = np.zeros(3) if (no_thrust or not finite) else np.clip(a_nom, -1.0, 1.0)
        status = (
            "no_thrust" if no_thrust else ("nonfinite_nominal" if not finite else "pass_through")
        )
        dev = 0.0 if not finite else float(np.linalg.norm(a - a_nom))
        return a, _safety_record(status, not finite, False, False, dev, self.config.f_max_n, t0)
