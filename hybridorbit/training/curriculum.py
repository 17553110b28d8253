"""Curriculum over mission stages (paper eq. 8): promote on validation success, never demote.

The paper trains on a staged task distribution: stage 1 station-keeping only, stage 2 adds orbit
transfers, stage 3 adds debris avoidance (up to 3 objects). Promotion here is by *measured*
competence, not by a step count alone: every ``eval_every_steps`` transitions the deterministic
policy runs a validation batch of missions drawn from the current stage with fixed seeds (the same
missions every time, so successive success rates are comparable), and the stage advances when

    success_rate > promote_success   and   steps_in_stage >= min_steps_per_stage.

An optional ``max_steps_per_stage`` forces promotion after that many transitions (logged as
forced, so that a stuck stage cannot eat the whole budget silently). The curriculum never demotes;
a validation success that falls below the threshold after promotion is only recorded.

Everything here is plain Python: the trainer calls ``due`` and ``report`` and persists
``state_dict()`` (ints, floats, strings: safe for ``torch.load(weights_only=True)``).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Any

from hybridorbit.policies.learned.sac.config import check_int

logger = logging.getLogger(__name__)

EVAL_SEED_RANGE: tuple[int, int] = (0, 2**31 - 1)
"""Allowed validation base seeds (stage seeds add 1000 per stage and the mission index)."""


@dataclass(frozen=True)
class CurriculumConfig:
    """When the curriculum evaluates and promotes."""

    n_stages: int = 3
    """Number of stages (paper: 3 = maintenance, + transfer, + avoidance)."""
    start_stage: int = 1
    """Stage the training starts in (1-based)."""
    promote_success: float = 0.7
    """Promote when the validation success rate is strictly above this, in [0, 1]."""
    min_steps_per_stage: int = 20_000
    """Transitions that must be collected in a stage before it can be left."""
    max_steps_per_stage: int = 0
    """Force promotion after this many transitions in a stage (0 = never force)."""
    eval_every_steps: int = 10_000
    """Transitions between validation batches."""
    eval_episodes: int = 16
    """Missions in one validation batch (deterministic policy, fixed seeds)."""
    eval_seed: int = 900_000
    """Base seed of the validation missions, in ``EVAL_SEED_RANGE``; stage s uses
    eval_seed + 1000 s + k, k < episodes."""

    def __post_init__(self) -> None:
        check_int("n_stages", self.n_stages, 1)
        if not isinstance(self.start_stage, int) or not 1 <= self.start_stage <= self.n_stages:
            raise ValueError(f"start_stage={self.start_stage!r} must lie in [1, {self.n_stages}]")
        if not 0.0 <= self.promote_success <= 1.0:
            raise ValueError(f"promote_success={self.promote_success!r} must lie in [0, 1]")
        for name in ("min_steps_per_stage", "max_steps_per_stage"):
            check_int(name, getattr(self, name), 0)
        if self.max_steps_per_stage and self.max_steps_per_stage < self.min_steps_per_stage:
            raise ValueError(
                f"max_steps_per_stage={self.max_steps_per_stage} must be 0 or >= "
                f"min_steps_per_stage={self.min_steps_per_stage}"
            )
        for name in ("eval_every_steps", "eval_episodes"):
            check_int(name, getattr(self, name), 1)
        check_int("eval_seed", self.eval_seed, *EVAL_SEED_RANGE)

    def validation_seeds(self, stage: int) -> list[int]:
        """The fixed mission seeds of stage ``stage``'s validation batch."""
        return [self.eval_seed + 1000 * stage + k for k in range(self.eval_episodes)]


@dataclass(frozen=True)
class StageDecision:
    """The outcome of one validation report."""

    step: int
    """Total transitions when the validation ran."""
    stage: int
    """Stage that was validated."""
    success_rate: float
    """Validation success rate in [0, 1]."""
    steps_in_stage: int
    """Transitions collected in that stage so far."""
    promoted: bool
    """True when the curriculum moved to ``new_stage``."""
    new_stage: int
    """Stage after the decision (== stage unless promoted)."""
    reason: str
    """Why: 'threshold', 'forced' (max_steps_per_stage), 'too-early', 'below-threshold',
    'final-stage', or 'regressed' (below the threshold in a stage already promoted past)."""


class Curriculum:
    """Stage bookkeeping for training. 1-based stages; ``stage == n_stages`` is the last one.

    :param config: thresholds and schedule.
    :param step: total transitions at construction (stage start).
    """

    def __init__(self, config: CurriculumConfig, step: int = 0) -> None:
        self.config = config
        self.stage = config.start_stage
        self.stage_start_step = int(step)
        self.last_eval_step = int(step)
        self.best_success: dict[int, float] = {}
        self.history: list[StageDecision] = []

    @property
    def final(self) -> bool:
        """True in the last stage."""
        return self.stage >= self.config.n_stages

    def steps_in_stage(self, step: int) -> int:
        """Transitions collected since the current stage began."""
        return int(step) - self.stage_start_step

    def due(self, step: int) -> bool:
        """True when a validation batch should run at total transition count ``step``."""
        return int(step) - self.last_eval_step >= self.config.eval_every_steps

    def report(self, step: int, success_rate: float) -> StageDecision:
        """Record a validation result of the current stage and decide about promotion."""
        if not 0.0 <= success_rate <= 1.0:
            raise ValueError(f"success_rate={success_rate!r} must lie in [0, 1]")
        cfg = self.config
        step = int(step)
        self.last_eval_step = step
        stage = self.stage
        in_stage = self.steps_in_stage(step)
        best = self.best_success.get(stage, -1.0)
        self.best_success[stage] = max(best, success_rate)
        promoted = False
        if self.final:
            reason = "final-stage"
        elif success_rate > cfg.promote_success and in_stage >= cfg.min_steps_per_stage:
            promoted, reason = True, "threshold"
        elif cfg.max_steps_per_stage and in_stage >= cfg.max_steps_per_stage:
            promoted, reason = True, "forced"
        elif success_rate > cfg.promote_success:
            reason = "too-early"
        else:
            reason = "below-threshold"
        if not promoted and best > cfg.promote_success >= success_rate:
            # Never demote; but say so when competence in this stage has been lost.
            reason = "regressed"
            logger.warning(
                "stage %d validation success %.2f fell below the threshold %.2f (best %.2f); "
                "the curriculum does not demote",
                stage,
                success_rate,
                cfg.promote_success,
                best,
            )
        if promoted:
            self.stage += 1
            self.stage_start_step = step
            logger.info(
                "curriculum: stage %d -> %d at step %d (success %.2f, %s)",
                stage,
                self.stage,
                step,
                success_rate,
                reason,
            )
        decision = StageDecision(
            step=step,
            stage=stage,
            success_rate=float(success_rate),
            steps_in_stage=in_stage,
            promoted=promoted,
            new_stage=self.stage,
            reason=reason,
        )
        self.history.append(decision)
        return decision

    def state_dict(self) -> dict[str, Any]:
        """Plain ints/floats/strings (safe for ``torch.load(weights_only=True)``)."""
        return {
            "stage": self.stage,
            "stage_start_step": self.stage_start_step,
            "last_eval_step": self.last_eval_step,
            "best_success": {str(k): v for k, v in self.best_success.items()},
            "history": [asdict(d) for d in self.history],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``state_dict()``; the stage must exist in this curriculum's config."""
        stage = int(state["stage"])
        if not 1 <= stage <= self.config.n_stages:
            raise ValueError(f"stage={stage} must lie in [1, {self.config.n_stages}]")
        self.stage = stage
        self.stage_start_step = int(state["stage_start_step"])
        self.last_eval_step = int(state["last_eval_step"])
        self.best_success = {int(k): float(v) for k, v in state["best_success"].items()}
        self.history = [StageDecision(**d) for d in state["history"]]
