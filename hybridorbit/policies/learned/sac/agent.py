"""Soft Actor-Critic (Haarnoja et al. 2018b, "Soft Actor-Critic Algorithms and Applications").

Twin Q-functions with target copies updated by Polyak averaging, a tanh-squashed Gaussian actor,
and the automatic entropy temperature with target entropy -|A|. Notation follows the paper (and
CleanRL): ``q1``/``q2`` are the two members of ``self.critic``, ``q1_targ``/``q2_targ`` those of
``self.critic_targ``, ``log_alpha``, ``target_entropy``.

Losses (the paper's equations):

- critic, eq. 5-6 with clipped double Q (Fujimoto et al. 2018):
  y = r + gamma (1 - terminated) (min_j Q_targ_j(s', a') - alpha log pi(a'|s')),  a' ~ pi(.|s');
  J_Q = 1/2 sum_j E[(Q_j(s, a) - y)^2].  Truncation is not termination: only ``terminated``
  stops the bootstrap;
- actor, eq. 7/12: J_pi = E[alpha log pi(a|s) - min_j Q_j(s, a)],  a = tanh(mu + sigma eps);
- temperature, eq. 18: J(alpha) = E[-alpha (log pi(a|s) + target_entropy)], optimised in
  log_alpha.

The gradient step avoids host syncs: ``update`` returns 0-d tensors (call ``float()`` only when
logging), q1 and q2 come from one fused ensemble forward, the critic's parameters are frozen
during the actor's backward (no wasted critic gradients), and the Polyak update is one
``torch._foreach_lerp_``.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
import torch

from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig
from hybridorbit.policies.learned.sac.networks import (
    Actor,
    Critic,
    LayoutLike,
    TokenLayout,
    describe_layout,
    layout_dim,
    layout_record,
    squashed_gaussian_sample,
)
from hybridorbit.policies.learned.sac.replay import ReplayBatch
from hybridorbit.policies.learned.torch_utils import (
    atomic_save,
    check_finite_state,
    checkpoint_dict,
    freeze,
    polyak_update,
    safe_load,
)

CHECKPOINT_FORMAT = "hybridorbit-offpolicy-v1"

CLONE_COAST_BELOW = 0.02
"""Expert commands below this fraction of F_max count as coasting for behaviour cloning."""


def deadband(action: np.ndarray, width: float) -> np.ndarray:
    """Thrust command of a raw action: per axis 0 for |a| <= width, else
    sign(a) (|a| - width) / (1 - width), so the map is continuous and onto [-1, 1].

    Why: a tanh-Gaussian policy never outputs exactly zero, and the critic cannot resolve the
    fuel of a 2 % residual thrust, so without a deadband the learned policy thrusts a little on
    every step (the v3 policy spent 40-100 m/s while keeping). Real thrusters have a minimum
    impulse bit too.
    """
    a = np.asarray(action)
    if width <= 0.0:
        return a
    return (np.sign(a) * np.maximum(np.abs(a) - width, 0.0) / (1.0 - width)).astype(a.dtype)


def deadband_tensor(action: torch.Tensor, width: float) -> torch.Tensor:
    """``deadband`` on a tensor (differentiable outside the band, zero gradient inside)."""
    if width <= 0.0:
        return action
    return action.sign() * (action.abs() - width).clamp(min=0.0) / (1.0 - width)


def inverse_deadband(command: np.ndarray, width: float) -> np.ndarray:
    """A raw action whose ``deadband`` is ``command`` (0 for 0: the band's centre)."""
    c = np.asarray(command)
    if width <= 0.0:
        return c
    return np.where(c == 0.0, 0.0, np.sign(c) * (width + np.abs(c) * (1.0 - width))).astype(c.dtype)


def make_adam(params: Any, lr: float) -> torch.optim.Adam:
    # foreach=True: one multi-tensor kernel per Adam op instead of one per parameter.
    return torch.optim.Adam(params, lr=lr, foreach=True)


def batch_to_tensors(batch: ReplayBatch) -> tuple[torch.Tensor, ...]:
    """(obs, action, reward, next_obs, terminated) as tensors (``gamma_power`` is read apart)."""
    # from_numpy shares memory: replay sampling already produced fresh float32 copies.
    return tuple(torch.from_numpy(np.ascontiguousarray(x)) for x in batch[:5])


def gamma_power_tensor(batch: ReplayBatch) -> torch.Tensor | None:
    """The batch's semi-MDP discount exponents (B,), or None for one-period transitions."""
    if batch.gamma_power is None:
        return None
    return torch.from_numpy(np.ascontiguousarray(batch.gamma_power, dtype=np.float32))


def gradient_step(optimiser: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One optimiser step on ``loss`` (gradients cleared to None first)."""
    optimiser.zero_grad(set_to_none=True)
    loss.backward()
    optimiser.step()


def _part_state(part: Any) -> Any:
    """What a checkpoint stores of one agent part: a tensor's values, else its state_dict."""
    if isinstance(part, torch.Tensor):
        return part.detach().clone()
    return part.state_dict()


def _load_part(part: Any, saved: Any) -> None:
    """Restore one agent part in place from ``_part_state``'s record."""
    if isinstance(part, torch.Tensor):
        # In place, so the optimiser that holds the tensor keeps stepping it.
        with torch.no_grad():
            part.copy_(saved)
    else:
        part.load_state_dict(saved)


class OffPolicyAgent:
    """Common base of SAC and DDPG: acting on numpy observations, checkpoints, layout checks.

    Subclasses set ``algo``, ``config_cls`` and ``checkpoint_parts`` and implement
    ``_act_tensor`` and ``update``.

    :param layout: observation layout (``ObsLayout`` or ``TokenLayout``).
    :param act_dim: action axes; actions are normalised to [-1, 1].
    :param config: hyperparameters and network sizes (``config_cls``).
    :param seed: seeds the weight initialisation (inside ``torch.random.fork_rng``, so the global
        RNG is untouched) and the agent's sampling generator.
    """

    algo: ClassVar[str] = ""
    config_cls: ClassVar[type] = SACConfig
    checkpoint_parts: ClassVar[tuple[str, ...]] = ()
    """Attributes saved by ``state_dict``, in checkpoint order: modules and optimisers (their
    ``state_dict``) or tensors (a detached copy of the values)."""
    actor: Actor
    critic: Critic
    critic_targ: Critic

    def __init__(self, layout: LayoutLike, act_dim: int, config: Any, seed: int) -> None:
        if act_dim < 1:
            raise ValueError(f"act_dim={act_dim} must be >= 1")
        self.layout = layout
        self.layout_info = layout_record(layout)
        self.obs_dim = layout_dim(layout)
        self.act_dim = int(act_dim)
        self.config = config
        self.seed = int(seed)
        # All sampling noise (actions, targets) comes from this generator; its state is saved.
        self.generator = torch.Generator().manual_seed(self.seed + 1)

    def _build_networks(self, *, stochastic: bool, n_q: int) -> None:
        """Actor, critic (``n_q`` heads), frozen target critic and both Adam optimisers; the
        weights are drawn from ``seed`` inside ``torch.random.fork_rng`` (the global RNG stays
        untouched)."""
        net = self.config.net
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.actor = Actor(self.layout, self.act_dim, net, stochastic=stochastic)
            self.critic = Critic(self.layout, self.act_dim, net, n_q=n_q)
        self.critic_targ = freeze(copy.deepcopy(self.critic))
        self.actor_opt = make_adam(self.actor.parameters(), self.config.actor_lr)
        self.critic_opt = make_adam(self.critic.parameters(), self.config.critic_lr)
        self._critic_params = list(self.critic.parameters())

    # -- acting ---------------------------------------------------------------------------------
    def _act_tensor(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        raise NotImplementedError

    @property
    def action_deadband(self) -> float:
        """Deadband width of the thrust command (0 for checkpoints older than the field)."""
        return float(getattr(self.config, "action_deadband", 0.0))

    def to_command(self, action: np.ndarray) -> np.ndarray:
        """Thrust command of raw actor outputs (the deadband; identity when it is 0)."""
        return deadband(action, self.action_deadband)

    def act(self, obs: np.ndarray, deterministic: bool = False, raw: bool = False) -> np.ndarray:
        """Normalised thrust command(s) in [-1, 1].

        :param obs: one observation (D,) or a batch (N, D).
        :param deterministic: True for the policy's mode (evaluation), False to explore.
        :param raw: return the actor's output before the deadband (what the replay stores).
        :return: (A,) for one observation, (N, A) for a batch; float32.
        """
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if x.shape[-1] != self.obs_dim:
            raise ValueError(f"obs last axis={x.shape[-1]} must equal layout dim={self.obs_dim}")
        with torch.inference_mode():
            a = self._act_tensor(torch.from_numpy(x.reshape(-1, self.obs_dim)), deterministic)
        out = a.numpy() if raw else self.to_command(a.numpy())
        return out[0] if single else out

    @property
    def shares_encoder(self) -> bool:
        """True when the actor reads the critic's encoder features (``share_encoder``)."""
        return bool(getattr(self.config.net, "share_encoder", False))

    def actor_input(self, obs: torch.Tensor) -> torch.Tensor:
        """What the actor reads: ``obs``, or with ``share_encoder`` the features
        ``self.critic.encoder(obs)`` computed without gradient."""
        if not self.shares_encoder:
            return obs
        with torch.no_grad():
            return self.critic.encoder(obs)

    def _actor_loss_inputs(
        self, obs: torch.Tensor, feat: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(Q-head features, actor input) for the actor loss, called after the critic step.

        Shared encoder: the critic's features ``feat`` of ``obs`` from before its step, detached
        (one attention pass saved; nothing trains the encoder through them). Own encoder: the
        stepped critic's features under no_grad (dQ/da only) and ``obs`` for the actor's encoder.
        """
        if self.shares_encoder:
            obs_feat = feat.detach()
            return obs_feat, obs_feat
        with torch.no_grad():
            obs_feat = self.critic.encoder(obs)
        return obs_feat, obs

    # -- learning -------------------------------------------------------------------------------
    @contextmanager
    def critic_frozen(self) -> Iterator[None]:
        """The critic's parameters without gradients inside the block: the actor loss
        backpropagates through Q to the action only (no wasted critic gradients)."""
        for p in self._critic_params:
            p.requires_grad_(False)
        try:
            yield
        finally:
            for p in self._critic_params:
                p.requires_grad_(True)

    def update(self, batch: ReplayBatch) -> dict[str, torch.Tensor]:
        """One gradient step on ``batch``; returns detached 0-d tensors (losses, alpha, ...)."""
        raise NotImplementedError

    # -- persistence ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The ``checkpoint_parts`` (networks, targets, optimisers, ...) and the sampling
        generator state."""
        state = {name: _part_state(getattr(self, name)) for name in self.checkpoint_parts}
        state["generator"] = self.generator.get_state()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in self.checkpoint_parts:
            _load_part(getattr(self, name), state[name])
        self.generator.set_state(state["generator"])

    def checkpoint(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """Everything needed to rebuild this agent: tensors, ints, floats, strings only."""
        return {
            "format": CHECKPOINT_FORMAT,
            "algo": self.algo,
            "layout": dict(self.layout_info),
            "act_dim": self.act_dim,
            "seed": self.seed,
            "config": dataclasses.asdict(self.config),
            "agent": self.state_dict(),
            "extra": extra or {},
        }

    def save(self, path: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
        """Atomically write ``checkpoint(extra)`` to ``path`` (temp file + ``os.replace``).

        ``extra`` may hold a replay ``state_dict()``, numpy RNG state as tensors, curriculum
        stage ints, ...: anything ``torch.load(weights_only=True)`` accepts.
        """
        return atomic_save(self.checkpoint(extra), path)

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], layout: LayoutLike | None = None
    ) -> tuple[Self, dict[str, Any]]:
        """Rebuild an agent from ``save``'s file (``weights_only=True``); returns (agent, extra).

        :param layout: the env's layout; if given, its five integers and version must equal the
            checkpoint's, else ``ValueError`` says which differ. None rebuilds a ``TokenLayout``.
        :raises ValueError: naming the file: unreadable, another format or algorithm, another
            layout, or a tensor with NaN/inf values (named too).
        """
        return cls.from_checkpoint(safe_load(path), path, layout)

    @classmethod
    def from_checkpoint(
        cls, ckpt: Any, path: str | os.PathLike[str], layout: LayoutLike | None = None
    ) -> tuple[Self, dict[str, Any]]:
        """``load`` on a checkpoint already read with ``safe_load`` (a caller that also reads
        its ``algo`` or ``extra`` reads a run's 100+ MB file once); ``path`` names it in errors."""
        ckpt = checkpoint_dict(ckpt, path)
        if ckpt.get("format") != CHECKPOINT_FORMAT or ckpt.get("algo") != cls.algo:
            raise ValueError(
                f"{path}: format={ckpt.get('format')!r} algo={ckpt.get('algo')!r}, "
                f"expected {CHECKPOINT_FORMAT!r} and {cls.algo!r}"
            )
        stored = ckpt["layout"]
        if layout is not None:
            mine = layout_record(layout)
            diff = {k: (stored.get(k), mine[k]) for k in mine if stored.get(k) != mine[k]}
            if diff:
                raise ValueError(
                    f"{path}: observation layout mismatch: (checkpoint) {describe_layout(stored)}"
                    f" vs (env) {describe_layout(mine)}; differing (checkpoint, env): {diff}; "
                    "the policy was trained on another observation layout"
                )
        else:
            layout = TokenLayout(**stored)
        # Networks, targets, optimiser moments and log_alpha: none may be NaN or inf.
        check_finite_state(ckpt["agent"], path)
        cfg = dict(ckpt["config"])
        cfg["net"] = NetworkConfig(**cfg["net"])
        agent = cls(layout, int(ckpt["act_dim"]), cls.config_cls(**cfg), seed=int(ckpt["seed"]))
        agent.load_state_dict(ckpt["agent"])
        return agent, ckpt.get("extra", {})


class SAC(OffPolicyAgent):
    """Soft Actor-Critic agent (parameters as ``OffPolicyAgent``; act_dim 3 for RTN thrust)."""

    algo = "sac"
    config_cls = SACConfig
    checkpoint_parts = (
        "actor",
        "critic",
        "critic_targ",
        "log_alpha",
        "actor_opt",
        "critic_opt",
        "alpha_opt",
    )

    def __init__(
        self, layout: LayoutLike, act_dim: int = 3, config: SACConfig | None = None, seed: int = 0
    ) -> None:
        config = config or SACConfig()
        super().__init__(layout, act_dim, config, seed)
        self._build_networks(stochastic=True, n_q=2)  # q1, q2 fused (and their targets)
        self.log_alpha = torch.tensor(float(np.log(config.init_alpha)), requires_grad=True)
        self.target_entropy = (
            float(-act_dim) if config.target_entropy is None else float(config.target_entropy)
        )
        self.alpha_opt = make_adam([self.log_alpha], config.alpha_lr)

    @property
    def alpha(self) -> float:
        """Current entropy temperature (a host sync; for logging)."""
        return float(self.log_alpha.exp())

    def _act_tensor(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        x = self.actor_input(obs)
        if deterministic:
            return self.actor.deterministic(x)
        a, _ = self.actor.sample(x, self.generator)
        return a

    @torch.no_grad()
    def td_target(
        self,
        rew: torch.Tensor,
        next_obs: torch.Tensor,
        term: torch.Tensor,
        alpha: torch.Tensor,
        gamma_power: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """y = r + gamma^k (1 - terminated) (min_j Q_targ_j(s', a') - alpha log pi(a'|s')), (B,).

        Only true termination cuts the bootstrap; time-limit truncations are stored with
        terminated = 0 and bootstrap from their real final observation. ``gamma_power`` k (B,)
        is the number of base periods a semi-MDP transition spans (Sutton, Precup & Singh 1999,
        eq. 9: an option lasting k steps discounts its successor by gamma^k); None means k = 1.
        """
        next_act, next_logp = self.actor.sample(self.actor_input(next_obs), self.generator)
        q_targ = self.critic_targ(next_obs, next_act).amin(dim=0)  # min(q1_targ, q2_targ)
        discount = self.config.gamma if gamma_power is None else self.config.gamma**gamma_power
        return rew + discount * (1.0 - term) * (q_targ - alpha * next_logp)

    def update(
        self, batch: ReplayBatch, n_demo: int = 0, bc_weight: float = 0.0
    ) -> dict[str, torch.Tensor]:
        """One SAC gradient step (critic, actor, temperature, Polyak). See the module docstring.

        :param n_demo: the last ``n_demo`` rows of ``batch`` are expert demonstrations.
        :param bc_weight: behaviour-cloning weight on those rows (TD3+BC-style scale):
            J_pi += bc_weight * mean|Q| * cloning error (``_cloning_error``), with mean|Q|
            detached so that the weight is relative to the Q term whatever the reward scale.
        """
        obs, act, rew, next_obs, term = batch_to_tensors(batch)
        cfg = self.config
        alpha = self.log_alpha.detach().exp()

        y = self.td_target(rew, next_obs, term, alpha, gamma_power_tensor(batch))
        feat = self.critic.encoder(obs)
        q = self.critic.q_from_features(feat, act)  # (2, B): q1, q2
        critic_loss = 0.5 * (q - y).square().mean(dim=1).sum()
        gradient_step(self.critic_opt, critic_loss)

        with self.critic_frozen():
            obs_feat, actor_in = self._actor_loss_inputs(obs, feat)
            mean, log_std = self.actor(actor_in)
            assert log_std is not None
            pi_act, logp = squashed_gaussian_sample(mean, log_std, self.generator)
            q_pi = self.critic.q_from_features(obs_feat, pi_act).amin(dim=0)
            actor_loss = (alpha * logp - q_pi).mean()
            bc_loss = None
            if n_demo > 0 and bc_weight > 0.0:
                bc_loss = self._cloning_error(mean[-n_demo:], act[-n_demo:])
                actor_loss = actor_loss + bc_weight * q_pi.detach().abs().mean() * bc_loss
            gradient_step(self.actor_opt, actor_loss)

        logp_d = logp.detach()
        out = {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "alpha": alpha,
            "entropy": -logp_d.mean(),
            "q_mean": q.detach().mean(),
        }
        if bc_loss is not None:
            out["bc_loss"] = bc_loss.detach()
        if cfg.learn_alpha:
            alpha_loss = -(self.log_alpha * (logp_d + self.target_entropy)).mean()
            gradient_step(self.alpha_opt, alpha_loss)
            out["alpha_loss"] = alpha_loss.detach()

        polyak_update(self.critic_targ, self.critic, cfg.tau)
        return out

    def _cloning_error(self, mean: torch.Tensor, demo_action: torch.Tensor) -> torch.Tensor:
        """Per-axis cloning error, summed over axes and averaged over rows.

        Where the expert's command is below ``CLONE_COAST_BELOW`` (coasting, or the 1e-3-level
        trims of an LQR keeper) the error is the actor's own command c(tanh(mu))^2: any output
        inside the deadband is right. Elsewhere it is the raw-space error (tanh(mu) - a_demo)^2,
        whose gradient also reaches a mean that sits inside the band. A raw-space error on the
        trims would pull the mean onto the band's edge, where exploration noise fires at random.
        """
        w = self.action_deadband
        a = torch.tanh(mean)
        coast = deadband_tensor(demo_action, w).abs() < CLONE_COAST_BELOW
        err = torch.where(coast, deadband_tensor(a, w).square(), (a - demo_action).square())
        return err.sum(dim=-1).mean()

    def pretrain_actor(
        self, obs: np.ndarray, act: np.ndarray, log_std_target: float | None = None
    ) -> torch.Tensor:
        """One behaviour-cloning step of the actor on expert pairs; returns the cloning loss.

        The cloning error of ``update`` (``_cloning_error``), plus (if
        ``log_std_target`` is given) E (log_std - log_std_target)^2 so that the cloned policy
        does not start exploring with the unit std of a fresh head (tanh(N(mu, 1)) burns fuel
        on every step and undoes the cloning).
        """
        o = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        a = torch.from_numpy(np.ascontiguousarray(act, dtype=np.float32))
        mean, log_std = self.actor(self.actor_input(o))
        bc = self._cloning_error(mean, a)
        loss = bc
        if log_std_target is not None and log_std is not None:
            loss = loss + (log_std - log_std_target).square().mean()
        gradient_step(self.actor_opt, loss)
        return bc.detach()
