"""``Navigator`` for a batch of N episodes in lockstep: the own state on ``BatchOrbitUKF``.

``BatchNavigator.step`` is ``Navigator.step`` for every active member at once: predict over
each member's gap with its applied thrust (members whose time did not advance: update only),
then fold in its own fix. The own-state filter is batched (``BatchOrbitUKF``); the debris
tracks stay one ``DebrisTracks`` per member (they are already vectorised over a member's
objects), stepped in a loop over the members that have a track or a debris measurement this
step (none in an episode without debris; batching them over members is left for later).
Each member's result equals its own ``Navigator`` fed the same inputs
(tests/estimation/test_batch_ukf.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.elements import mean_elements
from hybridorbit.estimation.batch_ukf import BatchOrbitUKF, stack_own_measurements
from hybridorbit.estimation.debris_tracks import DebrisTracks
from hybridorbit.estimation.navigator import NavigatorConfig
from hybridorbit.estimation.sensors import DebrisMeasurement
from hybridorbit.estimation.ukf import _RV_SCALE
from hybridorbit.mission.estimate import NavigationEstimate

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

__all__ = ["BatchNavigator"]


class BatchNavigator:
    """N navigators (own-state UKF batched, debris tracks per member) stepped together.

    :param n_members: batch size N (>= 1).
    :param config: tunings and nominal models, shared by every member.
    """

    def __init__(self, n_members: int, config: NavigatorConfig | None = None) -> None:
        self.config = config or NavigatorConfig()
        c = self.config
        self.ukf = BatchOrbitUKF(n_members, c.ukf, c.force_model, c.spacecraft)
        self.n_members = self.ukf.n_members
        self.tracks = [
            DebrisTracks(c.debris, c.force_model, c.spacecraft) for _ in range(self.n_members)
        ]
        self.t_s: Array = np.zeros(self.n_members)
        self.n_steps: IntArray = np.zeros(self.n_members, dtype=np.int64)
        self.started: BoolArray = np.zeros(self.n_members, dtype=bool)

    def reset(
        self,
        initial_state: ArrayLike,
        initial_covariance: ArrayLike,
        t0_s: float | ArrayLike = 0.0,
        members: ArrayLike | None = None,
    ) -> None:
        """Start the ``members`` (bool (N,), default all) at ``t0_s`` (float or (N,)) from
        estimates (N, 7) (or one (7,)) and r, v covariances (N, 6, 6) (or one (6, 6))."""
        sel = self.ukf._mask(members, "members")
        self.ukf.reset(initial_state, initial_covariance, sel)
        t0 = np.broadcast_to(np.asarray(t0_s, dtype=np.float64), (self.n_members,))
        for i in np.flatnonzero(sel):  # per-member debris sets: reset is not a hot path
            self.tracks[i].reset()
        self.t_s[sel] = t0[sel]
        self.n_steps[sel] = 0
        self.started[sel] = True

    def step(
        self,
        t_s: float | ArrayLike,
        applied_thrust_rtn_n: ArrayLike | None,
        own_z: ArrayLike,
        own_covariance: ArrayLike,
        has_own: ArrayLike | None = None,
        debris_measurements: Sequence[Sequence[DebrisMeasurement]] | None = None,
        active: ArrayLike | None = None,
    ) -> NDArray[np.str_]:
        """``Navigator.step`` for the ``active`` members (bool (N,), default all).

        ``t_s`` (float or (N,)): the measurement epoch; the thrust (N, 3) newtons RTN (one (3,)
        for all; None: zero) was applied since each member's previous step. ``own_z`` (N, 6),
        ``own_covariance`` (N, 6, 6) or one (6, 6), ``has_own`` (N,) (False: dropout);
        ``debris_measurements``: one sequence per member (None: none for anyone). Inactive
        members are untouched. Raises ValueError for caller bugs (time going backwards,
        non-finite thrust). Returns the own-state update outcomes (``BatchOrbitUKF.update``).
        """
        act = self.ukf._mask(active, "active")
        if np.any(act & ~self.started):
            raise RuntimeError("BatchNavigator.step: reset() the active members first")
        t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), (self.n_members,))
        dt = t - self.t_s
        if not np.all(np.isfinite(dt[act]) & (dt[act] >= 0.0)):
            raise ValueError(f"t_s: must be finite and >= each member's previous time, got {t_s!r}")
        if applied_thrust_rtn_n is None:
            thrust = np.zeros((self.n_members, 3))
        else:
            thrust = self.ukf._per_member(applied_thrust_rtn_n, (3,), "applied_thrust_rtn_n")
            if not np.all(np.isfinite(thrust[act])):
                raise ValueError("applied_thrust_rtn_n: must be finite N (RTN)")
        moving = act & (dt > 0.0)
        own_before = self.ukf.state
        if np.any(moving):
            self.ukf.predict(np.where(moving, dt, 1.0), thrust, moving)
        outcome = self.ukf.update(own_z, own_covariance, has_own, act)
        if debris_measurements is not None and len(debris_measurements) != self.n_members:
            raise ValueError(
                f"debris_measurements: expected {self.n_members} sequences, got "
                f"{len(debris_measurements)}"
            )
        for i in np.flatnonzero(act).tolist():  # debris tracks stay per member (see the module doc)
            meas = [] if debris_measurements is None else list(debris_measurements[i])
            tracks = self.tracks[i]
            if tracks.n_tracks == 0 and not meas:
                continue  # predict and update are no-ops without tracks and measurements
            if moving[i]:
                tracks.predict(own_before[i], thrust[i], float(dt[i]))
            tracks.update(float(t[i]), meas)
        self.t_s[act] = t[act]
        self.n_steps[act] += 1
        return outcome

    def step_measurements(
        self,
        t_s: float | ArrayLike,
        applied_thrust_rtn_n: ArrayLike | None,
        own_measurements: Sequence[object],
        debris_measurements: Sequence[Sequence[DebrisMeasurement]] | None = None,
        active: ArrayLike | None = None,
    ) -> NDArray[np.str_]:
        """``step`` with one own measurement per member in any form ``Navigator.step`` takes
        (``OwnMeasurement``, ``(z, R)``, None)."""
        z, r, has = stack_own_measurements(own_measurements)
        return self.step(t_s, applied_thrust_rtn_n, z, r, has, debris_measurements, active)

    def take(self, members: ArrayLike) -> BatchNavigator:
        """A new batch of the given members (indices or bool mask), each with its state; their
        ``DebrisTracks`` objects move to the new batch (not copied)."""
        idx = np.arange(self.n_members)[np.asarray(members)]
        out = BatchNavigator.__new__(BatchNavigator)
        out.config = self.config
        out.ukf = self.ukf.take(idx)
        out.n_members = out.ukf.n_members
        out.tracks = [self.tracks[i] for i in idx]
        out.t_s = self.t_s[idx].copy()
        out.n_steps = self.n_steps[idx].copy()
        out.started = self.started[idx].copy()
        return out

    @property
    def state(self) -> Array:
        """Own-state estimates (N, 7)."""
        return self.ukf.state

    @property
    def covariance(self) -> Array:
        """Own r, v covariances (N, 6, 6)."""
        return self.ukf.covariance

    def estimate(self, member: int, mean: Array | None = None) -> NavigationEstimate:
        """Member ``member``'s estimate record, as ``Navigator.estimate`` (``mean``: its state's
        mean elements, when computed for the batch)."""
        cov = np.asarray(self.ukf.P[member, :6, :6] * np.outer(_RV_SCALE, _RV_SCALE))
        ids, rho, rho_dot, dcov = self.tracks[member].report(cov)
        state = np.empty(7)
        state[:6] = self.ukf.x[member, :6] * _RV_SCALE
        state[6] = self.ukf.mass_kg[member]
        return NavigationEstimate(
            t_s=float(self.t_s[member]),
            state=state,
            covariance=cov,
            debris_ids=ids,
            debris_rel_position=rho,
            debris_rel_velocity=rho_dot,
            debris_covariance=dcov,
            mean_elements=mean,
        )

    def estimates(self, members: Sequence[int] | None = None) -> list[NavigationEstimate]:
        """The estimate records of ``members`` (default every member), their mean elements in
        one batched call."""
        rows = list(range(self.n_members)) if members is None else list(members)
        rv = self.ukf.x[rows, :6] * _RV_SCALE
        means = mean_elements(rv[:, :3], rv[:, 3:6])
        return [self.estimate(i, means[k]) for k, i in enumerate(rows)]

    @property
    def counters(self) -> dict[str, IntArray]:
        """Every event count per member (N,): the UKF's, the tracks' prefixed ``debris_``,
        ``steps`` (the keys of ``Navigator.counters``)."""
        out = self.ukf.counters
        names = [f"debris_{k}" for k in self.tracks[0].counters.as_dict()]
        per = np.array(
            [list(t.counters.as_dict().values()) for t in self.tracks], dtype=np.int64
        ).reshape(self.n_members, len(names))
        out.update({k: per[:, j] for j, k in enumerate(names)})
        out["steps"] = self.n_steps.copy()
        return out

    def counters_of(self, member: int) -> dict[str, int]:
        """Member ``member``'s counts, the dict its ``Navigator.counters`` would be."""
        out = self.ukf.counters_of(member).as_dict()
        out.update({f"debris_{k}": v for k, v in self.tracks[member].counters.as_dict().items()})
        out["steps"] = int(self.n_steps[member])
        return out
