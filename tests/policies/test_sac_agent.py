"""SAC agent, replay buffer and training loop: maths, persistence, autoreset handling, learning."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from hybridorbit.policies.learned.sac.agent import SAC, batch_to_tensors
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig, TrainLoopConfig
from hybridorbit.policies.learned.sac.networks import TokenLayout
from hybridorbit.policies.learned.sac.replay import ReplayBatch, ReplayBuffer
from hybridorbit.policies.learned.torch_utils import polyak_update, safe_load
from hybridorbit.training.sac.loop import train_off_policy

LAYOUT = TokenLayout(own_dim=12, task_dim=10, n_tasks=2, debris_dim=8, n_debris_max=5)
SMALL = NetworkConfig(network="attention", d_model=16, n_heads=2, n_res_blocks=1, hidden=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def random_batch(n: int, obs_dim: int, act_dim: int, seed: int = 0) -> ReplayBatch:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    nxt = rng.normal(size=(n, obs_dim)).astype(np.float32)
    if obs_dim == LAYOUT.dim:
        obs[:, -5:] = rng.integers(0, 2, (n, 5))
        nxt[:, -5:] = rng.integers(0, 2, (n, 5))
    return ReplayBatch(
        obs,
        rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        nxt,
        np.zeros(n, dtype=np.float32),
    )


# -- replay ----------------------------------------------------------------------------------


def test_replay_wraparound_keeps_newest_in_order() -> None:
    rb = ReplayBuffer(5, obs_dim=1, act_dim=1)
    for chunk in (np.arange(3), np.arange(3, 7), np.arange(7, 8)):
        f = chunk.astype(np.float32)
        rb.add(f[:, None], f[:, None], f, f[:, None] + 0.5, chunk % 2)
    assert len(rb) == 5 and rb.pos == 8 % 5
    assert sorted(rb.obs[:, 0].tolist()) == [3, 4, 5, 6, 7]
    state = rb.state_dict()
    assert state["obs"][:, 0].tolist() == [3, 4, 5, 6, 7]  # chronological
    rb2 = ReplayBuffer(5, 1, 1)
    rb2.load_state_dict(state)
    np.testing.assert_array_equal(np.sort(rb2.obs[:, 0]), [3, 4, 5, 6, 7])
    batch = rb2.sample(1000, np.random.default_rng(0))
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.obs[:, 0] + 0.5)
    np.testing.assert_array_equal(batch.terminated, batch.obs[:, 0] % 2)
    assert set(batch.obs[:, 0].tolist()) == {3, 4, 5, 6, 7}


def test_replay_partial_fill_samples_only_valid_rows() -> None:
    rb = ReplayBuffer(100, 2, 1)
    rb.add(np.ones((3, 2)), np.zeros((3, 1)), np.ones(3), np.ones((3, 2)), np.zeros(3))
    batch = rb.sample(64, np.random.default_rng(1))
    assert np.all(batch.obs == 1.0) and batch.obs.dtype == np.float32


def test_replay_oversized_add_keeps_last_capacity() -> None:
    rb = ReplayBuffer(4, 1, 1)
    f = np.arange(10, dtype=np.float32)
    rb.add(f[:, None], f[:, None], f, f[:, None], np.zeros(10))
    assert sorted(rb.obs[:, 0].tolist()) == [6, 7, 8, 9] and len(rb) == 4


# -- update maths ----------------------------------------------------------------------------


def test_polyak_update_math() -> None:
    src, tgt = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.detach().clone() for p in tgt.parameters()]
    polyak_update(tgt, src, 0.1)
    for t, b, s in zip(tgt.parameters(), before, src.parameters(), strict=True):
        torch.testing.assert_close(t, 0.9 * b + 0.1 * s.detach())


def test_target_networks_track_by_polyak_after_update() -> None:
    agent = SAC(LAYOUT, 3, SACConfig(net=SMALL, tau=0.2), seed=0)
    targ_before = [p.clone() for p in agent.critic_targ.parameters()]
    agent.update(random_batch(32, LAYOUT.dim, 3))
    for t, b, s in zip(
        agent.critic_targ.parameters(), targ_before, agent.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(t, 0.8 * b + 0.2 * s.detach(), atol=1e-6, rtol=1e-6)


def test_truncation_bootstraps_termination_does_not() -> None:
    agent = SAC(LAYOUT, 3, SACConfig(net=SMALL, gamma=0.9), seed=0)
    b = random_batch(16, LAYOUT.dim, 3)
    _, _, rew, nxt, _ = batch_to_tensors(b)
    alpha = torch.tensor(0.3)
    state = agent.generator.get_state()
    y_term = agent.td_target(rew, nxt, torch.ones(16), alpha)
    torch.testing.assert_close(y_term, rew)  # no bootstrap at all
    agent.generator.set_state(state)
    y_trunc = agent.td_target(rew, nxt, torch.zeros(16), alpha)
    # Independent recomputation of r + gamma (min Q_targ(s', a') - alpha log pi(a'|s')).
    agent.generator.set_state(state)
    with torch.no_grad():
        a2, logp2 = agent.actor.sample(nxt, agent.generator)
        q = agent.critic_targ(nxt, a2)
        expect = rew + 0.9 * (torch.minimum(q[0], q[1]) - 0.3 * logp2)
    torch.testing.assert_close(y_trunc, expect)
    assert not torch.allclose(y_trunc, rew)


def test_update_returns_finite_tensor_losses() -> None:
    agent = SAC(LAYOUT, 3, SACConfig(net=SMALL), seed=0)
    out = agent.update(random_batch(64, LAYOUT.dim, 3))
    assert {"critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy"} <= out.keys()
    assert all(
        isinstance(v, torch.Tensor) and v.ndim == 0 and torch.isfinite(v) for v in out.values()
    )
    assert all(p.requires_grad for p in agent.critic.parameters())  # unfrozen after actor step
    assert agent.target_entropy == -3.0


# -- acting and persistence -------------------------------------------------------------------


def test_act_single_and_batch() -> None:
    agent = SAC(LAYOUT, 3, SACConfig(net=SMALL), seed=0)
    b = random_batch(5, LAYOUT.dim, 3)
    assert agent.act(b.obs[0]).shape == (3,)
    out = agent.act(b.obs, deterministic=True)
    assert out.shape == (5, 3) and out.dtype == np.float32 and np.all(np.abs(out) <= 1)
    np.testing.assert_allclose(agent.act(b.obs[2], deterministic=True), out[2], atol=1e-6)
    with pytest.raises(ValueError, match="layout dim"):
        agent.act(np.zeros(4, dtype=np.float32))


def test_save_load_round_trip_identical(tmp_path: Path) -> None:
    agent = SAC(LAYOUT, 3, SACConfig(net=SMALL), seed=3)
    for k in range(3):
        agent.update(random_batch(32, LAYOUT.dim, 3, seed=k))
    rb = ReplayBuffer(10, LAYOUT.dim, 3)
    b = random_batch(4, LAYOUT.dim, 3)
    rb.add(*b)
    path = agent.save(tmp_path / "ckpt.pt", extra={"replay": rb.state_dict(), "stage": 2})
    assert not list(tmp_path.glob(".*tmp"))  # the temp file was renamed away
    safe_load(path)  # weights_only=True accepts it: nothing but tensors and primitives inside
    loaded, extra = SAC.load(path, layout=LAYOUT)
    assert extra["stage"] == 2
    obs = random_batch(8, LAYOUT.dim, 3, seed=9).obs
    np.testing.assert_array_equal(loaded.act(obs, True), agent.act(obs, True))
    np.testing.assert_array_equal(loaded.act(obs), agent.act(obs))  # same generator state
    loaded.update(random_batch(32, LAYOUT.dim, 3, seed=5))
    agent.update(random_batch(32, LAYOUT.dim, 3, seed=5))
    for p, q in zip(loaded.actor.parameters(), agent.actor.parameters(), strict=True):
        torch.testing.assert_close(p, q)  # optimiser state and log_alpha came back too
    rb2 = ReplayBuffer(10, LAYOUT.dim, 3)
    rb2.load_state_dict(extra["replay"])
    np.testing.assert_array_equal(rb2.obs[:4], b.obs)


def test_load_rejects_other_layout(tmp_path: Path) -> None:
    path = SAC(LAYOUT, 3, SACConfig(net=SMALL)).save(tmp_path / "a.pt")
    other = TokenLayout(own_dim=12, task_dim=10, n_tasks=2, debris_dim=8, n_debris_max=3)
    with pytest.raises(ValueError, match="n_debris_max"):
        SAC.load(path, layout=other)


def test_seed_determinism_and_global_rng_untouched() -> None:
    torch.manual_seed(123)
    probe = torch.rand(1)
    torch.manual_seed(123)
    a1 = SAC(LAYOUT, 3, SACConfig(net=SMALL), seed=7)
    assert torch.equal(torch.rand(1), probe)
    a2 = SAC(LAYOUT, 3, SACConfig(net=SMALL), seed=7)
    obs = random_batch(3, LAYOUT.dim, 3).obs
    np.testing.assert_array_equal(a1.act(obs), a2.act(obs))


# -- learning --------------------------------------------------------------------------------


def test_sac_learns_contextual_bandit() -> None:
    """One-step episodes, reward -5 |a - 0.6 s|^2: the optimum is a*(s) = 0.6 s.

    A random or untrained policy has mean |a - a*| about 0.5; after 400 updates SAC's mean action
    must be within 0.12 of the optimum on fresh states (it cannot get there by chance).
    """
    lay = TokenLayout(own_dim=3)
    cfg = SACConfig(
        net=NetworkConfig(network="mlp", hidden=64, n_res_blocks=1),
        actor_lr=3e-3,
        critic_lr=3e-3,
        alpha_lr=3e-3,
        init_alpha=0.05,
    )
    agent = SAC(lay, 3, cfg, seed=0)
    rng = np.random.default_rng(0)
    rb = ReplayBuffer(20_000, 3, 3)

    def collect(n: int) -> None:
        s = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        a = agent.act(s)
        r = -5.0 * np.sum((a - 0.6 * s) ** 2, axis=1)
        rb.add(s, a, r, s, np.ones(n))

    test_s = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    err0 = np.abs(agent.act(test_s, True) - 0.6 * test_s).mean()
    collect(512)
    for _ in range(400):
        agent.update(rb.sample(128, rng))
        collect(8)
    err = np.abs(agent.act(test_s, True) - 0.6 * test_s).mean()
    assert err0 > 0.25
    assert err < 0.12, (err0, err)


# -- training loop and autoreset --------------------------------------------------------------


class CounterEnv(gym.Env):
    """obs = [t]; t += 1 per step. Terminates at t == 3 if ``terminate`` else never (TimeLimit)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def __init__(self, terminate: bool) -> None:
        self.terminate = terminate
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):  # type: ignore[override]
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):  # type: ignore[override]
        assert -2.0 <= float(action[0]) <= 2.0
        self.t += 1
        term = self.terminate and self.t == 3
        return np.array([self.t], np.float32), 1.0, term, False, {"t": self.t}


class RandomAgent:
    action_deadband = 0.0

    def __init__(self) -> None:
        self.updates = 0

    def act(self, obs: np.ndarray, deterministic: bool = False, raw: bool = False) -> np.ndarray:
        return np.zeros((obs.shape[0], 1), np.float32)

    def to_command(self, action: np.ndarray) -> np.ndarray:
        return action

    def update(self, batch: ReplayBatch) -> dict[str, torch.Tensor]:
        self.updates += 1
        return {}


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_loop_never_stores_autoreset_transition(mode: AutoresetMode) -> None:
    env = SyncVectorEnv(
        [
            lambda: CounterEnv(terminate=True),
            lambda: gym.wrappers.TimeLimit(CounterEnv(terminate=False), max_episode_steps=4),
        ],
        autoreset_mode=mode,
    )
    rb = ReplayBuffer(1000, 1, 1)
    episodes = []
    agent = RandomAgent()
    cfg = TrainLoopConfig(total_steps=60, learning_starts=10, utd_ratio=0.5, batch_size=4)
    res = train_off_policy(
        env, agent, rb, cfg, np.random.default_rng(0), seed=0, on_episode_end=episodes.append
    )
    n = len(rb)
    assert n == res.steps >= 60
    obs, nxt, term = rb.obs[:n, 0], rb.next_obs[:n, 0], rb.terminated[:n]
    np.testing.assert_array_equal(nxt, obs + 1)  # every stored transition is a real step
    assert np.all(nxt[term == 1] == 3)
    assert term.sum() == sum(e.terminated for e in episodes)
    assert term.sum() > 0 and (nxt == 4).sum() > 0  # both endings occurred
    assert np.all(term[nxt == 4] == 0)  # truncation stored as non-terminal
    lengths = {(e.env_index, e.episode_length, e.terminated) for e in episodes}
    assert lengths == {(0, 3, True), (1, 4, False)}
    assert all(e.episode_return == e.episode_length for e in episodes)
    assert all(e.info.get("t") == e.episode_length for e in episodes)
    assert agent.updates == pytest.approx(0.5 * (res.steps - 10), abs=2)


def test_loop_callback_can_stop() -> None:
    env = gym.make_vec("Pendulum-v1", num_envs=2, vectorization_mode="sync")
    rb = ReplayBuffer(5000, 3, 1)
    cfg = TrainLoopConfig(total_steps=5000, learning_starts=100_000)
    res = train_off_policy(
        env, RandomAgent(), rb, cfg, np.random.default_rng(0), on_episode_end=lambda e: True
    )
    assert res.steps == 400  # both sub-envs end their first 200-step episode together
