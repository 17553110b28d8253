"""Stable-Baselines3 SAC runs on the env (test extra)."""

from __future__ import annotations

import pytest

from hybridorbit.mission.env import OrbitControlEnv

sb3 = pytest.importorskip("stable_baselines3")


def test_sb3_sac_runs_1000_steps():
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)  # the 2-core CI box: thread contention costs more than it gains
    env = OrbitControlEnv(stage=2)
    model = sb3.SAC(
        "MlpPolicy",
        env,
        learning_starts=200,
        batch_size=64,
        train_freq=8,
        policy_kwargs={"net_arch": [64, 64]},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=1000)
    assert model.num_timesteps == 1000
