"""Linear MPC (cvxpy, DPP): keeping and transfers reach their targets; solve times recorded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.constants import J2_EARTH
from hybridorbit.astro.dynamics import ForceModel
from hybridorbit.astro.elements import mean_elements
from hybridorbit.astro.maneuvers import combined_transfer_dv, edelbaum_dv
from hybridorbit.mission.tasks import Mission, Transfer
from hybridorbit.policies.base import Policy
from hybridorbit.policies.classic.mpc import MPCConfig, MPCPolicy
from tests.policies._closed_loop import DEG, mean_state, run

A0, I0 = 6878e3, 98.0
V0 = math.sqrt(3.986004418e14 / A0)


def _transfer_mission(a_t: float, i_t_deg: float, deadline: float) -> Mission:
    s0 = mean_state(A0, I0, u=1.0)
    task = Transfer(start_s=0.0, a_target_m=a_t, inc_target_rad=i_t_deg * DEG, deadline_s=deadline)
    return Mission(name="mpc-test", tasks=(task,), duration_s=deadline, initial_state=s0)


def test_problem_is_dpp_and_built_once():
    pol = MPCPolicy()
    prob, par, _ = pol.problem(A0)
    assert prob.is_dpp()
    assert set(par) == {"x0", "w", "umax"}
    assert pol.problem(A0 + 200.0)[0] is prob  # cached per km of a_ref


def test_keeping_removes_an_offset_at_about_the_ideal_dv():
    pol = MPCPolicy()
    assert isinstance(pol, Policy)
    pol.reset(None)
    da, di = 400.0, 0.004 * DEG
    pol.set_reference(A0 + da, I0 * DEG + di)
    out = run(pol.act, mean_state(A0, I0), 3 * 3600.0, dt_s=60.0, substeps=6)
    m = out["mean"][-1]
    assert abs(m[0] - (A0 + da)) < 60.0
    assert abs(m[3] - (I0 * DEG + di)) < 0.0005 * DEG
    # Impulsive cost of the two corrections combined in one node burn: tangential da v / 2a
    # and plane change v di, vector sum (the deadbands leave a little undone).
    ideal = math.hypot(da * V0 / (2 * A0), V0 * di)
    assert ideal * 0.85 < out["dv"][-1] < 1.5 * ideal
    # One solve per decision once the J2-scale fit has a quarter orbit (it holds before).
    quarter_orbit_s = 0.25 * 2 * math.pi * math.sqrt(A0**3 / 3.986004418e14)
    decision_t_s = np.asarray(out["t"]) - 60.0  # out["t"] is the end of each step
    assert len(pol.solve_times_s) == int(np.sum(decision_t_s >= quarter_orbit_s))
    assert np.median(pol.solve_times_s) < 0.25
    assert pol.last_status == "optimal"


def test_small_transfer_reaches_target_by_deadline():
    a_t, i_t = A0 + 40e3, I0 + 0.1
    deadline = 3.0 * 5677.0
    pol = MPCPolicy()
    pol.reset(_transfer_mission(a_t, i_t, deadline))
    out = run(pol.act, mean_state(A0, I0, u=1.0), deadline, dt_s=60.0, substeps=6)
    m = out["mean"][-1]
    assert abs(m[0] - a_t) < 1000.0
    assert math.hypot(m[1], m[2]) < 1e-3
    assert abs(m[3] - i_t * DEG) < 0.01 * DEG
    bound = float(combined_transfer_dv(A0, I0 * DEG, a_t, i_t * DEG)[0])
    assert bound < out["dv"][-1] < 1.2 * bound


@pytest.mark.slow
def test_paper_transfer_reaches_target_below_edelbaum():
    a_t, i_t = 7078e3, 98.5
    deadline = 5.0 * 5677.0 - 3500.0
    pol = MPCPolicy()
    pol.reset(_transfer_mission(a_t, i_t, deadline))
    out = run(pol.act, mean_state(A0, I0, u=1.0), deadline)
    m = out["mean"][-1]
    assert abs(m[0] - a_t) < 1000.0
    assert math.hypot(m[1], m[2]) < 1e-3
    assert abs(m[3] - i_t * DEG) < 0.01 * DEG
    assert out["dv"][-1] < float(edelbaum_dv(A0, I0 * DEG, a_t, i_t * DEG))


def test_bad_config_errors():
    with pytest.raises(ValueError, match="horizon"):
        MPCConfig(horizon=1)
    with pytest.raises(ValueError, match="solver"):
        MPCConfig(solver="SCS")
    with pytest.raises(ValueError, match="step_s"):
        MPCConfig(step_s=-5.0)
    with pytest.raises(ValueError, match="j2_ripple"):
        MPCConfig(j2_ripple=True)  # type: ignore[arg-type]


@pytest.mark.parametrize("fit_j2", [True, False])
def test_keeping_under_a_larger_j2_stays_in_the_corridor_only_with_the_j2_fit(fit_j2):
    # Truth J2 x 1.2 (the high-perturbation set): the nominal mean a ripples by +-1.9 km, and
    # the unfitted MPC chases it out of the 1 km corridor at ~30x the fuel. Judged on the mean a
    # of the truth's own J2. Start at u = 45 deg, where the short-period a term is zero, so both
    # models agree on the initial mean a.
    cfg = MPCConfig() if fit_j2 else MPCConfig(j2_ripple=None)
    pol = MPCPolicy(cfg)
    pol.reset(None)
    pol.set_reference(A0, I0 * DEG)
    truth = ForceModel(j2_scale=1.2)
    s0 = mean_state(A0, I0, u=math.pi / 4)
    out = run(pol.act, s0, 3 * 5677.0, dt_s=60.0, substeps=6, force_model=truth)
    states = out["state"]
    true_mean_a = mean_elements(states[:, :3], states[:, 3:6], j2=1.2 * J2_EARTH)[:, 0]
    worst_m = float(np.max(np.abs(true_mean_a - A0)))
    if fit_j2:
        assert worst_m < 0.5e3 and out["dv"][-1] < 3.0
        assert pol._ripple is not None and pol._ripple.scale_error == pytest.approx(0.2, abs=0.01)
    else:
        assert worst_m > 1e3 and out["dv"][-1] > 20.0
