"""The Stable-Baselines3 pieces of ``hybridorbit.cli.train_sb3``: our vector env behind SB3's
``VecEnv`` API, SB3's SAC storing the filtered command, and one callback, the SB3 learner's
adapter over the training framework: the framework's curriculum validation, best-keeper,
cadence, logs and run folder around ``SAC.learn``.

Importing this module imports SB3; ``hybridorbit.cli.train_sb3`` imports it only once it trains, so
that its ``--help``, its flag checks and its missing-SB3 message need no SB3.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from hybridorbit.policies.learned.sac.agent import deadband, inverse_deadband
from hybridorbit.training import csv_log
from hybridorbit.training.best_keeper import BestKeeper
from hybridorbit.training.cadence import Cadence
from hybridorbit.training.csv_log import RunLog
from hybridorbit.training.curriculum import Curriculum, StageDecision
from hybridorbit.training.run_folder import RunClock, RunFolder
from hybridorbit.training.sb3 import (
    RESUME_SEED_TAG,
    SB3_DEFAULT_NET_ARCH,
    SEGMENT_SEED_TAG,
    STATE_FORMAT,
    RunSettings,
    derived_seed,
    make_provider,
    run_meta,
    run_summary,
    sb3_kwargs,
)
from hybridorbit.training.validation import (
    apply_tolerance_scale,
    validate_and_decide,
    validate_on_stage,
)
from hybridorbit.training.vector_env import episode_info

logger = logging.getLogger("hybridorbit.training.sb3")  # the CLI's log lines, whoever logs them

SB3_LOSS_NAMES = {
    "train/critic_loss": "critic_loss",
    "train/actor_loss": "actor_loss",
    "train/ent_coef": "alpha",
    "train/ent_coef_loss": "alpha_loss",
}
"""SB3's logger keys of its last losses -> our train.csv names."""
OUR_AGENT_ONLY_COLUMNS = ("entropy", "q_mean", "bc_loss")
"""Columns of our train.csv that SB3 does not record."""
TRAIN_COLUMNS = (
    *(
        c
        for c in csv_log.TRAIN_COLUMNS
        if c not in (*SB3_LOSS_NAMES.values(), *OUR_AGENT_ONLY_COLUMNS)
    ),
    *SB3_LOSS_NAMES.values(),
)
"""SB3 run's train.csv: our counters, rates and recent-episode columns, then SB3's losses."""


# ---------------------------------------------------------------------------------------------
# the env and the algorithm
# ---------------------------------------------------------------------------------------------
class OrbitSB3VecEnv(VecEnv):
    """``OrbitControlVectorEnv`` (SAME_STEP autoreset) as an SB3 ``VecEnv``.

    The policy's raw action goes through the deadband before the env; every member's info
    holds ``stored_action`` (the raw action whose deadband is the command that reached the
    thrusters: ``inverse_deadband`` of the filter's output when ``filter_on``, else the
    raw action), and on a member's last step ``terminal_observation`` (the env's
    ``final_obs``), ``TimeLimit.truncated`` (truncated and not terminated: SB3 then
    bootstraps through the cut), ``episode`` {r, l} and ``mission`` {dv_mps, success,
    reason} (the provider's metrics, our trainer's success flag).

    :param venv: the batched env (``MissionProvider.make_env``).
    :param provider: reads the outcome and the applied command out of the env's infos.
    :param action_deadband: the deadband width of the run, [0, 0.9).
    :param filter_on: the env runs the safety filter (store the filtered command).
    """

    def __init__(self, venv: Any, provider: Any, action_deadband: float, filter_on: bool) -> None:
        self.venv = venv
        self.provider = provider
        self.action_deadband = float(action_deadband)
        self.filter_on = bool(filter_on)
        self._actions: np.ndarray | None = None
        n = int(venv.num_envs)
        self._ep_return = np.zeros(n)
        self._ep_length = np.zeros(n, dtype=np.int64)
        super().__init__(n, venv.single_observation_space, venv.single_action_space)

    def reset(self) -> np.ndarray:
        seed = self._seeds[0]
        obs, _ = self.venv.reset(seed=seed)
        self._seeds = [None] * self.num_envs
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        return np.asarray(obs, dtype=np.float32)

    def reset_to_stage(self, stage: int, tolerance_scale: float, seed: int) -> np.ndarray:
        """Every member into curriculum ``stage`` now (a promotion), reset with ``seed``."""
        self.venv.set_stage(stage)
        self.venv.set_tolerance_scale(1.0)
        apply_tolerance_scale(self.venv, tolerance_scale)
        self._seeds = [seed] * self.num_envs
        return self.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        assert self._actions is not None, "step_wait before step_async"
        raw = self._actions
        command = deadband(raw, self.action_deadband)
        obs, reward, term, trunc, info = self.venv.step(command)
        reward = np.asarray(reward, dtype=np.float64)
        term, trunc = np.asarray(term, dtype=bool), np.asarray(trunc, dtype=bool)
        done = term | trunc
        stored = self._stored_actions(raw, command, info)
        self._ep_return += reward
        self._ep_length += 1
        infos: list[dict[str, Any]] = [{"stored_action": stored[i]} for i in range(len(raw))]
        for i in np.flatnonzero(done):
            infos[i].update(self._episode_end(int(i), info, bool(trunc[i] and not term[i])))
        return np.asarray(obs, dtype=np.float32), reward.astype(np.float32), done, infos

    def _stored_actions(self, raw: np.ndarray, command: np.ndarray, info: Any) -> np.ndarray:
        """The raw actions whose deadband is what flew (the filter may have changed it)."""
        if not self.filter_on:
            return raw
        applied = np.asarray(self.provider.applied_action(info, command), np.float32)
        return inverse_deadband(applied, self.action_deadband)

    def _episode_end(self, i: int, info: Any, time_limit_cut: bool) -> dict[str, Any]:
        """Member ``i``'s end-of-episode info (SB3's keys and our outcome); zeroes its sums."""
        m = self.provider.metrics(episode_info(info, i, AutoresetMode.SAME_STEP))
        end = {
            "terminal_observation": np.asarray(info["final_obs"][i], np.float32),
            "TimeLimit.truncated": time_limit_cut,
            "episode": {"r": float(self._ep_return[i]), "l": int(self._ep_length[i])},
            "mission": {"dv_mps": m.dv_mps, "success": m.success, "reason": m.reason},
        }
        self._ep_return[i] = 0.0
        self._ep_length[i] = 0
        return end

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        value = getattr(self.venv, attr_name, None)
        return [value] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any
    ) -> list[Any]:
        result = getattr(self.venv, method_name)(*args, **kwargs)
        return [result] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [int(indices)] if isinstance(indices, int) else list(indices)


class FilteredActionSAC(SAC):
    """SB3's SAC storing the env's ``stored_action`` (the command that really flew) in the
    replay instead of the sampled action: our trainer's semantics behind the safety filter."""

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        stored = np.stack([np.asarray(info["stored_action"]) for info in infos])
        super()._store_transition(
            replay_buffer, stored.astype(np.float32), new_obs, reward, dones, infos
        )


def make_train_env(cfg: Any, provider: Any) -> OrbitSB3VecEnv:
    """The SB3 training env of stage ``cfg.curriculum.start_stage`` (tolerance scale applied)."""
    stage = cfg.curriculum.start_stage
    venv = provider.make_env(stage, cfg.n_envs, train=True)
    apply_tolerance_scale(venv, cfg.tolerance_scale(stage))
    return OrbitSB3VecEnv(venv, provider, cfg.agent.action_deadband, cfg.filter)


def new_model(env: OrbitSB3VecEnv, cfg: Any, net_arch: Sequence[int], run_dir: Path) -> Any:
    """A fresh ``FilteredActionSAC`` (``sb3_kwargs``) logging SB3's losses into run_dir/sb3."""
    return _with_csv_logger(
        FilteredActionSAC("MlpPolicy", env, **sb3_kwargs(cfg, net_arch)), run_dir
    )


def resumed_model(run_dir: Path, env: OrbitSB3VecEnv, cfg: Any, state: dict[str, Any]) -> Any:
    """The checkpointed model and replay of ``run_dir``, its logs cut back to the checkpoint
    and the fresh ``env`` reset into the checkpoint's stage (a sync point, as ours)."""
    model = FilteredActionSAC.load(run_dir / "checkpoint.zip", env=env, device="cpu")
    model.load_replay_buffer(run_dir / "replay.pkl")
    steps = int(state["steps"])
    if int(model.num_timesteps) != steps:
        raise ValueError(f"{run_dir}: checkpoint.zip and state.json disagree on the step count")
    RunFolder(run_dir, marker="state.json").truncate_logs(steps, RunLog.NAMES)
    stage = int(state["curriculum"]["stage"])
    seed = derived_seed(cfg.seed, RESUME_SEED_TAG, int(state["segment"]))
    model._last_obs = env.reset_to_stage(stage, cfg.tolerance_scale(stage), seed)
    return _with_csv_logger(model, run_dir)


def _with_csv_logger(model: Any, run_dir: Path) -> Any:
    model.set_logger(configure(str(run_dir / "sb3"), ["csv"]))
    return model


def save_actor_of(model: Any, path: Path, cfg: Any, layout: Any, extra: dict[str, Any]) -> None:
    """SB3 ``model``'s actor in the plain-torch inference file of
    ``hybridorbit.policies.learned.sb3_sac``."""
    from hybridorbit.policies.learned.sb3_sac import save_actor

    net_arch = model.policy_kwargs.get("net_arch", list(SB3_DEFAULT_NET_ARCH))
    save_actor(path, model.actor.state_dict(), net_arch, layout, cfg.agent.action_deadband, extra)


# ---------------------------------------------------------------------------------------------
# the curriculum, validation, logging and checkpoints: one SB3 callback
# ---------------------------------------------------------------------------------------------
class CurriculumCallback(BaseCallback):
    """The framework's validation, curriculum, best-keeper, logs and checkpoints around SB3.

    Validation, promotion and checkpoints run at the start of a rollout (one vector step
    with ``train_freq`` 1), where the last transition is stored and its gradient steps are
    done: the same point of the loop as in our trainer.

    :param state: a resumed run's state.json ({} for a new run).
    """

    def __init__(self, cfg: Any, provider: Any, run_dir: Path, state: dict[str, Any]) -> None:
        super().__init__(verbose=0)
        self.cfg = cfg
        self.provider = provider
        self.folder = RunFolder(run_dir, marker="state.json")
        self.run_dir = run_dir
        self.curriculum = Curriculum(cfg.curriculum_config())
        if state.get("curriculum"):
            self.curriculum.load_state_dict(state["curriculum"])
        self.best = BestKeeper.from_state(state)
        self.episodes = int(state.get("episodes", 0))
        self.segment = int(state.get("segment", 0))
        self.clock = RunClock(float(state.get("wall_s", 0.0)))
        """Training wall time, the runs before this resume included (restarted with training)."""
        self.last_validation: dict[str, float] = dict(state.get("last_validation", {}))
        self.log: RunLog | None = None
        self._bar: Any = None

    # -- counters ---------------------------------------------------------------------------
    def wall_s(self) -> float:
        """Training wall time so far, over every resume [s]."""
        return self.clock.elapsed_s()

    def state(self) -> dict[str, Any]:
        """What a resume needs beyond SB3's model and replay (plain JSON)."""
        return {
            "format": STATE_FORMAT,
            "steps": int(self.num_timesteps),
            "updates": int(self.model._n_updates),
            "episodes": self.episodes,
            "segment": self.segment,
            "wall_s": self.wall_s(),
            **self.best.state_dict(),  # best_score, best_validation
            "curriculum": self.curriculum.state_dict(),
            "last_validation": self.last_validation,
        }

    def record(self) -> dict[str, Any]:
        """The counters kept with an exported actor (plain values)."""
        return {
            "steps": int(self.num_timesteps),
            "updates": int(self.model._n_updates),
            "episodes": self.episodes,
            "wall_s": self.wall_s(),
            "stage": self.curriculum.stage,
            "seed": int(self.cfg.seed),
            "last_validation": dict(self.last_validation),
        }

    # -- SB3's hooks ------------------------------------------------------------------------
    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.clock = RunClock(self.clock.before_s)
        steps = int(self.num_timesteps)
        self.checkpoints = Cadence(self.cfg.checkpoint_every_steps, steps)
        self.log_rows = Cadence(self.cfg.loop.log_every_steps, steps)
        self.log = RunLog(self.run_dir, steps, int(self.model._n_updates), self.clock.t0,
                          train_columns=TRAIN_COLUMNS)  # fmt: skip
        self._bar = tqdm(
            total=self.cfg.loop.total_steps,
            initial=self.num_timesteps,
            disable=not self.cfg.loop.progress,
            unit="step",
            dynamic_ncols=True,
        )

    def _on_step(self) -> bool:
        for i, info in enumerate(self.locals["infos"]):
            if "mission" in info:
                self._log_episode(i, info["mission"], info["episode"])
        self._bar.update(self.training_env.num_envs)
        return True

    def _on_rollout_start(self) -> None:
        steps = self.num_timesteps
        if steps == 0:
            return
        if self.log_rows.due(steps):
            self._log_train()
        due = self.curriculum.due(steps) and steps >= self.cfg.loop.learning_starts
        if due and self._validate_and_decide():
            self._start_promoted_stage()
        if steps < self.cfg.loop.total_steps and self.checkpoints.due(steps):
            self.save_checkpoint()

    def _start_promoted_stage(self) -> None:
        """Every sub-env reset into the new stage (in-flight episodes cut, as ours)."""
        self.segment += 1
        stage = self.curriculum.stage
        seed = derived_seed(self.cfg.seed, SEGMENT_SEED_TAG, self.segment)
        env = cast(OrbitSB3VecEnv, self.training_env)  # BaseCallback types it as any VecEnv
        obs = env.reset_to_stage(stage, self.cfg.tolerance_scale(stage), seed)
        self.model._last_obs = obs

    # -- logs -------------------------------------------------------------------------------
    def _log_episode(self, env: int, mission: dict[str, Any], episode: dict[str, Any]) -> None:
        assert self.log is not None
        self.episodes += 1
        self.log.episode(
            {
                "step": self.num_timesteps,
                "episode": self.episodes,
                "stage": self.curriculum.stage,
                "env": env,
                "return": episode["r"],
                "length": episode["l"],
                "dv": mission["dv_mps"],
                "success": mission["success"],
                "reason": mission["reason"],
            }
        )

    def _log_train(self) -> None:
        assert self.log is not None
        steps, updates = int(self.num_timesteps), int(self.model._n_updates)
        row = {
            "step": steps,
            "updates": updates,
            "episodes": self.episodes,
            "stage": self.curriculum.stage,
            "wall_s": self.wall_s(),
            **self._sb3_losses(),
        }
        self.log.progress(row, steps, updates, time.perf_counter())
        self.model.logger.dump(self.num_timesteps)  # SB3's own record: sb3/progress.csv
        self.log.flush()
        self._bar.set_postfix(stage=self.curriculum.stage, refresh=False)

    def _sb3_losses(self) -> dict[str, float]:
        """The last losses SB3 recorded, under our train.csv names."""
        values = self.model.logger.name_to_value
        return {ours: float(values[key]) for key, ours in SB3_LOSS_NAMES.items() if key in values}

    # -- validation -------------------------------------------------------------------------
    def act_deterministic(self, obs: np.ndarray) -> np.ndarray:
        """Validation action: SB3's deterministic action through the deadband (what the
        shipped actor returns)."""
        action, _ = self.model.predict(obs, deterministic=True)
        return deadband(np.asarray(action, np.float32), self.cfg.agent.action_deadband)

    def validate(self, stage: int) -> dict[str, float]:
        """Our trainer's validation: the stage's fixed missions, its tolerance scale."""
        scale = self.cfg.tolerance_scale(stage)
        return validate_on_stage(self.provider, self.curriculum.config, stage, scale,
                                 self.act_deterministic)  # fmt: skip

    def _validate_and_decide(self) -> bool:
        """The framework's curriculum validation (eval.csv, best.pt). True if promoted."""
        assert self.log is not None
        stats = self.validate(self.curriculum.stage)
        outcome = validate_and_decide(self.curriculum, stats, int(self.num_timesteps),
                                      int(self.model._n_updates), self.log.eval, self.best,
                                      self._save_best)  # fmt: skip
        self.last_validation = outcome.validation
        self._report(outcome.decision, stats)
        return outcome.decision.promoted

    def _save_best(self, validation: dict[str, float]) -> None:
        self.last_validation = validation  # best.pt records the validation that chose it
        best = self.run_dir / "best.pt"
        save_actor_of(self.model, best, self.cfg, self.provider.layout, self.record())

    def _report(self, decision: StageDecision, stats: dict[str, float]) -> None:
        logger.info(
            "step %d stage %d: validation success %.2f, dv %.1f m/s (%s); %.1f steps/s overall",
            decision.step,
            decision.stage,
            stats["success_rate"],
            stats["dv_mean_mps"],
            decision.reason,
            decision.step / max(self.wall_s(), 1e-9),
        )

    # -- checkpoints ------------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """Model, replay and trainer state, each atomically; state.json last."""
        if self.log is not None:
            self.log.flush()
        model = cast(SAC, self.model)  # BaseCallback types it as any algorithm
        self.folder.write_checkpoint("checkpoint.zip", model.save)
        self.folder.write_checkpoint("replay.pkl", model.save_replay_buffer)
        self.folder.write_json("state.json", self.state())

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
        if self._bar is not None:
            self._bar.close()


def train(settings: RunSettings, out: Path, resume: bool, command: str) -> dict[str, Any]:
    """Train (or resume) the run folder ``out`` with the resolved ``settings``; returns the
    summary written to summary.json."""
    from hybridorbit.policies.learned.torch_utils import configure_torch

    configure_torch(1)  # as ours: 1 thread, denormals flushed
    cfg = settings.cfg
    provider = make_provider(cfg, settings.tiny)
    env = make_train_env(cfg, provider)
    if resume:
        model = resumed_model(out, env, cfg, settings.state)
    else:
        model = new_model(env, cfg, settings.net_arch, out)
    folder = RunFolder(out, marker="state.json")
    folder.write_record(run_meta(settings), command, resume)
    callback = CurriculumCallback(cfg, provider, out, settings.state)
    steps0, updates0 = int(model.num_timesteps), int(model._n_updates)
    clock = RunClock()
    try:
        model.learn(
            cfg.loop.total_steps - steps0 if resume else cfg.loop.total_steps,
            callback=callback,
            reset_num_timesteps=not resume,
            log_interval=None,
        )
        callback.save_checkpoint()
    finally:
        callback.close()
        env.close()
        model.logger.close()  # SB3's csv writer keeps progress.csv open otherwise
    save_actor_of(model, out / "final.pt", cfg, provider.layout, callback.record())
    summary = run_summary(model, callback, steps0, updates0, clock.session_s())
    folder.write_json("summary.json", summary)
    return summary


# ---------------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------------
