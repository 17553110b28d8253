"""ECI <-> RTN rotations: orthonormal, right-handed; R along r, N along h, T along v if circular."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hybridorbit.astro.elements import coe_to_rv
from hybridorbit.astro.frames import eci_to_rtn, relative_state_rtn, rtn_basis, rtn_to_eci


def _random_states(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(n, 3)) * 7e6
    v = rng.normal(size=(n, 3)) * 7e3
    return r, v


def test_basis_is_orthonormal_and_right_handed() -> None:
    r, v = _random_states(500)
    c = rtn_basis(r, v)
    assert c.shape == (500, 3, 3)
    np.testing.assert_allclose(
        c @ np.swapaxes(c, -1, -2), np.broadcast_to(np.eye(3), c.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(c), 1.0, atol=1e-14)


def test_axes_mean_radial_transverse_normal() -> None:
    r, v = _random_states(200, seed=1)
    c = rtn_basis(r, v)
    r_hat, t_hat, n_hat = c[:, 0], c[:, 1], c[:, 2]
    np.testing.assert_allclose(r_hat, r / np.linalg.norm(r, axis=1, keepdims=True), atol=1e-15)
    h = np.cross(r, v)
    np.testing.assert_allclose(n_hat, h / np.linalg.norm(h, axis=1, keepdims=True), atol=1e-15)
    # T lies in the orbit plane, ahead of r: the velocity has a positive T component.
    assert np.all(np.einsum("ij,ij->i", t_hat, v) > 0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t_hat, r), 0.0, atol=1e-8)


def test_circular_velocity_is_purely_transverse() -> None:
    # Circular orbit: v = |v| T exactly; in RTN it reads (0, |v|, 0).
    coe = np.array([[7e6, 0.0, 1.2, 0.4, 0.0, u] for u in np.linspace(0, 6, 13)])
    r, v = coe_to_rv(coe)
    v_rtn = eci_to_rtn(r, v, v)
    np.testing.assert_allclose(v_rtn[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(v_rtn[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(v_rtn[:, 1], np.linalg.norm(v, axis=1), rtol=1e-14)
    # and the position is purely radial
    r_rtn = eci_to_rtn(r, v, r)
    np.testing.assert_allclose(r_rtn[:, 0], np.linalg.norm(r, axis=1), rtol=1e-14)
    np.testing.assert_allclose(r_rtn[:, 1:], 0.0, atol=1e-7)


def test_equatorial_prograde_frame_is_known() -> None:
    # r along x, v along y: R = x, T = y, N = z.
    c = rtn_basis(np.array([7e6, 0.0, 0.0]), np.array([0.0, 7.5e3, 0.0]))
    np.testing.assert_allclose(c, np.eye(3), atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_eci_rtn_round_trip(seed: int) -> None:
    r, v = _random_states(8, seed)
    x = np.random.default_rng(seed + 1).normal(size=(8, 3))
    np.testing.assert_allclose(rtn_to_eci(r, v, eci_to_rtn(r, v, x)), x, atol=1e-14)
    # rotation keeps lengths
    np.testing.assert_allclose(
        np.linalg.norm(eci_to_rtn(r, v, x), axis=1), np.linalg.norm(x, axis=1), rtol=1e-14
    )


def test_relative_state_is_rotated_difference() -> None:
    r, v = coe_to_rv(np.array([7e6, 0.0, 0.9, 0.2, 0.0, 1.0]))
    # An object 1 km radially above and one 2 km ahead along T, with a 3 m/s cross-track drift.
    c = rtn_basis(r, v)
    r_obj = r + 1000.0 * c[0] + 2000.0 * c[1]
    v_obj = v + 3.0 * c[2]
    rho, rho_dot = relative_state_rtn(r, v, r_obj, v_obj)
    np.testing.assert_allclose(rho, [1000.0, 2000.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(rho_dot, [0.0, 0.0, 3.0], atol=1e-10)


def test_batched_leading_shapes() -> None:
    r, v = _random_states(12, seed=5)
    r, v = r.reshape(3, 4, 3), v.reshape(3, 4, 3)
    assert rtn_basis(r, v).shape == (3, 4, 3, 3)
    assert eci_to_rtn(r, v, v).shape == (3, 4, 3)
