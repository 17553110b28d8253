"""Closed loop: determinism, the filter's effect on a planned conjunction, metric definitions."""

import numpy as np
import pytest

from hybridorbit.experiment import EpisodeSetup, apply_knobs, run_named_episode, scenario_size
from hybridorbit.loop import dv_lower_bound
from hybridorbit.mission.scenarios import get_scenario_set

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


def test_typical_traditional_behind_ukf_and_filter_succeeds_safely():
    # Issue 8's end-to-end case: the paper's traditional method through the UKF and the filter.
    result = run_named_episode(EpisodeSetup(method="traditional", filter_on=True), "typical", 0)
    m = result.metrics
    assert m["success"], (m["reason"], m["left_corridor"], m["keepout_violations"])
    assert m["keepout_violations"] == 0
    assert m["min_distance_m"][0] > 1000.0
    # Within 10 % of the physical floor (126.8 m/s transfer + drag + avoidance).
    assert m["dv_lower_bound_m_s"] < m["dv_total_m_s"] < 1.1 * m["dv_lower_bound_m_s"]
