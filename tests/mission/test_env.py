"""OrbitControlEnv: Gymnasium compliance, seeding, episode ends, reward bookkeeping."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from hybridorbit import ENV_ID
from hybridorbit.astro.dynamics import Spacecraft
from hybridorbit.mission import (
    TERMS,
    EnvConfig,
    NavigationEstimate,
    encode_observation,
    get_scenario_set,
)
from hybridorbit.mission.encounters import EncounterSpec
from hybridorbit.mission.env import OrbitControlEnv
from tests.mission.helpers import A0, encounter_mission, maintain_only, transfer_mission


def test_check_env_passes():
    check_env(OrbitControlEnv(scenario="typical"), skip_render_check=True)
    check_env(OrbitControlEnv(stage=3), skip_render_check=True)


def test_registered_and_no_torch_import():
    env = gym.make(ENV_ID, scenario="typical")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (103,)
    code = (
        "import sys, hybridorbit.mission, hybridorbit.mission.vector_env; "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _rollout(env, seed, n=60, action_seed=1):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    traj = [obs]
    rewards = []
    for _ in range(n):
        obs, r, te, tr, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        traj.append(obs)
        rewards.append(r)
        if te or tr:
            break
    return np.array(traj), np.array(rewards)


def test_same_seed_same_episode_bit_for_bit():
    cfg = EnvConfig(obs_pos_sigma_m=10.0, obs_vel_sigma_m_s=0.01)
    a = _rollout(OrbitControlEnv(stage=3, config=cfg), seed=7)
    b = _rollout(OrbitControlEnv(stage=3, config=cfg), seed=7)
    c = _rollout(OrbitControlEnv(stage=3, config=cfg), seed=8)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0][0], c[0][0])


def test_reward_terms_sum_to_reward():
    env = OrbitControlEnv(scenario="typical")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    sums = dict.fromkeys(TERMS, 0.0)
    total = 0.0
    for _ in range(200):
        _, r, _, _, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        assert set(info["reward_terms"]) == set(TERMS)
        assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-9)
        for k in TERMS:
            sums[k] += info["reward_terms"][k]
        total += r
    assert total == pytest.approx(sum(sums.values()))


def test_typical_coasting_breaches_d_safe_and_misses_deadline():
    env = OrbitControlEnv(scenario="typical")
    env.reset(seed=0)
    min_d, info = np.inf, {}
    while True:
        _, _, te, tr, info = env.step(np.zeros(3, np.float32))
        min_d = min(min_d, info["min_distance_m"])
        if te or tr:
            break
    assert min_d == pytest.approx(500.0, rel=0.01)  # the planned miss, found within a step
    assert te and not tr and info["reason"] == "deadline_missed"
    assert info["episode_reward_terms"]["collision"] < 0
    assert info["episode_reward_terms"]["pass_bonus"] == 0.0
    assert info["n_violations"] == 1 and not info["success"]
    assert info["t_s"] == pytest.approx(env.mission.transfers[0].deadline_s, abs=30.0)


def test_time_limit_is_truncation():
    env = OrbitControlEnv(missions=[maintain_only(600.0)])
    env.reset(seed=0)
    for _ in range(20):
        _, _, te, tr, info = env.step(np.zeros(3, np.float32))
        if te or tr:
            break
    assert tr and not te and info["reason"] == "time_limit" and info["t_s"] == 600.0
    assert info["success"] and not info["left_corridor"]


def test_transfer_complete_terminates_with_bonus():
    m = transfer_mission(da=500.0, di_deg=0.0, start=60.0)  # already inside the 1 km tolerance
    env = OrbitControlEnv(missions=[m])
    env.reset(seed=0)
    for _ in range(5):
        _, _, te, tr, info = env.step(np.zeros(3, np.float32))
        if te or tr:
            break
    assert te and info["reason"] == "complete" and info["transfer_done"]
    assert info["reward_terms"]["transfer_bonus"] == 50.0
    assert info["success"]


def test_collision_ends_episode():
    spec = EncounterSpec(
        kind="proximity", appear_s=300.0, tca_s=900.0, miss_m=3.0, rel_speed_m_s=1.0, d_safe_m=200.0
    )
    env = OrbitControlEnv(missions=[encounter_mission([spec])])
    env.reset(seed=0)
    for _ in range(100):
        _, _, te, tr, info = env.step(np.zeros(3, np.float32))
        if te or tr:
            break
    assert te and info["reason"] == "collision"
    assert info["reward_terms"]["terminal"] == -200.0


def test_avoidance_earns_pass_bonus():
    """A crossing object with a 300 m planned miss: a radial offset burn long before TCA opens
    the miss beyond d_safe and the window closes with the pass bonus."""
    spec = EncounterSpec(
        kind="crossing",
        appear_s=60.0,
        tca_s=3000.0,
        miss_m=300.0,
        rel_speed_m_s=5000.0,
        miss_angle_rad=0.0,
    )
    env = OrbitControlEnv(missions=[encounter_mission([spec])])
    env.reset(seed=0)
    passed = 0.0
    for k in range(200):
        cmd = np.array([0.0, -0.5, 0.0], np.float32) if k < 2 else np.zeros(3, np.float32)
        _, _, te, tr, info = env.step(cmd)
        passed += info["reward_terms"]["pass_bonus"]
        if te or tr:
            break
    assert passed == 10.0


def test_propellant_and_altitude_ends():
    cfg = EnvConfig(spacecraft=Spacecraft(wet_mass_kg=500.0, dry_mass_kg=499.8))
    env = OrbitControlEnv(missions=[maintain_only(6000.0)], config=cfg)
    env.reset(seed=0)
    for _ in range(50):
        _, _, te, _, info = env.step(np.ones(3, np.float32))
        if te:
            break
    assert info["reason"] == "propellant_exhausted"
    env = OrbitControlEnv(
        missions=[maintain_only(20000.0)], config=EnvConfig(altitude_floor_m=499e3)
    )
    env.reset(seed=0)
    for _ in range(300):
        _, _, te, _, info = env.step(np.array([0.0, -1.0, 0.0], np.float32))
        if te:
            break
    assert info["reason"] == "altitude_floor"


def test_encode_observation_matches_env_obs():
    env = OrbitControlEnv(scenario="typical")
    obs, _ = env.reset(seed=0)
    for _ in range(80):  # into the avoid window: one object visible
        obs, *_ = env.step(np.array([0.1, 0.2, -0.3], np.float32))
    sim = env.sim
    ids = np.flatnonzero(sim.vis[0])
    assert ids.size == 1
    est = NavigationEstimate(
        t_s=float(sim.t[0]),
        state=sim.state[0],
        covariance=np.eye(6),
        debris_ids=ids,
        debris_rel_position=sim.rel_pos[0, ids],
        debris_rel_velocity=sim.rel_vel[0, ids],
        debris_covariance=np.zeros((1, 6, 6)),
    )
    enc = encode_observation(est, env.mission, sim.prev_cmd[0])
    assert np.array_equal(enc, obs)
    assert obs[-5:].tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]


def test_action_filter_hook_is_applied():
    seen = []

    def zero_filter(estimate, command):
        seen.append(estimate.t_s)
        return np.zeros(3), {"active": True}

    env = OrbitControlEnv(missions=[maintain_only()], action_filter=zero_filter)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(3, np.float32))
    assert info["dv_m_s"] == 0.0 and info["filter"] == {"active": True} and seen == [0.0]


def test_maintain_reference_is_the_mean_orbit():
    env = OrbitControlEnv(missions=[maintain_only(6000.0)])
    env.reset(seed=0)
    worst = 0.0
    for _ in range(190):
        _, _, _, _, info = env.step(np.zeros(3, np.float32))
        worst = max(worst, abs(info["mean_elements"][0] - A0))
    assert worst < 100.0  # mean a stays put while the osculating a swings ~19 km
    assert info["reward_terms"]["pen_corridor"] == 0.0


def test_debris_truth_states_match_env_ephemeris():
    (m,) = get_scenario_set("typical")
    env = OrbitControlEnv(missions=[m])
    env.reset(seed=0)
    for _ in range(100):  # t = 3000 s, object visible
        env.step(np.zeros(3, np.float32))
    sim = env.sim
    truth = m.debris_truth_states(float(sim.t[0]))
    env_obj = sim.state[0, :3] + sim.rel_pos[0, 0]
    assert np.linalg.norm(truth[0, :3] - env_obj) < 1.0  # metres, two RK4 paths


def test_no_thrust_window_and_corridor_penalties():
    m = maintain_only(3000.0)
    m = type(m)(m.name, m.tasks, m.duration_s, m.initial_state, no_thrust_windows=((0.0, 300.0),))
    env = OrbitControlEnv(missions=[m])
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))
    assert info["reward_terms"]["pen_no_thrust"] == pytest.approx(-0.3)  # |a| 1 for 30 s / 100
    pen = 0.0
    for _ in range(60):  # keep pushing: leaves the 1 km corridor
        _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))
        pen += info["reward_terms"]["pen_corridor"]
    assert abs(info["mean_elements"][0] - A0) > 1000.0 and pen < 0.0


def test_new_threat_fills_all_five_slots():
    env = OrbitControlEnv(scenario="new-threat")
    obs, _ = env.reset(seed=0, options={"mission_index": 0})
    seen = np.zeros(5)
    for _ in range(150):
        obs, _, te, tr, _ = env.step(np.zeros(3, np.float32))
        seen = np.maximum(seen, obs[-5:])
        if te or tr:
            break
    assert seen.tolist() == [1.0] * 5


def test_success_needs_the_corridor_kept_before_the_transfer():
    # One full tangential step raises mean a by ~2.2 km (2a/v * 1.2 m/s): out of the 1 km
    # corridor; one opposite step brings it back, and the transfer target (a0 + 500 m) is then
    # met at once when the transfer starts. Complete, but not a success: the corridor was left.
    m = transfer_mission(da=500.0, di_deg=0.0, start=1800.0)
    env = OrbitControlEnv(missions=[m])
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))
    assert info["mean_elements"][0] - A0 > 1000.0
    _, _, _, _, info = env.step(np.array([0.0, -1.0, 0.0], np.float32))
    assert abs(info["mean_elements"][0] - A0) < 1000.0
    while True:
        _, _, te, tr, info = env.step(np.zeros(3, np.float32))
        if te or tr:
            break
    assert info["reason"] == "complete" and info["transfer_done"]
    assert info["left_corridor"] and not info["success"]
    assert info["episode_reward_terms"]["pen_corridor"] < 0.0


def test_navigation_estimate_from_truth_tracks_only_visible_objects_and_copies() -> None:
    from hybridorbit.mission.estimate import NavigationEstimate

    state = np.arange(7.0)
    rel_pos = np.arange(12.0).reshape(4, 3)
    rel_vel = -rel_pos
    visible = np.array([False, True, False, True])
    est = NavigationEstimate.from_truth(5.0, state, rel_pos, rel_vel, visible)
    assert est.debris_ids.tolist() == [1, 3] and est.n_debris == 2
    np.testing.assert_array_equal(est.debris_rel_position, rel_pos[[1, 3]])
    np.testing.assert_array_equal(est.debris_rel_velocity, -rel_pos[[1, 3]])
    assert est.covariance.shape == (6, 6) and not est.covariance.any()
    assert est.debris_covariance.shape == (2, 6, 6) and not est.debris_covariance.any()
    state[0] = rel_pos[1, 0] = 99.0  # the estimate must not alias the simulator's arrays
    assert est.state[0] == 0.0 and est.debris_rel_position[0, 0] == 3.0
    cov = np.eye(6)
    est2 = NavigationEstimate.from_truth(
        0.0, state, rel_pos, rel_vel, visible, debris_covariance=cov
    )
    np.testing.assert_array_equal(est2.debris_covariance[1], cov)


def test_corridor_exit_penalty_counts_each_exit_once():
    # One full tangential step leaves the 1 km corridor (+2.2 km), the opposite step returns,
    # a third leaves again and a coasting step stays out: 3 steps outside, 2 exits. The rate
    # part is the outside time (30 s steps) at corridor_kappa per 1000 s; the rest must be
    # exactly 2 x corridor_exit_penalty.
    from hybridorbit.mission.reward import RewardConfig

    rc = RewardConfig()
    env = OrbitControlEnv(missions=[maintain_only(3000.0)])
    env.reset(seed=0)
    pen, outside_s = 0.0, 0.0
    for thrust in (1.0, -1.0, 1.0, 0.0):
        _, _, _, _, info = env.step(np.array([0.0, thrust, 0.0], np.float32))
        pen += info["reward_terms"]["pen_corridor"]
        outside = abs(info["mean_elements"][0] - A0) > 1000.0
        outside_s += 30.0 * outside
    assert outside_s == 90.0
    rate_part = rc.corridor_kappa * outside_s / 1000.0
    assert pen == pytest.approx(-(rate_part + 2 * rc.corridor_exit_penalty))


def test_corridor_margin_penalty_grows_from_its_start_to_the_corridor_edge():
    # Tangential steps walk the mean a out through the corridor: ~2.2 km per full 30 s step
    # (2a/v * dv), so 0.15-steps move it ~330 m. The margin term is 0 while |da| < 600 m
    # (start 0.6 of the 1 km corridor), kappa * ((u - 0.6) / 0.4)^2 per 1000 s between, and
    # kappa per 1000 s at and beyond the edge; the default config (kappa 0) never charges it.
    from hybridorbit.mission.reward import RewardConfig

    kappa = 5.0
    cfg = EnvConfig(reward=RewardConfig(corridor_margin_kappa=kappa, corridor_margin_start=0.6))
    charged = OrbitControlEnv(missions=[maintain_only(3000.0)], config=cfg)
    default = OrbitControlEnv(missions=[maintain_only(3000.0)])
    charged.reset(seed=0)
    default.reset(seed=0)
    seen_u = []
    for thrust in (0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 0.0):
        action = np.array([0.0, thrust, 0.0], np.float32)
        _, _, _, _, info = charged.step(action)
        _, _, _, _, info_default = default.step(action)
        u = abs(info["mean_elements"][0] - A0) / 1000.0
        seen_u.append(u)
        intrusion = min(max(u - 0.6, 0.0), 0.4) / 0.4
        expected = -kappa * intrusion**2 * 30.0 / 1000.0
        assert info["reward_terms"]["pen_margin"] == pytest.approx(expected, rel=1e-9, abs=1e-12)
        assert info_default["reward_terms"]["pen_margin"] == 0.0
    assert min(seen_u) < 0.6 and any(0.6 < u < 1.0 for u in seen_u) and max(seen_u) > 1.0


def test_corridor_margin_start_must_leave_a_margin():
    from hybridorbit.mission.reward import RewardConfig

    with pytest.raises(ValueError, match=r"corridor_margin_start.*\[0, 1\)"):
        RewardConfig(corridor_margin_start=1.0)
