"""`batched_newton.newton_search` on problems with known minima."""

import numpy as np
import pytest

from hybridorbit.policies.classic.batched_newton import newton_search


def _rosenbrock(z: np.ndarray) -> np.ndarray:
    """3-D Rosenbrock, minimum 0 at (1, 1, 1) (Rosenbrock 1960)."""
    return np.sum(100.0 * (z[:, 1:] - z[:, :-1] ** 2) ** 2 + (1.0 - z[:, :-1]) ** 2, axis=1)


def test_rosenbrock_valley_reaches_the_known_minimum() -> None:
    calls = []

    def cost(z: np.ndarray) -> np.ndarray:
        calls.append(len(z))
        return _rosenbrock(z)

    starts = np.array([[-1.2, 1.0, 1.0], [0.0, 0.0, 0.0]])
    z, f = newton_search(cost, starts, -5.0 * np.ones(3), 5.0 * np.ones(3), max_iter=200,
                         f_tol=1e-12, h_min=1e-6)  # fmt: skip
    np.testing.assert_allclose(z, np.ones(3), atol=2e-3)
    assert f < 1e-5
    assert max(calls) > 1  # every start in one call, not one point per call


def test_bound_constrained_quadratic_lands_on_the_kkt_point() -> None:
    """min |z - c|^2 over the box [0, 1]^3 with c outside: the projection of c (KKT)."""
    c = np.array([1.7, 0.4, -0.6])

    def cost(z: np.ndarray) -> np.ndarray:
        return np.sum((z - c) ** 2, axis=1)

    z, f = newton_search(cost, np.full((1, 3), 0.5), np.zeros(3), np.ones(3))
    np.testing.assert_allclose(z, np.clip(c, 0.0, 1.0), atol=1e-9)
    assert f == pytest.approx(float(np.sum((np.clip(c, 0, 1) - c) ** 2)))


def test_infeasible_points_are_avoided() -> None:
    """inf outside the disc |z| <= 1 (a feasibility region the box does not know)."""

    def cost(z: np.ndarray) -> np.ndarray:
        f = np.sum((z - np.array([2.0, 0.0])) ** 2, axis=1)
        return np.where(np.sum(z**2, axis=1) <= 1.0, f, np.inf)

    z, _ = newton_search(cost, np.zeros((1, 2)), -3 * np.ones(2), 3 * np.ones(2), h_min=1e-6)
    assert np.sum(z**2) <= 1.0
    np.testing.assert_allclose(z, [1.0, 0.0], atol=1e-3)
