"""What a controller may know at a decision: the navigation estimate (own state and debris tracks).

Every controller sees the world only through this record, produced by `estimation` (or by a
perfect-knowledge adapter in tests), so that learned and classic controllers are judged on the
same information.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.elements import mean_elements

Array = NDArray[np.float64]


def _empty(shape: tuple[int, ...]) -> Array:
    return np.zeros(shape)


@dataclass(frozen=True)
class NavigationEstimate:
    """Estimated own state and debris tracks at time ``t_s``.

    Debris quantities are relative to the spacecraft (object minus spacecraft), ECI axes, for
    the K objects currently tracked; ``debris_ids`` says which mission object each row is.
    """

    t_s: float
    """Mission time of the estimate [s]."""
    state: Array
    """Own state (7,) = r m, v m/s (ECI), mass kg."""
    covariance: Array
    """Own r, v covariance (6, 6) [m^2, m^2/s, m^2/s^2]."""
    debris_ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Mission object index of each track (K,)."""
    debris_rel_position: Array = field(default_factory=lambda: _empty((0, 3)))
    """Relative positions (K, 3) m, ECI."""
    debris_rel_velocity: Array = field(default_factory=lambda: _empty((0, 3)))
    """Relative velocities (K, 3) m/s, ECI."""
    debris_covariance: Array = field(default_factory=lambda: _empty((0, 6, 6)))
    """Relative state covariances (K, 6, 6), own uncertainty included."""
    mean_elements: Array | None = field(default=None, compare=False)
    """J2 mean elements (6,) of ``state`` (`astro.elements.mean_elements`), when the navigator
    computed them for every member of a batch in one call; None: `mean` computes them."""

    def mean(self) -> Array:
        """J2 mean elements (6,) = a, ex, ey, inc, raan, u of ``state``, computed once per
        estimate (several parts of a policy read them at each decision)."""
        if self.mean_elements is None:
            own = self.state
            object.__setattr__(self, "mean_elements", mean_elements(own[:3], own[3:6]))
        assert self.mean_elements is not None
        return self.mean_elements

    @property
    def n_debris(self) -> int:
        """Number of tracked objects K."""
        return int(self.debris_ids.shape[0])

    @classmethod
    def from_truth(
        cls,
        t_s: float,
        state: Array,
        rel_position: Array,
        rel_velocity: Array,
        visible: NDArray[np.bool_],
        covariance: Array | None = None,
        debris_covariance: Array | None = None,
    ) -> NavigationEstimate:
        """A perfect navigator's estimate from simulator truth (one member of a batch).

        :param state: own state (7,); ``rel_position``/``rel_velocity`` (M, 3) for all M mission
            objects, of which the ``visible`` (M,) ones become tracks.
        :param covariance: own (6, 6) covariance to report (default zeros: exact truth).
        :param debris_covariance: one (6, 6) covariance given to every track (default zeros).
        """
        ids = np.flatnonzero(visible)
        deb_cov = np.zeros((6, 6)) if debris_covariance is None else debris_covariance
        return cls(
            t_s=float(t_s),
            state=np.array(state, dtype=np.float64),
            covariance=np.zeros((6, 6)) if covariance is None else np.array(covariance),
            debris_ids=ids.astype(np.int64),
            debris_rel_position=np.array(rel_position[ids], dtype=np.float64),
            debris_rel_velocity=np.array(rel_velocity[ids], dtype=np.float64),
            debris_covariance=np.broadcast_to(deb_cov, (ids.size, 6, 6)).copy(),
        )
