"""The one interface every controller implements, learned or classic."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hybridorbit.mission.estimate import NavigationEstimate


@runtime_checkable
class Policy(Protocol):
    """A controller: reset with the mission plan, then one normalised RTN command per decision.

    ``act`` returns a (3,) array in [-1, 1]^3: thrust along radial, transverse and normal of the
    spacecraft's RTN frame as a fraction of F_max per axis (paper eq. 3). It sees only
    the navigation estimate, never the truth; the safety filter acts on its output afterwards.
    """

    name: str

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Start a new episode of ``mission`` (a `hybridorbit.mission.Mission`)."""
        ...

    def act(self, estimate: NavigationEstimate) -> NDArray[np.float64]:
        """Command for the decision at ``estimate.t_s``; shape (3,), each axis in [-1, 1]."""
        ...
