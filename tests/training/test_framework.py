"""The training framework's shared pieces, from outside: the best-keeper, the cadence, the run
folder (atomic checkpoints, the resume compatibility check, the run record), the CSV logs'
recent statistics and the policy card. Every learner (SAC/DDPG, the hybrid's planner, SB3)
goes through them, so their contracts are tested once here."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from hybridorbit.training.best_keeper import BestKeeper, validation_score
from hybridorbit.training.cadence import Cadence, next_multiple
from hybridorbit.training.csv_log import RECENT_EPISODES, CsvLog, RecentEpisodes
from hybridorbit.training.export import write_card
from hybridorbit.training.run_folder import (
    RunFolder,
    check_resume_compatible,
    run_commands,
    run_record,
)


# -- the best-keeper ------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_best_keeper_keeps_the_argmax_of_the_score(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # Coarse successes and stages make ties; the earliest of equal scores must stay.
    stages = rng.integers(1, 4, 60)
    successes = rng.integers(0, 5, 60) / 4
    dvs = rng.choice([50.0, 80.0, 120.0], 60)
    scores = [
        validation_score(int(s), float(p), float(d))
        for s, p, d in zip(stages, successes, dvs, strict=True)
    ]
    keeper, saved = BestKeeper(), []
    for k, score in enumerate(scores):
        keeper.offer(score, {"k": float(k)}, lambda k=k: saved.append(k))
    best = int(np.argmax(scores))  # argmax: the first of equal maxima
    assert saved[-1] == best and keeper.validation == {"k": float(best)}
    assert keeper.score == max(scores)
    # Each save beat every score before it: the saved indices are the running maxima.
    running = [k for k in range(len(scores)) if scores[k] > max(scores[:k], default=-math.inf)]
    assert saved == running


def test_best_keeper_orders_stage_then_success_then_lower_dv() -> None:
    assert validation_score(2, 0.0, 0.0) > validation_score(1, 1.0, 0.0)
    assert validation_score(2, 0.25, 300.0) > validation_score(2, 0.0, 0.0)
    assert validation_score(2, 0.5, 90.0) > validation_score(2, 0.5, 110.0)


def test_best_keeper_refuses_nan_and_survives_a_checkpoint() -> None:
    keeper = BestKeeper()
    assert not keeper.offer(math.nan, {}, lambda: pytest.fail("NaN saved"))
    assert keeper.offer(validation_score(1, 0.5, 100.0), {"success": 0.5}, lambda: None)
    restored = BestKeeper.from_state(json.loads(json.dumps(keeper.state_dict())))
    assert restored.score == keeper.score and restored.validation == keeper.validation
    assert not restored.offer(keeper.score, {}, lambda: pytest.fail("a tie replaced the best"))
    assert BestKeeper.from_state({}).score == -math.inf  # a checkpoint before any validation


# -- the cadence ----------------------------------------------------------------------------
@pytest.mark.parametrize("period, split", [(7, 0), (7, 20), (7, 21), (100, 1), (1, 13)])
def test_cadence_fires_at_every_multiple_once_across_a_resume(period: int, split: int) -> None:
    total = 250
    fired = []
    first = Cadence(period)
    fired += [n for n in range(1, split + 1) if first.due(n)]
    resumed = Cadence(period, start=split)  # a new session from the checkpoint's count
    fired += [n for n in range(split + 1, total + 1) if resumed.due(n)]
    assert fired == list(range(period, total + 1, period))


def test_cadence_with_vector_steps_fires_once_per_crossing() -> None:
    cadence, fired, count = Cadence(10), [], 0
    for step in (4, 4, 4, 16, 1, 30):  # 4, 8, 12, 28, 29, 59
        count += step
        if cadence.due(count):
            fired.append(count)
    assert fired == [12, 28, 59]  # 28 crossed 20: one event; 59 crossed 30, 40, 50: one
    assert next_multiple(59, 10) == 60 and next_multiple(60, 10) == 70
    with pytest.raises(ValueError, match="period"):
        Cadence(0)


# -- the run folder -------------------------------------------------------------------------
def test_an_interrupted_checkpoint_write_leaves_the_previous_checkpoint(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run", marker="checkpoint.pt")
    folder.claim()
    folder.write_checkpoint("checkpoint.pt", lambda f: f.write(b"step 100"))

    def killed(f) -> None:  # type: ignore[no-untyped-def]
        f.write(b"step 2")
        raise KeyboardInterrupt  # the run is stopped in the middle of the write

    with pytest.raises(KeyboardInterrupt):
        folder.write_checkpoint("checkpoint.pt", killed)
    assert (folder.path / "checkpoint.pt").read_bytes() == b"step 100"
    assert sorted(p.name for p in folder.path.iterdir()) == ["checkpoint.pt"]  # no temp file


def test_a_resume_that_changes_a_trajectory_field_is_refused_naming_it() -> None:
    stored = {"seed": 1, "tracker": "lqr", "episodes": 100}
    check_resume_compatible(stored, {"episodes": 300, "seed": 1}, resumable={"episodes"})
    with pytest.raises(ValueError, match=r"^--resume cannot change seed, tracker \(trajectory"):
        check_resume_compatible(stored, {"tracker": "smc", "seed": 2}, resumable={"episodes"})


def test_the_folder_refuses_a_second_run_and_a_resume_without_its_files(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run", marker="last.pt")
    folder.check(resume=False)  # nothing there yet, nothing written
    assert not folder.path.exists()
    with pytest.raises(ValueError, match=r"--resume: .* lacks last.pt, config.json$"):
        folder.check(resume=True, needs=("last.pt", "config.json"))
    folder.claim()
    (folder.path / "last.pt").write_bytes(b"")
    with pytest.raises(ValueError, match="already holds a run"):
        folder.check(resume=False)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="not a folder"):
        RunFolder(tmp_path / "file", marker="last.pt").check(resume=False)


def test_the_run_record_keeps_the_first_command_and_every_resume(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path, marker="checkpoint.pt")
    folder.write_record({"train": {"seed": 3}}, "train --seed 3", resume=False)
    folder.write_record({"train": {"seed": 3}}, "train --resume", resume=True)
    folder.write_record({"train": {"seed": 3}}, "train --resume --total-steps 9", resume=True)
    record = folder.read_json("config.json")
    assert record["train"] == {"seed": 3} and record["command"] == "train --resume --total-steps 9"
    assert [h["command"] for h in record["resume_history"]] == ["train --seed 3", "train --resume"]
    commands = run_commands(record)
    assert commands["train_command"] == "train --seed 3"
    assert commands["resume_commands"] == ["train --seed 3", "train --resume"]
    assert run_record({}, "x", None)["command"] == "x"


def test_truncate_logs_drops_the_rows_after_the_checkpoint(tmp_path: Path) -> None:
    log = CsvLog(tmp_path / "episodes.csv", ("step", "v"))
    for step in (10, 20, 30, 40):
        log.write({"step": step, "v": 0.5})
    log.close()
    RunFolder(tmp_path, marker="checkpoint.pt").truncate_logs(25, ["episodes.csv", "absent.csv"])
    assert (tmp_path / "episodes.csv").read_text().splitlines() == ["step,v", "10,0.5", "20,0.5"]


def test_a_log_reopened_by_a_wider_version_keeps_its_own_header(tmp_path: Path) -> None:
    """A run started before a column existed is resumed by code that logs it: the rows stay
    aligned with the file's header (the new column is dropped), read back by csv.DictReader."""
    path = tmp_path / "episodes.csv"
    old = CsvLog(path, ("step", "v"))
    old.write({"step": 1, "v": 0.5})
    old.close()
    wider = CsvLog(path, ("step", "new", "v"))
    wider.write({"step": 2, "new": 7, "v": 0.25})
    wider.close()
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows == [{"step": "1", "v": "0.5"}, {"step": "2", "v": "0.25"}]


# -- the logs' statistics and the policy card -----------------------------------------------
def test_recent_episodes_average_the_last_episodes() -> None:
    recent = RecentEpisodes()
    assert all(math.isnan(v) for v in recent.stats().values())
    for k in range(RECENT_EPISODES + 10):
        recent.add(float(k), k % 2, 100.0)
    kept = range(10, RECENT_EPISODES + 10)
    assert recent.stats() == {
        "ret_recent": float(np.mean(kept)),
        "succ_recent": 0.5,
        "dv_recent": 100.0,
    }


def test_the_card_names_the_shipped_file_by_size_and_hash(tmp_path: Path) -> None:
    dst = tmp_path / "policy.pt"
    dst.write_bytes(b"weights")
    os.chmod(dst, 0o600)
    card = write_card(dst, {"policy": "x", "file": dst.name})
    on_disk = json.loads(dst.with_suffix(".json").read_text())
    assert on_disk == card and card["size_bytes"] == 7
    assert card["sha256"] == hashlib.sha256(b"weights").hexdigest()
    assert stat.S_IMODE(dst.stat().st_mode) == 0o644
