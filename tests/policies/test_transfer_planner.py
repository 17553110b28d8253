"""Lambert transfer planner: impulsive optimum vs the textbook bound; finite-burn execution."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.maneuvers import combined_transfer_dv, edelbaum_dv, hohmann_dv
from hybridorbit.policies.base import Policy
from hybridorbit.policies.classic.lqr import LQRStationKeeper
from hybridorbit.policies.classic.transfer_planner import (
    LambertTransferPolicy,
    TransferExecutor,
    TransferPlannerConfig,
    plan_transfer,
)
from tests.policies._closed_loop import DEG, mean_state, run

A0, I0 = 6878e3, 98.0
AT, IT = 7078e3, 98.5


def test_paper_transfer_plan_within_2_percent_of_optimal_split_bound():
    state = mean_state(A0, I0, u=1.0)
    plan = plan_transfer(state, 0.0, AT, IT * DEG, 0.0, 20000.0)
    bound = float(combined_transfer_dv(A0, I0 * DEG, AT, IT * DEG)[0])
    assert abs(bound - 126.8) < 0.05  # the paper's figure (docs/ARCHITECTURE.md)
    assert plan.dv_total >= bound * (1 - 1e-3)  # cannot beat the impulsive optimum
    assert plan.dv_total < 1.02 * bound
    # The split lands near the bound's: the second (slower) burn turns more of the plane.
    assert 0.3 * plan.dv_total < plan.dv1 < 0.7 * plan.dv_total
    assert 0.4 < plan.dv1 / (plan.dv1 + plan.dv2) < 0.6
    # Burns about half a transfer orbit apart.
    t_half = math.pi * math.sqrt(((A0 + AT) / 2) ** 3 / 3.986004418e14)
    assert abs((plan.t2_s - plan.t1_s) - t_half) < 0.1 * t_half


def test_coplanar_plan_matches_hohmann():
    state = mean_state(A0, I0, u=2.0)
    plan = plan_transfer(state, 0.0, AT, I0 * DEG, 0.0, 8000.0)
    dv1, dv2, _ = hohmann_dv(A0, AT)
    assert plan.dv_total == pytest.approx(float(dv1 + dv2), rel=5e-3)


@pytest.mark.parametrize("case", ["paper"])
def test_finite_burn_execution_reaches_target_within_tolerance(case):
    pol = LambertTransferPolicy(AT, IT * DEG, t_start=0.0, t_deadline=25000.0)
    assert isinstance(pol, Policy)
    pol.reset(None)
    duration = 16000.0
    out = run(pol.act, mean_state(A0, I0, u=1.0), duration)
    assert pol.executor is not None and pol.executor.phase == "done"
    m = out["mean"][-1]
    assert abs(m[0] - AT) < 1000.0
    assert math.hypot(m[1], m[2]) < 1e-3
    assert abs(m[3] - IT * DEG) < 0.01 * DEG
    # Finite burns of 20 N cost more than the impulses but must beat continuous thrust.
    dv = out["dv"][-1]
    assert pol.plan is not None and dv > pol.plan.dv_total
    assert dv < float(edelbaum_dv(A0, I0 * DEG, AT, IT * DEG))


def test_two_passes_per_impulse_cut_the_finite_burn_loss():
    state = mean_state(A0, I0, u=1.0)
    plan = plan_transfer(state, 0.0, AT, IT * DEG, 600.0, 8000.0)
    dvs = {}
    for passes in (1, 2):
        ex = TransferExecutor(plan, passes=passes)
        keeper = LQRStationKeeper()
        keeper.reset(None)
        keeper.set_reference(AT, IT * DEG)

        def act(est, ex=ex, keeper=keeper):
            acc = ex.step(est)
            if acc is None:
                acc = keeper.accel_command(est)
            return np.clip(acc * est.state[6] / 20.0, -1.0, 1.0)

        out = run(act, state, 24000.0, dt_s=60.0, substeps=6)
        m = out["mean"][-1]
        assert ex.phase == "done"
        assert abs(m[0] - AT) < 1000.0 and math.hypot(m[1], m[2]) < 1e-3
        assert abs(m[3] - IT * DEG) < 0.01 * DEG
        dvs[passes] = out["dv"][-1]
    # Arcs half as long: the loss over the impulsive plan shrinks several-fold.
    assert dvs[2] < dvs[1]
    assert (dvs[2] - plan.dv_total) < 0.5 * (dvs[1] - plan.dv_total)


def test_descent_with_plane_change_is_flown_too():
    # A lowering transfer (test-set geometry): burns at the apses of a descending arc.
    a0, i0, a_t, i_t = 6854e3, 61.36, 6790e3, 61.62
    pol = LambertTransferPolicy(a_t, i_t * DEG, t_start=0.0, t_deadline=25000.0)
    pol.reset(None)
    out = run(pol.act, mean_state(a0, i0, u=1.0), 14000.0, dt_s=60.0, substeps=6)
    m = out["mean"][-1]
    assert pol.executor is not None and pol.executor.phase == "done"
    assert abs(m[0] - a_t) < 1000.0
    assert math.hypot(m[1], m[2]) < 1e-3
    assert abs(m[3] - i_t * DEG) < 0.01 * DEG
    bound = float(combined_transfer_dv(a0, i0 * DEG, a_t, i_t * DEG)[0])
    assert bound < out["dv"][-1] < 1.1 * bound


def test_bad_input_errors():
    state = mean_state(A0, I0)
    with pytest.raises(ValueError, match="a_target"):
        plan_transfer(state, 0.0, 1e6, IT * DEG, 0.0, 1000.0)
    with pytest.raises(ValueError, match="inc_target"):
        plan_transfer(state, 0.0, AT, 4.0, 0.0, 1000.0)
    with pytest.raises(ValueError, match="t_earliest"):
        plan_transfer(state, 100.0, AT, IT * DEG, 0.0, 1000.0)
    with pytest.raises(ValueError, match="estimate_state"):
        plan_transfer(np.full(7, np.nan), 0.0, AT, IT * DEG, 0.0, 1000.0)
    with pytest.raises(ValueError, match="tof_min_frac"):
        TransferPlannerConfig(tof_min_frac=0.8, tof_max_frac=0.5)


def _nelder_mead_cost(state, a_t, inc_t, t_lo, t_hi):
    """The least cost scipy's Nelder-Mead finds from the same grid point (the reference)."""
    from scipy.optimize import minimize

    from hybridorbit.astro.elements import mean_elements
    from hybridorbit.policies.classic.transfer_planner import _cost_grid

    coarse = plan_transfer(state, 0.0, a_t, inc_t, t_lo, t_hi, TransferPlannerConfig(refine=False))
    mean0 = mean_elements(state[:3], state[3:6])
    period = 2 * math.pi * math.sqrt(mean0[0] ** 3 / 3.986004418e14)
    scale = np.array([period / 20.0, period / 20.0, 0.1])
    x0 = np.array([coarse.t1_s, coarse.t2_s - coarse.t1_s, math.nan])
    # theta of the coarse plan: recover it by scanning the grid the planner used.
    cfg = TransferPlannerConfig()
    half = math.radians(cfg.theta_half_deg)
    thetas = math.pi + np.linspace(-half, half, cfg.n_theta)
    c = [_cost_grid(mean0, 0.0, x0[:1], x0[1:2], np.array([th]), a_t, inc_t)[0][0] for th in thetas]
    x0[2] = thetas[int(np.argmin(c))]

    def f(z):
        x = x0 + z * scale
        if not (t_lo <= x[0] <= t_hi) or x[1] <= 0:
            return 1e9
        return float(_cost_grid(mean0, 0.0, x[0:1], x[1:2], x[2:3], a_t, inc_t)[0][0])

    res = minimize(f, np.zeros(3), method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6})
    return min(float(res.fun), coarse.dv_total)


@pytest.mark.parametrize("seed", range(10))
def test_batched_refinement_matches_nelder_mead(seed):
    """The batched Newton search ends within 0.05 % of scipy's Nelder-Mead from the same grid
    point (what it replaced), or below it, on random raise/lower transfers with plane changes
    up to 1 deg."""
    rng = np.random.default_rng(seed)
    a0 = rng.uniform(6778e3, 7178e3)
    i0 = rng.uniform(40.0, 100.0)
    a_t = a0 + rng.choice([-1, 1]) * rng.uniform(30e3, 250e3)
    i_t = i0 + rng.uniform(-1.0, 1.0)
    state = mean_state(a0, i0, u=rng.uniform(0, 2 * math.pi))
    plan = plan_transfer(state, 0.0, a_t, i_t * DEG, 600.0, 12000.0)
    reference = _nelder_mead_cost(state, a_t, i_t * DEG, 600.0, 12000.0)
    assert plan.dv_total <= reference * (1 + 5e-4)
    bound = float(combined_transfer_dv(a0, i0 * DEG, a_t, i_t * DEG)[0])
    assert plan.dv_total >= bound * (1 - 1e-3)
