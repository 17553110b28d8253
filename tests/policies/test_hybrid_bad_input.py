"""The hybrid planner's bad inputs: a checkpoint of another observation or action layout is
refused naming both layouts; a NaN/inf planner action is flown as the zero action (the classic
plan), recorded and counted in the episode's record; a wrongly shaped one still raises."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.observation import ObsLayout
from hybridorbit.policies.hybrid import ACTION_NAMES, HybridConfig, HybridPolicy
from hybridorbit.policies.learned.sac.agent import SAC
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig
from hybridorbit.training.hybrid import HybridTrainConfig, PlannerTrainer

SMALL = NetworkConfig(d_model=16, n_heads=2, hidden=32, n_res_blocks=1)
HYBRID_AXES = "(hybrid) 4: keep_da, keep_di, avoid_margin, transfer_delay"
CONFIG = HybridConfig(tracker="lqr")
STEPS = 120
"""The short mission's loop steps (1 h at 30 s): maintain with two avoidance windows."""


def _tiny_trainer(tmp_path: Path) -> PlannerTrainer:
    return PlannerTrainer(HybridTrainConfig(replay_capacity=8, d_model=16, hidden=32), tmp_path)


# -- checkpoints -------------------------------------------------------------------------------


def test_the_trainer_stores_the_action_names_and_its_checkpoint_loads(tmp_path: Path) -> None:
    trainer = _tiny_trainer(tmp_path)
    path = trainer.save("planner.pt", with_replay=False)
    policy = HybridPolicy.from_checkpoint(path, layout=trainer.layout)
    assert policy.source == str(path)  # type: ignore[attr-defined]
    _, extra = SAC.load(path)
    assert tuple(extra["action_names"]) == ACTION_NAMES
    trainer.resume(trainer.save("last.pt"))  # the trainer's own resume checks them too


def test_a_checkpoint_without_names_still_loads(tmp_path: Path) -> None:
    """Planners saved before the action names were stored (hybrid-v2, shipped until the obs-v4
    planner) hold four axes and no names: the count is checked and they load."""
    path = SAC(ObsLayout(), len(ACTION_NAMES), SACConfig(net=SMALL), seed=0).save(
        tmp_path / "v2-style.pt", {"hybrid_config": asdict(CONFIG)}
    )
    _, extra = SAC.load(path)
    assert "action_names" not in extra
    policy = HybridPolicy.from_checkpoint(path, layout=ObsLayout())
    assert policy.planner is not None and policy.layout == ObsLayout()
    assert policy.config == CONFIG


def test_another_act_dim_is_refused_naming_both_layouts(tmp_path: Path) -> None:
    # An old-style checkpoint (no names): the count decides.
    path = SAC(ObsLayout(), 6, SACConfig(net=SMALL), seed=0).save(tmp_path / "six.pt")
    with pytest.raises(ValueError) as info:
        HybridPolicy.from_checkpoint(path)
    message = str(info.value)
    assert str(path) in message
    assert "action layout mismatch: (checkpoint) act_dim=6 (no action names stored)" in message
    assert message.endswith(HYBRID_AXES)
    # With names: both the count and the names are given.
    names = [*ACTION_NAMES, "extra_a", "extra_b"]
    path = SAC(ObsLayout(), 6, SACConfig(net=SMALL), seed=0).save(
        tmp_path / "six_named.pt", {"action_names": names}
    )
    with pytest.raises(ValueError, match=r"act_dim=6: keep_da, .*extra_b vs \(hybrid\) 4"):
        HybridPolicy.from_checkpoint(path)


def test_other_action_names_of_the_same_count_are_refused(tmp_path: Path) -> None:
    trainer = _tiny_trainer(tmp_path)
    extra = trainer._extra()
    extra.pop("replay")
    swapped = ["keep_di", "keep_da", "avoid_margin", "transfer_delay"]
    path = trainer.agent.save(tmp_path / "swapped.pt", {**extra, "action_names": swapped})
    with pytest.raises(ValueError) as info:
        HybridPolicy.from_checkpoint(path)
    message = str(info.value)
    assert str(path) in message
    assert (
        "action layout mismatch: (checkpoint) act_dim=4: keep_di, keep_da, avoid_margin, "
        f"transfer_delay vs {HYBRID_AXES}"
    ) in message
    with pytest.raises(ValueError, match="action layout mismatch"):
        trainer.resume(path)


@pytest.mark.parametrize("stored", [ObsLayout(n_debris_max=3), ObsLayout(version="obs-v2")])
def test_another_observation_layout_is_refused_naming_both(
    tmp_path: Path, stored: ObsLayout
) -> None:
    path = SAC(stored, 4, SACConfig(net=SMALL), seed=0).save(
        tmp_path / "obs.pt", {"action_names": list(ACTION_NAMES)}
    )
    with pytest.raises(ValueError) as info:
        HybridPolicy.from_checkpoint(path, layout=ObsLayout())
    message = str(info.value)
    assert str(path) in message and "observation layout mismatch" in message
    want = f"(checkpoint) {stored.version} n_debris_max={stored.n_debris_max} dim={stored.dim} "
    assert want + f"(own_dim={stored.own_dim}, n_tasks=2 x task_dim=11, debris_dim=12)" in message
    expected = ObsLayout()
    assert f"(env) obs-v1 n_debris_max=5 dim={expected.dim} (own_dim={expected.own_dim}" in message
    # Without a layout from the caller the checkpoint's own is flown.
    assert HybridPolicy.from_checkpoint(path).layout == stored


# -- non-finite and misshapen planner actions --------------------------------------------------


def _short_mission():  # type: ignore[no-untyped-def]
    from hybridorbit.closedloop.parts import _scenario as scenario

    return replace(scenario("test", 0)[0], duration_s=STEPS * 30.0)


def _fly(policy: HybridPolicy):  # type: ignore[no-untyped-def]
    from hybridorbit.closedloop.parts import EpisodeSetup, build_parts, episode_seed, run_mission

    setup = EpisodeSetup(method="coast")
    mission = _short_mission()
    parts = replace(build_parts(setup, mission), policy=policy)
    return run_mission(setup, mission, episode_seed(setup, "test", 0), parts)


def _scripted(actions: Callable[[int], np.ndarray], seen: list | None = None):  # type: ignore[no-untyped-def]
    """A planner whose k-th call (0-based) returns ``actions(k)``; ``seen`` gets a snapshot of
    the policy's plan parameters at each call (those set by the previous decision)."""
    calls = [0]
    holder: list[HybridPolicy] = []

    def planner(obs: np.ndarray) -> np.ndarray:
        k = calls[0]
        calls[0] += 1
        if seen is not None:
            p = holder[0]
            seen.append(
                (
                    p.action.copy(),
                    # set by the previous decision; none yet at the first
                    p.keeper.reference(None, None) if k else None,  # type: ignore[arg-type]
                    p.avoider.config.miss_margin,
                    p.plan_delay_s,
                )
            )
        return actions(k)

    policy = HybridPolicy(planner, CONFIG, ObsLayout())
    holder.append(policy)
    return policy


BIASED = np.array([1.0, -0.5, 0.5, 0.5])
NAN = np.array([np.nan, 0.0, 0.0, 0.0])


def test_a_nan_on_the_second_decision_flies_the_zero_plan_and_is_counted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    seen: list = []
    policy = _scripted(lambda k: NAN if k == 1 else BIASED, seen)
    with caplog.at_level(logging.WARNING, logger="hybridorbit.policies.hybrid"):
        result = _fly(policy)
    # The episode runs to its end, not to an error.
    assert result.metrics["reason"] == "time_limit"
    assert result.metrics["steps"] == STEPS
    decisions = policy.decisions
    assert len(decisions) >= 3
    assert [d.replaced for d in decisions] == [k == 1 for k in range(len(decisions))]
    np.testing.assert_array_equal(decisions[1].action, np.zeros(len(ACTION_NAMES)))
    np.testing.assert_array_equal(decisions[0].action, BIASED)
    assert policy.nonfinite_actions == 1
    assert result.metrics["planner_nonfinite"] == 1
    # Logged once, at WARNING, with the step and the time of the replaced decision.
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert f"step {decisions[1].step}," in warnings[0]
    assert f"t={decisions[1].t_s:.1f} s" in warnings[0]
    # The plan in force after the replacement is the base one (what the 3rd call saw).
    action, reference, margin, delay = seen[2]
    base = HybridPolicy(None, CONFIG)
    base.reset(_short_mission())
    base.apply_action(np.zeros(len(ACTION_NAMES)), decisions[1].t_s)
    np.testing.assert_array_equal(action, np.zeros(len(ACTION_NAMES)))
    assert reference == base.keeper.reference(None, None)  # type: ignore[arg-type]
    assert margin == base.avoider.config.miss_margin == base._base_margin
    assert delay == base.plan_delay_s == base._base_delay_s


def test_the_replaced_decision_flies_exactly_the_zero_action() -> None:
    """Same mission and noise: NaN at the 2nd decision flies what an explicit zero action
    there flies, step for step; keeping the 1st decision's action instead would not."""
    nan = _fly(_scripted(lambda k: NAN if k == 1 else BIASED))
    zero = _fly(_scripted(lambda k: np.zeros(4) if k == 1 else BIASED))
    kept = _fly(_scripted(lambda k: BIASED))
    np.testing.assert_array_equal(nan.series["cmd_nominal"], zero.series["cmd_nominal"])
    assert not np.array_equal(nan.series["cmd_nominal"], kept.series["cmd_nominal"])
    assert zero.metrics["planner_nonfinite"] == kept.metrics["planner_nonfinite"] == 0


def test_the_count_flows_through_the_lockstep_loop_and_is_zero_for_other_policies(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from hybridorbit.closedloop.loop import LoopConfig, run_episodes
    from hybridorbit.closedloop.parts import EpisodeSetup, build_parts, episode_seed
    from hybridorbit.estimation import BatchNavigator, NavigatorConfig
    from hybridorbit.mission.env import EnvConfig
    from hybridorbit.policies.classic.pulse import TraditionalPulsePolicy

    def always_nan_after_first() -> HybridPolicy:
        return _scripted(lambda k: np.zeros(4) if k == 0 else np.array([0.0, np.inf, 0, 0]))

    setup = EpisodeSetup(method="coast")
    mission = _short_mission()
    policies = [always_nan_after_first(), TraditionalPulsePolicy(), HybridPolicy(None, CONFIG)]
    parts = [replace(build_parts(setup, mission), policy=p) for p in policies]
    with caplog.at_level(logging.WARNING, logger="hybridorbit.policies.hybrid"):
        results = run_episodes(
            [mission] * 3,
            parts,
            [episode_seed(setup, "test", 0) for _ in parts],
            LoopConfig(env=EnvConfig(dt_s=setup.dt_s)),
            batch_navigator=BatchNavigator(3, NavigatorConfig()),
        )
    hybrid = policies[0]
    assert isinstance(hybrid, HybridPolicy)
    n_bad = len(hybrid.decisions) - 1
    assert n_bad >= 2 and hybrid.nonfinite_actions == n_bad
    # inf is replaced too, not clipped to the bound.
    assert all(d.replaced and not d.action.any() for d in hybrid.decisions[1:])
    assert [r.metrics["planner_nonfinite"] for r in results] == [n_bad, 0, 0]
    assert all(r.metrics["reason"] == "time_limit" for r in results)
    # One WARNING per episode, however many decisions were replaced.
    assert sum(r.levelno == logging.WARNING for r in caplog.records) == 1
    # N = 1 records the same count.
    alone = _fly(always_nan_after_first())
    assert alone.metrics["planner_nonfinite"] == n_bad


def test_a_wrongly_shaped_action_still_raises() -> None:
    mission = _short_mission()
    policy = HybridPolicy(lambda obs: np.zeros(3), CONFIG, ObsLayout())
    policy.reset(mission)
    estimate = NavigationEstimate(
        t_s=0.0, state=np.asarray(mission.initial_state, dtype=float), covariance=np.eye(6)
    )
    with pytest.raises(ValueError, match=r"expected shape \(4,\)"):
        policy.act(estimate)
    # A misshapen NaN action is still a shape error, not a replacement.
    policy = HybridPolicy(lambda obs: np.full(5, np.nan), CONFIG, ObsLayout())
    policy.reset(mission)
    with pytest.raises(ValueError, match="shape"):
        policy.act(estimate)
    assert policy.nonfinite_actions == 0
    # In the closed loop (here at the 2nd decision) it ends the episode as its own error.
    result = _fly(_scripted(lambda k: np.zeros(4) if k == 0 else np.zeros(3)))
    assert result.metrics["reason"].startswith("error: ValueError: planner action")
    assert result.metrics["steps"] < STEPS


def test_old_records_without_the_field_resume_and_tabulate(tmp_path: Path) -> None:
    """A sweep record written before ``planner_nonfinite`` existed is kept on resume (not
    flown again) and the tables read it beside new ones."""
    from hybridorbit.experiments.sweep import EpisodeJob, SweepConfig, result_path, run_sweep
    from hybridorbit.experiments.tables import summary_rows, write_tables
    from hybridorbit.io import atomic_write_json

    config = SweepConfig(methods=("hybrid_zero", "hybrid"), out=tmp_path, workers=1)
    records = []
    for k, method in enumerate(config.methods):
        job = EpisodeJob(method, "test", 0)
        record = {
            "job": {**asdict(job), "knobs": []},
            "success": True,
            "transfer_done": True,
            "keepout_violations": 0,
            "reason": "complete",
            "left_corridor": False,
            "dv_total_m_s": 60.0 + k,
            "dv_lower_bound_m_s": 50.0,
            "e_pos_m": 1.0,
            "e_vel_m_s": 0.1,
            "decision_p50_ms": 1.0,
            "decision_p99_ms": 2.0,
            "filter_interventions": 0,
            "filter_relaxations": 0,
        }
        if method == "hybrid":
            record["planner_nonfinite"] = 2
        atomic_write_json(result_path(tmp_path, job), record)
        records.append(record)
    got = run_sweep(config, set_sizes=lambda name: 1)  # nothing left to fly
    assert [r.get("planner_nonfinite", 0) for r in got] == [0, 2]
    assert len(summary_rows(got)) == 2
    write_tables(got, tmp_path / "tables")
