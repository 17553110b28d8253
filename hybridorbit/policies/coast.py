"""The do-nothing controller: zero thrust. Shows what the filter and the drift do alone."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hybridorbit.mission.estimate import NavigationEstimate


class CoastPolicy:
    """Always commands zero thrust (the safety filter may still add an avoidance command)."""

    name = "coast"

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Nothing to prepare."""

    def act(self, estimate: NavigationEstimate) -> NDArray[np.float64]:
        """Zero command, (3,)."""
        return np.zeros(3)
