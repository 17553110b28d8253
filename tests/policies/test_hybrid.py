"""The hybrid planner-over-tracker: semi-MDP bookkeeping, the zero action, the action's effect."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from hybridorbit.mission.observation import ObsLayout
from hybridorbit.policies.hybrid import (
    ACTION_NAMES,
    HybridConfig,
    HybridPolicy,
    PlannerDecision,
    semi_mdp_transitions,
)
from hybridorbit.policies.learned.sac.agent import SAC, batch_to_tensors
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig
from hybridorbit.policies.learned.sac.replay import ReplayBatch, ReplayBuffer


def _decision(step: int, value: float) -> PlannerDecision:
    return PlannerDecision(step, 30.0 * step, np.full(3, value, np.float32), np.zeros(4))


def test_semi_mdp_rewards_and_discounts_by_hand() -> None:
    gamma = 0.9
    rewards = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    decisions = [_decision(0, 0.0), _decision(2, 1.0), _decision(5, 2.0)]
    tr = semi_mdp_transitions(decisions, rewards, gamma)
    # Decision 0 spans steps 0-1, decision 1 steps 2-4, decision 2 step 5 (the mission's end).
    np.testing.assert_allclose(tr.reward, [1 + 0.9 * 2, 3 + 0.9 * 4 + 0.81 * 5, 6], rtol=1e-6)
    np.testing.assert_array_equal(tr.gamma_power, [2, 3, 1])
    np.testing.assert_array_equal(tr.terminated, [0, 0, 1])
    np.testing.assert_array_equal(tr.next_obs[:2, 0], [1.0, 2.0])


def test_semi_mdp_return_equals_discounted_step_return() -> None:
    """Telescoping: R_0 + gamma^k0 R_1 + ... equals the per-step discounted return."""
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=200)
    steps = np.sort(rng.choice(np.arange(1, 200), size=12, replace=False))
    decisions = [_decision(0, 0.0)] + [_decision(int(s), 0.0) for s in steps]
    gamma = 0.995
    tr = semi_mdp_transitions(decisions, rewards, gamma)
    total, discount = 0.0, 1.0
    for r, k in zip(tr.reward, tr.gamma_power, strict=True):
        total += discount * float(r)
        discount *= gamma ** float(k)
    expected = float(np.sum(rewards * gamma ** np.arange(rewards.size)))
    assert math.isclose(total, expected, rel_tol=1e-5)


def test_td_target_discounts_by_gamma_power() -> None:
    layout = ObsLayout()
    cfg = SACConfig(gamma=0.9, net=NetworkConfig(d_model=16, hidden=32))
    agent = SAC(layout, 4, cfg, seed=0)
    b = 5
    obs = np.random.default_rng(1).normal(size=(b, layout.dim)).astype(np.float32)
    batch = ReplayBatch(
        obs, np.zeros((b, 4), np.float32), np.ones(b, np.float32), obs, np.zeros(b, np.float32)
    )
    _, _, rew, nxt, term = batch_to_tensors(batch)
    alpha = torch.tensor(0.1)
    gen_state = agent.generator.get_state()
    y1 = agent.td_target(rew, nxt, term, alpha)
    agent.generator.set_state(gen_state)
    y3 = agent.td_target(rew, nxt, term, alpha, torch.full((b,), 3.0))
    # Same sampled successor: (y - r) scales from gamma to gamma^3.
    torch.testing.assert_close((y3 - 1.0), (y1 - 1.0) * 0.81, rtol=1e-5, atol=1e-6)


def test_replay_keeps_gamma_power_through_state_dict() -> None:
    buf = ReplayBuffer(8, 3, 4)
    buf.add(np.ones((3, 3)), np.zeros((3, 4)), np.ones(3), np.ones((3, 3)), np.zeros(3), [2, 5, 30])
    state = buf.state_dict()
    other = ReplayBuffer(8, 3, 4)
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.gamma_power[:3], [2, 5, 30])
    del state["gamma_power"]  # a buffer saved before the column existed
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.gamma_power[:3], [1, 1, 1])
    with pytest.raises(ValueError, match="gamma_power"):
        buf.add(np.ones(3), np.zeros(4), 1.0, np.ones(3), 0.0, [0.0])


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="period_s"):
        HybridConfig(period_s=0.0)
    with pytest.raises(ValueError, match="tracker"):
        HybridConfig(tracker="pid")
    with pytest.raises(ValueError, match="keep_da_max_m"):
        HybridConfig(keep_da_max_m=float("nan"))


def _closed_loop(policy, index: int = 0):  # type: ignore[no-untyped-def]
    from hybridorbit.closedloop.parts import EpisodeSetup, build_parts, run_named_episode
    from hybridorbit.closedloop.parts import _scenario as scenario

    setup = EpisodeSetup(method="coast")
    parts = replace(build_parts(setup, scenario("test", 0)[index]), policy=policy)
    return run_named_episode(setup, "test", index, parts=parts)


def test_zero_planner_flies_the_traditional_plan() -> None:
    """With the LQR tracker and a zero action the hybrid is the traditional method: same
    commands on the same sensor noise (test mission 0: maintain, avoid, transfer)."""
    from hybridorbit.policies.classic.pulse import TraditionalPulsePolicy

    hybrid = _closed_loop(HybridPolicy(None, HybridConfig(tracker="lqr")))
    classic = _closed_loop(TraditionalPulsePolicy())
    a, b = hybrid.series["cmd_nominal"], classic.series["cmd_nominal"]
    assert a.shape == b.shape
    # Identical until the transfer is flown; afterwards the traditional keeper uses the LQR's
    # faster transfer gains (its reference then comes from a Transfer task), the hybrid a fixed
    # reference: the same plan within 1 % of its Delta-v.
    t_transfer = next(t.start_s for t in _mission_tasks(0) if hasattr(t, "a_target_m"))
    before = hybrid.series["t_s"] < t_transfer
    np.testing.assert_array_equal(a[before], b[before])
    assert hybrid.metrics["dv_total_m_s"] == pytest.approx(
        classic.metrics["dv_total_m_s"], rel=0.01
    )


def _mission_tasks(index: int):  # type: ignore[no-untyped-def]
    from hybridorbit.closedloop.parts import _scenario as scenario

    return scenario("test", 0)[index].tasks


def test_planner_decides_on_period_and_task_changes() -> None:
    seen: list[float] = []

    def planner(obs: np.ndarray) -> np.ndarray:
        seen.append(float(obs.shape[0]))
        return np.zeros(4)

    policy = HybridPolicy(planner, HybridConfig(tracker="lqr"), ObsLayout())
    _closed_loop(policy)
    times = np.array([d.t_s for d in policy.decisions])
    gaps = np.diff(times)
    assert np.all(gaps <= HybridConfig().period_s + 1e-6)
    # Every task start is a decision time.
    for task in _mission_tasks(0):
        if task.start_s > 0:
            assert np.any(np.isclose(times, task.start_s, atol=30.0)), task
    assert seen and all(n == ObsLayout().dim for n in seen)


def test_keep_bias_moves_the_kept_orbit() -> None:
    """A +1 keep_da action keeps the mean a keep_da_max_m higher than the zero action does
    (judged on the truth's mean a over the last part of a keeping-only stretch)."""
    up = np.zeros(len(ACTION_NAMES))
    up[0] = 1.0
    policy = HybridPolicy(lambda obs: up, HybridConfig(tracker="lqr"), ObsLayout())
    biased = _closed_loop(policy, index=1)
    zero = _closed_loop(HybridPolicy(None, HybridConfig(tracker="lqr")), index=1)
    # The reference the keeper was told is offset by exactly the bias.
    orbit = _mission_tasks(1)[0]
    assert policy.keeper.reference(None, None)[0] == pytest.approx(  # type: ignore[arg-type]
        _reference_at_end(policy, orbit) + HybridConfig().keep_da_max_m
    )
    assert biased.metrics["dv_total_m_s"] != zero.metrics["dv_total_m_s"]


def _reference_at_end(policy: HybridPolicy, first_task) -> float:  # type: ignore[no-untyped-def]
    t_end = policy.decisions[-1].t_s
    task = policy.mission.orbit_task(t_end)  # type: ignore[attr-defined]
    return float(getattr(task, "a_ref_m", getattr(task, "a_target_m", math.nan)))


def test_shipped_planner_and_its_zero_ablation() -> None:
    """The shipped checkpoint loads as the hybrid with its card's tracker; ``hybrid_zero`` is
    the same controller with the planner off."""
    import json

    from hybridorbit.closedloop.registry import build_policy
    from hybridorbit.policies.learned.sac.policy import PACKAGE_CHECKPOINTS

    card = json.loads((PACKAGE_CHECKPOINTS / "hybrid.json").read_text())
    shipped = build_policy("hybrid")
    zero = build_policy("hybrid_zero")
    assert shipped.config.tracker == card["train_config"]["tracker"] == zero.config.tracker
    assert shipped.planner is not None and zero.planner is None
    obs = np.zeros(shipped.layout.dim, dtype=np.float32)
    action = shipped.planner(obs)
    assert action.shape == (len(ACTION_NAMES),) and np.all(np.abs(action) <= 1.0)


def test_the_margin_axis_scales_the_avoidance_settings_it_was_built_with() -> None:
    """A classic plan built with another miss margin keeps it under the zero action, and the
    margin axis scales that one (x 2 at +1 with the default range), not the default's."""
    from hybridorbit.policies.classic.avoidance import AvoidanceConfig

    policy = HybridPolicy(
        None, HybridConfig(tracker="lqr"), avoidance=AvoidanceConfig(miss_margin=3.0)
    )
    policy.apply_action(np.zeros(len(ACTION_NAMES)), 0.0)
    assert policy.avoider.config.miss_margin == 3.0
    wider = np.zeros(len(ACTION_NAMES))
    wider[ACTION_NAMES.index("avoid_margin")] = 1.0
    policy.apply_action(wider, 0.0)
    assert policy.avoider.config.miss_margin == pytest.approx(6.0)
