"""hybridorbit.safety.barriers keeps its own RTN basis (the safety package stands alone, without
hybridorbit): it must be the frame of ``hybridorbit.astro.frames.rtn_basis``."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import R_EARTH
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.safety.barriers import rtn_basis as safety_rtn_basis


def test_safety_rtn_basis_equals_astro_rtn_basis() -> None:
    rng = np.random.default_rng(17)
    r = rng.normal(size=(200, 3))
    r *= rng.uniform(R_EARTH + 200e3, R_EARTH + 2000e3, (200, 1)) / np.linalg.norm(
        r, axis=1, keepdims=True
    )
    v = rng.normal(size=(200, 3)) * 7.5e3
    astro = rtn_basis(r, v)
    for i in range(r.shape[0]):
        # Unit vectors: 1e-15 absolute is a few ulp (the two sum the cross products differently).
        np.testing.assert_allclose(safety_rtn_basis(r[i], v[i]), astro[i], rtol=0, atol=1e-15)


def test_safety_rtn_basis_refuses_parallel_r_and_v() -> None:
    r = np.array([R_EARTH + 500e3, 0.0, 0.0])
    with pytest.raises(ValueError, match="RTN frame is undefined"):
        safety_rtn_basis(r, 2.0 * r)
