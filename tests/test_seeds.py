"""The across-seed report: Wilson intervals against scipy, the bootstrap's limits, the median."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from hybridorbit.cli.seeds import main
from hybridorbit.experiments.seeds import hierarchical_bootstrap, median_seed, read_seed, summarise


def _write(root: Path, scenario: str, run: str, success: list[bool], dv: list[float]) -> None:
    folder = root / scenario / run
    folder.mkdir(parents=True)
    episodes = [{"success": s, "dv_total_m_s": d} for s, d in zip(success, dv, strict=True)]
    (folder / "metrics.json").write_text(json.dumps({"per_episode": episodes}))


def _three_seeds(root: Path) -> None:
    for k, n_ok in enumerate((18, 14, 16)):
        success = [i < n_ok for i in range(20)]
        _write(root, "test", f"s{k}", success, [70.0 + k + i for i in range(20)])


def test_per_seed_interval_is_wilsons(tmp_path: Path) -> None:
    _three_seeds(tmp_path)
    report = summarise(tmp_path, {"sac": ["s0", "s1", "s2"]}, ["test"])
    row = report["groups"]["sac"]["per_seed"]["test"][0]
    ci = stats.binomtest(18, 20).proportion_ci(confidence_level=0.95, method="wilson")
    assert row["success"] == 0.9
    assert row["success_ci95"] == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_bootstrap_limits() -> None:
    rng = np.random.default_rng(0)
    # Every episode of every seed the same value: the interval is that value.
    assert hierarchical_bootstrap([np.ones(20)] * 3, rng, 500) == (1.0, 1.0)
    # Seeds at 0 and 1: the interval spans most of [0, 1] and holds the mean 0.5.
    lo, hi = hierarchical_bootstrap([np.zeros(20), np.ones(20)], rng, 2000)
    assert lo == 0.0 and hi == 1.0


def test_a_groups_intervals_do_not_depend_on_the_other_groups(tmp_path: Path) -> None:
    # One stream per interval: adding a group before another, or reordering, leaves that
    # group's intervals as they were (one shared stream shifted them with the group order).
    _three_seeds(tmp_path)
    for k, n_ok in enumerate((5, 9, 7)):
        _write(
            tmp_path, "test", f"b{k}", [i < n_ok for i in range(20)], [90.0 + i for i in range(20)]
        )
    alone = summarise(tmp_path, {"sac": ["s0", "s1", "s2"]}, ["test"])
    after = summarise(tmp_path, {"sb3": ["b0", "b1", "b2"], "sac": ["s0", "s1", "s2"]}, ["test"])
    assert alone["groups"]["sac"]["across_seeds"] == after["groups"]["sac"]["across_seeds"]
    # The report seed still drives the streams.
    other = summarise(tmp_path, {"sac": ["s0", "s1", "s2"]}, ["test"], seed=1)
    assert other["groups"]["sac"]["across_seeds"] != alone["groups"]["sac"]["across_seeds"]


def test_median_seed_is_the_middle_not_the_best(tmp_path: Path) -> None:
    _three_seeds(tmp_path)
    results = [read_seed(tmp_path, "test", f"s{k}") for k in range(3)]
    assert median_seed(results) == "s2"  # 18, 14, 16 successes: the middle is 16


def test_cli_writes_markdown_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _three_seeds(tmp_path)
    out = tmp_path / "seeds.md"
    assert main(["--root", str(tmp_path), "--group", "sac=s0,s1,s2", "--out", str(out)]) == 0
    text = out.read_text()
    assert "s2 (median seed)" in text and "across 3 seeds" in text
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["groups"]["sac"]["across_seeds"]["test"]["success_mean"] == pytest.approx(0.8)


def test_cli_refuses_bad_input_before_writing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "seeds.md"
    assert main(["--root", str(tmp_path), "--group", "sac", "--out", str(out)]) == 2
    assert "--group" in capsys.readouterr().err
    assert main(["--root", str(tmp_path), "--group", "sac=s9", "--out", str(out)]) == 2
    assert "metrics.json" in capsys.readouterr().err
    assert not out.exists()


def test_missed_transfers_counted_by_their_binding_element(tmp_path: Path) -> None:
    folder = tmp_path / "test" / "s0"
    folder.mkdir(parents=True)

    def episode(done: bool, ratios: list[float]) -> dict:
        binding = "aei"[int(np.argmax(ratios))]
        closest = {"worst_ratio": max(ratios), "ratios": ratios, "binding": binding}
        return {"success": done, "dv_total_m_s": 100.0, "transfer_done": done,
                "transfer_closest": [closest]}  # fmt: skip

    episodes = [episode(True, [0.9, 1.0, 0.2]), episode(False, [0.5, 4.0, 1.0])]
    episodes += [episode(False, [2.0, 3.0, 1.0]), episode(False, [6.0, 1.0, 2.0])]
    (folder / "metrics.json").write_text(json.dumps({"per_episode": episodes}))
    out = tmp_path / "seeds.md"
    assert main(["--root", str(tmp_path), "--group", "sac=s0", "--out", str(out)]) == 0
    row = json.loads(out.with_suffix(".json").read_text())["groups"]["sac"]["per_seed"]["test"][0]
    # Three missed, worst errors 4, 3, 6 (median 4): e binds twice, a once; the reached one is
    # not counted.
    missed = row["missed_transfers"]
    assert missed == {"missed": 3, "median_worst_ratio": 4.0, "binding": {"a": 1, "e": 2, "i": 0}}
    assert "| sac | s0 | test | 3 | 4.0 | 1 / 2 / 0 |" in out.read_text()
    # Where the record carries the env's own flag, it decides: in a two-transfer episode with one
    # reached (read 1.05 before the step that reached it) only the other one is missed.
    reached = {"worst_ratio": 1.05, "ratios": [1.05, 0.2, 0.1], "binding": "a", "reached": True}
    missed_one = {"worst_ratio": 5.0, "ratios": [0.1, 5.0, 0.1], "binding": "e", "reached": False}
    two = {"success": False, "dv_total_m_s": 100.0, "transfer_done": False,
           "transfer_closest": [reached, missed_one]}  # fmt: skip
    (folder / "metrics.json").write_text(json.dumps({"per_episode": [two]}))
    missed_two = read_seed(tmp_path, "test", "s0").missed_transfers
    assert missed_two == [missed_one]
    # Results without the record (older runs) give no missed-transfer row rather than a guess.
    _three_seeds(tmp_path / "old")
    report = summarise(tmp_path / "old", {"sac": ["s0"]}, ["test"])
    assert report["groups"]["sac"]["per_seed"]["test"][0]["missed_transfers"] is None


def test_include_copies_an_earlier_reports_groups_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The earlier report's runs are gone by the time the new group is flown: its rows must come
    # back exactly as computed, beside the new group, and a mismatched report is refused.
    _three_seeds(tmp_path)
    earlier = tmp_path / "earlier.md"
    assert main(["--root", str(tmp_path), "--group", "sac=s0,s1,s2", "--out", str(earlier)]) == 0
    for k in range(3):
        (tmp_path / "test" / f"s{k}" / "metrics.json").unlink()
        _write(tmp_path, "test", f"b{k}", [i < 5 + k for i in range(20)], [90.0] * 20)
    out = tmp_path / "both.md"
    argv = ["--root", str(tmp_path), "--group", "sb3=b0,b1,b2", "--out", str(out)]
    assert main([*argv, "--include", str(earlier.with_suffix(".json"))]) == 0
    before = json.loads(earlier.with_suffix(".json").read_text())["groups"]["sac"]
    both = json.loads(out.with_suffix(".json").read_text())["groups"]
    assert list(both) == ["sb3", "sac"]
    assert both["sac"]["across_seeds"] == before["across_seeds"]
    assert both["sac"]["per_seed"] == before["per_seed"]
    assert both["sb3"]["across_seeds"]["test"]["success_mean"] == pytest.approx(0.30)
    assert "earlier.json" in out.read_text()
    capsys.readouterr()
    out.unlink()
    for k in range(3):
        _write(tmp_path, "new-threat", f"b{k}", [True] * 20, [90.0] * 20)
    earlier_json = str(earlier.with_suffix(".json"))
    refused = [
        ([*argv, "--include", str(tmp_path / "none.json")], "no such file"),
        ([*argv, "--include", earlier_json, "--scenarios", "test", "new-threat"], "differ from"),
        ([*argv, "--include", earlier_json, "--group", "sac=b0"], "already in the report"),
    ]
    for command, words in refused:
        assert main(command) == 2
        err = capsys.readouterr().err
        assert "--include" in err and words in err
        assert not out.exists()


def test_delta_v_against_each_episodes_floor(tmp_path: Path) -> None:
    # Delta-v = 1.5 x floor on every episode: the ratio is 1.5 and the excess's spread is half
    # the floors' spread, whatever the floors; the Delta-v spread is 1.5 times theirs.
    folder = tmp_path / "test" / "s0"
    folder.mkdir(parents=True)
    floors = [50.0, 60.0, 80.0, 70.0]
    episodes = [{"success": True, "dv_total_m_s": 1.5 * f, "dv_lower_bound_m_s": f} for f in floors]
    (folder / "metrics.json").write_text(json.dumps({"per_episode": episodes}))
    out = tmp_path / "seeds.md"
    assert main(["--root", str(tmp_path), "--group", "sac=s0", "--out", str(out)]) == 0
    row = json.loads(out.with_suffix(".json").read_text())["groups"]["sac"]["per_seed"]["test"][0]
    sigma_f = float(np.std(floors, ddof=1))  # 12.91
    assert row["dv_against_floor"] == pytest.approx(
        {"dv_ratio_mean": 1.5, "dv_excess_std_m_s": 0.5 * sigma_f, "floor_std_m_s": sigma_f}
    )
    assert row["dv_std_m_s"] == pytest.approx(1.5 * sigma_f)
    assert "| sac | s0 | test | 1.50 | 19.4 | 6.5 | 12.9 |" in out.read_text()
    # Episodes without their floor (older results): no row rather than a guess.
    _three_seeds(tmp_path / "old")
    report = summarise(tmp_path / "old", {"sac": ["s0"]}, ["test"])
    assert report["groups"]["sac"]["per_seed"]["test"][0]["dv_against_floor"] is None


def test_delta_v_by_thrust_axis_is_the_mean_per_sequence(tmp_path: Path) -> None:
    folder = tmp_path / "test" / "s0"
    folder.mkdir(parents=True)
    episodes = [
        {"success": True, "dv_total_m_s": 60.0, "dv_commanded_rtn_m_s": [2.0, 40.0, 20.0],
         "dv_commanded_rtn_transfer_m_s": [1.0, 30.0, 20.0]},
        {"success": False, "dv_total_m_s": 90.0, "dv_commanded_rtn_m_s": [40.0, 50.0, 30.0],
         "dv_commanded_rtn_transfer_m_s": [35.0, 40.0, 30.0]},
    ]  # fmt: skip
    (folder / "metrics.json").write_text(json.dumps({"per_episode": episodes}))
    out = tmp_path / "seeds.md"
    assert main(["--root", str(tmp_path), "--group", "sac=s0", "--out", str(out)]) == 0
    assert "| sac | s0 | test | 21.0 / 45.0 / 25.0 | 18.0 / 35.0 / 25.0 |" in out.read_text()
    # Episodes without the record (older results): no row.
    _three_seeds(tmp_path / "old")
    report = summarise(tmp_path / "old", {"sac": ["s0"]}, ["test"])
    assert report["groups"]["sac"]["per_seed"]["test"][0]["dv_commanded_rtn"] is None


def test_training_table_says_when_best_pt_was_taken(tmp_path: Path) -> None:
    # A fine-tune whose first validation (the parent's weights, 4 updates in) was never beaten:
    # the table must show it, where a summary without "best" (older runs, SB3) shows "-".
    _three_seeds(tmp_path)
    train = tmp_path / "train"
    for run, best in (("s0", {"step": 20000.0, "updates": 4.0}), ("s1", None), ("s2", {})):
        (train / run).mkdir(parents=True)
        summary = {"wall_s": 1500.0, "steps": 160000, "updates": 35000}
        if best is not None:
            summary["best"] = best
        (train / run / "summary.json").write_text(json.dumps(summary))
    out = tmp_path / "seeds.md"
    argv = ["--root", str(tmp_path), "--train-root", str(train), "--group", "sac=s0,s1,s2"]
    assert main([*argv, "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    rows = {line.split(" | ")[1]: line for line in lines if "160,000" in line}
    assert rows["s0"].endswith("| 20,000 / 4 |"), rows["s0"]
    assert rows["s1"].endswith("| - |") and rows["s2"].endswith("| - |")
