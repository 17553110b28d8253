"""Tables over a folder of sweep episode records (``python -m hybridorbit.tables``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from hybridorbit.cli.tables import main
from hybridorbit.experiments.tables import paired_tests, read_records


def _record(method: str, index: int, dv: float, success: bool) -> dict:
    return {
        "job": {
            "method": method,
            "scenario": "test",
            "index": index,
            "filter_on": True,
            "noise_scale": 1.0,
            "knobs": [],
            "seed": 0,
        },
        "success": success,
        "transfer_done": True,
        "keepout_violations": 0,
        "reason": "complete",
        "left_corridor": not success,
        "dv_total_m_s": dv,
        "dv_lower_bound_m_s": 50.0,
        "e_pos_m": 1.0,
        "e_vel_m_s": 0.1,
        "decision_p50_ms": 1.0,
        "decision_p99_ms": 2.0,
        "filter_interventions": 0,
        "filter_relaxations": 0,
    }


def _write(folder: Path, recs: list[dict]) -> None:
    for rec in recs:
        job = rec["job"]
        path = folder / "episodes" / job["method"] / f"ep{job['index']:03d}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rec))


def test_tables_over_a_folder_with_paired_tests_for_the_hybrid(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    base = rng.uniform(60, 90, size=8)
    hybrid = base - rng.uniform(0.5, 2.0, size=8)
    recs = [_record("traditional", i, float(d), True) for i, d in enumerate(base)]
    recs += [_record("hybrid", i, float(d), i != 3) for i, d in enumerate(hybrid)]
    _write(tmp_path, recs)
    (tmp_path / "episodes" / "hybrid" / "broken.json").write_text("{")  # an interrupted write
    assert len(read_records(tmp_path)) == 16
    assert main([str(tmp_path)]) == 0
    text = (tmp_path / "tables.md").read_text()
    assert "| hybrid | on | 8 | 0.875 |" in text
    (test,) = paired_tests(read_records(tmp_path), reference="hybrid")
    expected = stats.ttest_rel(hybrid, base, alternative="less")
    assert test["b"] == "traditional"
    assert test["p_one_tailed"] == pytest.approx(expected.pvalue, rel=1e-9)
    assert "| test | on | 1 | nominal | hybrid | traditional | 8 |" in text


def test_empty_folder_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path)]) == 2
    assert "episodes" in capsys.readouterr().err


@pytest.mark.parametrize(("n_a", "n_b", "stated"), [(3, 3, "n = 3 "), (2, 5, "n = 2 to 5 ")])
def test_table_headings_state_the_real_number_of_episodes(
    tmp_path: Path, n_a: int, n_b: int, stated: str
) -> None:
    recs = [_record("traditional", i, 70.0 + i, True) for i in range(n_a)]
    recs += [_record("hybrid", i, 60.0 + 0.5 * i * i, True) for i in range(n_b)]
    gen = [dict(r, job=dict(r["job"], scenario="new-threat")) for r in recs]
    _write(tmp_path, recs)
    for rec in gen:
        path = tmp_path / "episodes" / "gen" / rec["job"]["method"] / f"{rec['job']['index']}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rec))
    assert main([str(tmp_path)]) == 0
    headings = [x for x in (tmp_path / "tables.md").read_text().splitlines() if x.startswith("#")]
    table1 = next(h for h in headings if h.startswith("## Table 1"))
    table2 = next(h for h in headings if h.startswith("## Table 2"))
    assert stated in table1 and stated in table2, headings
    # The paper's own 20 sequences are named only as the paper's row.
    assert "(20 sequences)" not in table1 and "paper" in table1


def test_tables_go_into_the_named_block_and_a_bad_name_writes_nothing(tmp_path: Path) -> None:
    recs = [_record("traditional", i, 60.0 + i, True) for i in range(4)]
    _write(tmp_path / "run", recs)
    doc = tmp_path / "RESULTS.md"
    doc.write_text("intro\n<!-- sets200:begin -->\nold\n<!-- sets200:end -->\noutro\n")
    args = [str(tmp_path / "run"), "--tables-md", str(doc), "--block", "sets200"]
    assert main(args) == 0
    text = doc.read_text()
    assert text.startswith("intro\n<!-- sets200:begin -->") and text.endswith("outro\n")
    assert "old" not in text and "| traditional | on | 4 |" in text
    assert "--block sets200" in text  # the block names the command that wrote it
    before = sorted(p.name for p in (tmp_path / "run").iterdir())
    assert main([str(tmp_path / "run"), "--tables-md", str(doc), "--block", "a b"]) == 2
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == before


def test_paired_csv_against_scipy(tmp_path: Path) -> None:
    """Every method against traditional and hybrid against hybrid_zero: the success difference
    with scipy's exact binomial test of the discordant pairs, the Delta-v difference with
    scipy's Wilcoxon signed-rank test."""
    import csv

    rng = np.random.default_rng(3)
    n = 30
    base = rng.uniform(60, 90, size=n)
    ok = {
        "traditional": rng.random(n) < 0.8,
        "hybrid": rng.random(n) < 0.9,
        "hybrid_zero": rng.random(n) < 0.7,
    }
    dv = {"traditional": base, "hybrid": base - rng.uniform(-1, 2, n), "hybrid_zero": base + 0.5}
    recs = [_record(m, i, float(dv[m][i]), bool(ok[m][i])) for m in ok for i in range(n)]
    _write(tmp_path / "run", recs)
    out = tmp_path / "paired.csv"
    assert main([str(tmp_path / "run"), "--paired-csv", str(out)]) == 0
    rows = {(r["method"], r["reference"]): r for r in csv.DictReader(out.open())}
    assert set(rows) == {
        ("hybrid", "traditional"),
        ("hybrid_zero", "traditional"),
        ("hybrid", "hybrid_zero"),
    }
    for (a, b), row in rows.items():
        a_only = int(np.sum(ok[a] & ~ok[b]))
        b_only = int(np.sum(ok[b] & ~ok[a]))
        p_success = stats.binomtest(a_only, a_only + b_only, 0.5).pvalue
        assert float(row["p_success"]) == pytest.approx(p_success, rel=1e-5)
        assert float(row["success_diff"]) == pytest.approx((ok[a].sum() - ok[b].sum()) / n)
        assert float(row["dv_diff_m_s"]) == pytest.approx(np.mean(dv[a] - dv[b]), rel=1e-5)
        assert float(row["p_dv"]) == pytest.approx(stats.wilcoxon(dv[a], dv[b]).pvalue, rel=1e-5)
        assert int(row["n_pairs"]) == n


def test_failure_table_counts_each_broken_objective(tmp_path: Path) -> None:
    from hybridorbit.experiments.tables import failure_rows

    recs = [_record("classic", i, 70.0, True) for i in range(5)]
    corridor = _record("classic", 5, 70.0, False)  # _record: a failure leaves the corridor
    keep_out = _record("classic", 6, 70.0, False) | {"keepout_violations": 2}
    keep_out["left_corridor"] = False
    late = _record("classic", 7, 70.0, False) | {
        "transfer_done": False,
        "reason": "deadline_missed",
    }
    late["left_corridor"] = False
    recs += [corridor, keep_out, late]
    (row,) = failure_rows(recs)
    assert (row["n"], row["failed"]) == (8, 3)
    assert (row["corridor"], row["keep_out"], row["transfer"], row["bad_end"]) == (1, 1, 1, 1)
    assert row["thrust_limits"] == 0
    _write(tmp_path, recs)
    assert main([str(tmp_path)]) == 0
    assert "Failed episodes by broken objective" in (tmp_path / "tables.md").read_text()


def test_a_200_sequence_set_fills_its_paper_sized_sets_headline_column() -> None:
    """test-200 episodes land in the headline's "test" column; with test's 20 beside them in
    one folder, the larger sample is the row's (n counted from the records, not the names)."""
    from hybridorbit.experiments.tables import headline_rows, summary_rows

    recs = []
    for scenario, n in (("test", 20), ("test-200", 200)):
        for i in range(n):
            rec = _record("traditional", i, 70.0, success=i % 10 != 0)
            rec["job"]["scenario"] = scenario
            recs.append(rec)
    (row,) = headline_rows(summary_rows(recs))
    assert row["test_n"] == "200"
    assert row["test_success"] == "0.90"
    # Wilson 95 % interval of 180 / 200 (Wilson 1927), from scipy's binomtest
    ci = stats.binomtest(180, 200).proportion_ci(0.95, method="wilson")
    assert (row["test_ci_low"], row["test_ci_high"]) == (f"{ci.low:.2f}", f"{ci.high:.2f}")


def test_first_break_rows_count_the_first_objective_and_its_cause() -> None:
    from hybridorbit.experiments.tables import first_break_rows

    def broke(objective: str, element: str | None, cause: str, source: str, axis: str) -> dict:
        burn = {"source": source, "axis": axis, "dv_m_s": 1.0}
        first = {"objective": objective, "element": element, "cause": cause, "burn": burn}
        return {"times": {objective: 100.0}, "first": first}

    recs = [_record("a", i, 10.0, i > 3) for i in range(6)]
    recs[0]["first_break"] = broke("corridor", "a", "burn", "avoid", "T")
    recs[1]["first_break"] = broke("corridor", "a", "burn", "avoid", "T")
    recs[2]["first_break"] = broke("corridor", "i", "burn", "filter", "N")
    recs[3]["first_break"] = {"times": {}, "first": None}  # flew clean when re-flown
    recs[4]["first_break"] = {"times": {}, "first": None}  # a success: not counted
    (row,) = first_break_rows(recs)
    assert (row["failed"], row["recorded"], row["corridor"], row["not_reproduced"]) == (4, 4, 3, 1)
    assert row["causes"] == "corridor/a burn avoid T 2; corridor/i burn filter N 1"
    # Records flown before the break record existed make no row.
    assert first_break_rows([_record("a", 0, 10.0, False)]) == []
