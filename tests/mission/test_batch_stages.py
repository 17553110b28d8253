"""The pure stages of `BatchSim.step`, each on hand-made arrays."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import R_EARTH
from hybridorbit.mission.batch_sim import (
    REASON_CODE,
    clip_to_box,
    hermite_min_distance,
    screen_debris,
    terminal_penalty,
    termination_reason,
)
from hybridorbit.mission.observation import compile_missions
from hybridorbit.mission.reward import RewardConfig
from tests.mission.helpers import initial_state, transfer_mission


def test_clip_to_box_clips_and_measures_the_excess():
    cmd, excess2 = clip_to_box(np.array([[0.5, -1.5, 2.0], [1.0, -1.0, 0.0]]))
    assert np.array_equal(cmd, [[0.5, -1.0, 1.0], [1.0, -1.0, 0.0]])
    assert excess2 == pytest.approx([0.25 + 1.0, 0.0])


def test_termination_priority_and_penalties():
    table = compile_missions([transfer_mission()] * 3)
    state = np.stack([initial_state()] * 3)
    state[1, :3] *= (R_EARTH + 150e3) / np.linalg.norm(state[1, :3])  # below the floor
    state[2, :3] *= (R_EARTH + 150e3) / np.linalg.norm(state[2, :3])
    done = np.zeros((3, table.mode.shape[1]), bool)
    collision = np.array([False, False, True])
    reason = termination_reason(table, state, np.full(3, 30.0), done, collision, 200e3, 400.0)
    assert reason.tolist() == [0, REASON_CODE["altitude_floor"], REASON_CODE["collision"]]
    cfg = RewardConfig(altitude_terminal=7.0, collision_terminal=9.0)
    assert terminal_penalty(cfg, reason).tolist() == [0.0, 7.0, 9.0]


def test_screen_debris_finds_the_pass_between_samples():
    """A straight 1 km/s pass 100 m off: the end samples are 15 km away, the screening finds
    the 100 m closest approach and 2 x sqrt(200^2 - 100^2) / 1000 s inside a 200 m d_safe."""
    p0 = np.array([[[-15e3, 100.0, 0.0]]])
    v = np.array([[[1e3, 0.0, 0.0]]])
    p1 = p0 + 30.0 * v
    seen = np.ones((1, 1), bool)
    screen = screen_debris(p0, v, seen, p1, v, seen, np.full((1, 1), 200.0), 30.0)
    assert screen.d_min_m[0, 0] == pytest.approx(100.0)
    assert screen.d_min_m[0, 0] == hermite_min_distance(p0[0], v[0], p1[0], v[0], 30.0)[0]
    assert screen.inside_s[0, 0] == pytest.approx(2.0 * np.sqrt(200.0**2 - 100.0**2) / 1e3)
    assert not screen.inside_end[0, 0]
