"""Behaviour pinned through refactors: the scenario sets and one closed-loop episode per policy.

The numbers are test mission 0, filter on, noise x1, seed 0, flown one at a time (the
sequential loop, `run_episode`), as in runs/sweep_v7 and, unchanged, in runs/sweep_v10, whose
tables docs/RESULTS.md holds; the SAC and hybrid pins are the shipped checkpoints'.
One more pin flies the coast controller behind the filter's earlier equal deviation weights
(``--filter-weights 1,1,1``) and must give sweep_v4's number: the weights are the only change
between sweep_v4 and sweep_v5 (sweep_v6 changed only the shipped hybrid, sweep_v7 only the
shipped SAC). Re-pinned once on purpose: the four
methods that fly the Lambert transfer planner (traditional, hybrid, hybrid_zero,
traditional_smc) moved by at most 9e-5 m/s (2e-6 relative) when its Nelder-Mead refinement
was replaced by the batched Newton search (`policies.classic.batched_newton`): the same optimum
to the search tolerance, found in one vectorised call per step. A change that moves
them changes every result: rerun the sweeps and update both this file and docs/RESULTS.md, on
purpose.
"""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.closedloop.parts import EpisodeSetup, run_named_episode
from hybridorbit.mission.scenarios import get_scenario_set

# set: (missions, sum of initial positions [m], sum of planned misses [m], sum of TCAs [s],
# objects)
SET_PINS = {
    "typical": (1, 6884085.340024955, 500.0, 4000.0, 1),
    "test": (20, 8070856.236905733, 11637.553393449802, 115060.0, 36),
    "high-perturbation": (20, 8071109.650301483, 11637.553393449802, 115060.0, 36),
    "new-threat": (20, -10202230.984288728, 28007.64199556831, 359870.0, 100),
}

# policy: (Delta-v [m/s], strict success, loop steps)
# Re-pinned once (issue 36): the LQR keeper (lqr, and the keeper of traditional, hybrid and
# hybrid_zero) now steers on mean elements corrected by the online J2-scale fit
# (LQRConfig.j2_ripple), and the avoidance planner judges burns on the whole corridor. On this
# nominal-J2 mission the fit stays near c = 0: Delta-v moved by 4e-6 (traditional, hybrid_zero,
# was 56.20350218282108), -3e-6 (hybrid, was 56.877641546852814) and 4e-5 (lqr, was
# 60.21724198602863), steps and success unchanged; runs/sweep_v10 predates it. Together with
# the batched transfer search (module docstring) traditional and hybrid_zero moved by 4e-6
# relative, hybrid by -3e-6, traditional_smc by 2e-6; runs/sweep_m200 is flown with both.
# Re-pinned (issue 36): the avoidance miss margin is 2.3 d_safe (was 1.15; AvoidanceConfig,
# confirmed on unseen sets): on this mission the four methods that fly the shared avoidance
# spend 1.7-2.6 m/s more and take one more step (was traditional and hybrid_zero
# 56.20373695707882, 288; hybrid 56.877490723271094, 480; traditional_smc 56.22554321959536,
# 288); runs/sweep_m200b is flown with it.
# Re-pinned (issue 36): the shipped hybrid is the obs-v4 planner hybrid-v4-s1 (was hybrid-v2-s1:
# 59.512533292528616, True, 481); runs/sweep_m200b's hybrid rows are flown with it.
EPISODE_PINS = {
    "traditional": (57.938544993499576, True, 289),
    "hybrid": (58.40109960172639, True, 289),
    "hybrid_zero": (57.938544993499576, True, 289),
    "traditional_smc": (57.91795355606532, True, 289),
    "smc": (67.94921676099524, True, 522),
    "sac": (89.22682759397301, True, 350),
    "coast": (1.3374722010259215, False, 822),
    "lqr": (60.21938816399671, True, 484),
}

EQUAL_WEIGHTS_COAST_PIN = (1.5967496393368992, False, 822)
"""sweep_v4's coast episode (filter deviation weights 1, 1, 1)."""


@pytest.mark.parametrize("name", sorted(SET_PINS))
def test_scenario_sets_are_unchanged(name: str) -> None:
    missions = get_scenario_set(name, seed=0)
    n, r_sum, miss_sum, tca_sum, n_obj = SET_PINS[name]
    assert len(missions) == n
    assert sum(float(np.sum(m.initial_state[:3])) for m in missions) == pytest.approx(
        r_sum, rel=1e-12, abs=1e-3
    )
    assert sum(d.miss_m for m in missions for d in m.debris) == pytest.approx(miss_sum, rel=1e-12)
    assert sum(d.tca_s for m in missions for d in m.debris) == pytest.approx(tca_sum, rel=1e-12)
    assert sum(len(m.debris) for m in missions) == n_obj


@pytest.mark.parametrize("method", sorted(EPISODE_PINS))
def test_one_closed_loop_episode_per_policy_is_unchanged(method: str, one_torch_thread) -> None:  # type: ignore[no-untyped-def]
    dv, success, steps = EPISODE_PINS[method]
    metrics = run_named_episode(EpisodeSetup(method=method), "test", 0).metrics
    assert metrics["steps"] == steps
    assert bool(metrics["success"]) is success
    # Stated tolerance: 1e-9 relative (the runs reproduced it bit for bit on this machine).
    assert metrics["dv_total_m_s"] == pytest.approx(dv, rel=1e-9)


def test_equal_filter_weights_reproduce_the_previous_sweep() -> None:
    dv, success, steps = EQUAL_WEIGHTS_COAST_PIN
    setup = EpisodeSetup(method="coast", filter_weights_rtn=(1.0, 1.0, 1.0))
    metrics = run_named_episode(setup, "test", 0).metrics
    assert (metrics["steps"], bool(metrics["success"])) == (steps, success)
    assert metrics["dv_total_m_s"] == pytest.approx(dv, rel=1e-9)
