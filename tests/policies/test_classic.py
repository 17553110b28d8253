"""Classic mission controllers in the real closed loop (perfect navigation, no safety filter)."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.closedloop.loop import LoopConfig, run_episode
from hybridorbit.closedloop.registry import build_policy
from hybridorbit.estimation.navigator import PerfectNavigator
from hybridorbit.estimation.sensors import DebrisTracker, GnssSensor, SensorConfig
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.policies.base import Policy
from hybridorbit.policies.classic.pulse import OptimisedClassicPolicy, TraditionalPulsePolicy


class _PassThrough:
    """Null safety filter (the safety package is tested elsewhere)."""

    def filter(self, u, r, v, mass, obstacles=None, **kw):
        return np.asarray(u), None


def _episode(policy, mission):
    sc = SensorConfig.perfect()
    cfg = LoopConfig(initial_position_sigma_m=0.0, initial_velocity_sigma_m_s=0.0)
    return run_episode(
        mission,
        policy,
        PerfectNavigator(),
        _PassThrough(),
        GnssSensor(sc),
        DebrisTracker(sc),
        np.random.default_rng(0),
        cfg,
    )


@pytest.fixture(scope="module")
def typical():
    return get_scenario_set("typical")[0]


@pytest.fixture(scope="module")
def results(typical):
    return {
        name: _episode(cls(), typical)
        for name, cls in (
            ("traditional", TraditionalPulsePolicy),
            ("classic", OptimisedClassicPolicy),
        )
    }


@pytest.mark.parametrize("name", ["traditional", "classic"])
def test_typical_mission_completed_safely_near_the_bound(results, name):
    m = results[name].metrics
    assert m["success"] and m["transfer_done"]
    assert m["keepout_violations"] == 0
    assert not m["left_corridor"]
    # The finite-burn losses of 20 N burns are real, but small against the impulsive floor
    # (and below the continuous-thrust Edelbaum figure, 149.9 m/s).
    assert 1.0 < m["dv_ratio_to_bound"] < 1.1
    assert m["dv_total_m_s"] < 149.9
    # The avoidance manoeuvre was triggered and its Pc recorded.
    assert m["trigger_pc"] is not None and np.isfinite(m["trigger_pc"])


def test_timeline_aware_variant_saves_fuel(results):
    trad = results["traditional"].metrics["dv_total_m_s"]
    classic = results["classic"].metrics["dv_total_m_s"]
    # Two passes per impulse (the deadline allows them) shorten the burn arcs.
    assert classic < trad - 2.0
    assert results["classic"].metrics["dv_ratio_to_bound"] < 1.03


def test_names_protocol_and_factories():
    for name, cls in (("traditional", TraditionalPulsePolicy), ("classic", OptimisedClassicPolicy)):
        pol = build_policy(name)
        assert isinstance(pol, cls) and isinstance(pol, Policy) and pol.name == name


def test_without_mission_it_keeps_the_initial_orbit(typical):
    pol = OptimisedClassicPolicy()
    pol.reset(None)
    from hybridorbit.mission.estimate import NavigationEstimate

    est = NavigationEstimate(t_s=0.0, state=typical.initial_state, covariance=np.eye(6))
    cmd = pol.act(est)
    assert cmd.shape == (3,) and np.all(np.abs(cmd) <= 1.0)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="coast_fraction"):
        OptimisedClassicPolicy(coast_fraction=2.0)
    with pytest.raises(ValueError, match="plan_delay_s"):
        TraditionalPulsePolicy(plan_delay_s=-1.0)
    pol = TraditionalPulsePolicy()
    pol.reset(None)
    from hybridorbit.mission.estimate import NavigationEstimate

    with pytest.raises(ValueError, match=r"estimate\.state"):
        pol.act(NavigationEstimate(t_s=0.0, state=np.zeros(6), covariance=np.eye(6)))
