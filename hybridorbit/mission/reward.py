"""Composite reward (paper eq. 4) as pure batched functions of per-step quantities.

    R = sum_i w_i(t) R_i(t) + R_penalty(t)

Every term is named (TERMS) and returned separately; the env puts the per-step values in
info["reward_terms"] and their episode sums in info["episode_reward_terms"].

Time-step invariance: dense terms are rates integrated over the step (rate * dt / T_REF_S), the
transfer shaping telescopes (potential differences) and the event terms (entering d_safe, an
encounter passed, the transfer reached, a terminal failure) count once per event, so the episode
return of a given thrust history does not depend on the control period.

Scale (learning probes: finishing a transfer at the bound's Delta-v must be clearly
worth more than stopping). Shaping is potential-based (Ng et al. 1999) on the Delta-v-equivalent
distance to the target, D = sqrt((v/2a da)^2 + (v di)^2 + (v/2 de)^2) [m/s] (Gauss's equations
for tangential, normal and eccentricity burns), so an efficient burn earns ``shaping_per_m_s``
per m/s. For the typical transfer D0 = 126 m/s: shaping + bonus = 126 + 50 = 176, against a fuel
cost of 0.4 * 150 m/s * lambda (1..2) = 60-120 at Edelbaum's 150 m/s. Stopping earns 0 (and the
deadline penalty). The fuel weight sets the Delta-v at which a transfer stops paying: with
eta = 0.25 a burn broke even at 1 / (0.25 lambda) = 3.1x the shaping distance (lambda ~1.3),
which is about what the v3 policy spent (2.4-3.3x); eta = 0.4 moves that to 1.9x.

Adaptive weights w_i(t) (rule):
    risk   = max over visible objects of exp(-|t - TCA| / risk_tau_s)       (0 without objects)
    w_keep = mode weight (maintain 1, avoid 0.5, transfer/none 0) * (1 - risk)
             (the keeping error; the corridor penalty, a rate plus 25 per exit, is unweighted)
    w_coll = 1 + 2 risk
    w_fuel = lambda(t) (1 - 0.5 risk),  lambda(t) = 1 + fuel_lambda_gain * t / duration
    shaping and sparse terms are unweighted (weights on potential differences would break the
    potential property).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

TERMS: tuple[str, ...] = (
    "keep",
    "collision",
    "pass_bonus",
    "transfer_shaping",
    "transfer_bonus",
    "fuel",
    "smooth",
    "pen_limit",
    "pen_no_thrust",
    "pen_corridor",
    "pen_margin",
    "terminal",
)
"""Names of the reward terms, in info order."""

T_REF_S: float = 1000.0
"""Rates are per T_REF_S seconds."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the composite reward (defaults documented in ENV_API.md)."""

    keep_alpha: float = 1.0
    """Keeping: -alpha * min(|e_norm|^2, keep_clip) per 1000 s; e_norm = (da/corridor_a,
    di/corridor_i, de/1e-3 * sqrt(0.5))."""
    keep_clip: float = 10.0
    """Cap on the normalised squared keeping error."""
    corridor_kappa: float = 10.0
    """Corridor exit penalty per 1000 s outside the maintain corridor. Not scaled by w_keep:
    the corridor holds through avoidance windows too (reports judge it there), and at 2 per
    1000 s scaled by w_keep it cost the v3 policy only 2-7 per episode, so it left the corridor
    in every test mission."""
    corridor_exit_penalty: float = 25.0
    """Once per exit from the maintain corridor (and per maintain begun outside it). The rate
    above let brief excursions pass: on 24 stage-3 validation missions a tolerance-curriculum
    policy (v4e) left the corridor in all 24, each time in an avoidance window, and the
    shipped v4 in 17 (12 in avoidance windows), which fails the strict success at a cost of
    0.3-3 reward. 25 puts an exit on a par with entering an object's d_safe (10 (1 + 2 risk))."""
    corridor_margin_kappa: float = 0.0
    """Corridor margin: -kappa * (max(u - corridor_margin_start, 0) / (1 - corridor_margin_start))^2
    per 1000 s while the orbit task is a maintain, u = max(|da| / corridor_a, |di| / corridor_i)
    (u capped at 1: outside, the corridor terms above take over). Not scaled by w_keep, like
    the corridor terms: a barrier that pulls the orbit off the corridor's edge before and
    through an avoidance window, where w_keep is near 0. The v14 policy's 20 new-threat
    failures were all corridor exits next to an Avoid window, 11 on inclination within 8 %
    of the edge, where neither the keeping term (weighted out) nor the exit penalty (not yet
    due) gave a gradient. 0 (off) by default; the v16 fine-tune used 5."""
    corridor_margin_start: float = 0.6
    """Corridor use u at which the margin penalty starts, in [0, 1)."""
    collision_beta: float = 10.0
    """Collision: -beta * w_coll per entry into an object's d_safe, and per 100 s inside."""
    pass_bonus: float = 10.0
    """+beta2 once per encounter whose window closes without a d_safe violation."""
    shaping_per_m_s: float = 1.0
    """Transfer shaping per m/s of Delta-v-equivalent distance removed."""
    transfer_bonus: float = 50.0
    """Sparse +gamma when the transfer target is reached (mean elements within tolerance)."""
    fuel_eta: float = 0.4
    """Fuel: -eta * dV [m/s] * w_fuel."""
    fuel_lambda_gain: float = 1.0
    """lambda(t) = 1 + gain * t / duration (fuel dearer late in the mission)."""
    smooth_kappa: float = 0.02
    """Smoothness: -kappa * |a_t - a_{t-1}|^2 per change (not per second: the same thrust
    history at any control period has the same sum)."""
    limit_kappa: float = 1.0
    """Thrust-limit excess: -kappa * sum(max(|a| - 1, 0)^2) per 100 s."""
    no_thrust_kappa: float = 1.0
    """Thrusting in a no-thrust window: -kappa * |a| per 100 s of overlap."""
    risk_tau_s: float = 600.0
    """Time scale of the risk weight around TCA [s]."""
    collision_terminal: float = 200.0
    """Penalty when the hard-body radius is breached (episode ends)."""
    altitude_terminal: float = 200.0
    """Penalty at the altitude floor (episode ends)."""
    propellant_terminal: float = 50.0
    """Penalty when the propellant is exhausted (episode ends)."""
    deadline_terminal: float = 25.0
    """Penalty when a transfer deadline passes unmet (episode ends)."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"RewardConfig.{name}: got {value}, allowed finite >= 0")
        if not self.corridor_margin_start < 1.0:
            raise ValueError(
                f"RewardConfig.corridor_margin_start: got {self.corridor_margin_start}, "
                "allowed [0, 1)"
            )


MODE_KEEP_WEIGHT = np.array([0.0, 1.0, 0.5, 0.0])
"""w_keep by current-task mode (none, maintain, avoid, transfer)."""


def dv_distance(a: Array, ecc: Array, inc: Array, a_t: Array, e_t: Array, i_t: Array) -> Array:
    """Delta-v-equivalent distance [m/s] between mean (a, e, i) and a target (Gauss's equations:
    da = 2a/v dv_T, di = dv_N / v, de = 2 dv_T / v for near-circular orbits)."""
    v = np.sqrt(3.986004418e14 / a_t)
    return np.sqrt(
        (0.5 * v / a_t * (a - a_t)) ** 2 + (v * (inc - i_t)) ** 2 + (0.5 * v * (ecc - e_t)) ** 2
    )


def collision_risk(visible: NDArray[np.bool_], tca_s: Array, t_s: Array, tau_s: float) -> Array:
    """risk (N,) in [0, 1]: max over visible objects (N, K) of exp(-|t - TCA| / tau), t (N,) and
    TCA (N, K) [s]; 0 without objects."""
    closeness = np.exp(-np.abs(t_s[:, None] - tca_s) / tau_s)
    return np.max(np.where(visible, closeness, 0.0), axis=1, initial=0.0)


def adaptive_weights(
    cfg: RewardConfig, mode: NDArray[np.int64], risk: Array, t: Array, duration: Array
) -> dict[str, Array]:
    """w_keep, w_coll, w_fuel (N,) from the current-task mode, risk in [0, 1] and time."""
    lam = 1.0 + cfg.fuel_lambda_gain * np.clip(t / duration, 0.0, 1.0)
    return {
        "keep": MODE_KEEP_WEIGHT[mode] * (1.0 - risk),
        "collision": 1.0 + 2.0 * risk,
        "fuel": lam * (1.0 - 0.5 * risk),
    }


def corridor_margin2(cfg: RewardConfig, corridor_use: Array) -> Array:
    """Squared normalised intrusion (N,) in [0, 1] of the corridor use u (N,) past
    ``corridor_margin_start`` (0 below it, 1 at and beyond the corridor's edge)."""
    start = cfg.corridor_margin_start
    return (np.clip(corridor_use - start, 0.0, 1.0 - start) / (1.0 - start)) ** 2


def reward_terms(
    cfg: RewardConfig,
    dt: float,
    weights: dict[str, Array],
    keep_err2: Array,
    corridor_use: Array,
    outside_corridor: NDArray[np.bool_],
    n_corridor_exits: Array,
    n_enter: Array,
    inside_time_s: Array,
    n_passed: Array,
    d_prev: Array,
    d_new: Array,
    shaping_active: NDArray[np.bool_],
    transfer_reached: Array,
    dv: Array,
    dcmd2: Array,
    excess2: Array,
    no_thrust_time_x_cmd: Array,
    terminal_penalty: Array,
) -> dict[str, Array]:
    """Every named term (N,) for one step of length dt (see the module docstring)."""
    rate = dt / T_REF_S
    return {
        "keep": -cfg.keep_alpha * weights["keep"] * np.minimum(keep_err2, cfg.keep_clip) * rate,
        "collision": -cfg.collision_beta * weights["collision"] * (n_enter + inside_time_s / 100.0),
        "pass_bonus": cfg.pass_bonus * n_passed,
        "transfer_shaping": np.where(shaping_active, cfg.shaping_per_m_s * (d_prev - d_new), 0.0),
        "transfer_bonus": cfg.transfer_bonus * transfer_reached,
        "fuel": -cfg.fuel_eta * weights["fuel"] * dv,
        "smooth": -cfg.smooth_kappa * dcmd2,
        "pen_limit": -cfg.limit_kappa * excess2 * dt / 100.0,
        "pen_no_thrust": -cfg.no_thrust_kappa * no_thrust_time_x_cmd / 100.0,
        "pen_corridor": -cfg.corridor_kappa * outside_corridor * rate
        - cfg.corridor_exit_penalty * n_corridor_exits,
        "pen_margin": -cfg.corridor_margin_kappa * corridor_margin2(cfg, corridor_use) * rate,
        "terminal": -terminal_penalty,
    }


def total_reward(terms: dict[str, Array]) -> Array:
    """R = sum of the named terms (weights already applied)."""
    return np.sum(np.stack([terms[k] for k in TERMS]), axis=0)
