"""Observation layouts "obs-v1" / "obs-v2" / "obs-v3" / "obs-v4" and their batched encoder
(paper eq. 2, docs/OBS_CONTRACT.md).

    flat = [ own (16; 18 in obs-v3, 21 in obs-v4) | task_cur (11) | task_next (11)
             | debris_0..4 (12 each) | mask (5) ]

obs-v1 and obs-v2 differ in four own features only (OWN_FEATURES_V2): obs-v2 gives the
e-vector in the local frame (e . r_hat, e . t_hat) instead of the node frame, and in place of
the RAAN (no task targets it) the two Gauss steering signs: the along-track thrust that moves
e toward its target is proportional to -sign(e - e_t) cos(nu), the cross-track thrust that moves
i toward its target to -sign(i - i_t) cos(u). In obs-v1 those laws are products of features
that a network has to learn; in obs-v2 they are linear in one feature each. obs-v3 is obs-v2
plus two own features (OWN_FEATURES_V3_EXTRA): the error of the mean a averaged over the last
orbital period, which a J2 model error does not ripple (`orbit_average`), and how much of the
period that average covers yet. obs-v4 is the hybrid planner's layout (`PLANNER_VERSIONS`):
obs-v2 plus five features of the navigator's estimate and the avoidance planner's latest
conjunction assessment (PLAN_FEATURES, from a `PlanContext`), which only the closed loop has;
the envs refuse it.

Mean elements in the observation always use the controller's model (nominal J2), in the env as
in the closed loop: the truth's J2 scale judges tasks, it is never observed.

The same encoder serves the env (truth or truth + noise) and the closed loop (UKF estimates
through `encode_observation`), so a policy sees identical features in training and evaluation.
Every feature is bounded or squashed to O(1); the meaning of each is in FEATURES below and in
docs/ENV_API.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import R_EARTH
from hybridorbit.astro.dynamics import Spacecraft
from hybridorbit.mission.env_kernels import mean_elements_fast, orbit_frame
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.tasks import (
    DEG,
    Avoid,
    Debris,
    Maintain,
    Mission,
    Task,
    Transfer,
    task_mode,
)

Array = NDArray[np.float64]

OBS_VERSION = "obs-v1"
"""The default layout version: the shipped DDPG and the hybrid's planner were trained on it, the
shipped SAC (v10) and the shipped SB3 baseline (sb3v10-s2) on obs-v3; a checkpoint loaded without a
layout encodes with its own version."""
OBS_VERSIONS: tuple[str, ...] = ("obs-v1", "obs-v2", "obs-v3")
"""The layouts an env can encode (every feature from the state, the mission and the tracks)."""
PLANNER_VERSIONS: tuple[str, ...] = ("obs-v4",)
"""The layouts only the closed loop can encode (features of the estimate's covariance and of the
avoidance planner's assessment): the hybrid planner's."""
LAYOUT_VERSIONS: tuple[str, ...] = OBS_VERSIONS + PLANNER_VERSIONS
"""Every layout version a checkpoint may store."""


def check_obs_version(name: str, value: object, allowed: tuple[str, ...] = OBS_VERSIONS) -> None:
    """ValueError naming ``name`` unless ``value`` is one of ``allowed`` (default: the env's)."""
    if value not in allowed:
        raise ValueError(f"{name}: got {value!r}, allowed {list(allowed)}")


N_TASKS_MAX: int = 12
"""Task slots of a compiled mission table (a mission may have more tasks than the 2 tokens)."""

# Normalisation scales (SI), chosen so features are O(1) over the scenario ranges.
A_COARSE_M = 100e3
A_FINE_M = 1e3
E_COARSE = 0.01
E_FINE = 1e-3
I_COARSE_RAD = 0.5 * DEG
I_FINE_RAD = 0.01 * DEG
T_TASK_S = 6000.0  # about one LEO orbit
T_TCA_S = 1000.0
ALT_REF_M = 550e3
ALT_SCALE_M = 200e3
V_SQUASH_M_S = 1.0
OBS_BOUND = 100.0
"""Every feature is clipped to [-OBS_BOUND, OBS_BOUND] (the Box bounds of the envs)."""

OWN_FEATURES: tuple[str, ...] = (
    "da_coarse = (a - a_t)/100 km",
    "da_fine = tanh((a - a_t)/1 km)",
    "ex = e cos(argp) / 0.01",
    "ey = e sin(argp) / 0.01",
    "de_fine = tanh((e - e_t)/1e-3)",
    "di_coarse = (i - i_t)/0.5 deg",
    "di_fine = tanh((i - i_t)/0.01 deg)",
    "sin u",
    "cos u",
    "sin raan",
    "cos raan",
    "propellant fraction (m - m_dry)/(m_wet - m_dry)",
    "altitude (a - R_E - 550 km)/200 km",
    "previous command R",
    "previous command T",
    "previous command N",
)
OWN_FEATURES_V2: dict[int, str] = {
    2: "e . r_hat / 0.01 = (ex cos u + ey sin u) / 0.01 = e cos(nu) / 0.01",
    3: "e . t_hat / 0.01 = (ey cos u - ex sin u) / 0.01 = -e sin(nu) / 0.01",
    9: "e steering = -tanh((e - e_t)/1e-3) * (e . r_hat) / max(e, 1e-3)",
    10: "i steering = -tanh((i - i_t)/0.01 deg) * cos u",
}
"""The own features obs-v2 (and obs-v3) replace (index -> meaning); the others are
OWN_FEATURES'."""
OWN_FEATURES_V3_EXTRA: tuple[str, ...] = (
    "da_orbit = tanh((a_orbit - a_t)/1 km), a_orbit the mean a averaged over the last period",
    "orbit fill = the fraction of the last period a_orbit covers, [0, 1]",
)
"""The own features obs-v3 appends to obs-v2's (`orbit_average`): a J2 model error leaves a
once-per-revolution ripple in the nominal mean a that the period average removes."""
PLAN_FEATURES: tuple[str, ...] = (
    "sigma_a = log10(1-sigma of the estimate's mean a / 10 m) / 2, clipped [-3, 3]",
    "sigma_i = log10(1-sigma of the estimate's mean i / 1e-4 deg) / 2, clipped [-3, 3]",
    "risk = (log10(largest Pc of the latest assessment) + 4) / 3, clipped [-2, 1] "
    "(0 at the 1e-4 trigger; -2 without an assessment)",
    "time to that encounter's TCA / 6000 s, clipped [-1, 5] (5 without an assessment)",
    "miss = log10(that encounter's predicted miss / d_safe) / 3, clipped [-2, 3] "
    "(3 without an assessment)",
)
"""The own features obs-v4 appends to obs-v2's (`PlanContext`): what a planner of the avoidance
margin needs to know that the tracks' tokens do not say: how uncertain the own orbit is, and how
risky, how soon and how close the most critical predicted encounter is."""
OWN_DIMS: dict[str, int] = {
    "obs-v1": len(OWN_FEATURES),
    "obs-v2": len(OWN_FEATURES),
    "obs-v3": len(OWN_FEATURES) + len(OWN_FEATURES_V3_EXTRA),
    "obs-v4": len(OWN_FEATURES) + len(PLAN_FEATURES),
}
"""Own-block size per layout version."""

TASK_FEATURES: tuple[str, ...] = (
    "mode none",
    "mode maintain",
    "mode avoid",
    "mode transfer",
    "target a - a (100 km)",
    "target i - i (0.5 deg)",
    "target e - e (0.01)",
    "time to start / 6000 s, clipped [0, 5]",
    "time to deadline (transfer) or window end (avoid) / 6000 s, clipped [0, 5]",
    "has deadline (1 transfer / avoid window)",
    "d_safe / 1 km (avoid)",
)
DEBRIS_FEATURES: tuple[str, ...] = (
    "rho_hat R",
    "rho_hat T",
    "rho_hat N",
    "log10(|rho| / d_safe) / 3, clipped [-2, 3]",
    "asinh(rho_dot R / 1 m/s) / 10",
    "asinh(rho_dot T / 1 m/s) / 10",
    "asinh(rho_dot N / 1 m/s) / 10",
    "time to planned TCA / 1000 s, clipped [-1, 5]",
    "log10(linear predicted miss / d_safe) / 3, clipped [-2, 3]",
    "log10(planned miss (screening) / d_safe) / 3, clipped [-2, 3]",
    "crossing (1) / proximity (0)",
    "d_safe / 1 km",
)


@dataclass(frozen=True)
class ObsLayout:
    """Sizes of the flat observation's blocks (OBS_CONTRACT.md); networks split on these."""

    own_dim: int = 0
    """Own-spacecraft features: `OWN_DIMS` of the version (0 = that; another value raises)."""
    task_dim: int = len(TASK_FEATURES)
    """Features per task token."""
    n_tasks: int = 2
    """Task tokens: current and next task."""
    debris_dim: int = len(DEBRIS_FEATURES)
    """Features per debris token."""
    n_debris_max: int = 5
    """Debris slots (new-threat has 5)."""
    version: str = OBS_VERSION
    """Layout version stored in checkpoints, one of LAYOUT_VERSIONS."""

    def __post_init__(self) -> None:
        check_obs_version("ObsLayout.version", self.version, LAYOUT_VERSIONS)
        want = OWN_DIMS[self.version]
        if self.own_dim == 0:
            object.__setattr__(self, "own_dim", want)
        elif self.own_dim != want:
            raise ValueError(f"ObsLayout.own_dim: got {self.own_dim}, {self.version} has {want}")

    @property
    def uses_orbit_average(self) -> bool:
        """Whether the encoder needs the period-averaged mean a (`orbit_average`)."""
        return self.version == "obs-v3"

    @property
    def dim(self) -> int:
        """Total flat size: own + n_tasks*task + n_debris_max*(debris + 1 mask)."""
        return (
            self.own_dim
            + self.n_tasks * self.task_dim
            + self.n_debris_max * self.debris_dim
            + self.n_debris_max
        )


DEFAULT_LAYOUT = ObsLayout()


def split_tokens(flat: Array, layout: ObsLayout = DEFAULT_LAYOUT) -> tuple[Array, ...]:
    """Split (..., dim) into own (..., own), tasks (..., n_tasks, task), debris (..., K, debris),
    mask (..., K), for attention networks."""
    x = np.asarray(flat)
    i0 = layout.own_dim
    i1 = i0 + layout.n_tasks * layout.task_dim
    i2 = i1 + layout.n_debris_max * layout.debris_dim
    lead = x.shape[:-1]
    return (
        x[..., :i0],
        x[..., i0:i1].reshape(*lead, layout.n_tasks, layout.task_dim),
        x[..., i1:i2].reshape(*lead, layout.n_debris_max, layout.debris_dim),
        x[..., i2:],
    )


@dataclass(frozen=True)
class PlanContext:
    """What obs-v4's PLAN_FEATURES encode, per member (N,) each; NaN where there is none (no
    conjunction assessment yet: the features take their "none" values)."""

    sigma_a_m: Array
    """1-sigma of the estimate's mean a [m] (`policies.classic.avoidance.element_sigmas`)."""
    sigma_i_rad: Array
    """1-sigma of the estimate's mean i [rad]."""
    pc: Array
    """Largest Pc of the latest conjunction assessment [-]."""
    time_to_tca_s: Array
    """Time from now to that encounter's TCA [s]."""
    miss_over_dsafe: Array
    """That encounter's predicted miss over its safety distance [-]."""


PLAN_SIGMA_A_M = 10.0
PLAN_SIGMA_I_RAD = 1e-4 * DEG


def _plan_features(out: Array, ctx: PlanContext) -> None:
    """Fill PLAN_FEATURES (N, 5) in place from ``ctx``; NaN inputs take the "none" values."""
    with np.errstate(divide="ignore", invalid="ignore"):
        sig_a = np.log10(np.maximum(np.asarray(ctx.sigma_a_m, float), 1e-9) / PLAN_SIGMA_A_M)
        sig_i = np.log10(np.maximum(np.asarray(ctx.sigma_i_rad, float), 1e-15) / PLAN_SIGMA_I_RAD)
        risk = (np.log10(np.maximum(np.asarray(ctx.pc, float), 1e-300)) + 4.0) / 3.0
        tca = np.asarray(ctx.time_to_tca_s, float) / T_TASK_S
        miss = np.log10(np.maximum(np.asarray(ctx.miss_over_dsafe, float), 1e-9)) / 3.0
    out[:, 0] = np.clip(np.nan_to_num(sig_a / 2.0, nan=0.0), -3.0, 3.0)
    out[:, 1] = np.clip(np.nan_to_num(sig_i / 2.0, nan=0.0), -3.0, 3.0)
    out[:, 2] = np.clip(np.nan_to_num(risk, nan=-2.0), -2.0, 1.0)
    out[:, 3] = np.clip(np.nan_to_num(tca, nan=5.0), -1.0, 5.0)
    out[:, 4] = np.clip(np.nan_to_num(miss, nan=3.0), -2.0, 3.0)


@dataclass(frozen=True, eq=False)
class MissionTable:
    """Missions compiled to padded arrays (M rows) for batched lookups; built by `compile_missions`.

    Task columns (M, T): mode (0 none, 1 maintain, 2 avoid, 3 transfer), start, end (avoid window
    end, transfer deadline, inf), a, inc, ecc (targets or references), tol_a, tol_ecc, tol_inc
    (transfer tolerances or maintain corridor), d_safe. Debris columns (M, K): exists, appear,
    depart, tca, miss (planned), d_safe, crossing.
    """

    mode: NDArray[np.int64]
    start: Array
    end: Array
    a: Array
    inc: Array
    ecc: Array
    tol_a: Array
    tol_ecc: Array
    tol_inc: Array
    d_safe: Array
    deb_exists: NDArray[np.bool_]
    deb_appear: Array
    deb_depart: Array
    deb_tca: Array
    deb_miss: Array
    deb_dsafe: Array
    deb_crossing: Array
    duration: Array
    windows: Array
    """No-thrust windows (M, W, 2) [s], padded with (inf, inf)."""
    initial_state: Array
    density_scale: Array
    j2_scale: Array
    cd_scale: Array
    thrust_gain: Array
    thrust_rot: Array
    """(M, 3, 3) thrust misalignment rotations."""
    pos_sigma: Array
    """Mission sensor noise, position (M,) [m]."""
    vel_sigma: Array
    """Mission sensor noise, velocity (M,) [m/s]."""
    task_cols: Array
    """(M, T, 7) stacked task columns mode, start, end, a, inc, ecc, d_safe (one gather)."""

    @property
    def size(self) -> int:
        """Number of missions M."""
        return int(self.mode.shape[0])


_TASK_FIELDS: tuple[str, ...] = (
    "start", "end", "a", "inc", "ecc", "tol_a", "tol_ecc", "tol_inc", "d_safe"
)  # fmt: skip
"""Float task columns of `MissionTable`, in the order `_task_row` gives them."""
_TASK_PAD: tuple[float, ...] = (math.inf, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
"""Values of an empty task slot (never starts, never ends)."""
_DEBRIS_FIELDS: tuple[str, ...] = (
    "deb_appear", "deb_depart", "deb_tca", "deb_miss", "deb_dsafe", "deb_crossing"
)  # fmt: skip
"""Float debris columns of `MissionTable`, in the order `_debris_row` gives them."""
_DEBRIS_PAD: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
"""Values of an empty debris slot (d_safe 1 m keeps the log-ratio features finite)."""


def _task_row(task: Task) -> tuple[float, ...]:
    """One task's `_TASK_FIELDS`: its window [s], the orbit it refers to (a [m], i [rad], e),
    its tolerances (a maintain's corridor with e judged against 1e-3, a transfer's target
    tolerances) and an avoid's d_safe [m]; the rest padded."""
    end, a, inc, ecc, tol_a, tol_ecc, tol_inc, d_safe = _TASK_PAD[1:]
    if isinstance(task, Maintain):
        a, inc, ecc = task.a_ref_m, task.inc_ref_rad, task.ecc_ref
        tol_a, tol_ecc, tol_inc = task.da_corridor_m, 1e-3, task.di_corridor_rad
    elif isinstance(task, Transfer):
        a, inc, ecc = task.a_target_m, task.inc_target_rad, task.ecc_target
        tol_a, tol_ecc, tol_inc = task.tol_a_m, task.tol_ecc, task.tol_inc_rad
        end = task.deadline_s
    elif isinstance(task, Avoid):
        end, d_safe = task.end_s, task.d_safe_m
    return (task.start_s, end, a, inc, ecc, tol_a, tol_ecc, tol_inc, d_safe)


def _debris_row(debris: Debris) -> tuple[float, ...]:
    """One object's `_DEBRIS_FIELDS`: window and planned TCA [s], planned miss and d_safe [m],
    crossing (1) or proximity (0)."""
    crossing = float(debris.kind == "crossing")
    return (
        debris.appear_s,
        debris.depart_s,
        debris.tca_s,
        debris.miss_m,
        debris.d_safe_m,
        crossing,
    )


def _check_slots(missions: Sequence[Mission], n_debris_max: int, n_tasks_max: int) -> None:
    """ValueError naming the first mission with more objects or tasks than the slots."""
    for ms in missions:
        if len(ms.debris) > n_debris_max:
            raise ValueError(
                f"mission {ms.name!r}: {len(ms.debris)} debris objects exceed "
                f"n_debris_max = {n_debris_max}"
            )
        if len(ms.tasks) > n_tasks_max:
            raise ValueError(
                f"mission {ms.name!r}: {len(ms.tasks)} tasks exceed n_tasks_max = {n_tasks_max}"
            )


def _padded_rows(rows: list[list[tuple[float, ...]]], pad: tuple[float, ...], width: int) -> Array:
    """(M, width, F) from each mission's row tuples, padded with ``pad`` up to ``width``."""
    out = np.empty((len(rows), width, len(pad)))
    out[:] = pad
    for i, mission_rows in enumerate(rows):
        if mission_rows:
            out[i, : len(mission_rows)] = mission_rows
    return out


def _task_columns(missions: Sequence[Mission], t_n: int) -> dict[str, Any]:
    """The task columns of `MissionTable` (M, T) and their stacked `task_cols` (M, T, 7)."""
    mode = np.zeros((len(missions), t_n), np.int64)
    for i, ms in enumerate(missions):
        mode[i, : len(ms.tasks)] = [task_mode(task) for task in ms.tasks]
    rows = _padded_rows([[_task_row(t) for t in ms.tasks] for ms in missions], _TASK_PAD, t_n)
    cols = {name: np.ascontiguousarray(rows[:, :, j]) for j, name in enumerate(_TASK_FIELDS)}
    stacked = ("start", "end", "a", "inc", "ecc", "d_safe")
    task_cols = np.stack([mode.astype(np.float64), *(cols[k] for k in stacked)], axis=-1)
    return {"mode": mode, **cols, "task_cols": task_cols}


def _debris_columns(missions: Sequence[Mission], k_n: int) -> dict[str, Any]:
    """The debris columns of `MissionTable` (M, K)."""
    exists = np.zeros((len(missions), k_n), bool)
    for i, ms in enumerate(missions):
        exists[i, : len(ms.debris)] = True
    rows = _padded_rows([[_debris_row(d) for d in ms.debris] for ms in missions], _DEBRIS_PAD, k_n)
    cols = {name: np.ascontiguousarray(rows[:, :, j]) for j, name in enumerate(_DEBRIS_FIELDS)}
    return {"deb_exists": exists, **cols}


def _no_thrust_windows(missions: Sequence[Mission]) -> Array:
    """No-thrust windows (M, W, 2) [s], W the most any mission has (>= 1), padded with inf."""
    w_n = max([1] + [len(x.no_thrust_windows) for x in missions])
    windows = np.full((len(missions), w_n, 2), np.inf)
    for i, ms in enumerate(missions):
        for w, (t0, t1) in enumerate(ms.no_thrust_windows):
            windows[i, w] = (t0, t1)
    return windows


def _truth_columns(missions: Sequence[Mission]) -> dict[str, Any]:
    """Initial states (M, 7) and each mission's truth perturbation: model scales, actuator
    errors (gain (M,), misalignment rotations (M, 3, 3)) and sensor noise [m, m/s]."""
    from hybridorbit.mission.perturbations import misalignment_matrix

    pert = [x.perturbation for x in missions]

    def column(values: list[float]) -> Array:
        return np.array(values, dtype=np.float64)

    if missions:
        initial = np.stack([x.initial_state for x in missions]).astype(np.float64)
        rot = np.stack(
            [
                misalignment_matrix(p.thrust_misalign_rad, x.seed)
                for p, x in zip(pert, missions, strict=True)
            ]
        )
    else:
        initial, rot = np.zeros((0, 7)), np.zeros((0, 3, 3))
    return {
        "duration": column([x.duration_s for x in missions]),
        "initial_state": initial,
        "density_scale": column([p.density_scale for p in pert]),
        "j2_scale": column([p.j2_scale for p in pert]),
        "cd_scale": column([p.cd_scale for p in pert]),
        "thrust_gain": column([1.0 + p.thrust_mag_error for p in pert]),
        "thrust_rot": rot,
        "pos_sigma": column([p.pos_sigma_m for p in pert]),
        "vel_sigma": column([p.vel_sigma_m_s for p in pert]),
    }


def compile_missions(
    missions: Sequence[Mission], n_debris_max: int = 5, n_tasks_max: int = N_TASKS_MAX
) -> MissionTable:
    """Padded arrays of a list of missions. ValueError if a mission exceeds the slot counts."""
    _check_slots(missions, n_debris_max, n_tasks_max)
    return MissionTable(
        **_task_columns(missions, n_tasks_max),
        **_debris_columns(missions, n_debris_max),
        windows=_no_thrust_windows(missions),
        **_truth_columns(missions),
    )


def _last_true(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Index of the last True along axis 1, -1 where none."""
    t_n = mask.shape[1]
    idx = t_n - 1 - np.argmax(mask[:, ::-1], axis=1)
    return np.where(mask.any(axis=1), idx, -1)


def task_indices(
    table: MissionTable, t: Array
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Per row: orbit-task index, current-task index, next-task index (-1 where none).

    Current = the latest started Avoid whose window is open, else the orbit task (the latest
    started Maintain/Transfer), as `Mission.active_task`. Shapes: table rows (N,), t (N,).
    """
    tt = t[:, None]
    valid = table.mode > 0
    started = valid & (table.start <= tt)
    is_avoid = table.mode == 2
    orbit = _last_true(started & ~is_avoid)
    avoid = _last_true(started & is_avoid & (tt < table.end))
    current = np.where(avoid >= 0, avoid, orbit)
    upcoming = valid & (table.start > tt)
    nxt = np.where(upcoming.any(axis=1), np.argmax(upcoming, axis=1), -1)
    return orbit, current, nxt


def _log_ratio(x: Array, ref: Array) -> Array:
    return np.clip(np.log10(np.maximum(x, 1e-3) / ref) / 3.0, -2.0, 3.0)


def _own_features(
    own: Array,
    cols: Array,
    orbit: NDArray[np.int64],
    state: Array,
    mean: Array,
    prev_command: Array,
    spacecraft: Spacecraft,
    version: str = OBS_VERSION,
    orbit_average: tuple[Array, Array] | None = None,
    plan_context: PlanContext | None = None,
) -> None:
    """Fill the own block (N, own_dim) in place (OWN_FEATURES, with OWN_FEATURES_V2 in obs-v2,
    obs-v3 and obs-v4, OWN_FEATURES_V3_EXTRA from ``orbit_average`` = (a_orbit (N,) [m], fill
    (N,)) in obs-v3, PLAN_FEATURES from ``plan_context`` in obs-v4): mean elements (N, 6)
    against the orbit task's reference (the member's own elements where it has none),
    propellant, altitude, previous command. ``cols`` are the table's stacked task columns."""
    a, ex, ey, inc, raan, u = mean.T
    ecc = np.hypot(ex, ey)
    g = cols[np.arange(own.shape[0]), np.maximum(orbit, 0)]
    has_orbit = orbit >= 0
    a_t = np.where(has_orbit, g[:, 3], a)
    i_t = np.where(has_orbit, g[:, 4], inc)
    e_t = np.where(has_orbit, g[:, 5], ecc)
    sc = spacecraft
    da = a - a_t
    di = inc - i_t
    own[:, 0] = da / A_COARSE_M
    own[:, 1] = np.tanh(da / A_FINE_M)
    own[:, 2] = ex / E_COARSE
    own[:, 3] = ey / E_COARSE
    own[:, 4] = np.tanh((ecc - e_t) / E_FINE)
    own[:, 5] = di / I_COARSE_RAD
    own[:, 6] = np.tanh(di / I_FINE_RAD)
    own[:, 7], own[:, 8] = np.sin(u), np.cos(u)
    own[:, 9], own[:, 10] = np.sin(raan), np.cos(raan)
    own[:, 11] = np.clip(
        (state[:, 6] - sc.dry_mass_kg) / (sc.wet_mass_kg - sc.dry_mass_kg), -0.1, 1.5
    )
    own[:, 12] = (a - R_EARTH - ALT_REF_M) / ALT_SCALE_M
    own[:, 13:16] = prev_command
    if version in ("obs-v2", "obs-v3", "obs-v4"):
        cos_u, sin_u = own[:, 8], own[:, 7]
        e_radial = ex * cos_u + ey * sin_u
        own[:, 2] = e_radial / E_COARSE
        own[:, 3] = (ey * cos_u - ex * sin_u) / E_COARSE
        own[:, 9] = -own[:, 4] * e_radial / np.maximum(ecc, E_FINE)
        own[:, 10] = -own[:, 6] * cos_u
    if version == "obs-v3":
        if orbit_average is None:
            raise ValueError("orbit_average: obs-v3 needs (a_orbit, fill), got None")
        a_orbit, fill = orbit_average
        own[:, 16] = np.tanh((a_orbit - a_t) / A_FINE_M)
        own[:, 17] = fill
    if version == "obs-v4":
        if plan_context is None:
            raise ValueError(
                "plan_context: obs-v4 (the hybrid planner's layout) needs the estimate's sigmas "
                "and the latest conjunction assessment, got None"
            )
        _plan_features(own[:, len(OWN_FEATURES) :], plan_context)


def _task_token(tok: Array, cols: Array, idx: NDArray[np.int64], t: Array, mean: Array) -> None:
    """Fill one task token (N, task_dim) in place (TASK_FEATURES) for task indices ``idx``
    (N,) (-1: no task) at t (N,) [s]; targets relative to the mean elements (N, 6)."""
    rows = np.arange(tok.shape[0])
    a, inc, ecc = mean[:, 0], mean[:, 3], np.hypot(mean[:, 1], mean[:, 2])
    valid = idx >= 0
    g = cols[rows, np.maximum(idx, 0)]
    md = np.where(valid, g[:, 0], 0.0).astype(np.int64)
    tok[rows, md] = 1.0
    orbit_like = (md == 1) | (md == 3)
    tok[:, 4] = (g[:, 3] - a) / A_COARSE_M
    tok[:, 5] = (g[:, 4] - inc) / I_COARSE_RAD
    tok[:, 6] = (g[:, 5] - ecc) / E_COARSE
    tok[:, 4:7] *= orbit_like[:, None]
    tok[:, 7] = np.clip((g[:, 1] - t) / T_TASK_S, 0.0, 5.0) * valid
    has_end = md >= 2
    tok[:, 8] = np.clip((g[:, 2] - t) / T_TASK_S, 0.0, 5.0) * has_end
    tok[:, 9] = has_end
    tok[:, 10] = g[:, 6] / 1e3 * (md == 2)


def _debris_tokens(
    deb: Array,
    table: MissionTable,
    t: Array,
    state: Array,
    rel_pos: Array,
    rel_vel: Array,
    mask: NDArray[np.bool_],
) -> None:
    """Fill the debris tokens (N, K, debris_dim) in place (DEBRIS_FEATURES): relative states
    (N, K, 3) [m, m/s] ECI in the spacecraft's RTN frame, against d_safe; 0 where not ``mask``."""
    n, k_n = deb.shape[:2]
    rh, th, nh = orbit_frame(state)
    rho = np.empty((n, k_n, 3))
    rho_dot = np.empty((n, k_n, 3))
    px, py, pz = rel_pos[:, :, 0], rel_pos[:, :, 1], rel_pos[:, :, 2]
    qx, qy, qz = rel_vel[:, :, 0], rel_vel[:, :, 1], rel_vel[:, :, 2]
    for j, e in enumerate((rh, th, nh)):
        ex_, ey_, ez_ = e[0][:, None], e[1][:, None], e[2][:, None]
        rho[:, :, j] = px * ex_ + py * ey_ + pz * ez_
        rho_dot[:, :, j] = qx * ex_ + qy * ey_ + qz * ez_
    dist = np.sqrt(px * px + py * py + pz * pz)
    dsafe = table.deb_dsafe
    deb[:, :, 0:3] = rho / np.maximum(dist, 1e-9)[:, :, None]
    deb[:, :, 3] = _log_ratio(dist, dsafe)
    deb[:, :, 4:7] = np.arcsinh(rho_dot / V_SQUASH_M_S) / 10.0
    deb[:, :, 7] = np.clip((table.deb_tca - t[:, None]) / T_TCA_S, -1.0, 5.0)
    # Straight-line closest approach from now (only meaningful close to TCA).
    speed2 = qx * qx + qy * qy + qz * qz
    tau = np.maximum(-(px * qx + py * qy + pz * qz) / np.maximum(speed2, 1e-12), 0.0)
    mx, my, mz = px + qx * tau, py + qy * tau, pz + qz * tau
    miss_lin = np.sqrt(mx * mx + my * my + mz * mz)
    deb[:, :, 8] = _log_ratio(miss_lin, dsafe)
    deb[:, :, 9] = _log_ratio(table.deb_miss, dsafe)
    deb[:, :, 10] = table.deb_crossing
    deb[:, :, 11] = dsafe / 1e3
    deb *= mask[:, :, None]


def encode_batch(
    table: MissionTable,
    t: Array,
    state: Array,
    mean: Array,
    rel_pos: Array,
    rel_vel: Array,
    mask: NDArray[np.bool_],
    prev_command: Array,
    spacecraft: Spacecraft,
    layout: ObsLayout = DEFAULT_LAYOUT,
    indices: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]] | None = None,
    orbit_average: tuple[Array, Array] | None = None,
    plan_context: PlanContext | None = None,
) -> NDArray[np.float32]:
    """Flat observations (N, dim) float32 from batched quantities.

    ``table`` holds the N missions row-aligned with the states; ``mean`` (N, 6) are the mean
    elements of ``state`` (N, 7); rel_pos / rel_vel (N, K, 3) are object-minus-spacecraft in ECI,
    ``mask`` (N, K) marks visible objects (K = layout.n_debris_max). ``indices`` are
    `task_indices(table, t)` when the caller has them already. ``orbit_average`` = (a_orbit
    (N,) [m], fill (N,)) from `OrbitAverage.average`, needed by obs-v3 only; ``plan_context``
    by obs-v4 only.
    """
    n = state.shape[0]
    out = np.zeros((n, layout.dim), dtype=np.float64)
    orbit, current, nxt = task_indices(table, t) if indices is None else indices
    cols = table.task_cols
    _own_features(
        out[:, : layout.own_dim],
        cols,
        orbit,
        state,
        mean,
        prev_command,
        spacecraft,
        layout.version,
        orbit_average,
        plan_context,
    )
    base = layout.own_dim
    for slot, idx in enumerate((current, nxt)[: layout.n_tasks]):
        start = base + slot * layout.task_dim
        _task_token(out[:, start : start + layout.task_dim], cols, idx, t, mean)
    k_n = layout.n_debris_max
    if k_n:
        b = base + layout.n_tasks * layout.task_dim
        deb = out[:, b : b + k_n * layout.debris_dim].reshape(n, k_n, layout.debris_dim)
        _debris_tokens(deb, table, t, state, rel_pos, rel_vel, mask)
        out[:, b + k_n * layout.debris_dim :] = mask
    np.clip(out, -OBS_BOUND, OBS_BOUND, out=out)
    return out.astype(np.float32)


def encode_observation(
    estimate: NavigationEstimate,
    mission: Mission,
    prev_command: Array | Sequence[float],
    spacecraft: Spacecraft | None = None,
    layout: ObsLayout = DEFAULT_LAYOUT,
    table: MissionTable | None = None,
    orbit_average: tuple[float, float] | None = None,
    mean: Array | None = None,
    plan_context: PlanContext | None = None,
) -> NDArray[np.float32]:
    """Flat obs (dim,) float32 from a navigation estimate: the closed loop's entry point.

    Tracks in ``estimate`` are placed in the slot of their mission object index; objects are
    visible while appear_s <= t < depart_s and tracked. Pass a precompiled ``table``
    (`compile_missions([mission])`) to skip recompiling the mission each call; obs-v3 needs
    ``orbit_average`` = (a_orbit [m], fill) of the estimate's history (`OrbitAverage`).
    ``mean`` (1, 6): `mean_elements_fast` of ``estimate.state`` where the caller has it already
    (obs-v3's caller needs it for the orbit average); computed here when None. obs-v4 needs
    ``plan_context`` (one member's, arrays of shape (1,)).
    """
    tbl = table if table is not None else compile_missions([mission], layout.n_debris_max)
    state = np.asarray(estimate.state, dtype=np.float64)[None, :]
    if mean is None:
        mean = mean_elements_fast(state)
    k_n = layout.n_debris_max
    rel_pos = np.zeros((1, k_n, 3))
    rel_vel = np.zeros((1, k_n, 3))
    mask = np.zeros((1, k_n), bool)
    t = float(estimate.t_s)
    for row, obj in enumerate(np.asarray(estimate.debris_ids, dtype=np.int64)):
        if not 0 <= obj < k_n:
            raise ValueError(f"estimate.debris_ids: got {obj}, allowed [0, {k_n})")
        d = mission.debris[obj] if obj < len(mission.debris) else None
        if d is not None and d.appear_s <= t < d.depart_s:
            rel_pos[0, obj] = estimate.debris_rel_position[row]
            rel_vel[0, obj] = estimate.debris_rel_velocity[row]
            mask[0, obj] = True
    return encode_batch(
        tbl,
        np.array([t]),
        state,
        mean,
        rel_pos,
        rel_vel,
        mask,
        np.asarray(prev_command, dtype=np.float64).reshape(1, 3),
        spacecraft or Spacecraft(),
        layout,
        orbit_average=None
        if orbit_average is None
        else (np.array([orbit_average[0]]), np.array([orbit_average[1]])),
        plan_context=plan_context,
    )[0]
