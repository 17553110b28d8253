"""``TrainConfig``'s sections, its keys and the config files written before the sections."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from hybridorbit.policies.learned.sac.config import (
    DDPGConfig,
    DemoConfig,
    NetworkConfig,
    SACConfig,
    TrainLoopConfig,
)
from hybridorbit.training.curriculum import CurriculumConfig
from hybridorbit.training.sac import run_config
from hybridorbit.training.sac.run_config import TrainConfig, resolve_key
from tests.policies.flat_configs import OLD_FLAT

ROOT = Path(__file__).resolve().parents[2]


# The same run in the nested form config.json has now (only the non-default values).
NESTED = {
    "max_wall_s": 6300.0,
    "n_envs": 16,
    "checkpoint_every_steps": 100000,
    "tolerance_scales": [3.0, 2.0, 1.0],
    "agent": {
        "target_entropy": -3.0,
        "action_deadband": 0.25,
        "net": {"d_model": 32, "hidden": 128, "share_encoder": True},
    },
    "curriculum": {"min_steps_per_stage": 30000, "max_steps_per_stage": 250000,
                   "eval_every_steps": 20000},
    "loop": {"total_steps": 1200000, "learning_starts": 10000, "utd_ratio": 0.25,
             "replay_capacity": 400000, "progress": False},
}  # fmt: skip


def test_old_flat_config_loads_to_the_nested_one() -> None:
    old = TrainConfig.from_mapping(OLD_FLAT)
    assert old == TrainConfig.from_mapping(NESTED)
    assert old.agent.net.d_model == 32 and old.loop.utd_ratio == 0.25
    assert old.tolerance_scales == (3.0, 2.0, 1.0) and old.reward == {}
    # config.json now: dataclasses.asdict, through JSON and back.
    again = json.loads(json.dumps(dataclasses.asdict(old)))
    assert again["agent"]["net"]["d_model"] == 32 and again["use_curriculum"] is True
    assert TrainConfig.from_mapping(again) == old


@pytest.mark.parametrize("card", ["sac_paper.json", "ddpg_paper.json"])
def test_shipped_cards_train_configs_load(card: str) -> None:
    data = json.loads((ROOT / "hybridorbit" / "policies" / "checkpoints" / card).read_text())
    cfg = TrainConfig.from_mapping(data["train_config"])
    assert cfg.algo == data["policy"]
    assert isinstance(cfg.agent_config(), DDPGConfig if cfg.algo == "ddpg" else SACConfig)


def test_every_field_name_names_one_field() -> None:
    """So that every flat key of an old config resolves (and --set takes bare names)."""
    paths = run_config.field_paths()
    assert len(paths) == len(set(paths))
    for path in paths:
        assert resolve_key(path) == path
        assert resolve_key(path.rsplit(".", 1)[-1]) == path, path
    assert resolve_key("net.d_model") == "agent.net.d_model"
    assert resolve_key("curriculum") == "use_curriculum"  # the old flat switch
    for key in OLD_FLAT:
        resolve_key(key)


def test_unknown_and_ambiguous_keys_name_the_key_and_the_choices(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(
        ValueError, match=r"unknown config key 'agent\.d_model'.*agent\.net\.d_model"
    ):
        resolve_key("agent.d_model")
    with pytest.raises(ValueError, match="unknown config key 'no_such'"):
        TrainConfig.from_mapping({"no_such": 1})
    tree = ({"a.x": int, "b.x": int, "y": int}, frozenset({"a", "b"}))
    monkeypatch.setattr(run_config, "_tree", lambda: tree)
    with pytest.raises(ValueError, match=r"'x' is ambiguous: it may be a\.x, b\.x"):
        resolve_key("x")
    assert resolve_key("a.x") == "a.x"


def test_sections_and_their_defaults() -> None:
    cfg = TrainConfig()
    assert cfg.agent == SACConfig() and cfg.curriculum == CurriculumConfig()
    assert cfg.demo == DemoConfig() and cfg.agent.net == NetworkConfig()
    assert cfg.agent.net.n_res_blocks == 1 and cfg.agent.target_entropy is None
    assert cfg.loop == TrainLoopConfig(
        total_steps=200_000, learning_starts=5_000, utd_ratio=0.5, replay_capacity=500_000,
        progress=True,
    )  # fmt: skip
    with pytest.raises(ValueError, match="agent="):
        TrainConfig(agent={"gamma": 0.9})  # type: ignore[arg-type]


def test_ddpg_shares_the_agent_sections_knobs() -> None:
    cfg = TrainConfig.from_mapping(
        {"algo": "ddpg", "gamma": 0.9, "actor_lr": 1e-3, "d_model": 8, "n_heads": 2,
         "action_deadband": 0.1, "exploration_noise": 0.3}
    )  # fmt: skip
    ddpg = cfg.agent_config()
    assert ddpg == DDPGConfig(
        net=cfg.agent.net,
        gamma=0.9,
        tau=0.005,
        actor_lr=1e-3,
        critic_lr=3e-4,
        exploration_noise=0.3,
        action_deadband=0.1,
    )
    sac = TrainConfig()
    assert sac.agent_config() is sac.agent


def test_use_curriculum_false_trains_the_start_stage_only() -> None:
    cfg = TrainConfig.from_mapping({"curriculum": False, "start_stage": 2})
    assert cfg.curriculum.n_stages == 3 and cfg.curriculum_config().n_stages == 2
    assert TrainConfig.from_mapping({"curriculum": "false"}).use_curriculum is False
    nested = TrainConfig.from_mapping({"curriculum": {"start_stage": 3}, "use_curriculum": False})
    assert nested.curriculum_config() == dataclasses.replace(nested.curriculum, n_stages=3)


def test_errors_name_the_dotted_path_and_the_range() -> None:
    for mapping, needle in (
        ({"gamma": 2.0}, r"agent\.gamma=2\.0 must lie in \(0\.0, 1\.0\]"),
        ({"d_model": 0}, r"agent\.net\.d_model=0 must be an integer >= 1"),
        ({"start_stage": 5}, r"curriculum\.start_stage=5 must lie in \[1, 3\]"),
        ({"eval_seed": 2**31}, r"curriculum\.eval_seed=2147483648 must be an integer in"),
        ({"utd_ratio": 0}, r"loop\.utd_ratio=0\.0 must be finite and > 0"),
        ({"demo_fraction": 1.5}, r"demo\.demo_fraction=1\.5 must lie in \(0, 1\)"),
        ({"n_envs": "x"}, r"n_envs='x' is not a valid int"),
        ({"network": "cnn"}, r"agent\.net\.network='cnn' must be one of attention, mlp"),
        ({"tolerance_scales": (1.0, 1.0, 1.0, 1.0)}, r"curriculum\.n_stages=3"),
        ({"demo_policy": "lqr", "demo_steps": 5, "algo": "ddpg"}, "need algo='sac'"),
    ):
        with pytest.raises(ValueError, match=needle):
            TrainConfig.from_mapping(mapping)


def test_from_mapping_on_a_base_changes_only_the_given_keys() -> None:
    base = TrainConfig.from_mapping({"d_model": 8, "n_heads": 2, "seed": 5})
    cfg = TrainConfig.from_mapping({"progress": False, "hidden": 32}, base)
    assert cfg.loop.progress is False and cfg.agent.net.hidden == 32
    assert cfg.agent.net.d_model == 8 and cfg.seed == 5
    assert run_config.config_value(cfg, "agent.net.hidden") == 32
    # A section is built once with all its values: max 1000 alone (min 20000) is refused.
    with pytest.raises(ValueError, match="max_steps_per_stage"):
        TrainConfig.from_mapping({"max_steps_per_stage": 1000})
    both = TrainConfig.from_mapping({"max_steps_per_stage": 1000, "min_steps_per_stage": 900})
    assert both.curriculum.max_steps_per_stage == 1000


def test_optional_target_entropy_converts_none() -> None:
    assert TrainConfig.from_mapping({"target_entropy": "none"}).agent.target_entropy is None
    assert TrainConfig.from_mapping({"target_entropy": None}).agent.target_entropy is None
    assert TrainConfig.from_mapping({"target_entropy": "-2"}).agent.target_entropy == -2.0
