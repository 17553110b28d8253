"""Alfano (2009) test cases 1-12 (NASA CARA's CDMs) against CARA's published Pc values.

Data: ``tests/data/cara_alfano/`` (sources in the README there). Expected values:
CARA ``DistributedMatlab/ProbabilityOfCollision/UnitTests/PcElrod_UnitTest.m`` (AlfanoExpSolution,
2D Pc with the states as given, cases 1-11) and ``Pc3D_Hall_UnitTest.m`` (testAlfano:
AlfanoExpSolution, 3D-Nc over [-AlfanoTLimit, AlfanoTLimit], cases 1-12). Measured errors:
``docs/CONJUNCTION.md``, "Published test cases".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hybridorbit.conjunction import collision_probability, conjunction_arrays
from hybridorbit.conjunction.cdm import CDMError, read_cdm
from hybridorbit.conjunction.choice import choose_method
from hybridorbit.conjunction.equinoctial import reorient_retrograde
from hybridorbit.conjunction.nc2d import nc2d_batch
from hybridorbit.conjunction.nc3d import nc3d_batch

ALFANO = Path(__file__).resolve().parents[1] / "data" / "cara_alfano"
PC2D = [1.46749549e-01, 6.22226700e-03, 1.00351176e-01, 4.93234060e-02, 4.44873860e-02,
        4.33545500e-03, 1.58147000e-04, 3.69480080e-02, 2.90146291e-01, 2.90146291e-01,
        2.67202600e-03]  # fmt: skip
PC3D = [2.1680836276e-01, 1.5567748968e-02, 1.0033642320e-01, 7.3640419383e-02,
        4.4489813350e-02, 4.3331309702e-03, 1.6184123020e-04, 3.5250174961e-02,
        2.7983426149e-01, 3.6406379645e-01, 2.4407488450e-03, 2.4415473580e-03]  # fmt: skip
T_LIMIT = [21600, 21600, 21600, 21600, 1419, 1419, 1419, 10135, 10800, 21600, 1420, 1420]
RETROGRADE = (1, 2, 3, 4)  # inclination 180 deg (GEO and MEO equatorial, retrograde)


def _arrays(case: int) -> tuple[np.ndarray, ...]:
    return conjunction_arrays(read_cdm(ALFANO / f"AlfanoTestCase{case:02d}.cdm"))


def _hbr(case: int) -> float:
    return read_cdm(ALFANO / f"AlfanoTestCase{case:02d}.cdm").hbr_m


def _batch(a: tuple[np.ndarray, ...]) -> list[np.ndarray]:
    return [x[None] for x in a]


def test_case_12_identical_states_refused() -> None:
    # Case 12 writes both objects with the same state: no encounter plane, one-line error.
    with pytest.raises(CDMError, match=r"X_DOT: OBJECT2 relative velocity .*identical states"):
        read_cdm(ALFANO / "AlfanoTestCase12.cdm")


@pytest.mark.parametrize("case", range(1, 12))
@pytest.mark.parametrize("method", ["foster", "elrod"])
def test_2d_against_cara(case: int, method: str) -> None:
    res = collision_probability(*_arrays(case), _hbr(case), method)
    assert res.pc == pytest.approx(PC2D[case - 1], rel=1e-3)


@pytest.mark.parametrize("case", [c for c in range(1, 12) if c != 11])
def test_circle_against_cara(case: int) -> None:
    # Case 11 is left out: the two-body TCA is 194 s from the nominal one (the 2D value at
    # the nominal TCA is what CARA publishes).
    res = collision_probability(*_arrays(case), _hbr(case), "circle")
    assert res.pc == pytest.approx(PC2D[case - 1], rel=1e-3)


@pytest.mark.parametrize("case", [3, 4, 5, 6, 7, 8, 10])
def test_nc3d_against_cara(case: int) -> None:
    # Cases whose encounter lies inside CARA's time limit: the default window. Measured
    # within 3.8e-4 (the 27 shared CDMs show a systematic -8e-4; these do not).
    res = collision_probability(*_arrays(case), _hbr(case), "nc3d")
    assert res.converged
    assert res.pc == pytest.approx(PC3D[case - 1], rel=1e-3)


@pytest.mark.parametrize(
    ("case", "rel"),
    [
        (11, 1e-3),
        pytest.param(1, 1e-3, marks=pytest.mark.slow),
        pytest.param(2, 3e-3, marks=pytest.mark.slow),  # measured -2.4e-3
        pytest.param(9, 1e-3, marks=pytest.mark.slow),
    ],
)
def test_nc3d_over_cara_time_limit(case: int, rel: float) -> None:
    # Cases 1, 2 (GEO, repeated approaches), 9 and 11 depend on the interval: CARA's.
    a = _batch(_arrays(case))
    res = nc3d_batch(*a, np.array([_hbr(case)]), t_limit_s=T_LIMIT[case - 1])
    assert res.converged[0]
    assert res.pc[0] == pytest.approx(PC3D[case - 1], rel=rel)


def test_auto_choice() -> None:
    # 2D is valid only for case 3 (16 m/s, a 3 s encounter); where CARA's 2D and 3D values
    # part by more than 2 % (cases 1, 2, 4, 9, 10, 11), auto must not choose 2D.
    use_2d = []
    for case in range(1, 12):
        ch = choose_method(*_batch(_arrays(case)), np.array([_hbr(case)]))
        use_2d.append(bool(ch.use_2d[0]))
        if abs(PC2D[case - 1] / PC3D[case - 1] - 1.0) > 0.02:
            assert not ch.use_2d[0], case
    assert [c for c, u in zip(range(1, 12), use_2d, strict=True) if u] == [3]


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def _transform(a: tuple[np.ndarray, ...], m: np.ndarray) -> list[np.ndarray]:
    m6 = np.zeros((6, 6))
    m6[:3, :3] = m6[3:, 3:] = m
    r1, v1, c1, r2, v2, c2 = a
    return [m @ r1, m @ v1, m6 @ c1 @ m6.T, m @ r2, m @ v2, m6 @ c2 @ m6.T]


def test_frame_rotation_leaves_pc_unchanged() -> None:
    # Case 7 (prograde, 45 deg) in a rotated frame that keeps both orbits prograde.
    a = _arrays(7)
    m = _rotation(np.array([0.3, -0.5, 0.8]), 0.4)
    h = np.array([_hbr(7)])
    base = nc3d_batch(*_batch(a), h).pc[0]
    rot = nc3d_batch(*_batch(tuple(_transform(a, m))), h).pc[0]
    assert rot == pytest.approx(base, rel=1e-6)
    b2 = nc2d_batch(*_batch(a), h).pc[0]
    r2 = nc2d_batch(*_batch(tuple(_transform(a, m))), h).pc[0]
    assert r2 == pytest.approx(b2, rel=1e-5)  # the 2D-Nc parabola stencil: 1.7e-6


@pytest.mark.parametrize("case", [1, 4])
def test_retrograde_equals_mirrored_prograde_twin(case: int) -> None:
    # x -> -x turns the retrograde-equatorial orbits prograde (h_z changes sign); Pc is
    # invariant under the reflection. Before the reorientation case 1 ended in LinAlgError.
    a = _arrays(case)
    twin = _transform(a, np.diag([-1.0, 1.0, 1.0]))
    assert np.cross(twin[0], twin[1])[2] > 0
    h = np.array([_hbr(case)])
    retro = nc3d_batch(*_batch(a), h)
    pro = nc3d_batch(*_batch(tuple(twin)), h)
    assert retro.converged[0] and pro.converged[0]
    assert retro.pc[0] == pytest.approx(pro.pc[0], rel=1e-5)


def test_no_reorientation_for_prograde_orbits() -> None:
    a = _batch(_arrays(7))
    out = reorient_retrograde(*a)
    for x, y in zip(out[:6], a, strict=True):
        assert x is y  # untouched, bit for bit
    rot = reorient_retrograde(*_batch(_arrays(1)))[6]
    assert not np.allclose(rot[0], np.eye(3))


def test_monte_carlo_case_7_holds_alfanos_value() -> None:
    # Alfano (2009) Table 3, case 7: Monte Carlo of 1e8 trials, Pc = 1.61462e-4 (quoted in
    # CARA's Pc3D_Hall_UnitTest.m). Measured: 1.546e-4 [1.424e-4, 1.667e-4] at 99 % with
    # 8000 importance-sampled draws, 1.2 s of CPU.
    r = collision_probability(*_arrays(7), _hbr(7), "mc", 0.99)
    assert r.interval is not None
    assert r.interval[0] <= 1.61462e-4 <= r.interval[1]
    assert (r.interval[1] - r.interval[0]) / 2 <= 0.1 * r.pc
