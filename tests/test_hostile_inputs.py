"""Hostile and odd inputs: the CDM reader refuses what no real message can hold (one line naming
file, line and keyword, no traceback, no numpy warning), reads what the standard allows and
operational data carries, and the CLIs (assess, run --cdm) refuse before writing anything."""

from __future__ import annotations

import json
import logging
import re
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path

import pytest

from hybridorbit.conjunction.cdm import CDMError, Conjunction, parse_cdm, read_cdm
from hybridorbit.conjunction.probability import foster_pc
from hybridorbit.experiments.assess import assess, plan_avoidance
from tests.cdm_data import LOCAL_CDM_DIR, shared_cdm_dir
from tests.cli_helpers import run_module

HST = LOCAL_CDM_DIR / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
CARA_NEGATIVE_CD = "-0.048677"  # OBJECT1's CD_AREA_OVER_MASS in one of NASA CARA's public CDMs


def _lines() -> list[str]:
    return HST.read_text().splitlines()


def _line_of(lines: list[str], key: str, nth: int = 1) -> int:
    """1-based line number of the nth line whose keyword is ``key``."""
    hits = [i + 1 for i, x in enumerate(lines) if x.split("=")[0].strip() == key]
    return hits[nth - 1]


def _set(key: str, value: str, nth: int = 1) -> Callable[[], tuple[str, int]]:
    """An edit: the nth ``key`` line of the HST message set to ``value`` (its unit kept)."""

    def edit() -> tuple[str, int]:
        lines = _lines()
        k = _line_of(lines, key, nth)
        unit = re.search(r"\[[^\]]*\]\s*$", lines[k - 1])
        lines[k - 1] = f"{key} = {value}" + (f" {unit.group(0)}" if unit else "")
        return "\n".join(lines) + "\n", k

    return edit


def _hbr(value: str) -> Callable[[], tuple[str, int]]:
    def edit() -> tuple[str, int]:
        lines = _lines()
        k = next(i + 1 for i, x in enumerate(lines) if x.startswith("COMMENT HBR"))
        lines[k - 1] = f"COMMENT HBR = {value} [m]"
        return "\n".join(lines) + "\n", k

    return edit


def _insert_after(key: str, nth: int, new_line: str) -> Callable[[], tuple[str, int]]:
    def edit() -> tuple[str, int]:
        lines = _lines()
        k = _line_of(lines, key, nth)
        lines.insert(k, new_line)
        return "\n".join(lines) + "\n", k + 1

    return edit


def _identical_states() -> tuple[str, int]:
    """OBJECT2's state replaced by OBJECT1's (line: OBJECT2's X_DOT)."""
    lines = _lines()
    for key in ("X", "Y", "Z", "X_DOT", "Y_DOT", "Z_DOT"):
        lines[_line_of(lines, key, 2) - 1] = lines[_line_of(lines, key, 1) - 1]
    return "\n".join(lines) + "\n", _line_of(lines, "X_DOT", 2)


# name: (edit -> (text, line the error must name), keyword the error must name)
HOSTILE: dict[str, tuple[Callable[[], tuple[str, int]], str]] = {
    "tca leap second of year 9999": (_set("TCA", "9999-12-31T23:59:60.5"), "TCA"),
    "tca day 366 of year 9999": (_set("TCA", "9999-366T00:00:00"), "TCA"),
    "tca year 1": (_set("TCA", "0001-01-01T00:00:00.000"), "TCA"),
    "creation date year 9999": (_set("CREATION_DATE", "9999-12-31T23:59:60.9"), "CREATION_DATE"),
    "hbr 1e308": (_hbr("1e308"), "COMMENT HBR"),
    "hbr above the --hbr range": (_hbr("1000.5"), "COMMENT HBR"),
    "position overflows km to m": (_set("X", "1e307", 2), "X"),
    "velocity overflows km/s to m/s": (_set("X_DOT", "1e306", 1), "X_DOT"),
    "escape velocity (unbound orbit)": (_set("X_DOT", "20", 1), "X_DOT"),
    "variance overflows": (_set("CT_T", "1e308", 2), "CT_T"),
    "covariance term overflows": (_set("CT_R", "-1e300", 1), "CT_R"),
    "negative miss distance": (_set("MISS_DISTANCE", "-5"), "MISS_DISTANCE"),
    "negative relative speed": (_set("RELATIVE_SPEED", "-1"), "RELATIVE_SPEED"),
    "negative velocity variance": (_set("CRDOT_RDOT", "-1e-3", 1), "CRDOT_RDOT"),
    "negative drag variance": (
        _insert_after("CNDOT_NDOT", 1, "CDRG_DRG = -1.0 [m**4/kg**2]"),
        "CDRG_DRG",
    ),
    "identical object states": (_identical_states, "X_DOT"),
    "drag term overflows": (_set("CD_AREA_OVER_MASS", "1e300", 1), "CD_AREA_OVER_MASS"),
}


def _write(tmp_path: Path, name: str, text: str) -> Path:
    f = tmp_path / f"{re.sub(r'[^a-z0-9]+', '_', name)}.cdm"
    f.write_text(text)
    return f


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_reader_refuses_hostile_value_naming_file_line_keyword(tmp_path: Path, name: str) -> None:
    edit, keyword = HOSTILE[name]
    text, line = edit()
    f = _write(tmp_path, name, text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy RuntimeWarning on the way to the error
        with pytest.raises(CDMError) as info:
            read_cdm(f)
    msg = str(info.value)
    assert "\n" not in msg and str(f) in msg and keyword in msg, msg
    assert f"line {line}:" in msg, msg
    assert "allowed" in msg, msg  # the allowed range is named
    assert (info.value.path, info.value.line, info.value.keyword) == (str(f), line, keyword)


@pytest.mark.parametrize("hbr", [0.0, -1.0, 1e308, float("inf"), float("nan"), 1000.5])
def test_hbr_override_has_the_range_of_the_hbr_flag(hbr: float) -> None:
    with pytest.raises(CDMError, match="hbr_m"):
        read_cdm(HST, hbr_m=hbr)
    assert read_cdm(HST, hbr_m=1000.0).hbr_m == 1000.0  # --hbr's upper bound, inclusive


# ---------------------------------------------------------------------------------------------
# What the standard allows and real data carries is read
# ---------------------------------------------------------------------------------------------


def _pc(rec: Conjunction) -> float:
    return float(foster_pc(rec.r_rel_m, rec.v_rel_m_s, rec.cov_pos_combined_eci, rec.hbr_m))


@pytest.mark.parametrize(("key", "nth"), [("CD_AREA_OVER_MASS", 1), ("CR_AREA_OVER_MASS", 2)])
def test_negative_area_to_mass_terms_are_read_with_one_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, key: str, nth: int
) -> None:
    text, line = _set(key, CARA_NEGATIVE_CD, nth)()
    f = _write(tmp_path, "negative", text)
    with caplog.at_level(logging.WARNING, logger="hybridorbit.conjunction.cdm"):
        rec = read_cdm(f)
    if key == "CD_AREA_OVER_MASS":
        assert rec.primary.cd_area_over_mass_m2_kg == float(CARA_NEGATIVE_CD)
    (note,) = rec.notes
    assert note.startswith(f"line {line}: {key}:") and "negative" in note
    (logged,) = [r for r in caplog.records if r.name == "hybridorbit.conjunction.cdm"]
    assert str(f) in logged.getMessage() and key in logged.getMessage()
    assert _pc(rec) == pytest.approx(_pc(read_cdm(HST)), rel=1e-12)  # Pc uses no drag term
    assert not read_cdm(HST).notes


_OPTIONAL = re.compile(
    r"^(MESSAGE_FOR|RELATIVE_\w+|START_SCREEN\w+|STOP_SCREEN\w+|SCREEN_\w+|COLLISION_\w+|"
    r"OBJECT_TYPE|OPERATOR_\w+|ORBIT_CENTER|GRAVITY_MODEL|ATMOSPHERIC_MODEL|N_BODY\w+|"
    r"SOLAR_RAD_PRESSURE|EARTH_TIDES|INTRACK_THRUST|TIME_LASTOB\w+|\w+_OD_SPAN|OBS_\w+|"
    r"TRACKS_\w+|RESIDUALS_ACCEPTED|WEIGHTED_RMS|AREA_\w+|MASS|C[DR]_AREA_OVER_MASS|"
    r"THRUST_ACCELERATION|SEDR)\s*="
)


def test_a_message_with_only_the_obligatory_keywords_is_read() -> None:
    # CCSDS 508.0-B-1 tables 3-1..3-4: everything matched above is optional ("O").
    kept = [x for x in _lines() if not _OPTIONAL.match(x)]
    kept = [x for x in kept if not x.startswith("COMMENT") or x.startswith("COMMENT HBR")]
    assert len(kept) < len(_lines()) - 40
    rec = parse_cdm("\n".join(kept) + "\n")
    assert rec.pc_cdm is None and rec.relative_speed_cdm_m_s is None
    assert rec.primary.cd_area_over_mass_m2_kg is None
    assert _pc(rec) == pytest.approx(_pc(read_cdm(HST)), rel=1e-12)


# ---------------------------------------------------------------------------------------------
# assess: every readable file assessed, each unreadable one its own line, exit code in summary
# ---------------------------------------------------------------------------------------------


def _batch(tmp_path: Path) -> tuple[Path, list[Path], list[Path]]:
    """A folder: the real messages (CARA's 27 when present), one with CARA's negative drag
    term, and two hostile ones. Returns (folder, readable files, unreadable files)."""
    folder = tmp_path / "batch"
    folder.mkdir()
    source = shared_cdm_dir() or LOCAL_CDM_DIR
    good = []
    for f in sorted(source.glob("*.cdm")):
        shutil.copy(f, folder / f.name)
        good.append(folder / f.name)
    neg = folder / "negative_drag.cdm"
    neg.write_text(_set("CD_AREA_OVER_MASS", CARA_NEGATIVE_CD, 1)()[0])
    bad = [folder / "year_9999.cdm", folder / "hbr_1e308.cdm"]
    bad[0].write_text(HOSTILE["tca day 366 of year 9999"][0]()[0])
    bad[1].write_text(HOSTILE["hbr 1e308"][0]()[0])
    return folder, [*good, neg], bad


def test_assess_folder_assesses_every_readable_file_and_lists_the_errors(tmp_path: Path) -> None:
    folder, good, bad = _batch(tmp_path)
    res = run_module("hybridorbit.assess", str(folder), "--json")
    assert res.returncode == 3, res.stderr
    assert "Traceback" not in res.stderr and "RuntimeWarning" not in res.stderr
    doc = json.loads(res.stdout)
    assert sorted(r["file"] for r in doc["results"]) == sorted(map(str, good))
    assert [e["file"] for e in doc["errors"]] == sorted(map(str, bad))
    assert [(e["line"], e["keyword"]) for e in doc["errors"]] == [(18, "COMMENT HBR"), (7, "TCA")]
    errors = [x for x in res.stderr.splitlines() if x.startswith("error:")]
    assert len(errors) == len(bad) + 1  # one line per unreadable file, then the summary
    for f, line in zip(sorted(bad), errors, strict=False):
        assert str(f) in line
    assert "2 of" in errors[-1] and "exit code 3" in errors[-1]
    (neg,) = [r for r in doc["results"] if r["file"].endswith("negative_drag.cdm")]
    assert neg["notes"] and "CD_AREA_OVER_MASS" in neg["notes"][0]


def test_assess_table_of_a_batch_and_help_states_the_exit_codes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from hybridorbit.cli.assess import main

    folder, good, bad = _batch(tmp_path)
    assert main([str(folder)]) == 3
    out, err = capsys.readouterr()
    assert f"{len(good)} CDM(s)" in out and "read as written" in out
    assert len(err.strip().splitlines()) == len(bad) + 1
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert "3 some files unreadable" in " ".join(capsys.readouterr().out.split())


def test_assess_nothing_readable_exits_2_one_line_per_file(tmp_path: Path) -> None:
    files = []
    for name in ("hbr 1e308", "position overflows km to m"):
        files.append(_write(tmp_path, name, HOSTILE[name][0]()[0]))
    res = run_module("hybridorbit.assess", *map(str, files))
    assert res.returncode == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 2 and all(str(f) in x for f, x in zip(files, lines, strict=True))
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize(
    "name", ["tca day 366 of year 9999", "tca year 1", "hbr 1e308", "variance overflows"]
)
def test_assess_hostile_file_is_one_line_no_traceback(tmp_path: Path, name: str) -> None:
    f = _write(tmp_path, name, HOSTILE[name][0]()[0])
    res = run_module("hybridorbit.assess", str(f))
    assert res.returncode == 2 and res.stdout == ""
    (line,) = res.stderr.strip().splitlines()
    assert str(f) in line and HOSTILE[name][1] in line


@pytest.mark.parametrize("lead", ["1e-9", "0.009"])
def test_assess_lead_orbits_below_the_physical_bound_is_refused(lead: str) -> None:
    from tests.cli_helpers import assert_refused

    res = run_module("hybridorbit.assess", str(HST), "--lead-orbits", lead)
    line = assert_refused(res.returncode, res.stderr, "--lead-orbits")
    assert "0.01" in line and res.stdout == ""
    with pytest.raises(ValueError, match="lead_orbits"):
        plan_avoidance([read_cdm(HST)], lead_orbits=float(lead))


def test_a_burn_past_the_sanity_limit_is_reported_never_converged() -> None:
    # A 1000 m hard-body radius on HST's 1.3 km miss with one minute of lead: Pc 0.37 needs
    # well over 10 m/s, beyond any LEO avoidance burn (ISS debris avoidance: ~1 m/s).
    (a,) = assess([read_cdm(HST, hbr_m=1000.0)], pc_max=1e-6, lead_orbits=0.01)
    m = a.maneuver
    assert m is not None and m.dv_m_s > 10.0
    assert not m.converged and m.warning is not None and "10 m/s" in m.warning
    assert a.to_json()["maneuver"]["converged"] is False  # type: ignore[index]
    # At the lower bound on the lead, a real event keeps a small burn that converges.
    (b,) = assess([read_cdm(HST)], lead_orbits=0.01)
    assert b.maneuver is not None and b.maneuver.converged and b.maneuver.dv_m_s < 1.0
    assert b.maneuver.warning is None


# ---------------------------------------------------------------------------------------------
# run --cdm: refused before anything is flown or written
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name", ["identical object states", "tca day 366 of year 9999", "hbr 1e308"]
)
def test_run_cdm_hostile_file_exits_2_before_writing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    from hybridorbit.cli.run import main

    f = _write(tmp_path, name, HOSTILE[name][0]()[0])
    out = tmp_path / "run"
    argv = ["--cdm", str(f), "--policy", "coast", "--filter", "off", "--lead-orbits", "0.5"]
    assert main([*argv, "--no-figures", "--compare", "none", "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert str(f) in line and HOSTILE[name][1] in line
    assert not out.exists()
