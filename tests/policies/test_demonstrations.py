"""Action deadband, expert demonstrations and behaviour cloning
(hybridorbit.policies.learned.sac)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hybridorbit.mission import ObsLayout
from hybridorbit.policies.learned.sac.agent import SAC, deadband, inverse_deadband
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig
from hybridorbit.training.envs import MissionProvider
from hybridorbit.training.sac.demonstrations import bc_weight_at, collect_demonstrations
from hybridorbit.training.sac.run_config import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
SMALL = NetworkConfig(d_model=16, n_heads=2, hidden=64, n_res_blocks=1)


def test_deadband_is_continuous_onto_and_inverted() -> None:
    w = 0.25
    a = np.linspace(-1.0, 1.0, 2001)
    c = deadband(a, w)
    assert np.all(c[np.abs(a) <= w] == 0.0)  # no thrust inside the band
    assert c[0] == -1.0 and c[-1] == 1.0  # onto [-1, 1]
    assert np.all(np.diff(c) >= 0.0)  # monotone
    assert np.max(np.abs(np.diff(c))) <= (a[1] - a[0]) / (1 - w) + 1e-12  # Lipschitz 1/(1-w)
    cmd = np.linspace(-1.0, 1.0, 41)
    np.testing.assert_allclose(deadband(inverse_deadband(cmd, w), w), cmd, atol=1e-12)
    assert inverse_deadband(np.zeros(3), w).tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_array_equal(deadband(a, 0.0), a)  # width 0: identity


def test_agent_commands_go_through_its_deadband() -> None:
    agent = SAC(ObsLayout(), 3, SACConfig(net=SMALL, action_deadband=0.5), seed=0)
    obs = np.zeros((64, ObsLayout().dim), np.float32)
    raw = agent.act(obs, deterministic=True, raw=True)
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), deadband(raw, 0.5))
    # A fresh actor's means are small: inside a 0.5 band every command is exactly zero.
    assert np.abs(raw).max() < 0.5 and not agent.act(obs, deterministic=True).any()
    with pytest.raises(ValueError, match="action_deadband"):
        SACConfig(action_deadband=0.95)


def test_behaviour_cloning_pretraining_fits_expert_commands() -> None:
    torch.manual_seed(0)
    layout = ObsLayout()
    agent = SAC(layout, 3, SACConfig(net=SMALL), seed=0)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (512, layout.dim)).astype(np.float32)
    obs[:, -5:] = 0.0  # no debris tokens
    target = np.tanh(obs[:, :3]).astype(np.float32) * 0.8  # a smooth expert
    before = float(np.mean((agent.act(obs, deterministic=True) - target) ** 2))
    for _ in range(300):
        idx = rng.integers(0, 512, 128)
        agent.pretrain_actor(obs[idx], target[idx], np.log(0.1))
    after = float(np.mean((agent.act(obs, deterministic=True) - target) ** 2))
    assert after < 0.1 * before
    _, log_std = agent.actor(torch.from_numpy(obs))
    assert log_std is not None and abs(float(log_std.mean()) - np.log(0.1)) < 0.3


def test_bc_term_enters_the_actor_loss_only_with_demo_rows() -> None:
    layout = ObsLayout()
    rng = np.random.default_rng(1)
    from hybridorbit.policies.learned.sac.replay import ReplayBatch

    b = 32
    batch = ReplayBatch(
        rng.uniform(-1, 1, (b, layout.dim)).astype(np.float32),
        rng.uniform(-1, 1, (b, 3)).astype(np.float32),
        rng.standard_normal(b).astype(np.float32),
        rng.uniform(-1, 1, (b, layout.dim)).astype(np.float32),
        np.zeros(b, np.float32),
    )
    a1 = SAC(layout, 3, SACConfig(net=SMALL), seed=0)
    a2 = SAC(layout, 3, SACConfig(net=SMALL), seed=0)
    plain = a1.update(batch)
    cloned = a2.update(batch, n_demo=8, bc_weight=1.0)
    assert "bc_loss" not in plain and float(cloned["bc_loss"]) > 0.0
    assert float(cloned["actor_loss"]) > float(plain["actor_loss"])  # a non-negative term added
    torch.testing.assert_close(cloned["critic_loss"], plain["critic_loss"])  # critic untouched


def test_bc_weight_decays_linearly_to_zero() -> None:
    assert bc_weight_at(0, 0.5, 100) == 0.5
    assert bc_weight_at(50, 0.5, 100) == pytest.approx(0.25)
    assert bc_weight_at(500, 0.5, 100) == 0.0
    assert bc_weight_at(10**6, 0.5, 0) == 0.5  # 0 = constant


def test_demonstrations_are_consistent_env_transitions() -> None:
    expert = MissionProvider(filter_on=False, seed=0).demo_policy("traditional")
    buf, summary = collect_demonstrations(expert, 400, [1], seed=0, action_deadband=0.25)
    assert buf.size == 400 and summary["episodes"] >= 1
    n = buf.size
    # Each transition starts where the previous one ended, except at episode boundaries: one per
    # finished episode (the last one may be cut by n_steps instead).
    breaks = int(np.sum(np.any(buf.next_obs[: n - 1] != buf.obs[1:n], axis=1)))
    assert breaks in (summary["episodes"] - 1, summary["episodes"])
    assert np.sum(buf.terminated[:n]) <= summary["episodes"]
    # Stored raw actions map back to executable commands; a station-keeping expert mostly trims
    # (LQR commands of ~1e-3 F_max) and fires few real burns.
    cmd = deadband(buf.action[:n], 0.25)
    assert np.all(np.abs(cmd) <= 1.0)
    assert np.mean(np.all(np.abs(cmd) < 0.02, axis=1)) > 0.5
    with pytest.raises(ValueError, match="demo_policy"):
        MissionProvider(filter_on=False, seed=0).demo_policy("sac")
    with pytest.raises(ValueError, match="demo_policy"):
        collect_demonstrations("traditional", 10, [1], seed=0)  # a name, not a Policy


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"demo_policy": "traditional"}, "demo_steps"),
        ({"demo_steps": 10}, "demo_policy"),
        ({"demo_policy": "nope", "demo_steps": 10}, "demo_policy"),
        ({"demo_policy": "lqr", "demo_steps": 10, "algo": "ddpg"}, "algo"),
        ({"demo_fraction": 1.0}, "demo_fraction"),
        ({"bc_weight": -1.0}, "bc_weight"),
    ],
)
def test_bad_demonstration_settings_name_the_field(changes: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        TrainConfig.from_mapping(changes)


def test_train_cli_with_demonstrations_stores_them_and_logs_bc(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    args = [
        "--preset", "smoke", "--no-progress", "--log-level", "WARNING", "--out", str(out),
        "--total-steps", "300", "--set", "n_envs=2", "--set", "eval_every_steps=1000",
        "--set", "log_every_steps=100", "--set", "demo_policy=lqr", "--set", "demo_steps=200",
        "--set", "bc_weight=0.5", "--set", "bc_pretrain_updates=20",
        "--set", "action_deadband=0.25", "--set", "learning_starts=100",
    ]  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-m", "hybridorbit.train", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    ckpt = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    trainer = ckpt["extra"]["trainer"]
    assert int(trainer["demos"]["obs"].shape[0]) == 200
    assert "success_rate" in trainer["demo_summary"]
    assert ckpt["config"]["action_deadband"] == 0.25
    rows = (out / "train.csv").read_text().splitlines()
    header = rows[0].split(",")
    bc = [r.split(",")[header.index("bc_loss")] for r in rows[1:]]
    assert any(v not in ("", "nan") and float(v) >= 0.0 for v in bc)
    assert json.loads((out / "config.json").read_text())["config"]["demo"]["demo_policy"] == "lqr"


@pytest.mark.parametrize(
    "scales", [(0.5,), (1.0, 200.0), (float("nan"),), (1.0, 1.0, 1.0, 1.0), "3,2,1", (3,)]
)
def test_bad_tolerance_scales_name_the_field(scales: object) -> None:
    # A comma string and ints are the CLI's to convert (hybridorbit.cli.train), not the config's.
    with pytest.raises(ValueError, match="tolerance_scales"):
        TrainConfig(tolerance_scales=scales)  # type: ignore[arg-type]


def test_tolerance_curriculum_loosens_stage_transfers_only(tmp_path: Path) -> None:
    from hybridorbit.mission.vector_env import OrbitControlVectorEnv
    from hybridorbit.training.envs import MissionProvider
    from hybridorbit.training.sac.trainer import Trainer
    from tests.mission.helpers import transfer_mission

    cfg = TrainConfig.from_mapping(
        {"tolerance_scales": (1.0, 30.0), "n_envs": 2, "total_steps": 10}
    )
    assert [cfg.tolerance_scale(s) for s in (1, 2, 3)] == [1.0, 30.0, 1.0]
    trainer = Trainer(cfg, MissionProvider(filter_on=False, seed=0), tmp_path)
    # A coasting spacecraft, transfer target 20 km above (tolerance 1 km): met at once with the
    # stage-2 factor 30, never with stage 1's.
    mission = transfer_mission(da=20e3, di_deg=0.0, start=60.0, deadline=600.0)
    reasons = {}
    for stage in (1, 2):
        env = OrbitControlVectorEnv(1, missions=[mission])
        trainer._apply_tolerance(env, stage)
        env.reset(seed=0)
        for _ in range(30):
            _, _, term, trunc, info = env.step(np.zeros((1, 3), np.float32))
            if term[0] or trunc[0]:
                break
        reasons[stage] = str(info["reason"][0])
    assert reasons == {1: "deadline_missed", 2: "complete"}


def test_tolerance_curriculum_needs_an_env_that_supports_it(tmp_path: Path) -> None:
    from hybridorbit.training.envs import PendulumProvider
    from hybridorbit.training.sac.trainer import Trainer

    cfg = TrainConfig.from_mapping({"tolerance_scales": (3.0,), "network": "mlp"})
    trainer = Trainer(cfg, PendulumProvider(), tmp_path)
    env = trainer.provider.make_validation_env(1, [0])
    with pytest.raises(ValueError, match="set_tolerance_scale"):
        trainer._apply_tolerance(env, 1)


@pytest.mark.parametrize(
    ("start_stage", "use_curriculum", "trained"),
    [(3, False, [3]), (1, False, [1]), (2, True, [2, 3]), (1, True, [1, 2, 3])],
)
def test_demonstrations_come_from_the_stages_the_run_trains_on(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    start_stage: int,
    use_curriculum: bool,
    trained: list[int],
) -> None:
    # A stage-3 fine-tune flew stage-1 and stage-2 demonstrations it never trains on.
    import hybridorbit.training.sac.demonstrations as demonstrations
    from hybridorbit.policies.learned.sac.replay import ReplayBuffer
    from hybridorbit.training.sac.trainer import Trainer

    asked: list[list[int]] = []

    def fake_collect(policy, n_steps, stages, **kwargs):  # type: ignore[no-untyped-def]
        asked.append(list(stages))
        return ReplayBuffer(1, 4, 3), {}

    monkeypatch.setattr(demonstrations, "collect_demonstrations", fake_collect)
    settings = {"start_stage": start_stage, "use_curriculum": use_curriculum, "n_envs": 2,
                "total_steps": 10, "demo_policy": "lqr", "demo_steps": 10}  # fmt: skip
    cfg = TrainConfig.from_mapping(settings)
    trainer = Trainer(cfg, MissionProvider(filter_on=False, seed=0), tmp_path)
    trainer._prepare_demonstrations()
    assert asked == [trained]
