"""One closed-loop episode: truth -> sensors -> estimator -> policy -> safety filter -> thrusters.

The loop receives its parts as objects (any `hybridorbit.policies.base.Policy`, any navigator with
the
`hybridorbit.estimation.navigator.NavigationFilter` interface, a safety filter or its pass-through
null
object) and wires them; it imports none of `policies`, `safety` or `estimation` itself. The truth
is the environment's batched simulator with one member, so the closed loop and training share
the same dynamics, actuator errors, reward terms and termination rules.

Timing per decision k at time t_k:

1. the sensors measure the truth at t_k; the navigator predicts over the last period with the
   thrust it commanded (it cannot know the actuator errors) and updates;
2. the policy acts on the estimate; the safety filter certifies the command on the estimate;
3. the truth (with its perturbed force model and actuator errors) advances to t_k + dt.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.elements import mean_elements, mean_to_rv
from hybridorbit.astro.maneuvers import (
    avoidance_dv_lower_bound,
    combined_transfer_dv,
    drag_makeup_dv,
)
from hybridorbit.closedloop.breaks import first_break
from hybridorbit.closedloop.metrics import is_bad_end, percentiles, total_variation
from hybridorbit.mission import BatchSim, EnvConfig, MissionPool, hermite_min_distance
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.reward import TERMS
from hybridorbit.mission.tasks import Avoid, Maintain, Mission, Transfer

Array = NDArray[np.float64]


class SafetyFilterLike(Protocol):
    """What the loop needs from `hybridorbit.safety.CBFSafetyFilter` /
    `hybridorbit.safety.PassThroughFilter`."""

    def filter(
        self,
        u_nominal_rtn: Any,
        r: Any,
        v: Any,
        mass: float,
        obstacles: Any = None,
        *,
        accel_drift: Any = None,
        dt: float | None = None,
        no_thrust: bool = False,
    ) -> tuple[Array, Any]: ...


class NavigatorLike(Protocol):
    """What the loop needs from `hybridorbit.estimation.navigator.Navigator` /
    `PerfectNavigator`."""

    def reset(self, initial_state: Any, initial_covariance: Any, t0_s: float = 0.0) -> Any: ...

    def step(self, t_s: float, applied: Any, own: Any, debris: Any = ()) -> NavigationEstimate: ...

    @property
    def counters(self) -> dict[str, int]: ...


class PolicyLike(Protocol):
    """What the loop needs from a controller (`hybridorbit.policies.base.Policy`)."""

    def reset(self, mission: Mission) -> None: ...

    def act(self, estimate: NavigationEstimate) -> Any: ...


class OwnSensorLike(Protocol):
    """What the loop needs from `hybridorbit.estimation.sensors.GnssSensor`."""

    def measure(self, true_state: Any, rng: np.random.Generator) -> Any: ...


class DebrisSensorLike(Protocol):
    """What the loop needs from `hybridorbit.estimation.sensors.DebrisTracker`."""

    def measure(
        self, own: Any, debris: Any, visible: Any, rng: np.random.Generator, object_ids: Any
    ) -> Any: ...


ObstacleFactory = Callable[[Array, Array, Array, Array, Any], Any]
"""``(rel_pos (K, 3) m, rel_vel (K, 3) m/s, radius (K,) m, cov (K, 3, 3) m^2, kinds) ->
obstacles`` for the filter (`hybridorbit.safety.Obstacles`)."""


@dataclass(frozen=True)
class LoopConfig:
    """Settings of a closed-loop episode."""

    env: EnvConfig = field(default_factory=EnvConfig)
    """Truth simulation (decision period, substeps, reward weights, termination rules)."""
    initial_position_sigma_m: float = 50.0
    """1-sigma error of the navigator's initial position estimate per axis [m]."""
    initial_velocity_sigma_m_s: float = 0.1
    """1-sigma error of the initial velocity estimate per axis [m/s]."""

    def __post_init__(self) -> None:
        for name in ("initial_position_sigma_m", "initial_velocity_sigma_m_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"LoopConfig.{name}: must be >= 0, got {getattr(self, name)}")


@dataclass
class EpisodeResult:
    """What one episode produced: the time series (TIMESERIES_CONTRACT) and its metrics."""

    series: dict[str, np.ndarray]
    metrics: dict[str, Any]


def _task_windows(mission: Mission, end_s: float) -> tuple[list[str], list[float], list[float]]:
    names, starts, ends = [], [], []
    orbit_tasks = [t for t in mission.tasks if not isinstance(t, Avoid)]
    for task in mission.tasks:
        names.append(type(task).__name__)
        starts.append(task.start_s)
        if isinstance(task, Avoid):
            ends.append(min(task.end_s, end_s))
            continue
        later = [t.start_s for t in orbit_tasks if t.start_s > task.start_s]
        stop = later[0] if later else end_s
        if isinstance(task, Transfer):
            stop = min(stop, task.deadline_s)
        ends.append(min(stop, end_s))
    return names, starts, ends


def _goal_elements(task: Maintain | Transfer) -> tuple[float, float]:
    """The mean semi-major axis [m] and inclination [rad] an orbit task holds or reaches."""
    if isinstance(task, Transfer):
        return task.a_target_m, task.inc_target_rad
    return task.a_ref_m, task.inc_ref_rad


def dv_lower_bound(mission: Mission, spacecraft_ballistic_m2_kg: float) -> dict[str, float]:
    """Physical Delta-v floor of the mission [m/s] (docs/ARCHITECTURE.md "Fuel reference").

    Impulsive optimum of each transfer (Hohmann with the optimal plane-change split) from the
    orbit held before it, plus drag make-up over the mission at the initial altitude (truth
    density and Cd scales), plus the smallest avoidance impulse of each object at its lead time.
    """
    pert = mission.perturbation
    mean0 = mean_elements(mission.initial_state[:3], mission.initial_state[3:6])
    a_prev, i_prev = float(mean0[0]), float(mean0[3])
    transfer = 0.0
    for task in mission.tasks:
        if isinstance(task, Transfer):
            dv, _ = combined_transfer_dv(a_prev, i_prev, task.a_target_m, task.inc_target_rad)
            transfer += float(dv)
        if isinstance(task, (Transfer, Maintain)):
            a_prev, i_prev = _goal_elements(task)
    ballistic = spacecraft_ballistic_m2_kg * pert.cd_scale
    drag = float(drag_makeup_dv(float(mean0[0]), mission.duration_s, ballistic, pert.density_scale))
    avoid = 0.0
    for deb in mission.debris:
        lead = max(deb.tca_s - deb.appear_s, 1.0)
        avoid += float(avoidance_dv_lower_bound(deb.miss_m, deb.d_safe_m, lead, float(mean0[0])))
    return {
        "transfer": transfer,
        "drag": drag,
        "avoidance": avoid,
        "total": transfer + drag + avoid,
    }


def _obstacles_from(estimate: NavigationEstimate, mission: Mission, make_obstacles: Callable):
    ids = estimate.debris_ids
    if ids.size == 0:
        return None
    # The filter classifies each object by its measured relative speed ("auto"): the mission's
    # label is what the scenario meant to build, not what the sensors see closing in.
    kinds = ["auto"] * int(ids.size)
    return make_obstacles(
        estimate.debris_rel_position,
        estimate.debris_rel_velocity,
        np.zeros(ids.size),
        estimate.debris_covariance[:, :3, :3],
        kinds,
    )


@dataclass(frozen=True)
class _TruthSample:
    """The truth at one decision time, read before anything acts on it (K objects)."""

    t_s: float
    own_state: Array
    """(7,) position [m], velocity [m/s], mass [kg]."""
    own_mean: Array
    """(6,) mean elements of the spacecraft."""
    debris_state: Array
    """(K, 6) ECI position [m] and velocity [m/s] of each object."""
    visible: NDArray[np.bool_]
    """(K,) which objects the sensors can see."""
    rel_pos: Array
    """(K, 3) object minus spacecraft position [m]."""
    rel_vel: Array
    """(K, 3) object minus spacecraft velocity [m/s]."""

    @classmethod
    def read(cls, sim: BatchSim, i: int, n_objects: int) -> _TruthSample:
        """Member ``i`` of the simulator, its first ``n_objects`` objects (the others pad)."""
        rel_pos = sim.rel_pos[i, :n_objects].copy()
        rel_vel = sim.rel_vel[i, :n_objects].copy()
        return cls(
            t_s=float(sim.t[i]),
            own_state=sim.state[i].copy(),
            own_mean=sim.mean[i].copy(),
            debris_state=sim.state[i, None, :6] + np.concatenate([rel_pos, rel_vel], axis=1),
            visible=sim.vis[i, :n_objects].copy(),
            rel_pos=rel_pos,
            rel_vel=rel_vel,
        )


_ROW_KEYS = (
    "t_s",
    "truth_state",
    "est_state",
    "est_sigma",
    "truth_mean",
    "target_a_m",
    "target_inc_rad",
    "cmd_nominal",
    "cmd_filtered",
    "filter_active",
    "distance_m",
    "debris_state",
    "reward_total",
    "time_policy_s",
    "time_filter_s",
    "time_estimator_s",
    "filter_relaxed",
    "filter_fallback",
    "policy_mode",
    "rel_pos",
    "rel_vel",
)
"""Per-decision rows, in the order the series holds them (rel_pos/rel_vel are consumed)."""


_ROW_WIDTHS = {
    "truth_state": 7,
    "est_state": 7,
    "est_sigma": 6,
    "truth_mean": 6,
    "cmd_nominal": 3,
    "cmd_filtered": 3,
}
"""Widths of the vector rows (state with mass, sigma of the 6x6 covariance, mean elements,
RTN commands), for an episode that ended before its first decision was logged."""


class _EpisodeLog:
    """The per-decision rows of one episode; `series` turns them into TIMESERIES_CONTRACT arrays."""

    def __init__(self, n_objects: int) -> None:
        self.n_objects = n_objects
        self.rows: dict[str, list] = {k: [] for k in _ROW_KEYS}
        self.terms: dict[str, list[float]] = {k: [] for k in TERMS}

    def add_decision(
        self,
        now: _TruthSample,
        target: tuple[float, float],
        estimate: NavigationEstimate,
        u_nominal: Array,
        u_safe: Any,
        record: Any,
        times_s: tuple[float, float, float],
        mode: str = "",
    ) -> None:
        """One decision: truth, estimate, commands, filter flags, (estimator, policy, filter) s
        and the policy's mode ("keep", "avoid", ...; "" for a policy without one)."""
        rows, k_obj, visible = self.rows, self.n_objects, now.visible
        rows["t_s"].append(now.t_s)
        rows["truth_state"].append(now.own_state)
        rows["est_state"].append(np.asarray(estimate.state, dtype=np.float64))
        rows["est_sigma"].append(np.sqrt(np.maximum(np.diag(estimate.covariance), 0.0)))
        rows["truth_mean"].append(now.own_mean)
        rows["target_a_m"].append(target[0])
        rows["target_inc_rad"].append(target[1])
        rows["cmd_nominal"].append(u_nominal)
        rows["cmd_filtered"].append(np.asarray(u_safe, dtype=np.float64))
        rows["filter_active"].append(bool(getattr(record, "active", False)))
        rows["filter_relaxed"].append(bool(getattr(record, "relaxed", False)))
        rows["filter_fallback"].append(bool(getattr(record, "fallback", False)))
        rows["rel_pos"].append(np.where(visible[:, None], now.rel_pos, np.nan))
        rows["rel_vel"].append(np.where(visible[:, None], now.rel_vel, np.nan))
        rows["distance_m"].append(np.where(visible, np.linalg.norm(now.rel_pos, axis=1), np.nan))
        debris_with_mass = np.concatenate([now.debris_state, np.ones((k_obj, 1))], 1)
        rows["debris_state"].append(np.where(visible[:, None], debris_with_mass, np.nan))
        rows["time_estimator_s"].append(times_s[0])
        rows["time_policy_s"].append(times_s[1])
        rows["time_filter_s"].append(times_s[2])
        rows["policy_mode"].append(mode)

    def add_reward(self, reward: Array, info: dict[str, Any], i: int) -> None:
        """Member ``i``'s reward of the step the simulator just took."""
        self.rows["reward_total"].append(float(reward[i]))
        for k in TERMS:
            self.terms[k].append(float(info["reward_terms"][k][i]))

    def series(self, mission: Mission, method: str, end_s: float, dt_s: float) -> dict[str, Array]:
        """The episode's arrays; ``end_s`` closes the task windows, ``dt_s`` the decision period."""
        rows, k_obj = self.rows, self.n_objects
        n_steps = len(rows["t_s"])
        rel_pos = np.asarray(rows.pop("rel_pos")).reshape(n_steps, k_obj, 3)
        rel_vel = np.asarray(rows.pop("rel_vel")).reshape(n_steps, k_obj, 3)
        series: dict[str, np.ndarray] = {k: np.asarray(v) for k, v in rows.items()}
        if n_steps == 0:  # a member that failed at its first decision: empty, but (0, width)
            for k, width in _ROW_WIDTHS.items():
                series[k] = np.zeros((0, width))
        series["distance_m"] = series["distance_m"].reshape(n_steps, k_obj)
        series["min_distance_step_m"] = _min_distance_between_samples(rel_pos, rel_vel, dt_s)
        series["debris_state"] = series["debris_state"].reshape(n_steps, k_obj, 7)
        series["d_safe_m"] = np.array([d.d_safe_m for d in mission.debris], dtype=np.float64)
        for k, v in self.terms.items():
            series[f"reward_{k}"] = np.asarray(v)
        names, starts, ends = _task_windows(mission, end_s)
        series["task_names"] = np.array(names, dtype=str)
        series["task_start_s"] = np.array(starts, dtype=np.float64)
        series["task_end_s"] = np.array(ends, dtype=np.float64)
        series["method"] = np.array(method)
        series["scenario"] = np.array(mission.name)
        return series


def _mission_sim(missions: Sequence[Mission], env_cfg: EnvConfig) -> tuple[BatchSim, MissionPool]:
    """The environment's batched simulator with mission i loaded as member i, and its pool."""
    n = len(missions)
    sim = BatchSim(n, env_cfg)
    pool = MissionPool.build(list(missions), env_cfg)
    sim.load(np.arange(n), pool, np.arange(n))
    return sim, pool


def _initial_estimate(
    mission: Mission, cfg: LoopConfig, wet_mass_kg: float, rng: np.random.Generator
) -> tuple[Array, Array]:
    """The navigator's start (7,): the truth plus a Gaussian error of the configured sigmas [m,
    m/s] and the wet mass [kg]; and the matching diagonal covariance (6, 6), floored so that a
    zero sigma stays invertible."""
    sigma0 = np.array([cfg.initial_position_sigma_m] * 3 + [cfg.initial_velocity_sigma_m_s] * 3)
    est0 = np.concatenate(
        [mission.initial_state[:6] + sigma0 * rng.standard_normal(6), [wet_mass_kg]]
    )
    return est0, np.diag(np.maximum(sigma0, 1e-3) ** 2)


def _measure(
    own_sensor: Any,
    debris_sensor: Any,
    now: _TruthSample,
    object_ids: NDArray[np.int_],
    rng: np.random.Generator,
) -> tuple[Any, Any]:
    """The sensors' (own fix or None, debris measurements) of the truth ``now``."""
    own_meas = own_sensor.measure(now.own_state, rng)
    deb_meas = (
        debris_sensor.measure(now.own_state, now.debris_state, now.visible, rng, object_ids)
        if object_ids.size
        else []
    )
    return own_meas, deb_meas


def _certify(
    safety_filter: SafetyFilterLike,
    u_nominal: Array,
    estimate: NavigationEstimate,
    mission: Mission,
    make_obstacles: Callable | None,
    t_s: float,
    dt_s: float,
) -> tuple[Any, Any]:
    """The safety filter's (command, record) for ``u_nominal``, judged on the estimate."""
    obstacles = _obstacles_from(estimate, mission, make_obstacles) if make_obstacles else None
    # The whole hold period [t, t + dt) counts: a command decided just before a window opens
    # would otherwise thrust inside it.
    no_thrust = mission.thrust_blocked(t_s, t_s + dt_s)
    return safety_filter.filter(
        u_nominal,
        estimate.state[:3],
        estimate.state[3:6],
        float(estimate.state[6]),
        obstacles,
        dt=dt_s,
        no_thrust=no_thrust,
    )


def _target_now(mission: Mission, t_s: float) -> tuple[float, float]:
    """(mean a [m], i [rad]) of the orbit task active at ``t_s``; NaN before the first one."""
    orbit = mission.orbit_task(t_s)
    return (np.nan, np.nan) if orbit is None else _goal_elements(orbit)


class EpisodePartsLike(Protocol):
    """One episode's parts, as `hybridorbit.closedloop.parts.Parts` holds them."""

    @property
    def policy(self) -> PolicyLike: ...

    @property
    def navigator(self) -> NavigatorLike: ...

    @property
    def safety_filter(self) -> SafetyFilterLike: ...

    @property
    def own_sensor(self) -> OwnSensorLike: ...

    @property
    def debris_sensor(self) -> DebrisSensorLike: ...

    @property
    def make_obstacles(self) -> ObstacleFactory | None: ...


@dataclass(frozen=True)
class _LoopParts:
    """`EpisodePartsLike` from loose arguments (`run_episode`)."""

    policy: PolicyLike
    navigator: NavigatorLike
    safety_filter: SafetyFilterLike
    own_sensor: OwnSensorLike
    debris_sensor: DebrisSensorLike
    make_obstacles: ObstacleFactory | None


class MemberEnd(NamedTuple):
    """A member's simulator rows read when its episode ended (before its row is reused)."""

    t_s: float
    """End time [s]."""
    state: Array
    """Final truth state (7,)."""
    episode: dict[str, Any]
    """`BatchSim.episode_info` of the member (arrays of length 1)."""
    done_task: NDArray[np.bool_]
    """(T,) which of the mission's tasks were reached."""


class BatchNavigatorLike(Protocol):
    """What the loop needs from `hybridorbit.estimation.BatchNavigator`: N navigators stepped
    at once, each member's result its own navigator's."""

    def reset(self, initial_state: Any, initial_covariance: Any, t0_s: Any = 0.0) -> Any: ...

    def step_measurements(
        self, t_s: Any, applied_thrust_rtn_n: Any, own: Any, debris: Any, active: Any
    ) -> Any: ...

    def estimate(self, member: int) -> NavigationEstimate: ...

    def estimates(self, members: Sequence[int]) -> list[NavigationEstimate]: ...

    def counters_of(self, member: int) -> dict[str, int]: ...


class _MemberNavigation:
    """Each member's own navigator (``parts.navigator``), stepped one after the other."""

    def __init__(self, members: Sequence[_Member]) -> None:
        self.members = members

    def reset(self, starts: Sequence[tuple[Array, Array]]) -> None:
        for m, (x0, p0) in zip(self.members, starts, strict=True):
            m.parts.navigator.reset(x0, p0, 0.0)

    def step(self, active: Sequence[_Member], sensed: Sequence[tuple[Any, Any, Any]]) -> list:
        """Per active member (estimate, its time [s])."""
        out = []
        for m, (now, own, deb) in zip(active, sensed, strict=True):
            t0 = time.perf_counter()
            estimate = m.parts.navigator.step(now.t_s, m.applied_n, own, deb)
            out.append((estimate, time.perf_counter() - t0))
        return out

    def counters(self, m: _Member) -> dict[str, int]:
        return dict(m.parts.navigator.counters)


class _BatchNavigation:
    """One batched navigator for every member (``parts.navigator`` is not used)."""

    def __init__(self, navigator: BatchNavigatorLike, n: int) -> None:
        self.navigator, self.n = navigator, n

    def reset(self, starts: Sequence[tuple[Array, Array]]) -> None:
        x0 = np.stack([x for x, _ in starts])
        p0 = np.stack([p for _, p in starts])
        self.navigator.reset(x0, p0, 0.0)

    def step(self, active: Sequence[_Member], sensed: Sequence[tuple[Any, Any, Any]]) -> list:
        """Per active member (estimate, its share of the batched step's time [s])."""
        mask = np.zeros(self.n, dtype=bool)
        t = np.zeros(self.n)
        thrust = np.zeros((self.n, 3))
        own: list[Any] = [None] * self.n
        debris: list[Any] = [[] for _ in range(self.n)]
        for m, (now, own_i, deb_i) in zip(active, sensed, strict=True):
            mask[m.i], t[m.i], thrust[m.i] = True, now.t_s, m.applied_n
            own[m.i], debris[m.i] = own_i, deb_i
        t0 = time.perf_counter()
        self.navigator.step_measurements(t, thrust, own, debris, mask)
        share = (time.perf_counter() - t0) / max(len(active), 1)
        return [(e, share) for e in self.navigator.estimates([m.i for m in active])]

    def counters(self, m: _Member) -> dict[str, int]:
        return dict(self.navigator.counters_of(m.i))


class _Member:
    """What the lockstep loop keeps of one episode between decisions."""

    def __init__(
        self, i: int, mission: Mission, parts: EpisodePartsLike, rng: np.random.Generator
    ) -> None:
        self.i, self.mission, self.parts, self.rng = i, mission, parts, rng
        self.n_objects = len(mission.debris)
        self.object_ids = np.arange(self.n_objects)
        self.log = _EpisodeLog(self.n_objects)
        self.applied_n = np.zeros(3)
        # Learned policies feed the applied (filtered) command back as an observation feature.
        self.observe_applied = getattr(parts.policy, "observe_applied", lambda command: None)
        self.reason: str | None = None
        self.end: MemberEnd | None = None

    def close(self, reason: str, sim: BatchSim) -> None:
        """End the member's episode now: its simulator rows read before the row is reused."""
        row = slice(self.i, self.i + 1)
        self.reason = reason
        self.end = MemberEnd(
            float(sim.t[self.i]),
            sim.state[self.i].copy(),
            sim.episode_info(row),
            sim.done_task[self.i].copy(),
        )

    def fail(self, exc: Exception, sim: BatchSim) -> None:
        """End the member on an exception of its own parts (a NaN state, a solver failure):
        recorded as its failure, reason ``error: <type>: <message>`` on one line."""
        self.close(" ".join(f"error: {type(exc).__name__}: {exc}".split()), sim)

    def sense(self, sim: BatchSim) -> tuple[_TruthSample, Any, Any]:
        """The truth at the member's decision time and what its sensors measure of it."""
        p = self.parts
        now = _TruthSample.read(sim, self.i, self.n_objects)
        own, deb = _measure(p.own_sensor, p.debris_sensor, now, self.object_ids, self.rng)
        return now, own, deb

    def act(
        self,
        now: _TruthSample,
        estimate: NavigationEstimate,
        u_nominal: Array,
        times_s: tuple[float, float],
        dt_s: float,
    ) -> Array:
        """Certify the policy's command ``u_nominal`` (3,) on the estimate and log the decision;
        ``times_s`` = (estimator, policy) seconds. The member's command (3,)."""
        p, mission = self.parts, self.mission
        t2 = time.perf_counter()
        u_safe, record = _certify(
            p.safety_filter, u_nominal, estimate, mission, p.make_obstacles, now.t_s, dt_s
        )
        t3 = time.perf_counter()
        u_safe = np.asarray(u_safe, dtype=np.float64)
        self.observe_applied(u_safe)
        target = _target_now(mission, now.t_s)
        mode = str(getattr(p.policy, "mode", ""))
        self.log.add_decision(
            now, target, estimate, u_nominal, u_safe, record, (*times_s, t3 - t2), mode
        )
        return u_safe


def _nominal_commands(
    members: Sequence[_Member], estimates: Sequence[NavigationEstimate]
) -> list[tuple[Array, float] | Exception]:
    """Each member's nominal command (3,) and its share of the policy time [s], or the
    exception its policy raised. Policies that share a network (equal ``batch_key``, and a
    class with ``act_batch``: the learned ones of one checkpoint) act in one forward; the
    others one by one."""
    out: dict[int, tuple[Array, float] | Exception] = {}
    groups: dict[Any, list[int]] = {}
    for k, m in enumerate(members):
        key = getattr(m.parts.policy, "batch_key", None)
        groups.setdefault(("one", k) if key is None else key, []).append(k)
    for ks in groups.values():
        policies = [members[k].parts.policy for k in ks]
        act_batch = getattr(type(policies[0]), "act_batch", None)
        t0 = time.perf_counter()
        if len(ks) > 1 and act_batch is not None:
            try:
                commands = act_batch(policies, [estimates[k] for k in ks])
            except Exception:  # find the member that raises: act one by one
                commands = None
            if commands is not None:
                share = (time.perf_counter() - t0) / len(ks)
                for k, u in zip(ks, commands, strict=True):
                    out[k] = (np.asarray(u, dtype=np.float64).reshape(3), share)
                continue
        for k in ks:
            t0 = time.perf_counter()
            try:
                u = np.asarray(members[k].parts.policy.act(estimates[k]), dtype=np.float64)
                out[k] = (u.reshape(3), time.perf_counter() - t0)
            except Exception as exc:  # one member's failure must not end the others'
                out[k] = exc
    return [out[k] for k in range(len(members))]


def run_episodes(
    missions: Sequence[Mission],
    parts: Sequence[EpisodePartsLike],
    rngs: Sequence[np.random.Generator],
    config: LoopConfig | None = None,
    batch_navigator: BatchNavigatorLike | None = None,
) -> list[EpisodeResult]:
    """Run N episodes in lockstep: mission i with ``parts[i]``, its sensor noise and initial
    estimation error from ``rngs[i]`` alone.

    One batched truth simulator steps every member at once; each member's sensors, navigator,
    policy and filter act on that member only, so a member's result does not depend on N, on
    its place in the batch or on the others (tests/closedloop/test_lockstep.py). A member whose
    episode ends leaves the batch: its row is restarted on its own mission and flown with zero
    thrust, its record closed. A member whose parts raise (a NaN state, a solver failure) ends
    there as its own failure (reason ``error: ...``, never a success); the others go on. N = 1
    is `run_episode`.

    Equal to N separate runs up to the float arithmetic of the batch: the dynamics kernel runs
    on Python floats for one member and on NumPy rows for several (``astro.dynamics._ops``),
    whose last bits can differ (math.exp against np.exp), so trajectories agree to ~1e-12
    relative, not bit for bit.

    :param batch_navigator: one navigator for all N members (`hybridorbit.estimation.
        BatchNavigator`), used instead of each ``parts[i].navigator``; each member's estimate is
        then its own navigator's to ~1e-12 (tests/estimation/test_batch_ukf.py).
    """
    n = len(missions)
    if not (len(parts) == len(rngs) == n) or n == 0:
        raise ValueError(
            f"run_episodes: got {n} missions, {len(parts)} parts, {len(rngs)} generators; "
            "need one of each per episode, at least one"
        )
    cfg = config or LoopConfig()
    env_cfg = cfg.env
    sim, pool = _mission_sim(missions, env_cfg)
    members = [
        _Member(i, m, p, r) for i, (m, p, r) in enumerate(zip(missions, parts, rngs, strict=True))
    ]
    navigation: _MemberNavigation | _BatchNavigation = (
        _MemberNavigation(members)
        if batch_navigator is None
        else _BatchNavigation(batch_navigator, n)
    )
    wet_kg = env_cfg.spacecraft.wet_mass_kg
    navigation.reset([_initial_estimate(m.mission, cfg, wet_kg, m.rng) for m in members])
    for m in members:
        m.parts.policy.reset(m.mission)
    commands = np.zeros((n, 3))
    active = list(members)
    while active:
        sensed, alive = [], []
        for m in active:
            try:
                sensed.append(m.sense(sim))
                alive.append(m)
            except Exception as exc:  # one member's failure must not end the others'
                m.fail(exc, sim)
        try:
            estimates = navigation.step(alive, sensed)
        except Exception as exc:  # a batched step that raises ends the members it held
            for m in alive:
                m.fail(exc, sim)
            alive, sensed, estimates = [], [], []
        stepping = []
        nominals = _nominal_commands(alive, [e for e, _ in estimates])
        for m, (now, _, _), (estimate, t_est), nominal in zip(
            alive, sensed, estimates, nominals, strict=True
        ):
            try:
                if isinstance(nominal, Exception):
                    raise nominal
                u_nom, t_pol = nominal
                commands[m.i] = m.act(now, estimate, u_nom, (t_est, t_pol), env_cfg.dt_s)
                stepping.append(m)
            except Exception as exc:
                m.fail(exc, sim)
        for m in active:
            if m.end is not None:
                commands[m.i] = 0.0
        reward, terminated, truncated, info = sim.step(commands)
        for m in stepping:
            m.log.add_reward(reward, info, m.i)
            # The env's in-box command (batch_sim.clip_to_box), the one clip of the loop's.
            m.applied_n = info["command"][m.i] * env_cfg.spacecraft.f_max_n
            if terminated[m.i] or truncated[m.i]:
                m.close(str(info["reason"][m.i]), sim)
        ended = [m.i for m in active if m.end is not None]
        if ended:
            idx = np.asarray(ended)
            # Restarted rows coast on their own missions: nothing of theirs is read again.
            sim.load(idx, pool, idx)
            commands[idx] = 0.0
            active = [m for m in active if m.end is None]
    return [_result(m, env_cfg, navigation.counters(m)) for m in members]


def _result(m: _Member, env_cfg: EnvConfig, navigator_counters: dict[str, int]) -> EpisodeResult:
    """The ended member's series (TIMESERIES_CONTRACT) and metrics."""
    assert m.end is not None and m.reason is not None
    policy = m.parts.policy
    method = getattr(policy, "name", type(policy).__name__)
    series = m.log.series(m.mission, method, m.end.t_s, env_cfg.dt_s)
    metrics = episode_metrics(m.mission, series, m.end, m.reason, env_cfg)
    metrics["navigator_counters"] = navigator_counters
    metrics["trigger_pc"] = getattr(policy, "last_trigger_pc", None)
    # Planner decisions whose action was NaN/inf and flown as the zero action (the hybrid's
    # `nonfinite_actions`); 0 for every policy without a planner.
    metrics["planner_nonfinite"] = int(getattr(policy, "nonfinite_actions", 0))
    return EpisodeResult(series=series, metrics=metrics)


def run_episode(
    mission: Mission,
    policy: PolicyLike,
    navigator: NavigatorLike,
    safety_filter: SafetyFilterLike,
    own_sensor: OwnSensorLike,
    debris_sensor: DebrisSensorLike,
    rng: np.random.Generator,
    config: LoopConfig | None = None,
    make_obstacles: ObstacleFactory | None = None,
) -> EpisodeResult:
    """Run ``mission`` to its end with ``policy`` behind ``navigator`` and ``safety_filter``
    (`run_episodes` with one member).

    :param own_sensor: has ``measure(true_state, rng) -> measurement | None``.
    :param debris_sensor: has ``measure(own, debris (K,7), visible (K,), rng, object_ids)``.
    :param make_obstacles: ``(rel_pos, rel_vel, radius, cov, kinds) -> obstacles`` for the
        filter (``hybridorbit.safety.Obstacles``); the loop does not import ``safety`` itself.
    :param rng: the only source of sensor noise and initial estimation error.
    """
    parts = _LoopParts(policy, navigator, safety_filter, own_sensor, debris_sensor, make_obstacles)
    return run_episodes([mission], [parts], [rng], config)[0]


def _min_distance_between_samples(rel_pos: Array, rel_vel: Array, dt: float) -> Array:
    """Per object, the closest approach inside each decision interval (T, K) [m].

    Crossing objects move kilometres between decisions, so the sampled distances miss the closest
    approach; the same cubic Hermite search the simulator uses for its keep-out check finds it.
    """
    n, k = rel_pos.shape[:2]
    out = np.full((n, k), np.nan)
    if n == 0 or k == 0:
        return out
    out[:] = np.linalg.norm(rel_pos, axis=2)
    both = np.isfinite(rel_pos[:-1, :, 0]) & np.isfinite(rel_pos[1:, :, 0])
    ii, kk = np.nonzero(both)
    if ii.size:
        d = hermite_min_distance(
            rel_pos[ii, kk], rel_vel[ii, kk], rel_pos[ii + 1, kk], rel_vel[ii + 1, kk], dt
        )
        out[ii, kk] = np.fmin(out[ii, kk], d)
    return out


def _target_point(mission: Mission, state: Array) -> tuple[Array, Array] | None:
    """The point on the final target orbit with the spacecraft's own mean RAAN and phase.

    E_pos and E_vel (paper) are measured against it: target mean a, e = 0 and target i, with
    the current mean RAAN and argument of latitude, so they measure the orbit reached, not a
    phasing the mission never asked for.
    """
    orbit_tasks = [t for t in mission.tasks if not isinstance(t, Avoid)]
    if not orbit_tasks:
        return None
    a_t, i_t = _goal_elements(orbit_tasks[-1])
    mean = mean_elements(state[:3], state[3:6])
    target = np.array([a_t, 0.0, 0.0, i_t, mean[4], mean[5]])
    r_t, v_t = mean_to_rv(target)
    return r_t, v_t


TRANSFER_ELEMENTS = ("a", "e", "i")
"""The elements a transfer must reach, in the order of `transfer_closest`'s ratios."""


def transfer_closest(transfer: Transfer, t_s: Array, mean: Array) -> dict[str, Any]:
    """How near the mean elements (T, 6) sampled at t_s (T,) [s] came to ``transfer``'s target.

    Each element's error in units of its tolerance (|da| / tol_a, |de| / tol_e, |di| / tol_i) at
    the sample where the largest of the three is smallest, within [start, deadline]; "binding"
    names that largest element. The samples are taken before each decision's step, so a transfer
    the environment marked reached reads about 1 here (the step that reached it is not sampled):
    whether it was reached is the environment's own flag, which `episode_metrics` stores beside
    this record as "reached".
    """
    inside = (t_s >= transfer.start_s) & (t_s <= transfer.deadline_s)
    if not np.any(inside):
        return {"worst_ratio": float("nan"), "ratios": [float("nan")] * 3, "binding": None}
    m = mean[inside]
    ratios = np.stack(
        [
            np.abs(m[:, 0] - transfer.a_target_m) / transfer.tol_a_m,
            np.abs(np.hypot(m[:, 1], m[:, 2]) - transfer.ecc_target) / transfer.tol_ecc,
            np.abs(m[:, 3] - transfer.inc_target_rad) / transfer.tol_inc_rad,
        ],
        axis=1,
    )
    worst = ratios.max(axis=1)
    k = int(np.argmin(worst))
    return {
        "worst_ratio": float(worst[k]),
        "ratios": ratios[k].tolist(),
        "binding": TRANSFER_ELEMENTS[int(np.argmax(ratios[k]))],
    }


def commanded_dv_rtn(cmd: Array, mass_kg: Array, f_max_n: float, dt_s: float) -> Array:
    """Delta-v commanded along each RTN axis [m/s] (3,): sum over decisions of |u_i| F_max / m dt
    for normalised commands ``cmd`` (n, 3) held dt_s each, with the mass ``mass_kg`` (n,) [kg]
    sampled with them. Where the fuel goes: the episode's Delta-v (the norm of each burn) is at
    most the sum of the three and at least the largest."""
    accel = f_max_n / np.asarray(mass_kg, dtype=np.float64)
    return np.sum(np.abs(np.asarray(cmd, dtype=np.float64)) * accel[:, None], axis=0) * dt_s


def episode_metrics(
    mission: Mission,
    series: dict[str, np.ndarray],
    end: MemberEnd,
    reason: str,
    env_cfg: EnvConfig,
) -> dict[str, Any]:
    """Per-episode figures (issue "Metrics").

    Success: every objective of the mission met (the maintain corridor never left, even before
    a transfer; no object inside d_safe; every transfer within tolerance by its deadline; no
    thrust-limit or no-thrust-window penalty; no collision, altitude floor or empty tank). The
    environment's ``success`` flag, which the trainer uses, is the same test minus the thrust
    limit (a learned policy's tanh output never exceeds it). ``end`` holds the
    simulator's rows of the member when its episode ended.
    """
    ep, final_state = end.episode, end.state
    dv_total = float(ep["episode_dv_m_s"][0])
    has_transfer = bool(mission.transfers)
    transfer_done = bool(ep["transfer_done"][0]) if has_transfer else True
    keepout_violations = int(ep["n_violations"][0])
    left_corridor = bool(ep["left_corridor"][0])
    pen = {k: float(np.sum(series[f"reward_{k}"])) for k in ("pen_limit", "pen_no_thrust")}
    constraint_ok = all(v == 0.0 for v in pen.values())
    bad_end = is_bad_end(reason)
    success = (
        transfer_done
        and keepout_violations == 0
        and not left_corridor
        and constraint_ok
        and not bad_end
    )
    target = _target_point(mission, final_state)
    e_pos = e_vel = float("nan")
    if target is not None:
        e_pos = float(np.linalg.norm(final_state[:3] - target[0]))
        e_vel = float(np.linalg.norm(final_state[3:6] - target[1]))
    sc = env_cfg.spacecraft
    bound = dv_lower_bound(mission, float(np.asarray(sc.cd)) * sc.area_m2 / sc.wet_mass_kg)
    decision = series["time_policy_s"] + series["time_filter_s"]
    dist = series["min_distance_step_m"]
    min_dist = [
        float(np.nanmin(dist[:, k])) if np.any(np.isfinite(dist[:, k])) else float("nan")
        for k in range(dist.shape[1])
    ]
    dec_pct = percentiles(decision * 1e3)
    mass = series["truth_state"][:, 6]
    in_transfer = np.zeros(len(series["t_s"]), dtype=bool)
    for name, start, stop in zip(
        series["task_names"], series["task_start_s"], series["task_end_s"], strict=True
    ):
        if name == "Transfer":
            in_transfer |= (series["t_s"] >= start) & (series["t_s"] < stop)
    dv_rtn = commanded_dv_rtn(series["cmd_filtered"], mass, sc.f_max_n, env_cfg.dt_s)
    dv_rtn_transfer = commanded_dv_rtn(
        series["cmd_filtered"][in_transfer], mass[in_transfer], sc.f_max_n, env_cfg.dt_s
    )
    est_pct = percentiles(series["time_estimator_s"] * 1e3)
    pos_err = np.linalg.norm(series["truth_state"][:, :3] - series["est_state"][:, :3], axis=1)
    out: dict[str, Any] = {
        "mission": mission.name,
        "reason": reason,
        "success": bool(success),
        "transfer_done": transfer_done,
        "keepout_violations": keepout_violations,
        "left_corridor": left_corridor,
        "constraint_penalties": pen,
        "dv_total_m_s": dv_total,
        "propellant_kg": float(mission.initial_state[6] - final_state[6]),
        "dv_lower_bound_m_s": bound["total"],
        "dv_lower_bound_parts": bound,
        "dv_ratio_to_bound": dv_total / bound["total"] if bound["total"] > 0 else float("nan"),
        "dv_commanded_rtn_m_s": dv_rtn.tolist(),
        "dv_commanded_rtn_transfer_m_s": dv_rtn_transfer.tolist(),
        "e_pos_m": e_pos,
        "e_vel_m_s": e_vel,
        "transfer_closest": [
            {
                **transfer_closest(task, series["t_s"], series["truth_mean"]),
                "reached": bool(end.done_task[k]),
            }
            for k, task in enumerate(mission.tasks)
            if isinstance(task, Transfer)
        ],
        "decision_p50_ms": dec_pct["p50"],
        "decision_p99_ms": dec_pct["p99"],
        "estimator_p50_ms": est_pct["p50"],
        "estimator_p99_ms": est_pct["p99"],
        "smoothness_tv": total_variation(series["cmd_filtered"]),
        "filter_interventions": int(np.sum(series["filter_active"])),
        "filter_relaxations": int(np.sum(series["filter_relaxed"])),
        "filter_fallbacks": int(np.sum(series["filter_fallback"])),
        "min_distance_m": min_dist,
        "d_safe_m": series["d_safe_m"].tolist(),
        "nav_position_error_rms_m": (
            float(np.sqrt(np.mean(pos_err**2))) if pos_err.size else float("nan")
        ),
        "episode_return": float(ep["episode_return"][0]),
        "episode_reward_terms": {k: float(v[0]) for k, v in ep["episode_reward_terms"].items()},
        "steps": int(ep["episode_steps"][0]),
        "duration_s": end.t_s,
    }
    out["first_break"] = first_break(mission, series, out, end.t_s, sc.f_max_n)
    return out
