"""Hall's 2D-Nc against NASA CARA's values, Foster's 2D Pc and the 3D-Nc.

Facts from outside the code: CARA's Pc2D and Nc3D on the 27 shared CDMs (expected_pc.csv)
and its 2D-validity classification; Hall (2021): for a short rectilinear encounter Nc -> the
2D Pc. Measured (this implementation): on CARA's 12 2D-valid events the 2D-Nc is within
8.5e-4 of CARA's Nc3D (median 7.9e-4, the offset our 3D-Nc has too) and within 1.9e-2 of
CARA's Pc2D (median 1.1e-4; the largest is NOAA 18 vs NOAA 16 DEB, where CARA's own Pc2D and
Nc3D differ by 1.9 %).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.cli.assess import main
from hybridorbit.conjunction import collision_probability_from_cdm
from hybridorbit.conjunction.nc2d import _laplace_sphere, nc2d_batch
from hybridorbit.conjunction.nc3d import nc3d_batch
from hybridorbit.conjunction.probability import foster_pc
from tests.cdm_data import LOCAL_CDM_DIR
from tests.conjunction._cara import CaraSet, load_cara


@pytest.fixture(scope="module")
def cara() -> CaraSet:
    return load_cara()


@pytest.fixture(scope="module")
def nc2d(cara: CaraSet):
    return nc2d_batch(*cara.arrays, cara.hbr)


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a / b - 1.0)


def test_nc2d_matches_cara_on_2d_valid_events(cara: CaraSet, nc2d) -> None:
    valid = cara.cara_2d_valid
    assert valid.sum() == 12
    to_nc3d = _rel(nc2d.pc, cara.col("Nc3D"))[valid]
    to_pc2d = _rel(nc2d.pc, cara.col("Pc2D"))[valid]
    print(f"2D-valid: vs Nc3D max {to_nc3d.max():.2e}, vs Pc2D max {to_pc2d.max():.2e}")
    assert np.all(nc2d.converged[valid])
    assert to_nc3d.max() < 1e-3  # measured 8.5e-4
    assert np.median(to_pc2d) < 2e-4  # measured 1.1e-4
    # CARA's Pc2D and Nc3D themselves differ by up to 1.9 % here (NOAA 18 vs NOAA 16 DEB): the
    # 2D-Nc follows Nc3D, so against Pc2D it is within that gap, 5e-3 where the gap is < 1 %.
    gap = _rel(cara.col("Nc3D"), cara.col("Pc2D"))[valid]
    assert to_pc2d.max() < 2e-2  # measured 1.89e-2
    assert to_pc2d[gap < 1e-2].max() < 6e-3  # measured 4.9e-3


def test_nc2d_against_cara_nc3d_on_all_27(cara: CaraSet, nc2d) -> None:
    comments = [r["Comment"] for r in cara.rows]
    extended_3d = np.array([c.startswith("3D-Nc method usage violation") for c in comments])
    extended_2d = np.array([c.startswith("2D-Nc method usage violation") for c in comments])
    rel = _rel(nc2d.pc, cara.col("Nc3D"))
    single = ~(extended_2d | extended_3d)
    print(f"vs Nc3D: {rel[single].max():.2e} on {single.sum()}; extended {rel[~single]}")
    assert np.all(nc2d.converged)
    assert np.all(nc2d.n_negative_curvature == 0)
    # Every event with one encounter peak, 2D-valid or not (curvilinear ones included).
    assert single.sum() == 25 and rel[single].max() < 1e-3  # measured 8.5e-4
    # TROPICS vs LINCS2 at 0.33 m/s (CARA: 2D-Nc usage violation): still 1.6e-3.
    assert rel[extended_2d].max() < 3e-3
    # TROPICS vs LINCS2 at 11 m/s (CARA: even 3D-Nc usage violation): the rate accrues over a
    # span no single Gaussian in time describes, and the 2D-Nc misses it entirely.
    assert np.all(nc2d.pc[extended_3d] < 1e-100 * cara.col("Nc3D")[extended_3d])


def test_batch_equals_per_event_calls(cara: CaraSet, nc2d) -> None:
    for i in range(len(cara.rows)):
        one = nc2d_batch(*(x[i : i + 1] for x in cara.arrays), cara.hbr[i : i + 1])
        assert one.pc[0] == pytest.approx(nc2d.pc[i], rel=1e-12, abs=1e-300)
        assert one.t_min_s[0] == pytest.approx(nc2d.t_min_s[i], rel=1e-9, abs=1e-12)
        assert one.converged[0] == nc2d.converged[i]


def _leo_crossing() -> tuple[np.ndarray, ...]:
    """Two 500 km circular orbits crossing at 7 km/s, 38 m miss, states at the exact TCA."""
    a = 6378137.0 + 500e3
    vc = np.sqrt(MU_EARTH / a)
    half = np.arcsin(7000.0 / (2.0 * vc))  # half the inclination difference
    r1 = np.array([a, 0.0, 0.0])
    v1 = vc * np.array([0.0, np.cos(half), np.sin(half)])
    v2 = vc * np.array([0.0, np.cos(half), -np.sin(half)])
    vh = (v2 - v1) / np.linalg.norm(v2 - v1)
    miss = np.array([30.0, 20.0, 10.0])
    r2 = r1 + miss - (miss @ vh) * vh
    c1 = np.diag([80.0**2, 120.0**2, 60.0**2, 0.05**2, 0.1**2, 0.05**2])
    c2 = np.diag([100.0**2, 150.0**2, 90.0**2, 0.1**2, 0.15**2, 0.1**2])
    return r1, v1, c1, r2, v2, c2


def test_short_leo_crossing_equals_foster() -> None:
    r1, v1, c1, r2, v2, c2 = _leo_crossing()
    hbr = np.array([10.0])
    args = (r1[None], v1[None], c1[None], r2[None], v2[None], c2[None], hbr)
    res = nc2d_batch(*args)
    foster = float(foster_pc(r2 - r1, v2 - v1, c1[:3, :3] + c2[:3, :3], 10.0))
    assert res.converged[0] and abs(res.t_min_s[0]) < 1e-6
    assert res.pc[0] == pytest.approx(foster, rel=2e-4)  # measured 1.0e-4 (goal 1e-3)
    # The time integral is the only difference from the 3D-Nc: here they agree to 1e-8.
    assert res.pc[0] == pytest.approx(nc3d_batch(*args).pc[0], rel=1e-6)


def test_api_method_nc2d() -> None:
    cdm = LOCAL_CDM_DIR / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
    res = collision_probability_from_cdm(cdm, "nc2d")
    # HST vs DELTA 2 R/B: CARA Pc2D 6.1148e-4, Nc3D 6.1263e-4.
    assert res.method == "nc2d" and res.converged
    assert res.pc == pytest.approx(6.1263e-4, rel=1e-3)
    assert "t_min" in res.detail


def test_assess_cli_method_nc2d(capsys) -> None:  # type: ignore[no-untyped-def]
    hst = LOCAL_CDM_DIR / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
    assert main([str(hst), "--method", "nc2d", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)["results"][0]["methods"]["nc2d"]
    assert res["pc"] == pytest.approx(6.1263e-4, rel=1e-3)


def test_concave_time_profile_is_counted_not_nan() -> None:
    # Q_u larger at t_min than either side (mode 500 m off at the middle time only): every
    # sphere point is non-convex in t and so is Q0; counted and flagged, never NaN.
    ru = np.zeros((1, 3, 3))
    ru[0, 1] = [500.0, 0.0, 0.0]
    vu = np.tile([7000.0, 0.0, 0.0], (1, 3, 1))
    ps = np.tile(np.diag([1e4, 1e4, 1e4, 1e-2, 1e-2, 1e-2]), (1, 3, 1, 1))
    nc, n_neg, convex = _laplace_sphere(ru, vu, ps, np.array([1.0]), np.array([10.0]))
    assert n_neg[0] == 5810 and not convex[0]
    assert np.isfinite(nc[0]) and nc[0] == 0.0
