"""The hybrid planner's layout obs-v4: its plan features, where it may be encoded, and the
decision the planner takes before every avoidance plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.constants import DEG
from hybridorbit.mission.batch_sim import EnvConfig
from hybridorbit.mission.observation import (
    OWN_FEATURES,
    PLAN_FEATURES,
    ObsLayout,
    PlanContext,
    encode_observation,
)
from hybridorbit.policies.hybrid import ACTION_NAMES, HybridConfig, HybridPolicy
from tests.policies.test_hybrid import _closed_loop

V4 = ObsLayout(version="obs-v4")
PLAN = slice(len(OWN_FEATURES), len(OWN_FEATURES) + len(PLAN_FEATURES))


def _context(sigma_a, sigma_i, pc, tca, miss) -> PlanContext:  # type: ignore[no-untyped-def]
    return PlanContext(*(np.array([v], dtype=float) for v in (sigma_a, sigma_i, pc, tca, miss)))


def _estimate_and_mission():  # type: ignore[no-untyped-def]
    from hybridorbit.closedloop.parts import _scenario as scenario
    from hybridorbit.mission.estimate import NavigationEstimate

    mission = scenario("test", 0)[0]
    none = np.zeros((0, 3))
    estimate = NavigationEstimate.from_truth(
        0.0, mission.initial_state, none, none, np.zeros(0, bool)
    )
    return estimate, mission


def _plan_block(ctx: PlanContext) -> np.ndarray:
    estimate, mission = _estimate_and_mission()
    flat = encode_observation(estimate, mission, np.zeros(3), layout=V4, plan_context=ctx)
    assert flat.shape == (V4.dim,)
    return flat[PLAN]


def test_plan_features_on_their_reference_values() -> None:
    """Each feature is 0 at its reference (10 m, 1e-4 deg, the 1e-4 Pc trigger, now, d_safe),
    and one decade away moves the log features by 1/2 (sigmas) or 1/3 (Pc, miss)."""
    at_ref = _plan_block(_context(10.0, 1e-4 * DEG, 1e-4, 0.0, 1.0))
    np.testing.assert_allclose(at_ref, 0.0, atol=1e-6)
    decade = _plan_block(_context(100.0, 1e-3 * DEG, 1e-3, 6000.0, 10.0))
    np.testing.assert_allclose(decade, [0.5, 0.5, 1 / 3, 1.0, 1 / 3], rtol=1e-5)


def test_plan_features_without_an_assessment_and_at_the_clips() -> None:
    none = _plan_block(_context(10.0, 1e-4 * DEG, math.nan, math.nan, math.nan))
    np.testing.assert_allclose(none[2:], [-2.0, 5.0, 3.0])
    huge = _plan_block(_context(1e12, 1e3, 1.0, 1e9, 1e12))
    np.testing.assert_allclose(huge, [3.0, 3.0, 1.0, 5.0, 3.0], rtol=1e-6)
    assert np.all(np.isfinite(_plan_block(_context(0.0, 0.0, 0.0, -1e9, 0.0))))


def test_obs_v4_needs_the_plan_context_and_no_env_encodes_it() -> None:
    estimate, mission = _estimate_and_mission()
    with pytest.raises(ValueError, match="plan_context"):
        encode_observation(estimate, mission, np.zeros(3), layout=V4)
    with pytest.raises(ValueError, match="obs_version"):
        EnvConfig(obs_version="obs-v4")
    assert V4.own_dim == len(OWN_FEATURES) + len(PLAN_FEATURES)


def test_an_obs_v4_planner_decides_before_every_avoidance_plan() -> None:
    """Test mission 0 (maintain, avoid, transfer): for every burn the avoidance planner plans,
    the planner was asked at that decision's time with the plan's own trigger Pc and TCA in its
    observation; its zero action then flies exactly the zero planner's (the classic) plan."""
    seen: list[np.ndarray] = []

    def planner(obs: np.ndarray) -> np.ndarray:
        seen.append(obs.copy())
        return np.zeros(len(ACTION_NAMES))

    policy = HybridPolicy(planner, HybridConfig(tracker="lqr"), V4)
    flown = _closed_loop(policy, 0)
    plans = policy.avoider.plans
    assert plans, "test mission 0 has an avoidance burn"
    steps = [d.step for d in policy.decisions]
    assert len(set(steps)) == len(steps)  # one decision per step at most
    for plan in plans:
        risk = (math.log10(plan.trigger_pc) + 4.0) / 3.0
        match = [
            d
            for d in policy.decisions
            if d.t_s <= plan.t_burn_s
            and d.obs[PLAN][2] == pytest.approx(np.clip(risk, -2, 1), abs=1e-5)
            and d.obs[PLAN][3] == pytest.approx((plan.t_ca_s - d.t_s) / 6000.0, abs=1e-5)
        ]
        assert match, plan
    zero = _closed_loop(HybridPolicy(None, HybridConfig(tracker="lqr")), 0)
    np.testing.assert_array_equal(flown.series["cmd_nominal"], zero.series["cmd_nominal"])
    assert flown.metrics["dv_total_m_s"] == zero.metrics["dv_total_m_s"]
