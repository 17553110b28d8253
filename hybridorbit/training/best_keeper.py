"""The best-keeper: which validated policy a run ships (``best.pt``), by one score.

The score ranks the highest curriculum stage first, then the validation success rate, then the
lower mean Delta-v. The weights make it lexicographic in practice: a stage is worth 1000,
a whole success rate 100 (one mission of 16 validation missions: 6.25), and Delta-v
1e-3 per m/s, so Delta-v decides only between equal stage and success until it differs by
more than ~6,000 m/s (the missions spend ~50-300 m/s).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

STAGE_WEIGHT = 1000.0
"""Score per curriculum stage."""
SUCCESS_WEIGHT = 100.0
"""Score per unit of validation success rate."""
DV_WEIGHT = 1e-3
"""Score lost per m/s of mean validation Delta-v."""


def validation_score(stage: int, success_rate: float, dv_mean_mps: float) -> float:
    """The score of a validation: ``stage`` (1-based curriculum stage of the validation
    missions), ``success_rate`` in [0, 1], ``dv_mean_mps`` mean total Delta-v [m/s]."""
    return STAGE_WEIGHT * stage + SUCCESS_WEIGHT * success_rate - DV_WEIGHT * dv_mean_mps


class BestKeeper:
    """Keeps the policy of the highest score seen so far (strictly higher replaces it).

    :param score: the best score so far (``-inf`` for a new run, the checkpoint's on resume).
    :param validation: what was recorded with it (plain floats, for summaries and cards).
    """

    def __init__(self, score: float = -math.inf, validation: dict[str, float] | None = None):
        self.score = float(score)
        self.validation: dict[str, float] = dict(validation or {})

    def offer(self, score: float, validation: dict[str, float], save: Callable[[], object]) -> bool:
        """Call ``save`` (write the policy) and remember ``score`` if it beats the best; True
        then. A NaN score never wins (nor does a tie: the earlier policy stays)."""
        if not score > self.score:
            return False
        self.score = float(score)
        self.validation = dict(validation)
        save()
        return True

    def state_dict(self) -> dict[str, Any]:
        """The keeper in a checkpoint (the keys trainer checkpoints have always used)."""
        return {"best_score": self.score, "best_validation": dict(self.validation)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> BestKeeper:
        """The keeper of ``state_dict``'s keys (missing keys: a new run's keeper)."""
        return cls(
            float(state.get("best_score", -math.inf)), dict(state.get("best_validation", {}))
        )
