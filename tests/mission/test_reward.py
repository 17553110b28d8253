"""Composite reward: time-step invariance, magnitudes, weights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.mission import TERMS, EnvConfig, RewardConfig
from hybridorbit.mission.encounters import EncounterSpec
from hybridorbit.mission.env import OrbitControlEnv
from hybridorbit.mission.reward import adaptive_weights, dv_distance
from hybridorbit.mission.tasks import Mission
from tests.mission.helpers import encounter_mission, transfer_mission

DEG = math.pi / 180


def _history(t: float) -> np.ndarray:
    """A thrust history piecewise constant on 60 s blocks (identical at 30 s and 60 s steps)."""
    tb = 60.0 * math.floor(t / 60.0 + 1e-9)
    tang = 0.8 if 1200.0 <= tb < 2400.0 else (0.3 if 4000.0 <= tb < 4600.0 else 0.0)
    normal = 0.5 * math.copysign(1.0, math.sin(2 * math.pi * tb / 5700.0)) if tb < 3000 else 0.0
    return np.array([0.1 * math.sin(tb / 700.0), tang, normal], np.float32)


def _episode_terms(mission: Mission, dt: float, horizon: float) -> dict[str, float]:
    env = OrbitControlEnv(missions=[mission], config=EnvConfig(dt_s=dt))
    env.reset(seed=0)
    sums = dict.fromkeys(TERMS, 0.0)
    t = 0.0
    while t < horizon - 1e-9:
        _, _, te, tr, info = env.step(_history(t))
        t = info["t_s"]
        for k in TERMS:
            sums[k] += info["reward_terms"][k]
        if te or tr:
            break
    return sums


def test_control_period_does_not_reweight_the_return():
    """Same thrust history at dt = 30 s and 60 s: the episode returns agree (dense terms are
    rates x dt, shaping telescopes, events count once)."""
    spec = EncounterSpec(
        kind="crossing", appear_s=2000.0, tca_s=5000.0, miss_m=400.0, rel_speed_m_s=3000.0
    )
    enc = encounter_mission([spec], duration=7200.0)
    tasks = (*transfer_mission(start=1200.0).tasks, *enc.tasks[1:])
    tasks = tuple(sorted(tasks, key=lambda x: x.start_s))
    m = Mission("mixed", tasks, 7200.0, enc.initial_state, debris=enc.debris)
    a = _episode_terms(m, 30.0, 7200.0)
    b = _episode_terms(m, 60.0, 7200.0)
    total_a, total_b = sum(a.values()), sum(b.values())
    scale = sum(abs(v) for v in a.values())
    assert abs(a["fuel"]) > 5 and abs(a["transfer_shaping"]) > 5  # the test exercises them
    assert total_a == pytest.approx(total_b, abs=0.02 * scale)
    assert a["fuel"] == pytest.approx(b["fuel"], rel=0.01)
    assert a["transfer_shaping"] == pytest.approx(b["transfer_shaping"], rel=0.02)
    assert a["smooth"] == pytest.approx(b["smooth"], rel=1e-6)
    assert a["keep"] == pytest.approx(b["keep"], rel=0.1, abs=0.05)


def test_finishing_the_typical_transfer_beats_stopping():
    """Shaping + bonus for the typical transfer exceed the fuel cost at Edelbaum's 149.9 m/s
    (docs/ARCHITECTURE.md, transfer shaping) even at the largest fuel weight, by a wide margin."""
    cfg = RewardConfig()
    d0 = float(
        dv_distance(
            np.array(6878e3),
            np.array(0.0),
            np.array(98 * DEG),
            np.array(7078e3),
            np.array(0.0),
            np.array(98.5 * DEG),
        )
    )
    # The Delta-v-equivalent distance is close to the impulsive bound (126.8 m/s).
    assert d0 == pytest.approx(126.8, rel=0.05)
    # Finishing (shaping + bonus, no deadline penalty) against stopping, at the latest lambda and
    # Edelbaum's 149.9 m/s: clearly positive (the reward's scale rule): more than 30 % of the
    # finishing value survives the worst-case fuel bill.
    gain = cfg.shaping_per_m_s * d0 + cfg.transfer_bonus + cfg.deadline_terminal
    worst_fuel = cfg.fuel_eta * (1 + cfg.fuel_lambda_gain) * 149.9
    assert gain - worst_fuel > 0.3 * gain


def test_adaptive_weights_rule():
    cfg = RewardConfig()
    mode = np.array([1, 2, 3, 1])
    risk = np.array([0.0, 1.0, 0.0, 0.5])
    w = adaptive_weights(cfg, mode, risk, np.array([0.0, 50.0, 100.0, 100.0]), np.full(4, 100.0))
    assert w["keep"].tolist() == [1.0, 0.0, 0.0, 0.5]
    assert w["collision"].tolist() == [1.0, 3.0, 1.0, 2.0]
    assert w["fuel"].tolist() == pytest.approx([1.0, 0.75, 2.0, 1.5])


def test_reward_config_validation():
    with pytest.raises(ValueError, match="fuel_eta"):
        RewardConfig(fuel_eta=-1.0)


@pytest.mark.parametrize("dt", [20.0, 45.0])
def test_crossing_breach_penalty_does_not_depend_on_step_boundaries(dt):
    """The typical object passes 500 m away at 7 km/s: inside the 1 km sphere for ~0.25 s.
    With dt = 20 s the TCA falls on a step boundary; the penalty must still match dt = 30 s."""

    def collision_sum(step):
        env = OrbitControlEnv(scenario="typical", config=EnvConfig(dt_s=step))
        env.reset(seed=0)
        total = 0.0
        while env.sim.t[0] < 4700.0:
            _, _, _, _, info = env.step(np.zeros(3, np.float32))
            total += info["reward_terms"]["collision"]
        return total

    assert collision_sum(dt) == pytest.approx(collision_sum(30.0), rel=0.03)


def test_corridor_use_is_the_larger_axis_and_agrees_with_the_exit_flag():
    from hybridorbit.mission.batch_sim import corridor_keeping

    rng = np.random.default_rng(3)
    n = 2000
    da = rng.uniform(-1500.0, 1500.0, n)
    di = rng.uniform(-0.015, 0.015, n) * DEG
    maintain = rng.random(n) < 0.8
    _, use, outside = corridor_keeping(maintain, da, di, np.zeros(n), 1000.0, 0.01 * DEG)
    # di in degrees x 1e5 puts the 0.01 deg half-width on the 1 km scale of a
    di_on_a_scale_m = np.abs(di) / DEG * 1e5
    expected = np.maximum(np.abs(da), di_on_a_scale_m) / 1000.0
    np.testing.assert_allclose(use[maintain], expected[maintain])
    assert np.all(use[~maintain] == 0.0)
    np.testing.assert_array_equal(outside, maintain & (use > 1.0))
    assert np.any(maintain & (np.abs(di) / DEG > 0.01) & (np.abs(da) < 1000.0) & outside)
