"""Strict reader of CCSDS Conjunction Data Messages (CDM, CCSDS 508.0-B-1, KVN syntax).

A CDM (CCSDS 508.0-B-1 sec. 3) is a header (table 3-1), relative metadata/data (table 3-2:
TCA, miss distance, relative state, Pc) and two object sections (``OBJECT = OBJECT1`` and
``OBJECT2``), each metadata (table 3-3) followed by data (table 3-4: OD parameters, additional
parameters, the state vector at TCA in REF_FRAME and the 6x6 (to 9x9) covariance in the
object's own RTN frame, lower triangle row by row, sec. 5.2.7).

Why a parser of our own: the one maintained Python library (``ccsds-ndm`` 3.x) is GPL-3.0 (this
project is MIT and never imports GPL code) and pulls in lxml and xsdata, which would cost the
assessment CLI most of its start-up budget. The subset used here is small and fixed.

Strictness (KVN rules of CCSDS 508.0-B-1 sec. 6.2): every non-blank line is ``COMMENT ...`` or
``KEYWORD = value [unit]``; keywords must be ones the standard defines, at most once per
section; obligatory keywords must be present; a unit, when given, must be the standard's unit;
numbers must be finite. Anything else raises :class:`CDMError` naming the file, the keyword and
the line number.

Plausibility: what the standard allows and operational data carries is read, what no real
message can hold is refused before any arithmetic can overflow. Read, with a warning (logged
once and kept in ``Conjunction.notes``): negative CD_AREA_OVER_MASS or CR_AREA_OVER_MASS
(orbit determination estimates these and real solutions go negative). Refused: times outside
``YEAR_RANGE``; a hard-body radius outside ``HBR_RANGE_M``; negative MISS_DISTANCE or
RELATIVE_SPEED; state components beyond ``POSITION_MAX_KM`` / ``VELOCITY_MAX_KM_S``, a state
inside the Earth or not on a bound orbit; covariance terms beyond ``COV_ABS_MAX``, negative
variances; objects whose relative velocity is below ``MIN_RELATIVE_SPEED_M_S`` (identical or
co-moving states define no encounter plane).

Conversions: positions km -> m and velocities km/s -> m/s at this edge; covariances are already
SI (m**2, m**2/s, m**2/s**2). Each object's RTN covariance is rotated to ECI with that object's
own state (``hybridorbit.astro.frames.rtn_basis``): C_eci = R^T C_rtn R with R = blockdiag(Q, Q)
and Q the RTN rows. The plain rotation (no omega x r term in the velocity block) is what CARA
uses; Pc only ever uses the position block.

Two anomalies of NASA CARA's sample files (the Alfano 2009 and Frisbee cases), which CARA
reads, are read here too and listed in ``Conjunction.notes``; nothing else is relaxed:
``RELATIVE_VELOCITY_R/T/N`` labelled ``[m]`` instead of ``[m/s]`` (the values are m/s; the
project never uses them, it works from the two states), and ``NaN`` as the value of an
optional OD or additional parameter (``_NAN_AS_ABSENT``: RECOMMENDED_OD_SPAN ... SEDR), read
as if the line were absent (``cd_area_over_mass_m2_kg`` then is None, as for a missing line).
``NaN`` anywhere else (state, covariance, MISS_DISTANCE, HBR, ...) stays an error naming the
keyword.

Hard-body radius: the CARA files carry it as ``COMMENT HBR = 10 [m]`` in the relative-data
section; ``hbr_m=`` overrides it.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.conjunction.probability import remediate_covariance

Array = NDArray[np.float64]
log = logging.getLogger(__name__)

__all__ = [
    "INERTIAL_FRAMES",
    "CDMError",
    "CDMObject",
    "CDMRecord",
    "Conjunction",
    "collect_cdms",
    "parse_cdm",
    "read_cdm",
    "read_cdms",
]

INERTIAL_FRAMES: tuple[str, ...] = ("EME2000", "GCRF")
"""REF_FRAME values accepted (CCSDS 508.0-B-1 table 3-3 also allows ITRF, which would need
Earth-orientation data to rotate; the mas-level EME2000/GCRF frame bias is negligible here)."""

# Plausibility bounds. Each is far outside real data and far inside float64 overflow.
YEAR_RANGE: tuple[int, int] = (1957, 2200)
"""Allowed years of TCA and CREATION_DATE: from the first satellite to far past any operational
message; near years 1 and 9999 a burn time (TCA - lead) or a leap second leaves datetime."""
HBR_RANGE_M: tuple[float, float] = (0.0, 1000.0)
"""Hard-body radius (lo, hi] [m], of ``COMMENT HBR`` and of the override (assess's ``--hbr``)."""
POSITION_MAX_KM: float = 1.0e6
"""Largest |X|, |Y|, |Z| [km] (2.6 lunar distances; km -> m stays finite)."""
VELOCITY_MAX_KM_S: float = 100.0
"""Largest |X_DOT|, |Y_DOT|, |Z_DOT| [km/s] (escape speed at the surface is 11.2 km/s)."""
COV_ABS_MAX: float = 1.0e20
"""Largest |covariance term| (SI): a 1e10 m sigma; products in Pc stay far below overflow."""
AREA_OVER_MASS_MAX: float = 1.0e3
"""Largest |CD_AREA_OVER_MASS|, |CR_AREA_OVER_MASS| [m^2/kg] (thin foil debris is ~100)."""
MIN_RELATIVE_SPEED_M_S: float = 1e-6
"""Smallest |v2 - v1| [m/s]: the resolution of a km/s velocity written to 9 decimals; below
it the states are identical or co-moving and there is no encounter plane."""

# ---------------------------------------------------------------------------------------------
# Keyword tables (CCSDS 508.0-B-1 tables 3-1 to 3-4). Value: the standard's unit, "" for none.
# ---------------------------------------------------------------------------------------------

_HEADER: dict[str, str] = {
    "CCSDS_CDM_VERS": "",
    "CREATION_DATE": "",
    "ORIGINATOR": "",
    "MESSAGE_FOR": "",
    "MESSAGE_ID": "",
}
_HEADER_REQUIRED = ("CCSDS_CDM_VERS", "CREATION_DATE", "ORIGINATOR", "MESSAGE_ID")

_RELATIVE: dict[str, str] = {
    "TCA": "",
    "MISS_DISTANCE": "m",
    "RELATIVE_SPEED": "m/s",
    "RELATIVE_POSITION_R": "m",
    "RELATIVE_POSITION_T": "m",
    "RELATIVE_POSITION_N": "m",
    "RELATIVE_VELOCITY_R": "m/s",
    "RELATIVE_VELOCITY_T": "m/s",
    "RELATIVE_VELOCITY_N": "m/s",
    "START_SCREEN_PERIOD": "",
    "STOP_SCREEN_PERIOD": "",
    "SCREEN_VOLUME_FRAME": "",
    "SCREEN_VOLUME_SHAPE": "",
    "SCREEN_VOLUME_X": "m",
    "SCREEN_VOLUME_Y": "m",
    "SCREEN_VOLUME_Z": "m",
    "SCREEN_ENTRY_TIME": "",
    "SCREEN_EXIT_TIME": "",
    "COLLISION_PROBABILITY": "",
    "COLLISION_PROBABILITY_METHOD": "",
}
_RELATIVE_REQUIRED = ("TCA", "MISS_DISTANCE")

_OBJ_META: dict[str, str] = {
    "OBJECT": "",
    "OBJECT_DESIGNATOR": "",
    "CATALOG_NAME": "",
    "OBJECT_NAME": "",
    "INTERNATIONAL_DESIGNATOR": "",
    "OBJECT_TYPE": "",
    "OPERATOR_CONTACT_POSITION": "",
    "OPERATOR_ORGANIZATION": "",
    "OPERATOR_PHONE": "",
    "OPERATOR_EMAIL": "",
    "EPHEMERIS_NAME": "",
    "COVARIANCE_METHOD": "",
    "MANEUVERABLE": "",
    "ORBIT_CENTER": "",
    "REF_FRAME": "",
    "GRAVITY_MODEL": "",
    "ATMOSPHERIC_MODEL": "",
    "N_BODY_PERTURBATIONS": "",
    "SOLAR_RAD_PRESSURE": "",
    "EARTH_TIDES": "",
    "INTRACK_THRUST": "",
}
_OBJ_DATA: dict[str, str] = {
    # OD parameters
    "TIME_LASTOB_START": "",
    "TIME_LASTOB_END": "",
    "RECOMMENDED_OD_SPAN": "d",
    "ACTUAL_OD_SPAN": "d",
    "OBS_AVAILABLE": "",
    "OBS_USED": "",
    "TRACKS_AVAILABLE": "",
    "TRACKS_USED": "",
    "RESIDUALS_ACCEPTED": "%",
    "WEIGHTED_RMS": "",
    # additional parameters
    "AREA_PC": "m**2",
    "AREA_DRG": "m**2",
    "AREA_SRP": "m**2",
    "MASS": "kg",
    "CD_AREA_OVER_MASS": "m**2/kg",
    "CR_AREA_OVER_MASS": "m**2/kg",
    "THRUST_ACCELERATION": "m/s**2",
    "SEDR": "W/kg",
    # state vector
    "X": "km",
    "Y": "km",
    "Z": "km",
    "X_DOT": "km/s",
    "Y_DOT": "km/s",
    "Z_DOT": "km/s",
}
_OBJ_REQUIRED_META = (
    "OBJECT",
    "OBJECT_DESIGNATOR",
    "CATALOG_NAME",
    "OBJECT_NAME",
    "INTERNATIONAL_DESIGNATOR",
    "EPHEMERIS_NAME",
    "COVARIANCE_METHOD",
    "MANEUVERABLE",
    "REF_FRAME",
)
_STATE_KEYS = ("X", "Y", "Z", "X_DOT", "Y_DOT", "Z_DOT")
# Optional keywords whose NaN is read as "not given" (CARA's writer fills unknown values with
# NaN): the OD and additional parameters of table 3-4, none of which enters a Pc.
_NAN_AS_ABSENT = frozenset(
    (
        "RECOMMENDED_OD_SPAN", "ACTUAL_OD_SPAN", "OBS_AVAILABLE", "OBS_USED",
        "TRACKS_AVAILABLE", "TRACKS_USED", "RESIDUALS_ACCEPTED", "WEIGHTED_RMS", "AREA_PC",
        "AREA_DRG", "AREA_SRP", "MASS", "CD_AREA_OVER_MASS", "CR_AREA_OVER_MASS",
        "THRUST_ACCELERATION", "SEDR",
    )
)  # fmt: skip
# Keywords whose unit label [m] is read as the standard's [m/s] (CARA's sample files).
_METRE_LABEL_READ_AS_M_S = frozenset(
    ("RELATIVE_VELOCITY_R", "RELATIVE_VELOCITY_T", "RELATIVE_VELOCITY_N")
)

# Covariance: row names and column names of the lower triangle (sec. 5.2.7, table 3-4).
_COV_ROWS = ("R", "T", "N", "RDOT", "TDOT", "NDOT", "DRG", "SRP", "THR")
_COV_KEY_ROW = ("CR", "CT", "CN", "CRDOT", "CTDOT", "CNDOT", "CDRG", "CSRP", "CTHR")
# Unit of each element by (row kind, column kind): p position, v velocity, d drag, s srp, t thrust.
_KIND = ("p", "p", "p", "v", "v", "v", "d", "s", "t")
_PAIR_UNIT = {
    ("p", "p"): "m**2",
    ("v", "p"): "m**2/s",
    ("v", "v"): "m**2/s**2",
    ("d", "p"): "m**3/kg",
    ("d", "v"): "m**3/(kg*s)",
    ("d", "d"): "m**4/kg**2",
    ("s", "p"): "m**3/kg",
    ("s", "v"): "m**3/(kg*s)",
    ("s", "d"): "m**4/kg**2",
    ("s", "s"): "m**4/kg**2",
    ("t", "p"): "m**2/s**2",
    ("t", "v"): "m**2/s**3",
    ("t", "d"): "m**3/(kg*s**2)",
    ("t", "s"): "m**3/(kg*s**2)",
    ("t", "t"): "m**2/s**4",
}
_COV_UNITS: dict[str, str] = {}
_COV_INDEX: dict[str, tuple[int, int]] = {}
for _i, _rk in enumerate(_COV_KEY_ROW):
    for _j in range(_i + 1):
        _key = f"{_rk}_{_COV_ROWS[_j]}"
        _COV_UNITS[_key] = _PAIR_UNIT[(_KIND[_i], _KIND[_j])]
        _COV_INDEX[_key] = (_i, _j)
_COV6_KEYS = tuple(k for k, (i, _) in _COV_INDEX.items() if i < 6)
_COV_DIAGONAL_KEYS = tuple(k for k, (i, j) in _COV_INDEX.items() if i == j)
_OBJ_DATA.update(_COV_UNITS)

_LINE_RE = re.compile(r"^([A-Z][A-Z0-9_]*)\s*=\s*(.*?)\s*$")
_UNIT_RE = re.compile(r"^(.*?)\s*\[([^\]]*)\]$")
_HBR_RE = re.compile(r"^HBR\s*=\s*(\S+)\s*(?:\[([^\]]*)\])?\s*$")
_NUM_RE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eEdD][+-]?\d+)?$")


class CDMError(ValueError):
    """A malformed or unsupported CDM; the message names file, keyword and line number.

    ``path``, ``line`` and ``keyword`` hold the same facts for programs (None when unknown).
    """

    def __init__(
        self,
        message: str,
        path: str | None = None,
        line: int | None = None,
        keyword: str | None = None,
    ) -> None:
        super().__init__(message)
        self.path = path
        self.line = line
        self.keyword = keyword


@dataclass(frozen=True)
class _Entry:
    value: str
    unit: str | None
    line: int


@dataclass(frozen=True, eq=False)
class CDMObject:
    """One object of a CDM at TCA, SI units, ECI (the message's inertial REF_FRAME)."""

    label: str
    """"OBJECT1" (the primary, the message recipient's asset) or "OBJECT2"."""
    name: str
    """OBJECT_NAME, e.g. "HST"."""
    designator: str
    """OBJECT_DESIGNATOR (satellite catalogue number as written)."""
    ref_frame: str
    """REF_FRAME of the state (one of ``INERTIAL_FRAMES``)."""
    r_m: Array
    """Position (3,) at TCA [m]."""
    v_m_s: Array
    """Velocity (3,) at TCA [m/s]."""
    cov_rtn: Array
    """Position-velocity covariance (6, 6) in the object's RTN frame [m^2, m^2/s, m^2/s^2],
    after any repair (see ``cov_repair``)."""
    cov_eci: Array
    """The same covariance (6, 6) rotated to ECI with this object's own (r, v)."""
    cd_area_over_mass_m2_kg: float | None
    """CD_AREA_OVER_MASS (Cd A / m) [m^2/kg], None when absent."""
    cov_repair: str | None
    """None when the covariance was used as written, else what was repaired (eigenvalue
    clipping of the position block, Hall et al. 2017)."""

    @property
    def cov_pos_eci(self) -> Array:
        """Position block (3, 3) of ``cov_eci`` [m^2]."""
        return self.cov_eci[:3, :3]


@dataclass(frozen=True, eq=False)
class Conjunction:
    """One parsed CDM: both objects at TCA and the message's own results."""

    path: str
    """File the message was read from ("<string>" for text)."""
    message_id: str
    """MESSAGE_ID."""
    tca_utc: datetime
    """Time of closest approach, timezone-aware UTC (microsecond resolution)."""
    tca_iso: str
    """TCA as an ISO 8601 string with a Z suffix, e.g. "2023-06-13T00:19:23.766000Z"."""
    primary: CDMObject
    """OBJECT1."""
    secondary: CDMObject
    """OBJECT2."""
    hbr_m: float
    """Hard-body radius [m] (from ``COMMENT HBR`` or the override)."""
    hbr_source: str
    """"COMMENT HBR" or "override"."""
    pc_cdm: float | None
    """The message's COLLISION_PROBABILITY, None when absent."""
    pc_method_cdm: str | None
    """COLLISION_PROBABILITY_METHOD, None when absent."""
    miss_distance_cdm_m: float
    """MISS_DISTANCE as written [m]."""
    relative_speed_cdm_m_s: float | None
    """RELATIVE_SPEED as written [m/s], None when absent."""
    creation_date: str
    """CREATION_DATE as written."""
    originator: str
    """ORIGINATOR."""
    notes: tuple[str, ...] = ()
    """Values read although physically odd, one "line N: KEYWORD: why" each (also logged)."""

    @property
    def repairs(self) -> tuple[str, ...]:
        """Every covariance repair, "OBJECT1: ..." (empty when both were used as written)."""
        return tuple(
            f"{o.label}: {o.cov_repair}"
            for o in (self.primary, self.secondary)
            if o.cov_repair is not None
        )

    @property
    def r_rel_m(self) -> Array:
        """Secondary minus primary position (3,) at TCA, ECI [m]."""
        return self.secondary.r_m - self.primary.r_m

    @property
    def v_rel_m_s(self) -> Array:
        """Secondary minus primary velocity (3,) at TCA, ECI [m/s]."""
        return self.secondary.v_m_s - self.primary.v_m_s

    @property
    def cov_pos_combined_eci(self) -> Array:
        """Sum of both position covariances (3, 3), ECI [m^2] (independent errors)."""
        return self.primary.cov_pos_eci + self.secondary.cov_pos_eci


CDMRecord = Conjunction
"""Alias: the issue names the record either way."""


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------


class _Ctx:
    """File name, error formatting and the notes on odd but valid values."""

    def __init__(self, path: str, n_lines: int, ends_with_newline: bool = True) -> None:
        self.path = path
        self.n_lines = n_lines
        self.ends_with_newline = ends_with_newline
        self.notes: list[str] = []

    def error(self, keyword: str, line: int, what: str) -> CDMError:
        if line == self.n_lines and not self.ends_with_newline and "truncated" not in what:
            # Why: a file cut mid-line usually fails on its last line; say so.
            what += " (last line has no end of line: truncated file?)"
        return CDMError(f"{self.path}: line {line}: {keyword}: {what}", self.path, line, keyword)

    def note(self, keyword: str, line: int, what: str) -> None:
        self.notes.append(f"line {line}: {keyword}: {what}")
        log.warning("%s: line %d: %s: %s", self.path, line, keyword, what)


def _split_sections(
    text: str, ctx: _Ctx
) -> tuple[dict[str, _Entry], list[tuple[str, int]], list[dict[str, _Entry]]]:
    """Lines -> header+relative dict, relative-section comments, and one dict per object."""
    top: dict[str, _Entry] = {}
    comments: list[tuple[str, int]] = []
    objects: list[dict[str, _Entry]] = []
    current = top
    relabelled: list[tuple[str, int]] = []
    nans: dict[int, list[tuple[str, int]]] = {}
    allowed_top = {**_HEADER, **_RELATIVE}
    allowed_obj = {**_OBJ_META, **_OBJ_DATA}
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line == "COMMENT" or line.startswith("COMMENT "):
            if not objects:
                comments.append((line[len("COMMENT") :].strip(), n))
            continue
        m = _LINE_RE.match(line)
        if m is None:
            kw = line.split("=", 1)[0].strip() or line[:20]
            raise ctx.error(kw, n, f"not a KVN line 'KEYWORD = value [unit]': {line[:60]!r}")
        key, rest = m.group(1), m.group(2)
        if key == "OBJECT":
            current = {}
            objects.append(current)
        allowed = allowed_obj if objects else allowed_top
        if key not in allowed:
            where = "an object section" if objects else "the header/relative data"
            raise ctx.error(key, n, f"unknown keyword in {where} (CCSDS 508.0-B-1 tables 3-1..4)")
        if key in current:
            raise ctx.error(key, n, f"duplicate keyword (first at line {current[key].line})")
        um = _UNIT_RE.match(rest)
        value, unit = (um.group(1), um.group(2).strip()) if um else (rest, None)
        if not value:
            raise ctx.error(key, n, "empty value (sec. 6.2.2.1: obligatory values are nonempty)")
        expected = allowed[key]
        if unit == "m" and key in _METRE_LABEL_READ_AS_M_S:
            relabelled.append((key, n))
            unit = expected
        if value.lower() == "nan" and key in _NAN_AS_ABSENT:
            nans.setdefault(len(objects), []).append((key, n))
            if unit is not None and unit != expected:
                raise ctx.error(
                    key, n, f"unit [{unit}] (allowed: [{expected}] per CCSDS 508.0-B-1)"
                )
            continue
        if unit is not None and unit != expected:
            raise ctx.error(
                key,
                n,
                f"unit [{unit}] (allowed: [{expected}] per CCSDS 508.0-B-1)"
                if expected
                else f"unit [{unit}] given for a unitless keyword (allowed: none)",
            )
        current[key] = _Entry(value, unit, n)
    if relabelled:
        ctx.note(
            "/".join(k for k, _ in relabelled),
            relabelled[0][1],
            "unit [m] (CCSDS 508.0-B-1: [m/s]) read as m/s (CARA sample-file convention)",
        )
    for section, found in nans.items():
        where = f"OBJECT{section}" if section else "the header/relative data"
        ctx.note(
            ", ".join(k for k, _ in found),
            found[0][1],
            f"NaN in optional field(s) of {where} not used by the project; read as not given",
        )
    return top, comments, objects


def _number(
    ctx: _Ctx, key: str, e: _Entry, lo: float = -math.inf, hi: float = math.inf, unit: str = ""
) -> float:
    """The entry's finite value, refused (naming [lo, hi] and the unit) outside [lo, hi]."""
    if e.value.lower() == "nan":
        raise ctx.error(key, e.line, "value NaN (a finite number is required here)")
    if not _NUM_RE.match(e.value):
        raise ctx.error(key, e.line, f"value {e.value!r} is not a number")
    x = float(e.value.replace("d", "e").replace("D", "e"))
    if not math.isfinite(x):
        raise ctx.error(key, e.line, f"value {e.value!r} is not finite")
    if not lo <= x <= hi:
        u = f" {unit}" if unit else ""
        allowed = f">= {lo:g}" if math.isinf(hi) else f"[{lo:g}, {hi:g}]"
        raise ctx.error(key, e.line, f"value {e.value} (allowed: {allowed}{u})")
    return x


def _require(ctx: _Ctx, d: dict[str, _Entry], keys: tuple[str, ...], where: str) -> None:
    for k in keys:
        if k not in d:
            raise ctx.error(
                k,
                ctx.n_lines,
                f"obligatory keyword missing from {where} (end of message at line "
                f"{ctx.n_lines}; truncated file?)",
            )


_TIME_RE = re.compile(r"^(\d{4})-(?:(\d{2})-(\d{2})|(\d{3}))T(\d{2}):(\d{2}):(\d{2}(?:\.\d*)?)Z?$")


def _time(ctx: _Ctx, key: str, e: _Entry) -> datetime:
    """CCSDS time (sec. 6.2.2.4): YYYY-MM-DDThh:mm:ss[.d...] or YYYY-DDDThh:mm:ss[.d...], UTC."""
    m = _TIME_RE.match(e.value)
    if m is None:
        raise ctx.error(key, e.line, f"time {e.value!r} (allowed: YYYY-MM-DDThh:mm:ss[.ddd])")
    year, month, day, doy, hh, mm, ss = m.groups()
    y_lo, y_hi = YEAR_RANGE
    if not y_lo <= int(year) <= y_hi:
        raise ctx.error(key, e.line, f"time {e.value!r}: year (allowed: {y_lo} to {y_hi})")
    try:
        if doy is not None:
            base = datetime(int(year), 1, 1, tzinfo=UTC) + timedelta(days=int(doy) - 1)
            if base.year != int(year):
                raise ValueError("day of year out of range")
        else:
            base = datetime(int(year), int(month), int(day), tzinfo=UTC)
        sec = float(ss)
        if not (0 <= int(hh) < 24 and 0 <= int(mm) < 60 and 0 <= sec < 61):
            raise ValueError("hour, minute or second out of range")
    except ValueError as exc:
        raise ctx.error(key, e.line, f"time {e.value!r}: {exc}") from None
    return base + timedelta(hours=int(hh), minutes=int(mm), seconds=sec)


def _hbr_from_comments(ctx: _Ctx, comments: list[tuple[str, int]]) -> tuple[float, int] | None:
    for text, n in comments:
        m = _HBR_RE.match(text)
        if m is None:
            continue
        e = _Entry(m.group(1), m.group(2), n)
        if e.unit is not None and e.unit != "m":
            raise ctx.error("COMMENT HBR", n, f"unit [{e.unit}] (allowed: [m])")
        hbr = _number(ctx, "COMMENT HBR", e)
        lo, hi = HBR_RANGE_M
        if not lo < hbr <= hi:
            raise ctx.error("COMMENT HBR", n, f"value {e.value} m (allowed: ({lo:g}, {hi:g}] m)")
        return hbr, n
    return None


def _covariance_rtn(ctx: _Ctx, d: dict[str, _Entry], label: str) -> tuple[Array, str | None]:
    """The object's 6x6 RTN covariance [m, m/s] with its position block remediated, and what
    the repair did (None when nothing was clipped)."""
    for k in _COV_DIAGONAL_KEYS:
        if k in d:  # a variance is never negative, not even by round-off (unlike eigenvalues)
            _number(ctx, k, d[k], 0.0, COV_ABS_MAX, _COV_UNITS[k])
    cov = np.zeros((6, 6))
    for k in _COV6_KEYS:
        i, j = _COV_INDEX[k]
        cov[i, j] = cov[j, i] = _number(ctx, k, d[k], -COV_ABS_MAX, COV_ABS_MAX, _COV_UNITS[k])
    # Why only the position block is checked and repaired: Pc (Foster 1992) uses only it, and
    # CARA remediates that block (Hall et al. 2017), leaving the velocity terms as written.
    try:
        pos = remediate_covariance(cov[:3, :3])
    except ValueError as exc:
        raise ctx.error(
            "CR_R..CN_N",
            d["CR_R"].line,
            f"{label} position covariance is not positive definite: {exc}",
        ) from None
    repair = None
    if not np.array_equal(pos, cov[:3, :3]):
        # remediate_covariance returns its (symmetric) input unchanged unless it clipped.
        w_before = np.linalg.eigvalsh(cov[:3, :3])
        floor = float(np.linalg.eigvalsh(pos)[0])
        repair = (
            f"position covariance eigenvalues clipped: min eigenvalue {float(w_before[0]):.6g} "
            f"m^2 raised to {floor:.6g} m^2 (Hall et al. 2017 remediation)"
        )
        cov[:3, :3] = pos
    return cov, repair


def _rtn_to_eci(cov_rtn: Array, r: Array, v: Array) -> Array:
    """A 6x6 RTN covariance rotated to ECI at the state (r, v), symmetrised."""
    q = rtn_basis(r, v)
    rot = np.zeros((6, 6))
    rot[:3, :3] = q
    rot[3:, 3:] = q
    cov_eci = rot.T @ cov_rtn @ rot
    return 0.5 * (cov_eci + cov_eci.T)


def _state(ctx: _Ctx, d: dict[str, _Entry], label: str) -> tuple[Array, Array]:
    """Position [m] and velocity [m/s]: components bounded before km -> m can overflow, the
    position outside the Earth, the orbit bound (a CDM object orbits the Earth)."""
    pos = [_number(ctx, k, d[k], -POSITION_MAX_KM, POSITION_MAX_KM, "km") for k in "XYZ"]
    vel = [
        _number(ctx, k, d[k], -VELOCITY_MAX_KM_S, VELOCITY_MAX_KM_S, "km/s")
        for k in _STATE_KEYS[3:]
    ]
    r, v = np.array(pos) * 1e3, np.array(vel) * 1e3
    r_norm, v_norm = float(np.linalg.norm(r)), float(np.linalg.norm(v))
    if not r_norm > 6.0e6:
        raise ctx.error("X", d["X"].line, f"{label} |r| = {r_norm:.6g} m (allowed: > 6e6 m)")
    v_escape = math.sqrt(2.0 * MU_EARTH / r_norm)
    if not v_norm < v_escape:
        raise ctx.error(
            "X_DOT",
            d["X_DOT"].line,
            f"{label} |v| = {v_norm:.6g} m/s at |r| = {r_norm:.6g} m is not a bound Earth "
            f"orbit (allowed: |v| < escape speed {v_escape:.6g} m/s)",
        )
    return r, v


def _area_over_mass(ctx: _Ctx, d: dict[str, _Entry], key: str, label: str) -> float | None:
    """CD_ or CR_AREA_OVER_MASS [m^2/kg] (None when absent); a negative value is read with a
    note: it is an estimated OD parameter, and real solutions go negative."""
    e = d.get(key)
    if e is None:
        return None
    x = _number(ctx, key, e, -AREA_OVER_MASS_MAX, AREA_OVER_MASS_MAX, "m**2/kg")
    if x < 0:
        ctx.note(
            key,
            e.line,
            f"{label} value {e.value} m**2/kg is negative (an OD estimate, physically odd); "
            "used as written",
        )
    return x


def _check_relative_speed(
    ctx: _Ctx, objects: list[dict[str, _Entry]], primary: CDMObject, secondary: CDMObject
) -> None:
    """Both objects' states must define an encounter plane (the 2D Pc's, and a flown
    mission's closest approach)."""
    speed = float(np.linalg.norm(secondary.v_m_s - primary.v_m_s))
    if not speed >= MIN_RELATIVE_SPEED_M_S:
        same = np.array_equal(primary.r_m, secondary.r_m)
        what = "identical states" if same else "co-moving objects"
        raise ctx.error(
            "X_DOT",
            objects[1]["X_DOT"].line,
            f"OBJECT2 relative velocity |v2 - v1| = {speed:.3g} m/s ({what}: no encounter "
            f"plane; allowed: >= {MIN_RELATIVE_SPEED_M_S:g} m/s)",
        )


def _object(ctx: _Ctx, d: dict[str, _Entry], label: str) -> CDMObject:
    where = f"{label}"
    _require(ctx, d, _OBJ_REQUIRED_META, where)
    frame = d["REF_FRAME"]
    if frame.value not in INERTIAL_FRAMES:
        raise ctx.error(
            "REF_FRAME",
            frame.line,
            f"{frame.value!r} in {label} (allowed: {', '.join(INERTIAL_FRAMES)})",
        )
    center = d.get("ORBIT_CENTER")
    if center is not None and center.value != "EARTH":
        raise ctx.error("ORBIT_CENTER", center.line, f"{center.value!r} (allowed: EARTH)")
    _require(ctx, d, _STATE_KEYS, where)
    _require(ctx, d, _COV6_KEYS, where)
    r, v = _state(ctx, d, label)
    cov, repair = _covariance_rtn(ctx, d, label)
    cov_eci = _rtn_to_eci(cov, r, v)
    cd = _area_over_mass(ctx, d, "CD_AREA_OVER_MASS", label)
    _area_over_mass(ctx, d, "CR_AREA_OVER_MASS", label)
    for a in (r, v, cov, cov_eci):
        a.setflags(write=False)
    return CDMObject(
        label=label,
        name=d["OBJECT_NAME"].value,
        designator=d["OBJECT_DESIGNATOR"].value,
        ref_frame=frame.value,
        r_m=r,
        v_m_s=v,
        cov_rtn=cov,
        cov_eci=cov_eci,
        cd_area_over_mass_m2_kg=cd,
        cov_repair=repair,
    )


def _check_object_sections(ctx: _Ctx, objects: list[dict[str, _Entry]]) -> None:
    labels = [o["OBJECT"].value for o in objects]
    if labels == ["OBJECT1", "OBJECT2"]:
        return
    missing = "OBJECT2" if labels == ["OBJECT1"] else "OBJECT1, OBJECT2 (in that order)"
    line = objects[-1]["OBJECT"].line if objects else ctx.n_lines
    raise ctx.error(
        "OBJECT",
        line if len(objects) > 2 else ctx.n_lines,
        f"sections found {labels} (allowed: exactly OBJECT1 then OBJECT2; missing "
        f"{missing}; truncated file?)",
    )


def _probability(ctx: _Ctx, e: _Entry) -> float:
    pc = _number(ctx, "COLLISION_PROBABILITY", e)
    if not 0.0 <= pc <= 1.0:
        raise ctx.error("COLLISION_PROBABILITY", e.line, f"value {pc} (allowed: [0, 1])")
    return pc


def _hard_body_radius(
    ctx: _Ctx, comments: list[tuple[str, int]], hbr_m: float | None
) -> tuple[float, str]:
    """(HBR [m], where it came from): the override when given, else the COMMENT HBR line."""
    if hbr_m is not None:
        lo, hi = HBR_RANGE_M
        if not (math.isfinite(hbr_m) and lo < hbr_m <= hi):
            raise CDMError(f"{ctx.path}: hbr_m: {hbr_m} (allowed: ({lo:g}, {hi:g}] m)", ctx.path)
        return float(hbr_m), "override"
    found = _hbr_from_comments(ctx, comments)
    if found is None:
        raise ctx.error(
            "COMMENT HBR",
            ctx.n_lines,
            "no 'COMMENT HBR = <value> [m]' line in the relative data and no override "
            "(give hbr_m / --hbr, > 0 m)",
        )
    return found[0], "COMMENT HBR"


def parse_cdm(text: str, path: str = "<string>", hbr_m: float | None = None) -> Conjunction:
    """Parse one KVN CDM (CCSDS 508.0-B-1) from ``text``.

    :param path: name used in error messages and stored in the record.
    :param hbr_m: hard-body radius override [m], in ``HBR_RANGE_M``; default: the
        ``COMMENT HBR`` line.
    :raises CDMError: malformed message (syntax, unknown or duplicate keyword, wrong unit,
        missing obligatory keyword or covariance, truncated file, unsupported REF_FRAME,
        covariance not positive definite beyond round-off, missing HBR without override) or
        an implausible value (the bounds in the module docstring).
    """
    n_lines = max(len(text.splitlines()), 1)
    ctx = _Ctx(path, n_lines, text.endswith(("\n", "\r")))
    top, comments, objects = _split_sections(text, ctx)
    if "CCSDS_CDM_VERS" in top and top["CCSDS_CDM_VERS"].value not in ("1.0", "1"):
        e = top["CCSDS_CDM_VERS"]
        raise ctx.error("CCSDS_CDM_VERS", e.line, f"{e.value!r} (allowed: 1.0)")
    _require(ctx, top, _HEADER_REQUIRED, "the header")
    _require(ctx, top, _RELATIVE_REQUIRED, "the relative metadata/data")
    _check_object_sections(ctx, objects)
    tca = _time(ctx, "TCA", top["TCA"])
    _time(ctx, "CREATION_DATE", top["CREATION_DATE"])
    miss = _number(ctx, "MISS_DISTANCE", top["MISS_DISTANCE"], 0.0, math.inf, "m")
    speed = (
        _number(ctx, "RELATIVE_SPEED", top["RELATIVE_SPEED"], 0.0, math.inf, "m/s")
        if "RELATIVE_SPEED" in top
        else None
    )
    pc = _probability(ctx, top["COLLISION_PROBABILITY"]) if "COLLISION_PROBABILITY" in top else None
    pm = top.get("COLLISION_PROBABILITY_METHOD")
    method = pm.value if pm is not None else None
    hbr, source = _hard_body_radius(ctx, comments, hbr_m)
    primary = _object(ctx, objects[0], "OBJECT1")
    secondary = _object(ctx, objects[1], "OBJECT2")
    _check_relative_speed(ctx, objects, primary, secondary)
    return Conjunction(
        path=path,
        message_id=top["MESSAGE_ID"].value,
        tca_utc=tca,
        tca_iso=tca.strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
        primary=primary,
        secondary=secondary,
        hbr_m=hbr,
        hbr_source=source,
        pc_cdm=pc,
        pc_method_cdm=method,
        miss_distance_cdm_m=miss,
        relative_speed_cdm_m_s=speed,
        creation_date=top["CREATION_DATE"].value,
        originator=top["ORIGINATOR"].value,
        notes=tuple(ctx.notes),
    )


def read_cdm(path: str | Path, hbr_m: float | None = None) -> Conjunction:
    """Read one KVN CDM file (see :func:`parse_cdm`); unreadable files raise CDMError too."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CDMError(
            f"{p}: line 0: <file>: cannot read ({exc.__class__.__name__}: {exc})", str(p), 0
        ) from None
    if not text.strip():
        raise CDMError(
            f"{p}: line 1: CCSDS_CDM_VERS: empty file (truncated?)", str(p), 1, "CCSDS_CDM_VERS"
        )
    return parse_cdm(text, str(p), hbr_m)


def collect_cdms(
    paths: list[str | Path],
    hbr_m: float | None = None,
    reader: Callable[[Path, float | None], Conjunction] | None = None,
    patterns: tuple[str, ...] = ("*.cdm",),
) -> tuple[list[Conjunction], list[CDMError]]:
    """Read files and directories (every file matching ``patterns`` in a directory, sorted by
    name), going on past unreadable ones: (every record read, every file's or directory's
    error), in order. ``reader`` reads one file (default `read_cdm`, KVN)."""
    read = reader or read_cdm
    records: list[Conjunction] = []
    errors: list[CDMError] = []
    for item in paths:
        p = Path(item)
        files = sorted(f for pattern in patterns for f in p.glob(pattern)) if p.is_dir() else [p]
        if not files:
            errors.append(CDMError(f"{p}: line 0: <directory>: no *.cdm files", str(p), 0))
        for f in files:
            try:
                records.append(read(f, hbr_m))
            except CDMError as exc:
                errors.append(exc)
    return records, errors


def read_cdms(paths: list[str | Path], hbr_m: float | None = None) -> list[Conjunction]:
    """Read files and directories (every ``*.cdm`` in a directory, sorted by name).

    :raises CDMError: the first unreadable file or empty directory (see :func:`collect_cdms`
        to read the others anyway).
    """
    records, errors = collect_cdms(paths, hbr_m)
    if errors:
        raise errors[0]
    return records
