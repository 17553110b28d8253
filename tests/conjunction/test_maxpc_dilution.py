"""Dilution maximum Pc against its closed form (Alfano 2005, small-disc limit).

For an isotropic projected covariance s^2 I and a miss d >> R, Pc(s) ~ R^2/(2 s^2) exp(-d^2/(2 s^2))
peaks at s^2 = d^2 / 2 with Pc_max = R^2 / (e d^2) (Alfano 2005, eq. 8, "Relating position
uncertainty to maximum conjunction probability", J. Astronaut. Sci. 53(2)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.conjunction import collision_probability


def test_dilution_maximum_matches_closed_form() -> None:
    r1 = np.array([7.0e6, 0.0, 0.0])
    v1 = np.array([0.0, 7.5e3, 0.0])
    d, hbr = 1000.0, 5.0
    r2 = r1 + np.array([d, 0.0, 0.0])
    v2 = np.array([0.0, 0.0, 7.5e3])
    cov = np.diag([100.0**2, 100.0**2, 100.0**2, 1e-2, 1e-2, 1e-2])
    res = collision_probability(r1, v1, cov, r2, v2, cov, hbr, "maxpc_dilution")
    assert res.method == "maxpc_dilution"
    assert res.pc == pytest.approx(hbr**2 / (math.e * d**2), rel=2e-3)
    # Combined sigma 100 sqrt(2) m scaled by k reaches d / sqrt(2): k = d / 200.
    assert "k=5" in res.detail
