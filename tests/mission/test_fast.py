"""The env's fused kernels agree with the reference astro implementations."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hybridorbit.astro.elements import mean_elements, mean_to_rv
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.mission.env_kernels import mean_elements_fast, orbit_frame
from hybridorbit.mission.observation import DEFAULT_LAYOUT, split_tokens


@settings(max_examples=30, deadline=None)
@given(
    a=st.floats(6.7e6, 7.5e6),
    ex=st.floats(-2e-3, 2e-3),
    ey=st.floats(-2e-3, 2e-3),
    inc=st.floats(0.2, 3.0),
    raan=st.floats(0, 6.28),
    u=st.floats(0, 6.28),
)
def test_fast_mean_elements_match_reference(a, ex, ey, inc, raan, u):
    r, v = mean_to_rv(np.array([[a, ex, ey, inc, raan, u]]))
    ref = mean_elements(r, v)
    fast = mean_elements_fast(np.concatenate([r, v, [[500.0]]], axis=1))
    d = ref - fast
    d[:, 4:] = (d[:, 4:] + np.pi) % (2 * np.pi) - np.pi
    assert abs(d[0, 0]) < 1e-6  # metres
    assert np.all(np.abs(d[0, 1:]) < 1e-12)
    basis = rtn_basis(r, v)[0]
    for row, vec in zip(basis, orbit_frame(np.concatenate([r, v], axis=1)), strict=True):
        assert np.allclose(row, vec[:, 0], atol=1e-15)


def test_split_tokens_layout():
    lay = DEFAULT_LAYOUT
    flat = np.arange(lay.dim, dtype=np.float32)[None]
    own, tasks, debris, mask = split_tokens(flat)
    assert own.shape == (1, 16) and tasks.shape == (1, 2, 11)
    assert debris.shape == (1, 5, 12) and mask.shape == (1, 5)
    assert mask[0, -1] == lay.dim - 1 and lay.version == "obs-v1" and lay.dim == 103
