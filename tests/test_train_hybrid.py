"""The hybrid planner's trainer: flag checks before any write, a short run, resume."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from hybridorbit.cli.train_hybrid import main
from hybridorbit.experiments.seeds import training_totals
from hybridorbit.mission.randomisation import draw_randomisation
from hybridorbit.policies.hybrid import HybridPolicy
from hybridorbit.training.hybrid import HybridTrainConfig
from tests.cli_helpers import assert_refused, refusals

BAD_FLAGS = """
    --episodes 0
    --max-wall-s nan
    --tracker pid
    --n-validation 3
    --seed -1
    --rollouts 0
    --rollouts 257
"""


@pytest.mark.parametrize("flags, field", refusals(BAD_FLAGS))
def test_bad_flags_exit_2_before_writing(tmp_path: Path, flags, field, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    returncode = main([*flags, "--out", str(out), "--no-progress"])
    assert_refused(returncode, capsys.readouterr().err, field)
    assert not out.exists()


def test_randomisation_stays_in_its_ranges_and_is_nominal_at_zero_width() -> None:
    rng = np.random.default_rng(0)
    nominal = draw_randomisation(rng, 0.0)
    assert nominal["density_scale"] == 1.0 and nominal["thrust_mag_error"] == 0.0
    assert nominal["noise_scale"] == pytest.approx(1.0)
    draws = [draw_randomisation(rng, 1.0) for _ in range(400)]
    for name, (lo, hi) in {"density_scale": (0.6, 1.7), "noise_scale": (0.5, 8.0)}.items():
        values = np.array([d[name] for d in draws])
        assert values.min() >= lo and values.max() <= hi
        # The ranges are used, not a sliver of them.
        assert values.max() - values.min() > 0.8 * (hi - lo)


def test_short_run_then_resume_continues_the_episode_count(tmp_path: Path) -> None:
    out = tmp_path / "run"
    common = ["--out", str(out), "--tracker", "lqr", "--n-validation", "2", "--no-progress"]
    assert main(["--episodes", "2", "--validate-every", "2", *common]) == 0
    for name in ("config.json", "last.pt", "best.pt", "episodes.csv", "validation.csv"):
        assert (out / name).is_file(), name
    # A second start without --resume refuses to overwrite the run.
    assert main(["--episodes", "3", *common]) == 2
    assert main(["--episodes", "3", "--validate-every", "2", "--resume", *common]) == 0
    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["episode"]) for r in rows] == [0, 1, 2]
    assert all(int(r["decisions"]) >= 1 for r in rows)
    assert all(r["planner_nonfinite"] == "0" for r in rows)  # a finite planner: none replaced
    with (out / "validation.csv").open() as fh:
        assert [int(r["episode"]) for r in csv.DictReader(fh)] == [0, 2]
    # The totals survive the resume: decisions are the three logged episodes', and each
    # decision spans at least one control step.
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 3
    assert summary["decisions"] == sum(int(r["decisions"]) for r in rows)
    assert summary["steps"] > summary["decisions"]
    assert summary["updates"] == int(rows[-1]["updates"])
    training = training_totals(tmp_path, "run")
    assert training is not None and training["steps"] == summary["steps"]
    # Shipping: the copy loads as the hybrid policy and its card names its source and hash.
    ship = tmp_path / "hybrid.pt"
    assert main(["--export", str(out / "best.pt"), "--ship-as", str(ship)]) == 0
    card = json.loads(ship.with_suffix(".json").read_text())
    assert card["sha256"] == hashlib.sha256(ship.read_bytes()).hexdigest()
    assert card["train_config"]["tracker"] == "lqr"
    policy = HybridPolicy.from_checkpoint(ship)
    assert policy.config.tracker == "lqr"  # the planner is shipped with the tracker it trained on
    # A last.pt ships without its replay: the same actor, none of the transitions.
    from hybridorbit.policies.learned.sac.agent import SAC

    shipped_last = tmp_path / "hybrid_last.pt"
    assert main(["--export", str(out / "last.pt"), "--ship-as", str(shipped_last)]) == 0
    (agent_last, extra_last), (agent_run, _) = SAC.load(shipped_last), SAC.load(out / "last.pt")
    assert (
        "replay" not in extra_last
        and shipped_last.stat().st_size < (out / "last.pt").stat().st_size
    )
    for a, b in zip(agent_last.actor.parameters(), agent_run.actor.parameters(), strict=True):
        assert torch.equal(a, b)
    assert main(["--export", str(out / "missing.pt"), "--ship-as", str(ship)]) == 2


def test_config_refuses_bad_values() -> None:
    with pytest.raises(ValueError, match="gamma"):
        HybridTrainConfig(gamma=1.5)
    with pytest.raises(ValueError, match="p_stage3"):
        HybridTrainConfig(p_stage3=float("nan"))


def test_resume_refuses_another_seed_or_tracker_naming_the_flag(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    out.mkdir()
    (out / "last.pt").write_bytes(b"")  # refused before the checkpoint is read
    stored = dataclasses.asdict(HybridTrainConfig(seed=3, tracker="lqr", episodes=4))
    (out / "config.json").write_text(json.dumps({"train": stored, "command": "x"}))
    for flags, flag in ((["--tracker", "smc"], "--tracker"), (["--seed", "4"], "--seed")):
        returncode = main([*flags, "--resume", "--out", str(out), "--no-progress"])
        line = assert_refused(returncode, capsys.readouterr().err, flag)
        assert "cannot change" in line
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "last.pt"]  # nothing written


def test_a_checkpoint_from_before_the_best_keeper_resumes_with_its_best(tmp_path: Path) -> None:
    """Planner checkpoints written before the framework's best-keeper hold only best.pt's
    success and -Delta-v: they still load, and their best keeps its rank."""
    from hybridorbit.training.best_keeper import validation_score
    from hybridorbit.training.hybrid import PlannerTrainer

    trainer = PlannerTrainer(HybridTrainConfig(replay_capacity=64), tmp_path)
    extra = trainer._extra()
    for key in ("best_score", "best_validation"):
        extra.pop(key)
    extra.update(best_success=0.75, best_neg_dv=-80.0, episode=7)
    path = trainer.agent.save(tmp_path / "old.pt", extra)
    resumed = PlannerTrainer(HybridTrainConfig(replay_capacity=64), tmp_path)
    resumed.resume(path)
    assert resumed.episode == 7
    assert resumed.best.score == validation_score(3, 0.75, 80.0)
    assert resumed.best.validation == {"success": 0.75, "dv_mean_m_s": 80.0}
    assert not resumed.best.offer(validation_score(3, 0.75, 81.0), {}, lambda: None)
    # One that never validated keeps an empty best.
    extra.update(best_success=-1.0, best_neg_dv=-math.inf)
    resumed.resume(trainer.agent.save(tmp_path / "fresh.pt", extra))
    assert resumed.best.score == -math.inf


def test_lockstep_collection_logs_every_episode_and_updates_after_the_step(tmp_path: Path) -> None:
    """--rollouts 2: episodes 0-3 flown two at a time; both episodes of a step report the
    update count reached after that step's updates (the updates follow the collection)."""
    out = tmp_path / "run"
    flags = ["--episodes", "4", "--rollouts", "2", "--validate-every", "4", "--n-validation", "2"]
    assert main([*flags, "--out", str(out), "--tracker", "lqr", "--no-progress"]) == 0
    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["episode"]) for r in rows] == [0, 1, 2, 3]
    updates = [int(r["updates"]) for r in rows]
    assert updates[0] == updates[1] and updates[2] == updates[3]
    assert json.loads((out / "config.json").read_text())["train"]["rollouts"] == 2


def test_lockstep_validation_equals_the_missions_flown_one_at_a_time(tmp_path: Path) -> None:
    """The trainer's validation flies its missions in lockstep; each equals the same mission
    flown alone (the sequential loop) to the lockstep tolerance (tests/closedloop)."""
    from hybridorbit.training.hybrid import PlannerTrainer, run_closed_loops, validation_missions

    trainer = PlannerTrainer(HybridTrainConfig(n_validation=2, tracker="lqr"), tmp_path)
    together = trainer.validate()
    missions = validation_missions()
    alone = []
    for k in (0, 6):
        mission, noise = missions[k]
        policy = HybridPolicy(trainer.planner(True), trainer.hybrid_config, trainer.layout)
        (res,) = run_closed_loops([policy], [mission], [noise], [np.random.default_rng([7, k])])
        alone.append((float(res.metrics["success"]), float(res.metrics["dv_total_m_s"])))
    assert together["success"] == np.mean([a[0] for a in alone])
    assert together["dv_mean_m_s"] == pytest.approx(np.mean([a[1] for a in alone]), rel=1e-6)
