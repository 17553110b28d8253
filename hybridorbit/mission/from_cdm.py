"""A closed-loop mission built from a real conjunction (a CCSDS CDM read by
`hybridorbit.conjunction.cdm`).

Geometry: mission time t = 0 is ``lead_orbits`` primary periods before the CDM's TCA (rounded
to the decision grid), so the planned TCA is ``tca_s = lead``. Our spacecraft starts on the
CDM primary's state propagated back to t = 0, the object on the CDM secondary's state
propagated back to its appear time; both with the env's own dynamics (two-body + J2 + drag, RK4
10 s steps, `hybridorbit.mission.encounters.propagate_rows`): the spacecraft with the env's
spacecraft model (its Cd*A/m), the object with the CDM's CD_AREA_OVER_MASS. If nobody thrusts,
the env brings both back to the CDM's TCA states (to the integrator's round-trip error, mm).

Tasks: Maintain from t = 0 on the starting mean a and i; an Avoid window around TCA, opening
``window_before_s`` before it (default half an orbit: where an along-track burn is most
effective) and closing the encounter kind's tracking window after it (600 s crossing, 900 s
proximity; proximity when |v_rel| < 100 m/s, the lower bound of the crossing class).

Covariances: the object carries the CDM's primary and secondary covariances at TCA
(`Debris.tca_covariances`); the avoidance planner decides on them, with the auto method, in
place of the navigator's track covariance (the sensor's, which knows nothing of the CDM).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, validate_states
from hybridorbit.astro.elements import mean_elements
from hybridorbit.astro.frames import relative_state_rtn
from hybridorbit.conjunction.cdm import Conjunction
from hybridorbit.mission.distances import D_SAFE_CROSSING_M, D_SAFE_PROXIMITY_M
from hybridorbit.mission.encounters import (
    CROSSING_SPEED_RANGE,
    CROSSING_WINDOW_S,
    DEBRIS_MASS_KG,
    GEN_STEP_S,
    PROXIMITY_WINDOW_S,
    debris_spacecraft,
    propagate_rows,
)
from hybridorbit.mission.tasks import Avoid, Debris, Maintain, Mission

Array = NDArray[np.float64]

__all__ = ["flown_encounter", "flown_states", "mission_from_cdm"]

DT_S: float = 30.0
"""Decision period the mission's times are rounded to [s] (the env's, a multiple of 10 s)."""


def _period_s(r: Array, v: Array) -> float:
    inv_a = 2.0 / float(np.linalg.norm(r)) - float(v @ v) / MU_EARTH
    if not inv_a > 0:
        raise ValueError(f"primary orbit: 1/a = {inv_a:.3g} 1/m (allowed: > 0, bound orbit)")
    return 2.0 * math.pi * math.sqrt(inv_a**-3 / MU_EARTH)


def _grid(t: float) -> float:
    return DT_S * round(t / DT_S)


def mission_from_cdm(
    record: Conjunction,
    lead_orbits: float = 1.0,
    window_before_s: float | None = None,
    spacecraft: Spacecraft | None = None,
    force_model: ForceModel | None = None,
) -> Mission:
    """Mission of one real conjunction: Maintain from t = 0, Avoid around the CDM's TCA.

    :param record: a parsed CDM (`hybridorbit.conjunction.cdm.read_cdm`).
    :param lead_orbits: mission start before TCA in primary periods, (0, 10].
    :param window_before_s: Avoid window opening before TCA [s], (0, lead]; default half an
        orbit (clipped to the lead).
    :param spacecraft: our spacecraft (default `Spacecraft()`; its wet mass and Cd*A/m are used).
    :param force_model: truth force model of the back-propagation (default nominal).
    :raises ValueError: out-of-range arguments or a state below 100 km after back-propagation.
    """
    if not 0.0 < lead_orbits <= 10.0:
        raise ValueError(f"lead_orbits: {lead_orbits} (allowed: 0 < lead_orbits <= 10)")
    sc = spacecraft or Spacecraft()
    fm = force_model or ForceModel()
    p, s = record.primary, record.secondary
    period = _period_s(p.r_m, p.v_m_s)
    tca_s = max(_grid(lead_orbits * period), DT_S)
    before = 0.5 * period if window_before_s is None else window_before_s
    if not 0.0 < before:
        raise ValueError(f"window_before_s: {window_before_s} (allowed: > 0 s)")
    appear_s = max(0.0, GEN_STEP_S * round((tca_s - min(before, tca_s)) / GEN_STEP_S))

    x_sat = np.concatenate([p.r_m, p.v_m_s, [sc.wet_mass_kg]])[None]
    x0 = propagate_rows(x_sat, np.array([-tca_s]), GEN_STEP_S, fm, sc)[0]
    b_obj = float(s.cd_area_over_mass_m2_kg or 0.0)
    x_obj = np.concatenate([s.r_m, s.v_m_s, [DEBRIS_MASS_KG]])[None]
    obj0 = propagate_rows(
        x_obj, np.array([appear_s - tca_s]), GEN_STEP_S, fm, debris_spacecraft(b_obj)
    )[0]
    validate_states(np.stack([x0, obj0]))

    speed = float(np.linalg.norm(record.v_rel_m_s))
    kind = "crossing" if speed >= CROSSING_SPEED_RANGE[0] else "proximity"
    window = CROSSING_WINDOW_S if kind == "crossing" else PROXIMITY_WINDOW_S
    d_safe = D_SAFE_CROSSING_M if kind == "crossing" else D_SAFE_PROXIMITY_M
    rho, _ = relative_state_rtn(p.r_m, p.v_m_s, s.r_m, s.v_m_s)
    depart_s = tca_s + window
    debris = Debris(
        appear_s=appear_s,
        depart_s=depart_s,
        state0=obj0,
        ballistic_m2_kg=b_obj,
        kind=kind,
        tca_s=tca_s,
        miss_m=float(np.linalg.norm(record.r_rel_m)),
        rel_speed_m_s=speed,
        d_safe_m=d_safe,
        miss_vector_rtn=np.asarray(rho, dtype=np.float64),
        # The avoidance decision's Pc on the CDM's covariances at TCA (not the navigator's
        # track, whose covariance is the sensor's): the same Pc `run --cdm` reports.
        tca_covariances=np.stack([p.cov_eci, s.cov_eci]),
    )
    mean = mean_elements(x0[:3], x0[3:6], fm.mu, fm.j2, fm.r_body)
    tasks = (
        Maintain(0.0, float(mean[0]), float(mean[3])),
        Avoid(appear_s, depart_s, (0,), d_safe),
    )
    duration = _grid(depart_s + 0.25 * period)
    return Mission(
        name=f"cdm-{record.message_id}",
        tasks=tasks,
        duration_s=duration,
        initial_state=x0,
        debris=(debris,),
    )


def flown_encounter(record: Conjunction, series: dict[str, Any]) -> dict[str, float]:
    """Closest approach and Pc of a flown `mission_from_cdm` episode against the CDM's secondary.

    The closest approach is found between decision samples from the truth's relative state at
    the sample before it (straight-line relative motion over one period, the 2D Pc's own
    short-encounter assumption); the Pc is Foster's on that miss with the CDM's covariances at
    TCA and hard-body radius (what an operator would report for the manoeuvred orbit).

    :param series: `hybridorbit.closedloop.loop.run_episode`'s series (truth and debris states).
    :returns: ``miss_m``, ``pc``, ``t_ca_s`` (mission time of the closest approach) and
        ``relative_speed_m_s``.
    """
    from hybridorbit.conjunction.probability import closest_approach, foster_pc

    t = np.asarray(series["t_s"], dtype=np.float64)
    rel = np.asarray(series["debris_state"])[:, 0, :6] - np.asarray(series["truth_state"])[:, :6]
    seen = np.all(np.isfinite(rel), axis=1)
    if not np.any(seen):
        raise ValueError("series: the CDM's secondary was never visible in this episode")
    dt = np.append(np.diff(t), 0.0)[seen]
    t, r, v = t[seen], rel[seen, :3], rel[seen, 3:]
    t_ca, _, _ = closest_approach(r, v)
    # Each sample speaks only for its own decision period.
    tau = np.clip(t_ca, 0.0, dt)
    miss = r + v * tau[:, None]
    dist = np.linalg.norm(miss, axis=1)
    k = int(np.argmin(dist))
    pc = foster_pc(miss[k], v[k], record.cov_pos_combined_eci, record.hbr_m)
    return {
        "miss_m": float(dist[k]),
        "pc": float(pc),
        "t_ca_s": float(t[k] + tau[k]),
        "relative_speed_m_s": float(np.linalg.norm(v[k])),
    }


def flown_states(series: dict[str, Any], t_ca_s: float) -> tuple[Array, Array]:
    """Truth (our spacecraft) and secondary ECI states (6,) at mission time ``t_ca_s``.

    Taken from the last decision sample at or before ``t_ca_s`` and moved on in straight lines
    (the same short step :func:`flown_encounter` uses to find the closest approach), so that
    any Pc method can be evaluated on the flown geometry with the CDM's covariances.
    """
    t = np.asarray(series["t_s"], dtype=np.float64)
    truth = np.asarray(series["truth_state"])[:, :6]
    debris = np.asarray(series["debris_state"])[:, 0, :6]
    ok = np.all(np.isfinite(debris), axis=1) & (t <= t_ca_s + 1e-9)
    k = int(np.nonzero(ok)[0][-1])
    tau = t_ca_s - t[k]
    p, s = truth[k].astype(np.float64), debris[k].astype(np.float64)
    p = np.concatenate([p[:3] + tau * p[3:], p[3:]])
    s = np.concatenate([s[:3] + tau * s[3:], s[3:]])
    return p, s
