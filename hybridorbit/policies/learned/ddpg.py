"""DDPG (Lillicrap et al. 2015, "Continuous control with deep reinforcement learning").

The paper's second learned baseline, on the same networks
(``hybridorbit.policies.learned.sac.networks``: token
encoder + attention + residual MLP, or the plain MLP) and the same replay buffer as SAC:

- critic: y = r + gamma (1 - terminated) Q_targ(s', mu_targ(s')), loss E[(Q(s, a) - y)^2]
  (Lillicrap et al. 2015 algorithm 1); truncation is not termination;
- actor: deterministic tanh head, loss -E[Q(s, mu(s))] (the deterministic policy gradient,
  Silver et al. 2014);
- target actor and critic updated by Polyak averaging with ``tau``;
- exploration: Gaussian noise N(0, sigma^2) on the normalised action, clipped to [-1, 1]
  (instead of the paper's Ornstein-Uhlenbeck process; Fujimoto et al. 2018 found no difference).
"""

from __future__ import annotations

import copy

import torch

from hybridorbit.policies.learned.sac.agent import OffPolicyAgent, batch_to_tensors, gradient_step
from hybridorbit.policies.learned.sac.config import DDPGConfig
from hybridorbit.policies.learned.sac.networks import LayoutLike
from hybridorbit.policies.learned.sac.replay import ReplayBatch
from hybridorbit.policies.learned.torch_utils import freeze, polyak_update


class DDPG(OffPolicyAgent):
    """Deep Deterministic Policy Gradient agent (same API and parameters as
    ``hybridorbit.policies.learned.sac.agent.SAC``; ``seed`` also seeds the exploration noise)."""

    algo = "ddpg"
    config_cls = DDPGConfig
    checkpoint_parts = ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt")

    def __init__(
        self, layout: LayoutLike, act_dim: int = 3, config: DDPGConfig | None = None, seed: int = 0
    ) -> None:
        super().__init__(layout, act_dim, config or DDPGConfig(), seed)
        self._build_networks(stochastic=False, n_q=1)
        self.actor_targ = freeze(copy.deepcopy(self.actor))

    def _act_tensor(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        a = self.actor.deterministic(self.actor_input(obs))
        if deterministic or self.config.exploration_noise == 0.0:
            return a
        noise = torch.randn(a.shape, generator=self.generator, dtype=a.dtype)
        return (a + self.config.exploration_noise * noise).clamp(-1.0, 1.0)

    def update(self, batch: ReplayBatch) -> dict[str, torch.Tensor]:
        """One DDPG gradient step (critic, actor, Polyak for both targets)."""
        obs, act, rew, next_obs, term = batch_to_tensors(batch)
        cfg = self.config
        with torch.no_grad():
            next_feat = self.critic_targ.encoder(next_obs)
            # Shared encoder: the target actor reads the target critic's features.
            next_in = next_feat if self.shares_encoder else next_obs
            next_act = self.actor_targ.deterministic(next_in)
            q_targ = self.critic_targ.q_from_features(next_feat, next_act)[0]
            y = rew + cfg.gamma * (1.0 - term) * q_targ
        feat = self.critic.encoder(obs)
        q = self.critic.q_from_features(feat, act)[0]
        critic_loss = (q - y).square().mean()
        gradient_step(self.critic_opt, critic_loss)

        with self.critic_frozen():
            obs_feat, actor_in = self._actor_loss_inputs(obs, feat)
            pi_act = self.actor.deterministic(actor_in)
            actor_loss = -self.critic.q_from_features(obs_feat, pi_act)[0].mean()
            gradient_step(self.actor_opt, actor_loss)

        polyak_update(self.critic_targ, self.critic, cfg.tau)
        polyak_update(self.actor_targ, self.actor, cfg.tau)
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "q_mean": q.detach().mean(),
        }
