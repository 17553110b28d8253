"""Domain randomisation: per-episode draws of the truth model, the actuators and the sensors.

One implementation serves both trainers. The SAC trainer builds its per-stage training pools
from `randomised_training_missions` (each pool mission carries its own `Perturbation`, which
the batched simulator applies member by member); the hybrid's planner trainer draws one
`draw_randomisation` per closed-loop episode. The test and generalisation sets are never drawn:
they come from their own seeds in `hybridorbit.mission.scenarios`.

Ranges (`DR_RANGES`, ``width`` = 1; ``width`` in [0, 1] shrinks every range linearly towards
nominal, the curriculum's ramp):

- density scale 0.6-1.7 and J2 scale 0.9-1.3 (the high-perturbation set is 1.5 / 1.2),
  drag-coefficient scale 0.9-1.1;
- thrust magnitude error +-5 %, pointing error 0-0.02 rad (a fixed misalignment per mission);
- sensor-noise scale 0.5-8, log-uniform (the noise sweep runs x2, x4, x8);
- 1-4 debris objects in missions that have encounters.

In the SAC trainer's env the policy sees truth plus white observation noise (there is no UKF in
the vector env), so the noise scale multiplies `NAV_ERROR_POSITION_M` / `NAV_ERROR_VELOCITY_M_S`,
the closed-loop navigator's RMS error at nominal sensors, instead of the raw sensor sigmas: what
the policy meets when judged is the UKF's estimate, not the GNSS fix.
"""

from __future__ import annotations

import math

import numpy as np

from hybridorbit.mission.perturbations import Perturbation
from hybridorbit.mission.scenarios import sample_training_missions
from hybridorbit.mission.tasks import Mission

DR_RANGES: dict[str, tuple[float, float]] = {
    "density_scale": (0.6, 1.7),
    "j2_scale": (0.9, 1.3),
    "cd_scale": (0.9, 1.1),
    "thrust_mag_error": (-0.05, 0.05),
    "thrust_misalign_rad": (0.0, 0.02),
    "noise_scale": (0.5, 8.0),  # log-uniform
}
"""Full randomisation ranges (width 1)."""
DR_N_DEBRIS_RANGE: tuple[int, int] = (1, 4)
"""Debris objects per mission with encounters, inclusive."""
NAV_ERROR_POSITION_M = 4.0
"""RMS position error of the closed-loop UKF at nominal sensors (10 m GNSS): 4.05 m on the
new-threat set (runs/sweep_v2, ``nav_position_error_rms_m``)."""
NAV_ERROR_VELOCITY_M_S = 0.01
"""Velocity counterpart of `NAV_ERROR_POSITION_M` (a fifth of the 0.05 m/s GNSS sigma)."""


def _check_width(width: float) -> None:
    if not (math.isfinite(width) and 0.0 <= width <= 1.0):
        raise ValueError(f"width: got {width}, allowed [0, 1]")


def draw_randomisation(rng: np.random.Generator, width: float) -> dict[str, float]:
    """One episode's knobs: every `DR_RANGES` entry plus ``n_debris``, ``width`` in [0, 1] of
    the full ranges around nominal (1 for scales, 0 for errors, noise x1)."""
    _check_width(width)
    out: dict[str, float] = {}
    for name, (lo, hi) in DR_RANGES.items():
        if name == "noise_scale":
            log_lo, log_hi = width * math.log(lo), width * math.log(hi)
            out[name] = float(math.exp(rng.uniform(log_lo, log_hi)))
            continue
        nominal = 0.0 if name.startswith("thrust") else 1.0
        out[name] = float(
            rng.uniform(nominal + width * (lo - nominal), nominal + width * (hi - nominal))
        )
    out["n_debris"] = float(rng.integers(DR_N_DEBRIS_RANGE[0], DR_N_DEBRIS_RANGE[1] + 1))
    return out


def perturbation_of(knobs: dict[str, float], *, observation_noise: bool) -> Perturbation:
    """The `Perturbation` of drawn ``knobs``; with ``observation_noise`` its sensor sigmas are
    the noise scale times the navigator's nominal error (the vector env's noisy observations),
    else zero (the closed loop scales its own sensors instead)."""
    scale = knobs["noise_scale"] if observation_noise else 0.0
    return Perturbation(
        density_scale=knobs["density_scale"],
        j2_scale=knobs["j2_scale"],
        cd_scale=knobs["cd_scale"],
        thrust_mag_error=knobs["thrust_mag_error"],
        thrust_misalign_rad=knobs["thrust_misalign_rad"],
        pos_sigma_m=scale * NAV_ERROR_POSITION_M,
        vel_sigma_m_s=scale * NAV_ERROR_VELOCITY_M_S,
        n_debris=int(knobs["n_debris"]),
    )


def randomised_training_missions(
    rng: np.random.Generator, stage: int, n: int, width: float
) -> list[Mission]:
    """``n`` training missions of ``stage``, each with its own randomisation (noisy observations
    at the navigator's error level, see the module docstring)."""
    _check_width(width)
    missions: list[Mission] = []
    for _ in range(n):
        pert = perturbation_of(draw_randomisation(rng, width), observation_noise=True)
        missions.extend(sample_training_missions(rng, stage, 1, pert))
    return missions


__all__ = [
    "DR_N_DEBRIS_RANGE",
    "DR_RANGES",
    "NAV_ERROR_POSITION_M",
    "NAV_ERROR_VELOCITY_M_S",
    "draw_randomisation",
    "perturbation_of",
    "randomised_training_missions",
]
