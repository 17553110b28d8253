"""The own-state UKF over a batch of N independent episodes, stepped in lockstep.

``BatchOrbitUKF`` is ``OrbitUKF`` (hybridorbit/estimation/ukf.py, filterpy's
``UnscentedKalmanFilter``) for N members at once: state (N, n), covariance (N, n, n), sigma
points (N, 2n+1, n), one dynamics call for all N (2n+1) sigma points of a predict, numpy's
stacked linear algebra (``cholesky``, ``solve``, ``inv``, ``matmul`` over the leading axis) for
the rest. Same tuning (``UKFConfig``), same units (canonical r, v; PARAM_UNIT scale states),
same numerical guards and the same per-member decisions, taken with masks instead of ``if``:

- predict: Q per member (DWNA + thrust execution error at the member's mass), sigma points,
  batched propagation, unscented transform, regenerated sigma points (filterpy's order), the
  mean-only fallback for a member whose sigma points went non-finite, symmetrise + PD check
  (eigenvalue clip when not PD), ageing of the member's stored gated fixes;
- update: validation (finite, floored PD covariance, plausible orbit), chi-square gate, the run
  of gated fixes and its robust re-initialisation target (median / Mahalanobis majority), the
  window-mean NIS monitor, the unscented update, conditioning; all event counters per member.

Python loops over members are used only in rare branches, each marked in a comment: a
Cholesky factorisation that fails for some member (jittered retries / eigenvalue clip, which
the OrbitUKF does per matrix; the fast path is one stacked call) and distinct time steps (one
group per distinct ``dt``, so one in lockstep). Members are independent: a member's result does
not depend on N, on its position in the batch or on the other members (masked members are not
touched at all), so an episode that ends early is simply masked (``active``) or dropped
(``take``).

How close a member is to ``OrbitUKF``: every stacked operation is the same LAPACK / BLAS
call per member as filterpy's (stacked ``cholesky``, ``solve``, ``inv``; ``matmul`` where
filterpy uses ``np.dot``, which gives the same bits here), so predict and update are
bit-identical on the development machine. The one deliberate difference: ``propagate`` runs a
single state on Python floats (``math.exp``), and OrbitUKF ages a run holding one gated fix that
way, while the batch always uses the array kernel (numpy's ``exp``; a one-row call is padded to
two) so that a member's result never depends on how many rows share a call; that costs a
last-bit difference in the ageing of gated fixes, seen as up to 1e-11 relative in P after 60
steps. The tests (tests/estimation/test_batch_ukf.py) allow 1e-6 m, 1e-9 m/s and 1e-9 relative
(another BLAS build may round a stacked ``matmul`` differently) and require N- and
order-independence exactly.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from hybridorbit.astro.constants import MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.estimation.ukf import (
    _R_FLOOR,
    _RV_SCALE,
    DU_M,
    PARAM_UNIT,
    VU_MPS,
    UKFConfig,
    UKFCounters,
)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

log = logging.getLogger(__name__)

__all__ = [
    "OUTCOMES",
    "BatchOrbitUKF",
    "BatchTiming",
    "plausible_orbit_states",
    "stack_own_measurements",
]

OUTCOMES: tuple[str, ...] = ("inactive", "dropout", "rejected", "gated", "reinitialised", "updated")
"""What ``BatchOrbitUKF.update`` can report per member (OrbitUKF.update's strings + inactive)."""

_RV_OUTER = np.outer(_RV_SCALE, _RV_SCALE)
_COUNTER_NAMES: tuple[str, ...] = tuple(f.name for f in fields(UKFCounters))


def plausible_orbit_states(
    z: Array,
    radius_max_m: float = 5.0e7,
    speed_min_frac: float = 0.5,
    speed_max_frac: float = 1.2,
) -> BoolArray:
    """(M,) True where the state z (M, 6) = r, v can be an Earth orbit: the test of
    ``hybridorbit.estimation.ukf.plausible_orbit_state``, vectorised (non-finite: False)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.linalg.norm(z[:, :3], axis=1)
        v = np.linalg.norm(z[:, 3:6], axis=1)
        ok_r = (r >= R_EARTH) & (r <= radius_max_m)
        r_safe = np.where(ok_r, r, R_EARTH)
        lo = speed_min_frac * np.sqrt(MU_EARTH / r_safe)
        hi = speed_max_frac * np.sqrt(2.0 * MU_EARTH / r_safe)
        return np.asarray(ok_r & (v >= lo) & (v <= hi))


def _swap(a: Array) -> Array:
    return np.swapaxes(a, -1, -2)


def _stacked_cholesky(m: Array) -> tuple[Array, BoolArray]:
    """Lower Cholesky factors of (M, k, k) matrices and which succeeded (failed: zeros).

    One stacked LAPACK call when every matrix is PD (the normal case). When one is not, numpy
    raises for the whole stack, and this rare branch factors the members one by one to find
    which (a loop over members, taken only after a failure).
    """
    try:
        return np.asarray(np.linalg.cholesky(m), dtype=np.float64), np.ones(m.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    out = np.zeros_like(m)
    ok = np.zeros(m.shape[0], dtype=bool)
    for i in range(m.shape[0]):  # rare branch: some factorisation failed
        try:
            out[i] = np.linalg.cholesky(m[i])
            ok[i] = True
        except np.linalg.LinAlgError:
            pass
    return out, ok


def _propagate_rows(
    states: Array, thrust: Array, dt: float, substeps: int, fm: ForceModel, sc: Spacecraft
) -> Array:
    """``propagate`` of (M, 7) rows, always on the array kernel: a single row is padded to two,
    since ``propagate`` runs one row on Python floats (``math.exp`` instead of numpy's, and a
    ZeroDivisionError instead of a non-finite result), and a member's result must not depend
    on how many rows happen to share the call."""
    if states.shape[0] != 1:
        return propagate(states, thrust, dt, substeps, fm, sc, check=False)
    two = propagate(
        np.repeat(states, 2, axis=0), np.repeat(thrust, 2, axis=0), dt, substeps, fm, sc, False
    )
    return two[:1]


def _clip_eigen(m: Array, floor: float) -> Array:
    w, v = np.linalg.eigh(m)
    return np.asarray((v * np.maximum(w, floor)) @ v.T)


@dataclass
class BatchTiming:
    """Wall-clock seconds summed since reset over the whole batch (perf_counter)."""

    predict_s: float = 0.0
    """Predict calls, force model included."""
    force_model_s: float = 0.0
    """Share of predict in the batched dynamics calls."""
    update_s: float = 0.0
    """Update calls."""


# Per-member arrays (leading axis N): what ``take`` carries over.
_MEMBER_ARRAYS = (
    "x",
    "P",
    "sigmas_f",
    "mass_kg",
    "last_nis",
    "initialised",
    "sigmas_fresh",
    "gated_run",
    "fix_z",
    "fix_r",
    "fix_age",
    "fix_count",
    "nis_buf",
    "nis_count",
)


class BatchOrbitUKF:
    """N own-state UKFs (``OrbitUKF`` each) stepped together; SI at the interface.

    :param n_members: batch size N (>= 1; N = 1 is the same code).
    :param config: filter tuning, shared by every member.
    :param force_model: NOMINAL force model of the process model, shared (scalar scales).
    :param spacecraft: spacecraft parameters, shared.
    """

    def __init__(
        self,
        n_members: int,
        config: UKFConfig | None = None,
        force_model: ForceModel | None = None,
        spacecraft: Spacecraft | None = None,
    ) -> None:
        if not (isinstance(n_members, int | np.integer) and n_members >= 1):
            raise ValueError(f"n_members: must be an integer >= 1, got {n_members!r}")
        self.config = config or UKFConfig()
        self.force_model = force_model or ForceModel()
        self.spacecraft = spacecraft or Spacecraft()
        c = self.config
        self.n_members = int(n_members)
        self.n = n = c.n_states
        self._i_drag = 6 if c.estimate_drag_scale else -1
        self._i_j2 = 6 + int(c.estimate_drag_scale) if c.estimate_j2_scale else -1
        # filterpy's weights (the same object OrbitUKF uses), and its sigma-point scaling.
        points = MerweScaledSigmaPoints(n, alpha=c.alpha, beta=c.beta, kappa=c.kappa)
        self.Wm: Array = np.asarray(points.Wm, dtype=np.float64)
        self.Wc: Array = np.asarray(points.Wc, dtype=np.float64)
        self._lambda_plus_n = c.alpha**2 * (n + c.kappa) - n + n
        self.n_sigmas = 2 * n + 1
        self.gate = float(chi2.ppf(1.0 - c.gate_probability, 6))
        self.nis_window_limit = float(
            chi2.ppf(1.0 - c.nis_window_probability, 6 * c.nis_window) / c.nis_window
        )
        self._allocate(self.n_members)
        self.timing = BatchTiming()

    def _allocate(self, size: int) -> None:
        n, c = self.n, self.config
        g, w = c.divergence_gated_steps, c.nis_window
        self.x: Array = np.zeros((size, n))
        self.P: Array = np.tile(np.eye(n), (size, 1, 1))
        self.sigmas_f: Array = np.zeros((size, self.n_sigmas, n))
        self.mass_kg: Array = np.full(size, self.spacecraft.wet_mass_kg)
        self.last_nis: Array = np.full(size, np.nan)
        self.initialised: BoolArray = np.zeros(size, dtype=bool)
        self.sigmas_fresh: BoolArray = np.zeros(size, dtype=bool)
        self.gated_run: IntArray = np.zeros(size, dtype=np.int64)
        # The gated fixes of each member's current run, oldest first (OrbitUKF's deque): SI
        # state (6,), covariance (6, 6), age [s]; fix_count of them are valid.
        self.fix_z: Array = np.zeros((size, g, 6))
        self.fix_r: Array = np.zeros((size, g, 6, 6))
        self.fix_age: Array = np.zeros((size, g))
        self.fix_count: IntArray = np.zeros(size, dtype=np.int64)
        # The moving NIS window, oldest first; nis_count of the nis_window slots are valid.
        self.nis_buf: Array = np.zeros((size, w))
        self.nis_count: IntArray = np.zeros(size, dtype=np.int64)
        self._counts: dict[str, IntArray] = {
            k: np.zeros(size, dtype=np.int64) for k in _COUNTER_NAMES
        }

    # ----------------------------------------------------------------- set-up and read-out
    def _mask(self, mask: ArrayLike | None, name: str) -> BoolArray:
        if mask is None:
            return np.ones(self.n_members, dtype=bool)
        m = np.asarray(mask)
        if m.shape != (self.n_members,) or m.dtype != np.bool_:
            raise ValueError(f"{name}: expected a bool ({self.n_members},) mask, got {m!r}")
        return m

    def _per_member(self, a: ArrayLike, tail: tuple[int, ...], name: str) -> Array:
        arr = np.asarray(a, dtype=np.float64)
        if arr.shape == tail:
            return np.broadcast_to(arr, (self.n_members, *tail))
        if arr.shape != (self.n_members, *tail):
            raise ValueError(
                f"{name}: expected {tail} or ({self.n_members}, {', '.join(map(str, tail))}), "
                f"got {arr.shape}"
            )
        return arr

    def reset(
        self, state: ArrayLike, covariance: ArrayLike, members: ArrayLike | None = None
    ) -> None:
        """Start the ``members`` (bool (N,), default all) from estimates (N, 7) = r, v, mass
        [SI] (or one (7,) for all) and r, v covariances (N, 6, 6) (or one (6, 6)); each member
        exactly as ``OrbitUKF.reset``. Counters of those members restart at zero."""
        sel = self._mask(members, "members")
        s = self._per_member(state, (7,), "state")[sel]
        p = self._per_member(covariance, (6, 6), "covariance")[sel]
        if not (np.all(np.isfinite(s)) and np.all(s[:, 6] > 0)):
            raise ValueError("state: expected finite (7,) = r, v, mass > 0 per member")
        if not np.all(np.isfinite(p)):
            raise ValueError("covariance: not finite")
        p = 0.5 * (p + _swap(p))
        if not np.all(_stacked_cholesky(p)[1]):
            raise ValueError("covariance: covariance not positive definite")
        idx = np.flatnonzero(sel)
        c, n = self.config, self.n
        x = np.zeros((idx.size, n))
        x[:, :6] = s[:, :6] / _RV_SCALE
        big_p = np.zeros((idx.size, n, n))
        big_p[:, :6, :6] = p / _RV_OUTER
        if self._i_drag >= 0:
            x[:, self._i_drag] = PARAM_UNIT * float(np.mean(self.force_model.density_scale))
            big_p[:, self._i_drag, self._i_drag] = (PARAM_UNIT * c.drag_scale_sigma0) ** 2
        if self._i_j2 >= 0:
            x[:, self._i_j2] = PARAM_UNIT * float(np.mean(self.force_model.j2_scale))
            big_p[:, self._i_j2, self._i_j2] = (PARAM_UNIT * c.j2_scale_sigma0) ** 2
        self.x[idx] = x
        self.P[idx] = big_p
        self.mass_kg[idx] = s[:, 6]
        for arr in self._counts.values():
            arr[idx] = 0
        self.nis_count[idx] = 0
        self.gated_run[idx] = 0
        self.fix_count[idx] = 0
        self.last_nis[idx] = np.nan
        self.sigmas_fresh[idx] = False
        self.initialised[idx] = True
        if np.all(sel):
            self.timing = BatchTiming()

    def take(self, members: ArrayLike) -> BatchOrbitUKF:
        """A new batch of the given members (indices or a bool mask), in that order: each keeps
        its whole filter state and counters (how an episode that ended leaves the batch)."""
        idx = np.arange(self.n_members)[np.asarray(members)]
        out = BatchOrbitUKF.__new__(BatchOrbitUKF)
        out.__dict__.update(self.__dict__)
        out.n_members = int(idx.size)
        for name in _MEMBER_ARRAYS:
            setattr(out, name, getattr(self, name)[idx].copy())
        out._counts = {k: v[idx].copy() for k, v in self._counts.items()}
        out.timing = BatchTiming()
        return out

    @property
    def state(self) -> Array:
        """Estimated states (N, 7) = r m, v m/s, mass kg (ECI)."""
        out = np.empty((self.n_members, 7))
        out[:, :6] = self.x[:, :6] * _RV_SCALE
        out[:, 6] = self.mass_kg
        return out

    @property
    def covariance(self) -> Array:
        """Covariances of r, v (N, 6, 6) [SI]."""
        return np.asarray(self.P[:, :6, :6] * _RV_OUTER)

    @property
    def drag_scale(self) -> tuple[Array, Array]:
        """(estimate (N,), 1-sigma (N,)) of the density scale (nominal and 0 if not estimated)."""
        return self._scale_factor(self._i_drag, self.force_model.density_scale)

    @property
    def j2_scale(self) -> tuple[Array, Array]:
        """(estimate (N,), 1-sigma (N,)) of the J2 scale (nominal and 0 if not estimated)."""
        return self._scale_factor(self._i_j2, self.force_model.j2_scale)

    def _scale_factor(self, i: int, nominal: ArrayLike) -> tuple[Array, Array]:
        if i < 0:
            nom = float(np.mean(np.asarray(nominal, dtype=np.float64)))
            return np.full(self.n_members, nom), np.zeros(self.n_members)
        sigma = np.sqrt(np.maximum(self.P[:, i, i], 0.0)) / PARAM_UNIT
        return self.x[:, i] / PARAM_UNIT, sigma

    @property
    def counters(self) -> dict[str, IntArray]:
        """Event counts per member: the ``UKFCounters`` fields as (N,) int arrays (copies)."""
        return {k: v.copy() for k, v in self._counts.items()}

    def counters_of(self, member: int) -> UKFCounters:
        """Member ``member``'s counts as the ``UKFCounters`` an OrbitUKF would hold."""
        return UKFCounters(**{k: int(v[member]) for k, v in self._counts.items()})

    def _count(self, name: str, idx: IntArray) -> None:
        """Add one to counter ``name`` of members ``idx`` (distinct indices)."""
        self._counts[name][idx] += 1

    # ----------------------------------------------------------------- numerical guards
    def _sqrt_upper(self, m: Array, idx: IntArray) -> Array:
        """Upper factors U (U^T U = m) of (M, n, n) matrices of members ``idx``, as
        ``OrbitUKF._sqrt``: jittered retries (counted) and an eigenvalue clip (counted) for
        the members whose plain factorisation fails (rare branch: a loop over those)."""
        low, ok = _stacked_cholesky(m)
        c = self.config
        eye = np.eye(m.shape[-1])
        for j in np.flatnonzero(~ok):  # rare branch: members whose Cholesky failed
            sym = 0.5 * (m[j] + m[j].T)
            jitter = c.jitter_rel * max(float(np.trace(sym)) / sym.shape[0], 1e-300)
            for _ in range(c.max_cholesky_retries):
                self._counts["cholesky_retries"][idx[j]] += 1
                try:
                    low[j] = np.linalg.cholesky(sym + jitter * eye)
                    break
                except np.linalg.LinAlgError:
                    jitter *= 10.0
            else:
                self._counts["covariance_repairs"][idx[j]] += 1
                log.warning(
                    "BatchOrbitUKF: member %d: Cholesky failed after retries; clipping eigenvalues",
                    idx[j],
                )
                low[j] = np.linalg.cholesky(_clip_eigen(sym, jitter))
        return _swap(low)

    def _sigma_points(self, x: Array, p: Array, idx: IntArray) -> Array:
        """Merwe scaled sigma points (M, 2n+1, n) in filterpy's order: x, x + U[k], x - U[k]."""
        u = self._sqrt_upper(self._lambda_plus_n * p, idx)
        return np.concatenate([x[:, None, :], x[:, None, :] + u, x[:, None, :] - u], axis=1)

    def _condition(self, idx: IntArray) -> None:
        """Symmetrise P of members ``idx``; eigenvalue-clip (counted) those not PD."""
        p = 0.5 * (self.P[idx] + _swap(self.P[idx]))
        ok = _stacked_cholesky(p)[1]
        for j in np.flatnonzero(~ok):  # rare branch: a covariance that is not PD
            i = idx[j]
            self.sigmas_fresh[i] = False  # the stored sigma points belong to the unrepaired P
            self._counts["covariance_repairs"][i] += 1
            log.warning(
                "BatchOrbitUKF: member %d: covariance not positive definite; clipping eigenvalues",
                i,
            )
            floor = self.config.jitter_rel * max(float(np.trace(np.abs(p[j]))) / self.n, 1e-300)
            p[j] = _clip_eigen(p[j], floor)
        self.P[idx] = p

    # ----------------------------------------------------------------- models
    def _substeps(self, dt: float) -> int:
        return max(1, math.ceil(dt / self.config.max_substep_s - 1e-9))

    def _fx(self, sig: Array, dt: float, thrust: Array, mass: Array) -> tuple[Array, Array]:
        """Propagate sigma points (M, K, n) of M members in one dynamics call; also the
        members' propagated masses (M,)."""
        t0 = time.perf_counter()
        m, k, _ = sig.shape
        flat = sig.reshape(m * k, self.n)
        states = np.empty((m * k, 7))
        states[:, :6] = flat[:, :6] * _RV_SCALE
        states[:, 6] = np.repeat(mass, k)
        fm = self.force_model
        if self._i_drag >= 0 or self._i_j2 >= 0:
            scales: dict[str, Array] = {}
            if self._i_drag >= 0:
                scales["density_scale"] = np.maximum(flat[:, self._i_drag] / PARAM_UNIT, 0.0)
            if self._i_j2 >= 0:
                scales["j2_scale"] = flat[:, self._i_j2] / PARAM_UNIT
            fm = fm.scaled(**scales)
        out_states = _propagate_rows(
            states, np.repeat(thrust, k, axis=0), dt, self._substeps(dt), fm, self.spacecraft
        )
        out = sig.copy()
        out_states = out_states.reshape(m, k, 7)
        out[..., :6] = out_states[..., :6] / _RV_SCALE
        self.timing.force_model_s += time.perf_counter() - t0
        return out, out_states[:, 0, 6].copy()

    def _process_noise(self, dt: float, thrust: Array, mass: Array) -> Array:
        """Q (M, n, n) of each member (``OrbitUKF._process_noise``, per member's thrust, mass)."""
        c = self.config
        q = np.zeros((thrust.shape[0], self.n, self.n))
        sig_t = c.thrust_sigma_frac * np.linalg.norm(thrust, axis=1) / mass
        sig2 = c.accel_sigma_mps2**2 + sig_t**2
        pp, pv, vv = sig2 * dt**4 / 4.0, sig2 * dt**3 / 2.0, sig2 * dt**2
        for k in range(3):
            q[:, k, k] = pp / DU_M**2
            q[:, k, k + 3] = q[:, k + 3, k] = pv / (DU_M * VU_MPS)
            q[:, k + 3, k + 3] = vv / VU_MPS**2
        if self._i_drag >= 0:
            q[:, self._i_drag, self._i_drag] = (PARAM_UNIT * c.drag_scale_rw) ** 2 * dt
        if self._i_j2 >= 0:
            q[:, self._i_j2, self._i_j2] = (PARAM_UNIT * c.j2_scale_rw) ** 2 * dt
        return q

    # ----------------------------------------------------------------- filter steps
    def predict(
        self,
        dt_s: float | ArrayLike,
        thrust_rtn_n: ArrayLike | None = None,
        active: ArrayLike | None = None,
    ) -> None:
        """Propagate the ``active`` members (bool (N,), default all) over ``dt_s`` (a float, or
        (N,) per member) with their applied RTN thrusts [N] (N, 3) (or one (3,); None: zero)
        held constant; each active member as ``OrbitUKF.predict``, the others untouched."""
        t0 = time.perf_counter()
        act = self._mask(active, "active")
        if np.any(act & ~self.initialised):
            raise RuntimeError("BatchOrbitUKF.predict: reset() the active members first")
        dt = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (self.n_members,))
        if not np.all(np.isfinite(dt[act]) & (dt[act] > 0)):
            raise ValueError(f"dt_s: must be finite and > 0 for active members, got {dt_s!r}")
        if thrust_rtn_n is None:
            thrust = np.zeros((self.n_members, 3))
        else:
            thrust = self._per_member(thrust_rtn_n, (3,), "thrust_rtn_n")
            if not np.all(np.isfinite(thrust[act])):
                raise ValueError("thrust_rtn_n: must be finite newtons for active members")
        # One group per distinct time step (a loop over distinct dt values, not members: one
        # iteration in lockstep).
        groups = [float(dt[0])] if np.ndim(dt_s) == 0 else np.unique(dt[act]).tolist()
        for d in groups:
            idx = np.flatnonzero(act & (dt == d))
            if idx.size:
                self._predict_members(idx, d, np.ascontiguousarray(thrust[idx]))
        self.timing.predict_s += time.perf_counter() - t0

    def _predict_members(self, idx: IntArray, dt: float, thrust: Array) -> None:
        q = self._process_noise(dt, thrust, self.mass_kg[idx])
        x_prev, p_prev = self.x[idx], self.P[idx]
        sig = self._sigma_points(x_prev, p_prev, idx)
        sig_f, mass_next = self._fx(sig, dt, thrust, self.mass_kg[idx])
        # filterpy's unscented transform: x = Wm . sigmas, P = y^T diag(Wc) y + Q.
        x = np.matmul(self.Wm, sig_f)
        y = sig_f - x[:, None, :]
        p = _swap(y) @ (self.Wc[:, None] * y) + q
        finite = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(p), axis=(1, 2))
        good, bad = np.flatnonzero(finite), np.flatnonzero(~finite)
        if good.size:
            # filterpy regenerates the sigma points from the predicted (x, P) (P before the
            # symmetrisation of the conditioning step, as in OrbitUKF).
            self.sigmas_f[idx[good]] = self._sigma_points(x[good], p[good], idx[good])
            self.sigmas_fresh[idx[good]] = True
        if bad.size:
            self._count("propagation_failures", idx[bad])
            log.warning(
                "BatchOrbitUKF: members %s: sigma points went non-finite; propagating the "
                "mean only",
                idx[bad].tolist(),
            )
            x[bad] = self._fx(x_prev[bad][:, None, :], dt, thrust[bad], self.mass_kg[idx[bad]])[0][
                :, 0
            ]
            p[bad] = p_prev[bad] + q[bad]
            self.sigmas_fresh[idx[bad]] = False
        self.x[idx], self.P[idx] = x, p
        self.mass_kg[idx] = mass_next
        self._condition(idx)
        self._age_gated_fixes(idx, dt, thrust)
        self._count("predicts", idx)

    def _age_gated_fixes(self, idx: IntArray, dt: float, thrust: Array) -> None:
        """Carry the members' stored gated fixes to the new epoch with the nominal model."""
        counts = self.fix_count[idx]
        has = counts > 0
        if not np.any(has):
            return
        mem = idx[has]
        valid = np.arange(self.config.divergence_gated_steps)[None, :] < counts[has][:, None]
        rows, cols = np.nonzero(valid)
        states = np.empty((rows.size, 7))
        states[:, :6] = self.fix_z[mem[rows], cols]
        states[:, 6] = self.mass_kg[mem[rows]]
        thrust_rows = thrust[np.flatnonzero(has)[rows]]
        out = _propagate_rows(
            states, thrust_rows, dt, self._substeps(dt), self.force_model, self.spacecraft
        )
        self.fix_z[mem[rows], cols] = out[:, :6]
        self.fix_age[mem[rows], cols] += dt

    def update(
        self,
        z: ArrayLike,
        covariance: ArrayLike,
        has_measurement: ArrayLike | None = None,
        active: ArrayLike | None = None,
    ) -> NDArray[np.str_]:
        """Fold in fixes z (N, 6) = r, v [SI] with covariances (N, 6, 6) (or one (6, 6)).

        ``has_measurement`` (bool (N,), default all): False is a dropout (``OrbitUKF.update
        (None)``); its z and covariance are not read. ``active`` (default all): inactive
        members are untouched (not even a dropout is counted). A malformed member fix
        (non-finite z or covariance, non-PD floored covariance, implausible orbit) is rejected
        and counted. Returns (N,) outcome strings (``OUTCOMES``), as ``OrbitUKF.update``.
        """
        t0 = time.perf_counter()
        try:
            return self._update(z, covariance, has_measurement, active)
        finally:
            self.timing.update_s += time.perf_counter() - t0

    def _update(
        self,
        z_in: ArrayLike,
        covariance: ArrayLike,
        has_measurement: ArrayLike | None,
        active: ArrayLike | None,
    ) -> NDArray[np.str_]:
        act = self._mask(active, "active")
        if np.any(act & ~self.initialised):
            raise RuntimeError("BatchOrbitUKF.update: reset() the active members first")
        has = self._mask(has_measurement, "has_measurement")
        outcome = np.full(self.n_members, "inactive", dtype="<U13")
        drop = act & ~has
        outcome[drop] = "dropout"
        self._count("dropouts", np.flatnonzero(drop))
        cand = np.flatnonzero(act & has)
        if cand.size == 0:
            return outcome
        z = self._per_member(z_in, (6,), "z")[cand]
        rr = self._per_member(covariance, (6, 6), "covariance")[cand]
        # validate_measurement(z, R, floor=True) and plausible_orbit_state, per member.
        finite = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(rr), axis=(1, 2))
        rr = np.where(finite[:, None, None], rr, 0.0)
        rr = 0.5 * (rr + _swap(rr)) + _R_FLOOR
        pd = _stacked_cholesky(rr)[1]
        c = self.config
        plausible = plausible_orbit_states(
            np.where(finite[:, None], z, 0.0),
            c.plausible_radius_max_m,
            c.plausible_speed_min_frac,
            c.plausible_speed_max_frac,
        )
        ok = finite & pd & plausible
        if not np.all(ok):
            rej = cand[~ok]
            outcome[rej] = "rejected"
            self._count("rejected_measurements", rej)
            log.warning(
                "BatchOrbitUKF: measurements rejected for members %s (non-finite: %s, "
                "covariance not PD: %s, implausible orbit: %s)",
                rej.tolist(),
                cand[~finite].tolist(),
                cand[finite & ~pd].tolist(),
                cand[finite & pd & ~plausible].tolist(),
            )
            cand, z, rr = cand[ok], z[ok], rr[ok]
            if cand.size == 0:
                return outcome
        zs = z / _RV_SCALE
        rs = rr / _RV_OUTER
        # Linear measurement of r, v: the unscented innovation covariance equals P_rr + R.
        y = zs - self.x[cand, :6]
        s = self.P[cand, :6, :6] + rs
        nis = (y[:, None, :] @ np.linalg.solve(s, y[:, :, None]))[:, 0, 0]
        self.last_nis[cand] = nis
        gated = nis > self.gate
        if np.any(gated):
            self._gated(cand[gated], z[gated], rr[gated], nis[gated], outcome)
        acc = ~gated
        if not np.any(acc):
            return outcome
        idx, zs, rs, nis = cand[acc], zs[acc], rs[acc], nis[acc]
        self.gated_run[idx] = 0
        self.fix_count[idx] = 0
        self._push_nis(idx, nis)
        full = self.nis_count[idx] == c.nis_window
        window = np.zeros(idx.size)
        if np.any(full):
            window[full] = self.nis_buf[idx[full]].mean(axis=1)
        diverged = full & (window > self.nis_window_limit)
        if np.any(diverged):
            for i, w in zip(idx[diverged], window[diverged], strict=True):
                log.warning(
                    "BatchOrbitUKF: member %d: divergence (window-mean NIS %.1f); "
                    "reinitialising from the measurement",
                    i,
                    w,
                )
            self._reinitialise(idx[diverged], zs[diverged], rs[diverged])
            outcome[idx[diverged]] = "reinitialised"
        keep = ~diverged
        if np.any(keep):
            self._ukf_update(idx[keep], zs[keep], rs[keep])
            outcome[idx[keep]] = "updated"
        return outcome

    def _push_nis(self, idx: IntArray, nis: Array) -> None:
        """Append to the members' NIS windows (oldest first; a full window drops its oldest)."""
        w = self.config.nis_window
        full = self.nis_count[idx] >= w
        fi = idx[full]
        self.nis_buf[fi, :-1] = self.nis_buf[fi, 1:]
        self.nis_buf[idx, np.minimum(self.nis_count[idx], w - 1)] = nis
        self.nis_count[idx] = np.minimum(self.nis_count[idx] + 1, w)

    def _gated(
        self, idx: IntArray, z: Array, rr: Array, nis: Array, outcome: NDArray[np.str_]
    ) -> None:
        """Members ``idx`` got a fix outside the gate: count, store it, and re-initialise the
        members whose run is long enough and whose run has a consistent target."""
        c = self.config
        g = c.divergence_gated_steps
        self._count("gated_measurements", idx)
        self.gated_run[idx] += 1
        log.info(
            "BatchOrbitUKF: innovations gated for members %s (NIS %s > %.1f)",
            idx.tolist(),
            np.round(nis, 1).tolist(),
            self.gate,
        )
        # Append to the run (deque of maxlen g: a full run drops its oldest fix).
        full = self.fix_count[idx] >= g
        fi = idx[full]
        self.fix_z[fi, :-1] = self.fix_z[fi, 1:]
        self.fix_r[fi, :-1] = self.fix_r[fi, 1:]
        self.fix_age[fi, :-1] = self.fix_age[fi, 1:]
        pos = np.minimum(self.fix_count[idx], g - 1)
        self.fix_z[idx, pos] = z
        self.fix_r[idx, pos] = rr
        self.fix_age[idx, pos] = 0.0
        self.fix_count[idx] = np.minimum(self.fix_count[idx] + 1, g)
        outcome[idx] = "gated"
        due = idx[self.gated_run[idx] >= g]
        if due.size == 0:
            return
        has_target, target, cov_t = self._consistent_targets(due)
        for i in due[~has_target]:
            log.warning(
                "BatchOrbitUKF: member %d: %d gated fixes in a row but no consistent majority "
                "among them (outliers): not reinitialising",
                i,
                self.gated_run[i],
            )
        if np.any(has_target):
            mem = due[has_target]
            for i in mem:
                log.warning(
                    "BatchOrbitUKF: member %d: divergence (%d gated measurements in a row); "
                    "reinitialising from the measurement",
                    i,
                    self.gated_run[i],
                )
            self._reinitialise(mem, target[has_target] / _RV_SCALE, cov_t[has_target] / _RV_OUTER)
            outcome[mem] = "reinitialised"

    def _consistent_targets(self, idx: IntArray) -> tuple[BoolArray, Array, Array]:
        """For members ``idx`` with a full run of gated fixes: whether the fixes that agree
        with their median are a majority and their mean a plausible orbit (OrbitUKF's
        ``_consistent_target``), and that mean state and covariance (SI)."""
        c = self.config
        g = c.divergence_gated_steps
        states = self.fix_z[idx]  # (M, g, 6): every slot valid once the run has g fixes
        r = self.fix_r[idx]
        age = self.fix_age[idx]
        all_finite = np.all(np.isfinite(states), axis=(1, 2))
        states = np.where(all_finite[:, None, None], states, 0.0)
        med = np.median(states, axis=1)
        cov = r.copy()
        # A fix carried over `age` seconds has its velocity error spread into position.
        var_v = np.mean(np.diagonal(r, axis1=2, axis2=3)[..., 3:], axis=-1)
        grow = var_v * age * age
        for k in range(3):
            cov[:, :, k, k] += grow
        d = (states - med[:, None, :]) / _RV_SCALE
        cov_c = cov / _RV_OUTER
        m2 = (d[..., None, :] @ np.linalg.solve(cov_c, d[..., None]))[..., 0, 0]
        agree = m2 <= self.gate
        n_ok = agree.sum(axis=1)
        majority = all_finite & (n_ok >= g // 2 + 1)
        denom = np.maximum(n_ok, 1)[:, None]
        target = np.where(agree[..., None], states, 0.0).sum(axis=1) / denom
        cov_t = np.where(agree[..., None, None], r, 0.0).sum(axis=1) / denom[..., None]
        plausible = plausible_orbit_states(
            target, c.plausible_radius_max_m, c.plausible_speed_min_frac, c.plausible_speed_max_frac
        )
        return majority & plausible, target, cov_t

    def _reinitialise(self, idx: IntArray, zs: Array, rs: Array) -> None:
        """Restart members ``idx`` from (canonical) fixes zs (M, 6), rs (M, 6, 6)."""
        c = self.config
        self._count("reinitialisations", idx)
        self.x[idx, :6] = zs
        p = np.zeros((idx.size, self.n, self.n))
        p[:, :6, :6] = c.reinit_inflation * rs
        # Scale factors keep their estimate but get their prior uncertainty back.
        if self._i_drag >= 0:
            p[:, self._i_drag, self._i_drag] = (PARAM_UNIT * c.drag_scale_sigma0) ** 2
        if self._i_j2 >= 0:
            p[:, self._i_j2, self._i_j2] = (PARAM_UNIT * c.j2_scale_sigma0) ** 2
        self.P[idx] = p
        self.nis_count[idx] = 0
        self.gated_run[idx] = 0
        self.fix_count[idx] = 0
        self.sigmas_fresh[idx] = False

    def _ukf_update(self, idx: IntArray, zs: Array, rs: Array) -> None:
        """filterpy's ``UnscentedKalmanFilter.update`` (h(x) = r, v) for members ``idx``."""
        sig = self.sigmas_f[idx]
        stale = ~self.sigmas_fresh[idx]
        if np.any(stale):
            sig[stale] = self._sigma_points(self.x[idx[stale]], self.P[idx[stale]], idx[stale])
        x = self.x[idx]
        sh = sig[..., :6]
        zp = np.matmul(self.Wm, sh)
        dz = sh - zp[:, None, :]
        s = _swap(dz) @ (self.Wc[:, None] * dz) + rs
        si = np.linalg.inv(s)
        pxz = _swap((sig - x[:, None, :]) * self.Wc[:, None]) @ dz
        gain = pxz @ si
        self.x[idx] = x + (gain @ (zs - zp)[:, :, None])[:, :, 0]
        self.P[idx] = self.P[idx] - gain @ (s @ _swap(gain))
        self.sigmas_f[idx] = sig
        self.sigmas_fresh[idx] = False
        self._condition(idx)
        self._count("updates", idx)


def stack_own_measurements(
    measurements: Sequence[Any], dim: int = 6
) -> tuple[Array, Array, BoolArray]:
    """(z (N, 6), R (N, 6, 6), has (N,)) from N per-member own measurements in any form
    ``Navigator.step`` accepts (``OwnMeasurement``, ``(z, R)``, None): None is a dropout; a
    malformed entry (wrong shape, not numeric, no covariance) becomes NaN, so the filter
    rejects and counts it as ``OrbitUKF`` does."""
    n = len(measurements)
    z = np.full((n, dim), np.nan)
    r = np.full((n, dim, dim), np.nan)
    has = np.zeros(n, dtype=bool)
    for i, m in enumerate(measurements):  # input marshalling, not filter arithmetic
        if m is None:
            continue
        has[i] = True
        if hasattr(m, "z") and hasattr(m, "covariance"):
            zi, ri = m.z, m.covariance
        elif isinstance(m, tuple) and len(m) == 2:
            zi, ri = m
        else:
            continue
        try:
            za = np.asarray(zi, dtype=np.float64)
            ra = None if ri is None else np.asarray(ri, dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if za.shape == (dim,) and ra is not None and ra.shape == (dim, dim):
            z[i], r[i] = za, ra
    return z, r, has
