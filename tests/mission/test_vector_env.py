"""Batched vector env: autoreset, seeding, agreement with the single env, stages, noise."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from hybridorbit.mission import EnvConfig, Maintain
from hybridorbit.mission.env import OrbitControlEnv
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.mission.vector_env import OrbitControlVectorEnv
from tests.mission.helpers import maintain_only


def test_same_step_autoreset_with_final_obs():
    venv = OrbitControlVectorEnv(2, missions=[maintain_only(300.0), maintain_only(600.0)])
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs0, _ = venv.reset(seed=0)
    act = np.zeros((2, 3), np.float32)  # coasting 300 s stays inside the corridor
    rewards = []
    for _ in range(10):
        obs, r, te, tr, info = venv.step(act)
        rewards.append(r)
    assert tr.tolist() == [True, False] and not te.any()
    assert info["_final_obs"].tolist() == [True, False]
    # Row 0 restarted on the next mission of the list (cyclic: the first again), at t = 0.
    assert venv.sim.t[0] == 0.0 and venv.sim.mission(0).duration_s == 300.0
    assert np.array_equal(obs[0], obs0[0])
    assert not np.array_equal(info["final_obs"][0], obs[0])
    assert info["final_info"]["episode_return"][0] == pytest.approx(np.sum(np.array(rewards)[:, 0]))
    assert info["final_info"]["success"].tolist() == [True, False]  # row 1 has not ended


def test_same_seed_same_episodes_bit_for_bit():
    cfg = EnvConfig(obs_pos_sigma_m=5.0, obs_vel_sigma_m_s=0.005)

    def run(seed):
        venv = OrbitControlVectorEnv(8, stage=3, config=cfg, pool_size=8)
        obs, _ = venv.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [obs]
        for _ in range(20):
            obs, r, *_ = venv.step(rng.uniform(-1, 1, (8, 3)).astype(np.float32))
            out += [obs, r[:, None].astype(np.float32)]
        return np.concatenate(out, axis=1)

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_vector_rows_match_single_env():
    missions = get_scenario_set("test")[:3]
    venv = OrbitControlVectorEnv(3, missions=missions)
    vobs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(5)
    acts = rng.uniform(-1, 1, (40, 3, 3)).astype(np.float32)
    vr = np.array([venv.step(a)[1] for a in acts])
    for i, m in enumerate(missions):
        env = OrbitControlEnv(missions=[m])
        obs, _ = env.reset(seed=0)
        np.testing.assert_allclose(obs, vobs[i], rtol=1e-6, atol=1e-6)
        sr = np.array([env.step(a[i])[1] for a in acts])
        np.testing.assert_allclose(sr, vr[:, i], rtol=1e-6, atol=1e-9)


def test_set_stage_per_env():
    venv = OrbitControlVectorEnv(4, stage=3, pool_size=4)
    venv.set_stage(1, [0, 2])
    venv.reset(seed=0)
    for i in range(4):
        m = venv.sim.mission(i)
        if i in (0, 2):
            assert all(isinstance(t, Maintain) for t in m.tasks)
        else:
            assert len(m.debris) >= 1
    assert venv.stages.tolist() == [1, 3, 1, 3]
    with pytest.raises(ValueError, match="stage"):
        venv.set_stage(0)


def test_observation_noise_changes_obs_not_truth():
    m = get_scenario_set("typical")
    quiet = OrbitControlVectorEnv(1, missions=m)
    noisy = OrbitControlVectorEnv(1, missions=m, config=EnvConfig(obs_pos_sigma_m=50.0))
    q, _ = quiet.reset(seed=0)
    n, _ = noisy.reset(seed=0)
    assert not np.array_equal(q, n)
    act = np.zeros((1, 3), np.float32)
    quiet.step(act)
    noisy.step(act)
    assert np.array_equal(quiet.sim.state, noisy.sim.state)


def test_make_vec_entry_point():
    import gymnasium as gym

    from hybridorbit import ENV_ID

    venv = gym.make_vec(
        ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", stage=1, pool_size=3
    )
    obs, _ = venv.reset(seed=0)
    assert isinstance(venv, OrbitControlVectorEnv) and obs.shape == (3, 103)


def test_tolerance_scale_loosens_completion():
    from tests.mission.helpers import transfer_mission

    m = transfer_mission(da=4000.0, di_deg=0.0, start=60.0)  # 4 km off: outside 1 km
    venv = OrbitControlVectorEnv(2, missions=[m, m])
    venv.reset(seed=0)
    venv.set_tolerance_scale(5.0, [1])
    _, _, te, _, info = venv.step(np.zeros((2, 3), np.float32))
    _, _, te, _, info = venv.step(np.zeros((2, 3), np.float32))
    assert te.tolist() == [False, True] and info["final_info"]["success"][1]
    with pytest.raises(ValueError, match="scale"):
        venv.set_tolerance_scale(0.5)


def test_sensor_noise_knob_reaches_observations():
    from hybridorbit.mission import Perturbation

    base = get_scenario_set("typical")
    noisy = get_scenario_set("typical", perturbation=Perturbation(pos_sigma_m=30.0))
    a, _ = OrbitControlVectorEnv(1, missions=base).reset(seed=0)
    b, _ = OrbitControlVectorEnv(1, missions=noisy).reset(seed=0)
    c, _ = OrbitControlVectorEnv(
        1, missions=noisy, config=EnvConfig(mission_sensor_noise=False)
    ).reset(seed=0)
    assert not np.array_equal(a, b) and np.array_equal(a, c)


def test_batched_action_filter_and_bad_actions():
    calls = []

    def halve(t, state, rel_pos, rel_vel, mask, cmd):
        calls.append(cmd.shape)
        return 0.5 * cmd, {"scaled": 0.5}

    venv = OrbitControlVectorEnv(3, missions=get_scenario_set("test")[:3], action_filter=halve)
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.ones((3, 3), np.float32))
    assert calls == [(3, 3)] and np.allclose(info["command"], 0.5)
    assert info["filter"] == {"scaled": 0.5}
    bad = np.zeros((3, 3), np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        venv.step(bad)
