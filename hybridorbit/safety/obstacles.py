"""Obstacle description handed to the safety filter (arrays, SI units, ECI axes)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["KIND_AUTO", "KIND_CROSSING", "KIND_PROXIMITY", "Obstacles"]

KIND_AUTO = 0
"""Choose the barrier from the relative speed (``SafetyConfig.crossing_speed_threshold_mps``)."""
KIND_PROXIMITY = 1
"""Keep-out sphere with a braking-distance barrier (slow, nearby objects). Only a wish: an
object measured faster than the threshold is treated as a crossing all the same."""
KIND_CROSSING = 2
"""Barrier on the predicted miss distance at closest approach (fast crossings); also honoured
for a slow object."""

_KIND_NAMES = {"auto": KIND_AUTO, "proximity": KIND_PROXIMITY, "crossing": KIND_CROSSING}

FloatArray = NDArray[np.float64]


def _as_float(name: str, value: Any, shape: tuple[int, ...]) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"Obstacles.{name} has shape {arr.shape}; expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Obstacles.{name} contains non-finite values; all must be finite")
    return arr


def _as_kind(value: Any, k: int) -> NDArray[np.int64]:
    if value is None:
        return np.zeros(k, dtype=np.int64)
    if isinstance(value, str):
        value = [value] * k
    items = list(value) if isinstance(value, Sequence | np.ndarray) else [value]
    if len(items) != k:
        raise ValueError(f"Obstacles.kind has length {len(items)}; expected {k}")
    out = np.empty(k, dtype=np.int64)
    for i, item in enumerate(items):
        if isinstance(item, str):
            if item not in _KIND_NAMES:
                raise ValueError(
                    f"Obstacles.kind[{i}] = {item!r}; allowed: 'auto', 'proximity', 'crossing'"
                )
            out[i] = _KIND_NAMES[item]
        else:
            code = int(item)
            if code not in (KIND_AUTO, KIND_PROXIMITY, KIND_CROSSING):
                raise ValueError(f"Obstacles.kind[{i}] = {item!r}; allowed codes 0, 1, 2")
            out[i] = code
    return out


@dataclass(frozen=True, eq=False)
class Obstacles:
    """K objects relative to the spacecraft, ECI axes, object minus spacecraft.

    Shapes: rel_position (K, 3) m, rel_velocity (K, 3) m/s, radius (K,) m,
    covariance (K, 3, 3) m^2 or None, accel_drift (K, 3) m/s^2 or None, kind (K,) codes.
    Arrays are converted (float64) and validated on construction; K = 0 is allowed.
    """

    rel_position: FloatArray
    """Object position minus spacecraft position [m], (K, 3)."""

    rel_velocity: FloatArray
    """Object velocity minus spacecraft velocity [m/s], (K, 3)."""

    radius: FloatArray
    """Hard-body radius [m], (K,), >= 0; added to the kind's d_safe."""

    covariance: FloatArray | None = None
    """Relative-position covariance [m^2], (K, 3, 3), positive semi-definite, or None (no
    uncertainty margin)."""

    accel_drift: FloatArray | None = None
    """Object's own drift acceleration (gravity, J2, drag) [m/s^2], (K, 3), or None. With it,
    the relative drift is accel_drift minus the spacecraft's drift given to the filter; without
    it, both are assumed to fall alike (zero relative drift)."""

    time_to_ca: FloatArray | None = None
    """Time to closest approach [s], (K,), >= 0, from the caller's propagator, or None. Given
    with ``miss_vector``, crossing barriers use this geometry instead of the straight-line
    prediction, and the Clohessy-Wiltshire lever of the spacecraft's orbit for the thrust."""

    miss_vector: FloatArray | None = None
    """Predicted relative position at closest approach (object minus spacecraft, ECI) [m],
    (K, 3), or None; given together with ``time_to_ca``."""

    kind: Any = None
    """Per object: 'auto' / 'proximity' / 'crossing' (or codes 0 / 1 / 2); None means all
    'auto'. Stored as an int64 array. The measured relative speed decides first (see
    ``KIND_PROXIMITY``); every object also gets the keep-out check over the period."""

    def __post_init__(self) -> None:
        pos = np.asarray(self.rel_position, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"Obstacles.rel_position has shape {pos.shape}; expected (K, 3)")
        k = pos.shape[0]
        object.__setattr__(self, "rel_position", _as_float("rel_position", pos, (k, 3)))
        object.__setattr__(
            self, "rel_velocity", _as_float("rel_velocity", self.rel_velocity, (k, 3))
        )
        rad = _as_float("radius", self.radius, (k,))
        if np.any(rad < 0.0):
            raise ValueError(f"Obstacles.radius has negative entries ({rad.min()!r}); must be >= 0")
        object.__setattr__(self, "radius", rad)
        if self.covariance is not None:
            cov = _as_float("covariance", self.covariance, (k, 3, 3))
            diag = np.einsum("kii->ki", cov)
            if np.any(diag < 0.0):
                raise ValueError("Obstacles.covariance has negative variances; must be PSD")
            # The margins use sqrt(e' P e) along any direction e: an indefinite P has directions
            # of negative variance, so it is refused rather than silently clipped. Eigenvalues
            # of the symmetric part down to -1e-9 of the largest are rounding, not indefiniteness.
            eig = np.linalg.eigvalsh(0.5 * (cov + np.transpose(cov, (0, 2, 1))))
            tol = 1e-9 * np.maximum(np.max(np.abs(eig), axis=1), 1e-300)
            bad = np.flatnonzero(eig[:, 0] < -tol)
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"Obstacles.covariance[{i}] has eigenvalue {eig[i, 0]!r} m^2; must be "
                    "positive semi-definite (all eigenvalues >= 0)"
                )
            object.__setattr__(self, "covariance", cov)
        if self.accel_drift is not None:
            object.__setattr__(
                self, "accel_drift", _as_float("accel_drift", self.accel_drift, (k, 3))
            )
        if (self.time_to_ca is None) != (self.miss_vector is None):
            raise ValueError("Obstacles.time_to_ca and Obstacles.miss_vector go together")
        if self.time_to_ca is not None:
            tca = _as_float("time_to_ca", self.time_to_ca, (k,))
            if np.any(tca < 0.0):
                # A closest approach in the past is no conjunction to plan for: the caller's
                # propagator should report the next one (or leave the object out).
                raise ValueError(
                    f"Obstacles.time_to_ca has {tca.min()!r} s; allowed range is >= 0 s"
                )
            object.__setattr__(self, "time_to_ca", tca)
            object.__setattr__(
                self, "miss_vector", _as_float("miss_vector", self.miss_vector, (k, 3))
            )
        object.__setattr__(self, "kind", _as_kind(self.kind, k))

    @property
    def count(self) -> int:
        """Number of objects K."""
        return int(self.rel_position.shape[0])

    @classmethod
    def empty(cls) -> Obstacles:
        """No objects."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
