"""Actor reading the critic's attention encoder (``NetworkConfig.share_encoder``, SAC and DDPG)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from hybridorbit.policies.learned.ddpg import DDPG
from hybridorbit.policies.learned.sac.agent import SAC, batch_to_tensors
from hybridorbit.policies.learned.sac.config import DDPGConfig, NetworkConfig, SACConfig
from hybridorbit.policies.learned.sac.networks import TokenEncoder
from hybridorbit.policies.learned.sac.replay import ReplayBuffer
from tests.policies.test_sac_agent import LAYOUT, random_batch

SHARED = NetworkConfig(d_model=16, n_heads=2, n_res_blocks=1, hidden=32, share_encoder=True)
OWN = NetworkConfig(d_model=16, n_heads=2, n_res_blocks=1, hidden=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def encoder_calls(agent: SAC | DDPG) -> dict[str, int]:
    """Counts forward calls of every TokenEncoder the agent owns, keyed by owner."""
    counts: dict[str, int] = {}
    owners = {"critic": agent.critic, "critic_targ": agent.critic_targ, "actor": agent.actor}
    for name, module in owners.items():
        for sub in module.modules():
            if isinstance(sub, TokenEncoder):
                counts[name] = 0
                sub.register_forward_hook(
                    lambda *_, key=name: counts.__setitem__(key, counts[key] + 1)
                )
    return counts


def test_shared_actor_owns_no_encoder_and_reads_the_critics() -> None:
    agent = SAC(LAYOUT, 3, SACConfig(net=SHARED), seed=0)
    assert not any(isinstance(m, TokenEncoder) for m in agent.actor.modules())
    obs = random_batch(6, LAYOUT.dim, 3).obs
    before = agent.act(obs, deterministic=True)
    with torch.no_grad():
        expect = torch.tanh(agent.actor(agent.critic.encoder(torch.from_numpy(obs)))[0])
    np.testing.assert_allclose(before, expect.numpy(), atol=1e-6)
    with torch.no_grad():
        agent.critic.encoder.own_proj.weight.mul_(-1.0)  # the action must follow the encoder
    assert not np.allclose(agent.act(obs, deterministic=True), before)


def test_shared_update_runs_three_attention_passes_instead_of_five() -> None:
    batch = random_batch(32, LAYOUT.dim, 3)
    shared, own = SAC(LAYOUT, 3, SACConfig(net=SHARED)), SAC(LAYOUT, 3, SACConfig(net=OWN))
    c_shared, c_own = encoder_calls(shared), encoder_calls(own)
    shared.update(batch)
    own.update(batch)
    assert c_shared == {"critic": 2, "critic_targ": 1}  # obs (with grad), next_obs; target
    assert c_own == {"critic": 2, "critic_targ": 1, "actor": 2}


def test_only_the_critic_loss_trains_the_shared_encoder() -> None:
    """Independent recomputation: one Adam step on the critic loss alone moves the encoder
    exactly as the full update does (the actor and temperature losses never reach it)."""
    agent = SAC(LAYOUT, 3, SACConfig(net=SHARED), seed=1)
    twin = copy.deepcopy(agent)
    batch = random_batch(64, LAYOUT.dim, 3, seed=4)
    agent.update(batch)
    obs, act, rew, nxt, term = batch_to_tensors(batch)
    alpha = twin.log_alpha.detach().exp()
    y = twin.td_target(rew, nxt, term, alpha)
    loss = 0.5 * (twin.critic(obs, act) - y).square().mean(dim=1).sum()
    twin.critic_opt.zero_grad()
    loss.backward()
    twin.critic_opt.step()
    for p, q in zip(
        agent.critic.encoder.parameters(), twin.critic.encoder.parameters(), strict=True
    ):
        torch.testing.assert_close(p, q, atol=1e-7, rtol=1e-6)
    moved = [
        not torch.equal(p, q)
        for p, q in zip(agent.actor.parameters(), twin.actor.parameters(), strict=True)
    ]
    assert any(moved)  # the actor itself did learn in the update


def test_shared_sac_learns_contextual_bandit_through_the_critics_encoder() -> None:
    """Reward -5 |a - 0.6 s|^2 with s the first 3 own-token features: the actor can only find
    a* = 0.6 s through the features the critic loss alone shaped."""
    cfg = SACConfig(net=SHARED, actor_lr=3e-3, critic_lr=3e-3, alpha_lr=3e-3, init_alpha=0.05)
    agent = SAC(LAYOUT, 3, cfg, seed=0)
    rng = np.random.default_rng(0)
    rb = ReplayBuffer(20_000, LAYOUT.dim, 3)

    def states(n: int) -> np.ndarray:
        return random_batch(n, LAYOUT.dim, 3, seed=int(rng.integers(1 << 30))).obs.clip(-1, 1)

    def collect(n: int) -> None:
        s = states(n)
        a = agent.act(s)
        rb.add(s, a, -5.0 * np.sum((a - 0.6 * s[:, :3]) ** 2, axis=1), s, np.ones(n))

    test_s = states(500)
    err0 = np.abs(agent.act(test_s, True) - 0.6 * test_s[:, :3]).mean()
    collect(512)
    for _ in range(1000):  # measured: 0.41 after 500 updates, 0.05 after 1000
        agent.update(rb.sample(128, rng))
        collect(8)
    err = np.abs(agent.act(test_s, True) - 0.6 * test_s[:, :3]).mean()
    assert err0 > 0.2
    assert err < 0.12, (err0, err)


def test_shared_encoder_checkpoint_round_trip(tmp_path: Path) -> None:
    agent = SAC(LAYOUT, 3, SACConfig(net=SHARED), seed=2)
    agent.update(random_batch(32, LAYOUT.dim, 3))
    loaded, _ = SAC.load(agent.save(tmp_path / "s.pt"), layout=LAYOUT)
    assert loaded.shares_encoder
    obs = random_batch(5, LAYOUT.dim, 3, seed=8).obs
    np.testing.assert_array_equal(loaded.act(obs, True), agent.act(obs, True))


def test_ddpg_shared_encoder_passes_and_target() -> None:
    agent = DDPG(LAYOUT, 3, DDPGConfig(net=SHARED), seed=0)
    assert not any(isinstance(m, TokenEncoder) for m in agent.actor.modules())
    calls = encoder_calls(agent)
    batch = random_batch(16, LAYOUT.dim, 3)
    twin = copy.deepcopy(agent)
    out = agent.update(batch)
    assert calls == {"critic": 1, "critic_targ": 1}
    # Independent target: y = r + gamma Q_targ(s', mu_targ(enc_targ(s'))), no termination.
    _, act, rew, nxt, _ = batch_to_tensors(batch)
    with torch.no_grad():
        feat = twin.critic_targ.encoder(nxt)
        y = (
            rew
            + twin.config.gamma
            * twin.critic_targ.q_from_features(feat, twin.actor_targ.deterministic(feat))[0]
        )
        q = twin.critic(torch.from_numpy(batch.obs), act)[0]
    torch.testing.assert_close(out["critic_loss"], (q - y).square().mean())


def test_share_encoder_needs_the_attention_network() -> None:
    with pytest.raises(ValueError, match="share_encoder"):
        NetworkConfig(network="mlp", share_encoder=True)
