"""Barrier kernels: pure numpy functions returning linear constraint rows on the thrust.

Every barrier here is turned into one linear inequality on the ECI thrust F [N] held over
the control period dt (zero-order hold),

    g . F >= b,

using the discrete-time CBF condition h(x_{k+1}) >= (1 - gamma) h(x_k), gamma in (0, 1]
(Agrawal & Sreenath 2017, "Discrete control barrier functions for safety-critical control
of discrete systems with application to bipedal robot navigation", RSS), the discrete
counterpart of the continuous condition dh/dt >= -alpha(h) of Ames et al. 2019 ("Control
barrier functions: theory and applications", ECC). h(x_{k+1}) is linearised in F about
the drift-only prediction, which is exact in the drift and first order in the thrust.

Shapes: rows are batched over a leading axis (K,); nothing loops over it in Python.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "braking_barrier",
    "braking_rows",
    "crossing_rows",
    "cw_miss_gradient",
    "fibonacci_directions",
    "keep_out_rows",
    "polytope_circumradius",
    "propagated_closest_approach",
    "rtn_basis",
    "swept_min_distance",
]

_TINY = 1e-12
_ONES3 = np.ones(3)


def _rowdot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise dot product of (K, 3) arrays; (a*b) @ 1 costs half of np.einsum on small K."""
    out: FloatArray = (a * b) @ _ONES3
    return out


def rtn_basis(r: FloatArray, v: FloatArray) -> FloatArray:
    """Rows R, T, N of the spacecraft's RTN frame expressed in ECI (Vallado sec. 3.3).

    R = r/|r|, N = (r x v)/|r x v|, T = N x R. Then x_rtn = C @ x_eci, x_eci = C.T @ x_rtn.
    Shapes: r (3,) m, v (3,) m/s -> C (3, 3). Raises ValueError when r x v = 0 (no frame).
    """
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    # Scalar arithmetic: np.cross costs tens of microseconds on (3,) arrays.
    hx, hy, hz = ry * vz - rz * vy, rz * vx - rx * vz, rx * vy - ry * vx
    rn = (rx * rx + ry * ry + rz * rz) ** 0.5
    hn = (hx * hx + hy * hy + hz * hz) ** 0.5
    vn = (vx * vx + vy * vy + vz * vz) ** 0.5
    if rn <= 0.0 or hn <= 1e-9 * rn * max(vn, 1.0):
        raise ValueError("r and v are (anti)parallel or zero: the RTN frame is undefined")
    rx, ry, rz = rx / rn, ry / rn, rz / rn
    hx, hy, hz = hx / hn, hy / hn, hz / hn
    return np.array(
        (
            (rx, ry, rz),
            (hy * rz - hz * ry, hz * rx - hx * rz, hx * ry - hy * rx),
            (hx, hy, hz),
        )
    )


def _twice(x: FloatArray | float) -> FloatArray | float:
    return np.concatenate((x, x)) if isinstance(x, np.ndarray) else x


def braking_barrier(
    p: FloatArray,
    w: FloatArray,
    c: FloatArray | float,
    sigma: FloatArray | float,
    a_brake: FloatArray | float,
    v0: FloatArray | float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Braking-distance barrier and its gradients.

    With D = sigma (|p| - c) the signed distance to the boundary (sigma = +1 keeps |p| >= c,
    sigma = -1 keeps |p| <= c) and the range rate projected the same way,

        h = sigma (p_hat . w) + phi(D),   phi(D) = sign(D) (sqrt(2 a |D| + v0^2) - v0).

    h >= 0 says the closing speed can still be cancelled with deceleration a before the
    boundary: v_close^2 <= 2 a D, the stopping-distance barrier of Ames et al. 2014 (adaptive
    cruise control, CDC) applied to the range. It turns h0 = |p|^2 - c^2, of relative degree 2
    in the thrust (Nguyen & Sreenath 2016; Xiao & Belta 2019, high-order CBFs), into a
    relative-degree-1 barrier that stays feasible whenever deceleration a is available (the
    input-constrained construction). v0 > 0 bounds phi' = a / sqrt(2 a |D| + v0^2) by a / v0.

    Shapes: p, w (K, 3); c, sigma, a_brake (K,) or scalars -> h (K,), dh/dp (K, 3), dh/dw (K, 3).
    """
    pn = np.sqrt(_rowdot(p, p))
    np.maximum(pn, _TINY, out=pn)
    ph = p / pn[:, None]
    rdot = _rowdot(ph, w)
    dist = sigma * (pn - c)
    root = np.sqrt(2.0 * a_brake * np.abs(dist) + v0 * v0)
    h = sigma * rdot + np.sign(dist) * (root - v0)
    dphi = a_brake / root
    # d(p_hat . w)/dp = (w - (p_hat . w) p_hat) / |p|: the rotation of the line of sight.
    dh_dp = (w - rdot[:, None] * ph) / pn[:, None] + dphi[:, None] * ph
    s_col = sigma[:, None] if isinstance(sigma, np.ndarray) else sigma
    return h, s_col * dh_dp, s_col * ph


def braking_rows(
    p: FloatArray,
    w: FloatArray,
    acc: FloatArray | None,
    c: FloatArray | float,
    sigma: FloatArray | float,
    a_brake: FloatArray | float,
    v0: FloatArray | float,
    dt: float,
    gain: float,
    control_sign: float,
    mass: float,
    p_pred: FloatArray | None = None,
    w_pred: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Discrete braking-barrier constraint rows g . F >= b.

    The state (p, w) evolves over dt under the drift acceleration acc plus
    control_sign * F / mass (control_sign = -1 for the relative motion of an object,
    object minus spacecraft; +1 for the spacecraft's own position):

        p+ = p + w dt + (acc + s F/m) dt^2 / 2,   w+ = w + (acc + s F/m) dt.

    Linearising h(p+, w+) about F = 0 and asking h(k+1) >= (1 - gain) h(k) gives
    g = s (dt^2/2 dh/dp + dt dh/dw) / m and b = (1 - gain) h(k) - h_pred.

    A better drift-only prediction (e.g. an RK4 step of point-mass gravity for the
    spacecraft's own orbit) can be passed as p_pred, w_pred; the thrust's effect stays the
    constant-acceleration one above.

    Shapes: as :func:`braking_barrier`, acc (K, 3) or None (no drift)
    -> g (K, 3) [1/N], b (K,), h (K,).
    """
    if p_pred is None or w_pred is None:
        p1 = p + w * dt
        w1 = w
        if acc is not None:
            p1 = p1 + 0.5 * dt * dt * acc
            w1 = w + dt * acc
    if p_pred is not None:
        p1 = p_pred
    if w_pred is not None:
        w1 = w_pred
    k = p.shape[0]
    # One call on the stacked (now, predicted) states halves numpy's per-call overhead.
    h, dh_dp, dh_dw = braking_barrier(
        np.concatenate((p, p1)),
        np.concatenate((w, w1)),
        _twice(c),
        _twice(sigma),
        _twice(a_brake),
        _twice(v0),
    )
    h_now, h_pred = h[:k], h[k:]
    g = (control_sign / mass) * (0.5 * dt * dt * dh_dp[k:] + dt * dh_dw[k:])
    b = (1.0 - gain) * h_now - h_pred
    return g, b, h_now


def crossing_rows(
    rho: FloatArray,
    nu: FloatArray,
    acc: FloatArray | None,
    d_req: FloatArray,
    fallback_dir: FloatArray,
    dt: float,
    gain: float,
    mass: float,
    horizon: float,
    t_go_given: FloatArray | None = None,
    miss_given: FloatArray | None = None,
    cw: tuple[float, FloatArray] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray, FloatArray]:
    """Miss-distance barrier rows g . F >= b for crossing conjunctions.

    Linearised (straight-line) relative motion rho(t) = rho + nu t reaches its closest
    approach at t_go = -(rho . nu) / |nu|^2 with miss vector m = rho + nu t_go, which is
    perpendicular to nu (Alfriend et al. 1999, the short-encounter model behind 2-D Pc).
    A relative acceleration a held for dt displaces the relative position at t_go by
    dt (t_go - dt/2) a (or t_go^2 / 2 a when t_go < dt); to first order only the part
    perpendicular to nu changes the miss (the along-nu part shifts the time of closest
    approach). With the spacecraft's thrust, a = -F/m, so

        m+ = m + P_perp (t_go^2/2 acc) - B F / m,   B = beta(t_go, dt) P_perp.

    The barrier h = |m| - d_req is linearised about the current miss direction m_hat
    (|m+| >= m_hat . m+, so the half-space is sufficient for |m+| >= d_req), and the
    discrete class-K condition h(k+1) >= (1 - gain) h(k) (Agrawal & Sreenath 2017) asks that a
    fraction ``gain`` of a deficit be removed each period: small commands, early, since the
    lever arm beta grows with the time to go. When the closest approach falls inside this
    period (t_go <= dt) there is no later period, and the whole deficit is asked for (gain 1).

    A head-on geometry (|m| ~ 0) has no miss direction; ``fallback_dir`` (K, 3), e.g. the
    radial unit vector, projected perpendicular to nu, is used instead.

    A caller with a real propagator can pass the predicted time to go and miss vector
    (``t_go_given`` (K,), ``miss_given`` (K, 3)) and ``cw = (n, C)``, the spacecraft's mean
    motion [rad/s] and RTN basis: the lever arm is then the Clohessy-Wiltshire response of
    the spacecraft's own near-circular orbit, B = C^T Phi_rv(tau) C w (Curtis eq. 7.53;
    tau = t_go - dt/2, w = dt), which reduces to the straight-line (t_go - dt/2) dt I for
    n t_go << 1 but differs in size and even sign over half an orbit (an along-track push
    half an orbit ahead moves the spacecraft about 3 t_go per m/s, a radial one hardly).

    Shapes: rho, nu, acc (K, 3) m, m/s, m/s^2 (acc None: no drift); d_req (K,) m.
    Returns g (K, 3) [m/N], b (K,) m, h (K,) m, active (K,) bool (0 < t_go < horizon),
    t_go (K,) s, m_hat (K, 3).
    """
    nn = np.maximum(_rowdot(nu, nu), _TINY)
    if t_go_given is not None and miss_given is not None:
        t_go = np.asarray(t_go_given, dtype=np.float64)
        miss = np.array(miss_given, dtype=np.float64)
    else:
        t_go = _rowdot(rho, nu) / -nn
        miss = rho + nu * t_go[:, None]
    t_pos = np.maximum(t_go, 0.0)
    if acc is not None and t_go_given is None:
        nu_hat = nu / np.sqrt(nn)[:, None]
        drift = 0.5 * t_pos[:, None] ** 2 * acc
        drift -= _rowdot(drift, nu_hat)[:, None] * nu_hat
        miss += drift
    mn = np.sqrt(_rowdot(miss, miss))
    m_hat = miss / np.maximum(mn, _TINY)[:, None]
    degenerate = mn < 1e-6 * np.maximum(np.sqrt(_rowdot(rho, rho)), 1.0)
    if degenerate.any():
        m_hat[degenerate] = _perpendicular(fallback_dir[degenerate], nu[degenerate])
    if cw is None:
        beta = np.where(t_pos >= dt, dt * (t_pos - 0.5 * dt), 0.5 * t_pos * t_pos)
        g = m_hat * (beta / -mass)[:, None]
    else:
        nu_hat = nu / np.sqrt(nn)[:, None]
        m_perp = m_hat - _rowdot(m_hat, nu_hat)[:, None] * nu_hat  # along nu: shifts TCA only
        g = cw_miss_gradient(m_perp, t_pos, dt, cw[0], cw[1], mass)
    h = mn - d_req
    # A closest approach inside this period is the last chance: the whole deficit must go now.
    b = -np.where(t_go <= dt, 1.0, gain) * h
    active = (t_go > 0.0) & (t_go < horizon)
    return g, b, h, active, t_go, m_hat


def cw_miss_gradient(
    m_hat: FloatArray, t_go: FloatArray, dt: float, n: float, c: FloatArray, mass: float
) -> FloatArray:
    """Gradient g (K, 3) [m/N] of m_hat . miss with respect to an ECI thrust held for dt, for
    the Clohessy-Wiltshire lever of a near-circular orbit with mean motion n (Curtis eq.
    7.53, x radial, y along-track, z cross-track = the RTN rows of c):

        Phi_rv(t) = [[ sin(nt)/n,          2 (1 - cos(nt))/n,       0        ],
                     [-2 (1 - cos(nt))/n,  (4 sin(nt) - 3 n t)/n,   0        ],
                     [ 0,                  0,                       sin(nt)/n]],

    g = -(w/m) C^T Phi_rv(tau)^T C m_hat with tau = t_go - dt/2, w = dt (midpoint rule for the
    held thrust; tau = t_go/2, w = t_go when t_go < dt). Relative = object minus spacecraft,
    so the spacecraft's displacement enters with a minus sign.
    """
    long = t_go >= dt
    tau = np.where(long, t_go - 0.5 * dt, 0.5 * t_go)
    w = np.where(long, dt, t_go)
    nt = n * tau
    sn, cs = np.sin(nt), np.cos(nt)
    m_rtn = m_hat @ c.T  # rows: (R, T, N) components
    mr, mt, mn = m_rtn[:, 0], m_rtn[:, 1], m_rtn[:, 2]
    # Phi^T m in RTN
    out_r = (sn * mr - 2.0 * (1.0 - cs) * mt) / n
    out_t = (2.0 * (1.0 - cs) * mr + (4.0 * sn - 3.0 * nt) * mt) / n
    out_n = sn * mn / n
    out = np.stack((out_r, out_t, out_n), axis=1) @ c
    return out * (w / -mass)[:, None]


def _perpendicular(e: FloatArray, nu: FloatArray) -> FloatArray:
    """Unit part of e perpendicular to nu; any perpendicular where e is parallel to nu."""
    nu_hat = nu / np.maximum(np.linalg.norm(nu, axis=1), _TINY)[:, None]
    fb = e - _rowdot(e, nu_hat)[:, None] * nu_hat
    fbn = np.linalg.norm(fb, axis=1)
    bad = fbn < 1e-6
    if bad.any():
        # nu x e_k for the axis k where nu is smallest
        axis = np.argmin(np.abs(nu_hat[bad]), axis=1)
        ek = np.zeros((int(bad.sum()), 3))
        ek[np.arange(ek.shape[0]), axis] = 1.0
        fb[bad] = np.cross(nu_hat[bad], ek)
        fbn[bad] = np.linalg.norm(fb[bad], axis=1)
    return fb / np.maximum(fbn, _TINY)[:, None]


def fibonacci_directions(n: int) -> FloatArray:
    """n nearly uniform unit vectors (Fibonacci sphere lattice, Gonzalez 2010). Shape (n, 3)."""
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    rho = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack((rho * np.cos(phi), rho * np.sin(phi), z), axis=1)


def polytope_circumradius(normals: FloatArray) -> float:
    """Largest vertex norm of the polytope {x : n_j . x <= 1} (unit normals n_j).

    The polytope contains the unit ball and lies inside the ball of this radius R, so
    {n_j . x <= L / R} is an inner approximation of the ball of radius L that loses at most a
    fraction 1 - 1/R of the radius (in the directions of its vertices). Vertices from
    scipy.spatial.HalfspaceIntersection (Qhull).
    """
    from scipy.spatial import HalfspaceIntersection

    halfspaces = np.hstack((normals, -np.ones((normals.shape[0], 1))))
    hs = HalfspaceIntersection(halfspaces, np.zeros(3))
    return float(np.max(np.linalg.norm(hs.intersections, axis=1)))


def _accel_j2(x: FloatArray, mu: float, j2: float, r_e: float) -> FloatArray:
    """Point-mass plus J2 gravity (Curtis eq. 12.30), x (M, 3) m -> (M, 3) m/s^2."""
    r2 = _rowdot(x, x)
    r = np.sqrt(r2)
    z2 = x[:, 2] * x[:, 2] / r2
    k = 1.5 * j2 * (r_e * r_e) / r2
    base = -mu / (r2 * r)
    f_xy = base * (1.0 + k * (1.0 - 5.0 * z2))
    f_z = base * (1.0 + k * (3.0 - 5.0 * z2))
    return x * np.stack((f_xy, f_xy, f_z), axis=1)


def propagated_closest_approach(
    r: FloatArray,
    v: FloatArray,
    rho: FloatArray,
    nu: FloatArray,
    horizon: float,
    step: float,
    mu: float,
    j2: float,
    r_e: float,
    wait_for_approach: bool = False,
) -> tuple[FloatArray, FloatArray]:
    """Time to go and miss vector of each object's next closest approach, propagating the
    spacecraft and the objects on their own orbits (point mass + J2, RK4 with ``step``).

    The search marches until the range rate rho . rho_dot turns from negative to positive;
    inside that step the relative motion is straight to well under a metre (the differential
    gravity of two objects a few km apart is ~1e-5 m/s^2), so the crossing is refined with the
    straight-line formula. An object separating now (its closest approach just passed) gets
    t_go = +inf (no barrier) unless ``wait_for_approach``, which follows it until the orbits
    bring it back (two orbits at one altitude meet again half an orbit later); the filter
    leaves that off, since it re-predicts every period and picks the object up once it
    approaches, still far enough ahead to act with a small command. No closest approach
    within the horizon also gives +inf.

    Shapes: r, v (3,) ECI of the spacecraft; rho, nu (K, 3) object minus spacecraft ->
    t_go (K,) s, miss (K, 3) m.
    """
    k = rho.shape[0]
    pos = np.vstack((r[None, :], r[None, :] + rho))
    vel = np.vstack((v[None, :], v[None, :] + nu))
    t_go = np.full(k, np.inf)
    miss = rho.copy()
    # Orbits that meet later may still be separating now: the first local minimum of the
    # range (range rate turning from negative to positive) is the closest approach sought.
    neg = _rowdot(rho, nu) < 0.0
    pending = np.ones(k, dtype=bool) if wait_for_approach else neg.copy()
    t = 0.0
    h = float(step)
    while pending.any() and t < horizon:

        def acc(x: FloatArray) -> FloatArray:
            return _accel_j2(x, mu, j2, r_e)

        k1v, k1r = acc(pos), vel
        k2v, k2r = acc(pos + 0.5 * h * k1r), vel + 0.5 * h * k1v
        k3v, k3r = acc(pos + 0.5 * h * k2r), vel + 0.5 * h * k2v
        k4v, k4r = acc(pos + h * k3r), vel + h * k3v
        pos = pos + (h / 6.0) * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
        vel = vel + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        t += h
        rel = pos[1:] - pos[0]
        relv = vel[1:] - vel[0]
        rr = _rowdot(rel, relv)
        done = pending & neg & (rr >= 0.0)
        neg = rr < 0.0
        if done.any():
            vv = np.maximum(_rowdot(relv[done], relv[done]), _TINY)
            back = -rr[done] / vv  # <= 0: the closest point lies inside the last step
            t_go[done] = t + back
            miss[done] = rel[done] + relv[done] * back[:, None]
            pending &= ~done
    return t_go, miss


def _drift_position(p: FloatArray, w: FloatArray, acc: FloatArray | None, t: FloatArray):
    """p + w t + acc t^2 / 2 for (K, 3) states and times t (K,)."""
    q = p + w * t[:, None]
    if acc is not None:
        q = q + 0.5 * acc * (t * t)[:, None]
    return q


def keep_out_rows(
    p: FloatArray,
    w: FloatArray,
    acc: FloatArray | None,
    d_req: FloatArray,
    a_max: float,
    dt: float,
    mass: float,
    fallback_dir: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Rows g . F >= b that keep the whole hold interval outside the keep-out sphere.

    Over the period the relative position is q(t) - t^2/2 F/m, with q(t) = p + w t + acc t^2/2
    the drift-only motion (object minus spacecraft, thrust F held). For any unit vector e,
    |x| >= e . x, so

        e . q(t) - (t^2 / (2 m)) e . F >= d_req

    is a sufficient (not merely first-order) condition for |q(t) - t^2/2 F/m| >= d_req at that
    t. The row is placed at the time that is most at risk for some admissible command, the
    smallest lower bound |q(t)| - a_max t^2/2 among t = 0, the drift-only closest approach
    t* = -(p . w)/|w|^2 clipped to [0, dt], and t = dt, with e = q(t)/|q(t)| (there the
    condition is tight at F = 0). On a head-on line (q(t) ~ 0) e is ``fallback_dir`` made
    perpendicular to w, as for crossings. The filter checks the resulting command against
    the exact closest approach (:func:`swept_min_distance`) and re-places the row there if it
    was not the binding time.

    At t = 0 the row has no thrust lever (g = 0): an object already inside the sphere cannot
    be helped within the period, which the filter reports as relaxed.

    Shapes: p, w, acc (K, 3) m, m/s, m/s^2 (acc None: no drift); d_req (K,) m; a_max the
    largest thrust acceleration any admissible command gives [m/s^2]; fallback_dir (K, 3).
    Returns g (K, 3) [m/N], b (K,) m, t_eval (K,) s, e (K, 3) unit row directions.
    """
    k = p.shape[0]
    ww = np.maximum(_rowdot(w, w), _TINY)
    t_star = np.clip(-_rowdot(p, w) / ww, 0.0, dt)
    cand = np.stack((np.zeros(k), t_star, np.full(k, dt)), axis=1)  # (K, 3)
    lbs = np.empty((k, 3))
    for j in range(3):
        q = _drift_position(p, w, acc, cand[:, j])
        lbs[:, j] = np.sqrt(_rowdot(q, q)) - 0.5 * a_max * cand[:, j] ** 2
    t_eval = cand[np.arange(k), np.argmin(lbs, axis=1)]
    q = _drift_position(p, w, acc, t_eval)
    qn = np.sqrt(_rowdot(q, q))
    e = q / np.maximum(qn, _TINY)[:, None]
    degenerate = qn < 1e-6 * np.maximum(np.sqrt(_rowdot(p, p)), 1.0)
    if degenerate.any():
        e[degenerate] = _perpendicular(fallback_dir[degenerate], w[degenerate])
    g = e * (-0.5 * t_eval * t_eval / mass)[:, None]
    b = d_req - _rowdot(e, q)
    return g, b, t_eval, e


def swept_min_distance(
    p: FloatArray, w: FloatArray, acc: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """Exact minimum over t in [0, dt] of |p + w t + acc t^2 / 2| and where it is reached.

    d/dt |x(t)|^2 / 2 = x . x' is the cubic (acc.acc/2) t^3 + (3/2 acc.w) t^2 + (w.w + p.acc) t
    + p.w; the minimum lies at t = 0, t = dt or one of its real roots inside (found as the
    eigenvalues of the companion matrices, all rows at once), or, when the cubic degenerates
    (acc ~ 0), at the straight-line closest approach, which is also tried.

    Shapes: p, w, acc (K, 3) -> d_min (K,) m, t_min (K,) s.
    """
    k = p.shape[0]
    c3 = 0.5 * _rowdot(acc, acc)
    c2 = 1.5 * _rowdot(acc, w)
    c1 = _rowdot(w, w) + _rowdot(p, acc)
    c0 = _rowdot(p, w)
    ts = [np.zeros(k), np.full(k, dt), np.clip(-c0 / np.maximum(_rowdot(w, w), _TINY), 0.0, dt)]
    cubic = c3 > 1e-30
    if cubic.any():
        comp = np.zeros((k, 3, 3))
        inv = 1.0 / np.where(cubic, c3, 1.0)
        comp[:, 0, 0], comp[:, 0, 1], comp[:, 0, 2] = -c2 * inv, -c1 * inv, -c0 * inv
        comp[:, 1, 0] = comp[:, 2, 1] = 1.0
        with np.errstate(all="ignore"):
            roots = np.linalg.eigvals(comp)
        real = np.isfinite(roots) & (np.abs(roots.imag) <= 1e-7 * np.maximum(np.abs(roots), 1.0))
        for j in range(3):
            ok = cubic & real[:, j]
            ts.append(np.where(ok, np.clip(roots[:, j].real, 0.0, dt), 0.0))
    t_all = np.stack(ts, axis=1)  # (K, M)
    pos = (
        p[:, None, :]
        + w[:, None, :] * t_all[:, :, None]
        + 0.5 * acc[:, None, :] * (t_all * t_all)[:, :, None]
    )
    dist = np.sqrt(np.einsum("kmi,kmi->km", pos, pos))
    j_min = np.argmin(dist, axis=1)
    rows = np.arange(k)
    return dist[rows, j_min], t_all[rows, j_min]
