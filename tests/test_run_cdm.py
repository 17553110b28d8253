"""``python -m hybridorbit.run --cdm FILE``: a real conjunction flown closed loop."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hybridorbit.cli.run import main
from tests.cdm_data import LOCAL_CDM_DIR

HST = LOCAL_CDM_DIR / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"


def _cara_row(name: str) -> dict[str, str]:
    with (LOCAL_CDM_DIR / "expected_pc.csv").open() as fh:
        return {r["Conjunction_ID"]: r for r in csv.DictReader(fh)}[name]


def test_coasting_through_a_real_cdm_meets_the_cdm_geometry(tmp_path: Path) -> None:
    """Nobody thrusts (coast, filter off): the flown closest approach is the CDM's own, and its
    Pc with the CDM's covariances is CARA's 2D Pc (NASA CARA's value, tests/data/cdm)."""
    out = tmp_path / "run"
    argv = ["--cdm", str(HST), "--policy", "coast", "--filter", "off", "--lead-orbits", "0.5"]
    assert main([*argv, "--no-figures", "--compare", "none", "--out", str(out)]) == 0
    cdm = json.loads((out / "ep000" / "metrics.json").read_text())["cdm"]
    cara = _cara_row(HST.stem)
    assert cdm["miss_cdm_m"] == pytest.approx(float(cara["MissDist_m"]), rel=1e-6)
    assert cdm["pc_cdm_geometry"] == pytest.approx(float(cara["Pc2D_NoAdj"]), rel=1e-3)
    # The env's propagation back and forth returns to the CDM's TCA states (mm) and the
    # straight-line closest approach inside the decision period finds the same miss.
    assert cdm["miss_flown_m"] == pytest.approx(cdm["miss_cdm_m"], abs=5.0)
    assert cdm["pc_flown"] == pytest.approx(cdm["pc_cdm_geometry"], rel=0.05)
    config = json.loads((out / "config.json").read_text())
    assert config["cdm"] == str(HST) and config["scenario"].startswith("cdm-")


def test_coasting_through_a_3d_event_keeps_its_3d_pc(tmp_path: Path) -> None:
    """TROPICS vs LINCS2 (0.3 m/s, CARA Nc3D 1.3099e-6, Foster 4.5e-81): the auto choice is
    3D-Nc, and coasting leaves it unchanged before and after (the flown Foster moves by 50
    orders of magnitude, the 2D model being ill-posed there)."""
    cdm_file = HST.parent / "000048901_conj_000048903_20211219_182317_20211217_232706.cdm"
    out = tmp_path / "run"
    argv = ["--cdm", str(cdm_file), "--policy", "coast", "--filter", "off", "--lead-orbits", "0.5"]
    assert main([*argv, "--no-figures", "--compare", "none", "--out", str(out)]) == 0
    cdm = json.loads((out / "ep000" / "metrics.json").read_text())["cdm"]
    cara = _cara_row(cdm_file.stem)
    assert cdm["pc_method"] == "nc3d"
    assert cdm["pc_before"] == pytest.approx(float(cara["Nc3D"]), rel=1e-3)
    assert cdm["pc_after"] == pytest.approx(cdm["pc_before"], rel=1e-3)


@pytest.mark.parametrize(
    "extra, field",
    [(["--lead-orbits", "0"], "--lead-orbits"), (["--lead-orbits", "nan"], "--lead-orbits")],
)
def test_bad_cdm_flags_exit_2_before_writing(tmp_path: Path, extra, field, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    assert main(["--cdm", str(HST), *extra, "--no-figures", "--out", str(out)]) == 2
    assert field in capsys.readouterr().err
    assert not out.exists()


def test_malformed_cdm_is_one_line_naming_the_file(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "truncated.cdm"
    bad.write_text(HST.read_text()[:2000])
    out = tmp_path / "run"
    assert main(["--cdm", str(bad), "--no-figures", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "truncated.cdm" in err and "\n" not in err
    assert not out.exists()
