"""Tasks, debris objects and the mission timeline: pure, pickleable data.

A mission is an uploaded plan: the whole timeline is known ahead, so a controller can
prepare for the next task. Targets, corridors and tolerances are on MEAN elements
(`astro.elements.mean_elements`), because the osculating a swings ~19 km under J2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import DEG
from hybridorbit.astro.dynamics import ForceModel, Spacecraft
from hybridorbit.mission.distances import D_SAFE_CROSSING_M
from hybridorbit.mission.perturbations import (
    Perturbation,
    truth_force_model,
    truth_spacecraft,
)

Array = NDArray[np.float64]


def _check(name: str, value: float, ok: bool, allowed: str) -> None:
    if not ok:
        raise ValueError(f"{name}: got {value}, allowed {allowed}")


@dataclass(frozen=True)
class Maintain:
    """Station keeping: hold the mean a and i inside a corridor around a reference."""

    start_s: float
    """Mission time at which the task starts [s]."""
    a_ref_m: float
    """Reference mean semi-major axis [m]."""
    inc_ref_rad: float
    """Reference mean inclination [rad]."""
    ecc_ref: float = 0.0
    """Reference eccentricity (near-circular orbits) [-]."""
    da_corridor_m: float = 1000.0
    """Corridor half-width on mean a [m]."""
    di_corridor_rad: float = 0.01 * DEG
    """Corridor half-width on mean i [rad]."""

    def __post_init__(self) -> None:
        _check("Maintain.start_s", self.start_s, self.start_s >= 0, ">= 0 s")
        _check("Maintain.a_ref_m", self.a_ref_m, self.a_ref_m > 6.5e6, "> 6.5e6 m")
        _check("Maintain.da_corridor_m", self.da_corridor_m, self.da_corridor_m > 0, "> 0 m")
        _check("Maintain.di_corridor_rad", self.di_corridor_rad, self.di_corridor_rad > 0, "> 0")


@dataclass(frozen=True)
class Avoid:
    """Debris avoidance: keep every listed object outside ``d_safe_m`` until ``end_s``."""

    start_s: float
    """Start of the encounter window (first object appears) [s]."""
    end_s: float
    """End of the window (last object departs) [s]."""
    debris: tuple[int, ...]
    """Indices into ``Mission.debris``."""
    d_safe_m: float = D_SAFE_CROSSING_M
    """Safety distance [m]: 1 km for crossing conjunctions, 200 m for proximity objects."""

    def __post_init__(self) -> None:
        _check("Avoid.start_s", self.start_s, self.start_s >= 0, ">= 0 s")
        _check("Avoid.end_s", self.end_s, self.end_s > self.start_s, "> start_s")
        _check("Avoid.d_safe_m", self.d_safe_m, self.d_safe_m > 0, "> 0 m")
        _check("Avoid.debris", len(self.debris), len(self.debris) >= 1, ">= 1 object")


@dataclass(frozen=True)
class Transfer:
    """Orbit transfer to a target mean (a, e, i) within tolerances by a deadline."""

    start_s: float
    """Time of the transfer command [s]."""
    a_target_m: float
    """Target mean semi-major axis [m]."""
    inc_target_rad: float
    """Target mean inclination [rad]."""
    deadline_s: float
    """Latest mission time at which the target must be reached [s]."""
    ecc_target: float = 0.0
    """Target eccentricity [-]."""
    tol_a_m: float = 1000.0
    """Tolerance |a - a_target| [m]."""
    tol_ecc: float = 1.0e-3
    """Tolerance |e - e_target| [-]."""
    tol_inc_rad: float = 0.01 * DEG
    """Tolerance |i - i_target| [rad]."""

    def __post_init__(self) -> None:
        _check("Transfer.start_s", self.start_s, self.start_s >= 0, ">= 0 s")
        _check("Transfer.a_target_m", self.a_target_m, self.a_target_m > 6.5e6, "> 6.5e6 m")
        _check("Transfer.deadline_s", self.deadline_s, self.deadline_s > self.start_s, "> start")
        for name in ("tol_a_m", "tol_ecc", "tol_inc_rad"):
            v = getattr(self, name)
            _check(f"Transfer.{name}", v, v > 0, "> 0")


Task = Maintain | Avoid | Transfer

TASK_MODES: tuple[str, ...] = ("none", "maintain", "avoid", "transfer")
"""Mode index of each task kind in the observation one-hot (index 0: no task)."""


def task_mode(task: Task | None) -> int:
    """Index of the task kind in `TASK_MODES`."""
    if task is None:
        return 0
    if isinstance(task, Maintain):
        return 1
    if isinstance(task, Avoid):
        return 2
    return 3


@dataclass(frozen=True, eq=False)
class Debris:
    """One debris object of a mission, generated from its planned encounter geometry."""

    appear_s: float
    """Time the object is first tracked (becomes visible) [s]."""
    depart_s: float
    """Time its encounter window closes (object no longer tracked) [s]."""
    state0: Array
    """Truth state (7,) at ``appear_s``: r m, v m/s ECI, mass slot (1 kg, unused)."""
    ballistic_m2_kg: float
    """Cd*A/m of the object [m^2/kg] (its own drag)."""
    kind: str
    """"crossing" (hundreds of m/s to km/s) or "proximity" (m/s)."""
    tca_s: float
    """Planned time of closest approach (if nobody thrusts) [s]."""
    miss_m: float
    """Planned miss distance at TCA [m]."""
    rel_speed_m_s: float
    """Relative speed at TCA [m/s]."""
    d_safe_m: float
    """Safety distance for this object [m]."""
    miss_vector_rtn: Array = field(default_factory=lambda: np.zeros(3))
    """Planned miss vector (object minus spacecraft) in the spacecraft RTN frame at TCA [m]."""
    tca_covariances: Array | None = None
    """(2, 6, 6) ECI covariances of the spacecraft and the object at TCA [m^2, m^2/s, m^2/s^2]
    that the avoidance planner's Pc uses instead of the navigator's track (a CDM's, as
    `hybridorbit.mission.from_cdm` sets them); None: the track's."""

    def __post_init__(self) -> None:
        _check("Debris.d_safe_m", self.d_safe_m, self.d_safe_m > 0, "> 0 m")
        _check("Debris.kind", 0, self.kind in ("crossing", "proximity"), "crossing|proximity")
        _check("Debris.depart_s", self.depart_s, self.depart_s > self.appear_s, "> appear_s")


@dataclass(frozen=True, eq=False)
class Mission:
    """A timeline of tasks with its truth: initial state, debris, dispersions and seed."""

    name: str
    """Identifier, e.g. "typical" or "test-07"."""
    tasks: tuple[Task, ...]
    """Tasks sorted by start time."""
    duration_s: float
    """Episode time limit [s]."""
    initial_state: Array
    """Truth initial state (7,) r, v, mass (built from MEAN elements)."""
    debris: tuple[Debris, ...] = ()
    """Debris objects (at most 5)."""
    perturbation: Perturbation = field(default_factory=Perturbation)
    """Truth and actuator dispersions, sensor noise levels."""
    seed: int = 0
    """Seed the mission was generated from."""
    no_thrust_windows: tuple[tuple[float, float], ...] = ()
    """Communication windows [(t0, t1), ...] during which thrusting is penalised [s]."""

    def thrust_blocked(self, t0_s: float, t1_s: float) -> bool:
        """Whether a command held over [t0_s, t1_s) would thrust inside a no-thrust window: the
        safety filter zeroes the whole decision (a zero-order hold cannot stop mid-period)."""
        return windows_touched(self.no_thrust_windows, t0_s, t1_s)

    def __post_init__(self) -> None:
        starts = [t.start_s for t in self.tasks]
        if starts != sorted(starts):
            raise ValueError(f"Mission.tasks: must be sorted by start_s, got starts {starts}")
        _check("Mission.duration_s", self.duration_s, self.duration_s > 0, "> 0 s")
        for t in self.tasks:
            if isinstance(t, Avoid):
                for k in t.debris:
                    _check("Avoid.debris index", k, 0 <= k < len(self.debris), "< len(debris)")
        for t0, t1 in self.no_thrust_windows:
            _check("Mission.no_thrust_windows", t1, t1 > t0, "t1 > t0")

    def active_task(self, t: float) -> Task | None:
        """The task in force at time t: an open Avoid window, else the current orbit task."""
        avoid = None
        for task in self.tasks:
            if isinstance(task, Avoid) and task.start_s <= t < task.end_s:
                avoid = task
        return avoid if avoid is not None else self.orbit_task(t)

    def orbit_task(self, t: float) -> Maintain | Transfer | None:
        """The last started Maintain or Transfer (its reference is kept during an Avoid)."""
        current: Maintain | Transfer | None = None
        for task in self.tasks:
            if not isinstance(task, Avoid) and task.start_s <= t:
                current = task
        return current

    def next_task(self, t: float) -> Task | None:
        """The first task starting after t (the uploaded plan's next entry)."""
        for task in self.tasks:
            if task.start_s > t:
                return task
        return None

    @property
    def transfers(self) -> tuple[Transfer, ...]:
        """The Transfer tasks; the mission is complete when all are done."""
        return tuple(t for t in self.tasks if isinstance(t, Transfer))

    def truth_force_model(self, base: ForceModel | None = None) -> ForceModel:
        """Truth force model (density and J2 scales of the perturbation applied)."""
        return truth_force_model(self.perturbation, base)

    def truth_spacecraft(self, base: Spacecraft | None = None) -> Spacecraft:
        """Truth spacecraft (Cd scale applied); the mass error is in ``initial_state``."""
        return truth_spacecraft(self.perturbation, base)

    def debris_truth_states(self, t_s: float, base: ForceModel | None = None) -> Array:
        """States (K, 7) of every object at mission time t_s (NaN rows where not visible)."""
        from hybridorbit.mission.encounters import debris_states_at

        return debris_states_at(self, t_s, base)


def window_overlap_s(windows: NDArray[np.float64], t0_s: NDArray[np.float64],
                     t1_s: NDArray[np.float64]) -> NDArray[np.float64]:  # fmt: skip
    """Seconds (N,) of the intervals [t0_s, t1_s] (N,) inside the windows (N, W, 2) [s]
    (padding rows (inf, inf) add nothing)."""
    start = np.maximum(windows[:, :, 0], t0_s[:, None])
    end = np.minimum(windows[:, :, 1], t1_s[:, None])
    return np.sum(np.maximum(end - start, 0.0), axis=1)


def windows_touched(windows: Sequence[tuple[float, float]], t0_s: float, t1_s: float) -> bool:
    """Whether the interval [t0_s, t1_s) [s] overlaps any of ``windows`` [(w0, w1), ...] [s]: the
    one-interval form of `window_overlap_s`."""
    if not windows:
        return False
    w = np.asarray(windows, dtype=np.float64)[None]
    return bool(window_overlap_s(w, np.array([t0_s]), np.array([t1_s]))[0] > 0.0)
