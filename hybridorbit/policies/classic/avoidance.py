"""Pc-triggered collision avoidance: the smallest along-track or radial impulse that restores
both the miss distance and the collision probability, then back to the reference.

Per decision, for every tracked object (`NavigationEstimate.debris_*`):

1. Prediction. Own state and object (own + relative state) are propagated together with
   two-body + J2 (`astro.dynamics.propagate`, no drag: neither the object's ballistic
   coefficient nor a 1 h drag drift of metres matters here) on the decision grid up to the end
   of the track; the grid minimum of the distance is refined with the rectilinear closest
   approach (`astro.conjunction.closest_approach`), exact enough for crossing speeds.
2. Risk. Pc by ``pc_method``: "auto" (`collision_probability_batch`: Foster where the 2D
   assumptions hold for the encounter, Hall's 3D-Nc otherwise; only encounters near the
   trigger get the choice, ``auto_screen``) or "foster". The object's covariance is the
   track's relative (r, v) covariance moved rectilinearly to TCA, Phi c6 Phi^T (position
   block P_rr + dt (P_rv + P_vr) + dt^2 P_vv, an upper bound on growth for the ~hour horizons
   here) plus a floor, the own one zero in position (`_encounter_covariances`); a CDM's
   covariances at TCA replace both where the mission carries them (`Debris.tca_covariances`).
   Hard-body radius 10 m. A manoeuvre is
   triggered when Pc > ``pc_threshold`` (1e-4) or the predicted miss < d_safe; ``last_trigger_pc``
   records the Pc that triggered it.
3. Plan. Candidates: impulse directions +-T and +-R of the own RTN frame, at every decision
   time from now until ``min_lead_s`` before TCA. An impulse dv at lead time L displaces the
   spacecraft at TCA by Phi_rv(L) dv (Clohessy-Wiltshire, `relative_motion.cw_stm`, in the
   RTN frame of the unperturbed orbit at TCA); the new miss is the old one minus that, projected
   on the encounter plane. For each candidate the smallest magnitude that restores miss >=
   margin * d_safe and Pc <= pc_margin * threshold for ALL tracked objects is found on a
   geometric grid (batched Pc), and the cheapest candidate of the best corridor tier wins;
   its magnitude is checked with each encounter's method (3D-Nc on the impulse's CW states,
   bracketed by doubling, `conjunction.decide`).
   Corridor: each impulse's change of the mean a, e-vector and i (Gauss's equations at the
   burn's argument of latitude, `impulse_element_change`: a T impulse moves a by 2 dv / n,
   1.8 km per m/s at 500 km) is judged against the mission's corridor (`Corridor.of_task`)
   with an execution margin (``exec_fraction`` of the change) and ``sigma_k`` sigma of the
   estimate (`element_sigmas`). Tiers (`_impulse_costs`): inside with the margins; else no
   further out than now; else the least exit. The plan records the return impulse (the
   along-track one that undoes its change of a), which the keeper flies after TCA. Without a
   corridor the a-only band ``corridor_m`` around ``a_ref`` is used.
4. Execute as a finite burn starting at the chosen time, then return control (None) once the
   impulse is delivered; the caller's keeper (LQR) restores the reference after TCA.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.astro.elements import mean_elements
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.conjunction.api import collision_probability_batch
from hybridorbit.conjunction.decide import first_safe_index, two_d_target
from hybridorbit.conjunction.probability import (
    closest_approach,
    collision_probability_2d,
    encounter_frame,
    foster_pc,
    remediate_covariance,
)
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.tasks import Maintain, Transfer
from hybridorbit.policies.classic.relative_motion import cw_stm, mean_motion

Array = NDArray[np.float64]

_log = logging.getLogger(__name__)

PC_METHODS: tuple[str, ...] = ("auto", "foster")
"""Allowed ``AvoidanceConfig.pc_method``."""

OWN_VEL_SIGMA_FLOOR_M_S: float = 1e-6
"""Velocity sigma [m/s] of the own-state covariance (cov1) handed to the Pc methods in the
scenario sets, where the track's relative covariance (cov2) already carries both objects'
uncertainty. Its position block is zero (so the 2D Pc, on cov1 + cov2, is the track's alone);
the velocity block is only there because the Pc entry point refuses an all-zero covariance,
and tiny because over a whole encounter (~1e3 s) it grows the position by 1e-3 m, far below
the 1 m floor of cov2."""

__all__ = [
    "OWN_VEL_SIGMA_FLOOR_M_S",
    "PC_METHODS",
    "AvoidanceConfig",
    "AvoidancePlan",
    "AvoidancePlanner",
    "Conjunction",
    "Corridor",
    "assess",
    "corridor_use_after",
    "element_sigmas",
    "impulse_element_change",
]


@dataclass(frozen=True)
class AvoidanceConfig:
    """Trigger thresholds and planning settings of the avoidance planner."""

    pc_threshold: float = 1e-4
    """Pc above which a manoeuvre is triggered (docs/ARCHITECTURE.md, mission defaults)."""
    hard_body_m: float = 10.0
    """Combined hard-body radius [m]."""
    d_safe_m: float = 1000.0
    """Default safety distance [m] when the mission gives none."""
    miss_margin: float = 2.3
    """Plan for this multiple of d_safe. 2.3 (was 1.15): a plan that clears d_safe by a wide
    margin leaves the safety filter nothing to push, and the filter's R/N push was the first
    break of most failures. Chosen on the failures of the seed-0 200-sequence sets
    (`benchmarks/oracle_planner.py`), confirmed on the unseen seed-1 sets against 1.15: high
    perturbation +15 -3 sequences (exact McNemar p = 0.0075), new-threat +22 -3 (p = 0.00016),
    for 0.2-0.5 m/s more Delta-v (benchmarks/RESULTS.md)."""
    pc_margin: float = 0.3
    """Plan for this fraction of the Pc threshold."""
    min_lead_s: float = 120.0
    """Latest manoeuvre time before TCA [s] (the burn must end before TCA)."""
    max_horizon_s: float = 6000.0
    """Longest look-ahead of the prediction [s] (about one orbit)."""
    corridor_m: float = 800.0
    """Without a mission corridor: candidates must keep |mean a - a_ref| below this, if any
    candidate does [m].
    200 m inside the 1 km corridor: finite-burn execution and the UKF's error overshoot the
    planned da by up to ~120 m (900 m left the corridor on 3 of 20 test missions, 800 m on 1)."""
    exec_fraction: float = 0.15
    """Execution margin: a burn's effect on each corridor element is planned off by up to this
    fraction of itself (a finite burn's smear, the thrust magnitude error) [-]."""
    sigma_k: float = 3.0
    """Estimate margin: this many sigma of the mean a (and i, e) that the estimate's covariance
    gives (`element_sigmas`) [-]."""
    filter_aware: bool = False
    """Trigger on, and plan for, the miss the safety filter demands (`_filter_miss`), so the
    plan's burn goes before the filter's own R/N push. Off: on the 11 high-perturbation-200
    failures of hybrid_zero left without it, it turned 4 into successes, but cost 15 % more
    Delta-v on #8 and re-plans small top-ups (tests/policies/test_avoidance.py)."""
    filter_buffer_m: float = 100.0
    """With ``filter_aware``: planned miss beyond d_safe + ``sigma_k`` sigma of the track, the
    safety filter's crossing buffer (50 m) and as much again for the difference of its
    prediction from this one (the trigger uses half) [m]."""
    directions: tuple[str, ...] = ("+T", "-T", "+R", "-R")
    """Candidate impulse directions in the own RTN frame."""
    n_magnitudes: int = 160
    """Points of the geometric magnitude grid."""
    n_burn_times: int = 40
    """Candidate burn times, spread evenly from now to min_lead_s before the first TCA."""
    dv_max_m_s: float = 10.0
    """Largest avoidance impulse considered [m/s]."""
    sigma_floor_m: float = 1.0
    """Floor added to the track's position sigma per axis [m] (perfect-knowledge tracks)."""
    predict_step_s: float = 60.0
    """RK4 step of the conjunction prediction [s] (relative errors cancel between the two)."""
    reassess_every: int = 4
    """Re-predict every this many decisions while nothing is planned (every decision after a
    burn or when a new object appears)."""
    pc_method: str = "auto"
    """Pc of the trigger and of the plan's check: "auto" (`collision_probability_batch`: Foster
    where the 2D assumptions hold for the encounter, Hall's 3D-Nc otherwise) or "foster" (the
    2D Pc on every encounter, the planner before the auto choice)."""
    auto_screen: float = 1e-3
    """With "auto": the choice (and 3D-Nc) is evaluated only for encounters whose Foster Pc is
    at least this fraction of ``pc_threshold`` or whose miss lies within ``auto_screen_sigma``
    of the position covariance; the others keep Foster (their Pc cannot reach the trigger, and
    at tens of sigma the curvature indicator flags 2D on Pc values of 1e-100 and below) [-]."""
    auto_screen_sigma: float = 5.0
    """Mahalanobis miss (3D, position covariance at TCA) below which the auto choice is
    evaluated whatever the Foster Pc [-]."""

    def __post_init__(self) -> None:
        if self.pc_method not in PC_METHODS:
            raise ValueError(
                f"AvoidanceConfig.pc_method: allowed {', '.join(PC_METHODS)}, "
                f"got {self.pc_method!r}"
            )
        for name in ("pc_threshold", "hard_body_m", "d_safe_m", "miss_margin", "pc_margin"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"AvoidanceConfig.{name}: must be finite and > 0, got {v}")
        for name in ("auto_screen", "auto_screen_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"AvoidanceConfig.{name}: must be finite and >= 0, got {v}")
        for name in ("exec_fraction", "sigma_k"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 10):
                raise ValueError(f"AvoidanceConfig.{name}: must lie in [0, 10], got {v}")
        if not self.pc_threshold < 1:
            raise ValueError(f"AvoidanceConfig.pc_threshold: must be < 1, got {self.pc_threshold}")
        bad = set(self.directions) - {"+T", "-T", "+R", "-R", "+N", "-N"}
        if bad or not self.directions:
            raise ValueError(
                f"AvoidanceConfig.directions: allowed +-T, +-R, +-N, got {self.directions}"
            )


_DIR = {
    "+R": np.array([1.0, 0.0, 0.0]),
    "-R": np.array([-1.0, 0.0, 0.0]),
    "+T": np.array([0.0, 1.0, 0.0]),
    "-T": np.array([0.0, -1.0, 0.0]),
    "+N": np.array([0.0, 0.0, 1.0]),
    "-N": np.array([0.0, 0.0, -1.0]),
}


@dataclass(frozen=True)
class Corridor:
    """The mean-element corridor a burn must keep: reference and half-width per element (a,
    e, i as `hybridorbit.mission.tasks` defines them; an infinite half-width leaves it free)."""

    a_ref_m: float
    """Reference mean a [m]."""
    da_m: float
    """Half-width on mean a [m]."""
    inc_ref_rad: float = 0.0
    """Reference mean i [rad]."""
    di_rad: float = math.inf
    """Half-width on mean i [rad]."""
    ecc_ref: float = 0.0
    """Reference e [-]."""
    de: float = math.inf
    """Half-width on e [-]."""

    @classmethod
    def of_task(cls, task: object) -> Corridor | None:
        """The corridor of a Maintain (a and i; e within the 1e-3 the keeping error judges it
        by) or of a Transfer's target (its tolerances); None for anything else."""
        if isinstance(task, Maintain):
            return cls(
                task.a_ref_m,
                task.da_corridor_m,
                task.inc_ref_rad,
                task.di_corridor_rad,
                task.ecc_ref,
                1e-3,
            )
        if isinstance(task, Transfer):
            return cls(
                task.a_target_m,
                task.tol_a_m,
                float(task.inc_target_rad),
                task.tol_inc_rad,
                task.ecc_target,
                task.tol_ecc,
            )
        return None


def element_sigmas(state: Array, covariance: Array, mu: float = MU_EARTH) -> Array:
    """1-sigma of (a [m], e [-], i [rad]) (3,) from the own r, v covariance (6, 6), linearised
    about a near-circular orbit: 1/a = 2/r - v^2/mu gives da = 2 a^2 (r.dr / r^3 + v.dv / mu);
    e and i move with the in-plane and normal velocity errors over v (Vallado 2013 eq. 9-24's
    near-circular limit)."""
    r, v = state[:3], state[3:6]
    rn, vn = float(np.linalg.norm(r)), float(np.linalg.norm(v))
    a = 1.0 / (2.0 / rn - vn**2 / mu)
    g = np.concatenate([2.0 * a**2 * r / rn**3, 2.0 * a**2 * v / mu])
    p = 0.5 * (covariance + covariance.T)
    sig_a = math.sqrt(max(float(g @ p @ g), 0.0))
    h = np.cross(r, v)
    h_hat = h / max(float(np.linalg.norm(h)), 1e-9)
    sig_vn = math.sqrt(max(float(h_hat @ p[3:, 3:] @ h_hat), 0.0))
    sig_v = math.sqrt(max(float(np.trace(p[3:, 3:])), 0.0))
    return np.array([sig_a, 2.0 * sig_v / vn, sig_vn / vn])


def corridor_use_after(
    now: Array, corridor: Corridor, d_elem: Array, margin: Array
) -> tuple[Array, Array, float]:
    """Corridor use max over (a, e, i) of |x - ref| / half-width after each candidate impulse,
    without and with margins, and now.

    :param now: current mean (a [m], ex, ey, i [rad]) (4,).
    :param d_elem: each candidate's change of (a, ex, ey, i) (..., 4).
    :param margin: margins on (a, e, i) (..., 3) added to |x - ref| (execution and estimate).
    :returns: use without margins (...), use with them (...), use now.
    """
    half = np.array([corridor.da_m, corridor.de, corridor.di_rad])
    ref = np.array([corridor.a_ref_m, corridor.ecc_ref, corridor.inc_ref_rad])

    def dev(x: Array) -> Array:
        return np.abs(np.stack([x[..., 0], np.hypot(x[..., 1], x[..., 2]), x[..., 3]], -1) - ref)

    with np.errstate(invalid="ignore"):
        after = dev(now + d_elem)
        use = np.max(np.where(np.isinf(half), 0.0, after / half), axis=-1)
        use_m = np.max(np.where(np.isinf(half), 0.0, (after + margin) / half), axis=-1)
        use_now = float(np.max(np.where(np.isinf(half), 0.0, dev(now) / half)))
    return use, use_m, use_now


def impulse_element_change(n: float, v: float, u: Array, dirs: Array, mags: Array) -> Array:
    """Change of the mean (a [m], ex, ey, i [rad]) (B, D, S, 4) after an impulse of magnitude
    ``mags`` (S,) [m/s] along the RTN unit ``dirs`` (D, 3) at arguments of latitude ``u`` (B,)
    [rad] of a near-circular orbit of mean motion n [rad/s] and speed v [m/s] (Gauss's
    equations, Vallado 2013 eq. 9-24 at e = 0): da = 2 dv_T / n, dex = (sin u dv_R + 2 cos u
    dv_T) / v, dey = (-cos u dv_R + 2 sin u dv_T) / v, di = cos u dv_N / v."""
    dr, dt, dn = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    su, cu = np.sin(u)[:, None], np.cos(u)[:, None]
    per_unit = np.stack(
        [
            np.broadcast_to(2.0 * dt / n, (u.size, dirs.shape[0])),
            (su * dr + 2.0 * cu * dt) / v,
            (-cu * dr + 2.0 * su * dt) / v,
            cu * dn / v,
        ],
        -1,
    )  # (B, D, 4)
    return per_unit[:, :, None, :] * mags[None, None, :, None]


@dataclass(frozen=True, eq=False)
class Conjunction:
    """Predicted encounters of the tracked objects (K,) from one estimate."""

    t_ca: Array
    """Times of closest approach (K,) [s, mission time]."""
    miss: Array
    """Miss vectors (K, 3), object minus own, ECI [m]."""
    v_rel: Array
    """Relative velocities at TCA (K, 3) [m/s]."""
    cov: Array
    """Combined relative position covariances at TCA (K, 3, 3) [m^2] (cov1 + cov2's position
    blocks: what the 2D Pc and the plan's encounter-plane screening use)."""
    pc: Array
    """Collision probabilities (K,) by each encounter's method (``methods``)."""
    own_at_tca: Array
    """Own predicted state (K, 6) at each TCA (for the RTN frame there)."""
    pc_foster: Array | None = None
    """Foster Pc (K,) on ``cov`` (= ``pc`` where Foster is the method); None: = ``pc``."""
    methods: tuple[str, ...] = ()
    """Method of each ``pc`` (K,), "foster" or "nc3d"; empty: all Foster."""
    cov1: Array | None = None
    """Own 6x6 ECI covariance at each TCA (K, 6, 6) given to the Pc methods."""
    cov2: Array | None = None
    """Object's 6x6 ECI covariance at each TCA (K, 6, 6) given to the Pc methods."""
    reasons: tuple[str, ...] = ()
    """Why each method (the auto choice's indicators), empty for "foster"."""

    @property
    def distance(self) -> Array:
        """Miss distances (K,) [m]."""
        return np.linalg.norm(self.miss, axis=1)

    @property
    def use_3d(self) -> NDArray[np.bool_]:
        """(K,) encounters whose Pc is 3D-Nc's (the auto choice found the 2D assumptions broken)."""
        return np.array([m == "nc3d" for m in self.methods] or [False] * self.t_ca.size)

    @property
    def foster(self) -> Array:
        """Foster Pc (K,)."""
        return self.pc if self.pc_foster is None else self.pc_foster


@dataclass(frozen=True, eq=False)
class AvoidancePlan:
    """The chosen impulse."""

    t_burn_s: float
    """Start of the burn [s]."""
    dv_rtn: Array
    """Impulse (3,) in the own RTN frame [m/s]."""
    trigger_pc: float
    """Largest Pc among the objects when it was planned."""
    trigger_miss_m: float
    """Smallest predicted miss when it was planned [m]."""
    planned_miss_m: float
    """Smallest predicted miss after the impulse [m]."""
    planned_pc: float
    """Largest predicted Pc after the impulse."""
    t_ca_s: float
    """TCA of the most critical object [s]."""
    pc_method: str = "foster"
    """Method of the most critical object's Pc ("foster" or "nc3d")."""
    candidates: dict[str, float] = field(default_factory=dict)
    """Cheapest magnitude per direction [m/s] (inf where none restores safety)."""
    return_dv_rtn: Array = field(default_factory=lambda: np.zeros(3))
    """The return after TCA (3,) RTN [m/s]: the along-track impulse that undoes the burn's
    change of mean a (a radial burn changes e only, which the keeper damps)."""
    corridor_use: float = 0.0
    """Planned corridor use max(|x - ref| / half-width) over a, e, i after the burn [-]."""


def assess(
    estimate: NavigationEstimate,
    horizon_end_s: float,
    dt_s: float = 30.0,
    hard_body_m: float = 10.0,
    sigma_floor_m: float = 1.0,
    pc_method: str = "auto",
    tca_covariances: Mapping[int, Array] | None = None,
    screen_pc: float = 0.0,
    screen_sigma: float = math.inf,
    choice_after_s: float = -math.inf,
) -> Conjunction:
    """Predict TCA, miss, covariance and Pc of every tracked object (see module docstring).

    :param pc_method: "auto" (Foster or 3D-Nc per encounter, `collision_probability_batch`)
        or "foster".
    :param tca_covariances: per object id, the (2, 6, 6) own and object ECI covariances at
        TCA to use instead of the track's (a CDM's, `Debris.tca_covariances`).
    :param screen_pc, screen_sigma: with "auto", only encounters with Foster Pc >= screen_pc
        or a Mahalanobis miss < screen_sigma get the choice; the others keep Foster (default:
        every encounter gets it).
    :param choice_after_s: with "auto", encounters whose TCA is at or before this [s, mission
        time] keep Foster too (the planner passes now + ``min_lead_s``: it neither triggers on
        nor plans for those, so their Pc decides nothing).
    """
    if pc_method not in PC_METHODS:
        raise ValueError(f"pc_method: allowed {', '.join(PC_METHODS)}, got {pc_method!r}")
    k = estimate.n_debris
    if k == 0:
        z = np.zeros((0, 3))
        return Conjunction(np.zeros(0), z, z, np.zeros((0, 3, 3)), np.zeros(0), np.zeros((0, 6)))
    own = np.asarray(estimate.state, dtype=np.float64)
    rel_r = np.asarray(estimate.debris_rel_position, dtype=np.float64)
    rel_v = np.asarray(estimate.debris_rel_velocity, dtype=np.float64)
    if not (np.all(np.isfinite(rel_r)) and np.all(np.isfinite(rel_v))):
        raise ValueError("estimate.debris_rel_position/velocity: must be finite")
    states = np.zeros((k + 1, 7))
    states[0] = own
    states[1:, :3] = own[:3] + rel_r
    states[1:, 3:6] = own[3:6] + rel_v
    states[1:, 6] = 1.0
    fm = ForceModel(drag=False)
    steps = max(1, math.ceil((horizon_end_s - estimate.t_s) / dt_s))
    traj = np.zeros((steps + 1, k + 1, 6))
    traj[0] = states[:, :6]
    s = states
    for i in range(steps):
        s = propagate(s, None, dt_s, 1, fm, check=False)
        traj[i + 1] = s[:, :6]
    d = traj[:, 1:, :3] - traj[:, :1, :3]
    dv = traj[:, 1:, 3:] - traj[:, :1, 3:]
    # Rectilinear refinement around every grid point (a crossing object moves ~400 km per
    # 60 s step, so the grid distance alone would pick the wrong pass), then the best one.
    dt_all, _, _ = closest_approach(d, dv)
    dt_all = np.clip(dt_all, -0.5 * dt_s, 0.5 * dt_s)
    dist_all = np.linalg.norm(d + dt_all[..., None] * dv, axis=2)
    idx = np.argmin(dist_all, axis=0)
    cols = np.arange(k)
    r_rel = d[idx, cols]
    v_rel = dv[idx, cols]
    dt_ca = dt_all[idx, cols]
    miss = r_rel + dt_ca[:, None] * v_rel
    t_ca = estimate.t_s + idx * dt_s + dt_ca
    own_tca = traj[idx, 0].copy()
    own_tca[:, :3] += dt_ca[:, None] * own_tca[:, 3:]
    c6 = np.asarray(estimate.debris_covariance, dtype=np.float64)
    tau = (t_ca - estimate.t_s)[:, None, None]
    cov = c6[:, :3, :3] + tau * (c6[:, :3, 3:] + c6[:, 3:, :3]) + tau**2 * c6[:, 3:, 3:]
    # A perfect-knowledge track has zero covariance; a floor keeps the Gaussian proper.
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2)) + sigma_floor_m**2 * np.eye(3)
    cov1, cov2 = _encounter_covariances(c6, tau, sigma_floor_m)
    ids = [int(i) for i in np.asarray(estimate.debris_ids).reshape(-1)]
    for j, oid in enumerate(ids):
        ext = None if tca_covariances is None else tca_covariances.get(oid)
        if ext is not None:
            cov1[j], cov2[j] = ext[0], ext[1]
            cov[j] = ext[0][:3, :3] + ext[1][:3, :3]
    pc = np.atleast_1d(foster_pc(miss, v_rel, cov, hard_body_m))
    if pc_method == "foster":
        return Conjunction(t_ca, miss, v_rel, cov, pc, own_tca, pc, ("foster",) * k, cov1, cov2)
    maha = np.sqrt(np.einsum("ki,ki->k", miss, np.linalg.solve(cov, miss[..., None])[..., 0]))
    near = (pc >= screen_pc) | (maha < screen_sigma)
    soon = t_ca <= choice_after_s
    pc_auto, methods, reasons = _auto_pc(
        own_tca, miss, v_rel, cov1, cov2, hard_body_m, pc, near & ~soon
    )
    reasons = tuple(
        "2D kept: TCA too close to act on (no decision)" if x else r
        for x, r in zip(soon, reasons, strict=True)
    )
    return Conjunction(t_ca, miss, v_rel, cov, pc_auto, own_tca, pc, methods, cov1, cov2, reasons)


def _encounter_covariances(c6: Array, tau: Array, sigma_floor_m: float) -> tuple[Array, Array]:
    """(cov1, cov2) (K, 6, 6) of the scenario sets' encounters at TCA: cov2 the track's relative
    (r, v) covariance moved rectilinearly to TCA, Phi c6 Phi^T with Phi = [[I, tau I], [0, I]]
    (its position block is the grown covariance of the 2D Pc), plus the position floor; cov1
    the own floor (`OWN_VEL_SIGMA_FLOOR_M_S`: zero position block, tiny velocity block), the
    relative covariance already carrying both objects' uncertainty."""
    k = c6.shape[0]
    eye = np.eye(3)
    phi = np.zeros((k, 6, 6))
    phi[:, :3, :3] = eye
    phi[:, 3:, 3:] = eye
    phi[:, :3, 3:] = tau * eye
    cov2 = phi @ c6 @ np.swapaxes(phi, 1, 2)
    cov2 = 0.5 * (cov2 + np.swapaxes(cov2, 1, 2))
    cov2[:, :3, :3] += sigma_floor_m**2 * eye
    cov1 = np.zeros((k, 6, 6))
    cov1[:, 3:, 3:] = OWN_VEL_SIGMA_FLOOR_M_S**2 * eye
    return cov1, cov2


def _auto_pc(
    own_tca: Array,
    miss: Array,
    v_rel: Array,
    cov1: Array,
    cov2: Array,
    hard_body_m: float,
    pc_foster: Array,
    near: NDArray[np.bool_],
) -> tuple[Array, tuple[str, ...], tuple[str, ...]]:
    """The auto method's Pc (K,), methods and reasons (`collision_probability_batch`) of the
    ``near`` encounters; the others, and any the entry point refuses (zero miss or relative
    speed), keep their Foster Pc."""
    k = miss.shape[0]
    pc = pc_foster.copy()
    methods = ["foster"] * k
    reasons = [
        "2D kept: " + ("zero miss or relative speed" if n else "far below the trigger (screen)")
        for n in near
    ]
    valid = (np.linalg.norm(miss, axis=1) > 0) & (np.linalg.norm(v_rel, axis=1) > 0)
    rows = np.nonzero(valid & near)[0]
    if rows.size:
        r1, v1 = own_tca[rows, :3], own_tca[rows, 3:]
        res = collision_probability_batch(
            r1, v1, cov1[rows], r1 + miss[rows], v1 + v_rel[rows], cov2[rows], hard_body_m, "auto"
        )
        for j, x in zip(rows, res, strict=True):
            pc[j], methods[j], reasons[j] = x.pc, x.method, x.reason
    return pc, tuple(methods), tuple(reasons)


def _encounter_miss_after_impulse(
    conj: Conjunction, n: float, burn_times: Array, dirs: Array, mags: Array
) -> tuple[Array, Array]:
    """Encounter-plane miss (B, D, S, K, 2) [m] after an impulse of each magnitude (S,) along
    each RTN direction (D, 3) at each burn time (B,), and the plane's covariances (K, 2, 2)."""
    # Displacement at each TCA (K objects) per unit impulse: (B, D, K, 3) ECI.
    lead = conj.t_ca[None, :] - burn_times[:, None]  # (B, K)
    phi = cw_stm(n, np.maximum(lead, 0.0))[..., 0:3, 3:6]  # (B, K, 3, 3)
    rtn_tca = rtn_basis(conj.own_at_tca[:, :3], conj.own_at_tca[:, 3:])  # (K, 3, 3)
    disp_rtn = np.einsum("bkij,dj->bdki", phi, dirs)
    disp = np.einsum("kji,bdkj->bdki", rtn_tca, disp_rtn)
    disp = np.where((lead > 0)[:, None, :, None], disp, 0.0)
    frame = encounter_frame(conj.miss, conj.v_rel)  # (K, 2, 3)
    m0 = np.einsum("kij,kj->ki", frame, conj.miss)  # (K, 2)
    w = np.einsum("kij,bdkj->bdki", frame, disp)  # (B, D, K, 2)
    # New miss (object minus own) after an impulse of magnitude s: m0 - s w.
    miss2 = m0[None, None, None] - mags[None, None, :, None, None] * w[:, :, None]
    cov2 = np.einsum("kij,kjl,kml->kim", frame, remediate_covariance(conj.cov), frame)
    return miss2, cov2


def _screening_pc(miss2: Array, cov2: Array, hard_body_m: float) -> Array:
    """Small-disc Pc (density at the miss times the disc area, Chan 2008 eq. 4.13's leading
    term): cheap on the whole grid; the winner is checked with Foster."""
    cinv = np.linalg.inv(cov2)
    maha = np.einsum("...i,...ij,...j->...", miss2, cinv, miss2)
    dens = 1.0 / (2.0 * np.pi * np.sqrt(np.linalg.det(cov2)))
    return np.minimum(math.pi * hard_body_m**2 * dens * np.exp(-0.5 * maha), 1.0)


def _impulse_costs(
    first: NDArray[np.int64], use: Array, use_margin: Array, use_now: float, mags: Array
) -> Array:
    """Cost (B, D) [m/s] of each (burn time, direction)'s cheapest restoring magnitude ``first``
    (-1: none restores safety), inf where a better corridor tier has a candidate. Tiers, the
    first non-empty one wins: inside the corridor with the margins (``use_margin`` <= 1); no
    further out than now (``use`` <= max(1, ``use_now``)); else the least corridor use, cost
    breaking ties (never a burn that leaves the corridor further while one exists that does
    not). ``use``/``use_margin`` (B, D, S) are the corridor uses after each magnitude."""
    has = first >= 0
    idx = np.maximum(first, 0)[..., None]
    cost = np.where(has, mags[idx[..., 0]], np.inf)
    u = np.take_along_axis(use, idx, axis=2)[..., 0]
    um = np.take_along_axis(use_margin, idx, axis=2)[..., 0]
    for tier in (has & (um <= 1.0), has & (u <= max(1.0, use_now))):
        if tier.any():
            return np.where(tier, cost, np.inf)
    if not has.any():
        return cost
    least = np.min(np.where(has, u, np.inf))
    result: Array = np.where(has & (u <= least * (1.0 + 1e-9) + 1e-12), cost, np.inf)
    return result


def _cheapest(
    use: Array, names: list[str], prefer: str | None, prefer_ratio: float
) -> tuple[int, int]:
    """(burn time, direction) indices of the cheapest impulse, or of the preferred direction's
    cheapest when it costs at most ``prefer_ratio`` times that."""
    b_idx, d_idx = np.unravel_index(int(np.argmin(use)), use.shape)
    b, d = int(b_idx), int(d_idx)
    if prefer is not None and prefer in names:
        dp = names.index(prefer)
        bp = int(np.argmin(use[:, dp]))
        if use[bp, dp] <= prefer_ratio * use[b, d]:
            b, d = bp, dp
    return b, d


class AvoidancePlanner:
    """Pc-triggered smallest-impulse avoidance (module docstring).

    ``step(estimate, d_safe_m, a_ref)`` returns the RTN acceleration [m/s^2] while an
    avoidance burn is due or running, else None (the caller keeps its reference).
    ``last_trigger_pc`` is the Pc that triggered the latest manoeuvre (NaN before any),
    ``plans`` every plan made this episode.

    ``before_plan``, when set, is called with the risky conjunction, the decision time [s] and
    d_safe [m] just before each plan is made, and may replace ``config``: the hybrid's planner
    chooses the miss margin of each encounter there, with the assessment in its observation.
    """

    def __init__(self, config: AvoidanceConfig | None = None, spacecraft: Spacecraft | None = None):
        self.config = config or AvoidanceConfig()
        self.spacecraft = spacecraft or Spacecraft()
        self.before_plan: Callable[[Conjunction, float, float], None] | None = None
        self.reset()

    def reset(self, mission: object = None) -> None:
        """Forget plans and the trigger record; take the covariances at TCA that ``mission``'s
        objects carry (`Debris.tca_covariances`, a CDM's) for those objects' Pc."""
        debris = getattr(mission, "debris", ()) or ()
        self.tca_covariances: dict[int, Array] = {
            i: np.asarray(d.tca_covariances, dtype=np.float64)
            for i, d in enumerate(debris)
            if getattr(d, "tca_covariances", None) is not None
        }
        self.last_trigger_pc = math.nan
        self.last_conjunction: Conjunction | None = None
        self.plans: list[AvoidancePlan] = []
        self._active: AvoidancePlan | None = None
        self._delivered = 0.0
        self._done_ids: set[int] = set()
        self._dt = 30.0
        self._last_t: float | None = None
        self._rejected_until = -math.inf
        self._ids: tuple[int, ...] = ()
        self._since_assess = 0

    @property
    def hold_until_s(self) -> float:
        """Latest TCA among this episode's manoeuvres: keeping that would pull the orbit back
        towards the reference waits until then ("then return to the reference")."""
        return max((p.t_ca_s for p in self.plans), default=-math.inf)

    @property
    def busy(self) -> bool:
        """True while a planned burn has not been fully delivered."""
        return self._active is not None

    def step(
        self,
        estimate: NavigationEstimate,
        d_safe_m: float | None = None,
        a_ref: float | None = None,
        horizon_end_s: float | None = None,
        prefer: str | None = None,
        prefer_ratio: float = 1.1,
        a_now: float | None = None,
        corridor: Corridor | None = None,
        mean_now: Array | None = None,
    ) -> Array | None:
        """RTN acceleration for this decision, or None when no avoidance thrust is needed.

        :param d_safe_m: safety distance [m] (default from the config).
        :param a_ref: reference mean a [m] for the corridor check (default: current mean a;
            ``math.inf`` disables the corridor check).
        :param horizon_end_s: end of the prediction (e.g. the Avoid window's end) [s].
        :param prefer: a direction ("+T", ...) to take when it costs at most ``prefer_ratio``
            times the cheapest one.
        :param a_now: the caller's (orbit-averaged) mean a [m] for the corridor check (default:
            the instantaneous mean a, which carries J2 residuals when the truth J2 differs).
        :param corridor: the mission's corridor (`Corridor.of_task`): every element checked
            with the execution and estimate margins (default: the a-only ``corridor_m``).
        :param mean_now: the caller's (orbit-averaged) mean elements (6,) for that check.
        """
        t = float(estimate.t_s)
        if self._last_t is not None and t > self._last_t:
            self._dt = t - self._last_t
        self._last_t = t
        if self._active is None:
            if estimate.n_debris == 0:
                return None
            d_safe = float(d_safe_m if d_safe_m is not None else self.config.d_safe_m)
            conj = self._risky_conjunction(estimate, t, d_safe, horizon_end_s)
            if conj is None:
                return None
            if self.before_plan is not None:
                self.before_plan(conj, t, d_safe)
            plan = self.plan(
                estimate, conj, d_safe, a_ref, prefer, prefer_ratio, a_now, corridor, mean_now
            )
            if plan is None:
                # Nothing restores safety: retry later rather than every step.
                self._rejected_until = t + 10 * self._dt
                return None
            self._start(plan)
        return self._burn_accel(estimate, t)

    def _risky_conjunction(
        self,
        estimate: NavigationEstimate,
        t: float,
        d_safe: float,
        horizon_end_s: float | None,
    ) -> Conjunction | None:
        """A fresh prediction of the tracked objects when one is due and some future encounter
        breaks the Pc or the miss threshold (and no rejected plan waits out its retry); else
        None."""
        cfg = self.config
        end = horizon_end_s if horizon_end_s is not None else t + cfg.max_horizon_s
        end = min(end, t + cfg.max_horizon_s)
        if end <= t + self._dt:
            return None
        ids = tuple(int(i) for i in estimate.debris_ids)
        stale = (
            self.last_conjunction is None
            or ids != self._ids
            or self._since_assess >= cfg.reassess_every - 1
        )
        if not stale:
            self._since_assess += 1
            return None
        conj = assess(
            estimate,
            end,
            cfg.predict_step_s,
            cfg.hard_body_m,
            cfg.sigma_floor_m,
            cfg.pc_method,
            self.tca_covariances,
            cfg.auto_screen * cfg.pc_threshold,
            cfg.auto_screen_sigma,
            t + cfg.min_lead_s,  # the `future` below: the others' Pc decides nothing
        )
        self.last_conjunction = conj
        self._ids = ids
        self._since_assess = 0
        future = conj.t_ca > t + cfg.min_lead_s
        # Also what the safety filter will act on (`_filter_miss` of the coasting miss): the
        # plan goes first, with a burn that keeps the corridor, rather than the filter's push.
        p_rr = np.asarray(estimate.debris_covariance, dtype=np.float64)[:, :3, :3]
        m_hat = conj.miss / np.maximum(conj.distance, 1e-9)[:, None]
        var = np.einsum("ki,kij,kj->k", m_hat, p_rr, m_hat)
        # Half the planning buffer: the other half is hysteresis against re-planning top-ups
        # for the prediction's own error.
        d_filter = d_safe + 0.5 * cfg.filter_buffer_m + cfg.sigma_k * np.sqrt(np.maximum(var, 0))
        short = conj.distance < (np.maximum(d_safe, d_filter) if cfg.filter_aware else d_safe)
        risky = future & ((conj.pc > cfg.pc_threshold) | short)
        if not np.any(risky) or t < self._rejected_until:
            return None
        return conj

    def _start(self, plan: AvoidancePlan) -> None:
        """Record a new plan and make it the one being executed."""
        self.plans.append(plan)
        self.last_trigger_pc = plan.trigger_pc
        self._active = plan
        self._delivered = 0.0
        _log.info(
            "avoidance: Pc %.2e miss %.0f m -> dv %s m/s at t=%.0f s",
            plan.trigger_pc, plan.trigger_miss_m, plan.dv_rtn, plan.t_burn_s,
        )  # fmt: skip

    def _burn_accel(self, estimate: NavigationEstimate, t: float) -> Array:
        """RTN acceleration [m/s^2] of the active plan's finite burn at time t: zero before it
        starts, full thrust along the impulse, the remainder in the last period."""
        plan = self._active
        assert plan is not None
        if t + 1e-9 < plan.t_burn_s:
            return np.zeros(3)
        total = float(np.linalg.norm(plan.dv_rtn))
        remaining = total - self._delivered
        a_axis = self.spacecraft.f_max_n / float(estimate.state[6])
        direction = plan.dv_rtn / total
        a_dir = a_axis / float(np.max(np.abs(direction)))
        frac = min(1.0, remaining / (a_dir * self._dt))
        accel = direction * a_dir * frac
        self._delivered += a_dir * frac * self._dt
        if self._delivered >= total - 1e-9:
            self._active = None
            self.last_conjunction = None  # re-predict at the next decision
        return accel

    def plan(
        self,
        estimate: NavigationEstimate,
        conj: Conjunction,
        d_safe: float,
        a_ref: float | None = None,
        prefer: str | None = None,
        prefer_ratio: float = 1.1,
        a_now: float | None = None,
        corridor: Corridor | None = None,
        mean_now: Array | None = None,
    ) -> AvoidancePlan | None:
        """Cheapest single impulse restoring miss and Pc for all objects (None if none does),
        within the corridor's tiers (`_impulse_costs`); the plan carries its return impulse."""
        cfg = self.config
        t = float(estimate.t_s)
        own = np.asarray(estimate.state, dtype=np.float64)
        mean = mean_elements(own[:3], own[3:6])
        n = mean_motion(float(mean[0]))
        future = conj.t_ca > t + cfg.min_lead_s
        burn_times = self._burn_times(t, conj, future)
        names = list(cfg.directions)
        dirs = np.stack([_DIR[d] for d in names])  # (D, 3)
        mags = np.geomspace(1e-3, cfg.dv_max_m_s, cfg.n_magnitudes)  # (S,)
        miss2, cov2 = _encounter_miss_after_impulse(conj, n, burn_times, dirs, mags)
        pc = _screening_pc(miss2, cov2, cfg.hard_body_m)
        dist = np.linalg.norm(miss2, axis=-1)
        relevant = future[None, None, None, :]
        need: float | Array = cfg.miss_margin * d_safe
        if cfg.filter_aware:
            need = np.maximum(need, self._filter_miss(estimate, conj, miss2, d_safe))
        # 2D screening; a 3D-Nc encounter aims at the goal over its 3D-Nc / Foster ratio.
        target = two_d_target(cfg.pc_margin * cfg.pc_threshold, conj.pc, conj.foster, conj.use_3d)
        ok_k = (dist >= need) & (pc <= target)
        ok = np.all(ok_k | ~relevant, axis=-1)  # (B, D, S)
        c_use, c_use_m, c_now = self._corridor_uses(
            estimate, mean, a_ref, a_now, corridor, mean_now, burn_times - t, dirs, mags
        )
        first = np.where(ok.any(axis=2), np.argmax(ok, axis=2), -1)  # (B, D)
        use = _impulse_costs(first, c_use, c_use_m, c_now, mags)
        if not np.isfinite(use).any():
            return None
        b, d = _cheapest(use, names, prefer, prefer_ratio)
        if np.any(conj.use_3d & future):
            s, exact = self._nc3d_checked(
                int(first[b, d]), miss2[b, d], cov2, future, conj, n, burn_times[b], dirs[d], mags
            )
        else:
            s, exact = self._foster_checked(int(first[b, d]), miss2[b, d], cov2, future)
        if s == len(mags):
            return None
        pc[b, d, s] = exact
        dv_rtn = mags[s] * dirs[d]
        per_dir = {names[j]: float(np.min(use[:, j])) for j in range(len(names))}
        crit = int(np.argmax(np.where(future, conj.pc + 1.0 / (1.0 + conj.distance), -1)))
        return AvoidancePlan(
            t_burn_s=float(burn_times[b]),
            dv_rtn=dv_rtn,
            trigger_pc=float(np.max(conj.pc[future])),
            trigger_miss_m=float(np.min(conj.distance[future])),
            planned_miss_m=float(np.min(np.where(future, dist[b, d, s], np.inf))),
            planned_pc=float(np.max(np.where(future, pc[b, d, s], 0.0))),
            t_ca_s=float(conj.t_ca[crit]),
            pc_method=conj.methods[crit] if conj.methods else "foster",
            candidates=per_dir,
            return_dv_rtn=np.array([0.0, -dv_rtn[1], 0.0]),
            corridor_use=float(c_use[b, d, s]),
        )

    def _filter_miss(
        self, estimate: NavigationEstimate, conj: Conjunction, miss2: Array, d_safe: float
    ) -> Array:
        """Miss (B, D, S, K) [m] the safety filter will demand of each candidate: d_safe plus
        its buffer plus ``sigma_k`` sigma of the track's position covariance along the miss
        (the CBF's crossing barrier, `hybridorbit.safety.filter`); a plan short of it is
        pushed by the filter along R and N, out of the corridor."""
        cfg = self.config
        p_rr = np.asarray(estimate.debris_covariance, dtype=np.float64)[:, :3, :3]
        frame = encounter_frame(conj.miss, conj.v_rel)  # (K, 2, 3)
        p2 = np.einsum("kij,kjl,kml->kim", frame, p_rr, frame)
        m_hat = miss2 / np.maximum(np.linalg.norm(miss2, axis=-1, keepdims=True), 1e-9)
        var = np.einsum("...ki,kij,...kj->...k", m_hat, p2, m_hat)
        return d_safe + cfg.filter_buffer_m + cfg.sigma_k * np.sqrt(np.maximum(var, 0.0))

    def _burn_times(self, t: float, conj: Conjunction, future: NDArray[np.bool_]) -> Array:
        """Candidate burn times (B,) [s] on the decision grid, from now to ``min_lead_s``
        before the first future TCA."""
        cfg = self.config
        t_first = float(np.min(conj.t_ca[future]))
        n_steps = max(1, int((t_first - cfg.min_lead_s - t) // self._dt))
        pick = np.unique(np.linspace(0, n_steps - 1, min(n_steps, cfg.n_burn_times)).astype(int))
        return t + self._dt * pick

    def _corridor_uses(
        self,
        estimate: NavigationEstimate,
        mean: Array,
        a_ref: float | None,
        a_now: float | None,
        corridor: Corridor | None,
        mean_now: Array | None,
        lead_s: Array,
        dirs: Array,
        mags: Array,
    ) -> tuple[Array, Array, float]:
        """Corridor use (B, D, S) after each impulse without and with the margins, and now
        (`corridor_use_after`); all zero when ``a_ref`` is inf and no corridor is given.

        With ``corridor`` (the mission's a, e, i corridor) the margins are ``exec_fraction`` of
        each element's change plus ``sigma_k`` sigma of the estimate (`element_sigmas`).
        Without it, the legacy a-only corridor of ``corridor_m`` around ``a_ref`` (default:
        the current mean a), its margin already inside the 800 m."""
        cfg = self.config
        b, d, s = lead_s.size, dirs.shape[0], mags.size
        if corridor is None:
            if a_ref is not None and math.isinf(a_ref):
                z = np.zeros((b, d, s))
                return z, z, 0.0
            ref = float(mean[0]) if a_ref is None else float(a_ref)
            corridor = Corridor(ref, cfg.corridor_m)
            k_exec, sig = 0.0, np.zeros(3)
        else:
            own = np.asarray(estimate.state, dtype=np.float64)
            k_exec = cfg.exec_fraction
            sig = cfg.sigma_k * element_sigmas(own, np.asarray(estimate.covariance))
        m = np.asarray(mean if mean_now is None else mean_now, dtype=np.float64)
        now = np.array([m[0] if a_now is None else float(a_now), m[1], m[2], m[3]])
        n = mean_motion(float(now[0]))
        v = math.sqrt(MU_EARTH / float(now[0]))
        u = float(mean[5]) + n * lead_s
        d_elem = impulse_element_change(n, v, u, dirs, mags)  # (B, D, S, 4)
        de = np.hypot(d_elem[..., 1], d_elem[..., 2])
        margin = k_exec * np.stack([np.abs(d_elem[..., 0]), de, np.abs(d_elem[..., 3])], -1)
        return corridor_use_after(now, corridor, d_elem, margin + sig)

    def _foster_checked(
        self, s: int, miss_bd: Array, cov2: Array, future: NDArray[np.bool_]
    ) -> tuple[int, Array]:
        """Foster check of the chosen magnitude index s, stepping up the grid while it fails:
        (first passing index, or the grid size when none passes; its exact Pc (K,))."""
        cfg = self.config
        while s < miss_bd.shape[0]:
            exact = collision_probability_2d(miss_bd[s], cov2, cfg.hard_body_m)
            if np.all((exact <= cfg.pc_margin * cfg.pc_threshold) | ~future):
                break
            s += 1
        return s, exact

    def _nc3d_checked(
        self,
        s: int,
        miss_bd: Array,
        cov2: Array,
        future: NDArray[np.bool_],
        conj: Conjunction,
        n: float,
        t_burn: float,
        direction: Array,
        mags: Array,
    ) -> tuple[int, Array]:
        """Check of the chosen magnitude index s on each encounter's own method: Foster on the
        encounter plane, 3D-Nc on the states after the impulse (`_states_after_impulse`) with
        the encounter's covariances; the first passing index is bracketed by doubling the step
        up the grid (`first_safe_index`): (that index, or the grid size when none passes; its
        Pc (K,))."""
        cfg = self.config
        goal = cfg.pc_margin * cfg.pc_threshold
        k3 = np.nonzero(conj.use_3d & future)[0]
        assert conj.cov1 is not None and conj.cov2 is not None
        c1, c2 = conj.cov1[k3], conj.cov2[k3]
        cache: dict[int, Array] = {}

        def pcs(idx: NDArray[np.int64]) -> Array:
            out = collision_probability_2d(miss_bd[idx], cov2, cfg.hard_body_m)  # (M, K)
            r1, v1 = _states_after_impulse(conj, n, t_burn, direction, mags[idx], k3)
            m = idx.size
            own, rel = conj.own_at_tca[k3], np.concatenate([conj.miss, conj.v_rel], 1)[k3]
            obj = np.tile(own + rel, (m, 1))
            res = collision_probability_batch(
                r1.reshape(-1, 3),
                v1.reshape(-1, 3),
                np.tile(c1, (m, 1, 1)),
                obj[:, :3],
                obj[:, 3:],
                np.tile(c2, (m, 1, 1)),
                cfg.hard_body_m,
                "nc3d",
            )
            out[:, k3] = np.array([x.pc for x in res]).reshape(m, k3.size)
            for i, row in zip(idx, out, strict=True):
                cache[int(i)] = row
            return out

        def safe_at(idx: NDArray[np.int64]) -> NDArray[np.bool_]:
            ok: NDArray[np.bool_] = np.all((pcs(idx) <= goal) | ~future, axis=1)
            return ok

        # Lazy: each 3D-Nc evaluation costs far more than a call, and the first doubling
        # step usually passes (the rest of a batched bracket would be wasted).
        s = first_safe_index(safe_at, s, miss_bd.shape[0], lazy=True)
        return s, cache.get(s, np.full(future.size, np.nan))


def _states_after_impulse(
    conj: Conjunction,
    n: float,
    t_burn: float,
    direction: Array,
    mags: Array,
    rows: NDArray[np.int64],
) -> tuple[Array, Array]:
    """Own ECI position and velocity (M, R, 3) at the TCAs of objects ``rows`` (R,) after an
    impulse of each magnitude (M,) along the RTN unit ``direction`` at ``t_burn``: the
    unperturbed state plus the Clohessy-Wiltshire response Phi[:, 3:6](lead) dv, rotated from
    the RTN frame at TCA (velocity with the frame's rotation n x rho added)."""
    lead = conj.t_ca[rows] - t_burn  # (R,)
    x = cw_stm(n, np.maximum(lead, 0.0))[..., :, 3:6] @ direction  # (R, 6) RTN per unit dv
    x = np.where((lead > 0)[:, None], x, 0.0)  # a burn after TCA changes nothing there
    rho, rho_dot = x[:, :3], x[:, 3:]
    vel = rho_dot + n * np.stack([-rho[:, 1], rho[:, 0], np.zeros_like(rho[:, 0])], -1)
    q = rtn_basis(conj.own_at_tca[rows, :3], conj.own_at_tca[rows, 3:])  # (R, 3, 3) rows R,T,N
    d_r = np.einsum("rji,rj->ri", q, rho)
    d_v = np.einsum("rji,rj->ri", q, vel)
    own = conj.own_at_tca[rows]
    r1 = own[None, :, :3] + mags[:, None, None] * d_r[None]
    v1 = own[None, :, 3:] + mags[:, None, None] * d_v[None]
    return r1, v1
