"""``python -m hybridorbit.train_sb3``: the Stable-Baselines3 SAC baseline on our env (issue 14).

Examples::

    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0                 # 450k env steps
    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0 --max-steps-per-stage 100000
    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0 --resume        # continue
    python -m hybridorbit.train_sb3 --export runs/sb3-s0/best.pt \\
        --ship-as policies/checkpoints/sb3_sac.pt --reference runs/v6-s0      # ship + card

What it is: SB3's ``SAC("MlpPolicy", ...)``, i.e. what a user would take off the shelf, trained
on the env our SAC trains on (``hybridorbit.train.MissionProvider`` with the paper preset's
filter, domain randomisation and reward), through the same curriculum (the same 16 fixed
validation missions every ``eval_every_steps``, the same success flag, promotion threshold,
min/max steps per stage and transfer-tolerance scales, via
``policies.sac.curriculum.Curriculum``) and the same data budget. Every setting that must match
ours is read from ``hybridorbit.train.PRESETS["paper"]`` (through ``TrainConfig``), not
copied, so the two runs cannot drift apart silently.

Departures from SB3's SAC defaults (everything else is SB3's: lr 3e-4 for actor, critic and
entropy coefficient, batch 256, tau 0.005, ent_coef "auto" starting at 1.0, target entropy
-dim(A) = -3, net_arch [256, 256] ReLU, target update every gradient step, no gSDE):

- ``n_envs`` 16 sub-envs (ours: 16), one batched ``OrbitControlVectorEnv`` behind SB3's
  ``VecEnv`` API (``make_sb3_vec_env_class``).
- ``train_freq`` 1 vector step, ``gradient_steps`` = utd_ratio x n_envs = 4 (SB3: 1 per step of
  1 env): 0.25 updates per transition, as ours.
- ``learning_starts`` 10 000 transitions (SB3: 100), ``buffer_size`` 400 000 (SB3: 1e6),
  ``gamma`` 0.995 (SB3: 0.99; a property of the 30 s decision period, not of the learner).
- Action deadband 0.25 as ours: the env adapter maps the actor's raw action through
  ``policies.sac.agent.deadband`` before the env, and the replay stores
  ``inverse_deadband(applied command)`` (the safety filter's output, as our trainer stores it;
  ``FilteredActionSAC._store_transition`` is the only change to SB3's algorithm code path).
- Curriculum promotion resets every sub-env into the new stage (our trainer rebuilds its env);
  in-flight episodes are cut without a stored terminal, as ours. ``--max-steps-per-stage``
  takes our run's forced-promotion length when it overrides the preset's (the v6 runs: 100k).
- ``device`` "cpu" (SB3: "auto", the same on this CPU-only install); torch runs 1 intra-op
  thread with denormals flushed, as our trainer.

Not carried over from our trainer: its exact-resume sync points (a resume here restarts the
sub-envs from a fresh seeded reset at the checkpoint; SB3's model, optimisers and replay are
restored) and its SIGTERM handler (a killed run resumes from its last checkpoint).

The run folder: config.json, checkpoint.zip + replay.pkl + state.json (every
``--checkpoint-every`` steps, each written to a temp file then ``os.replace``d; state.json last,
so a resume finds a consistent trio), best.pt (SB3's actor in the plain-torch inference format
of ``policies.sb3_sac``, by (stage, success, -dv) as ours), final.pt, episodes.csv, train.csv
(steps/s, updates/s, wall time), eval.csv, sb3/progress.csv (SB3's own losses) and summary.json.
SB3 is needed only to train: ``pip install -e '.[sb3]'``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
import tempfile
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from hybridorbit.cli_common import check_out_dir

logger = logging.getLogger("hybridorbit.train_sb3")

PROG = "python -m hybridorbit.train_sb3"
INSTALL_HINT = "stable-baselines3 is needed to train the SB3 baseline: pip install -e '.[sb3]'"
SEED_RANGE = (0, 2**31 - 1)
"""SB3 seeds numpy's legacy generator (< 2**32) with seed + sub-env index."""
TOTAL_STEPS_RANGE = (1, 100_000_000)
CHECKPOINT_RANGE = (1_000, 10_000_000)
MAX_PER_STAGE_RANGE = (30_000, 100_000_000)
"""Forced promotion: at least the paper preset's min_steps_per_stage."""
SB3_DEFAULT_NET_ARCH = (256, 256)
"""SB3's SAC ``MlpPolicy`` default (kept; ``--test-tiny`` shrinks it for the unit tests)."""
STATE_FORMAT = "hybridorbit-sb3-trainer-v1"

# The unit tests' run: every part (validation, promotion, checkpoints, resume) in seconds.
TINY: dict[str, Any] = {
    "n_envs": 4,
    "learning_starts": 200,
    "replay_capacity": 5_000,
    "min_steps_per_stage": 200,
    "max_steps_per_stage": 400,
    "eval_every_steps": 400,
    "eval_episodes": 2,
    "log_every_steps": 200,
}
TINY_NET_ARCH = (32, 32)
TINY_POOL_SIZE = 8


class CliError(Exception):
    """A bad command line: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise CliError(message)


# ---------------------------------------------------------------------------------------------
# the run's settings
# ---------------------------------------------------------------------------------------------
def paper_config(
    seed: int, total_steps: int, tiny: bool = False, max_steps_per_stage: int | None = None
) -> Any:
    """Our paper preset's ``TrainConfig`` (what the SB3 run must match), for this seed/budget
    (and a forced-promotion length other than the preset's, as our runs may set)."""
    from hybridorbit.train import PRESETS
    from policies.sac.run_config import TrainConfig

    values = {**PRESETS["paper"], "seed": seed, "total_steps": total_steps, "max_wall_s": 0.0}
    if tiny:
        values.update(TINY)
    if max_steps_per_stage is not None:
        values["max_steps_per_stage"] = max_steps_per_stage
    values.update(progress=False, test_eval=False, figure=False)
    return TrainConfig(**values)


def sb3_kwargs(cfg: Any, net_arch: Sequence[int]) -> dict[str, Any]:
    """SB3 SAC constructor arguments: SB3 defaults except the data budget and task fields."""
    gradient_steps = cfg.utd_ratio * cfg.n_envs
    if not float(gradient_steps).is_integer() or gradient_steps < 1:
        raise ValueError(
            f"utd_ratio x n_envs = {gradient_steps} must be a whole number of gradient steps"
        )
    return {
        "buffer_size": int(cfg.replay_capacity),
        "learning_starts": int(cfg.learning_starts),
        "batch_size": int(cfg.batch_size),
        "gamma": float(cfg.gamma),
        "train_freq": 1,
        "gradient_steps": int(gradient_steps),
        "seed": int(cfg.seed),
        "policy_kwargs": {"net_arch": [int(h) for h in net_arch]},
        "device": "cpu",
        "verbose": 0,
    }


# ---------------------------------------------------------------------------------------------
# the env: our batched vector env behind SB3's VecEnv API
# ---------------------------------------------------------------------------------------------
def make_sb3_vec_env_class() -> type:
    """The ``VecEnv`` adapter class (built on first use so that importing needs no SB3)."""
    global _ADAPTER
    if _ADAPTER is None:
        _ADAPTER = _build_adapter()
    return _ADAPTER


_ADAPTER: type | None = None


def _build_adapter() -> type:
    from gymnasium.vector import AutoresetMode
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    from policies.sac.agent import deadband, inverse_deadband
    from policies.sac.loop import episode_info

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

        def __init__(
            self, venv: Any, provider: Any, action_deadband: float, filter_on: bool
        ) -> None:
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
            from policies.sac.evaluation import apply_tolerance_scale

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
            obs = np.asarray(obs, dtype=np.float32)
            reward = np.asarray(reward, dtype=np.float64)
            term, trunc = np.asarray(term, dtype=bool), np.asarray(trunc, dtype=bool)
            done = term | trunc
            if self.filter_on:
                applied = np.asarray(self.provider.applied_action(info, command), np.float32)
                stored = inverse_deadband(applied, self.action_deadband)
            else:
                stored = raw
            self._ep_return += reward
            self._ep_length += 1
            infos: list[dict[str, Any]] = [{"stored_action": stored[i]} for i in range(len(raw))]
            for i in np.flatnonzero(done):
                m = self.provider.metrics(episode_info(info, int(i), AutoresetMode.SAME_STEP))
                infos[i].update(
                    {
                        "terminal_observation": np.asarray(info["final_obs"][i], np.float32),
                        "TimeLimit.truncated": bool(trunc[i] and not term[i]),
                        "episode": {"r": float(self._ep_return[i]), "l": int(self._ep_length[i])},
                        "mission": {"dv_mps": m.dv_mps, "success": m.success, "reason": m.reason},
                    }
                )
                self._ep_return[i] = 0.0
                self._ep_length[i] = 0
            return obs, reward.astype(np.float32), done, infos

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

    return OrbitSB3VecEnv


def make_filtered_action_sac() -> type:
    """SB3's SAC storing the env's ``stored_action`` (the command that really flew) in the
    replay instead of the sampled action: our trainer's semantics behind the safety filter."""
    from stable_baselines3 import SAC

    class FilteredActionSAC(SAC):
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

    return FilteredActionSAC


def make_train_env(cfg: Any, provider: Any) -> Any:
    """The SB3 training env of stage ``cfg.start_stage`` (tolerance scale applied)."""
    from policies.sac.evaluation import apply_tolerance_scale

    venv = provider.make_env(cfg.start_stage, cfg.n_envs, train=True)
    apply_tolerance_scale(venv, cfg.tolerance_scale(cfg.start_stage))
    return make_sb3_vec_env_class()(venv, provider, cfg.action_deadband, cfg.filter)


def make_provider(cfg: Any, tiny: bool = False) -> Any:
    """Our trainer's mission provider for ``cfg`` (filter, randomisation, reward, pools of
    256 missions per stage; ``tiny``: 8, for the unit tests)."""
    from hybridorbit.train_envs import make_provider as train_provider

    provider = train_provider("mission", cfg)
    if tiny:
        provider.pool_size = TINY_POOL_SIZE
    return provider


# ---------------------------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------------------------
@contextmanager
def atomic_file(path: Path) -> Iterator[Any]:
    """A binary file handle whose content replaces ``path`` only once fully written."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; run files are read by the team
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """``data`` as indented JSON, replacing ``path`` atomically."""
    with atomic_file(path) as f:
        f.write(json.dumps(data, indent=2).encode())


def save_actor_of(model: Any, path: Path, cfg: Any, layout: Any, extra: dict[str, Any]) -> None:
    """SB3 ``model``'s actor in the plain-torch inference file of ``policies.sb3_sac``."""
    from policies.sb3_sac import save_actor

    net_arch = model.policy_kwargs.get("net_arch", list(SB3_DEFAULT_NET_ARCH))
    save_actor(path, model.actor.state_dict(), net_arch, layout, cfg.action_deadband, extra)


# ---------------------------------------------------------------------------------------------
# the curriculum, validation, logging and checkpoints: one SB3 callback
# ---------------------------------------------------------------------------------------------
def make_callback_class() -> type:
    """``CurriculumCallback`` (built on first use: SB3 imported lazily)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from policies.sac.csv_log import EPISODE_COLUMNS, EVAL_COLUMNS, CsvLog
    from policies.sac.curriculum import Curriculum
    from policies.sac.evaluation import apply_tolerance_scale, run_episodes, summarise

    class CurriculumCallback(BaseCallback):
        """Our trainer's validation, curriculum, best-policy, logs and checkpoints around SB3.

        Validation, promotion and checkpoints run at the start of a rollout (one vector step
        with ``train_freq`` 1), where the last transition is stored and its gradient steps are
        done: the same point of the loop as in our trainer.
        """

        def __init__(self, cfg: Any, provider: Any, run_dir: Path, state: dict[str, Any]):
            super().__init__(verbose=0)
            self.cfg = cfg
            self.provider = provider
            self.run_dir = run_dir
            self.curriculum = Curriculum(cfg.curriculum_config())
            if state.get("curriculum"):
                self.curriculum.load_state_dict(state["curriculum"])
            self.best_score = float(state.get("best_score", -math.inf))
            self.episodes = int(state.get("episodes", 0))
            self.segment = int(state.get("segment", 0))
            self.wall0_s = float(state.get("wall_s", 0.0))
            self.last_validation: dict[str, float] = dict(state.get("last_validation", {}))
            self.recent: deque[tuple[float, float, float]] = deque(maxlen=50)
            self.logs: dict[str, CsvLog] = {}
            self._promoted = False
            self._bar: Any = None

        # -- bookkeeping ----------------------------------------------------------------------
        def wall_s(self) -> float:
            """Training wall time so far, over every resume [s]."""
            return self.wall0_s + time.perf_counter() - self._t0

        def state(self) -> dict[str, Any]:
            """What a resume needs beyond SB3's model and replay (plain JSON)."""
            return {
                "format": STATE_FORMAT,
                "steps": int(self.num_timesteps),
                "updates": int(self.model._n_updates),
                "episodes": self.episodes,
                "segment": self.segment,
                "wall_s": self.wall_s(),
                "best_score": self.best_score,
                "curriculum": self.curriculum.state_dict(),
                "last_validation": self.last_validation,
            }

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self._t0 = time.perf_counter()
            self._t_log, self._steps_log = self._t0, self.num_timesteps
            self._updates_log = self.model._n_updates
            self.next_ckpt = self._next_multiple(self.cfg.checkpoint_every_steps)
            self.next_log = self._next_multiple(self.cfg.log_every_steps)
            self.logs = {
                "episodes": CsvLog(self.run_dir / "episodes.csv", EPISODE_COLUMNS),
                "train": CsvLog(self.run_dir / "train.csv", TRAIN_COLUMNS),
                "eval": CsvLog(self.run_dir / "eval.csv", EVAL_COLUMNS),
            }
            self._bar = tqdm(
                total=self.cfg.total_steps,
                initial=self.num_timesteps,
                disable=not self.cfg.progress,
                unit="step",
                dynamic_ncols=True,
            )

        def _next_multiple(self, every: int) -> int:
            return (self.num_timesteps // every + 1) * every

        # -- per vector step ----------------------------------------------------------------
        def _on_step(self) -> bool:
            stage = self.curriculum.stage
            for i, info in enumerate(self.locals["infos"]):
                if "mission" not in info:
                    continue
                m, ep = info["mission"], info["episode"]
                self.episodes += 1
                self.logs["episodes"].write(
                    {
                        "step": self.num_timesteps,
                        "episode": self.episodes,
                        "stage": stage,
                        "env": i,
                        "return": ep["r"],
                        "length": ep["l"],
                        "dv": m["dv_mps"],
                        "success": m["success"],
                        "reason": m["reason"],
                    }
                )
                self.recent.append((ep["r"], float(m["success"]), m["dv_mps"]))
            self._bar.update(self.training_env.num_envs)
            return True

        def _on_rollout_start(self) -> None:
            steps = self.num_timesteps
            if steps == 0:
                return
            if steps >= self.next_log:
                self.next_log = self._next_multiple(self.cfg.log_every_steps)
                self._log_train()
            due = self.curriculum.due(steps) and steps >= self.cfg.learning_starts
            if due and self._validate_and_decide():
                self.segment += 1
                stage = self.curriculum.stage
                obs = self.training_env.reset_to_stage(
                    stage, self.cfg.tolerance_scale(stage), self._segment_seed()
                )
                self.model._last_obs = obs
            if steps >= self.next_ckpt and steps < self.cfg.total_steps:
                self.next_ckpt = self._next_multiple(self.cfg.checkpoint_every_steps)
                self.save_checkpoint()

        def _segment_seed(self) -> int:
            seq = np.random.SeedSequence([self.cfg.seed, 2, self.segment])
            return int(seq.generate_state(1)[0] % SEED_RANGE[1])

        def _log_train(self) -> None:
            now = time.perf_counter()
            dt = max(now - self._t_log, 1e-9)
            arr = np.array(self.recent) if self.recent else np.full((1, 3), np.nan)
            updates = int(self.model._n_updates)
            self.logs["train"].write(
                {
                    "step": self.num_timesteps,
                    "updates": updates,
                    "episodes": self.episodes,
                    "stage": self.curriculum.stage,
                    "steps_per_s": (self.num_timesteps - self._steps_log) / dt,
                    "updates_per_s": (updates - self._updates_log) / dt,
                    "wall_s": self.wall_s(),
                    "ret_recent": float(arr[:, 0].mean()),
                    "succ_recent": float(arr[:, 1].mean()),
                    "dv_recent": float(arr[:, 2].mean()),
                    **self._sb3_losses(),
                }
            )
            self.model.logger.dump(self.num_timesteps)  # SB3's own record: sb3/progress.csv
            for log in self.logs.values():
                log.flush()
            self._t_log, self._steps_log, self._updates_log = now, self.num_timesteps, updates
            self._bar.set_postfix(stage=self.curriculum.stage, refresh=False)

        def _sb3_losses(self) -> dict[str, float]:
            """The last losses SB3 recorded, under our train.csv names."""
            values = self.model.logger.name_to_value
            return {
                ours: float(values[key]) for key, ours in SB3_LOSS_NAMES.items() if key in values
            }

        # -- validation -----------------------------------------------------------------------
        def act_deterministic(self, obs: np.ndarray) -> np.ndarray:
            """Validation action: SB3's deterministic action through the deadband (what the
            shipped actor returns)."""
            from policies.sac.agent import deadband

            action, _ = self.model.predict(obs, deterministic=True)
            return deadband(np.asarray(action, np.float32), self.cfg.action_deadband)

        def validate(self, stage: int) -> dict[str, float]:
            """Our trainer's validation: the stage's fixed missions, its tolerance scale."""
            seeds = self.curriculum.config.validation_seeds(stage)
            env = self.provider.make_validation_env(stage, seeds)
            apply_tolerance_scale(env, self.cfg.tolerance_scale(stage))
            try:
                records = run_episodes(env, self.provider, self.act_deterministic, seeds)
            finally:
                env.close()
            return summarise(records)

        def _validate_and_decide(self) -> bool:
            stage, steps = self.curriculum.stage, self.num_timesteps
            stats = self.validate(stage)
            self.last_validation = {"stage": float(stage), "step": float(steps), **stats}
            decision = self.curriculum.report(steps, stats["success_rate"])
            self.logs["eval"].write(
                {
                    "step": steps,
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
            self.logs["eval"].flush()
            logger.info(
                "step %d stage %d: validation success %.2f, dv %.1f m/s (%s); %.1f steps/s overall",
                steps,
                stage,
                stats["success_rate"],
                stats["dv_mean_mps"],
                decision.reason,
                steps / max(self.wall_s(), 1e-9),
            )
            # Best policy as ours: the highest stage first, then success, then (lower) dv.
            score = 1000.0 * stage + 100.0 * stats["success_rate"] - 1e-3 * stats["dv_mean_mps"]
            if score > self.best_score:
                self.best_score = score
                save_actor_of(
                    self.model,
                    self.run_dir / "best.pt",
                    self.cfg,
                    self.provider.layout,
                    self.record(),
                )
            return decision.promoted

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

        # -- checkpoints ----------------------------------------------------------------------
        def save_checkpoint(self) -> None:
            """Model, replay and trainer state, each atomically; state.json last."""
            for log in self.logs.values():
                log.flush()
            with atomic_file(self.run_dir / "checkpoint.zip") as f:
                self.model.save(f)
            with atomic_file(self.run_dir / "replay.pkl") as f:
                self.model.save_replay_buffer(f)
            write_json_atomic(self.run_dir / "state.json", self.state())

        def close(self) -> None:
            for log in self.logs.values():
                log.close()
            if self._bar is not None:
                self._bar.close()

    return CurriculumCallback


SB3_LOSS_NAMES = {
    "train/critic_loss": "critic_loss",
    "train/actor_loss": "actor_loss",
    "train/ent_coef": "alpha",
    "train/ent_coef_loss": "alpha_loss",
}
TRAIN_COLUMNS = (
    "step",
    "updates",
    "episodes",
    "stage",
    "steps_per_s",
    "updates_per_s",
    "wall_s",
    "ret_recent",
    "succ_recent",
    "dv_recent",
    *SB3_LOSS_NAMES.values(),
)


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
def train(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """Train (or resume) the run ``args.out``; returns the summary written to summary.json."""
    import torch
    from stable_baselines3.common.logger import configure

    from hybridorbit.train_export import git_commit
    from policies.sac.csv_log import CsvLog

    torch.set_num_threads(1)  # as ours: 1 thread is fastest for batch-256 steps on 2 cores
    torch.set_flush_denormal(True)  # subnormal late-training weights cost ~100x per op
    out: Path = args.out
    net_arch = TINY_NET_ARCH if args.test_tiny else SB3_DEFAULT_NET_ARCH
    state: dict[str, Any] = {}
    if args.resume:
        meta = json.loads((out / "config.json").read_text())
        state = json.loads((out / "state.json").read_text())
        max_per_stage = args.max_steps_per_stage or meta["train_config"]["max_steps_per_stage"]
        total = args.total_steps or meta["total_steps"]
        cfg = paper_config(meta["seed"], total, bool(meta["tiny"]), max_per_stage)
        net_arch = tuple(meta["net_arch"])
        tiny = bool(meta["tiny"])
    else:
        total = args.total_steps or 450_000
        cfg = paper_config(args.seed, total, args.test_tiny, args.max_steps_per_stage)
        tiny = bool(args.test_tiny)
    cfg = dataclasses.replace(
        cfg, progress=not args.no_progress, checkpoint_every_steps=args.checkpoint_every
    )
    provider = make_provider(cfg, tiny)
    env = make_train_env(cfg, provider)
    algo = make_filtered_action_sac()
    if args.resume:
        model = algo.load(out / "checkpoint.zip", env=env, device="cpu")
        model.load_replay_buffer(out / "replay.pkl")
        if int(model.num_timesteps) != int(state["steps"]):
            raise ValueError(f"{out}: checkpoint.zip and state.json disagree on the step count")
        for name in ("episodes.csv", "train.csv", "eval.csv"):
            CsvLog.truncate_after(out / name, int(state["steps"]))
        stage = int(state["curriculum"]["stage"])
        # The env is fresh: reset it into the checkpoint's stage (a sync point, as ours).
        model._last_obs = env.reset_to_stage(
            stage, cfg.tolerance_scale(stage), _resume_seed(cfg.seed, int(state["segment"]))
        )
    else:
        model = algo("MlpPolicy", env, **sb3_kwargs(cfg, net_arch))
    model.set_logger(configure(str(out / "sb3"), ["csv"]))
    meta = {
        "seed": int(cfg.seed),
        "total_steps": int(cfg.total_steps),
        "tiny": tiny,
        "net_arch": list(net_arch),
        "sb3_kwargs": sb3_kwargs(cfg, net_arch),
        "train_config": dataclasses.asdict(cfg),
        "command": command,
        "git_commit": git_commit(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if args.resume:
        old = json.loads((out / "config.json").read_text())
        meta["first_command"] = old.get("first_command", old["command"])
        meta["resume_history"] = [
            *old.get("resume_history", []),
            {k: old.get(k) for k in ("command", "git_commit", "started_utc")},
        ]
    write_json_atomic(out / "config.json", meta)
    callback = make_callback_class()(cfg, provider, out, state)
    t0 = time.perf_counter()
    steps0 = int(model.num_timesteps)
    updates0 = int(model._n_updates)
    try:
        model.learn(
            cfg.total_steps - steps0 if args.resume else cfg.total_steps,
            callback=callback,
            reset_num_timesteps=not args.resume,
            log_interval=None,
        )
        callback.save_checkpoint()
    finally:
        callback.close()
        env.close()
    run_s = max(time.perf_counter() - t0, 1e-9)
    save_actor_of(model, out / "final.pt", cfg, provider.layout, callback.record())
    summary = {
        "steps": int(model.num_timesteps),
        "updates": int(model._n_updates),
        "episodes": callback.episodes,
        "stage": callback.curriculum.stage,
        "wall_s": callback.wall_s(),
        "steps_per_s": (int(model.num_timesteps) - steps0) / run_s,
        "updates_per_s": (int(model._n_updates) - updates0) / run_s,
        "validation": callback.last_validation,
        "history": callback.curriculum.state_dict()["history"],
    }
    write_json_atomic(out / "summary.json", summary)
    return summary


def _resume_seed(seed: int, segment: int) -> int:
    seq = np.random.SeedSequence([seed, 3, segment])
    return int(seq.generate_state(1)[0] % SEED_RANGE[1])


# ---------------------------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------------------------
def export(src: Path, dst: Path, reference: Path | None, command: str) -> dict[str, Any]:
    """Ship ``src`` (best.pt / final.pt of a run): evaluate it on the "test" set through the
    env as our export does, copy the actor file to ``dst`` and write its card ``dst.json``.

    The card holds the best policy's counters (steps, updates, wall_s at its validation), the
    whole run's (summary.json), the training command and commit, the validation, the test-set
    evaluation and, with ``reference`` (one of our run folders), the wall-time ratio.
    """
    import hashlib

    from hybridorbit.train_envs import MissionProvider
    from hybridorbit.train_export import evaluate_scenario_set, git_commit
    from policies.sb3_sac import load_actor, save_actor
    from policies.torch_utils import configure_torch, safe_load

    configure_torch(1)
    provider = MissionProvider(filter_on=False, seed=0)
    agent, extra = load_actor(src, provider.layout)
    evaluation = evaluate_scenario_set(agent, provider, "test")
    run_dir = src.parent
    meta = _read_json(run_dir / "config.json")
    run = _read_json(run_dir / "summary.json")
    card: dict[str, Any] = {
        "policy": "sb3_sac",
        "file": dst.name,
        "trained_from": str(src),
        "algorithm": "stable_baselines3.SAC('MlpPolicy') + FilteredActionSAC replay semantics",
        "sb3_kwargs": meta.get("sb3_kwargs", {}),
        "train_command": meta.get("first_command", meta.get("command", "")),
        "resume_commands": [h.get("command") for h in meta.get("resume_history", [])],
        "git_commit": meta.get("git_commit", ""),
        "export_command": command,
        "export_git_commit": git_commit(),
        "exported_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seed": extra.get("seed", meta.get("seed")),
        "steps": extra.get("steps"),
        "updates": extra.get("updates"),
        "wall_s": extra.get("wall_s"),
        "stage_reached": extra.get("stage"),
        "validation": extra.get("last_validation", {}),
        "run": {
            k: run.get(k)
            for k in (
                "steps",
                "updates",
                "wall_s",
                "steps_per_s",
                "updates_per_s",
                "stage",
                "history",
            )
        },
        "evaluation": {
            "test_env": evaluation,
            "note": "through the env (truth observations, no UKF, no safety filter); the "
            "closed-loop evaluation (UKF + CBF filter) is hybridorbit.run --policy sb3_sac",
        },
    }
    if reference is not None:
        card["reference"] = _wall_ratio(run, reference)
    raw = safe_load(src)
    save_actor(
        dst,
        raw["state_dict"],
        raw["net_arch"],
        provider.layout,
        float(raw["action_deadband"]),
        extra,
    )
    data = dst.read_bytes()
    card["size_bytes"] = len(data)
    card["sha256"] = hashlib.sha256(data).hexdigest()
    dst.chmod(0o644)  # the atomic temp file is created 0600
    write_json_atomic(dst.with_suffix(".json"), card)
    return card


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


def _wall_ratio(run: dict[str, Any], reference: Path) -> dict[str, Any]:
    """This run's wall time over ``reference``'s (our trainer's summary.json), per env step."""
    ref = _read_json(reference / "summary.json")
    if not ref or not run:
        raise ValueError(f"--reference {reference}: needs summary.json in both run folders")
    ours_s_per_step = float(ref["wall_s"]) / int(ref["steps"])
    sb3_s_per_step = float(run["wall_s"]) / int(run["steps"])
    return {
        "run": str(reference),
        "steps": int(ref["steps"]),
        "wall_s": float(ref["wall_s"]),
        "sb3_over_ours_wall_per_step": sb3_s_per_step / ours_s_per_step,
    }


# ---------------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Train / ship the Stable-Baselines3 SAC baseline.")
    p.add_argument("--seed", type=int, default=0, help=f"master seed, {list(SEED_RANGE)}")
    p.add_argument("--out", type=Path, default=None, help="run folder")
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help="env transitions to collect (default 450000, as our v6 runs)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=50_000,
        help=f"transitions between checkpoints, {list(CHECKPOINT_RANGE)}",
    )
    p.add_argument(
        "--max-steps-per-stage",
        type=int,
        default=None,
        help="force promotion after this many transitions in a stage (default: the paper "
        "preset's; pass our run's value, e.g. 100000 for the v6 runs)",
    )
    p.add_argument("--resume", action="store_true", help="continue OUT from its checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    p.add_argument(
        "--export",
        type=Path,
        default=None,
        metavar="PT",
        help="instead of training: evaluate a run's best.pt/final.pt and ship it",
    )
    p.add_argument(
        "--ship-as",
        type=Path,
        default=None,
        metavar="PT",
        help="with --export: the shipped file (card: same name .json)",
    )
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        metavar="RUN",
        help="with --export: our trainer's run folder, for the wall-time ratio",
    )
    p.add_argument("--test-tiny", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def _check_range(flag: str, value: int | None, bounds: tuple[int, int]) -> None:
    if value is not None and not bounds[0] <= value <= bounds[1]:
        raise CliError(f"{flag}: got {value}, allowed [{bounds[0]}, {bounds[1]}]")


def check_args(args: argparse.Namespace) -> None:
    """Every refusal before anything is written (CliError, one line)."""
    if args.export is not None:
        if args.ship_as is None:
            raise CliError("--export needs --ship-as PT")
        if not args.export.is_file():
            raise CliError(f"--export: {args.export} is not a file")
        if args.reference is not None and not (args.reference / "summary.json").is_file():
            raise CliError(f"--reference: {args.reference}/summary.json does not exist")
        return
    _check_range("--seed", args.seed, SEED_RANGE)
    _check_range("--total-steps", args.total_steps, TOTAL_STEPS_RANGE)
    _check_range("--checkpoint-every", args.checkpoint_every, CHECKPOINT_RANGE)
    _check_range("--max-steps-per-stage", args.max_steps_per_stage, MAX_PER_STAGE_RANGE)
    if args.out is None:
        raise CliError("--out: a run folder is required")
    try:
        check_out_dir("--out", args.out)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    files = ("checkpoint.zip", "replay.pkl", "state.json", "config.json")
    if args.resume:
        missing = [f for f in files if not (args.out / f).is_file()]
        if missing:
            raise CliError(f"--resume: {args.out} lacks {', '.join(missing)}")
        done = json.loads((args.out / "state.json").read_text())["steps"]
        if args.total_steps is not None and args.total_steps <= done:
            raise CliError(f"--total-steps: got {args.total_steps}, allowed > {done} (done)")
    elif (args.out / "state.json").exists():
        raise CliError(f"--out: {args.out} already holds a run; use --resume or another --out")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 ok, 2 bad command line (nothing written), 1 SB3 missing."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = " ".join([PROG, *argv])
    try:
        args = build_parser().parse_args(argv)
        check_args(args)
    except CliError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.export is not None:
        try:
            card = export(args.export, args.ship_as, args.reference, command)
        except ValueError as exc:
            print(f"{PROG}: error: --export {args.export}: {exc}", file=sys.stderr)
            return 2
        _print_card(card)
        return 0
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print(f"{PROG}: error: {INSTALL_HINT}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    summary = train(args, command)
    print(
        f"trained {summary['steps']} steps / {summary['updates']} updates in "
        f"{summary['wall_s']:.0f} s ({summary['steps_per_s']:.1f} steps/s, "
        f"{summary['updates_per_s']:.1f} upd/s), stage {summary['stage']}; run folder {args.out}"
    )
    return 0


def _print_card(card: dict[str, Any]) -> None:
    ev = card["evaluation"]["test_env"]
    print(
        f"shipped {card['file']} ({card['size_bytes'] / 1e6:.2f} MB) from {card['trained_from']}"
        f": {card['steps']} steps, {card['updates']} updates, {card['wall_s']:.0f} s; test "
        f"success {ev['success_rate']:.2f}, dv {ev['dv_mean_mps']:.1f} m/s"
    )
    ref = card.get("reference")
    if ref:
        print(
            f"training wall time per env step, SB3 / ours ({ref['run']}): "
            f"{ref['sb3_over_ours_wall_per_step']:.2f}"
        )


if __name__ == "__main__":
    raise SystemExit(main())
