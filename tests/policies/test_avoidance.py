"""Pc-triggered avoidance on a generated encounter, checked with the truth propagator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.dynamics import propagate
from hybridorbit.astro.maneuvers import avoidance_dv_lower_bound
from hybridorbit.conjunction.probability import closest_approach, foster_pc
from hybridorbit.mission.encounters import debris_spacecraft
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.policies.classic.avoidance import AvoidanceConfig, AvoidancePlanner, assess
from hybridorbit.policies.classic.lqr import LQRStationKeeper

COV = np.diag([200.0**2] * 3 + [0.02**2] * 3)


def _fly(mission, planner, keeper, cov=COV):
    """Truth loop from the object's appearance to its departure; returns (dv, miss, v_rel)."""
    d = mission.debris[0]
    fm, sc = mission.truth_force_model(), mission.truth_spacecraft()
    # Same 10 s RK4 grid the encounter was generated on, so the planned miss is the truth's.
    own = propagate(mission.initial_state[None], None, d.appear_s, round(d.appear_s / 10), fm, sc)
    deb = d.state0[None].copy()
    dsc = debris_spacecraft(d.ballistic_m2_kg)
    t, dv, best = d.appear_s, 0.0, (math.inf, None, None)
    while t < d.depart_s:
        est = NavigationEstimate(
            t_s=t,
            state=own[0].copy(),
            covariance=np.eye(6),
            debris_ids=np.array([0]),
            debris_rel_position=deb[:, :3] - own[:, :3],
            debris_rel_velocity=deb[:, 3:6] - own[:, 3:6],
            debris_covariance=cov[None],
        )
        acc = planner.step(est, d.d_safe_m, mission.tasks[0].a_ref_m)
        if acc is None:
            acc = keeper.accel_command(est)
        force = np.clip(acc * own[0, 6] / sc.f_max_n, -1, 1) * sc.f_max_n
        dv += float(np.linalg.norm(force)) / own[0, 6] * 30.0
        own = propagate(own, force[None], 30.0, 3, fm, sc)
        deb = propagate(deb, None, 30.0, 3, fm, dsc)
        t += 30.0
        rel_r, rel_v = deb[0, :3] - own[0, :3], deb[0, 3:6] - own[0, 3:6]
        tca, miss, dist = closest_approach(rel_r, rel_v)
        if abs(tca) <= 15.0 and dist < best[0]:
            best = (float(dist), miss, rel_v)
    return dv, best


def _estimate_at_appearance(mission, cov):
    """Perfect-knowledge estimate when the mission's first object appears (truth propagation),
    its track with covariance ``cov`` (6, 6)."""
    d = mission.debris[0]
    fm, sc = mission.truth_force_model(), mission.truth_spacecraft()
    own = propagate(mission.initial_state[None], None, d.appear_s, round(d.appear_s / 10), fm, sc)
    return NavigationEstimate(
        t_s=d.appear_s,
        state=own[0],
        covariance=np.eye(6),
        debris_ids=np.array([0]),
        debris_rel_position=d.state0[None, :3] - own[:, :3],
        debris_rel_velocity=d.state0[None, 3:6] - own[:, 3:6],
        debris_covariance=cov[None],
    )


def test_typical_encounter_is_avoided_with_a_small_impulse():
    mission = get_scenario_set("typical")[0]
    d = mission.debris[0]
    assert d.miss_m < d.d_safe_m  # the scenario's threat: a planned 500 m miss
    planner, keeper = AvoidancePlanner(), LQRStationKeeper()
    keeper.reset(mission)
    dv, (miss_d, miss_v, v_rel) = _fly(mission, planner, keeper)
    assert len(planner.plans) == 1
    plan = planner.plans[0]
    assert math.isfinite(planner.last_trigger_pc) and planner.last_trigger_pc == plan.trigger_pc
    # Truth after the manoeuvre: outside d_safe and below the Pc threshold.
    assert miss_d >= d.d_safe_m
    pc = float(foster_pc(miss_v, v_rel, COV[:3, :3], 10.0))
    assert pc < 1e-4
    # The impulse is within a small factor of the linearised lower bound for that lead time,
    # to the miss the plan aims at (miss_margin x d_safe).
    lead = plan.t_ca_s - plan.t_burn_s
    aim = planner.config.miss_margin * d.d_safe_m
    bound = float(avoidance_dv_lower_bound(d.miss_m, aim, lead, mission.tasks[0].a_ref_m))
    dv_burn = float(np.linalg.norm(plan.dv_rtn))
    assert bound <= dv_burn < 2.5 * bound
    assert plan.dv_rtn[2] == 0.0  # along-track or radial only
    assert dv >= dv_burn - 1e-6  # the loop really flew it


def test_pc_trigger_with_a_wide_covariance():
    # Covariance wide enough that a 500 m miss carries Pc > 1e-4: the trigger records it.
    mission = get_scenario_set("typical")[0]
    d = mission.debris[0]
    est = _estimate_at_appearance(mission, np.diag([350.0**2] * 3 + [0.001**2] * 3))
    conj = assess(est, d.depart_s, 60.0)
    assert abs(conj.t_ca[0] - d.tca_s) < 5.0
    assert abs(conj.distance[0] - d.miss_m) < 0.05 * d.miss_m
    planner = AvoidancePlanner(AvoidanceConfig(d_safe_m=100.0))
    acc = planner.step(est, d_safe_m=100.0)
    assert acc is not None
    assert planner.last_trigger_pc > 1e-4
    assert planner.plans[0].planned_pc < 1e-4


def test_no_threat_no_thrust():
    mission = get_scenario_set("typical")[0]
    planner = AvoidancePlanner()
    est = _estimate_at_appearance(mission, COV * 1e-2)
    # Safe distance below the planned 500 m miss: nothing to do.
    assert planner.step(est, d_safe_m=200.0) is None
    assert planner.plans == [] and math.isnan(planner.last_trigger_pc)


def test_bad_config_errors():
    with pytest.raises(ValueError, match="pc_threshold"):
        AvoidanceConfig(pc_threshold=0.0)
    with pytest.raises(ValueError, match="directions"):
        AvoidanceConfig(directions=("+X",))
    with pytest.raises(ValueError, match="hard_body_m"):
        AvoidanceConfig(hard_body_m=-1.0)
