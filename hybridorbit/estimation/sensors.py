"""Sensor models: GNSS-like own-state fixes and a debris tracking (conjunction screening) feed.

Every measurement is drawn from a ``numpy.random.Generator`` passed by the caller
(docs/ARCHITECTURE.md: randomness only from passed generators), so the same seed gives the
same measurement stream. Noise levels, biases and dropout probabilities are the sweep knobs of
``SensorConfig``.

Conventions: SI units, ECI axes; own measurements are z = (r, v) (6,); debris measurements are
relative to the spacecraft (object minus spacecraft) and come with their 6x6 covariance, as a
screening service delivers them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = [
    "DebrisMeasurement",
    "DebrisTracker",
    "GnssSensor",
    "OwnMeasurement",
    "SensorConfig",
]


@dataclass(frozen=True)
class SensorConfig:
    """Noise, bias and dropout of the own-state and debris sensors (1-sigma, SI)."""

    own_position_sigma_m: float = 10.0
    """GNSS position noise per ECI axis [m] (1-sigma)."""
    own_velocity_sigma_mps: float = 0.05
    """GNSS velocity noise per ECI axis [m/s] (1-sigma)."""
    own_position_bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant position bias added to every fix [m], ECI (not reported in the covariance)."""
    own_velocity_bias_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant velocity bias added to every fix [m/s], ECI (not reported in the covariance)."""
    own_dropout_probability: float = 0.0
    """Probability that an epoch has no own fix (missed epoch), in [0, 1]."""
    debris_position_sigma_m: float = 100.0
    """Tracking noise of relative debris positions per axis [m] (1-sigma)."""
    debris_velocity_sigma_mps: float = 0.1
    """Tracking noise of relative debris velocities per axis [m/s] (1-sigma)."""
    debris_dropout_probability: float = 0.0
    """Probability that a visible object is not reported at an epoch, in [0, 1]."""

    def __post_init__(self) -> None:
        for name in (
            "own_position_sigma_m",
            "own_velocity_sigma_mps",
            "debris_position_sigma_m",
            "debris_velocity_sigma_mps",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SensorConfig.{name}: must be finite and >= 0, got {value}")
        for name in ("own_dropout_probability", "debris_dropout_probability"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"SensorConfig.{name}: must lie in [0, 1], got {value}")
        for name in ("own_position_bias_m", "own_velocity_bias_mps"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(float(b)) for b in value):
                raise ValueError(f"SensorConfig.{name}: must be 3 finite numbers, got {value}")

    @classmethod
    def perfect(cls) -> SensorConfig:
        """Noise-free, bias-free, always-on sensors (with ``PerfectNavigator``: truth)."""
        return cls(
            own_position_sigma_m=0.0,
            own_velocity_sigma_mps=0.0,
            debris_position_sigma_m=0.0,
            debris_velocity_sigma_mps=0.0,
        )

    @property
    def own_covariance(self) -> Array:
        """Reported own-fix covariance (6, 6) [m^2, m^2/s^2] (diagonal; biases not included).

        Zero for a noise-free sensor: the filters add their measurement floor (0.1 m, 1e-4 m/s,
        ``hybridorbit.estimation.ukf.MEAS_POSITION_SIGMA_FLOOR_M``), the report stays what the
        sensor says.
        """
        return np.diag(
            [self.own_position_sigma_m**2] * 3 + [self.own_velocity_sigma_mps**2] * 3
        ).astype(np.float64)

    @property
    def debris_covariance(self) -> Array:
        """Reported relative-track covariance (6, 6) of one debris measurement."""
        return np.diag(
            [self.debris_position_sigma_m**2] * 3 + [self.debris_velocity_sigma_mps**2] * 3
        ).astype(np.float64)


@dataclass(frozen=True)
class OwnMeasurement:
    """A GNSS fix: position and velocity (ECI) with the covariance the receiver reports."""

    position: Array
    """Measured position (3,) m, ECI."""
    velocity: Array
    """Measured velocity (3,) m/s, ECI."""
    covariance: Array
    """Reported noise covariance (6, 6) of (r, v) [m^2, m^2/s, m^2/s^2]."""

    @property
    def z(self) -> Array:
        """The measurement vector (6,) = (r, v)."""
        return np.concatenate([np.ravel(self.position), np.ravel(self.velocity)])


@dataclass(frozen=True)
class DebrisMeasurement:
    """One object's relative state (object minus spacecraft, ECI) with its covariance."""

    object_id: int
    """Mission index of the object."""
    rel_position: Array
    """Relative position (3,) m."""
    rel_velocity: Array
    """Relative velocity (3,) m/s."""
    covariance: Array
    """Covariance (6, 6) of (rel_position, rel_velocity)."""

    @property
    def z(self) -> Array:
        """The measurement vector (6,) = (rho, rho_dot)."""
        return np.concatenate([np.ravel(self.rel_position), np.ravel(self.rel_velocity)])


def _rv(state: ArrayLike, name: str) -> Array:
    s = np.asarray(state, dtype=np.float64)
    if s.shape[-1] not in (6, 7):
        raise ValueError(f"{name}: expected last axis 6 (r, v) or 7 (r, v, m), got {s.shape}")
    return s[..., :6]


@dataclass(frozen=True)
class GnssSensor:
    """GNSS-like own-state sensor: truth + bias + white Gaussian noise, with missed epochs."""

    config: SensorConfig = field(default_factory=SensorConfig)
    """Noise, bias and dropout settings."""

    def _sigma_bias(self) -> tuple[Array, Array]:
        c = self.config
        sigma = np.array([c.own_position_sigma_m] * 3 + [c.own_velocity_sigma_mps] * 3)
        bias = np.array([*c.own_position_bias_m, *c.own_velocity_bias_mps], dtype=np.float64)
        return sigma, bias

    def measure(self, true_state: ArrayLike, rng: np.random.Generator) -> OwnMeasurement | None:
        """One fix of the true state (7,) or (6,); None on a dropout (missed epoch).

        The generator is always advanced by the same amount (dropout draw + 6 normals), so a
        dropout does not shift the noise of later epochs.
        """
        rv = _rv(true_state, "true_state").reshape(6)
        dropped = rng.random() < self.config.own_dropout_probability
        sigma, bias = self._sigma_bias()
        z = rv + bias + sigma * rng.standard_normal(6)
        if dropped:
            return None
        return OwnMeasurement(z[:3].copy(), z[3:].copy(), self.config.own_covariance)

    def measure_batch(
        self, true_states: ArrayLike, rng: np.random.Generator
    ) -> tuple[Array, NDArray[np.bool_]]:
        """Fixes for N independent spacecraft at once (Monte Carlo harnesses).

        Shapes: true_states (N, 6|7) -> z (N, 6), valid (N,) bool (False = dropout).
        """
        rv = _rv(true_states, "true_states").reshape(-1, 6)
        n = rv.shape[0]
        valid = rng.random(n) >= self.config.own_dropout_probability
        sigma, bias = self._sigma_bias()
        z = rv + bias + sigma * rng.standard_normal((n, 6))
        return z, valid


@dataclass(frozen=True)
class DebrisTracker:
    """Tracking feed of relative debris states (a conjunction screening service)."""

    config: SensorConfig = field(default_factory=SensorConfig)
    """Noise and dropout settings (the debris_* fields)."""

    def measure(
        self,
        true_own_state: ArrayLike,
        true_debris_states: ArrayLike,
        visible_mask: ArrayLike,
        rng: np.random.Generator,
        object_ids: ArrayLike | None = None,
    ) -> list[DebrisMeasurement]:
        """Relative measurements of the visible objects.

        Shapes: true_own_state (6|7,), true_debris_states (K, 6|7), visible_mask (K,) bool,
        object_ids (K,) int (default 0..K-1). Returns one ``DebrisMeasurement`` per visible,
        not-dropped object, in object order. Draws 7 numbers per object whether visible or not,
        so visibility changes do not shift the noise of other objects.
        """
        own = _rv(true_own_state, "true_own_state").reshape(6)
        deb = _rv(true_debris_states, "true_debris_states").reshape(-1, 6)
        k = deb.shape[0]
        mask = np.asarray(visible_mask, dtype=bool).reshape(-1)
        if mask.shape[0] != k:
            raise ValueError(f"visible_mask: expected shape ({k},), got {mask.shape}")
        ids = np.arange(k) if object_ids is None else np.asarray(object_ids).reshape(-1)
        if ids.shape[0] != k:
            raise ValueError(f"object_ids: expected shape ({k},), got {ids.shape}")
        c = self.config
        sigma = np.array([c.debris_position_sigma_m] * 3 + [c.debris_velocity_sigma_mps] * 3)
        dropped = rng.random(k) < c.debris_dropout_probability
        z = deb - own + sigma * rng.standard_normal((k, 6))
        cov = c.debris_covariance
        return [
            DebrisMeasurement(int(ids[j]), z[j, :3].copy(), z[j, 3:].copy(), cov)
            for j in range(k)
            if mask[j] and not dropped[j]
        ]
