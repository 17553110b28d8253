"""Curriculum training of SAC / DDPG on a batched vector env, with exact checkpoint/resume:
the SAC/DDPG learner's adapter over the training framework.

The trainer wraps the one off-policy step (``hybridorbit.training.sac.loop.off_policy_step``:
collect, store, update) in the framework's pieces: the run folder
(``hybridorbit.training.run_folder``: atomic checkpoints, log truncation on resume, the wall
clock), the cadence of checkpoints and log rows (``hybridorbit.training.cadence``), the
curriculum validation (``hybridorbit.training.validation.validate_and_decide``: promotion,
eval.csv, the best-keeper of ``hybridorbit.training.best_keeper``) and the CSV logs
(``hybridorbit.training.csv_log``). What is its own: demonstrations and the exact-resume state
below. What the env is comes from an ``EnvProvider`` (``hybridorbit.training.validation``; the
CLI builds one around ``hybridorbit.mission``), so this module needs neither the mission
package nor the safety filter.

Exact resume. A checkpoint is a *sync point*: at every checkpoint (and at every curriculum
promotion) the episodes in flight are cut (their transitions are already stored with
``terminated = 0``, so the critic bootstraps through the cut exactly as through a time limit;
the cut episodes are not logged as episodes) and all sub-envs are reset with a seed derived from
``(seed, segment)``. The checkpoint then holds everything the loop state depends on: networks,
optimisers, log_alpha, the agent's torch generator, the numpy generator (warm-up actions, replay
sampling), the update budget, the counters, the curriculum and the replay buffer. A run resumed
from the checkpoint at step x therefore repeats the uninterrupted run after x number for number,
without needing the env to serialise its internal state.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hybridorbit.policies.learned.sac.agent import SAC, OffPolicyAgent
from hybridorbit.policies.learned.sac.config import DDPGConfig, SACConfig
from hybridorbit.policies.learned.sac.networks import LayoutLike
from hybridorbit.policies.learned.sac.replay import ReplayBatch, ReplayBuffer
from hybridorbit.policies.learned.torch_utils import configure_torch
from hybridorbit.training.best_keeper import BestKeeper
from hybridorbit.training.cadence import Cadence
from hybridorbit.training.csv_log import RunLog
from hybridorbit.training.curriculum import Curriculum
from hybridorbit.training.run_folder import RunClock, RunFolder
from hybridorbit.training.sac.demonstrations import bc_weight_at
from hybridorbit.training.sac.loop import (
    EpisodeEnd,
    LoopCounters,
    Losses,
    StepSettings,
    VectorRollout,
    off_policy_step,
)
from hybridorbit.training.sac.run_config import TrainConfig
from hybridorbit.training.validation import (
    EnvProvider,
    apply_tolerance_scale,
    validate_and_decide,
    validate_on_stage,
)

logger = logging.getLogger(__name__)

TRAINER_FORMAT = "hybridorbit-trainer-v1"

BC_LOG_STD_TARGET = math.log(0.1)
"""Pre-tanh std the cloned actor starts from: 3 axes at std 0.1 have entropy -2.6, next to the
target entropy -3, so the temperature need not first undo a unit-std exploration."""


def build_agent(cfg: TrainConfig, layout: LayoutLike, act_dim: int = 3) -> OffPolicyAgent:
    """A fresh SAC or DDPG agent for ``cfg``."""
    if cfg.algo == "ddpg":
        from hybridorbit.policies.learned.ddpg import DDPG

        ddpg_cfg = cfg.agent_config()
        assert isinstance(ddpg_cfg, DDPGConfig)
        return DDPG(layout, act_dim, ddpg_cfg, seed=cfg.seed)
    sac_cfg = cfg.agent_config()
    assert isinstance(sac_cfg, SACConfig)
    return SAC(layout, act_dim, sac_cfg, seed=cfg.seed)


def agent_class(algo: str) -> type[OffPolicyAgent]:
    """The agent class stored under ``algo`` in checkpoints."""
    if algo == "ddpg":
        from hybridorbit.policies.learned.ddpg import DDPG

        return DDPG
    if algo == "sac":
        return SAC
    raise ValueError(f"algo={algo!r} must be 'sac' or 'ddpg'")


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
    best: dict[str, float] = field(default_factory=dict)
    """best.pt's validation and when it was taken (steps, updates): in a warm start the first
    validation scores the parent's weights, so a best.pt with few updates is the parent."""


class Trainer:
    """Collect - update - validate - checkpoint loop of one run (see the module docstring).

    :param cfg: resolved settings.
    :param provider: builds the envs and reads the mission outcomes.
    :param run_dir: the run folder (checkpoint.pt, best.pt, *.csv).
    """

    def __init__(
        self,
        cfg: TrainConfig,
        provider: EnvProvider,
        run_dir: str | os.PathLike[str],
        warm_start: bool = True,
    ) -> None:
        """``warm_start=False`` leaves ``cfg.init_from`` unread: a run about to resume from its
        own checkpoint needs neither the parent's weights nor its file."""
        self.cfg = cfg
        self.provider = provider
        self.folder = RunFolder(run_dir, marker="checkpoint.pt")
        self.run_dir = self.folder.path
        self.folder.claim()
        configure_torch(cfg.loop.num_threads, flush_denormal=cfg.loop.flush_denormal)
        self.agent = build_agent(cfg, provider.layout)
        if cfg.init_from and warm_start:
            warm, _ = agent_class(cfg.algo).load(cfg.init_from, layout=provider.layout)
            self.agent.load_state_dict(warm.state_dict())
            logger.info("networks initialised from %s", cfg.init_from)
        self.replay = ReplayBuffer(cfg.loop.replay_capacity, self.agent.obs_dim, self.agent.act_dim)
        self.demos: ReplayBuffer | None = None
        self.demo_summary: dict[str, float] = {}
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
        self.curriculum = Curriculum(cfg.curriculum_config())
        self.counters = LoopCounters()
        self.episodes = 0
        self.segment = 0
        self.wall_s = 0.0
        self.best = BestKeeper()
        self.last_validation: dict[str, float] = {}
        self._stop_requested = False
        self._rollout: VectorRollout | None = None
        self._env_stage = -1

    # -- checkpoints --------------------------------------------------------------------------
    def _trainer_state(self, with_replay: bool) -> dict[str, Any]:
        state: dict[str, Any] = {
            "format": TRAINER_FORMAT,
            "steps": self.counters.steps,
            "updates": self.counters.updates,
            "episodes": self.episodes,
            "segment": self.segment,
            "budget": self.counters.budget,
            "wall_s": self.wall_s,
            **self.best.state_dict(),  # best_score, best_validation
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
        self.counters = LoopCounters(
            steps=int(state["steps"]), updates=int(state["updates"]), budget=float(state["budget"])
        )
        self.episodes = int(state["episodes"])
        self.segment = int(state["segment"])
        self.wall_s = float(state["wall_s"])
        self.best = BestKeeper.from_state(state)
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
        self.folder.truncate_logs(self.counters.steps, RunLog.NAMES)

    # -- envs -----------------------------------------------------------------------------------
    def _segment_seed(self) -> int:
        return int(np.random.SeedSequence([self.cfg.seed, 2, self.segment]).generate_state(1)[0])

    def _start_segment(self) -> VectorRollout:
        """Sync point: (re)build the env for the current stage if needed and reset every sub-env."""
        stage = self.curriculum.stage
        if self._rollout is None or self._env_stage != stage:
            if self._rollout is not None:
                self._rollout.env.close()
            env = self.provider.make_env(stage, self.cfg.n_envs, train=True)
            self._apply_tolerance(env, stage)
            self._rollout = VectorRollout(env)
            self._env_stage = stage
        self._rollout.reset(self._segment_seed())
        return self._rollout

    def _close_env(self) -> None:
        if self._rollout is not None:
            self._rollout.env.close()
            self._rollout = None

    # -- demonstrations -------------------------------------------------------------------------
    def _prepare_demonstrations(self) -> None:
        """Collect the expert buffer (deterministic in the seed) on the stages this run trains
        on (a stage-3 fine-tune gets stage-3 missions only) and pretrain the actor on it.

        On a resume from a checkpoint with a replay the buffer comes from the checkpoint; the
        pretraining runs only in a fresh run (no update yet).
        """
        cfg, demo = self.cfg, self.cfg.demo
        if not demo.enabled:
            return
        if self.demos is None:
            from hybridorbit.training.sac.demonstrations import collect_demonstrations

            env_config = getattr(self.provider, "env_config", None)
            if env_config is None:
                raise ValueError("demo_steps: demonstrations need the mission env provider")
            expert = getattr(self.provider, "demo_policy", None)
            if expert is None:
                raise ValueError("demo_steps: the env provider cannot build an expert policy")
            trained = self.curriculum.config  # resolved: use_curriculum=False keeps one stage
            self.demos, self.demo_summary = collect_demonstrations(
                expert(demo.demo_policy),
                demo.demo_steps,
                stages=list(range(trained.start_stage, trained.n_stages + 1)),
                seed=cfg.seed,
                env_config=env_config,
                progress=cfg.loop.progress,
                action_deadband=cfg.agent.action_deadband,
            )
        if self.counters.updates == 0 and demo.bc_pretrain_updates > 0:
            assert isinstance(self.agent, SAC)
            for _ in range(demo.bc_pretrain_updates):
                b = self.demos.sample(cfg.loop.batch_size, self.rng)
                loss = self.agent.pretrain_actor(b.obs, b.action, BC_LOG_STD_TARGET)
            logger.info("actor pretrained on demonstrations: bc loss %.4f", float(loss))

    def _sample_batch(self) -> tuple[ReplayBatch, int]:
        """An update batch: online transitions, then ``demo_fraction`` of demonstrations."""
        batch_size = self.cfg.loop.batch_size
        if self.demos is None:
            return self.replay.sample(batch_size, self.rng), 0
        n_demo = max(1, round(batch_size * self.cfg.demo.demo_fraction))
        online = self.replay.sample(batch_size - n_demo, self.rng)
        demo = self.demos.sample(n_demo, self.rng)
        parts = (np.concatenate([a, b]) for a, b in zip(online, demo, strict=True))
        return ReplayBatch(*parts), n_demo

    def _apply_tolerance(self, env: Any, stage: int) -> None:
        apply_tolerance_scale(env, self.cfg.tolerance_scale(stage))

    # -- validation -----------------------------------------------------------------------------
    def validate(self, stage: int | None = None) -> dict[str, float]:
        """Deterministic policy on the stage's fixed validation missions."""
        stage = self.curriculum.stage if stage is None else stage
        return validate_on_stage(self.provider, self.curriculum.config, stage,
                                 self.cfg.tolerance_scale(stage), self._act_det)  # fmt: skip

    def _act_det(self, obs: np.ndarray) -> np.ndarray:
        return self.agent.act(obs, deterministic=True)

    def _update_once(self, steps: int) -> Losses:
        """One gradient update; with demonstrations, behaviour cloning at ``bc_weight`` decayed
        to ``steps`` collected transitions."""
        batch, n_demo = self._sample_batch()
        if not n_demo:
            return self.agent.update(batch)
        bc = bc_weight_at(steps, self.cfg.demo.bc_weight, self.cfg.demo.bc_decay_steps)
        return self.agent.update(batch, n_demo=n_demo, bc_weight=bc)  # type: ignore[call-arg]

    # -- the loop -------------------------------------------------------------------------------
    def request_stop(self, *_: Any) -> None:
        """Ask the loop to checkpoint and stop after the current vector step (signal-safe)."""
        self._stop_requested = True

    def train(self) -> TrainSummary:
        """Run to ``loop.total_steps`` (or ``max_wall_s``, or a stop request); checkpoint at the
        end."""
        cfg, loop, counters = self.cfg, self.cfg.loop, self.counters
        from tqdm.auto import tqdm

        clock = RunClock(self.wall_s)
        start = dataclasses.replace(counters)
        log = RunLog(self.run_dir, counters.steps, counters.updates, clock.t0)
        checkpoints = Cadence(cfg.checkpoint_every_steps, counters.steps)
        log_rows = Cadence(loop.log_every_steps, counters.steps)
        stopped = "total_steps"
        bar = tqdm(total=loop.total_steps, initial=counters.steps, disable=not loop.progress,
                   unit="step", dynamic_ncols=True)  # fmt: skip
        losses: Losses = {}
        self._prepare_demonstrations()
        rollout = self._start_segment()
        settings = self._step_settings()
        applied_action = self.provider.applied_action if cfg.filter else None
        with _stop_on_signals(self.request_stop), contextlib.closing(bar):
            while counters.steps < loop.total_steps:
                step = off_policy_step(rollout, self.agent, self.replay, self.rng, counters,
                                       settings, self._update_once, applied_action)  # fmt: skip
                losses = step.losses or losses
                self._log_episodes(log, step.episodes)
                bar.update(step.n_new)
                if log_rows.due(counters.steps):
                    self._log_progress(log, bar, losses, clock)
                learning = self.replay.size >= loop.learning_starts
                if self.curriculum.due(counters.steps) and learning:
                    if self._validate_and_decide(log):
                        rollout = self._start_segment()
                out_of_time = clock.out_of(cfg.max_wall_s)
                if self._stop_requested or out_of_time:
                    stopped = "signal" if self._stop_requested else "max_wall_s"
                    break
                if counters.steps < loop.total_steps and checkpoints.due(counters.steps):
                    self.wall_s = clock.elapsed_s()
                    self._sync_checkpoint(log)
                    rollout = self._start_segment()
        self.wall_s = clock.elapsed_s()
        self._sync_checkpoint(log)
        log.close()
        self._close_env()
        return self._write_summary(start, clock, stopped)

    def _step_settings(self) -> StepSettings:
        cfg = self.cfg
        return StepSettings(
            learning_starts=cfg.loop.learning_starts,
            utd_ratio=cfg.loop.utd_ratio,
            reward_scale=cfg.reward_scale,
            intervention_penalty=cfg.intervention_penalty,
            # Demonstrations (and their pretrained actor) replace the random warm-up, and so do
            # warm-started networks: the replay they first learn from is then their own policy's,
            # not uniform actions the trained critic has never valued.
            random_warmup=self.demos is None and not cfg.init_from,
        )

    def _log_episodes(self, log: RunLog, episodes: list[EpisodeEnd]) -> None:
        for end in episodes:
            m = self.provider.metrics(end.info)
            self.episodes += 1
            log.episode(
                {
                    "step": end.total_steps,
                    "episode": self.episodes,
                    "stage": self.curriculum.stage,
                    "env": end.env_index,
                    "return": end.episode_return,
                    "length": end.episode_length,
                    "dv": m.dv_mps,
                    "success": m.success,
                    "reason": m.reason,
                }
            )

    def _log_progress(self, log: RunLog, bar: Any, losses: Losses, clock: RunClock) -> None:
        """A train.csv row and the bar's postfix."""
        now = time.perf_counter()
        row = {
            "step": self.counters.steps,
            "updates": self.counters.updates,
            "episodes": self.episodes,
            "stage": self.curriculum.stage,
            **{k: float(v) for k, v in losses.items()},
            "wall_s": clock.before_s + now - clock.t0,
        }
        recent = log.progress(row, self.counters.steps, self.counters.updates, now)
        bar.set_postfix(
            stage=self.curriculum.stage,
            ret=f"{recent['ret_recent']:.1f}",
            succ=f"{recent['succ_recent']:.2f}",
            dv=f"{recent['dv_recent']:.1f}",
            refresh=False,
        )

    def _write_summary(self, start: LoopCounters, clock: RunClock, stopped: str) -> TrainSummary:
        run_s = clock.session_s()
        summary = TrainSummary(
            steps=self.counters.steps,
            updates=self.counters.updates,
            episodes=self.episodes,
            stage=self.curriculum.stage,
            wall_s=self.wall_s,
            steps_per_s=(self.counters.steps - start.steps) / run_s,
            updates_per_s=(self.counters.updates - start.updates) / run_s,
            stopped=stopped,
            validation=dict(self.last_validation),
            history=[dataclasses.asdict(d) for d in self.curriculum.history],
            best=dict(self.best.validation),
        )
        self.folder.write_json("summary.json", dataclasses.asdict(summary))
        return summary

    def _sync_checkpoint(self, log: RunLog) -> None:
        log.flush()
        # The env reset that follows uses the new segment's seed, in this run and in a resumed one.
        self.segment += 1
        self.save_checkpoint()

    def _validate_and_decide(self, log: RunLog) -> bool:
        """The framework's curriculum validation (eval.csv, best.pt). True if promoted."""
        stats = self.validate(self.curriculum.stage)
        outcome = validate_and_decide(
            self.curriculum,
            stats,
            self.counters.steps,
            self.counters.updates,
            log.eval,
            self.best,
            self._save_best,
        )
        self.last_validation = outcome.validation
        return outcome.decision.promoted

    def _save_best(self, validation: dict[str, float]) -> None:
        self.last_validation = validation  # best.pt records the validation that chose it
        self.save_policy(self.run_dir / "best.pt")


@contextlib.contextmanager
def _stop_on_signals(handler: Callable[..., None]) -> Iterator[None]:
    """SIGTERM and SIGINT call ``handler`` while the block runs (main thread only)."""
    old_handlers = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            old_handlers[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread
            pass
    try:
        yield
    finally:
        for sig, old in old_handlers.items():
            signal.signal(sig, old)
