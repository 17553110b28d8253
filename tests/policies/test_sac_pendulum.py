"""Slow sanity check against a known task: SAC (MLP settings) on Gymnasium's Pendulum-v1.

Issue 7 requires a mean return of at least -250 within 20,000 environment steps over 3 seeds.
Published SAC results on Pendulum reach about -150 to -200 by 20k steps (rl-baselines3-zoo);
a random policy scores about -1200, so the threshold cannot be passed by chance.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hybridorbit.policies.learned.sac.agent import SAC
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig, TrainLoopConfig
from hybridorbit.policies.learned.sac.networks import TokenLayout
from hybridorbit.policies.learned.sac.replay import ReplayBuffer
from hybridorbit.training.sac.loop import evaluate, train_off_policy

PENDULUM_SAC = SACConfig(
    net=NetworkConfig(network="mlp", hidden=256, n_res_blocks=1),
    gamma=0.99,  # Haarnoja et al.'s Pendulum settings, not the orbit trainer's defaults
    init_alpha=1.0,
    actor_lr=1e-3,
    critic_lr=1e-3,
    alpha_lr=1e-3,
)
PENDULUM_LOOP = TrainLoopConfig(
    total_steps=20_000, learning_starts=1_000, utd_ratio=1.0, batch_size=256, num_threads=1
)


def run_pendulum_sac(seed: int, n_envs: int = 4) -> tuple[float, float]:
    """Train on Pendulum-v1 for 20k steps; return (mean eval return over 10 episodes, steps/s)."""
    env = gym.make_vec("Pendulum-v1", num_envs=n_envs, vectorization_mode="sync")
    layout = TokenLayout(own_dim=3)
    agent = SAC(layout, act_dim=1, config=PENDULUM_SAC, seed=seed)
    replay = ReplayBuffer(PENDULUM_LOOP.total_steps, layout.dim, 1)
    result = train_off_policy(
        env, agent, replay, PENDULUM_LOOP, np.random.default_rng(seed), seed=seed
    )
    env.close()
    returns = evaluate(gym.make("Pendulum-v1"), agent, n_episodes=10, seed=10_000 + seed)
    return float(returns.mean()), result.steps_per_s


@pytest.mark.slow
@pytest.mark.timeout(3600)  # 7 min per seed idle; >30 min at load 10 on the 2 cores
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sac_pendulum_reaches_minus_250(seed: int) -> None:
    mean_return, sps = run_pendulum_sac(seed)
    print(f"seed={seed} mean_return={mean_return:.1f} steps/s={sps:.0f}")
    assert mean_return >= -250.0
