"""The avoidance planner keeps the corridor: the tiered burn rule on random geometries, the
Gauss impulse model against the mean-element theory, and a high-perturbation mission that left
the corridor before the rule and the keeper's J2-scale fit and keeps it now."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.elements import mean_elements, mean_to_rv
from hybridorbit.mission.tasks import Maintain, Transfer
from hybridorbit.policies.classic.avoidance import (
    _DIR,
    Corridor,
    _impulse_costs,
    corridor_use_after,
    element_sigmas,
    impulse_element_change,
)

A0 = 6_878_137.0
DIRS = np.stack([_DIR[d] for d in ("+T", "-T", "+R", "-R", "+N", "-N")])
MAGS = np.geomspace(1e-3, 10.0, 60)


@settings(max_examples=200, deadline=None)
@given(
    da_now=st.floats(-1500.0, 1500.0),
    di_now=st.floats(-2.5e-4, 2.5e-4),
    ex=st.floats(-1.2e-3, 1.2e-3),
    half_a=st.floats(300.0, 2000.0),
    u0=st.floats(0.0, 2 * math.pi),
    sigma_a=st.floats(0.0, 200.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_no_burn_leaves_the_corridor_further_while_one_exists_that_does_not(
    da_now: float,
    di_now: float,
    ex: float,
    half_a: float,
    u0: float,
    sigma_a: float,
    seed: int,
) -> None:
    rng = np.random.default_rng(seed)
    inc_ref = math.radians(97.4)
    corridor = Corridor(A0, half_a, inc_ref, math.radians(0.01), 0.0, 1e-3)
    now = np.array([A0 + da_now, ex, 0.0, inc_ref + di_now])
    n = math.sqrt(MU_EARTH / A0**3)
    lead = np.sort(rng.uniform(0.0, 3000.0, 7))
    d_elem = impulse_element_change(n, math.sqrt(MU_EARTH / A0), u0 + n * lead, DIRS, MAGS)
    margin = np.broadcast_to(np.array([sigma_a, 0.0, 0.0]), (*d_elem.shape[:-1], 3))
    use, use_m, use_now = corridor_use_after(now, corridor, d_elem, margin)
    # Which magnitude first restores safety, per (time, direction): random, some never.
    first = rng.integers(-1, MAGS.size, size=(lead.size, DIRS.shape[0]))
    cost = _impulse_costs(first, use, use_m, use_now, MAGS)
    has = first >= 0
    if not has.any():
        assert not np.isfinite(cost).any()
        return
    b, d = np.unravel_index(int(np.argmin(cost)), cost.shape)
    assert has[b, d] and np.isfinite(cost[b, d])
    pick = (b, d, first[b, d])
    u_all = np.where(has, np.take_along_axis(use, np.maximum(first, 0)[..., None], 2)[..., 0], 9)
    um_all = np.take_along_axis(use_m, np.maximum(first, 0)[..., None], 2)[..., 0]
    if np.any(has & (um_all <= 1.0)):
        assert use_m[pick] <= 1.0  # inside with the margins whenever any candidate is
    elif np.any(u_all <= max(1.0, use_now)):
        assert use[pick] <= max(1.0, use_now)  # never further out than now while one is not
    else:
        assert use[pick] <= np.min(u_all) + 1e-9  # else the least exit


@pytest.mark.parametrize("direction", ["+T", "-R", "+N"])
def test_impulse_element_change_matches_the_mean_element_theory(direction: str) -> None:
    # A 0.5 m/s impulse at u = 30 deg on a near-circular orbit: a, e-vector and i change as the
    # first-order mean elements of the state before and after say (within 3 %).
    mean0 = np.array([A0, 0.0, 0.0, math.radians(97.4), 0.3, math.radians(30.0)])
    r, v = mean_to_rv(mean0)
    basis = np.stack([r / np.linalg.norm(r), np.zeros(3), np.cross(r, v)])
    basis[2] /= np.linalg.norm(basis[2])
    basis[1] = np.cross(basis[2], basis[0])
    dv = 0.5 * _DIR[direction]
    before = mean_elements(r, v)
    after = mean_elements(r, v + basis.T @ dv)
    want = (after - before)[:4]
    n = math.sqrt(MU_EARTH / before[0] ** 3)
    speed = float(np.linalg.norm(v))
    got = impulse_element_change(
        n, speed, np.array([before[5]]), _DIR[direction][None], np.array([0.5])
    )
    got = got[0, 0, 0]
    # atol: the theory's own second-order terms (a few m of a, 1e-7 of e, J2 coupling of i).
    atol = np.array([5.0, 2e-7, 2e-7, 3e-8])
    assert np.all(np.abs(got - want) <= atol + 0.03 * np.abs(want)), (got, want)


def test_corridor_of_the_tasks() -> None:
    keep = Maintain(0.0, A0, 1.7, da_corridor_m=900.0, di_corridor_rad=1e-4)
    c = Corridor.of_task(keep)
    assert c is not None and (c.a_ref_m, c.da_m, c.inc_ref_rad, c.di_rad) == (A0, 900.0, 1.7, 1e-4)
    assert c.de == 1e-3
    tr = Transfer(0.0, A0 + 5e4, 1.7, 9e3, tol_a_m=500.0)
    c2 = Corridor.of_task(tr)
    assert c2 is not None and (c2.a_ref_m, c2.da_m, c2.de) == (A0 + 5e4, 500.0, 1e-3)
    assert Corridor.of_task(None) is None


def test_element_sigmas_follow_the_covariance() -> None:
    r, v = mean_to_rv(np.array([A0, 0.0, 0.0, 1.7, 0.0, 0.0]))
    state = np.concatenate([r, v])
    cov = np.diag([25.0] * 3 + [0.02**2] * 3)
    sig = element_sigmas(state, cov)
    # sigma_a ~ sqrt((2 a^2 / r^2)^2 sigma_r^2 + (2 a^2 v / mu)^2 sigma_v^2) ~ 2*5 (+) 1760*0.02
    assert sig[0] == pytest.approx(
        math.hypot(10.0, 2 * A0**2 * np.linalg.norm(v) / MU_EARTH * 0.02), rel=0.05
    )
    assert np.all(element_sigmas(state, 4 * cov) == pytest.approx(2 * sig))


@pytest.mark.parametrize("method", ["hybrid_zero", "traditional"])
def test_high_perturbation_mission_keeps_the_corridor(method: str) -> None:
    """high-perturbation-200 #8 left the corridor at t = 810 s under both (runs/sweep_200 for
    hybrid_zero; commit 6ee6bb4 for both): the first avoidance burn (-T 0.39 m/s, -700 m of
    mean a) was judged on a mean a the nominal J2 put ~1.2 km high; it now keeps it, for no
    more Delta-v than the failing flight's 69.80 m/s (+1 %). Flown at the miss margin of then
    (1.15 d_safe): at today's 2.3 this mission is one of the few the wider margin loses (its
    larger burn has no candidate inside the corridor; benchmarks/RESULTS.md)."""
    from dataclasses import replace

    from hybridorbit.closedloop.loop import LoopConfig, run_episodes
    from hybridorbit.closedloop.parts import EpisodeSetup, _missions, build_parts, episode_seed
    from hybridorbit.estimation import BatchNavigator, NavigatorConfig

    setup = EpisodeSetup(method=method)
    (mission,) = _missions(setup, "high-perturbation-200", [8], ())
    parts = build_parts(setup, mission)
    policy = parts.policy
    policy.avoider.config = replace(policy.avoider.config, miss_margin=1.15)
    if hasattr(policy, "_base_margin"):  # the hybrid resets the margin from it each decision
        policy._base_margin = 1.15
    (res,) = run_episodes(
        [mission],
        [parts],
        [episode_seed(setup, "high-perturbation-200", 8)],
        LoopConfig(),
        batch_navigator=BatchNavigator(1, NavigatorConfig()),
    )
    m = res.metrics
    assert not m["left_corridor"] and m["success"], m["first_break"]
    assert m["dv_total_m_s"] < 1.01 * 69.80
