"""Fused kernels for the env's hot path (validated against `astro.elements` / `astro.frames`).

The env evaluates mean elements and RTN frames of N states every decision; the reference
implementations validate and handle singular cases, which costs several times the arithmetic.
These versions assume what the env guarantees (bound, inclined, non-degenerate states) and work
on contiguous component rows. tests/mission/test_fast.py checks them against the references.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH, R_EARTH

Array = NDArray[np.float64]
TWO_PI = 2.0 * np.pi


def orbit_frame(state: Array) -> tuple[Array, Array, Array]:
    """RTN unit vectors (R, T, N) as (3, N) component rows each, for states (N, >= 6)."""
    st = np.ascontiguousarray(state[:, :6].T)
    r, v = st[0:3], st[3:6]
    r_hat = r / np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    h = np.empty_like(r)
    h[0] = r[1] * v[2] - r[2] * v[1]
    h[1] = r[2] * v[0] - r[0] * v[2]
    h[2] = r[0] * v[1] - r[1] * v[0]
    n_hat = h / np.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2])
    t_hat = np.empty_like(r)
    t_hat[0] = n_hat[1] * r_hat[2] - n_hat[2] * r_hat[1]
    t_hat[1] = n_hat[2] * r_hat[0] - n_hat[0] * r_hat[2]
    t_hat[2] = n_hat[0] * r_hat[1] - n_hat[1] * r_hat[0]
    return r_hat, t_hat, n_hat


def mean_elements_fast(
    state: Array, mu: float = MU_EARTH, j2: float = J2_EARTH, r_body: float = R_EARTH
) -> Array:
    """First-order J2 mean elements (N, 6) = a, ex, ey, inc, raan, u, as `mean_elements`.

    Same theory (Kozai / Eckstein-Ustinov short-period terms, see `astro.elements`), written
    without atan2 for the e-vector: with node n^ and m^ = h^ x n^ (90 deg ahead in the plane),
    e cos(argp) = e.n^, e sin(argp) = e.m^, cos u = r^.n^, sin u = r^.m^.
    """
    st = np.ascontiguousarray(state[:, :6].T)
    x, y, z, vx, vy, vz = st
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    v2 = vx * vx + vy * vy + vz * vz
    rv = x * vx + y * vy + z * vz
    hx = y * vz - z * vy
    hy = z * vx - x * vz
    hz = x * vy - y * vx
    hn = np.sqrt(hx * hx + hy * hy + hz * hz)
    a = 1.0 / (2.0 / r - v2 / mu)
    c1 = (v2 - mu / r) / mu
    c2 = rv / mu
    evx = c1 * x - c2 * vx
    evy = c1 * y - c2 * vy
    evz = c1 * z - c2 * vz
    cos_i = np.clip(hz / hn, -1.0, 1.0)
    inc = np.arccos(cos_i)
    nn = np.sqrt(hx * hx + hy * hy)
    nx = -hy / nn
    ny = hx / nn
    raan = np.arctan2(hx, -hy)
    # m^ = h^ x n^ with n^ = (nx, ny, 0).
    hxn, hyn, hzn = hx / hn, hy / hn, hz / hn
    mx = -hzn * ny
    my = hzn * nx
    mz = hxn * ny - hyn * nx
    ex = evx * nx + evy * ny
    ey = evx * mx + evy * my + evz * mz
    cu = (x * nx + y * ny) / r
    su = (x * mx + y * my + z * mz) / r
    u = np.arctan2(su, cu)
    k = 1.5 * j2 * (r_body / a) ** 2
    s = 1.0 - cos_i * cos_i
    c2u = 2.0 * cu * cu - 1.0
    s2u = 2.0 * su * cu
    c3u = cu * (4.0 * cu * cu - 3.0)
    s3u = su * (3.0 - 4.0 * su * su)
    out = np.empty((6, x.shape[0]))
    out[0] = a - k * a * s * c2u
    out[1] = ex - k * ((1.0 - 1.25 * s) * cu + (7.0 / 12.0) * s * c3u)
    out[2] = ey - k * ((1.0 - 1.75 * s) * su + (7.0 / 12.0) * s * s3u)
    out[3] = inc - 0.25 * k * (2.0 * np.sqrt(s) * cos_i) * c2u
    out[4] = np.mod(raan - 0.5 * k * cos_i * s2u, TWO_PI)
    out[5] = np.mod(u, TWO_PI)
    return out.T
