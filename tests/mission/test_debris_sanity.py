"""Every generated object flies a physical orbit over its whole tracking window."""

import numpy as np
import pytest

from hybridorbit.astro.constants import R_EARTH
from hybridorbit.mission.batch_sim import EnvConfig, MissionPool
from hybridorbit.mission.scenarios import get_scenario_set


@pytest.mark.parametrize("name", ["typical", "test", "high-perturbation", "new-threat"])
def test_debris_stay_in_orbit_over_their_windows(name):
    missions = get_scenario_set(name)
    pool = MissionPool.build(missions, EnvConfig())
    for m, mission in enumerate(missions):
        for k, _ in enumerate(mission.debris):
            width = pool.eph_last[m, k] - pool.eph_first[m, k] + 1
            r = np.linalg.norm(pool.eph_states[m, k, :width, :3], axis=1)
            # Above 200 km and below 2000 km: a LEO object, not one re-entering (or blown up
            # by a re-entry in a backward propagation, as a 3 deg flight-path angle once did).
            assert np.all(r > R_EARTH + 200e3), (mission.name, k, r.min() - R_EARTH)
            assert np.all(r < R_EARTH + 2000e3), (mission.name, k, r.max() - R_EARTH)
