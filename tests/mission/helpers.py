"""Small hand-built missions for the mission tests."""

from __future__ import annotations

import numpy as np

from hybridorbit.astro.elements import mean_to_rv
from hybridorbit.mission.encounters import EncounterSpec, generate_debris
from hybridorbit.mission.perturbations import Perturbation
from hybridorbit.mission.tasks import DEG, Avoid, Debris, Maintain, Mission, Transfer

A0 = 6878e3
I0 = 98.0 * DEG


def initial_state(a: float = A0, inc: float = I0, mass: float = 500.0) -> np.ndarray:
    r, v = mean_to_rv(np.array([a, 0.0, 0.0, inc, 0.0, 0.0]))
    return np.concatenate([r, v, [mass]])


def maintain_only(duration: float = 3000.0, pert: Perturbation | None = None) -> Mission:
    p = pert or Perturbation()
    s = initial_state(mass=500.0 * (1 + p.mass_error))
    return Mission("maintain", (Maintain(0.0, A0, I0),), duration, s, perturbation=p)


def transfer_mission(
    da: float = 20e3,
    di_deg: float = 0.05,
    start: float = 600.0,
    deadline: float = 20000.0,
    tol_a: float = 1000.0,
) -> Mission:
    tasks = (
        Maintain(0.0, A0, I0),
        Transfer(start, A0 + da, I0 + di_deg * DEG, deadline, tol_a_m=tol_a),
    )
    return Mission("transfer", tasks, deadline, initial_state())


def encounter_mission(
    specs: list[EncounterSpec], duration: float | None = None, pert: Perturbation | None = None
) -> Mission:
    p = pert or Perturbation()
    s = initial_state()
    proto = Mission("proto", (), 1.0, s, perturbation=p)
    kw = generate_debris(s[None], [specs], [proto.truth_force_model()], [proto.truth_spacecraft()])[
        0
    ]
    debris = tuple(Debris(**k) for k in kw)
    tasks = [Maintain(0.0, A0, I0)]
    tasks += [Avoid(d.appear_s, d.depart_s, (k,), d.d_safe_m) for k, d in enumerate(debris)]
    tasks.sort(key=lambda t: t.start_s)
    end = duration or max(d.depart_s for d in debris) + 300.0
    return Mission("enc", tuple(tasks), end, s, debris=debris, perturbation=p)


def coasting(j2_scale: float, n_steps: int, obs_version: str | None = None):  # type: ignore[no-untyped-def]
    """The typical mission's orbit with truth J2 x j2_scale, coasted ``n_steps`` decisions (no
    debris, no later tasks): (env, mission, obs (n+1, D), truth states (n+1, 7), times (n+1,))."""
    from dataclasses import replace

    from hybridorbit.mission import EnvConfig
    from hybridorbit.mission.env import OrbitControlEnv
    from hybridorbit.mission.scenarios import get_scenario_set

    mission = get_scenario_set("typical")[0]
    mission = replace(mission, perturbation=Perturbation(j2_scale=j2_scale), debris=(),
                      tasks=mission.tasks[:1], no_thrust_windows=())  # fmt: skip
    config = EnvConfig(obs_version=obs_version) if obs_version else EnvConfig()
    env = OrbitControlEnv(config=config)
    obs, _ = env.reset(seed=0, options={"mission": mission})
    out, states, times = [obs], [env.sim.state[0].copy()], [0.0]
    for _ in range(n_steps):
        obs, *_ = env.step(np.zeros(3, np.float32))
        out.append(obs)
        states.append(env.sim.state[0].copy())
        times.append(float(env.sim.t[0]))
    return env, mission, np.array(out), np.array(states), np.array(times)
