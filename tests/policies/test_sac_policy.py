"""SACPolicy / DDPGPolicy: loading a checkpoint, the layout check, acting on an estimate."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.observation import OBS_VERSIONS, ObsLayout, encode_observation
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.policies.base import Policy
from hybridorbit.policies.learned.ddpg import DDPG
from hybridorbit.policies.learned.sac.agent import SAC
from hybridorbit.policies.learned.sac.config import DDPGConfig, NetworkConfig, SACConfig
from hybridorbit.policies.learned.sac.networks import TokenLayout
from hybridorbit.policies.learned.sac.policy import DDPGPolicy, SACPolicy

SMALL = NetworkConfig(d_model=16, n_heads=2, hidden=32, n_res_blocks=1)


def _estimate(mission: object) -> NavigationEstimate:
    state = np.asarray(mission.initial_state, dtype=float)  # type: ignore[attr-defined]
    return NavigationEstimate(t_s=0.0, state=state, covariance=np.eye(6))


@pytest.fixture(scope="module")
def typical() -> object:
    return get_scenario_set("typical")[0]


def test_sac_policy_loads_and_acts_deterministically(tmp_path: Path, typical: object) -> None:
    layout = ObsLayout()
    agent = SAC(layout, 3, SACConfig(net=SMALL), seed=4)
    path = agent.save(tmp_path / "sac.pt")
    policy = SACPolicy.from_checkpoint(path)
    assert isinstance(policy, Policy) and policy.name == "sac"
    policy.reset(typical)
    est = _estimate(typical)
    a1 = policy.act(est)
    assert a1.shape == (3,) and a1.dtype == np.float64 and np.all(np.abs(a1) <= 1.0)
    # The deterministic action is the actor's tanh(mean) on the env encoder's features of the
    # same estimate with zero previous command (what the env shows at reset).
    obs = encode_observation(est, typical, np.zeros(3))  # type: ignore[arg-type]
    with torch.no_grad():
        mean, _ = agent.actor(torch.from_numpy(obs[None]))
    np.testing.assert_allclose(a1, np.tanh(mean.numpy()[0]), atol=1e-6)
    # After reset, the same estimate gives the same command (no sampling, no hidden state left).
    policy.reset(typical)
    np.testing.assert_array_equal(policy.act(est), a1)


def test_an_obs_v2_checkpoint_is_flown_with_obs_v2_features(
    tmp_path: Path, typical: object
) -> None:
    v2 = ObsLayout(version="obs-v2")
    path = SAC(v2, 3, SACConfig(net=SMALL), seed=5).save(tmp_path / "v2.pt")
    policy = SACPolicy.from_checkpoint(path)
    assert policy.agent.layout == v2
    policy.reset(typical)
    est = _estimate(typical)
    want = encode_observation(est, typical, np.zeros(3), layout=v2)  # type: ignore[arg-type]
    np.testing.assert_array_equal(policy.encode(est), want)
    v1 = encode_observation(est, typical, np.zeros(3))  # type: ignore[arg-type]
    assert not np.array_equal(want, v1)  # the e-vector and steering features differ
    with pytest.raises(ValueError, match=r"layout mismatch.*version"):
        SACPolicy.from_checkpoint(path, layout=ObsLayout())


def test_layout_mismatch_is_a_clear_value_error(tmp_path: Path) -> None:
    other = TokenLayout(own_dim=15, task_dim=11, n_tasks=2, debris_dim=12, n_debris_max=5,
                        version="obs-v1")  # fmt: skip
    path = SAC(other, 3, SACConfig(net=SMALL), seed=0).save(tmp_path / "old.pt")
    with pytest.raises(ValueError, match=r"layout mismatch.*own_dim"):
        SACPolicy.from_checkpoint(path)
    versioned = TokenLayout(own_dim=16, task_dim=11, n_tasks=2, debris_dim=12, n_debris_max=5,
                            version="obs-v0")  # fmt: skip
    path = SAC(versioned, 3, SACConfig(net=SMALL), seed=0).save(tmp_path / "v0.pt")
    with pytest.raises(ValueError, match="version"):
        SACPolicy.from_checkpoint(path)


def test_wrong_algorithm_and_foreign_pickles_are_refused(tmp_path: Path) -> None:
    ddpg_path = DDPG(ObsLayout(), 3, DDPGConfig(net=SMALL), seed=0).save(tmp_path / "d.pt")
    with pytest.raises(ValueError, match="ddpg"):
        SACPolicy.from_checkpoint(ddpg_path)
    policy = DDPGPolicy.from_checkpoint(ddpg_path)
    assert policy.name == "ddpg"

    # A pickle that would run code on load: weights_only loading must refuse it, not run it.
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self) -> tuple[object, tuple[str]]:
            return (Path.touch, (str(marker),))  # type: ignore[return-value]

    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"format": Evil()}, f)
    with pytest.raises(ValueError):
        SACPolicy.from_checkpoint(evil)
    assert not marker.exists()
    with pytest.raises(FileNotFoundError):
        SACPolicy.from_checkpoint(tmp_path / "missing.pt")


@pytest.mark.parametrize(("cls", "name"), [(SACPolicy, "sac_paper"), (DDPGPolicy, "ddpg_paper")])
def test_shipped_policy_loads_with_this_code(cls: type, name: str, typical: object) -> None:
    # Guards the shipped files against changes of the networks' parameter names or the layout.
    ckpt = (
        Path(__file__).resolve().parents[2]
        / "hybridorbit"
        / "policies"
        / "checkpoints"
        / f"{name}.pt"
    )
    if not ckpt.exists():
        pytest.skip(f"{ckpt.name} not shipped")
    assert ckpt.stat().st_size < 5_000_000
    card = json.loads(ckpt.with_suffix(".json").read_text())
    assert card["obs_layout"]["version"] in OBS_VERSIONS
    assert card["steps"] > 0 and card["evaluation"]["test_env"]["episodes"] == 20
    policy = cls.from_checkpoint(ckpt)
    # Loaded without a layout, the policy encodes with the version its card names.
    assert policy.agent.layout.version == card["obs_layout"]["version"]
    policy.reset(typical)
    a = policy.act(_estimate(typical))
    assert a.shape == (3,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
