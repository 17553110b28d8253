"""CDM in XML (CCSDS 508.0-B-1 annex and 508.0-B-2 NDM/XML), read to the same record as KVN.

The XML form carries the KVN keywords as element names (``<MISS_DISTANCE units="m">``)
grouped in ``header``, ``body/relativeMetadataData`` and two ``body/segment`` elements
(``metadata``, ``data`` with ``stateVector`` and ``covarianceMatrix``/``rtnCovariance``);
``<COMMENT>`` elements are KVN COMMENT lines. The reader checks that structure (a missing
mandatory element is named), flattens the leaves in document order to KVN lines and hands
them to :func:`hybridorbit.conjunction.cdm.parse_cdm`, so both forms share one validator
and give identical records. Keywords that version 2 added and the KVN version-1 reader does
not know (e.g. ``CONJUNCTION_ID``, ``OBJECT_TYPE``, the extra covariance sets) are skipped
and listed in the record's notes; in a version-1 file an unknown keyword is an error, as in
KVN.

Hardening: the stdlib parser (``xml.etree``) with a size cap, and any DOCTYPE or ENTITY
declaration refused before parsing (no entity expansion, no external resources).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

from hybridorbit.conjunction.cdm import (
    _HEADER,
    _OBJ_DATA,
    _OBJ_META,
    _RELATIVE,
    CDMError,
    Conjunction,
    collect_cdms,
    parse_cdm,
    read_cdm,
)

__all__ = ["MAX_XML_BYTES", "collect_cdms_any", "parse_cdm_xml", "read_cdm_any", "read_cdm_xml"]

MAX_XML_BYTES: int = 4_000_000
"""Largest XML CDM accepted [bytes] (a CDM is a few tens of kB)."""

_FORBIDDEN = re.compile(r"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)
_KNOWN = {**_HEADER, **_RELATIVE, **_OBJ_META, **_OBJ_DATA}
_LINE_IN_MSG = re.compile(r": line (\d+): ")


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _child(elem: ET.Element, name: str, where: str, path: str) -> ET.Element:
    for c in elem:
        if _local(c.tag) == name:
            return c
    raise CDMError(f"{path}: element {where}: missing mandatory element <{name}>", path, 0, name)


def _leaves(elem: ET.Element, where: str, out: list[tuple[str, str, str | None, str]]) -> None:
    for c in elem:
        name = _local(c.tag)
        here = f"{where}/{name}"
        if len(c):
            _leaves(c, here, out)
        else:
            out.append((name, (c.text or "").strip(), c.attrib.get("units"), here))


def parse_cdm_xml(text: str, path: str = "<string>", hbr_m: float | None = None) -> Conjunction:
    """Parse one XML CDM from ``text`` (see the module docstring).

    :raises CDMError: not XML, a DOCTYPE/ENTITY declaration, a missing mandatory element
        (named), or anything the KVN validator refuses (named by element path).
    """
    if len(text) > MAX_XML_BYTES:
        raise CDMError(f"{path}: element <cdm>: file larger than {MAX_XML_BYTES} bytes", path, 0)
    if _FORBIDDEN.search(text):
        raise CDMError(
            f"{path}: element <cdm>: DOCTYPE/ENTITY declarations are not allowed", path, 0
        )
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise CDMError(f"{path}: element <cdm>: not well-formed XML ({exc})", path, 0) from None
    if _local(root.tag) != "cdm":
        raise CDMError(f"{path}: element <{_local(root.tag)}>: root must be <cdm>", path, 0)
    version = root.attrib.get("version", "").strip()
    if version not in ("1.0", "2.0"):
        raise CDMError(
            f"{path}: element <cdm>: version={version!r} (allowed: 1.0, 2.0)", path, 0, "version"
        )
    header = _child(root, "header", "cdm", path)
    body = _child(root, "body", "cdm", path)
    rel = _child(body, "relativeMetadataData", "cdm/body", path)
    segments = [c for c in body if _local(c.tag) == "segment"]
    if len(segments) != 2:
        raise CDMError(
            f"{path}: element cdm/body: {len(segments)} <segment> elements (allowed: 2)",
            path,
            0,
            "segment",
        )
    leaves: list[tuple[str, str, str | None, str]] = [
        ("CCSDS_CDM_VERS", "1.0", None, "cdm@version")
    ]
    _leaves(header, "cdm/header", leaves)
    _leaves(rel, "cdm/body/relativeMetadataData", leaves)
    for k, seg in enumerate(segments, start=1):
        where = f"cdm/body/segment[{k}]"
        meta = _child(seg, "metadata", where, path)
        data = _child(seg, "data", where, path)
        _child(data, "stateVector", f"{where}/data", path)
        if not any(_local(c.tag) in ("covarianceMatrix", "rtnCovariance") for c in data):
            raise CDMError(
                f"{path}: element {where}/data: missing mandatory element <covarianceMatrix>",
                path,
                0,
                "covarianceMatrix",
            )
        _leaves(meta, f"{where}/metadata", leaves)
        _leaves(data, f"{where}/data", leaves)
    lines: list[str] = []
    where_of: list[str] = []
    skipped: list[str] = []
    for name, value, unit, where in leaves:
        if name == "COMMENT":
            lines.append(f"COMMENT {value}")
        elif name in _KNOWN:
            lines.append(f"{name} = {value}" + (f" [{unit}]" if unit else ""))
        elif version == "2.0":
            skipped.append(name)
            continue
        else:
            raise CDMError(
                f"{path}: element {where}: unknown keyword {name} (CCSDS 508.0-B-1)",
                path,
                0,
                name,
            )
        where_of.append(where)
    kvn = "\n".join(lines) + "\n"
    try:
        conj = parse_cdm(kvn, path, hbr_m)
    except CDMError as exc:
        msg = str(exc)
        m = _LINE_IN_MSG.search(msg)
        if m is not None:
            n = int(m.group(1))
            where = where_of[n - 1] if 1 <= n <= len(where_of) else "cdm"
            msg = msg[: m.start()] + f": element {where}: " + msg[m.end() :]
        raise CDMError(msg, path, 0, exc.keyword) from None
    if skipped:
        note = f"CDM 2.0 keywords skipped: {', '.join(sorted(set(skipped)))}"
        conj = replace(conj, notes=(*conj.notes, note))
    return conj


def read_cdm_xml(path: str | Path, hbr_m: float | None = None) -> Conjunction:
    """Read one XML CDM file (see :func:`parse_cdm_xml`)."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_XML_BYTES:
            raise CDMError(f"{p}: element <cdm>: file larger than {MAX_XML_BYTES} bytes", str(p))
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CDMError(
            f"{p}: line 0: <file>: cannot read ({exc.__class__.__name__}: {exc})", str(p), 0
        ) from None
    return parse_cdm_xml(text, str(p), hbr_m)


def read_cdm_any(path: str | Path, hbr_m: float | None = None) -> Conjunction:
    """Read a CDM file in either form: XML when its first non-blank character is '<'."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            head = fh.read(512).lstrip(b"\xef\xbb\xbf \t\r\n")
    except OSError as exc:
        raise CDMError(
            f"{p}: line 0: <file>: cannot read ({exc.__class__.__name__}: {exc})", str(p), 0
        ) from None
    if head.startswith(b"<"):
        return read_cdm_xml(p, hbr_m)
    return read_cdm(p, hbr_m)


def collect_cdms_any(
    paths: list[str | Path], hbr_m: float | None = None
) -> tuple[list[Conjunction], list[CDMError]]:
    """:func:`hybridorbit.conjunction.cdm.collect_cdms` for both forms: a directory gives
    every ``*.cdm`` and ``*.xml`` in it, sorted by name; each file is read as KVN or XML."""
    return collect_cdms(paths, hbr_m, reader=read_cdm_any, patterns=("*.cdm", "*.xml"))
