"""Conjunction assessment of CCSDS CDMs (the engine of `python -m hybridorbit.assess`): Pc
against the message's own, the 2D method's validity, and the smallest avoidance burn."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, state_derivative
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.conjunction.api import PcResult, collision_probability_batch, conjunction_arrays
from hybridorbit.conjunction.cdm import Conjunction
from hybridorbit.conjunction.decide import two_d_target
from hybridorbit.conjunction.nc3d import nc3d_batch
from hybridorbit.conjunction.probability import (
    closest_approach,
    collision_probability_2d,
    encounter_frame,
    foster_pc,
    miss_at_nominal_tca,
)

Array = NDArray[np.float64]


__all__ = [
    "DURATION_K_SIGMA",
    "LEAD_ORBITS_RANGE",
    "MAX_DURATION_FRACTION",
    "MAX_DV_M_S",
    "MAX_VREL_UNCERTAINTY_RATIO",
    "MIN_RELATIVE_SPEED_M_S",
    "Assessment",
    "Maneuver",
    "Validity",
    "assess",
    "method_validity",
    "plan_avoidance",
    "propagate_coast",
    "true_encounter",
]


PC_MAX_DEFAULT: float = 1e-4
"""Default maneuver threshold (the common operational red threshold, e.g. NASA CARA)."""


LEAD_ORBITS_DEFAULT: float = 0.5
"""Default burn time before TCA in primary orbits: half an orbit is where an along-track
impulse gives the largest radial offset at TCA per m/s."""


LEAD_ORBITS_RANGE: tuple[float, float] = (0.01, 10.0)
"""Allowed lead [orbits], inclusive. The burn grows as 1/lead: at 0.01 orbit (about a minute
in LEO) NASA CARA's 27 public events need at most 0.7 m/s, at 1e-9 orbit about 1000 km/s."""


MAX_DV_M_S: float = 10.0
"""Sanity limit of a recommended burn [m/s]: ten times the largest LEO avoidance burns flown
(ISS ~1 m/s); past it the burn reshapes the orbit (~20 km in semi-major axis) and the small-
perturbation plan is no longer what it claims. Such a burn is reported, never converged."""


STEP_S: float = 10.0
"""Largest RK4 step [s] (the env's substep: ~2 cm per orbit at 500 km)."""


FD_DV_M_S: float = 1e-2
"""Finite-difference impulse of the sensitivity [m/s] (relative motion is linear far beyond)."""


MIN_RELATIVE_SPEED_M_S: float = 100.0
"""Below this relative speed the 2D method is flagged (relative motion not rectilinear)."""


DURATION_K_SIGMA: float = 8.0
"""Half-width, in sigmas along the relative velocity, of the encounter window (CARA's Coppola
bounds use a 1e-16 tail, ~8.2 sigma)."""


MAX_DURATION_FRACTION: float = 0.015
"""Flag when the encounter window exceeds this fraction of the primary's period (~5 deg of arc,
where a straight relative path is off the curved one by more than the typical radial sigma)."""


MAX_VREL_UNCERTAINTY_RATIO: float = 0.1
"""Flag when the combined velocity uncertainty sqrt(tr C_vv) exceeds this fraction of |v_rel|
(the encounter plane's orientation is then uncertain by more than ~6 deg)."""


_N_SURROGATE_ANGLES = 720


_FAN_HALF_DEG = 12.0


_N_FAN = 25


_N_COARSE = 12


_N_BISECT = 36


_N_GROW_3D: int = 8
_VERIFY_SCALES = np.array([1.0, 1.002, 1.005, 1.01, 1.02, 1.05, 1.1, 1.2, 1.5, 2.0])


@dataclass(frozen=True)
class Validity:
    """Whether the 2D short-encounter Pc applies (the criterion of :func:`method_validity`)."""

    valid: bool
    """True when no criterion is violated."""
    reasons: tuple[str, ...]
    """One short phrase per violated criterion."""
    relative_speed_m_s: float
    """|v_rel| at TCA [m/s]."""
    encounter_duration_s: float
    """2 K sigma_along / |v_rel| [s], sigma_along the combined position sigma along v_rel."""
    orbit_period_s: float
    """Primary's osculating Keplerian period [s]."""
    vrel_uncertainty_ratio: float
    """sqrt(tr C_vv combined) / |v_rel| [-]."""


@dataclass(frozen=True, eq=False)
class Maneuver:
    """Recommended impulsive avoidance burn of the primary."""

    dv_rtn_m_s: Array
    """Impulse (3,) in the primary's RTN frame at the burn time [m/s]."""
    dv_m_s: float
    """|dv| [m/s]."""
    burn_time_utc: datetime
    """Burn epoch (UTC) = TCA - lead_s."""
    lead_orbits: float
    """Lead time in primary periods."""
    lead_s: float
    """Lead time [s]."""
    pc_after: float
    """Pc after the burn (true propagation, closest approach re-found, TCA covariances)."""
    miss_after_m: float
    """Miss distance after the burn [m]."""
    tca_shift_s: float
    """Change of the time of closest approach caused by the burn [s]."""
    dv_linear_m_s: float
    """|dv| the linear (sensitivity) model asked for, before verification [m/s]."""
    converged: bool
    """False when even 2x the linear solution left Pc above pc_max (strong nonlinearity), or
    when the burn exceeds MAX_DV_M_S."""
    warning: str | None = None
    """Why the burn should not be flown as is (None when converged)."""


@dataclass(frozen=True, eq=False)
class Assessment:
    """One CDM's assessment."""

    record: Conjunction
    miss_distance_m: float
    """|r2 - r1| at the message's TCA [m]."""
    relative_speed_m_s: float
    """|v2 - v1| [m/s]."""
    pc: float
    """Foster 2D Pc on the message's states and covariances."""
    validity: Validity
    maneuver: Maneuver | None
    """None when the decision Pc <= pc_max."""
    pc_max: float
    choice: PcResult | None = None
    """The "auto" method's result: the decision Pc, the method used and why."""
    methods: dict[str, PcResult] = field(default_factory=dict)
    """Results of the methods asked for (``--method``), by name."""

    @property
    def pc_decision(self) -> float:
        """The Pc the burn decision uses (the auto choice; Foster when none was made)."""
        return self.pc if self.choice is None else self.choice.pc

    def to_json(self) -> dict[str, object]:
        """Plain-JSON view (floats, strings, lists, None)."""
        r = self.record
        v = self.validity
        m = self.maneuver
        man: dict[str, object] | None = None
        if m is not None:
            man = {
                "dv_rtn_m_s": [float(x) for x in m.dv_rtn_m_s],
                "dv_m_s": m.dv_m_s,
                "burn_time_utc": _iso(m.burn_time_utc),
                "lead_orbits": m.lead_orbits,
                "lead_s": m.lead_s,
                "pc_after": m.pc_after,
                "miss_after_m": m.miss_after_m,
                "tca_shift_s": m.tca_shift_s,
                "converged": m.converged,
                "warning": m.warning,
            }
        return {
            "message_id": r.message_id,
            "file": r.path,
            "primary": r.primary.name,
            "secondary": r.secondary.name,
            "tca_utc": r.tca_iso,
            "miss_distance_m": self.miss_distance_m,
            "relative_speed_m_s": self.relative_speed_m_s,
            "hbr_m": r.hbr_m,
            "hbr_source": r.hbr_source,
            "pc": self.pc,
            "pc_cdm": r.pc_cdm,
            "pc_max": self.pc_max,
            "pc_method_valid": v.valid,
            "validity": {
                "reasons": list(v.reasons),
                "encounter_duration_s": _finite(v.encounter_duration_s),
                "orbit_period_s": _finite(v.orbit_period_s),
                "vrel_uncertainty_ratio": _finite(v.vrel_uncertainty_ratio),
            },
            "covariance_repairs": list(r.repairs),
            "notes": list(r.notes),
            "pc_decision": self.pc_decision,
            "method": None if self.choice is None else self.choice.method,
            "method_reason": None if self.choice is None else self.choice.reason,
            "methods": {m: pc_result_json(x) for m, x in self.methods.items()},
            "maneuver": man,
        }


def pc_result_json(x: PcResult) -> dict[str, object]:
    """Plain-JSON view of one method's result."""
    return {
        "pc": x.pc,
        "method": x.method,
        "reason": x.reason,
        "interval": None if x.interval is None else [x.interval[0], x.interval[1]],
        "confidence": x.confidence,
        "converged": x.converged,
        "n_samples": x.n_samples,
        "detail": x.detail,
        "repairs": list(x.repairs),
    }


def _finite(x: float) -> float | None:
    """JSON has no inf/NaN: those become null."""
    return x if math.isfinite(x) else None


def _iso(t: datetime) -> str:
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def _period_s(r: Array, v: Array) -> float:
    """Osculating Keplerian period 2 pi sqrt(a^3 / mu), a from vis-viva [s]."""
    inv_a = 2.0 / float(np.linalg.norm(r)) - float(v @ v) / MU_EARTH
    if not inv_a > 0:
        raise ValueError(f"primary orbit is not bound (1/a = {inv_a:.3g} 1/m, allowed > 0)")
    return 2.0 * math.pi * math.sqrt((1.0 / inv_a) ** 3 / MU_EARTH)


def method_validity(record: Conjunction) -> Validity:
    """Flag encounters where the short-term 2D Pc (Foster 1992) assumptions fail.

    The 2D method assumes rectilinear relative motion with negligible velocity uncertainty over
    the encounter (Chan 2008 ch. 2). Three checks, in the spirit of CARA's usage-violation
    classes (Hall et al. 2019, "Implementation recommendations and usage boundaries for the
    two-dimensional probability of collision calculation"):

    1. low relative speed: |v_rel| < MIN_RELATIVE_SPEED_M_S;
    2. long encounter: T = 2 K sigma_a / |v_rel| > MAX_DURATION_FRACTION * P, with sigma_a the
       combined position sigma along v_rel (how far the true TCA can move), K =
       DURATION_K_SIGMA and P the primary's period (the relative path curves over T);
    3. uncertain encounter plane: sqrt(tr C_vv) / |v_rel| > MAX_VREL_UNCERTAINTY_RATIO.
    """
    p, s = record.primary, record.secondary
    v_rel = record.v_rel_m_s
    speed = float(np.linalg.norm(v_rel))
    period = _period_s(p.r_m, p.v_m_s)
    cov = p.cov_eci + s.cov_eci
    reasons: list[str] = []
    if speed <= 0.0:
        return Validity(False, ("zero relative speed",), 0.0, math.inf, period, math.inf)
    e = v_rel / speed
    sigma_a = math.sqrt(max(float(e @ cov[:3, :3] @ e), 0.0))
    duration = 2.0 * DURATION_K_SIGMA * sigma_a / speed
    ratio_v = math.sqrt(max(float(np.trace(cov[3:, 3:])), 0.0)) / speed
    if speed < MIN_RELATIVE_SPEED_M_S:
        reasons.append(f"low relative speed ({speed:.3g} < {MIN_RELATIVE_SPEED_M_S:g} m/s)")
    if duration > MAX_DURATION_FRACTION * period:
        reasons.append(
            f"long encounter ({duration:.3g} s = {duration / period:.3g} orbit > "
            f"{MAX_DURATION_FRACTION:g})"
        )
    if ratio_v > MAX_VREL_UNCERTAINTY_RATIO:
        reasons.append(
            f"uncertain relative velocity (sigma_v/v_rel = {ratio_v:.3g} > "
            f"{MAX_VREL_UNCERTAINTY_RATIO:g})"
        )
    return Validity(not reasons, tuple(reasons), speed, duration, period, ratio_v)


def _coast_model(ballistic_m2_kg: Array) -> tuple[ForceModel, Spacecraft]:
    """J2 + drag force model and a 1 kg surrogate whose Cd*A/m is each row's ballistic coeff."""
    sc = Spacecraft(wet_mass_kg=2.0, dry_mass_kg=0.5, cd=ballistic_m2_kg, area_m2=1.0)
    return ForceModel(), sc


def propagate_coast(
    rv: Array, ballistic_m2_kg: Array, durations_s: Array, step_s: float = STEP_S
) -> Array:
    """Coast rows for their own signed durations (negative: backward), no thrust.

    Shapes: rv (M, 6) m, m/s ECI; ballistic_m2_kg (M,) Cd*A/m [m^2/kg]; durations_s (M,) s
    -> (M, 6). Two-body + J2 + drag (``hybridorbit.astro.dynamics.state_derivative``),
    classical RK4 (Butcher 2016 eq. 235a) with n equal steps per row, n = ceil(max|T| / step_s),
    so every row ends exactly at its own time.
    """
    rv = np.asarray(rv, dtype=np.float64)
    dur = np.asarray(durations_s, dtype=np.float64)
    m = rv.shape[0]
    n = math.ceil(float(np.max(np.abs(dur))) / step_s - 1e-9) if m else 0
    if n == 0:
        return rv.copy()
    fm, sc = _coast_model(np.asarray(ballistic_m2_kg, dtype=np.float64))
    s = np.concatenate([rv, np.ones((m, 1))], axis=1)
    h = (dur / n)[:, None]
    zero = np.zeros((m, 3))
    for _ in range(n):
        k1 = state_derivative(s, zero, fm, sc)
        k2 = state_derivative(s + 0.5 * h * k1, zero, fm, sc)
        k3 = state_derivative(s + 0.5 * h * k2, zero, fm, sc)
        k4 = state_derivative(s + h * k3, zero, fm, sc)
        s = s + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return s[:, :6]


def true_encounter(
    primary_rv: Array,
    secondary_rv: Array,
    b_primary: Array,
    b_secondary: Array,
    cov_pos: Array,
    hbr_m: Array,
) -> tuple[Array, Array, Array]:
    """Re-find closest approach near TCA and evaluate Pc there.

    Shapes: primary_rv, secondary_rv (M, 6) at the nominal TCA; b_* (M,) Cd*A/m; cov_pos
    (M, 3, 3) combined ECI position covariance kept from the CDM [m^2]; hbr_m (M,) m
    -> t_shift (M,) s, miss (M,) m, Pc (M,).

    The rectilinear time of closest approach is used to propagate both objects there (one short
    RK4 coast), and repeated once, so that curvature over a long TCA shift is accounted for.
    """
    p, s = np.array(primary_rv), np.array(secondary_rv)
    shift = np.zeros(p.shape[0])
    for _ in range(2):
        t_ca, _, _ = closest_approach(s[:, :3] - p[:, :3], s[:, 3:] - p[:, 3:])
        both = propagate_coast(
            np.concatenate([p, s]),
            np.concatenate([b_primary, b_secondary]),
            np.concatenate([t_ca, t_ca]),
        )
        p, s = both[: p.shape[0]], both[p.shape[0] :]
        shift = shift + t_ca
    r_rel, v_rel = s[:, :3] - p[:, :3], s[:, 3:] - p[:, 3:]
    _, _, miss = closest_approach(r_rel, v_rel)
    pc = foster_pc(r_rel, v_rel, cov_pos, hbr_m)
    return shift, miss, np.atleast_1d(pc)


def _foster(m2: Array, c2: Array, hbr: Array | float) -> Array:
    return np.atleast_1d(collision_probability_2d(m2, c2, hbr))


def _surrogate_steps(m0: Array, g: Array, c2: Array, hbr: float, pc_max: float) -> Array:
    """Smallest s > 0 with q(m0 + s g) = q*, the small-disc contour Pc = pc_max.

    Pc ~ R^2 / (2 sqrt(det C)) exp(-q / 2), q = m^T C^-1 m (the first term of Chan's series,
    exact as R / sigma -> 0), so Pc = pc_max is the ellipse q = q*. Shapes: m0 (2,), g (K, 2)
    -> (K,) (inf where g is parallel to nothing useful).
    """
    ci = np.linalg.inv(c2)
    q_star = 2.0 * math.log(hbr**2 / (2.0 * math.sqrt(float(np.linalg.det(c2))) * pc_max))
    c = float(m0 @ ci @ m0) - q_star
    if c >= 0.0:
        # The surrogate thinks we are already outside (R not small vs sigma): aim one sigma out.
        c = -1.0 - 0.1 * float(m0 @ ci @ m0)
    a = np.einsum("ki,ij,kj->k", g, ci, g)
    b = g @ ci @ m0
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (-b + np.sqrt(b * b - a * c)) / a
    return np.where(a > 0, s, np.inf)


def _first_safe_step(
    m0: Array, g: Array, c2: Array, hbr: float, pc_max: float, s_guess: Array
) -> Array:
    """Smallest s with Foster Pc(m0 + s g) <= pc_max along each direction g (K, 2) -> (K,).

    Pc along a line is log-concave (a Gaussian convolved with a disc), hence unimodal: with
    Pc(0) > pc_max there is exactly one downward crossing, which bisection finds.
    """
    k = g.shape[0]
    hi = np.where(np.isfinite(s_guess), 2.0 * s_guess, 1.0)
    hi = np.maximum(hi, 1e-6)
    for _ in range(40):  # grow brackets until every direction is safe at hi
        pc_hi = _foster(m0 + hi[:, None] * g, np.broadcast_to(c2, (k, 2, 2)), hbr)
        bad = pc_hi > pc_max
        if not np.any(bad):
            break
        hi = np.where(bad, 2.0 * hi, hi)
    lo = np.zeros(k)
    for _ in range(_N_BISECT):
        mid = 0.5 * (lo + hi)
        pc = _foster(m0 + mid[:, None] * g, np.broadcast_to(c2, (k, 2, 2)), hbr)
        safe = pc <= pc_max
        hi = np.where(safe, mid, hi)
        lo = np.where(safe, lo, mid)
    return np.where(np.isfinite(hi), hi, np.inf)


def _min_norm_dv(a: Array, m0: Array, c2: Array, hbr: float, pc_max: float) -> Array:
    """Smallest-norm dv (3,) with Foster Pc(m0 + A dv) = pc_max; A (2, 3) m per m/s."""
    u, sig, vt = np.linalg.svd(a, full_matrices=False)  # A = U diag(sig) Vt
    us = u * sig  # m = m0 + (U Sigma) w, dv = Vt^T w, |dv| = |w|
    th = np.linspace(0.0, 2.0 * math.pi, _N_SURROGATE_ANGLES, endpoint=False)
    dirs = np.stack([np.cos(th), np.sin(th)], axis=-1)
    s_sur = _surrogate_steps(m0, dirs @ us.T, c2, hbr, pc_max)
    best = float(th[int(np.argmin(s_sur))])
    fan = best + np.deg2rad(np.linspace(-_FAN_HALF_DEG, _FAN_HALF_DEG, _N_FAN))
    coarse = best + np.linspace(0.0, 2.0 * math.pi, _N_COARSE, endpoint=False)[1:]
    th2 = np.concatenate([fan, coarse])
    dirs2 = np.stack([np.cos(th2), np.sin(th2)], axis=-1)
    guess = _surrogate_steps(m0, dirs2 @ us.T, c2, hbr, pc_max)
    s = _first_safe_step(m0, dirs2 @ us.T, c2, hbr, pc_max, guess)
    i = int(np.argmin(s))
    return vt.T @ (s[i] * dirs2[i])


@dataclass(frozen=True)
class _Events:
    """K conjunctions stacked for batched planning (SI units)."""

    primary_tca: Array
    """(K, 6) primary position [m] and velocity [m/s] at TCA."""
    secondary_tca: Array
    """(K, 6) the same for the secondary."""
    ballistic_primary: Array
    """(K,) Cd*A/m of the primary [m^2/kg] (0 when the CDM gives none)."""
    ballistic_secondary: Array
    """(K,) the same for the secondary."""
    lead_s: Array
    """(K,) burn time before TCA [s]: lead_orbits primary periods."""
    cov_pos: Array
    """(K, 3, 3) combined position covariance at TCA, ECI [m^2]."""
    hbr_m: Array
    """(K,) hard-body radius [m]."""
    cov1: Array
    """(K, 6, 6) primary ECI covariance at TCA."""
    cov2: Array
    """(K, 6, 6) secondary ECI covariance at TCA."""
    use_3d: NDArray[np.bool_]
    """(K,) burns are verified with 3D-Nc (the event's chosen method), else Foster."""
    target_2d: Array
    """(K,) Foster Pc the linear stage aims at: pc_max times the event's Foster/chosen ratio."""

    @classmethod
    def stack(
        cls,
        records: Sequence[Conjunction],
        lead_orbits: float,
        use_3d: NDArray[np.bool_],
        target_2d: Array,
    ) -> _Events:
        return cls(
            primary_tca=np.stack(
                [np.concatenate([r.primary.r_m, r.primary.v_m_s]) for r in records]
            ),
            secondary_tca=np.stack(
                [np.concatenate([r.secondary.r_m, r.secondary.v_m_s]) for r in records]
            ),
            ballistic_primary=np.array([r.primary.cd_area_over_mass_m2_kg or 0.0 for r in records]),
            ballistic_secondary=np.array(
                [r.secondary.cd_area_over_mass_m2_kg or 0.0 for r in records]
            ),
            lead_s=np.array(
                [lead_orbits * _period_s(r.primary.r_m, r.primary.v_m_s) for r in records]
            ),
            cov_pos=np.stack([r.cov_pos_combined_eci for r in records]),
            hbr_m=np.array([r.hbr_m for r in records]),
            cov1=np.stack([r.primary.cov_eci for r in records]),
            cov2=np.stack([r.secondary.cov_eci for r in records]),
            use_3d=use_3d,
            target_2d=target_2d,
        )


def _sensitivities_at_tca(ev: _Events, p_burn: Array, s_burn: Array, q: Array) -> tuple:
    """Forward from the burn time with the primary nominal and nudged by FD_DV_M_S along R, T
    and N: (primary (K, 6) and secondary (K, 6) at TCA, d r_primary(TCA) / d dv (K, 3, 3) [s])."""
    k = p_burn.shape[0]
    b1, b2, lead = ev.ballistic_primary, ev.ballistic_secondary, ev.lead_s
    # Rows: nominal primary, primary + eps along R, T, N, secondary.
    rows = [p_burn]
    for j in range(3):
        pert = p_burn.copy()
        pert[:, 3:] += FD_DV_M_S * q[:, j, :]
        rows.append(pert)
    rows.append(s_burn)
    fwd = propagate_coast(np.concatenate(rows), np.concatenate([b1] * 4 + [b2]), np.tile(lead, 5))
    p_nom, s_nom = fwd[:k], fwd[4 * k :]
    sens = np.stack([(fwd[(j + 1) * k : (j + 2) * k, :3] - p_nom[:, :3]) for j in range(3)], -1)
    sens /= FD_DV_M_S  # (k, 3, 3): column j = d r_primary(TCA) / d dv_j [s]
    return p_nom, s_nom, sens


def _linear_burns(ev: _Events, p_nom: Array, s_nom: Array, sens: Array, pc_max: float) -> Array:
    """(K, 3) min-norm RTN burns [m/s] of the linearised encounter (:func:`_min_norm_dv`)."""
    r_rel = s_nom[:, :3] - p_nom[:, :3]
    v_rel = s_nom[:, 3:] - p_nom[:, 3:]
    bmat = encounter_frame(r_rel, v_rel)  # (k, 2, 3)
    m0 = np.einsum("kij,kj->ki", bmat, r_rel)
    amat = -np.einsum("kij,kjl->kil", bmat, sens)  # miss = r_sec - r_pri
    c2 = bmat @ ev.cov_pos @ np.swapaxes(bmat, -1, -2)
    return np.stack(
        [
            _min_norm_dv(amat[i], m0[i], c2[i], float(ev.hbr_m[i]), float(ev.target_2d[i]))
            for i in range(p_nom.shape[0])
        ]
    )


def _verify_scaled_burns(
    ev: _Events,
    p_burn: Array,
    s_burn: Array,
    q: Array,
    dv_lin: Array,
    scales: Array = _VERIFY_SCALES,
) -> tuple[Array, Array, Array, Array]:
    """True propagation of each burn times every _VERIFY_SCALES factor, closest approach
    re-found: (dv (K*S, 3) RTN [m/s], TCA shift [s], miss [m], Pc), rows event-major."""
    k, n_sc = p_burn.shape[0], scales.size
    b1, b2, lead = ev.ballistic_primary, ev.ballistic_secondary, ev.lead_s
    dv_all = (dv_lin[:, None, :] * scales[None, :, None]).reshape(-1, 3)
    rep = np.repeat(np.arange(k), n_sc)
    p_try = p_burn[rep].copy()
    p_try[:, 3:] += np.einsum("mji,mj->mi", q[rep], dv_all)  # RTN -> ECI: Q^T dv
    out = propagate_coast(
        np.concatenate([p_try, s_burn]),
        np.concatenate([b1[rep], b2]),
        np.concatenate([lead[rep], lead]),
    )
    p_tca, s_tca = out[: k * n_sc], out[k * n_sc :][rep]
    shift, miss, pc = true_encounter(p_tca, s_tca, b1[rep], b2[rep], ev.cov_pos[rep], ev.hbr_m[rep])
    rows3 = np.nonzero(ev.use_3d[rep])[0]
    if rows3.size:
        # Events whose 2D assumptions fail are verified with 3D-Nc on the burned states
        # (covariances kept from the CDM), batched over every event and scale.
        res = nc3d_batch(
            p_tca[rows3, :3],
            p_tca[rows3, 3:],
            ev.cov1[rep][rows3],
            s_tca[rows3, :3],
            s_tca[rows3, 3:],
            ev.cov2[rep][rows3],
            ev.hbr_m[rep][rows3],
        )
        pc = pc.copy()
        pc[rows3] = res.pc
    return dv_all, shift, miss, pc


def plan_avoidance(
    records: Sequence[Conjunction],
    pc_max: float = PC_MAX_DEFAULT,
    lead_orbits: float = LEAD_ORBITS_DEFAULT,
    use_3d: Sequence[bool] | NDArray[np.bool_] | None = None,
    pc_ratio: Sequence[float] | Array | None = None,
) -> list[Maneuver]:
    """Smallest impulsive burns of each record's primary that bring Pc to pc_max (batched).

    Every record is planned (callers pass those with Pc > pc_max). Steps, all events at once:
    (1) back-propagate both objects from TCA by lead_orbits primary periods; (2) forward again
    with the primary nominal and with FD_DV_M_S impulses along R, T and N -> S (3x3); (3) the
    linear min-norm problem (:func:`_min_norm_dv`); (4) verification by true propagation over a
    few scales of the linear dv; the smallest scale with Pc < pc_max is returned.

    :param use_3d: per record, decide with 3D-Nc (the auto choice) rather than Foster: the
        linear stage then aims at Foster Pc = pc_max / pc_ratio (the event's chosen-to-Foster
        ratio, held fixed for a small burn) and the verification computes 3D-Nc itself.
    :param pc_ratio: per record, chosen-method Pc / Foster Pc at the nominal states.
    """
    if not records:
        return []
    if not 0.0 < pc_max < 1.0:
        raise ValueError(f"pc_max: {pc_max} (allowed: 0 < pc_max < 1)")
    lo, hi = LEAD_ORBITS_RANGE
    if not lo <= lead_orbits <= hi:
        raise ValueError(f"lead_orbits: {lead_orbits} (allowed: [{lo:g}, {hi:g}] orbits)")
    k = len(records)
    flag3 = np.zeros(k, dtype=bool) if use_3d is None else np.asarray(use_3d, dtype=bool)
    ratio = np.ones(k) if pc_ratio is None else np.asarray(pc_ratio, dtype=np.float64)
    # pc_ratio is chosen / Foster: the shared rule of the 2D stage's aim (conjunction.decide).
    target = np.clip(two_d_target(pc_max, ratio, np.ones(k), flag3), 1e-300, 0.5)
    ev = _Events.stack(records, lead_orbits, flag3, target)
    back = propagate_coast(
        np.concatenate([ev.primary_tca, ev.secondary_tca]),
        np.concatenate([ev.ballistic_primary, ev.ballistic_secondary]),
        np.tile(-ev.lead_s, 2),
    )
    p_burn, s_burn = back[:k], back[k:]
    q = rtn_basis(p_burn[:, :3], p_burn[:, 3:])  # (k, 3, 3) rows R, T, N
    p_nom, s_nom, sens = _sensitivities_at_tca(ev, p_burn, s_burn, q)
    dv_lin = _linear_burns(ev, p_nom, s_nom, sens, pc_max)
    dv_all, shift, miss, pc = _verify_scaled_burns(ev, p_burn, s_burn, q, dv_lin)
    n_sc = _VERIFY_SCALES.size
    # The 2D linear stage only guesses the direction and size for 3D-decided events: where no
    # scale is safe, keep the direction, bracket the size by doubling (2 ... 2^_N_GROW_3D, one
    # batch), then verify the usual fine scales from the last unsafe power of two.
    unsafe = ~(pc.reshape(k, n_sc) < pc_max).any(axis=1) & ev.use_3d
    if unsafe.any():
        sel = np.nonzero(unsafe)[0]
        sub = _Events(**{f: getattr(ev, f)[sel] for f in ev.__dataclass_fields__})
        powers = np.power(2.0, np.arange(1, _N_GROW_3D + 1), dtype=np.float64)
        _, _, _, pcg = _verify_scaled_burns(
            sub, p_burn[sel], s_burn[sel], q[sel], dv_lin[sel], powers
        )
        safe = pcg.reshape(sel.size, powers.size) < pc_max
        first = np.where(safe.any(axis=1), np.argmax(safe, axis=1), powers.size - 1)
        base = np.where(first > 0, powers[np.maximum(first - 1, 0)], 1.0)
        base = np.where(safe.any(axis=1), base, powers[-1])
        dv_lin[sel] = dv_lin[sel] * base[:, None]
        d2, sh2, mi2, pc2 = _verify_scaled_burns(sub, p_burn[sel], s_burn[sel], q[sel], dv_lin[sel])
        rows = (sel[:, None] * n_sc + np.arange(n_sc)).ravel()
        dv_all[rows], shift[rows], miss[rows], pc[rows] = d2, sh2, mi2, pc2
    results = []
    for i in range(k):
        ok = np.nonzero(pc[i * n_sc : (i + 1) * n_sc] < pc_max)[0]
        idx = i * n_sc + (int(ok[0]) if ok.size else n_sc - 1)
        dv = float(np.linalg.norm(dv_all[idx]))
        warning = None
        if not ok.size:
            warning = (
                f"Pc {float(pc[idx]):.3g} still above {pc_max:g} after "
                f"{2 ** (_N_GROW_3D + 1) if ev.use_3d[i] else 2}x the linear dv"
            )
        if dv > MAX_DV_M_S:
            warning = (
                f"|dv| {dv:.4g} m/s exceeds the {MAX_DV_M_S:g} m/s sanity limit of an avoidance "
                f"burn (lead {lead_orbits:g} orbit(s) too short, or no small burn exists)"
            )
        results.append(
            Maneuver(
                dv_rtn_m_s=dv_all[idx].copy(),
                dv_m_s=dv,
                burn_time_utc=records[i].tca_utc - timedelta(seconds=float(ev.lead_s[i])),
                lead_orbits=lead_orbits,
                lead_s=float(ev.lead_s[i]),
                pc_after=float(pc[idx]),
                miss_after_m=float(miss[idx]),
                tca_shift_s=float(shift[idx]),
                dv_linear_m_s=float(np.linalg.norm(dv_lin[i])),
                converged=warning is None,
                warning=warning,
            )
        )
    return results


def assess(
    records: Sequence[Conjunction],
    pc_max: float = PC_MAX_DEFAULT,
    lead_orbits: float = LEAD_ORBITS_DEFAULT,
    methods: Sequence[str] = (),
    confidence: float = 0.95,
) -> list[Assessment]:
    """Assess every record; plan burns (batched) for those whose chosen-method Pc > pc_max.

    The decision Pc is the "auto" method's (Foster where the 2D assumptions hold for the event,
    3D-Nc otherwise, :mod:`hybridorbit.conjunction.choice`); ``methods`` adds any of
    :data:`hybridorbit.conjunction.api.METHODS` to the report, each batched over the records.
    """
    if not records:
        return []
    r_rel = np.stack([r.r_rel_m for r in records])
    v_rel = np.stack([r.v_rel_m_s for r in records])
    cov = np.stack([r.cov_pos_combined_eci for r in records])
    hbr = np.array([r.hbr_m for r in records])
    # The 2D Pc as CARA computes it from a CDM (the whole miss in the plane): "foster".
    pc = np.atleast_1d(foster_pc(miss_at_nominal_tca(r_rel, v_rel), v_rel, cov, hbr))
    r1, v1, c1, r2, v2, c2 = (
        np.stack(x) for x in zip(*[conjunction_arrays(r) for r in records], strict=True)
    )
    auto = collision_probability_batch(r1, v1, c1, r2, v2, c2, hbr, "auto")
    extra = {
        m: collision_probability_batch(r1, v1, c1, r2, v2, c2, hbr, m, confidence)
        for m in dict.fromkeys(methods)
        if m != "auto"
    }
    pc_dec = np.array([a.pc for a in auto])
    use_3d = np.array([a.method != "foster" for a in auto])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = pc_dec / pc
    need = [i for i in range(len(records)) if pc_dec[i] > pc_max]
    plans = plan_avoidance(
        [records[i] for i in need], pc_max, lead_orbits, use_3d[need], ratio[need]
    )
    by_index = dict(zip(need, plans, strict=True))
    return [
        Assessment(
            record=r,
            miss_distance_m=float(np.linalg.norm(r_rel[i])),
            relative_speed_m_s=float(np.linalg.norm(v_rel[i])),
            pc=float(pc[i]),
            validity=method_validity(r),
            maneuver=by_index.get(i),
            pc_max=pc_max,
            choice=auto[i],
            methods={m: res[i] for m, res in extra.items()},
        )
        for i, r in enumerate(records)
    ]
