"""CDM reader: CARA's Pc reproduced, SI units and frames, and every malformed input rejected."""

from __future__ import annotations

import csv
import dataclasses
import re
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from hybridorbit.astro.frames import relative_state_rtn, rtn_basis
from hybridorbit.conjunction.cdm import (
    CDMError,
    CDMRecord,
    Conjunction,
    parse_cdm,
    read_cdm,
    read_cdms,
)
from hybridorbit.conjunction.probability import foster_pc
from tests.cdm_data import shared_cdm_dir

REPO = Path(__file__).resolve().parents[1]
LOCAL = REPO / "tests" / "data" / "cdm"
HST = LOCAL / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
TROPICS = LOCAL / "000048901_conj_000048903_20211219_182317_20211217_232706.cdm"


def _expected(folder: Path) -> dict[str, dict[str, str]]:
    with (folder / "expected_pc.csv").open() as f:
        return {row["Conjunction_ID"]: row for row in csv.DictReader(f)}


def _pc(rec: Conjunction) -> float:
    return float(foster_pc(rec.r_rel_m, rec.v_rel_m_s, rec.cov_pos_combined_eci, rec.hbr_m))


SHARED = shared_cdm_dir()
SHARED_IDS = sorted(_expected(SHARED)) if SHARED else []


# ---------------------------------------------------------------------------------------------
# Pc against CARA
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cid", sorted(_expected(LOCAL)))
def test_local_pc_matches_cara(cid: str) -> None:
    row = _expected(LOCAL)[cid]
    rec = read_cdm(LOCAL / f"{cid}.cdm")
    ref = float(row["Pc2D_NoAdj"])
    assert _pc(rec) == pytest.approx(ref, rel=1e-2)
    assert rec.hbr_m == float(row["HBR_m"])


@pytest.mark.parametrize("cid", SHARED_IDS or ["<no shared data>"])
def test_shared_pc_within_1_percent_of_cara(cid: str) -> None:
    if SHARED is None:
        pytest.skip("shared CARA CDM set not present (../shared/data/cara_cdm)")
    row = _expected(SHARED)[cid]
    rec = read_cdm(SHARED / f"{cid}.cdm")
    ref = float(row["Pc2D_NoAdj"])
    assert abs(_pc(rec) / ref - 1.0) < 1e-2, (cid, _pc(rec), ref)
    assert np.linalg.norm(rec.r_rel_m) == pytest.approx(float(row["MissDist_m"]), rel=1e-6)
    assert np.linalg.norm(rec.v_rel_m_s) == pytest.approx(float(row["Vrel_mps"]), rel=1e-6)


def test_shared_median_relative_error_below_1e4() -> None:
    if SHARED is None:
        pytest.skip("shared CARA CDM set not present (../shared/data/cara_cdm)")
    exp = _expected(SHARED)
    recs = read_cdms([SHARED])
    assert len(recs) == len(exp) == 27
    err = [abs(_pc(r) / float(exp[r.message_id]["Pc2D_NoAdj"]) - 1.0) for r in recs]
    assert float(np.median(err)) < 1e-4
    assert all(not r.repairs for r in recs)  # real messages: used as written


# ---------------------------------------------------------------------------------------------
# Record contents: SI, ECI, frames
# ---------------------------------------------------------------------------------------------


def test_record_fields_units_and_frames() -> None:
    rec = read_cdm(HST)
    assert CDMRecord is Conjunction
    assert rec.message_id == HST.stem
    assert rec.tca_utc == datetime(2021, 3, 15, 21, 29, 55, 881000, tzinfo=UTC)
    assert rec.tca_iso.startswith("2021-03-15T21:29:55.881") and rec.tca_iso.endswith("Z")
    assert rec.primary.name == "HST" and rec.secondary.name == "DELTA 2 R/B(1)"
    assert rec.hbr_m == 10.0 and rec.hbr_source == "COMMENT HBR"
    assert rec.pc_cdm == pytest.approx(6.115e-4, rel=1e-3)
    # km -> m, km/s -> m/s.
    assert 6.8e6 < np.linalg.norm(rec.primary.r_m) < 7.0e6
    assert 7.0e3 < np.linalg.norm(rec.primary.v_m_s) < 8.0e3
    assert rec.miss_distance_cdm_m == pytest.approx(np.linalg.norm(rec.r_rel_m), abs=1.0)
    for obj in (rec.primary, rec.secondary):
        c = obj.cov_eci
        assert c.shape == (6, 6) and np.allclose(c, c.T)
        q = rtn_basis(obj.r_m, obj.v_m_s)
        rot = np.kron(np.eye(2), q)
        # Rotating back with the object's own RTN basis recovers the message's RTN matrix.
        assert np.allclose(rot @ c @ rot.T, obj.cov_rtn, rtol=1e-10, atol=1e-9)
        assert obj.r_m.flags.writeable is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.hbr_m = 1.0  # type: ignore[misc]


def test_relative_state_matches_message_rtn() -> None:
    # RELATIVE_POSITION_R/T/N are the secondary relative to the primary in the primary's RTN:
    # the same frame convention as hybridorbit.astro.frames, within the file's 0.1 m rounding.
    text = HST.read_text()

    def value(key: str) -> float:
        m = re.search(rf"^{key}\s*=\s*(\S+)", text, re.M)
        assert m is not None
        return float(m.group(1))

    rec = read_cdm(HST)
    p, s = rec.primary, rec.secondary
    rho, rho_dot = relative_state_rtn(p.r_m, p.v_m_s, s.r_m, s.v_m_s)
    expect = [value(f"RELATIVE_POSITION_{a}") for a in "RTN"]
    expect_v = [value(f"RELATIVE_VELOCITY_{a}") for a in "RTN"]
    assert np.allclose(rho, expect, atol=0.2)
    assert np.allclose(rho_dot, expect_v, atol=0.2)


def test_hbr_override_and_missing_hbr(tmp_path: Path) -> None:
    rec = read_cdm(HST, hbr_m=20.0)
    assert rec.hbr_m == 20.0 and rec.hbr_source == "override"
    assert _pc(rec) > _pc(read_cdm(HST))
    text = "\n".join(x for x in HST.read_text().splitlines() if "HBR" not in x)
    f = tmp_path / "nohbr.cdm"
    f.write_text(text)
    with pytest.raises(CDMError, match=r"COMMENT HBR"):
        read_cdm(f)
    assert read_cdm(f, hbr_m=5.0).hbr_m == 5.0
    with pytest.raises(CDMError, match="hbr_m"):
        read_cdm(HST, hbr_m=-1.0)


def test_day_of_year_time_format(tmp_path: Path) -> None:
    text = HST.read_text().replace("2021-03-15T21:29:55.881", "2021-074T21:29:55.881")
    rec = parse_cdm(text)
    assert rec.tca_utc == read_cdm(HST).tca_utc


# ---------------------------------------------------------------------------------------------
# Malformed messages: CDMError naming file, keyword and line, on one line
# ---------------------------------------------------------------------------------------------


def _lines() -> list[str]:
    return HST.read_text().splitlines()


def _line_of(lines: list[str], key: str, nth: int = 1) -> int:
    """1-based line number of the nth line whose keyword is ``key``."""
    hits = [i + 1 for i, x in enumerate(lines) if x.split("=")[0].strip() == key]
    return hits[nth - 1]


def _broken(tmp_path: Path, lines: list[str]) -> Path:
    f = tmp_path / "broken.cdm"
    f.write_text("\n".join(lines) + "\n")
    return f


def _check_error(path: Path, keyword: str, line: int) -> CDMError:
    with pytest.raises(CDMError) as info:
        read_cdm(path)
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    assert "\n" not in msg
    assert str(path) in msg
    assert keyword in msg
    assert f"line {line}:" in msg, msg
    return info.value


def test_missing_covariance_term(tmp_path: Path) -> None:
    lines = _lines()
    k = _line_of(lines, "CN_N", 2)
    del lines[k - 1]
    f = _broken(tmp_path, lines)
    err = _check_error(f, "CN_N", len(lines))
    assert "OBJECT2" in str(err)


def test_missing_whole_covariance(tmp_path: Path) -> None:
    cov_line = re.compile(r"^C(R|T|N|RDOT|TDOT|NDOT)_(R|T|N|RDOT|TDOT|NDOT)\s*=")
    lines = [x for x in _lines() if not cov_line.match(x)]
    assert len(lines) == len(_lines()) - 42
    f = _broken(tmp_path, lines)
    _check_error(f, "CR_R", len(lines))


def test_wrong_unit(tmp_path: Path) -> None:
    lines = _lines()
    k = _line_of(lines, "CR_R")
    lines[k - 1] = lines[k - 1].replace("[m**2]", "[km**2]")
    err = _check_error(_broken(tmp_path, lines), "CR_R", k)
    assert "[m**2]" in str(err)
    lines = _lines()
    k = _line_of(lines, "X", 2)
    lines[k - 1] = lines[k - 1].replace("[km]", "[m]")
    _check_error(_broken(tmp_path, lines), "X", k)


@pytest.mark.parametrize("frame", ["TOD", "ITRF", "eme2000"])
def test_unsupported_ref_frame(tmp_path: Path, frame: str) -> None:
    lines = _lines()
    k = _line_of(lines, "REF_FRAME", 2)
    lines[k - 1] = f"REF_FRAME = {frame}"
    err = _check_error(_broken(tmp_path, lines), "REF_FRAME", k)
    assert "EME2000" in str(err)


def test_non_positive_definite_covariance(tmp_path: Path) -> None:
    lines = _lines()
    k = _line_of(lines, "CR_R")
    lines[k - 1] = "CR_R = -5.0e+03 [m**2]"
    err = _check_error(_broken(tmp_path, lines), "CR_R", k)
    assert "positive" in str(err)


def test_round_off_non_pd_covariance_is_repaired_and_reported(tmp_path: Path) -> None:
    # A position block with eigenvalue ratio -1e-9 (round-off, not a modelling error): clipped
    # as CARA does (Hall et al. 2017), and the repair is reported in the record.
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    p = q @ np.diag([-1e-3, 1e2, 1e6]) @ q.T
    lines = _lines()
    names = {
        "CR_R": (0, 0),
        "CT_R": (1, 0),
        "CT_T": (1, 1),
        "CN_R": (2, 0),
        "CN_T": (2, 1),
        "CN_N": (2, 2),
    }
    for key, (i, j) in names.items():
        k = _line_of(lines, key, 2)
        lines[k - 1] = f"{key} = {p[i, j]:.17e} [m**2]"
    rec = read_cdm(_broken(tmp_path, lines))
    assert rec.primary.cov_repair is None
    assert rec.secondary.cov_repair is not None and "clipped" in rec.secondary.cov_repair
    assert len(rec.repairs) == 1 and rec.repairs[0].startswith("OBJECT2")
    assert np.linalg.eigvalsh(rec.secondary.cov_rtn[:3, :3])[0] > 0


@pytest.mark.parametrize("cut", [0.3, 0.6, 0.95])
def test_truncated_file(tmp_path: Path, cut: float) -> None:
    text = HST.read_text()
    f = tmp_path / "trunc.cdm"
    f.write_text(text[: int(len(text) * cut)])
    with pytest.raises(CDMError) as info:
        read_cdm(f)
    msg = str(info.value)
    assert str(f) in msg and "line " in msg and "\n" not in msg
    # Either a cut line (syntax) or a missing obligatory keyword at the end of the message.
    assert "truncated" in msg or "not a number" in msg or "not a KVN line" in msg, msg


@pytest.mark.parametrize(
    ("edit", "keyword"),
    [
        (lambda ls: ls.insert(5, "MISS_DISTANCE = 1 [m]"), "MISS_DISTANCE"),  # duplicate
        (lambda ls: ls.insert(5, "FOO_BAR = 1"), "FOO_BAR"),  # unknown keyword
        (lambda ls: ls.insert(5, "this is not kvn"), "this is not kvn"),
        (lambda ls: ls.__setitem__(6, "TCA = 2021-13-45T99:00:00"), "TCA"),
        (lambda ls: ls.__setitem__(_line_of(ls, "CT_T") - 1, "CT_T = 1.0e+0x [m**2]"), "CT_T"),
        (lambda ls: ls.__setitem__(_line_of(ls, "CT_T") - 1, "CT_T = nan [m**2]"), "CT_T"),
    ],
)
def test_other_syntax_errors(tmp_path: Path, edit, keyword: str) -> None:
    lines = _lines()
    edit(lines)
    f = _broken(tmp_path, lines)
    with pytest.raises(CDMError) as info:
        read_cdm(f)
    msg = str(info.value)
    assert str(f) in msg and keyword in msg and re.search(r"line \d+:", msg) and "\n" not in msg


def test_empty_and_unreadable_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.cdm"
    empty.write_text("")
    with pytest.raises(CDMError, match="empty"):
        read_cdm(empty)
    with pytest.raises(CDMError, match="cannot read"):
        read_cdm(tmp_path / "missing.cdm")
    with pytest.raises(CDMError, match=r"no \*\.cdm"):
        read_cdms([_empty_dir(tmp_path)])


def _empty_dir(tmp_path: Path) -> Path:
    d = tmp_path / "emptydir"
    d.mkdir()
    return d


def test_low_speed_file_parses() -> None:
    rec = read_cdm(TROPICS)
    assert np.linalg.norm(rec.v_rel_m_s) < 1.0
    assert _pc(rec) == pytest.approx(4.514373246174853e-81, rel=1e-2)


# ---------------------------------------------------------------------------------------------
# Mission from a CDM
# ---------------------------------------------------------------------------------------------


def test_mission_from_cdm_reproduces_the_conjunction() -> None:
    from hybridorbit.astro.dynamics import ForceModel, Spacecraft
    from hybridorbit.mission.encounters import GEN_STEP_S, propagate_rows
    from hybridorbit.mission.from_cdm import mission_from_cdm
    from hybridorbit.mission.tasks import Avoid, Maintain

    rec = read_cdm(HST)
    mission = mission_from_cdm(rec, lead_orbits=1.0)
    (deb,) = mission.debris
    maintain, avoid = mission.tasks
    assert isinstance(maintain, Maintain) and isinstance(avoid, Avoid)
    assert avoid.start_s <= deb.tca_s < avoid.end_s and avoid.debris == (0,)
    assert deb.tca_s % 30.0 == 0 and 5500 < deb.tca_s < 5900  # one ~95 min HST orbit
    assert deb.kind == "crossing" and mission.duration_s > avoid.end_s
    assert 6.8e6 < maintain.a_ref_m < 7.0e6
    # Without thrust, the env's dynamics bring both back to the CDM's TCA states.
    sat = propagate_rows(
        mission.initial_state[None], np.array([deb.tca_s]), GEN_STEP_S, ForceModel(), Spacecraft()
    )[0]
    obj = mission.debris_truth_states(deb.tca_s)[0]
    assert np.linalg.norm(sat[:3] - rec.primary.r_m) < 0.05
    assert np.linalg.norm(obj[:3] - rec.secondary.r_m) < 0.05
    assert np.linalg.norm(obj[:3] - sat[:3]) == pytest.approx(deb.miss_m, abs=0.1)


def test_mission_from_cdm_low_speed_is_proximity_and_checks_args() -> None:
    from hybridorbit.mission.from_cdm import mission_from_cdm

    mission = mission_from_cdm(read_cdm(TROPICS), lead_orbits=0.5)
    assert mission.debris[0].kind == "proximity"
    with pytest.raises(ValueError, match="lead_orbits"):
        mission_from_cdm(read_cdm(TROPICS), lead_orbits=0.0)
