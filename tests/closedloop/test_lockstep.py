"""The lockstep loop: N episodes stepped together give each member what it gets flown alone
(the same success, end reason, keep-out entries and steps; Delta-v to 1e-6 relative for the
float64 controllers, 1e-3 for the learned ones), whatever N and the member's place in the batch.

Why not bit for bit: the dynamics kernel runs on Python floats for one member and on NumPy rows
for several, and the batched navigator always on rows (last-bit differences of exp and sums);
the learned actors of one checkpoint act in one float32 forward for the whole batch, whose
matrix products sum in another order than batch-1 ones (differences of ~1e-7 in a command).
Both stay far inside the issue's bound (same flags, Delta-v within 0.5 %)."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.closedloop.parts import EpisodeSetup, run_named_episode, run_named_episodes

KEYS_EXACT = ("success", "reason", "keepout_violations", "steps", "left_corridor")


LEARNED = ("sac", "ddpg", "hybrid", "sb3_sac")


def _same(batched: dict, alone: dict, method: str = "traditional") -> None:
    for key in KEYS_EXACT:
        assert batched[key] == alone[key], key
    rel = 1e-3 if method in LEARNED else 1e-6
    assert batched["dv_total_m_s"] == pytest.approx(alone["dv_total_m_s"], rel=rel)


@pytest.mark.parametrize("method", ["traditional", "coast", "sac"])
def test_lockstep_members_equal_their_episodes_flown_alone(method: str) -> None:
    setup = EpisodeSetup(method=method)
    indices = [3, 0, 5, 1]  # out of order: a member's place must not matter
    batched = run_named_episodes(setup, "test", indices)
    for index, result in zip(indices, batched, strict=True):
        alone = run_named_episode(setup, "test", index).metrics
        _same(result.metrics, alone, method)


def test_a_member_does_not_depend_on_the_others() -> None:
    """Members end at different times (coast drifts out early on some missions): the survivors'
    results are those of a batch of their own."""
    setup = EpisodeSetup(method="traditional")
    both = run_named_episodes(setup, "new-threat", [2, 7])
    one = run_named_episodes(setup, "new-threat", [7])
    _same(both[1].metrics, one[0].metrics)
    np.testing.assert_allclose(
        both[1].series["truth_state"], one[0].series["truth_state"], rtol=1e-9, atol=1e-6
    )


def test_bad_batches_are_refused() -> None:
    from hybridorbit.closedloop.loop import run_episodes

    with pytest.raises(ValueError, match="one of each per episode"):
        run_episodes([], [], [])


@pytest.mark.slow
@pytest.mark.parametrize(
    "method, scenario",
    [
        ("traditional", "test"),
        ("traditional", "high-perturbation"),
        ("traditional", "new-threat"),
        ("hybrid", "new-threat"),
        ("sac", "test"),
    ],
)
def test_twenty_sequence_sets_in_lockstep_equal_the_sequential_loop(
    method: str, scenario: str
) -> None:
    setup = EpisodeSetup(method=method)
    batched = run_named_episodes(setup, scenario, list(range(20)))
    for index, result in enumerate(batched):
        _same(result.metrics, run_named_episode(setup, scenario, index).metrics, method)


class _Raises:
    """A policy that works for ``calls`` decisions, then raises (a user's controller bug)."""

    def __init__(self, inner, calls: int) -> None:  # type: ignore[no-untyped-def]
        self.inner, self.calls, self.name = inner, calls, "raises"

    def reset(self, mission) -> None:  # type: ignore[no-untyped-def]
        self.inner.reset(mission)

    def act(self, estimate):  # type: ignore[no-untyped-def]
        self.calls -= 1
        if self.calls < 0:
            raise RuntimeError("controller bug\non two lines")
        return self.inner.act(estimate)


def _fly_with_a_raising_member(indices: list[int], member: int, calls: int):  # type: ignore[no-untyped-def]
    """Test missions ``indices`` in lockstep, member ``member``'s policy raising after ``calls``
    decisions; the results and the setup they were flown with."""
    from dataclasses import replace

    from hybridorbit.closedloop.loop import LoopConfig, run_episodes
    from hybridorbit.closedloop.parts import _scenario, build_parts, episode_seed
    from hybridorbit.estimation import BatchNavigator, NavigatorConfig

    setup = EpisodeSetup(method="traditional")
    missions = [_scenario("test", 0)[i] for i in indices]
    parts = [build_parts(setup, m) for m in missions]
    parts[member] = replace(parts[member], policy=_Raises(parts[member].policy, calls))
    results = run_episodes(
        missions,
        parts,
        [episode_seed(setup, "test", i) for i in indices],
        LoopConfig(),
        batch_navigator=BatchNavigator(len(indices), NavigatorConfig()),
    )
    return results, setup


def test_a_member_that_raises_ends_alone_as_its_failure() -> None:
    indices = [0, 1, 2]
    results, setup = _fly_with_a_raising_member(indices, 1, 5)
    failed = results[1].metrics
    assert failed["reason"] == "error: RuntimeError: controller bug on two lines"
    assert failed["success"] is False and failed["steps"] == 5
    for k in (0, 2):
        _same(results[k].metrics, run_named_episode(setup, "test", indices[k]).metrics)


def test_a_member_that_raises_at_its_first_decision_ends_alone() -> None:
    """No decision logged: its record is still whole (a failure, 0 steps, no Delta-v)."""
    indices = [0, 1]
    results, setup = _fly_with_a_raising_member(indices, 0, 0)
    failed = results[0].metrics
    assert failed["reason"] == "error: RuntimeError: controller bug on two lines"
    assert failed["success"] is False and failed["steps"] == 0
    assert failed["dv_total_m_s"] == 0.0 and failed["first_break"]["first"] is not None
    _same(results[1].metrics, run_named_episode(setup, "test", indices[1]).metrics)
