"""Linearised relative motion for the classic controllers: CW, Schweighart-Sedwick, mean ROE.

Three models, all linear time-invariant, all in SI units:

* Clohessy-Wiltshire (Hill) equations about a circular reference of mean motion n, state
  (x, y, z, vx, vy, vz) in the reference's RTN frame (x radial, y along-track, z cross-track)
  (Curtis 2014 eq. 7.53; Vallado 2013 eq. 6-16). `cw_stm` is the closed-form state transition
  (Curtis eq. 7.57, Vallado eq. 6-18): the avoidance planner uses its velocity block to map an
  impulse into a displacement at closest approach.
* Schweighart-Sedwick (2002) J2-aware variant of CW (Schweighart & Sedwick, J. Guid. Control
  Dyn. 25(6), eqs. 41-43): the in-plane frequency becomes n sqrt(1 - s) and the cross-track one
  n q with s = 3 J2 R^2 / (8 a^2) (1 + 3 cos 2i), c = sqrt(1 + s) (the paper's notation). Used
  where the relative state is osculating and long arcs matter (avoidance over several hours).
* Mean relative orbital elements in the frame that rotates with the argument of latitude
  (`roe_model`): the state the LQR and MPC keep. Why this one: the station-keeping corridor is
  on MEAN a and i (docs/ARCHITECTURE.md); the osculating CW state of a J2 orbit has ~19 km of
  short-period a oscillation that a CW regulator would spend fuel fighting. Written in mean
  elements the error is nearly constant between thrusts, and along-track position (which the
  corridor does not constrain and the drag decay drives) is simply not a state, so no fuel goes
  to holding it. The model is Gauss's variational equations for e -> 0 (Vallado eq. 9-24,
  D'Amico 2010 eq. 2.38) with the e and i vectors rotated into the frame turning with u, which
  makes it time-invariant:

      X = [da, a eps1, a eps2, a iota1, a iota2]     eps = R(-u) de,  iota = R(-u) di_vec
      dX1/dt = 2/n fT
      dX2/dt =  n X3 + 2/n fT          dX3/dt = -n X2 - 1/n fR
      dX4/dt =  n X5 + 1/n fN          dX5/dt = -n X4

  (de = (dex, dey), di_vec = (di, sin i dRAAN)). It is the CW in-plane / cross-track oscillator
  with y dropped, expressed in mean elements: (X2, X3) and (X4, X5) are a times the relative
  e and i vectors seen from the rotating frame.

`discretise` turns (A, B) into the zero-order-hold pair (Ad, Bd) with one matrix exponential of
the augmented matrix [[A, B], [0, 0]] (Van Loan 1978), so the models never drift from what the
controllers assume over a decision period.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH, R_EARTH

Array = NDArray[np.float64]

__all__ = [
    "ROE_STATE_NAMES",
    "cw_matrices",
    "cw_stm",
    "discretise",
    "mean_motion",
    "roe_error",
    "roe_model",
    "ss_matrices",
]

ROE_STATE_NAMES: tuple[str, ...] = ("da", "a_eps1", "a_eps2", "a_iota1", "a_iota2")
"""Names of the rotated mean-ROE state used by `roe_model` (all metres)."""


def _check_n(n: float) -> float:
    n = float(n)
    if not np.isfinite(n) or n <= 0.0:
        raise ValueError(f"n: mean motion must be finite and > 0 rad/s, got {n}")
    return n


def mean_motion(a: float, mu: float = MU_EARTH) -> float:
    """Keplerian mean motion sqrt(mu / a^3) [rad/s]; ValueError for a <= 0."""
    a = float(a)
    if not np.isfinite(a) or a <= 0.0:
        raise ValueError(f"a: semi-major axis must be finite and > 0 m, got {a}")
    return float(np.sqrt(mu / a**3))


def cw_matrices(n: float) -> tuple[Array, Array]:
    """Continuous CW model x' = A x + B u, x = (x, y, z, vx, vy, vz), u = RTN accel [m/s^2].

    x'' = 3 n^2 x + 2 n y' + ux,  y'' = -2 n x' + uy,  z'' = -n^2 z + uz  (Curtis eq. 7.53).
    """
    n = _check_n(n)
    a = np.zeros((6, 6))
    a[0:3, 3:6] = np.eye(3)
    a[3, 0] = 3.0 * n**2
    a[3, 4] = 2.0 * n
    a[4, 3] = -2.0 * n
    a[5, 2] = -(n**2)
    b = np.zeros((6, 3))
    b[3:6, :] = np.eye(3)
    return a, b


def ss_matrices(
    a_ref: float,
    inc: float,
    mu: float = MU_EARTH,
    j2: float = J2_EARTH,
    r_body: float = R_EARTH,
) -> tuple[Array, Array]:
    """Schweighart-Sedwick J2-linearised relative motion (2002, eqs. 41-43), same state as CW.

    x'' = 2 n c y' + (5 c^2 - 2) n^2 x + ux,  y'' = -2 n c x' + uy,  z'' = -q^2 n^2 z + uz
    with s = 3 J2 R^2 / (8 a^2) (1 + 3 cos 2i), c = sqrt(1 + s) and, for the cross-track motion
    of a formation at the same inclination, q = c (the paper's leading-order frequency).
    Reduces to CW for J2 = 0 (tested).
    """
    n = mean_motion(a_ref, mu)
    s = 3.0 * j2 * r_body**2 / (8.0 * a_ref**2) * (1.0 + 3.0 * np.cos(2.0 * inc))
    c = np.sqrt(1.0 + s)
    a = np.zeros((6, 6))
    a[0:3, 3:6] = np.eye(3)
    a[3, 0] = (5.0 * c**2 - 2.0) * n**2
    a[3, 4] = 2.0 * n * c
    a[4, 3] = -2.0 * n * c
    a[5, 2] = -((n * c) ** 2)
    b = np.zeros((6, 3))
    b[3:6, :] = np.eye(3)
    return a, b


def cw_stm(n: float, t: ArrayLike) -> Array:
    """Closed-form CW state transition Phi(t) (Curtis eq. 7.57). Shapes: t (...,) -> (..., 6, 6).

    x(t) = Phi(t) x(0); Phi[..., 0:3, 3:6] (Phi_rv) maps an impulse at 0 to a displacement at t.
    """
    n = _check_n(n)
    t = np.asarray(t, dtype=np.float64)
    nt = n * t
    s, c = np.sin(nt), np.cos(nt)
    phi = np.zeros((*t.shape, 6, 6))
    # Position rows.
    phi[..., 0, 0] = 4.0 - 3.0 * c
    phi[..., 0, 3] = s / n
    phi[..., 0, 4] = 2.0 * (1.0 - c) / n
    phi[..., 1, 0] = 6.0 * (s - nt)
    phi[..., 1, 1] = 1.0
    phi[..., 1, 3] = -2.0 * (1.0 - c) / n
    phi[..., 1, 4] = (4.0 * s - 3.0 * nt) / n
    phi[..., 2, 2] = c
    phi[..., 2, 5] = s / n
    # Velocity rows.
    phi[..., 3, 0] = 3.0 * n * s
    phi[..., 3, 3] = c
    phi[..., 3, 4] = 2.0 * s
    phi[..., 4, 0] = -6.0 * n * (1.0 - c)
    phi[..., 4, 3] = -2.0 * s
    phi[..., 4, 4] = 4.0 * c - 3.0
    phi[..., 5, 2] = -n * s
    phi[..., 5, 5] = c
    return phi


def roe_model(n: float) -> tuple[Array, Array]:
    """Continuous rotated mean-ROE model (module docstring): X' = A X + B u, u = RTN [m/s^2].

    Shapes: A (5, 5), B (5, 3). X in metres (see `ROE_STATE_NAMES`).
    """
    n = _check_n(n)
    a = np.zeros((5, 5))
    a[1, 2] = n
    a[2, 1] = -n
    a[3, 4] = n
    a[4, 3] = -n
    b = np.zeros((5, 3))
    b[0, 1] = 2.0 / n
    b[1, 1] = 2.0 / n
    b[2, 0] = -1.0 / n
    b[3, 2] = 1.0 / n
    return a, b


def roe_error(
    mean: ArrayLike,
    a_ref: float,
    inc_ref: float,
    ecc_ref: tuple[float, float] = (0.0, 0.0),
) -> Array:
    """Rotated mean-ROE error X (5,) of mean elements ``mean`` = (a, ex, ey, inc, raan, u).

    The reference is the orbit (a_ref, e-vector ecc_ref, inc_ref) with the SAME node as the
    spacecraft: RAAN is not part of any corridor, and steering it costs fuel for nothing, so its
    error is defined as zero. Shapes: mean (..., 6) -> (..., 5) m.
    """
    m = np.asarray(mean, dtype=np.float64)
    if m.shape[-1] != 6:
        raise ValueError(f"mean: expected (..., 6) mean elements, got shape {m.shape}")
    a, ex, ey, inc, _raan, u = np.moveaxis(m, -1, 0)
    c, s = np.cos(u), np.sin(u)
    dex = ex - ecc_ref[0]
    dey = ey - ecc_ref[1]
    di = inc - inc_ref
    return np.stack(
        [
            a - a_ref,
            a_ref * (c * dex + s * dey),
            a_ref * (-s * dex + c * dey),
            a_ref * (c * di),
            a_ref * (-s * di),
        ],
        axis=-1,
    )


def discretise(a: ArrayLike, b: ArrayLike, dt: float) -> tuple[Array, Array]:
    """Zero-order-hold discretisation (Van Loan 1978): expm([[A, B], [0, 0]] dt) = [[Ad, Bd], ...].

    Shapes: A (n, n), B (n, m) -> Ad (n, n), Bd (n, m). ValueError for dt <= 0 or bad shapes.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt: must be finite and > 0 s, got {dt}")
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"A: must be square, got shape {a.shape}")
    if b.ndim != 2 or b.shape[0] != a.shape[0]:
        raise ValueError(f"B: must have shape ({a.shape[0]}, m), got {b.shape}")
    nx, nu = b.shape
    m = np.zeros((nx + nu, nx + nu))
    m[:nx, :nx] = a
    m[:nx, nx:] = b
    e = expm(m * dt)
    return e[:nx, :nx], e[:nx, nx:]
