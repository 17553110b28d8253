"""The Stable-Baselines3 SAC baseline: env adapter, rebuilt actor, CLI (train, resume, export)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")

from hybridorbit.cli import train_sb3
from hybridorbit.mission import NavigationEstimate, sample_training_missions
from hybridorbit.mission.observation import ObsLayout
from hybridorbit.policies.learned.sac.agent import deadband, inverse_deadband
from hybridorbit.policies.learned.sb3_sac import SB3Actor, SB3SACPolicy, load_actor, save_actor
from hybridorbit.training import sb3 as sb3_engine
from hybridorbit.training import sb3_parts

N_ENVS = 4
DEADBAND = 0.25


def _provider(filter_on: bool = True):
    from hybridorbit.training.envs import MissionProvider

    return MissionProvider(filter_on=filter_on, seed=3, pool_size=8, randomise=True)


def _vector_env(provider, stage: int = 1):
    return provider.make_env(stage, N_ENVS, train=True)


def _adapter(provider, stage: int = 1):
    venv = _vector_env(provider, stage)
    return sb3_parts.OrbitSB3VecEnv(venv, provider, DEADBAND, provider.filter_on)


def test_adapter_matches_the_vector_env_step_for_step():
    provider = _provider()
    raw_env, adapter = _vector_env(provider), _adapter(provider)
    obs_raw, _ = raw_env.reset(seed=11)
    adapter.seed(11)
    obs = adapter.reset()
    np.testing.assert_array_equal(obs, obs_raw)
    rng = np.random.default_rng(0)
    episodes_ended = 0
    for _ in range(400):  # stage-1 missions end within 200 decisions
        action = rng.uniform(-1, 1, (N_ENVS, 3)).astype(np.float32)
        obs_raw, reward, term, trunc, info = raw_env.step(deadband(action, DEADBAND))
        adapter.step_async(action)
        obs, reward_sb3, dones, infos = adapter.step_wait()
        np.testing.assert_array_equal(obs, obs_raw)
        np.testing.assert_allclose(reward_sb3, reward, rtol=1e-6)
        np.testing.assert_array_equal(dones, term | trunc)
        stored = inverse_deadband(np.asarray(info["command"], np.float32), DEADBAND)
        np.testing.assert_array_equal(np.stack([i["stored_action"] for i in infos]), stored)
        for i in np.flatnonzero(term | trunc):
            episodes_ended += 1
            np.testing.assert_array_equal(infos[i]["terminal_observation"], info["final_obs"][i])
            assert infos[i]["TimeLimit.truncated"] == bool(trunc[i] and not term[i])
            assert infos[i]["mission"]["success"] == bool(info["final_info"]["success"][i])
        for i in np.flatnonzero(~(term | trunc)):
            assert "terminal_observation" not in infos[i]
    assert episodes_ended >= N_ENVS


def test_rebuilt_actor_equals_sb3_predict(tmp_path: Path):
    provider = _provider(filter_on=False)
    env = _adapter(provider)
    model = sb3_parts.FilteredActionSAC("MlpPolicy", env, seed=0, device="cpu")
    # Move the weights off their init so that a wrong layer would show.
    with torch.no_grad():
        for p in model.actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    env.seed(5)
    obs = np.concatenate([env.reset() for _ in range(4)])
    path = tmp_path / "actor.pt"
    sb3_parts.save_actor_of(model, path, sb3_engine.paper_config(0, 1000), provider.layout, {})
    agent, _ = load_actor(path, provider.layout)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(agent.act(obs, raw=True), expected, atol=1e-6)
    np.testing.assert_allclose(agent.act(obs), deadband(expected, DEADBAND), atol=1e-6)

    # In the closed loop: the estimate encoded as the SAC policy does, then the same action.
    policy = SB3SACPolicy.from_checkpoint(path, provider.layout)
    mission = sample_training_missions(np.random.default_rng(1), 1, 1)[0]
    policy.reset(mission)
    est = NavigationEstimate(t_s=0.0, state=np.asarray(mission.initial_state, float),
                             covariance=np.eye(6))  # fmt: skip
    command = policy.act(est)
    sb3_action, _ = model.predict(policy.encode(est), deterministic=True)
    np.testing.assert_allclose(command, deadband(sb3_action, DEADBAND), atol=1e-6)


def test_an_obs_v2_run_trains_and_ships_on_obs_v2(tmp_path: Path):
    args = train_sb3.build_parser().parse_args(["--obs-version", "obs-v2", "--out", "x"])
    settings = train_sb3.run_settings(args)
    assert settings.cfg.obs_version == "obs-v2"
    assert sb3_engine.make_provider(settings.cfg, tiny=True).layout == ObsLayout(version="obs-v2")
    # An actor file trained on obs-v2 is flown with obs-v2 features, and refused by a v1 encoder.
    v2 = ObsLayout(version="obs-v2")
    actor = SB3Actor(v2.dim, [8, 8], 3)
    path = save_actor(tmp_path / "v2.pt", actor.state_dict(), [8, 8], v2, DEADBAND)
    assert SB3SACPolicy.from_checkpoint(path).agent.layout == v2
    with pytest.raises(ValueError, match="another observation layout"):
        load_actor(path, ObsLayout())


def test_sb3_settings_match_our_paper_run():
    from hybridorbit.training.presets import PRESETS

    cfg = sb3_engine.paper_config(seed=2, total_steps=450_000)
    kwargs = sb3_engine.sb3_kwargs(cfg, sb3_engine.SB3_DEFAULT_NET_ARCH)
    paper = PRESETS["paper"]
    assert cfg.n_envs == paper["n_envs"] == 16
    assert kwargs["gradient_steps"] * kwargs["train_freq"] / cfg.n_envs == paper["utd_ratio"]
    assert kwargs["learning_starts"] == paper["learning_starts"]
    assert kwargs["buffer_size"] == paper["replay_capacity"]
    assert kwargs["gamma"] == 0.995 and kwargs["batch_size"] == 256
    assert cfg.filter and cfg.domain_randomisation
    assert cfg.agent.action_deadband == paper["action_deadband"]
    assert [cfg.tolerance_scale(s) for s in (1, 2, 3)] == [3.0, 2.0, 1.0]
    assert kwargs["policy_kwargs"] == {"net_arch": [256, 256]}


def _run(argv: list[str]) -> int:
    """The CLI's exit code (argparse's refusals exit from inside ``main``)."""
    try:
        return train_sb3.main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    """800 steps (stage 1 promoted at 400), then resumed to 1200 (stage 2 forced at 800)."""
    out = tmp_path_factory.mktemp("sb3") / "run"
    assert _run(["--test-tiny", "--seed", "1", "--total-steps", "800", "--out", str(out),
                 "--checkpoint-every", "1000", "--no-progress"]) == 0  # fmt: skip
    state = json.loads((out / "state.json").read_text())
    assert state["steps"] == 800 and state["updates"] == (800 - 200) // N_ENVS
    assert state["curriculum"]["stage"] == 2  # promoted at the validation of step 400
    for name in ("checkpoint.zip", "replay.pkl", "best.pt", "final.pt", "config.json"):
        assert (out / name).is_file(), name
    assert _run(["--resume", "--total-steps", "1200", "--out", str(out), "--no-progress",
                 "--checkpoint-every", "1000"]) == 0  # fmt: skip
    return out


def test_tiny_training_resumes_where_it_stopped(tiny_run: Path):
    state = json.loads((tiny_run / "state.json").read_text())
    # SB3's update count continues (UTD 0.25 after learning_starts 200 of the tiny run).
    assert state["steps"] == 1200 and state["updates"] == (1200 - 200) // N_ENVS
    assert state["curriculum"]["stage"] == 3  # the resumed run validated step 800: forced
    meta = json.loads((tiny_run / "config.json").read_text())
    assert len(meta["resume_history"]) == 1
    eval_rows = (tiny_run / "eval.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in eval_rows] == [400, 800]
    summary = json.loads((tiny_run / "summary.json").read_text())
    assert summary["steps"] == 1200 and summary["wall_s"] > 0


@pytest.mark.slow
def test_export_ships_a_loadable_policy_with_its_card(tiny_run: Path, tmp_path: Path, capsys):
    ship = tmp_path / "sb3_sac.pt"
    assert _run(["--export", str(tiny_run / "best.pt"), "--ship-as", str(ship)]) == 0
    card = json.loads(ship.with_suffix(".json").read_text())
    assert card["policy"] == "sb3_sac" and card["seed"] == 1
    assert card["run"]["steps"] == 1200 and card["steps"] == 800  # best: stage 2 at step 800
    assert card["train_command"].startswith("python -m hybridorbit.train_sb3 --test-tiny")
    assert "success_rate" in card["evaluation"]["test_env"]
    # Judged behind the filter the run trained behind (the paper preset's: on), as its own
    # validations were.
    assert json.loads((tiny_run / "config.json").read_text())["train_config"]["filter"] is True
    assert "the training safety filter" in card["evaluation"]["note"]
    policy = SB3SACPolicy.from_checkpoint(ship)
    assert policy.name == "sb3_sac" and policy.extra["steps"] == card["steps"]
    assert "shipped sb3_sac.pt" in capsys.readouterr().out


def test_the_registered_policy_loads_the_shipped_file():
    from hybridorbit.closedloop.registry import METHODS, build_policy

    assert METHODS["sb3_sac"].needs_checkpoint
    policy = build_policy("sb3_sac")
    assert isinstance(policy, SB3SACPolicy)
    assert Path(policy.source).name == "sb3_sac.pt"


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["--seed", "-1"], "--seed"),
        (["--total-steps", "0"], "--total-steps"),
        (["--checkpoint-every", "5"], "--checkpoint-every"),
        (["--resume"], "--resume"),
        (["--export", "nowhere.pt", "--ship-as", "x.pt"], "--export"),
        (["--obs-version", "v2"], "--obs-version"),
        (["--bogus"], "--bogus"),
    ],
)
def test_bad_flags_exit_2_before_writing(tmp_path: Path, capsys, argv, flag):
    out = tmp_path / "run"
    assert _run([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert flag in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_out_that_is_a_file_or_a_finished_run_is_refused(tmp_path: Path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert _run(["--out", str(a_file)]) == 2
    run = tmp_path / "run"
    run.mkdir()
    (run / "state.json").write_text("{}")
    assert _run(["--out", str(run)]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_resume_refuses_another_observation_version(tmp_path: Path, capsys):
    """The framework's resume compatibility check: a resumed run keeps its observation layout;
    asking for another is refused before anything is read or written."""
    import dataclasses

    run = tmp_path / "run"
    run.mkdir()
    cfg = sb3_engine.paper_config(0, 800, tiny=True)
    (run / "config.json").write_text(
        json.dumps({"train_config": dataclasses.asdict(cfg), "seed": 0, "total_steps": 800})
    )
    (run / "state.json").write_text(json.dumps({"steps": 400}))
    for name in ("checkpoint.zip", "replay.pkl"):
        (run / name).write_bytes(b"")
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    argv = ["--resume", "--out", str(run), "--obs-version", "obs-v1", "--no-progress"]
    assert _run(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot change --obs-version" in err and len(err.splitlines()) == 1, err
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before


def test_missing_sb3_says_how_to_install(tmp_path: Path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import raises ImportError
    assert _run(["--out", str(tmp_path / "run")]) == 1
    assert "pip install -e '.[sb3]'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_wall_ratio_compares_wall_time_per_env_step(tmp_path: Path):
    ours = tmp_path / "ours"
    ours.mkdir()
    (ours / "summary.json").write_text(json.dumps({"steps": 400_000, "wall_s": 4000.0}))
    ratio = sb3_engine._wall_ratio({"steps": 450_000, "wall_s": 9000.0}, ours)
    assert ratio["sb3_over_ours_wall_per_step"] == pytest.approx(
        (9000 / 450_000) / (4000 / 400_000)
    )
    with pytest.raises(ValueError, match="--reference"):
        sb3_engine._wall_ratio({}, ours)
    # A shipped card carries the counters at its checkpoint: the same ratio from those.
    card = tmp_path / "sac_paper.json"
    card.write_text(json.dumps({"policy": "sac", "steps": 400_000, "wall_s": 4000.0}))
    assert sb3_engine._wall_ratio({"steps": 450_000, "wall_s": 9000.0}, card)[
        "sb3_over_ours_wall_per_step"
    ] == pytest.approx(2.0)  # (9000 / 450k) / (4000 / 400k)
    card.write_text(json.dumps({"policy": "sac"}))
    with pytest.raises(ValueError, match="steps and wall_s"):
        sb3_engine._wall_ratio({"steps": 1, "wall_s": 1.0}, card)
