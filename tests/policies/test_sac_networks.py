"""Networks: shapes, masks, permutation invariance, attention reference, tanh-Gaussian log-prob."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from hybridorbit.policies.learned.sac.config import NetworkConfig
from hybridorbit.policies.learned.sac.networks import (
    Actor,
    Critic,
    TokenEncoder,
    TokenLayout,
    multi_head_attention,
    squashed_gaussian_log_prob,
    squashed_gaussian_sample,
)

LAYOUT = TokenLayout(own_dim=12, task_dim=10, n_tasks=2, debris_dim=8, n_debris_max=5)
NET = NetworkConfig(network="attention", d_model=32, n_heads=4, n_res_blocks=1, hidden=64)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_obs(batch: int, n_real: int | np.ndarray, seed: int = 0) -> torch.Tensor:
    """Random observations in LAYOUT with the first n_real debris slots real, the rest zero."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(batch, LAYOUT.dim)).astype(np.float32)
    n_real = np.broadcast_to(np.asarray(n_real), (batch,))
    start = LAYOUT.own_dim + LAYOUT.n_tasks * LAYOUT.task_dim
    deb = obs[:, start : start + 5 * 8].reshape(batch, 5, 8)
    mask = (np.arange(5)[None, :] < n_real[:, None]).astype(np.float32)
    deb *= mask[:, :, None]
    obs[:, start : start + 40] = deb.reshape(batch, 40)
    obs[:, -5:] = mask
    return torch.from_numpy(obs)


def permute_debris(obs: torch.Tensor, perm: list[int]) -> torch.Tensor:
    start = LAYOUT.own_dim + LAYOUT.n_tasks * LAYOUT.task_dim
    out = obs.clone()
    deb = obs[:, start : start + 40].reshape(-1, 5, 8)[:, perm]
    out[:, start : start + 40] = deb.reshape(-1, 40)
    out[:, -5:] = obs[:, -5:][:, perm]
    return out


@pytest.mark.parametrize("network", ["attention", "mlp"])
def test_shapes(network: str) -> None:
    net = NetworkConfig(network=network, d_model=32, n_heads=4, hidden=64)
    actor, critic = Actor(LAYOUT, 3, net), Critic(LAYOUT, 3, net, n_q=2)
    obs = make_obs(7, 2)
    mean, log_std = actor(obs)
    assert mean.shape == (7, 3) and log_std is not None and log_std.shape == (7, 3)
    a, logp = actor.sample(obs)
    assert a.shape == (7, 3) and logp.shape == (7,)
    assert torch.all(a.abs() <= 1.0)
    assert critic(obs, a).shape == (2, 7)
    det = Actor(LAYOUT, 3, net, stochastic=False)
    assert det.deterministic(obs).shape == (7, 3)


def test_all_padded_debris_is_finite_in_values_and_gradients() -> None:
    torch.manual_seed(0)
    actor, critic = Actor(LAYOUT, 3, NET), Critic(LAYOUT, 3, NET)
    obs = make_obs(16, 0)
    assert torch.all(obs[:, -5:] == 0)
    a, logp = actor.sample(obs)
    q = critic(obs, a)
    (q.sum() + logp.sum()).backward()
    assert torch.isfinite(a).all() and torch.isfinite(logp).all() and torch.isfinite(q).all()
    for p in [*actor.parameters(), *critic.parameters()]:
        assert p.grad is None or torch.isfinite(p.grad).all()
    with torch.inference_mode():
        assert torch.isfinite(actor.deterministic(obs)).all()


def test_debris_permutation_invariance() -> None:
    torch.manual_seed(1)
    actor, critic = Actor(LAYOUT, 3, NET), Critic(LAYOUT, 3, NET)
    obs = make_obs(32, np.arange(32) % 6)  # 0..5 real objects
    act = torch.rand(32, 3) * 2 - 1
    for perm in ([4, 3, 2, 1, 0], [1, 0, 3, 4, 2]):
        obs_p = permute_debris(obs, perm)
        assert not torch.equal(obs_p, obs)
        torch.testing.assert_close(actor(obs_p)[0], actor(obs)[0], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(critic(obs_p, act), critic(obs, act), atol=1e-5, rtol=1e-5)


def test_padded_slot_contents_are_ignored() -> None:
    torch.manual_seed(2)
    actor = Actor(LAYOUT, 3, NET)
    obs = make_obs(8, 2)
    garbage = obs.clone()
    start = LAYOUT.own_dim + LAYOUT.n_tasks * LAYOUT.task_dim
    garbage[:, start + 2 * 8 : start + 40] = 100.0  # slots 2..4 are padding (mask 0)
    torch.testing.assert_close(actor(garbage)[0], actor(obs)[0], atol=1e-5, rtol=1e-5)


def test_task_slot_order_matters() -> None:
    # Current and next task are not interchangeable: the slot embedding breaks the symmetry.
    torch.manual_seed(3)
    enc = TokenEncoder(LAYOUT, 32, 4)
    with torch.no_grad():
        enc.task_slot.normal_()
    obs = make_obs(4, 1)
    swapped = obs.clone()
    o, td = LAYOUT.own_dim, LAYOUT.task_dim
    swapped[:, o : o + td], swapped[:, o + td : o + 2 * td] = (
        obs[:, o + td : o + 2 * td],
        obs[:, o : o + td],
    )
    assert not torch.allclose(enc(swapped), enc(obs), atol=1e-4)


def test_fast_attention_matches_torch_multihead_attention() -> None:
    torch.manual_seed(4)
    mha = torch.nn.MultiheadAttention(32, 4, batch_first=True)
    x = torch.randn(6, 8, 32)
    pad = torch.zeros(6, 8, dtype=torch.bool)
    pad[:, 5:] = torch.tensor(
        [[1, 0, 1], [1, 1, 1], [0, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1]]
    ).bool()
    ref, _ = mha(x, x, x, key_padding_mask=pad, need_weights=False)
    bias = torch.zeros(6, 8).masked_fill(pad, float("-inf")).repeat_interleave(4, 0).unsqueeze(1)
    ours = multi_head_attention(x.transpose(0, 1), mha, bias).transpose(0, 1)
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)


def test_plain_vector_layout() -> None:
    lay = TokenLayout(own_dim=3)
    assert lay.dim == 3
    for network in ("attention", "mlp"):
        net = NetworkConfig(network=network, d_model=16, n_heads=2, hidden=32)
        out = Critic(lay, 1, net)(torch.randn(5, 3), torch.zeros(5, 1))
        assert out.shape == (2, 5) and torch.isfinite(out).all()


def test_log_prob_matches_change_of_variables_scipy() -> None:
    # Independent reference: p_Y(y) = p_U(atanh y) / (1 - y^2) with scipy's normal pdf.
    mean = torch.tensor([[0.3, -1.2, 2.0]], dtype=torch.float64)
    log_std = torch.tensor([[-0.5, 0.4, 0.0]], dtype=torch.float64)
    y = torch.tensor([[0.1, -0.95, 0.999]], dtype=torch.float64)
    u = torch.atanh(y)
    ours = squashed_gaussian_log_prob(mean, log_std, u).item()
    sd = np.exp(log_std.numpy()[0])
    ref = np.sum(
        stats.norm.logpdf(u.numpy()[0], mean.numpy()[0], sd) - np.log(1 - y.numpy()[0] ** 2)
    )
    assert ours == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_log_prob_density_integrates_to_one_and_matches_samples() -> None:
    mu, ls = 0.7, np.log(0.8)
    m = torch.tensor([[mu]], dtype=torch.float64)
    s = torch.tensor([[ls]], dtype=torch.float64)

    def density(y: float) -> float:
        u = torch.atanh(torch.tensor([[y]], dtype=torch.float64))
        return float(torch.exp(squashed_gaussian_log_prob(m, s, u)))

    total, _ = integrate.quad(density, -1 + 1e-12, 1 - 1e-12, limit=200)
    assert total == pytest.approx(1.0, abs=1e-6)
    # Monte Carlo: the fraction of samples in [0.2, 0.6] equals the density's integral there.
    g = torch.Generator().manual_seed(0)
    a, logp = squashed_gaussian_sample(m.expand(200_000, 1), s.expand(200_000, 1), g)
    frac = float(((a >= 0.2) & (a <= 0.6)).double().mean())
    expect, _ = integrate.quad(density, 0.2, 0.6)
    assert frac == pytest.approx(expect, abs=4 * np.sqrt(expect * (1 - expect) / 200_000))
    # The sampler's log-prob equals the density formula at its own samples.
    u = torch.atanh(a[:1000].clamp(-1 + 1e-12, 1 - 1e-12))
    torch.testing.assert_close(
        logp[:1000], squashed_gaussian_log_prob(m.expand(1000, 1), s.expand(1000, 1), u)
    )


def test_log_prob_stable_when_tanh_saturates() -> None:
    mean = torch.full((4, 3), 30.0)
    log_std = torch.full((4, 3), -5.0)
    _, logp = squashed_gaussian_sample(mean, log_std, torch.Generator().manual_seed(0))
    assert torch.isfinite(logp).all()


def test_network_config_validation() -> None:
    with pytest.raises(ValueError, match="n_heads"):
        NetworkConfig(d_model=30, n_heads=4)
    with pytest.raises(ValueError, match="network"):
        NetworkConfig(network="cnn")  # type: ignore[arg-type]
