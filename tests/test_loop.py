"""Closed loop: determinism, the filter's effect on a planned conjunction, metric definitions."""

import dataclasses

import numpy as np
import pytest

from hybridorbit.closedloop.loop import dv_lower_bound, transfer_closest
from hybridorbit.closedloop.parts import EpisodeSetup, apply_knobs, run_named_episode, scenario_size
from hybridorbit.mission import BatchSim, EnvConfig, MissionPool
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.mission.tasks import Transfer

TIMING_KEYS = {"time_policy_s", "time_filter_s", "time_estimator_s"}


@pytest.fixture(scope="module")
def coast_runs():
    on = run_named_episode(EpisodeSetup(method="coast", filter_on=True), "typical", 0)
    off = run_named_episode(EpisodeSetup(method="coast", filter_on=False), "typical", 0)
    return on, off


def test_unfiltered_coast_meets_the_planned_miss(coast_runs):
    # The typical scenario plants a 500 m miss (a predicted approach under the 1 km d_safe); with
    # nobody thrusting the closed loop must see exactly that geometry.
    _, off = coast_runs
    assert off.metrics["min_distance_m"][0] == pytest.approx(500.0, rel=0.01)
    assert off.metrics["keepout_violations"] == 1
    assert off.metrics["dv_total_m_s"] == 0.0


def test_filter_alone_pushes_the_conjunction_past_d_safe(coast_runs):
    on, _ = coast_runs
    m = on.metrics
    assert m["keepout_violations"] == 0
    assert m["min_distance_m"][0] > m["d_safe_m"][0]
    assert m["filter_interventions"] > 0
    # Small and early: far below a metre per second of Delta-v.
    assert 0.0 < m["dv_total_m_s"] < 2.0
    # Coasting never does the transfer, so the mission fails honestly.
    assert not m["success"] and m["reason"] == "deadline_missed"


def test_same_seed_same_episode():
    a = run_named_episode(EpisodeSetup(method="lqr", seed=3), "test", 0)
    b = run_named_episode(EpisodeSetup(method="lqr", seed=3), "test", 0)
    for key, value in a.series.items():
        if key in TIMING_KEYS:
            continue
        np.testing.assert_array_equal(value, b.series[key], err_msg=key)


def test_series_follow_the_contract(coast_runs):
    on, _ = coast_runs
    s = on.series
    t_steps = s["t_s"].shape[0]
    assert s["truth_state"].shape == (t_steps, 7)
    assert s["cmd_filtered"].shape == (t_steps, 3)
    assert np.all(np.abs(s["cmd_filtered"]) <= 1.0)
    assert s["distance_m"].shape == (t_steps, 1)
    assert np.all(np.diff(s["t_s"]) == pytest.approx(30.0))
    total = sum(s[k] for k in s if k.startswith("reward_") and k != "reward_total")
    np.testing.assert_allclose(total, s["reward_total"], rtol=1e-9, atol=1e-9)


def test_lower_bound_of_the_typical_mission_is_the_textbook_transfer():
    mission = get_scenario_set("typical")[0]
    bound = dv_lower_bound(mission, 2.2 * 2.0 / 500.0)
    # 126.8 m/s impulsive optimum for 6878 km / 98 deg -> 7078 km / 98.5 deg.
    assert bound["transfer"] == pytest.approx(126.8, abs=0.1)
    assert 0.0 < bound["drag"] < 1.0
    assert bound["total"] > bound["transfer"]


def test_knobs_are_applied_not_ignored():
    mission = get_scenario_set("test")[0]
    hot = apply_knobs(mission, (("density_scale", 1.5), ("thrust_mag_error", 0.1)))
    assert hot.perturbation.density_scale == pytest.approx(1.5 * mission.perturbation.density_scale)
    assert hot.perturbation.thrust_mag_error == 0.1
    with pytest.raises(ValueError, match="not a Perturbation field"):
        apply_knobs(mission, (("densty_scale", 1.5),))
    assert scenario_size("test") == 20


def test_typical_traditional_behind_ukf_and_filter_is_safe_and_near_the_floor():
    # Issue 8's end-to-end case: the paper's traditional method through the UKF and the filter.
    # Not strict success: behind the filter's (1, 10, 1) deviation weights the plan leaves the
    # 1 km corridor on this one mission by about 120 m (its own along-track avoidance burns
    # take a to -450 m and the filter's radial pushes over the rest of the encounter add the
    # rest); behind equal weights it stays in. On the 60 sequences of the three sets the
    # weights raise it from 0.95 / 0.80 / 0.80 to 1.00 / 0.85 / 0.90 (docs/HISTORY.md, sweep_v5).
    result = run_named_episode(EpisodeSetup(method="traditional", filter_on=True), "typical", 0)
    m = result.metrics
    assert m["reason"] == "complete" and m["transfer_done"]
    assert m["keepout_violations"] == 0
    assert m["min_distance_m"][0] > 1000.0
    # Within 10 % of the physical floor (126.8 m/s transfer + drag + avoidance).
    assert m["dv_lower_bound_m_s"] < m["dv_total_m_s"] < 1.1 * m["dv_lower_bound_m_s"]


def test_transfer_closest_picks_the_sample_whose_worst_element_is_smallest():
    transfer = Transfer(start_s=100.0, a_target_m=7.0e6, inc_target_rad=1.0, deadline_s=300.0)
    t_s = np.array([0.0, 100.0, 200.0, 300.0, 400.0])
    mean = np.zeros((5, 6))
    mean[:, 0] = 7.0e6 + np.array([0.0, 3000.0, 500.0, 200.0, 0.0])  # tol 1 km
    mean[:, 1], mean[:, 2] = 6e-4, 8e-4  # e = 1e-3 = 1 x tol throughout
    mean[:, 3] = 1.0 + np.array([0.0, 0.0, 0.0, 5.0, 0.0]) * 0.01 * np.pi / 180  # tol 0.01 deg
    # t = 0 and 400 lie outside [start, deadline]; of the rest, t = 200 has the smallest worst.
    closest = transfer_closest(transfer, t_s, mean)
    assert closest["ratios"] == pytest.approx([0.5, 1.0, 0.0], abs=1e-9)
    assert closest["worst_ratio"] == pytest.approx(1.0) and closest["binding"] == "e"
    assert np.isnan(transfer_closest(transfer, t_s[[0, 4]], mean[[0, 4]])["worst_ratio"])


def test_transfer_closest_agrees_with_the_environments_reached_test():
    # The shipped SAC reaches test mission 0's transfer: the last sample before the step that
    # reached it is just outside the tolerance box (continuous thrust moves little per step).
    reached = run_named_episode(EpisodeSetup(method="sac"), "test", 0).metrics
    assert reached["transfer_done"]
    (closest,) = reached["transfer_closest"]
    assert 1.0 <= closest["worst_ratio"] < 1.1 and closest["reached"]
    # Coasting never transfers: nearest at the window's start, 96.6 km below a target with a
    # 1 km tolerance, so a binds at about 97 x its tolerance (drag lowers it a little more).
    coast = run_named_episode(EpisodeSetup(method="coast"), "test", 0).metrics
    (closest,) = coast["transfer_closest"]
    assert not coast["transfer_done"] and not closest["reached"] and closest["binding"] == "a"
    assert 95.0 < closest["worst_ratio"] < 100.0


def test_transfer_done_needs_every_transfer_of_the_mission():
    # Two transfers on one timeline: one reached is not the mission's transfers done.
    base = get_scenario_set("test")[0]
    first = base.transfers[0]
    second = dataclasses.replace(first, start_s=first.deadline_s, deadline_s=2 * first.deadline_s)
    mission = dataclasses.replace(
        base, tasks=(*base.tasks, second), duration_s=2 * first.deadline_s
    )
    cfg = EnvConfig()
    sim = BatchSim(1, cfg)
    sim.load(np.array([0]), MissionPool.build([mission], cfg), np.array([0]))
    slots = [k for k, task in enumerate(mission.tasks) if isinstance(task, Transfer)]
    sim.done_task[0, slots[0]] = True
    assert not sim.episode_info(slice(0, 1))["transfer_done"][0]
    sim.done_task[0, slots[1]] = True
    assert sim.episode_info(slice(0, 1))["transfer_done"][0]


def test_commanded_dv_per_axis_follows_the_rocket_equation():
    """A constant burn of 0.5 F_max, split 0.3 radial and -0.4 normal, flown through the
    propagator: the rocket equation on the mass it burned gives the burn's Delta-v, and each
    axis carries its share of it (0.6 and 0.8, none along-track)."""
    from hybridorbit.astro.constants import G0
    from hybridorbit.astro.dynamics import Spacecraft
    from hybridorbit.closedloop.loop import commanded_dv_rtn
    from tests.policies._closed_loop import mean_state, run

    sc = Spacecraft()
    cmd = np.array([0.3, 0.0, -0.4])
    state = mean_state(6_878_137.0, 97.4)
    flown = run(lambda est: cmd, state, duration_s=3000.0, dt_s=30.0, spacecraft=sc)
    mass_before = np.concatenate([[state[6]], flown["state"][:-1, 6]])
    per_axis = commanded_dv_rtn(np.tile(cmd, (len(mass_before), 1)), mass_before, sc.f_max_n, 30.0)
    rocket = sc.isp_s * G0 * np.log(state[6] / flown["state"][-1, 6])
    # The sum takes each hold's starting mass: it is low by half a hold's mass loss over the
    # mass, 0.14 kg / 2 / 500 kg = 1.4e-4 here.
    np.testing.assert_allclose(per_axis, [0.6 * rocket, 0.0, 0.8 * rocket], rtol=2e-4)
