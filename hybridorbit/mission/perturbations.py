"""Robustness knobs: truth-model and actuator dispersions, sensor noise levels, debris count.

Every knob is validated (ValueError naming the field, its value and the allowed range) and every
knob that is set is applied somewhere a test can see it: the truth force model (density, J2),
the truth spacecraft (Cd), the initial mass (mass error), the thrust actually delivered
(magnitude error, misalignment), the observation noise (sensor sigmas) and the scenario
generators (debris count). A sweep must not silently ignore a dispersion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.dynamics import ForceModel, Spacecraft

Array = NDArray[np.float64]

# Allowed ranges (inclusive bounds; the lower bound is exclusive where the knob must be > 0).
_RANGES: dict[str, tuple[float, float, bool]] = {
    "density_scale": (0.0, 10.0, True),
    "j2_scale": (0.0, 5.0, False),
    "cd_scale": (0.0, 10.0, True),
    "mass_error": (-0.5, 0.5, False),
    "thrust_mag_error": (-0.5, 0.5, False),
    "thrust_misalign_rad": (0.0, math.pi / 6.0, False),
    "pos_sigma_m": (0.0, 1.0e4, False),
    "vel_sigma_m_s": (0.0, 100.0, False),
}
N_DEBRIS_RANGE: tuple[int, int] = (0, 5)
"""Allowed debris count (the observation has 5 debris slots)."""


@dataclass(frozen=True)
class Perturbation:
    """Dispersions of one mission's truth relative to the nominal models the controller knows."""

    density_scale: float = 1.0
    """Atmospheric density multiplier in the truth force model, (0, 10] (1.5: high-perturbation)."""
    j2_scale: float = 1.0
    """J2 multiplier in the truth force model, [0, 5] (1.2: high-perturbation)."""
    cd_scale: float = 1.0
    """Drag-coefficient multiplier of the truth spacecraft, (0, 10]."""
    mass_error: float = 0.0
    """Fractional error of the true wet mass: m_true = m_nominal (1 + mass_error), [-0.5, 0.5]."""
    thrust_mag_error: float = 0.0
    """Fractional thrust magnitude error: F_true = (1 + e) F_cmd, [-0.5, 0.5]."""
    thrust_misalign_rad: float = 0.0
    """Thrust pointing error [rad], a fixed rotation about an axis drawn from the mission seed,
    [0, pi/6]."""
    pos_sigma_m: float = 0.0
    """Position sensor noise (1 sigma per axis) [m], [0, 1e4]; used by the estimator and by the
    env's optional observation noise."""
    vel_sigma_m_s: float = 0.0
    """Velocity sensor noise (1 sigma per axis) [m/s], [0, 100]."""
    n_debris: int | None = None
    """Debris objects per mission in generated scenarios (None: the set's own count), [0, 5]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "n_debris":
                continue
            value = getattr(self, f.name)
            lo, hi, open_lo = _RANGES[f.name]
            ok = math.isfinite(value) and (value > lo if open_lo else value >= lo) and value <= hi
            if not ok:
                bracket = "(" if open_lo else "["
                raise ValueError(
                    f"Perturbation.{f.name}: got {value}, allowed range {bracket}{lo}, {hi}]"
                )
        if self.n_debris is not None:
            lo_n, hi_n = N_DEBRIS_RANGE
            if int(self.n_debris) != self.n_debris or not lo_n <= self.n_debris <= hi_n:
                raise ValueError(
                    f"Perturbation.n_debris: got {self.n_debris}, allowed None or an integer in "
                    f"[{lo_n}, {hi_n}]"
                )

    def replace(self, **changes: float | int | None) -> Perturbation:
        """A validated copy with some fields changed."""
        return replace(self, **changes)  # type: ignore[arg-type]


def truth_force_model(pert: Perturbation, base: ForceModel | None = None) -> ForceModel:
    """The truth force model of a mission: the base model with density and J2 scaled."""
    fm = base or ForceModel()
    return fm.scaled(
        density_scale=np.asarray(fm.density_scale) * pert.density_scale
        if isinstance(fm.density_scale, np.ndarray)
        else float(fm.density_scale) * pert.density_scale,
        j2_scale=np.asarray(fm.j2_scale) * pert.j2_scale
        if isinstance(fm.j2_scale, np.ndarray)
        else float(fm.j2_scale) * pert.j2_scale,
    )


def truth_spacecraft(pert: Perturbation, base: Spacecraft | None = None) -> Spacecraft:
    """The truth spacecraft: the base with Cd scaled (mass error acts on the initial state)."""
    sc = base or Spacecraft()
    return replace(sc, cd=sc.cd * pert.cd_scale)


def misalignment_matrix(angle_rad: float, seed: int) -> Array:
    """Rotation (3, 3) by ``angle_rad`` about a unit axis drawn from ``seed`` (Rodrigues formula).

    The axis is fixed per mission, so the pointing error is a bias, as for a misaligned thruster.
    """
    if angle_rad == 0.0:
        return np.eye(3)
    axis = np.random.default_rng([seed, 7321]).normal(size=3)
    axis /= np.linalg.norm(axis)
    kx = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * kx + (1.0 - math.cos(angle_rad)) * (kx @ kx)


def apply_actuator(thrust_rtn_n: Array, gain: Array, rot: Array) -> Array:
    """Thrust actually delivered: F_true = gain * rot @ F_cmd.

    Shapes: thrust_rtn_n (N, 3) N, gain (N,) = 1 + thrust_mag_error, rot (N, 3, 3) -> (N, 3).
    """
    return gain[:, None] * np.einsum("nij,nj->ni", rot, thrust_rtn_n)
