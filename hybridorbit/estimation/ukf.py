"""Own-state unscented Kalman filter on filterpy, with one batched dynamics call per predict.

``OrbitUKF`` wraps filterpy's ``UnscentedKalmanFilter`` and ``MerweScaledSigmaPoints`` (not a
rewrite): a thin subclass, ``BatchedUnscentedKalmanFilter``, overrides only the sigma-point
propagation (all 2n+1 points through one ``hybridorbit.astro.dynamics.propagate`` call instead of
one Python call each) and the cross covariance (one matrix product instead of a loop). The
filter's state is r, v, optionally augmented with a drag (density) scale and a J2 scale that are
estimated online (random walks): the lightweight adaptation the paper's discussion asks for.

Numerical choices, and why:

- Canonical units inside (Bate, Mueller & White 1971 ch. 1: DU = R_E, TU = sqrt(R_E^3/mu),
  VU = DU/TU ~ 7.9 km/s). A GNSS-level covariance (10 m, 0.05 m/s) is then diag(2.5e-12,
  4e-11): position and velocity blocks within a factor 20 of each other, where in SI they are 4e4
  apart. Scale parameters are carried as PARAM_UNIT * k (PARAM_UNIT = 1e-5) so their variance
  (0.3^2 * 1e-10) sits in the same decade.
- alpha = 1, beta = 2, kappa = 0 (Julier/Merwe scaled points with lambda = 0): every mean weight
  is >= 0 and the covariance weights are all positive (W0c = 2), so the predicted P is a positive
  combination of outer products plus Q, PD by construction. A small alpha (1e-3) gives W0 ~ -1e6
  and cancellation of huge weighted terms, which is what makes filterpy's Cholesky fail within
  tens of steps. Nonlinearity at the sigma spread (sqrt(n) sigma ~ 25 m against a 6900 km orbit)
  is negligible, so the wide spread costs nothing in accuracy.
- Process noise Q: discrete white-noise acceleration (a random acceleration held over each
  step, Bar-Shalom et al. 2001 eq. 6.3.2-4), sigma_a = 1e-6 m/s^2 per axis by default. Drag at
  500 km is ~2e-7 m/s^2 and a 50% density error ~1e-7; the one-step RK4 process model adds an
  equivalent 7e-8. The truth family here (J2 + exponential drag with scale factors) has no other
  unmodelled force, and the scale factors are states, so 1e-6 leaves a 10x margin; it also keeps
  the density scale observable: over one day against a density x1.5 truth it reaches
  1.39 +- 0.08 with sigma_a = 1e-7, 1.34 +- 0.13 with 1e-6, but stays at 1.03 +- 0.29 with 1e-5
  (Q swamps the drag signal). A real mission with unmodelled harmonics (~1e-5 m/s^2 from
  tesserals) should raise it.
  Note: a J2 x1.2 truth is a 2.4e-3 m/s^2 mismatch, far larger, which no reasonable Q covers
  (measured: 44 m RMS and ~30 reinitialisations per 2 orbits without augmentation): the J2 and
  density scales are therefore estimated by default (n = 8, 17 sigma points), and the J2 x1.2
  set then gives ~4 m RMS.
  Thrust execution error enters the same way with sigma = thrust_sigma_frac |F| / m per axis.
  With a truth exactly equal to the nominal model this Q is conservative (NEES below 6, see
  benchmarks/results/estimation.md); the consistency tests inject the modelled accelerations.
- The process model takes one RK4 step per 30 s control period (``max_substep_s``): its
  difference from the truth's three 10 s substeps acts like a 7e-8 m/s^2 acceleration, far
  inside Q, and it makes the force model 3x cheaper.
- After every predict and update P is symmetrised and checked; the sigma-point square root
  retries with growing diagonal jitter when the Cholesky factorisation fails (counted), and an
  eigenvalue clip repairs P as a last resort (counted).
- Measurements are validated (shape, finite, PD covariance) and rejected with a counted, logged
  skip; an innovation outside the chi-square gate is not folded in; a run of gated innovations or a
  window-mean NIS far above its chi-square band declares divergence and reinitialises the filter
  from the measurement (counted).
- A fix must also be a plausible orbit state (``plausible_orbit_state``): radius between the
  Earth's surface and ``UKFConfig.plausible_radius_max_m`` (5e7 m, beyond GEO), speed between
  0.5 x circular and 1.2 x escape speed at that radius. An all-zero fix (r = 0) is rejected and
  counted (``rejected_measurements``) rather than becoming a state whose next predict divides
  by zero.
- Re-initialisation after a run of gated fixes is robust to outliers: the fixes of the run are
  propagated with the nominal model to the current epoch and the target is the mean of those
  that agree with their component-wise median (Mahalanobis distance inside the gate, with the
  position variance grown by the velocity variance times the age), and only if they are a
  majority. A run of random outliers has no consistent majority and re-initialises nothing; a
  real divergence (the fixes agree, the filter does not) still does.
- Measurement covariance floor: every fix's covariance has diag(0.1 m, 1e-4 m/s)^2 added
  (``MEAS_POSITION_SIGMA_FLOOR_M``, ``MEAS_VELOCITY_SIGMA_FLOOR_MPS``; also for debris tracks).
  A noise-free sensor reports R = 0, which is singular: without the floor every fix is rejected
  and navigation is off. The floor is 1e-4 of the GNSS variances (10 m, 0.05 m/s), so it changes
  nothing else; an indefinite covariance stays indefinite and is still rejected.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from hybridorbit.astro.constants import MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate

Array = NDArray[np.float64]

log = logging.getLogger(__name__)

__all__ = [
    "DU_M",
    "MEAS_POSITION_SIGMA_FLOOR_M",
    "MEAS_VELOCITY_SIGMA_FLOOR_MPS",
    "PARAM_UNIT",
    "VU_MPS",
    "BatchedUnscentedKalmanFilter",
    "OrbitUKF",
    "UKFConfig",
    "UKFCounters",
    "plausible_orbit_state",
    "validate_measurement",
]

DU_M: float = R_EARTH
"""Canonical distance unit [m] (filter-internal)."""
TU_S: float = math.sqrt(R_EARTH**3 / MU_EARTH)
"""Canonical time unit [s] (~806.8 s)."""
VU_MPS: float = DU_M / TU_S
"""Canonical speed unit [m/s] (~7905 m/s)."""
PARAM_UNIT: float = 1e-5
"""Filter-internal unit of an estimated scale factor: x_filter = PARAM_UNIT * k."""

_RV_SCALE = np.array([DU_M] * 3 + [VU_MPS] * 3)

MEAS_POSITION_SIGMA_FLOOR_M: float = 0.1
"""Floor of the measurement position noise [m] per axis, added in quadrature to every fix."""
MEAS_VELOCITY_SIGMA_FLOOR_MPS: float = 1e-4
"""Floor of the measurement velocity noise [m/s] per axis, added in quadrature to every fix."""
_R_FLOOR = np.diag([MEAS_POSITION_SIGMA_FLOOR_M**2] * 3 + [MEAS_VELOCITY_SIGMA_FLOOR_MPS**2] * 3)


@dataclass(frozen=True)
class UKFConfig:
    """Tuning of the own-state UKF (see the module docstring for the reasons)."""

    alpha: float = 1.0
    """Sigma-point spread (Merwe scaled points); 1 keeps every covariance weight positive."""
    beta: float = 2.0
    """Prior-distribution parameter (2 is optimal for Gaussians)."""
    kappa: float = 0.0
    """Secondary scaling; 0 with alpha = 1 gives lambda = 0 (no negative weights)."""
    accel_sigma_mps2: float = 1e-6
    """RMS unmodelled acceleration per axis [m/s^2], held over a step (DWNA model)."""
    thrust_sigma_frac: float = 0.01
    """Thrust execution error per axis as a fraction of |F| (piecewise-constant acceleration)."""
    gate_probability: float = 1e-6
    """False-alarm probability of the per-measurement chi-square gate (6 dof)."""
    divergence_gated_steps: int = 5
    """Consecutive gated measurements that declare divergence (then reinitialise)."""
    nis_window: int = 20
    """Length of the moving NIS window of the divergence monitor [updates]."""
    nis_window_probability: float = 1e-5
    """False-alarm probability of the window-mean NIS test (chi-square, 6 * nis_window dof)."""
    reinit_inflation: float = 1.0
    """Reinitialised covariance = reinit_inflation * measurement covariance."""
    jitter_rel: float = 1e-12
    """First diagonal jitter on a failed Cholesky, relative to the mean diagonal."""
    max_cholesky_retries: int = 8
    """Jitter retries (x10 each) before an eigenvalue clip."""
    max_substep_s: float = 30.0
    """Longest RK4 substep of the process model [s]; one 30 s step differs from three 10 s
    steps by 2.3 mm and 2.2e-6 m/s (measured at 500 km), an equivalent model error of
    ~7e-8 m/s^2, two orders below the Q acceleration, at a third of the cost."""
    estimate_drag_scale: bool = True
    """Augment the state with the density scale factor (random walk)."""
    drag_scale_sigma0: float = 0.3
    """Initial 1-sigma of the density scale [-]."""
    drag_scale_rw: float = 1e-6
    """Random-walk intensity of the density scale [1/sqrt(s)]."""
    estimate_j2_scale: bool = True
    """Augment the state with the J2 scale factor (random walk); the J2 x1.2 set needs it."""
    j2_scale_sigma0: float = 0.3
    """Initial 1-sigma of the J2 scale [-]."""
    j2_scale_rw: float = 1e-6
    """Random-walk intensity of the J2 scale [1/sqrt(s)]."""
    plausible_radius_max_m: float = 5.0e7
    """Largest plausible radius of a fix [m] (beyond GEO); the smallest is the Earth's radius."""
    plausible_speed_min_frac: float = 0.5
    """Smallest plausible speed of a fix, as a fraction of the circular speed at its radius."""
    plausible_speed_max_frac: float = 1.2
    """Largest plausible speed of a fix, as a multiple of the escape speed at its radius."""

    def __post_init__(self) -> None:
        positive = (
            "alpha",
            "max_substep_s",
            "reinit_inflation",
            "jitter_rel",
            "drag_scale_sigma0",
            "j2_scale_sigma0",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"UKFConfig.{name}: must be finite and > 0, got {value}")
        for name in ("beta", "accel_sigma_mps2", "thrust_sigma_frac", "drag_scale_rw"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"UKFConfig.{name}: must be finite and >= 0, got {value}")
        if not self.j2_scale_rw >= 0:
            raise ValueError(f"UKFConfig.j2_scale_rw: must be >= 0, got {self.j2_scale_rw}")
        r_max = self.plausible_radius_max_m
        if not (math.isfinite(r_max) and r_max > R_EARTH):
            raise ValueError(
                f"UKFConfig.plausible_radius_max_m: must be finite and > {R_EARTH} m, got {r_max}"
            )
        lo, hi = self.plausible_speed_min_frac, self.plausible_speed_max_frac
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo and hi > 0.0):
            raise ValueError(
                "UKFConfig.plausible_speed_min_frac / plausible_speed_max_frac: must be finite, "
                f">= 0 and > 0, got {lo}, {hi}"
            )
        for name in ("gate_probability", "nis_window_probability"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f"UKFConfig.{name}: must lie in (0, 1), got {value}")
        for name in ("divergence_gated_steps", "nis_window", "max_cholesky_retries"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"UKFConfig.{name}: must be an integer >= 1, got {value}")

    @property
    def n_states(self) -> int:
        """Filter dimension: 6 plus one per estimated scale factor."""
        return 6 + int(self.estimate_drag_scale) + int(self.estimate_j2_scale)


@dataclass
class EventCounts:
    """Base of the filters' event-count records (dataclasses of int fields)."""

    def as_dict(self) -> dict[str, int]:
        """Counts as a plain dict (for logs and result records)."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


@dataclass
class UKFCounters(EventCounts):
    """Event counts of one filter run (mutable; reset with the filter)."""

    predicts: int = 0
    """Predict steps."""
    updates: int = 0
    """Measurements folded in."""
    dropouts: int = 0
    """Epochs without a measurement (update skipped)."""
    rejected_measurements: int = 0
    """Malformed measurements (NaN, wrong shape, non-PD covariance) skipped."""
    gated_measurements: int = 0
    """Measurements outside the chi-square gate, not folded in."""
    cholesky_retries: int = 0
    """Jittered Cholesky retries in the sigma-point square root."""
    covariance_repairs: int = 0
    """Eigenvalue clips of a non-PD covariance."""
    reinitialisations: int = 0
    """Divergence declared and the filter reinitialised from a measurement."""
    propagation_failures: int = 0
    """Predicts whose sigma points went non-finite (mean-only fallback)."""


class BatchedUnscentedKalmanFilter(UnscentedKalmanFilter):
    """filterpy's UKF with one batched process-model call for all sigma points.

    ``fx_batch(sigmas (2n+1, n), dt, **fx_args) -> (2n+1, n)`` replaces filterpy's loop over
    ``fx(sigma, dt)``; everything else (weights, unscented transform, gain, update) is filterpy's.
    """

    def __init__(self, dim_x: int, dim_z: int, dt: float, hx: Any, fx_batch: Any, points: Any):
        super().__init__(dim_x, dim_z, dt, hx=hx, fx=None, points=points)
        self.fx_batch = fx_batch

    def compute_process_sigmas(self, dt: float, fx: Any = None, **fx_args: Any) -> None:
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = self.fx_batch(sigmas, dt, **fx_args)

    def cross_variance(self, x: Array, z: Array, sigmas_f: Array, sigmas_h: Array) -> Array:
        # Same sum as filterpy's loop (residuals are plain subtraction here), as one product.
        return ((sigmas_f - x) * self.Wc[:, None]).T @ (sigmas_h - z)


def _is_pd(m: Array) -> bool:
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        return False
    return True


def plausible_orbit_state(
    z: ArrayLike,
    radius_max_m: float = 5.0e7,
    speed_min_frac: float = 0.5,
    speed_max_frac: float = 1.2,
) -> str | None:
    """None when the state (6,) = r [m], v [m/s] can be an Earth orbit, else the reason.

    Plausible: R_EARTH <= |r| <= radius_max_m and speed_min_frac sqrt(mu/|r|) <= |v| <=
    speed_max_frac sqrt(2 mu/|r|) (a fraction of circular speed up to a margin over escape).
    """
    zz = np.asarray(z, dtype=np.float64).reshape(-1)
    r = float(np.linalg.norm(zz[:3]))
    if not (R_EARTH <= r <= radius_max_m):
        return f"implausible radius {r:.6g} m (allowed {R_EARTH:.6g} to {radius_max_m:.6g} m)"
    v = float(np.linalg.norm(zz[3:6]))
    lo = speed_min_frac * math.sqrt(MU_EARTH / r)
    hi = speed_max_frac * math.sqrt(2.0 * MU_EARTH / r)
    if not (lo <= v <= hi):
        return f"implausible speed {v:.6g} m/s at radius {r:.6g} m (allowed {lo:.6g} to {hi:.6g})"
    return None


def validate_measurement(
    z: ArrayLike, covariance: ArrayLike, dim: int = 6, floor: bool = False
) -> tuple[Array, Array] | str:
    """(z, R) as float arrays when well-formed, else a reason string (never raises).

    With ``floor`` (the filters' measurement model) R gets diag(0.1 m, 1e-4 m/s)^2 added before
    the definiteness check, so a noise-free sensor's R = 0 is usable; see the module docstring.
    """
    try:
        zz = np.asarray(z, dtype=np.float64)
        rr = np.asarray(covariance, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        return f"not numeric ({exc})"
    if zz.shape != (dim,):
        return f"z shape {zz.shape}, expected ({dim},)"
    if rr.shape != (dim, dim):
        return f"covariance shape {rr.shape}, expected ({dim}, {dim})"
    if not np.all(np.isfinite(zz)):
        return "z not finite"
    if not np.all(np.isfinite(rr)):
        return "covariance not finite"
    rr = 0.5 * (rr + rr.T)
    if floor and dim == 6:
        rr = rr + _R_FLOOR
    if not _is_pd(rr):
        return "covariance not positive definite"
    return zz, rr


@dataclass
class _Timing:
    force_model_s: float = 0.0
    predict_s: float = 0.0
    update_s: float = 0.0


class OrbitUKF:
    """Own-state UKF: r, v (+ optional density and J2 scales), SI at the interface.

    :param config: filter tuning.
    :param force_model: NOMINAL force model of the process model (the truth may differ).
    :param spacecraft: spacecraft parameters (drag area, Cd, Isp, dry mass).
    """

    def __init__(
        self,
        config: UKFConfig | None = None,
        force_model: ForceModel | None = None,
        spacecraft: Spacecraft | None = None,
    ) -> None:
        self.config = config or UKFConfig()
        self.force_model = force_model or ForceModel()
        self.spacecraft = spacecraft or Spacecraft()
        c = self.config
        self.n = c.n_states
        self._i_drag = 6 if c.estimate_drag_scale else -1
        self._i_j2 = 6 + int(c.estimate_drag_scale) if c.estimate_j2_scale else -1
        self._scale = np.ones(self.n)
        self._scale[:6] = _RV_SCALE
        self.points = MerweScaledSigmaPoints(
            self.n, alpha=c.alpha, beta=c.beta, kappa=c.kappa, sqrt_method=self._sqrt
        )
        self.kf = BatchedUnscentedKalmanFilter(
            dim_x=self.n,
            dim_z=6,
            dt=30.0,
            hx=self._hx,
            fx_batch=self._fx_batch,
            points=self.points,
        )
        self.kf.msqrt = self._sqrt
        self.gate = float(chi2.ppf(1.0 - c.gate_probability, 6))
        self.nis_window_limit = float(
            chi2.ppf(1.0 - c.nis_window_probability, 6 * c.nis_window) / c.nis_window
        )
        self.counters = UKFCounters()
        self.timing = _Timing()
        self.mass_kg = self.spacecraft.wet_mass_kg
        self.last_nis = float("nan")
        self._nis: deque[float] = deque(maxlen=c.nis_window)
        self._gated_run = 0
        # The gated fixes of the current run, SI, propagated along with the filter: (state (6,),
        # covariance (6, 6), age [s]); the candidates of a robust re-initialisation.
        self._gated_fixes: deque[tuple[Array, Array, float]] = deque(
            maxlen=c.divergence_gated_steps
        )
        self._sigmas_fresh = False
        self._initialised = False

    # ----------------------------------------------------------------- set-up and read-out
    def reset(self, state: ArrayLike, covariance: ArrayLike) -> None:
        """Start from an estimate (7,) = r, v, mass [SI] and its r, v covariance (6, 6)."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        p = np.asarray(covariance, dtype=np.float64)
        if s.shape != (7,) or not np.all(np.isfinite(s)) or not s[6] > 0:
            raise ValueError(f"state: expected finite (7,) = r, v, mass > 0, got {s}")
        checked = validate_measurement(s[:6], p)
        if isinstance(checked, str):
            raise ValueError(f"covariance: {checked}")
        c = self.config
        x = np.zeros(self.n)
        x[:6] = s[:6] / _RV_SCALE
        big_p = np.zeros((self.n, self.n))
        big_p[:6, :6] = checked[1] / np.outer(_RV_SCALE, _RV_SCALE)
        if self._i_drag >= 0:
            x[self._i_drag] = PARAM_UNIT * float(np.mean(self.force_model.density_scale))
            big_p[self._i_drag, self._i_drag] = (PARAM_UNIT * c.drag_scale_sigma0) ** 2
        if self._i_j2 >= 0:
            x[self._i_j2] = PARAM_UNIT * float(np.mean(self.force_model.j2_scale))
            big_p[self._i_j2, self._i_j2] = (PARAM_UNIT * c.j2_scale_sigma0) ** 2
        self.kf.x = x
        self.kf.P = big_p
        self.mass_kg = float(s[6])
        self.counters = UKFCounters()
        self.timing = _Timing()
        self._nis.clear()
        self._gated_run = 0
        self._gated_fixes.clear()
        self.last_nis = float("nan")
        self._sigmas_fresh = False
        self._initialised = True

    @property
    def state(self) -> Array:
        """Estimated state (7,) = r m, v m/s, mass kg (ECI)."""
        out = np.empty(7)
        out[:6] = self.kf.x[:6] * _RV_SCALE
        out[6] = self.mass_kg
        return out

    @property
    def covariance(self) -> Array:
        """Covariance of r, v (6, 6) [SI]."""
        return np.asarray(self.kf.P[:6, :6] * np.outer(_RV_SCALE, _RV_SCALE))

    @property
    def drag_scale(self) -> tuple[float, float]:
        """(estimate, 1-sigma) of the density scale; the nominal value and 0 if not estimated."""
        return self._scale_factor(self._i_drag, self.force_model.density_scale)

    @property
    def j2_scale(self) -> tuple[float, float]:
        """(estimate, 1-sigma) of the J2 scale; the nominal value and 0 if not estimated."""
        return self._scale_factor(self._i_j2, self.force_model.j2_scale)

    def _scale_factor(self, i: int, nominal: ArrayLike) -> tuple[float, float]:
        """(estimate, 1-sigma) of the scale factor at state index i (< 0: not estimated, the
        mean of ``nominal`` and 0)."""
        if i < 0:
            return float(np.mean(np.asarray(nominal, dtype=np.float64))), 0.0
        return self.kf.x[i] / PARAM_UNIT, math.sqrt(max(self.kf.P[i, i], 0.0)) / PARAM_UNIT

    # ----------------------------------------------------------------- numerical guards
    def _sqrt(self, m: Array) -> Array:
        """Upper Cholesky factor U (U^T U = m) as filterpy wants, with jittered retries."""
        try:
            return np.asarray(np.linalg.cholesky(m).T, dtype=np.float64)
        except np.linalg.LinAlgError:
            pass
        sym = 0.5 * (m + m.T)
        jitter = self.config.jitter_rel * max(float(np.trace(sym)) / sym.shape[0], 1e-300)
        eye = np.eye(sym.shape[0])
        for _ in range(self.config.max_cholesky_retries):
            self.counters.cholesky_retries += 1
            try:
                return np.asarray(np.linalg.cholesky(sym + jitter * eye).T, dtype=np.float64)
            except np.linalg.LinAlgError:
                jitter *= 10.0
        self.counters.covariance_repairs += 1
        log.warning("OrbitUKF: Cholesky failed after retries; clipping eigenvalues")
        return np.asarray(np.linalg.cholesky(self._clip_eigen(sym, jitter)).T, dtype=np.float64)

    @staticmethod
    def _clip_eigen(m: Array, floor: float) -> Array:
        w, v = np.linalg.eigh(m)
        return np.asarray((v * np.maximum(w, floor)) @ v.T)

    def _condition(self) -> None:
        """Symmetrise P; repair it (eigenvalue clip, counted) when it is not PD."""
        p = 0.5 * (self.kf.P + self.kf.P.T)
        if not _is_pd(p):
            self._sigmas_fresh = False  # the stored sigma points belong to the unrepaired P
            self.counters.covariance_repairs += 1
            log.warning("OrbitUKF: covariance not positive definite; clipping eigenvalues")
            floor = self.config.jitter_rel * max(float(np.trace(np.abs(p))) / self.n, 1e-300)
            p = self._clip_eigen(p, floor)
        self.kf.P = p

    # ----------------------------------------------------------------- models
    @staticmethod
    def _hx(x: Array) -> Array:
        return x[:6]

    def _fx_batch(self, sigmas: Array, dt: float, thrust_rtn_n: Array) -> Array:
        """Propagate all sigma points at once through the nominal dynamics (SI inside)."""
        t0 = time.perf_counter()
        m = sigmas.shape[0]
        states = np.empty((m, 7))
        states[:, :6] = sigmas[:, :6] * _RV_SCALE
        states[:, 6] = self.mass_kg
        fm = self.force_model
        if self._i_drag >= 0 or self._i_j2 >= 0:
            scales: dict[str, Array] = {}
            if self._i_drag >= 0:
                # A negative density has no meaning; the clip only touches far-tail sigma points.
                scales["density_scale"] = np.maximum(sigmas[:, self._i_drag] / PARAM_UNIT, 0.0)
            if self._i_j2 >= 0:
                scales["j2_scale"] = sigmas[:, self._i_j2] / PARAM_UNIT
            fm = fm.scaled(**scales)
        substeps = max(1, math.ceil(dt / self.config.max_substep_s - 1e-9))
        thrust = np.broadcast_to(thrust_rtn_n, (m, 3))
        out_states = propagate(states, thrust, dt, substeps, fm, self.spacecraft, check=False)
        out = sigmas.copy()
        out[:, :6] = out_states[:, :6] / _RV_SCALE
        self._mass_next = float(out_states[0, 6])
        self.timing.force_model_s += time.perf_counter() - t0
        return out

    def _process_noise(self, dt: float, thrust_rtn_n: Array) -> Array:
        c = self.config
        q = np.zeros((self.n, self.n))
        # Unmodelled and thrust-execution accelerations as piecewise-constant accelerations
        # over the step, independent between steps (DWNA, Bar-Shalom eq. 6.3.2-4):
        # Q = sigma^2 [dt^4/4, dt^3/2; dt^3/2, dt^2] per axis.
        sig_t = c.thrust_sigma_frac * float(np.linalg.norm(thrust_rtn_n)) / self.mass_kg
        sig2 = c.accel_sigma_mps2**2 + sig_t**2
        pp, pv, vv = sig2 * dt**4 / 4.0, sig2 * dt**3 / 2.0, sig2 * dt**2
        for k in range(3):
            q[k, k] = pp / DU_M**2
            q[k, k + 3] = q[k + 3, k] = pv / (DU_M * VU_MPS)
            q[k + 3, k + 3] = vv / VU_MPS**2
        if self._i_drag >= 0:
            q[self._i_drag, self._i_drag] = (PARAM_UNIT * c.drag_scale_rw) ** 2 * dt
        if self._i_j2 >= 0:
            q[self._i_j2, self._i_j2] = (PARAM_UNIT * c.j2_scale_rw) ** 2 * dt
        return q

    # ----------------------------------------------------------------- filter steps
    def predict(self, dt_s: float, thrust_rtn_n: ArrayLike | None = None) -> None:
        """Propagate the estimate over ``dt_s`` with the applied RTN thrust [N] held constant."""
        if not self._initialised:
            raise RuntimeError("OrbitUKF.predict: call reset() first")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s: must be finite and > 0, got {dt_s}")
        thrust = np.zeros(3) if thrust_rtn_n is None else np.asarray(thrust_rtn_n, float)
        if thrust.shape != (3,) or not np.all(np.isfinite(thrust)):
            raise ValueError(f"thrust_rtn_n: expected finite (3,) newtons, got {thrust}")
        t0 = time.perf_counter()
        self.kf.Q = self._process_noise(dt_s, thrust)
        x_prev, p_prev = self.kf.x.copy(), self.kf.P.copy()
        self.kf.predict(dt=dt_s, thrust_rtn_n=thrust)
        if not (np.all(np.isfinite(self.kf.x)) and np.all(np.isfinite(self.kf.P))):
            self.counters.propagation_failures += 1
            log.warning("OrbitUKF: sigma points went non-finite; propagating the mean only")
            self.kf.x = self._fx_batch(x_prev[None, :], dt_s, thrust)[0]
            self.kf.P = p_prev + self.kf.Q
            self._sigmas_fresh = False
        else:
            self._sigmas_fresh = True
        self.mass_kg = self._mass_next
        self._condition()
        if self._gated_fixes:
            self._age_gated_fixes(dt_s, thrust)
        self.counters.predicts += 1
        self.timing.predict_s += time.perf_counter() - t0

    def update(self, z: ArrayLike | None, covariance: ArrayLike | None = None) -> str:
        """Fold in a fix z (6,) = r, v [SI] with covariance (6, 6).

        Returns what happened: "dropout" (z is None), "rejected" (malformed), "gated" (outside
        the chi-square gate, not used), "reinitialised" (divergence declared) or "updated".
        """
        t0 = time.perf_counter()
        try:
            return self._update(z, covariance)
        finally:
            self.timing.update_s += time.perf_counter() - t0

    def _update(self, z: ArrayLike | None, covariance: ArrayLike | None) -> str:
        if not self._initialised:
            raise RuntimeError("OrbitUKF.update: call reset() first")
        if z is None:
            self.counters.dropouts += 1
            return "dropout"
        if covariance is None:
            self.counters.rejected_measurements += 1
            log.warning("OrbitUKF: measurement rejected: no covariance")
            return "rejected"
        checked = validate_measurement(z, covariance, floor=True)
        if not isinstance(checked, str):
            c = self.config
            why = plausible_orbit_state(
                checked[0],
                c.plausible_radius_max_m,
                c.plausible_speed_min_frac,
                c.plausible_speed_max_frac,
            )
            checked = checked if why is None else why
        if isinstance(checked, str):
            self.counters.rejected_measurements += 1
            log.warning("OrbitUKF: measurement rejected: %s", checked)
            return "rejected"
        zs = checked[0] / _RV_SCALE
        rs = checked[1] / np.outer(_RV_SCALE, _RV_SCALE)
        # Linear measurement of r, v: the unscented innovation covariance equals P_rr + R.
        y = zs - self.kf.x[:6]
        s = self.kf.P[:6, :6] + rs
        nis = float(y @ np.linalg.solve(s, y))
        self.last_nis = nis
        if nis > self.gate:
            self.counters.gated_measurements += 1
            self._gated_run += 1
            log.info("OrbitUKF: innovation gated (NIS %.1f > %.1f)", nis, self.gate)
            self._gated_fixes.append((checked[0], checked[1], 0.0))
            if self._gated_run >= self.config.divergence_gated_steps:
                target = self._consistent_target()
                if target is None:
                    log.warning(
                        "OrbitUKF: %d gated fixes in a row but no consistent majority among "
                        "them (outliers): not reinitialising",
                        self._gated_run,
                    )
                    return "gated"
                self._reinitialise(
                    target[0] / _RV_SCALE,
                    target[1] / np.outer(_RV_SCALE, _RV_SCALE),
                    f"{self._gated_run} gated measurements in a row",
                )
                return "reinitialised"
            return "gated"
        self._gated_run = 0
        self._gated_fixes.clear()
        self._nis.append(nis)
        if len(self._nis) == self._nis.maxlen and np.mean(self._nis) > self.nis_window_limit:
            self._reinitialise(zs, rs, f"window-mean NIS {np.mean(self._nis):.1f}")
            return "reinitialised"
        if not self._sigmas_fresh:
            self.kf.sigmas_f = self.points.sigma_points(self.kf.x, self.kf.P)
        self.kf.update(zs, R=rs)
        self._sigmas_fresh = False
        self._condition()
        self.counters.updates += 1
        return "updated"

    def _age_gated_fixes(self, dt_s: float, thrust: Array) -> None:
        """Carry the stored gated fixes to the new epoch with the nominal model."""
        n = len(self._gated_fixes)
        states = np.empty((n, 7))
        states[:, :6] = [f[0] for f in self._gated_fixes]
        states[:, 6] = self.mass_kg
        substeps = max(1, math.ceil(dt_s / self.config.max_substep_s - 1e-9))
        out = propagate(
            states,
            np.broadcast_to(thrust, (n, 3)),
            dt_s,
            substeps,
            self.force_model,
            self.spacecraft,
            check=False,
        )
        aged = [(out[i, :6], f[1], f[2] + dt_s) for i, f in enumerate(self._gated_fixes)]
        self._gated_fixes.clear()
        self._gated_fixes.extend(aged)

    def _consistent_target(self) -> tuple[Array, Array] | None:
        """Mean state and covariance (SI) of the gated fixes that agree with their median, if
        they are a majority and a plausible orbit; None otherwise (see the module docstring)."""
        states = np.array([f[0] for f in self._gated_fixes])
        if not np.all(np.isfinite(states)):
            return None
        med = np.median(states, axis=0)
        ok = np.zeros(len(states), dtype=bool)
        for i, (z, r, age) in enumerate(self._gated_fixes):
            cov = r.copy()
            # A fix carried over `age` seconds has its velocity error spread into position.
            var_v = float(np.mean(np.diag(r)[3:]))
            cov[:3, :3] += np.eye(3) * var_v * age * age
            d = (z - med) / _RV_SCALE
            cov_c = cov / np.outer(_RV_SCALE, _RV_SCALE)
            ok[i] = float(d @ np.linalg.solve(cov_c, d)) <= self.gate
        if int(ok.sum()) < len(states) // 2 + 1:
            return None
        target = states[ok].mean(axis=0)
        c = self.config
        if plausible_orbit_state(
            target, c.plausible_radius_max_m, c.plausible_speed_min_frac, c.plausible_speed_max_frac
        ):
            return None
        cov_t = np.mean([self._gated_fixes[i][1] for i in np.flatnonzero(ok)], axis=0)
        return target, cov_t

    def _reinitialise(self, zs: Array, rs: Array, reason: str) -> None:
        self.counters.reinitialisations += 1
        log.warning("OrbitUKF: divergence (%s); reinitialising from the measurement", reason)
        x = self.kf.x.copy()
        x[:6] = zs
        p = np.zeros((self.n, self.n))
        p[:6, :6] = self.config.reinit_inflation * rs
        # Scale factors keep their estimate but get their prior uncertainty back.
        c = self.config
        if self._i_drag >= 0:
            p[self._i_drag, self._i_drag] = (PARAM_UNIT * c.drag_scale_sigma0) ** 2
        if self._i_j2 >= 0:
            p[self._i_j2, self._i_j2] = (PARAM_UNIT * c.j2_scale_sigma0) ** 2
        self.kf.x, self.kf.P = x, p
        self._nis.clear()
        self._gated_run = 0
        self._gated_fixes.clear()
        self._sigmas_fresh = False
