"""The README's headline table and ``benchmarks/closed_loop_summary.csv`` hold the same numbers,
and both are what ``python -m hybridorbit.tables --summary-csv --headline-md`` writes.

The committed pair is checked against each other: every method, filter, n, success rate,
Wilson interval, Delta-v, ratio to the floor, decision time and keep-out count. The engine is
checked on synthetic episode records, so the test needs no ``runs/`` folder (CI has none).
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from hybridorbit.cli.tables import main
from hybridorbit.experiments.tables import (
    HEADLINE_BEGIN,
    HEADLINE_COLUMNS,
    HEADLINE_END,
    HEADLINE_SETS,
    mcnemar_exact,
    splice_block,
)

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
CSV = REPO / "benchmarks" / "closed_loop_summary.csv"

PREFIXES = [prefix for prefix, *_ in HEADLINE_SETS]
_SUCCESS = re.compile(r"^(?P<p>[0-9.]+) \[(?P<lo>[0-9.]+), (?P<hi>[0-9.]+)\]$")
_DV = re.compile(r"^(?P<mean>[0-9.]+) \+- (?P<std>[0-9.]+) \((?P<ratio>[0-9.]+)\)$")


def _block(text: str) -> str:
    start, end = text.find(HEADLINE_BEGIN), text.find(HEADLINE_END)
    assert 0 <= start < end, "README.md has no headline block"
    return text[start:end]


def parse_headline(text: str) -> list[dict]:
    """The headline table of a Markdown text (the README's block) as rows keyed like the CSV,
    every number as a float (None where the cell is "-")."""
    lines = [x for x in _block(text).splitlines() if x.startswith("| ")]
    head = next(i for i, x in enumerate(lines) if x.startswith("| method | filter | n |"))
    rows = []
    for line in lines[head + 1 :]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 6 + len(PREFIXES):
            break  # the next table (the paired tests)
        method, flt, n_cell, *rest = cells
        success_cells, (dv, p50, keepout) = rest[: len(PREFIXES)], rest[len(PREFIXES) :]
        ns = n_cell.split(" / ") if "/" in n_cell else None
        row: dict = {"method": method, "filter": flt}
        for i, (prefix, cell) in enumerate(zip(PREFIXES, success_cells, strict=True)):
            if cell == "-":
                row.update({f"{prefix}_{f}": None for f in ("n", "success", "ci_low", "ci_high")})
                continue
            m = _SUCCESS.match(cell)
            assert m, f"{method}: success cell {cell!r}"
            row[f"{prefix}_n"] = float(ns[i] if ns else n_cell)
            row[f"{prefix}_success"] = float(m["p"])
            row[f"{prefix}_ci_low"] = float(m["lo"])
            row[f"{prefix}_ci_high"] = float(m["hi"])
        if dv == "-":
            row.update(dict.fromkeys(("dv_test_mean_m_s", "dv_test_std_m_s", "dv_test_over_floor")))
        else:
            m = _DV.match(dv)
            assert m, f"{method}: Delta-v cell {dv!r}"
            row["dv_test_mean_m_s"] = float(m["mean"])
            row["dv_test_std_m_s"] = float(m["std"])
            row["dv_test_over_floor"] = float(m["ratio"])
        row["decision_p50_ms"] = None if p50 == "-" else float(p50)
        row["keepout_test"] = None if keepout == "-" else float(keepout)
        rows.append(row)
    assert rows, "the headline table has no rows"
    return rows


def parse_csv(text: str) -> list[dict]:
    """The headline CSV as rows, every number as a float (None where the cell is empty)."""
    reader = csv.DictReader(text.splitlines())
    assert reader.fieldnames == HEADLINE_COLUMNS
    return [
        {
            k: (v if k in ("method", "filter") else (float(v) if v != "" else None))
            for k, v in r.items()
        }
        for r in reader
    ]


def _assert_same(readme_rows: list[dict], csv_rows: list[dict]) -> None:
    assert [(r["method"], r["filter"]) for r in readme_rows] == [
        (r["method"], r["filter"]) for r in csv_rows
    ]
    for md, cs in zip(readme_rows, csv_rows, strict=True):
        for key in HEADLINE_COLUMNS:
            assert md[key] == cs[key], (
                f"{md['method']} ({md['filter']}): {key} README {md[key]} != CSV {cs[key]}"
            )


def test_readme_headline_table_equals_the_committed_csv() -> None:
    text = README.read_text()
    readme_rows = parse_headline(text)
    csv_rows = parse_csv(CSV.read_text())
    _assert_same(readme_rows, csv_rows)
    # Both came from one command: the block names it, and the CSV is its --summary-csv.
    assert "--summary-csv benchmarks/closed_loop_summary.csv" in _block(text)
    # The shipped learned controllers and the classic reference are in both.
    methods = {r["method"] for r in csv_rows}
    assert {"hybrid", "hybrid_zero", "sac", "sb3_sac", "traditional"} <= methods
    for row in csv_rows:
        for prefix in PREFIXES:
            if row[f"{prefix}_success"] is not None:
                assert (
                    row[f"{prefix}_ci_low"] <= row[f"{prefix}_success"] <= row[f"{prefix}_ci_high"]
                )


def _record(method: str, scenario: str, noise: float, index: int, success: bool, dv: float) -> dict:
    return {
        "job": {
            "method": method,
            "scenario": scenario,
            "index": index,
            "filter_on": method != "coast",
            "noise_scale": noise,
            "knobs": [],
            "seed": 0,
        },
        "success": success,
        "transfer_done": True,
        "keepout_violations": 2 if method == "coast" and index == 0 else 0,
        "reason": "complete",
        "left_corridor": not success,
        "dv_total_m_s": dv,
        "dv_lower_bound_m_s": 50.0 + index,
        "e_pos_m": 1.0,
        "e_vel_m_s": 0.1,
        "decision_p50_ms": 1.0 + 0.1 * index,
        "decision_p99_ms": 2.0,
        "filter_interventions": 0,
        "filter_relaxations": 0,
    }


def _synthetic(folder: Path) -> list[dict]:
    rng = np.random.default_rng(3)
    recs = []
    plan = {  # method -> the headline sets it flies (hybrid_zero skips 8x noise)
        "hybrid": PREFIXES,
        "hybrid_zero": PREFIXES[:3],
        "coast": PREFIXES[:1],
    }
    for method, prefixes in plan.items():
        for prefix, scenario, noise, _ in HEADLINE_SETS:
            if prefix not in prefixes:
                continue
            n = 5 if prefix == "new_threat" else 8
            for i in range(n):
                ok = method != "coast" and bool(rng.random() < 0.7)
                recs.append(_record(method, scenario, noise, i, ok, float(rng.uniform(55, 95))))
    for k, rec in enumerate(recs):
        path = folder / "episodes" / f"{k:04d}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rec))
    return recs


def _wilson(k: int, n: int) -> tuple[float, float]:
    z = stats.norm.ppf(0.975)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def test_readme_and_csv_as_the_tables_engine_writes_them(tmp_path: Path) -> None:
    recs = _synthetic(tmp_path / "run")
    readme = tmp_path / "README.md"
    before, after = "# title\n\nprose before\n\n", "\nprose after\n"
    readme.write_text(before + HEADLINE_BEGIN + "\nstale\n" + HEADLINE_END + "\n" + after)
    out_csv = tmp_path / "summary.csv"
    args = [str(tmp_path / "run"), "--summary-csv", str(out_csv), "--headline-md", str(readme)]
    assert main(args) == 0
    text = readme.read_text()
    # Only the marked block is replaced; the text around it is kept byte for byte.
    assert text.startswith(before + HEADLINE_BEGIN) and text.endswith(HEADLINE_END + "\n" + after)
    assert "stale" not in text and f"--summary-csv {out_csv}" in text
    readme_rows, csv_rows = parse_headline(text), parse_csv(out_csv.read_text())
    _assert_same(readme_rows, csv_rows)
    by_method = {r["method"]: r for r in csv_rows}
    assert list(by_method) == ["hybrid_zero", "hybrid", "coast"]  # HEADLINE_ORDER
    assert by_method["coast"]["filter"] == "off" and by_method["coast"]["keepout_test"] == 2
    assert by_method["hybrid_zero"]["test_noise8_success"] is None
    # Every number against a computation from the records themselves.
    for method, row in by_method.items():
        for prefix, scenario, noise, _ in HEADLINE_SETS:
            group = [
                r
                for r in recs
                if r["job"]["method"] == method
                and r["job"]["scenario"] == scenario
                and r["job"]["noise_scale"] == noise
            ]
            if not group:
                assert row[f"{prefix}_n"] is None
                continue
            k, n = sum(r["success"] for r in group), len(group)
            lo, hi = _wilson(k, n)
            assert row[f"{prefix}_n"] == n
            assert row[f"{prefix}_success"] == round(k / n, 2)
            assert row[f"{prefix}_ci_low"] == pytest.approx(lo, abs=0.005 + 1e-9)
            assert row[f"{prefix}_ci_high"] == pytest.approx(hi, abs=0.005 + 1e-9)
            if prefix == "test":
                dv = np.array([r["dv_total_m_s"] for r in group])
                ratio = np.mean([r["dv_total_m_s"] / r["dv_lower_bound_m_s"] for r in group])
                p50 = np.median([r["decision_p50_ms"] for r in group])
                assert row["dv_test_mean_m_s"] == pytest.approx(dv.mean(), abs=0.05 + 1e-9)
                assert row["dv_test_std_m_s"] == pytest.approx(dv.std(ddof=1), abs=0.05 + 1e-9)
                assert row["dv_test_over_floor"] == pytest.approx(ratio, abs=0.005 + 1e-9)
                assert row["decision_p50_ms"] == pytest.approx(p50, abs=0.005 + 1e-9)
    # The paired success test is in the block.
    assert "| hybrid vs hybrid_zero |" in text
    # The committed CSV has the columns the engine writes.
    assert CSV.read_text().splitlines()[0] == ",".join(HEADLINE_COLUMNS)


def test_headline_md_without_markers_writes_the_block_alone(tmp_path: Path) -> None:
    _synthetic(tmp_path / "run")
    target = tmp_path / "headline.md"
    assert main([str(tmp_path / "run"), "--headline-md", str(target)]) == 0
    text = target.read_text()
    assert text.startswith(HEADLINE_BEGIN) and text.rstrip().endswith(HEADLINE_END)
    assert parse_headline(text)


def test_a_begin_marker_without_its_end_is_refused(tmp_path: Path) -> None:
    _synthetic(tmp_path / "run")
    target = tmp_path / "README.md"
    target.write_text("x\n" + HEADLINE_BEGIN + "\nno end\n")
    assert main([str(tmp_path / "run"), "--headline-md", str(target)]) == 2
    assert target.read_text() == "x\n" + HEADLINE_BEGIN + "\nno end\n"
    with pytest.raises(ValueError):
        splice_block("no markers", "block")


@pytest.mark.parametrize(("a_only", "b_only"), [(0, 0), (2, 0), (6, 1), (11, 1), (12, 0), (3, 3)])
def test_mcnemar_exact_is_the_two_sided_binomial_test(a_only: int, b_only: int) -> None:
    n = a_only + b_only
    expected = 1.0 if n == 0 else stats.binomtest(a_only, n, 0.5).pvalue
    assert mcnemar_exact(a_only, b_only) == pytest.approx(expected, rel=1e-12)


PAIRED_CSV = REPO / "benchmarks" / "closed_loop_paired.csv"


@pytest.mark.parametrize("reference", ["hybrid_zero", "traditional"])
def test_readme_mcnemar_rows_equal_the_committed_paired_csv(reference: str) -> None:
    """The README's hybrid-vs-hybrid_zero and hybrid-vs-traditional McNemar cells and the paired
    CSV (written by the same command from the same run) give the same discordant counts'
    p-value and success difference. A -200 set's rows fill its paper-sized set's column (the
    larger sample where a run holds both)."""
    from hybridorbit.mission.scenarios import base_set

    rows: dict[tuple, dict] = {}
    for r in csv.DictReader(PAIRED_CSV.open()):
        key = (r["method"], r["reference"], base_set(r["scenario"]), float(r["noise"]))
        if key not in rows or int(r["n_pairs"]) > int(rows[key]["n_pairs"]):
            rows[key] = r
    block = _block(README.read_text())
    (line,) = [ln for ln in block.splitlines() if ln.startswith(f"| hybrid vs {reference} |")]
    cells = [c.strip() for c in line.strip("|").split("|")[1:]]
    sets = [("test", 1.0), ("high-perturbation", 1.0), ("new-threat", 1.0), ("test", 8.0)]
    checked = 0
    for (scenario, noise), cell in zip(sets, cells, strict=True):
        m = re.fullmatch(r"(\d+) / (\d+) of (\d+), p = ([0-9.e-]+)", cell)
        assert m is not None, cell
        a_only, b_only, n, p = int(m[1]), int(m[2]), int(m[3]), float(m[4])
        row = rows[("hybrid", reference, scenario, noise)]
        assert int(row["n_pairs"]) == n
        assert float(row["p_success"]) == pytest.approx(p, rel=0.05)  # the README rounds to 2
        assert float(row["success_diff"]) == pytest.approx((a_only - b_only) / n)
        checked += 1
    assert checked == 4
