"""docs/HYBRID.md's ceiling table is the oracle run recorded in benchmarks/RESULTS.md.

The table copies four lines per set of `benchmarks/oracle_planner.py`'s output (recorded with
its commands in benchmarks/RESULTS.md, "The hybrid planner's ceiling"); this ties each copy to
that record, so one cannot change without the other.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETS = {
    ("test", 1): "test-200",
    ("high perturbation", 1): "high-perturbation-200",
    ("new-threat", 1): "new-threat-200",
    ("test", 8): "test-200",
}


def _record() -> dict[tuple[str, int], tuple[str, str, str, str]]:
    """(scenario, noise) -> (zero k/n, failures, saved, ceiling) from the recorded output."""
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    section = text[text.index("## The hybrid planner's ceiling") :]
    block = section[section.index("```") + 3 :]
    block = block[: block.index("```")]
    out = {}
    pattern = (
        r"(?P<set>[\w-]+): hybrid_zero (?P<zero>\d+/\d+) in \S+\n"
        r"(?P=set) at noise x(?P<noise>\d+).*?"
        r"missions the zero action fails: (?P<failed>\d+); "
        r"a non-zero constant saves (?P<saved>\d+)\n"
        r"\s*ceiling over the set: (?P<ceiling>[\d.]+ \[[\d.]+, [\d.]+\])"
    )
    for m in re.finditer(pattern, block, flags=re.S):
        assert (m["set"], int(m["noise"])) not in out
        out[(m["set"], int(m["noise"]))] = (m["zero"], m["failed"], m["saved"], m["ceiling"])
    return out


def test_hybrid_doc_ceiling_table_matches_the_recorded_run() -> None:
    record = _record()
    assert len(record) == len(SETS)
    text = (ROOT / "docs" / "HYBRID.md").read_text()
    rows = re.findall(
        r"^\| (?P<set>[\w -]+) \(x(?P<noise>\d+)\) \| (?P<zero>\d+) / (?P<n>\d+) \| "
        r"(?P<saved>\d+) of (?P<failed>\d+) \| (?P<ceiling>[\d.]+ \[[\d.]+, [\d.]+\]) \|$",
        text,
        flags=re.M,
    )
    assert len(rows) == len(SETS)
    for name, noise, zero, n, saved, failed, ceiling in rows:
        key = (SETS[(name, int(noise))], int(noise))
        assert record[key] == (f"{zero}/{n}", failed, saved, ceiling), (name, noise)
