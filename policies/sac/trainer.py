"""Curriculum training of SAC / DDPG on a batched vector env, with exact checkpoint/resume.

The trainer owns the loop (collect, store, update, validate, checkpoint); what the env is comes
from an ``EnvProvider`` (the CLI builds one around ``hybridorbit.mission``), so this module needs
neither the mission package nor the safety filter.

Exact resume. A checkpoint is a *sync point*: at every checkpoint (and at every curriculum
promotion) the episodes in flight are cut (their transitions are already stored with
``terminated = 0``, so the critic bootstraps through the cut exactly as through a time limit;
the cut episodes are not logged as episodes) and all sub-envs are reset with a seed derived from
``(seed, segment)``. The checkpoint then holds everything the loop state depends on: networks,
optimisers, log_alpha, the agent's torch generator, the numpy generator (warm-up actions, replay
sampling), the update budget, the counters, the curriculum and the replay buffer. A run resumed
from the checkpoint at step x therefore repeats the uninterrupted run after x number for number,
without needing the env to serialise its internal state.

Autoreset: NEXT_STEP (gymnasium's default) and SAME_STEP are handled as in
``policies.sac.training``: the NEXT_STEP reset step is never stored; in SAME_STEP mode the real
final observation comes from ``info["final_obs"]``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import signal
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from policies.sac.agent import SAC, OffPolicyAgent, inverse_deadband
from policies.sac.config import DDPGConfig, NetworkConfig, SACConfig
from policies.sac.curriculum import Curriculum, CurriculumConfig, StageDecision
from policies.sac.demonstrations import bc_weight_at
from policies.sac.networks import LayoutLike
from policies.sac.replay import ReplayBatch, ReplayBuffer
from policies.torch_utils import configure_torch

logger = logging.getLogger(__name__)

TRAINER_FORMAT = "hybridorbit-trainer-v1"

BC_LOG_STD_TARGET = math.log(0.1)
"""Pre-tanh std the cloned actor starts from: 3 axes at std 0.1 have entropy -2.6, next to the
target entropy -3, so the temperature need not first undo a unit-std exploration."""
SEED_RANGE: tuple[int, int] = (0, 2**32 - 1)
"""Allowed master seeds (numpy seed sequences take non-negative integers)."""
EVAL_SEED_RANGE: tuple[int, int] = (0, 2**31 - 1)
"""Allowed validation base seeds (stage seeds add 1000 per stage and the mission index)."""


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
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
    batch_size: int = 256
    """Transitions per gradient update."""
    learning_starts: int = 5_000
    """Transitions with uniform random actions before the first update."""
    replay_capacity: int = 500_000
    """Replay buffer size in transitions."""
    gamma: float = 0.995
    """Discount (docs/ARCHITECTURE.md: about 0.995 at 30-60 s decisions lets the agent see a
    transfer)."""
    tau: float = 0.005
    """Polyak factor of the target networks."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic(s)."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log_alpha (SAC)."""
    init_alpha: float = 0.2
    """Initial entropy temperature (SAC)."""
    target_entropy: float = -3.0
    """Target policy entropy (SAC; -|A| = -3 for RTN thrust)."""
    exploration_noise: float = 0.2
    """Gaussian exploration noise std on the normalised action (DDPG), [0, 10]."""
    network: Literal["attention", "mlp"] = "attention"
    """Network kind (attention = the paper's token network)."""
    d_model: int = 64
    """Token width of the attention encoder."""
    n_heads: int = 4
    """Attention heads (divides d_model)."""
    hidden: int = 256
    """Width of the residual MLP heads."""
    n_res_blocks: int = 2
    """Residual blocks per head."""
    share_encoder: bool = False
    """The actor reads the critic's attention encoder (detached) instead of owning one
    (``NetworkConfig.share_encoder``: 3 attention passes forward and 1 backward per update
    instead of 5 and 2)."""
    curriculum: bool = True
    """Train through the 3-stage curriculum; False trains on ``start_stage`` only."""
    start_stage: int = 1
    """First curriculum stage (1 maintenance, 2 + transfer, 3 + avoidance)."""
    n_stages: int = 3
    """Number of curriculum stages."""
    promote_success: float = 0.7
    """Validation success rate above which a stage is promoted."""
    min_steps_per_stage: int = 20_000
    """Transitions a stage must last at least."""
    max_steps_per_stage: int = 0
    """Force promotion after this many transitions in a stage (0 = never)."""
    eval_every_steps: int = 10_000
    """Transitions between validation batches."""
    eval_episodes: int = 16
    """Missions per validation batch (deterministic policy, fixed seeds)."""
    eval_seed: int = 900_000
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
    log_every_steps: int = 5_000
    """Transitions between rows of train.csv (losses, alpha, steps/s)."""
    num_threads: int = 1
    """torch intra-op threads (1 measured fastest for batch-256 steps on 2 cores)."""
    progress: bool = True
    """Show the tqdm bar (episode return, success, Delta-v, stage)."""
    test_eval: bool = True
    """Evaluate the final policy on the scenario set ``test`` and write eval_test.json."""
    figure: bool = True
    """Write figure 4.1 (fig_training.png) into the run folder at the end."""
    tolerance_scales: str = ""
    """Transfer-tolerance factors per curriculum stage, "s1,s2,s3" in [1, 100] (missing stages
    1): stage k trains and validates with every transfer tolerance (a, e, i) times s_k, so a
    learner that cannot yet circularise still earns the bonus; the test-set evaluation always
    uses the true tolerances. "" = 1 everywhere. Needs an env with ``set_tolerance_scale``."""
    reward: str = ""
    """Reward weight overrides of the mission env, "name=value,name=value" over
    ``hybridorbit.mission.RewardConfig`` fields (e.g. "fuel_eta=0.25"); "" = the defaults."""
    action_deadband: float = 0.0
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
        reward_overrides(self.reward)
        self.tolerance_scale(1)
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

    def tolerance_scale(self, stage: int) -> float:
        """The transfer-tolerance factor of curriculum ``stage`` (``tolerance_scales``)."""
        scales: list[float] = []
        for item in filter(None, (p.strip() for p in self.tolerance_scales.split(","))):
            try:
                value = float(item)
            except ValueError:
                value = math.nan
            if not 1.0 <= value <= 100.0:
                raise ValueError(
                    f"tolerance_scales={self.tolerance_scales!r}: {item!r} must be a number in "
                    "[1, 100]"
                )
            scales.append(value)
        if len(scales) > self.n_stages:
            raise ValueError(
                f"tolerance_scales={self.tolerance_scales!r}: at most n_stages={self.n_stages} "
                "values"
            )
        return scales[stage - 1] if stage <= len(scales) else 1.0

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
        net = self.network_config()
        if self.algo == "ddpg":
            return DDPGConfig(
                net=net,
                gamma=self.gamma,
                tau=self.tau,
                actor_lr=self.actor_lr,
                critic_lr=self.critic_lr,
                exploration_noise=self.exploration_noise,
                action_deadband=self.action_deadband,
            )
        return SACConfig(
            net=net,
            gamma=self.gamma,
            tau=self.tau,
            actor_lr=self.actor_lr,
            critic_lr=self.critic_lr,
            alpha_lr=self.alpha_lr,
            init_alpha=self.init_alpha,
            target_entropy=self.target_entropy,
            action_deadband=self.action_deadband,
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


def reward_overrides(text: str) -> dict[str, float]:
    """Parse ``TrainConfig.reward`` ("name=value,..."); the env checks names and ranges."""
    out: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"reward={text!r}: {item!r} must look like name=number") from None
    return out


# ---------------------------------------------------------------------------------------------
# what the trainer needs from the env side
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeMetrics:
    """Mission outcome of one finished episode, read from the env's final info."""

    dv_mps: float
    """Total Delta-v spent [m/s]."""
    success: bool
    """Mission success (every task met, no collision, within deadlines)."""
    reason: str
    """Why it ended (e.g. 'success', 'collision', 'deadline', 'time-limit')."""


class EnvProvider(Protocol):
    """Builds the vector envs of a curriculum stage and reads mission outcomes from infos."""

    @property
    def layout(self) -> LayoutLike:
        """Observation layout of every env this provider builds."""
        ...

    def make_env(self, stage: int | str, n_envs: int, *, train: bool) -> gym.vector.VectorEnv:
        """Training vector env over stage ``stage`` (1..3), or a named scenario set (e.g.
        "test": one mission per member, ``n_envs`` <= 0 = the set's size)."""
        ...

    def make_validation_env(self, stage: int, seeds: Sequence[int]) -> gym.vector.VectorEnv:
        """One member per seed, each running the fixed validation mission of that seed."""
        ...

    def metrics(self, info: dict[str, Any]) -> EpisodeMetrics:
        """Outcome of an episode from its sub-env's final info dict."""
        ...

    def applied_action(self, info: dict[str, Any], action: np.ndarray) -> np.ndarray:
        """The normalised actions the env really applied (N, A) (== action without a filter)."""
        ...

    def set_policy(self, fn: Any) -> None:
        """Give set-valued envs (the test set) a chance to see the policy; may do nothing."""
        ...


def build_agent(cfg: TrainConfig, layout: LayoutLike, act_dim: int = 3) -> OffPolicyAgent:
    """A fresh SAC or DDPG agent for ``cfg``."""
    if cfg.algo == "ddpg":
        from policies.ddpg import DDPG

        ddpg_cfg = cfg.agent_config()
        assert isinstance(ddpg_cfg, DDPGConfig)
        return DDPG(layout, act_dim, ddpg_cfg, seed=cfg.seed)
    sac_cfg = cfg.agent_config()
    assert isinstance(sac_cfg, SACConfig)
    return SAC(layout, act_dim, sac_cfg, seed=cfg.seed)


def apply_tolerance_scale(env: Any, scale: float) -> None:
    """Multiply the transfer tolerances of ``env``'s missions by ``scale`` (``tolerance_scales``);
    1 leaves any env alone, another factor needs ``env.set_tolerance_scale``."""
    if scale == 1.0:
        return
    setter = getattr(env, "set_tolerance_scale", None)
    if setter is None:
        raise ValueError("tolerance_scales: this env has no set_tolerance_scale")
    setter(scale)


def agent_class(algo: str) -> type[OffPolicyAgent]:
    """The agent class stored under ``algo`` in checkpoints."""
    if algo == "ddpg":
        from policies.ddpg import DDPG

        return DDPG
    if algo == "sac":
        return SAC
    raise ValueError(f"algo={algo!r} must be 'sac' or 'ddpg'")


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def autoreset_mode(env: gym.vector.VectorEnv) -> AutoresetMode:
    """The vector env's declared autoreset mode (gymnasium's default NEXT_STEP if undeclared)."""
    mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    return mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)


def sub_info(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s entries of a batched vector-env info dict (``_key`` masks respected)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info.get("_" + key)
        if mask is not None and not bool(np.asarray(mask)[i]):
            continue
        if isinstance(value, dict):
            out[key] = sub_info(value, i)
        else:
            try:
                out[key] = value[i]
            except (TypeError, IndexError, KeyError):
                out[key] = value
    return out


def episode_info(info: dict[str, Any], i: int, mode: AutoresetMode) -> dict[str, Any]:
    """Sub-env ``i``'s info at the end of its episode: the step's entries (e.g. "reason"),
    updated with ``final_info`` in SAME_STEP mode (episode sums)."""
    out = sub_info({k: v for k, v in info.items() if k not in ("final_info", "final_obs")}, i)
    if mode is AutoresetMode.SAME_STEP and "final_info" in info:
        out.update(sub_info(info["final_info"], i))
    return out


def scale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map a normalised action in [-1, 1] to the Box [low, high] (affine, per axis)."""
    return (low + 0.5 * (np.asarray(action) + 1.0) * (high - low)).astype(np.float32)


@dataclass
class EpisodeRecord:
    """One evaluated or trained episode."""

    episode_return: float
    length: int
    dv_mps: float
    success: bool
    reason: str
    seed: int | None = None


def run_episodes(
    env: gym.vector.VectorEnv,
    provider: EnvProvider,
    act: Any,
    seeds: Sequence[int] | None,
    n_episodes: int | None = None,
) -> list[EpisodeRecord]:
    """Run the first episode of every sub-env of ``env`` with the action function ``act``.

    :param act: obs (N, D) float32 -> normalised actions (N, A).
    :param seeds: one reset seed per sub-env (fixed validation missions), or None for a set env
        that defines its own missions.
    :param n_episodes: number of sub-envs whose first episode counts (default: all).
    """
    n = env.num_envs if n_episodes is None else n_episodes
    space = env.single_action_space
    assert isinstance(space, gym.spaces.Box)
    low, high = space.low.astype(np.float32), space.high.astype(np.float32)
    mode = autoreset_mode(env)
    obs, _ = env.reset(seed=list(seeds) if seeds is not None else None)  # type: ignore[arg-type]
    active = np.ones(env.num_envs, dtype=bool)
    active[n:] = False
    ret = np.zeros(env.num_envs)
    length = np.zeros(env.num_envs, dtype=np.int64)
    out: list[EpisodeRecord | None] = [None] * env.num_envs
    while active.any():
        a = np.asarray(act(np.asarray(obs, dtype=np.float32)), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(scale_action(a, low, high))
        done = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        ret[active] += np.asarray(reward)[active]
        length[active] += 1
        for i in np.flatnonzero(done & active):
            m = provider.metrics(episode_info(info, int(i), mode))
            out[i] = EpisodeRecord(
                float(ret[i]),
                int(length[i]),
                m.dv_mps,
                m.success,
                m.reason,
                None if seeds is None else int(seeds[int(i)]),
            )
            active[i] = False
    return [r for r in out[:n] if r is not None]


def summarise(records: Sequence[EpisodeRecord]) -> dict[str, float]:
    """Success rate and Delta-v statistics of evaluated episodes."""
    if not records:
        return {"episodes": 0, "success_rate": math.nan, "dv_mean_mps": math.nan}
    dv = np.array([r.dv_mps for r in records])
    ret = np.array([r.episode_return for r in records])
    succ = np.array([r.success for r in records], dtype=float)
    dv_succ = dv[succ > 0]
    return {
        "episodes": len(records),
        "success_rate": float(succ.mean()),
        "dv_mean_mps": float(dv.mean()),
        "dv_std_mps": float(dv.std()),
        "dv_success_mean_mps": float(dv_succ.mean()) if dv_succ.size else math.nan,
        "dv_success_std_mps": float(dv_succ.std()) if dv_succ.size else math.nan,
        "return_mean": float(ret.mean()),
        "length_mean": float(np.mean([r.length for r in records])),
    }


class CsvLog:
    """Append-only CSV with a fixed header; on resume, rows beyond the checkpoint are dropped."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        new = not path.exists()
        self._f = open(path, "a", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=self.columns, extrasaction="ignore")
        if new:
            self._w.writeheader()
            self._f.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow({k: _fmt(v) for k, v in row.items()})

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()

    @staticmethod
    def truncate_after(path: Path, step: int, column: str = "step") -> None:
        """Keep the header and the rows whose ``column`` is <= ``step`` (rows logged after a
        checkpoint go)."""
        if not path.exists():
            return
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            return
        header, body = rows[0], rows[1:]
        col = header.index(column)
        keep = [r for r in body if r and int(float(r[col])) <= step]
        tmp = path.with_suffix(path.suffix + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(keep)
        os.replace(tmp, path)


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (np.floating, torch.Tensor)):
        return f"{float(v):.6g}"
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    return v


EPISODE_COLUMNS = (
    "step",
    "episode",
    "stage",
    "env",
    "return",
    "length",
    "dv",
    "success",
    "reason",
)
TRAIN_COLUMNS = (
    "step",
    "updates",
    "episodes",
    "stage",
    "critic_loss",
    "actor_loss",
    "alpha",
    "alpha_loss",
    "entropy",
    "q_mean",
    "bc_loss",
    "steps_per_s",
    "updates_per_s",
    "wall_s",
    "ret_recent",
    "succ_recent",
    "dv_recent",
)
EVAL_COLUMNS = (
    "step",
    "stage",
    "success_rate",
    "dv_mean",
    "return_mean",
    "steps_in_stage",
    "promoted",
    "new_stage",
    "reason",
)


# ---------------------------------------------------------------------------------------------
# the trainer
# ---------------------------------------------------------------------------------------------
@dataclass
class TrainSummary:
    """What ``Trainer.train`` returns (also written to summary.json)."""

    steps: int
    updates: int
    episodes: int
    stage: int
    wall_s: float
    steps_per_s: float
    updates_per_s: float
    stopped: str
    validation: dict[str, float] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)


class Trainer:
    """Collect - update - validate - checkpoint loop of one run (see the module docstring).

    :param cfg: resolved settings.
    :param provider: builds the envs and reads the mission outcomes.
    :param run_dir: the run folder (checkpoint.pt, best.pt, *.csv).
    :param agent: an agent to continue (resume) or None for a fresh one.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        provider: EnvProvider,
        run_dir: str | os.PathLike[str],
    ) -> None:
        self.cfg = cfg
        self.provider = provider
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        configure_torch(cfg.num_threads, flush_denormal=True)
        self.agent = build_agent(cfg, provider.layout)
        if cfg.init_from:
            warm, _ = agent_class(cfg.algo).load(cfg.init_from, layout=provider.layout)
            self.agent.load_state_dict(warm.state_dict())
            logger.info("networks initialised from %s", cfg.init_from)
        self.replay = ReplayBuffer(cfg.replay_capacity, self.agent.obs_dim, self.agent.act_dim)
        self.demos: ReplayBuffer | None = None
        self.demo_summary: dict[str, float] = {}
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
        self.curriculum = Curriculum(cfg.curriculum_config())
        self.steps = 0
        self.updates = 0
        self.episodes = 0
        self.segment = 0
        self.budget = 0.0
        self.wall_s = 0.0
        self.best_score: float = -math.inf
        self.last_validation: dict[str, float] = {}
        self._stop_requested = False
        self._env: gym.vector.VectorEnv | None = None
        self._env_stage = -1

    # -- checkpoints --------------------------------------------------------------------------
    def _trainer_state(self, with_replay: bool) -> dict[str, Any]:
        state: dict[str, Any] = {
            "format": TRAINER_FORMAT,
            "steps": self.steps,
            "updates": self.updates,
            "episodes": self.episodes,
            "segment": self.segment,
            "budget": self.budget,
            "wall_s": self.wall_s,
            "best_score": self.best_score,
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "curriculum": self.curriculum.state_dict(),
            "train_config": dataclasses.asdict(self.cfg),
            "last_validation": dict(self.last_validation),
            "demo_summary": dict(self.demo_summary),
        }
        if with_replay:
            state["replay"] = self.replay.state_dict()
            if self.demos is not None:
                state["demos"] = self.demos.state_dict()
        return state

    def save_checkpoint(self, path: Path | None = None) -> Path:
        """Atomically write the full training state (replay if ``save_replay``)."""
        path = path or self.run_dir / "checkpoint.pt"
        return self.agent.save(path, extra={"trainer": self._trainer_state(self.cfg.save_replay)})

    def save_policy(self, path: Path) -> Path:
        """Atomically write a policy-only checkpoint (agent + counters, no replay)."""
        return self.agent.save(path, extra={"trainer": self._trainer_state(False)})

    def load_checkpoint(self, path: str | os.PathLike[str]) -> None:
        """Restore ``save_checkpoint``'s state (layout checked against the provider's)."""
        cls = agent_class(self.cfg.algo)
        agent, extra = cls.load(path, layout=self.provider.layout)
        state = extra.get("trainer")
        if not state or state.get("format") != TRAINER_FORMAT:
            raise ValueError(f"{path}: not a trainer checkpoint (no extra['trainer'])")
        self.agent = agent
        self.steps = int(state["steps"])
        self.updates = int(state["updates"])
        self.episodes = int(state["episodes"])
        self.segment = int(state["segment"])
        self.budget = float(state["budget"])
        self.wall_s = float(state["wall_s"])
        self.best_score = float(state["best_score"])
        self.last_validation = dict(state.get("last_validation", {}))
        self.rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        self.curriculum.load_state_dict(state["curriculum"])
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
        else:
            logger.warning("%s holds no replay buffer: resume is not exact", path)
        self.demo_summary = dict(state.get("demo_summary", {}))
        if "demos" in state:
            demos = state["demos"]
            size = int(demos["capacity"])
            self.demos = ReplayBuffer(size, self.agent.obs_dim, self.agent.act_dim)
            self.demos.load_state_dict(demos)
        for name in ("episodes.csv", "train.csv", "eval.csv"):
            CsvLog.truncate_after(self.run_dir / name, self.steps)

    # -- envs -----------------------------------------------------------------------------------
    def _segment_seed(self) -> int:
        return int(np.random.SeedSequence([self.cfg.seed, 2, self.segment]).generate_state(1)[0])

    def _start_segment(self) -> np.ndarray:
        """Sync point: (re)build the env for the current stage if needed and reset every sub-env."""
        stage = self.curriculum.stage
        if self._env is None or self._env_stage != stage:
            if self._env is not None:
                self._env.close()
            self._env = self.provider.make_env(stage, self.cfg.n_envs, train=True)
            self._apply_tolerance(self._env, stage)
            self._env_stage = stage
        obs, _ = self._env.reset(seed=self._segment_seed())
        return np.asarray(obs, dtype=np.float32)

    # -- demonstrations -------------------------------------------------------------------------
    def _prepare_demonstrations(self) -> None:
        """Collect the expert buffer (deterministic in the seed) and pretrain the actor on it.

        On a resume from a checkpoint with a replay the buffer comes from the checkpoint; the
        pretraining runs only in a fresh run (no update yet).
        """
        cfg = self.cfg
        if cfg.demo_steps <= 0:
            return
        if self.demos is None:
            from policies.sac.demonstrations import collect_demonstrations

            env_config = getattr(self.provider, "env_config", None)
            if env_config is None:
                raise ValueError("demo_steps: demonstrations need the mission env provider")
            expert = getattr(self.provider, "demo_policy", None)
            if expert is None:
                raise ValueError("demo_steps: the env provider cannot build an expert policy")
            self.demos, self.demo_summary = collect_demonstrations(
                expert(cfg.demo_policy),
                cfg.demo_steps,
                stages=list(range(1, cfg.n_stages + 1)),
                seed=cfg.seed,
                env_config=env_config,
                progress=cfg.progress,
                action_deadband=cfg.action_deadband,
            )
        if self.updates == 0 and cfg.bc_pretrain_updates > 0:
            assert isinstance(self.agent, SAC)
            for _ in range(cfg.bc_pretrain_updates):
                b = self.demos.sample(cfg.batch_size, self.rng)
                loss = self.agent.pretrain_actor(b.obs, b.action, BC_LOG_STD_TARGET)
            logger.info("actor pretrained on demonstrations: bc loss %.4f", float(loss))

    def _sample_batch(self) -> tuple[ReplayBatch, int]:
        """An update batch: online transitions, then ``demo_fraction`` of demonstrations."""
        cfg = self.cfg
        if self.demos is None:
            return self.replay.sample(cfg.batch_size, self.rng), 0
        n_demo = max(1, round(cfg.batch_size * cfg.demo_fraction))
        online = self.replay.sample(cfg.batch_size - n_demo, self.rng)
        demo = self.demos.sample(n_demo, self.rng)
        parts = (np.concatenate([a, b]) for a, b in zip(online, demo, strict=True))
        return ReplayBatch(*parts), n_demo

    def _apply_tolerance(self, env: Any, stage: int) -> None:
        apply_tolerance_scale(env, self.cfg.tolerance_scale(stage))

    # -- validation -----------------------------------------------------------------------------
    def validate(self, stage: int | None = None) -> dict[str, float]:
        """Deterministic policy on the stage's fixed validation missions."""
        stage = self.curriculum.stage if stage is None else stage
        seeds = self.curriculum.config.validation_seeds(stage)
        env = self.provider.make_validation_env(stage, seeds)
        self._apply_tolerance(env, stage)
        try:
            records = run_episodes(env, self.provider, self._act_det, seeds)
        finally:
            env.close()
        return summarise(records)

    def _act_det(self, obs: np.ndarray) -> np.ndarray:
        return self.agent.act(obs, deterministic=True)

    # -- the loop -------------------------------------------------------------------------------
    def request_stop(self, *_: Any) -> None:
        """Ask the loop to checkpoint and stop after the current vector step (signal-safe)."""
        self._stop_requested = True

    def train(self) -> TrainSummary:
        """Run to ``total_steps`` (or ``max_wall_s``, or a stop request); checkpoint at the end."""
        cfg = self.cfg
        from tqdm.auto import tqdm

        old_handlers = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                old_handlers[sig] = signal.signal(sig, self.request_stop)
            except ValueError:  # not the main thread
                pass
        logs = {
            "episodes": CsvLog(self.run_dir / "episodes.csv", EPISODE_COLUMNS),
            "train": CsvLog(self.run_dir / "train.csv", TRAIN_COLUMNS),
            "eval": CsvLog(self.run_dir / "eval.csv", EVAL_COLUMNS),
        }
        recent: deque[tuple[float, float, float]] = deque(maxlen=50)
        losses: dict[str, torch.Tensor] = {}
        next_ckpt = (self.steps // cfg.checkpoint_every_steps + 1) * cfg.checkpoint_every_steps
        next_log = (self.steps // cfg.log_every_steps + 1) * cfg.log_every_steps
        t_start = time.perf_counter()
        wall0 = self.wall_s
        steps0, updates0 = self.steps, self.updates
        t_log, steps_log, updates_log = t_start, self.steps, self.updates
        stopped = "total_steps"
        bar = tqdm(
            total=cfg.total_steps,
            initial=self.steps,
            disable=not cfg.progress,
            unit="step",
            dynamic_ncols=True,
        )

        self._prepare_demonstrations()
        obs = self._start_segment()
        env = self._env
        assert env is not None
        mode = autoreset_mode(env)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode={mode} not supported; use NEXT_STEP or SAME_STEP")
        n = cfg.n_envs
        ep_ret = np.zeros(n)
        ep_len = np.zeros(n, dtype=np.int64)
        pending = np.zeros(n, dtype=bool)

        def restart() -> None:
            nonlocal obs, env, ep_ret, ep_len, pending
            obs = self._start_segment()
            env = self._env
            ep_ret = np.zeros(n)
            ep_len = np.zeros(n, dtype=np.int64)
            pending = np.zeros(n, dtype=bool)

        try:
            while self.steps < cfg.total_steps:
                assert env is not None
                space = env.single_action_space
                assert isinstance(space, gym.spaces.Box)
                low, high = space.low.astype(np.float32), space.high.astype(np.float32)
                if self.replay.size < cfg.learning_starts and self.demos is None:
                    action = self.rng.uniform(-1.0, 1.0, size=(n, self.agent.act_dim))
                    action = action.astype(np.float32)
                else:
                    action = self.agent.act(obs, deterministic=False, raw=True)
                next_obs, reward, terminated, truncated, info = env.step(
                    scale_action(self.agent.to_command(action), low, high)
                )
                next_obs = np.asarray(next_obs, dtype=np.float32)
                reward = np.asarray(reward, dtype=np.float64)
                stored_action: np.ndarray = action
                terminated = np.asarray(terminated, dtype=bool)
                done = terminated | np.asarray(truncated, dtype=bool)
                if cfg.filter:
                    commanded = self.agent.to_command(action)
                    applied = np.asarray(self.provider.applied_action(info, commanded), np.float32)
                    if cfg.intervention_penalty > 0:
                        penalty = np.sum((applied - commanded) ** 2, axis=1, dtype=np.float64)
                        reward = reward - cfg.intervention_penalty * penalty
                    stored_action = inverse_deadband(applied, self.agent.action_deadband)
                if mode is AutoresetMode.SAME_STEP:
                    valid = np.ones(n, dtype=bool)
                    real_next = next_obs.copy()
                    if done.any():
                        final = info["final_obs"]
                        for i in np.flatnonzero(done):
                            real_next[i] = np.asarray(final[i], dtype=np.float32)
                else:
                    valid = ~pending
                    real_next = next_obs
                    pending = done.copy()
                n_new = int(valid.sum())
                if n_new:
                    self.replay.add(
                        obs[valid],
                        stored_action[valid],
                        reward[valid] * cfg.reward_scale,
                        real_next[valid],
                        terminated[valid],
                    )
                ep_ret[valid] += reward[valid]
                ep_len[valid] += 1
                self.steps += n_new
                stage = self.curriculum.stage
                for i in np.flatnonzero(done & valid):
                    m = self.provider.metrics(episode_info(info, int(i), mode))
                    self.episodes += 1
                    logs["episodes"].write(
                        {
                            "step": self.steps,
                            "episode": self.episodes,
                            "stage": stage,
                            "env": int(i),
                            "return": float(ep_ret[i]),
                            "length": int(ep_len[i]),
                            "dv": m.dv_mps,
                            "success": m.success,
                            "reason": m.reason,
                        }
                    )
                    recent.append((float(ep_ret[i]), float(m.success), m.dv_mps))
                    ep_ret[i] = 0.0
                    ep_len[i] = 0
                obs = next_obs

                if self.replay.size >= cfg.learning_starts:
                    self.budget += n_new * cfg.utd_ratio
                    bc = bc_weight_at(self.steps, cfg.bc_weight, cfg.bc_decay_steps)
                    while self.budget >= 1.0:
                        batch, n_demo = self._sample_batch()
                        if n_demo:
                            losses = self.agent.update(batch, n_demo=n_demo, bc_weight=bc)
                        else:
                            losses = self.agent.update(batch)
                        self.updates += 1
                        self.budget -= 1.0
                bar.update(n_new)

                if self.steps >= next_log:
                    next_log += cfg.log_every_steps
                    now = time.perf_counter()
                    dt = max(now - t_log, 1e-9)
                    row = self._recent_stats(recent)
                    logs["train"].write(
                        {
                            "step": self.steps,
                            "updates": self.updates,
                            "episodes": self.episodes,
                            "stage": self.curriculum.stage,
                            **{k: float(v) for k, v in losses.items()},
                            "steps_per_s": (self.steps - steps_log) / dt,
                            "updates_per_s": (self.updates - updates_log) / dt,
                            "wall_s": wall0 + now - t_start,
                            **row,
                        }
                    )
                    logs["train"].flush()
                    logs["episodes"].flush()
                    t_log, steps_log, updates_log = now, self.steps, self.updates
                    bar.set_postfix(
                        stage=self.curriculum.stage,
                        ret=f"{row['ret_recent']:.1f}",
                        succ=f"{row['succ_recent']:.2f}",
                        dv=f"{row['dv_recent']:.1f}",
                        refresh=False,
                    )

                if self.curriculum.due(self.steps) and self.replay.size >= cfg.learning_starts:
                    if self._validate_and_decide(logs["eval"]):
                        restart()

                elapsed = time.perf_counter() - t_start
                out_of_time = cfg.max_wall_s > 0 and wall0 + elapsed >= cfg.max_wall_s
                if self._stop_requested or out_of_time:
                    stopped = "signal" if self._stop_requested else "max_wall_s"
                    break
                if self.steps >= next_ckpt and self.steps < cfg.total_steps:
                    next_ckpt += cfg.checkpoint_every_steps
                    self.wall_s = wall0 + time.perf_counter() - t_start
                    self._sync_checkpoint(logs)
                    restart()
        finally:
            bar.close()
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
        self.wall_s = wall0 + time.perf_counter() - t_start
        self._sync_checkpoint(logs)
        for log in logs.values():
            log.close()
        if self._env is not None:
            self._env.close()
            self._env = None
        run_s = max(time.perf_counter() - t_start, 1e-9)
        summary = TrainSummary(
            steps=self.steps,
            updates=self.updates,
            episodes=self.episodes,
            stage=self.curriculum.stage,
            wall_s=self.wall_s,
            steps_per_s=(self.steps - steps0) / run_s,
            updates_per_s=(self.updates - updates0) / run_s,
            stopped=stopped,
            validation=dict(self.last_validation),
            history=[dataclasses.asdict(d) for d in self.curriculum.history],
        )
        (self.run_dir / "summary.json").write_text(
            json.dumps(dataclasses.asdict(summary), indent=2)
        )
        return summary

    def _sync_checkpoint(self, logs: dict[str, CsvLog]) -> None:
        for log in logs.values():
            log.flush()
        # The env reset that follows uses the new segment's seed, in this run and in a resumed one.
        self.segment += 1
        self.save_checkpoint()

    @staticmethod
    def _recent_stats(recent: deque[tuple[float, float, float]]) -> dict[str, float]:
        if not recent:
            return {"ret_recent": math.nan, "succ_recent": math.nan, "dv_recent": math.nan}
        arr = np.array(recent)
        return {
            "ret_recent": float(arr[:, 0].mean()),
            "succ_recent": float(arr[:, 1].mean()),
            "dv_recent": float(arr[:, 2].mean()),
        }

    def _validate_and_decide(self, log: CsvLog) -> bool:
        """Validation batch, curriculum decision, best-policy tracking. True if promoted."""
        stage = self.curriculum.stage
        stats = self.validate(stage)
        self.last_validation = {"stage": float(stage), "step": float(self.steps), **stats}
        decision: StageDecision = self.curriculum.report(self.steps, stats["success_rate"])
        log.write(
            {
                "step": self.steps,
                "stage": stage,
                "success_rate": stats["success_rate"],
                "dv_mean": stats["dv_mean_mps"],
                "return_mean": stats["return_mean"],
                "steps_in_stage": decision.steps_in_stage,
                "promoted": decision.promoted,
                "new_stage": decision.new_stage,
                "reason": decision.reason,
            }
        )
        log.flush()
        # Best policy: the highest stage first, then success, then (lower) Delta-v.
        score = 1000.0 * stage + 100.0 * stats["success_rate"] - 1e-3 * stats["dv_mean_mps"]
        if score > self.best_score:
            self.best_score = score
            self.save_policy(self.run_dir / "best.pt")
        return decision.promoted
