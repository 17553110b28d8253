"""Tables over a folder of sweep episode records (``python -m hybridorbit.tables``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from hybridorbit.tables import main, paired_tests, read_records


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
