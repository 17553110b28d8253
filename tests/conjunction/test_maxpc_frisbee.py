"""Frisbee's maximum Pc ("maxpc") against NASA CARA's published values, a brute-force search
and the closed form; Alfano (2009) case 1 for the 2D integrals.

Data: ``tests/data/cara_frisbee/`` and ``tests/data/cara_alfano/`` (NASA CARA Analysis Tools
sample CDMs, see the README there). Expected values: CARA's ``FrisbeeMaxPc_UnitTest.m``
(tests 12-13: Frisbee's published example; tests 22 and 24: SingleCov cases 1-10 and 1-12)
and ``PcElrod_UnitTest.m`` / ``Pc2D_Foster_UnitTest.m`` test01 (Alfano case 1).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hybridorbit.conjunction import (
    collision_probability,
    collision_probability_batch,
    conjunction_arrays,
)
from hybridorbit.conjunction.cdm import read_cdm
from hybridorbit.conjunction.maxpc import maxpc_frisbee
from hybridorbit.conjunction.probability import collision_probability_2d, encounter_frame

DATA = Path(__file__).resolve().parents[1] / "data"
FRISBEE = DATA / "cara_frisbee"
ALFANO = DATA / "cara_alfano"
ZERO = np.zeros((6, 6))


def _kvn_states(path: Path) -> tuple[np.ndarray, ...]:
    """(r1, v1, cov1, r2, v2, cov2) ECI SI through the project's CDM reader."""
    return conjunction_arrays(read_cdm(path, hbr_m=1.0))  # HBR given per test


def _hbr_over_sigma_min(r1, v1, c1, r2, v2, c2, hbr: float) -> float:
    """HBR / the smaller sigma of the critical combined plane covariance C + V_c u u^T."""
    fb = maxpc_frisbee(r1[None], v1[None], c1[None], r2[None], v2[None], c2[None], np.array([hbr]))
    known = c2 if np.all(c1[:3, :3] == 0.0) else c1
    f = encounter_frame(r2 - r1, v2 - v1)
    m = f @ (r2 - r1)
    u = m / np.linalg.norm(m)
    comb = f @ known[:3, :3] @ f.T + fb.v_c[0] * np.outer(u, u)
    return hbr / math.sqrt(float(np.linalg.eigvalsh(comb)[0]))


def test_reader_reads_cara_files_with_velocity_in_metres() -> None:
    # These CARA files write RELATIVE_VELOCITY_* in [m] (CCSDS 508.0-B-1: [m/s]) and NaN in
    # optional OD fields; both are read, and said so in the record's notes.
    for path in (FRISBEE / "FrisbeeMaxPcTestCase_Test01.cdm", ALFANO / "AlfanoTestCase01.cdm"):
        conj = read_cdm(path, hbr_m=10.0)
        assert any("unit [m]" in n and "read as m/s" in n for n in conj.notes)
    conj = read_cdm(ALFANO / "AlfanoTestCase01.cdm")
    assert any("NaN in optional field(s) of OBJECT1" in n for n in conj.notes)
    assert conj.primary.cd_area_over_mass_m2_kg is None  # NaN read as not given


@pytest.mark.parametrize(("hbr", "expected"), [(5.0, 4.3e-5), (10.0, 1.71e-4)])
def test_frisbee_published_example(hbr: float, expected: float) -> None:
    # CARA tests 12-13: Frisbee (2015)'s example, object 2's covariance unknown, circular
    # hard body; the values are published to 1e-6 (CARA's absolute tolerance 5e-7).
    r1, v1, c1, r2, v2, _ = _kvn_states(FRISBEE / "FrisbeeMaxPcTestCase_Test01.cdm")
    res = collision_probability(r1, v1, c1, r2, v2, ZERO, hbr, "maxpc")
    assert res.method == "maxpc"
    assert abs(res.pc - expected) < 5e-7
    assert res.detail.startswith("cov2 treated as unknown")


# CARA FrisbeeMaxPc_UnitTest tests 22 (case 1-10) and 24 (case 1-12): expSolution(i, 1) with
# object 1's covariance zeroed, (i, 2) with object 2's, for HBR = 70 and 20 m.
SINGLE_COV = [
    ("1-10", 70.0, 1, 5.1819e-06),
    ("1-10", 70.0, 2, 3.9759e-04),
    ("1-10", 20.0, 1, 4.2302e-07),
    ("1-10", 20.0, 2, 3.5481e-05),
    ("1-12", 70.0, 1, 2.6764e-01),
    ("1-12", 70.0, 2, 2.6808e-01),
    ("1-12", 20.0, 1, 5.4455e-02),
    ("1-12", 20.0, 2, 7.6646e-02),
]


@pytest.mark.parametrize(("case", "hbr", "unknown", "expected"), SINGLE_COV)
def test_single_cov_cases_against_cara(case: str, hbr: float, unknown: int, expected: float):
    conj = read_cdm(FRISBEE / f"SingleCovTestCase{case}.cdm", hbr_m=hbr)
    r1, v1, c1, r2, v2, c2 = conjunction_arrays(conj)
    c1, c2 = (ZERO, c2) if unknown == 1 else (c1, ZERO)
    res = collision_probability(r1, v1, c1, r2, v2, c2, hbr, "maxpc")
    err = res.pc / expected - 1.0
    # CARA integrates over the equal-area square (HBRType 'squareEquArea'), this over the
    # circle. The two regions have the same area and centroid, so Pc agrees to first order
    # and differs at second order in HBR / sigma_min (their second area moments differ:
    # pi^2 R^4 / 12 against pi R^4 / 4); measured 0.0052-0.0066 (HBR / sigma_min)^2 here,
    # saturating near 12 % once the hard body covers the Gaussian's core. Tolerance: CARA's
    # 4-digit rounding (1e-3) plus 0.01 (HBR / sigma_min)^2, at most 13 %; and the circle
    # is never below the square by more than the rounding on these cases.
    x = _hbr_over_sigma_min(r1, v1, c1, r2, v2, c2, hbr)
    tol = 1e-3 + min(0.01 * x * x, 0.13)
    assert -1e-3 <= err <= tol, (case, hbr, unknown, res.pc, err, x)
    if x < 0.1:  # where the square and the circle coincide: tight
        assert abs(err) < 3e-4
    assert res.detail.startswith(f"cov{unknown} treated as unknown")


def test_both_known_returns_the_larger_bound() -> None:
    conj = read_cdm(FRISBEE / "SingleCovTestCase1-10.cdm", hbr_m=20.0)
    r1, v1, c1, r2, v2, c2 = conjunction_arrays(conj)
    both = collision_probability(r1, v1, c1, r2, v2, c2, 20.0, "maxpc")
    u1 = collision_probability(r1, v1, ZERO, r2, v2, c2, 20.0, "maxpc")
    u2 = collision_probability(r1, v1, c1, r2, v2, ZERO, 20.0, "maxpc")
    assert both.pc == max(u1.pc, u2.pc) == u2.pc
    assert both.detail.startswith("cov2 treated as unknown: V=")
    assert "with cov1 unknown instead: Pc=" in both.detail


def test_batch_mixes_which_covariance_is_unknown() -> None:
    conj = read_cdm(FRISBEE / "SingleCovTestCase1-10.cdm", hbr_m=20.0)
    r1, v1, c1, r2, v2, c2 = conjunction_arrays(conj)
    rr1, vv1, rr2, vv2 = (np.stack([x] * 3) for x in (r1, v1, r2, v2))
    batch = collision_probability_batch(
        rr1, vv1, np.stack([ZERO, c1, c1]), rr2, vv2, np.stack([c2, ZERO, c2]), 20.0, "maxpc"
    )
    single = [
        collision_probability(r1, v1, a, r2, v2, b, 20.0, "maxpc")
        for a, b in ((ZERO, c2), (c1, ZERO), (c1, c2))
    ]
    assert [b.pc for b in batch] == pytest.approx([s.pc for s in single], rel=1e-12)


@pytest.mark.parametrize(
    ("path", "hbr"),
    [
        (FRISBEE / "FrisbeeMaxPcTestCase_Test01.cdm", 10.0),
        (FRISBEE / "SingleCovTestCase1-12.cdm", 20.0),
    ],
)
def test_no_variance_along_the_miss_beats_the_bound(path: Path, hbr: float) -> None:
    # Independent brute force: Foster Pc of C + V u u^T over a V grid (0 and 1e-4 ... 1e4
    # times rho^2), none above maxpc. Covers a large Ka (Frisbee) and HBR ~ sigma (1-12).
    r1, v1, c1, r2, v2, _ = _kvn_states(path)
    bound = collision_probability(r1, v1, c1, r2, v2, ZERO, hbr, "maxpc").pc
    f = encounter_frame(r2 - r1, v2 - v1)
    m = f @ (r2 - r1)
    rho = float(np.linalg.norm(m))
    u = m / rho
    vs = np.concatenate([[0.0], rho**2 * np.logspace(-4.0, 4.0, 801)])
    covs = f @ c1[:3, :3] @ f.T + vs[:, None, None] * np.outer(u, u)
    grid = collision_probability_2d(np.broadcast_to(m, (vs.size, 2)), covs, hbr)
    assert grid.max() <= bound * (1.0 + 1e-9)
    assert grid.max() >= bound * (1.0 - 1e-3)  # the grid's best is next to the bound


def test_small_hbr_closed_form() -> None:
    # Frisbee (2015): Pc_max = R^2 exp(-1/2) / (2 sqrt(det C) Ka) when R << sigma.
    r1, v1, c1, r2, v2, _ = _kvn_states(FRISBEE / "FrisbeeMaxPcTestCase_Test01.cdm")
    hbr = 1.0
    f = encounter_frame(r2 - r1, v2 - v1)
    m = f @ (r2 - r1)
    c = f @ c1[:3, :3] @ f.T
    ka = math.sqrt(float(m @ np.linalg.solve(c, m)))
    closed = hbr**2 * math.exp(-0.5) / (2.0 * math.sqrt(float(np.linalg.det(c))) * ka)
    res = collision_probability(r1, v1, c1, r2, v2, ZERO, hbr, "maxpc")
    assert res.pc == pytest.approx(closed, rel=1e-2)
    assert f"Ka={ka:.4g}" in res.detail


def test_ka_below_one_adds_nothing() -> None:
    # Miss inside the known 1-sigma ellipse: extra covariance only dilutes, V_c = 0 and the
    # bound is the Foster Pc of the known covariance alone.
    r1, v1 = np.array([7.0e6, 0.0, 0.0]), np.array([0.0, 7.5e3, 0.0])
    r2, v2 = r1 + np.array([50.0, 0.0, 0.0]), np.array([0.0, 0.0, 7.5e3])
    cov = np.diag([100.0**2] * 3 + [1e-2] * 3)
    res = collision_probability(r1, v1, cov, r2, v2, ZERO, 5.0, "maxpc")
    f = encounter_frame(r2 - r1, v2 - v1)
    alone = collision_probability_2d(f @ (r2 - r1), f @ cov[:3, :3] @ f.T, 5.0)
    assert "V_c=0 m^2" in res.detail and "V=0 m^2" in res.detail
    assert res.pc == pytest.approx(float(alone), rel=1e-12)


def test_zero_covariance_validation() -> None:
    r1, v1 = np.array([7.0e6, 0.0, 0.0]), np.array([0.0, 7.5e3, 0.0])
    r2, v2 = r1 + np.array([500.0, 0.0, 0.0]), np.array([0.0, 0.0, 7.5e3])
    cov = np.diag([100.0**2] * 3 + [1e-2] * 3)
    with pytest.raises(ValueError, match=r"^cov1, cov2: both all zero"):
        collision_probability(r1, v1, ZERO, r2, v2, ZERO, 5.0, "maxpc")
    # A zero position block with a velocity block still marks the covariance unknown.
    vel_only = np.diag([0.0] * 3 + [1e-2] * 3)
    res = collision_probability(r1, v1, cov, r2, v2, vel_only, 5.0, "maxpc")
    assert res.detail.startswith("cov2 treated as unknown")
    # Every other method keeps refusing an all-zero covariance with the one-line error.
    for method in ("foster", "elrod", "maxpc_dilution"):
        with pytest.raises(ValueError, match=r"^cov2: largest eigenvalue <= 0"):
            collision_probability(r1, v1, cov, r2, v2, ZERO, 5.0, method)
    with pytest.raises(ValueError, match=r"^cov1, cov2: both all zero"):
        collision_probability_batch(
            np.stack([r1, r1]), np.stack([v1, v1]), np.stack([cov, ZERO]),
            np.stack([r2, r2]), np.stack([v2, v2]), np.stack([ZERO, ZERO]), 5.0, "maxpc",
        )  # fmt: skip


@pytest.mark.parametrize("method", ["foster", "elrod"])
def test_alfano_case_1_2d(method: str) -> None:
    # Alfano (2009) case 1, HBR 15 m: CARA PcElrod_UnitTest / Pc2D_Foster_UnitTest test01
    # expect 0.146749549 (states as given, no TCA adjustment).
    r1, v1, c1, r2, v2, c2 = _kvn_states(ALFANO / "AlfanoTestCase01.cdm")
    res = collision_probability(r1, v1, c1, r2, v2, c2, 15.0, method)
    assert res.pc == pytest.approx(0.146749549, rel=1e-3)
