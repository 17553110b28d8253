"""Elrod's 2D Pc: the error-function form integrated by Gauss-Chebyshev quadrature.

Elrod (2019, Baylor University dissertation; the method of NASA CARA's PcElrod): factor the
encounter-plane covariance as C = U U^T with U upper triangular, U = [[a, b], [0, c]], with the
first axis along the miss (length x0). With (x, z) = U (u1, u2), u ~ N(0, I), the hard-body
disc |(x0 + x, z)| < R is reached only for |u2| < s = R / c, and then u1 lies in an interval,
so the inner integral is closed form:

    Pc = int_{-s}^{s} phi(u2) [erfc((m - h) / (a sqrt2)) - erfc((m + h) / (a sqrt2))] / 2 du2,

m = x0 + b u2, h = sqrt(R^2 - c^2 u2^2). The outer integral is done by N-point
Gauss-Chebyshev quadrature (first kind, nodes t_k = cos((2k - 1) pi / 2N), u2 = s t, the
weight sqrt(1 - t^2) restored), N = 64 as CARA's default. Batched; shapes (..., 2) miss and
(..., 2, 2) covariance.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import erfc

__all__ = ["CHEBYSHEV_ORDER", "pc_elrod"]

CHEBYSHEV_ORDER: int = 64

_K = np.arange(1, CHEBYSHEV_ORDER + 1)
_T = np.cos((2.0 * _K - 1.0) * np.pi / (2.0 * CHEBYSHEV_ORDER))
_W = np.pi / CHEBYSHEV_ORDER * np.sqrt(1.0 - _T**2)


def pc_elrod(miss_2d: NDArray[Any], cov_2d: NDArray[Any], hbr: NDArray[Any]) -> NDArray[Any]:
    """Pc (...) from encounter-plane misses (..., 2) [m], covariances (..., 2, 2) [m^2], HBR [m]."""
    x0 = np.linalg.norm(miss_2d, axis=-1)
    ex = np.where(
        (x0 > 0.0)[..., None], miss_2d / np.where(x0 > 0.0, x0, 1.0)[..., None], [1.0, 0.0]
    )
    ez = np.stack([-ex[..., 1], ex[..., 0]], axis=-1)
    rot = np.stack([ex, ez], axis=-2)
    c = rot @ cov_2d @ np.swapaxes(rot, -1, -2)
    cz = np.sqrt(c[..., 1, 1])
    b = c[..., 0, 1] / cz
    a = np.sqrt(np.maximum(c[..., 0, 0] - b * b, 0.0))
    s = hbr / cz
    u2 = s[..., None] * _T
    h = np.sqrt(np.maximum(hbr[..., None] ** 2 - (cz[..., None] * u2) ** 2, 0.0))
    den = np.sqrt(2.0) * a[..., None]
    off = x0[..., None] + b[..., None] * u2
    inner = 0.5 * (erfc((off - h) / den) - erfc((off + h) / den))
    phi = np.exp(-0.5 * u2 * u2) / np.sqrt(2.0 * np.pi)
    return np.clip(s * np.sum(_W * phi * inner, axis=-1), 0.0, 1.0)
