"""Tests for hybridorbit.conjunction.probability (closest approach, encounter plane, Pc).

Truths from outside the code:
- Published 2D test cases: Chan (2008), "Spacecraft Collision Probability", test cases 1-12,
  with exact values from Serra, Arzelier, Joldes, Lasserre, Rondepierre & Salvy (2016), "Fast
  and accurate computation of orbital collision probability for short-term encounters",
  JGCD 39(5), and Chan's own series values; plus the CSM/CDM cases and Alfano (2009) cases 3
  and 5 in 2D form, all as transcribed in Orekit's unit tests
  (CS-SI/Orekit, src/test/java/org/orekit/ssa/collision/shorttermencounter/probability/twod/
  Patera2005Test.java and Chan1997Test.java), with the tolerances stated there.
- A full 3D case: NASA CARA Analysis Tools, Pc2D_Foster_UnitTest.m, Omitron test case 01
  (expected 2.70601573490125e-05, RelTol 1e-3).
- Analytic: isotropic zero miss Pc = 1 - exp(-R^2 / (2 sigma^2)); isotropic offset miss is the
  noncentral chi-square CDF (Rice / Marcum Q, scipy.stats.ncx2); small-body limit; an
  independent adaptive 2D integration in polar coordinates (scipy dblquad, Foster's form).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

from hybridorbit.conjunction.probability import (
    closest_approach,
    collision_probability_2d,
    encounter_frame,
    foster_pc,
    remediate_covariance,
)

# (xm, ym, sigma_x, sigma_y, R, exact Pc, tol exact, Chan-series Pc or None, tol Chan)
PUBLISHED_2D = [
    ("chan01", 0, 10, 25, 50, 5, 9.741e-3, 1e-6, 9.754e-3, 1e-6),
    ("chan02", 10, 0, 25, 50, 5, 9.181e-3, 1e-6, 9.189e-3, 1e-6),
    ("chan03", 0, 10, 25, 75, 5, 6.571e-3, 1e-6, 6.586e-3, 1e-6),
    ("chan04", 10, 0, 25, 75, 5, 6.125e-3, 1e-6, 6.135e-3, 1e-6),
    ("chan05", 0, 1000, 1000, 3000, 10, 1.577e-5, 1e-8, 1.577e-5, 1e-8),
    ("chan06", 1000, 0, 1000, 3000, 10, 1.011e-5, 1e-8, 1.011e-5, 1e-8),
    ("chan07", 0, 10000, 1000, 3000, 10, 6.443e-8, 1e-11, 6.443e-8, 1e-11),
    ("chan08", 10000, 0, 1000, 3000, 10, 3.219e-27, 1e-30, 3.216e-27, 1e-30),
    ("chan09", 0, 10000, 1000, 10000, 10, 3.033e-6, 1e-9, 3.033e-6, 1e-9),
    ("chan10", 10000, 0, 1000, 10000, 10, 9.656e-28, 1e-31, 9.645e-28, 1e-31),
    ("chan11", 0, 5000, 1000, 3000, 50, 1.039e-4, 1e-7, 1.039e-4, 1e-7),
    ("chan12", 5000, 0, 1000, 3000, 50, 1.564e-9, 1e-12, 1.556e-9, 1e-12),
    ("csm1", 84.875546, 60.583685, 57.918666, 152.8814468, 10.3, 1.9002e-3, 1e-7, 1.8934e-3, 1e-7),
    (
        "csm2",
        -81.618369,
        115.055899,
        15.988242,
        5756.840725,
        1.3,
        2.0553e-11,
        1e-15,
        2.0135e-11,
        1e-15,
    ),
    ("csm3", 102.177247, 693.405893, 94.230921, 643.409272, 5.3, 7.2003e-5, 1e-9, 7.2000e-5, 1e-9),
    (
        "cdm1",
        -752.672701,
        644.939441,
        445.859950,
        6095.858688,
        3.5,
        5.3904e-7,
        1e-11,
        5.3903e-7,
        1e-11,
    ),
    (
        "cdm2",
        -692.362272,
        4475.456261,
        193.454603,
        562.027293,
        13.2,
        2.2795e-20,
        1e-24,
        2.2880e-20,
        1e-24,
    ),
    (
        "alfano3",
        -3.8872073,
        0.1591646,
        1.4101830,
        114.2585190,
        15,
        1.0038e-1,
        1e-5,
        3.1264e-2,
        1e-6,
    ),
    # Alfano case 5 is extreme (sigma ratio 4800); Patera's value, 1e-6 as stated in Orekit.
    # Chan's series is meaningless there (the published 1.7e-202 vs a true 4.5e-2): skipped.
    ("alfano5", -1.2217895, 2.1230067, 0.0373279, 177.8109003, 10, 4.4509e-2, 1e-6, None, 0.0),
]


@pytest.mark.parametrize("case", PUBLISHED_2D, ids=[c[0] for c in PUBLISHED_2D])
def test_published_2d_cases(case: tuple) -> None:
    _, xm, ym, sx, sy, radius, exact, tol, chan, tol_chan = case
    cov = np.diag([sx**2, sy**2])
    pc = float(collision_probability_2d([xm, ym], cov, radius))
    assert abs(pc - exact) <= tol
    if chan is not None:
        pc_chan = float(collision_probability_2d([xm, ym], cov, radius, method="chan"))
        assert abs(pc_chan - chan) <= tol_chan


def test_published_cases_through_3d_api_any_orientation() -> None:
    # Same 2D cases embedded in 3D with a random rotation and a random along-track offset:
    # the projection must recover them.
    rng = np.random.default_rng(3)
    for _, xm, ym, sx, sy, radius, exact, tol, *_ in PUBLISHED_2D:
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        cov3 = q @ np.diag([sx**2, sy**2, 1e6]) @ q.T
        v_rel = q @ np.array([0.0, 0.0, 1.0]) * 10e3
        r_rel = q @ np.array([xm, ym, 0.0]) + v_rel * rng.uniform(-2.0, 2.0)
        pc = float(foster_pc(r_rel, v_rel, cov3, radius))
        assert abs(pc - exact) <= tol


def test_cara_omitron_case_01_3d() -> None:
    # NASA CARA Pc2D_Foster_UnitTest.m, testCircularHBR: states in km, km/s, km^2; HBR 20 m.
    r1 = np.array([378.39559, 4305.721887, 5752.767554])
    v1 = np.array([2.360800244, 5.580331936, -4.322349039])
    c1 = np.array(
        [
            [44.5757544811362, 81.6751751052616, -67.8687662707124],
            [81.6751751052616, 158.453402956163, -128.616921644857],
            [-67.8687662707124, -128.616921644858, 105.490542562701],
        ]
    )
    r2 = np.array([374.5180598, 4307.560983, 5751.130418])
    v2 = np.array([-5.388125081, -3.946827739, 3.322820358])
    c2 = np.array(
        [
            [2.31067077720423, 1.69905293875632, -1.4170164577661],
            [1.69905293875632, 1.24957388457206, -1.04174164279599],
            [-1.4170164577661, -1.04174164279599, 0.869260558223714],
        ]
    )
    km = 1000.0
    pc = float(foster_pc((r2 - r1) * km, (v2 - v1) * km, (c1 + c2) * km**2, 20.0))
    assert pc == pytest.approx(2.70601573490125e-05, rel=1e-3)
    # Symmetric cov entries [1,2]/[2,1] differ in the last digit: remediation symmetrises.


# ----------------------------------------------------------------------------------------------
# Analytic truths
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("sigma", "radius"), [(100.0, 10.0), (10.0, 10.0), (3.0, 20.0), (1e3, 1.0)]
)
def test_isotropic_zero_miss_closed_form(sigma: float, radius: float) -> None:
    exact = -math.expm1(-(radius**2) / (2.0 * sigma**2))
    for method in ("foster", "chan"):
        pc = float(collision_probability_2d([0.0, 0.0], np.eye(2) * sigma**2, radius, method))
        assert pc == pytest.approx(exact, rel=1e-12)


def test_isotropic_offset_is_noncentral_chi2() -> None:
    # |x|^2 / sigma^2 ~ noncentral chi-square(2 dof, nc = |m|^2 / sigma^2): Pc = its CDF.
    rng = np.random.default_rng(11)
    for _ in range(20):
        sigma = rng.uniform(5.0, 500.0)
        miss = rng.normal(size=2) * sigma * rng.uniform(0.0, 4.0)
        radius = rng.uniform(0.05, 2.0) * sigma
        exact = stats.ncx2.cdf(radius**2 / sigma**2, 2, (miss @ miss) / sigma**2)
        for method in ("foster", "chan"):
            pc = float(collision_probability_2d(miss, np.eye(2) * sigma**2, radius, method))
            assert pc == pytest.approx(exact, rel=1e-9)


def test_small_body_limit() -> None:
    # R << sigma: Pc -> pi R^2 * density at the miss point = R^2/(2 sx sy) exp(-d2/2).
    sx, sy, xm, ym, radius = 800.0, 200.0, 1500.0, 300.0, 0.5
    approx = radius**2 / (2.0 * sx * sy) * math.exp(-0.5 * ((xm / sx) ** 2 + (ym / sy) ** 2))
    pc = float(collision_probability_2d([xm, ym], np.diag([sx**2, sy**2]), radius))
    assert pc == pytest.approx(approx, rel=1e-5)


def test_foster_matches_independent_polar_dblquad() -> None:
    # Foster & Estes' polar form, integrated adaptively by scipy, on random correlated cases.
    rng = np.random.default_rng(5)
    for _ in range(6):
        sx, sy = rng.uniform(20.0, 400.0, 2)
        rho = rng.uniform(-0.8, 0.8)
        cov = np.array([[sx**2, rho * sx * sy], [rho * sx * sy, sy**2]])
        miss = rng.normal(size=2) * 200.0
        radius = rng.uniform(5.0, 60.0)
        inv = np.linalg.inv(cov)
        norm = 1.0 / (2.0 * math.pi * math.sqrt(np.linalg.det(cov)))

        def density(
            r: float, th: float, inv: np.ndarray = inv, miss: np.ndarray = miss, norm: float = norm
        ) -> float:
            d = np.array([r * math.cos(th), r * math.sin(th)]) - miss
            return norm * math.exp(-0.5 * d @ inv @ d) * r

        ref, _err = integrate.dblquad(
            density, 0.0, 2.0 * math.pi, 0.0, radius, epsabs=0.0, epsrel=1e-11
        )
        pc = float(collision_probability_2d(miss, cov, radius))
        assert pc == pytest.approx(ref, rel=1e-8)


def test_foster_vs_chan_agreement() -> None:
    # Chan's series is exact for isotropic projected covariance (agreement 1e-9 there) and
    # approximate otherwise: for a 2:1 covariance its error shrinks like (R/sigma)^2.
    rng = np.random.default_rng(9)
    n = 200
    sig = rng.uniform(50.0, 500.0, n)
    miss = rng.normal(size=(n, 2)) * sig[:, None] * 2.0
    radius = rng.uniform(1.0, 30.0, n)
    cov = np.eye(2) * (sig**2)[:, None, None]
    f = collision_probability_2d(miss, cov, radius)
    c = collision_probability_2d(miss, cov, radius, method="chan")
    np.testing.assert_allclose(c, f, rtol=1e-9, atol=0)
    errs = []
    for r_over_s in (0.1, 0.01):
        cov2 = np.diag([200.0**2, 100.0**2])
        m = np.array([150.0, 80.0])
        rad = r_over_s * 100.0
        pf = float(collision_probability_2d(m, cov2, rad))
        pch = float(collision_probability_2d(m, cov2, rad, method="chan"))
        errs.append(abs(pch / pf - 1.0))
    assert errs[1] < 1e-6
    assert errs[1] < errs[0] / 50.0


def test_batched_pc_matches_loop() -> None:
    rng = np.random.default_rng(1)
    n = 30
    r_rel = rng.normal(size=(n, 3)) * 300.0
    v_rel = rng.normal(size=(n, 3)) * 7e3
    a = rng.normal(size=(n, 3, 3)) * 50.0
    cov = a @ np.swapaxes(a, -1, -2) + np.eye(3) * 10.0
    pcs = foster_pc(r_rel, v_rel, cov, 10.0)
    assert pcs.shape == (n,)
    for i in range(n):
        assert float(foster_pc(r_rel[i], v_rel[i], cov[i], 10.0)) == pytest.approx(
            pcs[i], rel=1e-12, abs=1e-300
        )


# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------


def test_closest_approach_batched() -> None:
    r = np.array([[1000.0, 200.0, 0.0], [0.0, 0.0, 50.0]])
    v = np.array([[-10.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    t, miss, d = closest_approach(r, v)
    np.testing.assert_allclose(t, [100.0, 0.0])
    np.testing.assert_allclose(miss, [[0.0, 200.0, 0.0], [0.0, 0.0, 50.0]], atol=1e-12)
    np.testing.assert_allclose(d, [200.0, 50.0])
    # A brute-force scan finds no closer point.
    rng = np.random.default_rng(0)
    r1, v1 = rng.normal(size=3) * 1e3, rng.normal(size=3) * 1e3
    t1, _, d1 = closest_approach(r1, v1)
    ts = np.linspace(float(t1) - 5.0, float(t1) + 5.0, 10001)
    assert np.min(np.linalg.norm(r1 + ts[:, None] * v1, axis=1)) >= float(d1) - 1e-9


def test_encounter_frame_orthonormal_and_perpendicular() -> None:
    rng = np.random.default_rng(2)
    r = rng.normal(size=(50, 3)) * 1e3
    v = rng.normal(size=(50, 3)) * 1e4
    b = encounter_frame(r, v)
    assert b.shape == (50, 2, 3)
    np.testing.assert_allclose(
        b @ np.swapaxes(b, -1, -2), np.broadcast_to(np.eye(2), (50, 2, 2)), atol=1e-14
    )
    np.testing.assert_allclose(np.einsum("nij,nj->ni", b, v), 0.0, atol=1e-9)
    # e_y points along the miss vector at closest approach.
    _, miss, d = closest_approach(r, v)
    np.testing.assert_allclose(np.einsum("nj,nj->n", b[:, 1], miss), d, rtol=1e-12)
    # Zero miss (head-on): still a valid basis.
    b0 = encounter_frame([0.0, 0.0, 0.0], [0.0, 0.0, 7e3])
    np.testing.assert_allclose(b0 @ b0.T, np.eye(2), atol=1e-15)


# ----------------------------------------------------------------------------------------------
# Covariance remediation and bad input
# ----------------------------------------------------------------------------------------------


def test_remediation_of_near_singular_covariance() -> None:
    # Rank-deficient (a 1D uncertainty) with round-off asymmetry and a tiny negative eigenvalue.
    u = np.array([1.0, 2.0, 2.0]) / 3.0
    cov = 1e4 * np.outer(u, u)
    cov[0, 1] += 1e-10
    cov -= 1e-9 * np.eye(3)  # eigenvalues (1e4 - 1e-9, -1e-9, -1e-9): round-off, not error
    fixed = remediate_covariance(cov)
    np.testing.assert_allclose(fixed, fixed.T)
    w = np.linalg.eigvalsh(fixed)
    assert w.min() > 0.0
    np.testing.assert_allclose(fixed, 1e4 * np.outer(u, u), atol=1e-6)
    # The degenerate Gaussian still gives the 1D answer: P(|N(m, s^2)| < R)-like.
    pc = float(foster_pc([0.0, 0.0, 0.0], [1.0, -1.0, 0.5], cov, 5.0))
    assert 0.0 < pc < 1.0


@pytest.mark.parametrize(
    ("cov", "match"),
    [
        (np.diag([100.0, -50.0, 100.0]), "not positive semi-definite"),
        (np.zeros((3, 3)), "largest eigenvalue"),
        (np.diag([100.0, np.nan, 100.0]), "finite"),
        (np.eye(2), r"shape \(\.\.\., 3, 3\)"),
    ],
)
def test_bad_covariance_raises(cov: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        foster_pc([100.0, 0.0, 0.0], [0.0, 7e3, 0.0], cov, 10.0)


def test_bad_inputs_raise() -> None:
    cov = np.eye(3) * 100.0
    with pytest.raises(ValueError, match="hard_body_radius"):
        foster_pc([100.0, 0.0, 0.0], [0.0, 7e3, 0.0], cov, 0.0)
    with pytest.raises(ValueError, match="v_rel must be non-zero"):
        foster_pc([100.0, 0.0, 0.0], [0.0, 0.0, 0.0], cov, 10.0)
    with pytest.raises(ValueError, match="method="):
        foster_pc([100.0, 0.0, 0.0], [0.0, 7e3, 0.0], cov, 10.0, method="alfano")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        closest_approach([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0])
