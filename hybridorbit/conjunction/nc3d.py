"""3D-Nc: the expected number of collisions over the encounter, two-body curvature included.

Hall (2021), "Expected Collision Rates for Tracked Satellites", J. Spacecraft Rockets 58(3),
715-728. Each object's state at TCA is Gaussian in equinoctial elements (mean E0, covariance
Q = K C K^T with K = dE/dX); at time t its (r, v) is linearised about an expansion point
chosen iteratively as the peak overlap position (POP) of the two position densities (Hall
2021 sec. III; the first iteration is Coppola 2012a's 3D-Pc). With the relative state then
Gaussian, the collision rate is the probability flux into the hard-body sphere:

    Ncdot(t) = R^2 oint N3(R u; mu_r, A) E[max(0, -u . v) | r = R u] dOmega(u)

(Hall 2021 eq. 35; Coppola 2012a eq. 36), integrated over the unit sphere by Lebedev
quadrature (5810 points, the order NASA CARA uses) and over time on a grid refined until the
integral converges. For an isolated conjunction Nc = Pc.

Time span: the linear-motion bounds of Coppola (2012b, eqs. 12-16, gamma = 1e-16) first,
extended while the rate at an edge is not negligible, never beyond the maxima of the mean
separation that bracket TCA (the encounter segment).

Batched: every array leads with the event axis; all events and their time points go through
the POP iteration and the sphere quadrature together.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import lebedev_rule
from scipy.special import erfc, erfcinv

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.conjunction.equinoctial import (
    cartesian_to_equinoctial,
    equinoctial_jacobian,
    equinoctial_to_cartesian,
    reorient_retrograde,
)

__all__ = ["Nc3DResult", "coppola_bounds", "nc3d_batch"]

Array = NDArray[Any]

GAMMA: float = 1e-16
"""Coppola (2012b) tail fraction left outside the initial time bounds."""
LEBEDEV_ORDER: int = 131
"""Unit-sphere rule order (5810 points)."""
FCLIP: float = 1e-4
"""Position-covariance eigenvalues are floored at (FCLIP * HBR)^2 before inversion."""
POP_MAXITER: int = 100
POP_TOL: float = 1e-6
"""POP convergence: squared Mahalanobis step of the overlap peak below this."""
N_START: int = 17
N_MAX: int = 4097
N_START_LIMIT: int = 1025
"""Start grid over a given time limit (``nc3d_batch(t_limit_s=...)``)."""
N_MAX_LIMIT: int = 16385
REL_TOL: float = 1e-6
"""Time-integral convergence: successive Romberg estimates agree to this fraction."""
EDGE_REL: float = 1e-12
"""A window edge whose rate exceeds this fraction of the peak is pushed out."""

QUANTILES: Array = np.linspace(0.02, 0.98, 17)
"""Fractions of Nc whose accrual times are reported (Monte Carlo proposal planes)."""

_LEB_X, _LEB_W = lebedev_rule(LEBEDEV_ORDER)
_LEB_U: Array = np.ascontiguousarray(_LEB_X.T)
_LEB_F: Array = np.ascontiguousarray(
    np.concatenate([(_LEB_U[:, :, None] * _LEB_U[:, None, :]).reshape(-1, 9), _LEB_U], 1).T
)
"""Features (12, P) of the sphere points: u_i u_j (row-major 3 x 3), then u_i."""
_CHUNK: int = 64


@dataclass(frozen=True)
class Nc3DResult:
    """3D-Nc over a batch of events (arrays of shape (B,))."""

    pc: Array
    """Nc = Pc (clipped to <= 1); NaN where the POP iteration failed near the peak."""
    converged: NDArray[np.bool_]
    """POP converged at every time point and the time integral met REL_TOL."""
    t_lo_s: Array
    """Start of the integrated span relative to TCA [s]."""
    t_hi_s: Array
    """End of the integrated span [s]."""
    n_times: NDArray[np.int64]
    """Time points used per event."""
    t_peak_s: Array
    """Time of the largest collision rate relative to TCA [s]."""
    t_quantiles_s: Array
    """Times (B, 17) by which 2, 8, ..., 98 % of Nc has accrued [s]."""


def coppola_bounds(
    r: Array, v: Array, cov_pos: Array, hbr: Array, gamma: float = GAMMA
) -> tuple[Array, Array]:
    """Linear-motion conjunction time bounds (tau0, tau1) [s] (Coppola 2012b eqs. 12-16).

    Shapes: r, v (B, 3) relative state at TCA, cov_pos (B, 3, 3) relative position
    covariance [m^2], hbr (B,) [m]. Infinite where the relative speed is zero.
    """
    vmag = np.linalg.norm(v, axis=-1)
    safe = vmag > 0.0
    xh = v / np.where(safe, vmag, 1.0)[:, None]
    yh = r - xh * np.sum(xh * r, axis=-1)[:, None]
    yn = np.linalg.norm(yh, axis=-1)
    # A miss exactly along v leaves y undefined: any perpendicular will do.
    alt = np.cross(xh, np.eye(3)[np.argmin(np.abs(xh), axis=-1)])
    yh = np.where((yn > 0.0)[:, None], yh / np.where(yn > 0.0, yn, 1.0)[:, None], alt)
    yh = yh / np.linalg.norm(yh, axis=-1)[:, None]
    zh = np.cross(xh, yh)
    rot = np.stack([xh, yh, zh], axis=1)
    ace = rot @ cov_pos @ np.swapaxes(rot, 1, 2)
    rce = np.einsum("bij,bj->bi", rot, r)
    eta2 = ace[:, 0, 0]
    w = ace[:, 1:, 0]
    b = np.linalg.solve(ace[:, 1:, 1:], w[..., None])[..., 0]
    sv2 = np.sqrt(np.maximum(0.0, 2.0 * (eta2 - np.sum(b * w, axis=-1))))
    q0 = np.sum(b * rce[:, 1:], axis=-1)
    btb = np.sum(b * b, axis=-1)
    dmin = -hbr * np.sqrt(btb)
    dmax = hbr * np.sqrt(1.0 + btb)
    ac = float(erfcinv(gamma))
    with np.errstate(divide="ignore"):
        tau0 = np.where(safe, (-ac * sv2 + q0 - dmax) / np.where(safe, vmag, 1.0), -np.inf)
        tau1 = np.where(safe, (ac * sv2 + q0 - dmin) / np.where(safe, vmag, 1.0), np.inf)
    return tau0, tau1


def _inv_clipped(a: Array, floor: Array) -> tuple[Array, Array]:
    """Inverse and log-determinant of symmetric (..., 3, 3) with eigenvalues >= floor (...)."""
    # A non-finite matrix (a POP iterate whose elements failed: unbound orbit) would stop the
    # eigen-solver for the whole batch; it gets NaN out instead, which the callers flag.
    bad: NDArray[np.bool_] = np.asarray(~np.isfinite(a).all(axis=(-1, -2)))
    a = np.where(bad[..., None, None], np.eye(3), a)
    w, q = np.linalg.eigh(a)
    w = np.maximum(w, floor[..., None])
    inv = (q / w[..., None, :]) @ np.swapaxes(q, -1, -2)
    logdet = np.sum(np.log(w), axis=-1)
    return np.where(bad[..., None, None], np.nan, inv), np.where(bad, np.nan, logdet)


def _sym(a: Array) -> Array:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _mv(m: Array, x: Array) -> Array:
    return np.einsum("...ij,...j->...i", m, x)


def _lm_diff(lb: Array, ls: Array) -> Array:
    """Mean-longitude difference lb - ls wrapped to (-pi/2, pi/2] as arcsin(sin(.))."""
    return np.arcsin(np.clip(np.sin(lb - ls), -1.0, 1.0))


def _pop(
    t: Array, e1: Array, q1: Array, e2: Array, q2: Array, hbr: Array, mu: float
) -> tuple[Array, Array, Array, Array, NDArray[np.bool_]]:
    """Peak-overlap expansion for each (event, time) row (Hall 2021 sec. III.B).

    Shapes: t (M,), e* (M, 6), q* (M, 6, 6), hbr (M,). Returns the relative mode position
    and velocity ru, vu (M, 3), the relative (r, v) covariance ps (M, 6, 6), the 3D
    Mahalanobis distance squared of ru (M,) [filled later] and the convergence flags (M,).
    """
    m = t.shape[0]
    floor = (FCLIP * hbr) ** 2
    rem = hbr[:, None, None] ** 2 * np.eye(3)
    xs1, js1 = equinoctial_jacobian(e1, t, mu)
    xs2, js2 = equinoctial_jacobian(e2, t, mu)
    es1, es2 = e1.copy(), e2.copy()
    mup_old = np.full((m, 3), np.nan)
    mup_old2 = np.full((m, 3), np.nan)
    done = np.zeros(m, dtype=bool)
    ok = np.zeros(m, dtype=bool)
    # Each iteration works on the rows still iterating (``a``) only: a row's numbers depend
    # on its own inputs alone, and a finished row's state is left as it was.
    for it in range(POP_MAXITER + 1):
        a = np.nonzero(~done)[0]
        if a.size == 0:
            break
        ea1, ea2, sa1, sa2 = e1[a], e2[a], es1[a], es2[a]
        d1 = np.concatenate([ea1[:, :5] - sa1[:, :5], _lm_diff(ea1[:, 5:], sa1[:, 5:])], axis=1)
        d2 = np.concatenate([ea2[:, :5] - sa2[:, :5], _lm_diff(ea2[:, 5:], sa2[:, 5:])], axis=1)
        j1, j2 = js1[a], js2[a]
        xu1 = xs1[a] + _mv(j1, d1)
        xu2 = xs2[a] + _mv(j2, d2)
        p1 = _sym(j1 @ q1[a] @ np.swapaxes(j1, 1, 2))
        p2 = _sym(j2 @ q2[a] @ np.swapaxes(j2, 1, 2))
        a1inv, _ = _inv_clipped(p1[:, :3, :3], floor[a])
        a2inv, _ = _inv_clipped(p2[:, :3, :3], floor[a])
        sigp = np.linalg.inv(a1inv + a2inv)
        mup = _mv(sigp, _mv(a1inv, xu1[:, :3]) + _mv(a2inv, xu2[:, :3]))
        old, old2 = mup_old[a], mup_old2[a]
        if it > 35:
            mup = 0.5 * (mup + old)
        sig_rem_inv = np.linalg.inv(sigp + rem[a])
        v1p = xu1[:, 3:] + _mv(p1[:, 3:, :3] @ a1inv, mup - xu1[:, :3])
        v2p = xu2[:, 3:] + _mv(p2[:, 3:, :3] @ a2inv, mup - xu2[:, :3])
        if it > 0:
            dm = old - mup
            dmd2 = np.einsum("mi,mij,mj->m", dm, sig_rem_inv, dm)
            dmo = old2 - mup
            dmd2o = np.einsum("mi,mij,mj->m", dmo, sig_rem_inv, dmo)
            # Slow or oscillating iterations are accepted at a looser tolerance, as in Hall's
            # reference implementation (1e-6 until 25 iterations, 1e-3 from 35).
            frac = np.clip((it - 25) / 10.0, 0.0, 1.0)
            tol = np.exp((1.0 - frac) * np.log(POP_TOL) + frac * np.log(1e-3))
            conv = (dmd2 <= POP_TOL) | ((it > 15) & ((dmd2o <= POP_TOL) | (dmd2 <= tol)))
            ok[a[conv]] = True
            done[a[conv]] = True
        if it == POP_MAXITER:
            done[:] = True
        new1 = cartesian_to_equinoctial(np.concatenate([mup, v1p], axis=1), mu)
        new2 = cartesian_to_equinoctial(np.concatenate([mup, v2p], axis=1), mu)
        bad = ~(np.isfinite(new1).all(axis=1) & np.isfinite(new2).all(axis=1))
        done[a[bad]] = True
        ok[a[bad]] = False
        u, tu = a[~bad], t[a[~bad]]
        n1, n2 = new1[~bad], new2[~bad]
        n1[:, 5] = np.mod(n1[:, 5] - n1[:, 0] * tu, 2.0 * np.pi)
        n2[:, 5] = np.mod(n2[:, 5] - n2[:, 0] * tu, 2.0 * np.pi)
        es1[u], es2[u] = n1, n2
        xs1[u], js1[u] = equinoctial_jacobian(n1, tu, mu)
        xs2[u], js2[u] = equinoctial_jacobian(n2, tu, mu)
        mup_old2[a] = old
        mup_old[a] = mup
    d1 = np.concatenate([e1[:, :5] - es1[:, :5], _lm_diff(e1[:, 5:], es1[:, 5:])], axis=1)
    d2 = np.concatenate([e2[:, :5] - es2[:, :5], _lm_diff(e2[:, 5:], es2[:, 5:])], axis=1)
    xu1 = xs1 + _mv(js1, d1)
    xu2 = xs2 + _mv(js2, d2)
    ps = _sym(js1 @ q1 @ np.swapaxes(js1, 1, 2)) + _sym(js2 @ q2 @ np.swapaxes(js2, 1, 2))
    return xu2[:, :3] - xu1[:, :3], xu2[:, 3:] - xu1[:, 3:], ps, mup_old, ok


def _condition_on_position(ps: Array, hbr: Array) -> tuple[Array, Array, Array, Array]:
    """Velocity given position of the relative Gaussian with covariance ps (M, 6, 6).

    Returns A^-1 (M, 3, 3) and ln det A (M,) of the position block (eigenvalues floored at
    (FCLIP * hbr)^2), the regression B = P_vr A^-1 (M, 3, 3) [1/s] and the conditional
    velocity covariance P_vv - B P_rv (M, 3, 3) [m^2/s^2].
    """
    ainv, logdet = _inv_clipped(ps[:, :3, :3], (FCLIP * hbr) ** 2)
    bs = ps[:, 3:, :3] @ ainv
    csp = ps[:, 3:, 3:] - bs @ np.swapaxes(ps[:, 3:, :3], 1, 2)
    return ainv, logdet, bs, csp


def _expected_inflow(u: Array, mv: Array, csp: Array) -> Array:
    """E[max(0, -u . v)] [m/s] for v ~ N(mv, csp) through the outward normals u (P, 3).

    Shapes: mv (M, P, 3) conditional mean velocity at each sphere point, csp (M, 3, 3).
    Returns (M, P) (Coppola 2012a eq. 36).
    """
    nu0 = np.sum(u[None] * mv, axis=-1)
    sig2 = np.einsum("pi,mij,pj->mp", u, csp, u)
    return _inflow(nu0, sig2)


def _inflow(nu0: Array, sig2: Array) -> Array:
    """E[max(0, -n)] for n ~ N(nu0, sig2), elementwise (Coppola 2012a eq. 36)."""
    sig = np.sqrt(np.maximum(sig2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = nu0 / (sig * np.sqrt(2.0))
        flux = sig * (np.exp(-x * x) - np.sqrt(np.pi) * x * erfc(x)) / np.sqrt(2.0 * np.pi)
    # sigma -> 0: the flux is the deterministic inflow max(0, -u.v) (Coppola 2012a eq. 39).
    return np.where(sig2 > 0.0, flux, np.maximum(0.0, -nu0))


def _sphere_rate(ru: Array, vu: Array, ps: Array, hbr: Array) -> tuple[Array, Array]:
    """Collision rate Ncdot (M,) [1/s] and Mahalanobis distance^2 of ru (M,).

    At the sphere point r = h u (dr = h u - ru) the integrand needs three quadratic forms in
    u, each a 12-term polynomial in the point's features (u_i u_j, u_i) (`_LEB_F`):
    dr^T A^-1 dr = h^2 u^T A^-1 u - 2 h u^T A^-1 ru + ru^T A^-1 ru, the inflow mean
    u . (vu + B dr) = h u^T B u + u . (vu - B ru) and its variance u^T Csp u; one product
    per chunk gives them at every point (the sums of forming dr and B dr point by point, in
    another order: equal to round-off).
    """
    ainv, logdet, bs, csp = _condition_on_position(ps, hbr)
    log_z = 1.5 * np.log(2.0 * np.pi) + 0.5 * logdet
    md2 = np.einsum("mi,mij,mj->m", ru, ainv, ru)
    m = ru.shape[0]
    h = hbr[:, None]
    coef = np.zeros((3, m, 12))
    coef[0, :, :9] = h**2 * ainv.reshape(m, 9)
    coef[0, :, 9:] = -2.0 * h * _mv(ainv, ru)
    coef[1, :, :9] = h * bs.reshape(m, 9)
    coef[1, :, 9:] = vu - _mv(bs, ru)
    coef[2, :, :9] = csp.reshape(m, 9)
    out = np.empty(m)
    for s in range(0, m, _CHUNK):
        sl = slice(s, s + _CHUNK)
        # einsum, not matmul: no BLAS threads contending in the closed loop, and each
        # point's sums in a fixed order whatever the batch.
        d2, nu0, sig2 = np.einsum("nmk,kp->nmp", coef[:, sl], _LEB_F)
        flux = _inflow(nu0, sig2)
        dens = np.exp(-log_z[sl, None] - 0.5 * (d2 + md2[sl, None]))
        out[sl] = hbr[sl] ** 2 * np.sum(flux * dens * _LEB_W, axis=-1)
    out = np.where(out > 1e-300, out, 0.0)
    return out, md2


def _rate(
    t: Array, e1: Array, q1: Array, e2: Array, q2: Array, hbr: Array, mu: float
) -> tuple[Array, NDArray[np.bool_]]:
    """Ncdot at rows of (event, time), flattened: shapes (M,) each."""
    ru, vu, ps, _, ok = _pop(t, e1, q1, e2, q2, hbr, mu)
    rate, _ = _sphere_rate(ru, vu, ps, hbr)
    return np.where(ok, rate, 0.0), ok


def _segment_limits(e1: Array, e2: Array, taum: Array, mu: float) -> tuple[Array, Array]:
    """Times of the mean-separation maxima bracketing TCA [s] (else +-half the shorter period)."""
    p1 = 2.0 * np.pi / e1[:, 0]
    p2 = 2.0 * np.pi / e2[:, 0]
    span = np.minimum(1.1 * np.maximum(p1, p2), 2.2 * np.minimum(p1, p2))
    s = np.linspace(-1.0, 1.0, 2001)
    ts = span[:, None] * s
    x1 = equinoctial_to_cartesian(e1[:, None, :], ts, mu)
    x2 = equinoctial_to_cartesian(e2[:, None, :], ts, mu)
    d2 = np.sum((x2[..., :3] - x1[..., :3]) ** 2, axis=-1)
    half = 0.5 * np.minimum(p1, p2)
    lo, hi = -half.copy(), half.copy()
    peak = np.zeros_like(d2, dtype=bool)
    peak[:, 1:-1] = (d2[:, 1:-1] >= d2[:, :-2]) & (d2[:, 1:-1] >= d2[:, 2:])
    for b in range(e1.shape[0]):
        tp = ts[b][peak[b]]
        below = tp[tp < min(0.0, taum[b])]
        above = tp[tp > max(0.0, taum[b])]
        if below.size and above.size:
            lo[b], hi[b] = below.max(), above.min()
    return lo, hi


def _quantile_times(t: Array, y: Array) -> Array:
    """Times (B, 17) at which the cumulative trapezoid integral reaches ``QUANTILES``."""
    cum = np.concatenate(
        [np.zeros((t.shape[0], 1)), np.cumsum(0.5 * (y[:, 1:] + y[:, :-1]) * np.diff(t), 1)], 1
    )
    tot = np.where(cum[:, -1] > 0.0, cum[:, -1], 1.0)
    return np.stack(
        [np.interp(QUANTILES, c / tt, ti) for c, tt, ti in zip(cum, tot, t, strict=True)]
    )


def _trapz(t: Array, y: Array) -> Array:
    return np.sum(0.5 * (y[:, 1:] + y[:, :-1]) * np.diff(t, axis=1), axis=1)


def nc3d_batch(
    r1: Array,
    v1: Array,
    cov1: Array,
    r2: Array,
    v2: Array,
    cov2: Array,
    hbr: Array,
    mu: float = MU_EARTH,
    t_limit_s: Array | float | None = None,
) -> Nc3DResult:
    """Hall (2021) 3D-Nc for B events at once.

    Shapes: r* (B, 3) [m], v* (B, 3) [m/s], cov* (B, 6, 6) ECI [m^2, m^2/s, m^2/s^2],
    hbr (B,) [m]. States are each object's mean at the nominal TCA; inputs are assumed
    validated (see :mod:`hybridorbit.conjunction.api`). ``t_limit_s`` (scalar or (B,)) bounds
    the integration to [-t_limit_s, t_limit_s] about the nominal TCA (CARA's
    ``Tmin_limit``/``Tmax_limit``; Alfano's 2009 cases are defined over such intervals): the
    whole interval is integrated from a dense start (``N_START_LIMIT`` points, as CARA's
    ``Neph = 1000``), so that repeated close approaches inside it (slow GEO pairs drift apart
    and return) are all counted; default: the one encounter segment between the
    mean-separation maxima, found adaptively.
    """
    nb = r1.shape[0]
    r1, v1, cov1, r2, v2, cov2, _ = reorient_retrograde(r1, v1, cov1, r2, v2, cov2)
    x1 = np.concatenate([r1, v1], axis=1)
    x2 = np.concatenate([r2, v2], axis=1)
    e1 = cartesian_to_equinoctial(x1, mu)
    e2 = cartesian_to_equinoctial(x2, mu)
    _, j1 = equinoctial_jacobian(e1, 0.0, mu)
    _, j2 = equinoctial_jacobian(e2, 0.0, mu)
    k1 = np.linalg.inv(j1)
    k2 = np.linalg.inv(j2)
    q1 = _sym(k1 @ cov1 @ np.swapaxes(k1, 1, 2))
    q2 = _sym(k2 @ cov2 @ np.swapaxes(k2, 1, 2))
    tau0, tau1 = coppola_bounds(r2 - r1, v2 - v1, cov1[:, :3, :3] + cov2[:, :3, :3], hbr)
    taum = np.where(np.isfinite(tau0 + tau1), 0.5 * (tau0 + tau1), 0.0)
    t_min, t_max = _segment_limits(e1, e2, taum, mu)
    lo = np.maximum(tau0, t_min)
    hi = np.minimum(tau1, t_max)
    outside = (hi <= lo) | ~np.isfinite(lo) | ~np.isfinite(hi)
    lo = np.where(outside, t_min, lo)
    hi = np.where(outside, t_max, hi)

    def rates(idx: NDArray[np.int64], t: Array) -> tuple[Array, NDArray[np.bool_]]:
        k = t.shape[1]
        rows = np.repeat(idx, k)
        out, ok = _rate(t.ravel(), e1[rows], q1[rows], e2[rows], q2[rows], hbr[rows], mu)
        # A rate that could not be formed counts 0 and marks the event not converged.
        bad = ~np.isfinite(out)
        out, ok = np.where(bad, 0.0, out), ok & ~bad
        return out.reshape(len(idx), k), ok.reshape(len(idx), k)

    pc = np.zeros(nb)
    conv = np.zeros(nb, dtype=bool)
    n_times = np.zeros(nb, dtype=np.int64)
    t_peak = np.zeros(nb)
    t_q = np.zeros((nb, QUANTILES.size))
    n = N_START
    n_max = N_MAX
    todo = np.arange(nb)
    if t_limit_s is not None:
        tl = np.broadcast_to(np.asarray(t_limit_s, dtype=np.float64), (nb,))
        lo, hi = -tl.copy(), tl.copy()
        n, n_max = N_START_LIMIT, N_MAX_LIMIT
        todo = todo[:0]  # no adaptive window
    # Stage 1: push each window's edges out while the rate there is not negligible.
    s = np.linspace(0.0, 1.0, N_START)
    # An event whose trimmed window is its last grid keeps that grid's rates for stage 2.
    reuse = np.zeros(nb, dtype=bool)
    t_reuse = np.zeros((nb, N_START))
    y_reuse = np.zeros((nb, N_START))
    ok_reuse = np.zeros((nb, N_START), dtype=bool)
    for _ in range(12 if todo.size else 0):
        t = lo[todo, None] + (hi - lo)[todo, None] * s
        y, _ok = rates(todo, t)
        peak = y.max(axis=1)
        width = hi[todo] - lo[todo]
        grow_lo = (y[:, 0] > EDGE_REL * peak) & (lo[todo] > t_min[todo])
        grow_hi = (y[:, -1] > EDGE_REL * peak) & (hi[todo] < t_max[todo])
        lo[todo] = np.where(grow_lo, np.maximum(lo[todo] - width, t_min[todo]), lo[todo])
        hi[todo] = np.where(grow_hi, np.minimum(hi[todo] + width, t_max[todo]), hi[todo])
        # Then trim to the part that carries the rate (one grid step of margin).
        sig = y > EDGE_REL * peak[:, None]
        keep = ~(grow_lo | grow_hi) & sig.any(axis=1)
        for i in np.nonzero(keep)[0]:
            nz = np.nonzero(sig[i])[0]
            a, b = max(nz[0] - 1, 0), min(nz[-1] + 1, N_START - 1)
            lo[todo[i]], hi[todo[i]] = t[i, a], t[i, b]
            if a == 0 and b == N_START - 1:
                reuse[todo[i]] = True
                t_reuse[todo[i]], y_reuse[todo[i]], ok_reuse[todo[i]] = t[i], y[i], _ok[i]
        todo = todo[~keep & (peak > 0.0)]
        if todo.size == 0:
            break
    # Stage 2: halve the step until successive Romberg (Simpson) estimates agree.
    todo = np.arange(nb)
    t = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, n)
    # Stage 1's grid of a reused event is this one (lo + (hi - lo) s on the same lo, hi, to
    # the round-off of hi = lo + (hi - lo)): its rates, not a second evaluation.
    # (Only the adaptive window reuses: there n is N_START, as stage 1's grid.)
    y, ok = np.zeros((nb, n)), np.zeros((nb, n), dtype=bool)
    if reuse.any():
        t[reuse], y[reuse], ok[reuse] = t_reuse[reuse], y_reuse[reuse], ok_reuse[reuse]
    fresh = np.nonzero(~reuse)[0]
    if fresh.size:
        y[fresh], ok[fresh] = rates(fresh, t[fresh])
    prev_trap = _trapz(t, y)
    prev_est = prev_trap.copy()
    all_ok = np.asarray(ok.all(axis=1), dtype=bool)
    while todo.size and n < n_max:
        n2 = 2 * n - 1
        mid = 0.5 * (t[:, 1:] + t[:, :-1])
        ym, okm = rates(todo, mid)
        tt = np.empty((len(todo), n2))
        yy = np.empty((len(todo), n2))
        tt[:, 0::2], tt[:, 1::2] = t, mid
        yy[:, 0::2], yy[:, 1::2] = y, ym
        trap = _trapz(tt, yy)
        est = (4.0 * trap - prev_trap) / 3.0
        all_ok[todo] &= okm.all(axis=1)
        good = np.abs(est - prev_est) <= REL_TOL * np.abs(est)
        pc[todo] = est
        t_peak[todo] = tt[np.arange(len(todo)), np.argmax(yy, axis=1)]
        t_q[todo] = _quantile_times(tt, yy)
        n_times[todo] = n2
        conv[todo[good]] = True
        keep = ~good
        todo, t, y = todo[keep], tt[keep], yy[keep]
        prev_trap, prev_est = trap[keep], est[keep]
        n = n2
    pc = np.clip(pc, 0.0, 1.0)
    return Nc3DResult(
        pc=pc,
        converged=conv & all_ok,
        t_lo_s=lo,
        t_hi_s=hi,
        n_times=n_times,
        t_peak_s=t_peak,
        t_quantiles_s=t_q,
    )


def equinoctial_gaussians(
    r1: Array, v1: Array, cov1: Array, r2: Array, v2: Array, cov2: Array, mu: float = MU_EARTH
) -> tuple[Array, Array, Array, Array]:
    """Mean elements (B, 6) and element covariances (B, 6, 6) of both objects at TCA, in the
    frame of :func:`~hybridorbit.conjunction.equinoctial.reorient_retrograde` (the input
    frame unless an orbit is near retrograde)."""
    r1, v1, cov1, r2, v2, cov2, _ = reorient_retrograde(r1, v1, cov1, r2, v2, cov2)
    out = []
    for r, v, c in ((r1, v1, cov1), (r2, v2, cov2)):
        e = cartesian_to_equinoctial(np.concatenate([r, v], axis=1), mu)
        _, j = equinoctial_jacobian(e, 0.0, mu)
        k = np.linalg.inv(j)
        out += [e, _sym(k @ c @ np.swapaxes(k, 1, 2))]
    return out[0], out[1], out[2], out[3]


def curvilinear_q(
    t: Array, e1: Array, q1: Array, e2: Array, q2: Array, hbr: Array, mu: float = MU_EARTH
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Hall's modified Mahalanobis function Q(t) = MD^2 + ln det A at the POP, and |v_u|.

    Shapes: t (B, k) [s]; elements and covariances (B, 6) / (B, 6, 6); hbr (B,).
    Returns Q (B, k) (A in m^2), the relative mode speed (B, k) [m/s] and POP convergence.
    """
    b, k = t.shape
    rows = np.repeat(np.arange(b), k)
    ru, vu, ps, _, ok = _pop(t.ravel(), e1[rows], q1[rows], e2[rows], q2[rows], hbr[rows], mu)
    ainv, logdet = _inv_clipped(ps[:, :3, :3], (FCLIP * hbr[rows]) ** 2)
    md2 = np.einsum("mi,mij,mj->m", ru, ainv, ru)
    q = (md2 + logdet).reshape(b, k)
    return q, np.linalg.norm(vu, axis=1).reshape(b, k), ok.reshape(b, k)
