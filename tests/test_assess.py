"""Conjunction assessment CLI: JSON contract, avoidance burns vs an independent brute force,
start-up time, and one-line errors with exit code 2."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, rk4_step
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.cli.assess import main
from hybridorbit.conjunction.cdm import Conjunction, read_cdm, read_cdms
from hybridorbit.conjunction.probability import foster_pc
from hybridorbit.experiments.assess import Assessment, assess, method_validity, propagate_coast
from tests.cdm_data import shared_cdm_dir
from tests.cli_helpers import REPO, assert_refused, refusals, run_module

LOCAL = REPO / "tests" / "data" / "cdm"
HST = LOCAL / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
WV3 = LOCAL / "000040115_conj_000030660_20230721_100115_20230720_061903.cdm"
TROPICS = LOCAL / "000048901_conj_000048903_20211219_182317_20211217_232706.cdm"
PC_MAX = 1e-4
KEYS = {
    "message_id",
    "tca_utc",
    "miss_distance_m",
    "relative_speed_m_s",
    "hbr_m",
    "pc",
    "pc_cdm",
    "pc_method_valid",
    "maneuver",
}
MAN_KEYS = {"dv_rtn_m_s", "dv_m_s", "burn_time_utc", "pc_after", "miss_after_m"}


SHARED = shared_cdm_dir()


def _cli(*args: str) -> tuple[subprocess.CompletedProcess[str], float, float]:
    """Run the CLI in a fresh interpreter; returns (result, wall s, child CPU s)."""
    before = os.times()
    t0 = time.perf_counter()
    res = run_module("hybridorbit.assess", *args)
    wall = time.perf_counter() - t0
    after = os.times()
    cpu = (after.children_user - before.children_user) + (
        after.children_system - before.children_system
    )
    return res, wall, cpu


# ---------------------------------------------------------------------------------------------
# Independent brute force: true propagation over a sphere of directions x a grid of sizes
# ---------------------------------------------------------------------------------------------


def _coast_fixed(s: np.ndarray, dur: float, sc: Spacecraft) -> np.ndarray:
    """RK4 with the library's public rk4_step: fixed 10 s steps and one remainder step."""
    fm = ForceModel()
    zero = np.zeros((s.shape[0], 3))
    n_full = int(abs(dur) // 10.0)
    h = math.copysign(10.0, dur)
    for _ in range(n_full):
        s = rk4_step(s, zero, h, fm, sc)
    rest = dur - n_full * h
    if abs(rest) > 1e-9:
        s = rk4_step(s, zero, rest, fm, sc)
    return s


def _sc(b: float) -> Spacecraft:
    return Spacecraft(wet_mass_kg=2.0, dry_mass_kg=0.5, cd=b, area_m2=1.0)


def _fib_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = math.pi * (1.0 + 5**0.5) * i
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)


def brute_force_min_dv(rec: Conjunction, lead_orbits: float, pc_max: float) -> float:
    """Smallest |dv| over 300 sphere directions x sizes, each a true propagation to TCA."""
    p, s = rec.primary, rec.secondary
    a = 1.0 / (2.0 / np.linalg.norm(p.r_m) - p.v_m_s @ p.v_m_s / MU_EARTH)
    lead = lead_orbits * 2.0 * math.pi * math.sqrt(a**3 / MU_EARTH)
    b1 = p.cd_area_over_mass_m2_kg or 0.0
    b2 = s.cd_area_over_mass_m2_kg or 0.0
    x1 = np.concatenate([p.r_m, p.v_m_s, [1.0]])[None]
    x2 = np.concatenate([s.r_m, s.v_m_s, [1.0]])[None]
    p0 = _coast_fixed(x1, -lead, _sc(b1))[0]
    s0 = _coast_fixed(x2, -lead, _sc(b2))
    s_tca = _coast_fixed(s0, lead, _sc(b2))[0]
    q = rtn_basis(p0[:3], p0[3:6])
    dirs = _fib_sphere(300)
    cov = rec.cov_pos_combined_eci

    def pcs(dv_rtn: np.ndarray) -> np.ndarray:
        rows = np.repeat(p0[None], dv_rtn.shape[0], axis=0)
        rows[:, 3:6] += dv_rtn @ q  # Q^T dv for each row
        out = _coast_fixed(rows, lead, _sc(b1))
        r_rel = s_tca[:3] - out[:, :3]
        v_rel = s_tca[3:6] - out[:, 3:6]
        return np.atleast_1d(foster_pc(r_rel, v_rel, cov, rec.hbr_m))

    mags = np.geomspace(1e-4, 3.0, 36)
    pc = pcs((dirs[:, None, :] * mags[None, :, None]).reshape(-1, 3)).reshape(300, -1)
    safe = pc <= pc_max
    first = np.where(safe.any(axis=1), safe.argmax(axis=1), -1)
    lo = np.where(first > 0, mags[np.maximum(first - 1, 0)], 0.0)
    hi = np.where(first >= 0, mags[np.maximum(first, 0)], np.inf)
    # Second pass inside each direction's bracket (8 sizes), for the 40 best directions.
    order = np.argsort(hi)[:40]
    fine = lo[order, None] + (hi[order] - lo[order])[:, None] * np.linspace(0.125, 1.0, 8)
    pc2 = pcs((dirs[order, None, :] * fine[:, :, None]).reshape(-1, 3)).reshape(40, 8)
    ok = pc2 <= pc_max
    best = np.where(ok.any(axis=1), fine[np.arange(40), ok.argmax(axis=1)], np.inf)
    return float(np.min(best))


def _events() -> list[Path]:
    files = [HST, WV3]
    if SHARED is not None:
        files = sorted(SHARED.glob("*.cdm"))
    return files


@pytest.fixture(scope="module")
def shared_or_local_results() -> list[Assessment]:
    return assess(read_cdms(_events()), pc_max=PC_MAX, lead_orbits=0.5)


def test_every_event_above_threshold_gets_a_verified_burn(
    shared_or_local_results: list[Assessment],
) -> None:
    # The decision uses the auto method's Pc: Foster where 2D holds, 3D-Nc otherwise, so the
    # WORLDVIEW 2 event (Foster 4.5e-23, CARA 3D-Nc 1.5e-4) is the tenth event above 1e-4.
    above = [a for a in shared_or_local_results if a.pc_decision > PC_MAX]
    assert above, "the test set must contain events above 1e-4"
    if SHARED is not None:
        assert len(above) == 10
    for a in shared_or_local_results:
        if a.pc_decision <= PC_MAX:
            assert a.maneuver is None
            continue
        m = a.maneuver
        assert m is not None and m.converged, a.record.message_id
        assert m.pc_after < PC_MAX, (a.record.message_id, m.pc_after)
        assert m.pc_after > 0.8 * PC_MAX  # smallest burn: lands near the threshold, not far past
        assert m.dv_m_s == pytest.approx(float(np.linalg.norm(m.dv_rtn_m_s)))
        if a.choice is not None and a.choice.method == "foster":
            assert m.dv_m_s <= 1.25 * m.dv_linear_m_s
        assert abs((a.record.tca_utc - m.burn_time_utc).total_seconds() - m.lead_s) < 1e-3


def test_burns_within_20_percent_of_brute_force(
    shared_or_local_results: list[Assessment],
) -> None:
    for a in shared_or_local_results:
        if a.maneuver is None or (a.choice is not None and a.choice.method != "foster"):
            continue  # the brute force searches the Foster Pc
        bf = brute_force_min_dv(a.record, 0.5, PC_MAX)
        rel = abs(a.maneuver.dv_m_s - bf) / bf
        assert rel < 0.2, (a.record.message_id, a.maneuver.dv_m_s, bf)
        # The recommended burn is essentially optimal: never much worse than the brute force.
        assert a.maneuver.dv_m_s <= 1.05 * bf, (a.record.message_id, a.maneuver.dv_m_s, bf)


def test_lead_time_changes_the_burn() -> None:
    rec = read_cdm(HST)
    half, one = (assess([rec], lead_orbits=n)[0].maneuver for n in (0.5, 1.0))
    assert half is not None and one is not None
    assert one.lead_s == pytest.approx(2 * half.lead_s)
    assert one.pc_after < PC_MAX and half.pc_after < PC_MAX


def test_propagation_round_trip_is_centimetre_level() -> None:
    rec = read_cdm(HST)
    x = np.concatenate([rec.primary.r_m, rec.primary.v_m_s])[None]
    b = np.array([rec.primary.cd_area_over_mass_m2_kg])
    back = propagate_coast(x, b, np.array([-2900.0]))
    again = propagate_coast(back, b, np.array([2900.0]))
    assert np.linalg.norm(again[0, :3] - x[0, :3]) < 0.05
    assert np.linalg.norm(back[0, :3] - x[0, :3]) > 1e6


def test_validity_criterion_flags_low_speed_and_keeps_fast_encounters() -> None:
    assert method_validity(read_cdm(HST)).valid
    assert method_validity(read_cdm(WV3)).valid  # 137 m/s: CARA also calls it valid
    v = method_validity(read_cdm(TROPICS))
    assert not v.valid and any("low relative speed" in r for r in v.reasons)


def test_validity_agrees_with_cara_classification_on_most_shared_cases() -> None:
    if SHARED is None:
        pytest.skip("shared CARA CDM set not present")
    import csv

    with (SHARED / "expected_pc.csv").open() as f:
        rows = {r["Conjunction_ID"]: r for r in csv.DictReader(f)}
    agree = 0
    for rec in read_cdms([SHARED]):
        cara_valid = rows[rec.message_id]["Comment"].startswith("No 2D-Pc method usage violation")
        agree += method_validity(rec).valid == cara_valid
    assert agree >= 22  # 22 of 27 (see docs/ASSESS.md for the 5 that differ)


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def test_json_contract_local(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(LOCAL), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"results", "errors"} and doc["errors"] == []
    out = doc["results"]
    assert isinstance(out, list) and len(out) == 3
    for item in out:
        assert KEYS <= set(item)
        if item["pc"] <= PC_MAX:
            assert item["maneuver"] is None
        else:
            assert MAN_KEYS <= set(item["maneuver"])
            assert len(item["maneuver"]["dv_rtn_m_s"]) == 3
            assert item["maneuver"]["pc_after"] < PC_MAX
    by_id = {x["message_id"]: x for x in out}
    hst = by_id[HST.stem]
    assert hst["pc_method_valid"] is True and hst["hbr_m"] == 10.0
    assert hst["pc_cdm"] == pytest.approx(6.115e-4, rel=1e-3)
    assert by_id[TROPICS.stem]["pc_method_valid"] is False


def test_table_and_overrides(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(HST), "--hbr", "20", "--pc-max", "1e-3", "--lead-orbits", "1"]) == 0
    text = capsys.readouterr().out
    assert "HST" in text and "DELTA 2" in text and "Pc after" in text
    assert main([str(HST), "--json", "--pc-max", "1e-3"]) == 0
    assert json.loads(capsys.readouterr().out)["results"][0]["maneuver"] is None  # 6.1e-4 < 1e-3


def test_cli_on_shared_set_fast_and_exit_0() -> None:
    folder = SHARED or LOCAL
    res, wall, cpu = _cli(str(folder), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)["results"]
    assert len(out) == len(list(folder.glob("*.cdm")))
    # Budget 10 s including start-up. CPU time is the load-independent measure on this shared
    # machine (wall time also counts waiting for the other processes' cores).
    assert cpu < 10.0, (cpu, wall)
    print(f"assess --json on {folder}: wall {wall:.2f} s, CPU {cpu:.2f} s")


def test_cli_does_not_import_torch() -> None:
    code = (
        "import sys, hybridorbit.cli.assess, hybridorbit.conjunction.cdm; "
        "sys.exit(1 if 'torch' in sys.modules else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO, timeout=120).returncode == 0


BAD_FLAGS = """
    --pc-max 2
    --pc-max 0
    --lead-orbits 0
    --lead-orbits 1e-9
    --lead-orbits 11
    --hbr -1
    --hbr abc
    --bogus
"""


@pytest.mark.parametrize(("args", "flag"), refusals(BAD_FLAGS))
def test_cli_bad_flag_exit_2_one_line(args: list[str], flag: str) -> None:
    res, _, _ = _cli(str(HST), *args)
    line = assert_refused(res.returncode, res.stderr, flag)
    assert res.stdout == ""
    if flag != "--bogus":
        assert "(" in line or "[" in line  # the allowed range is named


def test_cli_bad_file_is_its_own_line_the_good_one_still_assessed(tmp_path: Path) -> None:
    bad = tmp_path / "bad.cdm"
    bad.write_text(HST.read_text().replace("[m**2]", "[km**2]", 1))
    res, _, _ = _cli(str(HST), str(bad), "--json")
    assert res.returncode == 3, res.stderr
    doc = json.loads(res.stdout)
    assert [r["message_id"] for r in doc["results"]] == [HST.stem]
    (err,) = doc["errors"]
    assert (err["file"], err["keyword"]) == (str(bad), "CR_R")
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in res.stderr
    assert "bad.cdm" in lines[0] and "CR_R" in lines[0] and "line " in lines[0]
    assert "1 of 2" in lines[1]
    res, _, _ = _cli(str(tmp_path / "missing.cdm"))
    assert res.returncode == 2 and res.stdout == "" and len(res.stderr.strip().splitlines()) == 1
