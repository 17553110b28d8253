"""The lockstep loop: N episodes stepped together give each member what it gets flown alone
(the same success, end reason, keep-out entries and steps; Delta-v to 1e-6 relative), whatever
N and the member's place in the batch."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.closedloop.parts import EpisodeSetup, run_named_episode, run_named_episodes

KEYS_EXACT = ("success", "reason", "keepout_violations", "steps", "left_corridor")


def _same(batched: dict, alone: dict) -> None:
    for key in KEYS_EXACT:
        assert batched[key] == alone[key], key
    assert batched["dv_total_m_s"] == pytest.approx(alone["dv_total_m_s"], rel=1e-6)


@pytest.mark.parametrize("method", ["traditional", "coast"])
def test_lockstep_members_equal_their_episodes_flown_alone(method: str) -> None:
    setup = EpisodeSetup(method=method)
    indices = [3, 0, 5, 1]  # out of order: a member's place must not matter
    batched = run_named_episodes(setup, "test", indices)
    for index, result in zip(indices, batched, strict=True):
        alone = run_named_episode(setup, "test", index).metrics
        _same(result.metrics, alone)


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
        _same(result.metrics, run_named_episode(setup, scenario, index).metrics)
