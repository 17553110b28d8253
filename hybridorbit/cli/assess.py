"""Conjunction assessment of real CDMs: Pc, 2D-method validity, and the smallest avoidance burn.

    python -m hybridorbit.assess tests/data/cdm                           # table
    python -m hybridorbit.assess FILE.cdm --json --pc-max 1e-4 --lead-orbits 0.5
    python -m hybridorbit.assess DIR --method foster,nc3d,mc --confidence 0.99

For each CDM (CCSDS 508.0-B-1, read by :mod:`hybridorbit.conjunction.cdm`):

* miss distance, relative speed and the 2D Pc (Foster & Estes 1992) on the message's states
  and covariances as written (each object's RTN covariance rotated to ECI with its own state,
  position blocks summed, projected on the encounter plane):
  :func:`hybridorbit.conjunction.probability.foster_pc`;
* whether the 2D (short-encounter) method is valid (:func:`method_validity`);
* the "auto" method's Pc (Foster where the 2D assumptions are shown to hold for the event,
  Hall's 3D-Nc otherwise; :mod:`hybridorbit.conjunction.choice`), which decides the burn, and
  with ``--method`` any of the methods of :mod:`hybridorbit.conjunction.api`;
* when the auto Pc > pc_max, the smallest impulsive Delta-v of the primary, applied ``lead_orbits``
  primary periods before TCA, that brings Pc to pc_max (:func:`plan_avoidance`).

Avoidance model. Both objects are propagated back from TCA to the burn time and forward again
with the repo's dynamics (two-body + J2 + drag with each object's CD_AREA_OVER_MASS, RK4 steps
of at most 10 s; no thrust), batched over every event. The miss vector projected on the
encounter plane is linear in a small impulse: m(dv) = m0 + A dv, with A = -B S (2x3), B the
encounter-plane basis and S = d r_primary(TCA) / d dv_rtn the 3x3 sensitivity from three extra
finite-difference propagations. With the thin SVD A = U Sigma V^T, dv = V w and |dv| = |w|, so
the 3D search over directions reduces exactly to a search over directions of w on a circle (any
dv component in the null space of A is wasted). Each direction is solved for the smallest |w|
with Pc = pc_max: first on the small-disc surrogate Pc ~ R^2 / (2 sqrt(det C)) exp(-q/2)
(closed-form quadratic in |w|), then with the Foster Pc itself (bisection, batched) on a fan of
directions around the surrogate's best and a coarse full circle. The burn is then verified by a
true propagation (closest approach re-found, covariances at TCA kept), scaled up slightly if
nonlinearity left Pc above pc_max.

Sanity: the lead time is at least ``LEAD_ORBITS_RANGE[0]`` orbits (shorter leads ask for
burns that no longer perturb the orbit slightly); a burn above ``MAX_DV_M_S`` is still
reported, but never as converged, with the reason in ``Maneuver.warning``.

Output (``--json``): an object with ``results``, a list, one object per CDM read, with
``message_id``, ``tca_utc``, ``miss_distance_m``, ``relative_speed_m_s``, ``hbr_m``, ``pc``,
``pc_cdm``, ``pc_method_valid``, ``validity``, ``notes`` (values read although physically odd)
and ``maneuver`` (``dv_rtn_m_s``, ``dv_m_s``, ``burn_time_utc``, ``pc_after``,
``miss_after_m``, ``converged``, ``warning``, ...; null when Pc <= pc_max); and ``errors``, one
object per unreadable file (``file``, ``line``, ``keyword``, ``error``).

Exit codes: 0 every CDM assessed; 2 a bad flag, or no CDM could be read; 3 some files could not
be read (one stderr line each, then a summary line), every other one was assessed.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable, Sequence

from hybridorbit.cli.common import OneLineParser, fail
from hybridorbit.conjunction.api import METHODS
from hybridorbit.conjunction.cdm import HBR_RANGE_M, CDMError
from hybridorbit.conjunction.cdm_xml import collect_cdms_any
from hybridorbit.experiments.assess import (
    LEAD_ORBITS_DEFAULT,
    LEAD_ORBITS_RANGE,
    MAX_DV_M_S,
    PC_MAX_DEFAULT,
    Assessment,
    assess,
)

EXIT_SOME_UNREADABLE: int = 3
"""Exit code when some CDM files could not be read and every other one was assessed."""


def _ranged(
    flag: str, lo: float, hi: float, lo_open: bool, hi_open: bool
) -> Callable[[str], float]:
    allowed = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a number (allowed {allowed})"
            ) from None
        ok = (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
        if not (math.isfinite(x) and ok):
            raise argparse.ArgumentTypeError(f"{text} outside the allowed range {allowed}")
        return x

    parse.__name__ = flag
    return parse


def _parser() -> OneLineParser:
    p = OneLineParser(
        prog="python -m hybridorbit.assess",
        description="Pc, 2D-method validity and the smallest avoidance burn for CCSDS CDMs.",
        epilog=(
            "Exit codes: 0 every CDM assessed; 2 a bad flag, or no CDM could be read; "
            f"{EXIT_SOME_UNREADABLE} some files unreadable (one stderr line each), every other "
            "one assessed."
        ),
    )
    p.add_argument(
        "paths", nargs="+", help="CDM files (KVN or XML) or directories of *.cdm and *.xml"
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="JSON on stdout: {results: [one per CDM], errors: [one per unreadable file]}",
    )
    hbr_lo, hbr_hi = HBR_RANGE_M
    p.add_argument(
        "--hbr",
        type=_ranged("--hbr", hbr_lo, hbr_hi, True, False),
        default=None,
        metavar="M",
        help=f"hard-body radius override [m], ({hbr_lo:g}, {hbr_hi:g}] (default: COMMENT HBR "
        "of each CDM, same range)",
    )
    p.add_argument(
        "--pc-max",
        type=_ranged("--pc-max", 0.0, 1.0, True, True),
        default=PC_MAX_DEFAULT,
        help=f"maneuver threshold, (0, 1) (default {PC_MAX_DEFAULT:g})",
    )
    lead_lo, lead_hi = LEAD_ORBITS_RANGE
    p.add_argument(
        "--lead-orbits",
        type=_ranged("--lead-orbits", lead_lo, lead_hi, False, False),
        default=LEAD_ORBITS_DEFAULT,
        metavar="N",
        help=f"burn N primary orbits before TCA, [{lead_lo:g}, {lead_hi:g}] (default "
        f"{LEAD_ORBITS_DEFAULT:g}); burns above {MAX_DV_M_S:g} m/s are flagged, not converged",
    )
    p.add_argument(
        "--method",
        type=_methods,
        default=(),
        metavar="M[,M...]",
        help=f"also report these Pc methods, comma-separated: {', '.join(METHODS)} (the burn "
        "decision always uses 'auto': Foster where the 2D assumptions hold, else 3D-Nc)",
    )
    p.add_argument(
        "--confidence",
        type=_ranged("--confidence", 0.0, 1.0, True, True),
        default=0.95,
        help="confidence level of Monte Carlo intervals, (0, 1) (default 0.95)",
    )
    return p


def _methods(text: str) -> tuple[str, ...]:
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [x for x in names if x not in METHODS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"{text!r}: unknown method(s) {', '.join(bad) or '(none given)'} "
            f"(allowed: {', '.join(METHODS)})"
        )
    return names


def _method_lines(results: list[Assessment]) -> list[str]:
    lines = []
    for a in results:
        mid = a.record.message_id
        if a.choice is not None:
            lines.append(
                f"method: {mid}: {a.choice.method} Pc {a.choice.pc:.4g} ({a.choice.reason})"
            )
        for name, x in a.methods.items():
            iv = "" if x.interval is None else f" [{x.interval[0]:.4g}, {x.interval[1]:.4g}]"
            lines.append(f"  {name:>14}: {x.pc:.4g}{iv} {x.detail}".rstrip())
    return lines


def _table(results: list[Assessment], lead_orbits: float) -> str:
    head = (
        f"{'primary':<14} {'secondary':<18} {'TCA (UTC)':<23} {'miss m':>8} {'vrel m/s':>8} "
        f"{'HBR':>5} {'Pc':>9} {'Pc CDM':>9} {'2D':>3} {'Pc auto':>9} {'by':<6} "
        f"{'dv RTN mm/s':<26} {'|dv|':>6} "
        f"{'Pc after':>9} {'miss aft':>8}"
    )
    lines = [head, "-" * len(head)]
    for a in results:
        r = a.record
        pcc = f"{r.pc_cdm:9.2e}" if r.pc_cdm is not None else f"{'-':>9}"
        m = a.maneuver
        if m is None:
            tail = f"{'none (Pc <= ' + format(a.pc_max, 'g') + ')':<26} {'':>6} {'':>9} {'':>8}"
        else:
            d = 1e3 * m.dv_rtn_m_s  # mm/s at this edge: CARA-set burns are mm/s to cm/s
            vec = f"[{d[0]:+.2f} {d[1]:+.2f} {d[2]:+.2f}]"
            flag = "" if m.converged else "!"
            tail = f"{vec:<26} {1e3 * m.dv_m_s:6.2f} {m.pc_after:9.2e} {m.miss_after_m:8.0f}{flag}"
        lines.append(
            f"{r.primary.name[:14]:<14} {r.secondary.name[:18]:<18} {r.tca_iso[:23]:<23} "
            f"{a.miss_distance_m:8.0f} {a.relative_speed_m_s:8.1f} {r.hbr_m:5.1f} {a.pc:9.2e} "
            f"{pcc} {'yes' if a.validity.valid else 'NO':>3} {a.pc_decision:9.2e} "
            f"{'-' if a.choice is None else a.choice.method:<6} {tail}"
        )
    n_man = sum(a.maneuver is not None for a in results)
    lines.append("")
    lines.append(
        f"{len(results)} CDM(s); {n_man} with Pc > {results[0].pc_max:g} get a burn "
        f"{lead_orbits:g} orbit(s) before TCA ('!': not converged, see below)"
    )
    for a in results:
        mid = a.record.message_id
        if a.maneuver is not None and a.maneuver.warning is not None:
            lines.append(f"burn not converged: {mid}: {a.maneuver.warning}")
        if not a.validity.valid:
            lines.append(f"2D not valid: {mid}: {'; '.join(a.validity.reasons)}")
        for rep in a.record.repairs:
            lines.append(f"covariance repaired: {mid}: {rep}")
        for note in a.record.notes:
            lines.append(f"read as written: {mid}: {note}")
    lines.extend(_method_lines(results))
    return "\n".join(lines)


def _error_json(exc: CDMError) -> dict[str, object]:
    return {"file": exc.path, "line": exc.line, "keyword": exc.keyword, "error": str(exc)}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 every CDM assessed; 2 bad flag or nothing
    readable; EXIT_SOME_UNREADABLE some files unreadable, the others assessed)."""
    args = _parser().parse_args(argv)
    # The reader logs values it reads although odd: one stderr line each, nothing more.
    logging.basicConfig(level=logging.WARNING, format="warning: %(message)s")
    records, errors = collect_cdms_any(list(args.paths), hbr_m=args.hbr)
    for exc in errors:
        fail(str(exc))
    try:
        results = assess(
            records,
            pc_max=args.pc_max,
            lead_orbits=args.lead_orbits,
            methods=args.method,
            confidence=args.confidence,
        )
    except ValueError as exc:
        return fail(str(exc))
    if args.json:
        doc = {
            "results": [a.to_json() for a in results],
            "errors": [_error_json(e) for e in errors],
        }
        sys.stdout.write(json.dumps(doc, indent=1) + "\n")
    elif results:
        sys.stdout.write(_table(results, args.lead_orbits) + "\n")
    if not results:
        return 2
    if errors:
        fail(
            f"{len(errors)} of {len(errors) + len(results)} input(s) unreadable (listed above); "
            f"the other {len(results)} assessed; exit code {EXIT_SOME_UNREADABLE}"
        )
        return EXIT_SOME_UNREADABLE
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
