"""Domain randomisation of the training pools: ranges, the stage ramp, held-out test sets."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.mission import get_scenario_set
from hybridorbit.mission.randomisation import (
    DR_RANGES,
    NAV_ERROR_POSITION_M,
    draw_randomisation,
    randomised_training_missions,
)
from hybridorbit.mission.vector_env import OrbitControlVectorEnv


def _spread(values: np.ndarray) -> float:
    return float(values.max() - values.min())


def test_pool_missions_carry_their_own_draws_within_the_ranges() -> None:
    missions = randomised_training_missions(np.random.default_rng(3), 3, 24, 1.0)
    dens = np.array([m.perturbation.density_scale for m in missions])
    j2 = np.array([m.perturbation.j2_scale for m in missions])
    sigma = np.array([m.perturbation.pos_sigma_m for m in missions])
    lo, hi = DR_RANGES["density_scale"]
    assert dens.min() >= lo and dens.max() <= hi and _spread(dens) > 0.5 * (hi - lo)
    lo, hi = DR_RANGES["j2_scale"]
    assert j2.min() >= lo and j2.max() <= hi and _spread(j2) > 0.2
    lo, hi = DR_RANGES["noise_scale"]
    assert sigma.min() >= lo * NAV_ERROR_POSITION_M and sigma.max() <= hi * NAV_ERROR_POSITION_M
    assert all(1 <= len(m.debris) <= 4 for m in missions)


def test_the_stage_ramp_narrows_early_stages() -> None:
    env = OrbitControlVectorEnv(2, stage=1, pool_size=40, randomise=True)
    dens1 = np.array([m.perturbation.density_scale for m in env.pool(1).missions])
    # Stage 1 of 3: a third of the range around 1 (0.6-1.7 -> 0.867-1.233).
    assert dens1.min() >= 1.0 - 0.4 / 3 - 1e-12 and dens1.max() <= 1.0 + 0.7 / 3 + 1e-12
    nominal = OrbitControlVectorEnv(2, stage=1, pool_size=4)
    assert all(m.perturbation.density_scale == 1.0 for m in nominal.pool(1).missions)


def test_the_sim_flies_the_drawn_truth_and_noise() -> None:
    env = OrbitControlVectorEnv(8, stage=3, pool_size=16, randomise=True)
    env.reset(seed=0)
    loaded = env.sim.dens
    pool_dens = {m.perturbation.density_scale for m in env.pool(3).missions}
    assert set(np.round(loaded, 12)) <= {round(d, 12) for d in pool_dens}
    assert np.all(env.sim.pos_sigma > 0)


def test_fixed_scenario_sets_are_never_randomised() -> None:
    test_set = get_scenario_set("test")
    env = OrbitControlVectorEnv(len(test_set), scenario="test", randomise=True)
    env.reset(seed=0)
    assert np.all(env.sim.dens == np.array([m.perturbation.density_scale for m in test_set]))
    # The held-out set's initial states are not among the training draws.
    pool = randomised_training_missions(np.random.default_rng(0), 3, 16, 1.0)
    test_states = np.array([m.initial_state for m in test_set])
    for m in pool:
        assert np.min(np.linalg.norm(test_states[:, :3] - m.initial_state[:3], axis=1)) > 1.0


def test_width_is_checked() -> None:
    with pytest.raises(ValueError, match="width"):
        draw_randomisation(np.random.default_rng(0), 1.5)
    with pytest.raises(ValueError, match="width"):
        randomised_training_missions(np.random.default_rng(0), 3, 1, float("nan"))


def test_the_paper_preset_trains_randomised_behind_the_filter() -> None:
    from hybridorbit.training.presets import PRESETS

    assert PRESETS["paper"]["domain_randomisation"] is True
    assert PRESETS["paper"]["filter"] is True


def test_noisy_members_autoreset_through_many_episodes() -> None:
    # A reset observes a subset of members with observation noise: the noisy mean elements must
    # be those members' (this raised a shape error once).
    env = OrbitControlVectorEnv(6, stage=3, pool_size=8, randomise=True)
    obs, _ = env.reset(seed=0)
    resets = 0
    for _ in range(400):
        obs, _, term, trunc, _ = env.step(np.zeros((6, 3), np.float32))
        resets += int(np.sum(term | trunc))
    assert resets > 0 and np.all(np.isfinite(obs))
