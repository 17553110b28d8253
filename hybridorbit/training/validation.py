"""The validation driver: a policy flown on a provider's vector envs (``EnvProvider``: envs per
curriculum stage, mission outcomes from infos), its episode records and their statistics, and
the curriculum validation every curriculum learner runs (SAC/DDPG, SB3): the stage's fixed
missions, the curriculum's decision, the eval.csv row and the best-keeper's offer."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from hybridorbit.policies.learned.sac.networks import LayoutLike
from hybridorbit.training.best_keeper import BestKeeper, validation_score
from hybridorbit.training.csv_log import CsvLog
from hybridorbit.training.curriculum import Curriculum, CurriculumConfig, StageDecision
from hybridorbit.training.vector_env import (
    autoreset_mode,
    box_bounds,
    episode_info,
    scale_action,
)

Act = Callable[[np.ndarray], np.ndarray]
"""obs (N, D) float32 -> normalised actions (N, A): the deterministic policy being judged."""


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


def apply_tolerance_scale(env: Any, scale: float) -> None:
    """Multiply the transfer tolerances of ``env``'s missions by ``scale`` (``tolerance_scales``);
    1 leaves any env alone, another factor needs ``env.set_tolerance_scale``."""
    if scale == 1.0:
        return
    setter = getattr(env, "set_tolerance_scale", None)
    if setter is None:
        raise ValueError("tolerance_scales: this env has no set_tolerance_scale")
    setter(scale)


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
    low, high = box_bounds(env)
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


def validate_on_stage(
    provider: EnvProvider,
    curriculum: CurriculumConfig,
    stage: int,
    tolerance_scale: float,
    act: Act,
) -> dict[str, float]:
    """``act`` on stage ``stage``'s fixed validation missions (``curriculum.validation_seeds``)
    with the stage's transfer ``tolerance_scale``; ``summarise``'s statistics."""
    seeds = curriculum.validation_seeds(stage)
    env = provider.make_validation_env(stage, seeds)
    apply_tolerance_scale(env, tolerance_scale)
    try:
        records = run_episodes(env, provider, act, seeds)
    finally:
        env.close()
    return summarise(records)


@dataclass(frozen=True)
class ValidationOutcome:
    """What one curriculum validation found."""

    validation: dict[str, float]
    """The stage, step and ``summarise`` statistics (the run's ``last_validation``)."""
    decision: StageDecision
    """The curriculum's decision on it."""
    best: bool
    """True when the best-keeper kept this policy."""


def validate_and_decide(
    curriculum: Curriculum,
    stats: dict[str, float],
    step: int,
    updates: int,
    eval_log: CsvLog,
    keeper: BestKeeper,
    save_best: Callable[[dict[str, float]], object],
) -> ValidationOutcome:
    """After a validation of the current stage (``stats``, at ``step`` transitions and
    ``updates`` gradient updates): the curriculum's decision, the eval.csv row (flushed) and
    the best-keeper's offer. ``save_best(validation)`` writes best.pt when it wins; it gets
    the outcome's ``validation`` first, so that the file it writes records it as the run's
    last validation."""
    stage = curriculum.stage
    validation = {"stage": float(stage), "step": float(step), **stats}
    decision = curriculum.report(step, stats["success_rate"])
    # eval.csv's columns: the decision's fields and the validation's Delta-v and return.
    eval_log.write(
        {
            **dataclasses.asdict(decision),
            "dv_mean": stats["dv_mean_mps"],
            "return_mean": stats["return_mean"],
        }
    )
    eval_log.flush()
    score = validation_score(stage, stats["success_rate"], stats["dv_mean_mps"])
    kept = {**validation, "updates": float(updates)}
    best = keeper.offer(score, kept, lambda: save_best(validation))
    return ValidationOutcome(validation, decision, best)
