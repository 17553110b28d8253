"""Tests for hybridorbit.astro.lambert (Izzo 2015 Lambert solver).

Truths from outside the code: textbook examples to their printed digits (Curtis, Vallado),
the Hohmann transfer speeds (vis-viva), two-body propagation with scipy's DOP853, and
lamberthub's izzo2015 as an independent implementation (slow test only: GPL-3.0, never
imported by the library).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.lambert import solve_lambert, solve_lambert_batch

KM = 1000.0


def _propagate(r0: np.ndarray, v0: np.ndarray, tof: float, mu: float = MU_EARTH) -> np.ndarray:
    """Two-body propagation with DOP853 at rtol 1e-12 (independent of the solver)."""

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        r = y[:3]
        return np.concatenate([y[3:], -mu * r / np.linalg.norm(r) ** 3])

    sol = solve_ivp(
        rhs, (0.0, tof), np.concatenate([r0, v0]), method="DOP853", rtol=1e-12, atol=1e-9
    )
    assert sol.success
    return sol.y[:3, -1]


# ----------------------------------------------------------------------------------------------
# Textbook cases
# ----------------------------------------------------------------------------------------------


def test_curtis_example_5_2() -> None:
    # Curtis, Orbital Mechanics for Engineering Students, Example 5.2 (mu = 398600 km^3/s^2).
    r1 = np.array([5000.0, 10000.0, 2100.0]) * KM
    r2 = np.array([-14600.0, 2500.0, 7000.0]) * KM
    v1, v2 = solve_lambert(r1, r2, 3600.0, mu=398600.0e9)
    # Printed to 5 significant figures: half a unit in the last digit.
    np.testing.assert_allclose(v1 / KM, [-5.9925, 1.9254, 3.2456], atol=5e-5)
    np.testing.assert_allclose(v2 / KM, [-3.3125, -4.1966, -0.38529], atol=5e-5)
    assert abs(v2[2] / KM - (-0.38529)) < 5e-6


def test_vallado_example_7_5() -> None:
    # Vallado, Fundamentals of Astrodynamics and Applications (4th ed.), Example 7-5:
    # r0 = 2.5 ER along I, r = 1.9151111 I + 1.6069690 J ER, dt = 76 min, short way.
    # Printed v0 = 2.058913 I + 2.915965 J km/s, v = -3.451565 I + 0.910315 J km/s. The book's
    # universal-variable iteration stops at ~1e-6 of its last digit, so allow one unit there.
    re_km = 6378.137
    r1 = np.array([2.5, 0.0, 0.0]) * re_km * KM
    r2 = np.array([1.9151111, 1.6069690, 0.0]) * re_km * KM
    v1, v2 = solve_lambert(r1, r2, 76.0 * 60.0, mu=398600.4418e9)
    np.testing.assert_allclose(v1 / KM, [2.058913, 2.915965, 0.0], atol=1e-6)
    np.testing.assert_allclose(v2 / KM, [-3.451565, 0.910315, 0.0], atol=1e-6)


@pytest.mark.parametrize("delta", [1e-3, 1e-5, 1e-7])
def test_near_180_deg_gives_hohmann_speeds(delta: float) -> None:
    # Coplanar circular orbits at 7000 and 8000 km; tof = half the transfer ellipse period.
    # At exactly 180 deg the answer is Hohmann (vis-viva at peri- and apoapsis); a transfer
    # angle 180 - delta deg must approach it continuously (error O(delta)).
    ra, rb = 7000.0 * KM, 8000.0 * KM
    a = 0.5 * (ra + rb)
    tof = math.pi * math.sqrt(a**3 / MU_EARTH)
    vp = math.sqrt(MU_EARTH * (2.0 / ra - 1.0 / a))
    va = math.sqrt(MU_EARTH * (2.0 / rb - 1.0 / a))
    th = math.radians(180.0 - delta)
    r1 = np.array([ra, 0.0, 0.0])
    r2 = rb * np.array([math.cos(th), math.sin(th), 0.0])
    v1, v2 = solve_lambert(r1, r2, tof)
    rel = math.radians(delta) * 10.0
    assert abs(v1[1] - vp) / vp < rel
    assert abs(v1[0]) / vp < rel and abs(v1[2]) == 0.0
    assert abs(np.linalg.norm(v2) - va) / va < rel


def test_exact_180_deg_with_h_ref_is_hohmann() -> None:
    ra, rb = 6878.0 * KM, 7078.0 * KM
    a = 0.5 * (ra + rb)
    tof = math.pi * math.sqrt(a**3 / MU_EARTH)
    vp = math.sqrt(MU_EARTH * (2.0 / ra - 1.0 / a))
    va = math.sqrt(MU_EARTH * (2.0 / rb - 1.0 / a))
    # An inclined plane: rotate the equatorial geometry by 98 deg about x (retrograde orbit).
    inc = math.radians(98.0)
    rot = np.array(
        [[1.0, 0.0, 0.0], [0.0, math.cos(inc), -math.sin(inc)], [0.0, math.sin(inc), math.cos(inc)]]
    )
    r1 = rot @ np.array([ra, 0.0, 0.0])
    r2 = rot @ np.array([-rb, 0.0, 0.0])
    h_ref = rot @ np.array([0.0, 0.0, 1.0])
    v1, v2 = solve_lambert(r1, r2, tof, h_ref=h_ref)
    np.testing.assert_allclose(v1, rot @ np.array([0.0, vp, 0.0]), rtol=0, atol=1e-9 * vp)
    np.testing.assert_allclose(v2, rot @ np.array([0.0, -va, 0.0]), rtol=0, atol=1e-9 * va)


def test_h_ref_picks_direction_of_motion_for_retrograde_orbit() -> None:
    # A 98 deg orbit has h_z < 0: with h_ref = its angular momentum the transfer moves with
    # it (short way here), which is prograde=False in the z convention.
    inc = math.radians(98.0)
    h = np.array([0.0, -math.sin(inc), math.cos(inc)])
    r1 = 6878.0 * KM * np.array([1.0, 0.0, 0.0])
    e2 = np.cross(h, r1 / np.linalg.norm(r1))
    th = math.radians(60.0)
    r2 = 7078.0 * KM * (math.cos(th) * np.array([1.0, 0.0, 0.0]) + math.sin(th) * e2)
    v1_ref, _ = solve_lambert(r1, r2, 1200.0, h_ref=h)
    v1_rg, _ = solve_lambert(r1, r2, 1200.0, prograde=False)
    assert np.dot(np.cross(r1, v1_ref), h) > 0.0
    np.testing.assert_allclose(v1_ref, v1_rg, rtol=1e-14)


# ----------------------------------------------------------------------------------------------
# Propagation: the returned v1 reaches r2 after tof, and v2 is the arrival velocity
# ----------------------------------------------------------------------------------------------


def _random_case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    def unit() -> np.ndarray:
        u = rng.normal(size=3)
        return u / np.linalg.norm(u)

    r1 = rng.uniform(6700.0, 12000.0) * KM * unit()
    r2 = rng.uniform(6700.0, 12000.0) * KM * unit()
    return r1, r2


@pytest.mark.parametrize("seed", range(8))
def test_propagation_reaches_r2(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r1, r2 = _random_case(rng)
    revs = seed % 3
    low_path = bool(seed % 2)
    prograde = seed % 4 != 3
    period_lo = 2.0 * math.pi * math.sqrt((6700.0 * KM) ** 3 / MU_EARTH)
    tof = (revs + rng.uniform(0.3, 0.9)) * 1.6 * period_lo
    v1, v2 = solve_lambert(r1, r2, tof, revs=revs, prograde=prograde, low_path=low_path)
    r_end = _propagate(r1, v1, tof)
    # Brief: within 1 m; measured < 1 mm (relative < 1e-10), so hold it to relative 1e-9.
    assert np.linalg.norm(r_end - r2) < 1e-9 * np.linalg.norm(r2)
    # Energy: v2 is on the same conic.
    e1 = 0.5 * v1 @ v1 - MU_EARTH / np.linalg.norm(r1)
    e2 = 0.5 * v2 @ v2 - MU_EARTH / np.linalg.norm(r2)
    assert abs(e1 - e2) < 1e-9 * abs(e1)


def test_multirev_both_branches_reach_r2_and_differ() -> None:
    r1 = np.array([7000.0, 0.0, 0.0]) * KM
    r2 = 7500.0 * KM * np.array([math.cos(2.0), math.sin(2.0), 0.3])
    tof = 3.4 * 2.0 * math.pi * math.sqrt((7200.0 * KM) ** 3 / MU_EARTH)
    sols = []
    for low in (True, False):
        v1, _ = solve_lambert(r1, r2, tof, revs=2, low_path=low)
        assert np.linalg.norm(_propagate(r1, v1, tof) - r2) < 1.0
        sols.append(v1)
    assert np.linalg.norm(sols[0] - sols[1]) > 1.0


def test_hyperbolic_and_near_parabolic() -> None:
    r1 = np.array([7000.0, 0.0, 0.0]) * KM
    r2 = np.array([0.0, 9000.0, 1000.0]) * KM
    for tof in (300.0, 900.0, 1500.0):  # fast: hyperbolic to near-parabolic arcs
        v1, _ = solve_lambert(r1, r2, tof)
        assert np.linalg.norm(_propagate(r1, v1, tof) - r2) < 1.0


# ----------------------------------------------------------------------------------------------
# Batched solver
# ----------------------------------------------------------------------------------------------


def _random_options_and_batch(
    rng: np.random.Generator,
    r1: np.ndarray,
    r2: np.ndarray,
    tof: np.ndarray,
    max_revs: int,
    p_prograde: float,
) -> tuple[list[dict], np.ndarray, np.ndarray]:
    """Random revs (0..max_revs), low_path and prograde per case, as solve_lambert keywords,
    and the batched solution of all cases (NaN rows where infeasible)."""
    n = len(tof)
    revs = rng.integers(0, max_revs + 1, n)
    low = rng.random(n) < 0.5
    prog = rng.random(n) < p_prograde
    v1b, v2b = solve_lambert_batch(
        r1, r2, tof, revs=revs, prograde=prog, low_path=low, strict=False
    )
    cases = [
        {"revs": int(m), "prograde": bool(p), "low_path": bool(lo)}
        for m, p, lo in zip(revs, prog, low, strict=True)
    ]
    return cases, v1b, v2b


def test_batch_matches_scalar() -> None:
    rng = np.random.default_rng(42)
    n = 400
    r1 = np.stack([_random_case(rng)[0] for _ in range(n)])
    r2 = np.stack([_random_case(rng)[1] for _ in range(n)])
    tof = rng.uniform(300.0, 40000.0, n)
    cases, v1b, v2b = _random_options_and_batch(rng, r1, r2, tof, max_revs=2, p_prograde=0.7)
    n_feasible = 0
    for i, opts in enumerate(cases):
        try:
            v1, v2 = solve_lambert(r1[i], r2[i], tof[i], **opts)
        except ValueError:
            assert np.all(np.isnan(v1b[i])) and np.all(np.isnan(v2b[i]))
            continue
        n_feasible += 1
        np.testing.assert_allclose(v1b[i], v1, rtol=0, atol=1e-9 * np.linalg.norm(v1))
        np.testing.assert_allclose(v2b[i], v2, rtol=0, atol=1e-9 * np.linalg.norm(v2))
    assert n_feasible > n // 2


def test_batch_h_ref_and_180_deg() -> None:
    ra, rb = 6878.0 * KM, 7078.0 * KM
    tof = math.pi * math.sqrt((0.5 * (ra + rb)) ** 3 / MU_EARTH)
    r1 = np.array([[ra, 0.0, 0.0], [ra, 0.0, 0.0]])
    r2 = np.array([[-rb, 0.0, 0.0], [0.0, rb, 0.0]])
    v1, _ = solve_lambert_batch(r1, r2, [tof, tof], h_ref=[0.0, 0.0, 1.0])
    for i in range(2):
        s1, _ = solve_lambert(r1[i], r2[i], tof, h_ref=[0.0, 0.0, 1.0])
        np.testing.assert_allclose(v1[i], s1, rtol=1e-12)
    with pytest.raises(ValueError, match="collinear"):
        solve_lambert_batch(r1, r2, [tof, tof])
    v1n, _ = solve_lambert_batch(r1, r2, [tof, tof], strict=False)
    assert np.all(np.isnan(v1n[0])) and np.all(np.isfinite(v1n[1]))


def test_batch_infeasible_revs() -> None:
    r1 = np.array([[7000.0, 0.0, 0.0]]) * KM
    r2 = np.array([[0.0, 7000.0, 0.0]]) * KM
    with pytest.raises(ValueError, match=r"revs\[0\]=3 .*minimum time of flight"):
        solve_lambert_batch(r1, r2, [3000.0], revs=3)
    v1, v2 = solve_lambert_batch(r1, r2, [3000.0], revs=3, strict=False)
    assert np.all(np.isnan(v1)) and np.all(np.isnan(v2))


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------

R1 = np.array([7000.0, 0.0, 0.0]) * KM
R2 = np.array([0.0, 7500.0, 100.0]) * KM


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tof": 0.0}, r"tof=0.0 s must be finite and > 0"),
        ({"tof": -5.0}, r"tof=-5.0 s"),
        ({"tof": float("nan")}, r"tof=nan"),
        ({"r2": R1.copy()}, r"r1 == r2"),
        ({"r1": np.zeros(3)}, r"r1=.* must be non-zero"),
        ({"r2": np.array([np.inf, 0.0, 0.0])}, r"r2=.* must be finite"),
        ({"r1": np.ones(4)}, r"r1 must have shape \(3,\)"),
        ({"mu": -1.0}, r"mu=-1.0"),
        ({"revs": -1}, r"revs=-1 must be an integer >= 0"),
        (
            {"revs": 5},
            r"revs=5 has no solution for tof=3000.0 s.*allowed revs for this tof: 0\.\.0",
        ),
        ({"r2": -2.0 * R1}, r"transfer angle 180 deg.*pass h_ref"),
        ({"r2": 2.0 * R1}, r"same way"),
    ],
)
def test_bad_input_raises(kwargs: dict, match: str) -> None:
    args = {"r1": R1, "r2": R2, "tof": 3000.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        solve_lambert(**args)


def test_batch_bad_input() -> None:
    r1 = np.tile(R1, (3, 1))
    r2 = np.tile(R2, (3, 1))
    with pytest.raises(ValueError, match=r"tof\[1\]=0.0 s must be > 0"):
        solve_lambert_batch(r1, r2, [100.0, 0.0, 100.0])
    with pytest.raises(ValueError, match=r"r1 must have shape \(N, 3\)"):
        solve_lambert_batch(R1, R2, 100.0)
    bad = r2.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"r2\[2\] must be finite"):
        solve_lambert_batch(r1, bad, 100.0)


# ----------------------------------------------------------------------------------------------
# Independent solver (slow: lamberthub compiles with numba for seconds; GPL-3.0, test-only)
# ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_against_lamberthub_izzo2015() -> None:
    lamberthub = pytest.importorskip("lamberthub")
    rng = np.random.default_rng(7)
    n = 600
    r1 = rng.normal(size=(n, 3)) * 7e6
    r2 = rng.normal(size=(n, 3)) * 8e6
    tof = rng.uniform(300.0, 80000.0, n)
    cases, v1b, v2b = _random_options_and_batch(rng, r1, r2, tof, max_revs=3, p_prograde=0.5)
    checked = 0
    for i, opts in enumerate(cases):
        try:
            a1, a2 = lamberthub.izzo2015(
                MU_EARTH,
                r1[i],
                r2[i],
                tof[i],
                M=opts["revs"],
                prograde=opts["prograde"],
                low_path=opts["low_path"],
                rtol=1e-12,
                atol=1e-13,
            )
        except (ValueError, RuntimeError):
            # lamberthub reports no solution: so must we.
            assert np.all(np.isnan(v1b[i]))
            continue
        checked += 1
        s1, s2 = solve_lambert(r1[i], r2[i], tof[i], **opts)
        np.testing.assert_allclose(s1, a1, rtol=0, atol=1e-10 * np.linalg.norm(a1))
        np.testing.assert_allclose(s2, a2, rtol=0, atol=1e-10 * np.linalg.norm(a2))
        np.testing.assert_allclose(v1b[i], a1, rtol=0, atol=1e-10 * np.linalg.norm(a1))
        np.testing.assert_allclose(v2b[i], a2, rtol=0, atol=1e-10 * np.linalg.norm(a2))
    assert checked > n // 2
