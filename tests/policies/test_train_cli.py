"""``python -m hybridorbit.train``: smoke run in a subprocess, exact resume, bad flags."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from hybridorbit.train import main

ROOT = Path(__file__).resolve().parents[2]

# A smoke run cut to a few hundred transitions: every part of the CLI runs (random warm-up,
# updates, a curriculum validation, two checkpoints, the figure), in well under a minute.
TINY = [
    "--preset", "smoke", "--no-progress", "--log-level", "WARNING",
    "--set", "n_envs=2", "--set", "learning_starts=100", "--set", "eval_every_steps=200",
    "--set", "checkpoint_every_steps=200", "--set", "log_every_steps=100",
    "--set", "min_steps_per_stage=100", "--set", "eval_episodes=2",
]  # fmt: skip


def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hybridorbit.train", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_smoke_run_writes_config_log_checkpoint_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _run(*TINY, "--total-steps", "200", "--out", str(out), "--seed", "3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    meta = json.loads((out / "config.json").read_text())
    assert meta["config"]["total_steps"] == 200 and meta["config"]["seed"] == 3
    assert meta["config"]["n_envs"] == 2 and meta["preset"] == "smoke"
    assert meta["layout"]["version"]
    ckpt = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    trainer = ckpt["extra"]["trainer"]
    assert trainer["steps"] == 200 and trainer["updates"] > 0
    assert int(trainer["replay"]["obs"].shape[0]) == 200
    assert (out / "train.csv").exists() and _rows(out / "train.csv")

    # Resume to 400 steps; compare with one uninterrupted 400-step run of the same seed.
    proc = _run("--out", str(out), "--resume", "--total-steps", "400", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    ref = tmp_path / "ref"
    proc = _run(*TINY, "--total-steps", "400", "--out", str(ref), "--seed", "3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    a = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    b = torch.load(ref / "checkpoint.pt", map_location="cpu", weights_only=True)
    ta, tb = a["extra"]["trainer"], b["extra"]["trainer"]
    for key in ("steps", "updates", "episodes", "segment"):
        assert ta[key] == tb[key], key
    assert ta["curriculum"]["stage"] == tb["curriculum"]["stage"]
    # Exact continuation: the same numbers in the logs and the same weights.
    assert _rows(out / "train.csv") == _rows(ref / "train.csv") or all(
        ra["step"] == rb["step"] and ra["critic_loss"] == rb["critic_loss"]
        for ra, rb in zip(_rows(out / "train.csv"), _rows(ref / "train.csv"), strict=True)
    )
    for name, wa in a["agent"]["actor"].items():
        assert torch.equal(wa, b["agent"]["actor"][name]), name
    assert torch.equal(a["agent"]["log_alpha"], b["agent"]["log_alpha"])


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--preset", "nope"], "--preset"),
        (["--set", "gamma=2.0"], "gamma"),
        (["--set", "no_such_field=1"], "no_such_field"),
        (["--set", "n_envs=abc"], "n_envs"),
        (["--algo", "ppo"], "--algo"),
        (["--resume"], "--resume"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    args: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


@pytest.mark.slow
def test_filter_on_stores_the_applied_command(tmp_path: Path) -> None:
    # Stage 3 has debris, so the CBF filter acts; the replay must hold what reached the thrusters.
    out = tmp_path / "filt"
    args = ["--filter", "on", "--set", "start_stage=3", "--set", "curriculum=false",
            "--set", "intervention_penalty=0.1", "--total-steps", "400"]  # fmt: skip
    proc = _run(*TINY, *args, "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    ckpt = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    action = ckpt["extra"]["trainer"]["replay"]["action"]
    assert float(action.abs().max()) <= 1.0
    assert json.loads((out / "config.json").read_text())["config"]["filter"] is True


def test_validate_applies_the_stage_tolerance_scale(tmp_path: Path) -> None:
    """A coasting policy (actor output 0) never meets a stage-2 transfer target with the true
    tolerances; with every tolerance x100 the targets lie inside them from the start."""
    from hybridorbit.mission import ObsLayout
    from hybridorbit.train import validate_checkpoint
    from policies.sac.agent import SAC
    from policies.sac.config import NetworkConfig, SACConfig
    from policies.sac.trainer import TrainConfig

    agent = SAC(ObsLayout(), 3, SACConfig(net=NetworkConfig(d_model=16, n_heads=2, hidden=32)))
    with torch.no_grad():
        agent.actor.head.out.weight.zero_()
        agent.actor.head.out.bias.zero_()
    path = agent.save(tmp_path / "coast.pt")
    rates = {}
    for scales in ("", "1,100"):
        cfg = TrainConfig(start_stage=2, eval_episodes=4, tolerance_scales=scales)
        out = validate_checkpoint(path, cfg)
        assert out["dv_mean_mps"] == 0.0  # it really coasts
        rates[out["tolerance_scale"]] = out["success_rate"]
    assert rates == {1.0: 0.0, 100.0: 1.0}
