"""Behaviour pinned through refactors: the scenario sets and one closed-loop episode per policy.

The numbers are what the tables in docs/RESULTS.md were computed from (runs/sweep_v4: test
mission 0, filter on, noise x1, seed 0). The non-SAC pins are sweep_v2's: sweep_v3's and
sweep_v4's worker processes reproduced them to 1e-12 relative, and this test, in one process,
bit for bit; the SAC pin is the shipped v9-s1's. A
change that moves them changes every result: rerun the sweeps and update both this file and
docs/RESULTS.md, on purpose.
"""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.experiment import EpisodeSetup, run_named_episode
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
EPISODE_PINS = {
    "traditional": (56.20350218280383, True, 288),
    "hybrid": (56.80691239304788, True, 288),
    "hybrid_zero": (56.20350218280383, True, 288),
    "traditional_smc": (56.22545671478459, True, 288),
    "smc": (69.37896210173356, False, 522),
    "sac": (91.36979613315908, True, 776),
    "coast": (1.5967496393368992, False, 822),
    "lqr": (61.47238982605529, False, 485),
}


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
