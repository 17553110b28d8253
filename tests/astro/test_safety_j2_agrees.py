"""hybridorbit.safety.barriers keeps its own small point-mass + J2 RK4 (the safety package stands
alone,
without hybridorbit): its closest-approach search must agree with astro's propagator."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate, state_derivative
from hybridorbit.safety.barriers import _accel_j2, propagated_closest_approach

GRAVITY_ONLY = ForceModel(drag=False)


def test_safety_j2_acceleration_equals_astro_kernel() -> None:
    rng = np.random.default_rng(23)
    r = rng.normal(size=(100, 3))
    r *= rng.uniform(R_EARTH + 200e3, R_EARTH + 2000e3, (100, 1)) / np.linalg.norm(
        r, axis=1, keepdims=True
    )
    states = np.concatenate([r, np.zeros((100, 3)), np.full((100, 1), 500.0)], axis=1)
    astro = state_derivative(states, np.zeros(3), GRAVITY_ONLY, Spacecraft())[:, 3:6]
    safety = _accel_j2(r, MU_EARTH, J2_EARTH, R_EARTH)
    scale = np.linalg.norm(astro, axis=1, keepdims=True)
    np.testing.assert_allclose((safety - astro) / scale, 0.0, atol=1e-15)


def _backwards(states: np.ndarray, span_s: float) -> np.ndarray:
    """States ``span_s`` earlier under astro's gravity (conservative: flip v, fly, flip v)."""
    flipped = states * np.array([1, 1, 1, -1, -1, -1, 1.0])
    earlier = propagate(flipped, None, span_s, round(span_s / 10.0), GRAVITY_ONLY, Spacecraft())
    return earlier * np.array([1, 1, 1, -1, -1, -1, 1.0])


def test_safety_j2_closest_approach_agrees_with_astro_propagation() -> None:
    """A crossing built backwards 1800 s from its closest approach with astro's RK4 (10 s
    steps): safety's own RK4 (30 s steps) finds the same time (1 ms) and miss (1 mm; measured
    2e-5 s and 7e-5 m)."""
    r_tca = np.array([6878e3, 0.0, 0.0])
    speed = np.sqrt(MU_EARTH / 6878e3)
    v_sc = np.array([0.0, speed * np.cos(0.3), speed * np.sin(0.3)])
    v_deb = np.array([0.0, v_sc[1], -v_sc[2]])  # crossing plane: ~4.5 km/s relative
    v_rel = v_deb - v_sc
    miss = np.array([0.0, 300.0, 600.0])
    miss -= (miss @ v_rel) / (v_rel @ v_rel) * v_rel
    at_tca = np.array([[*r_tca, *v_sc, 500.0], [*(r_tca + miss), *v_deb, 500.0]])
    sc, deb = _backwards(at_tca, 1800.0)
    t_go, got_miss = propagated_closest_approach(
        sc[:3], sc[3:6], (deb[:3] - sc[:3])[None], (deb[3:6] - sc[3:6])[None],
        6000.0, 30.0, MU_EARTH, J2_EARTH, R_EARTH, wait_for_approach=True,
    )  # fmt: skip
    assert t_go[0] == pytest.approx(1800.0, abs=1e-3)
    np.testing.assert_allclose(got_miss[0], miss, atol=1e-3)
