"""ECI <-> RTN (radial, transverse, normal) rotations, batched.

RTN of a spacecraft at (r, v): R = r/|r|, N = (r x v)/|r x v|, T = N x R (Vallado 2013, sec. 3.3,
"RSW"). Shapes: r, v (..., 3); the rotation matrix C (..., 3, 3) has the R, T, N unit vectors as
its ROWS, so x_rtn = C @ x_eci and x_eci = C^T @ x_rtn.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.vectors import cross

Array = NDArray[np.float64]


def rtn_basis(r: Array, v: Array) -> Array:
    """Rows R, T, N of the RTN frame in ECI. Shapes: r, v (..., 3) -> (..., 3, 3)."""
    r_hat = r / np.linalg.norm(r, axis=-1, keepdims=True)
    h = cross(r, v)
    n_hat = h / np.linalg.norm(h, axis=-1, keepdims=True)
    t_hat = cross(n_hat, r_hat)
    return np.stack([r_hat, t_hat, n_hat], axis=-2)


def eci_to_rtn(r: Array, v: Array, x_eci: Array) -> Array:
    """Rotate ECI vectors into the RTN frame of (r, v). Shapes: (..., 3) -> (..., 3)."""
    return np.einsum("...ij,...j->...i", rtn_basis(r, v), x_eci)


def rtn_to_eci(r: Array, v: Array, x_rtn: Array) -> Array:
    """Rotate RTN vectors of (r, v) into ECI. Shapes: (..., 3) -> (..., 3)."""
    return np.einsum("...ji,...j->...i", rtn_basis(r, v), x_rtn)


def relative_state_rtn(r: Array, v: Array, r_obj: Array, v_obj: Array) -> tuple[Array, Array]:
    """Object's position and velocity relative to the spacecraft, in the spacecraft's RTN frame.

    Plain rotation of the ECI differences (no frame-rotation term omega x rho): this is what a
    conjunction screening message reports. Shapes: (..., 3) each -> two (..., 3).
    """
    basis = rtn_basis(r, v)
    rho = np.einsum("...ij,...j->...i", basis, r_obj - r)
    rho_dot = np.einsum("...ij,...j->...i", basis, v_obj - v)
    return rho, rho_dot
