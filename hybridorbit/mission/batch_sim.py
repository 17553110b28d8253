"""Batched mission simulation shared by the single env (N = 1) and the vector env (N members).

Pure numpy over the batch: one RK4 call for all spacecraft, debris from precomputed ephemerides
(debris never thrust, so their trajectories do not depend on the controller), rewards and
observations as array expressions. Episode ends are masks; resets copy rows from a
`MissionPool`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import G0, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.mission.encounters import build_ephemeris
from hybridorbit.mission.env_kernels import mean_elements_fast
from hybridorbit.mission.observation import (
    OBS_VERSION,
    OBS_VERSIONS,
    MissionTable,
    ObsLayout,
    compile_missions,
    encode_batch,
    task_indices,
)
from hybridorbit.mission.orbit_average import A_MAX_M, OrbitAverage, orbital_period_s
from hybridorbit.mission.perturbations import apply_actuator
from hybridorbit.mission.reward import (
    TERMS,
    RewardConfig,
    adaptive_weights,
    collision_risk,
    dv_distance,
    reward_terms,
    total_reward,
)
from hybridorbit.mission.tasks import Mission, window_overlap_s

Array = NDArray[np.float64]

REASONS: tuple[str, ...] = (
    "",
    "collision",
    "altitude_floor",
    "propellant_exhausted",
    "complete",
    "deadline_missed",
    "time_limit",
)
"""info["reason"] values; index = reason code. Codes 1-5 terminate, 6 truncates."""
_REASON_ARR = np.array(REASONS)
N_WINDOWS_MAX = 4

BatchFilter = Callable[
    [Array, Array, Array, Array, NDArray[np.bool_], Array], tuple[Array, Mapping[str, Any]]
]
"""Batched safety-filter hook: (t (N,), state (N,7), debris_rel_pos (N,K,3) ECI,
debris_rel_vel (N,K,3), mask (N,K), command (N,3) in the box) -> (filtered command (N,3),
record); the filtered command is held to the box again (`clip_to_box`)."""


@dataclass(frozen=True)
class EnvConfig:
    """Settings of the environments (single and vector)."""

    dt_s: float = 30.0
    """Decision period [s] (30 s for every shipped result and policy)."""
    substeps: int | None = None
    """RK4 substeps per decision; None: ceil(dt_s / 10 s) (10 s substeps)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights."""
    altitude_floor_m: float = 200e3
    """Episode ends (terminated) below this altitude [m]."""
    hard_body_m: float = 10.0
    """Collision (terminated) when an object comes closer than this within a step [m]."""
    n_debris_max: int = 5
    """Debris slots; missions with more objects are rejected (ValueError)."""
    spacecraft: Spacecraft = field(default_factory=Spacecraft)
    """Nominal spacecraft (truth applies the mission's Cd scale and mass error)."""
    force_model: ForceModel = field(default_factory=ForceModel)
    """Nominal force model (truth applies the mission's density and J2 scales)."""
    obs_pos_sigma_m: float = 0.0
    """Gaussian noise on observed positions (own and relative), 1 sigma per axis [m]."""
    obs_vel_sigma_m_s: float = 0.0
    """Gaussian noise on observed velocities, 1 sigma per axis [m/s]."""
    mission_sensor_noise: bool = True
    """Where obs_*_sigma is 0, use the mission's Perturbation.pos_sigma_m / vel_sigma_m_s (a
    sensor-noise sweep point then reaches the observations); the truth is never noisy."""
    obs_version: str = OBS_VERSION
    """Observation layout version, one of ``observation.OBS_VERSIONS`` (obs-v1: the shipped DDPG
    and hybrid planner; obs-v2: local-frame e-vector and Gauss steering features, the shipped
    SAC and SB3 baseline)."""

    def __post_init__(self) -> None:
        checks = {
            "dt_s": (self.dt_s > 0 and math.isfinite(self.dt_s), "> 0 s"),
            "altitude_floor_m": (self.altitude_floor_m >= 100e3, ">= 100e3 m"),
            "hard_body_m": (self.hard_body_m > 0, "> 0 m"),
            "n_debris_max": (0 <= self.n_debris_max <= 16, "[0, 16]"),
            "obs_pos_sigma_m": (self.obs_pos_sigma_m >= 0, ">= 0"),
            "obs_vel_sigma_m_s": (self.obs_vel_sigma_m_s >= 0, ">= 0"),
        }
        if self.substeps is not None:
            checks["substeps"] = (
                int(self.substeps) == self.substeps and self.substeps >= 1,
                "integer >= 1",
            )
        checks["obs_version"] = (self.obs_version in OBS_VERSIONS, str(list(OBS_VERSIONS)))
        for name, (ok, allowed) in checks.items():
            if not ok:
                raise ValueError(f"EnvConfig.{name}: got {getattr(self, name)}, allowed {allowed}")

    @property
    def layout(self) -> ObsLayout:
        """The observation layout of envs made with this config."""
        return ObsLayout(n_debris_max=self.n_debris_max, version=self.obs_version)

    @property
    def n_substeps(self) -> int:
        """RK4 substeps per decision."""
        return (
            int(self.substeps)
            if self.substeps is not None
            else max(1, math.ceil(self.dt_s / 10.0 - 1e-9))
        )

    def replace(self, **changes: Any) -> EnvConfig:
        """A validated copy with fields changed."""
        return replace(self, **changes)


@dataclass(frozen=True, eq=False)
class MissionPool:
    """Missions compiled for one env config: padded table plus debris ephemerides (M, K, W, 6)."""

    missions: tuple[Mission, ...]
    table: MissionTable
    eph_first: NDArray[np.int64]
    eph_last: NDArray[np.int64]
    eph_states: Array

    @property
    def size(self) -> int:
        """Number of missions."""
        return len(self.missions)

    @staticmethod
    def build(missions: Sequence[Mission], config: EnvConfig) -> MissionPool:
        """Compile ``missions`` and propagate their debris on the decision grid (batched)."""
        if len(missions) == 0:
            raise ValueError("missions: got an empty list, allowed >= 1 mission")
        k_n = config.n_debris_max
        table = compile_missions(missions, k_n)
        if table.windows.shape[1] > N_WINDOWS_MAX:
            raise ValueError(f"no_thrust_windows: at most {N_WINDOWS_MAX} per mission")
        pad = N_WINDOWS_MAX - table.windows.shape[1]
        table = replace(
            table, windows=np.pad(table.windows, ((0, 0), (0, pad), (0, 0)), constant_values=np.inf)
        )
        m = len(missions)
        rows = [(i, k) for i in range(m) for k in range(len(missions[i].debris))]
        first = np.full((m, k_n), 1 << 40, np.int64)
        last = np.full((m, k_n), -1, np.int64)
        if rows:
            deb = [missions[i].debris[k] for i, k in rows]
            fms = [missions[i].truth_force_model(config.force_model) for i, _ in rows]
            eph = build_ephemeris(deb, config.dt_s, config.n_substeps, fms)
            states = np.zeros((m, k_n, eph.states.shape[1], 6))
            for j, (i, k) in enumerate(rows):
                first[i, k], last[i, k] = eph.first[j], eph.last[j]
                states[i, k] = eph.states[j]
        else:
            states = np.zeros((m, k_n, 1, 6))
        return MissionPool(tuple(missions), table, first, last, states)


def _dot(a: Array, b: Array) -> Array:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def hermite_min_distance(p0: Array, v0: Array, p1: Array, v1: Array, h: float) -> Array:
    """Min |p(s)| over a step of the cubic Hermite interpolant of relative states.

    Shapes: (M, 3) -> (M,). Newton on g(s) = p.p' from the straight-line guess; exact for
    straight relative motion, and the cubic captures the curvature of fast crossings.
    """
    return _hermite_closest(p0, v0, p1, v1, h)[0]


def _hermite_closest(
    p0: Array, v0: Array, p1: Array, v1: Array, h: float
) -> tuple[Array, Array, Array]:
    """(min distance, time of it in the step [s], relative speed there) (M,) each."""
    c1 = h * v0
    c2 = -3.0 * p0 - 2.0 * c1 + 3.0 * p1 - h * v1
    c3 = 2.0 * p0 + c1 - 2.0 * p1 + h * v1
    dp = p1 - p0
    s = np.clip(-_dot(p0, dp) / np.maximum(_dot(dp, dp), 1e-12), 0.0, 1.0)
    for _ in range(4):
        ss = s[:, None]
        p = p0 + ss * (c1 + ss * (c2 + ss * c3))
        d1 = c1 + ss * (2.0 * c2 + ss * (3.0 * c3))
        d2 = 2.0 * c2 + 6.0 * ss * c3
        g = _dot(p, d1)
        dg = _dot(d1, d1) + _dot(p, d2)
        s = np.clip(s - g / np.where(np.abs(dg) > 1e-12, dg, 1e-12), 0.0, 1.0)
    ss = s[:, None]
    p = p0 + ss * (c1 + ss * (c2 + ss * c3))
    d1 = c1 + ss * (2.0 * c2 + ss * (3.0 * c3))
    d = np.sqrt(np.minimum(np.minimum(_dot(p, p), _dot(p0, p0)), _dot(p1, p1)))
    return d, s * h, np.sqrt(_dot(d1, d1)) / h


def _time_inside(d_min: Array, t_star: Array, speed: Array, d_safe: Array, h: float) -> Array:
    """Seconds of a step spent inside d_safe, straight-line passage through the closest point.

    A crossing object is inside a 1 km sphere for a fraction of a second; counting whole steps
    would make the collision term depend on where the step boundaries fall.
    """
    half = np.sqrt(np.maximum(d_safe**2 - d_min**2, 0.0)) / np.maximum(speed, 1e-9)
    return np.maximum(np.minimum(t_star + half, h) - np.maximum(t_star - half, 0.0), 0.0)


# ---------------------------------------------------------------------- one decision, staged
# `BatchSim.step` composes these: arrays in, arrays out, no state of their own. Shapes: N
# members, K debris slots, T task slots, W no-thrust windows.

REASON_CODE: dict[str, int] = {name: code for code, name in enumerate(REASONS)}
"""Reason code of each info["reason"] value."""


def validated_action(action: Array, n: int) -> Array:
    """The policy's action as float64 (n, 3); ValueError naming the rows that are not finite."""
    a = np.asarray(action, dtype=np.float64).reshape(n, 3)
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        raise ValueError(f"action: must be finite, got non-finite rows {bad.tolist()}")
    return a


def clip_to_box(command: Array) -> tuple[Array, Array]:
    """The action contract: a normalised RTN command (N, 3) held to the box [-1, 1]^3, and its
    squared excess beyond the box (N,) [-], which the pen_limit term charges."""
    excess2 = np.sum(np.maximum(np.abs(command) - 1.0, 0.0) ** 2, axis=1)
    return np.clip(command, -1.0, 1.0), excess2


def command_thrust_n(
    command: Array, mass_kg: Array, spacecraft: Spacecraft, gain: Array, rot: Array
) -> tuple[Array, NDArray[np.bool_]]:
    """True thrust (N, 3) [N] of in-box commands (N, 3): F = a F_max while the mass (N,) [kg]
    is above dry, through the actuator's magnitude error ``gain`` (N,) and misalignment ``rot``
    (N, 3, 3). Also whether propellant is left (N,)."""
    has_prop = mass_kg > spacecraft.dry_mass_kg
    f_cmd = command * (spacecraft.f_max_n * has_prop)[:, None]
    return apply_actuator(f_cmd, gain, rot), has_prop


def no_thrust_exposure(
    windows: Array, t0: Array, t1: Array, command: Array, has_prop: NDArray[np.bool_]
) -> Array:
    """Seconds (N,) of the step [t0, t1] (N,) [s] inside the no-thrust windows (N, W, 2) [s],
    times |command| (N, 3), where thrust is possible (``has_prop`` (N,))."""
    return window_overlap_s(windows, t0, t1) * np.linalg.norm(command, axis=1) * has_prop


def spent_delta_v(mass0_kg: Array, mass1_kg: Array, isp_s: float) -> Array:
    """Delta-v (N,) [m/s] of the mass actually spent over a step: the exact rocket equation,
    so the sum over an episode does not depend on the step length."""
    return isp_s * G0 * np.log(mass0_kg / mass1_kg)


def relative_states(debris: Array, visible: NDArray[np.bool_], state: Array) -> tuple[Array, Array]:
    """Object minus spacecraft position (N, K, 3) [m] and velocity (N, K, 3) [m/s], ECI, from
    object states (N, K, 6) and spacecraft states (N, >= 6); 0 where not ``visible`` (N, K)."""
    m3 = visible[:, :, None]
    rel_pos = np.where(m3, debris[:, :, :3] - state[:, None, :3], 0.0)
    rel_vel = np.where(m3, debris[:, :, 3:] - state[:, None, 3:6], 0.0)
    return rel_pos, rel_vel


class Screening(NamedTuple):
    """Closest approaches within one step, per member and object (N, K)."""

    d_min_m: Array
    """Min distance within the step [m]; inf where the object is not visible at its end."""
    inside_s: Array
    """Seconds of the step inside the object's d_safe [s]."""
    inside_end: NDArray[np.bool_]
    """Inside d_safe at the end of the step."""


def screen_debris(
    rel_pos0: Array,
    rel_vel0: Array,
    visible0: NDArray[np.bool_],
    rel_pos1: Array,
    rel_vel1: Array,
    visible1: NDArray[np.bool_],
    d_safe_m: Array,
    h_s: float,
) -> Screening:
    """Screen every object over a step of h_s [s] from its relative states (N, K, 3) [m, m/s]
    and visibility (N, K) at the step's start (0) and end (1); d_safe (N, K) [m]."""
    d_min = np.where(visible1, np.sqrt(np.sum(rel_pos1 * rel_pos1, axis=2)), np.inf)
    inside_end = visible1 & (d_min < d_safe_m)
    both = visible0 & visible1
    # Objects that just appeared: the end sample stands for the step.
    inside_s = np.where(inside_end & ~both, h_s, 0.0)
    if np.any(both):
        # Only the visible pairs (few per member): the Hermite search on compressed rows.
        ii, kk = np.nonzero(both)
        d_pair, t_star, speed = _hermite_closest(
            rel_pos0[ii, kk], rel_vel0[ii, kk], rel_pos1[ii, kk], rel_vel1[ii, kk], h_s
        )
        d_min[ii, kk] = d_pair
        inside_s[ii, kk] = _time_inside(d_pair, t_star, speed, d_safe_m[ii, kk], h_s)
    return Screening(d_min, inside_s, inside_end)


class EncounterEvents(NamedTuple):
    """What a step's screening means for the encounters: counts (N,), episode flags (N, K)."""

    n_enter: Array
    """Objects whose d_safe was entered this step from outside."""
    inside_s: Array
    """Seconds inside any object's d_safe, summed over objects [s]."""
    n_passed: Array
    """Encounter windows closed this step without a d_safe violation."""
    collision: NDArray[np.bool_]
    """An object came within the hard-body radius within the step."""
    violated: NDArray[np.bool_]
    """Objects whose d_safe was entered in this episode (N, K)."""
    closed: NDArray[np.bool_]
    """Objects whose tracking window has closed (N, K)."""


def encounter_events(
    screen: Screening,
    visible1: NDArray[np.bool_],
    inside0: NDArray[np.bool_],
    violated: NDArray[np.bool_],
    closed: NDArray[np.bool_],
    table: MissionTable,
    t1: Array,
    hard_body_m: float,
) -> EncounterEvents:
    """Entries, passes and collisions of a step ending at t1 (N,) [s], from its screening,
    the visibility at its end and the flags (N, K) before it: inside d_safe at its start,
    violated and closed so far."""
    breach = visible1 & (screen.d_min_m < table.deb_dsafe)
    violated = violated | breach
    closes = table.deb_exists & ~closed & (t1[:, None] >= table.deb_depart - 1e-9)
    return EncounterEvents(
        n_enter=np.sum(breach & ~inside0, axis=1),
        inside_s=np.sum(screen.inside_s, axis=1),
        n_passed=np.sum(closes & ~violated, axis=1),
        collision=np.any(visible1 & (screen.d_min_m < hard_body_m), axis=1),
        violated=violated,
        closed=closed | closes,
    )


class TaskProgress(NamedTuple):
    """Where each member stands on its tasks after a step (N,) unless shaped otherwise."""

    indices: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]
    """Orbit-task, current-task and next-task indices (`task_indices`)."""
    current_mode: NDArray[np.int64]
    """Mode of the current task (0 none, 1 maintain, 2 avoid, 3 transfer)."""
    keep_err2: Array
    """Normalised squared keeping error of a maintain orbit task (0 otherwise) [-]."""
    corridor_use: Array
    """max(|da| / corridor_a, |di| / corridor_i) of a maintain orbit task (0 otherwise) [-]."""
    outside: NDArray[np.bool_]
    """Outside the maintain corridor."""
    corridor_exits: NDArray[np.bool_]
    """Left the corridor this step (also a maintain begun outside it)."""
    d_new: Array
    """Delta-v-equivalent distance to the transfer target [m/s] (0 without an open transfer)."""
    shaping_active: NDArray[np.bool_]
    """The same transfer was open last step, so the shaping potential difference counts."""
    reached: NDArray[np.bool_]
    """The transfer target was reached this step."""
    done_task: NDArray[np.bool_]
    """Transfers reached so far (N, T)."""
    shaping_task: NDArray[np.int64]
    """Index of the transfer still open after this step, -1 where none."""


def corridor_keeping(
    is_maintain: NDArray[np.bool_],
    da_m: Array,
    di_rad: Array,
    de: Array,
    tol_a_m: Array,
    tol_i_rad: Array,
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Normalised squared keeping error (N,) [-], corridor use max(|da| / tol_a, |di| / tol_i)
    (N,) [-] and outside-the-corridor flag (N,) of members whose orbit task is a maintain
    (0 / False elsewhere), from the mean-minus-reference errors and the corridor
    half-widths; e is judged against 1e-3 and not part of the corridor. Each normalised
    error in the keeping error is capped at 3."""
    err2 = (
        np.clip(da_m / tol_a_m, -3, 3) ** 2
        + np.clip(di_rad / tol_i_rad, -3, 3) ** 2
        + 0.5 * np.clip(de / 1e-3, -3, 3) ** 2
    )
    use = np.maximum(np.abs(da_m) / tol_a_m, np.abs(di_rad) / tol_i_rad)
    outside = is_maintain & (use > 1.0)
    return np.where(is_maintain, err2, 0.0), np.where(is_maintain, use, 0.0), outside


def task_progress(
    table: MissionTable,
    mean: Array,
    t: Array,
    done_task: NDArray[np.bool_],
    shaping_task: NDArray[np.int64],
    was_outside: NDArray[np.bool_],
    tol_scale: Array,
) -> TaskProgress:
    """Keeping and transfer progress of mean elements (N, 6) at t (N,) [s], given the
    transfers reached (N, T), the transfer shaped last step (N,), whether the member was
    outside its corridor (N,) and the curriculum's tolerance scale (N,) before the step."""
    orbit, current, nxt = task_indices(table, t)
    rows = np.arange(t.shape[0])
    oi = np.maximum(orbit, 0)
    orbit_mode = np.where(orbit >= 0, table.mode[rows, oi], 0)
    a, inc, ecc = mean[:, 0], mean[:, 3], np.hypot(mean[:, 1], mean[:, 2])
    a_t, i_t, e_t = table.a[rows, oi], table.inc[rows, oi], table.ecc[rows, oi]
    tol_a, tol_i, tol_e = table.tol_a[rows, oi], table.tol_inc[rows, oi], table.tol_ecc[rows, oi]
    da, di, de = a - a_t, inc - i_t, ecc - e_t
    keep_err2, use, outside = corridor_keeping(orbit_mode == 1, da, di, de, tol_a, tol_i)
    open_transfer = (orbit_mode == 3) & ~done_task[rows, oi]
    reached = (
        open_transfer
        & (np.abs(da) < tol_a * tol_scale)
        & (np.abs(de) < tol_e * tol_scale)
        & (np.abs(di) < tol_i * tol_scale)
    )
    done = done_task.copy()
    done[rows[reached], oi[reached]] = True
    return TaskProgress(
        indices=(orbit, current, nxt),
        current_mode=np.where(current >= 0, table.mode[rows, np.maximum(current, 0)], 0),
        keep_err2=keep_err2,
        corridor_use=use,
        outside=outside,
        corridor_exits=outside & ~was_outside,
        d_new=np.where(open_transfer, dv_distance(a, ecc, inc, a_t, e_t, i_t), 0.0),
        shaping_active=open_transfer & (shaping_task == orbit),
        reached=reached,
        done_task=done,
        shaping_task=np.where(open_transfer & ~reached, orbit, -1),
    )


def termination_reason(
    table: MissionTable,
    state: Array,
    t: Array,
    done_task: NDArray[np.bool_],
    collision: NDArray[np.bool_],
    altitude_floor_m: float,
    dry_mass_kg: float,
) -> NDArray[np.int64]:
    """Reason code (N,) into REASONS after a step ending at t (N,) [s] in ``state`` (N, 7),
    0 while running. Priority: collision > altitude > propellant > complete > deadline >
    time limit."""
    is_tr = table.mode == 3
    r = np.sqrt(state[:, 0] ** 2 + state[:, 1] ** 2 + state[:, 2] ** 2)
    lowest_priority_first = (
        ("time_limit", t >= table.duration - 1e-9),
        ("deadline_missed", np.any(is_tr & ~done_task & (table.end <= t[:, None] + 1e-9), axis=1)),
        ("complete", np.any(is_tr, axis=1) & np.all(~is_tr | done_task, axis=1)),
        ("propellant_exhausted", state[:, 6] <= dry_mass_kg + 1e-9),
        ("altitude_floor", r - R_EARTH < altitude_floor_m),
        ("collision", collision),
    )
    reason = np.zeros(t.shape[0], np.int64)
    for name, holds in lowest_priority_first:
        reason = np.where(holds, REASON_CODE[name], reason)
    return reason


def terminal_penalty(cfg: RewardConfig, reason: NDArray[np.int64]) -> Array:
    """Penalty (N,) of each member's terminal failure; 0 while running, on completion and at
    the time limit."""
    by_code = np.zeros(len(REASONS))
    by_code[REASON_CODE["collision"]] = cfg.collision_terminal
    by_code[REASON_CODE["altitude_floor"]] = cfg.altitude_terminal
    by_code[REASON_CODE["propellant_exhausted"]] = cfg.propellant_terminal
    by_code[REASON_CODE["deadline_missed"]] = cfg.deadline_terminal
    return by_code[reason]


class Burn(NamedTuple):
    """The executed command of a step and what it cost, (N,) unless shaped otherwise."""

    command: Array
    """Executed normalised RTN command (N, 3), in the box."""
    excess2: Array
    """Squared excess of the action and of the filter's output beyond the box [-]."""
    dcmd2: Array
    """Squared change from the previous command [-]."""
    no_thrust_s: Array
    """Seconds inside no-thrust windows times |command| [s]."""
    dv_m_s: Array
    """Delta-v spent [m/s]."""


def step_reward(
    cfg: RewardConfig,
    dt_s: float,
    weights: dict[str, Array],
    burn: Burn,
    events: EncounterEvents,
    progress: TaskProgress,
    d_prev: Array,
    reason: NDArray[np.int64],
) -> dict[str, Array]:
    """Every named reward term (N,) of a step of dt_s [s] (`reward.reward_terms`); ``d_prev``
    (N,) [m/s] is the transfer distance before the step (the shaping potential)."""
    return reward_terms(
        cfg,
        dt_s,
        weights,
        progress.keep_err2,
        progress.corridor_use,
        progress.outside,
        progress.corridor_exits.astype(np.float64),
        events.n_enter.astype(np.float64),
        events.inside_s,
        events.n_passed.astype(np.float64),
        d_prev,
        progress.d_new,
        progress.shaping_active,
        progress.reached.astype(np.float64),
        burn.dv_m_s,
        burn.dcmd2,
        burn.excess2,
        burn.no_thrust_s,
        terminal_penalty(cfg, reason),
    )


def step_info(
    reason: NDArray[np.int64],
    t1: Array,
    terms: dict[str, Array],
    weights: dict[str, Array],
    burn: Burn,
    screen: Screening,
    progress: TaskProgress,
    record: Mapping[str, Any],
) -> dict[str, Any]:
    """The step's info arrays (N,) (ENV_API.md "step info"); t1 [s] is the step's end."""
    return {
        "reason_code": reason,
        "reason": _REASON_ARR[reason],
        "t_s": t1.copy(),
        "reward_terms": terms,
        "weights": weights,
        "dv_m_s": burn.dv_m_s,
        "min_distance_m": np.min(screen.d_min_m, axis=1, initial=np.inf),
        "command": burn.command,
        "active_mode": progress.current_mode,
        "filter": record,
    }


class BatchSim:
    """N missions stepped together. Not a gymnasium object: the envs wrap it."""

    def __init__(self, n: int, config: EnvConfig, layout: ObsLayout | None = None) -> None:
        layout = config.layout if layout is None else layout
        if layout.n_debris_max != config.n_debris_max:
            raise ValueError(
                f"layout.n_debris_max: got {layout.n_debris_max}, must equal "
                f"EnvConfig.n_debris_max = {config.n_debris_max}"
            )
        self.n, self.cfg, self.layout = n, config, layout
        k_n = config.n_debris_max
        self.table: MissionTable | None = None
        self.t = np.zeros(n)
        self.k = np.zeros(n, np.int64)
        self.state = np.zeros((n, 7))
        self.prev_cmd = np.zeros((n, 3))
        self.d_prev = np.zeros(n)
        self.shaping_task = np.full(n, -1, np.int64)
        self.done_task: NDArray[np.bool_] = np.zeros((n, 1), bool)
        self.violated = np.zeros((n, k_n), bool)
        self.inside = np.zeros((n, k_n), bool)
        self.closed = np.zeros((n, k_n), bool)
        self.left_corridor = np.zeros(n, bool)
        self.was_outside = np.zeros(n, bool)
        self.tol_scale = np.ones(n)
        """Curriculum loosening of the transfer tolerances per member (1 = the mission's own)."""
        self.pos_sigma = np.zeros(n)
        self.vel_sigma = np.zeros(n)
        self._noisy = False
        self.last_reason = np.zeros(n, np.int64)
        self.ep_terms = np.zeros((n, len(TERMS)))
        self.ep_return = np.zeros(n)
        self.ep_dv = np.zeros(n)
        self.ep_steps = np.zeros(n, np.int64)
        self.eph_first = np.zeros((n, k_n), np.int64)
        self.eph_last = np.full((n, k_n), -1, np.int64)
        self.eph_states = np.zeros((n, k_n, 1, 6))
        self.rel_pos = np.zeros((n, k_n, 3))
        self.rel_vel = np.zeros((n, k_n, 3))
        self.vis = np.zeros((n, k_n), bool)
        self.mean = np.zeros((n, 6))
        """Truth-J2 mean elements of the truth state: what tasks are judged on."""
        samples_per_orbit = math.ceil(orbital_period_s(np.array([A_MAX_M]))[0] / config.dt_s)
        self.orbit_average = (
            OrbitAverage(n, samples_per_orbit + 2) if layout.uses_orbit_average else None
        )
        """obs-v3's history of the model's mean a, one sample per decision."""
        self.mission_index = np.zeros(n, np.int64)
        self._indices: tuple[NDArray[np.int64], ...] | None = None
        self.pool_of: list[MissionPool | None] = [None] * n
        fm, sc = config.force_model, config.spacecraft
        self.dens = np.ones(n) * np.asarray(fm.density_scale)
        self.j2s = np.ones(n) * np.asarray(fm.j2_scale)
        self.cd = np.ones(n) * np.asarray(sc.cd)
        self._fm_base = fm
        self._cd_base = np.ones(n) * np.asarray(sc.cd)
        self._dens_base = self.dens.copy()
        self._j2_base = self.j2s.copy()
        # The frozen models hold references to these arrays, updated in place on resets.
        self.fm = replace(fm, density_scale=self.dens, j2_scale=self.j2s)
        self.sc = replace(sc, cd=self.cd)
        self.gain = np.ones(n)
        self.rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()

    # ------------------------------------------------------------------ loading
    def load(self, idx: NDArray[np.int64], pool: MissionPool, rows: NDArray[np.int64]) -> None:
        """Start the missions ``pool.missions[rows]`` in members ``idx``."""
        src = pool.table
        if self.table is None:
            self.table = MissionTable(
                **{
                    f.name: np.zeros(
                        (self.n, *getattr(src, f.name).shape[1:]), dtype=getattr(src, f.name).dtype
                    )
                    for f in fields(MissionTable)
                }
            )
            self.done_task = np.zeros((self.n, src.mode.shape[1]), bool)
        tbl = self.table
        for f in fields(MissionTable):
            getattr(tbl, f.name)[idx] = getattr(src, f.name)[rows]
        width = pool.eph_states.shape[2]
        if width > self.eph_states.shape[2]:
            grow = width - self.eph_states.shape[2]
            self.eph_states = np.pad(self.eph_states, ((0, 0), (0, 0), (0, grow), (0, 0)))
        self.eph_states[idx] = 0.0
        self.eph_states[idx, :, :width] = pool.eph_states[rows]
        self.eph_first[idx] = pool.eph_first[rows]
        self.eph_last[idx] = pool.eph_last[rows]
        self.dens[idx] = self._dens_base[idx] * src.density_scale[rows]
        self.j2s[idx] = self._j2_base[idx] * src.j2_scale[rows]
        self.cd[idx] = self._cd_base[idx] * src.cd_scale[rows]
        self.gain[idx] = src.thrust_gain[rows]
        self.rot[idx] = src.thrust_rot[rows]
        self.state[idx] = src.initial_state[rows]
        self.t[idx] = 0.0
        self.k[idx] = 0
        self.prev_cmd[idx] = 0.0
        self.d_prev[idx] = 0.0
        self.shaping_task[idx] = -1
        self.done_task[idx] = False
        self.violated[idx] = False
        self.inside[idx] = False
        self.closed[idx] = False
        self.left_corridor[idx] = False
        self.was_outside[idx] = False
        cfg = self.cfg
        use = cfg.mission_sensor_noise
        self.pos_sigma[idx] = (
            cfg.obs_pos_sigma_m if cfg.obs_pos_sigma_m > 0 else src.pos_sigma[rows] * use
        )
        self.vel_sigma[idx] = (
            cfg.obs_vel_sigma_m_s if cfg.obs_vel_sigma_m_s > 0 else src.vel_sigma[rows] * use
        )
        self._noisy = bool(np.any(self.pos_sigma > 0) or np.any(self.vel_sigma > 0))
        self.last_reason[idx] = 0
        self.ep_terms[idx] = 0.0
        self.ep_return[idx] = 0.0
        self.ep_dv[idx] = 0.0
        self.ep_steps[idx] = 0
        self.mission_index[idx] = rows
        for i in idx.tolist():
            self.pool_of[i] = pool
        self._indices = None
        self.rel_pos[idx], self.rel_vel[idx], self.vis[idx] = self._relative_debris(
            idx, self.k[idx], self.state[idx]
        )
        self.mean[idx] = self._truth_mean(self.state[idx], idx)
        if self.orbit_average is not None:
            self.orbit_average.reset(idx, self.t[idx], self._model_mean(self.state[idx])[:, 0])

    def _model_mean(self, state: Array) -> Array:
        """Mean elements under the controller's model, nominal J2: what the policy observes (the
        closed loop's encoder does the same with the navigator's estimate)."""
        return mean_elements_fast(state, self._fm_base.mu, self._fm_base.j2)

    def _truth_mean(self, state: Array, idx: NDArray[np.int64] | slice) -> Array:
        """Mean elements under each member's TRUTH J2: tolerances and corridors judge the real
        orbit (with J2 x 1.2 the nominal short-period terms would leave a +-1.9 km ripple in a)."""
        return mean_elements_fast(state, self._fm_base.mu, self._fm_base.j2 * self.j2s[idx])

    def mission(self, i: int) -> Mission:
        """The mission member i is running."""
        pool = self.pool_of[i]
        assert pool is not None
        return pool.missions[int(self.mission_index[i])]

    # ------------------------------------------------------------------ debris
    def _debris_at(
        self, idx: NDArray[np.int64] | slice, k: NDArray[np.int64]
    ) -> tuple[Array, NDArray[np.bool_]]:
        first = self.eph_first[idx]
        last = self.eph_last[idx]
        kk = k[:, None]
        vis = (first <= kk) & (kk <= last)
        w = np.clip(kk - first, 0, self.eph_states.shape[2] - 1)
        eph = self.eph_states[idx]
        n_i = eph.shape[0]
        deb = eph[np.arange(n_i)[:, None], np.arange(eph.shape[1])[None, :], w]
        return deb, vis

    def _relative_debris(
        self, idx: NDArray[np.int64] | slice, k: NDArray[np.int64], state: Array
    ) -> tuple[Array, Array, NDArray[np.bool_]]:
        """Relative positions, velocities (M, K, 3) and visibility (M, K) of the objects of
        members ``idx`` at grid indices ``k`` (M,) for spacecraft states (M, >= 6)."""
        deb, vis = self._debris_at(idx, k)
        rel_pos, rel_vel = relative_states(deb, vis, state)
        return rel_pos, rel_vel, vis

    # ------------------------------------------------------------------ observation
    def observe(
        self, rng: np.random.Generator | None = None, idx: NDArray[np.int64] | None = None
    ) -> NDArray[np.float32]:
        """Flat observations of the current states, all members or rows ``idx``.

        Gaussian noise (from ``rng``) is added to the observed own r, v and to the relative
        debris states where a member's sigma is > 0 (EnvConfig.obs_*_sigma, else the mission's
        sensor sigmas when EnvConfig.mission_sensor_noise); the truth is untouched.
        """
        tbl = self.table
        assert tbl is not None
        if idx is None:
            sel: NDArray[np.int64] | slice = slice(None)
            sub, indices, n = tbl, self._indices, self.n
        else:
            sel = idx
            sub = MissionTable(**{f.name: getattr(tbl, f.name)[idx] for f in fields(MissionTable)})
            indices, n = None, idx.size
        state = self.state[sel]
        rel_pos, rel_vel, vis = self.rel_pos[sel], self.rel_vel[sel], self.vis[sel]
        if rng is not None and self._noisy:
            ps = self.pos_sigma[sel][:, None]
            vs = self.vel_sigma[sel][:, None]
            state = state.copy()
            state[:, :3] += ps * rng.standard_normal((n, 3))
            state[:, 3:6] += vs * rng.standard_normal((n, 3))
            m3 = vis[:, :, None]
            rel_pos = rel_pos + ps[:, :, None] * rng.standard_normal(rel_pos.shape) * m3
            rel_vel = rel_vel + vs[:, :, None] * rng.standard_normal(rel_vel.shape) * m3
        mean = self._model_mean(state)
        orbit_average = (
            None
            if self.orbit_average is None
            else self.orbit_average.average(sel, self.t[sel], mean[:, 0])
        )
        return encode_batch(
            sub,
            self.t[sel],
            state,
            mean,
            rel_pos,
            rel_vel,
            vis,
            self.prev_cmd[sel],
            self.cfg.spacecraft,
            self.layout,
            indices,  # type: ignore[arg-type]
            orbit_average,
        )

    # ------------------------------------------------------------------ step
    def step(
        self, action: Array, action_filter: BatchFilter | None = None
    ) -> tuple[Array, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Advance every member one decision. Returns reward, terminated, truncated, info arrays."""
        tbl = self.table
        assert tbl is not None
        cfg, sc, dt = self.cfg, self.sc, self.cfg.dt_s
        cmd, excess2, record = self._executed_command(action, action_filter)
        thrust_n, has_prop = command_thrust_n(cmd, self.state[:, 6], sc, self.gain, self.rot)
        t1, k1 = self.t + dt, self.k + 1
        state1 = propagate(self.state, thrust_n, dt, cfg.n_substeps, self.fm, sc, check=False)
        rel_pos1, rel_vel1, vis1 = self._relative_debris(slice(None), k1, state1)
        screen = screen_debris(
            self.rel_pos, self.rel_vel, self.vis, rel_pos1, rel_vel1, vis1, tbl.deb_dsafe, dt
        )
        events = encounter_events(
            screen, vis1, self.inside, self.violated, self.closed, tbl, t1, cfg.hard_body_m
        )
        mean1 = self._truth_mean(state1, slice(None))
        progress = task_progress(
            tbl, mean1, t1, self.done_task, self.shaping_task, self.was_outside, self.tol_scale
        )
        floor_m, dry_kg = cfg.altitude_floor_m, sc.dry_mass_kg
        reason = termination_reason(
            tbl, state1, t1, progress.done_task, events.collision, floor_m, dry_kg
        )
        burn = Burn(
            command=cmd,
            excess2=excess2,
            dcmd2=np.sum((cmd - self.prev_cmd) ** 2, axis=1),
            no_thrust_s=no_thrust_exposure(tbl.windows, self.t, t1, cmd, has_prop),
            dv_m_s=spent_delta_v(self.state[:, 6], state1[:, 6], sc.isp_s),
        )
        risk = collision_risk(vis1, tbl.deb_tca, t1, cfg.reward.risk_tau_s)
        weights = adaptive_weights(cfg.reward, progress.current_mode, risk, t1, tbl.duration)
        terms = step_reward(cfg.reward, dt, weights, burn, events, progress, self.d_prev, reason)
        reward = total_reward(terms)

        self.state, self.t, self.k, self.prev_cmd, self.mean = state1, t1, k1, cmd, mean1
        if self.orbit_average is not None:
            self.orbit_average.push(slice(None), t1, self._model_mean(state1)[:, 0])
        self.rel_pos, self.rel_vel, self.vis = rel_pos1, rel_vel1, vis1
        self._record_encounters(events, screen)
        self._record_tasks(progress)
        self._record_episode(terms, reward, burn.dv_m_s, reason)
        info = step_info(reason, t1, terms, weights, burn, screen, progress, record)
        terminated = (reason >= 1) & (reason <= 5)
        return reward, terminated, reason == REASON_CODE["time_limit"], info

    def _executed_command(
        self, action: Array, action_filter: BatchFilter | None
    ) -> tuple[Array, Array, Mapping[str, Any]]:
        """The command (N, 3) the step executes, its squared box excess (N,) and the filter's
        record. The filter is handed the in-box action and may return anything: its output is
        held to the box too and its excess is charged on top of the action's."""
        cmd, excess2 = clip_to_box(validated_action(action, self.n))
        if action_filter is None:
            return cmd, excess2, {}
        filtered, record = action_filter(
            self.t, self.state, self.rel_pos, self.rel_vel, self.vis, cmd
        )
        cmd, filter_excess2 = clip_to_box(np.asarray(filtered, dtype=np.float64).reshape(self.n, 3))
        # The closed loop's filter rule (`Mission.thrust_blocked`): a decision whose hold
        # period touches a no-thrust window is zeroed, so training meets the same filter.
        assert self.table is not None
        blocked = window_overlap_s(self.table.windows, self.t, self.t + self.cfg.dt_s) > 0.0
        cmd[blocked] = 0.0
        return cmd, excess2 + filter_excess2, record

    def _record_encounters(self, events: EncounterEvents, screen: Screening) -> None:
        self.violated, self.closed, self.inside = events.violated, events.closed, screen.inside_end

    def _record_tasks(self, progress: TaskProgress) -> None:
        self.done_task, self.shaping_task = progress.done_task, progress.shaping_task
        self.d_prev = progress.d_new
        self.was_outside = progress.outside
        self.left_corridor |= progress.outside
        self._indices = progress.indices

    def _record_episode(
        self, terms: dict[str, Array], reward: Array, dv_m_s: Array, reason: NDArray[np.int64]
    ) -> None:
        self.ep_terms += np.stack([terms[k] for k in TERMS], axis=1)
        self.ep_return += reward
        self.ep_dv += dv_m_s
        self.ep_steps += 1
        self.last_reason = reason

    def episode_info(self, idx: NDArray[np.int64] | slice) -> dict[str, Any]:
        """Episode sums of the members ``idx`` (call before they are reset).

        ``success``: no entry into any object's d_safe, the maintain corridor never left (also
        before a transfer), no thrust inside a no-thrust window, and the mission complete (every
        transfer reached by its deadline) or, without a transfer, the time limit reached. The
        trainer's curriculum and best-policy choice use this flag, so it is the reports' strict
        success: a looser flag let the v3 policy promote while leaving the corridor every time.
        """
        tbl = self.table
        assert tbl is not None
        is_tr = tbl.mode[idx] == 3
        has_tr = is_tr.any(axis=1)
        reason = self.last_reason[idx]
        clean = ~self.violated[idx].any(axis=1)
        no_thrust_ok = self.ep_terms[idx, TERMS.index("pen_no_thrust")] == 0.0
        success = (
            clean
            & ~self.left_corridor[idx]
            & no_thrust_ok
            & ((reason == 4) | (~has_tr & (reason == 6)))
        )
        return {
            "episode_reward_terms": {k: self.ep_terms[idx, j].copy() for j, k in enumerate(TERMS)},
            "episode_return": self.ep_return[idx].copy(),
            "episode_dv_m_s": self.ep_dv[idx].copy(),
            "episode_steps": self.ep_steps[idx].copy(),
            # Every transfer reached (False for a mission without one; callers test has_tr).
            "transfer_done": has_tr & (self.done_task[idx] | ~is_tr).all(axis=1),
            "n_violations": self.violated[idx].sum(axis=1),
            "left_corridor": self.left_corridor[idx].copy(),
            "success": success,
        }
