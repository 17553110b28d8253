"""``TrainConfig``: every setting of one curriculum training run (``policies.sac.trainer``),
flat so that ``python -m hybridorbit.train --set key=value`` reaches each one, and the nested
agent / network / curriculum configs built from it.

One default per knob: a field that a nested config also has takes that config's default
(``gamma: float = SACConfig.gamma``), so the value is written once. Where the run's default
differs from the nested one it is written here and says why (``n_res_blocks``, and the DDPG
knobs, which the run shares with SAC's)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from policies.sac.config import DDPGConfig, NetworkConfig, SACConfig, TrainLoopConfig
from policies.sac.curriculum import CurriculumConfig

SEED_RANGE: tuple[int, int] = (0, 2**32 - 1)
"""Allowed master seeds (numpy seed sequences take non-negative integers)."""
EVAL_SEED_RANGE: tuple[int, int] = (0, 2**31 - 1)
"""Allowed validation base seeds (stage seeds add 1000 per stage and the mission index)."""


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of a training run (flat, so that ``--set key=value`` can reach each one)."""

    algo: Literal["sac", "ddpg"] = "sac"
    """Learning algorithm: "sac" (the paper's agent) or "ddpg" (its learned baseline)."""
    seed: int = 0
    """Master seed: network init, env resets, replay sampling, warm-up actions; [0, 2**32 - 1]."""
    total_steps: int = 200_000
    """Environment transitions to collect, summed over the sub-envs."""
    max_wall_s: float = 0.0
    """Stop (with a checkpoint) after this much wall time in seconds; 0 = no limit."""
    n_envs: int = 8
    """Sub-envs of the batched vector env (one numpy call steps all of them)."""
    utd_ratio: float = 0.5
    """Gradient updates per collected transition (update-to-data ratio)."""
    batch_size: int = TrainLoopConfig.batch_size
    """Transitions per gradient update."""
    learning_starts: int = 5_000
    """Transitions with uniform random actions before the first update."""
    replay_capacity: int = 500_000
    """Replay buffer size in transitions."""
    gamma: float = SACConfig.gamma
    """Discount (both algorithms; ``SACConfig.gamma``)."""
    tau: float = SACConfig.tau
    """Polyak factor of the target networks."""
    actor_lr: float = SACConfig.actor_lr
    """Adam learning rate of the actor."""
    critic_lr: float = SACConfig.critic_lr
    """Adam learning rate of the critic(s)."""
    alpha_lr: float = SACConfig.alpha_lr
    """Adam learning rate of log_alpha (SAC)."""
    init_alpha: float = SACConfig.init_alpha
    """Initial entropy temperature (SAC)."""
    target_entropy: float = -3.0
    """Target policy entropy (SAC; -|A| = -3 for RTN thrust: what ``SACConfig``'s None means
    for 3 axes, written out so that config.json states it)."""
    exploration_noise: float = 0.2
    """Gaussian exploration noise std on the normalised action (DDPG), [0, 10]. The run's DDPG
    shares gamma, tau and the learning rates with SAC's, so ``DDPGConfig``'s own defaults
    (Lillicrap et al.'s, for direct use) do not apply here."""
    network: Literal["attention", "mlp"] = NetworkConfig.network
    """Network kind (attention = the paper's token network)."""
    d_model: int = NetworkConfig.d_model
    """Token width of the attention encoder."""
    n_heads: int = NetworkConfig.n_heads
    """Attention heads (divides d_model)."""
    hidden: int = NetworkConfig.hidden
    """Width of the residual MLP heads."""
    n_res_blocks: int = 2
    """Residual blocks per head (``NetworkConfig``'s default is 1, which the hybrid planner's
    trainer relies on; both presets set 1)."""
    share_encoder: bool = NetworkConfig.share_encoder
    """The actor reads the critic's attention encoder (detached) instead of owning one
    (``NetworkConfig.share_encoder``: 3 attention passes forward and 1 backward per update
    instead of 5 and 2)."""
    curriculum: bool = True
    """Train through the 3-stage curriculum; False trains on ``start_stage`` only."""
    start_stage: int = CurriculumConfig.start_stage
    """First curriculum stage (1 maintenance, 2 + transfer, 3 + avoidance)."""
    n_stages: int = CurriculumConfig.n_stages
    """Number of curriculum stages."""
    promote_success: float = CurriculumConfig.promote_success
    """Validation success rate above which a stage is promoted."""
    min_steps_per_stage: int = CurriculumConfig.min_steps_per_stage
    """Transitions a stage must last at least."""
    max_steps_per_stage: int = CurriculumConfig.max_steps_per_stage
    """Force promotion after this many transitions in a stage (0 = never)."""
    eval_every_steps: int = CurriculumConfig.eval_every_steps
    """Transitions between validation batches."""
    eval_episodes: int = CurriculumConfig.eval_episodes
    """Missions per validation batch (deterministic policy, fixed seeds)."""
    eval_seed: int = CurriculumConfig.eval_seed
    """Base seed of the validation missions, [0, 2**31 - 1]."""
    dt_s: float = 0.0
    """Decision period of the env [s]; 0 = the env's default (EnvConfig.dt_s)."""
    reward_scale: float = 1.0
    """Factor on every reward before it is stored (SAC's Q scale vs the entropy term)."""
    init_from: str = ""
    """Start the networks from this checkpoint's weights (a warm start, not a resume); the file
    must exist when the config is made. Every float field must be finite; learning rates lie in
    (0, 1]."""
    filter: bool = False
    """Train behind the safety filter (the filtered action is stored in the replay)."""
    domain_randomisation: bool = False
    """Draw every training-pool mission's truth model, actuator errors, observation noise and
    debris count (``hybridorbit.mission.randomisation``); validation missions stay nominal."""
    intervention_penalty: float = 0.0
    """Reward penalty per unit |a_filtered - a|^2 of the filter's intervention."""
    checkpoint_every_steps: int = 50_000
    """Transitions between checkpoints (each one is a sync point: see the module docstring)."""
    save_replay: bool = True
    """Store the replay buffer in the checkpoint (needed for an exact resume)."""
    log_every_steps: int = TrainLoopConfig.log_every_steps
    """Transitions between rows of train.csv (losses, alpha, steps/s)."""
    num_threads: int = TrainLoopConfig.num_threads
    """torch intra-op threads (1 measured fastest for batch-256 steps on 2 cores)."""
    progress: bool = True
    """Show the tqdm bar (episode return, success, Delta-v, stage)."""
    test_eval: bool = True
    """Evaluate the final policy on the scenario set ``test`` and write eval_test.json."""
    figure: bool = True
    """Write figure 4.1 (fig_training.png) into the run folder at the end."""
    tolerance_scales: tuple[float, ...] = ()
    """Transfer-tolerance factors per curriculum stage, each in [1, 100] (missing stages 1):
    stage k trains and validates with every transfer tolerance (a, e, i) times s_k, so a
    learner that cannot yet circularise still earns the bonus; the test-set evaluation always
    uses the true tolerances. () = 1 everywhere. Needs an env with ``set_tolerance_scale``."""
    reward: dict[str, float] = dataclasses.field(default_factory=dict)
    """Reward weight overrides of the mission env, ``hybridorbit.mission.RewardConfig`` field ->
    value (e.g. {"fuel_eta": 0.25}); {} = the defaults. The env checks names and ranges."""
    action_deadband: float = SACConfig.action_deadband
    """Per-axis deadband of the thrust command in [0, 0.9): raw actions with |a_i| <= d give no
    thrust on axis i (``policies.sac.agent.deadband``); the replay stores raw actions, the env
    gets the command. Stored in the agent's config, so deployment applies the same map."""
    demo_policy: str = ""
    """Expert controller whose transitions seed a demonstration buffer ("" = none; one of
    traditional, classic, lqr, mpc). SAC only; see ``policies.sac.demonstrations``."""
    demo_steps: int = 0
    """Demonstration transitions to collect before training (cycling through every stage)."""
    demo_fraction: float = 0.25
    """Share of each update batch drawn from the demonstrations, in (0, 1)."""
    bc_weight: float = 0.0
    """Initial behaviour-cloning weight on the demonstration rows (relative to mean|Q|)."""
    bc_decay_steps: int = 0
    """Transitions over which bc_weight decays linearly to 0 (0 = constant)."""
    bc_pretrain_updates: int = 0
    """Behaviour-cloning updates of the actor alone before the first transition."""

    def __post_init__(self) -> None:
        if self.algo not in ("sac", "ddpg"):
            raise ValueError(f"algo={self.algo!r} must be 'sac' or 'ddpg'")
        for name in (
            "total_steps",
            "n_envs",
            "batch_size",
            "replay_capacity",
            "checkpoint_every_steps",
            "log_every_steps",
            "num_threads",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name}={value!r} must be an integer >= 1")
        if not isinstance(self.learning_starts, int) or self.learning_starts < 0:
            raise ValueError(f"learning_starts={self.learning_starts!r} must be an integer >= 0")
        # NaN and inf first: every range test below is a comparison, and NaN passes "not < 0".
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == "float" and not math.isfinite(value):
                raise ValueError(f"{f.name}={value!r} must be a finite number")
        for name, (lo, hi) in (("seed", SEED_RANGE), ("eval_seed", EVAL_SEED_RANGE)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
                raise ValueError(f"{name}={value!r} must be an integer in [{lo}, {hi}]")
        if self.max_wall_s < 0:
            raise ValueError(f"max_wall_s={self.max_wall_s!r} must be >= 0 (0 = no limit)")
        if not self.utd_ratio > 0:
            raise ValueError(f"utd_ratio={self.utd_ratio!r} must be > 0")
        if not self.reward_scale > 0:
            raise ValueError(f"reward_scale={self.reward_scale!r} must be > 0")
        if self.dt_s < 0:
            raise ValueError(f"dt_s={self.dt_s!r} must be >= 0 (0 = env default)")
        if self.intervention_penalty < 0:
            raise ValueError(f"intervention_penalty={self.intervention_penalty!r} must be >= 0")
        # Both algorithms' own fields, whichever algo runs: a bad value must not wait for the
        # day someone switches algo to surface (agent_config below builds only one of them).
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise ValueError(f"{name}={value!r} must lie in (0, 1]")
        if not self.init_alpha > 0:
            raise ValueError(f"init_alpha={self.init_alpha!r} must be > 0")
        if not 0.0 <= self.exploration_noise <= 10.0:
            raise ValueError(f"exploration_noise={self.exploration_noise!r} must lie in [0, 10]")
        if self.init_from and not Path(self.init_from).is_file():
            # Checked here, not when the trainer starts: by then the run folder is written.
            raise ValueError(f"init_from={self.init_from!r}: no such checkpoint file")
        self._check_demonstrations()
        self._check_tolerance_scales()
        if not isinstance(self.reward, dict) or not all(
            isinstance(k, str) and isinstance(v, float) for k, v in self.reward.items()
        ):
            raise ValueError(f"reward={self.reward!r} must map RewardConfig field names to floats")
        # The nested configs validate the rest (gamma, lrs, sizes, thresholds).
        self.agent_config()
        self.curriculum_config()

    def _check_demonstrations(self) -> None:
        from policies.sac.demonstrations import DEMO_POLICIES

        for name in ("demo_steps", "bc_decay_steps", "bc_pretrain_updates"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name}={value!r} must be an integer >= 0")
        if self.demo_policy not in ("", *DEMO_POLICIES):
            raise ValueError(
                f"demo_policy={self.demo_policy!r} must be '' or one of {DEMO_POLICIES}"
            )
        if (self.demo_steps > 0) != (self.demo_policy != ""):
            raise ValueError("demo_policy and demo_steps: set both (or neither)")
        if self.demo_steps > 0 and self.algo != "sac":
            raise ValueError(f"demo_steps={self.demo_steps}: demonstrations need algo='sac'")
        if not 0.0 < self.demo_fraction < 1.0:
            raise ValueError(f"demo_fraction={self.demo_fraction!r} must lie in (0, 1)")
        if not (math.isfinite(self.bc_weight) and self.bc_weight >= 0.0):
            raise ValueError(f"bc_weight={self.bc_weight!r} must be finite and >= 0")

    def _check_tolerance_scales(self) -> None:
        scales = self.tolerance_scales
        if not isinstance(scales, tuple) or not all(isinstance(v, float) for v in scales):
            raise ValueError(f"tolerance_scales={scales!r} must be a tuple of floats in [1, 100]")
        for value in scales:
            if not 1.0 <= value <= 100.0:  # also refuses NaN
                raise ValueError(f"tolerance_scales={scales!r}: {value!r} must lie in [1, 100]")
        if len(scales) > self.n_stages:
            raise ValueError(
                f"tolerance_scales={scales!r}: at most n_stages={self.n_stages} values"
            )

    def tolerance_scale(self, stage: int) -> float:
        """The transfer-tolerance factor of curriculum ``stage`` (``tolerance_scales``)."""
        return self.tolerance_scales[stage - 1] if stage <= len(self.tolerance_scales) else 1.0

    def network_config(self) -> NetworkConfig:
        """The actor/critic network settings."""
        return NetworkConfig(
            network=self.network,
            d_model=self.d_model,
            n_heads=self.n_heads,
            n_res_blocks=self.n_res_blocks,
            hidden=self.hidden,
            share_encoder=self.share_encoder,
        )

    def agent_config(self) -> SACConfig | DDPGConfig:
        """The agent's hyperparameters for ``algo``."""
        shared: dict[str, Any] = {
            "net": self.network_config(),
            "gamma": self.gamma,
            "tau": self.tau,
            "actor_lr": self.actor_lr,
            "critic_lr": self.critic_lr,
            "action_deadband": self.action_deadband,
        }
        if self.algo == "ddpg":
            return DDPGConfig(**shared, exploration_noise=self.exploration_noise)
        return SACConfig(
            **shared,
            alpha_lr=self.alpha_lr,
            init_alpha=self.init_alpha,
            target_entropy=self.target_entropy,
        )

    def curriculum_config(self) -> CurriculumConfig:
        """The curriculum settings (a single stage when ``curriculum`` is False)."""
        return CurriculumConfig(
            n_stages=self.n_stages if self.curriculum else self.start_stage,
            start_stage=self.start_stage,
            promote_success=self.promote_success,
            min_steps_per_stage=self.min_steps_per_stage,
            max_steps_per_stage=self.max_steps_per_stage,
            eval_every_steps=self.eval_every_steps,
            eval_episodes=self.eval_episodes,
            eval_seed=self.eval_seed,
        )
