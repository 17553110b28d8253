"""obs-v3: the period-averaged mean a, against physics and between the env and the closed loop.

Facts from outside the encoder: under a J2 model error (truth J2 x 1.2, the high-perturbation
set) the nominal-J2 mean a of a coasting spacecraft ripples by more than the 1 km corridor
half-width while its truth-J2 mean a stays put; the average over one Keplerian period of the
nominal mean a stays within 0.1 km of the truth's. And the env (batched, N members) and the
closed-loop policy (one spacecraft, fed estimates) must show the same features.
"""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH
from hybridorbit.mission import ObsLayout
from hybridorbit.mission.env_kernels import mean_elements_fast
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.orbit_average import OrbitAverage, orbital_period_s
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.policies.learned.sac.agent import SAC
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig
from hybridorbit.policies.learned.sac.policy import SACPolicy
from tests.mission.helpers import coasting

V3 = ObsLayout(version="obs-v3")


def test_period_average_removes_the_j2_model_error_ripple() -> None:
    env, _, _, states, _ = coasting(1.2, 400, obs_version="obs-v3")
    nominal = mean_elements_fast(states)[:, 0]
    truth = mean_elements_fast(states, MU_EARTH, 1.2 * J2_EARTH)[:, 0]
    assert np.ptp(nominal) > 2e3  # the ripple the corridor check would see
    assert np.ptp(truth) < 0.2e3
    n_orbit = round(orbital_period_s(truth[:1])[0] / env.config.dt_s)
    window = np.convolve(nominal, np.ones(n_orbit) / n_orbit, mode="valid")
    assert np.max(np.abs(window - truth[n_orbit - 1 :])) < 0.1e3


def test_env_feature_is_the_period_average_of_the_nominal_mean_a() -> None:
    _, mission, obs, states, times = coasting(1.2, 300, obs_version="obs-v3")
    a_t = mission.tasks[0].a_ref_m
    nominal = mean_elements_fast(states)[:, 0]
    period = orbital_period_s(nominal)
    for k in (0, 50, 199, 250, 300):
        window = times > times[k] - period[k]
        window &= times <= times[k]
        want = np.tanh((nominal[window].mean() - a_t) / 1e3)
        assert obs[k, 16] == pytest.approx(want, abs=2e-6)
        assert obs[k, 17] == pytest.approx(min(times[k] / period[k], 1.0), abs=1e-6)
    assert obs[-1, 17] == 1.0


def test_closed_loop_policy_encodes_what_the_env_showed() -> None:
    _, mission, obs, states, times = coasting(1.2, 250, obs_version="obs-v3")
    agent = SAC(V3, 3, SACConfig(net=NetworkConfig(d_model=16, n_heads=2, hidden=32)), seed=0)
    policy = SACPolicy(agent)
    policy.reset(mission)
    for k in range(len(times)):
        est = NavigationEstimate(t_s=float(times[k]), state=states[k], covariance=np.eye(6))
        got = policy.encode(est)
        np.testing.assert_allclose(got, obs[k], atol=2e-6)
        if k == 3:  # a repeated call at the same decision time adds no sample
            np.testing.assert_allclose(policy.encode(est), got, atol=0)


def test_observation_uses_the_nominal_model_not_the_truth_j2() -> None:
    _, mission, obs, states, _ = coasting(1.2, 60, obs_version="obs-v3")
    nominal_da = np.tanh((mean_elements_fast(states)[:, 0] - mission.tasks[0].a_ref_m) / 1e3)
    np.testing.assert_allclose(obs[:, 1], nominal_da, atol=2e-6)


def test_buffer_reports_a_partial_period_and_refuses_a_tiny_capacity() -> None:
    hist = OrbitAverage(1, capacity=10)
    t0 = np.array([0.0])
    hist.reset(slice(None), t0, np.array([7e6]))
    for k in range(1, 30):
        hist.push(slice(None), np.array([30.0 * k]), np.array([7e6 + k]))
    avg, fill = hist.average(slice(None), np.array([870.0]), np.array([7e6]))
    assert avg[0] == pytest.approx(7e6 + np.mean(np.arange(20, 30)))
    assert fill[0] == pytest.approx(270.0 / orbital_period_s(np.array([7e6]))[0])
    with pytest.raises(ValueError, match="capacity"):
        OrbitAverage(1, capacity=1)


def test_v3_needs_the_average() -> None:
    from hybridorbit.mission.observation import encode_observation

    mission = get_scenario_set("typical")[0]
    est = NavigationEstimate(t_s=0.0, state=np.asarray(mission.initial_state), covariance=np.eye(6))
    with pytest.raises(ValueError, match="orbit_average"):
        encode_observation(est, mission, np.zeros(3), layout=V3)
    assert V3.own_dim == 18 and V3.dim == ObsLayout().dim + 2
    with pytest.raises(ValueError, match="own_dim"):
        ObsLayout(own_dim=16, version="obs-v3")


def test_export_evaluates_an_obs_v3_agent_through_env_and_wrapper() -> None:
    from hybridorbit.training.envs import MissionProvider
    from hybridorbit.training.export import evaluate_scenario_set

    agent = SAC(V3, 3, SACConfig(net=NetworkConfig(d_model=16, n_heads=2, hidden=32)), seed=0)
    provider = MissionProvider(filter_on=False, seed=0, obs_version="obs-v3")
    out = evaluate_scenario_set(agent, provider, "typical")
    assert len(out["missions"]) == 1
    assert 0.0 < out["decision_ms_p50"] < 1e3
