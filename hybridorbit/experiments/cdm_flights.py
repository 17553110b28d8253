"""The shared CDMs flown closed loop (`benchmarks/fly_cdms.py`): one CSV row per flight and the
markdown block of docs/CONJUNCTION.md rendered from that CSV (never pasted by hand)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hybridorbit.experiments.tables import splice_block
from hybridorbit.io import atomic_write_text

__all__ = [
    "BEGIN",
    "COLUMNS",
    "END",
    "PC_GOAL",
    "flight_row",
    "markdown_block",
    "read_csv",
    "write_csv",
    "write_doc",
]

BEGIN = "<!-- fly_cdms:begin -->"
END = "<!-- fly_cdms:end -->"
COLUMNS = (
    "cdm",
    "policy",
    "method",
    "miss_cdm_m",
    "miss_flown_m",
    "pc_before",
    "pc_after",
    "dv_m_s",
)
PC_GOAL: float = 1e-4
"""The Pc the summary line counts flights below (the planner's trigger, `AvoidanceConfig`)."""


def flight_row(cdm: str, policy: str, episode: dict[str, Any]) -> dict[str, str]:
    """CSV row of one flight from its per-episode record (`metrics.json`'s ``per_episode``)."""
    c = episode["cdm"]
    return {
        "cdm": cdm,
        "policy": policy,
        "method": str(c["pc_method"]),
        "miss_cdm_m": repr(float(c["miss_cdm_m"])),
        "miss_flown_m": repr(float(c["miss_flown_m"])),
        "pc_before": repr(float(c["pc_before"])),
        "pc_after": repr(float(c["pc_after"])),
        "dv_m_s": repr(float(episode["dv_total_m_s"])),
    }


def write_csv(rows: Sequence[dict[str, str]], path: Path) -> Path:
    """Write the flights' rows (``COLUMNS``) at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return path


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a `write_csv` file."""
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def markdown_block(rows: Sequence[dict[str, str]], command: str) -> str:
    """The marked block: the summary line and one table row per flight."""
    pc_b = [float(r["pc_before"]) for r in rows]
    pc_a = [float(r["pc_after"]) for r in rows]
    below = sum(a < PC_GOAL for a in pc_a)
    lower = sum(a < b for a, b in zip(pc_a, pc_b, strict=True))
    same = sum(a == b for a, b in zip(pc_a, pc_b, strict=True))
    lines = [
        BEGIN,
        f"<!-- written by `{command}`; edit the flights or the engine, not this block -->",
        "",
        f"{len(rows)} flights: {below} leave the chosen method's Pc below {PC_GOAL:g}, "
        f"{lower} below its value before, {same} at it, "
        f"{len(rows) - lower - same} above it.",
        "",
        "| CDM | policy | method | miss CDM m | miss flown m | Pc before | Pc after | "
        "Delta-v m/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['cdm'][:31]} | {r['policy']} | {r['method']} | "
            f"{float(r['miss_cdm_m']):.0f} | {float(r['miss_flown_m']):.0f} | "
            f"{float(r['pc_before']):.3g} | {float(r['pc_after']):.3g} | "
            f"{float(r['dv_m_s']):.3f} |"
        )
    lines.append(END)
    return "\n".join(lines) + "\n"


def write_doc(rows: Sequence[dict[str, str]], path: Path, command: str) -> Path:
    """Splice `markdown_block` into ``path`` between ``BEGIN`` and ``END``."""
    return atomic_write_text(
        path, splice_block(path.read_text(), markdown_block(rows, command), BEGIN, END)
    )
