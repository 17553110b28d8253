"""Short-term conjunction assessment: closest approach, encounter plane, collision probability.

Model (the standard short-encounter assumptions, Foster & Estes 1992; Chan 2008 ch. 2-4):
relative motion is rectilinear near closest approach, position errors are Gaussian with the
combined (primary + secondary) covariance, velocity errors are neglected, and both bodies are
enclosed in one sphere of radius ``hard_body_radius``. The collision probability is then the
2D Gaussian, projected on the encounter plane (perpendicular to the relative velocity),
integrated over the hard-body disc.

Methods
-------
- ``"foster"``: numerical integration of the projected Gaussian over the disc (Foster & Estes
  1992). The chord-wise integral is done in closed form with erf/erfc (as NASA CARA's
  Pc2D_Foster does), the remaining 1D integral by composite Gauss-Legendre on x = R sin t
  (smooth in t) over the part of the disc within 12 sigma of the mean. Accurate to ~1e-12
  relative, including Pc far below 1e-100, batched.
- ``"chan"``: Chan's series (Chan 1997; Chan 2008 eq. 5.36), exact for an isotropic projected
  covariance and an approximation otherwise (it replaces the disc by the equal-area ellipse
  aligned with the covariance; its error grows like (R / sigma)^2 times the anisotropy).
  Evaluated as a Poisson-weighted sum of regularised incomplete gamma functions.

Units: metres, metres per second, m^2 for covariances (any consistent unit works: Pc is
dimensionless and scale-free).
"""

from __future__ import annotations

import logging
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import erfc, gammainc, gammaln

__all__ = [
    "COV_EIG_FLOOR_REL",
    "COV_NEG_TOL_REL",
    "closest_approach",
    "collision_probability_2d",
    "encounter_frame",
    "foster_at_tca",
    "foster_pc",
    "miss_at_nominal_tca",
    "remediate_covariance",
]

_log = logging.getLogger(__name__)

COV_NEG_TOL_REL: float = 1e-6
"""Eigenvalues below -COV_NEG_TOL_REL * lambda_max make a covariance "clearly not PSD"."""

COV_EIG_FLOOR_REL: float = 1e-12
"""Eigenvalues below COV_EIG_FLOOR_REL * lambda_max are raised to that floor (sigma ratio 1e-6)."""

_N_PANELS: int = 16
_N_NODES: int = 16
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_N_NODES)
_CUTOFF_SIGMA: float = 12.0  # Gaussian mass beyond 12 sigma is below 1e-32


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------


def closest_approach(
    r_rel: ArrayLike, v_rel: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Time, vector and distance of closest approach for rectilinear relative motion.

    Shapes: r_rel (..., 3) m, v_rel (..., 3) m/s -> t_ca (...) s, miss (..., 3) m, d (...) m.

    rho(t) = r_rel + t v_rel is closest at t_ca = -(r_rel . v_rel) / |v_rel|^2 (the minimum of
    |rho|^2). ``t_ca`` may be negative (closest approach already passed). With zero relative
    velocity the separation is constant: t_ca = 0 and the miss vector is r_rel.
    """
    r = np.asarray(r_rel, dtype=np.float64)
    v = np.asarray(v_rel, dtype=np.float64)
    if r.shape[-1:] != (3,) or v.shape[-1:] != (3,):
        raise ValueError(f"r_rel and v_rel must have shape (..., 3), got {r.shape}, {v.shape}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(v))):
        raise ValueError("r_rel and v_rel must be finite")
    vv = np.sum(v * v, axis=-1)
    rv = np.sum(r * v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        t_ca = np.where(vv > 0.0, -rv / np.where(vv > 0.0, vv, 1.0), 0.0)
    miss = r + t_ca[..., None] * v
    return t_ca, miss, np.linalg.norm(miss, axis=-1)


def encounter_frame(r_rel: ArrayLike, v_rel: ArrayLike) -> NDArray[np.float64]:
    """Orthonormal basis of the encounter plane (perpendicular to the relative velocity).

    Shapes: r_rel (..., 3), v_rel (..., 3) -> B (..., 2, 3); rows e_x, e_y, so that
    ``B @ d`` projects a 3-vector d on the plane and ``B @ C @ B.T`` a covariance.

    e_y is along the miss vector at closest approach and e_x = e_y x e_z with e_z the unit
    relative velocity (Chan 2008 sec. 2.2 encounter frame, with the miss on one axis). For a
    zero miss (head-on through the origin) e_y is any direction perpendicular to e_z, chosen
    deterministically. Raises ValueError when the relative velocity is zero (no plane).
    """
    r = np.asarray(r_rel, dtype=np.float64)
    v = np.asarray(v_rel, dtype=np.float64)
    _, miss, _ = closest_approach(r, v)
    vn = np.linalg.norm(v, axis=-1)
    if np.any(vn == 0.0):
        raise ValueError("v_rel must be non-zero (|v_rel| > 0 m/s) to define an encounter plane")
    ez = v / vn[..., None]
    ey = miss - np.sum(miss * ez, axis=-1)[..., None] * ez
    eyn = np.linalg.norm(ey, axis=-1)
    small = eyn <= 1e-12 * np.maximum(np.linalg.norm(r, axis=-1), 1.0)
    if np.any(small):
        # Miss is zero: take the coordinate axis least aligned with e_z, made perpendicular.
        k = np.argmin(np.abs(ez), axis=-1)
        alt = np.zeros_like(ez)
        np.put_along_axis(alt, k[..., None], 1.0, axis=-1)
        alt = alt - np.sum(alt * ez, axis=-1)[..., None] * ez
        ey = np.where(small[..., None], alt, ey)
        eyn = np.linalg.norm(ey, axis=-1)
    ey = ey / eyn[..., None]
    ex = np.cross(ey, ez)
    return np.stack([ex, ey], axis=-2)


# ---------------------------------------------------------------------------------------------
# Covariance checks
# ---------------------------------------------------------------------------------------------


def miss_at_nominal_tca(r_rel: ArrayLike, v_rel: ArrayLike) -> NDArray[np.float64]:
    """The miss a CDM's 2D Pc integrates: |r_rel| along the encounter-plane direction.

    Shapes (..., 3) -> (..., 3), perpendicular to v_rel. NASA CARA's 2D methods (PcCircle,
    Pc2D_Foster, PcElrod, FrisbeeMaxPc) take the message's TCA as the time of closest approach
    and put the whole miss distance |r2 - r1| in the plane; a projection of r_rel instead moves
    the states to the rectilinear TCA, which differs where the states are not exactly at TCA
    (AQUA vs NOAA 16 DEB of the shared CDMs: r_rel 1.2 deg off the plane, 72.6 m miss, Pc
    2.2e-3 apart). ``foster_pc`` of this vector is CARA's Pc2D_NoAdj (27 shared CDMs within
    2.4e-8); at an exact TCA both conventions give the same vector.
    """
    r = np.asarray(r_rel, dtype=np.float64)
    e_miss = encounter_frame(r, v_rel)[..., 1, :]  # the plane's axis along the miss
    return e_miss * np.linalg.norm(r, axis=-1)[..., None]


def remediate_covariance(
    cov: ArrayLike,
    neg_tol_rel: float = COV_NEG_TOL_REL,
    floor_rel: float = COV_EIG_FLOOR_REL,
) -> NDArray[np.float64]:
    """Symmetrise a covariance and clip tiny negative or zero eigenvalues.

    Shapes: cov (..., n, n) -> (..., n, n), same unit (m^2).

    Steps: (1) reject non-finite input; (2) C <- (C + C^T) / 2 (removes round-off asymmetry
    from upstream transforms); (3) eigen-decompose; reject when lambda_max <= 0 or
    lambda_min < -neg_tol_rel * lambda_max (clearly not PSD: a real modelling error, not
    round-off); (4) raise eigenvalues below floor_rel * lambda_max to that floor and rebuild.
    This is the eigenvalue-clipping remediation of Hall et al. (2017, "Remediating
    non-positive-definite state covariances for collision probability estimation", AAS
    17-567), with an explicit relative floor so that the 2D Gaussian stays non-degenerate.
    """
    c = np.asarray(cov, dtype=np.float64)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise ValueError(f"cov must have shape (..., n, n), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cov must be finite (found NaN or inf)")
    c = 0.5 * (c + np.swapaxes(c, -1, -2))
    w, q = np.linalg.eigh(c)
    wmax = w[..., -1]
    if np.any(wmax <= 0.0):
        raise ValueError(
            f"cov must be positive semi-definite with a positive eigenvalue; largest "
            f"eigenvalue {float(np.min(wmax)):.6g} m^2 (allowed: > 0)"
        )
    wmin = w[..., 0]
    ratio = wmin / wmax
    if np.any(ratio < -neg_tol_rel):
        raise ValueError(
            f"cov is not positive semi-definite: eigenvalue ratio lambda_min/lambda_max="
            f"{float(np.min(ratio)):.3g} (allowed >= -{neg_tol_rel:g}; larger negative "
            "eigenvalues are not round-off)"
        )
    floor = floor_rel * wmax[..., None]
    clipped = w < floor
    if np.any(clipped):
        _log.debug("remediate_covariance: clipped %d eigenvalue(s) to the floor", clipped.sum())
        w = np.maximum(w, floor)
        c = (q * w[..., None, :]) @ np.swapaxes(q, -1, -2)
    return c


# ---------------------------------------------------------------------------------------------
# Collision probability
# ---------------------------------------------------------------------------------------------


def _principal_2d(
    miss: NDArray[np.float64], cov2: NDArray[np.float64]
) -> tuple[NDArray[np.float64], ...]:
    """Rotate to the covariance principal axes: returns xm, ym, sx, sy with sx >= sy."""
    w, q = np.linalg.eigh(cov2)  # ascending: column 1 is the major axis
    major = q[..., :, 1]
    minor = q[..., :, 0]
    xm = np.sum(miss * major, axis=-1)
    ym = np.sum(miss * minor, axis=-1)
    return xm, ym, np.sqrt(w[..., 1]), np.sqrt(w[..., 0])


def _pc_foster(
    xm: NDArray[np.float64],
    ym: NDArray[np.float64],
    sx: NDArray[np.float64],
    sy: NDArray[np.float64],
    radius: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Foster 2D Pc with x along the major axis (sx >= sy), vectorised.

    Pc = int_{-R}^{R} N(x; xm, sx) P(|y - ym| stays inside the chord at x) dx, with the
    y-integral in closed form: 0.5 [erfc((|ym| - h)/(sqrt2 sy)) - erfc((|ym| + h)/(sqrt2 sy))],
    h = sqrt(R^2 - x^2) (erfc form keeps relative accuracy when Pc is tiny). With x = R sin t
    the integrand is smooth in t; integrate over the t-range where the x-Gaussian is within
    12 sigma of its mean.
    """
    ay = np.abs(ym)
    lo_x = np.clip((xm - _CUTOFF_SIGMA * sx) / radius, -1.0, 1.0)
    hi_x = np.clip((xm + _CUTOFF_SIGMA * sx) / radius, -1.0, 1.0)
    t_lo = np.arcsin(lo_x)
    t_hi = np.arcsin(hi_x)
    # The chord factor steps from 0 to 1 where the chord half-length h = R cos t crosses |ym|,
    # over a width of about sy / |x_step| in t: when sy << R that step is sharp, so panel
    # edges are packed around t = +-acos(|ym| / R) as well as spread uniformly.
    t_step = np.arccos(np.clip(ay / radius, 0.0, 1.0))
    x_step = radius * np.sin(t_step)
    dt = np.minimum(sy / np.maximum(x_step, sy), 1.0)
    offs = np.array([-16.0, -4.0, -1.0, 0.0, 1.0, 4.0, 16.0])
    around = np.concatenate(
        [
            t_step[..., None] + dt[..., None] * offs,
            -t_step[..., None] + dt[..., None] * offs,
        ],
        axis=-1,
    )
    uniform = t_lo[..., None] + (t_hi - t_lo)[..., None] * np.linspace(0.0, 1.0, _N_PANELS + 1)
    edges = np.concatenate([uniform, np.clip(around, t_lo[..., None], t_hi[..., None])], axis=-1)
    edges = np.sort(edges, axis=-1)
    half = 0.5 * (edges[..., 1:] - edges[..., :-1])
    mid = 0.5 * (edges[..., 1:] + edges[..., :-1])
    t = mid[..., None] + half[..., None] * _GL_X
    wts = half[..., None] * _GL_W
    rr = radius[..., None, None]
    x = rr * np.sin(t)
    h = rr * np.cos(t)
    sx_ = sx[..., None, None]
    sy_ = sy[..., None, None]
    gx = np.exp(-0.5 * ((x - xm[..., None, None]) / sx_) ** 2) / (np.sqrt(2.0 * np.pi) * sx_)
    a = ay[..., None, None]
    chord = 0.5 * (erfc((a - h) / (np.sqrt(2.0) * sy_)) - erfc((a + h) / (np.sqrt(2.0) * sy_)))
    integrand = gx * chord * h  # dx = R cos t dt = h dt
    pc = np.sum(integrand * wts, axis=(-2, -1))
    return np.clip(pc, 0.0, 1.0)


def _pc_chan(
    xm: NDArray[np.float64],
    ym: NDArray[np.float64],
    sx: NDArray[np.float64],
    sy: NDArray[np.float64],
    radius: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Chan's series (Chan 2008 eq. 5.36), vectorised.

    Pc = sum_m e^{-v/2} (v/2)^m / m! * [1 - e^{-u/2} sum_{k<=m} (u/2)^k / k!], with
    u = R^2 / (sx sy) and v = xm^2/sx^2 + ym^2/sy^2; the bracket is the regularised lower
    incomplete gamma P(m + 1, u/2), and the weights a Poisson(v/2) pmf (summed in logs).
    """
    u = radius**2 / (sx * sy)
    v = (xm / sx) ** 2 + (ym / sy) ** 2
    lam = 0.5 * v
    m_max = int(np.max(lam + 12.0 * np.sqrt(lam) + 40.0))
    m = np.arange(m_max + 1, dtype=np.float64)
    lam_ = lam[..., None]
    with np.errstate(divide="ignore"):
        log_w = np.where(lam_ > 0.0, m * np.log(np.where(lam_ > 0.0, lam_, 1.0)), 0.0)
    log_w = np.where((lam_ == 0.0) & (m > 0), -np.inf, log_w) - lam_ - gammaln(m + 1.0)
    terms = np.exp(log_w) * gammainc(m + 1.0, 0.5 * u[..., None])
    return np.clip(np.sum(terms, axis=-1), 0.0, 1.0)


def collision_probability_2d(
    miss_2d: ArrayLike,
    cov_2d: ArrayLike,
    hard_body_radius: ArrayLike,
    method: Literal["foster", "chan"] = "foster",
) -> NDArray[np.float64]:
    """Pc from the encounter-plane miss vector and 2D covariance.

    Shapes: miss_2d (..., 2) m, cov_2d (..., 2, 2) m^2, hard_body_radius (...) or scalar m
    -> Pc (...) in [0, 1].

    The covariance is remediated (:func:`remediate_covariance`) first.
    """
    if method not in ("foster", "chan"):
        raise ValueError(f"method={method!r} must be 'foster' or 'chan'")
    m = np.asarray(miss_2d, dtype=np.float64)
    if m.shape[-1:] != (2,):
        raise ValueError(f"miss_2d must have shape (..., 2), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("miss_2d must be finite")
    c = remediate_covariance(cov_2d)
    if c.shape[-2:] != (2, 2):
        raise ValueError(f"cov_2d must have shape (..., 2, 2), got {c.shape}")
    radius = np.asarray(hard_body_radius, dtype=np.float64)
    if not np.all(np.isfinite(radius)) or np.any(radius <= 0.0):
        raise ValueError(f"hard_body_radius={radius} m must be finite and > 0")
    shape = np.broadcast_shapes(m.shape[:-1], c.shape[:-2], radius.shape)
    m = np.broadcast_to(m, (*shape, 2))
    c = np.broadcast_to(c, (*shape, 2, 2))
    radius = np.broadcast_to(radius, shape)
    xm, ym, sx, sy = _principal_2d(m, c)
    fn = _pc_foster if method == "foster" else _pc_chan
    return fn(xm, ym, sx, sy, radius)


def foster_pc(
    r_rel: ArrayLike,
    v_rel: ArrayLike,
    cov: ArrayLike,
    hard_body_radius: ArrayLike,
    method: Literal["foster", "chan"] = "foster",
) -> NDArray[np.float64]:
    """Probability of collision for a short-term encounter (Foster & Estes 1992).

    Shapes: r_rel (..., 3) m, v_rel (..., 3) m/s, cov (..., 3, 3) m^2 (combined relative
    position covariance at closest approach), hard_body_radius (...) or scalar m
    -> Pc (...) in [0, 1]; returned as a 0-d array for single inputs.

    r_rel and v_rel are secondary minus primary (or the reverse; Pc is symmetric), at any
    epoch near closest approach: projecting on the encounter plane removes the along-velocity
    component, so the rectilinear propagation to TCA is implicit. The 3x3 covariance is
    checked and remediated (:func:`remediate_covariance`), projected (B C B^T with B from
    :func:`encounter_frame`), and the 2D Gaussian integrated over the disc of radius
    ``hard_body_radius``.

    :param method: ``"foster"`` (numerical integration, the reference) or ``"chan"``
        (Chan's series; exact for isotropic projected covariance, approximate otherwise).
    :raises ValueError: non-finite input, zero relative velocity, hard_body_radius <= 0, a
        covariance that is not PSD beyond round-off, or an unknown method.
    """
    if method not in ("foster", "chan"):
        raise ValueError(f"method={method!r} must be 'foster' or 'chan'")
    c = remediate_covariance(cov)
    if c.shape[-2:] != (3, 3):
        raise ValueError(f"cov must have shape (..., 3, 3), got {c.shape}")
    b = encounter_frame(r_rel, v_rel)
    r = np.asarray(r_rel, dtype=np.float64)
    miss_2d = np.einsum("...ij,...j->...i", b, r)
    cov_2d = b @ c @ np.swapaxes(b, -1, -2)
    return collision_probability_2d(miss_2d, cov_2d, hard_body_radius, method=method)


def foster_at_tca(
    r1: NDArray[np.float64],
    v1: NDArray[np.float64],
    c1: NDArray[np.float64],
    r2: NDArray[np.float64],
    v2: NDArray[np.float64],
    c2: NDArray[np.float64],
    hbr: ArrayLike,
    scale: ArrayLike = 1.0,
) -> NDArray[np.float64]:
    """Foster Pc (B,) of B events at a CDM's TCA as CARA integrates it (`miss_at_nominal_tca`),
    both position covariances summed and scaled by ``scale`` (scalar or (B,))."""
    cov = (c1[:, :3, :3] + c2[:, :3, :3]) * np.asarray(scale)[..., None, None]
    return np.atleast_1d(foster_pc(miss_at_nominal_tca(r2 - r1, v2 - v1), v2 - v1, cov, hbr))
