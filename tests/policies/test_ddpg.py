"""DDPG on the shared networks and replay: target maths, persistence, exploration, learning."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from hybridorbit.policies.learned.ddpg import DDPG
from hybridorbit.policies.learned.sac.agent import SAC, batch_to_tensors
from hybridorbit.policies.learned.sac.config import DDPGConfig, NetworkConfig, TrainLoopConfig
from hybridorbit.policies.learned.sac.networks import TokenLayout
from hybridorbit.policies.learned.sac.replay import ReplayBatch, ReplayBuffer
from hybridorbit.training.sac.loop import evaluate, train_off_policy

LAYOUT = TokenLayout(own_dim=12, task_dim=10, n_tasks=2, debris_dim=8, n_debris_max=5)
SMALL = NetworkConfig(network="attention", d_model=16, n_heads=2, n_res_blocks=1, hidden=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def random_batch(n: int, seed: int = 0) -> ReplayBatch:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, LAYOUT.dim)).astype(np.float32)
    obs[:, -5:] = rng.integers(0, 2, (n, 5))
    return ReplayBatch(
        obs,
        rng.uniform(-1, 1, (n, 3)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        obs[::-1].copy(),
        (rng.random(n) < 0.3).astype(np.float32),
    )


def test_ddpg_target_and_polyak() -> None:
    agent = DDPG(LAYOUT, 3, DDPGConfig(net=SMALL, tau=0.25, gamma=0.9), seed=0)
    b = random_batch(32)
    obs, act, rew, nxt, term = batch_to_tensors(b)
    with torch.no_grad():
        y = rew + 0.9 * (1 - term) * agent.critic_targ(nxt, agent.actor_targ.deterministic(nxt))[0]
        loss_expect = (agent.critic(obs, act)[0] - y).square().mean()
    a_targ = [p.clone() for p in agent.actor_targ.parameters()]
    out = agent.update(b)
    torch.testing.assert_close(out["critic_loss"], loss_expect)
    for t, before, s in zip(
        agent.actor_targ.parameters(), a_targ, agent.actor.parameters(), strict=True
    ):
        torch.testing.assert_close(t, 0.75 * before + 0.25 * s.detach(), atol=1e-6, rtol=1e-6)


def test_ddpg_exploration_noise_and_bounds() -> None:
    agent = DDPG(LAYOUT, 3, DDPGConfig(net=SMALL, exploration_noise=0.3), seed=0)
    obs = np.repeat(random_batch(1).obs, 4000, axis=0)
    mode = agent.act(obs[0], deterministic=True)
    noisy = agent.act(obs)
    assert np.all(np.abs(noisy) <= 1.0)
    inside = np.abs(mode) < 0.3  # away from the clip, the noise std is the configured 0.3
    assert np.all(np.abs(noisy[:, inside].std(axis=0) - 0.3) < 0.03)


def test_ddpg_save_load_round_trip(tmp_path: Path) -> None:
    agent = DDPG(LAYOUT, 3, DDPGConfig(net=SMALL), seed=1)
    agent.update(random_batch(32))
    path = agent.save(tmp_path / "d.pt")
    loaded, _ = DDPG.load(path, layout=LAYOUT)
    obs = random_batch(6, seed=3).obs
    np.testing.assert_array_equal(loaded.act(obs, True), agent.act(obs, True))
    np.testing.assert_array_equal(loaded.act(obs), agent.act(obs))
    with pytest.raises(ValueError, match="algo"):
        SAC.load(path)


def test_ddpg_learns_contextual_bandit() -> None:
    """Reward -5 |a - 0.6 s|^2 in one-step episodes: the greedy action must approach 0.6 s."""
    cfg = DDPGConfig(
        net=NetworkConfig(network="mlp", hidden=64, n_res_blocks=1),
        actor_lr=3e-4,
        critic_lr=3e-3,
        exploration_noise=0.3,
    )
    agent = DDPG(TokenLayout(own_dim=3), 3, cfg, seed=0)
    rng = np.random.default_rng(0)
    rb = ReplayBuffer(20_000, 3, 3)

    def collect(n: int) -> None:
        s = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        a = agent.act(s)
        rb.add(s, a, -5.0 * np.sum((a - 0.6 * s) ** 2, axis=1), s, np.ones(n))

    test_s = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    collect(512)
    for _ in range(400):
        agent.update(rb.sample(128, rng))
        collect(8)
    err = np.abs(agent.act(test_s, True) - 0.6 * test_s).mean()
    assert err < 0.12, err


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_ddpg_pendulum_learns() -> None:
    """DDPG (MLP) on Pendulum-v1, 20k steps: clearly learning (random policy: about -1200)."""
    env = gym.make_vec("Pendulum-v1", num_envs=4, vectorization_mode="sync")
    cfg = DDPGConfig(  # rl-baselines3-zoo's Pendulum settings: lr 1e-3, Gaussian noise 0.1
        net=NetworkConfig(network="mlp", hidden=256, n_res_blocks=1),
        actor_lr=1e-3,
        critic_lr=1e-3,
        exploration_noise=0.1,
    )
    agent = DDPG(TokenLayout(own_dim=3), 1, cfg, seed=0)
    loop = TrainLoopConfig(total_steps=20_000, learning_starts=1_000)
    res = train_off_policy(
        env, agent, ReplayBuffer(20_000, 3, 1), loop, np.random.default_rng(0), seed=0
    )
    returns = evaluate(gym.make("Pendulum-v1"), agent, n_episodes=10, seed=10_000)
    print(f"DDPG pendulum mean_return={returns.mean():.1f} steps/s={res.steps_per_s:.0f}")
    assert returns.mean() > -600.0
