"""Small-vector kernels for the hot paths.

`np.cross` spends tens of microseconds per call on (3,) arrays (axis normalisation and
`moveaxis` before any arithmetic); the closed loop calls it hundreds of thousands of times per
sweep on tiny arrays. `cross` evaluates the same three products in the same order, so its
results are bit-identical to `np.cross` (a test checks), at a fraction of the overhead.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["cross"]


def cross(a: ArrayLike, b: ArrayLike) -> Array:
    """a x b over the last axis. Shapes: (..., 3), (..., 3) broadcast -> (..., 3)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,):
        raise ValueError(f"cross: need (..., 3) vectors, got shapes {a.shape} and {b.shape}")
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out
