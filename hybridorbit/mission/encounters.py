"""Debris encounters built from the geometry a scenario needs, and debris ephemerides.

Construction (docs/ARCHITECTURE.md "Two kinds of encounter"): choose the time of closest approach
(TCA), the miss vector in the encounter plane and the relative velocity; propagate the
spacecraft's NO-THRUST truth trajectory to TCA with the same dynamics the env uses (RK4, 10 s
steps, two-body + J2 + drag); place the object at r_sat(TCA) + miss with v_sat(TCA) + v_rel
(miss perpendicular to v_rel, so d|rho|^2/dt = 0 at TCA); then integrate the object BACKWARD
to its appear time (RK4 with negative steps). If nobody thrusts, the object comes back to the
planned miss at the planned TCA (tested by fine propagation: within 1 %).

Debris feel two-body + J2 + drag with their own ballistic coefficient Cd*A/m; they never thrust,
so their trajectories do not depend on the controller and the env precomputes them
(`build_ephemeris`) on its decision grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, rk4_step, state_derivative
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.astro.vectors import cross
from hybridorbit.mission.distances import D_SAFE_CROSSING_M

Array = NDArray[np.float64]

GEN_STEP_S: float = 10.0
"""RK4 step of encounter generation [s]; equals the env's substep (dt 30 s / 3), so the env's
no-thrust trajectory is the one the encounter was placed on."""
DEBRIS_MASS_KG: float = 1.0
"""Mass slot of debris states; drag uses Cd*A/m through a 1 m^2, 1 kg surrogate."""
CROSSING_SPEED_RANGE: tuple[float, float] = (100.0, 14000.0)
"""Allowed relative speeds of crossing conjunctions [m/s]."""
PROXIMITY_SPEED_RANGE: tuple[float, float] = (0.5, 5.0)
"""Allowed relative speeds of proximity objects [m/s]."""
CROSSING_WINDOW_S: float = 600.0
"""A crossing object stays tracked this long after its TCA [s]."""
PROXIMITY_WINDOW_S: float = 900.0
"""A proximity object stays tracked this long after its TCA [s]."""


@dataclass(frozen=True)
class EncounterSpec:
    """Planned geometry of one encounter (what a scenario asks for)."""

    kind: str
    """"crossing" or "proximity"."""
    appear_s: float
    """Time the object becomes visible [s] (rounded to GEN_STEP_S)."""
    tca_s: float
    """Planned time of closest approach [s] (rounded to GEN_STEP_S)."""
    miss_m: float
    """Planned miss distance [m] (> 0)."""
    rel_speed_m_s: float
    """Relative speed at TCA [m/s]: proximity 0.5-5, crossing 100-14000."""
    miss_angle_rad: float = 0.0
    """Angle of the miss vector in the encounter plane, from the radial-most direction [rad]."""
    crossing_angle_sign: float = 1.0
    """Side the crossing object comes from (+1 / -1), i.e. sign of the rotation about R."""
    flight_path_rad: float = 0.0
    """Crossing: flight-path angle of the object's velocity (0: circular-like) [rad]."""
    rel_direction_rtn: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """Proximity: direction of v_rel in the spacecraft RTN frame (normalised here)."""
    ballistic_m2_kg: float = 0.01
    """Object's Cd*A/m [m^2/kg]."""
    d_safe_m: float = D_SAFE_CROSSING_M
    """Safety distance [m] (> 0); the scenario sets give proximity objects
    ``D_SAFE_PROXIMITY_M``."""

    def __post_init__(self) -> None:
        if self.kind not in ("crossing", "proximity"):
            raise ValueError(f"EncounterSpec.kind: got {self.kind!r}, allowed crossing|proximity")
        lo, hi = CROSSING_SPEED_RANGE if self.kind == "crossing" else PROXIMITY_SPEED_RANGE
        if not lo <= self.rel_speed_m_s <= hi:
            raise ValueError(
                f"EncounterSpec.rel_speed_m_s: got {self.rel_speed_m_s} for {self.kind}, "
                f"allowed [{lo}, {hi}] m/s"
            )
        if not self.miss_m > 0:
            raise ValueError(f"EncounterSpec.miss_m: got {self.miss_m}, allowed > 0 m")
        if not self.d_safe_m > 0:
            raise ValueError(f"EncounterSpec.d_safe_m: got {self.d_safe_m}, allowed > 0 m")
        if not 0 <= self.appear_s < self.tca_s:
            raise ValueError(
                f"EncounterSpec.appear_s: got {self.appear_s}, allowed [0, tca_s={self.tca_s})"
            )
        if self.ballistic_m2_kg < 0:
            raise ValueError(
                f"EncounterSpec.ballistic_m2_kg: got {self.ballistic_m2_kg}, allowed >= 0"
            )

    @property
    def depart_s(self) -> float:
        """End of the object's tracking window [s]."""
        window = CROSSING_WINDOW_S if self.kind == "crossing" else PROXIMITY_WINDOW_S
        return self.tca_s + window


MIN_PERIGEE_ALT_M: float = 250e3
"""Lowest perigee altitude a generated crossing object may have [m] (stays out of the dense
atmosphere over its whole tracking window, forward and backward)."""


def debris_spacecraft(ballistic_m2_kg: Array | float) -> Spacecraft:
    """Surrogate Spacecraft whose Cd*A/m equals ``ballistic_m2_kg`` for 1 kg states."""
    return Spacecraft(
        wet_mass_kg=2.0 * DEBRIS_MASS_KG,
        dry_mass_kg=0.5 * DEBRIS_MASS_KG,
        cd=np.asarray(ballistic_m2_kg, dtype=np.float64),
        area_m2=1.0,
    )


def propagate_rows(
    states: Array,
    durations_s: Array,
    h_s: float,
    force_model: ForceModel,
    spacecraft: Spacecraft,
) -> Array:
    """Coast each row for its own signed duration with RK4 steps of at most ``h_s`` (no thrust).

    Negative durations integrate backward (RK4 is time-symmetric in form; its error is O(h^5)
    per step either way). Rows whose time is used up stop (zero step). Shapes: states (M, 7),
    durations (M,) s -> (M, 7).
    """
    s = np.array(states, dtype=np.float64)
    remaining = np.abs(np.asarray(durations_s, dtype=np.float64)).copy()
    sign = np.sign(durations_s)
    zero = np.zeros((s.shape[0], 3))
    # Steps are counted up front so that float round-off cannot add a spurious tiny step.
    n_steps = int(np.max(np.ceil(remaining / h_s - 1e-9))) if remaining.size else 0
    for _ in range(n_steps):
        h = np.minimum(remaining, h_s)
        if np.all(h == h_s) and np.all(sign == sign[0]):
            s = rk4_step(s, zero, float(sign[0] * h_s), force_model, spacecraft)
        else:
            s = _rk4_rows(s, zero, (sign * h)[:, None], force_model, spacecraft)
        remaining = np.maximum(remaining - h, 0.0)
    return s


def _rk4_rows(s: Array, thrust: Array, h: Array, fm: ForceModel, sc: Spacecraft) -> Array:
    """Classical RK4 (Butcher 2016, eq. 235a) with a step length per row, h (M, 1) [s]."""
    k1 = state_derivative(s, thrust, fm, sc)
    k2 = state_derivative(s + 0.5 * h * k1, thrust, fm, sc)
    k3 = state_derivative(s + 0.5 * h * k2, thrust, fm, sc)
    k4 = state_derivative(s + h * k3, thrust, fm, sc)
    return s + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def _rot_about(axis: Array, angle: float, x: Array) -> Array:
    """Rodrigues rotation of vector x about unit axis by angle."""
    c, s = math.cos(angle), math.sin(angle)
    return x * c + cross(axis, x) * s + axis * np.dot(axis, x) * (1.0 - c)


def place_object(r_sat: Array, v_sat: Array, spec: EncounterSpec) -> tuple[Array, Array, Array]:
    """Object position and velocity at TCA for a spacecraft at (r_sat, v_sat), and miss in RTN.

    Crossing: the object's velocity is the spacecraft's rotated about the radial axis by the
    crossing angle theta (|v_rel| = 2 v sin(theta/2) for a horizontal pass) and tilted by the
    flight-path angle, keeping |v|: a near-circular object on another plane, as real crossing
    conjunctions are. Proximity: v_rel = speed * direction given in RTN.
    The miss vector lies in the encounter plane (perpendicular to v_rel).
    """
    basis = rtn_basis(r_sat, v_sat)
    r_hat, t_hat = basis[0], basis[1]
    v = float(np.linalg.norm(v_sat))
    if spec.kind == "crossing":
        gamma = spec.flight_path_rad
        cos_theta = (1.0 - spec.rel_speed_m_s**2 / (2.0 * v * v)) / math.cos(gamma)
        theta = spec.crossing_angle_sign * math.acos(float(np.clip(cos_theta, -1.0, 1.0)))
        v_dir = _rot_about(r_hat, theta, t_hat)
        v_obj = v * (math.cos(gamma) * v_dir + math.sin(gamma) * r_hat)
        v_rel = v_obj - v_sat
        perigee = float(np.linalg.norm(r_sat)) * (1.0 - abs(math.sin(gamma)))
        if perigee < R_EARTH + MIN_PERIGEE_ALT_M:
            raise ValueError(
                f"EncounterSpec.flight_path_rad: {gamma:.4f} rad puts the object's perigee at "
                f"{(perigee - R_EARTH) / 1e3:.0f} km altitude; allowed: perigee >= "
                f"{MIN_PERIGEE_ALT_M / 1e3:.0f} km (|sin g| <= 1 - (R_E + floor) / |r|)"
            )
    else:
        d = np.asarray(spec.rel_direction_rtn, dtype=np.float64)
        d = d / np.linalg.norm(d)
        v_rel = spec.rel_speed_m_s * (basis.T @ d)
    u_rel = v_rel / np.linalg.norm(v_rel)
    # Encounter-plane basis: e1 = radial direction with its v_rel component removed.
    e1 = r_hat - np.dot(r_hat, u_rel) * u_rel
    if np.linalg.norm(e1) < 1e-6:  # v_rel radial: use the transverse axis instead
        e1 = t_hat - np.dot(t_hat, u_rel) * u_rel
    e1 /= np.linalg.norm(e1)
    e2 = cross(u_rel, e1)
    miss = spec.miss_m * (math.cos(spec.miss_angle_rad) * e1 + math.sin(spec.miss_angle_rad) * e2)
    return r_sat + miss, v_sat + v_rel, basis @ miss


def on_gen_grid(t_s: float) -> float:
    """Time [s] rounded to the generation grid (multiples of GEN_STEP_S)."""
    return GEN_STEP_S * round(t_s / GEN_STEP_S)


def batched_force_model(force_models: Sequence[ForceModel]) -> ForceModel:
    """One force model whose J2 and density scales are (M,) arrays, one per given model; the
    rest (mu, J2, drag, ...) is the first model's."""
    return replace(
        force_models[0],
        j2_scale=np.array([float(np.asarray(fm.j2_scale)) for fm in force_models]),
        density_scale=np.array([float(np.asarray(fm.density_scale)) for fm in force_models]),
    )


def _coast_to_tca(
    initial_states: Array, fm: ForceModel, sc: Spacecraft, rows: list[tuple[int, int]], tca_s: Array
) -> Array:
    """The missions' no-thrust truth trajectories (RK4, GEN_STEP_S steps) from their initial
    states (M, 7), sampled for each encounter row (mission m, object k) at its TCA (R,) [s] on
    the grid: spacecraft states (R, 6)."""
    tca_step = np.round(tca_s / GEN_STEP_S).astype(np.int64)
    snap = np.zeros((len(rows), 6))
    s = np.array(initial_states, dtype=np.float64)
    zero = np.zeros((s.shape[0], 3))
    for step in range(1, int(tca_step.max()) + 1):
        s = rk4_step(s, zero, GEN_STEP_S, fm, sc)
        for i in np.flatnonzero(tca_step == step):
            snap[i] = s[rows[i][0], :6]
    return snap


def generate_debris(
    initial_states: Array,
    specs: Sequence[Sequence[EncounterSpec]],
    force_models: Sequence[ForceModel],
    spacecraft: Sequence[Spacecraft],
) -> list[list[dict[str, object]]]:
    """Place every encounter of a batch of missions (physics batched over missions and objects).

    ``initial_states`` (M, 7) are the missions' truth initial states, ``specs[m]`` the encounters
    of mission m, ``force_models[m]``/``spacecraft[m]`` its truth models (scalar scales).
    Returns per mission a list of keyword dicts for `tasks.Debris`.
    """
    rows = [(m, k) for m in range(len(specs)) for k in range(len(specs[m]))]
    out: list[list[dict[str, object]]] = [[] for _ in specs]
    if not rows:
        return out
    row_specs = [specs[m][k] for m, k in rows]
    fm_sat = batched_force_model(force_models)
    cds = np.array([float(np.asarray(sc.cd)) for sc in spacecraft])
    sc_sat = replace(spacecraft[0], cd=cds)
    tca = np.array([on_gen_grid(sp.tca_s) for sp in row_specs])
    snap = _coast_to_tca(initial_states, fm_sat, sc_sat, rows, tca)

    # The objects at TCA, then backward to their appear times (batched over all objects).
    obj = np.zeros((len(rows), 7))
    miss_rtn = np.zeros((len(rows), 3))
    for i, sp in enumerate(row_specs):
        r_obj, v_obj, miss_rtn[i] = place_object(snap[i, :3], snap[i, 3:], sp)
        obj[i, :3], obj[i, 3:6], obj[i, 6] = r_obj, v_obj, DEBRIS_MASS_KG
    back_s = np.array([on_gen_grid(sp.appear_s) for sp in row_specs]) - tca
    fm_obj = batched_force_model([force_models[m] for m, _ in rows])
    sc_obj = debris_spacecraft(np.array([sp.ballistic_m2_kg for sp in row_specs]))
    state0 = propagate_rows(obj, back_s, GEN_STEP_S, fm_obj, sc_obj)

    for i, ((m, _), sp) in enumerate(zip(rows, row_specs, strict=True)):
        out[m].append(
            {
                "appear_s": on_gen_grid(sp.appear_s),
                "depart_s": on_gen_grid(sp.tca_s) + (sp.depart_s - sp.tca_s),
                "state0": state0[i],
                "ballistic_m2_kg": sp.ballistic_m2_kg,
                "kind": sp.kind,
                "tca_s": on_gen_grid(sp.tca_s),
                "miss_m": sp.miss_m,
                "rel_speed_m_s": float(np.linalg.norm(obj[i, 3:6] - snap[i, 3:])),
                "d_safe_m": sp.d_safe_m,
                "miss_vector_rtn": miss_rtn[i],
            }
        )
    return out


@dataclass(frozen=True, eq=False)
class Ephemeris:
    """Debris truth states on a decision grid t_k = k dt, one window per object.

    Object j is visible at grid index k when first[j] <= k <= last[j]; its state there is
    ``states[j, k - first[j]]``. Shapes: first, last (J,) int; states (J, W, 6) float64.
    """

    dt_s: float
    first: NDArray[np.int64]
    last: NDArray[np.int64]
    states: Array


def build_ephemeris(
    debris: Sequence[object],
    dt_s: float,
    substeps: int,
    force_models: Sequence[ForceModel] | ForceModel,
) -> Ephemeris:
    """Propagate objects (`tasks.Debris`) on the grid k dt over their tracking windows (batched).

    Each object starts at its state0 (appear_s), takes one partial RK4 step to the first grid
    time >= appear_s, then steps of dt with ``substeps`` RK4 substeps (the env's own stepping).
    ``force_models`` is one truth model for all objects or one per object.
    """
    j = len(debris)
    if j == 0:
        return Ephemeris(dt_s, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 1, 6)))
    appear = np.array([d.appear_s for d in debris])  # type: ignore[attr-defined]
    depart = np.array([d.depart_s for d in debris])  # type: ignore[attr-defined]
    first = np.ceil(appear / dt_s - 1e-9).astype(np.int64)
    last = (np.ceil(depart / dt_s - 1e-9) - 1).astype(np.int64)
    last = np.maximum(last, first)
    width = int(np.max(last - first)) + 1
    fms = [force_models] * j if isinstance(force_models, ForceModel) else force_models
    fm = batched_force_model(fms)
    sc = debris_spacecraft(np.array([d.ballistic_m2_kg for d in debris]))  # type: ignore[attr-defined]
    s = np.stack([d.state0 for d in debris]).astype(np.float64)  # type: ignore[attr-defined]
    s = propagate_rows(s, first * dt_s - appear, dt_s, fm, sc)
    out = np.zeros((j, width, 6))
    out[:, 0] = s[:, :6]
    zero = np.zeros((j, 3))
    h = dt_s / substeps
    for w in range(1, width):
        for _ in range(substeps):
            s = rk4_step(s, zero, h, fm, sc)
        out[:, w] = s[:, :6]
    return Ephemeris(dt_s, first, last, out)


def debris_states_at(mission: object, t_s: float, base: ForceModel | None = None) -> Array:
    """States (K, 7) of a mission's objects at t_s (NaN rows where not visible), RK4 10 s steps."""
    debris = mission.debris  # type: ignore[attr-defined]
    out = np.full((len(debris), 7), np.nan)
    fm = mission.truth_force_model(base)  # type: ignore[attr-defined]
    idx = [i for i, d in enumerate(debris) if d.appear_s <= t_s < d.depart_s]
    if idx:
        s0 = np.stack([debris[i].state0 for i in idx])
        dur = np.array([t_s - debris[i].appear_s for i in idx])
        sc = debris_spacecraft(np.array([debris[i].ballistic_m2_kg for i in idx]))
        out[idx] = propagate_rows(s0, dur, GEN_STEP_S, fm, sc)
    return out
