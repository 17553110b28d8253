"""``python -m hybridorbit.train``: smoke run in a subprocess, exact resume, bad flags."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hybridorbit.cli.train import main
from hybridorbit.policies.learned.sac.agent import SAC
from tests.policies.flat_configs import OLD_FLAT_RUN_CONFIG

ROOT = Path(__file__).resolve().parents[2]

# A smoke run cut to a few hundred transitions: every part of the CLI runs (random warm-up,
# updates, a curriculum validation, two checkpoints, the figure), in well under a minute.
TINY = [
    "--preset", "smoke", "--no-progress", "--log-level", "WARNING",
    "--set", "n_envs=2", "--set", "learning_starts=100", "--set", "eval_every_steps=200",
    "--set", "checkpoint_every_steps=200", "--set", "log_every_steps=100",
    "--set", "min_steps_per_stage=100", "--set", "eval_episodes=2",
]  # fmt: skip

TINY_NET = {"d_model": 16, "n_heads": 2, "n_res_blocks": 1, "hidden": 32}
"""Network sizes of the tests' small agents (``_tiny_sac``; a config that builds the same agent
takes them as its fields)."""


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


def _tiny_sac(seed: int = 0, hidden: int = TINY_NET["hidden"], **sac_options: float) -> SAC:
    """A small SAC agent on the mission env's default layout (obs-v1), fast to build and fly."""
    from hybridorbit.mission import ObsLayout
    from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig

    net = NetworkConfig(**{**TINY_NET, "hidden": hidden})
    return SAC(ObsLayout(), 3, SACConfig(net=net, **sac_options), seed=seed)


def test_smoke_run_writes_config_log_checkpoint_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _run(*TINY, "--total-steps", "200", "--out", str(out), "--seed", "3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    meta = json.loads((out / "config.json").read_text())
    assert meta["config"]["loop"]["total_steps"] == 200 and meta["config"]["seed"] == 3
    assert meta["config"]["n_envs"] == 2 and meta["preset"] == "smoke"
    assert meta["layout"]["version"]
    assert meta["config"]["tolerance_scales"] == [] and meta["config"]["reward"] == {}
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
    # The summary says when best.pt was taken, through the resume: the counters best.pt itself
    # stored, at the validation eval.csv ranks first (stage, success, then lower Delta-v).
    best = json.loads((out / "summary.json").read_text())["best"]
    best_pt = torch.load(out / "best.pt", map_location="cpu", weights_only=True)
    assert (best["step"], best["updates"]) == (
        best_pt["extra"]["trainer"]["steps"],
        best_pt["extra"]["trainer"]["updates"],
    )
    evals = _rows(out / "eval.csv")
    assert len(evals) >= 2
    rank = lambda r: (int(r["stage"]), float(r["success_rate"]), -float(r["dv_mean"]))  # noqa: E731
    top = max(evals, key=rank)
    assert int(top["step"]) == best["step"]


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


def test_typed_fields_from_set_and_toml(tmp_path: Path) -> None:
    """--set keeps the comma syntax ("3,2,1", "name=value,..."); TOML gives a list / table."""
    from hybridorbit.cli.train import build_parser, resolve_config

    args = build_parser().parse_args(
        ["--set", "tolerance_scales=3,2,1", "--set", "reward=fuel_eta=0.4, transfer_bonus=20"]
    )
    cfg, _ = resolve_config(args)
    assert cfg.tolerance_scales == (3.0, 2.0, 1.0)
    assert cfg.reward == {"fuel_eta": 0.4, "transfer_bonus": 20.0}
    toml = tmp_path / "run.toml"
    toml.write_text("tolerance_scales = [3, 2]\nreward = { fuel_eta = 0.25 }\n")
    cfg, _ = resolve_config(build_parser().parse_args(["--config", str(toml)]))
    assert cfg.tolerance_scales == (3.0, 2.0) and cfg.reward == {"fuel_eta": 0.25}
    cfg, _ = resolve_config(build_parser().parse_args(["--set", "tolerance_scales="]))
    assert cfg.tolerance_scales == () and cfg.tolerance_scale(2) == 1.0


@pytest.mark.parametrize(
    ("raw", "needle"),
    [
        ("tolerance_scales=3,x", "tolerance_scales"),
        ("tolerance_scales=0.5", "[1, 100]"),
        ("tolerance_scales=1,1,1,1", "n_stages"),
        ("reward=fuel_eta", "name=number"),
        ("reward=fuel_eta=x", "reward"),
        ("reward=no_such_weight=1", "allowed"),
    ],
)
def test_bad_typed_set_values_exit_2_with_one_line(
    tmp_path: Path, raw: str, needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["--preset", "smoke", "--set", raw, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_resume_reads_an_old_config_json_with_string_fields(tmp_path: Path) -> None:
    """Run folders written before the typed fields hold "3,2,1" and "name=value" strings."""
    import dataclasses

    from hybridorbit.cli.train import _run_config_and_folder, build_parser
    from hybridorbit.training.sac.run_config import TrainConfig

    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"")
    old = {
        **dataclasses.asdict(TrainConfig()),
        "tolerance_scales": "3,2,1",
        "reward": "fuel_eta=0.25",
    }
    (out / "config.json").write_text(json.dumps({"config": old}))
    argv = ["--out", str(out), "--resume", "--total-steps", "300"]
    # The stored value restated on the command line is no change of a trajectory field.
    args = build_parser().parse_args([*argv, "--set", "tolerance_scales=3,2,1"])
    cfg, _ = _run_config_and_folder(args)
    assert cfg.tolerance_scales == (3.0, 2.0, 1.0) and cfg.reward == {"fuel_eta": 0.25}
    assert cfg.loop.total_steps == 300
    from hybridorbit.cli.train import CliError

    with pytest.raises(CliError, match="tolerance_scales"):
        _run_config_and_folder(build_parser().parse_args([*argv, "--set", "tolerance_scales=2"]))


def test_resume_reads_an_old_flat_config_json(tmp_path: Path) -> None:
    """Run folders made before the sections hold a flat config (``curriculum`` a bool)."""
    from hybridorbit.cli.train import CliError, _run_config_and_folder, build_parser

    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"")
    (out / "config.json").write_text(json.dumps({"config": OLD_FLAT_RUN_CONFIG}))
    argv = ["--out", str(out), "--resume", "--no-progress"]
    cfg, _ = _run_config_and_folder(build_parser().parse_args(
        [*argv, "--total-steps", "900000", "--set", "max_steps_per_stage=250000"]
    ))  # fmt: skip
    assert cfg.loop.total_steps == 900_000 and cfg.curriculum.max_steps_per_stage == 250_000
    assert cfg.use_curriculum and cfg.filter and cfg.domain_randomisation
    assert cfg.agent.net.d_model == 32 and cfg.agent.net.share_encoder
    assert cfg.agent.target_entropy == -3.0 and cfg.agent.action_deadband == 0.25
    assert cfg.tolerance_scales == (3.0, 2.0, 1.0) and not cfg.loop.progress
    # Restating a trajectory field (in either spelling) is no change; changing one is refused.
    _run_config_and_folder(build_parser().parse_args([*argv, "--set", "agent.gamma=0.995"]))
    for change, path in (
        ("gamma=0.99", "agent.gamma"),
        ("d_model=64", "agent.net.d_model"),
        ("curriculum=false", "use_curriculum"),
        ("n_envs=8", "n_envs"),
    ):
        with pytest.raises(CliError, match=rf"cannot change {path}\b"):
            _run_config_and_folder(build_parser().parse_args([*argv, "--set", change]))


def test_set_takes_dotted_paths_and_bare_names_and_names_bad_keys(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from hybridorbit.cli.train import build_parser, resolve_config

    cfg, explicit = resolve_config(build_parser().parse_args(
        ["--preset", "smoke", "--set", "agent.gamma=0.99", "--set", "net.hidden=32",
         "--set", "curriculum.max_steps_per_stage=1000", "--set", "utd_ratio=1",
         "--set", "demo.bc_weight=0.5", "--set", "curriculum=off"]
    ))  # fmt: skip
    assert cfg.agent.gamma == 0.99 and cfg.agent.net.hidden == 32
    assert cfg.agent.net.d_model == 16  # the preset's
    assert cfg.curriculum.max_steps_per_stage == 1000 and cfg.loop.utd_ratio == 1.0
    assert cfg.demo.bc_weight == 0.5 and cfg.use_curriculum is False
    assert set(explicit) == {
        "agent.gamma", "agent.net.hidden", "curriculum.max_steps_per_stage", "loop.utd_ratio",
        "demo.bc_weight", "use_curriculum",
    }  # fmt: skip
    for bad, needle in (("agent.d_model=8", "agent.d_model"), ("curriculum.gamma=1", "allowed")):
        assert main(["--preset", "smoke", "--set", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err


def test_toml_config_takes_tables_of_sections(tmp_path: Path) -> None:
    from hybridorbit.cli.train import build_parser, resolve_config

    toml = tmp_path / "run.toml"
    toml.write_text(
        "[train]\nseed = 4\nuse_curriculum = false\n[train.agent]\ngamma = 0.98\n"
        "[train.agent.net]\nd_model = 8\nn_heads = 2\n[train.curriculum]\nstart_stage = 2\n"
    )
    cfg, _ = resolve_config(build_parser().parse_args(["--config", str(toml)]))
    assert cfg.seed == 4 and not cfg.use_curriculum and cfg.agent.gamma == 0.98
    assert cfg.agent.net.d_model == 8 and cfg.curriculum.start_stage == 2
    assert cfg.curriculum_config().n_stages == 2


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
    from hybridorbit.training.export import validate_checkpoint
    from hybridorbit.training.sac.run_config import TrainConfig

    agent = _tiny_sac()
    with torch.no_grad():
        agent.actor.head.out.weight.zero_()
        agent.actor.head.out.bias.zero_()
    path = agent.save(tmp_path / "coast.pt")
    rates = {}
    for scales in ((), (1.0, 100.0)):
        cfg = TrainConfig.from_mapping(
            {"start_stage": 2, "eval_episodes": 4, "tolerance_scales": scales}
        )
        out = validate_checkpoint(path, cfg)
        assert out["dv_mean_mps"] == 0.0  # it really coasts
        rates[out["tolerance_scale"]] = out["success_rate"]
    assert rates == {1.0: 0.0, 100.0: 1.0}


def test_validate_measures_what_the_run_measured_behind_its_filter(tmp_path: Path) -> None:
    """``--validate`` outside the run must give the run's own validation of the same weights
    (the trainer's eval.csv measure), filter on or off as the run trained; the two filters give
    different numbers on these missions, so a validation flown behind the wrong one fails."""
    from hybridorbit.training.envs import make_provider
    from hybridorbit.training.export import validate_checkpoint
    from hybridorbit.training.sac.run_config import TrainConfig
    from hybridorbit.training.sac.trainer import Trainer

    net = TINY_NET
    path = _tiny_sac().save(tmp_path / "random.pt")
    results = {}
    for filter_on in (True, False):
        cfg = TrainConfig.from_mapping(
            {"filter": filter_on, "eval_episodes": 2, "start_stage": 3, "init_from": str(path),
             "n_envs": 2, **net}
        )  # fmt: skip
        trainer = Trainer(cfg, make_provider("mission", cfg), tmp_path / f"run-{filter_on}")
        in_run = trainer.validate(3)
        outside = validate_checkpoint(path, cfg)
        assert {k: outside[k] for k in in_run} == in_run
        results[filter_on] = in_run
    assert results[True] != results[False]


# Values the config must refuse (each names its field); before any file is written.
BAD_SETTINGS = [
    ("dt_s", "nan"),
    ("dt_s", "inf"),
    ("max_wall_s", "nan"),
    ("max_wall_s", "inf"),
    ("actor_lr", "nan"),
    ("actor_lr", "inf"),
    ("critic_lr", "inf"),
    ("alpha_lr", "nan"),
    ("init_alpha", "inf"),
    ("target_entropy", "nan"),
    ("exploration_noise", "-0.1"),
    ("exploration_noise", "nan"),
    ("utd_ratio", "inf"),
    ("reward_scale", "inf"),
    ("intervention_penalty", "inf"),
    ("gamma", "nan"),
    ("eval_seed", "-1"),
    ("seed", "-1"),
    ("init_from", "/nonexistent/warm.pt"),
]


@pytest.mark.parametrize(("name", "raw"), BAD_SETTINGS)
def test_bad_set_values_exit_2_before_writing(
    tmp_path: Path, name: str, raw: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["--preset", "smoke", "--set", f"{name}={raw}", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and name in err, err
    assert not out.exists()


@pytest.mark.parametrize(("name", "raw"), BAD_SETTINGS)
def test_train_config_refuses_bad_values(name: str, raw: str) -> None:
    from hybridorbit.training.sac.run_config import TrainConfig

    if name == "init_from":
        # A config that names a missing parent still reads (a card names its parent's path on
        # the machine that trained it); a new run starting from it is refused.
        cfg = TrainConfig.from_mapping({name: raw})
        with pytest.raises(ValueError, match=name):
            cfg.check_init_from()
        return
    value = int(raw) if "seed" in name else float(raw)
    with pytest.raises(ValueError, match=name):
        TrainConfig.from_mapping({name: value})


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_nested_agent_configs_refuse_non_finite_values(algo: str) -> None:
    from hybridorbit.policies.learned.sac.config import DDPGConfig, SACConfig

    cls = SACConfig if algo == "sac" else DDPGConfig
    for name in ("actor_lr", "critic_lr", "gamma", "tau"):
        with pytest.raises(ValueError, match=name):
            cls(**{name: float("inf") if name.endswith("lr") else float("nan")})


def test_flag_max_wall_s_nan_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["--preset", "smoke", "--max-wall-s", "nan", "--out", str(out)]) == 2
    assert "max_wall_s" in capsys.readouterr().err
    assert not out.exists()


def test_out_that_is_a_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["--preset", "smoke", "--out", str(afile)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err, err


def _nan_checkpoint(path: Path, algo: str = "sac") -> Path:
    """A small agent on the env's layout whose actor output layer is NaN."""
    from hybridorbit.mission import ObsLayout
    from hybridorbit.policies.learned.ddpg import DDPG
    from hybridorbit.policies.learned.sac.config import DDPGConfig, NetworkConfig

    net = NetworkConfig(**TINY_NET)
    agent = _tiny_sac() if algo == "sac" else DDPG(ObsLayout(), 3, DDPGConfig(net=net))
    with torch.no_grad():
        agent.actor.head.out.weight[0, 0] = float("nan")
    return agent.save(path)


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_checkpoint_with_nan_weights_is_refused_naming_file_and_tensor(
    tmp_path: Path, algo: str
) -> None:
    from hybridorbit.policies.learned.sac.policy import DDPGPolicy, SACPolicy
    from hybridorbit.training.sac.trainer import agent_class

    path = _nan_checkpoint(tmp_path / "nan.pt", algo)
    with pytest.raises(ValueError, match=r"nan\.pt.*actor\.head\.out\.weight"):
        agent_class(algo).load(path)
    policy_cls = SACPolicy if algo == "sac" else DDPGPolicy
    with pytest.raises(ValueError, match=r"non-finite.*actor\.head\.out\.weight"):
        policy_cls.from_checkpoint(path)


def test_finite_checkpoint_still_loads(tmp_path: Path) -> None:
    agent = _tiny_sac()
    loaded, _ = SAC.load(agent.save(tmp_path / "ok.pt"))
    for name, w in agent.actor.state_dict().items():
        assert torch.equal(w, loaded.actor.state_dict()[name]), name


def test_garbage_checkpoint_is_a_value_error_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"garbage\.pt"):
        SAC.load(bad)


@pytest.mark.parametrize(
    ("name", "content", "said"),
    [
        ("garbage.pt", b"not a checkpoint", "not a loadable checkpoint"),
        ("list.pt", None, "holds a list, not an agent checkpoint"),
    ],
)
def test_validate_refuses_a_non_checkpoint_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content: bytes | None, said: str
) -> None:
    # torch's own refusal of a non-weights file is a page of advice on weights_only
    path = tmp_path / name
    if content is None:
        torch.save([1, 2], path)
    else:
        path.write_bytes(content)
    assert main(["--validate", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and name in err and said in err, err


def test_train_refuses_nan_checkpoints_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _nan_checkpoint(tmp_path / "nan.pt")
    out = tmp_path / "run"
    assert main(["--preset", "smoke", "--set", f"init_from={path}", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "non-finite" in err, err
    assert not out.exists()
    assert main(["--validate", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "non-finite" in err, err


def test_run_cli_refuses_nan_checkpoint_with_exit_2(tmp_path: Path) -> None:
    path = _nan_checkpoint(tmp_path / "nan.pt")
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "hybridorbit.run", "--policy", "sac", "--checkpoint", str(path),
         "--no-figures", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "non-finite" in lines[0], proc.stderr
    assert not out.exists()


def test_training_and_closed_loop_use_the_same_safety_filter() -> None:
    """Issue 14: a policy is trained and judged behind the same filter configuration."""
    from hybridorbit.closedloop.parts import EpisodeSetup, build_parts, make_safety_filter
    from hybridorbit.mission import get_scenario_set
    from hybridorbit.training.envs import MissionProvider, make_batch_filter

    mission = get_scenario_set("typical")[0]
    loop_filter = build_parts(EpisodeSetup(method="coast"), mission).safety_filter
    train_hook = make_batch_filter(30.0)
    assert train_hook.safety_filter.config == loop_filter.config
    assert train_hook.safety_filter.config == make_safety_filter(30.0).config
    assert loop_filter.config.crossing_prediction == "propagated"
    provider = MissionProvider(filter_on=True, seed=0)
    assert provider._filter.safety_filter.config == loop_filter.config
    assert make_batch_filter(60.0).safety_filter.config.dt_s == 60.0


def test_training_obstacles_have_the_closed_loop_radius() -> None:
    """The batch hook builds its obstacles like the loop
    (hybridorbit.closedloop.loop._obstacles_from)."""
    from types import SimpleNamespace

    from hybridorbit.closedloop.loop import _obstacles_from
    from hybridorbit.closedloop.parts import OBSTACLE_RADIUS_M
    from hybridorbit.training.envs import make_batch_filter

    seen = {}
    estimate = SimpleNamespace(
        debris_ids=np.array([3]),
        debris_rel_position=np.array([[5e3, 0.0, 0.0]]),
        debris_rel_velocity=np.array([[-10.0, 0.0, 0.0]]),
        debris_covariance=np.zeros((1, 6, 6)),
    )
    _obstacles_from(estimate, None, lambda p, v, radius, cov, kinds: seen.update(radius=radius))
    assert np.all(seen["radius"] == OBSTACLE_RADIUS_M)
    hook = make_batch_filter(30.0)
    assert hook.obstacle_radius_m == OBSTACLE_RADIUS_M
    # And the hook still filters a batch: one member with an object ahead, one without.
    state = np.zeros((2, 7))
    state[:, 0], state[:, 4], state[:, 6] = 6.878e6, 7.6127e3, 500.0
    rel_pos = np.zeros((2, 1, 3))
    rel_pos[0, 0] = [0.0, 400.0, 0.0]
    rel_vel = np.zeros((2, 1, 3))
    rel_vel[0, 0] = [0.0, -1.0, 0.0]
    mask = np.array([[True], [False]])
    cmd = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    out, info = hook(np.zeros(2), state, rel_pos, rel_vel, mask, cmd)
    assert out.shape == (2, 3) and np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1.0)
    np.testing.assert_array_equal(out[1], cmd[1])  # no object: the command passes
    assert info["n_active"] in (0, 1)


def test_end_of_run_evaluation_flies_best_pt_beside_the_final_weights(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The run prints and stores the number of the checkpoint that is shipped (best.pt), not
    # only the final weights': the agent evaluated as "best" must carry best.pt's weights,
    # the one evaluated as "final" the trainer's. (The episodes are stubbed: this is wiring.)
    from types import SimpleNamespace

    import hybridorbit.training.export as train_export
    from hybridorbit.training.envs import MissionProvider

    flown: list[SAC] = []

    def fly(agent: SAC, provider: object, scenario: str) -> dict:
        flown.append(agent)
        return {"scenario": scenario, "run": len(flown)}

    monkeypatch.setattr(train_export, "evaluate_scenario_set", fly)
    provider = MissionProvider(filter_on=True, seed=0, pool_size=8)
    final, best = _tiny_sac(seed=0), _tiny_sac(seed=1)
    path = tmp_path / "eval_test.json"
    trainer = SimpleNamespace(agent=final, provider=provider)
    result = train_export.evaluate_test_set(trainer, path)
    assert result["best"] is None and flown == [final]  # no best.pt: the final weights only
    best.save(tmp_path / "best.pt")
    result = train_export.evaluate_test_set(trainer, path)
    assert json.loads(path.read_text()) == result
    assert result["final"]["run"] == 2 and result["best"]["run"] == 3 and flown[1] is final
    loaded = flown[2].actor.state_dict()
    for name, weight in best.actor.state_dict().items():
        assert torch.equal(loaded[name], weight), name
    assert any(not torch.equal(loaded[name], w) for name, w in final.actor.state_dict().items())


@pytest.mark.parametrize("trained_behind_filter", [True, False])
def test_export_judges_the_test_set_behind_the_filter_it_trained_behind(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, trained_behind_filter: bool
) -> None:
    # The card's test number must be the run's own measure (eval_test.json flies the training
    # env), not a filter-off variant of it. (The episodes are stubbed: this is wiring.)
    import hybridorbit.training.export as train_export

    seen: list[bool] = []

    def fly(agent: SAC, provider: object, scenario: str) -> dict:
        seen.append(provider.filter_on)  # type: ignore[attr-defined]
        return {"scenario": scenario, "success_rate": 0.5}

    monkeypatch.setattr(train_export, "evaluate_scenario_set", fly)
    tcfg = {"filter": trained_behind_filter, "obs_version": "obs-v1", "dt_s": 0.0}
    src = _tiny_sac().save(tmp_path / "best.pt", extra={"trainer": {"train_config": tcfg}})
    card = train_export.export_policy(src, tmp_path / "shipped.pt")
    assert seen == [trained_behind_filter]
    assert card["evaluation"]["test_env"] == {"scenario": "test", "success_rate": 0.5}
    said = "the training safety filter" if trained_behind_filter else "no safety filter"
    assert said in card["evaluation"]["note"]
    assert json.loads((tmp_path / "shipped.json").read_text())["evaluation"] == card["evaluation"]


def test_warm_start_collects_its_first_replay_with_its_own_actor(tmp_path: Path) -> None:
    """A warm start (init_from) must act with the loaded actor before learning starts, not with
    uniform random actions, which would pull its trained critic off its policy. The actor here
    is built to command +1 on every axis (a saturated mean head), so its samples all lie near
    +1 whereas uniform warm-up actions would be negative half the time."""
    from hybridorbit.training.envs import make_provider
    from hybridorbit.training.sac.run_config import TrainConfig
    from hybridorbit.training.sac.trainer import Trainer

    net = TINY_NET
    agent = _tiny_sac(init_alpha=1e-3)
    with torch.no_grad():
        head = agent.actor.head.out
        head.weight.zero_()
        head.bias.zero_()
        head.bias[..., :3] = 4.0  # mean: tanh(4) = 0.9993
        head.bias[..., 3:] = -10.0  # log std at its floor: samples stay at the mean
    path = agent.save(tmp_path / "saturated.pt")
    cfg = TrainConfig.from_mapping(
        {"init_from": str(path), "n_envs": 2, "total_steps": 40, "learning_starts": 1_000,
         "test_eval": False, "figure": False, "eval_every_steps": 10_000, **net}
    )  # fmt: skip
    trainer = Trainer(cfg, make_provider("mission", cfg), tmp_path / "run")
    trainer.train()
    stored = trainer.replay.action[: trainer.replay.size]
    assert trainer.replay.size >= 40 and trainer.counters.updates == 0
    assert np.all(stored > 0.9), stored.min()


def test_a_warm_started_run_resumes_without_its_parent_file(tmp_path: Path) -> None:
    """The resumed weights are the run's own checkpoint's; the parent it started from may be
    gone (another machine, a cleaned folder)."""
    parent_path = _tiny_sac(hidden=64).save(tmp_path / "parent.pt")  # the smoke preset's sizes
    out = tmp_path / "run"
    first = ["--preset", "smoke", "--set", f"init_from={parent_path}", "--set", "total_steps=200"]
    assert main([*first, "--set", "learning_starts=100", "--out", str(out), "--no-progress"]) == 0
    parent_path.unlink()
    assert main(["--out", str(out), "--resume", "--total-steps", "300", "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] >= 300


def test_validate_judges_a_checkpoint_on_its_own_config(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The shipped SAC trained on obs-v3 behind the filter, fine-tuned at stage 3: --validate
    with no preset must fly it on that layout and stage (the CLI's defaults are obs-v1, stage
    1, and refuse its layout). It reads the file once (a run's checkpoint.pt is 100+ MB)."""
    import hybridorbit.policies.learned.sac.agent
    import hybridorbit.policies.learned.torch_utils

    reads: list[Path] = []
    real_load = hybridorbit.policies.learned.torch_utils.safe_load

    def counted(path: Path) -> object:
        reads.append(Path(path))
        return real_load(path)

    monkeypatch.setattr(hybridorbit.policies.learned.torch_utils, "safe_load", counted)
    monkeypatch.setattr(hybridorbit.policies.learned.sac.agent, "safe_load", counted)
    shipped = ROOT / "hybridorbit" / "policies" / "checkpoints" / "sac_paper.pt"
    assert main(["--validate", str(shipped), "--set", "eval_episodes=1"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["stage"] == 3 and report["episodes"] == 1
    assert reads == [shipped]
