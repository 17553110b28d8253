"""Build the closed loop's parts from names, and run one named episode (run CLI and sweeps).

This is where the four packages meet: `policies` (by name), `estimation` (the shared UKF
navigator and sensors), `safety` (the shared CBF filter or its pass-through) and
`hybridorbit.mission` (scenario sets), wired by `hybridorbit.closedloop.loop.run_episode`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from hybridorbit.closedloop.loop import (
    DebrisSensorLike,
    EpisodeResult,
    LoopConfig,
    NavigatorLike,
    ObstacleFactory,
    OwnSensorLike,
    SafetyFilterLike,
    run_episode,
    run_episodes,
)
from hybridorbit.closedloop.registry import build_policy
from hybridorbit.mission import EnvConfig
from hybridorbit.mission.distances import D_SAFE_CROSSING_M, D_SAFE_PROXIMITY_M
from hybridorbit.mission.perturbations import Perturbation
from hybridorbit.mission.scenarios import base_set, get_scenario_set
from hybridorbit.mission.tasks import Mission
from hybridorbit.policies.base import Policy


@cache
def _scenario(name: str, seed: int) -> tuple[Mission, ...]:
    return tuple(get_scenario_set(name, seed=seed))


def scenario_size(name: str, seed: int = 0) -> int:
    """Number of missions in a scenario set."""
    return len(_scenario(name, seed))


def apply_knobs(mission: Mission, knobs: Sequence[tuple[str, float]]) -> Mission:
    """The mission with its truth perturbation fields multiplied/replaced by ``knobs``.

    Scale knobs (``density_scale``, ``j2_scale``, ``cd_scale``) multiply what the scenario set
    already has (high-perturbation x knob); error knobs replace. Perturbation validates them.
    """
    if not knobs:
        return mission
    pert = mission.perturbation
    changes: dict[str, Any] = {}
    for name, value in knobs:
        if not hasattr(pert, name):
            raise ValueError(
                f"knob {name!r}: not a Perturbation field; choose from "
                f"{sorted(f for f in Perturbation.__dataclass_fields__)}"
            )
        changes[name] = getattr(pert, name) * value if name.endswith("_scale") else value
    return replace(mission, perturbation=pert.replace(**changes))


OBSTACLE_RADIUS_M = 0.0
"""Hard-body radius handed to the safety filter per object [m], in training and in the closed
loop alike (``hybridorbit.closedloop.loop`` passes zeros): each object kind's d_safe already holds
the
keep-out margin."""


AVOIDANCE_WEIGHTS_RTN = (1.0, 10.0, 1.0)
"""Weights of the filter's deviation cost on the radial, along-track and normal command [-].

With equal weights the QP pushes away from a conjunction mostly along-track, the axis that
moves the miss fastest; but 1 m/s along-track moves the mean semi-major axis by about 1.8 km
in LEO (2 dv / n), against a 1 km maintain corridor. Of the 56 corridor exits of the three v9
SAC seeds on test, high-perturbation and new-threat (180 episodes), 37 began within 40
decisions of a filter push. A radial push moves the miss too (through the along-track
oscillation it starts) and leaves a alone. Measured with (1, 1, 1) -> (1, 10, 1), 20 missions
per set, UKF + filter: classic test / high-perturbation / new-threat 0.90 / 0.60 / 0.75 ->
1.00 / 0.65 / 0.95; the shipped v9 SAC (trained behind equal weights) 0.80 / 0.40 / 0.55 ->
0.90 / 0.40 / 0.60, its 18 corridor exits -> 13, none of them after a filter push. The normal
axis weighted too, (1, 10, 10), gave classic 0.85 on new-threat; (1, 30, 1) 0.95 as (1, 10,
1). docs/HISTORY.md (sweep_v5) has every method."""


def safety_config(
    dt_s: float, weights_rtn: tuple[float, float, float] = AVOIDANCE_WEIGHTS_RTN
) -> Any:
    """The one `hybridorbit.safety.SafetyConfig` that training
    (``hybridorbit.training.envs.make_batch_filter``)
    and the closed loop (`build_parts`) both use: a policy is trained and judged behind the
    same filter (issue 14).

    Propagated crossing prediction: the straight-line default misjudges conjunctions more than
    a few minutes ahead and let 4 of 8 new-threat missions breach d_safe (0 with propagation).

    Along-track deviations cost 10x the radial and normal ones (`AVOIDANCE_WEIGHTS_RTN`);
    ``weights_rtn`` other than that is for experiments on the closed loop only (``run
    --filter-weights``): a policy trained behind the default is then judged behind another.
    """
    from hybridorbit.safety import SafetyConfig

    return SafetyConfig(
        dt_s=dt_s,
        crossing_prediction="propagated",
        deviation_weights_rtn=weights_rtn,
        # one keep-out radius: the filter keeps the distances the missions score
        d_safe_crossing_m=D_SAFE_CROSSING_M,
        d_safe_proximity_m=D_SAFE_PROXIMITY_M,
    )


def make_safety_filter(
    dt_s: float, weights_rtn: tuple[float, float, float] = AVOIDANCE_WEIGHTS_RTN
) -> Any:
    """A `hybridorbit.safety.CBFSafetyFilter` with `safety_config` at decision period ``dt_s``
    [s]."""
    from hybridorbit.safety import CBFSafetyFilter

    return CBFSafetyFilter(safety_config(dt_s, weights_rtn))


@dataclass(frozen=True)
class EpisodeSetup:
    """Everything one closed-loop episode needs besides the mission."""

    method: str = "sac"
    filter_on: bool = True
    noise_scale: float = 1.0
    seed: int = 0
    checkpoint: str | None = None
    dt_s: float = 30.0
    filter_weights_rtn: tuple[float, float, float] = AVOIDANCE_WEIGHTS_RTN
    """The filter's deviation weights (R, T, N) [-]; see `AVOIDANCE_WEIGHTS_RTN`."""


@dataclass(frozen=True)
class Parts:
    """The closed loop's parts for one episode; every method shares all of them but the policy
    (swap it with ``dataclasses.replace(parts, policy=...)``)."""

    policy: Policy
    navigator: NavigatorLike
    """The shared UKF navigator (`hybridorbit.estimation.navigator.Navigator`)."""
    own_sensor: OwnSensorLike
    debris_sensor: DebrisSensorLike
    safety_filter: SafetyFilterLike
    """The CBF filter, or its pass-through null object with the filter off."""
    make_obstacles: ObstacleFactory


def build_parts(setup: EpisodeSetup, mission: Mission) -> Parts:
    """Policy, navigator, sensors and safety filter for ``mission`` (all shared by every method)."""
    from hybridorbit.estimation.navigator import Navigator, NavigatorConfig
    from hybridorbit.estimation.sensors import DebrisTracker, GnssSensor, SensorConfig
    from hybridorbit.safety import Obstacles, PassThroughFilter

    if not setup.noise_scale >= 0:
        raise ValueError(f"noise_scale: must be >= 0, got {setup.noise_scale}")
    base = SensorConfig()
    pert = mission.perturbation
    pos_sigma = pert.pos_sigma_m if pert.pos_sigma_m > 0 else base.own_position_sigma_m
    vel_sigma = pert.vel_sigma_m_s if pert.vel_sigma_m_s > 0 else base.own_velocity_sigma_mps
    k = setup.noise_scale
    sensors = replace(
        base,
        own_position_sigma_m=k * pos_sigma,
        own_velocity_sigma_mps=k * vel_sigma,
        debris_position_sigma_m=k * base.debris_position_sigma_m,
        debris_velocity_sigma_mps=k * base.debris_velocity_sigma_mps,
    )
    # The training configuration too (make_safety_filter): judged behind what it trained with.
    safety_filter = (
        make_safety_filter(setup.dt_s, setup.filter_weights_rtn)
        if setup.filter_on
        else PassThroughFilter()
    )

    def make_obstacles(
        rel_pos: np.ndarray, rel_vel: np.ndarray, radius: np.ndarray, cov: np.ndarray, kinds: Any
    ) -> Obstacles:
        return Obstacles(rel_pos, rel_vel, radius, cov, kind=kinds)

    return Parts(
        policy=build_policy(setup.method, setup.checkpoint),
        navigator=Navigator(NavigatorConfig()),
        own_sensor=GnssSensor(sensors),
        debris_sensor=DebrisTracker(sensors),
        safety_filter=safety_filter,
        make_obstacles=make_obstacles,
    )


def episode_seed(setup: EpisodeSetup, scenario: str, index: int) -> np.random.Generator:
    """Sensor-noise generator of one episode: the same for every method (paired comparisons),
    and for a ``-200`` set's first 20 missions the same as for its 20-sequence set's."""
    tag = sum(ord(c) * 31**i for i, c in enumerate(base_set(scenario))) % 2**31
    return np.random.default_rng([setup.seed, tag, index, round(setup.noise_scale * 1e3)])


def run_named_episode(
    setup: EpisodeSetup,
    scenario: str,
    index: int,
    knobs: Sequence[tuple[str, float]] = (),
    parts: Parts | None = None,
) -> EpisodeResult:
    """Mission ``index`` of scenario set ``scenario`` with the named method, run closed loop."""
    (mission,) = _missions(setup, scenario, [index], knobs)
    return run_mission(setup, mission, episode_seed(setup, scenario, index), parts)


def _missions(
    setup: EpisodeSetup, scenario: str, indices: Sequence[int], knobs: Sequence[tuple[str, float]]
) -> list[Mission]:
    """Missions ``indices`` of ``scenario`` with ``knobs`` applied; ValueError for an index
    outside the set."""
    missions = _scenario(scenario, setup.seed)
    for index in indices:
        if not 0 <= index < len(missions):
            raise ValueError(f"index: must lie in [0, {len(missions) - 1}] for {scenario!r}")
    return [apply_knobs(missions[i], knobs) for i in indices]


def run_named_episodes(
    setup: EpisodeSetup,
    scenario: str,
    indices: Sequence[int],
    knobs: Sequence[tuple[str, float]] = (),
) -> list[EpisodeResult]:
    """Missions ``indices`` of ``scenario`` flown in lockstep (`run_episodes`) behind one
    batched navigator, each with its own parts and the generator `episode_seed` gives it: the
    same episodes as `run_named_episode` one index at a time."""
    from hybridorbit.estimation import BatchNavigator, NavigatorConfig

    chosen = _missions(setup, scenario, indices, knobs)
    return run_episodes(
        chosen,
        [build_parts(setup, m) for m in chosen],
        [episode_seed(setup, scenario, i) for i in indices],
        LoopConfig(env=EnvConfig(dt_s=setup.dt_s)),
        # every member's Navigator(NavigatorConfig()), batched (build_parts builds the same)
        batch_navigator=BatchNavigator(len(chosen), NavigatorConfig()),
    )


def run_mission(
    setup: EpisodeSetup,
    mission: Mission,
    rng: np.random.Generator,
    parts: Parts | None = None,
) -> EpisodeResult:
    """Any ``mission`` closed loop with the parts of ``setup`` (or ``parts``, e.g. another
    policy behind the same navigator and filter); ``rng`` drives the sensor noise."""
    p = parts or build_parts(setup, mission)
    return run_episode(
        mission,
        p.policy,
        p.navigator,
        p.safety_filter,
        p.own_sensor,
        p.debris_sensor,
        rng,
        LoopConfig(env=EnvConfig(dt_s=setup.dt_s)),
        p.make_obstacles,
    )


def run_episode_jobs(jobs: Sequence[Any]) -> list[dict[str, Any]]:
    """Sweep worker: fly `hybridorbit.experiments.sweep.EpisodeJob`s of one method, set, noise,
    knobs and filter setting in lockstep; their JSON-able metrics, in order."""
    first = jobs[0]
    group = {j.setting for j in jobs}
    if len(group) != 1:
        raise ValueError(f"run_episode_jobs: jobs of {len(group)} groups; one group per call")
    setup = EpisodeSetup(
        method=first.method,
        filter_on=first.filter_on,
        noise_scale=first.noise_scale,
        seed=first.seed,
    )
    results = run_named_episodes(setup, first.scenario, [j.index for j in jobs], first.knobs)
    return [r.metrics for r in results]


def default_out_dir(method: str, scenario: str, seed: int) -> Path:
    """runs/<method>-<scenario>-seed<seed>."""
    return Path("runs") / f"{method}-{scenario}-seed{seed}"
