"""Multi-start projected Newton over a box, every start advanced by one vectorised cost call.

For small smooth problems whose cost is cheap per point but expensive per call (a batched
Lambert solve costs about as much for 200 points as for one): each iteration evaluates the 3^n
central-difference stencil of every active start in ONE call (gradient and Hessian by central
differences, Nocedal and Wright 2006 sec. 8.1), takes the Newton direction of the
eigenvalue-modified Hessian (|lambda|, floored: a descent direction where the Hessian is
indefinite, sec. 3.4), and tries a geometric ladder of step lengths along it in a second call
(a backtracking line search done all at once), every point projected onto the box. A start
whose best step does not lower its cost shrinks its stencil; it stops below ``h_min``.

Why not Nelder-Mead: it is sequential (one point per call: hundreds of calls per solve), and on
the transfer planner's long curved valley it stalls short of the optimum on some geometries
(a test compares both on random transfers).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = ["newton_search"]

_LADDER = 2.0 ** -np.arange(0, 12)
"""Step lengths tried along each Newton direction (1 down to 1/2048)."""


def _stencil(n_dim: int) -> Array:
    """The 3^n_dim offsets {-1, 0, 1}^n_dim, C order (n_dim = last axis varies fastest)."""
    axis = np.array([-1.0, 0.0, 1.0])
    return np.stack(np.meshgrid(*([axis] * n_dim), indexing="ij"), axis=-1).reshape(-1, n_dim)


def _derivatives(f: Array, h: Array, n_dim: int) -> tuple[Array, Array]:
    """Gradient (K, n) and Hessian (K, n, n) from f (K, 3^n) on the stencil of spacing h (K,)."""
    f = f.reshape((-1,) + (3,) * n_dim)

    def at(offsets: dict[int, int]) -> Array:
        index: tuple[slice | int, ...] = (
            slice(None),
            *(1 + offsets.get(k, 0) for k in range(n_dim)),
        )
        return f[index]

    grad = np.stack([at({i: 1}) - at({i: -1}) for i in range(n_dim)], axis=-1) / (2 * h[:, None])
    hess = np.empty((f.shape[0], n_dim, n_dim))
    centre = at({})
    for i in range(n_dim):
        hess[:, i, i] = at({i: 1}) - 2.0 * centre + at({i: -1})
        for j in range(i + 1, n_dim):
            cross_ij = at({i: 1, j: 1}) - at({i: 1, j: -1}) - at({i: -1, j: 1}) + at({i: -1, j: -1})
            hess[:, i, j] = hess[:, j, i] = cross_ij / 4.0
    return grad, hess / (h**2)[:, None, None]


def newton_search(
    cost: Callable[[Array], Array],
    starts: Array,
    lower: Array,
    upper: Array,
    h0: float = 1e-2,
    h_min: float = 1e-4,
    max_iter: int = 60,
    f_tol: float = 1e-7,
) -> tuple[Array, float]:
    """Least cost over the starts' boxes: (z (n,), cost(z)).

    :param cost: z (M, n) -> (M,), inf where infeasible; called with every start at once.
    :param starts: (K, n) initial points.
    :param lower: (K, n) or (n,) box per start (a start never leaves its own box).
    :param upper: like ``lower``; upper > lower + 2 h0 on every axis.
    :param h0: initial stencil spacing (units of z).
    :param h_min: a start stops when its spacing falls below this.
    :param f_tol: an iteration must lower the cost by more than this to count as progress.
    """
    z = np.array(starts, dtype=np.float64)
    k, n_dim = z.shape
    lo = np.broadcast_to(np.asarray(lower, dtype=np.float64), (k, n_dim))
    hi = np.broadcast_to(np.asarray(upper, dtype=np.float64), (k, n_dim))
    z = np.clip(z, lo, hi)
    f_z = cost(z)
    h = np.full(k, h0)
    active = np.isfinite(f_z)
    offsets = _stencil(n_dim)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        za, ha, la, ua = z[idx], h[idx], lo[idx], hi[idx]
        centre = np.clip(za, la + ha[:, None], ua - ha[:, None])  # keep the stencil in the box
        points = centre[:, None, :] + offsets[None] * ha[:, None, None]
        with np.errstate(invalid="ignore"):  # inf - inf where the stencil leaves the feasible set
            grad, hess = _derivatives(cost(points.reshape(-1, n_dim)), ha, n_dim)
        # Such a start takes no step this iteration and shrinks its stencil.
        hess = np.where(np.isfinite(hess), hess, 0.0)
        grad = np.where(np.isfinite(grad), grad, 0.0)
        w, vec = np.linalg.eigh(hess)
        w = np.maximum(np.abs(w), 1e-6 * np.maximum(1.0, np.abs(w).max(axis=-1, keepdims=True)))
        step = -np.einsum("kij,kj->ki", vec, np.einsum("kji,kj->ki", vec, grad) / w)
        trial = za[:, None, :] + _LADDER[None, :, None] * step[:, None, :]
        trial = np.clip(trial, la[:, None], ua[:, None])
        f_trial = cost(trial.reshape(-1, n_dim)).reshape(idx.size, -1)
        best = np.argmin(f_trial, axis=1)
        f_best = f_trial[np.arange(idx.size), best]
        better = f_best < f_z[idx] - f_tol
        moved = idx[better]
        z_new = trial[better, best[better]]
        # The next stencil is no wider than the step just taken (finer near the optimum).
        h[moved] = np.clip(np.linalg.norm(z_new - z[moved], axis=1), h_min, h[moved])
        z[moved], f_z[moved] = z_new, f_best[better]
        stuck = idx[~better]
        h[stuck] *= 0.3
        active[stuck[h[stuck] < h_min]] = False
    j = int(np.argmin(f_z))
    return z[j].copy(), float(f_z[j])
