"""Bad input to collision_probability: one line naming the field and its allowed range."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.conjunction import collision_probability

R1 = np.array([7.0e6, 0.0, 0.0])
V1 = np.array([0.0, 7.5e3, 0.0])
R2 = R1 + np.array([200.0, 0.0, 0.0])
V2 = np.array([0.0, 0.0, 7.5e3])
COV = np.diag([1e4, 4e4, 1e4, 1e-2, 1e-2, 1e-2])


def _call(**kw):
    args = {"r1": R1, "v1": V1, "cov1": COV, "r2": R2, "v2": V2, "cov2": COV, "hbr_m": 10.0}
    args.update(kw)
    return collision_probability(**args)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"hbr_m": 0.0}, "hbr_m"),
        ({"hbr_m": -1.0}, "hbr_m"),
        ({"hbr_m": float("nan")}, "hbr_m"),
        ({"hbr_m": float("inf")}, "hbr_m"),
        ({"r2": R1}, "miss distance"),
        ({"v2": V1}, "relative velocity"),
        ({"r1": np.array([np.nan, 0.0, 0.0])}, "r1"),
        ({"v2": np.array([0.0, np.inf, 0.0])}, "v2"),
        ({"cov1": -COV}, "cov1"),
        ({"cov2": COV - np.diag([0, 0, 0, 0, 0, 1.0])}, "cov2"),
        ({"cov1": np.full((6, 6), np.nan)}, "cov1"),
        ({"cov1": np.eye(3)}, "cov1"),
        ({"method": "alfano"}, "method"),
        ({"confidence": 1.0}, "confidence"),
        ({"mc_samples_max": 10**9}, "mc_samples_max"),
    ],
)
def test_one_line_error_naming_the_field(kw: dict, field: str) -> None:
    with pytest.raises(ValueError) as err:
        _call(**kw)
    msg = str(err.value)
    assert msg.startswith(field), msg
    assert "\n" not in msg
    assert "allowed" in msg or "must be finite" in msg


def test_round_off_negative_eigenvalue_is_clipped_and_reported() -> None:
    w, q = np.linalg.eigh(COV)
    w[0] = -1e-9 * w[-1]
    cov = (q * w) @ q.T
    res = _call(cov1=cov, method="foster")
    assert res.repairs and res.repairs[0].startswith("cov1: clipped 1")
    assert np.isfinite(res.pc) and res.pc > 0.0
