"""Frozen configuration dataclasses for the off-policy agents (SAC, DDPG) and their training loop.

Every field has a docstring; bad values raise ``ValueError`` naming the field, its value and the
allowed range (docs/ARCHITECTURE.md). NaN and infinity fail every check: a NaN learning rate
trains nothing and says nothing, so it must stop the run before it starts. The dataclasses hold
only primitives so that ``dataclasses.asdict`` is safe to store in a ``weights_only`` checkpoint
and to write as TOML/JSON beside a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

ACTIVATIONS = ("relu", "gelu", "silu", "tanh")


def check_int(name: str, value: Any, lo: int, hi: int | None = None) -> None:
    """ValueError naming ``name`` unless ``value`` is an int (not a bool) in [lo, hi] (hi None:
    no upper bound)."""
    if isinstance(value, int) and not isinstance(value, bool) and lo <= value:
        if hi is None or value <= hi:
            return
    bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
    raise ValueError(f"{name}={value!r} must be an integer {bound}")


LR_RANGE: tuple[float, float] = (0.0, 1.0)
"""Adam learning rates: (0, 1]."""
EXPLORATION_NOISE_RANGE: tuple[float, float] = (0.0, 10.0)
"""DDPG exploration std on the normalised action: [0, 10] (beyond, every action saturates)."""


def _check_range(name: str, value: float, lo: float, hi: float, *, lo_open: bool = False) -> None:
    ok = math.isfinite(value) and ((lo < value <= hi) if lo_open else (lo <= value <= hi))
    if not ok:
        bracket = "(" if lo_open else "["
        raise ValueError(f"{name}={value!r} must lie in {bracket}{lo}, {hi}]")


def _check_lr(name: str, value: float) -> None:
    _check_range(name, value, *LR_RANGE, lo_open=True)


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r} must be a finite number")


def _check_deadband(value: float) -> None:
    if not 0.0 <= value < 0.9:
        raise ValueError(f"action_deadband={value!r} must lie in [0, 0.9)")


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes and kind of the actor and critic networks (paper sections 3.1-3.2)."""

    network: Literal["attention", "mlp"] = "attention"
    """"attention": token encoder + one multi-head attention layer + residual MLP (the paper's
    network); "mlp": the residual MLP alone on the flat observation (Pendulum, benchmarks)."""
    d_model: int = 64
    """Width of every token after its type's linear projection (attention network only)."""
    n_heads: int = 4
    """Heads of the multi-head attention layer; must divide d_model."""
    n_res_blocks: int = 1
    """Residual blocks (LayerNorm -> Linear -> activation, plus skip) after the input layer."""
    hidden: int = 256
    """Width of the residual MLP (input layer, blocks)."""
    activation: str = "relu"
    """Nonlinearity of the MLP: one of relu, gelu, silu, tanh."""
    log_std_min: float = -5.0
    """Lower clamp of the Gaussian actor's log standard deviation (pre-tanh)."""
    log_std_max: float = 2.0
    """Upper clamp of the Gaussian actor's log standard deviation (pre-tanh)."""
    share_encoder: bool = False
    """SAC with the attention network: the actor reads the critic's encoder features (without
    gradient: only the critic loss trains the encoder, as in SAC-AE / DrQ) instead of owning an
    encoder. One update then runs the attention 3 times forward and once backward instead of
    5 and 2 (benchmarks/results/sac.md)."""

    def __post_init__(self) -> None:
        if self.network not in ("attention", "mlp"):
            raise ValueError(f"network={self.network!r} must be 'attention' or 'mlp'")
        check_int("d_model", self.d_model, 1)
        check_int("n_heads", self.n_heads, 1)
        if self.d_model % self.n_heads:
            raise ValueError(f"n_heads={self.n_heads} must divide d_model={self.d_model}")
        check_int("n_res_blocks", self.n_res_blocks, 0)
        check_int("hidden", self.hidden, 1)
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation={self.activation!r} must be one of {ACTIVATIONS}")
        if self.share_encoder and self.network != "attention":
            raise ValueError(
                f"share_encoder=True needs network='attention' (got network={self.network!r}): "
                "the MLP network has no encoder to share"
            )
        _check_finite("log_std_min", self.log_std_min)
        _check_finite("log_std_max", self.log_std_max)
        if not self.log_std_min < self.log_std_max:
            raise ValueError(
                f"log_std_min={self.log_std_min} must be < log_std_max={self.log_std_max}"
            )


@dataclass(frozen=True)
class SACConfig:
    """Soft Actor-Critic hyperparameters (Haarnoja et al. 2018b, table 1 defaults)."""

    net: NetworkConfig = field(default_factory=NetworkConfig)
    """Network kind and sizes, shared by actor and critics."""
    gamma: float = 0.995
    """Discount factor, in (0, 1] (docs/ARCHITECTURE.md: about 0.995 at 30-60 s decisions lets
    the agent see a transfer)."""
    tau: float = 0.005
    """Polyak factor of the target critics: theta_targ <- (1 - tau) theta_targ + tau theta."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor, in (0, 1]."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics (and their shared encoder), in (0, 1]."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log_alpha (the entropy temperature), in (0, 1]."""
    init_alpha: float = 0.2
    """Initial entropy temperature alpha (> 0; the trainer's value, Haarnoja et al. 2018b use 1)."""
    target_entropy: float | None = None
    """Target policy entropy; None means -|A| (Haarnoja et al. 2018b section 5)."""
    learn_alpha: bool = True
    """Tune alpha automatically (eq. 18 of Haarnoja et al. 2018b); False keeps init_alpha."""
    action_deadband: float = 0.0
    """Per-axis deadband of the thrust command, in [0, 0.9): |a_i| <= d gives no thrust, the
    rest maps linearly onto (0, 1] (``hybridorbit.policies.learned.sac.agent.deadband``). See
    TrainConfig."""

    def __post_init__(self) -> None:
        _check_deadband(self.action_deadband)
        _check_range("gamma", self.gamma, 0.0, 1.0, lo_open=True)
        _check_range("tau", self.tau, 0.0, 1.0, lo_open=True)
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
            _check_lr(name, getattr(self, name))
        _check_finite("init_alpha", self.init_alpha)
        if not self.init_alpha > 0.0:
            raise ValueError(f"init_alpha={self.init_alpha!r} must be finite and > 0")
        if self.target_entropy is not None:
            _check_finite("target_entropy", self.target_entropy)


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyperparameters (Lillicrap et al. 2015, with Gaussian exploration noise)."""

    net: NetworkConfig = field(default_factory=NetworkConfig)
    """Network kind and sizes, shared by actor and critic."""
    gamma: float = 0.99
    """Discount factor, in (0, 1]."""
    tau: float = 0.005
    """Polyak factor of the target actor and critic."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor, (0, 1] (Lillicrap et al. 2015 section 7: 1e-4)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic, (0, 1] (Lillicrap et al. 2015 section 7: 1e-3)."""
    exploration_noise: float = 0.1
    """Standard deviation of the Gaussian noise added to the normalised action when exploring,
    in [0, 10]."""
    action_deadband: float = 0.0
    """Per-axis deadband of the thrust command (as ``SACConfig.action_deadband``)."""

    def __post_init__(self) -> None:
        _check_deadband(self.action_deadband)
        _check_range("gamma", self.gamma, 0.0, 1.0, lo_open=True)
        _check_range("tau", self.tau, 0.0, 1.0, lo_open=True)
        for name in ("actor_lr", "critic_lr"):
            _check_lr(name, getattr(self, name))
        _check_range("exploration_noise", self.exploration_noise, *EXPLORATION_NOISE_RANGE)


@dataclass(frozen=True)
class TrainLoopConfig:
    """Settings of the generic off-policy training loop
    (``hybridorbit.training.sac.loop.train_off_policy``).

    The curriculum trainer (``hybridorbit.training.sac.trainer``, section ``loop`` of
    ``TrainConfig``) uses
    every field too, with one difference of meaning: there ``log_every_steps`` is the interval
    of train.csv's rows (and of the bar's postfix), not of a `logging` line."""

    total_steps: int = 100_000
    """Environment transitions to collect, summed over the vector env's sub-envs."""
    learning_starts: int = 1_000
    """Transitions collected with uniform random actions before the first gradient update."""
    utd_ratio: float = 1.0
    """Gradient updates per collected transition (update-to-data ratio), > 0."""
    batch_size: int = 256
    """Transitions per gradient update."""
    replay_capacity: int = 1_000_000
    """Replay buffer size in transitions."""
    num_threads: int = 1
    """torch intra-op threads (1 measured fastest on the 2-core machine: see SAC_API.md)."""
    flush_denormal: bool = True
    """Call torch.set_flush_denormal(True) before training."""
    progress: bool = False
    """Show a tqdm progress bar."""
    log_every_steps: int = 5_000
    """Log steps/s and the latest losses through `logging` every this many transitions."""

    def __post_init__(self) -> None:
        check_int("total_steps", self.total_steps, 1)
        check_int("learning_starts", self.learning_starts, 0)
        if not (math.isfinite(self.utd_ratio) and self.utd_ratio > 0.0):
            raise ValueError(f"utd_ratio={self.utd_ratio!r} must be finite and > 0")
        check_int("batch_size", self.batch_size, 1)
        check_int("replay_capacity", self.replay_capacity, 1)
        check_int("num_threads", self.num_threads, 1)
        check_int("log_every_steps", self.log_every_steps, 1)


DEMO_POLICIES = ("traditional", "classic", "lqr", "mpc")
"""Controllers that can serve as the expert (names of
``hybridorbit.closedloop.registry.build_policy``)."""


@dataclass(frozen=True)
class DemoConfig:
    """Expert demonstrations for SAC (``hybridorbit.training.sac.demonstrations``): a
    buffer of a classic
    controller's transitions mixed into every update batch, and a decaying behaviour-cloning
    term on its rows. ``demo_steps = 0`` (the default) uses none."""

    demo_policy: str = ""
    """Expert controller whose transitions seed the demonstration buffer ("" = none; one of
    ``DEMO_POLICIES``)."""
    demo_steps: int = 0
    """Demonstration transitions to collect before training, cycling through the stages the
    run trains on (start_stage onwards; start_stage alone when use_curriculum is False)."""
    demo_fraction: float = 0.25
    """Share of each update batch drawn from the demonstrations, in (0, 1)."""
    bc_weight: float = 0.0
    """Initial behaviour-cloning weight on the demonstration rows (relative to mean|Q|), >= 0."""
    bc_decay_steps: int = 0
    """Transitions over which bc_weight decays linearly to 0 (0 = constant)."""
    bc_pretrain_updates: int = 0
    """Behaviour-cloning updates of the actor alone before the first transition."""

    def __post_init__(self) -> None:
        for name in ("demo_steps", "bc_decay_steps", "bc_pretrain_updates"):
            check_int(name, getattr(self, name), 0)
        if self.demo_policy not in ("", *DEMO_POLICIES):
            raise ValueError(
                f"demo_policy={self.demo_policy!r} must be '' or one of {DEMO_POLICIES}"
            )
        if (self.demo_steps > 0) != (self.demo_policy != ""):
            raise ValueError("demo_policy and demo_steps: set both (or neither)")
        if not (math.isfinite(self.demo_fraction) and 0.0 < self.demo_fraction < 1.0):
            raise ValueError(f"demo_fraction={self.demo_fraction!r} must lie in (0, 1)")
        if not (math.isfinite(self.bc_weight) and self.bc_weight >= 0.0):
            raise ValueError(f"bc_weight={self.bc_weight!r} must be finite and >= 0")

    @property
    def enabled(self) -> bool:
        """True when the run collects demonstrations (``demo_steps > 0``)."""
        return self.demo_steps > 0
