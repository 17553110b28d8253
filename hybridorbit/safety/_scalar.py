"""Per-object barrier rows in plain Python floats, for the per-call path with few objects.

The same mathematics as :func:`hybridorbit.safety.barriers.braking_rows` and
:func:`hybridorbit.safety.barriers.crossing_rows` (see their docstrings for the equations and
sources),
one object at a time. On K <= 8 rows numpy's fixed cost per call (about a microsecond per
operation, some 60 operations per kernel) outweighs the arithmetic, and the float version is
3-7x faster; the batched numpy kernels stay the reference (tests check that both agree).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

_TINY = 1e-12

Vec = Sequence[float]


def braking_row(
    p: Vec,
    w: Vec,
    acc: Vec | None,
    c: float,
    a_brake: float,
    v0: float,
    dt: float,
    gain: float,
    control_sign: float,
    mass: float,
) -> tuple[float, float, float, float]:
    """One row (gx, gy, gz, b) of the discrete braking barrier, sigma = +1 (stay outside c)."""
    px, py, pz = p
    wx, wy, wz = w
    sq = math.sqrt
    pn = max(sq(px * px + py * py + pz * pz), _TINY)
    dist = pn - c
    h_now = (px * wx + py * wy + pz * wz) / pn + math.copysign(
        sq(2.0 * a_brake * abs(dist) + v0 * v0) - v0, dist
    )
    if acc is None:
        qx, qy, qz = px + wx * dt, py + wy * dt, pz + wz * dt
        ux, uy, uz = wx, wy, wz
    else:
        ax, ay, az = acc
        hd = 0.5 * dt * dt
        qx, qy, qz = px + wx * dt + hd * ax, py + wy * dt + hd * ay, pz + wz * dt + hd * az
        ux, uy, uz = wx + dt * ax, wy + dt * ay, wz + dt * az
    qn = max(sq(qx * qx + qy * qy + qz * qz), _TINY)
    ex, ey, ez = qx / qn, qy / qn, qz / qn
    rd = ex * ux + ey * uy + ez * uz
    d1 = qn - c
    root = sq(2.0 * a_brake * abs(d1) + v0 * v0)
    h_pred = rd + math.copysign(root - v0, d1)
    dphi = a_brake / root
    k2 = 0.5 * dt * dt
    s = control_sign / mass
    gx = s * (k2 * ((ux - rd * ex) / qn + dphi * ex) + dt * ex)
    gy = s * (k2 * ((uy - rd * ey) / qn + dphi * ey) + dt * ey)
    gz = s * (k2 * ((uz - rd * ez) / qn + dphi * ez) + dt * ez)
    return gx, gy, gz, (1.0 - gain) * h_now - h_pred


def crossing_row(
    rho: Vec,
    nu: Vec,
    acc: Vec | None,
    d_req: float,
    fallback_dir: Vec,
    dt: float,
    gain: float,
    mass: float,
    horizon: float,
    t_go_given: float | None = None,
    miss_given: Vec | None = None,
    cw: tuple[float, Sequence[Sequence[float]]] | None = None,
) -> tuple[float, float, float, float, bool, tuple[float, float, float]]:
    """One row (gx, gy, gz, b, active, m_hat) of the miss-distance barrier."""
    rx, ry, rz = rho
    vx, vy, vz = nu
    nn = max(vx * vx + vy * vy + vz * vz, _TINY)
    if t_go_given is not None and miss_given is not None:
        t_go = t_go_given
        mx, my, mz = miss_given
    else:
        t_go = -(rx * vx + ry * vy + rz * vz) / nn
        mx, my, mz = rx + vx * t_go, ry + vy * t_go, rz + vz * t_go
    t_pos = max(t_go, 0.0)
    if acc is not None and t_go_given is None:
        inv = 1.0 / math.sqrt(nn)
        hx, hy, hz = vx * inv, vy * inv, vz * inv
        k2 = 0.5 * t_pos * t_pos
        dx, dy, dz = k2 * acc[0], k2 * acc[1], k2 * acc[2]
        along = dx * hx + dy * hy + dz * hz
        mx += dx - along * hx
        my += dy - along * hy
        mz += dz - along * hz
    mn = math.sqrt(mx * mx + my * my + mz * mz)
    if mn < 1e-6 * max(math.sqrt(rx * rx + ry * ry + rz * rz), 1.0):
        from .barriers import _perpendicular  # head-on: rare, reuse the batched helper

        e = _perpendicular(np.asarray([fallback_dir], dtype=np.float64), np.asarray([nu]))[0]
        m_hat = (float(e[0]), float(e[1]), float(e[2]))
    else:
        inv_m = 1.0 / max(mn, _TINY)
        m_hat = (mx * inv_m, my * inv_m, mz * inv_m)
    # closest approach inside this period: the last chance, the whole deficit (gain 1)
    b = -(1.0 if t_go <= dt else gain) * (mn - d_req)
    active = 0.0 < t_go < horizon
    if cw is None:
        beta = dt * (t_pos - 0.5 * dt) if t_pos >= dt else 0.5 * t_pos * t_pos
        s = -beta / mass
        return m_hat[0] * s, m_hat[1] * s, m_hat[2] * s, b, active, m_hat
    # Clohessy-Wiltshire lever, as hybridorbit.safety.barriers.cw_miss_gradient
    n, c = cw
    inv = 1.0 / math.sqrt(nn)
    hx, hy, hz = vx * inv, vy * inv, vz * inv
    along = m_hat[0] * hx + m_hat[1] * hy + m_hat[2] * hz
    px, py, pz = m_hat[0] - along * hx, m_hat[1] - along * hy, m_hat[2] - along * hz
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = c
    mr = c00 * px + c01 * py + c02 * pz
    mt = c10 * px + c11 * py + c12 * pz
    mnn = c20 * px + c21 * py + c22 * pz
    if t_pos >= dt:
        tau, w = t_pos - 0.5 * dt, dt
    else:
        tau, w = 0.5 * t_pos, t_pos
    nt = n * tau
    sn, cs = math.sin(nt), math.cos(nt)
    o_r = (sn * mr - 2.0 * (1.0 - cs) * mt) / n
    o_t = (2.0 * (1.0 - cs) * mr + (4.0 * sn - 3.0 * nt) * mt) / n
    o_n = sn * mnn / n
    k = -w / mass
    return (
        k * (o_r * c00 + o_t * c10 + o_n * c20),
        k * (o_r * c01 + o_t * c11 + o_n * c21),
        k * (o_r * c02 + o_t * c12 + o_n * c22),
        b,
        active,
        m_hat,
    )


def quad(e: Vec, cov: Sequence[Sequence[float]]) -> float:
    """e' P e for a 3-vector and a 3x3 matrix given as nested sequences."""
    ex, ey, ez = e
    (a, b, c), (d, f, g), (h, i, j) = cov
    return (
        ex * (a * ex + b * ey + c * ez)
        + ey * (d * ex + f * ey + g * ez)
        + ez * (h * ex + i * ey + j * ez)
    )
