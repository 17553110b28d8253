"""docs/CONJUNCTION.md's table of the shared CDMs flown closed loop is the one
``benchmarks/fly_cdms.py`` renders from ``benchmarks/fly_cdms.csv`` (never pasted by hand)."""

from __future__ import annotations

from pathlib import Path

from hybridorbit.experiments.cdm_flights import BEGIN, COLUMNS, END, markdown_block, read_csv

REPO = Path(__file__).resolve().parents[1]
COMMAND = "python benchmarks/fly_cdms.py --policies traditional hybrid --out runs/fly_cdms"


def test_doc_table_is_rendered_from_the_csv() -> None:
    text = (REPO / "docs" / "CONJUNCTION.md").read_text()
    start, stop = text.find(BEGIN), text.find(END)
    assert 0 <= start < stop, "docs/CONJUNCTION.md has no fly_cdms block"
    rows = read_csv(REPO / "benchmarks" / "fly_cdms.csv")
    assert rows and tuple(rows[0]) == COLUMNS
    assert text[start : stop + len(END) + 1] == markdown_block(rows, COMMAND)
    # Every shared CDM (27) with both policies.
    assert len({r["cdm"] for r in rows}) == 27
    assert {r["policy"] for r in rows} == {"traditional", "hybrid"}
