"""The navigation function the closed loop steps once per control period.

``Navigator`` owns the own-state ``OrbitUKF`` and the ``DebrisTracks`` and turns each period's
applied thrust and measurements into a ``NavigationEstimate`` (hybridorbit.mission.estimate), the
only thing a controller sees. ``PerfectNavigator`` is the null object with the same interface: it
passes measurements through (with ``SensorConfig.perfect()`` sensors its estimate is the truth),
for tests and ablations.

Timing convention: ``step(t_s, thrust, ...)`` means "the thrust ``thrust`` was applied from the
previous step's time up to ``t_s``, and these measurements were taken at ``t_s``"; it predicts
over the gap with that thrust and then updates.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.estimation.debris_tracks import DebrisTrackConfig, DebrisTracks
from hybridorbit.estimation.sensors import DebrisMeasurement, OwnMeasurement
from hybridorbit.estimation.ukf import OrbitUKF, UKFConfig, validate_measurement
from hybridorbit.mission.estimate import NavigationEstimate

Array = NDArray[np.float64]

log = logging.getLogger(__name__)

__all__ = [
    "NavigationFilter",
    "Navigator",
    "NavigatorConfig",
    "PerfectNavigator",
    "StepTiming",
    "build_navigator",
]

OwnInput = OwnMeasurement | tuple[ArrayLike, ArrayLike] | None


@dataclass(frozen=True)
class NavigatorConfig:
    """Everything a navigator needs: filter tunings and the NOMINAL models it predicts with."""

    ukf: UKFConfig = field(default_factory=UKFConfig)
    """Own-state UKF tuning."""
    debris: DebrisTrackConfig = field(default_factory=DebrisTrackConfig)
    """Debris track tuning."""
    force_model: ForceModel = field(default_factory=ForceModel)
    """Nominal force model of the process model (the truth may be perturbed)."""
    spacecraft: Spacecraft = field(default_factory=Spacecraft)
    """Spacecraft parameters (mass flow, drag area, dry mass)."""


@dataclass
class StepTiming:
    """Wall-clock seconds of the last ``step`` (perf_counter)."""

    predict_s: float = 0.0
    """Own-state predict, force model included."""
    force_model_s: float = 0.0
    """Share of predict spent in the batched dynamics call."""
    update_s: float = 0.0
    """Own-state update."""
    debris_s: float = 0.0
    """Debris predict + update."""
    total_s: float = 0.0
    """Whole step, estimate record included."""


class NavigationFilter(Protocol):
    """What the closed loop needs from a navigator (both classes here satisfy it)."""

    def reset(
        self, initial_state: ArrayLike, initial_covariance: ArrayLike, t0_s: float = 0.0
    ) -> NavigationEstimate: ...

    def step(
        self,
        t_s: float,
        applied_thrust_rtn_n: ArrayLike | None,
        own_measurement: OwnInput,
        debris_measurements: Sequence[DebrisMeasurement] = (),
    ) -> NavigationEstimate: ...

    def estimate(self) -> NavigationEstimate: ...

    @property
    def counters(self) -> dict[str, int]: ...


def _own_zr(meas: OwnInput) -> tuple[object, object] | None:
    """(z, R) of an own measurement in either accepted form; None for a dropout."""
    if meas is None:
        return None
    if isinstance(meas, OwnMeasurement):
        return meas.z, meas.covariance
    if isinstance(meas, tuple) and len(meas) == 2:
        return meas
    return (meas, None)


def _interval_s(t_s: float, t_prev_s: float) -> float:
    """Seconds from the previous step to ``t_s``; refuses a non-finite or backward time."""
    dt = float(t_s) - t_prev_s
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"t_s: must be finite and >= the previous time {t_prev_s}, got {t_s}")
    return dt


def _thrust(applied_thrust_rtn_n: ArrayLike | None) -> Array:
    if applied_thrust_rtn_n is None:
        return np.zeros(3)
    thrust = np.asarray(applied_thrust_rtn_n, dtype=np.float64)
    if thrust.shape != (3,) or not np.all(np.isfinite(thrust)):
        raise ValueError(
            f"applied_thrust_rtn_n: expected finite (3,) N (RTN), got {applied_thrust_rtn_n!r}"
        )
    return thrust


class Navigator:
    """Own-state UKF + debris tracks, stepped once per control period.

    :param config: tunings and nominal models (``NavigatorConfig()`` is the project default).
    """

    def __init__(self, config: NavigatorConfig | None = None) -> None:
        self.config = config or NavigatorConfig()
        c = self.config
        self.ukf = OrbitUKF(c.ukf, c.force_model, c.spacecraft)
        self.tracks = DebrisTracks(c.debris, c.force_model, c.spacecraft)
        self.t_s = 0.0
        self.last_timing = StepTiming()
        self.total_timing = StepTiming()
        self.n_steps = 0
        self._started = False

    @property
    def counters(self) -> dict[str, int]:
        """Every event count: the UKF's, then the debris tracks' prefixed ``debris_``."""
        out = self.ukf.counters.as_dict()
        out.update({f"debris_{k}": v for k, v in self.tracks.counters.as_dict().items()})
        out["steps"] = self.n_steps
        return out

    def reset(
        self, initial_state: ArrayLike, initial_covariance: ArrayLike, t0_s: float = 0.0
    ) -> NavigationEstimate:
        """Start at ``t0_s`` from an estimate (7,) = r, v, mass and its r, v covariance (6, 6)."""
        self.ukf.reset(initial_state, initial_covariance)
        self.tracks.reset()
        self.t_s = float(t0_s)
        self.last_timing = StepTiming()
        self.total_timing = StepTiming()
        self.n_steps = 0
        self._started = True
        return self.estimate()

    def step(
        self,
        t_s: float,
        applied_thrust_rtn_n: ArrayLike | None,
        own_measurement: OwnInput,
        debris_measurements: Sequence[DebrisMeasurement] = (),
    ) -> NavigationEstimate:
        """Predict to ``t_s`` with the thrust [N, RTN] applied since the last step, then update.

        ``own_measurement``: an ``OwnMeasurement``, a ``(z (6,), R (6, 6))`` pair, or None (a
        dropout). Malformed measurements are rejected (counted, logged), never folded in.
        """
        if not self._started:
            raise RuntimeError("Navigator.step: call reset() first")
        t0 = time.perf_counter()
        dt = _interval_s(t_s, self.t_s)
        thrust = _thrust(applied_thrust_rtn_n)
        fm0 = self.ukf.timing.force_model_s
        own_before = self.ukf.state
        t1 = time.perf_counter()
        if dt > 0.0:
            self.ukf.predict(dt, thrust)
        t2 = time.perf_counter()
        zr = _own_zr(own_measurement)
        if zr is None:
            self.ukf.update(None)
        else:
            self.ukf.update(zr[0], zr[1])  # type: ignore[arg-type]
        t3 = time.perf_counter()
        if dt > 0.0:
            self.tracks.predict(own_before, thrust, dt)
        self.tracks.update(float(t_s), list(debris_measurements))
        self.t_s = float(t_s)
        est = self.estimate()
        t4 = time.perf_counter()
        timing = StepTiming(
            predict_s=t2 - t1,
            force_model_s=self.ukf.timing.force_model_s - fm0,
            update_s=t3 - t2,
            debris_s=t4 - t3,
            total_s=t4 - t0,
        )
        self.last_timing = timing
        for f in fields(StepTiming):
            setattr(
                self.total_timing,
                f.name,
                getattr(self.total_timing, f.name) + getattr(timing, f.name),
            )
        self.n_steps += 1
        return est

    def estimate(self) -> NavigationEstimate:
        """The current estimate record (own state, covariance, debris tracks)."""
        cov = self.ukf.covariance
        ids, rho, rho_dot, dcov = self.tracks.report(cov)
        return NavigationEstimate(
            t_s=self.t_s,
            state=self.ukf.state,
            covariance=cov,
            debris_ids=ids,
            debris_rel_position=rho,
            debris_rel_velocity=rho_dot,
            debris_covariance=dcov,
        )

    def mean_timing(self) -> StepTiming:
        """Mean per-step timing since reset."""
        n = max(self.n_steps, 1)
        return StepTiming(
            **{f.name: getattr(self.total_timing, f.name) / n for f in fields(StepTiming)}
        )


class PerfectNavigator:
    """Null-object navigator: the estimate is the latest (valid) measurement.

    With ``SensorConfig.perfect()`` sensors that is the truth; with noisy sensors it is the
    "no filter" ablation. On a dropout the last estimate is propagated with the nominal model
    and the applied thrust. Debris rows are exactly the objects measured this epoch. Same
    interface and counters as ``Navigator``.
    """

    def __init__(self, config: NavigatorConfig | None = None) -> None:
        self.config = config or NavigatorConfig()
        self._state = np.zeros(7)
        self._cov = np.zeros((6, 6))
        self._debris: list[DebrisMeasurement] = []
        self.t_s = 0.0
        self._counts = {
            "steps": 0,
            "updates": 0,
            "dropouts": 0,
            "rejected_measurements": 0,
            "debris_rejected_measurements": 0,
        }
        self.last_timing = StepTiming()

    @property
    def counters(self) -> dict[str, int]:
        """Event counts (steps, updates, dropouts, rejected_measurements, debris_rejected_...)."""
        return dict(self._counts)

    def reset(
        self, initial_state: ArrayLike, initial_covariance: ArrayLike, t0_s: float = 0.0
    ) -> NavigationEstimate:
        """Start from the given state (7,) and covariance (6, 6)."""
        s = np.asarray(initial_state, dtype=np.float64).reshape(-1)
        if s.shape != (7,) or not np.all(np.isfinite(s)):
            raise ValueError(f"initial_state: expected finite (7,), got {initial_state!r}")
        self._state = s.copy()
        self._cov = np.asarray(initial_covariance, dtype=np.float64).reshape(6, 6).copy()
        self._debris = []
        self.t_s = float(t0_s)
        self._counts = dict.fromkeys(self._counts, 0)
        return self.estimate()

    def step(
        self,
        t_s: float,
        applied_thrust_rtn_n: ArrayLike | None,
        own_measurement: OwnInput,
        debris_measurements: Sequence[DebrisMeasurement] = (),
    ) -> NavigationEstimate:
        """Same contract as ``Navigator.step``."""
        t0 = time.perf_counter()
        dt = _interval_s(t_s, self.t_s)
        thrust = _thrust(applied_thrust_rtn_n)
        c = self.config
        if dt > 0.0:
            substeps = max(1, math.ceil(dt / c.ukf.max_substep_s - 1e-9))
            self._state = propagate(
                self._state[None, :], thrust[None, :], dt, substeps, c.force_model, c.spacecraft
            )[0]
        zr = _own_zr(own_measurement)
        if zr is None:
            self._counts["dropouts"] += 1
        else:
            checked = (
                validate_measurement(zr[0], zr[1])  # type: ignore[arg-type]
                if zr[1] is not None
                else "no covariance"
            )
            # A perfect sensor reports a zero covariance: accept PSD here, only the UKF needs PD.
            if isinstance(checked, str) and checked == "covariance not positive definite":
                z = np.asarray(zr[0], dtype=np.float64)
                checked = (z, np.asarray(zr[1], dtype=np.float64))
            if isinstance(checked, str):
                self._counts["rejected_measurements"] += 1
                log.warning("PerfectNavigator: measurement rejected: %s", checked)
            else:
                self._state[:6] = checked[0]
                self._cov = checked[1]
                self._counts["updates"] += 1
        self._debris = []
        for m in debris_measurements:
            try:
                ok = isinstance(m, DebrisMeasurement) and np.shape(m.z) == (6,)
                ok = ok and bool(np.all(np.isfinite(np.asarray(m.z, dtype=np.float64))))
                ok = ok and np.shape(m.covariance) == (6, 6)
            except (TypeError, ValueError):
                ok = False
            if ok:
                self._debris.append(m)
            else:
                self._counts["debris_rejected_measurements"] += 1
                log.warning("PerfectNavigator: debris measurement rejected")
        self.t_s = float(t_s)
        self._counts["steps"] += 1
        est = self.estimate()
        self.last_timing = StepTiming(total_s=time.perf_counter() - t0)
        return est

    def estimate(self) -> NavigationEstimate:
        """The current estimate record."""
        order = sorted(self._debris, key=lambda m: m.object_id)
        k = len(order)
        return NavigationEstimate(
            t_s=self.t_s,
            state=self._state.copy(),
            covariance=self._cov.copy(),
            debris_ids=np.array([m.object_id for m in order], dtype=np.int64),
            debris_rel_position=np.array([m.rel_position for m in order]).reshape(k, 3),
            debris_rel_velocity=np.array([m.rel_velocity for m in order]).reshape(k, 3),
            debris_covariance=np.array(
                [np.asarray(m.covariance) + self._cov for m in order]
            ).reshape(k, 6, 6),
        )


def build_navigator(
    config: NavigatorConfig | None = None, perfect: bool = False
) -> NavigationFilter:
    """A ``Navigator`` (or the ``PerfectNavigator`` null object when ``perfect``) from a config."""
    return PerfectNavigator(config) if perfect else Navigator(config)
