"""``assess --method``: every method on request, the auto choice and its reason, in JSON."""

from __future__ import annotations

import json

import pytest

from hybridorbit.cli.assess import main
from tests.cdm_data import LOCAL_CDM_DIR

HST = LOCAL_CDM_DIR / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
TROPICS = LOCAL_CDM_DIR / "000048901_conj_000048903_20211219_182317_20211217_232706.cdm"


def test_methods_and_choice_in_json(capsys) -> None:  # type: ignore[no-untyped-def]
    code = main([str(HST), str(TROPICS), "--method", "foster,elrod,nc3d", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    hst, tropics = doc["results"]
    assert hst["method"] == "foster" and "2D assumptions hold" in hst["method_reason"]
    assert tropics["method"] == "nc3d" and "broken" in tropics["method_reason"]
    # CARA: HST Nc3D 6.1263e-4; TROPICS vs LINCS2 Nc3D 1.3099e-6 (Foster 4.5e-81).
    assert hst["methods"]["nc3d"]["pc"] == pytest.approx(6.1263e-4, rel=1e-3)
    assert tropics["pc_decision"] == pytest.approx(1.3099e-6, rel=1e-3)
    assert set(hst["methods"]) == {"foster", "elrod", "nc3d"}
    assert main([str(HST), "--method", "mc", "--confidence", "0.9", "--json"]) == 0
    mc = json.loads(capsys.readouterr().out)["results"][0]["methods"]["mc"]
    assert mc["interval"][0] <= mc["pc"] <= mc["interval"][1] and mc["confidence"] == 0.9


def test_unknown_method_is_one_line_exit_2(capsys) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit) as ex:
        main([str(HST), "--method", "foster,alfano"])
    assert ex.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "alfano" in err and "allowed" in err and "\n" not in err
