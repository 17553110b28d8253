"""CDM XML (CCSDS 508.0) reads to the same record, and the same Pc, as the KVN form."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from hybridorbit.conjunction import collision_probability_from_cdm, parse_cdm_xml, read_cdm_any
from hybridorbit.conjunction.cdm import CDMError, read_cdm
from tests.cdm_data import LOCAL_CDM_DIR

_HEADER = ("CCSDS_CDM_VERS", "CREATION_DATE", "ORIGINATOR", "MESSAGE_FOR", "MESSAGE_ID")
_LINE = re.compile(r"^([A-Z][A-Z0-9_]*)\s*=\s*(.*?)\s*(?:\[([^\]]*)\])?\s*$")


def kvn_to_xml(text: str, version: str = "1.0") -> str:
    """The XML form of a KVN CDM, grouped as CCSDS 508.0 annex B lays it out."""
    header, rel, segs = [], [], []
    cur = rel
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line.startswith("COMMENT"):
            cur.append(f"<COMMENT>{line[7:].strip()}</COMMENT>")
            continue
        m = _LINE.match(line)
        assert m is not None, line
        key, value, unit = m.groups()
        if key == "CCSDS_CDM_VERS":
            continue
        if key == "OBJECT":
            cur = []
            segs.append(cur)
        units = f' units="{unit}"' if unit else ""
        (header if key in _HEADER else cur).append(f"<{key}{units}>{value}</{key}>")
    out = [f'<?xml version="1.0" encoding="UTF-8"?>\n<cdm id="CCSDS_CDM_VERS" version="{version}">']
    out += ["<header>", *header, "</header>", "<body>", "<relativeMetadataData>", *rel]
    out += ["</relativeMetadataData>"]
    for seg in segs:
        i_state = next(i for i, e in enumerate(seg) if e.startswith("<X "))
        i_cov = next(i for i, e in enumerate(seg) if e.startswith("<CR_R"))
        i_data = next(
            (
                i
                for i, e in enumerate(seg)
                if e.startswith(
                    ("<TIME_LASTOB", "<RECOMMENDED_OD", "<CD_AREA", "<AREA_PC", "<COMMENT DCP")
                )
            ),
            i_state,
        )
        meta, data = seg[:i_data], seg[i_data:i_state]
        out += ["<segment>", "<metadata>", *meta, "</metadata>", "<data>", *data]
        out += ["<stateVector>", *seg[i_state:i_cov], "</stateVector>"]
        out += ["<covarianceMatrix>", *seg[i_cov:], "</covarianceMatrix>", "</data>", "</segment>"]
    out += ["</body>", "</cdm>"]
    return "\n".join(out) + "\n"


def _kvn_files() -> list[Path]:
    files = sorted(LOCAL_CDM_DIR.glob("*.cdm"))
    assert files
    return files


@pytest.mark.parametrize("version", ["1.0", "2.0"])
def test_same_event_in_both_forms_gives_identical_results(tmp_path: Path, version: str) -> None:
    for kvn in _kvn_files():
        xml = tmp_path / (kvn.stem + ".xml")
        xml.write_text(kvn_to_xml(kvn.read_text(), version))
        a, b = read_cdm(kvn), read_cdm_any(xml)
        for obj in ("primary", "secondary"):
            oa, ob = getattr(a, obj), getattr(b, obj)
            assert np.array_equal(oa.r_m, ob.r_m) and np.array_equal(oa.v_m_s, ob.v_m_s)
            assert np.array_equal(oa.cov_eci, ob.cov_eci)
            assert oa.name == ob.name
        assert (a.tca_utc, a.hbr_m, a.message_id, a.pc_cdm) == (
            b.tca_utc,
            b.hbr_m,
            b.message_id,
            b.pc_cdm,
        )
        for method in ("foster", "nc3d"):
            pa = collision_probability_from_cdm(kvn, method)
            pb = collision_probability_from_cdm(xml, method)
            assert pa.pc == pb.pc, (kvn.name, method)


def test_missing_mandatory_element_is_named() -> None:
    xml = kvn_to_xml(_kvn_files()[0].read_text())
    no_state = re.sub(r"<stateVector>.*?</stateVector>", "", xml, count=1, flags=re.S)
    with pytest.raises(CDMError, match=r"missing mandatory element <stateVector>"):
        parse_cdm_xml(no_state)
    no_miss = re.sub(r"<MISS_DISTANCE[^>]*>[^<]*</MISS_DISTANCE>", "", xml)
    with pytest.raises(CDMError, match="MISS_DISTANCE") as err:
        parse_cdm_xml(no_miss)
    assert "\n" not in str(err.value)
    no_x = re.sub(r"<X units=\"km\">[^<]*</X>", "", xml, count=1)
    with pytest.raises(CDMError, match=r"\bX\b"):
        parse_cdm_xml(no_x)


def test_hostile_xml_is_refused() -> None:
    bomb = '<?xml version="1.0"?><!DOCTYPE cdm [<!ENTITY a "aaaa">]><cdm version="1.0">&a;</cdm>'
    with pytest.raises(CDMError, match="DOCTYPE/ENTITY"):
        parse_cdm_xml(bomb)
    with pytest.raises(CDMError, match="not well-formed"):
        parse_cdm_xml("<cdm version='1.0'><header>")
    with pytest.raises(CDMError, match="version"):
        parse_cdm_xml("<cdm version='9.0'/>")
    bad_value = kvn_to_xml(_kvn_files()[0].read_text()).replace(">10 [m]<", ">-3 [m]<")
    with pytest.raises(CDMError):
        parse_cdm_xml(
            re.sub(r"<MISS_DISTANCE units=\"m\">[^<]*<", '<MISS_DISTANCE units="m">nan<', bad_value)
        )
