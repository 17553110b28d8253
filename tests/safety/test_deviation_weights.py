"""The filter's deviation weights: the weighted projection onto one barrier half-space.

With one active barrier row g . a >= b and no box or slack active, the minimiser of
sum_i w_i (a_i - a_nom_i)^2 is a_nom + lambda W^-1 g (the Lagrange condition), so the weighted
deviation w * (a - a_nom) is parallel to the unweighted filter's deviation (which is along g)
and the barrier value g . a is the same for both. Instances: one crossing conjunction under its
miss requirement, half an orbit to a few minutes ahead, the shipped weights (1, 10, 1).
"""

import numpy as np
import pytest

from hybridorbit.closedloop.parts import AVOIDANCE_WEIGHTS_RTN
from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig

MU = 3.986004418e14
R_ORBIT_M = 6378137.0 + 500e3


def _crossing(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    r = np.array([R_ORBIT_M, 0.0, 0.0])
    v = np.array([0.0, np.sqrt(MU / R_ORBIT_M), 0.0])
    nu = rng.normal(size=3)
    nu *= rng.uniform(200.0, 1500.0) / np.linalg.norm(nu)
    miss = np.cross(nu, rng.normal(size=3))
    miss *= rng.uniform(300.0, 900.0) / np.linalg.norm(miss)
    pos = (miss - nu * rng.uniform(200.0, 2500.0))[None, :]
    return r, v, pos, nu[None, :]


def _filters(weights: tuple[float, float, float]) -> tuple[CBFSafetyFilter, CBFSafetyFilter]:
    return (
        CBFSafetyFilter(SafetyConfig(dt_s=30.0, deviation_weights_rtn=weights)),
        CBFSafetyFilter(SafetyConfig(dt_s=30.0)),
    )


def test_weighted_deviation_is_the_weighted_projection() -> None:
    rng = np.random.default_rng(11)
    w = np.asarray(AVOIDANCE_WEIGHTS_RTN)
    weighted, plain = _filters(AVOIDANCE_WEIGHTS_RTN)
    checked = 0
    for _ in range(200):
        r, v, pos, vel = _crossing(rng)
        obstacles = Obstacles(pos, vel, np.zeros(1))
        u = rng.uniform(-0.2, 0.2, 3)
        a_w, rec_w = weighted.filter(u, r, v, 500.0, obstacles)
        a_1, rec_1 = plain.filter(u, r, v, 500.0, obstacles)
        interior = np.all(np.abs(a_w) < 0.999) and np.all(np.abs(a_1) < 0.999)
        if rec_1.status == "nominal_safe" or rec_w.relaxed or rec_1.relaxed or not interior:
            continue
        checked += 1
        d_w, d_1 = w * (a_w - u), a_1 - u
        cos = d_w @ d_1 / (np.linalg.norm(d_w) * np.linalg.norm(d_1))
        assert cos == pytest.approx(1.0, abs=1e-5)
        # the same active row: g is along d_1, and g . a is the bound for both commands
        g = d_1 / np.linalg.norm(d_1)
        assert g @ a_w == pytest.approx(g @ a_1, abs=1e-5)
        # the weighted push spends less on the costly axis: |T| shrinks, |R| + |N| grows
        assert abs(a_w[1] - u[1]) <= abs(a_1[1] - u[1]) + 1e-9
    assert checked >= 50


def test_along_track_weight_moves_the_push_off_the_along_track_axis() -> None:
    rng = np.random.default_rng(3)
    weighted, plain = _filters(AVOIDANCE_WEIGHTS_RTN)
    share_w, share_1 = [], []
    for _ in range(200):
        r, v, pos, vel = _crossing(rng)
        obstacles = Obstacles(pos, vel, np.zeros(1))
        u = np.zeros(3)
        a_w, rec = weighted.filter(u, r, v, 500.0, obstacles)
        a_1, _ = plain.filter(u, r, v, 500.0, obstacles)
        if rec.status == "nominal_safe":
            continue
        share_w.append(abs(a_w[1]) / np.abs(a_w).sum())
        share_1.append(abs(a_1[1]) / np.abs(a_1).sum())
    assert len(share_w) >= 50
    assert np.median(share_w) < 0.5 * np.median(share_1)
